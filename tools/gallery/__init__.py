"""The seed's experiments as a gallery: bake each scene of ``examples/seed/`` (and the material
presets' ``examples/presets.toml``) and draw it.

Run from the repository root (``tools/`` is not installed and not shipped)::

    python -m tools.gallery -o out/gallery [--only NAME ...] [--pictures DIR]

:mod:`.scenes` names the scene files and the variants the seed compared and bakes them with
:func:`opd_core.bake.bake`; :mod:`.measure` turns the runs into the numbers
``examples/seed/README.md`` quotes and ``tests/test_gallery.py`` checks; :mod:`.draw` draws one
PNG per scene with matplotlib (a strip of side views of the particles, plus a plot where
useful). :func:`render` does all three for one scene, :func:`render_gallery` for all of them.
No Blender.

Example::

    from tools.gallery import render_gallery
    render_gallery("out/gallery", only=["bounce"])      # out/gallery/bounce.png, gallery.json
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any, Callable, Sequence

from .draw import RENDER
from .measure import (MEASURE, center_of_mass, centres_inside, ground_penetration, measure_bounce,
                      measure_damping, measure_ducks, measure_friction, measure_generator,
                      measure_presets, measure_skinning, measure_stiffness, measure_timestep, rigid_velocity,
                      shape_error, support_height)
from .scenes import SCENES, GalleryScene, Run, Variant, bake_run, get_scene, load_scene, run_scene

__all__ = [
    "SCENES", "GalleryScene", "Variant", "Run", "get_scene", "load_scene", "bake_run", "run_scene",
    "center_of_mass", "shape_error", "rigid_velocity", "ground_penetration", "support_height",
    "centres_inside", "measure_damping", "measure_bounce", "measure_stiffness", "measure_friction",
    "measure_ducks", "measure_skinning", "measure_generator", "measure_timestep", "measure_presets",
    "render", "render_gallery",
]


def render(name: str, out_dir: str | os.PathLike[str], picture_dir: str | os.PathLike[str] | None = None,
           report: bool = True) -> dict[str, Any]:
    """Bake, measure and draw gallery scene ``name``; returns the numbers and the picture path.

    The bakes go to ``out_dir/<name>/``; the picture to ``picture_dir/<name>.png`` (default
    ``out_dir``). For ``timestep`` with ``report``, the error-against-run-time report of the
    scene is written to ``out_dir/timestep/report`` and its plot copied next to the picture.
    """
    t0 = time.perf_counter()
    out = Path(out_dir)
    pictures = Path(picture_dir) if picture_dir is not None else out
    runs = run_scene(name, out / name)
    numbers = MEASURE[name](runs)
    png = RENDER[name](runs, pictures / f"{name}.png")
    result: dict[str, Any] = {"scene": name, "picture": str(png), "numbers": numbers}
    if name == "timestep" and report:
        from opd_core.report import ReportSettings, run_report

        rep = run_report(load_scene(name), out / name / "report",
                         ReportSettings(max_substeps=32, max_iterations=2, repeats=1, workers=1))
        dest = pictures / "timestep_report.png"
        dest.write_bytes(Path(rep.paths["png"]).read_bytes())
        result["report"] = {"recommendation": rep.recommendation, "converged": rep.converged,
                            "reference": rep.reference["label"],
                            "rows": [{k: r[k] for k in ("label", "seconds", "rms_worst_pct")} for r in rep.rows],
                            "picture": str(dest)}
    result["seconds"] = time.perf_counter() - t0
    return result


def render_gallery(out_dir: str | os.PathLike[str], only: Sequence[str] | None = None,
                   picture_dir: str | os.PathLike[str] | None = None,
                   log: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Render every scene (or ``only`` these) and write ``out_dir/gallery.json``."""
    names = list(only) if only else list(SCENES)
    for n in names:
        get_scene(n)
    results = {}
    for n in names:
        if log:
            log(f"{n}: baking {len(SCENES[n].variants)} variant(s)")
        results[n] = render(n, out_dir, picture_dir)
        if log:
            log(f"{n}: {results[n]['picture']} in {results[n]['seconds']:.1f} s")
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    (Path(out_dir) / "gallery.json").write_text(json.dumps(results, indent=2, default=float))
    return results
