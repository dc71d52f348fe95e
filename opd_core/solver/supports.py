"""What carries each particle: the static surfaces, and the particles stacked on them.

The ground and the collider planes are static: whatever pushes a particle into one of them is
carried by it. So are the particles a chain of closed contacts stands on them with: a particle
squeezed between a heavy body and one resting on the ground is carried by that one. Every
iteration, :func:`static_supports` and :func:`stack_supports` give each particle its *level* —
0 touching a static surface (within ``touch`` of it), k + 1 resting on a particle of level k
(a closed contact whose normal is within 50° of that one's support direction), −1 carried by
nothing — and the direction of its support (the surface's normal, inherited up the stack). A
rigid body is carried as a whole (:func:`rigid_supports`).

Two rules follow, for the contacts after the plane contacts in an iteration (particle pairs, a
rigid body's soft partners):

- a particle is *held* against a partner that pushes it towards its support, unless the
  partner stands lower in the same stack: its inverse mass in that contact is scaled by
  :func:`hold_factor` (0 for a push within 50° of straight towards the support, 1 for one
  within 10° of across it, linear in the cosine between, so nothing jumps as a contact turns),
  and the partner takes the rest — shock propagation (Guendelman et al. 2003) at the level of
  particles: the ground carries the load;
- no such push moves a particle into a static surface (:func:`keep_out`): it stops at the
  surface, or where it already was inside it; the motion along the surface stays.

Without them a light body under a heavy one was pushed into the ground by every pass (it takes
nearly the whole correction of a contact with a heavy partner), the ground pushed it back up
into the heavy one, and the overlap stayed in the ground as an old one, pushed out only at the
relax rate: a heavy box crushed a light soft one through the ground, and a soft body's own
self contacts held its bottom layer a particle deep in the ground; a particle squeezed between
a heavy body and a held one was fired sideways. (Keeping a held particle free along its
surface, its inverse mass w (1 − (n·s)²) along the contact normal, sent it sideways by
pen / √(1 − (n·s)²) against a heavy partner: the frictionless wedge.)
"""

from __future__ import annotations

import math

from ..jit import kernel, parallel_kernel, prange
from .linalg import support_of

#: Cosines of the angle between a push and straight towards a particle's support: within
#: arccos(HELD_COS) = 50° the particle is held, beyond arccos(FREE_COS) = 80° (within 10° of
#: across it) free; a contact within 50° of the support direction stacks a particle on another.
HELD_COS = 0.6427876096865394
FREE_COS = 0.17364817766693041
#: Levels of a stack that are followed (a particle higher up counts as carried by nothing).
MAX_LEVELS = 16


@kernel
def surface_plane(ground, planes, k, surface):
    """(has, n, height) of static surface ``surface`` (0 the ground, 1 particle k's collider
    plane)."""
    if surface == 0:
        if not ground.use:
            return False, 0.0, 0.0, 1.0, 0.0
        return True, ground.nx, ground.ny, ground.nz, ground.height
    plane = planes.plane
    if plane.shape[0] == 0 or not math.isfinite(plane[k, 3]):
        return False, 0.0, 0.0, 1.0, 0.0
    return True, plane[k, 0], plane[k, 1], plane[k, 2], plane[k, 3]


@kernel
def surface_gap(ground, planes, q, radii, pos, k, surface):
    """(gap, s): particle k's clearance from static surface ``surface`` (0 the ground, 1 its
    collider plane) at ``pos`` with orientation ``q``, and that surface's normal; gap = inf where
    there is none."""
    has, sx, sy, sz, height = surface_plane(ground, planes, k, surface)
    if not has:
        return math.inf, sx, sy, sz
    gap = sx * pos[k, 0] + sy * pos[k, 1] + sz * pos[k, 2] - height - support_of(q, radii, k, sx, sy, sz)
    return gap, sx, sy, sz


@parallel_kernel
def static_supports(pos, q, radii, ground, planes, touch, supports):
    """Level 0 and the surface's normal for the particles within ``touch`` of the ground or
    their collider plane at ``pos`` (the nearer one), −1 for the others."""
    level = supports.level
    normal = supports.normal
    for i in prange(pos.shape[0]):
        level[i] = -1
        best = touch
        bound = max(radii[i, 0], max(radii[i, 1], radii[i, 2]))
        for surface in range(2):
            has, sx, sy, sz, height = surface_plane(ground, planes, i, surface)
            # the support is at most the largest semi-axis: far particles skip it
            if not has or (sx * pos[i, 0] + sy * pos[i, 1] + sz * pos[i, 2] - height - bound
                           > best):
                continue
            gap, sx, sy, sz = surface_gap(ground, planes, q, radii, pos, i, surface)
            if gap <= best:
                best = gap
                level[i] = 0
                normal[i, 0] = sx
                normal[i, 1] = sy
                normal[i, 2] = sz


@parallel_kernel
def stack_supports(pos, pairs, body, touch, below, supports):
    """Level ``below`` + 1 for the particles of no level yet that rest on one of level
    ``below``: a pair contact closed within ``touch`` whose normal (from it to the particle) is
    within 50° of that one's support direction, which the particle inherits. Returns how many
    got the level. (A particle this pass raises from −1 is read by the others only to compare
    with ``below``, which neither −1 nor ``below`` + 1 equals: the result does not depend on
    the order.)

    Within one body (self contacts, ``body`` (N,)) only the first level is passed on: a body's
    own springs carry the rest of it, and a level is what holds a particle against the push of
    those above it, which an unlevelled particle gives as well as a higher one (a 10k-particle
    bunny's self contacts would otherwise take a pass per layer, every iteration)."""
    cand_j = pairs.j
    cand_n = pairs.n
    cand_h = pairs.h
    cand_count = pairs.count
    level = supports.level
    normal = supports.normal
    added = 0
    for i in prange(pos.shape[0]):
        if level[i] >= 0:
            continue
        for c in range(cand_count[i]):
            j = cand_j[i, c]
            if level[j] != below or (below > 0 and body[i] == body[j]):
                continue
            nx, ny, nz = cand_n[i, c, 0], cand_n[i, c, 1], cand_n[i, c, 2]
            gap = (nx * (pos[i, 0] - pos[j, 0]) + ny * (pos[i, 1] - pos[j, 1])
                   + nz * (pos[i, 2] - pos[j, 2]) - cand_h[i, c])
            if not gap <= touch:
                continue
            if nx * normal[j, 0] + ny * normal[j, 1] + nz * normal[j, 2] < HELD_COS:
                continue
            level[i] = below + 1
            normal[i, 0] = normal[j, 0]
            normal[i, 1] = normal[j, 1]
            normal[i, 2] = normal[j, 2]
            added += 1
            break
    return added


@kernel
def rigid_supports(body_ptr, rigid, supports):
    """A rigid body is carried as a whole: every particle of a body in ``rigid`` (B,) takes the
    lowest level of its particles, and that one's support direction."""
    level = supports.level
    normal = supports.normal
    for b in range(body_ptr.shape[0] - 1):
        if not rigid[b]:
            continue
        best = -1
        for i in range(body_ptr[b], body_ptr[b + 1]):
            if level[i] >= 0 and (best < 0 or level[i] < level[best]):
                best = i
        if best < 0:
            continue
        for i in range(body_ptr[b], body_ptr[b + 1]):
            if i != best:
                level[i] = level[best]
                normal[i, 0] = normal[best, 0]
                normal[i, 1] = normal[best, 1]
                normal[i, 2] = normal[best, 2]


@kernel
def hold_factor(supports, k, other, dx, dy, dz):
    """How freely particle k moves along the unit direction d in a contact with ``other`` (a
    particle, or −1 for a rigid body): 1 unless k is carried (level ≥ 0), the other does not
    stand lower in its stack, and d points towards k's support — then down to 0 (see
    :data:`HELD_COS`)."""
    level = supports.level
    if level.shape[0] == 0 or level[k] < 0:
        return 1.0
    if other >= 0 and 0 <= level[other] < level[k]:
        return 1.0  # the other carries k: k is not what holds
    normal = supports.normal
    c = -(normal[k, 0] * dx + normal[k, 1] * dy + normal[k, 2] * dz)
    if c >= HELD_COS:
        return 0.0
    if c > FREE_COS:
        return (HELD_COS - c) / (HELD_COS - FREE_COS)
    return 1.0


@kernel
def keep_out(ground, planes, q, radii, pos, k, dx, dy, dz):
    """The displacement d of particle k at ``pos`` (orientation ``q``) with its part into a
    static surface cut so that it ends on the surface, or no deeper than it already was."""
    for surface in range(2):
        has, sx, sy, sz, _height = surface_plane(ground, planes, k, surface)
        if not has:
            continue
        dn = sx * dx + sy * dy + sz * dz
        if dn >= 0.0:
            continue  # not towards the surface (the allowed motion is never above 0)
        gap, sx, sy, sz = surface_gap(ground, planes, q, radii, pos, k, surface)
        allowed = -max(gap, 0.0)  # the normal motion it may make: down to the surface
        if dn < allowed:
            dx += (allowed - dn) * sx
            dy += (allowed - dn) * sy
            dz += (allowed - dn) * sz
    return dx, dy, dz
