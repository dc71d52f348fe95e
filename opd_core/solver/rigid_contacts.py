"""Plane contacts of rigid bodies at body level: XPBD rigid-body contacts (Müller et al. 2020).

A rigid body (stiffness 1, no pins) touching the ground or a static mesh collider is corrected as
a body, not through its particles: every particle i whose ellipsoid reaches below its contact
plane {n·x = height} is a contact at the ellipsoid's support point s_i = c_i − M_i n / √(nᵀM_i n)
(M_i = R D² Rᵀ, see :mod:`.contacts`), with lever arm r = s_i − T about the body's mass centre T.
Contacts are solved one after another (Gauss–Seidel, in the body's fixed particle order, one
thread per body, so results do not depend on the thread count):

- normal (eq. 2–4 of the paper, zero compliance): the penetration d is removed by the impulse
  Δλ = d / w along n, with the generalized inverse mass w = 1/m + (r × n)ᵀ I⁻¹ (r × n), applied as
  T += Δλ n / m and q += ½ (I⁻¹ (r × Δλ n), 0) ⊗ q;
- static friction (§3.5): the contact point's tangential motion Δp_t over the substep is undone
  the same way when the impulse it needs, |Δp_t| / w_t, is below μ_s × the contact's normal λ
  (accumulated over the substep's iterations);
- after the velocity update (§3.6, :func:`rigid_plane_velocities`): dynamic friction removes
  min(μ_k λ / h, |v_t|) of the contact point's tangential velocity, and restitution sets its
  normal velocity to max(−e ṽ_n, 0) from the approach velocity ṽ_n before the solve (e = 0 below
  2|g|h, so resting contacts stay quiet and a push-out adds no energy).

Why not the particles: a least-squares fit of the body to pushed-out particles pins each contact
point (it acts like infinite friction even on a frictionless ground, and a tilted box slid
sideways by a different amount at every substep count). Here a frictionless contact only pushes
along n, so the mass centre of a body on a frictionless ground moves only along n, and with
friction the Coulomb limits decide; as substeps grow the motion converges.
"""

from __future__ import annotations

import math

from ..jit import kernel, parallel_kernel, prange
from .linalg import angular_velocity_from, quat_mul, quat_normalize, quat_to_mat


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
def _apply_body_correction(body_centre, body_quat, inv_mass, inv_i, b, rot, px, py, pz, lx, ly, lz,
                           scale):
    """T += scale·P/m; q += ½ (scale·I⁻¹ L, 0) ⊗ q for a summed impulse P with moment L."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = rot
    body_centre[b, 0] += scale * px * inv_mass
    body_centre[b, 1] += scale * py * inv_mass
    body_centre[b, 2] += scale * pz * inv_mass
    tx, ty, tz = _inv_inertia_apply(inv_i, b, r00, r01, r02, r10, r11, r12, r20, r21, r22,
                                    scale * lx, scale * ly, scale * lz)
    qw, qx, qy, qz = body_quat[b, 0], body_quat[b, 1], body_quat[b, 2], body_quat[b, 3]
    dw, dx, dy, dz = quat_mul(0.0, tx, ty, tz, qw, qx, qy, qz)
    qw, qx, qy, qz = quat_normalize(qw + 0.5 * dw, qx + 0.5 * dx, qy + 0.5 * dy, qz + 0.5 * dz)
    body_quat[b, 0] = qw
    body_quat[b, 1] = qx
    body_quat[b, 2] = qy
    body_quat[b, 3] = qz


@kernel
def _lever(body_centre, body_quat, rest_rel, shape, b, i, nx, ny, nz):
    """Particle i's support point against a plane of normal n, as a lever arm r about T, and
    the signed height of its centre above the plane's support offset."""
    cx, cy, cz, rot = _particle_centre(body_centre, body_quat, rest_rel, b, i)
    sx, sy, sz, sup = _contact_point(shape, i, cx, cy, cz, nx, ny, nz)
    return (sx - body_centre[b, 0], sy - body_centre[b, 1], sz - body_centre[b, 2],
            nx * cx + ny * cy + nz * cz - sup, rot)


@kernel
def _approach(pre_v, pre_w, b, rx, ry, rz, nx, ny, nz):
    """Normal velocity of the body's motion before the solve at lever arm r."""
    wx, wy, wz = pre_w[b, 0], pre_w[b, 1], pre_w[b, 2]
    return ((pre_v[b, 0] + wy * rz - wz * ry) * nx + (pre_v[b, 1] + wz * rx - wx * rz) * ny
            + (pre_v[b, 2] + wx * ry - wy * rx) * nz)


@kernel
def _static_friction(body_centre, body_quat, rest_rel, t0, q0, shape, inv_mass, inv_i, b, i,
                     nx, ny, nz, mu_s, lam):
    """Impulse (and lever arm) that undoes the tangential motion of contact i over the substep
    if it is within μ_s λ, else zeros: the motion of the body-fixed material point now at the
    support point s is s − (T₀ + R₀ Rᵀ r) (Müller et al. 2020, eq. 27)."""
    rx, ry, rz, _height, rot = _lever(body_centre, body_quat, rest_rel, shape, b, i, nx, ny, nz)
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = rot
    lx = r00 * rx + r10 * ry + r20 * rz
    ly = r01 * rx + r11 * ry + r21 * rz
    lz = r02 * rx + r12 * ry + r22 * rz
    o00, o01, o02, o10, o11, o12, o20, o21, o22 = quat_to_mat(q0[b, 0], q0[b, 1], q0[b, 2], q0[b, 3])
    dx = body_centre[b, 0] + rx - (t0[b, 0] + o00 * lx + o01 * ly + o02 * lz)
    dy = body_centre[b, 1] + ry - (t0[b, 1] + o10 * lx + o11 * ly + o12 * lz)
    dz = body_centre[b, 2] + rz - (t0[b, 2] + o20 * lx + o21 * ly + o22 * lz)
    dn = dx * nx + dy * ny + dz * nz
    tx, ty, tz = dx - dn * nx, dy - dn * ny, dz - dn * nz
    t = math.sqrt(tx * tx + ty * ty + tz * tz)
    if not t > 0.0:
        return 0.0, 0.0, 0.0, rx, ry, rz
    ux, uy, uz = tx / t, ty / t, tz / t
    dlt = t / _generalized_inverse_mass(inv_mass, inv_i, b, rot, rx, ry, rz, ux, uy, uz)
    if not dlt < mu_s * lam:
        return 0.0, 0.0, 0.0, rx, ry, rz
    return -dlt * ux, -dlt * uy, -dlt * uz, rx, ry, rz


@parallel_kernel
def rigid_plane_contacts(t0, q0, pre_v, pre_w, shape, body_ptr, body_active, body_mass,
                         inv_inertia, rest_rel, mu_s, use_ground, gnx, gny, gnz, g_height,
                         g_mu_s, plane, plane_mu, rest_speed, body_centre, body_quat,
                         lam_ground, lam_plane, sweeps, scratch, depth):
    """``sweeps`` Jacobi passes over the plane contacts of every active rigid body (module
    docstring). Each pass computes every contact's correction from the same pose and applies
    their mean (the normal ones, then the static-friction ones), so the result does not depend
    on the order of the particles: a box resting on its face stays level (one Gauss–Seidel pass
    in particle order tipped it, and it walked sideways). ``plane``/``plane_mu`` are the
    colliders' per-particle planes (0 rows: none); ``lam_*`` accumulate each contact's normal
    λ (kg·m) over the substep; ``scratch`` is (N, 2)."""
    has_planes = plane.shape[0] > 0
    for b in prange(body_ptr.shape[0] - 1):
        if not body_active[b]:
            continue
        inv_mass = 1.0 / body_mass[b]
        lo, hi = body_ptr[b], body_ptr[b + 1]
        for i in range(lo, hi):
            depth[i] = 0.0
        for _sweep in range(sweeps):
            # normal corrections
            px, py, pz, mx, my, mz = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
            count = 0
            rot = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
            for i in range(lo, hi):
                for side in range(2):
                    scratch[i, side] = 0.0
                    if side == 0:
                        if not use_ground:
                            continue
                        nx, ny, nz, height = gnx, gny, gnz, g_height
                    else:
                        if not (has_planes and math.isfinite(plane[i, 3])):
                            continue
                        nx, ny, nz, height = plane[i, 0], plane[i, 1], plane[i, 2], plane[i, 3]
                    rx, ry, rz, above, rot = _lever(body_centre, body_quat, rest_rel, shape, b, i,
                                                    nx, ny, nz)
                    pen = height - above
                    if not pen > 0.0:
                        continue
                    depth[i] = max(depth[i], pen)
                    dl = pen / _generalized_inverse_mass(inv_mass, inv_inertia, b, rot, rx, ry, rz,
                                                         nx, ny, nz)
                    scratch[i, side] = dl
                    count += 1
                    px += dl * nx
                    py += dl * ny
                    pz += dl * nz
                    mx += ry * dl * nz - rz * dl * ny
                    my += rz * dl * nx - rx * dl * nz
                    mz += rx * dl * ny - ry * dl * nx
            if count == 0:
                continue
            scale = 1.0 / count
            normal_count = count
            _apply_body_correction(body_centre, body_quat, inv_mass, inv_inertia, b, rot,
                                   px, py, pz, mx, my, mz, scale)
            for i in range(lo, hi):
                lam_ground[i] += scale * scratch[i, 0]
                if has_planes:
                    lam_plane[i] += scale * scratch[i, 1]
            # static friction of resting contacts (impacts: see rigid_plane_velocities)
            px, py, pz, mx, my, mz = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
            count = 0
            for i in range(lo, hi):
                for side in range(2):
                    if side == 0:
                        if not (use_ground and lam_ground[i] > 0.0):
                            continue
                        nx, ny, nz, mu, lam = gnx, gny, gnz, 0.5 * (mu_s[i] + g_mu_s), lam_ground[i]
                    else:
                        if not (has_planes and lam_plane[i] > 0.0):
                            continue
                        nx, ny, nz = plane[i, 0], plane[i, 1], plane[i, 2]
                        mu, lam = 0.5 * (mu_s[i] + plane_mu[i, 0]), lam_plane[i]
                    if not mu > 0.0:
                        continue
                    rx, ry, rz, above, rot = _lever(body_centre, body_quat, rest_rel, shape, b, i,
                                                    nx, ny, nz)
                    if _approach(pre_v, pre_w, b, rx, ry, rz, nx, ny, nz) < -rest_speed:
                        continue
                    # each contact's share of a mean correction is 1/count of its own
                    fx, fy, fz, rx, ry, rz = _static_friction(body_centre, body_quat, rest_rel, t0,
                                                              q0, shape, inv_mass, inv_inertia, b,
                                                              i, nx, ny, nz, mu * normal_count, lam)
                    if fx == 0.0 and fy == 0.0 and fz == 0.0:
                        continue
                    count += 1
                    px += fx
                    py += fy
                    pz += fz
                    mx += ry * fz - rz * fy
                    my += rz * fx - rx * fz
                    mz += rx * fy - ry * fx
            if count:
                _apply_body_correction(body_centre, body_quat, inv_mass, inv_inertia, b, rot,
                                       px, py, pz, mx, my, mz, 1.0 / count)


@kernel
def _velocity_contact(vel, b, body_centre, body_quat, rest_rel, shape, inv_mass, inv_i, i,
                      nx, ny, nz, mu_s, mu_k, e, rest_speed, pre_v, pre_w, x0, t0, acc, row):
    """One sequential-impulse update of contact i on the body velocity ``vel[b]`` = (V, Ω).

    ``acc[row]`` = (J_n, J_t) holds the impulses accumulated so far (J_n ≥ 0 starts at the
    position solve's λ/h, J_t ∈ R³ at 0): the normal one is clamped at 0 (a contact pushes,
    never pulls); the tangential one sticks while |J_t| ≤ μ_s J_n, else is cut to μ_k J_n. Repeated over the contacts, this
    converges to the simultaneous impact of all of them instead of an order-dependent one.
    The target normal velocity is −e·ṽ_n for a contact that approached at ṽ_n (the body's
    motion before the solve, at the contact's start position; 0 when resting, below
    ``rest_speed``) and ṽ_n for one that did not (a push-out adds no speed)."""
    cx, cy, cz, rot = _particle_centre(body_centre, body_quat, rest_rel, b, i)
    sx, sy, sz, sup = _contact_point(shape, i, cx, cy, cz, nx, ny, nz)
    rx = sx - body_centre[b, 0]
    ry = sy - body_centre[b, 1]
    rz = sz - body_centre[b, 2]
    ox = sx - cx + x0[i, 0] - t0[b, 0]
    oy = sy - cy + x0[i, 1] - t0[b, 1]
    oz = sz - cz + x0[i, 2] - t0[b, 2]
    wx, wy, wz = pre_w[b, 0], pre_w[b, 1], pre_w[b, 2]
    un = ((pre_v[b, 0] + wy * oz - wz * oy) * nx + (pre_v[b, 1] + wz * ox - wx * oz) * ny
          + (pre_v[b, 2] + wx * oy - wy * ox) * nz)
    target = un
    if un < 0.0:
        target = 0.0 if -un <= rest_speed else -e * un
    vx = vel[b, 0] + vel[b, 4] * rz - vel[b, 5] * ry
    vy = vel[b, 1] + vel[b, 5] * rx - vel[b, 3] * rz
    vz = vel[b, 2] + vel[b, 3] * ry - vel[b, 4] * rx
    vn = vx * nx + vy * ny + vz * nz
    wn = _generalized_inverse_mass(inv_mass, inv_i, b, rot, rx, ry, rz, nx, ny, nz)
    jn_old = acc[row, 0]
    jn = max(jn_old + (target - vn) / wn, 0.0)
    acc[row, 0] = jn
    d = jn - jn_old
    if d != 0.0:
        _apply_velocity_impulse(vel, b, inv_mass, inv_i, rot, rx, ry, rz, d * nx, d * ny, d * nz)
    if not (mu_k > 0.0 or mu_s > 0.0):
        return
    vx = vel[b, 0] + vel[b, 4] * rz - vel[b, 5] * ry
    vy = vel[b, 1] + vel[b, 5] * rx - vel[b, 3] * rz
    vz = vel[b, 2] + vel[b, 3] * ry - vel[b, 4] * rx
    vn = vx * nx + vy * ny + vz * nz
    tx, ty, tz = vx - vn * nx, vy - vn * ny, vz - vn * nz
    vt = math.sqrt(tx * tx + ty * ty + tz * tz)
    jx, jy, jz = acc[row, 1], acc[row, 2], acc[row, 3]
    if vt > 0.0:
        ux, uy, uz = tx / vt, ty / vt, tz / vt
        wt = _generalized_inverse_mass(inv_mass, inv_i, b, rot, rx, ry, rz, ux, uy, uz)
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
    dx, dy, dz = jx - acc[row, 1], jy - acc[row, 2], jz - acc[row, 3]
    acc[row, 1] = jx
    acc[row, 2] = jy
    acc[row, 3] = jz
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
def rigid_plane_velocities(x, v, omega, x0, shape, body_ptr, body_active, body_mass, inv_inertia,
                           rest_rel, mu_s, mu_k, bounce, use_ground, gnx, gny, gnz, g_mu_s, g_mu_k,
                           g_bounce,
                           plane, plane_mu, body_centre, body_quat, t0, q0, pre_v, pre_w, inv_h,
                           rest_speed, lam_ground, lam_plane, sweeps, acc, vel):
    """Velocity pass of the rigid plane contacts (module docstring): bodies with a contact this
    substep get V = ΔT/h and Ω from Δq, then each contact's dynamic friction and restitution
    in order, and their particles v_i = V + Ω × (x_i − T), ω_i = Ω. ``x0`` are the positions at
    the substep's start, ``t0``/``q0`` the body poses there, ``pre_*`` the body velocities
    before the solve (gravity included). ``sweeps`` passes over the contacts; ``acc`` (N, 8)
    and ``vel`` (B, 6) are scratch."""
    has_planes = plane.shape[0] > 0
    for b in prange(body_ptr.shape[0] - 1):
        if not body_active[b]:
            continue
        touching = False
        for i in range(body_ptr[b], body_ptr[b + 1]):
            if lam_ground[i] > 0.0 or (has_planes and lam_plane[i] > 0.0):
                touching = True
                break
        if not touching:
            continue
        inv_mass = 1.0 / body_mass[b]
        for k in range(3):
            vel[b, k] = (body_centre[b, k] - t0[b, k]) * inv_h
        wx, wy, wz = angular_velocity_from(body_quat[b, 0], body_quat[b, 1], body_quat[b, 2],
                                           body_quat[b, 3], q0[b, 0], q0[b, 1], q0[b, 2], q0[b, 3],
                                           inv_h)
        vel[b, 3] = wx
        vel[b, 4] = wy
        vel[b, 5] = wz
        for i in range(body_ptr[b], body_ptr[b + 1]):
            acc[i, 0] = lam_ground[i] * inv_h
            acc[i, 4] = lam_plane[i] * inv_h if has_planes else 0.0
            for k in (1, 2, 3, 5, 6, 7):
                acc[i, k] = 0.0
        for _sweep in range(sweeps):
            for i in range(body_ptr[b], body_ptr[b + 1]):
                if use_ground and lam_ground[i] > 0.0:
                    _velocity_contact(vel, b, body_centre, body_quat, rest_rel, shape, inv_mass,
                                      inv_inertia, i, gnx, gny, gnz, 0.5 * (mu_s[i] + g_mu_s),
                                      0.5 * (mu_k[i] + g_mu_k),
                                      0.5 * (bounce[i] + g_bounce), rest_speed, pre_v, pre_w, x0,
                                      t0, acc[:, 0:4], i)
                if has_planes and lam_plane[i] > 0.0:
                    _velocity_contact(vel, b, body_centre, body_quat, rest_rel, shape, inv_mass,
                                      inv_inertia, i, plane[i, 0], plane[i, 1], plane[i, 2],
                                      0.5 * (mu_s[i] + plane_mu[i, 0]),
                                      0.5 * (mu_k[i] + plane_mu[i, 1]), 0.5 * bounce[i],
                                      rest_speed, pre_v, pre_w, x0, t0, acc[:, 4:8], i)
        wx, wy, wz = vel[b, 3], vel[b, 4], vel[b, 5]
        for i in range(body_ptr[b], body_ptr[b + 1]):
            rx = x[i, 0] - body_centre[b, 0]
            ry = x[i, 1] - body_centre[b, 1]
            rz = x[i, 2] - body_centre[b, 2]
            v[i, 0] = vel[b, 0] + wy * rz - wz * ry
            v[i, 1] = vel[b, 1] + wz * rx - wx * rz
            v[i, 2] = vel[b, 2] + wx * ry - wy * rx
            omega[i, 0] = wx
            omega[i, 1] = wy
            omega[i, 2] = wz
