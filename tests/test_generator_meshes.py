"""Real, imperfect meshes: the bunny (holes, non-manifold), the Duck (parts, not watertight),
the teapot (four overlapping parts, one solid) and Suzanne (an unwelded soup)."""

from pathlib import Path

import numpy as np
import pytest

from opd_core.generator.winding import WindingField
from opd_core.meshio import load_mesh
from test_generator_common import check_graph, generate

DATA = Path(__file__).parent / "data"
N = 800


@pytest.fixture(scope="module", params=["bunny.ply", "Duck.glb", "teapot.stl", "suzanne.ply"])
def real(request):
    mesh = load_mesh(DATA / request.param)
    v, f = mesh.vertices, mesh.faces
    field = WindingField(v, f)
    return request.param, v, f, field, generate(v, f, num_candidate_centers=N)


def test_graph_is_sound(real):
    name, v, f, field, g = real
    check_graph(g, v, f, field)
    s = g.meta["stats"]
    assert abs(g.particle_count - N) <= 0.03 * N, name
    # the interior as well covered as before the surface cells were flattened onto the
    # surface (0.96), the dimples between their tangent points cost part of the outer layer;
    # nothing sticks out (was 3–4 %) and the mass is the mesh's (was 15 % over)
    assert s["coverage_interior"] > 0.9 and s["coverage"] > 0.75 and s["outside"] < 0.01, (name, s)
    assert 0.9 < s["total_mass"] / (1000.0 * s["mesh_volume"]) < 1.1, (name, s)
    assert s["degree_min"] >= 1 and s["degree_mean"] > 7


def test_one_solid_gives_one_body(real):
    name, v, f, field, g = real
    # the teapot's body, spout, handle and lid overlap; Suzanne's eyes sit in her head
    assert g.body_count == 1, (name, g.meta["warnings"])
    assert not g.meta["warnings"], name


def test_particles_fill_the_volume_not_the_surface(real):
    name, v, f, field, g = real
    inside = field.inside(g.x)
    assert inside.mean() > 0.98, name
    # distance from the centres to the surface vertices: many particles are deep inside
    from scipy.spatial import cKDTree

    depth = cKDTree(v).query(g.x)[0]
    spacing = g.meta["resolved"]["spacing"]
    assert np.mean(depth > 1.0 * spacing) > 0.3, name


def test_edges_stay_inside_along_their_whole_length(real):
    name, v, f, field, g = real
    e = g.edges()
    inside = field.inside(g.x)
    inner = inside[e[:, 0]] & inside[e[:, 1]]  # edges of the few sheet particles follow the sheet
    assert inner.mean() > 0.97
    t = np.linspace(0.1, 0.9, 9)
    a, b = g.x[e[inner, 0]], g.x[e[inner, 1]]
    pts = (a[:, None] + t[None, :, None] * (b - a)[:, None]).reshape(-1, 3)
    ok = field.inside(pts)
    # slits thinner than a quarter spacing count as solid (the generator's GAP_TOLERANCE)
    gap = 0.25 * g.meta["resolved"]["spacing"]
    dirs = np.array([[a, b, c] for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)], float)[[i for i in range(27) if i != 13]]
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    miss = np.flatnonzero(~ok)
    ok[miss] = field.inside((pts[miss, None] + gap * dirs[None]).reshape(-1, 3)).reshape(-1, 26).any(axis=1)
    ok = ok.reshape(-1, t.size).all(axis=1)
    # the generator probes 5 points; 9 finer probes find at most a few grazing edges
    assert ok.mean() > 0.995, name


def test_soup_matches_the_welded_mesh():
    mesh = load_mesh(DATA / "suzanne.ply")
    key = np.round(mesh.vertices, 7)
    uniq, inv = np.unique(key, axis=0, return_inverse=True)
    welded = generate(uniq, inv.reshape(-1)[mesh.faces], num_candidate_centers=300)
    soup = generate(mesh.vertices, mesh.faces, num_candidate_centers=300)
    assert soup.body_count == welded.body_count
    assert soup.particle_count == welded.particle_count
    assert abs(soup.meta["stats"]["coverage"] - welded.meta["stats"]["coverage"]) < 0.01
    assert abs(soup.meta["stats"]["mesh_volume"] / welded.meta["stats"]["mesh_volume"] - 1) < 0.01
