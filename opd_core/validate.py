"""Small validators shared by the settings dataclasses.

Each raises :class:`~opd_core.errors.InputError` with a message naming the setting, the value
and the fix. ``where`` prefixes the name (e.g. ``"scene.toml [solver]"``) when the value came
from a file.
"""

from __future__ import annotations

import math
import numbers
from typing import Any

from .errors import InputError


def _label(name: str, where: str) -> str:
    return f"{where}: {name}" if where else name


def number(name: str, value: Any, where: str = "") -> float:
    """Return ``value`` as a finite float, or raise naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise InputError(
            f"{_label(name, where)} = {value!r} is a {type(value).__name__}, not a number; "
            f"give a number"
        )
    out = float(value)
    if not math.isfinite(out):
        raise InputError(f"{_label(name, where)} = {value!r} is not finite; give a finite number")
    return out


def integer(name: str, value: Any, where: str = "") -> int:
    """Return ``value`` as an int (bools and non-integral floats are rejected)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        if isinstance(value, float) and value.is_integer():
            return int(value)
        raise InputError(
            f"{_label(name, where)} = {value!r} is a {type(value).__name__}, not an integer; "
            f"give a whole number"
        )
    return int(value)


def positive(name: str, value: Any, unit: str = "", where: str = "", fix: str = "") -> float:
    """A finite number > 0."""
    out = number(name, value, where)
    if out <= 0.0:
        unit_text = f" ({unit})" if unit else ""
        hint = fix or "give a positive value"
        raise InputError(f"{_label(name, where)} = {value!r} must be > 0{unit_text}; {hint}")
    return out


def positive_int(name: str, value: Any, where: str = "", fix: str = "") -> int:
    """An integer >= 1."""
    out = integer(name, value, where)
    if out < 1:
        hint = fix or "give a whole number of at least 1"
        raise InputError(f"{_label(name, where)} = {value!r} must be >= 1; {hint}")
    return out


def in_range(
    name: str, value: Any, low: float, high: float, where: str = "", fix: str = ""
) -> float:
    """A finite number in the closed interval [low, high]."""
    out = number(name, value, where)
    if not (low <= out <= high):
        hint = fix or f"give a value between {low:g} and {high:g}"
        raise InputError(
            f"{_label(name, where)} = {value!r} is outside [{low:g}, {high:g}]; {hint}"
        )
    return out


def non_negative(name: str, value: Any, unit: str = "", where: str = "", fix: str = "") -> float:
    """A finite number >= 0."""
    out = number(name, value, where)
    if out < 0.0:
        unit_text = f" ({unit})" if unit else ""
        hint = fix or "give zero or a positive value"
        raise InputError(f"{_label(name, where)} = {value!r} must be >= 0{unit_text}; {hint}")
    return out
