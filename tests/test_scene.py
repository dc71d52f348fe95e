"""Scene files: examples load, transforms, and every bad input names the key and the file."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from opd_core.errors import FileFormatError, InputError, OPDError
from opd_core.scene import BodySpec, ColliderSpec, Scene, euler_xyz_degrees_to_matrix

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"

TETRA_OBJ = """v 0 0 0
v 1 0 0
v 0 1 0
v 0 0 1
f 1 3 2
f 1 2 4
f 1 4 3
f 2 3 4
"""

BASE = """
[solver]
fps = 24
frames = 10
substeps = 4

[ground]
height = 0.0

[[body]]
name = "tet"
mesh = "meshes/tet.obj"
location = [0, 0, 1]
stiffness = 0.5
[body.generator]
num_candidate_centers = 8
"""


@pytest.fixture()
def scene_dir(tmp_path):
    (tmp_path / "meshes").mkdir()
    (tmp_path / "meshes" / "tet.obj").write_text(TETRA_OBJ)
    return tmp_path


def write(scene_dir: Path, text: str, name: str = "scene.toml") -> Path:
    path = scene_dir / name
    path.write_text(text)
    return path


def load_error(scene_dir: Path, text: str, error=OPDError) -> str:
    path = write(scene_dir, text)
    with pytest.raises(error) as info:
        Scene.load(path)
    message = str(info.value)
    assert "scene.toml" in message, message
    return message


# --------------------------------------------------------------------------- good scenes
@pytest.mark.parametrize("name", ["bunny_drop", "soft_on_rigid", "stack", "duck"])
def test_examples_load(name):
    scene = Scene.load(EXAMPLES / f"{name}.toml")
    assert scene.bodies and scene.frame_count >= 1
    assert scene.source.endswith(f"{name}.toml")
    for body in scene.bodies:
        assert body.vertices.shape[0] > 0 and body.faces.shape[1] == 3
        assert np.all(np.isfinite(body.world_vertices()))


def test_example_counts_and_transforms():
    bunny = Scene.load(EXAMPLES / "bunny_drop.toml")
    assert [b.name for b in bunny.bodies] == ["bunny"]
    assert bunny.ground is not None and bunny.frame_count == 48
    w = bunny.bodies[0].world_vertices()
    # y-up file turned z-up: local y becomes world z, then lifted by 0.3
    np.testing.assert_allclose(w[:, 2], bunny.bodies[0].vertices[:, 1] + 0.3, atol=1e-12)
    assert len(Scene.load(EXAMPLES / "stack.toml").bodies) == 3
    soft = Scene.load(EXAMPLES / "soft_on_rigid.toml")
    assert [b.material.stiffness for b in soft.bodies] == [1.0, 0.05]


def test_parsed_values(scene_dir):
    scene = Scene.load(write(scene_dir, BASE))
    assert scene.frame_start == 1 and scene.frame_end == 10
    assert scene.solver.substeps == 4 and scene.solver.fps == 24.0
    body = scene.bodies[0]
    assert body.material.stiffness == 0.5
    assert body.generator.num_candidate_centers == 8
    np.testing.assert_array_equal(body.matrix_world[:3, 3], [0, 0, 1])
    assert body.source.endswith("scene.toml [body 1]")


def test_mesh_path_is_relative_to_the_scene_file(scene_dir, monkeypatch, tmp_path_factory):
    path = write(scene_dir, BASE)
    monkeypatch.chdir(tmp_path_factory.mktemp("elsewhere"))
    assert Scene.load(path).bodies[0].vertices.shape == (4, 3)


def test_rotation_euler_and_quaternion_agree(scene_dir):
    a = Scene.load(write(scene_dir, BASE.replace("location", "rotation = [0, 0, 90]\nlocation"), "a.toml"))
    h = math.sqrt(0.5)
    b = Scene.load(write(scene_dir, BASE.replace("location", f"rotation = [{h}, 0, 0, {h}]\nlocation"), "b.toml"))
    np.testing.assert_allclose(a.bodies[0].matrix_world, b.bodies[0].matrix_world, atol=1e-12)
    np.testing.assert_allclose(a.bodies[0].world_vertices()[1], [0, 1, 1], atol=1e-12)


def test_euler_order_is_blenders_xyz():
    r = euler_xyz_degrees_to_matrix((90.0, 0.0, 90.0))
    # X first (y → z), then Z (x → y): the local y axis ends on world z, local x on world y
    np.testing.assert_allclose(r @ [0, 1, 0], [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(r @ [1, 0, 0], [0, 1, 0], atol=1e-12)


def test_non_uniform_scale_reaches_the_world_vertices(scene_dir):
    scene = Scene.load(write(scene_dir, BASE.replace("location", "scale = [2, 3, 4]\nlocation")))
    np.testing.assert_allclose(scene.bodies[0].world_vertices()[3], [0, 0, 5])


def test_friction_shorthand_and_density(scene_dir):
    scene = Scene.load(write(scene_dir, BASE.replace("stiffness = 0.5", "friction = 0.9\ndensity = 500")))
    m = scene.bodies[0].material
    assert m.static_friction == m.dynamic_friction == 0.9
    assert scene.bodies[0].generator.density == 500.0


def test_default_names_are_unique(scene_dir):
    body = '\n[[body]]\nmesh = "meshes/tet.obj"\n'
    scene = Scene.load(write(scene_dir, "[solver]\nframes = 2\n" + body * 3))
    assert [b.name for b in scene.bodies] == ["tet", "tet.002", "tet.003"]


def test_built_in_code():
    from opd_core.solver import SolverSettings

    v = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    body = BodySpec("a", v, f)
    assert body.material.stiffness == 0.5  # Material() default
    scene = Scene(solver=SolverSettings(), bodies=(body,))
    assert scene.frame_count == 48 and scene.ground is None
    short = scene.with_overrides(frames=5, substeps=3, iterations=2)
    assert (short.frame_count, short.solver.substeps, short.solver.iterations) == (5, 3, 2)
    assert short.fingerprint() != scene.fingerprint()
    assert scene.with_overrides(frames=7).fingerprint() == scene.fingerprint()  # frames excluded
    with pytest.raises(InputError, match="--frames"):
        scene.with_overrides(frames=0)
    with pytest.raises(InputError, match="unique"):
        Scene(solver=SolverSettings(), bodies=(body, BodySpec("A", v, f)))
    with pytest.raises(InputError, match="at least one"):
        Scene(solver=SolverSettings(), bodies=())
    with pytest.raises(InputError, match="singular"):
        BodySpec("b", v, f, matrix_world=np.diag([1.0, 0.0, 1.0, 1.0]))
    assert BodySpec("Cube/001", v, f).name == "Cube/001"  # Blender allows it; bake sanitises the file name
    c = ColliderSpec("floor", v, f, static_friction=0.3)
    assert c.dynamic_friction == 0.4


# --------------------------------------------------------------------------- bad scenes
@pytest.mark.parametrize(
    "old, new, key",
    [
        ("[ground]", "colour = 1\n[ground]", "colour"),                  # top level
        ("fps = 24", "fps = 24\nsubstep = 3", "substep"),                 # [solver]
        ("height = 0.0", "heigth = 0.0", "heigth"),                       # [ground]
        ("stiffness = 0.5", "stifness = 0.5", "stifness"),                # [[body]]
        ("num_candidate_centers = 8", "num_centers = 8", "num_centers"),  # [body.generator]
    ],
)
def test_unknown_key(scene_dir, old, new, key):
    message = load_error(scene_dir, BASE.replace(old, new), InputError)
    assert f"unknown key {key!r}" in message


def test_unknown_key_suggests_the_right_one(scene_dir):
    assert "did you mean 'stiffness'" in load_error(scene_dir, BASE.replace("stiffness", "stifness"))


@pytest.mark.parametrize(
    "old, new, key",
    [
        ("stiffness = 0.5", 'stiffness = "soft"', "stiffness"),
        ("substeps = 4", "substeps = 2.5", "substeps"),
        ("substeps = 4", 'substeps = "4"', "substeps"),
        ("location = [0, 0, 1]", 'location = [0, "a", 1]', "location[1]"),
        ("location = [0, 0, 1]", "location = [0, 1]", "location"),
        ("location = [0, 0, 1]", "location = 1.0", "location"),
        ("stiffness = 0.5", "self_collision = 1", "self_collision"),
        ('mesh = "meshes/tet.obj"', "mesh = 3", "mesh"),
        ("frames = 10", "frames = 1.5", "frames"),
        ("stiffness = 0.5", "rotation = [1, 2]", "rotation"),
        ("[body.generator]\nnum_candidate_centers = 8", "generator = 3", "generator"),
    ],
)
def test_wrong_type(scene_dir, old, new, key):
    message = load_error(scene_dir, BASE.replace(old, new), InputError)
    assert key in message


@pytest.mark.parametrize(
    "old, new, key",
    [
        ("stiffness = 0.5", "stiffness = 2.0", "stiffness"),
        ("stiffness = 0.5", "bounce = -1", "bounce"),
        ("substeps = 4", "substeps = 0", "substeps"),
        ("fps = 24", "fps = -24", "fps"),
        ("frames = 10", "frames = 0", "frames"),
        ("location = [0, 0, 1]", "scale = 0", "scale"),
        ("location = [0, 0, 1]", "scale = [1, -1, 1]", "scale"),
        ("num_candidate_centers = 8", "num_candidate_centers = 0", "num_candidate_centers"),
        ("height = 0.0", "bounce = 1.5", "bounce"),
        ("stiffness = 0.5", "rotation = [0, 0, 0, 0]", "rotation"),
        ("stiffness = 0.5", "pin_vertices = [0, 99]", "pin_vertices"),
    ],
)
def test_out_of_range(scene_dir, old, new, key):
    message = load_error(scene_dir, BASE.replace(old, new), InputError)
    assert key in message


def test_missing_mesh_file(scene_dir):
    message = load_error(scene_dir, BASE.replace("meshes/tet.obj", "meshes/nope.ply"))
    assert "mesh" in message and "nope.ply" in message and "does not exist" in message


def test_missing_mesh_key(scene_dir):
    assert "mesh" in load_error(scene_dir, BASE.replace('mesh = "meshes/tet.obj"', ""))


def test_unreadable_mesh(scene_dir):
    (scene_dir / "meshes" / "bad.ply").write_bytes(b"ply\ngarbage")
    message = load_error(scene_dir, BASE.replace("meshes/tet.obj", "meshes/bad.ply"), FileFormatError)
    assert "bad.ply" in message


def test_toml_syntax_error_names_the_file(scene_dir):
    message = load_error(scene_dir, BASE + "\nthis is = = not toml\n", FileFormatError)
    assert "not valid TOML" in message


def test_missing_scene_file(tmp_path):
    with pytest.raises(FileFormatError, match="does not exist"):
        Scene.load(tmp_path / "none.toml")


def test_no_bodies(scene_dir):
    assert "[[body]]" in load_error(scene_dir, "[solver]\nframes = 3\n")


def test_frames_and_frame_end_conflict(scene_dir):
    assert "frame_end" in load_error(scene_dir, BASE.replace("frames = 10", "frames = 10\nframe_end = 5"))


def test_duplicate_body_names(scene_dir):
    body = BASE[BASE.index("[[body]]"):]
    assert "unique" in load_error(scene_dir, BASE + body)


def test_skinning_table(scene_dir):
    scene = Scene.load(write(scene_dir, BASE + '\n[skinning]\nmethod = "dqs"\ninfluences = 6\n'))
    assert scene.skinning.method == "dqs" and scene.skinning.influences == 6
    assert "method" in load_error(scene_dir, BASE + '\n[skinning]\nmethod = "spline"\n')


def test_colliders_parse(scene_dir):
    text = BASE + '\n[[collider]]\nname = "floor"\nmesh = "meshes/tet.obj"\nscale = [4, 4, 0.1]\nfriction = 0.7\n'
    scene = Scene.load(write(scene_dir, text))
    (c,) = scene.colliders
    assert c.name == "floor" and c.static_friction == c.dynamic_friction == 0.7
    np.testing.assert_allclose(c.world_vertices()[3], [0, 0, 0.1])
    assert "unknown key 'stiffness'" in load_error(scene_dir, text + "stiffness = 1\n")


def test_pin_vertices_parse(scene_dir):
    scene = Scene.load(write(scene_dir, BASE.replace("stiffness = 0.5", "pin_vertices = [3, 0, 3]")))
    np.testing.assert_array_equal(scene.bodies[0].pin_vertices, [0, 3])
    assert "pin_vertices" in load_error(scene_dir, BASE.replace("stiffness = 0.5", 'pin_vertices = ["a"]'))
