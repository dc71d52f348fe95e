"""Contacts of rigid bodies at body level: XPBD rigid-body contacts (Müller et al. 2020).

A rigid body (stiffness 1, no pins) is corrected as a body, not through its particles. Every
particle i whose ellipsoid reaches past a contact constraint n·c_i ≥ level (the ground, its
collider plane, or a pair contact with a particle of another body, see :func:`_row`) is a
contact at the ellipsoid's support point s_i = c_i − M_i n / √(nᵀM_i n) (M_i = R D² Rᵀ, see
:mod:`.contacts`), with lever arm r = s_i − T about the body's mass centre T. One thread per
body, in the body's fixed particle order, so results do not depend on the thread count:

- position passes (:func:`rigid_body_contacts`, Jacobi: every correction of a pass from the same
  pose, their mean applied): the penetration d is removed by Δλ = d / (w + w_j) along n, with
  the generalized inverse mass w = 1/m + (r × n)ᵀ I⁻¹ (r × n) (eq. 2–4 of the paper, zero
  compliance) and the other side's w_j, applied as T += Δλ n / m and q += ½ (I⁻¹ (r × Δλ n), 0)
  ⊗ q; then static friction of resting contacts (§3.5): the tangential motion of the contact
  point over the substep is undone when the impulse it needs is below μ_s × the contact's λ;
- velocity pass after the update (§3.6, :func:`rigid_body_velocities`): sequential impulses
  from the velocity before the solve (a push-out gives no speed): restitution e·ṽ_n for impacts
  (0 below 2|g|h, so resting contacts stay quiet), and Coulomb friction on the whole-substep
  normal impulse. Soft partners act through their push instead (see
  :func:`rigid_body_velocities`).

Why not the particles: a least-squares fit of the body to pushed-out particles pins each contact
point (it acts like infinite friction even on a frictionless ground, and a tilted box slid
sideways by a different amount at every substep count). Here a frictionless contact only pushes
along n, so the mass centre of a body on a frictionless ground moves only along n, and with
friction the Coulomb limits decide; as substeps grow the motion converges.
"""

from __future__ import annotations

import math

from ..jit import kernel, parallel_kernel, prange
from .linalg import quat_mul, quat_normalize, quat_to_mat, set_rigid_velocity, support


@kernel
def _inv_inertia_apply(inv_i, b, r00, r01, r02, r10, r11, r12, r20, r21, r22, x, y, z):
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
def _contact_point(shape, i, cx, cy, cz, nx, ny, nz):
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
def _generalized_inverse_mass(inv_mass, inv_i, b, rot, rx, ry, rz, ux, uy, uz):
    """w = 1/m + (r × u)ᵀ I⁻¹ (r × u) for a unit direction u at lever arm r."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = rot
    kx = ry * uz - rz * uy
    ky = rz * ux - rx * uz
    kz = rx * uy - ry * ux
    ax, ay, az = _inv_inertia_apply(inv_i, b, r00, r01, r02, r10, r11, r12, r20, r21, r22, kx, ky, kz)
    return inv_mass + kx * ax + ky * ay + kz * az


@kernel
def _particle_centre(body_centre, body_quat, rest_rel, b, i):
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
    tx, ty, tz = _inv_inertia_apply(inv_i, b, r00, r01, r02, r10, r11, r12, r20, r21, r22,
                                    scale * lx, scale * ly, scale * lz)
    return scale * px * inv_mass, scale * py * inv_mass, scale * pz * inv_mass, tx, ty, tz


@kernel
def _apply_body_correction(body_centre, body_quat, inv_mass, inv_i, b, rot, px, py, pz, lx, ly, lz,
                           scale):
    """T += scale·P/m; q += ½ (scale·I⁻¹ L, 0) ⊗ q for a summed impulse P with moment L."""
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
def _row(i, k, use_ground, gnx, gny, gnz, g_height, g_mu_s, g_mu_k, g_bounce, plane, plane_mu,
         cand_j, cand_n, cand_h, cand_count, soft, dp, contact_w, p, mu_s, mu_k, bounce, shape):
    """Contact row k of particle i: (found, n, level, w_other, j, μ_s, μ_k, e).

    The constraint is n·c_i ≥ level on the particle's centre c_i: for a plane {n·y = height}
    level = height + (i's support distance along n); for a pair with particle j (normal n from
    j to i, summed supports H, see :mod:`.contacts`) level = n·p_j + H. ``w_other`` is the
    other side's inverse mass (0 for a plane), j = −1 for a plane."""
    if k == GROUND_ROW:
        if not use_ground:
            return False, 0.0, 0.0, 1.0, 0.0, 0.0, -1, 0.0, 0.0, 0.0
        sup = support(shape, i, gnx, gny, gnz)
        return (True, gnx, gny, gnz, g_height + sup, 0.0, -1, 0.5 * (mu_s[i] + g_mu_s),
                0.5 * (mu_k[i] + g_mu_k), 0.5 * (bounce[i] + g_bounce))
    if k == PLANE_ROW:
        if plane.shape[0] == 0 or not math.isfinite(plane[i, 3]):
            return False, 0.0, 0.0, 1.0, 0.0, 0.0, -1, 0.0, 0.0, 0.0
        nx, ny, nz = plane[i, 0], plane[i, 1], plane[i, 2]
        sup = support(shape, i, nx, ny, nz)
        return (True, nx, ny, nz, plane[i, 3] + sup, 0.0, -1, 0.5 * (mu_s[i] + plane_mu[i, 0]),
                0.5 * (mu_k[i] + plane_mu[i, 1]), 0.5 * bounce[i])
    c = k - PAIR_ROW
    if cand_count.shape[0] == 0 or c >= cand_count[i]:
        return False, 0.0, 0.0, 1.0, 0.0, 0.0, -1, 0.0, 0.0, 0.0
    j = cand_j[i, c]
    nx, ny, nz = cand_n[i, c, 0], cand_n[i, c, 1], cand_n[i, c, 2]
    # a soft partner at its position before this iteration's pair corrections (``dp``): its
    # own pass already took its share, this body takes the rest from the same state (Jacobi)
    qx, qy, qz = p[j, 0], p[j, 1], p[j, 2]
    if soft[j] and dp.shape[0] > 0:
        qx -= dp[j, 0]
        qy -= dp[j, 1]
        qz -= dp[j, 2]
    level = nx * qx + ny * qy + nz * qz + cand_h[i, c]
    return (True, nx, ny, nz, level, contact_w[j], j, 0.5 * (mu_s[i] + mu_s[j]),
            0.5 * (mu_k[i] + mu_k[j]), 0.5 * (bounce[i] + bounce[j]))


@kernel
def _row_count(i, cand_count):
    if cand_count.shape[0] == 0:
        return PAIR_ROW
    return PAIR_ROW + cand_count[i]


@parallel_kernel
def rigid_contact_candidates(x, v, shape, body_ptr, body_active, use_ground, gnx, gny, gnz,
                             g_height, plane, cand_count, h, margin, near, near_count, lam):
    """The particles of each active rigid body that can touch something this substep, listed
    in the body's own segment of ``near`` (``near_count[b]`` of them from ``body_ptr[b]``): those
    whose ellipsoid is within twice their substep's motion plus ``margin`` of the ground, those
    with a collider plane and those with pair candidates. The passes then visit only them (a
    10k-particle rigid bunny on the ground touches it with a few dozen). Their rows of ``lam``
    start the substep at 0 (the passes read and write only these)."""
    has_planes = plane.shape[0] > 0
    has_pairs = cand_count.shape[0] > 0
    for b in prange(body_ptr.shape[0] - 1):
        near_count[b] = 0
        if not body_active[b]:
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
                for k in range(_row_count(i, cand_count)):
                    lam[i, k] = 0.0
        near_count[b] = count


@parallel_kernel
def rigid_body_contacts(t0, q0, pre_v, pre_w, shape, body_ptr, body_active, body_mass,
                        inv_inertia, rest_rel, mu_s, mu_k, bounce, use_ground, gnx, gny, gnz,
                        g_height, g_mu_s, g_mu_k, g_bounce, plane, plane_mu, cand_j, cand_n,
                        cand_h, cand_count, body_s, soft, dp, contact_w, p, x, v, rest_speed,
                        body_centre, body_quat, lam, sweeps, near, near_count, scratch, soft_push,
                        depth):
    """``sweeps`` Jacobi passes over the contacts of every active rigid body (module docstring):
    the ground, its collider planes and its pair contacts with other bodies. Each pass computes
    every contact's correction from the same pose and applies their mean (the normal ones, then
    the static-friction ones), so the result does not depend on the order of the particles: a
    box resting on its face stays level (one Gauss–Seidel pass in particle order tipped it, and
    it walked sideways). A pair contact with particle j takes Δλ = C / (w + w_j) (w_j the
    other side's inverse mass), as two-body XPBD: the other side moves by its own share in its
    own pass (a soft particle in :func:`.contacts.pair_contacts`, another rigid body here), and
    reads positions only (``p`` of the others is not written here: the driver calls this once
    per pass and moves the rigid particles to their new poses in between, so every body sees
    the others where they went). ``lam`` (N, R) accumulates each contact's normal λ (kg·m) over
    the substep, ``depth`` the deepest penetration; ``scratch`` is (N, R); ``v`` holds the
    velocities before the solve (gravity included) for telling impacts from resting contacts."""
    for b in prange(body_ptr.shape[0] - 1):
        if not body_active[b]:
            continue
        inv_mass = 1.0 / body_mass[b]
        lo = body_ptr[b]
        rot = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
        for _sweep in range(sweeps):
            # normal corrections (and, apart, those against soft partners)
            px, py, pz, mx, my, mz = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
            spx, spy, spz, smx, smy, smz = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
            count = 0
            for a in range(lo, lo + near_count[b]):
                i = near[a]
                for k in range(_row_count(i, cand_count)):
                    scratch[i, k] = 0.0
                    found, nx, ny, nz, level, w_o, j, _ms, _mk, _e = _row(
                        i, k, use_ground, gnx, gny, gnz, g_height, g_mu_s, g_mu_k, g_bounce, plane,
                        plane_mu, cand_j, cand_n, cand_h, cand_count, soft, dp, contact_w, p,
                        mu_s, mu_k, bounce, shape)
                    if not found or (j >= 0 and body_s[j] == b):
                        continue
                    cx, cy, cz, rot = _particle_centre(body_centre, body_quat, rest_rel, b, i)
                    pen = level - (nx * cx + ny * cy + nz * cz)
                    if not pen > 0.0:
                        continue
                    sx, sy, sz, _sup = _contact_point(shape, i, cx, cy, cz, nx, ny, nz)
                    rx = sx - body_centre[b, 0]
                    ry = sy - body_centre[b, 1]
                    rz = sz - body_centre[b, 2]
                    depth[i] = max(depth[i], pen)
                    dl = pen / (_generalized_inverse_mass(inv_mass, inv_inertia, b, rot, rx, ry, rz,
                                                          nx, ny, nz) + w_o)
                    scratch[i, k] = dl
                    count += 1
                    px += dl * nx
                    py += dl * ny
                    pz += dl * nz
                    mx += ry * dl * nz - rz * dl * ny
                    my += rz * dl * nx - rx * dl * nz
                    mz += rx * dl * ny - ry * dl * nx
                    if j >= 0 and soft[j]:
                        spx += dl * nx
                        spy += dl * ny
                        spz += dl * nz
                        smx += ry * dl * nz - rz * dl * ny
                        smy += rz * dl * nx - rx * dl * nz
                        smz += rx * dl * ny - ry * dl * nx
            if count == 0:
                continue
            scale = 1.0 / count
            normal_count = count
            _record_push(soft_push, b, inv_mass, inv_inertia, rot, spx, spy, spz, smx, smy, smz,
                         scale)
            _apply_body_correction(body_centre, body_quat, inv_mass, inv_inertia, b, rot,
                                   px, py, pz, mx, my, mz, scale)
            for a in range(lo, lo + near_count[b]):
                i = near[a]
                for k in range(_row_count(i, cand_count)):
                    lam[i, k] += scale * scratch[i, k]
            # static friction of resting contacts (impacts: see rigid_body_velocities)
            px, py, pz, mx, my, mz = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
            spx, spy, spz, smx, smy, smz = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
            count = 0
            for a in range(lo, lo + near_count[b]):
                i = near[a]
                for k in range(_row_count(i, cand_count)):
                    if not lam[i, k] > 0.0:
                        continue
                    found, nx, ny, nz, level, w_o, j, ms, mk, _e = _row(
                        i, k, use_ground, gnx, gny, gnz, g_height, g_mu_s, g_mu_k, g_bounce, plane,
                        plane_mu, cand_j, cand_n, cand_h, cand_count, soft, dp, contact_w, p,
                        mu_s, mu_k, bounce, shape)
                    soft_row = j >= 0 and soft[j]
                    if not (found and (ms > 0.0 or (soft_row and mk > 0.0))):
                        continue
                    if j >= 0 and body_s[j] == b:
                        continue
                    fx, fy, fz, rx, ry, rz, rot = _static_friction(
                        body_centre, body_quat, rest_rel, t0, q0, shape, inv_mass, inv_inertia, b,
                        i, nx, ny, nz, ms * normal_count, lam[i, k], pre_v, pre_w, rest_speed,
                        j, w_o, p, x, v, mk * normal_count, soft_row)
                    if fx == 0.0 and fy == 0.0 and fz == 0.0:
                        continue
                    count += 1
                    px += fx
                    py += fy
                    pz += fz
                    mx += ry * fz - rz * fy
                    my += rz * fx - rx * fz
                    mz += rx * fy - ry * fx
                    if j >= 0 and soft[j]:
                        spx += fx
                        spy += fy
                        spz += fz
                        smx += ry * fz - rz * fy
                        smy += rz * fx - rx * fz
                        smz += rx * fy - ry * fx
            if count:
                _record_push(soft_push, b, inv_mass, inv_inertia, rot, spx, spy, spz, smx, smy,
                             smz, 1.0 / count)
                _apply_body_correction(body_centre, body_quat, inv_mass, inv_inertia, b, rot,
                                       px, py, pz, mx, my, mz, 1.0 / count)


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
def _static_friction(body_centre, body_quat, rest_rel, t0, q0, shape, inv_mass, inv_i, b, i,
                     nx, ny, nz, mu_s, lam, pre_v, pre_w, rest_speed, j, w_o, p, x, v, mu_k,
                     soft_row):
    """Impulse (and lever arm, rotation) that undoes the tangential motion of contact i over
    the substep relative to the other side (nothing for a plane, particle j's p − x for a pair)
    if the contact is resting and the impulse is within μ_s λ; else zeros. The motion of the
    body-fixed material point now at the support point s is s − (T₀ + R₀ Rᵀ r) (Müller et al.
    2020, eq. 27)."""
    cx, cy, cz, rot = _particle_centre(body_centre, body_quat, rest_rel, b, i)
    sx, sy, sz, _sup = _contact_point(shape, i, cx, cy, cz, nx, ny, nz)
    rx = sx - body_centre[b, 0]
    ry = sy - body_centre[b, 1]
    rz = sz - body_centre[b, 2]
    ux, uy, uz = _approach_velocity(pre_v, pre_w, b, rx, ry, rz)
    if j >= 0:
        ux -= v[j, 0]
        uy -= v[j, 1]
        uz -= v[j, 2]
    if not soft_row and ux * nx + uy * ny + uz * nz < -rest_speed:
        return 0.0, 0.0, 0.0, rx, ry, rz, rot  # an impact: its friction is the velocity pass's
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
    dn = dx * nx + dy * ny + dz * nz
    tx, ty, tz = dx - dn * nx, dy - dn * ny, dz - dn * nz
    t = math.sqrt(tx * tx + ty * ty + tz * tz)
    if not t > 0.0:
        return 0.0, 0.0, 0.0, rx, ry, rz, rot
    ux, uy, uz = tx / t, ty / t, tz / t
    dlt = t / (_generalized_inverse_mass(inv_mass, inv_i, b, rot, rx, ry, rz, ux, uy, uz) + w_o)
    if not dlt < mu_s * lam:
        if not soft_row:
            return 0.0, 0.0, 0.0, rx, ry, rz, rot
        # a soft partner acts at position level only (see rigid_body_velocities): its
        # dynamic friction too, Coulomb's μ_k λ against the slip
        dlt = min(mu_k * lam, dlt)
    return -dlt * ux, -dlt * uy, -dlt * uz, rx, ry, rz, rot


@kernel
def _approach_velocity(pre_v, pre_w, b, rx, ry, rz):
    """Velocity of the body's motion before the solve at lever arm r."""
    wx, wy, wz = pre_w[b, 0], pre_w[b, 1], pre_w[b, 2]
    return (pre_v[b, 0] + wy * rz - wz * ry, pre_v[b, 1] + wz * rx - wx * rz,
            pre_v[b, 2] + wx * ry - wy * rx)


@kernel
def _velocity_contact(vel, b, body_centre, body_quat, rest_rel, shape, inv_mass, inv_i, i,
                      nx, ny, nz, w_o, j, mu_s, mu_k, e, rest_speed, pre_v, pre_w, x0, t0,
                      v_pre, v_other, acc, row):
    """One sequential-impulse update of contact (i, row) on the body velocity ``vel[b]`` =
    (V, Ω), relative to the other side (at rest for a plane; particle j's ``v_other`` for a
    pair, whose own pass applies its share).

    ``acc[i, row]`` = (J_n, J_t) holds the impulses accumulated so far (from 0): the normal one
    is clamped at 0 (a contact pushes, never pulls); the tangential one sticks while
    |J_t| ≤ μ_s J_n, else is cut to μ_k J_n.
    Repeated over the contacts, this converges to the simultaneous impact of all of them
    instead of an order-dependent one. The target relative normal velocity is −e·ṽ_n for a
    contact that approached at ṽ_n faster than ``rest_speed`` before the solve (the body's
    motion at the contact's start position against the other side's ``v_pre``), else 0: the
    impulse only stops an approach (a push-out adds no speed). Asking a separating contact to
    keep its old separation speed against the other side's *new* velocity pumped a rigid box
    pressed between two soft ones up by 50 % per substep."""
    cx, cy, cz, rot = _particle_centre(body_centre, body_quat, rest_rel, b, i)
    sx, sy, sz, _sup = _contact_point(shape, i, cx, cy, cz, nx, ny, nz)
    rx = sx - body_centre[b, 0]
    ry = sy - body_centre[b, 1]
    rz = sz - body_centre[b, 2]
    ax, ay, az = _approach_velocity(pre_v, pre_w, b, sx - cx + x0[i, 0] - t0[b, 0],
                                    sy - cy + x0[i, 1] - t0[b, 1], sz - cz + x0[i, 2] - t0[b, 2])
    ox, oy, oz = 0.0, 0.0, 0.0
    if j >= 0:
        ax -= v_pre[j, 0]
        ay -= v_pre[j, 1]
        az -= v_pre[j, 2]
        ox, oy, oz = v_other[j, 0], v_other[j, 1], v_other[j, 2]
    un = ax * nx + ay * ny + az * nz
    target = 0.0
    if -un > rest_speed:
        target = -e * un
    vx = vel[b, 0] + vel[b, 4] * rz - vel[b, 5] * ry - ox
    vy = vel[b, 1] + vel[b, 5] * rx - vel[b, 3] * rz - oy
    vz = vel[b, 2] + vel[b, 3] * ry - vel[b, 4] * rx - oz
    vn = vx * nx + vy * ny + vz * nz
    wn = _generalized_inverse_mass(inv_mass, inv_i, b, rot, rx, ry, rz, nx, ny, nz) + w_o
    jn_old = acc[i, row, 0]
    jn = max(jn_old + (target - vn) / wn, 0.0)
    acc[i, row, 0] = jn
    d = jn - jn_old
    if d != 0.0:
        _apply_velocity_impulse(vel, b, inv_mass, inv_i, rot, rx, ry, rz, d * nx, d * ny, d * nz)
    if not (mu_k > 0.0 or mu_s > 0.0):
        return
    vx = vel[b, 0] + vel[b, 4] * rz - vel[b, 5] * ry - ox
    vy = vel[b, 1] + vel[b, 5] * rx - vel[b, 3] * rz - oy
    vz = vel[b, 2] + vel[b, 3] * ry - vel[b, 4] * rx - oz
    vn = vx * nx + vy * ny + vz * nz
    tx, ty, tz = vx - vn * nx, vy - vn * ny, vz - vn * nz
    vt = math.sqrt(tx * tx + ty * ty + tz * tz)
    jx, jy, jz = acc[i, row, 1], acc[i, row, 2], acc[i, row, 3]
    if vt > 0.0:
        ux, uy, uz = tx / vt, ty / vt, tz / vt
        wt = _generalized_inverse_mass(inv_mass, inv_i, b, rot, rx, ry, rz, ux, uy, uz) + w_o
        k = vt / wt
        jx -= k * ux
        jy -= k * uy
        jz -= k * uz
    jt = math.sqrt(jx * jx + jy * jy + jz * jz)
    if jt > mu_s * jn:  # slips: Coulomb's dynamic limit
        f = mu_k * jn / jt
        jx *= f
        jy *= f
        jz *= f
    dx, dy, dz = jx - acc[i, row, 1], jy - acc[i, row, 2], jz - acc[i, row, 3]
    acc[i, row, 1] = jx
    acc[i, row, 2] = jy
    acc[i, row, 3] = jz
    if dx != 0.0 or dy != 0.0 or dz != 0.0:
        _apply_velocity_impulse(vel, b, inv_mass, inv_i, rot, rx, ry, rz, dx, dy, dz)


@kernel
def _apply_velocity_impulse(vel, b, inv_mass, inv_i, rot, rx, ry, rz, px, py, pz):
    """V += P/m, Ω += I⁻¹ (r × P) on the body velocity row vel[b] = (V, Ω)."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = rot
    vel[b, 0] += px * inv_mass
    vel[b, 1] += py * inv_mass
    vel[b, 2] += pz * inv_mass
    ax, ay, az = _inv_inertia_apply(inv_i, b, r00, r01, r02, r10, r11, r12, r20, r21, r22,
                                    ry * pz - rz * py, rz * px - rx * pz, rx * py - ry * px)
    vel[b, 3] += ax
    vel[b, 4] += ay
    vel[b, 5] += az


@parallel_kernel
def rigid_body_velocities(x, v, omega, x0, shape, body_ptr, body_active, body_mass, inv_inertia,
                          rest_rel, mu_s, mu_k, bounce, use_ground, gnx, gny, gnz, g_height, g_mu_s,
                          g_mu_k, g_bounce, plane, plane_mu, cand_j, cand_n, cand_h, cand_count,
                          body_s, soft, dp, contact_w, v_pre, v_other, body_centre, body_quat, t0,
                          q0, pre_v, pre_w, inv_h, rest_speed, lam, sweeps, first, near, near_count,
                          soft_push, active, acc, vel):
    """Velocity pass of the rigid-body contacts (module docstring): bodies with a contact this
    substep start from their velocity before the solve plus their soft partners' push / h, then
    ``sweeps`` sequential-impulse passes of every other contact's restitution and Coulomb
    friction, and their particles v_i = V + Ω × (x_i − T), ω_i = Ω. ``x0`` are the positions at the substep's start, ``t0``/``q0`` the body poses
    there, ``pre_*`` the body velocities before the solve (gravity included), ``v_pre`` every
    particle's velocity before the solve and ``v_other`` after it (a copy: the other bodies'
    rows are read, never the ones being written). The driver calls it a few times, refreshing
    ``v_other`` in between so that two rigid bodies in contact see each other's new velocity;
    ``first`` starts the body velocities ``vel`` (B, 6) from the velocities before the solve
    and the accumulated impulses ``acc`` (N, R, 4) from 0; ``active`` (N·R,) is scratch."""
    for b in prange(body_ptr.shape[0] - 1):
        if not body_active[b]:
            continue
        # the body's closed contacts, listed in its own segment of ``active`` (R rows per
        # particle fit), so the sweeps visit only them
        rows = lam.shape[1]
        base = body_ptr[b] * rows
        count = 0
        touching = False
        for a in range(body_ptr[b], body_ptr[b] + near_count[b]):
            i = near[a]
            for k in range(_row_count(i, cand_count)):
                if lam[i, k] > 0.0:
                    touching = True
                    if k >= PAIR_ROW and soft[cand_j[i, k - PAIR_ROW]]:
                        continue  # a soft partner acts through its push (see below)
                    active[base + count] = i * rows + k
                    count += 1
                    if first:
                        for c in range(4):
                            acc[i, k, c] = 0.0
        if not touching:
            continue
        inv_mass = 1.0 / body_mass[b]
        if first:
            # from the velocity before the solve: the position solve's push-out moves the body
            # but gives it no speed (split impulses), so an old overlap pushed out in one short
            # substep cannot fire bodies apart
            # ... except the push of soft partners: a soft particle pressed by a rigid body is
            # one of many held by springs, and its push is how the body feels their support
            for k in range(3):
                vel[b, k] = pre_v[b, k] + soft_push[b, k] * inv_h
                vel[b, 3 + k] = pre_w[b, k] + soft_push[b, 3 + k] * inv_h
        for _sweep in range(sweeps):
            for a in range(base, base + count):
                i = active[a] // rows
                k = active[a] - i * rows
                found, nx, ny, nz, level, w_o, j, ms, mk, e = _row(
                    i, k, use_ground, gnx, gny, gnz, g_height, g_mu_s, g_mu_k, g_bounce, plane,
                    plane_mu, cand_j, cand_n, cand_h, cand_count, soft, dp, contact_w, x,
                    mu_s, mu_k, bounce, shape)
                _velocity_contact(vel, b, body_centre, body_quat, rest_rel, shape, inv_mass,
                                  inv_inertia, i, nx, ny, nz, w_o, j, ms, mk, e, rest_speed,
                                  pre_v, pre_w, x0, t0, v_pre, v_other, acc, k)
        for i in range(body_ptr[b], body_ptr[b + 1]):
            set_rigid_velocity(v, omega, x, i, body_centre[b, 0], body_centre[b, 1],
                               body_centre[b, 2], vel[b, 0], vel[b, 1], vel[b, 2], vel[b, 3],
                               vel[b, 4], vel[b, 5])
