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


def test_the_report_says_what_each_stage_costs_per_frame(small_report):
    """report.json's stage_costs: the stages the scene runs (and only those), at the
    recommended setting, each a non-negative share of the solver's time per frame."""
    out, result = small_report
    doc = json.loads((out / "report.json").read_text())
    costs = doc["stage_costs"]
    assert costs == result.stage_costs
    assert costs["setting"] == (result.recommendation or result.conclusion["closest"])["label"]
    names = list(costs["seconds_per_frame"])
    assert names[0] == "prediction" and names[-1] == "velocity_update"
    assert "soft_shape_matching" in names and "plane_contacts(ground, friction)" in names
    assert not any(n.startswith(("rigid", "goals", "pins")) for n in names)
    assert costs["frames"] == 7  # frames after the first (the rest pose), all done
    shares = np.array(list(costs["seconds_per_frame"].values()))
    assert np.all(shares >= 0.0) and shares.sum() <= costs["total_seconds_per_frame"] * 1.01
    assert shares.sum() > 0.5 * costs["total_seconds_per_frame"]  # the stages are where time goes


def test_timed_stages_give_the_same_bits_as_untimed():
    """Timing the stages (the report's cost run) changes nothing in the simulation."""
    from opd_core.bake import prepare
    from opd_core.solver import Simulator

    prepared = prepare(_small_scene().with_overrides(frames=4))
    runs = []
    for timed in (False, True):
        sim = Simulator(prepared.model, prepared.scene.solver)
        if timed:
            seconds = sim.time_stages()
        state = prepared.rest_state()
        for frame in range(1, 4):
            sim.step(state, frame)
        runs.append(state.x.copy())
    assert np.array_equal(runs[0], runs[1])
    assert set(seconds) == {"prediction", "velocity_update", *(st.name for st in sim.stages)}
    assert all(v > 0.0 for v in seconds.values())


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
    # it still ends in a conclusion: why there is none, and the tolerance it could judge
    assert result.conclusion["kind"] == "not_converged"
    assert format_table(result).splitlines()[-1] == result.conclusion["text"]
    assert result.conclusion["text"].startswith("no recommendation: the reference has not converged")
    assert not [r for r in result.rows if r["phase"] == "extension"]  # (errors it cannot judge)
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


# ----------------------------------------------------------------------------- the extension
def test_time_model_recovers_a_linear_cost():
    from opd_core.report.extend import TimeModel

    sts = [SolverSetting(s, i) for s in (1, 2, 4, 8) for i in (1, 2)]
    true = TimeModel(0.002, 3e-4, 1e-4)
    model = TimeModel.fit(sts, [true.predict(st) for st in sts])
    for a, b in ((model.overhead, true.overhead), (model.per_substep, true.per_substep),
                 (model.per_iteration, true.per_iteration)):
        assert a == pytest.approx(b, rel=1e-6)
    assert model.predict(SolverSetting(64, 4)) == pytest.approx(true.predict(SolverSetting(64, 4)))
    # too few runs: time in proportion to the cost
    few = TimeModel.fit(sts[:2], [0.1, 0.2])
    assert few.predict(SolverSetting(4, 2)) == pytest.approx(0.8)


def test_next_round_doubles_the_substeps_and_tries_iterations_where_cheaper():
    from opd_core.report.extend import MAX_EXTENSION_ITERATIONS, TimeModel, next_round
    from opd_core.report.grid import MAX_REFERENCE_SUBSTEPS

    model = TimeModel(0.0, 1e-3, 1e-4)  # an iteration costs a tenth of a substep's own work
    f = SolverSetting(16, 2)
    r = next_round(f, set(), model, 1.0)
    assert r.settings == (SolverSetting(32, 2), SolverSetting(16, 4)) and r.stopped is None
    # iterations that cost more than substeps are not tried beside them
    r = next_round(f, set(), TimeModel(0.0, 0.0, 1e-3), 1.0)
    assert r.settings == (SolverSetting(32, 2),)
    # doubling the substeps would exceed the cap: only more iterations, if they fit
    cap = model.predict(SolverSetting(16, 4)) * 1.01
    r = next_round(f, set(), model, cap)
    assert r.settings == (SolverSetting(16, 4),)
    # nothing fits: the reason names the cap
    r = next_round(f, set(), model, model.predict(f))
    assert r.settings == () and "above the cap" in r.stopped
    # a setting the reference could not judge (it must be twice as fine) is never proposed
    r = next_round(SolverSetting(MAX_REFERENCE_SUBSTEPS // 2, 1), set(), model, 1e9)
    assert r.settings == (SolverSetting(MAX_REFERENCE_SUBSTEPS // 2, 2),)
    assert "reference finer than" in next_round(SolverSetting(MAX_REFERENCE_SUBSTEPS // 2, MAX_EXTENSION_ITERATIONS),
                                                set(), model, 1e9).stopped
    # measured settings are not run again
    r = next_round(f, {SolverSetting(32, 2)}, model, 1.0)
    assert r.settings == (SolverSetting(16, 4),)


def _report(tmp_path, progress=None, **kw):
    from opd_core.report import ReportSettings, run_report

    settings = ReportSettings(**{"frames": 4, "repeats": 1, "workers": 2, **kw})
    return run_report(_small_scene(), tmp_path, settings, progress=progress)


def test_the_sweep_goes_on_until_a_setting_is_within_the_tolerance(tmp_path):
    from opd_core.report import format_table

    said = []
    result = _report(tmp_path, said.append, max_substeps=2, max_iterations=1, tolerance_pct=1.5)
    rows = result.rows
    grid = [r for r in rows if r["phase"] == "grid"]
    ext = [r for r in rows if r["phase"] == "extension"]
    assert [r["label"] for r in grid] == ["1s×1i", "2s×1i"] and ext
    assert all(r["rms_worst_pct"] > 1.5 for r in grid)
    # it went on exactly until a run was within the tolerance: every round before the last had none
    rec = result.recommendation
    assert rec is not None and rec["phase"] == "extension" and rec["rms_worst_pct"] <= 1.5
    assert rec["seconds_per_frame"] == pytest.approx(rec["seconds"] / 4)
    last_round = [r for r in ext if r["substeps"] == max(e["substeps"] for e in ext)]
    assert any(r["within_tolerance"] for r in last_round)
    assert not any(r["within_tolerance"] for r in rows if r not in last_round and r["substeps"] < rec["substeps"] // 2)
    # the cheapest within the tolerance (cost first, then time)
    ok = [r for r in rows if r["within_tolerance"] and r["within_cap"]]
    assert (rec["label"]) == min(ok, key=lambda r: (r["cost"], r["seconds"]))["label"]
    # doubling the substeps first: every extension run doubles the substeps or the iterations
    seen = {(r["substeps"], r["iterations"]) for r in rows}
    for r in ext:
        assert (r["substeps"] // 2, r["iterations"]) in seen or (r["substeps"], r["iterations"] // 2) in seen
    assert max(r["substeps"] for r in ext) > 2
    # one reference judged them all, at least twice as fine as the finest
    assert result.reference["substeps"] >= 2 * max(r["substeps"] for r in rows)
    assert result.reference["converged"]
    # the outputs show the extension and the recommendation with its time per frame
    doc = json.loads((tmp_path / "report.json").read_text())
    assert doc["recommendation"]["label"] == rec["label"] and doc["conclusion"]["kind"] == "recommended"
    assert [r["phase"] for r in doc["runs"]] == [r["phase"] for r in rows]
    csv_rows = list(csv.DictReader((tmp_path / "report.csv").open()))
    assert {r["phase"] for r in csv_rows} == {"grid", "extension"}
    assert [r["label"] for r in csv_rows if r["recommended"] == "True"] == [rec["label"]]
    assert float(next(r for r in csv_rows if r["label"] == rec["label"])["seconds_per_frame"]) == \
        pytest.approx(rec["seconds_per_frame"])
    table = format_table(result)
    last = table.splitlines()[-1]
    assert last.startswith("recommended: ") and "s per frame" in last and result.conclusion["text"] == last
    assert f"{rec['label']:>10} extension" in table and "<- recommended" in table
    assert any(m.startswith("extending: ") for m in said) and said[-1] == last
    assert (tmp_path / "report.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_no_setting_within_the_cap_names_the_closest(tmp_path):
    from opd_core.report import format_table

    # a cap below what the second grid run took: the sweep cannot go on
    result = _report(tmp_path, max_substeps=2, max_iterations=1, tolerance_pct=1.5,
                     max_seconds_per_frame=1e-6)
    assert result.recommendation is None
    assert not [r for r in result.rows if r["phase"] == "extension"]
    c = result.conclusion
    assert c["kind"] == "none_within_cap" and c["closest"] is None
    assert c["text"].startswith("no setting within the cap of 1e-06 s per frame reaches the tolerance of 1.5 %")
    assert "no run within the cap" in c["text"] and "above the cap" in c["text"]
    assert format_table(result).splitlines()[-1] == c["text"]


def test_the_conclusion_always_names_a_setting_or_the_closest():
    from opd_core.report.run import ReportSettings, _conclusion

    class Ref:
        converged, error_pct = True, 0.01

    def row(label, spf, err, finite=True):
        s, i = (int(x) for x in label.replace("i", "").split("s×"))
        return {"label": label, "substeps": s, "iterations": i, "seconds": 10 * spf,
                "seconds_per_frame": spf, "rms_worst_pct": err, "cost": s * i, "finite": finite,
                "phase": "grid", "within_tolerance": finite and err <= 1.0, "within_cap": spf <= 0.5}

    rows = [row("1s×1i", 0.01, 30.0), row("2s×1i", 0.1, 8.0), row("4s×1i", 0.3, 3.0),
            row("8s×1i", 0.9, 0.8), row("16s×1i", 0.2, float("inf"), finite=False)]
    settings = ReportSettings(tolerance_pct=1.0, max_seconds_per_frame=0.5)
    c = _conclusion(rows, None, Ref(), settings, "32s×1i would take about 1.8 s per frame, above the cap")
    assert c["kind"] == "none_within_cap"
    assert c["text"].startswith("no setting within the cap of 0.5 s per frame reaches the tolerance of 1 %")
    # the closest within the cap (the unfinished run does not count), and the one above it
    assert c["closest"]["label"] == "4s×1i" and "closest was 4s×1i, 3 % in 0.3 s per frame" in c["text"]
    assert c["over_cap"]["label"] == "8s×1i" and "8s×1i reaches it in 0.9 s per frame, above the cap" in c["text"]
    # without one above the cap, why the sweep stopped
    c = _conclusion(rows[:3], None, Ref(), settings, "32s×1i would take about 1.8 s per frame, above the cap")
    assert c["over_cap"] is None and c["text"].endswith("(the sweep stopped: 32s×1i would take about "
                                                         "1.8 s per frame, above the cap)")
    rec = {k: rows[3][k] for k in ("label", "substeps", "iterations", "seconds", "seconds_per_frame",
                                   "rms_worst_pct", "phase")}
    c = _conclusion(rows, rec, Ref(), ReportSettings(tolerance_pct=1.0, max_seconds_per_frame=1.0), None)
    assert c["kind"] == "recommended"
    assert c["text"] == ("recommended: 8 substeps × 1 iteration, 0.8 % in 0.9 s per frame "
                         "(tolerance 1 %, cap 1 s per frame)")


def test_a_finer_reference_measures_every_run_again(tmp_path, monkeypatch):
    import opd_core.report.run as run

    # A reference just twice as fine as the grid, taken as converged whatever its own error
    # (at first order a reference converged by the report's own rule is fine enough for any
    # run the extension needs): the extension must refine it before each finer run.
    monkeypatch.setattr(run, "REFERENCE_OWN_ERROR_FRACTION", 100.0)
    monkeypatch.setattr(run, "reference_settings", lambda *a, **k: (SolverSetting(2, 1), SolverSetting(4, 1)))
    said = []
    result = _report(tmp_path / "a", said.append, max_substeps=1, max_iterations=1, tolerance_pct=1.5)
    first_extension = next(k for k, m in enumerate(said) if m.startswith("extending"))
    assert sum(m.startswith("refining") for m in said) >= 2
    assert any(m.startswith("refining") for m in said[first_extension:])
    assert any("measured again" in m for m in said)
    finest = max(r["substeps"] for r in result.rows)
    assert result.reference["substeps"] >= 2 * finest >= 8
    assert result.recommendation is not None
    # the same errors as a report that used that reference from the start (runs are bit-identical)
    final = (SolverSetting(result.reference["substeps"], 1), SolverSetting(2 * result.reference["substeps"], 1))
    monkeypatch.setattr(run, "reference_settings", lambda *a, **k: final)
    direct = _report(tmp_path / "b", max_substeps=1, max_iterations=1, tolerance_pct=1.5)
    by_label = {r["label"]: r for r in direct.rows}
    assert set(by_label) <= {r["label"] for r in result.rows}
    for r in result.rows:
        if r["label"] in by_label:
            assert r["rms_worst_pct"] == by_label[r["label"]]["rms_worst_pct"], r["label"]
            assert r["max_last_pct"] == by_label[r["label"]]["max_last_pct"], r["label"]


def test_cli_report_refuses_a_bad_cap(tmp_path):
    scene = tmp_path / "s.toml"
    scene.write_text('[solver]\nfps = 24\nframes = 3\n[[body]]\nname = "b"\nmesh = "%s"\n'
                     % (ROOT / "tests" / "data" / "bunny.ply").as_posix())
    bad = subprocess.run([sys.executable, "-m", "opd_core", "report", str(scene), "-o", str(tmp_path / "o"),
                          "--max-seconds-per-frame", "0"], capture_output=True, text=True)
    assert bad.returncode == 2 and "Traceback" not in bad.stderr
    assert bad.stderr.startswith("error: --max-seconds-per-frame = 0.0 must be > 0")
    assert not (tmp_path / "o").exists()


def test_report_settings_check_the_cap():
    from opd_core.errors import InputError
    from opd_core.report import ReportSettings
    from opd_core import defaults

    assert ReportSettings().max_seconds_per_frame == defaults.REPORT_MAX_SECONDS_PER_FRAME
    for bad in (0.0, -1.0, float("nan"), float("inf"), "slow"):
        with pytest.raises(InputError, match="max_seconds_per_frame"):
            ReportSettings(max_seconds_per_frame=bad)
