"""The soft step allocates nothing that grows with the model, and nothing stays behind (issue 19).

A child process (tests/step_memory_probe.py, numba's allocation statistics switched on) steps two
touching soft blocks of 2,048 particles each on the ground (ground and pair contacts) 1,000 times and reports the
resident set's growth and numba's runtime allocations against its frees over them, then, traced,
each hook's largest transient allocation and the memory left after 200 more.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).parent


@pytest.fixture(scope="module")
def probe():
    env = dict(os.environ, NUMBA_NRT_STATS="1")
    proc = subprocess.run([sys.executable, str(HERE / "step_memory_probe.py"), "16", "1000"],
                          capture_output=True, text=True, env=env, timeout=600, cwd=HERE.parent)
    assert proc.returncode == 0, proc.stderr[-4000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_the_probe_ran_the_stages_of_soft_bodies_with_ground_and_pair_contacts(probe):
    assert probe["particles"] == 4096
    names = [name.split("(")[0] for name in probe["stages"]]
    assert {"pair_search", "soft_shape_matching", "plane_contacts", "pair_contacts", "damping"} <= set(names)


def test_no_hook_of_the_step_allocates_an_array_of_the_particles(probe):
    """One float64 per particle is 32 KiB here; every hook's transient allocations (launch
    arguments, per-body arrays of one body) stay far below that."""
    too_big = {k: v for k, v in probe["hook_peaks"].items() if v >= probe["array_bytes"] / 4}
    assert not too_big, f"hooks allocating O(particles) per step: {too_big}"
    assert len(probe["hook_peaks"]) >= 8  # every hook was watched


def test_a_thousand_steps_leave_nothing_behind(probe):
    assert probe["growth"] < 16 * 1024, probe["growth"]
    assert probe["nrt"]["alloc"] == probe["nrt"]["free"], probe["nrt"]
    assert probe["rss_growth"] < 1024 * 1024, probe["rss_growth"]
