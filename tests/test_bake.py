"""The bake driver end to end: outputs, rigid shape, cancel, checkpoints and resume, guard."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from opd_core.bake import BAKE_JSON, PARTICLES_NPZ, WORK_DIR, bake, load_particles
from opd_core.errors import BakeCancelled, FileFormatError, InputError
from opd_core.pc2 import read_pc2
from opd_core.scene import BodySpec, Scene, compose_matrix, euler_xyz_degrees_to_matrix, transform_points
from opd_core.solver import Ground, Material, SolverSettings

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


# --------------------------------------------------------------------------- tiny scenes
def icosphere(subdivisions: int = 1, radius: float = 0.1):
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)


def tiny_scene(frames: int = 12, substeps: int = 3, stiffness: float = 0.5, max_speed: float = 500.0,
               bodies: int = 1, centres: int = 10) -> Scene:
    """A soft sphere (42 vertices, ~10 particles) dropped on the ground; a second one if asked."""
    from opd_core.generator import GeneratorSettings

    v, f = icosphere()
    specs = []
    for k in range(bodies):
        matrix = compose_matrix((0.3 * k, 0.0, 0.15 + 0.05 * k), euler_xyz_degrees_to_matrix((20.0, 10.0 * k, 0.0)),
                                (1.0, 1.5, 0.8))
        specs.append(BodySpec(
            name=f"ball{k}", vertices=v, faces=f, matrix_world=matrix, velocity=(0.2, 0.0, 0.0),
            material=Material(stiffness=stiffness), generator=GeneratorSettings(num_candidate_centers=centres),
        ))
    return Scene(
        solver=SolverSettings(fps=24.0, substeps=substeps, iterations=1, max_speed=max_speed),
        bodies=tuple(specs), ground=Ground(height=0.0), frame_start=1, frame_end=frames,
    )


@pytest.fixture(scope="module")
def scene() -> Scene:
    return tiny_scene(bodies=2)


@pytest.fixture(scope="module")
def reference(scene, tmp_path_factory):
    """One uninterrupted bake, shared by the tests that compare against it."""
    out = tmp_path_factory.mktemp("reference")
    calls = []
    result = bake(scene, out, progress=lambda *a: calls.append(a))
    return out, result, calls


def listing(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


# --------------------------------------------------------------------------- outputs
def test_outputs(scene, reference):
    out, result, calls = reference
    assert listing(out) == sorted(["ball0.pc2", "ball1.pc2", BAKE_JSON, PARTICLES_NPZ])
    assert result.frames_done == result.frames_requested == 12
    assert result.guard is None
    assert set(result.pc2_paths) == {"ball0", "ball1"}
    for body in scene.bodies:
        pc = read_pc2(result.pc2_paths[body.name])
        assert pc.positions.shape == (12, body.vertices.shape[0], 3)
        assert (pc.start_frame, pc.sample_rate) == (1.0, 1.0)
        # frame 1 is the input mesh in its own local coordinates (to float32 round-off)
        np.testing.assert_allclose(pc.positions[0], body.vertices, rtol=0, atol=1e-6)
        # ... and the body fell towards the ground in world space
        world = transform_points(body.matrix_world, pc.positions[-1].astype(np.float64))
        assert world[:, 2].mean() < body.world_vertices()[:, 2].mean() - 0.01
    parts = load_particles(result.particles_npz)
    n = parts["object_offsets"][-1]
    assert parts["x"].shape == (12, n, 3) and parts["q"].shape == (12, n, 4)
    assert list(parts["names"]) == ["ball0", "ball1"]
    np.testing.assert_array_equal(parts["frames"], np.arange(1, 13))
    np.testing.assert_allclose(np.linalg.norm(parts["q"], axis=2), 1.0, atol=1e-9)


def test_bake_json(reference):
    out, result, _ = reference
    report = json.loads((out / BAKE_JSON).read_text())
    assert report["status"] == "complete" and report["guard"] is None
    assert {"opd_core", "python", "numpy", "numba"} <= set(report["versions"])
    assert report["settings"]["solver"]["substeps"] == 3
    assert [b["name"] for b in report["settings"]["bodies"]] == ["ball0", "ball1"]
    assert report["totals"]["frames_done"] == 12
    frames = report["frames"]
    assert [f["frame"] for f in frames] == list(range(1, 13))
    for f in frames[1:]:
        for key in ("max_speed", "max_penetration", "shape_residual", "kinetic_energy",
                    "potential_energy", "step_s", "skin_write_s", "wall_s"):
            assert isinstance(f[key], float), key
        assert isinstance(f["guard_events"], list)
    assert report["totals"]["max_speed"] == max(f["max_speed"] for f in frames)


def test_progress(reference):
    _, _, calls = reference
    assert [c[0] for c in calls] == list(range(1, 13))
    assert all(c[1] == 12 for c in calls)
    assert all(c[2] >= 0 and c[3] >= 0 for c in calls)
    assert calls[-1][3] == 0.0


def test_rebake_is_deterministic(scene, reference, tmp_path):
    out, _, _ = reference
    bake(scene, tmp_path)
    for name in ("ball0.pc2", "ball1.pc2"):
        assert (tmp_path / name).read_bytes() == (out / name).read_bytes()


def test_rigid_bunny_keeps_its_shape(tmp_path):
    """A rigid bunny tumbling onto the ground: every cache frame is a rigid motion of frame 1."""
    from opd_core.generator import GeneratorSettings
    from opd_core.meshio import load_mesh

    mesh = load_mesh(EXAMPLES / "meshes" / "bunny.ply")
    matrix = compose_matrix((0.0, 0.0, 0.15), euler_xyz_degrees_to_matrix((90.0, 0.0, 0.0)), (1.0, 1.0, 1.0))
    body = BodySpec(
        "bunny", mesh.vertices, mesh.faces, matrix_world=matrix, velocity=(0.3, 0.0, 0.0),
        angular_velocity=(0.0, 4.0, 2.0), material=Material(stiffness=1.0),
        generator=GeneratorSettings(num_candidate_centers=60),
    )
    scene = Scene(SolverSettings(substeps=4), (body,), ground=Ground(), frame_end=16)
    result = bake(scene, tmp_path)
    pos = read_pc2(result.pc2_paths["bunny"]).positions.astype(np.float64)
    world = [transform_points(matrix, p) for p in pos]
    rest = world[0] - world[0].mean(axis=0)
    size = np.ptp(rest, axis=0).max()
    moved = 0.0
    for w in world[1:]:
        cur = w - w.mean(axis=0)
        u, _, vt = np.linalg.svd(cur.T @ rest)
        d = np.sign(np.linalg.det(u @ vt))
        rot = u @ np.diag([1.0, 1.0, d]) @ vt
        residual = np.abs(cur - rest @ rot.T).max()
        assert residual < 1e-5 * size, residual / size  # float32 round-off, nothing else
        moved = max(moved, np.abs(rot - np.eye(3)).max())
    assert moved > 0.05  # it really turned
    assert world[-1][:, 2].min() < world[0][:, 2].min() - 0.01  # and fell


@pytest.mark.parametrize("method", ["dqs"])
def test_dqs_bake(tmp_path, method):
    scene = tiny_scene(frames=3)
    result = bake(scene, tmp_path, skinning=method)
    pc = read_pc2(result.pc2_paths["ball0"])
    np.testing.assert_allclose(pc.positions[0], scene.bodies[0].vertices, atol=1e-6)
    assert json.loads(result.bake_json.read_text())["settings"]["skinning"]["method"] == "dqs"


# --------------------------------------------------------------------------- cancel
def test_cancel_leaves_no_output_and_keeps_the_old_one(scene, reference, tmp_path):
    old_out, _, _ = reference
    shutil.copytree(old_out, tmp_path, dirs_exist_ok=True)
    before = {p: (tmp_path / p).read_bytes() for p in listing(tmp_path)}
    polls = []

    def cancel():
        polls.append(1)
        return len(polls) > 4

    with pytest.raises(BakeCancelled, match="cancelled after"):
        bake(scene.with_overrides(substeps=5), tmp_path, cancel=cancel)
    assert {p: (tmp_path / p).read_bytes() for p in listing(tmp_path)} == before


def test_cancel_in_empty_folder_leaves_nothing(scene, tmp_path):
    out = tmp_path / "fresh"
    with pytest.raises(BakeCancelled):
        bake(scene, out, cancel=lambda: True)
    assert listing(out) == []


def test_cancel_stops_within_one_frame(scene, tmp_path):
    steps = []

    def progress(done, total, elapsed, remaining):
        steps.append(done)

    with pytest.raises(BakeCancelled):
        bake(scene, tmp_path, progress=progress, cancel=lambda: len(steps) >= 5)
    assert steps[-1] == 5  # no frame after the cancel


# --------------------------------------------------------------------------- checkpoints
def test_cancel_then_resume_is_bit_identical(scene, reference, tmp_path):
    ref_out, _, _ = reference
    frames = []
    with pytest.raises(BakeCancelled):
        bake(scene, tmp_path, checkpoint_every=3, progress=lambda d, *a: frames.append(d),
             cancel=lambda: len(frames) >= 9)
    # only the checkpoint is left: no outputs, no temporary files
    names = listing(tmp_path)
    assert all(n.startswith(WORK_DIR) for n in names), names
    assert not any(n.endswith(".tmp") for n in names)
    assert json.loads((tmp_path / WORK_DIR / "checkpoint.json").read_text())["frames_done"] == 7
    result = bake(scene, tmp_path, checkpoint_every=3, resume=True)
    assert result.resumed_from == 7 and result.frames_done == 12
    for name in ("ball0.pc2", "ball1.pc2"):
        assert (tmp_path / name).read_bytes() == (ref_out / name).read_bytes()
    a, b = load_particles(tmp_path / PARTICLES_NPZ), load_particles(ref_out / PARTICLES_NPZ)
    np.testing.assert_array_equal(a["x"], b["x"])
    np.testing.assert_array_equal(a["q"], b["q"])
    report = json.loads((tmp_path / BAKE_JSON).read_text())
    assert report["resumed_from"] == 7 and len(report["frames"]) == 12
    assert listing(tmp_path) == listing(ref_out)  # work folder gone


def test_resume_after_a_crash_past_the_checkpoint(scene, reference, tmp_path):
    """A process killed mid-bake leaves streams longer than the checkpoint: resume cuts them back."""
    ref_out, _, _ = reference
    snapshot = tmp_path / "snapshot"
    out = tmp_path / "out"

    def progress(done, total, elapsed, remaining):
        if done == 6:  # checkpoint after frame 4 (3 steps), streams already hold 6 frames
            shutil.copytree(out / WORK_DIR, snapshot / WORK_DIR)

    bake(scene, out, checkpoint_every=3, progress=progress)
    assert json.loads((snapshot / WORK_DIR / "checkpoint.json").read_text())["frames_done"] == 4
    result = bake(scene, snapshot, checkpoint_every=3, resume=True)
    assert result.resumed_from == 4
    for name in ("ball0.pc2", "ball1.pc2"):
        assert (snapshot / name).read_bytes() == (ref_out / name).read_bytes()


def test_resume_can_extend_a_bake_and_checks_the_scene(scene, tmp_path):
    frames = []
    with pytest.raises(BakeCancelled):
        bake(scene, tmp_path, checkpoint_every=2, progress=lambda d, *a: frames.append(d),
             cancel=lambda: len(frames) >= 6)
    with pytest.raises(FileFormatError, match="different scene"):
        bake(scene.with_overrides(substeps=7), tmp_path, resume=True)
    with pytest.raises(BakeCancelled, match="generating"):  # a cancel while resuming keeps it
        bake(scene, tmp_path, resume=True, cancel=lambda: True)
    assert (tmp_path / WORK_DIR / "checkpoint.json").is_file()
    longer = bake(scene.with_overrides(frames=14), tmp_path, checkpoint_every=2, resume=True)
    assert longer.resumed_from == 5 and longer.frames_done == 14


def test_resume_without_checkpoint_starts_over(tmp_path):
    result = bake(tiny_scene(frames=2), tmp_path, resume=True)
    assert result.resumed_from is None and result.frames_done == 2
    assert any("no checkpoint" in w for w in result.warnings)


def test_bad_arguments(scene, tmp_path):
    with pytest.raises(InputError, match="checkpoint_every"):
        bake(scene, tmp_path, checkpoint_every=-1)
    with pytest.raises(InputError, match="skinning"):
        bake(scene, tmp_path, skinning="spline")
    (tmp_path / "file").write_text("x")
    with pytest.raises(InputError, match="is a file"):
        bake(scene, tmp_path / "file")


# --------------------------------------------------------------------------- guard
def test_stability_guard_keeps_the_frames_before_it(tmp_path):
    scene = tiny_scene(frames=24, max_speed=0.8)  # falling passes 0.8 m/s after ~2 frames
    result = bake(scene, tmp_path)
    assert result.guard is not None
    assert 2 <= result.frames_done < 24
    assert result.guard.frame == result.frames_done + 1
    pc = read_pc2(result.pc2_paths["ball0"])
    assert pc.frame_count == result.frames_done
    report = json.loads(result.bake_json.read_text())
    assert report["status"] == "stopped by the stability guard"
    assert report["guard"]["frame"] == result.guard.frame
    assert len(report["frames"]) == result.frames_done
    assert not (tmp_path / WORK_DIR).exists()


def test_pinned_vertices_hold_their_particles(tmp_path):
    scene = tiny_scene(frames=6)
    body = scene.bodies[0]
    top = int(np.argmax(body.world_vertices()[:, 2]))
    pinned = Scene(scene.solver, (dataclasses.replace(body, pin_vertices=np.array([top])),),
                   ground=scene.ground, frame_end=6)
    result = bake(pinned, tmp_path)
    x = load_particles(result.particles_npz)["x"]
    still = np.all(x[-1] == x[0], axis=1)
    moved = np.linalg.norm(x[-1] - x[0], axis=1) > 1e-3
    assert still.sum() >= 1 and moved.sum() >= 1  # the pinned particle stays, the rest sags
    assert json.loads(result.bake_json.read_text())["settings"]["bodies"][0]["pinned_vertices"] == 1
