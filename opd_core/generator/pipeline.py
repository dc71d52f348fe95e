"""Mesh → ellipsoid graph: the steps in order.

1. Check the mesh; move it into a normalised frame (bounding-box corner at the origin, diagonal
   = 1) so that nothing below depends on the mesh's units or position.
2. Build the inside test (:mod:`.winding`), estimate the volume, find open-sheet faces
   (:mod:`.sheets`) and resolve the settings (:mod:`.settings`): spacing d and particle counts.
3. Sample the interior densely on a jittered grid (inside test cached per grid cell,
   :mod:`.inside`) and relax a centroidal Voronoi tessellation (:mod:`.sampling`); the same on
   the sheet faces' surface.
4. Fit an ellipsoid to each cell (:mod:`.ellipsoids`), order particles along a Morton curve;
   flatten the surface cells' ellipsoids onto the surface and give them its normal.
5. Edges that stay inside (:mod:`.edges`), bodies and warnings (:mod:`.bodies`), coverage
   (:mod:`.coverage`).
6. Back to metres; mass = density × ellipsoid volume.

A request coarser than the body (a ``max_radius`` about the mesh's size or larger, or
``num_candidate_centers`` = 1) skips steps 3–5 and makes the coarsest graph that fits instead
(:func:`_coarsest`): one particle for the whole solid (:mod:`.coarse`), whose mass is density ×
the mesh's volume, or, for a solid longer than 2 × ``max_radius``, the fewest particles that fit;
a ``max_radius`` request that became coarser gets a warning naming both radii and the fix.

Randomness comes from one ``numpy.random.Generator(seed)`` consumed in a fixed order; every
parallel step answers each point on its own. The same input gives bit-identical graphs, with
any thread count.
"""

from __future__ import annotations

import dataclasses
import time
import warnings
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from .. import __version__
from ..errors import InputError
from ..graph import ParticleGraph
from ..meshio import Mesh
from . import bodies, coarse, coverage, edges, ellipsoids, sampling, sheets
from .settings import (DEFAULT_CANDIDATES, DEFAULT_MAX_NEIGHBORS, MAX_RADIUS_PER_SPACING,
                       NEIGHBOR_DISTANCE_PER_RADIUS, GeneratorSettings, ResolvedSettings,
                       spacing_for_count)
from .inside import InsideGrid
from .winding import WindingField

#: Largest particle count the generator makes: the dense sampling holds 27 samples per
#: particle (about 1.5 kB per particle with labels and k-d trees): 500k need about 0.75 GB.
MAX_PARTICLES = 500_000
#: Distance from a sheet (in spacings) within which a point counts as part of the sheet.
SHEET_TOLERANCE = 0.5
#: A segment probe within this many spacings of an interior sample counts as inside: slits
#: and folds thinner than about a quarter of the spacing (Suzanne's layered ears) do not cut
#: a body apart, while gaps between fingers, legs or prongs still do.
GAP_TOLERANCE = 0.25
#: Surface points per spacing² of the closed surface for :func:`ellipsoids.tangent_to_surface`
#: (a surface cell owns about this many; enough that every face a cell touches has points).
TANGENT_POINTS_PER_AREA = 48


class GeneratorWarning(UserWarning):
    """Isolated particles or a solid split into several bodies (see graph.meta['warnings'])."""


def _normalise(mesh: Mesh) -> tuple[np.ndarray, np.ndarray, float]:
    lo, hi = mesh.bounds
    scale = float(np.linalg.norm(hi - lo))
    magnitude = float(np.max(np.abs(mesh.vertices)))
    if scale == 0.0 or scale <= 1e-12 * magnitude:
        raise InputError(
            f"mesh: all {mesh.vertices.shape[0]} vertices are at the same point "
            f"{mesh.vertices[0].tolist()}; give a mesh with some extent"
        )
    return (mesh.vertices - lo) / scale, lo, scale


def _resolve(settings: GeneratorSettings, volume: float, area_of, scale: float) -> ResolvedSettings | None:
    """Spacing and counts in the normalised frame; ``area_of(d)`` gives the sheet area at d.

    None when ``max_radius`` holds less than one particle of the mesh: the caller makes the
    coarsest graph instead (:func:`_coarsest`).
    """
    if settings.num_candidate_centers is None and settings.max_radius is not None:
        d = settings.max_radius / scale / MAX_RADIUS_PER_SPACING
        if not d**3 > 0.0:  # (so small that its cube is 0 in floating point)
            raise InputError(
                f"max_radius = {settings.max_radius:g} m would make more than {MAX_PARTICLES} "
                f"particles; give a larger max_radius"
            )
        area = area_of(d)
        n_total = volume / d**3 + area / d**2
        if n_total < 1.0:
            # (below one particle the rounding below gives a graph of the wrong scale: a bunny at
            # 0.57 particles became one sheet particle of its hole's rim, 3e-10 m wide)
            return None
        if n_total > MAX_PARTICLES:
            raise InputError(
                f"max_radius = {settings.max_radius:g} m would make about {n_total:.3g} particles, "
                f"more than {MAX_PARTICLES}; give a larger max_radius"
            )
    else:
        n_total = float(settings.num_candidate_centers or DEFAULT_CANDIDATES)
        if n_total > MAX_PARTICLES:
            raise InputError(
                f"num_candidate_centers = {int(n_total)} is more than {MAX_PARTICLES}; give fewer"
            )
        d0 = spacing_for_count(volume, 0.0, n_total) if volume > 0 else None
        area = area_of(d0)
        d = spacing_for_count(volume, area, n_total)
    n_sheet = int(round(area / d**2)) if area > 0 else 0
    n_volume = int(round(volume / d**3)) if volume > 0 else 0
    if n_volume + n_sheet == 0:
        n_volume, n_sheet = (1, 0) if volume > 0 else (0, 1)
    max_radius = settings.max_radius / scale if settings.max_radius is not None else MAX_RADIUS_PER_SPACING * d
    if settings.max_distance_neighbors is not None:
        max_dist = settings.max_distance_neighbors / scale
    else:
        max_dist = NEIGHBOR_DISTANCE_PER_RADIUS * MAX_RADIUS_PER_SPACING * d
    return ResolvedSettings(
        spacing=d, max_radius=max_radius, max_distance_neighbors=max_dist,
        max_num_neighbors=settings.max_num_neighbors or DEFAULT_MAX_NEIGHBORS,
        n_volume=n_volume, n_sheet=n_sheet, seed=settings.seed, density=settings.density,
    )


@dataclasses.dataclass
class _Samples:
    """The solid as point sets (normalised frame) and the inside test the edges use."""

    grid: InsideGrid
    dense: sampling.InteriorSamples | None
    sheet: np.ndarray
    spacing: float
    _trees: dict = dataclasses.field(default_factory=dict)

    def tree(self, which: str) -> cKDTree:
        if which not in self._trees:
            pts = self.dense.points if which == "dense" else self.sheet
            self._trees[which] = cKDTree(pts)
        return self._trees[which]

    @property
    def has_dense(self) -> bool:
        return self.dense is not None and self.dense.points.shape[0] > 0

    def in_solid(self, p: np.ndarray) -> np.ndarray:
        """(P,) bool: inside the mesh, in a slit thinner than the sampling, or on a sheet."""
        ok = self.grid.inside(p)
        for which, radius, present in (("dense", GAP_TOLERANCE * self.spacing, self.has_dense),
                                       ("sheet", SHEET_TOLERANCE * self.spacing, self.sheet.shape[0] > 0)):
            if present and not ok.all():
                miss = np.flatnonzero(~ok)
                ok[miss] = self.tree(which).query(p[miss], distance_upper_bound=radius, workers=-1)[0] <= radius
        return ok


def _sample(field: WindingField, v: np.ndarray, f: np.ndarray, sheet_mask: np.ndarray,
            res: ResolvedSettings, rng: np.random.Generator) -> tuple[_Samples, ResolvedSettings]:
    """Dense interior samples and sheet-surface samples; the sheet budget follows what is kept."""
    d = res.spacing
    lo, hi = v[np.unique(f)].min(axis=0), v[np.unique(f)].max(axis=0)
    grid = InsideGrid(field, lo, hi, d)
    dense = None
    if res.n_volume > 0:
        dense_spacing = d / round(sampling.SAMPLES_PER_PARTICLE ** (1 / 3))
        dense = sampling.jittered_interior(grid.inside, lo, hi, dense_spacing, rng)
        if dense.points.shape[0] == 0 and res.n_sheet == 0:
            # a volume too thin for the dense grid: the whole surface becomes one layer of cells
            dense, sheet_mask = None, np.ones(f.shape[0], bool)
            res = dataclasses.replace(res, n_volume=0, n_sheet=res.n_volume)
    sheet_pts = np.zeros((0, 3))
    if res.n_sheet > 0 and sheet_mask.any():
        count = sampling.SURFACE_SAMPLES_PER_PARTICLE * res.n_sheet
        sheet_pts, _ = sampling.surface_samples(v, f[sheet_mask], count, rng)
    out = _Samples(grid, dense, sheet_pts, d)
    if out.has_dense and sheet_pts.shape[0]:
        tol = SHEET_TOLERANCE * d
        crowd = out.tree("dense").query_ball_point(sheet_pts, tol, return_length=True, workers=-1)
        free = sheets.free_sheet_samples(crowd, tol, dense.spacing)
        n_sheet = int(round(res.n_sheet * free.mean()))
        res = dataclasses.replace(res, n_sheet=n_sheet)
        sheet_pts = sheet_pts[free] if n_sheet > 0 else sheet_pts[:0]
        if sheet_pts.shape[0]:
            # the dense samples within a thin part that became a sheet go: one layer, not two
            far = cKDTree(sheet_pts).query(dense.points, distance_upper_bound=tol, workers=-1)[0] > tol
            dense = sampling.InteriorSamples(dense.points[far], dense.cells[far], dense.shape, dense.spacing)
        out = _Samples(grid, dense, sheet_pts, d)
    return out, res


def _place(samples: _Samples, res: ResolvedSettings, rng: np.random.Generator):
    """Particle centres, radii, rotations, kind (volume or sheet) and solid label."""
    parts = []  # (centres, covariances, is_volume, solid)
    if samples.has_dense:
        dense = samples.dense
        cx, lab = sampling.lloyd_cvt(dense.points, res.n_volume, rng)
        cov, _ = ellipsoids.cell_covariances(dense.points, lab, cx, 0.0)
        solid = bodies.grid_solids(dense.cells, dense.shape)[np.unique(lab, return_index=True)[1]]
        parts.append((cx, cov, np.ones(cx.shape[0], bool), solid))
    if samples.sheet.shape[0]:
        cx, lab = sampling.lloyd_cvt(samples.sheet, max(res.n_sheet, 1), rng)
        cov, _ = ellipsoids.cell_covariances(samples.sheet, lab, cx, 0.0)
        parts.append((cx, cov, np.zeros(cx.shape[0], bool), np.full(cx.shape[0], -1, np.int64)))
    if not parts:
        raise InputError(
            "mesh: no particle could be placed (no inside volume and no open surface found); "
            "check that the mesh has faces with area"
        )
    x, cov, is_volume, solid = (np.concatenate(a) for a in zip(*parts))
    radii = np.empty((x.shape[0], 3))
    rot = np.empty((x.shape[0], 3, 3))
    for kind in (True, False):
        sel = is_volume == kind
        if sel.any():
            radii[sel], rot[sel] = ellipsoids.fit_ellipsoids(cov[sel], res.max_radius, sheet=not kind)
    order = sampling.morton_order(x, bits=10)
    return x[order], radii[order], rot[order], is_volume[order], solid[order]


def _tangent(x, radii, rot, is_volume, v, f, res: ResolvedSettings, seed: int):
    """Volume particles' ellipsoids flattened onto the closed surface ``f`` (see
    :func:`ellipsoids.tangent_to_surface`) and the surface cells' face normals (N, 3), zero
    elsewhere (:func:`ellipsoids.face_normals`). The surface points come from their own
    seeded generator, so the sampling before is the same with or without this step."""
    vp = np.flatnonzero(is_volume)
    normal = np.zeros((x.shape[0], 3))
    if vp.size == 0 or f.shape[0] == 0:
        return x, radii, rot, normal, np.zeros((0, 3))
    area, face_normal = sheets.face_areas_normals(v, f)
    count = int(min(TANGENT_POINTS_PER_AREA * area.sum() / res.spacing**2, 64 * vp.size)) + 1
    points, face = sampling.surface_samples(v, f, count, np.random.default_rng([seed, 11]))
    owner = cKDTree(x[vp]).query(points, workers=-1)[1]
    normal[vp] = ellipsoids.face_normals(x[vp], points, face_normal[face], owner)
    x, radii, rot = x.copy(), radii.copy(), rot.copy()
    x[vp], radii[vp], rot[vp] = ellipsoids.tangent_to_surface(x[vp], radii[vp], rot[vp], points,
                                                              face_normal[face], owner, res.max_radius)
    return x, radii, rot, normal, points


def _connect(x, is_volume, res: ResolvedSettings, samples: _Samples):
    """Edges; sheet particles left without a neighbour beside a volume are dropped.

    Returns nbr_ptr, nbr_idx, keep (N,) bool of the particles that stay, edge statistics.
    """
    nbr_ptr, nbr_idx, stats = edges.build_edges(x, res.max_distance_neighbors, res.max_num_neighbors,
                                                samples.in_solid)
    keep = np.ones(x.shape[0], bool)
    if is_volume.any():
        # a sheet cell without neighbours beside a volume is a sliver of the classification (a
        # hole's rim, an ear's edge), not a part of its own. It has no edges, so the others'
        # edges stay as they are, renumbered.
        keep = is_volume | (np.diff(nbr_ptr) > 0)
        nbr_idx = (np.cumsum(keep) - 1)[nbr_idx]
        nbr_ptr = np.concatenate([[0], nbr_ptr[1:][keep]])
    stats["dropped_sheet_particles"] = int((~keep).sum())
    return nbr_ptr, nbr_idx, keep, stats


#: The whole-solid particle fits within ``max_radius`` if it needs at most this much more (its
#: ends are then clamped off): a radius typed as a bar's half-length should not split the bar.
FIT_TOLERANCE = 0.05
#: A ``max_radius`` request that resolves to fewer particles than this is checked against the
#: whole-solid particle (0.1–0.2 s): so few are placed poorly by the per-particle pipeline (a
#: bunny at 2 particles, one of them a sheet, covered 29 % of it), so when the body fits in one
#: particle of the requested size, that one is the graph. Requests of more particles are never
#: checked, and their graphs stay what they were.
COARSE_COUNT = 8


def _coarsest(settings: GeneratorSettings, sample: sampling.InteriorSamples | None,
              hull_points: np.ndarray, volume: float, area_of, scale: float,
              res: ResolvedSettings | None):
    """The coarsest graph, where the request asks for it.

    That is ``num_candidate_centers`` = 1, or a ``max_radius`` that resolved (``res``) to less
    than one particle (None), to one, or to fewer than :data:`COARSE_COUNT` while the whole
    body fits in one particle of that radius.

    Returns
    -------
    single : tuple or None
        (x, radii, rot) of the one whole-solid particle (:mod:`.coarse`), when it is the graph.
    resolved : ResolvedSettings
        The settings used: the single particle's, or the per-particle pipeline's (an open
        surface gets one sheet particle, whose rule is the same at any count; a solid longer
        than 2 × ``max_radius`` is split along its length into the fewest particles that fit).
    coarser : bool
        The graph is coarser than ``max_radius`` asked for (the caller warns).
    """
    one_asked = settings.num_candidate_centers == 1
    below_one = res is None or res.n_volume + res.n_sheet <= 1
    clamp = settings.max_radius / scale if settings.max_radius is not None else coarse.UNCLAMPED
    if sample is None:
        if one_asked or below_one:
            return None, _resolve(dataclasses.replace(settings, num_candidate_centers=1), volume,
                                  area_of, scale), not one_asked
        return None, res, False
    x, radii, rot = coarse.whole_solid_particle(sample, hull_points, coarse.UNCLAMPED)
    fits = radii.max() <= (1.0 + FIT_TOLERANCE) * clamp
    if not (fits or one_asked):
        if not below_one:
            return None, res, False
        count = int(np.ceil(radii.max() / clamp))
        # edges as long as a max_radius request's (the seed's ratio to max_radius): the count's
        # own spacing follows the volume, and left a 1 m bar's 3 particles without edges
        reach = settings.max_distance_neighbors or NEIGHBOR_DISTANCE_PER_RADIUS * settings.max_radius
        return None, _resolve(dataclasses.replace(settings, num_candidate_centers=count,
                                                  max_distance_neighbors=reach), volume, area_of, scale), True
    radii = np.minimum(radii, clamp)
    radii = np.maximum(radii, ellipsoids.MIN_AXIS_RATIO * radii[:, :1])
    used = float(radii.max())
    max_dist = (settings.max_distance_neighbors / scale if settings.max_distance_neighbors is not None
                else NEIGHBOR_DISTANCE_PER_RADIUS * used)
    return (x, radii, rot), ResolvedSettings(
        spacing=volume ** (1 / 3), max_radius=used, max_distance_neighbors=max_dist,
        max_num_neighbors=settings.max_num_neighbors or DEFAULT_MAX_NEIGHBORS,
        n_volume=1, n_sheet=0, seed=settings.seed, density=settings.density,
    ), not one_asked


def _coarse_warning(requested: float, size: float, count: int, used: float, finer: float | None) -> str:
    """The warning of a graph made coarser than asked: requested and used radius, and the fix
    (``finer``: a radius that gives more particles, None if no single radius is sure to)."""
    made = "1 particle" if count == 1 else f"{count} particles"
    fix = (f"give max_radius <= {finer:.3g} m for more particles" if finer is not None
           else "give num_candidate_centers for more particles")
    return (
        f"max_radius = {requested:g} m is about this mesh's size or larger ({size:.3g} m across), "
        f"so the graph is the coarsest that fits: {made}, max_radius {used:.3g} m; {fix}, or "
        f"leave it unset to derive it from the mesh size"
    )


def generate_graph(vertices: Any, faces: Any, settings: GeneratorSettings | None = None) -> ParticleGraph:
    """Fill a mesh with oriented particles and connect them.

    Parameters
    ----------
    vertices : array_like (V, 3)
        Positions, metres.
    faces : array_like (F, 3) or polygons
        Triangles (quads and n-gons are triangulated). Soups, holes, duplicate vertices,
        zero-area faces, inverted normals and non-manifold edges are fine.
    settings : GeneratorSettings, optional
        Unset values are derived from the mesh size.

    Returns
    -------
    ParticleGraph
        ``meta`` holds ``settings`` (given), ``resolved`` (used, metres), ``stats`` (counts,
        ``coverage``, ``coverage_interior``, ``outside``, ``seconds``), ``warnings`` and
        ``version``. ``normal`` holds the surface cells' face normals. A ``max_radius`` about
        the mesh's size or larger gives the coarsest graph that fits (down to one particle)
        and a warning, not an error.

    Raises
    ------
    InputError
        Unusable mesh or settings; the message names the input, the value and the fix.
    """
    t0 = time.perf_counter()
    settings = settings or GeneratorSettings()
    if not isinstance(settings, GeneratorSettings):
        raise InputError(f"settings = {settings!r} is not a GeneratorSettings; build one with GeneratorSettings(...)")
    mesh = vertices if isinstance(vertices, Mesh) and faces is None else Mesh.from_arrays(vertices, faces)
    v, origin, scale = _normalise(mesh)
    area, _ = sheets.face_areas_normals(v, mesh.faces)
    f = mesh.faces[area > 1e-14]
    if f.shape[0] == 0:
        raise InputError(
            f"mesh: all {mesh.faces.shape[0]} faces have zero area (their vertices are collinear); "
            f"give a mesh with a surface"
        )
    face_area = area[area > 1e-14]
    rng = np.random.default_rng(settings.seed)
    field = WindingField(v, f)
    used = v[np.unique(f)]
    solid_sample = sampling.volume_sample(field, used.min(axis=0), used.max(axis=0), rng)
    volume = solid_sample.volume if solid_sample is not None else 0.0
    sheet_mask = np.ones(f.shape[0], bool)

    def area_of(d: float | None) -> float:
        nonlocal sheet_mask
        if volume > 0.0 and d is not None:
            sheet_mask = sheets.classify_sheet_faces(field, v, f, d)
        return float(face_area[sheet_mask].sum())

    res = _resolve(settings, volume, area_of, scale)
    single, too_coarse = None, False
    radius_asked = settings.num_candidate_centers is None and settings.max_radius is not None
    if settings.num_candidate_centers == 1 or (radius_asked and (res is None or res.n_volume + res.n_sheet < COARSE_COUNT)):
        single, res, too_coarse = _coarsest(settings, solid_sample, used, volume, area_of, scale, res)
    if single is not None:
        x, radii, rot = single
        is_volume, solid = np.ones(1, bool), np.zeros(1, np.int64)
        normal = np.zeros((1, 3))  # (the hull's planes are not the mesh's faces)
        nbr_ptr, nbr_idx, edge_stats = edges.build_edges(x, res.max_distance_neighbors,
                                                         res.max_num_neighbors, field.inside)
        edge_stats["dropped_sheet_particles"] = 0
        solid_pts, inside, surface = solid_sample.points, field.inside, None
    else:
        samples, res = _sample(field, v, f, sheet_mask, res, rng)
        x, radii, rot, is_volume, solid = _place(samples, res, rng)
        closed = f[~sheet_mask] if res.n_volume > 0 else f[:0]
        x, radii, rot, normal, surface = _tangent(x, radii, rot, is_volume, v, closed, res, settings.seed)
        nbr_ptr, nbr_idx, keep, edge_stats = _connect(x, is_volume, res, samples)
        x, radii, rot, is_volume, solid = x[keep], radii[keep], rot[keep], is_volume[keep], solid[keep]
        normal = normal[keep]
        solid_pts = np.concatenate([samples.dense.points, samples.sheet]) if samples.has_dense else samples.sheet
        inside = samples.grid.inside
    body = bodies.graph_components(nbr_ptr, nbr_idx)
    x_world = x * scale + origin
    warn = bodies.component_warnings(x_world, body, np.diff(nbr_ptr), solid)
    cover = coverage.coverage_stats(solid_pts, x, rot, radii, is_volume, inside, settings.seed,
                                    surface, 0.5 * res.spacing)

    radii_world = radii * scale
    if single is not None:
        # the whole solid's mass (see .coarse: one ellipsoid inside the hull holds about half of it)
        mass = np.array([settings.density * volume * scale**3])
    else:
        mass = settings.density * ellipsoids.ellipsoid_volumes(radii_world)
    if too_coarse:
        used_radius = float(radii_world.max())
        if single is not None:
            # (1 % under the largest radius at which the solid still fits in one particle)
            finer = 0.99 * used_radius / (1.0 + FIT_TOLERANCE)
        elif volume == 0.0:
            # an open surface: the radius whose spacing d holds two sheet particles, A/d² = 2
            finer = 0.99 * MAX_RADIUS_PER_SPACING * scale * (float(face_area.sum()) / 2) ** 0.5
        else:
            finer = None  # (a split solid: below it the count follows the volume again)
        warn.insert(0, _coarse_warning(settings.max_radius, scale, x.shape[0], used_radius, finer))
    deg = np.diff(nbr_ptr)
    stats = {
        "particles": int(x.shape[0]),
        "sheet_particles": int((~is_volume).sum()),
        "edges": int(nbr_idx.shape[0] // 2),
        "degree_min": int(deg.min()),
        "degree_max": int(deg.max()),
        "degree_mean": float(deg.mean()),
        "components": int(body.max()) + 1,
        "coverage": cover["coverage"],
        "coverage_interior": cover["coverage_interior"],
        "outside": cover["outside"],
        "mesh_volume": float(volume * scale**3),
        "sheet_area": float(face_area[sheet_mask].sum() * scale**2) if res.n_sheet else 0.0,
        "total_mass": float(mass.sum()),
        **edge_stats,
    }
    resolved = {
        "spacing": res.spacing * scale,
        "max_radius": res.max_radius * scale,
        "max_distance_neighbors": res.max_distance_neighbors * scale,
        "max_num_neighbors": res.max_num_neighbors,
        "num_candidate_centers": res.n_volume + res.n_sheet,
        "seed": res.seed,
        "density": res.density,
    }
    stats["seconds"] = time.perf_counter() - t0
    meta = {
        "generator": "opd_core.generator",
        "version": __version__,
        "settings": settings.to_dict(),
        "resolved": resolved,
        "stats": stats,
        "warnings": warn,
    }
    graph = ParticleGraph(
        x=x_world, q=ellipsoids.matrices_to_quaternions(rot), radii=radii_world, m=mass,
        nbr_ptr=nbr_ptr, nbr_idx=nbr_idx, body=body, meta=meta, normal=normal,
    )
    for message in warn:
        warnings.warn(message, GeneratorWarning, stacklevel=2)
    return graph
