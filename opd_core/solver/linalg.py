"""Hand-written 3×3 and quaternion algebra for the kernels.

No ``np.dot`` (Debian's Blender has no scipy, which numba's ``np.dot`` needs) and no allocation:
helpers take and return scalars and tuples so numba keeps them in registers inside the parallel
loops. Quaternions are (w, x, y, z); a matrix tuple is row-major (m00, m01, ..., m22).
"""

from __future__ import annotations

import math

from ..jit import kernel


@kernel
def quat_mul(aw, ax, ay, az, bw, bx, by, bz):
    """Hamilton product a·b."""
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


@kernel
def quat_normalize(w, x, y, z):
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if n > 0.0:
        inv = 1.0 / n
        return w * inv, x * inv, y * inv, z * inv
    return 1.0, 0.0, 0.0, 0.0


@kernel
def quat_to_mat(w, x, y, z):
    """Unit quaternion → rotation matrix tuple; its columns are the rotated axes."""
    return (
        1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y),
        2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x),
        2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y),
    )


@kernel
def quat_rotate_exact(wx, wy, wz, h, qw, qx, qy, qz):
    """``quat(axis ω/|ω|, angle |ω|h) · q``: the exact rotation by a world angular velocity."""
    n = math.sqrt(wx * wx + wy * wy + wz * wz)
    if n == 0.0:
        return qw, qx, qy, qz
    half = 0.5 * n * h
    s = math.sin(half) / n
    rw, rx, ry, rz = quat_mul(math.cos(half), wx * s, wy * s, wz * s, qw, qx, qy, qz)
    return quat_normalize(rw, rx, ry, rz)


@kernel
def angular_velocity_from(qw, qx, qy, qz, pw, px, py, pz, inv_h):
    """ω such that q = exp(ω h) · p: from Δq = q·p⁻¹ flipped to w ≥ 0 (shortest arc)."""
    dw, dx, dy, dz = quat_mul(qw, qx, qy, qz, pw, -px, -py, -pz)
    if dw < 0.0:
        dw, dx, dy, dz = -dw, -dx, -dy, -dz
    s = math.sqrt(dx * dx + dy * dy + dz * dz)
    if s < 1.0e-12:
        return 2.0 * dx * inv_h, 2.0 * dy * inv_h, 2.0 * dz * inv_h
    k = 2.0 * math.atan2(s, dw) / s * inv_h
    return dx * k, dy * k, dz * k


@kernel
def extract_rotation(a00, a01, a02, a10, a11, a12, a20, a21, a22, qw, qx, qy, qz, max_iter):
    """Rotational part of the 3×3 matrix A, warm-started from q; returns the new q.

    Müller, Bender, Chentanez, Macklin 2016, "A Robust Method to Extract the Rotational Part of
    Deformations", Algorithm 1: ω = Σ_c r_c × a_c / (|Σ_c r_c · a_c| + ε), q ← exp(ω)·q.
    A is first scaled by its Frobenius norm so that ε = 1e-9 is relative (millimetre particles
    have moment matrices of 1e-12 kg m² and would otherwise stall). Handles inverted and
    rank-deficient A without branches; A = 0 returns q unchanged.
    """
    norm = math.sqrt(
        a00 * a00 + a01 * a01 + a02 * a02 + a10 * a10 + a11 * a11 + a12 * a12
        + a20 * a20 + a21 * a21 + a22 * a22
    )
    if not norm > 0.0:
        return qw, qx, qy, qz
    inv = 1.0 / norm
    a00 *= inv
    a01 *= inv
    a02 *= inv
    a10 *= inv
    a11 *= inv
    a12 *= inv
    a20 *= inv
    a21 *= inv
    a22 *= inv
    for _ in range(max_iter):
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = quat_to_mat(qw, qx, qy, qz)
        # Σ_c (column c of R) × (column c of A)
        wx = (r10 * a20 - r20 * a10) + (r11 * a21 - r21 * a11) + (r12 * a22 - r22 * a12)
        wy = (r20 * a00 - r00 * a20) + (r21 * a01 - r01 * a21) + (r22 * a02 - r02 * a22)
        wz = (r00 * a10 - r10 * a00) + (r01 * a11 - r11 * a01) + (r02 * a12 - r12 * a02)
        dot = (r00 * a00 + r10 * a10 + r20 * a20) + (r01 * a01 + r11 * a11 + r21 * a21) + (
            r02 * a02 + r12 * a12 + r22 * a22
        )
        den = 1.0 / (abs(dot) + 1.0e-9)
        wx *= den
        wy *= den
        wz *= den
        w = math.sqrt(wx * wx + wy * wy + wz * wz)
        if w < 1.0e-9:
            break
        half = 0.5 * w
        s = math.sin(half) / w
        nw, nx, ny, nz = quat_mul(math.cos(half), wx * s, wy * s, wz * s, qw, qx, qy, qz)
        qw, qx, qy, qz = quat_normalize(nw, nx, ny, nz)
    return qw, qx, qy, qz


@kernel
def shape_matrix(qw, qx, qy, qz, ra, rb, rc):
    """Symmetric R diag(a², b², c²) Rᵀ as (m00, m01, m02, m11, m12, m22).

    The support distance of the ellipsoid along a unit normal n is √(nᵀ M n).
    """
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = quat_to_mat(qw, qx, qy, qz)
    a2 = ra * ra
    b2 = rb * rb
    c2 = rc * rc
    m00 = r00 * r00 * a2 + r01 * r01 * b2 + r02 * r02 * c2
    m01 = r00 * r10 * a2 + r01 * r11 * b2 + r02 * r12 * c2
    m02 = r00 * r20 * a2 + r01 * r21 * b2 + r02 * r22 * c2
    m11 = r10 * r10 * a2 + r11 * r11 * b2 + r12 * r12 * c2
    m12 = r10 * r20 * a2 + r11 * r21 * b2 + r12 * r22 * c2
    m22 = r20 * r20 * a2 + r21 * r21 * b2 + r22 * r22 * c2
    return m00, m01, m02, m11, m12, m22


@kernel
def support_of(q, radii, i, nx, ny, nz):
    """Support distance of particle i's ellipsoid (orientation q[i], semi-axes radii[i]) along
    the unit normal n: |D Rᵀ n|, straight from the orientation (no shape matrix)."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = quat_to_mat(q[i, 0], q[i, 1], q[i, 2], q[i, 3])
    a = radii[i, 0] * (r00 * nx + r10 * ny + r20 * nz)
    b = radii[i, 1] * (r01 * nx + r11 * ny + r21 * nz)
    c = radii[i, 2] * (r02 * nx + r12 * ny + r22 * nz)
    return math.sqrt(a * a + b * b + c * c)


@kernel
def support(m, i, nx, ny, nz):
    """√(nᵀ M n) for the packed symmetric matrix row ``m[i]`` (6 entries)."""
    v = (
        m[i, 0] * nx * nx + m[i, 3] * ny * ny + m[i, 5] * nz * nz
        + 2.0 * (m[i, 1] * nx * ny + m[i, 2] * nx * nz + m[i, 4] * ny * nz)
    )
    return math.sqrt(max(v, 0.0))


@kernel
def solve_sym3(m00, m01, m02, m11, m12, m22, bx, by, bz):
    """x = M⁻¹ b for a symmetric 3×3 M by Cramer's rule; (0, 0, 0) if M is singular."""
    c00 = m11 * m22 - m12 * m12
    c01 = m12 * m02 - m01 * m22
    c02 = m01 * m12 - m11 * m02
    det = m00 * c00 + m01 * c01 + m02 * c02
    scale = max(abs(m00), abs(m11), abs(m22), abs(m01), abs(m02), abs(m12))
    if not abs(det) > 1.0e-14 * scale * scale * scale:
        return 0.0, 0.0, 0.0
    inv = 1.0 / det
    c11 = m00 * m22 - m02 * m02
    c12 = m02 * m01 - m00 * m12
    c22 = m00 * m11 - m01 * m01
    return (
        (c00 * bx + c01 * by + c02 * bz) * inv,
        (c01 * bx + c11 * by + c12 * bz) * inv,
        (c02 * bx + c12 * by + c22 * bz) * inv,
    )


@kernel
def add_particle_momentum(out, c, i, ref, mi, x, v, omega, shape):
    """Add particle i (weight ``mi``) to the body-momentum sums ``out[c]`` (16 values): Σm, Σm r,
    Σm v, Σ(m r×v + I_i ω_i), Σm r rᵀ + m/5·M_i, with r = x_i − x_ref and the particle's own
    spin I_i ω_i (I_i = m/5 (tr M_i − M_i), M_i = R diag(a², b², c²) Rᵀ as ``shape[i]``'s 6
    upper-triangle entries). Shared by the damping and the rigid velocity fit."""
    rx = x[i, 0] - x[ref, 0]
    ry = x[i, 1] - x[ref, 1]
    rz = x[i, 2] - x[ref, 2]
    out[c, 0] += mi
    out[c, 1] += mi * rx
    out[c, 2] += mi * ry
    out[c, 3] += mi * rz
    out[c, 4] += mi * v[i, 0]
    out[c, 5] += mi * v[i, 1]
    out[c, 6] += mi * v[i, 2]
    e = 0.2 * mi
    tr = shape[i, 0] + shape[i, 3] + shape[i, 5]
    ox, oy, oz = omega[i, 0], omega[i, 1], omega[i, 2]
    sx = e * ((tr - shape[i, 0]) * ox - shape[i, 1] * oy - shape[i, 2] * oz)
    sy = e * (-shape[i, 1] * ox + (tr - shape[i, 3]) * oy - shape[i, 4] * oz)
    sz = e * (-shape[i, 2] * ox - shape[i, 4] * oy + (tr - shape[i, 5]) * oz)
    out[c, 7] += mi * (ry * v[i, 2] - rz * v[i, 1]) + sx
    out[c, 8] += mi * (rz * v[i, 0] - rx * v[i, 2]) + sy
    out[c, 9] += mi * (rx * v[i, 1] - ry * v[i, 0]) + sz
    out[c, 10] += mi * rx * rx + e * shape[i, 0]
    out[c, 11] += mi * rx * ry + e * shape[i, 1]
    out[c, 12] += mi * rx * rz + e * shape[i, 2]
    out[c, 13] += mi * ry * ry + e * shape[i, 3]
    out[c, 14] += mi * ry * rz + e * shape[i, 4]
    out[c, 15] += mi * rz * rz + e * shape[i, 5]


@kernel
def set_rigid_velocity(v, omega, x, i, cx, cy, cz, vx, vy, vz, wx, wy, wz):
    """Particle i moves with the rigid field of centre c, velocity v_c and spin ω:
    v_i = v_c + ω × (x_i − c), ω_i = ω."""
    rx = x[i, 0] - cx
    ry = x[i, 1] - cy
    rz = x[i, 2] - cz
    v[i, 0] = vx + wy * rz - wz * ry
    v[i, 1] = vy + wz * rx - wx * rz
    v[i, 2] = vz + wx * ry - wy * rx
    omega[i, 0] = wx
    omega[i, 1] = wy
    omega[i, 2] = wz


@kernel
def set_rigid_pose(p, qp, q_rest, rest_rel, i, b, body_centre, body_quat):
    """p_i = c + R r̄_i and q_i = q_body q̄_i: particle i where its rigid body b's pose puts it."""
    qw, qx, qy, qz = body_quat[b, 0], body_quat[b, 1], body_quat[b, 2], body_quat[b, 3]
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = quat_to_mat(qw, qx, qy, qz)
    bx, by, bz = rest_rel[i, 0], rest_rel[i, 1], rest_rel[i, 2]
    p[i, 0] = body_centre[b, 0] + r00 * bx + r01 * by + r02 * bz
    p[i, 1] = body_centre[b, 1] + r10 * bx + r11 * by + r12 * bz
    p[i, 2] = body_centre[b, 2] + r20 * bx + r21 * by + r22 * bz
    rw, rx, ry, rz = quat_mul(qw, qx, qy, qz, q_rest[i, 0], q_rest[i, 1], q_rest[i, 2], q_rest[i, 3])
    qp[i, 0] = rw
    qp[i, 1] = rx
    qp[i, 2] = ry
    qp[i, 3] = rz
