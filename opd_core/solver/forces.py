"""Kernels of the force fields (:mod:`.force_fields`, :mod:`.stages.forces`).

Each unpinned particle integrates dv/dt = A − K v over the substep exactly, with the fields'
summed acceleration A = g + Σ_f φ_f s_f d_f and drag K = Σ_f φ_f k_f read at the substep's
start position x and time t:

    v(h) = v₀ e^(−K h) + A (1 − e^(−K h)) / K          (v(h) = v₀ + A h when K = 0)

so the terminal velocity A/K is reached at any substeps with no error of order K h. The
prediction (:func:`.integrate.predict`) has already done v += h g and p = x + h v; this kernel
replaces that by the exact step (v₀ = v − h g) and moves p by the same h Δv.
"""

from __future__ import annotations

import math

from ..jit import kernel, parallel_kernel, prange


@kernel
def falloff_law(r, power, r_min, r_max):
    """Blender's ``falloff_func``: 1 inside ``r_min``, 0 beyond ``r_max`` (> 0), else
    (1 + r − r_min)^(−power); r_min = 0 and r_max = 0 mean none."""
    if r_max > 0.0 and r > r_max:
        return 0.0
    if r < r_min:
        return 1.0
    if power == 0.0:
        return 1.0
    return (1.0 + r - r_min) ** (-power)


@kernel
def field_falloff(field, x0, x1, x2):
    """φ of one packed field (:func:`.force_fields.pack_force_fields`) at the point x.

    The distance is from the field's plane (a wind: Blender's Plane shape) or from its point
    (a point force), and for a tube or cone falloff the signed distance along its axis
    (Blender's ``effector_falloff``: the radial law then of the distance from the axis, or of
    the angle from it in degrees).
    """
    dx, dy, dz = x0 - field[5], x1 - field[6], x2 - field[7]
    nx, ny, nz = field[2], field[3], field[4]
    along = dx * nx + dy * ny + dz * nz
    falloff = field[9]
    if falloff == 0.0:  # sphere
        if field[0] == 0.0:
            r = abs(along)
        else:
            r = math.sqrt(dx * dx + dy * dy + dz * dz)
        return falloff_law(r, field[10], field[11], field[12])
    phi = falloff_law(abs(along), field[10], field[11], field[12])
    if phi == 0.0:
        return 0.0
    ox, oy, oz = dx - along * nx, dy - along * ny, dz - along * nz
    off_axis = math.sqrt(ox * ox + oy * oy + oz * oz)
    if falloff == 1.0:  # tube
        return phi * falloff_law(off_axis, field[13], field[14], field[15])
    # cone: the angle from the axis, degrees
    angle = math.degrees(math.atan2(off_axis, along))
    return phi * falloff_law(angle, field[13], field[14], field[15])


@kernel
def field_noise(waves, x0, x1, x2, t):
    """n(x, t) ∈ [−1, 1]: the mean of the field's travelling waves sin(k·x + ω t + φ)."""
    total = 0.0
    for w in range(waves.shape[0]):
        total += math.sin(waves[w, 0] * x0 + waves[w, 1] * x1 + waves[w, 2] * x2
                          + waves[w, 3] * t + waves[w, 4])
    return total / waves.shape[0]


@parallel_kernel
def apply_force_fields(x, v, p, inv_m, fields, waves, gx, gy, gz, h, t):
    """The exact substep of every unpinned particle under gravity, the fields and their drag
    (module docstring). ``x``, ``v``, ``p`` (N, 3) in solver order (v and p after the
    prediction, changed in place); ``fields`` (F, 18) and ``waves`` (F, W, 5) from
    :func:`.force_fields.pack_force_fields`; g (m/s²); h (s); t the substep's start (s).
    """
    n = x.shape[0]
    for i in prange(n):
        if inv_m[i] == 0.0:
            continue
        x0, x1, x2 = x[i, 0], x[i, 1], x[i, 2]
        a0, a1, a2 = gx, gy, gz
        drag = 0.0
        for f in range(fields.shape[0]):
            field = fields[f]
            phi = field_falloff(field, x0, x1, x2)
            if phi == 0.0:
                continue
            s = field[1]
            if field[16] > 0.0:
                s += field[16] * field_noise(waves[f], x0, x1, x2, t)
            if field[0] == 0.0:  # wind along its direction
                d0, d1, d2 = field[2], field[3], field[4]
            else:  # point: away from the location (towards it when s < 0)
                d0, d1, d2 = x0 - field[5], x1 - field[6], x2 - field[7]
                r = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
                if r > 0.0:
                    d0, d1, d2 = d0 / r, d1 / r, d2 / r
                else:
                    d0, d1, d2 = 0.0, 0.0, 0.0
            a0 += phi * s * d0
            a1 += phi * s * d1
            a2 += phi * s * d2
            drag += phi * field[8]
        kh = drag * h
        if kh > 0.0:
            decay = math.exp(-kh)
            gain = -math.expm1(-kh) / drag  # (1 − e^(−Kh))/K without cancellation
        else:
            decay = 1.0
            gain = h
        # undo the prediction's v += h g, then the exact step from v₀
        v0, v1, v2 = v[i, 0] - h * gx, v[i, 1] - h * gy, v[i, 2] - h * gz
        e0 = v0 * decay + a0 * gain - v[i, 0]
        e1 = v1 * decay + a1 * gain - v[i, 1]
        e2 = v2 * decay + a2 * gain - v[i, 2]
        v[i, 0] += e0
        v[i, 1] += e1
        v[i, 2] += e2
        p[i, 0] += h * e0
        p[i, 1] += h * e1
        p[i, 2] += h * e2
