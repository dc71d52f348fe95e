"""Fracture (issue 18): graph edges that reach their break strain break for good, the graph
splits into pieces that are bodies of their own, skinning and bake.json follow."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import solver_graphs as G

from opd_core.errors import InputError
from opd_core.solver import Collider, Ground, Material, Model, Simulator, SolverSettings, State
from opd_core.solver.fracture import breakable_edges, cut_graph

ROOT = Path(__file__).resolve().parents[1]
SETTINGS = SolverSettings(substeps=8)


def ridge(height=0.3, half=0.3, length=1.0) -> Collider:
    """A roof-shaped collider along y: the edge a slab is dropped onto."""
    v = np.array([[-half, -length, 0], [half, -length, 0], [0, -length, height],
                  [-half, length, 0], [half, length, 0], [0, length, height]], float)
    f = np.array([[0, 2, 5], [0, 5, 3], [1, 4, 5], [1, 5, 2]])
    return Collider(v, f, static_friction=0.5, dynamic_friction=0.4)


def slab():
    """A 12 × 3 × 2 slab of 5 cm particles (60 × 15 × 10 cm) held 15 cm above the ridge."""
    return G.box(12, 3, 2, 0.05, (-0.275, -0.05, 0.45))


def run(graphs, materials, frames, settings=SETTINGS, **kw):
    """Bake ``frames`` frames; returns the simulator, the final state and per frame the
    particles' body labels (input order) and positions."""
    model = Model.build(graphs, materials, settings, **kw)
    sim = Simulator(model, settings)
    state = State.rest(model)
    labels, xs = [], []
    for f in range(frames):
        sim.step(state, f)
        labels.append(sim.model.body_of_particle.copy())
        xs.append(state.x.copy())
    return sim, state, labels, xs


@pytest.fixture(scope="module")
def brittle():
    return run([slab()], [Material(stiffness=0.5, break_strain=0.03)], 30, ground=Ground(),
               colliders=[ridge()])


def _edges(model) -> set[tuple[int, int]]:
    return {tuple(e) for e in np.concatenate([g.edges() + model.object_offsets[k]
                                               for k, g in enumerate(model.graphs)])}


def test_a_brittle_slab_dropped_onto_an_edge_splits_into_pieces_that_separate(brittle):
    sim, state, labels, xs = brittle
    original = slab()
    assert sim.model.body_count >= 2
    assert sim.breaks and all(b["edges"] > 0 for b in sim.breaks)
    # every broken edge is gone from the final graph, every other one is still there
    broken = {tuple(p) for p in np.concatenate(sim.broken_edges[0])}
    assert broken and _edges(sim.model) == {tuple(e) for e in original.edges()} - broken
    # pieces are connected components: no edge joins two of them
    g = sim.model.graphs[0]
    e = g.edges()
    assert np.all(g.body[e[:, 0]] == g.body[e[:, 1]])
    # the two largest pieces move apart from the frame they broke on, and never rejoin:
    # once two particles are in different pieces they stay so in every later frame
    first = next(f for f, lab in enumerate(labels) if lab.max() > 0)
    for f in range(first + 1, len(labels)):
        apart_before = labels[f - 1][:, None] != labels[f - 1][None, :]
        apart_now = labels[f][:, None] != labels[f][None, :]
        assert np.all(apart_now[apart_before])
    final = labels[-1]
    sizes = np.bincount(final)
    a, b = np.argsort(-sizes, kind="stable")[:2]
    gap = lambda x: float(np.linalg.norm(x[final == a].mean(0) - x[final == b].mean(0)))  # noqa: E731
    spacing = 0.05
    assert gap(xs[-1]) > gap(xs[first]) + 2.0 * spacing
    # the pieces settle on either side of the ridge, not through each other or the ground
    assert np.all(np.isfinite(state.x)) and state.x[:, 2].min() > 0.0
    assert np.sign(xs[-1][final == a, 0].mean()) != np.sign(xs[-1][final == b, 0].mean())


def test_a_tough_slab_stays_whole():
    sim, state, labels, _ = run([slab()], [Material(stiffness=0.5, break_strain=0.5)], 30,
                                ground=Ground(), colliders=[ridge()])
    assert "fracture(352 soft edges, 0 rigid edges)" in sim.stage_names()
    assert sim.model.body_count == 1 and not sim.breaks
    assert all(lab.max() == 0 for lab in labels)
    # it bent over the ridge (the brittle one broke under this load, the tough one carries it)
    assert state.x[:, 2].max() - state.x[:, 2].min() > 0.05


def test_repeated_runs_are_bit_identical(brittle):
    sim, state, _, _ = run([slab()], [Material(stiffness=0.5, break_strain=0.03)], 30,
                           ground=Ground(), colliders=[ridge()])
    assert sim.breaks == brittle[0].breaks
    for name in ("x", "v", "q", "omega"):
        assert np.array_equal(getattr(state, name), getattr(brittle[1], name))


RIGID = dict(stiffness=1.0, break_strain=0.05)


def _rigid_drop(height: float, frames: int = 16):
    box = G.box(4, 4, 4, 0.05, (-0.075, -0.075, 0.026 + height))
    return run([box], [Material(**RIGID)], frames, ground=Ground())


def test_a_rigid_body_breaks_on_impact():
    sim, state, labels, xs = _rigid_drop(0.5)
    assert sim.model.body_count >= 2
    # ... at the frame it lands: the lowest particle's bound reaches the ground
    landed = next(f for f, x in enumerate(xs) if x[:, 2].min() < 0.05)
    assert sim.breaks[0]["frame"] in (landed - 1, landed, landed + 1)
    # each piece is rigid: its particles keep their rest distances
    rest = G.box(4, 4, 4, 0.05).x
    final = labels[-1]
    for p in range(final.max() + 1):
        mine = np.flatnonzero(final == p)
        d = np.linalg.norm(state.x[mine, None] - state.x[None, mine], axis=2)
        d0 = np.linalg.norm(rest[mine, None] - rest[None, mine], axis=2)
        assert np.allclose(d, d0, atol=1e-9)


def test_a_gentle_landing_leaves_a_rigid_body_whole():
    # ε = |ΔV| T / L: 5 cm of fall (1 m/s) stays below 0.05, 50 cm (3.1 m/s) is above
    sim, _, _, _ = _rigid_drop(0.05)
    assert sim.model.body_count == 1 and not sim.breaks


def test_without_break_strain_the_stage_is_absent_and_weights_zero_make_regions_unbreakable():
    s = SolverSettings(substeps=2)
    plain = Simulator(Model.build([slab()], [Material(stiffness=0.5)], s), s)
    assert not any(n.startswith("fracture") for n in plain.stage_names())
    # break weight 0 on every particle: nothing can break, so no stage either
    none = Model.build([slab()], [Material(stiffness=0.5, break_strain=0.1)], s,
                       break_weights={0: 0.0})
    assert not none.uses_fracture
    # weights halve: twice the break strain; 0 on half the slab removes its edges
    w = np.where(slab().x[:, 0] < 0.0, 0.0, 0.5)
    half = Model.build([slab()], [Material(stiffness=0.5, break_strain=0.1)], s,
                       break_weights={0: w})
    i, j, _, eps = breakable_edges(half)
    x_in = half.x_rest_s
    assert np.all((x_in[i, 0] >= 0.0) & (x_in[j, 0] >= 0.0))
    assert np.allclose(eps, 0.2)
    with pytest.raises(InputError, match="break_weights"):
        Model.build([slab()], [Material(break_strain=0.1)], s, break_weights={0: 1.5})
    with pytest.raises(InputError, match="break_strain"):
        Material(break_strain=-0.1)


def test_cut_graph_relabels_components_in_order_of_their_lowest_particle():
    chain = G.chain(6)
    cut = cut_graph(chain, np.array([[3, 2]]))
    assert cut.body.tolist() == [0, 0, 0, 1, 1, 1]
    assert cut.edge_count == chain.edge_count - 1
    again = cut_graph(cut, np.array([[0, 1], [4, 5]]))
    assert again.body.tolist() == [0, 1, 1, 2, 2, 3]
    # the generator's numbering of bodies, on a slab cut across
    from opd_core.generator.bodies import graph_components

    g = slab()
    e = g.edges()
    across = e[(g.x[e[:, 0], 0] < 0.0) != (g.x[e[:, 1], 0] < 0.0)]
    halves = cut_graph(g, across[:, ::-1])
    assert np.array_equal(halves.body, graph_components(halves.nbr_ptr, halves.nbr_idx))
    assert halves.body_count == 2 and halves.edge_count == g.edge_count - len(across)


def test_skinning_of_a_split_body_binds_every_vertex_to_one_piece():
    from opd_core.skinning import SkinningWeights, restrict_to_pieces

    g = slab()
    rng = np.random.default_rng(3)
    verts = g.x + rng.normal(0.0, 0.02, g.x.shape)
    weights = SkinningWeights.from_graph(verts, g, influences=4)
    piece = (g.x[:, 0] > 0.0).astype(np.int64)
    split = restrict_to_pieces(weights, piece)
    p = piece[split.indices]
    live = split.weights > 0.0
    # one piece per vertex, weights renormalised, heaviest first
    assert np.all((p == p[:, :1]) | ~live)
    assert np.allclose(split.weights.sum(axis=1), 1.0)
    assert np.all(np.diff(split.weights, axis=1) <= 0.0)
    # numpy reference: the piece holding most of each vertex's weight, its weights rescaled
    for v in range(weights.vertex_count):
        held = np.bincount(piece[weights.indices[v]], weights.weights[v], minlength=2)
        best = int(np.argmax(held))
        if held[0] == held[1]:
            best = int(piece[weights.indices[v, 0]])
        assert p[v, 0] == best
        ref = {int(i): w / held[best] for i, w in zip(weights.indices[v], weights.weights[v])
               if piece[i] == best and w > 0.0}
        got = {int(i): w for i, w in zip(split.indices[v], split.weights[v]) if w > 0.0}
        assert ref.keys() == got.keys()
        assert np.allclose([ref[k] for k in ref], [got[k] for k in ref])
    # vertices wholly in one piece keep their weights
    whole = np.all(piece[weights.indices] == piece[weights.indices[:, :1]], axis=1)
    assert whole.sum() > weights.vertex_count // 2
    assert np.array_equal(split.weights[whole], weights.weights[whole])


THREADS = r"""
import hashlib, json, sys
sys.path.insert(0, {root!r}); sys.path.insert(0, {tests!r})
import numpy as np
import test_fracture as T
import opd_core.solver.simulator as S
from opd_core.solver import *
from opd_core.solver import fracture
S.SERIAL_BELOW = 0  # really use every thread, even on this small scene
sim, state, _, _ = T.run([T.slab()], [Material(stiffness=0.5, break_strain=0.03)], 12,
                         ground=Ground(), colliders=[T.ridge()])
h = hashlib.sha256()
for a in (state.x, state.v, state.q, state.omega):
    h.update(np.ascontiguousarray(a).tobytes())
import numba
plain = Model.build([T.slab()], Material(stiffness=0.5))
Simulator(plain).step(State.rest(plain), 0)
print(json.dumps({{"hash": h.hexdigest(), "threads": numba.get_num_threads(),
                  "breaks": sim.breaks, "compiled": len(fracture.edges_to_break.signatures)}}))
"""

UNBROKEN = r"""
import json, sys
sys.path.insert(0, {root!r}); sys.path.insert(0, {tests!r})
import solver_graphs as G
from opd_core.solver import *
from opd_core.solver import fracture
model = Model.build([G.box(3, 3, 2, 0.1)], Material(stiffness=0.5))
sim = Simulator(model)
sim.step(State.rest(model), 0)
print(json.dumps({{"compiled": len(fracture.edges_to_break.signatures), "stages": sim.stage_names()}}))
"""


def _run(code, threads):
    env = dict(os.environ, NUMBA_NUM_THREADS=str(threads))
    out = subprocess.run([sys.executable, "-c", code.format(root=str(ROOT), tests=str(ROOT / "tests"))],
                         env=env, capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_bit_identical_for_one_and_two_threads():
    one, two = _run(THREADS, 1), _run(THREADS, 2)
    assert one["threads"] == 1 and two["threads"] == 2
    assert one["breaks"] and one["breaks"] == two["breaks"]
    assert one["hash"] == two["hash"]
    assert one["compiled"] == 1


def test_the_fracture_kernel_is_not_compiled_for_a_scene_without_break_strain():
    out = _run(UNBROKEN, 2)
    assert out["compiled"] == 0
    assert not any(n.startswith("fracture") for n in out["stages"])


# --------------------------------------------------------------------------- the bake
def slab_scene(frames: int = 16):
    """The brittle slab and the ridge as a scene (the slab's graph given, a subdivided box mesh
    around it), baked at 24 fps."""
    import trimesh

    from opd_core.scene import BodySpec, ColliderSpec, Scene

    box = trimesh.creation.box(extents=(0.6, 0.15, 0.1))
    v, f = trimesh.remesh.subdivide_to_size(box.vertices, box.faces, 0.04)
    v = np.asarray(v) + [0.0, 0.0, 0.475]
    r = ridge()
    body = BodySpec(name="slab", vertices=v, faces=np.asarray(f, dtype=np.int64),
                    material=Material(stiffness=0.5, break_strain=0.03), graph=slab())
    return Scene(solver=SETTINGS, bodies=(body,), ground=Ground(),
                 colliders=(ColliderSpec("ridge", r.vertices, r.faces),),
                 frame_start=1, frame_end=frames)


@pytest.fixture(scope="module")
def baked(tmp_path_factory):
    from opd_core.bake import bake

    out = tmp_path_factory.mktemp("fracture_bake")
    scene = slab_scene()
    return scene, out, bake(scene, out)


def test_bake_json_reports_the_pieces_and_the_frames_of_the_breaks(baked):
    from opd_core.bake import BAKE_JSON
    from opd_core.pc2 import read_pc2

    scene, out, result = baked
    report = json.loads((out / BAKE_JSON).read_text())
    (body,) = report["fracture"]
    assert body["name"] == "slab" and body["pieces"] >= 2
    assert sum(body["piece_particles"]) == 72 == len(slab().x)
    vertex_count = scene.bodies[0].vertices.shape[0]
    assert sum(body["piece_vertices"]) == vertex_count
    assert all(n > 0 for n in body["piece_vertices"][:2])
    frames = [b["frame"] for b in body["breaks"]]
    assert frames == sorted(frames) and 1 < frames[0] <= 16
    assert body["broken_edges"] == sum(b["edges"] for b in body["breaks"])
    # the mesh follows the pieces: the two halves' vertices end on either side of the ridge
    pc = read_pc2(result.pc2_paths["slab"]).positions[-1]
    assert pc[:, 0].min() < -0.2 and pc[:, 0].max() > 0.2
    assert np.all(np.isfinite(pc))


def test_a_bake_resumed_after_the_break_is_bit_identical(baked, tmp_path):
    from opd_core.bake import BAKE_JSON, PARTICLES_NPZ, bake, load_particles
    from opd_core.errors import BakeCancelled

    scene, ref, _ = baked
    first_break = json.loads((ref / BAKE_JSON).read_text())["fracture"][0]["breaks"][0]["frame"]
    frames = []
    with pytest.raises(BakeCancelled):
        bake(scene, tmp_path, checkpoint_every=2, progress=lambda d, *a: frames.append(d),
             cancel=lambda: len(frames) >= 14)
    result = bake(scene, tmp_path, checkpoint_every=2, resume=True)
    assert result.resumed_from is not None and result.resumed_from > first_break
    assert (tmp_path / "slab.pc2").read_bytes() == (ref / "slab.pc2").read_bytes()
    a, b = load_particles(tmp_path / PARTICLES_NPZ), load_particles(ref / PARTICLES_NPZ)
    np.testing.assert_array_equal(a["x"], b["x"])
    ours, theirs = (json.loads((d / BAKE_JSON).read_text())["fracture"] for d in (tmp_path, ref))
    assert ours == theirs


def test_the_example_scene_breaks_both_bodies(tmp_path):
    """examples/brittle_slab.toml: the slab cracks over the ridge into pieces on either side,
    the rigid stone breaks when it lands (after its 70 cm fall: 0.38 s)."""
    from opd_core.bake import bake
    from opd_core.scene import Scene

    scene = Scene.load(ROOT / "examples" / "brittle_slab.toml")
    scene = scene.with_overrides(frames=16)
    result = bake(scene, tmp_path)
    report = json.loads(result.bake_json.read_text())
    slab_, stone = report["fracture"]
    assert slab_["name"] == "slab" and slab_["pieces"] >= 2 and min(slab_["piece_vertices"]) > 100
    assert stone["name"] == "stone" and stone["pieces"] >= 2
    assert stone["break_frames"][0] == pytest.approx(scene.frame_start + 0.38 * scene.solver.fps, abs=2)


def test_toml_break_keys_are_read_and_bad_values_name_the_key(tmp_path):
    from opd_core.scene import Scene

    box = (ROOT / "examples" / "meshes" / "box.obj").as_posix()
    np.save(tmp_path / "w.npy", np.linspace(0.0, 1.0, 8))

    def load(extra: str):
        (tmp_path / "s.toml").write_text(f'[[body]]\nmesh = "{box}"\n{extra}\n')
        return Scene.load(tmp_path / "s.toml")

    body = load('break_strain = 0.1\nbreak_weights = "w.npy"').bodies[0]
    assert body.material.break_strain == 0.1
    assert np.array_equal(body.break_weights, np.linspace(0.0, 1.0, 8))
    assert load("break_weights = 0.5").bodies[0].break_weights == 0.5
    for extra, key in (("break_strain = -1", "break_strain"), ("break_weights = 1.5", "break_weights"),
                       ('break_weights = "missing.npy"', "break_weights"),
                       ("break_strain = 'x'", "break_strain")):
        with pytest.raises(InputError) as info:
            load(extra)
        assert key in str(info.value) and "s.toml" in str(info.value), str(info.value)


def test_a_frame_stopped_by_the_stability_guard_keeps_neither_its_state_nor_its_breaks():
    """StabilityError leaves the state as it was: the breaks of that frame are undone too. A
    particle made NaN right after a rebuild (in a substep before the frame's last) trips it."""
    from opd_core.errors import StabilityError

    model = Model.build([slab()], [Material(stiffness=0.5, break_strain=0.03)], SETTINGS,
                        ground=Ground(), colliders=[ridge()])
    sim = Simulator(model, SETTINGS)
    rebuild = sim._fracture

    def rebuild_then_fail(broken, state, frame, sub):
        rebuild(broken, state, frame, sub)
        if sub + 1 < SETTINGS.substeps:
            sim.work.x[0] = np.nan

    sim._fracture = rebuild_then_fail
    state = State.rest(model)
    for f in range(30):
        before, breaks, start_model = state.copy(), len(sim.breaks), sim.model
        try:
            sim.step(state, f)
        except StabilityError:
            break
    else:
        pytest.fail("the guard never stopped a frame")
    for name in ("x", "v", "q", "omega"):
        assert np.array_equal(getattr(state, name), getattr(before, name))
    assert len(sim.breaks) == breaks and sim.model is start_model
    assert sim.fracture_record()["breaks"] == sim.breaks


def test_a_plastic_slab_that_breaks_keeps_its_flowed_rest_shape_across_the_rebuild():
    """Plasticity and fracture together: a rebuild at a break carries the flowed rest shape (the
    plasticity stage's own state) into the new model, so the pieces keep the bend the slab took
    before it broke; and a plastic slab that breaks on the ridge reruns to the same bits."""
    material = Material(stiffness=0.5, break_strain=0.06, plastic_yield=0.01, plastic_creep=0.9,
                        plastic_max=0.5)
    runs = [run([slab()], [material], 30, ground=Ground(), colliders=[ridge()]) for _ in range(2)]
    sim, state = runs[0][0], runs[0][1]
    assert sim.model.body_count >= 2 and sim.breaks, sim.breaks
    names = sim.stage_names()
    assert any(n.startswith("plasticity") for n in names) and any(n.startswith("fracture") for n in names)
    assert float(np.abs(state.x_rest - slab().x).max()) > 0.005  # it flowed (m; 5 cm particles)
    assert np.array_equal(runs[1][1].x, state.x) and np.array_equal(runs[1][1].x_rest, state.x_rest)

    # a slab too tough to break on its own, bent over the ridge, then one edge cut by hand
    tough = Material(stiffness=0.5, break_strain=5.0, plastic_yield=0.01, plastic_creep=0.9,
                     plastic_max=0.5)
    sim, state, _, _ = run([slab()], [tough], 12, ground=Ground(), colliders=[ridge()])
    assert not sim.breaks
    plastic = next(st for st in sim.stages if st.name == "plasticity")
    before = sim.model.to_input_order(plastic.x_rest)
    assert float(np.abs(before - slab().x).max()) > 0.005
    edge = sim.model.inv_perm[sim.model.graphs[0].edges()[:1]]  # (1, 2), solver order
    sim._fracture(edge, state, 12, 0)
    plastic = next(st for st in sim.stages if st.name == "plasticity")
    assert np.array_equal(sim.model.to_input_order(plastic.x_rest), before)


def test_a_rebuilt_model_keeps_the_scenes_force_fields_ground_and_colliders():
    from opd_core.solver import ForceField

    wind = ForceField(kind="wind", direction=(1.0, 0.0, 0.0), strength=2.0)
    model = Model.build([slab()], [Material(stiffness=0.5, break_strain=0.06)], SETTINGS,
                        ground=Ground(), colliders=[ridge()], forces=[wind])
    rebuilt = model.without_edges(list(model.graphs))
    assert rebuilt.forces == model.forces and rebuilt.uses_forces
    assert rebuilt.ground == model.ground and len(rebuilt.colliders_in) == len(model.colliders_in) == 1
    assert Simulator(rebuilt, SETTINGS).stage_names() == Simulator(model, SETTINGS).stage_names()


def test_the_reports_stage_costs_keep_one_line_per_stage_while_a_body_breaks():
    """The quality report's cost lines (opd_core.report.stage_costs): a rebuild after each break
    relabels the fracture stage (its edge counts), and the costs still have one entry per stage."""
    from opd_core.report.grid import SolverSetting
    from opd_core.report.stage_costs import cost_line, measure_stage_costs

    costs = measure_stage_costs(slab_scene(16), SolverSetting(8, 1))
    names = list(costs["seconds_per_frame"])
    assert sum(n.startswith("fracture") for n in names) == 1, names
    assert len(names) == len(set(n.split("(")[0] for n in names)), names
    assert costs["frames"] == 15 and "fracture" in cost_line(costs)
    label = next(n for n in names if n.startswith("fracture"))
    assert label != f"fracture({slab().edge_count} soft edges, 0 rigid edges)", label  # it broke
