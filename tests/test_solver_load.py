"""Contacts that hold under load: nothing sinks into the ground at rest, nothing is crushed
through it (issue 16). Particle size = the median largest semi-axis of a body's particles;
penetrations are measured on the final state, from the particles' centres and ellipsoid
supports, and on the skinned mesh the bake writes."""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path

import numpy as np
import pytest

from opd_core.bake import prepare
from opd_core.quaternion import quat_to_matrix_np
from opd_core.scene import scene_from_dict
from opd_core.skinning import skin
from opd_core.solver import Simulator

ROOT = Path(__file__).resolve().parents[1]
MESHES = ROOT / "examples" / "meshes"
GROUND = np.array([[0.0, 0.0, 1.0, 0.0]])
#: Fewer particles than the default where the scene does not need them (the bounds are in
#: particle sizes): the suite's time.
COARSE = {"num_candidate_centers": 500}


def lowest_support(x, q, radii):
    """Lowest point of each ellipsoid (its support along −z), m."""
    r = quat_to_matrix_np(q)
    return x[:, 2] - np.sqrt(np.einsum("nj,nj->n", r[:, 2, :] ** 2, radii**2))


def seated(data):
    """The scene dict with every body that has ``bottom`` moved so its mesh's lowest world
    vertex is at that height."""
    for b in data["body"]:
        if "bottom" in b:
            bottom = b.pop("bottom")
            probe = scene_from_dict({"solver": data["solver"], "body": [dict(b, name="probe")]},
                                    ROOT / "examples" / "probe.toml")
            low = float(probe.bodies[0].world_vertices()[:, 2].min())
            x, y, z = b.get("location", [0.0, 0.0, 0.0])
            b["location"] = [x, y, z - low + bottom]
    return data


class Run:
    """A scene simulated frame by frame, with what the tests measure."""

    def __init__(self, data, watch=lambda run: None, graphs=None):
        self.scene = scene_from_dict(seated(data), ROOT / "examples" / "scene.toml")
        if graphs is not None:  # particles made once, for several settings
            self.scene = dataclasses.replace(self.scene, bodies=tuple(
                dataclasses.replace(b, graph=g) for b, g in zip(self.scene.bodies, graphs)))
        self.prepared = prepare(self.scene)
        self.model = self.prepared.model
        self.sim = Simulator(self.model, self.scene.solver)
        self.state = self.prepared.rest_state()
        self.bodies = self.prepared.scene.bodies
        #: deepest centre below the ground over all frames (m)
        self.deepest_centre = 0.0
        self.watch = watch

    def run(self, frames):
        for f in range(frames):
            self.sim.step(self.state, f)
            self.deepest_centre = max(self.deepest_centre, -float(self.state.x[:, 2].min()))
            self.watch(self)
        return self

    def size(self, k):
        return float(np.median(self.bodies[k].graph.radii.max(axis=1)))

    def support_penetration(self, k):
        """Deepest ellipsoid support of body k below the ground now, in its particle sizes."""
        sl = self.model.object_slice(k)
        low = lowest_support(self.state.x[sl], self.state.q[sl], self.bodies[k].graph.radii)
        return max(0.0, -float(low.min())) / self.size(k)

    def lowest_vertex(self, k):
        """Lowest skinned vertex of body k now (as the bake writes it), in % of its size."""
        sl = self.model.object_slice(k)
        body = self.bodies[k]
        v = skin("lbs", self.prepared.weights[k], self.state.x[sl], self.state.q[sl],
                 floors=GROUND if self.scene.ground is not None else None)
        size = float(np.linalg.norm(np.ptp(body.world_vertices(), axis=0)))
        return 100.0 * float(v[:, 2].min()) / size

    def pair_overlap(self):
        """Deepest overlap between particles of different bodies now, in particle sizes."""
        pairs, x, body = self.sim.work.pairs, self.sim.work.x, self.model.body_s
        worst = 0.0
        for i in range(x.shape[0]):
            for c in range(pairs.count[i]):
                j = pairs.j[i, c]
                if body[i] != body[j]:
                    worst = max(worst, pairs.h[i, c] - pairs.n[i, c] @ (x[i] - x[j]))
        return worst / min(self.size(k) for k in range(len(self.bodies)))


def bunny(**kw):
    return dict(name="bunny", mesh=str(MESHES / "bunny.ply"), rotation=[90, 0, 0], **kw)


def box(name, **kw):
    return dict(name=name, mesh=str(MESHES / "box.obj"), **kw)


# ---------------------------------------------------------------- the table, at rest
def test_rigid_bunny_dropped_at_one_substep_rests_on_the_ground():
    """24 fps, 1 substep: it sinks g h² = 17 mm per substep, more than two particle sizes; the
    rigid contact passes go on until that is pushed out (it rested 3 cm deep)."""
    r = Run({"solver": {"fps": 24, "frames": 48, "substeps": 1}, "ground": {},
             "body": [bunny(location=[0, 0, 1.0], stiffness=1.0)]}).run(47)
    assert r.deepest_centre == 0.0
    assert r.support_penetration(0) <= 0.05
    assert abs(r.lowest_vertex(0)) <= 0.5


def test_resting_soft_bunny_does_not_sink_under_its_own_self_contacts():
    """Stiffness 0.3, 4 substeps, 400 frames: its self contacts pushed its bottom layer into the
    ground after the ground's pass, every substep (it stayed a particle deep)."""
    r = Run({"solver": {"fps": 24, "frames": 400, "substeps": 4}, "ground": {},
             "body": [bunny(bottom=0.0005, stiffness=0.3, generator=COARSE)]}).run(399)
    assert r.deepest_centre == 0.0
    assert r.support_penetration(0) <= 0.05
    assert abs(r.lowest_vertex(0)) <= 0.5


@functools.lru_cache(maxsize=None)
def _rest_sweep_graph():
    """The bunny's particles, generated once for the whole sweep."""
    return Run({"solver": {"fps": 24, "frames": 2}, "ground": {},
                "body": [bunny(bottom=0.0005)]}).bodies[0].graph


@pytest.mark.parametrize("substeps", [1, 4, 16, 64, 256])
@pytest.mark.parametrize("stiffness", [1.0, 0.3])
def test_rest_penetration_at_any_substeps(substeps, stiffness):
    """A bunny set down on the ground and left for half a second: at most 5 % of its particle
    size deep at every substep count, with one and with two iterations."""
    for iterations in (1, 2) if substeps <= 16 else (1,):
        r = Run({"solver": {"fps": 24, "frames": 13, "substeps": substeps, "iterations": iterations},
                 "ground": {}, "body": [bunny(bottom=0.0005, stiffness=stiffness)]},
                graphs=[_rest_sweep_graph()]).run(12)
        assert r.deepest_centre == 0.0, (substeps, iterations)
        assert r.support_penetration(0) <= 0.05, (substeps, iterations, r.support_penetration(0))
        assert abs(r.lowest_vertex(0)) <= 0.5, (substeps, iterations)


def test_bunny_drop_example_ends_on_the_ground():
    """``examples/bunny_drop.toml``: the skinned bunny ended 6.3 mm below the ground."""
    from opd_core.scene import Scene

    scene = Scene.load(ROOT / "examples" / "bunny_drop.toml")
    prepared = prepare(scene)
    sim = Simulator(prepared.model, scene.solver)
    state = prepared.rest_state()
    for f in range(scene.frame_count - 1):
        sim.step(state, f)
    v = skin("lbs", prepared.weights[0], state.x, state.q, floors=GROUND)
    size = float(np.linalg.norm(np.ptp(prepared.scene.bodies[0].world_vertices(), axis=0)))
    assert abs(float(v[:, 2].min())) <= 0.005 * size
    low = lowest_support(state.x, state.q, prepared.scene.bodies[0].graph.radii)
    assert -low.min() <= 0.05 * float(np.median(prepared.scene.bodies[0].graph.radii.max(axis=1)))


# ---------------------------------------------------------------- under load
def _no_centre_below_ground(run):
    assert float(run.state.x[:, 2].min()) >= 0.0, "a particle centre went below the ground"


def test_light_soft_box_under_a_heavy_rigid_one_is_not_crushed_through_the_ground():
    """Density 10 (stiffness 0.2) under density 10000, 8 substeps: 1198 of its 1500 particle
    centres ended below the ground. It is crushed flat now, on the ground."""
    r = Run({"solver": {"fps": 24, "frames": 48, "substeps": 8}, "ground": {},
             "body": [box("soft", bottom=0.001, scale=0.2, stiffness=0.2, density=10.0, generator=COARSE),
                      box("heavy", bottom=0.205, scale=0.2, stiffness=1.0, density=10000.0,
                          generator=COARSE)]},
            watch=_no_centre_below_ground).run(47)
    assert r.support_penetration(0) <= 0.25 and r.support_penetration(1) <= 0.25
    assert r.pair_overlap() <= 0.25
    heavy = r.state.x[r.model.object_slice(1)]
    assert np.abs(r.state.v[r.model.object_slice(1)]).max() < 0.05  # the heavy one came to rest
    assert heavy[:, 2].min() > 0.0


def test_light_rigid_box_under_a_heavy_soft_one_stays_on_the_ground():
    r = Run({"solver": {"fps": 24, "frames": 48, "substeps": 8}, "ground": {},
             "body": [box("light", bottom=0.001, scale=0.2, stiffness=1.0, density=10.0, generator=COARSE),
                      box("heavy", bottom=0.205, scale=0.2, stiffness=0.2, density=10000.0,
                          generator=COARSE)]},
            watch=_no_centre_below_ground).run(47)
    assert r.support_penetration(0) <= 0.25
    assert r.pair_overlap() <= 0.3


def test_a_stack_of_ten_boxes_stands():
    boxes = [box(f"b{k}", bottom=0.001 + 0.102 * k, location=[0.003 * (k % 3), 0.002 * (k % 2), 0],
                 scale=0.1, stiffness=1.0, generator=COARSE) for k in range(10)]
    r = Run({"solver": {"fps": 24, "frames": 72, "substeps": 12}, "ground": {}, "body": boxes},
            watch=_no_centre_below_ground).run(71)
    for k in range(10):
        sl = r.model.object_slice(k)
        centre = r.state.x[sl].mean(axis=0)
        start = r.prepared.scene.bodies[k].graph.x.mean(axis=0)
        assert np.linalg.norm(centre[:2] - start[:2]) < 0.01, k  # nothing slid (a tenth of a box)
        # nothing sank: box k falls the 2 mm gaps below it, and 1 mm onto the ground
        assert start[2] - centre[2] < 0.001 + 0.002 * k + 0.002, k
    assert r.support_penetration(0) <= 0.05
    assert r.pair_overlap() <= 0.25


def test_soft_body_squeezed_under_a_collider_stays_between_it_and_the_ground():
    """A 20 cm soft box slides at 3 m/s under a table whose underside is at 15 cm."""
    lid = 0.15

    def watch(run):
        _no_centre_below_ground(run)
        x = run.state.x
        under = (x[:, 0] > 0.15) & (x[:, 0] < 0.55)
        assert not under.any() or float(x[under, 2].max()) < lid, "a centre went into the table"

    r = Run({"solver": {"fps": 24, "frames": 36, "substeps": 12}, "ground": {},
             "body": [box("jelly", bottom=0.001, location=[-0.15, 0, 0], scale=0.2, stiffness=0.05,
                          velocity=[3.0, 0, 0], generator=COARSE)],
             "collider": [{"name": "table", "mesh": str(MESHES / "box.obj"),
                           "location": [0.35, 0, 0.2], "scale": [0.4, 0.4, 0.1]}]},
            watch=watch).run(35)
    x = r.state.x
    assert ((x[:, 0] > 0.15) & (x[:, 0] < 0.55)).mean() > 0.5  # it did go under
    assert r.support_penetration(0) <= 0.25
