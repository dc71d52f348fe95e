"""Contact search between particles: spatial hash, Verlet lists of self contacts, narrow phase.

:class:`PairSearch` finds, once per substep, every particle's pair-contact candidates and
writes them into one :class:`~.records.PairTable` that the contact response
(:mod:`.contacts`, :mod:`.rigid_contacts`) reads. It owns the hash grid, the self-contact lists
and the decision when to rebuild them.

Pairs are searched between bodies, and within a soft body between particles that are neither
graph neighbours nor closer at rest than ``SELF_EXCLUSION`` (2) times their bounding radii —
those are kept apart by their clusters, and a contact between them would only fight the shape
matching.

- Broad phase: a spatial hash of the substep's start positions x with a counting sort, O(N);
  cells are as large as the widest particle plus the substep's largest motion *relative to the
  mean* (bodies falling together need no larger cells). A particle visits the 27 cells around
  it and skips entries of other cells that hash to the same bucket, so each pair is seen
  exactly once from each side. Only particles that can touch something are searched: those of
  self-colliding bodies and those inside another body's bounding box.
- Self contacts come from Verlet lists (:func:`self_pair_lists`): for each self-colliding
  particle, the particles of its body within the skin that are not excluded at rest. In a soft
  body almost every particle near another is excluded, so rescanning the grid every substep
  found a handful of pairs in hundreds of entries per particle. The lists hold while no
  particle strays more than half the skin from its body's best rigid motion since they were
  built (rigid motions keep all distances, so no pair can have come closer by more than the
  skin); lists that last only a few substeps (a body deforming fast) make the next ones wait,
  twice as long each time, with direct grid scans instead (a rebuild costs more than a scan).
  Both ways give the same candidates.
- Narrow phase, at x: the contact normal n is where the centre line d = x_j − x_i pierces the
  Minkowski sum of the two ellipsoids. Its support function is H(n) = h_i(n) + h_j(n) with
  h(n) = √(nᵀ M n); the surface point with normal n is K(n) n with K = M_i/h_i + M_j/h_j, so we
  iterate n ← normalize(K(n)⁻¹ d) (exact in one step for a sphere against an ellipsoid). The gap
  along n is n·d − H(n). Unlike "radius along the centre line", this sees two flat ellipsoids
  that meet off-axis. Both sides of a pair compute it in the same (lower index first) order and
  get the same bits.
- Surface normals between bodies: two bodies' surfaces are layers of ellipsoids, and the
  Minkowski normal between two surface particles tilts with their offset along the surface
  (about 16° between neighbouring cells of two flat faces), so flat faces resting or sliding on
  each other would push each other sideways. Particles on a face of their mesh carry its
  normal (:attr:`ParticleGraph.normal`, rotated with the particle); between bodies the contact
  normal leans towards the two particles' face normals, each weighted by how well it agrees
  with the Minkowski one — fully within ``FACE_COS_FULL`` (20°), not at all beyond
  ``FACE_COS_NONE`` (40°), linearly in the cosine between — and the gap is measured along the
  normal used (n·d − H(n), continuous in the positions). Two flat faces then meet along their
  common normal, and at the same gap for every pair of their particles that overlaps across
  the face: they close in the same substep. Edges, corners and interiors keep the Minkowski
  normal.
- Speculative contacts between bodies: a pair is kept when its gap at x is below the relative
  motion of the substep, and the response enforces n·(p_i − p_j) ≥ H(n) with n fixed at x on
  the predicted positions: two particles cannot pass through each other within a substep, at
  any speed. Within one body neighbours move together, so only pairs already within a small
  margin are kept and the hash cells stay small.

A particle keeps its ``contact_capacity`` deepest candidates (smallest gap, then lowest index:
whatever order they are found in); when a table was full, only the pairs both sides kept are
kept, and the others count as dropped.
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np

from ..jit import kernel, parallel_kernel, prange
from .linalg import quat_to_mat, solve_sym3, support
from .records import PairTable
from .stages.base import Stage

#: Same-body pairs closer at rest than this × their bounding radii never self-collide.
SELF_EXCLUSION = 2.0
#: Skin of the self-contact Verlet lists in mean particle bounds: they are rebuilt when a
#: particle strays half of it from its body's rigid motion.
SELF_SKIN = 1.0
#: Room in a particle's self-contact list (more: the grid is scanned instead).
SELF_LIST_CAPACITY = 32
#: Lists that lasted fewer substeps than this make the next ones wait SELF_LIST_HOLD substeps
#: (doubling while it repeats) with direct grid scans.
SELF_LIST_MIN_AGE = 3
SELF_LIST_HOLD = 4
#: Search margin (and self-contact margin) in mean particle bounds.
CONTACT_MARGIN = 0.1
#: Iterations of the Minkowski-normal fixed point (:func:`ellipsoid_normal`).
NORMAL_ITERATIONS = 4
#: Above this many bodies every particle is searched (the per-body boxes cost more than they save).
MAX_BOXED_BODIES = 64

HashGrid = namedtuple("HashGrid", "cells keys starts order mask fill")
HashGrid.__doc__ = """Counting-sorted spatial hash of the particles: integer cell (N, 3), hashed key
(N,), bucket starts (T+1,), particles in bucket order (N,), the table mask T − 1, and the
counting sort's fill cursors (T,) (a buffer, so that building the grid allocates nothing)."""

SearchParticles = namedtuple("SearchParticles", "bound body self_collision inv_m")
SearchParticles.__doc__ = """What the search knows of each particle (N,): bounding radius, body,
whether it self-collides, inverse mass (pairs of two pinned particles are skipped)."""

RestGraph = namedtuple("RestGraph", "nbr_ptr nbr_idx x_rest")
RestGraph.__doc__ = """The particle graph at rest: CSR neighbours and rest positions, for the
self-contact exclusions."""

SelfLists = namedtuple("SelfLists", "j count")
SelfLists.__doc__ = """Verlet lists of the self contacts: partners (N, L) int32 and their count (N,)."""


@kernel
def _hash(cx, cy, cz, mask):
    h = (cx * 73856093) ^ (cy * 19349663) ^ (cz * 83492791)
    return h & mask


@kernel
def max_velocity_deviation(v, m):
    """max |v_i − v̄|² over finite velocities, v̄ the mass-weighted mean (a NaN is the guard's)."""
    n = v.shape[0]
    sx = 0.0
    sy = 0.0
    sz = 0.0
    sm = 0.0
    for i in range(n):
        if math.isfinite(v[i, 0] + v[i, 1] + v[i, 2]):
            sx += m[i] * v[i, 0]
            sy += m[i] * v[i, 1]
            sz += m[i] * v[i, 2]
            sm += m[i]
    if sm == 0.0:
        return 0.0
    sx /= sm
    sy /= sm
    sz /= sm
    out = 0.0
    for i in range(n):
        d = (v[i, 0] - sx) ** 2 + (v[i, 1] - sy) ** 2 + (v[i, 2] - sz) ** 2
        if d > out:  # False for NaN
            out = d
    return out


@kernel
def body_boxes(x, body_ptr, reach, out):
    """Bounding box of each body's centres, grown by ``reach``: (B, 6) = (lo, hi)."""
    for b in range(body_ptr.shape[0] - 1):
        for c in range(3):
            out[b, c] = math.inf
            out[b, 3 + c] = -math.inf
        for i in range(body_ptr[b], body_ptr[b + 1]):
            for c in range(3):
                out[b, c] = min(out[b, c], x[i, c])
                out[b, 3 + c] = max(out[b, 3 + c], x[i, c])
        for c in range(3):
            out[b, c] -= reach
            out[b, 3 + c] += reach


@parallel_kernel
def mark_active(x, body_s, self_s, boxes, active):
    """active[i]: i self-collides or lies in another body's box; returns the count."""
    n = x.shape[0]
    count = 0
    for i in prange(n):
        hit = self_s[i]
        if not hit:
            for b in range(boxes.shape[0]):
                if b != body_s[i] and boxes[b, 0] <= x[i, 0] <= boxes[b, 3] and (
                        boxes[b, 1] <= x[i, 1] <= boxes[b, 4]) and boxes[b, 2] <= x[i, 2] <= boxes[b, 5]:
                    hit = True
                    break
        active[i] = hit
        if hit:
            count += 1
    return count


@kernel
def _cell(coordinate, inv_cell):
    c = coordinate * inv_cell
    if not (abs(c) < 1.0e15):  # NaN/Inf/huge: park it in cell 0 (the guard reports it)
        return 0
    return int(math.floor(c))


@kernel
def build_grid(x, inv_cell, grid):
    """Counting sort of particles by hashed cell into ``grid`` (serial, O(N), deterministic)."""
    cells = grid.cells
    keys = grid.keys
    starts = grid.starts
    order = grid.order
    mask = grid.mask
    fill = grid.fill
    n = x.shape[0]
    for k in range(starts.shape[0]):
        starts[k] = 0
    for i in range(n):
        cx = _cell(x[i, 0], inv_cell)
        cy = _cell(x[i, 1], inv_cell)
        cz = _cell(x[i, 2], inv_cell)
        cells[i, 0] = cx
        cells[i, 1] = cy
        cells[i, 2] = cz
        key = _hash(cx, cy, cz, mask)
        keys[i] = key
        starts[key + 1] += 1
    for k in range(1, starts.shape[0]):
        starts[k] += starts[k - 1]
    for k in range(fill.shape[0]):
        fill[k] = starts[k]
    for i in range(n):
        key = keys[i]
        order[fill[key]] = i
        fill[key] += 1


@kernel
def _neighbour_cell(i, o, grid):
    """Entry range in the grid's ``order`` of neighbour cell o (0..26, x slowest) of particle
    i's cell; the entries include other cells that share its hash (see :func:`_in_cell`)."""
    cells = grid.cells
    key = _hash(cells[i, 0] + o // 9 - 1, cells[i, 1] + (o // 3) % 3 - 1, cells[i, 2] + o % 3 - 1,
                grid.mask)
    return grid.starts[key], grid.starts[key + 1]


@kernel
def _in_cell(i, j, o, cells):
    """Whether particle j (not i) lies in neighbour cell o of particle i's cell."""
    return j != i and (cells[j, 0] == cells[i, 0] + o // 9 - 1
                       and cells[j, 1] == cells[i, 1] + (o // 3) % 3 - 1
                       and cells[j, 2] == cells[i, 2] + o % 3 - 1)


@kernel
def _is_neighbour(i, j, nbr_ptr, nbr_idx):
    lo = nbr_ptr[i]
    hi = nbr_ptr[i + 1]
    while lo < hi:
        mid = (lo + hi) // 2
        v = nbr_idx[mid]
        if v == j:
            return True
        if v < j:
            lo = mid + 1
        else:
            hi = mid
    return False


@kernel
def ellipsoid_normal(shape, a, b, dx, dy, dz, iterations):
    """Normal of the Minkowski sum of ellipsoids a and b where the ray d (a → b) pierces it."""
    dl = math.sqrt(dx * dx + dy * dy + dz * dz)
    if dl == 0.0:
        return 0.0, 0.0, 1.0
    nx, ny, nz = dx / dl, dy / dl, dz / dl
    for _ in range(iterations):
        ha = support(shape, a, nx, ny, nz)
        hb = support(shape, b, nx, ny, nz)
        ia = 1.0 / ha
        ib = 1.0 / hb
        kx, ky, kz = solve_sym3(
            shape[a, 0] * ia + shape[b, 0] * ib, shape[a, 1] * ia + shape[b, 1] * ib,
            shape[a, 2] * ia + shape[b, 2] * ib, shape[a, 3] * ia + shape[b, 3] * ib,
            shape[a, 4] * ia + shape[b, 4] * ib, shape[a, 5] * ia + shape[b, 5] * ib,
            dx, dy, dz)
        kl = math.sqrt(kx * kx + ky * ky + kz * kz)
        if not kl > 0.0:
            break
        nx, ny, nz = kx / kl, ky / kl, kz / kl
    return nx, ny, nz


#: Cosines of the angle between the Minkowski normal and a face normal within which the face
#: normal is used fully (20°), beyond which not at all (40°); see the module docstring. Wider
#: bands let faces lean on particles further across them (the stack example became chaotic);
#: narrower ones measured too large gaps between pairs offset across two flat faces.
FACE_COS_FULL = math.cos(math.radians(20.0))
FACE_COS_NONE = math.cos(math.radians(40.0))


@kernel
def _face_weight(c):
    """How much a face normal at cosine c from the Minkowski normal counts: 1 within
    ``FACE_COS_FULL``, 0 beyond ``FACE_COS_NONE``, linear in the cosine between."""
    return min(1.0, max(0.0, (c - FACE_COS_NONE) / (FACE_COS_FULL - FACE_COS_NONE)))


@kernel
def face_blend(face_n, a, b, nx, ny, nz):
    """The contact normal (a → b) between two bodies' particles: the Minkowski normal n leaned
    towards the faces' normals (a's and minus b's), each weighted by how well it agrees with n
    (:func:`_face_weight`), by the larger weight. Every weight is continuous in n, so is the
    result (picking the best one jumped where two agreed equally)."""
    ax, ay, az = face_n[a, 0], face_n[a, 1], face_n[a, 2]
    bx, by, bz = -face_n[b, 0], -face_n[b, 1], -face_n[b, 2]
    wa = 0.0
    wb = 0.0
    if ax * ax + ay * ay + az * az > 0.0:
        wa = _face_weight(nx * ax + ny * ay + nz * az)
    if bx * bx + by * by + bz * bz > 0.0:
        wb = _face_weight(nx * bx + ny * by + nz * bz)
    beta = max(wa, wb)
    if beta == 0.0:
        return nx, ny, nz
    # (both within 40° of n: at most 80° apart, so their weighted sum is never zero)
    sx, sy, sz = wa * ax + wb * bx, wa * ay + wb * by, wa * az + wb * bz
    sl = math.sqrt(sx * sx + sy * sy + sz * sz)
    kx = (1.0 - beta) * nx + beta * sx / sl
    ky = (1.0 - beta) * ny + beta * sy / sl
    kz = (1.0 - beta) * nz + beta * sz / sl
    kl = math.sqrt(kx * kx + ky * ky + kz * kz)
    return kx / kl, ky / kl, kz / kl


@parallel_kernel
def face_normals(q, local, out):
    """out[i] = rot(q_i) local[i]: the particles' surface normals in world space (zero rows
    stay zero)."""
    for i in prange(q.shape[0]):
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = quat_to_mat(q[i, 0], q[i, 1], q[i, 2], q[i, 3])
        a, b, c = local[i, 0], local[i, 1], local[i, 2]
        out[i, 0] = r00 * a + r01 * b + r02 * c
        out[i, 1] = r10 * a + r11 * b + r12 * c
        out[i, 2] = r20 * a + r21 * b + r22 * c


@parallel_kernel
def mirrored_candidates(table, keep):
    """keep[i, c]: whether particle i's candidate c (particle j) also lists i. The narrow phase
    is symmetric, so every pair is in both tables unless one of them was full and dropped it;
    the contacts between bodies then need both sides (the rigid passes act on a soft partner
    through its own table), so :func:`drop_unmirrored` removes the one-sided ones."""
    cand_j = table.j
    cand_count = table.count
    for i in prange(cand_j.shape[0]):
        for c in range(cand_count[i]):
            j = cand_j[i, c]
            found = False
            for d in range(cand_count[j]):
                if cand_j[j, d] == i:
                    found = True
                    break
            keep[i, c] = found


@parallel_kernel
def drop_unmirrored(table, keep, overflow):
    """Compacts each particle's table to the candidates :func:`mirrored_candidates` kept (in
    order); the dropped ones count in ``overflow``."""
    cand_j = table.j
    cand_n = table.n
    cand_h = table.h
    cand_gap = table.gap
    cand_count = table.count
    for i in prange(cand_j.shape[0]):
        k = 0
        for c in range(cand_count[i]):
            if not keep[i, c]:
                overflow[i] += 1
                continue
            if k != c:
                cand_j[i, k] = cand_j[i, c]
                cand_h[i, k] = cand_h[i, c]
                cand_gap[i, k] = cand_gap[i, c]
                for d in range(3):
                    cand_n[i, k, d] = cand_n[i, c, d]
            k += 1
        cand_count[i] = k


@kernel
def _rest_excluded(i, j, bound, graph, self_exclusion):
    """Whether two particles of one body are near each other at rest or graph neighbours:
    their clusters keep them apart, no self contact between them."""
    x_rest = graph.x_rest
    rx = x_rest[j, 0] - x_rest[i, 0]
    ry = x_rest[j, 1] - x_rest[i, 1]
    rz = x_rest[j, 2] - x_rest[i, 2]
    rb = self_exclusion * (bound[i] + bound[j])
    if rx * rx + ry * ry + rz * rz < rb * rb:
        return True
    return _is_neighbour(i, j, graph.nbr_ptr, graph.nbr_idx)


@kernel
def _narrow_phase(i, j, x, v, shape, bound, body_s, h, margin, normal_iterations, face_n,
                  use_faces):
    """Speculative test of the pair (i, j): (accepted, normal from j to i, summed supports H,
    gap).

    Accepted when the gap along the contact normal (Minkowski, between bodies leaned towards
    the faces' normals when ``use_faces``) is within ``margin`` plus, between bodies, the
    substep's approach."""
    a = j
    b = i
    if i < j:
        a = i
        b = j
    same = body_s[a] == body_s[b]
    dx = x[b, 0] - x[a, 0]
    dy = x[b, 1] - x[a, 1]
    dz = x[b, 2] - x[a, 2]
    rvx = v[b, 0] - v[a, 0]
    rvy = v[b, 1] - v[a, 1]
    rvz = v[b, 2] - v[a, 2]
    reach = bound[a] + bound[b] + margin
    if not same:
        # speculative over the substep's relative motion between bodies; within a body
        # neighbours move together (and the cells stay small)
        reach += h * math.sqrt(rvx * rvx + rvy * rvy + rvz * rvz)
    # the cheap distance test first: most of the 27 cells' entries are far
    if not (dx * dx + dy * dy + dz * dz <= reach * reach):
        return False, 0.0, 0.0, 0.0, 0.0, 0.0
    nx, ny, nz = ellipsoid_normal(shape, a, b, dx, dy, dz, normal_iterations)
    if use_faces and not same:
        nx, ny, nz = face_blend(face_n, a, b, nx, ny, nz)
    hs = support(shape, a, nx, ny, nz) + support(shape, b, nx, ny, nz)
    gap = nx * dx + ny * dy + nz * dz - hs
    approach = 0.0
    if not same:
        approach = -(nx * rvx + ny * rvy + nz * rvz) * h
    if not (gap <= max(approach, 0.0) + margin):
        return False, 0.0, 0.0, 0.0, 0.0, 0.0
    sgn = 1.0 if i == b else -1.0  # normal pointing from j to i
    return True, sgn * nx, sgn * ny, sgn * nz, hs, gap


@kernel
def _keep(i, count, lost, j, nx, ny, nz, hs, gap, table):
    """Adds candidate j of particle i; when the table is full, it replaces the shallowest one
    (largest gap, then highest index) if it is deeper, so the kept set does not depend on
    the order the candidates come in. Returns the new (count, dropped)."""
    cand_j = table.j
    cand_n = table.n
    cand_h = table.h
    cand_gap = table.gap
    cap = cand_j.shape[1]
    k = count
    if count < cap:
        count += 1
    else:
        lost += 1
        k = 0
        for c in range(1, cap):
            if cand_gap[i, c] > cand_gap[i, k] or (cand_gap[i, c] == cand_gap[i, k]
                                                     and cand_j[i, c] > cand_j[i, k]):
                k = c
        if not (gap < cand_gap[i, k] or (gap == cand_gap[i, k] and j < cand_j[i, k])):
            return count, lost
    cand_j[i, k] = j
    cand_n[i, k, 0] = nx
    cand_n[i, k, 1] = ny
    cand_n[i, k, 2] = nz
    cand_h[i, k] = hs
    cand_gap[i, k] = gap
    return count, lost


@kernel
def _sort_candidates(i, count, table):
    """Candidate order = ascending j, whatever the hash layout (sums in a fixed order)."""
    cand_j = table.j
    cand_n = table.n
    cand_h = table.h
    cand_gap = table.gap
    for a1 in range(1, count):
        k = a1
        while k > 0 and cand_j[i, k - 1] > cand_j[i, k]:
            tj = cand_j[i, k]
            cand_j[i, k] = cand_j[i, k - 1]
            cand_j[i, k - 1] = tj
            th = cand_h[i, k]
            cand_h[i, k] = cand_h[i, k - 1]
            cand_h[i, k - 1] = th
            tg = cand_gap[i, k]
            cand_gap[i, k] = cand_gap[i, k - 1]
            cand_gap[i, k - 1] = tg
            for d in range(3):
                tn = cand_n[i, k, d]
                cand_n[i, k, d] = cand_n[i, k - 1, d]
                cand_n[i, k - 1, d] = tn
            k -= 1


@kernel
def _particle_contacts(i, x, v, shape, face_n, use_faces, particles, active, graph, grid, lists,
                       use_lists, scan_grid, h, margin, normal_iterations, self_exclusion, table,
                       overflow):
    """Candidates of particle i (the body of :func:`find_contacts`)."""
    bound = particles.bound
    body_s = particles.body
    self_s = particles.self_collision
    inv_m = particles.inv_m
    cells = grid.cells
    order = grid.order
    count = 0
    lost = 0
    if not active[i]:
        table.count[i] = 0
        overflow[i] = 0
        return
    if scan_grid:
        for o in range(27):
            lo, hi = _neighbour_cell(i, o, grid)
            for e in range(lo, hi):
                j = order[e]
                if not _in_cell(i, j, o, cells):
                    continue
                if not active[j]:
                    continue
                if inv_m[i] == 0.0 and inv_m[j] == 0.0:
                    continue
                same = body_s[i] == body_s[j]
                if same and (use_lists or not (self_s[i] and self_s[j])):
                    continue  # (self pairs from the lists)
                if same:
                    # the distance first: most of the 27 cells' entries are far
                    dx = x[j, 0] - x[i, 0]
                    dy = x[j, 1] - x[i, 1]
                    dz = x[j, 2] - x[i, 2]
                    reach = bound[i] + bound[j] + margin
                    if not (dx * dx + dy * dy + dz * dz <= reach * reach):
                        continue
                    if _rest_excluded(i, j, bound, graph, self_exclusion):
                        continue
                ok, nx, ny, nz, hs, gap = _narrow_phase(i, j, x, v, shape, bound, body_s,
                                                        h, margin, normal_iterations, face_n,
                                                        use_faces)
                if ok:
                    count, lost = _keep(i, count, lost, j, nx, ny, nz, hs, gap, table)
    if use_lists:
        for c in range(lists.count[i]):
            j = np.int64(lists.j[i, c])
            ok, nx, ny, nz, hs, gap = _narrow_phase(i, j, x, v, shape, bound, body_s, h, margin,
                                                    normal_iterations, face_n, use_faces)
            if ok:
                count, lost = _keep(i, count, lost, j, nx, ny, nz, hs, gap, table)
    _sort_candidates(i, count, table)
    table.count[i] = count
    overflow[i] = lost


@parallel_kernel
def find_contacts(x, v, shape, face_n, use_faces, particles, active, graph, grid, lists,
                  use_lists, scan_grid, h, margin, normal_iterations, self_exclusion, table,
                  overflow):
    """Speculative contact candidates of every particle (both sides of each pair) into
    ``table``: from the hash grid (``scan_grid``) and, with ``use_lists``, the self-contact pairs
    from the lists of :func:`self_pair_lists` instead of the grid's same-body entries; with
    ``use_faces`` the normals between bodies lean towards the (N, 3) world face normals
    ``face_n`` (zero rows: none; see :func:`face_blend`). A particle keeps its
    ``contact_capacity`` deepest candidates (smallest gap, then lowest index: whatever the
    order they are found in) and counts the others as dropped in ``overflow``."""
    n = x.shape[0]
    for i in prange(n):
        _particle_contacts(np.int64(i), x, v, shape, face_n, use_faces, particles, active, graph,
                           grid, lists, use_lists, scan_grid, h, margin, normal_iterations,
                           self_exclusion, table, overflow)


@parallel_kernel
def self_pair_lists(x, particles, graph, grid, margin, skin, self_exclusion, lists, overflow):
    """Verlet lists of the self contacts: for each self-colliding particle i, the particles j
    of its body that can become its self contacts while no particle strays more than skin / 2
    from its body's rigid motion since now: not near it at rest nor a graph neighbour, and
    within bound_i + bound_j + margin + skin. ``lists`` gets them, ``overflow`` the pairs that
    did not fit (the driver then scans the grid instead)."""
    bound = particles.bound
    body_s = particles.body
    self_s = particles.self_collision
    inv_m = particles.inv_m
    cells = grid.cells
    order = grid.order
    self_j = lists.j
    self_count = lists.count
    cap = self_j.shape[1]
    for i in prange(x.shape[0]):
        count = 0
        lost = 0
        if self_s[i]:
            for o in range(27):
                lo, hi = _neighbour_cell(i, o, grid)
                for e in range(lo, hi):
                    j = order[e]
                    if not _in_cell(i, j, o, cells):
                        continue
                    if body_s[j] != body_s[i] or not self_s[j]:
                        continue
                    if inv_m[i] == 0.0 and inv_m[j] == 0.0:
                        continue
                    dx = x[j, 0] - x[i, 0]
                    dy = x[j, 1] - x[i, 1]
                    dz = x[j, 2] - x[i, 2]
                    reach = bound[i] + bound[j] + margin + skin
                    if not (dx * dx + dy * dy + dz * dz <= reach * reach):
                        continue
                    if _rest_excluded(i, j, bound, graph, self_exclusion):
                        continue
                    if count < cap:
                        self_j[i, count] = j
                        count += 1
                    else:
                        lost += 1
        self_count[i] = count
        overflow[i] = lost


@kernel
def motion_sums(x, x_ref, body_ptr, out):
    """Per body (B, 15): Σ x_ref (3), Σ x (3) and Σ x_ref xᵀ (9, row-major), for the best rigid
    motion since ``x_ref`` (see :meth:`PairSearch._deformation`)."""
    for b in range(body_ptr.shape[0] - 1):
        for k in range(15):
            out[b, k] = 0.0
        for i in range(body_ptr[b], body_ptr[b + 1]):
            for r in range(3):
                out[b, r] += x_ref[i, r]
                out[b, 3 + r] += x[i, r]
                for c in range(3):
                    out[b, 6 + 3 * r + c] += x_ref[i, r] * x[i, c]


@parallel_kernel
def rigid_deviation(x, x_ref, body_s, centre, centre_ref, rot, mask, out):
    """out[i] = |x_i − (c_b + R_b (x_ref_i − c_ref_b))|² for the particles in ``mask`` (else 0)."""
    for i in prange(x.shape[0]):
        out[i] = 0.0
        if not mask[i]:
            continue
        b = body_s[i]
        dx = x_ref[i, 0] - centre_ref[b, 0]
        dy = x_ref[i, 1] - centre_ref[b, 1]
        dz = x_ref[i, 2] - centre_ref[b, 2]
        d = 0.0
        for r in range(3):
            e = x[i, r] - centre[b, r] - (rot[b, r, 0] * dx + rot[b, r, 1] * dy + rot[b, r, 2] * dz)
            d += e * e
        out[i] = d


class PairSearch(Stage):
    """The pair-contact candidates of every substep (see the module docstring).

    After :meth:`prepare`, ``table`` (also ``work.pairs``) holds the candidates of the
    substep and ``work.dropped_contacts`` counts those a full table dropped.
    """

    name = "pair_search"

    @staticmethod
    def needed(model, settings) -> bool:
        return model.uses_pairs

    def __init__(self, model, settings, work) -> None:
        super().__init__(model, settings, work)
        n, nb = model.particle_count, model.body_count
        cap = settings.contact_capacity
        self.table = PairTable(np.zeros((n, cap), dtype=np.int64), np.zeros((n, cap, 3)),
                               np.zeros((n, cap)), np.zeros((n, cap)), np.zeros(n, dtype=np.int64))
        work.pairs = self.table
        self.keep = np.zeros((n, cap), dtype=np.bool_)
        self.overflow = np.zeros(n, dtype=np.int64)
        self.uses_faces = model.uses_face_normals
        # the particles' face normals in world space (face_blend); one row when unused
        self.face_n = np.zeros((n if self.uses_faces else 1, 3))
        self.particles = SearchParticles(model.bound_s, model.body_s, model.self_collision_s,
                                         model.inv_m_s)
        self.graph = RestGraph(model.nbr_ptr_s, model.nbr_idx_s, model.x_rest_s)
        table = 1 << max(4, int(math.ceil(math.log2(2 * n))))
        self.grid = HashGrid(np.zeros((n, 3), dtype=np.int64), np.zeros(n, dtype=np.int64),
                             np.zeros(table + 1, dtype=np.int64), np.zeros(n, dtype=np.int64),
                             table - 1, np.zeros(table, dtype=np.int64))
        self.margin = CONTACT_MARGIN * float(model.bound_s.mean())
        self.active = np.zeros(n, dtype=np.bool_)
        self.body_boxes = np.zeros((nb, 6))
        # Verlet lists of the self contacts
        self.skin = SELF_SKIN * float(model.bound_s.mean())
        rows = n if model.uses_self_collision else 0
        self.lists = SelfLists(np.zeros((rows, SELF_LIST_CAPACITY), dtype=np.int32),
                               np.zeros(n, dtype=np.int64))
        self.list_overflow = np.zeros(n, dtype=np.int64)
        self.list_x = np.zeros((n, 3))
        self.motion = np.zeros((nb, 15))
        self.deviation = np.zeros(n)
        self.lists_valid = False
        self.list_age = 0
        self.list_wait = 0
        self.list_hold = SELF_LIST_HOLD

    def prepare(self, work) -> None:
        if self.uses_faces:
            self.launch(face_normals, work.q, self.model.face_normal_s, self.face_n)
        work.dropped_contacts += self.search(work.x, work.v, work.shape, work.h)

    def search(self, x, v, shape, h) -> int:
        """Broad + narrow phase at the substep's start (x, v, the shapes); returns the number of
        dropped contacts."""
        model = self.model
        dev = 0.0
        if model.uses_inter_body:
            dev = math.sqrt(self.launch(max_velocity_deviation, v, model.m_s))
        bound = float(model.bound_s.max())
        reach = 2.0 * bound + 2.0 * dev * h + self.margin
        active = self.active
        if model.body_count <= MAX_BOXED_BODIES:
            self.launch(body_boxes, x, model.body_ptr_s, reach, self.body_boxes)
            n_active = self.launch(mark_active, x, model.body_s, model.self_collision_s, self.body_boxes, active)
        else:
            active[:] = True
            n_active = model.particle_count
        if n_active == 0:
            self.table.count[:] = 0
            return 0
        cell = reach
        lists = model.uses_self_collision and self._use_lists(x)
        rebuild = lists and not self.lists_valid
        if rebuild:
            cell = max(cell, 2.0 * bound + self.margin + self.skin)
        scan = model.uses_inter_body or not lists
        if scan or rebuild:
            self.launch(build_grid, x, 1.0 / cell, self.grid)
        if rebuild:
            self.launch(self_pair_lists, x, self.particles, self.graph, self.grid, self.margin, self.skin,
                            SELF_EXCLUSION, self.lists, self.list_overflow)
            if self.list_overflow.any():  # too crowded for the lists: scan the grid
                lists, scan = False, True
                self.list_wait = self.list_hold
                self.list_hold = min(2 * self.list_hold, 64 * SELF_LIST_HOLD)
            else:
                self.list_x[:] = x
                self.lists_valid = True
                self.list_age = 0
        self.launch(find_contacts, x, v, shape, self.face_n, self.uses_faces, self.particles, active,
                      self.graph, self.grid, self.lists, lists, scan, h, self.margin,
                      NORMAL_ITERATIONS, SELF_EXCLUSION, self.table, self.overflow)
        lost = int(self.overflow.sum())
        if lost:  # a full table dropped pairs: keep only the ones both sides list
            self.launch(mirrored_candidates, self.table, self.keep)
            self.launch(drop_unmirrored, self.table, self.keep, self.overflow)
            lost = int(self.overflow.sum())
        return lost

    def _use_lists(self, x) -> bool:
        """Whether this substep takes its self contacts from the Verlet lists: while they hold,
        or by rebuilding them — unless the last ones lasted only a few substeps, then the grid
        is scanned directly for a while, twice as long each time it happens again."""
        if self.lists_valid:
            if self._deformation(x) <= 0.5 * self.skin:
                self.list_age += 1
                return True
            self.lists_valid = False
            if self.list_age < SELF_LIST_MIN_AGE:
                self.list_wait = self.list_hold
                self.list_hold = min(2 * self.list_hold, 64 * SELF_LIST_HOLD)
            else:
                self.list_hold = SELF_LIST_HOLD
        if self.list_wait > 0:
            self.list_wait -= 1
            return False
        return True

    def _deformation(self, x) -> float:
        """Largest distance of a particle from where its body's best rigid motion since the
        lists were built would have taken it (m). Rigid motions keep all distances, so while
        this stays below half the skin no pair can have come closer by more than the skin."""
        model = self.model
        sums = self.motion
        self.launch(motion_sums, x, self.list_x, model.body_ptr_s, sums)
        count = np.diff(model.body_ptr_s)[:, None].astype(np.float64)
        c0, c = sums[:, 0:3] / count, sums[:, 3:6] / count
        cov = sums[:, 6:15].reshape(-1, 3, 3) - count[:, :, None] * c0[:, :, None] * c[:, None, :]
        u, _s, vt = np.linalg.svd(cov)  # Σ d0 dᵀ = U S Vᵀ → R = V Uᵀ (d ≈ R d0), proper
        flip = np.sign(np.linalg.det(np.einsum("bij,bjk->bik", u, vt)))
        u[:, :, 2] *= flip[:, None]
        rot = np.ascontiguousarray(np.einsum("bij,bjk->bki", u, vt))
        self.launch(rigid_deviation, x, self.list_x, model.body_s, c, c0, rot, model.self_collision_s,
                        self.deviation)
        worst = math.sqrt(float(self.deviation.max()))
        return worst if math.isfinite(worst) else math.inf
