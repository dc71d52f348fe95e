"""The error-against-run-time report: sweep grid, metrics, outputs, convergence, Dask path."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest

from opd_core.report.grid import (
    SolverSetting,
    equal_cost_groups,
    powers_of_two,
    reference_settings,
    sweep_settings,
)
from opd_core.report.metrics import VertexErrorAccumulator, observed_order, pareto_front
from opd_core.report.raster import encode_png

ROOT = Path(__file__).resolve().parents[1]


# ----------------------------------------------------------------------------- pure parts
def test_grid_holds_the_equal_cost_diagonals():
    grid = sweep_settings(8, 4)
    assert len(grid) == 4 * 3
    assert powers_of_two(8) == [1, 2, 4, 8] and powers_of_two(5) == [1, 2, 4]
    groups = equal_cost_groups(grid)
    # n substeps × 1 iteration against 1 substep × n iterations, for n = 2 and 4
    assert SolverSetting(2, 1) in groups[2] and SolverSetting(1, 2) in groups[2]
    assert {SolverSetting(4, 1), SolverSetting(2, 2), SolverSetting(1, 4)} <= set(groups[4])
    costs = [s.cost_per_frame for s in grid]
    assert costs == sorted(costs)
    ref, check = reference_settings(grid)
    assert ref.substeps > 8 and check.substeps == 2 * ref.substeps and ref.iterations == 4
    # a stiff soft material pushes the reference finer: ω₀·h ≤ 0.1 at 24 fps
    stiff, _ = reference_settings(grid, fps=24.0, max_spring_omega=419.0)
    assert stiff.substeps == 256 and 419.0 / (24.0 * stiff.substeps) <= 0.1
    capped, _ = reference_settings(grid, fps=24.0, max_spring_omega=1e9)
    assert capped.substeps == 2048


def test_pareto_front_matches_brute_force():
    rng = np.random.default_rng(3)
    for _ in range(50):
        t = rng.random(12)
        e = rng.random(12)
        e[rng.integers(12)] = np.nan
        front = set(pareto_front(t, e).tolist())
        for k in range(12):
            dominated = any(
                (t[j] <= t[k] and e[j] <= e[k]) and (t[j] < t[k] or e[j] < e[k])
                for j in range(12) if np.isfinite(e[j])
            )
            assert (k in front) == (np.isfinite(e[k]) and not dominated)


def test_vertex_error_is_relative_to_the_bounding_box():
    ref = np.zeros((10, 3))
    for scale in (1e-3, 1.0, 1e3):
        acc = VertexErrorAccumulator(diagonal=2.0 * scale)
        pos = ref.copy()
        pos[0, 0] = 0.2 * scale  # one vertex off by 10 % of the diagonal
        acc.add(pos, ref)
        assert acc.last_max == pytest.approx(10.0)
        assert acc.last_rms == pytest.approx(10.0 / np.sqrt(10))
    acc.add(np.full_like(ref, np.nan), ref)
    assert acc.worst_rms == np.inf


def test_observed_order_of_a_first_order_sequence():
    s = np.array([1, 2, 4, 8])
    assert observed_order(s, 3.0 / s) == pytest.approx(1.0)
    assert observed_order(s, 3.0 / s**2) == pytest.approx(2.0)
    assert np.isnan(observed_order(s[:1], s[:1] * 1.0))


def _decode_png(data: bytes) -> np.ndarray:
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos, idat, shape = 8, b"", None
    while pos < len(data):
        n = int.from_bytes(data[pos : pos + 4], "big")
        tag = data[pos + 4 : pos + 8]
        body = data[pos + 8 : pos + 8 + n]
        assert zlib.crc32(tag + body) == int.from_bytes(data[pos + 8 + n : pos + 12 + n], "big")
        if tag == b"IHDR":
            shape = (int.from_bytes(body[4:8], "big"), int.from_bytes(body[0:4], "big"))
        elif tag == b"IDAT":
            idat += body
        pos += 12 + n
    raw = np.frombuffer(zlib.decompress(idat), np.uint8).reshape(shape[0], 1 + shape[1] * 3)
    assert np.all(raw[:, 0] == 0)
    return raw[:, 1:].reshape(shape[0], shape[1], 3)


def test_png_encoder_round_trips():
    img = (np.arange(5 * 7 * 3) % 256).astype(np.uint8).reshape(5, 7, 3)
    assert np.array_equal(_decode_png(encode_png(img)), img)


def test_raster_fallback_draws_the_front(tmp_path):
    from opd_core.report.raster import write_plot_png

    t = np.array([0.1, 0.2, 0.4, 0.8])
    e = np.array([10.0, 4.0, 5.0, 1.0])
    path = write_plot_png(tmp_path / "p.png", t, e, ["1s", "2s", "4s", "8s"], [0, 1, 3], "demo", 2.0, 0.1)
    img = _decode_png(path.read_bytes())
    red = np.all(img == [214, 39, 40], axis=-1)
    green = np.all(img == [44, 160, 44], axis=-1)
    assert red.sum() > 100 and green.sum() > 100


# ----------------------------------------------------------------------------- a real sweep
def _small_scene(scale: float = 1.0):
    from opd_core.generator import GeneratorSettings
    from opd_core.scene import BodySpec, Scene
    from opd_core.solver import Ground, Material, SolverSettings

    import trimesh

    box = trimesh.creation.box((0.2 * scale, 0.1 * scale, 0.1 * scale))
    mw = np.eye(4)
    mw[2, 3] = 0.12 * scale
    body = BodySpec(
        "box", box.vertices, box.faces, mw, velocity=(0.5 * scale, 0.0, 0.0),
        material=Material(stiffness=0.2),
        generator=GeneratorSettings(num_candidate_centers=60, seed=1),
    )
    return Scene(solver=SolverSettings(fps=24.0, gravity=(0.0, 0.0, -9.81 * scale)), bodies=(body,),
                 ground=Ground(height=0.0), frame_start=1, frame_end=8)


@pytest.fixture(scope="module")
def small_report(tmp_path_factory):
    from opd_core.report import ReportSettings, run_report

    out = tmp_path_factory.mktemp("report")
    settings = ReportSettings(max_substeps=8, max_iterations=2, repeats=1, workers=2, tolerance_pct=10.0)
    return out, run_report(_small_scene(), out, settings)


def test_report_files(small_report):
    out, result = small_report
    doc = json.loads((out / "report.json").read_text())
    assert len(doc["runs"]) == 4 * 2
    ref = doc["reference"]
    assert ref["substeps"] >= 32 and ref["check_label"] == f"{2 * ref['substeps']}s×2i"
    assert ref["max_spring_omega"] > 0 and ref["omega_h"] <= 0.1  # resolves the stiffest spring
    rows = list(csv.DictReader((out / "report.csv").open()))
    assert [r["label"] for r in rows] == [r["label"] for r in doc["runs"]]
    assert (out / "report.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(out.glob("*.tmp*"))
    for r in doc["runs"]:
        assert r["finite"] and r["seconds"] > 0
        assert r["cost"] == doc["summary"]["particles"] * r["substeps"] * r["iterations"] * 8


def test_errors_fall_as_substeps_get_finer(small_report):
    _, result = small_report
    assert result.converged, result.reference
    for iters in (1, 2):
        errs = [r["rms_worst_pct"] for r in result.rows if r["iterations"] == iters]
        subs = [r["substeps"] for r in result.rows if r["iterations"] == iters]
        assert subs == sorted(subs)
        assert all(a > b for a, b in zip(errs, errs[1:])), (iters, errs)
        # the reference must resolve the finest tested error
        assert errs[-1] > 2 * result.reference["own_error_rms_worst_pct"]
    assert result.summary["observed_order_in_substeps"] > 0.5


def test_recommendation_is_cheapest_within_tolerance(small_report):
    _, result = small_report
    ok = [r for r in result.rows if r["rms_worst_pct"] <= result.summary["tolerance_pct"]]
    if not ok:
        assert result.recommendation is None
        return
    cheapest = min(r["cost"] for r in ok)
    assert result.recommendation["rms_worst_pct"] <= result.summary["tolerance_pct"]
    rec = next(r for r in result.rows if r["label"] == result.recommendation["label"])
    assert rec["cost"] == cheapest


def test_unconverged_reference_is_reported(tmp_path):
    from opd_core.report import ReportSettings, format_table, run_report

    # A tolerance far below what the reference can resolve: the report must say so and
    # recommend nothing, instead of ranking meaningless errors.
    settings = ReportSettings(frames=4, max_substeps=1, max_iterations=1, repeats=1, workers=1,
                              tolerance_pct=1e-9)
    said = []
    result = run_report(_small_scene(), tmp_path, settings, progress=said.append)
    assert not result.converged and result.recommendation is None
    assert "NOT converged" in format_table(result)
    # it made the reference finer REFERENCE_REFINEMENTS times before it gave up: each time
    # the check became the reference and a run twice as fine its check
    from opd_core.report.run import REFERENCE_REFINEMENTS

    first = int(said[0].split()[1].split("s")[0])  # "reference 64s×1i and check ..."
    assert result.reference["substeps"] == first * 2**REFERENCE_REFINEMENTS
    assert sum(m.startswith("refining") for m in said) == REFERENCE_REFINEMENTS
    assert result.reference["check_label"] == f"{2 * result.reference['substeps']}s×1i"


def test_dask_cluster_gives_the_same_errors(small_report, tmp_path):
    from distributed import LocalCluster

    from opd_core.report import ReportSettings, run_report

    _, local = small_report
    with LocalCluster(n_workers=2, threads_per_worker=1, host="127.0.0.1", dashboard_address=None,
                      processes=True) as cluster:
        settings = ReportSettings(max_substeps=8, max_iterations=2, repeats=1, tolerance_pct=10.0,
                                  scheduler=cluster.scheduler_address)
        remote = run_report(_small_scene(), tmp_path, settings)
    for a, b in zip(local.rows, remote.rows):
        assert a["label"] == b["label"]
        assert a["rms_worst_pct"] == b["rms_worst_pct"]  # bit-identical runs, wherever they ran


def test_cli_report_and_bad_tolerance(tmp_path):
    scene = tmp_path / "s.toml"
    scene.write_text('[solver]\nfps = 24\nframes = 3\n[[body]]\nname = "b"\nmesh = "%s"\n'
                     % (ROOT / "tests" / "data" / "bunny.ply").as_posix())
    bad = subprocess.run([sys.executable, "-m", "opd_core", "report", str(scene), "-o", str(tmp_path / "o"),
                          "--tolerance", "-1"], capture_output=True, text=True)
    assert bad.returncode == 2
    assert bad.stderr.startswith("error: ") and "--tolerance" in bad.stderr and "Traceback" not in bad.stderr
    assert not (tmp_path / "o").exists()
