"""Prediction, velocity update and damping (Müller & Chentanez 2011, §3; PBD 2007 §3.5).

All drivers write only their own particle's rows, so results do not depend on the thread count.
"""

from __future__ import annotations

import math

from ..jit import checked_kernel, kernel, parallel_kernel, prange
from .linalg import (add_particle_momentum, angular_velocity_from, quat_rotate_exact, quat_to_mat,
                     shape_matrix, solve_sym3)


@parallel_kernel
def predict(x, v, q, omega, inv_m, gx, gy, gz, h, max_rotation, p, qp, body_s, spin_on, spin_centre,
            spin):
    """v += h g; p = x + h v; q_p = exp(ω h)·q exactly (axis ω/|ω|, angle |ω|h).

    |ω|h is clamped to ``max_rotation`` (the guard's cap on spin per substep). Pinned
    particles (inv_m = 0) stay at x; the driver moves them to their targets.
    """
    n = x.shape[0]
    for i in prange(n):
        if inv_m[i] == 0.0:
            for k in range(3):
                p[i, k] = x[i, k]
            for k in range(4):
                qp[i, k] = q[i, k]
            continue
        v[i, 0] += h * gx
        v[i, 1] += h * gy
        v[i, 2] += h * gz
        for k in range(3):
            p[i, k] = x[i, k] + h * v[i, k]
        wx, wy, wz = omega[i, 0], omega[i, 1], omega[i, 2]
        w = math.sqrt(wx * wx + wy * wy + wz * wz)
        if w * h > max_rotation:
            s = max_rotation / (w * h)
            wx *= s
            wy *= s
            wz *= s
            omega[i, 0] = wx
            omega[i, 1] = wy
            omega[i, 2] = wz
        b = body_s[i]
        if spin_on[b]:
            # the centripetal term of the exact rotation of the body about its mass centre c at
            # its angular velocity ω_b: v is the chord velocity of the last substep, so
            # x + h v + 2(cos θ − 1) r⊥ (θ = |ω_b| h) is exactly c + h v_c + R(θ) r for a rigid
            # spin. A linear prediction loses (ωh)²·3/8 of a free spin per substep. Summed
            # over the body it moves no momentum.
            sx, sy, sz = spin[b, 0], spin[b, 1], spin[b, 2]
            wl = math.sqrt(sx * sx + sy * sy + sz * sz)
            if wl * h > max_rotation:
                wl = max_rotation / h
            if wl > 0.0:
                ws = math.sqrt(sx * sx + sy * sy + sz * sz)
                nx, ny, nz = sx / ws, sy / ws, sz / ws
                rx = x[i, 0] - spin_centre[b, 0]
                ry = x[i, 1] - spin_centre[b, 1]
                rz = x[i, 2] - spin_centre[b, 2]
                d = nx * rx + ny * ry + nz * rz
                f = 2.0 * (math.cos(wl * h) - 1.0)
                p[i, 0] += f * (rx - d * nx)
                p[i, 1] += f * (ry - d * ny)
                p[i, 2] += f * (rz - d * nz)
        qw, qx, qy, qz = quat_rotate_exact(wx, wy, wz, h, q[i, 0], q[i, 1], q[i, 2], q[i, 3])
        qp[i, 0] = qw
        qp[i, 1] = qx
        qp[i, 2] = qy
        qp[i, 3] = qz


@parallel_kernel
def update_velocities(x, v, q, omega, p, qp, inv_h):
    """v = (p − x)/h, ω from q_p·q⁻¹ on the shortest arc; then x = p, q = normalize(q_p)."""
    n = x.shape[0]
    for i in prange(n):
        for k in range(3):
            v[i, k] = (p[i, k] - x[i, k]) * inv_h
            x[i, k] = p[i, k]
        wx, wy, wz = angular_velocity_from(qp[i, 0], qp[i, 1], qp[i, 2], qp[i, 3],
                                           q[i, 0], q[i, 1], q[i, 2], q[i, 3], inv_h)
        omega[i, 0] = wx
        omega[i, 1] = wy
        omega[i, 2] = wz
        nrm = math.sqrt(qp[i, 0] ** 2 + qp[i, 1] ** 2 + qp[i, 2] ** 2 + qp[i, 3] ** 2)
        for k in range(4):
            q[i, k] = qp[i, k] / nrm


@kernel
def _store_shape(out, i, qw, qx, qy, qz, ra, rb, rc):
    m00, m01, m02, m11, m12, m22 = shape_matrix(qw, qx, qy, qz, ra, rb, rc)
    out[i, 0] = m00
    out[i, 1] = m01
    out[i, 2] = m02
    out[i, 3] = m11
    out[i, 4] = m12
    out[i, 5] = m22


@parallel_kernel
def shape_matrices(q, radii, out):
    """out[i] = R diag(a², b², c²) Rᵀ packed (6,): support distances for contacts."""
    n = q.shape[0]
    for i in prange(n):
        _store_shape(out, i, q[i, 0], q[i, 1], q[i, 2], q[i, 3], radii[i, 0], radii[i, 1], radii[i, 2])


@parallel_kernel
def previous_shape_matrices(q, omega, radii, h, out):
    """out[i] = :func:`shape_matrices` at exp(−ω h)·q: the orientation a particle had one
    substep ago. ω is the chord spin of that substep, so this is exact up to what changed ω
    since (damping, a pinned rigid body's velocity refit; in a bake's first substep ω is the
    initial spin). Computed from the state alone, so a resumed bake gets the same bits.
    Contacts measure the overlap a particle already had with the shape its last push-out used;
    what its turning has pressed in since is contact-point motion."""
    n = q.shape[0]
    for i in prange(n):
        qw, qx, qy, qz = quat_rotate_exact(-omega[i, 0], -omega[i, 1], -omega[i, 2], h,
                                           q[i, 0], q[i, 1], q[i, 2], q[i, 3])
        _store_shape(out, i, qw, qx, qy, qz, radii[i, 0], radii[i, 1], radii[i, 2])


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
def damping_chunk_sums(x, v, omega, m, shape, chunk_start, chunk_end, chunk_body, body_ptr, body_active, out):
    """Per chunk: Σm, Σm r, Σm v, Σ(m r×v + I_i ω_i), Σm r rᵀ + m/5·M_i with r = x − x_ref(body).

    The particles' own spin I_i ω_i (I_i = m/5 (tr M_i − M_i), M_i = R diag(a², b², c²) Rᵀ) is
    part of the angular momentum: without it a spinning body would lose spin to the damping.

    Fixed chunks, summed in order by :func:`damping_apply`: bit-identical for any thread count.
    """
    for c in prange(chunk_start.shape[0]):
        b = chunk_body[c]
        for k in range(out.shape[1]):
            out[c, k] = 0.0
        if not body_active[b]:
            continue
        ref = body_ptr[b]
        for i in range(chunk_start[c], chunk_end[c]):
            mi = m[i]
            add_particle_momentum(out, c, i, ref, mi, x, v, omega, shape)


@kernel
def damping_bodies(sums, body_chunk_ptr, body_active, body_ptr, x, out):
    """Per body: mass centre c, velocity v_cm and ω = I⁻¹ L (PBD 2007, §3.5) → out (B, 6+3)."""
    for b in range(body_chunk_ptr.shape[0] - 1):
        for k in range(9):
            out[b, k] = 0.0
        if not body_active[b]:
            continue
        s = [0.0] * 16
        for c in range(body_chunk_ptr[b], body_chunk_ptr[b + 1]):
            for k in range(16):
                s[k] += sums[c, k]
        mt = s[0]
        cx, cy, cz = s[1] / mt, s[2] / mt, s[3] / mt
        vx, vy, vz = s[4] / mt, s[5] / mt, s[6] / mt
        # angular momentum and second moment about the mass centre
        lx = s[7] - mt * (cy * vz - cz * vy)
        ly = s[8] - mt * (cz * vx - cx * vz)
        lz = s[9] - mt * (cx * vy - cy * vx)
        c00 = s[10] - mt * cx * cx
        c01 = s[11] - mt * cx * cy
        c02 = s[12] - mt * cx * cz
        c11 = s[13] - mt * cy * cy
        c12 = s[14] - mt * cy * cz
        c22 = s[15] - mt * cz * cz
        tr = c00 + c11 + c22
        wx, wy, wz = solve_sym3(tr - c00, -c01, -c02, tr - c11, -c12, tr - c22, lx, ly, lz)
        ref = body_ptr[b]
        out[b, 0] = cx + x[ref, 0]
        out[b, 1] = cy + x[ref, 1]
        out[b, 2] = cz + x[ref, 2]
        out[b, 3] = vx
        out[b, 4] = vy
        out[b, 5] = vz
        out[b, 6] = wx
        out[b, 7] = wy
        out[b, 8] = wz


@parallel_kernel
def damping_apply(x, v, omega, body_s, inv_m, body_motion, body_factor):
    """v += k (v_cm + ω × r − v), ω_i += k (ω − ω_i): removes only the non-rigid part of each
    body's motion. The rigid field is the projection of (v, ω_i) in the kinetic-energy norm
    (spins included, see :func:`damping_chunk_sums`), so moving both toward it never adds
    energy; moving v alone did when the particles spun faster than the body."""
    n = x.shape[0]
    for i in prange(n):
        b = body_s[i]
        k = body_factor[b]
        if k == 0.0 or inv_m[i] == 0.0:
            continue
        rx = x[i, 0] - body_motion[b, 0]
        ry = x[i, 1] - body_motion[b, 1]
        rz = x[i, 2] - body_motion[b, 2]
        wx, wy, wz = body_motion[b, 6], body_motion[b, 7], body_motion[b, 8]
        v[i, 0] += k * (body_motion[b, 3] + wy * rz - wz * ry - v[i, 0])
        v[i, 1] += k * (body_motion[b, 4] + wz * rx - wx * rz - v[i, 1])
        v[i, 2] += k * (body_motion[b, 5] + wx * ry - wy * rx - v[i, 2])
        omega[i, 0] += k * (wx - omega[i, 0])
        omega[i, 1] += k * (wy - omega[i, 1])
        omega[i, 2] += k * (wz - omega[i, 2])


@checked_kernel
def first_unstable(x, v, q, max_speed):
    """Index of the first particle with a non-finite value or |v| > max_speed, else −1.

    Compiled without fastmath so the NaN/Inf tests survive (the stability guard).
    """
    limit = max_speed * max_speed
    for i in range(x.shape[0]):
        s = v[i, 0] * v[i, 0] + v[i, 1] * v[i, 1] + v[i, 2] * v[i, 2]
        if not (s <= limit):
            return i
        for k in range(3):
            if not math.isfinite(x[i, k]):
                return i
        for k in range(4):
            if not math.isfinite(q[i, k]):
                return i
    return -1


@parallel_kernel
def frame_energies(x, v, m, gx, gy, gz):
    """(max |v|², Σ ½ m v², Σ −m g·x) of the frame's end state."""
    n = x.shape[0]
    vmax2 = 0.0
    kinetic = 0.0
    potential = 0.0
    for i in prange(n):
        s = v[i, 0] * v[i, 0] + v[i, 1] * v[i, 1] + v[i, 2] * v[i, 2]
        vmax2 = max(vmax2, s)
        kinetic += 0.5 * m[i] * s
        potential -= m[i] * (gx * x[i, 0] + gy * x[i, 1] + gz * x[i, 2])
    return vmax2, kinetic, potential


@parallel_kernel
def gather_rows(src, index, dst):
    """dst[i] = src[index[i]] (the model's permutation between input and solver order)."""
    n = index.shape[0]
    width = src.shape[1]
    for i in prange(n):
        k = index[i]
        for c in range(width):
            dst[i, c] = src[k, c]


@parallel_kernel
def gather_state(x, v, q, omega, index, x_out, v_out, q_out, omega_out):
    """The four state arrays permuted at once: out[i] = in[index[i]]."""
    n = index.shape[0]
    for i in prange(n):
        k = index[i]
        for c in range(3):
            x_out[i, c] = x[k, c]
            v_out[i, c] = v[k, c]
            omega_out[i, c] = omega[k, c]
        for c in range(4):
            q_out[i, c] = q[k, c]
