"""Contacts: ground plane, spatial-hash broad phase, ellipsoid–ellipsoid narrow phase, friction.

Ground (plane n·x = height): the ellipsoid's support distance along n is √(nᵀ R D² Rᵀ n)
(D = diag(a, b, c)); the plane is a half-space, so nothing can tunnel through it.

Particle pairs (between bodies, and within a soft body between particles that are neither graph
neighbours nor closer at rest than ``self_exclusion`` (2) times their bounding radii — those are
kept apart by their clusters, and a contact between them would only fight the shape matching):

- Broad phase: a spatial hash of the substep's start positions x with a counting sort, rebuilt
  every substep, O(N); cells are as large as the widest particle plus the substep's largest motion.
  A particle visits the 27 cells around it and skips entries of other cells that hash to the same
  bucket, so each pair is seen exactly once from each side.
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
  the face: they close in the same substep. (With the face normal only within 15° and up to
  35°, the pairs offset further measured gaps up to 2 mm larger; a box dropped flat onto
  another at 240 substeps per frame closed four contacts off to one side first, took 8 rad/s
  of spin from them and tumbled off.) Edges, corners and interiors keep the Minkowski normal.
- Speculative contacts between bodies: a pair is kept when its gap at x is below the relative
  motion of the substep, and the constraint n·(p_i − p_j) ≥ H(n) with n fixed at x is enforced
  on the predicted positions: two particles cannot pass through each other within a substep,
  at any speed (the seed missed body–body contacts at h = 8e-3 s). Within one body (self
  contacts) neighbours move together, so only pairs already within a small margin are kept and
  the hash cells stay small.

Corrections are Jacobi-averaged per particle and written to a separate buffer (never into another
particle's row). Friction is Coulomb at position level (Macklin et al. 2014, §6.1): the tangential
displacement of the substep is removed if it is below μ_s times the normal correction, otherwise
reduced by μ_k times it. The normal correction is the push-out actually applied, not the
penetration: an overlap a soft particle already had at the substep's start is pushed out over
several substeps, and a limit of μ × the whole overlap in every substep made friction grow as
1/h (a 20 × 10 × 10 cm soft box sliding at 2 m/s with μ_k = 0.45 stopped after 0.44 m at 16
substeps per frame, 0.29 m at 64, and jumped backwards at 256; now 0.450 / 0.452 / 0.451 m,
Coulomb's v²/2μg = 0.453 m).

Turning particles: a flat particle that turns while touching presses its rim into what it
touches (its support along n grows). The ground, colliders and particle pairs measure the
overlap it already had with its shape of a substep ago (the one its last push-out used,
:func:`.integrate.previous_shape_matrices`), so what the turn pressed in counts as motion of the
substep and is pushed out at once, and the velocity passes keep the rate of the support's growth
in the normal velocity (the speed the centre needs for its rim to stay on the surface).
Otherwise the turn's overlap sat in the surface, relaxed slowly and charged to friction every
substep, and the velocity pass stopped the centre, so the next substep pressed the rim in again:
a soft box that landed while sliding stopped 1.3, 2.7, 5.3 mm shorter at each doubling of
64…1024 substeps; now within 0.2 mm. (A soft particle's rows against an unpinned rigid body,
:mod:`.rigid_contacts`, still use the substep's start shapes.)

Ground bounce e: the position solve pushes out the penetration only; :func:`ground_restitution`
then sets the normal velocity of the contacts it pushed that approached faster than 2|g|h to e
times the approach speed (and of slower, resting ones to 0), so the rebound does not depend on h and a
push-out adds no energy; the normal velocity that pass adds carries its Coulomb friction too, so
an impact's friction is μ × its whole normal impulse wherever in a substep it began. Pair
contacts: a contact whose approach A = −n·(p − x) this substep is above the resting threshold
2|g|h² is pushed out by P + e(2A − P) instead of its penetration P: e = 0 stops it at the
surface, e = 1 reflects the whole substep's motion, so it leaves with up to e times its approach
speed. No division by a speed anywhere (the seed's σ filter divided by |v| and gave NaN at
rest); resting contacts stay quiet.
"""

from __future__ import annotations

import math

import numpy as np

from ..jit import kernel, parallel_kernel, prange
from .linalg import solve_sym3, support


@parallel_kernel
def ground_contacts(p, x, shape, shape_prev, inv_m, soft, skip, nx, ny, nz, height, relax, dp,
                    depth, push):
    """Push particles above the plane; soft ones in place, those of pinned rigid bodies into dp
    (for the fit); ``skip``ped ones (unpinned rigid bodies) meet it in :mod:`.rigid_contacts`.
    ``depth`` gets each particle's penetration, ``push`` the normal correction applied (m)."""
    n = p.shape[0]
    for i in prange(n):
        depth[i] = 0.0
        push[i] = 0.0
        if inv_m[i] == 0.0 or skip[i]:
            continue
        depth[i], push[i] = plane_push(p, x, dp, shape, shape_prev, soft, i, nx, ny, nz, height,
                                       relax)


@parallel_kernel
def ground_restitution(v, v_pre, push, bounce, mu_s, mu_k, nx, ny, nz, ground_bounce,
                       ground_mu_s, ground_mu_k, rest_speed, shape0, shape1, inv_h, flag):
    """Velocity pass after the position solve (Müller et al. 2020, §3.5): a particle that the
    ground pushed in the solve (``push`` > 0: a penetration the shape matching is already
    opening faster than it relaxes is not the push-out's, and cutting its speed held it in the
    ground, more the finer the substeps) and that approached with normal speed
    −ṽ_n > ``rest_speed`` (2|g|h) before the solve
    leaves with e·(−ṽ_n), one approaching slower (resting) with 0, whatever the push-out of the
    position solve gave it. So the rebound is e × the impact speed at any substep size, and
    pushing out an old penetration adds no energy (the rise below is the speed the rim needs,
    not the push-out's). A particle whose support along n grew this
    substep (from ``shape0`` to ``shape1``: it turned) keeps that rate on top, the speed its
    centre needs for its contact point to stay on the plane (set to 0, the next substep pressed
    it in again and charged friction for it again). The normal velocity this pass adds brings
    its Coulomb friction with it (:func:`plane_restitution`). ``flag[i]`` marks changed
    particles (rigid bodies take them into their velocity fit, see :mod:`.shape_matching`).
    """
    n = v.shape[0]
    for i in prange(n):
        flag[i] = False
        if push[i] == 0.0:
            continue
        if plane_restitution(v, v_pre, i, nx, ny, nz, 0.5 * (bounce[i] + ground_bounce), rest_speed,
                             shape0, shape1, inv_h, 0.5 * (mu_s[i] + ground_mu_s),
                             0.5 * (mu_k[i] + ground_mu_k)):
            flag[i] = True


@parallel_kernel
def ground_friction(p, x, dp, soft, push, mu_s, mu_k, nx, ny, nz, ground_mu_s, ground_mu_k):
    """Coulomb friction of the particles in ground contact, on the ``push`` of
    :func:`ground_contacts`."""
    n = p.shape[0]
    for i in prange(n):
        if push[i] == 0.0:
            continue
        plane_friction(p, x, dp, soft, i, push[i], nx, ny, nz, 0.5 * (mu_s[i] + ground_mu_s),
                       0.5 * (mu_k[i] + ground_mu_k))


# ------------------------------------------------------------------ one particle against one plane
# Shared by the ground (one plane for all) and the mesh colliders (a plane per particle).
@kernel
def coulomb_cut(t, normal, ms, mk):
    """Fraction of a tangential motion t (> 0) that Coulomb friction removes for a normal
    correction ``normal`` (both as displacements or both as speeds): all of it below ms·normal
    (static), else mk·normal of it."""
    return 1.0 if t < ms * normal else min(mk * normal / t, 1.0)


@kernel
def plane_push(p, x, dp, shape, shape_prev, soft, i, nx, ny, nz, height, relax):
    """Push particle i out of the plane {n·x = height} by its ellipsoid support distance; soft
    particles move in place, rigid ones into ``dp`` (for the fit). Returns (depth, push): the
    penetration and the normal correction applied (both 0 if clear).

    A soft particle's motion into the plane this substep is stopped fully, but a penetration it
    already had at the substep's start x only by the fraction ``relax``: pushed out at once, a
    body that starts inside the ground (or is pressed in by another) passes the push-out on to
    its whole shape as a jump of penetration / h. That old penetration is measured with the
    particle's orientation of a substep ago (``shape_prev``, the one its last push-out used):
    what the particle's turning has pressed into the plane since is the motion of its contact
    point, pushed out at once (see the module docstring). The push, not the depth, is the
    contact's normal impulse × h / m, so it is what friction is limited by."""
    sup = support(shape, i, nx, ny, nz)
    d = nx * p[i, 0] + ny * p[i, 1] + nz * p[i, 2] - height - sup
    if d >= 0.0:
        return 0.0, 0.0
    pen = -d
    if soft[i]:
        old = height + support(shape_prev, i, nx, ny, nz) - (nx * x[i, 0] + ny * x[i, 1] + nz * x[i, 2])
        push = pen
        if old > 0.0:  # the residual (1 − relax)·old is the substep's target: idempotent
            push = max(pen - (1.0 - relax) * old, 0.0)
        p[i, 0] += push * nx
        p[i, 1] += push * ny
        p[i, 2] += push * nz
        return pen, push
    dp[i, 0] += pen * nx
    dp[i, 1] += pen * ny
    dp[i, 2] += pen * nz
    return pen, pen


@kernel
def plane_restitution(v, v_pre, i, nx, ny, nz, e, rest_speed, shape0, shape1, inv_h, ms, mk):
    """Set particle i's normal velocity to −e × its approach speed before the solve (0 below
    ``rest_speed``) plus the rate its support along n grew this substep (from ``shape0`` to
    ``shape1``, × ``inv_h`` = 1/h; a shrinking support adds nothing); returns False (and changes
    nothing) when it was not approaching.

    The normal speed dv this adds is an impulse of the contact like the position solve's push,
    so Coulomb friction goes with it: the tangential velocity stops if below ms·dv, else drops
    by mk·dv. Without it the friction of an impact depended on where in its substep the contact
    began: the push-out (and its friction) covers only the motion past the plane, and the rest
    of the approach speed was removed here, frictionless (a soft box landing while sliding kept
    1.19…1.26 m/s of its 2 m/s at 64…512 substeps per frame, in no order)."""
    vpre = nx * v_pre[i, 0] + ny * v_pre[i, 1] + nz * v_pre[i, 2]
    if not vpre < 0.0:
        return False
    if -vpre <= rest_speed:
        e = 0.0
    rise = max(support(shape1, i, nx, ny, nz) - support(shape0, i, nx, ny, nz), 0.0) * inv_h
    vn = nx * v[i, 0] + ny * v[i, 1] + nz * v[i, 2]
    dv = -e * vpre + rise - vn
    v[i, 0] += dv * nx
    v[i, 1] += dv * ny
    v[i, 2] += dv * nz
    if dv > 0.0 and (ms > 0.0 or mk > 0.0):
        vn += dv
        tx = v[i, 0] - vn * nx
        ty = v[i, 1] - vn * ny
        tz = v[i, 2] - vn * nz
        t = math.sqrt(tx * tx + ty * ty + tz * tz)
        if t > 0.0:
            f = coulomb_cut(t, dv, ms, mk)
            v[i, 0] -= f * tx
            v[i, 1] -= f * ty
            v[i, 2] -= f * tz
    return True


@kernel
def plane_friction(p, x, dp, soft, i, push, nx, ny, nz, ms, mk):
    """Position-level Coulomb friction of particle i pushed out by ``push`` along the plane's
    normal n: the tangential motion this substep is undone if below ms·push (static), else cut by
    mk·push."""
    ddx = p[i, 0] - x[i, 0]
    ddy = p[i, 1] - x[i, 1]
    ddz = p[i, 2] - x[i, 2]
    if not soft[i]:
        ddx += dp[i, 0]
        ddy += dp[i, 1]
        ddz += dp[i, 2]
    dn = ddx * nx + ddy * ny + ddz * nz
    tx = ddx - dn * nx
    ty = ddy - dn * ny
    tz = ddz - dn * nz
    t = math.sqrt(tx * tx + ty * ty + tz * tz)
    if t == 0.0:
        return
    f = coulomb_cut(t, push, ms, mk)
    if soft[i]:
        p[i, 0] -= f * tx
        p[i, 1] -= f * ty
        p[i, 2] -= f * tz
    else:
        dp[i, 0] -= f * tx
        dp[i, 1] -= f * ty
        dp[i, 2] -= f * tz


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
def build_grid(x, inv_cell, mask, cells, keys, starts, order):
    """Counting sort of particles by hashed cell (serial, O(N), deterministic)."""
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
    fill = starts[:-1].copy()
    for i in range(n):
        key = keys[i]
        order[fill[key]] = i
        fill[key] += 1


@kernel
def _neighbour_cell(i, o, cells, starts, mask):
    """Entry range in the grid's ``order`` of neighbour cell o (0..26, x slowest) of particle
    i's cell; the entries include other cells that share its hash (see :func:`_in_cell`)."""
    key = _hash(cells[i, 0] + o // 9 - 1, cells[i, 1] + (o // 3) % 3 - 1, cells[i, 2] + o % 3 - 1,
                mask)
    return starts[key], starts[key + 1]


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
#: (25°/45°, 30°/50°) lets faces lean on particles further across them and made the stack
#: example chaotic (its reference 4–6 % from one twice as fine); 15°/35° measured gaps up to
#: 2 mm too large between pairs offset across two flat faces (see the module docstring).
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
def mirrored_candidates(cand_j, cand_count, keep):
    """keep[i, c]: whether particle i's candidate c (particle j) also lists i. The narrow phase
    is symmetric, so every pair is in both tables unless one of them was full and dropped it;
    the contacts between bodies then need both sides (the rigid passes act on a soft partner
    through its own table), so :func:`drop_unmirrored` removes the one-sided ones."""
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
def drop_unmirrored(cand_j, cand_n, cand_h, cand_gap, cand_count, keep, overflow):
    """Compacts each particle's table to the candidates :func:`mirrored_candidates` kept (in
    order); the dropped ones count in ``overflow``."""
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
def _rest_excluded(i, j, bound, nbr_ptr, nbr_idx, x_rest, self_exclusion):
    """Whether two particles of one body are near each other at rest or graph neighbours:
    their clusters keep them apart, no self contact between them."""
    rx = x_rest[j, 0] - x_rest[i, 0]
    ry = x_rest[j, 1] - x_rest[i, 1]
    rz = x_rest[j, 2] - x_rest[i, 2]
    rb = self_exclusion * (bound[i] + bound[j])
    if rx * rx + ry * ry + rz * rz < rb * rb:
        return True
    return _is_neighbour(i, j, nbr_ptr, nbr_idx)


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
def _keep(i, count, lost, j, nx, ny, nz, hs, gap, cand_j, cand_n, cand_h, cand_gap):
    """Adds candidate j of particle i; when the table is full, it replaces the shallowest one
    (largest gap, then highest index) if it is deeper, so the kept set does not depend on
    the order the candidates come in. Returns the new (count, dropped)."""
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
def _particle_contacts(i, x, v, shape, bound, cells, keys, starts, order, mask, body_s, self_s, active,
                       nbr_ptr, nbr_idx, x_rest, inv_m, h, margin, normal_iterations, self_exclusion,
                       self_j, self_count, use_lists, scan_grid, face_n, use_faces, cand_j, cand_n,
                       cand_h, cand_gap, cand_count, overflow):
    """Candidates of particle i (the body of :func:`find_contacts`)."""
    count = 0
    lost = 0
    if not active[i]:
        cand_count[i] = 0
        overflow[i] = 0
        return
    if scan_grid:
        for o in range(27):
            lo, hi = _neighbour_cell(i, o, cells, starts, mask)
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
                    if _rest_excluded(i, j, bound, nbr_ptr, nbr_idx, x_rest,
                                      self_exclusion):
                        continue
                ok, nx, ny, nz, hs, gap = _narrow_phase(i, j, x, v, shape, bound, body_s,
                                                        h, margin, normal_iterations, face_n,
                                                        use_faces)
                if ok:
                    count, lost = _keep(i, count, lost, j, nx, ny, nz, hs, gap, cand_j,
                                        cand_n, cand_h, cand_gap)
    if use_lists:
        for c in range(self_count[i]):
            j = np.int64(self_j[i, c])
            ok, nx, ny, nz, hs, gap = _narrow_phase(i, j, x, v, shape, bound, body_s, h, margin,
                                                    normal_iterations, face_n, use_faces)
            if ok:
                count, lost = _keep(i, count, lost, j, nx, ny, nz, hs, gap, cand_j, cand_n,
                                    cand_h, cand_gap)
    # candidate order = ascending j, whatever the hash layout (sums in a fixed order)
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
    cand_count[i] = count
    overflow[i] = lost


@parallel_kernel
def find_contacts(x, v, shape, bound, cells, keys, starts, order, mask, body_s, self_s, active,
                  nbr_ptr, nbr_idx, x_rest, inv_m, h, margin, normal_iterations, self_exclusion,
                  self_j, self_count, use_lists, scan_grid, face_n, use_faces, cand_j, cand_n,
                  cand_h, cand_gap, cand_count, overflow):
    """Speculative contact candidates of every particle (both sides of each pair): from the
    hash grid (``scan_grid``) and, with ``use_lists``, the self-contact pairs from the lists of
    :func:`self_pair_lists` instead of the grid's same-body entries; with ``use_faces`` the
    normals between bodies lean towards the (N, 3) world face normals ``face_n`` (zero rows:
    none; see :func:`face_blend`). A particle keeps its
    ``contact_capacity`` deepest candidates (smallest gap, then lowest index: whatever the
    order they are found in) and counts the others as dropped."""
    n = x.shape[0]
    for i in prange(n):
        _particle_contacts(np.int64(i), x, v, shape, bound, cells, keys, starts, order, mask, body_s,
                           self_s, active, nbr_ptr, nbr_idx, x_rest, inv_m, h, margin,
                           normal_iterations, self_exclusion, self_j, self_count, use_lists,
                           scan_grid, face_n, use_faces, cand_j, cand_n, cand_h, cand_gap,
                           cand_count, overflow)


@parallel_kernel
def self_pair_lists(x, bound, cells, starts, order, mask, body_s, self_s, nbr_ptr, nbr_idx,
                    x_rest, inv_m, margin, skin, self_exclusion, self_j, self_count, overflow):
    """Verlet lists of the self contacts: for each self-colliding particle i, the particles j
    of its body that can become its self contacts while no particle strays more than skin / 2
    from its body's rigid motion since now: not near it at rest nor a graph neighbour, and
    within bound_i + bound_j + margin + skin. (In a soft body almost every particle near
    another is excluded, so rescanning the grid every substep found a handful of pairs in
    hundreds of entries per particle.) ``self_j`` (N, K) holds them, ``self_count`` their
    number, ``overflow`` the pairs that did not fit (the driver then scans the grid instead)."""
    cap = self_j.shape[1]
    for i in prange(x.shape[0]):
        count = 0
        lost = 0
        if self_s[i]:
            for o in range(27):
                lo, hi = _neighbour_cell(i, o, cells, starts, mask)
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
                    if _rest_excluded(i, j, bound, nbr_ptr, nbr_idx, x_rest,
                                      self_exclusion):
                        continue
                    if count < cap:
                        self_j[i, count] = j
                        count += 1
                    else:
                        lost += 1
        self_count[i] = count
        overflow[i] = lost


@kernel
def _pair_gap(pos, i, j, c, cand_n, cand_h):
    """Gap n·(pos_i − pos_j) − H of particle i's pair contact c with j at positions ``pos``
    (negative: overlap). One expression for every pass, so the contact counts and the
    corrections agree on which contacts are closed."""
    return (cand_n[i, c, 0] * (pos[i, 0] - pos[j, 0]) + cand_n[i, c, 1] * (pos[i, 1] - pos[j, 1])
            + cand_n[i, c, 2] * (pos[i, 2] - pos[j, 2]) - cand_h[i, c])


@kernel
def _partner_count(j, counts, skip):
    """The contact count that splits partner j's mass in a pair contact: its own, or 1 for a
    particle of an unpinned rigid body (whose pass splits the body's mass over its contacts)."""
    if skip[j]:
        return 1
    return max(counts[j], 1)


@kernel
def motion_sums(x, x_ref, body_ptr, out):
    """Per body (B, 15): Σ x_ref (3), Σ x (3) and Σ x_ref xᵀ (9, row-major), for the best rigid
    motion since ``x_ref`` (see ``Simulator._deformation``)."""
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


@parallel_kernel
def contact_counts(p, cand_j, cand_n, cand_h, cand_count, soft, skip, tolerance, seen,
                   only_seen, out):
    """Number of closed pair contacts of each particle: gap n·(p_i − p_j) − H below
    ``tolerance`` × H (and, with ``only_seen``, pushed in the substep's position solve:
    ``seen`` > 0, see :func:`pair_contacts`), leaving out a soft particle's contacts with
    ``skip``ped ones; 0 for ``skip``ped particles (their body's pass counts them)."""
    for i in prange(p.shape[0]):
        k = 0
        if not skip[i]:
            for c in range(cand_count[i]):
                if _closed(p, i, c, cand_j[i, c], cand_n, cand_h, soft, skip, tolerance, seen,
                           only_seen):
                    k += 1
        out[i] = k


@kernel
def _closed(pos, i, c, j, cand_n, cand_h, soft, skip, tolerance, seen, only_seen):
    """Whether particle i's pair contact c with j counts as closed at ``pos``: the one test of
    :func:`contact_counts` and the contacts :func:`pair_velocities` acts on, so the mass
    splitting counts exactly the contacts that are cut."""
    if skip[j] and soft[i]:
        return False
    if only_seen and seen[i, c] == 0.0:
        return False
    return _pair_gap(pos, i, j, c, cand_n, cand_h) < tolerance * cand_h[i, c]


@parallel_kernel
def pair_contacts(p, x, out, cand_j, cand_n, cand_h, cand_count, contact_w, body_s, soft, bounce,
                  mu_s, mu_k, rest_threshold, use_friction, self_relax, skip, counts, first, depth,
                  shape_prev, seen, fresh):
    """One Jacobi pass: the contact (and friction) correction of each particle from all its
    contacts, into ``out`` (the driver applies it and repeats: a particle wedged between
    several others, or a fast one against a wall of pinned particles, needs a few passes to
    resolve them all, not their mean). ``depth`` records the deepest penetration when ``first``;
    ``seen[i, c]`` the largest push of each contact over the substep's passes (reset when
    ``fresh``, the substep's first pass): the contacts that pushed, which :func:`pair_velocities`
    may cut.

    Jacobi between particles with mass splitting (Tonge et al. 2012), the same for both sides
    of a pair: each particle's mass is split over its k closed contacts (``counts``, from
    :func:`contact_counts`), so contact (i, j) with penetration C takes
    Δλ = C / (k_i w_i + k_j w_j), i moves by w_i Δλ n and j by the opposite: the pair exchanges
    equal and opposite impulses (momentum is conserved), a particle against a pinned one moves
    by the mean of its contacts' corrections, a light one against a heavy one takes its whole
    share. (A Gauss–Seidel pass over each particle's own contacts, or the mean over each one's
    own count, gave the two sides of a pair different impulses: two soft balls started half
    inside each other drove themselves to 15 m/s.) Restitution and friction take the same
    weights.

    Self contacts are frictionless: in a squeezed soft body they are mostly interior particles
    pressed together, and friction there would lock the body in its squeezed shape.

    Contacts stop the approach of the substep fully but push out an overlap that was already
    there at x by only ``self_relax`` of it per substep: a soft body squeezed by an impact would
    otherwise fire its particles apart (the "bodies fly after impacts" of the seed) when its
    non-neighbouring particles are pushed out in one substep, and bodies that start inside each
    other would jump apart at overlap / h.

    ``skip``ped particles (those of unpinned rigid bodies) are left to
    :mod:`.rigid_contacts`, and so are a soft particle's contacts with them (the body's pass
    moves both sides by equal and opposite impulses); other partners of theirs (a pinned
    body's particles) still take their own share here, with the body counted as one contact.
    """
    n = p.shape[0]
    for i in prange(n):
        wi = contact_w[i]
        out[i, 0] = 0.0
        out[i, 1] = 0.0
        out[i, 2] = 0.0
        if first:
            depth[i] = 0.0
        if fresh:
            for c in range(cand_count[i]):
                seen[i, c] = 0.0
        if wi == 0.0 or cand_count[i] == 0 or skip[i]:
            continue
        sx = 0.0
        sy = 0.0
        sz = 0.0
        for c in range(cand_count[i]):
            j = cand_j[i, c]
            if skip[j] and soft[i]:
                continue
            nx, ny, nz = cand_n[i, c, 0], cand_n[i, c, 1], cand_n[i, c, 2]
            C = _pair_gap(p, i, j, c, cand_n, cand_h)
            if C >= 0.0:
                continue
            pen = -C
            if first:
                depth[i] = max(depth[i], pen)
            weight = wi / (max(counts[i], 1) * wi + _partner_count(j, counts, skip) * contact_w[j])
            # resolve the substep's approach fully and an overlap already there at x only by
            # the fraction self_relax: the residual (1 − relax)·old is the substep's target
            # (old with the shapes of a substep ago, as on the ground: see plane_push)
            old = (support(shape_prev, i, nx, ny, nz) + support(shape_prev, j, nx, ny, nz)
                   - (nx * (x[i, 0] - x[j, 0]) + ny * (x[i, 1] - x[j, 1]) + nz * (x[i, 2] - x[j, 2])))
            push = pen
            if old > 0.0:
                push = max(pen - (1.0 - self_relax) * old, 0.0)
            normal = push  # friction's limit (a bounce is the velocity's, as on the ground)
            ux = (p[i, 0] - x[i, 0]) - (p[j, 0] - x[j, 0])
            uy = (p[i, 1] - x[i, 1]) - (p[j, 1] - x[j, 1])
            uz = (p[i, 2] - x[i, 2]) - (p[j, 2] - x[j, 2])
            un = ux * nx + uy * ny + uz * nz
            if -un > rest_threshold:
                push += max(0.5 * (bounce[i] + bounce[j]) * (-2.0 * un - pen), 0.0)
            # (an old overlap that the shape matching is already opening faster than relax
            # gets no push: it is not the push-out's speed, so the velocity pass leaves it)
            seen[i, c] = max(seen[i, c], push)
            sx += weight * push * nx
            sy += weight * push * ny
            sz += weight * push * nz
            if use_friction and body_s[i] != body_s[j]:
                tx = ux - un * nx
                ty = uy - un * ny
                tz = uz - un * nz
                t = math.sqrt(tx * tx + ty * ty + tz * tz)
                if t > 0.0:
                    ms = 0.5 * (mu_s[i] + mu_s[j])
                    mk = 0.5 * (mu_k[i] + mu_k[j])
                    f = coulomb_cut(t, normal, ms, mk)
                    sx -= weight * f * tx
                    sy -= weight * f * ty
                    sz -= weight * f * tz
        out[i, 0] = sx
        out[i, 1] = sy
        out[i, 2] = sz


@parallel_kernel
def apply_pair_corrections(p, dp, out, soft, first):
    """A pass of :func:`pair_contacts`: soft particles move by it; the others (a pinned
    body's, which do not move until the body fit) add the ``first`` pass's to their contact
    corrections ``dp`` (the later passes see the same penetration again)."""
    for i in prange(p.shape[0]):
        for k in range(3):
            if soft[i]:
                p[i, k] += out[i, k]
            elif first:
                dp[i, k] += out[i, k]


@parallel_kernel
def pair_velocities(x, v, v_pre, v_snap, cand_j, cand_n, cand_h, cand_count, contact_w, soft,
                    bounce, rest_speed, skip, counts, shape0, shape1, inv_h, seen, tolerance,
                    out):
    """Velocity pass of the pair contacts of particles (not ``skip``ped ones): the position
    solve's push-out gives no speed.

    For each contact that pushed in the position solve (``seen``, from :func:`pair_contacts`)
    and is still closed at the end positions (gap below ``tolerance`` × the summed supports), the
    relative normal velocity after the solve, n·(v_i − v_j) (``v_snap``, a copy), is cut to
    its target: e × the approach speed for a contact that approached before the solve
    (``v_pre``; 0 below ``rest_speed``), the separation speed it had for one that did not, plus
    the rate the pair's support H(n) grew this substep (``shape0`` → ``shape1``). Only
    a separation faster than the target is cut (a contact pushes, never pulls), particle i by
    w_i / (k_i w_i + k_j w_j) of it with the two sides' closed-contact ``counts`` (mass
    splitting, equal and opposite as in :func:`pair_contacts`), into ``out`` (then copied to v
    by the driver). It only removes speed, so it cannot add energy: an overlap pushed out in
    one short substep used to leave at overlap / h and fire a rigid body off a soft one. A soft
    particle's contacts with ``skip``ped ones (unpinned rigid bodies) are left out: the body's
    pass pushes both sides, and a cut on one side only would not conserve momentum.

    Only contacts that pushed: a pair merely touching (within the 1 %) while the shape matching
    drives it apart was held at its old separation speed every substep, so it could part only
    by the solve's h² of motion per substep — the finer the substeps, the longer it stuck (a
    bunny's particle at its rebound was held 2 ms and then snapped off at 1 m/s, later at every
    doubling of 1024…4096 substeps per frame, and the drop did not converge)."""
    n = x.shape[0]
    for i in prange(n):
        out[i, 0] = v_snap[i, 0]
        out[i, 1] = v_snap[i, 1]
        out[i, 2] = v_snap[i, 2]
        wi = contact_w[i]
        if wi == 0.0 or skip[i] or cand_count[i] == 0:
            continue
        sx = 0.0
        sy = 0.0
        sz = 0.0
        for c in range(cand_count[i]):
            j = cand_j[i, c]
            # pushed in the solve (else its speed is the shape matching's) and still closed
            if not _closed(x, i, c, j, cand_n, cand_h, soft, skip, tolerance, seen, True):
                continue
            nx, ny, nz = cand_n[i, c, 0], cand_n[i, c, 1], cand_n[i, c, 2]
            un = (nx * (v_pre[i, 0] - v_pre[j, 0]) + ny * (v_pre[i, 1] - v_pre[j, 1])
                  + nz * (v_pre[i, 2] - v_pre[j, 2]))
            target = un
            if un < 0.0:
                target = 0.0 if -un <= rest_speed else -0.5 * (bounce[i] + bounce[j]) * un
            target += max(support(shape1, i, nx, ny, nz) + support(shape1, j, nx, ny, nz)
                          - support(shape0, i, nx, ny, nz) - support(shape0, j, nx, ny, nz), 0.0) * inv_h
            vn = (nx * (v_snap[i, 0] - v_snap[j, 0]) + ny * (v_snap[i, 1] - v_snap[j, 1])
                  + nz * (v_snap[i, 2] - v_snap[j, 2]))
            if vn > target:
                d = (target - vn) * wi / (max(counts[i], 1) * wi
                                          + _partner_count(j, counts, skip) * contact_w[j])
                sx += d * nx
                sy += d * ny
                sz += d * nz
        out[i, 0] += sx
        out[i, 1] += sy
        out[i, 2] += sz
