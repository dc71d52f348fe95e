"""Rewrite the tables that quote the example scenes' quality reports (README.md, docs/accuracy.md).

    python -m tools.report_tables docs/reports README.md docs/accuracy.md

Each table sits between ``<!-- report-table:NAME -->`` and ``<!-- /report-table:NAME -->`` and
is made from ``docs/reports/<scene>/report.json`` (and the log's last line, for the report's
own time); the prose around the tables is left alone. ``scripts/regenerate_reports.sh`` runs
this after the reports.
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path
from typing import Any, Callable

#: The example scenes, in the order the tables list them.
SCENES = ("ramp", "bunny_drop", "soft_on_rigid", "duck", "stack")


def _g(x: float) -> str:
    """Three significant digits, trailing zeros kept (11.0, 5.32, 225)."""
    return f"{x:#.3g}".rstrip(".") if x == x and abs(x) != float("inf") else "∞"


def _load(reports: Path, name: str) -> dict[str, Any]:
    doc = json.loads((reports / name / "report.json").read_text())
    log = (reports / f"{name}.log").read_text().strip().splitlines()
    match = re.search(r" in ([0-9.]+) s$", log[-1]) if log else None
    doc["report_seconds"] = float(match.group(1)) if match else float("nan")
    return doc


def _grid_errors(doc: dict[str, Any], iterations: int, substeps: tuple[int, ...]) -> str:
    rows = {r["substeps"]: r["rms_worst_pct"] for r in doc["runs"]
            if r["phase"] == "grid" and r["iterations"] == iterations}
    return " / ".join(_g(rows[s]) if s in rows else "–" for s in substeps)


def _reference(doc: dict[str, Any], digits: int = 3) -> str:
    ref = doc["reference"]
    return f"{ref['substeps']} × {ref['iterations']} ({ref['own_error_rms_worst_pct']:.{digits}g} %)"


def _setting(r: dict[str, Any]) -> str:
    return f"{r['substeps']} × {r['iterations']}"


def _outcome(doc: dict[str, Any]) -> str:
    rec = doc["recommendation"]
    if rec:
        return f"**{_setting(rec)}**: {_g(rec['rms_worst_pct'])} % in {_g(rec['seconds_per_frame'])} s"
    c = doc["conclusion"]
    if c["kind"] == "not_converged":
        return "none (reference not converged)"
    close = c.get("closest")
    return (f"none within the cap; closest {_setting(close)}: {_g(close['rms_worst_pct'])} % in "
            f"{_g(close['seconds_per_frame'])} s" if close else "none within the cap")


def readme_table(docs: dict[str, dict[str, Any]]) -> str:
    lines = ["| scene | stiffest ω₀ | at 1 / 4 / 16 substeps (1 iteration; 2 iterations) | "
             "reference (own error) | recommended for 1 %: error, time per frame |",
             "|---|---|---|---|---|"]
    for name, doc in docs.items():
        lines.append(f"| `{name}` | {doc['reference']['max_spring_omega']:.0f} rad/s | "
                     f"{_grid_errors(doc, 1, (1, 4, 16))} % ({_grid_errors(doc, 2, (1, 4, 16))} %) | "
                     f"{_reference(doc, 2)} | {_outcome(doc)} |")
    return "\n".join(lines)


def sweep_table(docs: dict[str, dict[str, Any]]) -> str:
    subs = (1, 2, 4, 8, 16)
    lines = ["| scene | stiffest ω₀ | 1 iteration | 2 iterations | reference (own error) | observed order |",
             "|---|---|---|---|---|---|"]
    for name, doc in docs.items():
        lines.append(f"| `{name}` | {doc['reference']['max_spring_omega']:.0f} rad/s | "
                     f"{_grid_errors(doc, 1, subs)} | {_grid_errors(doc, 2, subs)} | {_reference(doc)} | "
                     f"{doc['summary']['observed_order_in_substeps']:.2f} |")
    return "\n".join(lines)


def extension_table(docs: dict[str, dict[str, Any]]) -> str:
    lines = ["| scene | runs after the sweep, in order (worst-frame RMS %) | recommended: error, time per frame "
             "| report time |",
             "|---|---|---|---|"]
    for name, doc in docs.items():
        ext = [r for r in doc["runs"] if r["phase"] == "extension"]
        runs = ", ".join(f"{_setting(r)}: {_g(r['rms_worst_pct'])}" for r in ext) or "none needed"
        lines.append(f"| `{name}` | {runs} | {_outcome(doc)} | {doc['report_seconds']:.0f} s |")
    return "\n".join(lines)


TABLES: dict[str, Callable[[dict[str, dict[str, Any]]], str]] = {
    "readme": readme_table, "sweep": sweep_table, "extension": extension_table,
}


def rewrite(text: str, docs: dict[str, dict[str, Any]]) -> str:
    """``text`` with every marked table made again from ``docs``."""
    def table(match: re.Match[str]) -> str:
        name = match.group(1)
        if name not in TABLES:
            raise SystemExit(f"unknown table {name!r}; known: {', '.join(TABLES)}")
        return f"<!-- report-table:{name} -->\n{TABLES[name](docs)}\n<!-- /report-table:{name} -->"

    return re.sub(r"<!-- report-table:(\w+) -->\n.*?<!-- /report-table:\1 -->", table, text, flags=re.S)


def main(argv: list[str]) -> int:
    if len(argv) < 2:
        print(__doc__.strip().splitlines()[2].strip(), file=sys.stderr)
        return 2
    reports = Path(argv[0])
    docs = {name: _load(reports, name) for name in SCENES}
    for path in map(Path, argv[1:]):
        old = path.read_text()
        new = rewrite(old, docs)
        if "<!-- report-table:" not in old:
            raise SystemExit(f"{path}: no <!-- report-table:NAME --> marker; add one where the table goes")
        path.write_text(new)
        print(f"{path}: {'tables rewritten' if new != old else 'unchanged'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
