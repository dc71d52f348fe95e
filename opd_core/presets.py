"""Material presets: one table of what ``preset = "clay"`` (a scene file's ``[[body]]``) and the
add-on's ``obj.opd.preset`` fill in.

Each preset sets every material field a body has — ``stiffness``, ``damping``, ``bounce``,
``friction`` (static and dynamic alike, as the add-on's one Friction does, so a preset bakes the
same from a scene file and from Blender), ``plastic_yield``, ``plastic_creep``, ``plastic_max``,
``break_strain`` — and ``density`` (kg/m³, the generator's). Keys given next to the preset
override its values.

Why one value per preset serves a 5 cm and a 5 m object alike: none of these numbers is a length
or a time. Stiffness and damping are defined per reference step T ∝ √L of the body's own size L
(:mod:`opd_core.solver.settings`: the Froude time scale √(L/g)), creep likewise; yield and break
strains, bounce and friction are dimensionless. A body scaled by k with its frames scaled by √k
therefore moves alike (``tests/test_presets.py`` drops each preset at 5 cm and 5 m and compares).
Density only weighs one body against another (a metal ball sinks into jelly, a wooden one less).

The numbers (sag at rest about 5.5·10⁻³ (1 − s)/s of the size at stiffness s, see settings):

======  =========  =======  ======  ========  =======  ===========================================
preset  stiffness  damping  bounce  friction  density  plasticity / fracture
======  =========  =======  ======  ========  =======  ===========================================
rubber  0.6        0.02     0.8     1.0       1100     elastic
jelly   0.05       0.01     0.2     0.4       1050     elastic (sinks ~20 % at rest, wobbles)
flesh   0.2        0.4      0.05    0.8       1060     elastic, wobble damped at once
wood    0.97       0.1      0.4     0.5       600      breaks beyond 25 % strain (bent hard)
metal   0.995      0.1      0.3     0.4       7850     dents: flows beyond 5 %, up to 20 %
clay    0.8        0.5      0.0     0.9       1800     flows beyond 4 %, up to 50 %
glass   1 (rigid)  0.05     0.3     0.4       2500     brittle: breaks on impact (strain 0.05)
======  =========  =======  ======  ========  =======  ===========================================

The strains are edge strains (a graph edge's change of length over its rest length, the
measure of ``break_strain``), chosen from what a ball of 81 particles shows at 12 substeps
(``tests/test_presets.py``): resting on the ground its edges stretch at most 2-3 % at stiffness
≥ 0.97; landing from its own height 12-16 %. So wood and glass rest whole, glass breaks on that
landing and wood does not; metal and clay flow on impacts, not under their own weight. Clay is
stiffer than its feel (0.8): a plastic body flows wherever its elastic strain passes the yield,
and at 0.4 its contact layer strained 14 % at rest, so it kept sagging under its own weight (95 %
of its edges 10 % off their rest length after 1.25 s, measured with the plasticity stage).

Metal and wood are stiff but not rigid (a rigid body cannot flow). Glass is rigid: a rigid
body's edges cannot stretch, so its break strain is the impact's (the velocity change of a
contact × the body's reference step / its size, :mod:`.solver.fracture`), and a drop from its
own height splits it (two pieces of 60 particles in ``examples/presets.toml``); as a soft body of
stiffness 0.99 its edges stretched less than 5 % on that landing and it stayed whole.

Like :mod:`.defaults` this module imports nothing but :mod:`.defaults` and :mod:`.errors`
(no numpy): the add-on defines ``obj.opd.preset`` when it is enabled, before numpy is unpacked.
"""

from __future__ import annotations

import difflib
from typing import Any

from . import defaults as D
from .errors import InputError

#: The material keys a preset sets (the scene file's and the add-on's names), then density.
MATERIAL_KEYS = ("stiffness", "damping", "bounce", "friction",
                 "plastic_yield", "plastic_creep", "plastic_max", "break_strain")
KEYS = MATERIAL_KEYS + ("density",)

_ELASTIC = {"plastic_yield": D.PLASTIC_YIELD, "plastic_creep": D.PLASTIC_CREEP,
            "plastic_max": D.PLASTIC_MAX, "break_strain": D.BREAK_STRAIN}


def _preset(label: str, description: str, **values: float) -> dict[str, Any]:
    out: dict[str, Any] = {"label": label, "description": description, **_ELASTIC, **values}
    missing = [k for k in KEYS if k not in out]
    if missing:  # a table edit that forgot a key fails on import, not in a bake
        raise AssertionError(f"preset {label!r} lacks {missing}")
    return out


#: name → {label, description, and every key of ``KEYS``}, in the add-on's menu order.
PRESETS: dict[str, dict[str, Any]] = {
    "rubber": _preset(
        "Rubber", "Springy and bouncy, grips well",
        stiffness=0.6, damping=0.02, bounce=0.8, friction=1.0, density=1100.0),
    "jelly": _preset(
        "Jelly", "Very soft: sags under its own weight and wobbles for long",
        stiffness=0.05, damping=0.01, bounce=0.2, friction=0.4, density=1050.0),
    "flesh": _preset(
        "Flesh", "Soft and heavily damped: squashes on impact, settles without wobbling",
        stiffness=0.2, damping=0.4, bounce=0.05, friction=0.8, density=1060.0),
    "wood": _preset(
        "Wood", "Stiff and light; breaks when bent hard (beyond 25 % strain)",
        stiffness=0.97, damping=0.1, bounce=0.4, friction=0.5, density=600.0, break_strain=0.25),
    "metal": _preset(
        "Metal", "Near-rigid and heavy; dents for good when hit hard (flows beyond 5 % strain)",
        stiffness=0.995, damping=0.1, bounce=0.3, friction=0.4, density=7850.0,
        plastic_yield=0.05, plastic_creep=0.3, plastic_max=0.2),
    "clay": _preset(
        "Clay", "Soft and plastic: keeps the dents of impacts (flows beyond 4 % strain), no bounce",
        stiffness=0.8, damping=0.5, bounce=0.0, friction=0.9, density=1800.0,
        plastic_yield=0.04, plastic_creep=0.8, plastic_max=0.5),
    "glass": _preset(
        "Glass", "Brittle: rigid, breaks on impact (a drop from its own height splits it)",
        stiffness=1.0, damping=0.05, bounce=0.3, friction=0.4, density=2500.0, break_strain=0.05),
}

#: The preset names, lowercase, in the add-on's menu order.
NAMES = tuple(PRESETS)


def preset_values(name: Any, where: str = "") -> dict[str, float]:
    """The keys of ``KEYS`` (scene-file names) that preset ``name`` sets.

    Raises :class:`~opd_core.errors.InputError` naming ``preset``, the value and the choices
    when ``name`` is not one of ``NAMES`` (``where`` prefixes the message, e.g. the file and
    table).
    """
    label = f"{where}: preset" if where else "preset"
    choices = ", ".join(repr(n) for n in NAMES)
    if not isinstance(name, str):
        raise InputError(f"{label} = {name!r} is a {type(name).__name__}, not a preset name; "
                         f"give one of {choices}")
    if name not in PRESETS:
        close = difflib.get_close_matches(name.lower(), NAMES, n=1)
        hint = f"did you mean {close[0]!r}? " if close else ""
        raise InputError(f"{label} = {name!r} is not a preset; {hint}choose one of {choices} "
                         f"(lowercase), or leave preset out and give the material keys")
    p = PRESETS[name]
    return {k: float(p[k]) for k in KEYS}


def material_fields(name: Any, where: str = "") -> dict[str, float]:
    """Preset ``name`` as keyword arguments of :class:`~opd_core.solver.Material` (friction
    becomes ``static_friction`` and ``dynamic_friction``); density is not among them."""
    values = preset_values(name, where)
    out = {k: values[k] for k in MATERIAL_KEYS if k != "friction"}
    out["static_friction"] = out["dynamic_friction"] = values["friction"]
    return out
