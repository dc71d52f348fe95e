"""Shape matching of oriented-particle clusters (Müller & Chentanez 2011, §4) and rigid bodies.

Soft bodies (stiffness < 1): every particle k owns the cluster {k} ∪ neighbours(k). Member j
enters with the weight w_j = m_j / (deg_j + 1), so each particle's mass is split evenly over the
clusters that contain it; with that weighting the Jacobi average of the goals conserves linear
momentum exactly. The moment matrix of cluster k (eq. 9 of the paper, with the rotations in the
order that follows from integrating over the ellipsoid's volume):

    A_k = Σ_j w_j (p_j − c_k)(x̄_j − c̄_k)ᵀ + (w_j / 5) R(q_j) diag(a_j², b_j², c_j²) R(q̄_j)ᵀ

(current rotation on the left, rest rotation transposed on the right). Its rotation comes from
the warm-started quaternion iteration of Müller et al. 2016, started from the particle's own
predicted rotation q_k q̄_k⁻¹ (no hidden solver state). Each particle then *gathers* the goals
c_k + R_k(x̄_i − c̄_k) of the clusters that contain it (its own and its neighbours' — the graph is
symmetric) and moves toward their mean with an XPBD compliance (Macklin et al. 2016):
Δλ = (−C − βλ)/(1 + β), p += Δλ, with β = 1/(ω₀h)² from :func:`.settings.compliance_ratio`.
Nothing is scattered, so there are no racing writes and any thread count gives the same bits.
Each soft body is also one whole-body cluster, fitted like a rigid body (below, on p alone, with
pinned particles as pivots): the particle's goal is the blend (1 − w)·(mean local goal) +
w·(T + R r̄_i), w = ``stages.soft.BODY_GOAL_WEIGHT`` (see :func:`gather_goals`).

Rigid bodies (stiffness 1) are *one* cluster: the whole body. Local clusters with zero compliance
only converge to rigidity with a number of iterations that grows with the graph's diameter
(the larger the graph, the softer one iteration leaves it); the whole-body
fit is exact after every iteration at any resolution and costs one reduction per body. The
reduction runs over fixed chunks of particles that are summed in order, so it is deterministic.
Contacts act on a *pinned* rigid body through the same fit: a particle with a contact
correction dp enters at its corrected position p + dp with a weight of ``heavy`` (10⁶) × the
body's mass, like a pinned particle. Unpinned rigid bodies meet the ground, colliders and
other bodies as bodies instead (:mod:`.rigid_contacts`): a least-squares fit to pushed-out
particles pins each contact point, which acts like infinite friction even on a frictionless
ground (a tilted box slid sideways by a different amount at every substep count).
"""

from __future__ import annotations

import math

from ..jit import kernel, parallel_kernel, prange
from .linalg import (add_particle_momentum, extract_rotation, quat_mul, quat_to_mat, set_rigid_pose,
                     set_rigid_velocity)


@parallel_kernel
def ellipsoid_moments(qp, q_rest, radii, weight, active, out):
    """out[j] = (w_j/5) R(q_j) diag(a², b², c²) R(q̄_j)ᵀ, row-major (9,), for active particles."""
    n = qp.shape[0]
    for j in prange(n):
        if not active[j]:
            continue
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = quat_to_mat(qp[j, 0], qp[j, 1], qp[j, 2], qp[j, 3])
        s00, s01, s02, s10, s11, s12, s20, s21, s22 = quat_to_mat(
            q_rest[j, 0], q_rest[j, 1], q_rest[j, 2], q_rest[j, 3])
        e = 0.2 * weight[j]
        a2 = e * radii[j, 0] * radii[j, 0]
        b2 = e * radii[j, 1] * radii[j, 1]
        c2 = e * radii[j, 2] * radii[j, 2]
        # (R D) S^T: out[r, c] = Σ_k R[r, k] D_k S[c, k]
        out[j, 0] = r00 * a2 * s00 + r01 * b2 * s01 + r02 * c2 * s02
        out[j, 1] = r00 * a2 * s10 + r01 * b2 * s11 + r02 * c2 * s12
        out[j, 2] = r00 * a2 * s20 + r01 * b2 * s21 + r02 * c2 * s22
        out[j, 3] = r10 * a2 * s00 + r11 * b2 * s01 + r12 * c2 * s02
        out[j, 4] = r10 * a2 * s10 + r11 * b2 * s11 + r12 * c2 * s12
        out[j, 5] = r10 * a2 * s20 + r11 * b2 * s21 + r12 * c2 * s22
        out[j, 6] = r20 * a2 * s00 + r21 * b2 * s01 + r22 * c2 * s02
        out[j, 7] = r20 * a2 * s10 + r21 * b2 * s11 + r22 * c2 * s12
        out[j, 8] = r20 * a2 * s20 + r21 * b2 * s21 + r22 * c2 * s22


@parallel_kernel
def cluster_rotations(p, qp, q_rest, x_rest, moments, weight, wsum, rest_centre, nbr_ptr, nbr_idx,
                      soft, max_iter, centre_out, rot_out, quat_out):
    """Centre c_k and rotation R_k of every soft cluster (one pass over its members).

    A is accumulated relative to p_k instead of c_k: since Σ w_j (x̄_j − c̄_k) = 0 both give the
    same matrix, and one loop suffices.
    """
    n = p.shape[0]
    for k in prange(n):
        if not soft[k]:
            continue
        px, py, pz = p[k, 0], p[k, 1], p[k, 2]
        cbx, cby, cbz = rest_centre[k, 0], rest_centre[k, 1], rest_centre[k, 2]
        sx = 0.0
        sy = 0.0
        sz = 0.0
        a00 = moments[k, 0]
        a01 = moments[k, 1]
        a02 = moments[k, 2]
        a10 = moments[k, 3]
        a11 = moments[k, 4]
        a12 = moments[k, 5]
        a20 = moments[k, 6]
        a21 = moments[k, 7]
        a22 = moments[k, 8]
        for e in range(nbr_ptr[k], nbr_ptr[k + 1]):
            j = nbr_idx[e]
            wj = weight[j]
            dx = wj * (p[j, 0] - px)
            dy = wj * (p[j, 1] - py)
            dz = wj * (p[j, 2] - pz)
            sx += dx
            sy += dy
            sz += dz
            bx = x_rest[j, 0] - cbx
            by = x_rest[j, 1] - cby
            bz = x_rest[j, 2] - cbz
            a00 += dx * bx + moments[j, 0]
            a01 += dx * by + moments[j, 1]
            a02 += dx * bz + moments[j, 2]
            a10 += dy * bx + moments[j, 3]
            a11 += dy * by + moments[j, 4]
            a12 += dy * bz + moments[j, 5]
            a20 += dz * bx + moments[j, 6]
            a21 += dz * by + moments[j, 7]
            a22 += dz * bz + moments[j, 8]
        inv_w = 1.0 / wsum[k]
        centre_out[k, 0] = px + sx * inv_w
        centre_out[k, 1] = py + sy * inv_w
        centre_out[k, 2] = pz + sz * inv_w
        # warm start: the particle's predicted rotation q_k q̄_k⁻¹
        qw, qx, qy, qz = quat_mul(qp[k, 0], qp[k, 1], qp[k, 2], qp[k, 3],
                                  q_rest[k, 0], -q_rest[k, 1], -q_rest[k, 2], -q_rest[k, 3])
        qw, qx, qy, qz = extract_rotation(a00, a01, a02, a10, a11, a12, a20, a21, a22,
                                          qw, qx, qy, qz, max_iter)
        quat_out[k, 0] = qw
        quat_out[k, 1] = qx
        quat_out[k, 2] = qy
        quat_out[k, 3] = qz
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = quat_to_mat(qw, qx, qy, qz)
        rot_out[k, 0] = r00
        rot_out[k, 1] = r01
        rot_out[k, 2] = r02
        rot_out[k, 3] = r10
        rot_out[k, 4] = r11
        rot_out[k, 5] = r12
        rot_out[k, 6] = r20
        rot_out[k, 7] = r21
        rot_out[k, 8] = r22


@kernel
def _goal_term(i, k, x_rest, centre, rot, rest_centre):
    bx = x_rest[i, 0] - rest_centre[k, 0]
    by = x_rest[i, 1] - rest_centre[k, 1]
    bz = x_rest[i, 2] - rest_centre[k, 2]
    gx = centre[k, 0] + rot[k, 0] * bx + rot[k, 1] * by + rot[k, 2] * bz
    gy = centre[k, 1] + rot[k, 3] * bx + rot[k, 4] * by + rot[k, 5] * bz
    gz = centre[k, 2] + rot[k, 6] * bx + rot[k, 7] * by + rot[k, 8] * bz
    return gx, gy, gz


@parallel_kernel
def gather_goals(p, qp, q_rest, x_rest, centre, rot, quat, rest_centre, nbr_ptr, nbr_idx, soft,
                 inv_m, beta, lam, residual, rest_rel, body_s, body_centre, body_quat, body_weight):
    """Each soft particle moves toward its goal (XPBD): the mean of (a) the mean goal of the
    local clusters containing it and (b) its body goal T + R r̄_i, the whole body's best rigid
    pose (:func:`rigid_chunk_sums` / :func:`rigid_bodies_solve` on the soft bodies).

    (b) is the whole-body cluster of soft bodies: local clusters alone restore a deformation that
    spans many particles at a rate that falls with the square of its size in particles (a Jacobi
    smoother), so a body of a few hundred particles sags on the ground at any stiffness. With
    (b) every non-rigid mode is restored, and the sag under gravity is about the
    g/ω₀² of the stiffness. One constraint to the mean goal (not two in sequence) keeps the
    XPBD step exact for the two springs, so substeps converge as fast as before.

    Also sets its orientation to R_i q̄_i. Reads only cluster results and its own p: no races.
    """
    n = p.shape[0]
    for i in prange(n):
        if not soft[i]:
            continue
        gx, gy, gz = _goal_term(i, i, x_rest, centre, rot, rest_centre)
        for e in range(nbr_ptr[i], nbr_ptr[i + 1]):
            tx, ty, tz = _goal_term(i, nbr_idx[e], x_rest, centre, rot, rest_centre)
            gx += tx
            gy += ty
            gz += tz
        inv_count = 1.0 / (nbr_ptr[i + 1] - nbr_ptr[i] + 1)
        b = body_s[i]
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = quat_to_mat(
            body_quat[b, 0], body_quat[b, 1], body_quat[b, 2], body_quat[b, 3])
        bx, by, bz = rest_rel[i, 0], rest_rel[i, 1], rest_rel[i, 2]
        wl = 1.0 - body_weight
        cx = p[i, 0] - (wl * gx * inv_count + body_weight * (body_centre[b, 0] + r00 * bx + r01 * by + r02 * bz))
        cy = p[i, 1] - (wl * gy * inv_count + body_weight * (body_centre[b, 1] + r10 * bx + r11 * by + r12 * bz))
        cz = p[i, 2] - (wl * gz * inv_count + body_weight * (body_centre[b, 2] + r20 * bx + r21 * by + r22 * bz))
        residual[i] = math.sqrt(cx * cx + cy * cy + cz * cz)
        rw, rx, ry, rz = quat_mul(quat[i, 0], quat[i, 1], quat[i, 2], quat[i, 3],
                                  q_rest[i, 0], q_rest[i, 1], q_rest[i, 2], q_rest[i, 3])
        qp[i, 0] = rw
        qp[i, 1] = rx
        qp[i, 2] = ry
        qp[i, 3] = rz
        b = beta[i]
        if inv_m[i] == 0.0 or b == math.inf:  # pinned, or stiffness 0: no spring at all
            continue
        s = 1.0 / (1.0 + b)
        dx = (-cx - b * lam[i, 0]) * s
        dy = (-cy - b * lam[i, 1]) * s
        dz = (-cz - b * lam[i, 2]) * s
        lam[i, 0] += dx
        lam[i, 1] += dy
        lam[i, 2] += dz
        p[i, 0] += dx
        p[i, 1] += dy
        p[i, 2] += dz


NSUM = 16


@parallel_kernel
def rigid_chunk_sums(p, dp, m, pinned, rest_rel, chunk_start, chunk_end, chunk_body,
                     body_rigid, body_mass, heavy, body_centre, out, use_dp):
    """Per chunk of a rigid body: Σw, Σw P, Σw B, Σw P Bᵀ with P = p + dp − T, B = r̄ (16).

    Weights are the masses, except that pinned particles and particles with a contact correction
    dp weigh ``heavy`` × the body's mass (see the module docstring); T is the body's last pose.
    ``body_rigid`` selects the bodies to fit; ``use_dp`` = False fits p alone (the whole-body
    cluster of soft bodies, where contacts move p directly).
    """
    for c in prange(chunk_start.shape[0]):
        b = chunk_body[c]
        for k in range(NSUM):
            out[c, k] = 0.0
        if not body_rigid[b]:
            continue
        tx, ty, tz = body_centre[b, 0], body_centre[b, 1], body_centre[b, 2]
        big = heavy * body_mass[b]
        for i in range(chunk_start[c], chunk_end[c]):
            w = m[i]
            px = p[i, 0] - tx
            py = p[i, 1] - ty
            pz = p[i, 2] - tz
            if pinned[i]:
                w = big
            if use_dp:
                if dp[i, 0] != 0.0 or dp[i, 1] != 0.0 or dp[i, 2] != 0.0:
                    w = big
                px += dp[i, 0]
                py += dp[i, 1]
                pz += dp[i, 2]
            bx, by, bz = rest_rel[i, 0], rest_rel[i, 1], rest_rel[i, 2]
            out[c, 0] += w
            out[c, 1] += w * px
            out[c, 2] += w * py
            out[c, 3] += w * pz
            out[c, 4] += w * bx
            out[c, 5] += w * by
            out[c, 6] += w * bz
            wx, wy, wz = w * px, w * py, w * pz
            out[c, 7] += wx * bx
            out[c, 8] += wx * by
            out[c, 9] += wx * bz
            out[c, 10] += wy * bx
            out[c, 11] += wy * by
            out[c, 12] += wy * bz
            out[c, 13] += wz * bx
            out[c, 14] += wz * by
            out[c, 15] += wz * bz


@kernel
def rigid_bodies_solve(sums, body_chunk_ptr, body_rigid, body_ellipsoids, body_centre, body_quat,
                       max_iter, world_ellipsoids):
    """Sum each rigid body's chunks in order; rotation R of A = Σw(P − P̄)(B − B̄)ᵀ + E
    (Müller et al. 2016) and the pose T = T₀ + P̄ − R B̄, so that p_i = T + R r̄_i.

    All particles of a rigid body share its rotation R₀ (the warm start), so their ellipsoid
    terms sum to E = R₀ Σ_j (m_j/5) R(q̄_j) diag(a², b², c²) R(q̄_j)ᵀ = R₀ S̄, with S̄ =
    ``body_ellipsoids`` precomputed: no per-particle pass. The particles of a soft body turn
    on their own: ``world_ellipsoids`` = True takes ``body_ellipsoids`` as E itself,
    Σ_j (m_j/5) R(q_j) D_j² R(q̄_j)ᵀ with their current rotations. (R₀ S̄ there would pull the
    fit toward its warm start, the first particle's orientation: a soft body on the ground would
    keep rocking, differently at one and at two iterations.)"""
    s = [0.0] * NSUM
    for b in range(body_chunk_ptr.shape[0] - 1):
        if not body_rigid[b]:
            continue
        for k in range(NSUM):
            s[k] = 0.0
        for c in range(body_chunk_ptr[b], body_chunk_ptr[b + 1]):
            for k in range(NSUM):
                s[k] += sums[c, k]
        inv_w = 1.0 / s[0]
        px, py, pz = s[1] * inv_w, s[2] * inv_w, s[3] * inv_w
        bx, by, bz = s[4] * inv_w, s[5] * inv_w, s[6] * inv_w
        w = s[0]
        e = body_ellipsoids
        if world_ellipsoids:
            o00, o01, o02, o10, o11, o12, o20, o21, o22 = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0
        else:
            o00, o01, o02, o10, o11, o12, o20, o21, o22 = quat_to_mat(
                body_quat[b, 0], body_quat[b, 1], body_quat[b, 2], body_quat[b, 3])
        qw, qx, qy, qz = extract_rotation(
            s[7] - w * px * bx + o00 * e[b, 0, 0] + o01 * e[b, 1, 0] + o02 * e[b, 2, 0],
            s[8] - w * px * by + o00 * e[b, 0, 1] + o01 * e[b, 1, 1] + o02 * e[b, 2, 1],
            s[9] - w * px * bz + o00 * e[b, 0, 2] + o01 * e[b, 1, 2] + o02 * e[b, 2, 2],
            s[10] - w * py * bx + o10 * e[b, 0, 0] + o11 * e[b, 1, 0] + o12 * e[b, 2, 0],
            s[11] - w * py * by + o10 * e[b, 0, 1] + o11 * e[b, 1, 1] + o12 * e[b, 2, 1],
            s[12] - w * py * bz + o10 * e[b, 0, 2] + o11 * e[b, 1, 2] + o12 * e[b, 2, 2],
            s[13] - w * pz * bx + o20 * e[b, 0, 0] + o21 * e[b, 1, 0] + o22 * e[b, 2, 0],
            s[14] - w * pz * by + o20 * e[b, 0, 1] + o21 * e[b, 1, 1] + o22 * e[b, 2, 1],
            s[15] - w * pz * bz + o20 * e[b, 0, 2] + o21 * e[b, 1, 2] + o22 * e[b, 2, 2],
            body_quat[b, 0], body_quat[b, 1], body_quat[b, 2], body_quat[b, 3], max_iter)
        body_quat[b, 0] = qw
        body_quat[b, 1] = qx
        body_quat[b, 2] = qy
        body_quat[b, 3] = qz
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = quat_to_mat(qw, qx, qy, qz)
        body_centre[b, 0] += px - (r00 * bx + r01 * by + r02 * bz)
        body_centre[b, 1] += py - (r10 * bx + r11 * by + r12 * bz)
        body_centre[b, 2] += pz - (r20 * bx + r21 * by + r22 * bz)


@parallel_kernel
def rigid_apply(p, qp, q_rest, rest_rel, body_s, rigid, body_centre, body_quat):
    """p_i = c + R r̄_i and q_i = q_body q̄_i for the particles of rigid bodies."""
    n = p.shape[0]
    for i in prange(n):
        if not rigid[i]:
            continue
        set_rigid_pose(p, qp, q_rest, rest_rel, i, body_s[i], body_centre, body_quat)


@parallel_kernel
def velocity_chunk_sums(x, v, omega, m, flag, shape, chunk_start, chunk_end, chunk_body, body_ptr,
                        body_active, body_mass, heavy, out):
    """Sums of the weighted rigid velocity fit (as :func:`.integrate.damping_chunk_sums`, with
    the particles flagged by the ground restitution pass weighing ``heavy`` × the body's mass):
    the rigid body's velocity after a restitution change is the rigid field closest to the
    changed contact velocities, so a single contact acts as a pivot (as in the position fit)."""
    for c in prange(chunk_start.shape[0]):
        b = chunk_body[c]
        for k in range(out.shape[1]):
            out[c, k] = 0.0
        if not body_active[b]:
            continue
        ref = body_ptr[b]
        big = heavy * body_mass[b]
        for i in range(chunk_start[c], chunk_end[c]):
            mi = m[i]
            if flag[i]:
                mi = big
            add_particle_momentum(out, c, i, ref, mi, x, v, omega, shape)


@parallel_kernel
def rigid_velocity_apply(x, v, omega, body_s, rigid, body_active, motion):
    """v_i = v_c + ω × (x_i − c), ω_i = ω for the particles of the bodies refitted."""
    n = x.shape[0]
    for i in prange(n):
        b = body_s[i]
        if not rigid[i] or not body_active[b]:
            continue
        set_rigid_velocity(v, omega, x, i, motion[b, 0], motion[b, 1], motion[b, 2], motion[b, 3],
                           motion[b, 4], motion[b, 5], motion[b, 6], motion[b, 7], motion[b, 8])


@kernel
def body_orientations(q, body_ptr, q_rest_conj_first, out):
    """Each body's orientation from its first particle: out[b] = q[first] · q̄_first⁻¹ (B, 4).

    All particles of a rigid body turn with it, so any one of them gives its rotation; for a
    soft body this is the warm start of its whole-body fit. (A kernel: numpy's stack of four
    products cost 50 µs per call, a third of a 1k-particle step.)"""
    for b in range(body_ptr.shape[0] - 1):
        i = body_ptr[b]
        rw, rx, ry, rz = quat_mul(q[i, 0], q[i, 1], q[i, 2], q[i, 3], q_rest_conj_first[b, 0],
                                  q_rest_conj_first[b, 1], q_rest_conj_first[b, 2],
                                  q_rest_conj_first[b, 3])
        out[b, 0] = rw
        out[b, 1] = rx
        out[b, 2] = ry
        out[b, 3] = rz
