"""Checks of user input that every configuration shares: each names what it refuses, and why."""

from __future__ import annotations

import math
from dataclasses import fields
from typing import Any

import numpy as np

__all__ = ["dataclass_from", "finite_array", "finite_number", "integer", "number_array", "number_fields", "number_pair",
           "number_range"]


def finite_number(value: Any, name: str, *, low: float | None = None, strict: bool = False, high: float | None = None,
                  high_strict: bool = False) -> float:
    """``value`` as a finite float within the given bounds (``> low`` when ``strict``), or a
    ``ValueError`` naming ``name`` and what it must be. A bool is not a number here."""
    if isinstance(value, (bool, np.bool_, str, bytes)):
        raise ValueError(f"{name} must be a number, got {value!r}")
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    too_low = low is not None and (number <= low if strict else number < low)
    too_high = high is not None and (number >= high if high_strict else number > high)
    if math.isfinite(number) and not too_low and not too_high:
        return number
    raise ValueError(f"{name} must be {_requirement(low, strict, high, high_strict)}, got {value!r}")


def _requirement(low, strict, high, high_strict) -> str:
    if low == 0 and high is None:
        return "a finite positive number" if strict else "a finite non-negative number"
    bounds = [f"{'>' if strict else '>='} {low}"] if low is not None else []
    bounds += [f"{'<' if high_strict else '<='} {high}"] if high is not None else []
    return "a finite number" + (" " + " and ".join(bounds) if bounds else "")


def dataclass_from(value: Any, kind: type, name: str) -> Any:
    """``value`` as a ``kind``: a ``kind`` itself, or a dict of its fields (what
    ``EnvSpec.to_json`` makes of a dataclass keyword, so that ``gym.make(EnvSpec.from_json(...))``
    builds the same env), or a ``ValueError`` naming ``name``, the kind and the field at fault."""
    if isinstance(value, kind):
        return value
    if isinstance(value, dict):
        unknown = sorted(set(value) - {f.name for f in fields(kind)}, key=str)
        if unknown:
            raise ValueError(f"{name}: {kind.__name__} has no field {', '.join(map(repr, unknown))}")
        try:
            return kind(**value)
        except TypeError as e:  # (a required field missing)
            raise ValueError(f"{name}: {e}") from None
    article = "an" if kind.__name__[0] in "AEIOU" else "a"
    raise ValueError(f"{name} must be {article} {kind.__name__} (or a dict of its fields), got {type(value).__name__}")


def integer(value: Any, name: str, low: int) -> int:
    """``value`` as an int ``>= low`` (an integer type, not a bool), or a ``ValueError`` naming ``name``."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) or value < low:
        raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
    return int(value)


def number_fields(instance: Any, *, strict: bool = True, skip: tuple[str, ...] = (), **bounds: float) -> None:
    """Every field of the dataclass ``instance`` (but ``skip``) checked by :func:`finite_number`,
    ``> 0`` (``>= 0`` unless ``strict``) or ``>= bounds[field]``, and stored as a float
    (frozen dataclasses too); errors name ``Class.field``."""
    owner = type(instance).__name__
    for f in fields(instance):
        if f.name in skip:
            continue
        name = f"{owner}.{f.name}"
        if f.name in bounds:
            value = finite_number(getattr(instance, f.name), name, low=bounds[f.name])
        else:
            value = finite_number(getattr(instance, f.name), name, low=0.0, strict=strict)
        object.__setattr__(instance, f.name, value)


def number_pair(value: Any, name: str, kind: str = "(x, y)", *, finite: bool = True) -> tuple[float, float]:
    """``value`` as two floats (finite ones, with ``finite``), or a ``ValueError`` naming ``name``.
    A string is not a pair: ``"12"`` iterates over its characters, and is not ``(1, 2)``; nor are
    booleans numbers (``(True, 5)`` is not ``(1, 5)``)."""
    try:
        if isinstance(value, (str, bytes)):
            raise TypeError
        items = list(value)
        if any(isinstance(v, (bool, np.bool_)) for v in items):
            raise TypeError
        pair = tuple(float(v) for v in items)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a pair {kind} of numbers, got {value!r}") from None
    if len(pair) != 2:
        raise ValueError(f"{name} must be a pair {kind} of numbers, got {value!r}")
    if finite and not all(math.isfinite(v) for v in pair):
        raise ValueError(f"{name} must be a pair {kind} of finite numbers, got {value!r}")
    return pair


def number_range(value: Any, name: str, *, positive: bool) -> tuple[float, float]:
    """``value`` as a range ``(low, high)`` of finite numbers, ``low <= high``, positive or
    non-negative, or a ``ValueError`` naming ``name``."""
    low, high = number_pair(value, name, "(low, high)", finite=False)
    if not (math.isfinite(low) and math.isfinite(high) and low <= high and (low > 0 if positive else low >= 0)):
        kind = "positive" if positive else "non-negative"
        raise ValueError(f"{name} must be a pair low <= high of finite {kind} numbers, got {value!r}")
    return low, high


def number_array(value: Any, name: str) -> np.ndarray:
    """``value`` as a float64 array of real numbers (integers or floats), or a ``ValueError`` naming
    ``name``: booleans, complex numbers, strings, objects and ragged rows are refused, not cast.
    NaN and infinities pass (see :func:`finite_array`)."""
    try:
        kind = np.asarray(value).dtype.kind
    except ValueError:  # rows of different lengths
        raise ValueError(f"{name} must be an array of numbers (rows of one length), got {value!r}") from None
    if kind == "b":
        raise ValueError(f"{name} must be real numbers, not booleans, got {value!r}")
    if kind not in "iuf":  # complex numbers, strings and objects are not
        raise ValueError(f"{name} must be real numbers, got {value!r}")
    return np.asarray(value, dtype=np.float64)


def finite_array(value: Any, name: str) -> np.ndarray:
    """:func:`number_array` with every entry finite (no NaN, no infinity), or a ``ValueError`` naming ``name``."""
    array = number_array(value, name)
    if not np.isfinite(array).all():
        raise ValueError(f"{name} must be finite numbers (no NaN or infinity), got {value!r}")
    return array
