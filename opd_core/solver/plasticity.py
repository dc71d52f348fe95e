"""Plastic flow of soft bodies' rest shape (kernels of :class:`~.stages.plasticity.Plasticity`).

Strain of a cluster (Müller et al. 2004, "Point based animation of elastic, plastic and melting
objects", §4; O'Brien et al. 2002). Cluster k (particle k and its neighbours, member weights
w_j = m_j / (deg_j + 1) as in :mod:`.shape_matching`) compares a configuration (y, q_y) with a
reference (x̄, q̄) by the linear map that fits it best, including the particles' ellipsoids so
that a cluster of one or two particles still has a full-rank fit (Müller & Chentanez 2011, eq. 9):

    A_pq = Σ_j w_j (y_j − c_y)(x̄_j − c̄)ᵀ + (w_j/5) R(q_y,j) D_j² R(q̄_j)ᵀ
    A_qq = Σ_j w_j (x̄_j − c̄)(x̄_j − c̄)ᵀ + (w_j/5) R(q̄_j) D_j² R(q̄_j)ᵀ
    A = A_pq A_qq⁻¹,   E = ½ (Aᵀ A − I) (Green strain),   ε_k = ‖E‖_F.

Aᵀ A does not see rotations, so no polar decomposition is needed, and a rigidly moved cluster
has ε = 0 exactly (A = R). For small strains E ≈ S − I of the polar decomposition A = R S.

The flow (:func:`plastic_flow`) moves each plastic particle's rest position and rest orientation
towards where it is now, seen from the body's rest frame: y_i = c̄_b + R_bᵀ (x_i − T_b) and
R_bᵀ q_i, with (T_b, R_b) the body's best rigid fit to its current shape. One global frame for
the whole body keeps the rest shape compatible: the local clusters and the whole-body goal all
see the same new rest shape, so a dented body stays dented and no part of it pulls the rest back.
"""

from __future__ import annotations

import math

from ..jit import parallel_kernel, prange
from .linalg import quat_mul, quat_to_mat, solve_sym3


@parallel_kernel
def cluster_strains(y, x_ref, moments_yr, moments_rr, weight, wsum, nbr_ptr, nbr_idx, active,
                    out, volume):
    """ε_k = ‖½(AᵀA − I)‖_F of every active cluster k (N,), dimensionless, and its volume
    ratio det A (N,); 0 and 1 elsewhere.

    ``y`` (N, 3) the configuration, ``x_ref`` (N, 3) the reference; ``moments_yr`` /
    ``moments_rr`` (N, 9) the particles' ellipsoid terms (w_j/5) R(q_y) D² R(q̄)ᵀ and
    (w_j/5) R(q̄) D² R(q̄)ᵀ (:func:`.shape_matching.ellipsoid_moments`). Sums are taken
    relative to particle k (Σ w (y_j − c_y)(x̄_j − c̄)ᵀ = Σ w (y_j − y_k)(x̄_j − x̄_k)ᵀ − W d_y d_xᵀ
    with d = c − (the point k)), one pass over the members.
    """
    n = y.shape[0]
    for k in prange(n):
        if not active[k]:
            out[k] = 0.0
            volume[k] = 1.0
            continue
        yx, yy, yz = y[k, 0], y[k, 1], y[k, 2]
        rx, ry, rz = x_ref[k, 0], x_ref[k, 1], x_ref[k, 2]
        sy0 = 0.0
        sy1 = 0.0
        sy2 = 0.0
        sr0 = 0.0
        sr1 = 0.0
        sr2 = 0.0
        p = [0.0] * 9  # Σ w (y_j − y_k)(x̄_j − x̄_k)ᵀ + ellipsoid terms, row-major
        q = [0.0] * 6  # Σ w (x̄_j − x̄_k)(x̄_j − x̄_k)ᵀ + ellipsoid terms, upper triangle
        for t in range(9):
            p[t] = moments_yr[k, t]
        q[0], q[1], q[2] = moments_rr[k, 0], moments_rr[k, 1], moments_rr[k, 2]
        q[3], q[4], q[5] = moments_rr[k, 4], moments_rr[k, 5], moments_rr[k, 8]
        for e in range(nbr_ptr[k], nbr_ptr[k + 1]):
            j = nbr_idx[e]
            wj = weight[j]
            dy0, dy1, dy2 = y[j, 0] - yx, y[j, 1] - yy, y[j, 2] - yz
            dr0, dr1, dr2 = x_ref[j, 0] - rx, x_ref[j, 1] - ry, x_ref[j, 2] - rz
            sy0 += wj * dy0
            sy1 += wj * dy1
            sy2 += wj * dy2
            sr0 += wj * dr0
            sr1 += wj * dr1
            sr2 += wj * dr2
            p[0] += wj * dy0 * dr0 + moments_yr[j, 0]
            p[1] += wj * dy0 * dr1 + moments_yr[j, 1]
            p[2] += wj * dy0 * dr2 + moments_yr[j, 2]
            p[3] += wj * dy1 * dr0 + moments_yr[j, 3]
            p[4] += wj * dy1 * dr1 + moments_yr[j, 4]
            p[5] += wj * dy1 * dr2 + moments_yr[j, 5]
            p[6] += wj * dy2 * dr0 + moments_yr[j, 6]
            p[7] += wj * dy2 * dr1 + moments_yr[j, 7]
            p[8] += wj * dy2 * dr2 + moments_yr[j, 8]
            q[0] += wj * dr0 * dr0 + moments_rr[j, 0]
            q[1] += wj * dr0 * dr1 + moments_rr[j, 1]
            q[2] += wj * dr0 * dr2 + moments_rr[j, 2]
            q[3] += wj * dr1 * dr1 + moments_rr[j, 4]
            q[4] += wj * dr1 * dr2 + moments_rr[j, 5]
            q[5] += wj * dr2 * dr2 + moments_rr[j, 8]
        inv_w = 1.0 / wsum[k]
        # about the centres: subtract W d_y d_rᵀ (d = Σ w Δ / W)
        p[0] -= sy0 * sr0 * inv_w
        p[1] -= sy0 * sr1 * inv_w
        p[2] -= sy0 * sr2 * inv_w
        p[3] -= sy1 * sr0 * inv_w
        p[4] -= sy1 * sr1 * inv_w
        p[5] -= sy1 * sr2 * inv_w
        p[6] -= sy2 * sr0 * inv_w
        p[7] -= sy2 * sr1 * inv_w
        p[8] -= sy2 * sr2 * inv_w
        q[0] -= sr0 * sr0 * inv_w
        q[1] -= sr0 * sr1 * inv_w
        q[2] -= sr0 * sr2 * inv_w
        q[3] -= sr1 * sr1 * inv_w
        q[4] -= sr1 * sr2 * inv_w
        q[5] -= sr2 * sr2 * inv_w
        # A = A_pq A_qq⁻¹ row by row: row r of A solves A_qq aᵣ = (row r of A_pq) (A_qq symmetric)
        a00, a01, a02 = solve_sym3(q[0], q[1], q[2], q[3], q[4], q[5], p[0], p[1], p[2])
        a10, a11, a12 = solve_sym3(q[0], q[1], q[2], q[3], q[4], q[5], p[3], p[4], p[5])
        a20, a21, a22 = solve_sym3(q[0], q[1], q[2], q[3], q[4], q[5], p[6], p[7], p[8])
        # E = ½ (AᵀA − I), symmetric: six entries
        e00 = 0.5 * (a00 * a00 + a10 * a10 + a20 * a20 - 1.0)
        e11 = 0.5 * (a01 * a01 + a11 * a11 + a21 * a21 - 1.0)
        e22 = 0.5 * (a02 * a02 + a12 * a12 + a22 * a22 - 1.0)
        e01 = 0.5 * (a00 * a01 + a10 * a11 + a20 * a21)
        e02 = 0.5 * (a00 * a02 + a10 * a12 + a20 * a22)
        e12 = 0.5 * (a01 * a02 + a11 * a12 + a21 * a22)
        volume[k] = (a00 * (a11 * a22 - a12 * a21) - a01 * (a10 * a22 - a12 * a20)
                     + a02 * (a10 * a21 - a11 * a20))
        out[k] = math.sqrt(e00 * e00 + e11 * e11 + e22 * e22
                           + 2.0 * (e01 * e01 + e02 * e02 + e12 * e12))


@parallel_kernel
def plastic_flow(x, q, x_rest, q_rest, strain, permanent, nbr_ptr, nbr_idx, plastic, yield_strain,
                 rate, max_strain, body_s, body_centre, body_quat, body_rest_centre, flowed):
    """Move the rest shape of plastic particles towards their current shape (in place).

    Particle i takes the largest elastic strain ε and permanent strain ε_p (against the
    original rest shape) of the clusters that contain it. Beyond the yield ε_y the fraction

        φ = rate · (1 − ε_y / ε),   capped at (ε_max − ε_p) / ε,

    of its elastic displacement becomes permanent: x̄_i += φ (y_i − x̄_i) with
    y_i = c̄_b + R_bᵀ (x_i − T_b), and q̄_i moves the same fraction towards R_bᵀ q_i (normalised
    linear blend on the shortest arc). The excess strain ε − ε_y decays by about ``rate`` per
    substep (the strain left is the yield: what springs back), and since strains of successive
    flows add up to first order, ε_p + φ ε stays within ``max_strain``. ``rate`` (N,) is the
    per-substep fraction 1 − (1 − creep)^(h/T) (:class:`~.stages.plasticity.Plasticity`).
    ``flowed`` (N,) tells which particles moved. Reads the neighbours' strains only and writes
    row i: no races.
    """
    n = x.shape[0]
    for i in prange(n):
        flowed[i] = False
        if not plastic[i]:
            continue
        e = strain[i]
        ep = permanent[i]
        for t in range(nbr_ptr[i], nbr_ptr[i + 1]):
            j = nbr_idx[t]
            e = max(e, strain[j])
            ep = max(ep, permanent[j])
        ey = yield_strain[i]
        if not e > ey:
            continue
        phi = rate[i] * (1.0 - ey / e)
        phi = min(phi, max(max_strain[i] - ep, 0.0) / e)
        if phi <= 0.0:
            continue
        flowed[i] = True
        b = body_s[i]
        bw, bx, by, bz = body_quat[b, 0], body_quat[b, 1], body_quat[b, 2], body_quat[b, 3]
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = quat_to_mat(bw, bx, by, bz)
        dx = x[i, 0] - body_centre[b, 0]
        dy = x[i, 1] - body_centre[b, 1]
        dz = x[i, 2] - body_centre[b, 2]
        # y = c̄ + Rᵀ d
        yx = body_rest_centre[b, 0] + r00 * dx + r10 * dy + r20 * dz
        yy = body_rest_centre[b, 1] + r01 * dx + r11 * dy + r21 * dz
        yz = body_rest_centre[b, 2] + r02 * dx + r12 * dy + r22 * dz
        x_rest[i, 0] += phi * (yx - x_rest[i, 0])
        x_rest[i, 1] += phi * (yy - x_rest[i, 1])
        x_rest[i, 2] += phi * (yz - x_rest[i, 2])
        ow, ox, oy, oz = quat_mul(bw, -bx, -by, -bz, q[i, 0], q[i, 1], q[i, 2], q[i, 3])
        sw, sx, sy, sz = q_rest[i, 0], q_rest[i, 1], q_rest[i, 2], q_rest[i, 3]
        if ow * sw + ox * sx + oy * sy + oz * sz < 0.0:
            ow, ox, oy, oz = -ow, -ox, -oy, -oz
        sw += phi * (ow - sw)
        sx += phi * (ox - sx)
        sy += phi * (oy - sy)
        sz += phi * (oz - sz)
        inv = 1.0 / math.sqrt(sw * sw + sx * sx + sy * sy + sz * sz)
        q_rest[i, 0] = sw * inv
        q_rest[i, 1] = sx * inv
        q_rest[i, 2] = sy * inv
        q_rest[i, 3] = sz * inv


@parallel_kernel
def cluster_rest_centres(x_rest, weight, wsum, nbr_ptr, nbr_idx, out):
    """c̄_k = Σ_j w_j x̄_j / Σ_j w_j over cluster k = {k} ∪ neighbours(k) (N, 3), in the order
    of the neighbour list (deterministic)."""
    n = x_rest.shape[0]
    for k in prange(n):
        wk = weight[k]
        cx = wk * x_rest[k, 0]
        cy = wk * x_rest[k, 1]
        cz = wk * x_rest[k, 2]
        for e in range(nbr_ptr[k], nbr_ptr[k + 1]):
            j = nbr_idx[e]
            wj = weight[j]
            cx += wj * x_rest[j, 0]
            cy += wj * x_rest[j, 1]
            cz += wj * x_rest[j, 2]
        inv_w = 1.0 / wsum[k]
        out[k, 0] = cx * inv_w
        out[k, 1] = cy * inv_w
        out[k, 2] = cz * inv_w


@parallel_kernel
def cap_permanent(x_rest, q_rest, x_prev, q_prev, before, after, nbr_ptr, nbr_idx, plastic,
                  max_strain):
    """Take back the part of a substep's flow that carried a cluster's permanent strain past
    ``max_strain`` (in place).

    The cap of :func:`plastic_flow` adds strains to first order only: neighbours flowing by
    different fractions strain their clusters further (a ball measured 19 % over the cap).
    Particle i takes the largest permanent strain before (ε₀) and after (ε₁) the flow of the
    clusters that contain it; over the cap, its rest pose goes back to the blend
    x̄_prev + t (x̄ − x̄_prev), t = (ε_max − ε₀)/(ε₁ − ε₀) clipped to [0, 1] (normalised blend of
    the orientations). Reads the neighbours' strains only and writes row i: no races.
    """
    n = x_rest.shape[0]
    for i in prange(n):
        if not plastic[i]:
            continue
        e0 = before[i]
        e1 = after[i]
        for t in range(nbr_ptr[i], nbr_ptr[i + 1]):
            j = nbr_idx[t]
            e0 = max(e0, before[j])
            e1 = max(e1, after[j])
        cap = max_strain[i]
        if not e1 > cap:
            continue
        f = 0.0
        if e1 > e0:
            f = min(max((cap - e0) / (e1 - e0), 0.0), 1.0)
        for c in range(3):
            x_rest[i, c] = x_prev[i, c] + f * (x_rest[i, c] - x_prev[i, c])
        sw = q_prev[i, 0] + f * (q_rest[i, 0] - q_prev[i, 0])
        sx = q_prev[i, 1] + f * (q_rest[i, 1] - q_prev[i, 1])
        sy = q_prev[i, 2] + f * (q_rest[i, 2] - q_prev[i, 2])
        sz = q_prev[i, 3] + f * (q_rest[i, 3] - q_prev[i, 3])
        inv = 1.0 / math.sqrt(sw * sw + sx * sx + sy * sy + sz * sz)
        q_rest[i, 0] = sw * inv
        q_rest[i, 1] = sx * inv
        q_rest[i, 2] = sy * inv
        q_rest[i, 3] = sz * inv
