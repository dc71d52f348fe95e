"""The velocity pass of the rigid bodies' contacts: sequential impulses (Müller et al. 2020,
§3.6), then shock propagation up stacks (Guendelman et al. 2003).

After v = (p − x)/h, every closed contact of an unpinned rigid body (λ > 0 in the position
passes of :mod:`.rigid_contacts`) takes impulses computed from the velocity *before* the solve,
so a push-out gives no speed: restitution e·ṽ_n for impacts (0 below 2|g|h, so resting contacts
stay quiet) and Coulomb friction on the whole-substep normal impulse. A contact between two
rigid bodies gives both equal and opposite impulses; soft partners act through their push.
Serial Gauss–Seidel over all bodies in index order: the result does not depend on the thread
count.
"""

from __future__ import annotations

import math

from ..jit import kernel, parallel_kernel, prange
from .linalg import quat_to_mat, set_rigid_velocity
from .rigid_contacts import (PAIR_ROW, PLANE_ROW, approach_velocity, contact_point, contact_row,
                             generalized_inverse_mass, inv_inertia_apply, mirror_row,
                             particle_centre, table_rows)


@kernel
def _velocity_contact(i, row, b, bo, j, nx, ny, nz, w_o, mu_s, mu_k, e, frozen, bodies, start,
                      poses, shape, v_pre, v, vrows, rest_speed):
    """One sequential-impulse update of contact (i, row) of body b on the body velocities
    ``vel`` (B, 6) = (V, Ω), relative to the other side: at rest for a plane (j = −1); rigid
    body ``bo`` ≥ 0, which takes the opposite impulse at the same point (so the pair exchanges
    equal and opposite impulses and conserves momentum); or, for bo = −1, particle j moving at
    v[j] with inverse mass ``w_o`` (a pinned body's particle).

    ``acc[i, row]`` = (J_n, J_t) holds the impulses accumulated so far (from 0): the normal one
    is clamped at 0 (a contact pushes, never pulls); the tangential one sticks while
    |J_t| ≤ μ_s J_n, else is cut to μ_k J_n.
    Repeated over the contacts, this converges to the simultaneous impact of all of them
    instead of an order-dependent one. The target relative normal velocity is −e·ṽ_n for a
    contact that approached at ṽ_n faster than ``rest_speed`` before the solve (both sides'
    motion at the contact's start position), else 0: the impulse only stops an approach (a
    push-out adds no speed). Asking a separating contact to keep its old separation speed would
    pump up a rigid box pressed between two soft ones.

    ``frozen`` = 1 holds body ``bo`` and 2 holds body b (the shock propagation of
    :func:`rigid_body_velocities`): the other side alone takes the impulse. Returns the change
    of the contact's relative velocity this update made (m/s; the sweeps stop when it is
    small everywhere)."""
    body_centre = poses.centre
    body_quat = poses.quat
    body_mass = bodies.mass
    inv_i = bodies.inv_inertia
    x0 = start.x
    t0 = start.centre
    vel = vrows.velocity
    acc = vrows.impulses
    cx, cy, cz, rot = particle_centre(poses, bodies.rest_rel, b, i)
    sx, sy, sz, _sup = contact_point(shape, i, cx, cy, cz, nx, ny, nz)
    rx = sx - body_centre[b, 0]
    ry = sy - body_centre[b, 1]
    rz = sz - body_centre[b, 2]
    inv_mass = 1.0 / body_mass[b]
    fb = 0.0 if frozen == 2 else 1.0  # which sides move
    fo = 0.0 if frozen == 1 else 1.0
    # the contact point at the substep's start (moved back with particle i)
    qx, qy, qz = sx - cx + x0[i, 0], sy - cy + x0[i, 1], sz - cz + x0[i, 2]
    ax, ay, az = approach_velocity(start, b, qx - t0[b, 0], qy - t0[b, 1], qz - t0[b, 2])
    ox, oy, oz = 0.0, 0.0, 0.0
    orx, ory, orz = 0.0, 0.0, 0.0
    inv_mass_o = 0.0
    rot_o = rot
    if bo >= 0:
        bx, by, bz = approach_velocity(start, bo, qx - t0[bo, 0], qy - t0[bo, 1], qz - t0[bo, 2])
        ax -= bx
        ay -= by
        az -= bz
        rot_o = quat_to_mat(body_quat[bo, 0], body_quat[bo, 1], body_quat[bo, 2], body_quat[bo, 3])
        orx = sx - body_centre[bo, 0]
        ory = sy - body_centre[bo, 1]
        orz = sz - body_centre[bo, 2]
        inv_mass_o = 1.0 / body_mass[bo]
        ox, oy, oz = _body_point_velocity(vel, bo, orx, ory, orz)
    elif j >= 0:
        ax -= v_pre[j, 0]
        ay -= v_pre[j, 1]
        az -= v_pre[j, 2]
        ox, oy, oz = v[j, 0], v[j, 1], v[j, 2]
    elif row == PLANE_ROW:  # a collider moves at its surface velocity (0 when still)
        surface = vrows.surface
        ox, oy, oz = surface[i, 0], surface[i, 1], surface[i, 2]
        ax -= ox
        ay -= oy
        az -= oz
    un = ax * nx + ay * ny + az * nz
    target = 0.0
    if -un > rest_speed:
        target = -e * un
    vx, vy, vz = _body_point_velocity(vel, b, rx, ry, rz)
    vn = (vx - ox) * nx + (vy - oy) * ny + (vz - oz) * nz
    wn = fb * generalized_inverse_mass(inv_mass, inv_i, b, rot, rx, ry, rz, nx, ny, nz) + w_o
    if bo >= 0:
        wn += fo * generalized_inverse_mass(inv_mass_o, inv_i, bo, rot_o, orx, ory, orz, nx, ny, nz)
    jn_old = acc[i, row, 0]
    jn = max(jn_old + (target - vn) / wn, 0.0)
    acc[i, row, 0] = jn
    d = jn - jn_old
    if d != 0.0:
        if fb > 0.0:
            _apply_velocity_impulse(vel, b, inv_mass, inv_i, rot, rx, ry, rz, d * nx, d * ny, d * nz)
        if bo >= 0 and fo > 0.0:
            _apply_velocity_impulse(vel, bo, inv_mass_o, inv_i, rot_o, orx, ory, orz,
                                    -d * nx, -d * ny, -d * nz)
    change = abs(d) * wn
    if not (mu_k > 0.0 or mu_s > 0.0):
        return change
    vx, vy, vz = _body_point_velocity(vel, b, rx, ry, rz)
    if bo >= 0:
        ox, oy, oz = _body_point_velocity(vel, bo, orx, ory, orz)
    vx -= ox
    vy -= oy
    vz -= oz
    vn = vx * nx + vy * ny + vz * nz
    tx, ty, tz = vx - vn * nx, vy - vn * ny, vz - vn * nz
    vt = math.sqrt(tx * tx + ty * ty + tz * tz)
    jx, jy, jz = acc[i, row, 1], acc[i, row, 2], acc[i, row, 3]
    if vt > 0.0:
        ux, uy, uz = tx / vt, ty / vt, tz / vt
        wt = fb * generalized_inverse_mass(inv_mass, inv_i, b, rot, rx, ry, rz, ux, uy, uz) + w_o
        if bo >= 0:
            wt += fo * generalized_inverse_mass(inv_mass_o, inv_i, bo, rot_o, orx, ory, orz,
                                                 ux, uy, uz)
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
        if fb > 0.0:
            _apply_velocity_impulse(vel, b, inv_mass, inv_i, rot, rx, ry, rz, dx, dy, dz)
        if bo >= 0 and fo > 0.0:
            _apply_velocity_impulse(vel, bo, inv_mass_o, inv_i, rot_o, orx, ory, orz,
                                    -dx, -dy, -dz)
        change = max(change, math.sqrt(dx * dx + dy * dy + dz * dz) * wn)
    return change


@kernel
def _body_point_velocity(vel, b, rx, ry, rz):
    """V + Ω × r of body velocity row vel[b] = (V, Ω)."""
    return (vel[b, 0] + vel[b, 4] * rz - vel[b, 5] * ry,
            vel[b, 1] + vel[b, 5] * rx - vel[b, 3] * rz,
            vel[b, 2] + vel[b, 3] * ry - vel[b, 4] * rx)


@kernel
def _apply_velocity_impulse(vel, b, inv_mass, inv_i, rot, rx, ry, rz, px, py, pz):
    """V += P/m, Ω += I⁻¹ (r × P) on the body velocity row vel[b] = (V, Ω)."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = rot
    vel[b, 0] += px * inv_mass
    vel[b, 1] += py * inv_mass
    vel[b, 2] += pz * inv_mass
    ax, ay, az = inv_inertia_apply(inv_i, b, r00, r01, r02, r10, r11, r12, r20, r21, r22,
                                    ry * pz - rz * py, rz * px - rx * pz, rx * py - ry * px)
    vel[b, 3] += ax
    vel[b, 4] += ay
    vel[b, 5] += az


@kernel
def rigid_body_velocities(bodies, props, ground, planes, pairs, start, shape, x, v, v_pre, poses,
                          rows, vrows, inv_h, rest_speed, sweeps, max_sweeps, tolerance,
                          shock_sweeps):
    """Velocity pass of the rigid-body contacts (module docstring), all bodies together.

    The closed contacts (λ > 0 in the position passes) of every active rigid body are listed
    in its own segment of ``active`` (R rows per particle fit; ``row_count`` per body). A pair
    contact between two active rigid bodies is listed once, by the side with the lower particle
    index, and exchanges equal and opposite impulses (each body solving its own side against
    the other's velocity, in parallel, would keep the relative velocity right but not the
    momentum). Soft partners are not listed: they act through their push — unless a static
    surface held them in the position passes (``rows.held`` < 1): such a row is a contact with a
    static particle. Bodies with a contact (``touched``) start from their velocity
    before the solve plus their soft partners' push / h; then Gauss–Seidel passes of
    sequential impulses over all listed contacts, body by body in index order, so the result
    does not depend on the thread count: at least ``sweeps``, and more, up to ``max_sweeps``,
    while a pass still changes some contact's relative velocity by more than ``tolerance``
    (m/s) — friction up a stack converges slowly, and a fixed count let a stack of ten boxes
    creep sideways by centimetres a second. The shock propagation's sweeps per level follow
    the same rule with ``shock_sweeps`` at least. Then shock propagation (Guendelman et al. 2003), if
    ``levels`` (B,) has bodies stacked on others (see :func:`rigid_levels`): level by level
    from the ground up, ``shock_sweeps`` sweeps over the contacts of the bottom bodies with
    the ground, colliders and pinned bodies, then over those between a body and the ones below
    it, those held fixed, so a heavy box on a light one is stopped by the ground below
    the light one, not by the light one's inertia (Gauss–Seidel needs about the mass ratio in
    sweeps for that). ``acc`` (N, R, 4) holds the accumulated impulses, ``vel`` (B, 6) the
    body velocities (V, Ω). Serial: a scene has few rigid bodies and each
    body touches with few particles; :func:`set_body_velocities` then writes the particles."""
    body_ptr = bodies.ptr
    body_unpinned_rigid = bodies.unpinned_rigid
    body_s = props.body
    soft = props.soft
    cand_j = pairs.j
    lam = rows.lam
    row_held = rows.held
    near = rows.near
    near_count = rows.near_count
    soft_push = rows.soft_push
    active = vrows.active
    row_count = vrows.count
    acc = vrows.impulses
    vel = vrows.velocity
    touched = vrows.touched
    levels = vrows.levels
    surface = vrows.surface
    pre_v = start.velocity
    pre_w = start.spin
    width = lam.shape[1]  # rows per particle
    nb = body_ptr.shape[0] - 1
    for b in range(nb):
        touched[b] = False
        row_count[b] = 0
    if planes.plane.shape[0] > 0:  # the colliders' surface velocities
        motion = planes.motion
        for i in range(motion.shape[0]):
            for c in range(3):
                surface[i, c] = motion[i, c] * inv_h
    for b in range(nb):
        if not body_unpinned_rigid[b]:
            continue
        base = body_ptr[b] * width
        count = 0
        for a in range(body_ptr[b], body_ptr[b] + near_count[b]):
            i = near[a]
            for k in range(table_rows(i, pairs)):
                closed = lam[i, k] > 0.0
                if k >= PAIR_ROW:
                    j = cand_j[i, k - PAIR_ROW]
                    if soft[j] and row_held[i, k] == 1.0:
                        if closed:
                            touched[b] = True
                        continue  # a free soft partner acts through its push (see above)
                    bo = body_s[j]
                    if bo == b:
                        continue
                    if body_unpinned_rigid[bo]:
                        if not closed:
                            m = mirror_row(pairs, j, i)
                            closed = m >= 0 and lam[j, m] > 0.0
                        if closed:
                            touched[bo] = True
                        if j < i:
                            closed = False  # j's side lists it
                if not closed:
                    continue
                touched[b] = True
                active[base + count] = i * width + k
                count += 1
                for c in range(4):
                    acc[i, k, c] = 0.0
        row_count[b] = count
    for b in range(nb):
        if touched[b]:
            # from the velocity before the solve: the position solve's push-out moves the body
            # but gives it no speed (split impulses), so an old overlap pushed out in one short
            # substep cannot fire bodies apart ... except the push of soft partners: a soft
            # particle pressed by a rigid body is one of many held by springs, and its push is
            # how the body feels their support
            for k in range(3):
                vel[b, k] = pre_v[b, k] + soft_push[b, k] * inv_h
                vel[b, 3 + k] = pre_w[b, k] + soft_push[b, 3 + k] * inv_h
    for sweep in range(max_sweeps):
        change = 0.0
        for b in range(nb):
            base = body_ptr[b] * width
            for a in range(base, base + row_count[b]):
                i = active[a] // width
                k = active[a] - i * width
                found, nx, ny, nz, _lev, w_o, j, ms, mk, e = contact_row(i, k, ground, planes, pairs, props, x, shape)
                bo = -1
                w_o = 0.0  # a rigid partner's share is applied to it; a pinned one does not move
                if j >= 0 and body_unpinned_rigid[body_s[j]]:
                    bo = body_s[j]
                change = max(change, _velocity_contact(i, k, b, bo, j, nx, ny, nz, w_o, ms, mk, e,
                                                       0, bodies, start, poses, shape, v_pre, v,
                                                       vrows, rest_speed))
        if sweep + 1 >= sweeps and not change > tolerance:
            break
    top = 0
    for b in range(nb):
        top = max(top, levels[b])
    if top == 0:
        return
    for stage in range(top + 1):
        for sweep in range(max_sweeps):
            change = 0.0
            for b in range(nb):
                if levels[b] < 0:
                    continue
                base = body_ptr[b] * width
                for a in range(base, base + row_count[b]):
                    i = active[a] // width
                    k = active[a] - i * width
                    bo = -1
                    frozen = 0
                    if k >= PAIR_ROW:
                        j = cand_j[i, k - PAIR_ROW]
                        if body_unpinned_rigid[body_s[j]]:
                            bo = body_s[j]
                    if bo < 0:  # a static partner: the ground, a collider, a pinned body
                        if levels[b] != stage:
                            continue
                    elif levels[bo] < 0:
                        continue
                    elif levels[b] == stage and levels[bo] < stage:
                        frozen = 1
                    elif levels[bo] == stage and levels[b] < stage:
                        frozen = 2
                    else:
                        continue
                    found, nx, ny, nz, lev, w_o, j, ms, mk, e = contact_row(i, k, ground, planes, pairs, props, x, shape)
                    change = max(change, _velocity_contact(i, k, b, bo, j, nx, ny, nz, 0.0, ms, mk,
                                                           e, frozen, bodies, start, poses,
                                                           shape, v_pre, v, vrows, rest_speed))
            if sweep + 1 >= shock_sweeps and not change > tolerance:
                break


@parallel_kernel
def set_body_velocities(x, v, omega, body_s, touched, body_centre, vel):
    """v_i = V + Ω × (x_i − T), ω_i = Ω for the particles of the bodies the velocity pass
    touched."""
    for i in prange(x.shape[0]):
        b = body_s[i]
        if touched[b]:
            set_rigid_velocity(v, omega, x, i, body_centre[b, 0], body_centre[b, 1],
                               body_centre[b, 2], vel[b, 0], vel[b, 1], vel[b, 2], vel[b, 3],
                               vel[b, 4], vel[b, 5])
