"""Force fields: Blender's Wind and Force field objects, as OPD's bodies feel them.

A :class:`ForceField` is one field of a scene (TOML ``[[force]]``, or a Blender object with a
Wind or Force field). Every unpinned particle of every body feels every field as an acceleration
(m/s², per unit mass, like gravity) and a linear drag (1/s)::

    a_f(x, v, t) = φ(x) · ( s(x, t) · d(x) − k · v ),      s(x, t) = strength + noise · n(x, t)

- ``wind``: d is the field's unit ``direction`` (Blender: the object's z axis);
- ``point``: d = (x − location)/|x − location|, so a positive strength pushes away from the
  point and a negative one pulls towards it (Blender's Force field);
- φ is the falloff (Blender's ``effector_falloff``): (1 + r − r_min)^(−power) at the distance r
  from the field (for a wind the distance from its plane through ``location``, Blender's Plane
  shape; for a point force from the point), 1 inside ``min_distance``, 0 beyond
  ``max_distance``; ``tube`` measures r along the field's axis and multiplies by the same law of
  the distance from the axis (``radial_*``), ``cone`` by the law of the angle from the axis in
  degrees;
- k is ``drag``: Blender's Flow, which subtracts flow · falloff · v from the field's force. A
  body in a steady uniform wind so reaches the terminal velocity (s d + g)/k (with gravity g);
- n(x, t) ∈ [−1, 1] is a deterministic noise: the mean of :data:`NOISE_WAVES` travelling sine
  waves of wavelength about ``noise_scale`` (m) and frequency about ``noise_frequency`` (Hz)
  whose directions and phases are drawn from ``seed``. Blender's noise adds a random number in
  about [−noise, noise] to the strength at every evaluation (white noise from the field's seed);
  OPD's is smooth in space and time, the same in every run and at any substeps.

:mod:`.stages.forces` applies the fields in the prediction, exactly over each substep
(:func:`.forces.apply_force_fields`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from .. import defaults as D
from ..errors import InputError
from ..validate import integer, non_negative, number

#: What a field is: Blender's Wind or Force.
KINDS = ("wind", "point")
#: How a field fades with distance: Blender's falloff types.
FALLOFFS = ("sphere", "tube", "cone")
#: Sine waves summed in a field's noise (more is rounder, costs a sine each).
NOISE_WAVES = 4
#: Columns of a packed field (see :func:`pack_force_fields`).
FIELD_COLUMNS = 18
#: Columns of one noise wave: wave vector (rad/m), angular frequency (rad/s), phase (rad).
WAVE_COLUMNS = 5


def _unit(name: str, value: Any, where: str) -> tuple[float, float, float]:
    arr = _vector(name, value, where)
    norm = math.sqrt(sum(a * a for a in arr))
    if norm < 1e-12:
        raise InputError(f"{where}: {name} = {list(value)!r} has no length; give the direction "
                         f"the field points in, e.g. [1, 0, 0]")
    return tuple(a / norm for a in arr)  # type: ignore[return-value]


def _vector(name: str, value: Any, where: str) -> tuple[float, float, float]:
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) != 3:
        raise InputError(f"{where}: {name} = {value!r} must be a list of 3 numbers (x, y, z)")
    return tuple(number(f"{name}[{i}]", v, where) for i, v in enumerate(value))  # type: ignore[return-value]


@dataclass(frozen=True)
class ForceField:
    """One wind or point force; see the module docstring for what every field means.

    ``strength`` m/s²; ``direction`` (wind; unit vector after validation, also the axis of a
    tube or cone falloff) and ``location`` (point; for a wind the point its plane and axis go
    through) in world metres; ``drag`` 1/s (None: :data:`~opd_core.defaults.WIND_DRAG` for a
    wind, :data:`~opd_core.defaults.POINT_DRAG` for a point force); ``min_distance`` /
    ``max_distance`` m (0 = none); ``radial_min`` / ``radial_max`` m for a tube, degrees for a
    cone (0 = none); ``noise`` m/s² (amplitude added to the strength); ``noise_scale`` m;
    ``noise_frequency`` Hz; ``seed`` picks the noise pattern.
    """

    kind: str = ""
    strength: float = D.FORCE_STRENGTH
    direction: Any = None
    location: Any = None
    drag: Any = None
    falloff: str = D.FORCE_FALLOFF
    falloff_power: float = D.FORCE_FALLOFF_POWER
    min_distance: float = 0.0
    max_distance: float = 0.0
    radial_power: float = 0.0
    radial_min: float = 0.0
    radial_max: float = 0.0
    noise: float = D.FORCE_NOISE
    noise_scale: float = D.FORCE_NOISE_SCALE
    noise_frequency: float = D.FORCE_NOISE_FREQUENCY
    seed: int = 0
    name: str = ""

    def __post_init__(self) -> None:
        where = f"force {self.name!r}" if self.name else "force"
        set_ = lambda key, value: object.__setattr__(self, key, value)  # noqa: E731
        if not isinstance(self.name, str):
            raise InputError(f"{where}: name = {self.name!r} must be a string")
        if self.kind not in KINDS:
            raise InputError(f"{where}: kind = {self.kind!r} is not a kind of force field; give "
                             f"one of {', '.join(repr(k) for k in KINDS)}")
        if self.kind == "wind" and self.direction is None:
            raise InputError(f"{where}: a wind needs a direction (the way it blows, e.g. "
                             f"direction = [1, 0, 0])")
        if self.kind == "point" and self.location is None:
            raise InputError(f"{where}: a point force needs a location (the point it pushes "
                             f"away from, or pulls towards with a negative strength)")
        set_("direction", _unit("direction", (0.0, 0.0, 1.0) if self.direction is None
                                else self.direction, where))
        set_("location", _vector("location", (0.0, 0.0, 0.0) if self.location is None
                                 else self.location, where))
        set_("strength", number("strength", self.strength, where))
        drag = (D.WIND_DRAG if self.kind == "wind" else D.POINT_DRAG) if self.drag is None else self.drag
        set_("drag", non_negative("drag", drag, "1/s", where,
                                  "give 0 for none; a body in wind reaches strength / drag"))
        if self.falloff not in FALLOFFS:
            raise InputError(f"{where}: falloff = {self.falloff!r} is not a falloff; give one of "
                             f"{', '.join(repr(f) for f in FALLOFFS)}")
        for key, unit in (("falloff_power", ""), ("min_distance", "m"), ("max_distance", "m"),
                          ("radial_power", ""), ("radial_min", "m or degrees"),
                          ("radial_max", "m or degrees"), ("noise", "m/s²")):
            set_(key, non_negative(key, getattr(self, key), unit, where))
        for lo, hi in (("min_distance", "max_distance"), ("radial_min", "radial_max")):
            if getattr(self, hi) > 0.0 and getattr(self, lo) >= getattr(self, hi):
                raise InputError(f"{where}: {lo} = {getattr(self, lo):g} is not below {hi} = "
                                 f"{getattr(self, hi):g}; give a smaller {lo}, or {hi} = 0 for none")
        for key in ("noise_scale", "noise_frequency"):
            value = number(key, getattr(self, key), where)
            if value <= 0.0:
                raise InputError(f"{where}: {key} = {value!r} must be > 0; give the noise's "
                                 f"{'wavelength in m' if key == 'noise_scale' else 'rate in Hz'}")
            set_(key, value)
        seed = integer("seed", self.seed, where)
        if seed < 0:
            raise InputError(f"{where}: seed = {seed} must be >= 0; give any whole number >= 0")
        set_("seed", seed)


def as_force_fields(forces: Sequence[Any] | None) -> tuple[ForceField, ...]:
    """Check that ``forces`` are :class:`ForceField` objects; a tuple of them."""
    out = tuple(forces or ())
    for k, f in enumerate(out):
        if not isinstance(f, ForceField):
            raise InputError(f"forces: item {k} is a {type(f).__name__}, not a ForceField; build "
                             f"it with ForceField(kind=..., strength=...)")
    return out


def noise_waves(field: ForceField) -> np.ndarray:
    """(:data:`NOISE_WAVES`, :data:`WAVE_COLUMNS`) waves of a field's noise, from its seed:
    wave vectors of random direction and length 2π/noise_scale × U(0.5, 1.5) (rad/m), angular
    frequencies 2π·noise_frequency × U(0.5, 1.5) (rad/s), phases U(0, 2π). numpy's PCG64 gives the
    same numbers on every platform."""
    rng = np.random.default_rng(field.seed)
    axis = rng.normal(size=(NOISE_WAVES, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    k = axis * (2.0 * math.pi / field.noise_scale * rng.uniform(0.5, 1.5, NOISE_WAVES))[:, None]
    omega = 2.0 * math.pi * field.noise_frequency * rng.uniform(0.5, 1.5, NOISE_WAVES)
    phase = rng.uniform(0.0, 2.0 * math.pi, NOISE_WAVES)
    return np.ascontiguousarray(np.column_stack([k, omega, phase]))


def pack_force_fields(forces: Sequence[ForceField]) -> tuple[np.ndarray, np.ndarray]:
    """The fields as the kernels read them: (F, :data:`FIELD_COLUMNS`) parameters and
    (F, :data:`NOISE_WAVES`, :data:`WAVE_COLUMNS`) noise waves.

    Columns: 0 kind (0 wind, 1 point), 1 strength, 2–4 direction, 5–7 location, 8 drag,
    9 falloff (0 sphere, 1 tube, 2 cone), 10 power, 11 min distance, 12 max distance (0 none),
    13 radial power, 14 radial min, 15 radial max (0 none), 16 noise, 17 unused.
    """
    fields = np.zeros((len(forces), FIELD_COLUMNS))
    waves = np.zeros((len(forces), NOISE_WAVES, WAVE_COLUMNS))
    for f, field in enumerate(forces):
        fields[f, 0] = KINDS.index(field.kind)
        fields[f, 1] = field.strength
        fields[f, 2:5] = field.direction
        fields[f, 5:8] = field.location
        fields[f, 8] = field.drag
        fields[f, 9] = FALLOFFS.index(field.falloff)
        fields[f, 10:17] = (field.falloff_power, field.min_distance, field.max_distance,
                            field.radial_power, field.radial_min, field.radial_max, field.noise)
        waves[f] = noise_waves(field)
    return fields, waves
