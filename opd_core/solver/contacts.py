"""Contact response of particles: planes (the ground, collider planes) and particle pairs.

The candidates come from elsewhere: the ground is one plane for all, each particle's collider
plane is found per substep by :mod:`.colliders`, pair candidates by :mod:`.pair_search`.
Unpinned rigid bodies are left out here: they meet contacts as bodies (:mod:`.rigid_contacts`).

Planes (n·x = height): the ellipsoid's support distance along n is √(nᵀ R D² Rᵀ n)
(D = diag(a, b, c)); the plane is a half-space, so nothing can tunnel through it.

Pairs: the constraint n·(p_i − p_j) ≥ H with the normal n and summed supports H of the search,
fixed at the substep's start (speculative). Corrections are Jacobi-averaged per particle with
mass splitting and written to a separate buffer (never into another particle's row), so the two
sides of a pair exchange equal and opposite impulses.

Friction is Coulomb at position level (Macklin et al. 2014, §6.1): the tangential displacement of
the substep is removed if it is below μ_s times the normal correction, otherwise reduced by μ_k
times it. The normal correction is the push-out actually applied, not the penetration: an
overlap a soft particle already had at the substep's start is pushed out over several substeps,
and charging μ × the whole overlap in every substep would make friction grow as 1/h.

Old overlaps: a soft particle's motion into a surface this substep is stopped fully, but an
overlap it already had at the substep's start is pushed out only at the rate ``relax`` per
substep (:func:`self_relax_per_substep`): pushed out at once, a body that starts inside another
or is pressed in by one would jump out at overlap / h.

Turning particles: a flat particle that turns while touching presses its rim into what it
touches (its support along n grows). The old overlap is measured with its shape of a substep
ago (the one its last push-out used, :func:`.integrate.previous_shape_matrices`), so what the
turn pressed in counts as motion of the substep and is pushed out at once, and the velocity
passes keep the rate of the support's growth in the normal velocity (the speed the centre needs
for its rim to stay on the surface). Otherwise the turn's overlap sat in the surface, relaxed
slowly and was charged to friction every substep. (A soft particle's rows against an unpinned
rigid body, :mod:`.rigid_contacts`, still use the substep's start shapes.)

Velocity passes (Müller et al. 2020): the position solve pushes out the penetration only;
:func:`ground_restitution` then sets the normal velocity of the contacts it pushed that
approached faster than 2|g|h to e times the approach speed (and of slower, resting ones to 0),
so the rebound does not depend on h and a push-out adds no energy; the normal velocity that pass
adds carries its Coulomb friction too, so an impact's friction is μ × its whole normal impulse
wherever in a substep it began. Pair contacts: a contact whose approach A = −n·(p − x) this
substep is above the resting threshold 2|g|h² is pushed out by P + e(2A − P) instead of its
penetration P (e = 0 stops it at the surface, e = 1 reflects the whole substep's motion), and
:func:`pair_velocities` cuts what the push-out gave beyond that. No division by a speed
anywhere; resting contacts stay quiet.
"""

from __future__ import annotations

import math

from ..jit import kernel, parallel_kernel, prange
from .linalg import support, support_of
from .supports import hold_factor, keep_out

#: Fraction of an old overlap pushed out per ``SELF_RELAX_STEP`` of simulated time; a substep
#: h pushes 1 − (1 − SELF_RELAX)^(h / SELF_RELAX_STEP), a rate, so the motion converges as the
#: substeps shrink (a fixed fraction per substep did not).
SELF_RELAX = 0.05
SELF_RELAX_STEP = 1.0 / 288.0


def self_relax_per_substep(h: float) -> float:
    """Fraction of an old overlap pushed out in one substep of length h."""
    return 1.0 - (1.0 - SELF_RELAX) ** (h / SELF_RELAX_STEP)


# ------------------------------------------------------------------ the ground
@parallel_kernel
def ground_contacts(p, x, dp, qp, radii, shape, props, ground, relax, depth, push):
    """Push particles above the ground plane; soft ones in place, those of pinned rigid bodies
    into dp (for the fit); unpinned rigid ones meet it in :mod:`.rigid_contacts`. ``depth``
    gets each particle's penetration, ``push`` the normal correction applied (m)."""
    inv_m = props.inv_m
    soft = props.soft
    unpinned_rigid = props.unpinned_rigid
    nx = ground.nx
    ny = ground.ny
    nz = ground.nz
    height = ground.height
    n = p.shape[0]
    for i in prange(n):
        depth[i] = 0.0
        push[i] = 0.0
        if inv_m[i] == 0.0 or unpinned_rigid[i]:
            continue
        depth[i], push[i] = plane_push(p, x, dp, qp, radii, shape, soft, i, nx, ny, nz,
                                       height, relax, 0.0, 0.0, 0.0)


@parallel_kernel
def ground_restitution(v, v_pre, push, props, ground, rest_speed, shape0, shape1, inv_h, flag):
    """Velocity pass after the position solve (Müller et al. 2020, §3.5): a particle that the
    ground pushed in the solve (``push`` > 0: a penetration the shape matching is already
    opening faster than it relaxes is not the push-out's, and cutting its speed would hold it
    in the ground) and that approached with normal speed −ṽ_n > ``rest_speed`` (2|g|h) before
    the solve leaves with e·(−ṽ_n), one approaching slower (resting) with 0, whatever the
    push-out of the position solve gave it. So the rebound is e × the impact speed at any
    substep size, and pushing out an old penetration adds no energy. A particle whose support
    along n grew this substep (from ``shape0`` to ``shape1``: it turned) keeps that rate on top
    (:func:`plane_restitution`). ``flag[i]`` marks changed particles (pinned rigid bodies take
    them into their velocity fit, see :mod:`.shape_matching`).
    """
    bounce = props.bounce
    mu_s = props.mu_s
    mu_k = props.mu_k
    nx = ground.nx
    ny = ground.ny
    nz = ground.nz
    n = v.shape[0]
    for i in prange(n):
        flag[i] = False
        if push[i] == 0.0:
            continue
        if plane_restitution(v, v_pre, i, nx, ny, nz, 0.5 * (bounce[i] + ground.bounce), rest_speed,
                             shape0, shape1, inv_h, 0.5 * (mu_s[i] + ground.mu_s),
                             0.5 * (mu_k[i] + ground.mu_k), 0.0, 0.0, 0.0):
            flag[i] = True


@parallel_kernel
def ground_friction(p, x, dp, push, props, ground):
    """Coulomb friction of the particles in ground contact, on the ``push`` of
    :func:`ground_contacts`."""
    soft = props.soft
    mu_s = props.mu_s
    mu_k = props.mu_k
    nx = ground.nx
    ny = ground.ny
    nz = ground.nz
    n = p.shape[0]
    for i in prange(n):
        if push[i] == 0.0:
            continue
        plane_friction(p, x, dp, soft, i, push[i], nx, ny, nz, 0.5 * (mu_s[i] + ground.mu_s),
                       0.5 * (mu_k[i] + ground.mu_k), 0.0, 0.0, 0.0)


# ------------------------------------------------------------------ one particle against one plane
# Shared by the ground (one plane for all) and the mesh colliders (a plane per particle).
@kernel
def coulomb_cut(t, normal, ms, mk):
    """Fraction of a tangential motion t (> 0) that Coulomb friction removes for a normal
    correction ``normal`` (both as displacements or both as speeds): all of it below ms·normal
    (static), else mk·normal of it."""
    return 1.0 if t < ms * normal else min(mk * normal / t, 1.0)


@kernel
def plane_push(p, x, dp, qp, radii, shape, soft, i, nx, ny, nz, height, relax, mx, my, mz):
    """Push particle i out of the plane {n·x = height} by its ellipsoid support distance; soft
    particles move in place, rigid ones into ``dp`` (for the fit). Returns (depth, push): the
    penetration and the normal correction applied (both 0 if clear). ``height`` is the plane's
    at the substep's end; m = (mx, my, mz) its motion over the substep (0 on a still plane).

    A soft particle's motion into the plane this substep is stopped fully, but a penetration it
    already had at the substep's start x only by the fraction ``relax``: pushed out at once, a
    body that starts inside the ground (or is pressed in by another) passes the push-out on to
    its whole shape as a jump of penetration / h. The push, not the depth, is the contact's
    normal impulse × h / m, so it is what friction is limited by.

    The penetration is that of the ellipsoid as the iteration has it now (position p,
    orientation ``qp``, which the shape matching turns), the old one that of the substep's
    start (x with its orientation then, ``shape``: what the last push-out left): what the
    particle's turning presses into the plane during the substep is the motion of its contact
    point, pushed out at once. (With the substep's start orientation for both, a particle
    turning on the ground ended each substep a little inside it — more the longer the
    substep — and the next substep took that for an old penetration.)"""
    sup = support_of(qp, radii, i, nx, ny, nz)
    d = nx * p[i, 0] + ny * p[i, 1] + nz * p[i, 2] - height - sup
    if d >= 0.0:
        return 0.0, 0.0
    pen = -d
    if soft[i]:
        # the overlap at the start, against the plane where it was then (height − n·m)
        old = height + support(shape, i, nx, ny, nz) - (nx * (x[i, 0] + mx) + ny * (x[i, 1] + my)
                                                         + nz * (x[i, 2] + mz))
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
def plane_restitution(v, v_pre, i, nx, ny, nz, e, rest_speed, shape0, shape1, inv_h, ms, mk,
                      ux, uy, uz):
    """Set particle i's normal velocity to −e × its approach speed before the solve (0 below
    ``rest_speed``) plus the rate its support along n grew this substep (from ``shape0`` to
    ``shape1``, × ``inv_h`` = 1/h; a shrinking support adds nothing); returns False (and changes
    nothing) when it was not approaching. Velocities are relative to the plane's, u (0 for a
    still plane): a moving collider throws what it hits.

    The normal speed dv this adds is an impulse of the contact like the position solve's push,
    so Coulomb friction goes with it: the tangential velocity stops if below ms·dv, else drops
    by mk·dv. Without it the friction of an impact would depend on where in its substep the
    contact began: the push-out (and its friction) covers only the motion past the plane, and the rest
    of the approach speed would be removed here, frictionless."""
    vpre = nx * (v_pre[i, 0] - ux) + ny * (v_pre[i, 1] - uy) + nz * (v_pre[i, 2] - uz)
    if not vpre < 0.0:
        return False
    if -vpre <= rest_speed:
        e = 0.0
    rise = max(support(shape1, i, nx, ny, nz) - support(shape0, i, nx, ny, nz), 0.0) * inv_h
    vn = nx * (v[i, 0] - ux) + ny * (v[i, 1] - uy) + nz * (v[i, 2] - uz)
    dv = -e * vpre + rise - vn
    v[i, 0] += dv * nx
    v[i, 1] += dv * ny
    v[i, 2] += dv * nz
    if dv > 0.0 and (ms > 0.0 or mk > 0.0):
        vn += dv
        tx = v[i, 0] - ux - vn * nx
        ty = v[i, 1] - uy - vn * ny
        tz = v[i, 2] - uz - vn * nz
        t = math.sqrt(tx * tx + ty * ty + tz * tz)
        if t > 0.0:
            f = coulomb_cut(t, dv, ms, mk)
            v[i, 0] -= f * tx
            v[i, 1] -= f * ty
            v[i, 2] -= f * tz
    return True


@kernel
def plane_friction(p, x, dp, soft, i, push, nx, ny, nz, ms, mk, mx, my, mz):
    """Position-level Coulomb friction of particle i pushed out by ``push`` along the plane's
    normal n: the tangential motion this substep relative to the plane's, m (0 for a still
    plane), is undone if below ms·push (static: a box on a moving platform rides along), else
    cut by mk·push."""
    ddx = p[i, 0] - x[i, 0] - mx
    ddy = p[i, 1] - x[i, 1] - my
    ddz = p[i, 2] - x[i, 2] - mz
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


# ------------------------------------------------------------------ particle pairs
@kernel
def _pair_gap(pos, i, j, c, cand_n, cand_h):
    """Gap n·(pos_i − pos_j) − H of particle i's pair contact c with j at positions ``pos``
    (negative: overlap). One expression for every pass, so the contact counts and the
    corrections agree on which contacts are closed."""
    return (cand_n[i, c, 0] * (pos[i, 0] - pos[j, 0]) + cand_n[i, c, 1] * (pos[i, 1] - pos[j, 1])
            + cand_n[i, c, 2] * (pos[i, 2] - pos[j, 2]) - cand_h[i, c])


@kernel
def _partner_count(j, counts, unpinned_rigid):
    """The contact count that splits partner j's mass in a pair contact: its own, or 1 for a
    particle of an unpinned rigid body (whose pass splits the body's mass over its contacts)."""
    if unpinned_rigid[j]:
        return 1
    return max(counts[j], 1)


@parallel_kernel
def contact_counts(p, pairs, props, tolerance, seen, only_seen, out):
    """Number of closed pair contacts of each particle: gap n·(p_i − p_j) − H below
    ``tolerance`` × H (and, with ``only_seen``, pushed in the substep's position solve:
    ``seen`` > 0, see :func:`pair_contacts`), leaving out a soft particle's contacts with
    unpinned rigid ones; 0 for particles of unpinned rigid bodies (their body's pass counts
    them)."""
    cand_j = pairs.j
    cand_count = pairs.count
    for i in prange(p.shape[0]):
        k = 0
        if not props.unpinned_rigid[i]:
            for c in range(cand_count[i]):
                if _closed(p, i, c, cand_j[i, c], pairs, props, tolerance, seen, only_seen):
                    k += 1
        out[i] = k


@kernel
def _closed(pos, i, c, j, pairs, props, tolerance, seen, only_seen):
    """Whether particle i's pair contact c with j counts as closed at ``pos``: the one test of
    :func:`contact_counts` and the contacts :func:`pair_velocities` acts on, so the mass
    splitting counts exactly the contacts that are cut."""
    if props.unpinned_rigid[j] and props.soft[i]:
        return False
    if only_seen and seen[i, c] == 0.0:
        return False
    return _pair_gap(pos, i, j, c, pairs.n, pairs.h) < tolerance * pairs.h[i, c]


@parallel_kernel
def pair_contacts(p, x, out, pairs, props, counts, seen, shape_prev, supports, rest_threshold,
                  use_friction, relax, first, fresh, depth):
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
    own count, gives the two sides of a pair different impulses, and bodies started inside each
    other drive themselves apart.) Restitution and friction take the same weights.

    Self contacts are frictionless: in a squeezed soft body they are mostly interior particles
    pressed together, and friction there would lock the body in its squeezed shape.

    Contacts stop the approach of the substep fully but push out an overlap that was already
    there at x by only ``relax`` of it per substep: a soft body squeezed by an impact would
    otherwise fire its particles apart when its non-neighbouring particles are pushed out in
    one substep, and bodies that start inside each other would jump apart at overlap / h.

    Particles of unpinned rigid bodies are left to :mod:`.rigid_contacts`, and so are a soft
    particle's contacts with them (the body's pass moves both sides by equal and opposite
    impulses); other partners of theirs (a pinned body's particles) still take their own share
    here, with the body counted as one contact.

    A particle that a static surface carries, directly or through a stack of others
    (``supports``, :mod:`.supports`), is held against a partner that pushes it towards its
    support: its inverse mass is scaled by :func:`.supports.hold_factor` (both sides of the pair
    use the same); :func:`apply_pair_corrections` keeps the pushes out of the surfaces.
    """
    cand_j = pairs.j
    cand_n = pairs.n
    cand_h = pairs.h
    cand_count = pairs.count
    body_s = props.body
    soft = props.soft
    unpinned_rigid = props.unpinned_rigid
    contact_w = props.contact_w
    bounce = props.bounce
    mu_s = props.mu_s
    mu_k = props.mu_k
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
        if wi == 0.0 or cand_count[i] == 0 or unpinned_rigid[i]:
            continue
        sx = 0.0
        sy = 0.0
        sz = 0.0
        for c in range(cand_count[i]):
            j = cand_j[i, c]
            if unpinned_rigid[j] and soft[i]:
                continue
            nx, ny, nz = cand_n[i, c, 0], cand_n[i, c, 1], cand_n[i, c, 2]
            C = _pair_gap(p, i, j, c, cand_n, cand_h)
            if C >= 0.0:
                continue
            pen = -C
            if first:
                depth[i] = max(depth[i], pen)
            fi = hold_factor(supports, i, j, nx, ny, nz)
            fj = hold_factor(supports, j, i, -nx, -ny, -nz)
            denominator = (max(counts[i], 1) * wi * fi
                           + _partner_count(j, counts, unpinned_rigid) * contact_w[j] * fj)
            if denominator == 0.0:  # both held (between two surfaces): nothing moves
                continue
            weight = wi * fi / denominator
            # resolve the substep's approach fully and an overlap already there at x only by
            # the fraction relax: the residual (1 − relax)·old is the substep's target
            # (old with the shapes of a substep ago, as on the ground: see plane_push)
            old = (support(shape_prev, i, nx, ny, nz) + support(shape_prev, j, nx, ny, nz)
                   - (nx * (x[i, 0] - x[j, 0]) + ny * (x[i, 1] - x[j, 1]) + nz * (x[i, 2] - x[j, 2])))
            push = pen
            if old > 0.0:
                push = max(pen - (1.0 - relax) * old, 0.0)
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
            cx = weight * push * nx
            cy = weight * push * ny
            cz = weight * push * nz
            if use_friction and body_s[i] != body_s[j]:
                tx = ux - un * nx
                ty = uy - un * ny
                tz = uz - un * nz
                t = math.sqrt(tx * tx + ty * ty + tz * tz)
                if t > 0.0:
                    ms = 0.5 * (mu_s[i] + mu_s[j])
                    mk = 0.5 * (mu_k[i] + mu_k[j])
                    f = coulomb_cut(t, normal, ms, mk)
                    cx -= weight * f * tx
                    cy -= weight * f * ty
                    cz -= weight * f * tz
            sx += cx
            sy += cy
            sz += cz
        out[i, 0] = sx
        out[i, 1] = sy
        out[i, 2] = sz


@parallel_kernel
def apply_pair_corrections(p, dp, out, soft, first, ground, planes, qp, radii):
    """A pass of :func:`pair_contacts`: soft particles move by it, but not into a static
    surface (:func:`.supports.keep_out`); the others (a pinned body's, which do not move until the body
    fit) add the ``first`` pass's to their contact corrections ``dp`` (the later passes see the
    same penetration again)."""
    for i in prange(p.shape[0]):
        if soft[i]:
            if out[i, 0] == 0.0 and out[i, 1] == 0.0 and out[i, 2] == 0.0:
                continue  # no contact moved it
            dx, dy, dz = keep_out(ground, planes, qp, radii, p, i, out[i, 0], out[i, 1], out[i, 2])
            p[i, 0] += dx
            p[i, 1] += dy
            p[i, 2] += dz
        elif first:
            for k in range(3):
                dp[i, k] += out[i, k]


@parallel_kernel
def pair_velocities(x, v_pre, v_snap, pairs, props, counts, seen, shape0, shape1, supports, inv_h,
                    rest_speed, tolerance, out):
    """Velocity pass of the pair contacts of particles (not those of unpinned rigid bodies):
    the position solve's push-out gives no speed.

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
    one short substep would otherwise leave at overlap / h. A soft particle's contacts with
    unpinned rigid ones are left out: the body's pass pushes both sides, and a cut on one side
    only would not conserve momentum.

    Only contacts that pushed: a pair merely touching (within the tolerance) while the shape
    matching drives it apart would be held at its old separation speed every substep, so it
    could part only by the solve's h² of motion per substep — the finer the substeps, the
    longer it would stick."""
    cand_j = pairs.j
    cand_n = pairs.n
    cand_count = pairs.count
    contact_w = props.contact_w
    unpinned_rigid = props.unpinned_rigid
    bounce = props.bounce
    n = x.shape[0]
    for i in prange(n):
        out[i, 0] = v_snap[i, 0]
        out[i, 1] = v_snap[i, 1]
        out[i, 2] = v_snap[i, 2]
        wi = contact_w[i]
        if wi == 0.0 or unpinned_rigid[i] or cand_count[i] == 0:
            continue
        sx = 0.0
        sy = 0.0
        sz = 0.0
        for c in range(cand_count[i]):
            j = cand_j[i, c]
            # pushed in the solve (else its speed is the shape matching's) and still closed
            if not _closed(x, i, c, j, pairs, props, tolerance, seen, True):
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
                # a cut moves i along −n and j along +n (their surfaces hold them as there)
                fi = hold_factor(supports, i, j, -nx, -ny, -nz)
                fj = hold_factor(supports, j, i, nx, ny, nz)
                denominator = (max(counts[i], 1) * wi * fi
                               + _partner_count(j, counts, unpinned_rigid) * contact_w[j] * fj)
                if denominator == 0.0:
                    continue
                d = (target - vn) * wi * fi / denominator
                sx += d * nx
                sy += d * ny
                sz += d * nz
        out[i, 0] += sx
        out[i, 1] += sy
        out[i, 2] += sz
