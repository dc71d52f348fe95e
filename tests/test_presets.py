"""Material presets (opd_core.presets, issue 18): the table, ``preset = "..."`` in a scene file,
its errors, and the claim that one set of values looks alike on a 5 cm and a 5 m object.

The simulations share module-scoped fixtures: one jittered 81-particle lattice ball (no
generator), dropped and rested per preset; a few seconds once the kernels are cached.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import solver_graphs as G
from opd_core import presets
from opd_core.errors import InputError
from opd_core.graph import ParticleGraph
from opd_core.scene import Scene, scene_from_dict
from opd_core.solver import Ground, Material, Model, SolverSettings, Simulator, State

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
NAMES = presets.NAMES


# --------------------------------------------------------------------------- the table
def test_seven_presets_in_the_issues_order():
    assert NAMES == ("rubber", "jelly", "flesh", "wood", "metal", "clay", "glass")
    for name, p in presets.PRESETS.items():
        assert name == name.lower() and p["label"].lower() == name
        assert set(presets.KEYS) <= set(p) and p["description"]


@pytest.mark.parametrize("name", NAMES)
def test_every_preset_is_a_valid_material_and_density(name):
    """The dataclasses validate every value (ranges, plastic_max >= plastic_yield)."""
    from opd_core.generator import GeneratorSettings

    values = presets.preset_values(name)
    assert set(values) == set(presets.KEYS)
    m = Material(**presets.material_fields(name))
    assert m.static_friction == m.dynamic_friction == values["friction"]
    for key in ("stiffness", "damping", "bounce", "plastic_yield", "plastic_creep", "plastic_max",
                "break_strain"):
        assert getattr(m, key) == values[key], key
    assert GeneratorSettings(density=values["density"]).density == values["density"]
    # a rigid body cannot flow: only glass (brittle, it breaks on impact) is rigid
    assert m.rigid == (name == "glass") and not (m.rigid and m.plastic_yield > 0.0)


def test_the_presets_are_what_their_names_say():
    m = {n: Material(**presets.material_fields(n)) for n in NAMES}
    density = {n: presets.preset_values(n)["density"] for n in NAMES}
    assert {n for n in NAMES if m[n].plastic} == {"clay", "metal"}
    assert {n for n in NAMES if m[n].breakable} == {"glass", "wood"}
    assert m["glass"].break_strain < m["wood"].break_strain           # glass is the brittle one
    assert min(NAMES, key=lambda n: m[n].stiffness) == "jelly"
    assert min(m[n].stiffness for n in ("wood", "metal", "glass")) > max(
        m[n].stiffness for n in ("rubber", "jelly", "flesh", "clay"))
    assert max(NAMES, key=lambda n: m[n].bounce) == "rubber"
    assert m["clay"].bounce == 0.0
    assert max(NAMES, key=lambda n: m[n].damping) == "clay"
    assert max(NAMES, key=density.get) == "metal" and min(NAMES, key=density.get) == "wood"


def test_presets_module_needs_no_numpy():
    """The add-on defines obj.opd.preset from the table when it is enabled, before its bundled
    numpy is unpacked (Debian's Blender 3.4 has none)."""
    code = ("import sys; sys.modules['numpy'] = None\n"
            "import opd_core.presets as p\n"
            "print(len(p.NAMES), p.preset_values('clay')['stiffness'])\n")
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60,
                          env={"PYTHONPATH": str(ROOT), "PATH": ""})
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["7", str(presets.PRESETS["clay"]["stiffness"])]


# --------------------------------------------------------------------------- scene files
def _scene(**body):
    return scene_from_dict({"body": [{"mesh": "meshes/ball.obj", **body}]}, EXAMPLES / "scene.toml")


@pytest.mark.parametrize("name", NAMES)
def test_preset_fills_the_material_and_density(name):
    body = _scene(preset=name).bodies[0]
    assert body.material == Material(**presets.material_fields(name))
    assert body.generator.density == presets.preset_values(name)["density"]


def test_keys_beside_a_preset_override_it():
    clay = presets.preset_values("clay")
    b = _scene(preset="clay", stiffness=0.8, bounce=0.5).bodies[0]
    assert (b.material.stiffness, b.material.bounce) == (0.8, 0.5)
    assert b.material.damping == clay["damping"] and b.material.plastic_yield == clay["plastic_yield"]
    b = _scene(preset="clay", friction=0.2).bodies[0]                 # friction sets both
    assert b.material.static_friction == b.material.dynamic_friction == 0.2
    b = _scene(preset="clay", static_friction=0.1).bodies[0]          # one of them: the other stays
    assert b.material.static_friction == 0.1 and b.material.dynamic_friction == clay["friction"]
    assert _scene(preset="clay", density=500.0).bodies[0].generator.density == 500.0
    assert _scene(preset="clay", generator={"density": 400.0}).bodies[0].generator.density == 400.0
    b = _scene(preset="glass", break_strain=0.0).bodies[0]            # a glass that never breaks
    assert not b.material.breakable and b.material.stiffness == presets.preset_values("glass")["stiffness"]
    # the table's values are validated together with the overrides: clay's yield over a small max
    with pytest.raises(InputError, match="plastic_max"):
        _scene(preset="clay", plastic_max=0.01)


def test_no_preset_keeps_the_defaults():
    b = _scene().bodies[0]
    assert b.material == Material()
    from opd_core.generator import GeneratorSettings

    assert b.generator.density == GeneratorSettings().density


@pytest.mark.parametrize("value", ["Clay", "steel", "", 3, ["clay"]])
def test_unknown_preset_names_the_key_the_value_and_the_choices(value):
    with pytest.raises(InputError) as info:
        _scene(preset=value)
    message = str(info.value)
    assert "preset" in message and repr(value) in message and "body 1" in message
    for name in NAMES:
        assert repr(name) in message
    if value == "Clay":
        assert "did you mean 'clay'" in message


# --------------------------------------------------------------------------- simulations
SMALL = 0.05       # m: the ball's diameter
SCALE = 100.0      # the large ball is 5 m
BASE_FPS = 24.0


@pytest.fixture(scope="module")
def unchecked_launches():
    """Kernel launches without the suite's per-call type check (tests/conftest.py): these
    fixtures add no kernel and no call site, and the check makes their 21 runs 15-20× slower
    (7 s instead of 0.4 s each); every call site is checked by the solver's own tests."""
    from opd_core.jit import Launcher

    saved = Launcher.check_types
    Launcher.check_types = False
    yield
    Launcher.check_types = saved


@pytest.fixture(scope="module")
def ball() -> ParticleGraph:
    """A 5 cm ball of 81 jittered ellipsoids, its lowest point on z = 0."""
    g = G.jittered(G.ball(radius=SMALL / 2, spacing=SMALL / 5), seed=1)
    lowest = float((g.x[:, 2] - g.radii.max(axis=1)).min())
    return ParticleGraph(g.x - [0.0, 0.0, lowest], g.q, g.radii, g.m, g.nbr_ptr, g.nbr_idx, g.body, {},
                         g.normal)


def _edges(graph: ParticleGraph) -> tuple[np.ndarray, np.ndarray]:
    return np.repeat(np.arange(graph.particle_count), np.diff(graph.nbr_ptr)), graph.nbr_idx


def edge_strains(graph: ParticleGraph, x: np.ndarray) -> np.ndarray:
    """(F, E) |x_i − x_j| / |x̄_i − x̄_j| − 1 of every graph edge at every frame of (F, N, 3) ``x``:
    the strain ``break_strain`` is compared with."""
    i, j = _edges(graph)
    rest = np.linalg.norm(graph.x[i] - graph.x[j], axis=-1)
    return np.linalg.norm(x[:, i] - x[:, j], axis=-1) / rest - 1.0


def simulate(ball: ParticleGraph, name: str, scale: float, fps: float, frames: int, lift: float,
             substeps: int = 12, spin: bool = True) -> tuple[ParticleGraph, np.ndarray]:
    """``ball`` scaled by ``scale``, made of preset ``name``, its lowest point ``lift`` × its size
    above the ground, thrown sideways with a spin (Froude-scaled: v ∝ √scale, ω ∝ 1/√scale);
    returns the graph and the (frames + 1, N, 3) positions."""
    density = presets.preset_values(name)["density"]
    radii = ball.radii * scale
    g = ParticleGraph(ball.x * scale + [0.0, 0.0, lift * SMALL * scale], ball.q, radii,
                      density * 4.0 / 3.0 * np.pi * radii.prod(axis=1), ball.nbr_ptr, ball.nbr_idx,
                      ball.body, {}, ball.normal)
    settings = SolverSettings(fps=fps, substeps=substeps)
    model = Model.build([g], Material(**presets.material_fields(name)), settings, ground=Ground())
    k = np.sqrt(scale)
    state = State.rest(model, velocity=[[0.2 * k if spin else 0.0, 0.0, 0.0]],
                       angular_velocity=[[0.0, 4.0 / k if spin else 0.0, 0.0]])
    sim = Simulator(model, settings)
    xs = [state.x.copy()]
    for f in range(frames):
        sim.step(state, f)
        xs.append(state.x.copy())
    return g, np.asarray(xs)


@pytest.fixture(scope="module")
def drops(ball, unchecked_launches):
    """Per preset: the 5 cm and the 5 m ball dropped from their own height, the 5 m one at 24
    fps and the 5 cm one at 24·√100 = 240 fps (Froude: frames scaled by √scale), 30 frames."""
    out = {}
    for name in NAMES:
        small = simulate(ball, name, 1.0, BASE_FPS * np.sqrt(SCALE), 30, lift=1.0)
        large = simulate(ball, name, SCALE, BASE_FPS, 30, lift=1.0)
        out[name] = (small, large)
    return out


@pytest.mark.parametrize("name", NAMES)
def test_a_preset_looks_alike_on_a_5_cm_and_a_5_m_object(drops, name):
    """Positions over size at times scaled by √100 agree to 1e-4 of the size: no length or time
    in the preset, and none in the solver (an absolute threshold in metres or seconds would show
    here as a difference of the order of the motion). What differs is round-off: 1e-9 of the
    size, except where it tips a contact decision the other way (the jelly's, at its 33rd frame:
    3e-6, as at scale 2). Both balls fly, land, deform and bounce or settle: the comparison is
    not of two balls at rest."""
    (g_small, x_small), (g_large, x_large) = drops[name]
    worst = float(np.abs(x_small / SMALL - x_large / (SMALL * SCALE)).max())
    assert worst < 1e-4, worst
    fell = (x_large[0, :, 2].mean() - x_large[:, :, 2].mean(axis=1).min()) / (SMALL * SCALE)
    assert fell > 0.9, fell
    strain = np.abs(edge_strains(g_large, x_large)).max()
    assert strain > 1e-3, strain                                        # it deformed on landing
    assert np.allclose(np.abs(edge_strains(g_small, x_small)).max(), strain, rtol=1e-3)


@pytest.fixture(scope="module")
def resting(ball, unchecked_launches):
    """Per preset: the 5 m ball released at rest 0.1 % of its size above the ground, 1.25 s."""
    return {name: simulate(ball, name, SCALE, BASE_FPS, 30, lift=1e-3, spin=False) for name in NAMES}


def _breaks(ball: ParticleGraph, name: str, lift: float, frames: int = 30) -> tuple[int, int]:
    """(breaks, bodies at the end) of the 5 m ball of preset ``name`` released ``lift`` × its
    size above the ground, with the solver's fracture stage."""
    density = presets.preset_values(name)["density"]
    radii = ball.radii * SCALE
    g = ParticleGraph(ball.x * SCALE + [0.0, 0.0, lift * SMALL * SCALE], ball.q, radii,
                      density * 4.0 / 3.0 * np.pi * radii.prod(axis=1), ball.nbr_ptr, ball.nbr_idx,
                      ball.body, {}, ball.normal)
    settings = SolverSettings(fps=BASE_FPS, substeps=12)
    sim = Simulator(Model.build([g], Material(**presets.material_fields(name)), settings,
                                ground=Ground()), settings)
    state = State.rest(sim.model)
    for f in range(frames):
        sim.step(state, f)
    return len(sim.breaks), sim.model.body_count


def test_glass_breaks_on_landing_wood_does_not_and_both_rest_whole(ball, unchecked_launches):
    """Dropped from its own height, glass (brittle) splits into pieces; wood (it breaks only
    when bent hard) lands whole; set on the ground, neither breaks."""
    breaks, bodies = _breaks(ball, "glass", lift=1.0)
    assert breaks >= 1 and bodies >= 2, (breaks, bodies)
    assert _breaks(ball, "wood", lift=1.0) == (0, 1)
    for name in ("glass", "wood"):
        assert _breaks(ball, name, lift=1e-3, frames=24) == (0, 1), name


def test_plastic_presets_flow_on_impact_not_under_their_own_weight(drops, resting):
    """Clay and metal at rest: 95 % of their edges strain less than the yield (the few beyond it
    are the contact layer's); landing from their own height, more strain past it."""
    for name in ("clay", "metal"):
        y = presets.preset_values(name)["plastic_yield"]
        g, x = resting[name]
        rest = np.abs(edge_strains(g, x[-12:]))
        assert np.percentile(rest, 95) < y, (name, np.percentile(rest, 95), y)
        landed = np.abs(edge_strains(*drops[name][1])).max()
        assert landed > y, (name, landed, y)


def test_softer_presets_sag_more(resting):
    """The resting ball's centre sinks (sag plus the contact's give) in stiffness order: jelly
    most; the three stiff presets least, and alike."""
    sag = {}
    for name, (g, x) in resting.items():
        c = x.mean(axis=1)[:, 2]
        sag[name] = float((c[0] - c[-12:].mean()) / (SMALL * SCALE))
    # (glass is rigid: what it sinks is the contacts' give alone, which the others have too)
    order = sorted((n for n in NAMES if n != "glass"), key=lambda n: presets.preset_values(n)["stiffness"])
    assert [sag[n] for n in order] == sorted((sag[n] for n in order), reverse=True), sag
    assert sag["jelly"] > 3 * sag["glass"], sag


# --------------------------------------------------------------------------- the example
def test_presets_example_has_the_seven_side_by_side():
    scene = Scene.load(EXAMPLES / "presets.toml")
    assert [b.name for b in scene.bodies] == list(NAMES)
    for b in scene.bodies:
        assert b.material == Material(**presets.material_fields(b.name))
    lo = np.array([b.world_vertices().min(axis=0) for b in scene.bodies])
    hi = np.array([b.world_vertices().max(axis=0) for b in scene.bodies])
    assert np.all(lo[1:, 0] > hi[:-1, 0]), "the bodies overlap along x"
    assert np.allclose(lo[:, 2], lo[0, 2]), "dropped from the same height"


def test_gallery_picture_of_the_presets(tmp_path, unchecked_launches):
    """``python -m tools.gallery --only presets`` (docs/gallery/presets.png): the seven balls of
    examples/presets.toml land together and none blows up; of those that stay whole, jelly
    deforms most on landing and wood least (metal is as stiff but dents for good); glass breaks,
    so its mesh's shape error is its pieces' parting."""
    from tools import gallery

    result = gallery.render("presets", tmp_path)
    png = Path(result["picture"])
    assert png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    m = result["numbers"]
    assert list(m) == list(NAMES)
    assert all(v["finite"] for v in m.values())
    assert len({v["landing_frame"] for v in m.values()}) == 1, {n: v["landing_frame"] for n, v in m.items()}
    worst = {n: v["max_shape_error"] for n, v in m.items()}
    whole = {n: e for n, e in worst.items() if n != "glass"}
    assert max(whole, key=whole.get) == "jelly", worst
    assert worst["wood"] < min(worst[n] for n in ("rubber", "jelly", "flesh", "clay", "metal")), worst
