"""Writes the animation files of the animated examples (examples/animations/), so they can be
remade and changed: ``python -m tools.example_animations``.

- ``jiggle_base.npz``: the bunny's keyframes, standing (Blender's z up), swaying ±6 cm along
  x at 1.5 Hz for one second and then standing still (frames 1..72);
  ``jiggle_weights.npy``: its goal weight per vertex, 1 at the feet fading to 0 at the ears.
- ``paddle.npz``: the unit box (``meshes/box.obj``) scaled to a 4 × 80 × 50 cm paddle that hangs
  from a hinge 0.65 m up and swings through the balls, -60° to +60° in 0.5 s (its edge at
  ~3 m/s), frames 1..48.
- ``turntable.npz``: the disc (``meshes/disc.obj``) turning at 1 rad/s about z (frames 1..96).

It also writes the two meshes it uses that the examples did not have: ``meshes/ball.obj`` (an
icosphere of radius 0.1 m) and ``meshes/disc.obj`` (a cylinder of radius 1 m, 10 cm thick,
top at z = 0).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from opd_core.animation import Animation
from opd_core.meshio import load_mesh

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
OUT = EXAMPLES / "animations"


def rotation_x(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rotation_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def matrices(frames: np.ndarray, rotation, location) -> np.ndarray:
    out = np.tile(np.eye(4), (frames.size, 1, 1))
    for i, f in enumerate(frames):
        out[i, :3, :3] = rotation(f)
        out[i, :3, 3] = location(f)
    return out


def jiggle() -> None:
    frames = np.arange(1, 73, dtype=np.float64)
    sway = lambda f: 0.06 * np.sin(2.0 * np.pi * 1.5 * min(f - 1.0, 16.0) / 24.0)  # noqa: E731
    anim = Animation(frames, matrix_world=matrices(
        frames, lambda f: rotation_x(np.pi / 2), lambda f: (sway(f), 0.0, 0.0)))
    anim.save(OUT / "jiggle_base.npz")
    mesh = load_mesh(EXAMPLES / "meshes" / "bunny.ply")
    height = mesh.vertices[:, 1]  # the file is y-up
    lo, hi = height.min(), height.max()
    t = (height - lo) / (hi - lo)
    weights = np.clip((0.45 - t) / 0.3, 0.0, 1.0) ** 2  # feet held, back and ears free
    np.save(OUT / "jiggle_weights.npy", weights)


def paddle() -> None:
    frames = np.arange(1, 49, dtype=np.float64)
    angle = lambda f: np.radians(-60.0 + 120.0 * min(f - 1.0, 12.0) / 12.0)  # noqa: E731
    hang = np.eye(4)  # the unit box scaled to the paddle, hanging 0.35 m below its hinge
    hang[:3, :3] = np.diag([0.8, 0.04, 0.5])
    hang[2, 3] = -0.3
    mats = np.tile(np.eye(4), (frames.size, 1, 1))
    for i, f in enumerate(frames):
        hinge = np.eye(4)
        hinge[:3, :3] = rotation_x(angle(f))
        hinge[:3, 3] = (0.0, 0.0, 0.65)
        mats[i] = hinge @ hang
    Animation(frames, matrix_world=mats).save(OUT / "paddle.npz")


def turntable() -> None:
    frames = np.arange(1, 97, dtype=np.float64)
    anim = Animation(frames, matrix_world=matrices(
        frames, lambda f: rotation_z((f - 1.0) / 24.0), lambda f: (0.0, 0.0, 0.0)))
    anim.save(OUT / "turntable.npz")


def meshes() -> None:
    import trimesh

    ball = trimesh.creation.icosphere(subdivisions=3, radius=0.1)
    ball.export(EXAMPLES / "meshes" / "ball.obj")
    disc = trimesh.creation.cylinder(radius=1.0, height=0.1, sections=64)
    disc.apply_translation((0.0, 0.0, -0.05))
    disc.export(EXAMPLES / "meshes" / "disc.obj")


def main() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    meshes()
    jiggle()
    paddle()
    turntable()
    for path in sorted(OUT.iterdir()):
        print(path.relative_to(EXAMPLES.parent), path.stat().st_size, "bytes")


if __name__ == "__main__":
    main()
