"""Bit-identical results for NUMBA_NUM_THREADS = 1 and 2 and for freshly compiled and cached
kernels, and stages that are never compiled."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# the end of every scene script: the final state's hash, the thread count and how many
# kernels numba compiled (cache misses) or loaded from its cache (hits)
HASH = r"""
h = hashlib.sha256()
for a in (state.x, state.v, state.q, state.omega):
    h.update(np.ascontiguousarray(a).tobytes())
import numba
from numba.core.registry import CPUDispatcher
kernels = {{id(f): f for name, mod in list(sys.modules.items()) if name.startswith("opd_core")
           for f in vars(mod).values() if isinstance(f, CPUDispatcher)}}.values()
hits = sum(sum(f.stats.cache_hits.values()) for f in kernels)
misses = sum(sum(f.stats.cache_misses.values()) for f in kernels)
print(json.dumps({{"hash": h.hexdigest(), "threads": numba.get_num_threads(), "cache_hits": hits,
                  "cache_misses": misses}}))
"""

SCENE = r"""
import hashlib, json, sys
sys.path.insert(0, {root!r}); sys.path.insert(0, {tests!r})
import numpy as np
import solver_graphs as G
from opd_core.solver import *
soft = G.jittered(G.box(8, 8, 4, 0.05, (0, 0, 0.05)), seed=1)   # 256 + 64 = 320 particles
rigid = G.box(4, 4, 4, 0.05, (0.1, 0.1, 0.45))
s = SolverSettings(substeps=4)
model = Model.build([soft, rigid], [Material(stiffness=0.2), Material(stiffness=1.0)], s,
                    ground=Ground())
state = State.rest(model, velocity=[[0, 0, 0], [0, 0, -2.0]])
sim = Simulator(model, s)
import opd_core.solver.simulator as S
S.SERIAL_BELOW = 0  # really use every thread, even on this small scene
for f in range(6):
    sim.step(state, f)
""" + HASH


def _run(code, threads, **env_extra):
    env = dict(os.environ, NUMBA_NUM_THREADS=str(threads), **env_extra)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=900)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_bit_identical_for_one_and_two_threads():
    code = SCENE.format(root=str(ROOT), tests=str(ROOT / "tests"))
    one, two = _run(code, 1), _run(code, 2)
    assert one["threads"] == 1 and two["threads"] == 2
    assert one["hash"] == two["hash"]


SLIDE = r"""
import hashlib, json, sys
sys.path.insert(0, {root!r}); sys.path.insert(0, {tests!r})
import numpy as np
import solver_graphs as G
from opd_core.solver import *
# a soft box (jittered ellipsoids) drops onto a board tilted 11.5 deg above the ground
soft = G.jittered(G.box(6, 6, 3, 0.05, (0, 0, 0.3)), seed=2)
c, s = np.cos(0.2), np.sin(0.2)
board = np.array([[-0.6, -0.6, 0], [0.6, -0.6, 0], [0.6, 0.6, 0], [-0.6, 0.6, 0]])
board = board @ np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]).T + [0.1, 0.1, 0.15]
settings = SolverSettings(substeps=6)
model = Model.build([soft], [Material(stiffness=0.3, damping=0.1)], settings, ground=Ground(),
                    colliders=[Collider(board, [[0, 1, 2], [0, 2, 3]])])
state = State.rest(model)
sim = Simulator(model, settings)
for f in range(14):
    sim.step(state, f)
""" + HASH


def test_bit_identical_whether_kernels_were_just_compiled_or_loaded_from_the_cache(tmp_path):
    # A user's first bake compiles the kernels, later ones load them from numba's cache. With
    # fastmath's ``contract`` the two gave different round-off (multiply-adds fused across
    # inlined calls when compiled, ~1e-16 m after a few frames), so a first bake, or a bake
    # resumed from a checkpoint in a new process, differed from a rerun in the last bits (this
    # scene: different hashes after 14 frames).
    code = SLIDE.format(root=str(ROOT), tests=str(ROOT / "tests"))
    cache = str(tmp_path / "numba")
    fresh = _run(code, 2, NUMBA_CACHE_DIR=cache)
    cached = _run(code, 2, NUMBA_CACHE_DIR=cache)
    shared = _run(code, 2)  # the suite's cache, however it was filled
    assert fresh["cache_misses"] > 0  # compiled ...
    assert cached["cache_misses"] == 0 and cached["cache_hits"] > 0  # ... and loaded
    assert fresh["hash"] == cached["hash"] == shared["hash"]


UNUSED = r"""
import json, sys
sys.path.insert(0, {root!r}); sys.path.insert(0, {tests!r})
import solver_graphs as G
from opd_core.solver import *
from opd_core.solver import colliders, contacts, forces, goal_springs, integrate, pair_search, shape_matching, supports
model = Model.build([G.box(2, 2, 2, 0.1)], Material(stiffness=1.0, damping=0.5))
sim = Simulator(model)
state = State.rest(model)
sim.step(state, 0)
kernels = {{"ground_contacts": contacts.ground_contacts, "find_contacts": pair_search.find_contacts,
           "pair_contacts": contacts.pair_contacts, "ground_friction": contacts.ground_friction,
           "gather_goals": shape_matching.gather_goals, "damping_apply": integrate.damping_apply,
           "rigid_apply": shape_matching.rigid_apply, "goal_project": goal_springs.goal_project,
           "goal_damp": goal_springs.goal_damp, "collider_planes": colliders.collider_planes,
           "static_supports": supports.static_supports,
           "apply_force_fields": forces.apply_force_fields, "field_falloff": forces.field_falloff}}
out = {{k: len(f.signatures) for k, f in kernels.items()}}
out["stages"] = sim.stage_names()
print(json.dumps(out))
"""


def test_stages_a_scene_does_not_use_are_not_compiled():
    # a rigid body in free fall: no ground, no contacts, no soft clusters, no damping, no goals,
    # no colliders (moving or still), no supports
    out = _run(UNUSED.format(root=str(ROOT), tests=str(ROOT / "tests")), 2)
    assert out.pop("stages") == ["rigid_fit", "rigid_poses"]
    assert out.pop("rigid_apply") == 1
    assert all(v == 0 for v in out.values()), out
