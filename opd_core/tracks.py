"""Where an animation puts a body's particles: goal targets and the motion a body inherits.

A body's graph is generated in world space at the start frame; its animation
(:class:`~opd_core.animation.Animation`) says where the mesh is at every frame. A
:class:`ParticleTrack` turns that into world positions of the particles over simulated time:

- a ``matrix_world`` animation moves every particle rigidly with the object:
  g_i(f) = M(f) M(f₀)⁻¹ x_i (linear between rows, exact at them);
- a ``vertices`` animation (an armature, a deforming modifier) moves each particle with the
  affine map that best carries its ``NEIGHBOURS`` nearest rest vertices (weights
  1/(d² + r²), r the particle's largest semi-axis) to where the animation puts them:
  g_i = x_i + (c_i − c̄_i) + (A_i − I)(x_i − c̄_i), A_i = I + D S⁺ + (R − I) P, with
  D = Σ_v w (u_v − ū_v) ū_vᵀ, S = Σ_v w ū_v ū_vᵀ (u, ū the vertices about their weighted
  centres c, c̄), S⁺ its inverse on the directions it spans (eigenvalues above
  ``MOMENT_FLOOR`` tr S) and P the projection on the others, which the neighbourhood's
  rotation R = polar(S + D) carries instead (the nearest vertices of a particle under a flat
  face lie in one plane: an affine fit cannot say how that face's normal turns). Exact for any
  affine motion of a neighbourhood that spans three dimensions, for a rigid motion of any,
  and g = x at the start frame.

:func:`start_motion` fits the rigid motion (v, ω) the animation has at the start frame, for
a body that inherits it.
"""

from __future__ import annotations

import math

import numpy as np

from .animation import Animation
from .errors import InputError

#: Rest vertices each particle follows in a vertex animation.
NEIGHBOURS = 12
#: Eigenvalues of a neighbourhood's second moment below this × its trace are a direction it
#: does not span (it follows the neighbourhood's rotation there).
MOMENT_FLOOR = 0.02


class ParticleTrack:
    """World positions of a body's particles over simulated time (see the module docstring).

    Parameters
    ----------
    animation : Animation
    particles : (n, 3) float64
        The particles' world positions at the start frame.
    bounds : (n,) float64
        Their largest semi-axes (m), for the neighbour weights.
    rest_vertices : (V, 3) float64
        The mesh's world vertices at the start frame (what a vertex animation's rows move).
    frame_start : float
        Scene frame of simulated time 0.
    fps : float
    """

    def __init__(self, animation: Animation, particles: np.ndarray, bounds: np.ndarray,
                 rest_vertices: np.ndarray, frame_start: float, fps: float) -> None:
        self.animation = animation
        self._frames: dict[float, np.ndarray] = {}  # at_frame of the last few frames
        self.frame_start = float(frame_start)
        self.fps = float(fps)
        x = np.ascontiguousarray(particles, dtype=np.float64)
        self.particles = x
        if animation.matrix_world is not None:
            m0 = animation.matrix(self.frame_start)
            self._local = (x - m0[:3, 3]) @ np.linalg.inv(m0[:3, :3]).T
            return
        nv = animation.vertex_count
        rest = np.ascontiguousarray(rest_vertices, dtype=np.float64)
        if rest.shape != (nv, 3):
            raise InputError(
                f"{animation.source}: the animation has {nv} vertices per row but the mesh has "
                f"{rest.shape[0]}; export the animation from the same mesh")
        from scipy.spatial import cKDTree

        base = animation.points(self.frame_start)  # the rows' own start: g(f₀) = x exactly
        k = min(NEIGHBOURS, nv)
        dist, idx = cKDTree(base).query(x, k=k)
        dist = np.asarray(dist).reshape(x.shape[0], k)
        self._idx = np.asarray(idx).reshape(x.shape[0], k)
        r = np.asarray(bounds, dtype=np.float64).reshape(-1, 1)
        w = 1.0 / (dist**2 + r**2)
        self._w = w / w.sum(axis=1, keepdims=True)
        self._base = base
        self._c0 = np.einsum("nk,nkc->nc", self._w, base[self._idx])
        u0 = base[self._idx] - self._c0[:, None, :]
        s = np.einsum("nk,nka,nkb->nab", self._w, u0, u0)
        # S's well-spanned directions take the affine fit, the thin ones (a neighbourhood on
        # one face of the mesh) the rotation of the neighbourhood
        lam, vec = np.linalg.eigh(s)
        good = lam > MOMENT_FLOOR * lam.sum(axis=1, keepdims=True)
        inv = np.where(good, 1.0 / np.where(good, lam, 1.0), 0.0)
        s_pinv = np.einsum("nab,nb,ncb->nac", vec, inv, vec)
        self._s, self._u0 = s, u0
        self._thin = np.einsum("nab,nb,ncb->nac", vec, (~good).astype(np.float64), vec)
        self._proj = np.einsum("nka,nab->nkb", u0, s_pinv) * self._w[:, :, None]
        self._offset = x - self._c0

    def at_frame(self, frame: float) -> np.ndarray:
        """(n, 3) world positions the animation gives the particles at scene ``frame``."""
        a = self.animation
        if a.matrix_world is not None:
            return a.points(frame, self._local)
        moved = a.points(frame)[self._idx] - self._base[self._idx]  # (n, k, 3) displacements
        if not np.any(moved):
            return self.particles.copy()  # the start (or a still frame): exactly the rest
        dc = np.einsum("nk,nkc->nc", self._w, moved)
        du = moved - dc[:, None, :]
        grad = np.einsum("nka,nkb->nab", du, self._proj)  # (A − I) on the spanned directions
        if np.any(self._thin):
            # the neighbourhood's rotation R = polar(S + D) on the thin directions
            d = np.einsum("nka,nkb->nab", du * self._w[:, :, None], self._u0)  # Σ w du ūᵀ
            u, _, vt = np.linalg.svd(self._s + d)
            flip = np.where(np.linalg.det(u @ vt) < 0.0, -1.0, 1.0)
            u[:, :, 2] *= flip[:, None]
            rot = u @ vt
            grad = grad + (rot - np.eye(3)) @ self._thin
        return self.particles + dc + np.einsum("nab,nb->na", grad, self._offset)

    def frame_of(self, t: float) -> float:
        """Scene frame of simulated time t (s)."""
        return self.frame_start + t * self.fps

    def __call__(self, t: float) -> np.ndarray:
        """(n, 3) targets at simulated time t: the frames' positions, linear in between (the
        targets of the substeps of a frame lie on the line between its two ends)."""
        f = self.frame_of(t)
        lo = math.floor(f + 1e-9)
        frac = f - lo
        a = self._cached(float(lo))
        if frac < 1e-9:
            return a
        return (1.0 - frac) * a + frac * self._cached(float(lo + 1))

    def _cached(self, frame: float) -> np.ndarray:
        cache = self._frames
        if frame not in cache:
            if len(cache) > 3:
                cache.pop(min(cache))
            cache[frame] = self.at_frame(frame)
        return cache[frame]


def start_motion(track: ParticleTrack, masses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Linear (m/s) and angular (rad/s) velocity, world, the animation has at its start: the
    mass-weighted rigid fit of the particles' velocities over the frame that arrives at the
    start frame (or the one leaving it when the animation begins there)."""
    fa, fb = track.animation.velocity_frames(track.frame_start)
    if fb == fa:
        return np.zeros(3), np.zeros(3)
    a, b = track.at_frame(fa), track.at_frame(fb)
    u = (b - a) * track.fps / (fb - fa)
    m = np.asarray(masses, dtype=np.float64)
    # about the frame's midpoint configuration: there the chords of a rotation are exactly a
    # rigid velocity field (the Cayley transform), with |ω| = 2 tan(θ/2) per frame
    x = 0.5 * (a + b)
    c = (m[:, None] * x).sum(0) / m.sum()
    v = (m[:, None] * u).sum(0) / m.sum()
    r = x - c
    ang = (m[:, None] * np.cross(r, u - v)).sum(0)
    inertia = np.einsum("n,nab->ab", m, np.einsum("ni,ni->n", r, r)[:, None, None] * np.eye(3)
                        - np.einsum("na,nb->nab", r, r))
    if np.linalg.matrix_rank(inertia, tol=1e-12 * max(np.trace(inertia), 1e-300)) < 3:
        omega = np.linalg.lstsq(inertia, ang, rcond=None)[0] if np.any(inertia) else np.zeros(3)
    else:
        omega = np.linalg.solve(inertia, ang)
    return v, omega


def particle_values(values: np.ndarray, particles: np.ndarray, bounds: np.ndarray,
                    vertices: np.ndarray) -> np.ndarray:
    """(n,) per-particle values of per-vertex ``values`` (V,) — goal weights painted on the
    mesh: the mean over each particle's ``NEIGHBOURS`` nearest vertices with the track's
    weights 1/(d² + r²), so interior particles get their surroundings' value."""
    from scipy.spatial import cKDTree

    vals = np.asarray(values, dtype=np.float64).reshape(-1)
    verts = np.asarray(vertices, dtype=np.float64)
    k = min(NEIGHBOURS, verts.shape[0])
    dist, idx = cKDTree(verts).query(particles, k=k)
    dist = np.asarray(dist).reshape(len(particles), k)
    idx = np.asarray(idx).reshape(len(particles), k)
    r = np.asarray(bounds, dtype=np.float64).reshape(-1, 1)
    w = 1.0 / (dist**2 + r**2)
    return (w * vals[idx]).sum(axis=1) / w.sum(axis=1)
