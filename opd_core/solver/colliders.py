"""Static triangle-mesh colliders: the ground contact generalised to one plane per particle.

:class:`Collider` is a world-space triangle mesh with Coulomb friction. :meth:`Model.build`
concatenates the triangles of all colliders and bins them, once, into a uniform grid hashed like
the particle grid (:func:`build_triangle_grid`); the cell is twice the widest particle's bounding
radius (grown if a mesh is huge compared with the particles), so nothing is an absolute length.

Each substep, :func:`collider_planes` gives every particle (gather: it writes only its own row)
the closest point c on the triangles in the cells within its bounding radius plus its motion of
the substep, |p − x|, around its start position x. When |x − c| is within that reach, the
particle gets the contact plane n = normalize(x − c) — the face normal where x lies on or behind
the face, so a closed mesh pushes a particle that got inside back out through its nearest face —
at height n·c. The iterations then run the ground's math on that plane
(:func:`collider_contacts`, :func:`collider_friction`: ellipsoid support distance
√(nᵀ R D² Rᵀ n), push-out, Coulomb friction with the collider's friction averaged with the
material's) and the velocity pass does the ground's restitution (:func:`collider_restitution`;
colliders have no bounce of their own, so e is half the material's). The plane is fixed at x
for the substep, so, as with the ground, the centre cannot cross the surface within a substep at
any speed (speculative contact). A particle touches one collider face at a time (its nearest).
"""

from __future__ import annotations

import math
from collections import namedtuple
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np

from ..errors import InputError
from ..jit import kernel, parallel_kernel, prange
from .contacts import plane_friction, plane_push, plane_restitution
from .records import PlaneTable

#: Cell-triangle entries above which the triangle grid's cell is doubled (memory bound).
MAX_GRID_ENTRIES = 1 << 22

TriangleGrid = namedtuple("TriangleGrid", "tris normals mu_s mu_k inv_cell mask starts entries open")
TriangleGrid.__doc__ = """The colliders' triangles binned in a hashed uniform grid: corners (T, 9),
unit normals (T, 3), friction (T,) and (T,), 1 / cell size, table mask, bucket starts, the
triangle of each entry (:func:`build_triangle_grid`) and whether each triangle belongs to an
open mesh (T,) (a sheet: it has no inside, both its sides push out)."""


@dataclass(frozen=True, eq=False)
class Collider:
    """A world-space triangle mesh: ``vertices`` (V, 3), ``faces`` (F, 3) indices; still, or
    moving with ``motion(t)`` → (V, 3) world vertices at simulated time t (s): keyframed,
    parented or deforming, every triangle on its own (``vertices`` are then those at t = 0)."""

    vertices: Any
    faces: Any
    static_friction: float = 0.5
    dynamic_friction: float = 0.4
    motion: Callable[[float], Any] | None = None

    def __post_init__(self) -> None:
        try:
            v = np.array(self.vertices, dtype=np.float64)
            f = np.array(self.faces)
        except (TypeError, ValueError) as exc:
            raise InputError(f"Collider: vertices/faces are not numeric arrays ({exc})") from None
        if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] < 3:
            raise InputError(f"Collider: vertices must be a (V, 3) array with V >= 3, got shape {v.shape}")
        if not np.all(np.isfinite(v)):
            raise InputError("Collider: vertices contain NaN or Inf")
        if f.ndim != 2 or f.shape[1] != 3 or f.shape[0] < 1:
            raise InputError(f"Collider: faces must be a (F, 3) index array with F >= 1, got shape {f.shape}")
        if f.dtype.kind not in "iu":
            if f.dtype.kind == "f" and np.all(f == np.round(f)):
                f = f.astype(np.int64)
            else:
                raise InputError("Collider: faces must be integer vertex indices")
        f = f.astype(np.int64)
        if f.min() < 0 or f.max() >= v.shape[0]:
            raise InputError(f"Collider: face index outside 0..{v.shape[0] - 1}")
        for name in ("static_friction", "dynamic_friction"):
            val = getattr(self, name)
            try:
                val = float(val)
            except (TypeError, ValueError):
                raise InputError(f"Collider: {name} must be a number, got {val!r}") from None
            if not (math.isfinite(val) and val >= 0.0):
                raise InputError(f"Collider: {name} must be finite and >= 0, got {val!r}")
            object.__setattr__(self, name, val)
        v.setflags(write=False)
        f.setflags(write=False)
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", f)


def as_collider(c: Any, k: int) -> Collider:
    """A :class:`Collider` from one (a ColliderSpec is moved to world space by its matrix)."""
    if isinstance(c, Collider):
        return c
    if not (hasattr(c, "vertices") and hasattr(c, "faces")):
        raise InputError(f"Model.build: collider {k} is a {type(c).__name__}, not a Collider")
    v = np.asarray(c.vertices, dtype=np.float64)
    mw = getattr(c, "matrix_world", None)
    if mw is not None:
        mw = np.asarray(mw, dtype=np.float64)
        if mw.shape == (4, 4) and not np.array_equal(mw, np.eye(4)) and v.ndim == 2 and v.shape[1] == 3:
            v = v @ mw[:3, :3].T + mw[:3, 3]
    motion = getattr(c, "motion", None)
    if motion is not None and not callable(motion):
        raise InputError(f"Model.build: collider {k}'s motion must be a function of time")
    return Collider(v, c.faces, getattr(c, "static_friction", 0.5), getattr(c, "dynamic_friction", 0.4),
                    motion)


def _hash_np(c: np.ndarray, mask: int) -> np.ndarray:
    with np.errstate(over="ignore"):
        h = (c[:, 0] * 73856093) ^ (c[:, 1] * 19349663) ^ (c[:, 2] * 83492791)
    return h & mask


def triangle_corners(colliders: Sequence[Collider], vertices: Sequence[Any] | None = None) -> np.ndarray:
    """(T, 9) corners of all the colliders' triangles, of their ``vertices`` or of the given
    per-collider vertex arrays."""
    verts = [c.vertices for c in colliders] if vertices is None else vertices
    return np.concatenate([np.asarray(v, dtype=np.float64)[c.faces].reshape(-1, 9)
                           for c, v in zip(colliders, verts)])


def is_closed(faces: np.ndarray) -> bool:
    """Whether a triangle mesh is closed: every edge is shared by exactly two faces."""
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    return bool(np.all(counts == 2))


def triangle_normals(tris: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """(T, 3) unit normals of (T, 9) triangles (0 for degenerate ones)."""
    a, b, cc = tris[:, 0:3], tris[:, 3:6], tris[:, 6:9]
    nrm = np.cross(b - a, cc - a)
    length = np.linalg.norm(nrm, axis=1)
    nrm = np.where(length[:, None] > 0, nrm / np.where(length > 0, length, 1.0)[:, None], 0.0)
    if out is None:
        return nrm
    out[:] = nrm
    return out


def build_triangle_grid(colliders: Sequence[Collider], bound: float,
                        tris: np.ndarray | None = None, swept_to: np.ndarray | None = None,
                        cell: float | None = None) -> TriangleGrid:
    """The :class:`TriangleGrid` of the colliders' triangles (or of ``tris`` (T, 9)), cells of
    twice ``bound`` (or ``cell``); with ``swept_to`` (T, 9) every triangle is binned over the
    box of both positions (a moving collider over a frame)."""
    if tris is None:
        tris = triangle_corners(colliders)
    mu_s = np.concatenate([np.full(c.faces.shape[0], c.static_friction) for c in colliders])
    mu_k = np.concatenate([np.full(c.faces.shape[0], c.dynamic_friction) for c in colliders])
    open_ = np.concatenate([np.full(c.faces.shape[0], not is_closed(c.faces)) for c in colliders])
    a, b, cc = tris[:, 0:3], tris[:, 3:6], tris[:, 6:9]
    nrm = triangle_normals(tris)
    lo = np.minimum(np.minimum(a, b), cc)
    hi = np.maximum(np.maximum(a, b), cc)
    if swept_to is not None:
        a, b, cc = swept_to[:, 0:3], swept_to[:, 3:6], swept_to[:, 6:9]
        lo = np.minimum(lo, np.minimum(np.minimum(a, b), cc))
        hi = np.maximum(hi, np.maximum(np.maximum(a, b), cc))
    if cell is None:
        cell = 2.0 * bound
    if not cell > 0.0:
        cell = float(np.max(hi - lo)) or 1.0
    while True:
        clo = np.floor(lo / cell).astype(np.int64)
        chi = np.floor(hi / cell).astype(np.int64)
        ext = chi - clo + 1
        cnt = ext.prod(axis=1)
        total = int(cnt.sum())
        if total <= max(MAX_GRID_ENTRIES, 8 * tris.shape[0]):
            break
        cell *= 2.0
    tri_id = np.repeat(np.arange(tris.shape[0], dtype=np.int64), cnt)
    first = np.concatenate([[0], np.cumsum(cnt)[:-1]])
    local = np.arange(total, dtype=np.int64) - np.repeat(first, cnt)
    e = ext[tri_id]
    cells = clo[tri_id] + np.stack([local % e[:, 0], (local // e[:, 0]) % e[:, 1],
                                    local // (e[:, 0] * e[:, 1])], axis=1)
    table = 1 << max(4, int(math.ceil(math.log2(2 * total))))
    mask = table - 1
    keys = _hash_np(cells, mask)
    order = np.argsort(keys, kind="stable")
    starts = np.zeros(table + 1, dtype=np.int64)
    np.cumsum(np.bincount(keys, minlength=table), out=starts[1:])
    return TriangleGrid(np.ascontiguousarray(tris), np.ascontiguousarray(nrm), mu_s, mu_k,
                        1.0 / cell, mask, starts, np.ascontiguousarray(tri_id[order]), open_)


@kernel
def closest_on_triangle(px, py, pz, t, k):
    """Closest point to p on triangle k of t (T, 9) (Ericson, Real-Time Collision Detection 5.1.5)."""
    ax, ay, az = t[k, 0], t[k, 1], t[k, 2]
    abx, aby, abz = t[k, 3] - ax, t[k, 4] - ay, t[k, 5] - az
    acx, acy, acz = t[k, 6] - ax, t[k, 7] - ay, t[k, 8] - az
    apx, apy, apz = px - ax, py - ay, pz - az
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0.0 and d2 <= 0.0:
        return ax, ay, az
    bpx, bpy, bpz = px - t[k, 3], py - t[k, 4], pz - t[k, 5]
    d3 = abx * bpx + aby * bpy + abz * bpz
    d4 = acx * bpx + acy * bpy + acz * bpz
    if d3 >= 0.0 and d4 <= d3:
        return t[k, 3], t[k, 4], t[k, 5]
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        w = d1 / (d1 - d3)
        return ax + w * abx, ay + w * aby, az + w * abz
    cpx, cpy, cpz = px - t[k, 6], py - t[k, 7], pz - t[k, 8]
    d5 = abx * cpx + aby * cpy + abz * cpz
    d6 = acx * cpx + acy * cpy + acz * cpz
    if d6 >= 0.0 and d5 <= d6:
        return t[k, 6], t[k, 7], t[k, 8]
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        w = d2 / (d2 - d6)
        return ax + w * acx, ay + w * acy, az + w * acz
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        return (t[k, 3] + w * (t[k, 6] - t[k, 3]), t[k, 4] + w * (t[k, 7] - t[k, 4]),
                t[k, 5] + w * (t[k, 8] - t[k, 5]))
    den = va + vb + vc
    if not den > 0.0:  # degenerate triangle: its first vertex
        return ax, ay, az
    v = vb / den
    w = vc / den
    return ax + abx * v + acx * w, ay + aby * v + acy * w, az + abz * v + acz * w


@kernel
def _tcell(coordinate, inv_cell):
    c = coordinate * inv_cell
    if not (abs(c) < 1.0e15):
        return 0
    return int(math.floor(c))


@kernel
def nearest_triangle(px, py, pz, reach, grid):
    """(k, c): the triangle of ``grid`` nearest to p within ``reach`` and its closest point c
    (k = −1 if none); ties go to the lower index, so the result does not depend on the order
    of the grid's entries."""
    tris = grid.tris
    inv_cell = grid.inv_cell
    mask = grid.mask
    starts = grid.starts
    entries = grid.entries
    lo0, hi0 = _tcell(px - reach, inv_cell), _tcell(px + reach, inv_cell)
    lo1, hi1 = _tcell(py - reach, inv_cell), _tcell(py + reach, inv_cell)
    lo2, hi2 = _tcell(pz - reach, inv_cell), _tcell(pz + reach, inv_cell)
    best = reach * reach
    found = -1
    bx, by, bz = 0.0, 0.0, 0.0
    for c0 in range(lo0, hi0 + 1):
        for c1 in range(lo1, hi1 + 1):
            for c2 in range(lo2, hi2 + 1):
                key = ((c0 * 73856093) ^ (c1 * 19349663) ^ (c2 * 83492791)) & mask
                for e in range(starts[key], starts[key + 1]):
                    k = entries[e]
                    cx, cy, cz = closest_on_triangle(px, py, pz, tris, k)
                    d2 = (px - cx) ** 2 + (py - cy) ** 2 + (pz - cz) ** 2
                    if d2 < best or (d2 == best and found >= 0 and k < found):
                        best = d2
                        found = k
                        bx, by, bz = cx, cy, cz
    return found, bx, by, bz


@kernel
def _point_on_moved(t, t1, k, cx, cy, cz):
    """The point of triangle k of ``t1`` (T, 9) with the barycentric coordinates that the point
    c has on triangle k of ``t``: where a point of a moving triangle went."""
    ax, ay, az = t[k, 0], t[k, 1], t[k, 2]
    e0x, e0y, e0z = t[k, 3] - ax, t[k, 4] - ay, t[k, 5] - az
    e1x, e1y, e1z = t[k, 6] - ax, t[k, 7] - ay, t[k, 8] - az
    qx, qy, qz = cx - ax, cy - ay, cz - az
    d00 = e0x * e0x + e0y * e0y + e0z * e0z
    d01 = e0x * e1x + e0y * e1y + e0z * e1z
    d11 = e1x * e1x + e1y * e1y + e1z * e1z
    d20 = qx * e0x + qy * e0y + qz * e0z
    d21 = qx * e1x + qy * e1y + qz * e1z
    den = d00 * d11 - d01 * d01
    if not den > 0.0:  # degenerate: moves with its first corner
        return (cx + t1[k, 0] - ax, cy + t1[k, 1] - ay, cz + t1[k, 2] - az)
    v = (d11 * d20 - d01 * d21) / den
    w = (d00 * d21 - d01 * d20) / den
    u = 1.0 - v - w
    return (u * t1[k, 0] + v * t1[k, 3] + w * t1[k, 6],
            u * t1[k, 1] + v * t1[k, 4] + w * t1[k, 7],
            u * t1[k, 2] + v * t1[k, 5] + w * t1[k, 8])


@parallel_kernel
def collider_planes(x, p, inv_m, bound, margin, grid, tris_end, planes):
    """Contact plane of each particle into ``planes``: ``plane[i]`` = (nx, ny, nz, height),
    height NaN if none; ``mu[i]`` = (static, dynamic) friction of the collider touched;
    ``motion[i]`` the touched point's displacement over the substep.

    ``grid.tris`` are the triangles at the substep's start, ``tris_end`` (T, 9) at its end for
    moving colliders (zero rows: all still). The nearest point is found at the start (within
    the reach plus ``margin``, which for moving colliders includes their largest motion of the
    substep); the plane keeps its normal and passes through where that point is at the end, so
    a collider that moves into a particle pushes it out of where the collider will be, however
    fast (a thin one cannot pass through within a substep either)."""
    tris = grid.tris
    normals = grid.normals
    tri_open = grid.open
    tri_mu_s = grid.mu_s
    tri_mu_k = grid.mu_k
    plane = planes.plane
    mu = planes.mu
    motion = planes.motion
    moving = tris_end.shape[0] > 0
    n = x.shape[0]
    for i in prange(n):
        plane[i, 3] = math.nan
        if inv_m[i] == 0.0:
            continue
        xi0, xi1, xi2 = x[i, 0], x[i, 1], x[i, 2]
        mx, my, mz = p[i, 0] - xi0, p[i, 1] - xi1, p[i, 2] - xi2
        reach = bound[i] + math.sqrt(mx * mx + my * my + mz * mz) + margin
        if not math.isfinite(reach + xi0 + xi1 + xi2):
            continue
        found, bx, by, bz = nearest_triangle(xi0, xi1, xi2, reach, grid)
        if found < 0:
            continue
        dx, dy, dz = xi0 - bx, xi1 - by, xi2 - bz
        fx, fy, fz = normals[found, 0], normals[found, 1], normals[found, 2]
        dl = math.sqrt(dx * dx + dy * dy + dz * dz)
        dn = dx * fx + dy * fy + dz * fz
        # on the face, or behind the interior of a closed mesh's face (x − c along the
        # normal): the face normal; a sheet pushes out to the side the particle is on
        if not dl > 0.0 or (dn <= 0.0 and dl * dl - dn * dn <= 1.0e-12 * dl * dl
                            and not tri_open[found]):
            nx, ny, nz = fx, fy, fz
            if nx == 0.0 and ny == 0.0 and nz == 0.0:
                continue
        else:
            nx, ny, nz = dx / dl, dy / dl, dz / dl
        ex, ey, ez = bx, by, bz
        if moving:
            ex, ey, ez = _point_on_moved(tris, tris_end, found, bx, by, bz)
        motion[i, 0] = ex - bx
        motion[i, 1] = ey - by
        motion[i, 2] = ez - bz
        plane[i, 0] = nx
        plane[i, 1] = ny
        plane[i, 2] = nz
        plane[i, 3] = nx * ex + ny * ey + nz * ez
        mu[i, 0] = tri_mu_s[found]
        mu[i, 1] = tri_mu_k[found]


@parallel_kernel
def collider_contacts(p, x, dp, qp, radii, shape, props, planes, relax, depth, push):
    """:func:`.contacts.ground_contacts` on each particle's own collider plane."""
    inv_m = props.inv_m
    soft = props.soft
    unpinned_rigid = props.unpinned_rigid
    plane = planes.plane
    motion = planes.motion
    n = p.shape[0]
    for i in prange(n):
        depth[i] = 0.0
        push[i] = 0.0
        height = plane[i, 3]
        if inv_m[i] == 0.0 or unpinned_rigid[i] or not math.isfinite(height):
            continue
        depth[i], push[i] = plane_push(p, x, dp, qp, radii, shape, soft, i, plane[i, 0],
                                       plane[i, 1], plane[i, 2], height, relax, motion[i, 0],
                                       motion[i, 1], motion[i, 2])


@parallel_kernel
def collider_friction(p, x, dp, push, props, planes):
    """:func:`.contacts.ground_friction` on each particle's collider plane."""
    soft = props.soft
    mu_s = props.mu_s
    mu_k = props.mu_k
    plane = planes.plane
    mu = planes.mu
    motion = planes.motion
    n = p.shape[0]
    for i in prange(n):
        if push[i] == 0.0:
            continue
        plane_friction(p, x, dp, soft, i, push[i], plane[i, 0], plane[i, 1], plane[i, 2],
                       0.5 * (mu_s[i] + mu[i, 0]), 0.5 * (mu_k[i] + mu[i, 1]), motion[i, 0],
                       motion[i, 1], motion[i, 2])


@parallel_kernel
def collider_restitution(v, v_pre, push, props, planes, rest_speed, shape0, shape1, inv_h, flag):
    """:func:`.contacts.ground_restitution` on each particle's collider plane, for the particles
    it pushed (``push`` > 0; no collider bounce: e = bounce/2; the rise of the support from
    ``shape0`` to ``shape1`` and Coulomb friction on the added normal speed as there). Sets
    ``flag[i]`` for changed particles and leaves the others."""
    bounce = props.bounce
    mu_s = props.mu_s
    mu_k = props.mu_k
    plane = planes.plane
    mu = planes.mu
    motion = planes.motion
    n = v.shape[0]
    for i in prange(n):
        if push[i] == 0.0:
            continue
        if plane_restitution(v, v_pre, i, plane[i, 0], plane[i, 1], plane[i, 2], 0.5 * bounce[i],
                             rest_speed, shape0, shape1, inv_h, 0.5 * (mu_s[i] + mu[i, 0]),
                             0.5 * (mu_k[i] + mu[i, 1]), motion[i, 0] * inv_h,
                             motion[i, 1] * inv_h, motion[i, 2] * inv_h):
            flag[i] = True


def collider_plane_table(particle_count: int) -> PlaneTable:
    """An empty :class:`~.records.PlaneTable` for ``particle_count`` particles."""
    return PlaneTable(np.zeros((particle_count, 4)), np.zeros((particle_count, 2)),
                      np.zeros((particle_count, 3)))


@parallel_kernel
def keep_points_out(points, sides, reach, grid):
    """Moves every point of ``points`` (P, 3) that lies inside a closed collider, or across a
    sheet from its ``sides`` point (P, 3; the particle it is skinned to), onto the surface of
    its nearest triangle within ``reach``: what the skinned mesh of a soft body shows where its
    particles touch a collider (their ellipsoids stay out, but between the particles the surface
    bulges up to a dimple's depth past them)."""
    normals = grid.normals
    tri_open = grid.open
    for i in prange(points.shape[0]):
        px, py, pz = points[i, 0], points[i, 1], points[i, 2]
        if not math.isfinite(px + py + pz):
            continue
        found, bx, by, bz = nearest_triangle(px, py, pz, reach, grid)
        if found < 0:
            continue
        fx, fy, fz = normals[found, 0], normals[found, 1], normals[found, 2]
        if tri_open[found]:
            # a sheet: the point belongs on its particle's side
            s_side = ((sides[i, 0] - bx) * fx + (sides[i, 1] - by) * fy + (sides[i, 2] - bz) * fz)
            p_side = (px - bx) * fx + (py - by) * fy + (pz - bz) * fz
            if s_side * p_side >= 0.0:
                continue
        else:
            # inside a closed mesh: behind its nearest face's interior (x − c along −normal)
            dx, dy, dz = px - bx, py - by, pz - bz
            dn = dx * fx + dy * fy + dz * fz
            dl2 = dx * dx + dy * dy + dz * dz
            if not (dn < 0.0 and dl2 - dn * dn <= 1.0e-12 * dl2):
                continue
        points[i, 0] = bx
        points[i, 1] = by
        points[i, 2] = bz
