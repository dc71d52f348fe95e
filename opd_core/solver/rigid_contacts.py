"""Contacts of rigid bodies at body level: XPBD rigid-body contacts (Müller et al. 2020).

A rigid body (stiffness 1, no pins) is corrected as a body, not through its particles. Every
particle i whose ellipsoid reaches past a contact constraint n·c_i ≥ level (the ground, its
collider plane, or a pair contact with a particle of another body, see :func:`contact_row`) is a
contact at the ellipsoid's support point s_i = c_i − M_i n / √(nᵀM_i n) (M_i = R D² Rᵀ, see
:mod:`.contacts`), with lever arm r = s_i − T about the body's mass centre T. Results do not
depend on the thread count:

- position passes (:func:`rigid_body_contacts`, one thread per body, Jacobi: every correction
  of a pass from the same pose): the penetration d is removed by Δλ = d / (n·w + w_j) along n,
  with the generalized inverse mass w = 1/m + (r × n)ᵀ I⁻¹ (r × n) (eq. 2–4 of the paper, zero
  compliance) split over the body's n contacts (mass splitting, Tonge et al. 2012) and the
  other side's w_j, their sum applied as T += ΣΔλ n / m and q += ½ (I⁻¹ Σ r × Δλ n, 0) ⊗ q;
  then static friction of resting contacts (§3.5): the tangential motion of the contact point
  over the substep is undone when the impulse it needs is below μ_s × the contact's λ. A soft
  partner is moved by the opposite impulse (:func:`soft_partner_pushes`), with Coulomb's
  dynamic friction at position level;
- velocity pass after the update (§3.6, :mod:`.rigid_velocities`, serial Gauss–Seidel
  over all bodies): sequential impulses from the velocity before the solve (a push-out gives no
  speed): restitution e·ṽ_n for impacts (0 below 2|g|h, so resting contacts stay quiet), and
  Coulomb friction on the whole-substep normal impulse; a contact between two rigid bodies
  gives both equal and opposite impulses. Soft partners act through their push;
- shock propagation through stacks (Guendelman et al. 2003, :func:`rigid_levels`,
  :func:`rigid_shock_positions` and the end of the velocity pass): level by level
  from the ground up, each body against the ones below it held fixed, so the ground carries
  a heavy body resting on a light one.

Why not the particles: a least-squares fit of the body to pushed-out particles pins each contact
point (it acts like infinite friction even on a frictionless ground, and a tilted box would
slide sideways by a different amount at every substep count). Here a frictionless contact only pushes
along n, so the mass centre of a body on a frictionless ground moves only along n, and with
friction the Coulomb limits decide; as substeps grow the motion converges.
"""

from __future__ import annotations

import math

from ..jit import kernel, parallel_kernel, prange
from .supports import hold_factor, keep_out
from .linalg import quat_mul, quat_normalize, quat_to_mat, set_rigid_pose, support


@kernel
def inv_inertia_apply(inv_i, b, r00, r01, r02, r10, r11, r12, r20, r21, r22, x, y, z):
    """I_world⁻¹ (x, y, z) = R I_rest⁻¹ Rᵀ (x, y, z) for body b."""
    lx = r00 * x + r10 * y + r20 * z
    ly = r01 * x + r11 * y + r21 * z
    lz = r02 * x + r12 * y + r22 * z
    ax = inv_i[b, 0, 0] * lx + inv_i[b, 0, 1] * ly + inv_i[b, 0, 2] * lz
    ay = inv_i[b, 1, 0] * lx + inv_i[b, 1, 1] * ly + inv_i[b, 1, 2] * lz
    az = inv_i[b, 2, 0] * lx + inv_i[b, 2, 1] * ly + inv_i[b, 2, 2] * lz
    return (r00 * ax + r01 * ay + r02 * az, r10 * ax + r11 * ay + r12 * az,
            r20 * ax + r21 * ay + r22 * az)


@kernel
def contact_point(shape, i, cx, cy, cz, nx, ny, nz):
    """Support point of ellipsoid i (centre c) in direction −n, and its support distance."""
    m00, m01, m02 = shape[i, 0], shape[i, 1], shape[i, 2]
    m11, m12, m22 = shape[i, 3], shape[i, 4], shape[i, 5]
    mx = m00 * nx + m01 * ny + m02 * nz
    my = m01 * nx + m11 * ny + m12 * nz
    mz = m02 * nx + m12 * ny + m22 * nz
    sup = math.sqrt(max(nx * mx + ny * my + nz * mz, 0.0))
    if sup > 0.0:
        inv = 1.0 / sup
        return cx - mx * inv, cy - my * inv, cz - mz * inv, sup
    return cx, cy, cz, 0.0


@kernel
def generalized_inverse_mass(inv_mass, inv_i, b, rot, rx, ry, rz, ux, uy, uz):
    """w = 1/m + (r × u)ᵀ I⁻¹ (r × u) for a unit direction u at lever arm r."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = rot
    kx = ry * uz - rz * uy
    ky = rz * ux - rx * uz
    kz = rx * uy - ry * ux
    ax, ay, az = inv_inertia_apply(inv_i, b, r00, r01, r02, r10, r11, r12, r20, r21, r22, kx, ky, kz)
    return inv_mass + kx * ax + ky * ay + kz * az


@kernel
def particle_centre(poses, rest_rel, b, i):
    """Centre of rigid particle i of body b at the body's pose, and the body's rotation."""
    body_centre = poses.centre
    body_quat = poses.quat
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = quat_to_mat(
        body_quat[b, 0], body_quat[b, 1], body_quat[b, 2], body_quat[b, 3])
    bx, by, bz = rest_rel[i, 0], rest_rel[i, 1], rest_rel[i, 2]
    return (body_centre[b, 0] + r00 * bx + r01 * by + r02 * bz,
            body_centre[b, 1] + r10 * bx + r11 * by + r12 * bz,
            body_centre[b, 2] + r20 * bx + r21 * by + r22 * bz,
            (r00, r01, r02, r10, r11, r12, r20, r21, r22))


@kernel
def _body_increment(inv_mass, inv_i, b, rot, px, py, pz, lx, ly, lz, scale):
    """Displacement scale·P/m and rotation vector I⁻¹ (scale·L) of body b for a summed impulse
    P with moment L."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = rot
    tx, ty, tz = inv_inertia_apply(inv_i, b, r00, r01, r02, r10, r11, r12, r20, r21, r22,
                                    scale * lx, scale * ly, scale * lz)
    return scale * px * inv_mass, scale * py * inv_mass, scale * pz * inv_mass, tx, ty, tz


@kernel
def _apply_body_correction(poses, inv_mass, inv_i, b, rot, px, py, pz, lx, ly, lz, scale):
    """T += scale·P/m; q += ½ (scale·I⁻¹ L, 0) ⊗ q for a summed impulse P with moment L."""
    body_centre = poses.centre
    body_quat = poses.quat
    dx, dy, dz, tx, ty, tz = _body_increment(inv_mass, inv_i, b, rot, px, py, pz, lx, ly, lz, scale)
    body_centre[b, 0] += dx
    body_centre[b, 1] += dy
    body_centre[b, 2] += dz
    qw, qx, qy, qz = body_quat[b, 0], body_quat[b, 1], body_quat[b, 2], body_quat[b, 3]
    dw, dx, dy, dz = quat_mul(0.0, tx, ty, tz, qw, qx, qy, qz)
    qw, qx, qy, qz = quat_normalize(qw + 0.5 * dw, qx + 0.5 * dx, qy + 0.5 * dy, qz + 0.5 * dz)
    body_quat[b, 0] = qw
    body_quat[b, 1] = qx
    body_quat[b, 2] = qy
    body_quat[b, 3] = qz


#: Rows of a particle's contact table: 0 the ground, 1 its collider plane, 2.. its pair contacts.
GROUND_ROW = 0
PLANE_ROW = 1
PAIR_ROW = 2


@kernel
def contact_row(i, k, ground, planes, pairs, props, p, shape):
    """Contact row k of particle i: (found, n, level, w_other, j, μ_s, μ_k, e).

    The constraint is n·c_i ≥ level on the particle's centre c_i: for a plane {n·y = height}
    level = height + (i's support distance along n); for a pair with particle j (normal n from
    j to i, summed supports H, see :mod:`.contacts`) level = n·p_j + H. ``w_other`` is the
    other side's inverse mass (0 for a plane), j = −1 for a plane."""
    mu_s = props.mu_s
    mu_k = props.mu_k
    bounce = props.bounce
    if k == GROUND_ROW:
        if not ground.use:
            return False, 0.0, 0.0, 1.0, 0.0, 0.0, -1, 0.0, 0.0, 0.0
        gnx = ground.nx
        gny = ground.ny
        gnz = ground.nz
        sup = support(shape, i, gnx, gny, gnz)
        return (True, gnx, gny, gnz, ground.height + sup, 0.0, -1, 0.5 * (mu_s[i] + ground.mu_s),
                0.5 * (mu_k[i] + ground.mu_k), 0.5 * (bounce[i] + ground.bounce))
    if k == PLANE_ROW:
        plane = planes.plane
        plane_mu = planes.mu
        if plane.shape[0] == 0 or not math.isfinite(plane[i, 3]):
            return False, 0.0, 0.0, 1.0, 0.0, 0.0, -1, 0.0, 0.0, 0.0
        nx, ny, nz = plane[i, 0], plane[i, 1], plane[i, 2]
        sup = support(shape, i, nx, ny, nz)
        return (True, nx, ny, nz, plane[i, 3] + sup, 0.0, -1, 0.5 * (mu_s[i] + plane_mu[i, 0]),
                0.5 * (mu_k[i] + plane_mu[i, 1]), 0.5 * bounce[i])
    c = k - PAIR_ROW
    if pairs.count.shape[0] == 0 or c >= pairs.count[i]:
        return False, 0.0, 0.0, 1.0, 0.0, 0.0, -1, 0.0, 0.0, 0.0
    j = pairs.j[i, c]
    nx, ny, nz = pairs.n[i, c, 0], pairs.n[i, c, 1], pairs.n[i, c, 2]
    level = nx * p[j, 0] + ny * p[j, 1] + nz * p[j, 2] + pairs.h[i, c]
    return (True, nx, ny, nz, level, props.contact_w[j], j, 0.5 * (mu_s[i] + mu_s[j]),
            0.5 * (mu_k[i] + mu_k[j]), 0.5 * (bounce[i] + bounce[j]))


@kernel
def _partner_inverse_mass(j, bo, q0, p, bodies, sx, sy, sz, nx, ny, nz):
    """Generalized inverse mass along n of rigid body ``bo`` at the contact point s, its
    particle j at p_j (its pose of this pass is being written by its own thread, so its
    rotation is taken at the substep's start, ``q0``): with it the two sides' shares of a
    contact add up to at most one (the partner's plain 1/m let both overshoot)."""
    rot = quat_to_mat(q0[bo, 0], q0[bo, 1], q0[bo, 2], q0[bo, 3])
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = rot
    rest_rel = bodies.rest_rel
    bx, by, bz = rest_rel[j, 0], rest_rel[j, 1], rest_rel[j, 2]
    rx = sx - (p[j, 0] - (r00 * bx + r01 * by + r02 * bz))
    ry = sy - (p[j, 1] - (r10 * bx + r11 * by + r12 * bz))
    rz = sz - (p[j, 2] - (r20 * bx + r21 * by + r22 * bz))
    return generalized_inverse_mass(1.0 / bodies.mass[bo], bodies.inv_inertia, bo, rot, rx, ry, rz,
                                     nx, ny, nz)


@kernel
def table_rows(i, pairs):
    """Rows of particle i's contact table: the two planes and its pair candidates."""
    if pairs.count.shape[0] == 0:
        return PAIR_ROW
    return PAIR_ROW + pairs.count[i]


@parallel_kernel
def rigid_contact_candidates(x, v, shape, bodies, ground, planes, pairs, h, margin, rows):
    """The particles of each active rigid body that can touch something this substep, listed
    in the body's own segment of ``near`` (``near_count[b]`` of them from ``body_ptr[b]``): those
    whose ellipsoid is within twice their substep's motion plus ``margin`` of the ground, those
    with a collider plane and those with pair candidates. The passes then visit only them (a
    10k-particle rigid bunny on the ground touches it with a few dozen). Their rows of ``lam``
    start the substep at 0 (the passes read and write only these)."""
    body_ptr = bodies.ptr
    body_unpinned_rigid = bodies.unpinned_rigid
    use_ground = ground.use
    gnx = ground.nx
    gny = ground.ny
    gnz = ground.nz
    g_height = ground.height
    plane = planes.plane
    cand_count = pairs.count
    lam = rows.lam
    row_held = rows.held
    near = rows.near
    near_count = rows.near_count
    has_planes = plane.shape[0] > 0
    has_pairs = cand_count.shape[0] > 0
    for b in prange(body_ptr.shape[0] - 1):
        near_count[b] = 0
        if not body_unpinned_rigid[b]:
            continue
        lo = body_ptr[b]
        count = 0
        for i in range(lo, body_ptr[b + 1]):
            close = (has_planes and math.isfinite(plane[i, 3])) or (has_pairs and cand_count[i] > 0)
            if not close and use_ground:
                speed = math.sqrt(v[i, 0] * v[i, 0] + v[i, 1] * v[i, 1] + v[i, 2] * v[i, 2])
                gap = (gnx * x[i, 0] + gny * x[i, 1] + gnz * x[i, 2] - g_height
                       - support(shape, i, gnx, gny, gnz))
                close = gap < 2.0 * speed * h + margin
            if close:
                near[lo + count] = i
                count += 1
                for k in range(table_rows(i, pairs)):
                    lam[i, k] = 0.0
                    row_held[i, k] = 1.0
        near_count[b] = count


@parallel_kernel
def rigid_body_contacts(bodies, props, ground, planes, pairs, start, shape, p, x, v, poses, rows,
                        supports, rest_speed, relax, first):
    """One Jacobi pass over the contacts of every active rigid body (module docstring): the
    ground, its collider planes and its pair contacts with other bodies. A pass computes every
    contact's correction from the same pose (the normal ones, then the static-friction ones),
    so the result does not depend on the order of the particles: a box resting on its face
    stays level (one Gauss–Seidel pass in particle order tipped it, and it walked sideways).
    The body's mass is split over its n contacts (Tonge et al. 2012): each takes
    Δλ = C / (n·w + w_j) and the body moves by their sum, which for a plane is the mean of the
    single-contact corrections, and lets a light partner take its whole share in one pass (the
    mean would give each of n soft partners only 1/n of it). The driver calls it a few times per
    iteration and moves the rigid particles to their new poses in between, so every body sees
    the others where they went (``p`` of the others is only read here).

    A pair contact with particle j is two-body XPBD (w_j the other side's inverse mass).
    Another rigid body moves by its own share in its own pass. A soft
    partner is moved by *this* pass, by the opposite impulse: ``row_impulse`` (N, R, 3) sums
    the impulse the body took from each soft row in this iteration (reset when ``first``), the
    partner counts as displaced by −w_j × that (so the passes converge to the two-body
    solution), and :func:`soft_partner_pushes` moves it there afterwards: equal and opposite,
    so momentum is conserved (the soft side solving its share by itself, against the body's
    pose, would not conserve it). Against a soft partner an
    overlap that was already there at the substep's start is pushed out by the fraction
    ``relax`` (as between particles, :func:`.contacts.pair_contacts`): the partner's velocity
    comes from its positions. A soft partner that a static surface carries (``supports``) is
    held against a push towards it, as between particles (:func:`.supports.hold_factor`), and
    so is the body's particle against a soft partner pushing it towards what carries it.

    ``rows.lam`` (N, R) accumulates each contact's normal λ (kg·m) over the substep,
    ``rows.depth`` the deepest penetration, ``rows.body_depth`` (B,) each body's deepest
    penetration in this pass (before its correction: the driver repeats the passes until it is
    small); ``rows.scratch`` (N, R) is work space; ``x`` holds
    the positions and ``v`` the velocities before the solve (gravity included), for telling
    impacts from resting contacts."""
    body_ptr = bodies.ptr
    body_unpinned_rigid = bodies.unpinned_rigid
    body_mass = bodies.mass
    body_s = props.body
    soft = props.soft
    cand_h = pairs.h
    lam = rows.lam
    scratch = rows.scratch
    near = rows.near
    near_count = rows.near_count
    row_impulse = rows.impulse
    soft_push = rows.soft_push
    depth = rows.depth
    body_depth = rows.body_depth
    row_held = rows.held
    body_centre = poses.centre
    body_quat = poses.quat
    for b in prange(body_ptr.shape[0] - 1):
        body_depth[b] = 0.0
        if not body_unpinned_rigid[b]:
            continue
        inv_mass = 1.0 / body_mass[b]
        lo = body_ptr[b]
        if first:
            for a in range(lo, lo + near_count[b]):
                i = near[a]
                for k in range(table_rows(i, pairs)):
                    for c in range(3):
                        row_impulse[i, k, c] = 0.0
        rot = quat_to_mat(body_quat[b, 0], body_quat[b, 1], body_quat[b, 2], body_quat[b, 3])
        # normal corrections: the penetrations first (their count splits the body's mass) ...
        count = 0
        for a in range(lo, lo + near_count[b]):
            i = near[a]
            for k in range(table_rows(i, pairs)):
                scratch[i, k] = 0.0
                found, nx, ny, nz, level, w_o, j, _ms, _mk, _e = contact_row(
                    i, k, ground, planes, pairs, props, p, shape)
                if not found or (j >= 0 and body_s[j] == b):
                    continue
                cx, cy, cz, _rot = particle_centre(poses, bodies.rest_rel, b, i)
                pen = level - (nx * cx + ny * cy + nz * cz)
                if j >= 0 and soft[j]:
                    # the partner where this pass's impulses put it, and an old overlap only
                    # by the fraction relax (a fixed target of the substep)
                    pen -= w_o * (nx * row_impulse[i, k, 0] + ny * row_impulse[i, k, 1]
                                  + nz * row_impulse[i, k, 2])
                    depth[i] = max(depth[i], pen)
                    old = cand_h[i, k - PAIR_ROW] - (nx * (x[i, 0] - x[j, 0]) + ny * (x[i, 1] - x[j, 1])
                                                     + nz * (x[i, 2] - x[j, 2]))
                    if old > 0.0:
                        pen -= (1.0 - relax) * old
                if pen > 0.0:
                    depth[i] = max(depth[i], pen)
                    body_depth[b] = max(body_depth[b], pen)
                    scratch[i, k] = pen
                    count += 1
        if count == 0:
            continue
        # ... then Δλ = d / (count·w + w_j) each, their sum applied (mass splitting)
        px, py, pz, mx, my, mz = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        spx, spy, spz, smx, smy, smz = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        for a in range(lo, lo + near_count[b]):
            i = near[a]
            for k in range(table_rows(i, pairs)):
                pen = scratch[i, k]
                if not pen > 0.0:
                    continue
                found, nx, ny, nz, level, w_o, j, _ms, _mk, _e = contact_row(
                    i, k, ground, planes, pairs, props, p, shape)
                cx, cy, cz, _rot = particle_centre(poses, bodies.rest_rel, b, i)
                sx, sy, sz, _sup = contact_point(shape, i, cx, cy, cz, nx, ny, nz)
                rx = sx - body_centre[b, 0]
                ry = sy - body_centre[b, 1]
                rz = sz - body_centre[b, 2]
                # how freely the soft partner and the body move in this contact: what carries
                # them (.supports) may hold either against the other's push
                held = 1.0
                free = 1.0
                if j >= 0 and not soft[j] and body_unpinned_rigid[body_s[j]]:
                    w_o = _partner_inverse_mass(j, body_s[j], start.quat, p, bodies, sx, sy, sz,
                                                nx, ny, nz)
                elif j >= 0 and soft[j]:
                    held = hold_factor(supports, j, -1, -nx, -ny, -nz)
                    free = hold_factor(supports, i, j, nx, ny, nz)
                    w_o *= held
                row_held[i, k] = held
                w_b = free * count * generalized_inverse_mass(inv_mass, bodies.inv_inertia, b,
                                                              rot, rx, ry, rz, nx, ny, nz)
                if w_b + w_o == 0.0:
                    scratch[i, k] = 0.0  # both held: nothing moves
                    continue
                dl = pen / (w_b + w_o)
                scratch[i, k] = dl
                lam[i, k] += dl
                px, py, pz, mx, my, mz = _add_impulse(px, py, pz, mx, my, mz, rx, ry, rz,
                                                      free * dl * nx, free * dl * ny,
                                                      free * dl * nz)
                if j >= 0 and soft[j]:
                    # the part of the impulse that moves the partner (what a static surface
                    # holds moves the surface, not it); the body feels the partner's springs
                    # through that push (it becomes velocity, rigid_body_velocities), and what
                    # the surface holds is a push-out, which gives no speed
                    row_impulse[i, k, 0] += held * dl * nx
                    row_impulse[i, k, 1] += held * dl * ny
                    row_impulse[i, k, 2] += held * dl * nz
                    if held == 1.0:
                        spx, spy, spz, smx, smy, smz = _add_impulse(
                            spx, spy, spz, smx, smy, smz, rx, ry, rz, free * dl * nx,
                            free * dl * ny, free * dl * nz)
        _record_push(soft_push, b, inv_mass, bodies.inv_inertia, rot, spx, spy, spz, smx, smy, smz,
                     1.0)
        _apply_body_correction(poses, inv_mass, bodies.inv_inertia, b, rot, px, py, pz, mx, my, mz,
                               1.0)
        # static friction of resting contacts (impacts: see rigid_body_velocities): the rows
        # that hold first (an undone slip within μ_s × the normal λ it would have with the
        # body's mass split over the normal corrections' count), whose count then splits it
        rot = quat_to_mat(body_quat[b, 0], body_quat[b, 1], body_quat[b, 2], body_quat[b, 3])
        split = 0
        for a in range(lo, lo + near_count[b]):
            i = near[a]
            for k in range(table_rows(i, pairs)):
                scratch[i, k] = 0.0
                if not (lam[i, k] > 0.0 and _has_friction(i, k, b, ground, planes, pairs, props)):
                    continue
                held, soft_row, ms, mk, w_o, ux, uy, uz, t, w, rx, ry, rz = _friction_row(
                    i, k, count, b, rot, inv_mass, bodies, props, ground, planes, pairs, start,
                    shape, p, x, v, poses, rows, rest_speed)
                if held:
                    scratch[i, k] = 1.0
                    split += 1
        if split == 0:
            continue
        px, py, pz, mx, my, mz = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        spx, spy, spz, smx, smy, smz = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        for a in range(lo, lo + near_count[b]):
            i = near[a]
            for k in range(table_rows(i, pairs)):
                if scratch[i, k] == 0.0:
                    continue
                held, soft_row, ms, mk, w_o, ux, uy, uz, t, w, rx, ry, rz = _friction_row(
                    i, k, count, b, rot, inv_mass, bodies, props, ground, planes, pairs, start,
                    shape, p, x, v, poses, rows, rest_speed)
                dlt = t / (split * w + w_o)
                if soft_row and not dlt < ms * lam[i, k]:
                    # a soft partner acts at position level only (see rigid_body_velocities):
                    # its dynamic friction too, Coulomb's μ_k λ against the slip
                    dlt = min(mk * lam[i, k], dlt)
                fx, fy, fz = -dlt * ux, -dlt * uy, -dlt * uz
                px, py, pz, mx, my, mz = _add_impulse(px, py, pz, mx, my, mz, rx, ry, rz,
                                                      fx, fy, fz)
                if soft_row:
                    row_impulse[i, k, 0] += fx
                    row_impulse[i, k, 1] += fy
                    row_impulse[i, k, 2] += fz
                    spx, spy, spz, smx, smy, smz = _add_impulse(spx, spy, spz, smx, smy, smz,
                                                                rx, ry, rz, fx, fy, fz)
        _record_push(soft_push, b, inv_mass, bodies.inv_inertia, rot, spx, spy, spz, smx, smy, smz,
                     1.0)
        _apply_body_correction(poses, inv_mass, bodies.inv_inertia, b, rot, px, py, pz, mx, my, mz,
                               1.0)


@kernel
def _friction_row(i, k, count, b, rot, inv_mass, bodies, props, ground, planes, pairs, start, shape,
                  p, x, v, poses, rows, rest_speed):
    """Friction of contact row k of particle i in a position pass: (holds, soft partner, μ_s,
    μ_k, w_j, slip direction u, slip length t, the body's inverse mass along u, lever arm).
    A row holds if it slipped (t > 0, not an impact) and, against a rigid side or a plane,
    its undone slip is within μ_s × the normal λ it would have with the body's mass split
    over the ``count`` normal corrections; against a soft partner it always acts."""
    found, nx, ny, nz, level, w_o, j, ms, mk, _e = contact_row(i, k, ground, planes, pairs, props, p,
                                                                shape)
    soft_row = j >= 0 and props.soft[j]
    ux, uy, uz, t, w, rx, ry, rz = _friction_slip(
        i, k, b, rot, inv_mass, nx, ny, nz, j, w_o, soft_row, bodies, start, poses, shape, p, x, v,
        rest_speed, rows.impulse, planes)
    held = t > 0.0 and (soft_row or t / (w + w_o) < ms * count * rows.lam[i, k])
    return held, soft_row, ms, mk, w_o, ux, uy, uz, t, w, rx, ry, rz


@kernel
def _has_friction(i, k, b, ground, planes, pairs, props):
    """Whether contact row k of particle i (of body b) takes friction in the position passes:
    static friction, and dynamic friction against soft partners (see :func:`_friction_row`)."""
    mu_s = props.mu_s
    mu_k = props.mu_k
    if k == GROUND_ROW:
        return ground.use and 0.5 * (mu_s[i] + ground.mu_s) > 0.0
    if k == PLANE_ROW:
        return planes.plane.shape[0] > 0 and 0.5 * (mu_s[i] + planes.mu[i, 0]) > 0.0
    j = pairs.j[i, k - PAIR_ROW]
    if props.body[j] == b:
        return False
    if props.soft[j]:
        return 0.5 * (mu_s[i] + mu_s[j]) > 0.0 or 0.5 * (mu_k[i] + mu_k[j]) > 0.0
    return 0.5 * (mu_s[i] + mu_s[j]) > 0.0


@parallel_kernel
def soft_partner_pushes(p, qp, radii, pairs, props, row_impulse, ground, planes):
    """Moves every soft particle by −w_j × the impulses the rigid bodies took from their
    contacts with it in this iteration (:func:`rigid_body_contacts`): the opposite of what the
    bodies got, so the pair conserves momentum — but for what a static surface the particle
    touches holds, which ``row_impulse`` leaves out, and not into a static surface
    (:func:`.supports.keep_out`)."""
    cand_j = pairs.j
    cand_count = pairs.count
    soft = props.soft
    unpinned_rigid = props.unpinned_rigid
    contact_w = props.contact_w
    for j in prange(p.shape[0]):
        if not soft[j] or contact_w[j] == 0.0:
            continue
        w = contact_w[j]
        dx = 0.0
        dy = 0.0
        dz = 0.0
        for c in range(cand_count[j]):
            i = cand_j[j, c]
            if not unpinned_rigid[i]:
                continue
            k = mirror_row(pairs, i, j)
            if k < 0:
                continue
            dx -= w * row_impulse[i, k, 0]
            dy -= w * row_impulse[i, k, 1]
            dz -= w * row_impulse[i, k, 2]
        dx, dy, dz = keep_out(ground, planes, qp, radii, p, j, dx, dy, dz)
        p[j, 0] += dx
        p[j, 1] += dy
        p[j, 2] += dz


@kernel
def _add_impulse(px, py, pz, mx, my, mz, rx, ry, rz, fx, fy, fz):
    """The sums (P, L) with impulse f added at lever arm r: P + f, L + r × f."""
    return (px + fx, py + fy, pz + fz, mx + ry * fz - rz * fy, my + rz * fx - rx * fz,
            mz + rx * fy - ry * fx)


@kernel
def _record_push(soft_push, b, inv_mass, inv_i, rot, px, py, pz, lx, ly, lz, scale):
    """Adds the body's displacement and rotation vector from its soft partners' corrections."""
    dx, dy, dz, tx, ty, tz = _body_increment(inv_mass, inv_i, b, rot, px, py, pz, lx, ly, lz, scale)
    soft_push[b, 0] += dx
    soft_push[b, 1] += dy
    soft_push[b, 2] += dz
    soft_push[b, 3] += tx
    soft_push[b, 4] += ty
    soft_push[b, 5] += tz


@kernel
def _friction_slip(i, k, b, rot, inv_mass, nx, ny, nz, j, w_o, soft_row, bodies, start, poses, shape,
                   p, x, v, rest_speed, row_impulse, planes):
    """Tangential slip of contact i over the substep relative to the other side: direction u,
    length t (0 for an impact against a rigid side or a plane, whose friction is the velocity
    pass's), the body's generalized inverse mass along u and the lever arm. The slip of the
    body-fixed material point now at the support point s is s − (T₀ + R₀ Rᵀ r) (Müller et al.
    2020, eq. 27), less particle j's motion p − x for a pair (a soft partner's including the
    impulses of this iteration it has still to take, −w_j × ``row_impulse``), less the
    collider point's motion for a plane (``planes.motion``: a box rides a moving platform)."""
    inv_i = bodies.inv_inertia
    t0 = start.centre
    q0 = start.quat
    cx, cy, cz, _rot = particle_centre(poses, bodies.rest_rel, b, i)
    sx, sy, sz, _sup = contact_point(shape, i, cx, cy, cz, nx, ny, nz)
    rx = sx - poses.centre[b, 0]
    ry = sy - poses.centre[b, 1]
    rz = sz - poses.centre[b, 2]
    ux, uy, uz = approach_velocity(start, b, rx, ry, rz)
    if j >= 0:
        ux -= v[j, 0]
        uy -= v[j, 1]
        uz -= v[j, 2]
    if not soft_row and ux * nx + uy * ny + uz * nz < -rest_speed:
        return 0.0, 0.0, 0.0, 0.0, 1.0, rx, ry, rz
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = rot
    lx = r00 * rx + r10 * ry + r20 * rz
    ly = r01 * rx + r11 * ry + r21 * rz
    lz = r02 * rx + r12 * ry + r22 * rz
    o00, o01, o02, o10, o11, o12, o20, o21, o22 = quat_to_mat(q0[b, 0], q0[b, 1], q0[b, 2], q0[b, 3])
    dx = sx - (t0[b, 0] + o00 * lx + o01 * ly + o02 * lz)
    dy = sy - (t0[b, 1] + o10 * lx + o11 * ly + o12 * lz)
    dz = sz - (t0[b, 2] + o20 * lx + o21 * ly + o22 * lz)
    if j >= 0:
        dx -= p[j, 0] - x[j, 0]
        dy -= p[j, 1] - x[j, 1]
        dz -= p[j, 2] - x[j, 2]
        if soft_row:
            dx += w_o * row_impulse[i, k, 0]
            dy += w_o * row_impulse[i, k, 1]
            dz += w_o * row_impulse[i, k, 2]
    elif k == PLANE_ROW:
        motion = planes.motion
        dx -= motion[i, 0]
        dy -= motion[i, 1]
        dz -= motion[i, 2]
    dn = dx * nx + dy * ny + dz * nz
    tx, ty, tz = dx - dn * nx, dy - dn * ny, dz - dn * nz
    t = math.sqrt(tx * tx + ty * ty + tz * tz)
    if not t > 0.0:
        return 0.0, 0.0, 0.0, 0.0, 1.0, rx, ry, rz
    ux, uy, uz = tx / t, ty / t, tz / t
    return ux, uy, uz, t, generalized_inverse_mass(inv_mass, inv_i, b, rot, rx, ry, rz, ux, uy, uz), rx, ry, rz


@kernel
def approach_velocity(start, b, rx, ry, rz):
    """Velocity of the body's motion before the solve at lever arm r."""
    pre_v = start.velocity
    pre_w = start.spin
    wx, wy, wz = pre_w[b, 0], pre_w[b, 1], pre_w[b, 2]
    return (pre_v[b, 0] + wy * rz - wz * ry, pre_v[b, 1] + wz * rx - wx * rz,
            pre_v[b, 2] + wx * ry - wy * rx)


@kernel
def mirror_row(pairs, j, i):
    """Row of particle j's table that holds its pair contact with i, or −1."""
    for c in range(pairs.count[j]):
        if pairs.j[j, c] == i:
            return PAIR_ROW + c
    return -1


@kernel
def rigid_levels(bodies, props, pairs, rows, levels):
    """Each active rigid body's level in the stack it rests in (B,): 0 for a body with a
    contact (λ > 0 in this substep) with the ground, a collider or a pinned body's particle,
    1 + the lowest level of the rigid bodies it touches otherwise, −1 for a body not resting
    on anything static (bodies colliding in the air: no shock propagation, so their momentum
    stays conserved). Returns the highest level."""
    body_ptr = bodies.ptr
    body_unpinned_rigid = bodies.unpinned_rigid
    body_s = props.body
    soft = props.soft
    contact_w = props.contact_w
    cand_j = pairs.j
    lam = rows.lam
    row_held = rows.held
    near = rows.near
    near_count = rows.near_count
    nb = body_ptr.shape[0] - 1
    for b in range(nb):
        levels[b] = -1
        if not body_unpinned_rigid[b]:
            continue
        for a in range(body_ptr[b], body_ptr[b] + near_count[b]):
            i = near[a]
            for k in range(table_rows(i, pairs)):
                if not lam[i, k] > 0.0:
                    continue
                if k < PAIR_ROW:
                    levels[b] = 0
                else:
                    j = cand_j[i, k - PAIR_ROW]
                    # static: a pinned body's particle, or a soft one its surface holds
                    if (not soft[j] and contact_w[j] == 0.0) or (soft[j] and row_held[i, k] < 1.0):
                        levels[b] = 0
    top = 0
    changed = True
    while changed:
        changed = False
        for b in range(nb):
            if levels[b] < 0:
                continue
            for a in range(body_ptr[b], body_ptr[b] + near_count[b]):
                i = near[a]
                for k in range(PAIR_ROW, table_rows(i, pairs)):
                    j = cand_j[i, k - PAIR_ROW]
                    bo = body_s[j]
                    if not body_unpinned_rigid[bo] or bo == b:
                        continue
                    closed = lam[i, k] > 0.0
                    if not closed:
                        m = mirror_row(pairs, j, i)
                        closed = m >= 0 and lam[j, m] > 0.0
                    if closed and (levels[bo] < 0 or levels[bo] > levels[b] + 1):
                        levels[bo] = levels[b] + 1
                        changed = True
    for b in range(nb):
        top = max(top, levels[b])
    return top


@kernel
def rigid_shock_positions(bodies, props, ground, planes, pairs, shape, p, qp, poses, rows, levels,
                          top, sweeps):
    """Shock propagation of the position passes (Guendelman et al. 2003): level by level from
    the ground up (:func:`rigid_levels`), each body is pushed out of the ground, colliders,
    pinned bodies and the bodies below it, those held fixed (mass split over the contacts,
    ``sweeps`` passes), and its particles follow it (``p``, ``qp``) before the next level
    reads them. Contacts with bodies at its own level or above, and with soft particles, are
    left to the regular passes. Without it a heavy box pushes a light one into the ground."""
    body_ptr = bodies.ptr
    body_unpinned_rigid = bodies.unpinned_rigid
    body_mass = bodies.mass
    inv_inertia = bodies.inv_inertia
    rest_rel = bodies.rest_rel
    q_rest = bodies.q_rest
    body_s = props.body
    soft = props.soft
    contact_w = props.contact_w
    cand_j = pairs.j
    near = rows.near
    near_count = rows.near_count
    depth = rows.depth
    body_centre = poses.centre
    body_quat = poses.quat
    for level in range(top + 1):
        for b in range(body_ptr.shape[0] - 1):
            if levels[b] != level:
                continue
            inv_mass = 1.0 / body_mass[b]
            lo = body_ptr[b]
            for _sweep in range(sweeps):
                rot = quat_to_mat(body_quat[b, 0], body_quat[b, 1], body_quat[b, 2], body_quat[b, 3])
                count = 0
                for pass_ in range(2):  # count the penetrations, then correct them
                    px, py, pz, mx, my, mz = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
                    for a in range(lo, lo + near_count[b]):
                        i = near[a]
                        for k in range(table_rows(i, pairs)):
                            if k >= PAIR_ROW:
                                j = cand_j[i, k - PAIR_ROW]
                                bo = body_s[j]
                                if soft[j] or bo == b:
                                    continue
                                if body_unpinned_rigid[bo] and not (0 <= levels[bo] < level):
                                    continue
                                if not body_unpinned_rigid[bo] and contact_w[j] != 0.0:
                                    continue
                            found, nx, ny, nz, lev, _w, _j, _ms, _mk, _e = contact_row(
                                i, k, ground, planes, pairs, props, p, shape)
                            if not found:
                                continue
                            cx, cy, cz, _rot = particle_centre(poses, bodies.rest_rel, b, i)
                            pen = lev - (nx * cx + ny * cy + nz * cz)
                            if not pen > 0.0:
                                continue
                            if pass_ == 0:
                                count += 1
                                continue
                            depth[i] = max(depth[i], pen)
                            sx, sy, sz, _sup = contact_point(shape, i, cx, cy, cz, nx, ny, nz)
                            rx = sx - body_centre[b, 0]
                            ry = sy - body_centre[b, 1]
                            rz = sz - body_centre[b, 2]
                            dl = pen / (count * generalized_inverse_mass(
                                inv_mass, inv_inertia, b, rot, rx, ry, rz, nx, ny, nz))
                            px, py, pz, mx, my, mz = _add_impulse(px, py, pz, mx, my, mz, rx, ry,
                                                                  rz, dl * nx, dl * ny, dl * nz)
                    if count == 0:
                        break
                    if pass_ == 1:
                        _apply_body_correction(poses, inv_mass, inv_inertia, b, rot, px, py, pz,
                                               mx, my, mz, 1.0)
                if count == 0:
                    break  # out of everything: the next sweeps would find nothing either
            # its particles where the body went (the next level reads them)
            for i in range(lo, body_ptr[b + 1]):
                set_rigid_pose(p, qp, q_rest, rest_rel, i, b, body_centre, body_quat)
