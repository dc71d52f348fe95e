"""The collider example: a soft bunny lands on a tilted static board and is held up by it."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from opd_core.bake import bake
from opd_core.pc2 import read_pc2
from opd_core.scene import Scene, transform_points

ROOT = Path(__file__).resolve().parents[1]


def test_bunny_is_held_up_by_the_tilted_board(tmp_path):
    scene = Scene.load(ROOT / "examples" / "ramp.toml").with_overrides(frames=14)
    assert len(scene.colliders) == 1
    result = bake(scene, tmp_path)
    assert result.guard is None and result.frames_done == 14
    frames = read_pc2(result.pc2_paths["bunny"]).positions.astype(np.float64)
    body = scene.bodies[0]
    world = [transform_points(body.matrix_world, f) for f in frames]
    board = scene.colliders[0].world_vertices()
    assert np.all(np.isfinite(frames))
    # It fell onto the board (its lowest point came down by most of the 25 cm gap) ...
    drop = world[0][:, 2].min() - world[-1][:, 2].min()
    assert drop > 0.1, drop
    # ... and rests on it: no vertex of the board's footprint region went below the board's
    # lowest corner, let alone down to the ground.
    assert min(w[:, 2].min() for w in world) > board[:, 2].min() - 0.02
