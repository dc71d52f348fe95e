"""tools.report_tables: the README and accuracy tables are made from the reports' JSON."""

from __future__ import annotations

import json

import pytest

from tools import report_tables


def _doc(recommended: bool):
    runs = [{"phase": "grid", "substeps": s, "iterations": i, "rms_worst_pct": 40.0 / s / i,
             "seconds_per_frame": 0.001 * s * i} for s in (1, 2, 4, 8, 16) for i in (1, 2)]
    runs += [{"phase": "extension", "substeps": 32, "iterations": 2, "rms_worst_pct": 0.625,
              "seconds_per_frame": 0.064}]
    rec = {"substeps": 32, "iterations": 2, "rms_worst_pct": 0.625, "seconds_per_frame": 0.064}
    return {
        "runs": runs,
        "reference": {"substeps": 256, "iterations": 2, "own_error_rms_worst_pct": 0.0437,
                      "max_spring_omega": 436.2},
        "summary": {"observed_order_in_substeps": 1.0},
        "recommendation": rec if recommended else None,
        "conclusion": {"kind": "recommended" if recommended else "none_within_cap",
                       "closest": None if recommended else rec},
    }


@pytest.fixture
def reports(tmp_path):
    for k, name in enumerate(report_tables.SCENES):
        (tmp_path / name).mkdir()
        (tmp_path / name / "report.json").write_text(json.dumps(_doc(recommended=k != 1)))
        (tmp_path / f"{name}.log").write_text(f"...\nwrote a, b, c in {100 + k}.0 s\n")
    return tmp_path


def test_marked_tables_are_rewritten_and_the_rest_is_kept(reports, tmp_path):
    page = tmp_path / "page.md"
    page.write_text("intro 16 substeps\n<!-- report-table:readme -->\nold table\n<!-- /report-table:readme -->\n"
                    "middle\n<!-- report-table:extension -->\n<!-- /report-table:extension -->\nend\n")
    assert report_tables.main([str(reports), str(page)]) == 0
    text = page.read_text()
    assert text.startswith("intro 16 substeps\n<!-- report-table:readme -->\n| scene |")
    assert "old table" not in text and "\nmiddle\n" in text and text.endswith("end\n")
    lines = text.splitlines()
    ramp = next(line for line in lines if line.startswith("| `ramp` |") and "rad/s" in line)
    # errors at 1 / 4 / 16 substeps, 1 iteration then 2, three significant digits
    assert "| 436 rad/s | 40.0 / 10.0 / 2.50 % (20.0 / 5.00 / 1.25 %) | 256 × 2 (0.044 %) |" in ramp
    assert ramp.endswith("| **32 × 2**: 0.625 % in 0.0640 s |")
    bunny = [line for line in lines if line.startswith("| `bunny_drop` |")]
    assert all("none within the cap; closest 32 × 2: 0.625 % in 0.0640 s" in line for line in bunny)
    ext = next(line for line in lines if line.startswith("| `ramp` |") and "32 × 2: 0.625" in line
               and "rad/s" not in line)
    assert ext.endswith("| 100 s |")
    # rewriting again changes nothing
    before = page.read_text()
    report_tables.main([str(reports), str(page)])
    assert page.read_text() == before


def test_a_page_without_markers_is_an_error(reports, tmp_path):
    page = tmp_path / "page.md"
    page.write_text("no tables here\n")
    with pytest.raises(SystemExit, match="no <!-- report-table:NAME --> marker"):
        report_tables.main([str(reports), str(page)])
