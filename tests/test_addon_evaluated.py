"""The Blender-free part of reading an animated scene (blender_addon/evaluated.py): which frames
are read, still / keyframed / deforming, the rows the core's Animation gets, the output each body
gets and why, and a deforming body's frames mapped into its moving local space. The reading
itself runs in the real bpy module and in Blender 3.4 (tests/blender_scripts/bpy_animation_checks.py)."""

from __future__ import annotations

import numpy as np
import pytest

from blender_scripts import harness

evaluated = harness.addon_module("evaluated")


def moved(frames: int, shift: float = 0.0, turn: float = 0.0) -> np.ndarray:
    """(F, 4, 4): frame k translated by k·shift along x and turned by k·turn about z."""
    out = np.tile(np.eye(4), (frames, 1, 1))
    for k in range(frames):
        c, s = np.cos(k * turn), np.sin(k * turn)
        out[k, :2, :2] = [[c, -s], [s, c]]
        out[k, 0, 3] = k * shift
    return out


def reading(matrices, rows=None, rows_at=None, deformed=False, deformers=(), start=1):
    vertices = np.random.default_rng(0).uniform(-0.5, 0.5, size=(20, 3))
    frames = np.arange(len(matrices), dtype=np.float64)
    return evaluated.Reading("Obj", vertices, np.zeros((1, 3), dtype=np.int64), frames, matrices, start,
                             rows, rows_at, deformed, list(deformers))


def test_read_order_starts_at_the_start_frame_and_reads_the_one_before():
    assert evaluated.read_order(5, 8) == [5, 4, 6, 7, 8]
    assert evaluated.read_order(1, 1) == [1, 0]


def test_still_keyframed_and_deforming_are_told_apart():
    assert reading(moved(4)).kind == "still"
    assert reading(moved(4, shift=1e-9)).kind == "still"  # float noise
    assert reading(moved(4, shift=1e-3)).kind == "matrix"
    assert reading(moved(4, turn=1e-3)).kind == "matrix"
    r = reading(moved(4))
    rows = np.repeat(r.vertices[None].astype(np.float32), 4, axis=0)
    assert reading(moved(4), rows=rows, rows_at=np.arange(4)).kind == "vertices"


def test_world_rows_and_animations():
    m = moved(5, shift=0.1, turn=0.2)
    base = reading(m)
    rows = (base.vertices[None] * np.linspace(1.0, 1.4, 5)[:, None, None]).astype(np.float32)
    r = reading(m, rows=rows, rows_at=np.arange(5))
    frames, world = r.world_rows()
    want = np.einsum("fab,fvb->fva", m[:, :3, :3], rows.astype(np.float64)) + m[:, None, :3, 3]
    np.testing.assert_allclose(world, want, atol=1e-12)
    anim = r.animation()
    assert anim.vertices.shape == (5, 20, 3) and anim.frames.tolist() == frames.tolist()
    # a body without goals keeps only the frame before the start and the start
    short = reading(m, rows=rows[:2], rows_at=np.array([0, 1]))
    assert short.animation().frames.tolist() == [0.0, 1.0]
    assert reading(m).animation().matrix_world.shape == (5, 4, 4)
    assert reading(moved(5)).animation() is None
    held = reading(moved(5)).animation(hold=True)
    assert held.frames.tolist() == [1.0] and held.matrix_world.shape == (1, 4, 4)


def test_a_deforming_body_whose_object_moves_is_written_in_its_moving_space():
    m = moved(6, shift=0.3, turn=0.1)
    base = reading(m)
    rows = np.repeat(base.vertices[None].astype(np.float32), 6, axis=0)
    r = reading(m, rows=rows, rows_at=np.arange(6))
    maps = r.output_matrices()
    assert maps is not None and maps.shape == (5, 4, 4)  # from the start frame on
    np.testing.assert_array_equal(maps[0], m[1])
    assert reading(moved(6), rows=rows, rows_at=np.arange(6)).output_matrices() is None
    assert reading(m).output_matrices() is None  # keyframed only: the core writes per frame already
    baked = np.random.default_rng(1).normal(size=(5, 20, 3)).astype(np.float32)  # local to the start
    local = evaluated.frames_in_moving_space(baked, maps)
    shown = np.einsum("fab,fvb->fva", maps[:, :3, :3], local.astype(np.float64)) + maps[:, None, :3, 3]
    want = baked.astype(np.float64) @ maps[0, :3, :3].T + maps[0, :3, 3]
    np.testing.assert_allclose(shown, np.broadcast_to(want, shown.shape), atol=1e-5)


@pytest.mark.parametrize("scene_output", ["SHAPE_KEYS", "POINT_CACHE"])
def test_each_body_gets_the_output_that_is_right_for_it(scene_output):
    rows = np.zeros((2, 20, 3), dtype=np.float32)
    readings = {
        "Still": reading(moved(3)),
        "Keyed": reading(moved(3, shift=0.5)),
        "Bent": reading(moved(3), rows=rows, rows_at=np.array([0, 1]), deformed=True, deformers=["Armature"]),
    }
    outputs, notes = evaluated.output_choices(readings, list(readings), scene_output)
    assert outputs == {"Still": scene_output, "Keyed": scene_output, "Bent": "POINT_CACHE"}
    assert "Still" not in notes and "moving local space" in notes["Keyed"]
    assert "Armature" in notes["Bent"] and "after it" in notes["Bent"]
    assert ("second time" in notes["Bent"]) == (scene_output == "SHAPE_KEYS")
