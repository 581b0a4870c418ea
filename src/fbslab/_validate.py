"""Validation of plain Python arguments shared across fbslab (numbers, ranges, bands).

Every check raises an :class:`fbslab.errors.ValidationError` (or the subclass given as
``error``) whose message starts with ``what``, the name of the offending argument.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .errors import ValidationError

__all__ = ["check_number", "check_integer", "check_range", "check_band"]


def check_number(value: Any, what: str, *, low: float | None = None, strict: bool = False,
                 error: type[ValidationError] = ValidationError) -> float:
    """``float(value)``, finite and ``>= low`` (``> low`` if ``strict``).

    Raises ``error`` (a :class:`ValidationError` subclass) naming ``what``.
    """
    if isinstance(value, bool):
        raise error(f"{what}: not a number ({value!r})")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise error(f"{what}: not a number ({value!r})") from None
    if not math.isfinite(v) or (low is not None and (v <= low if strict else v < low)):
        bound = "" if low is None else f" and {'>' if strict else '>='} {low:g}"
        raise error(f"{what}: must be finite{bound}, got {v!r}")
    return v


def check_integer(value: Any, what: str, *, low: int | None = None) -> int:
    """An integer (Python or numpy, not bool) ``>= low``; :class:`ValidationError` otherwise."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise ValidationError(f"{what}: expected an integer, got {value!r}")
    if low is not None and value < low:
        raise ValidationError(f"{what}: must be >= {low}, got {int(value)}")
    return int(value)


def check_range(value: Any, what: str, *, low: float = 0.0, strict: bool = False
                ) -> tuple[float, float]:
    """``(lo, hi)`` as floats with ``low <= lo <= hi`` (``low < lo`` if ``strict``), finite."""
    try:
        lo, hi = value
    except (TypeError, ValueError):
        raise ValidationError(f"{what}: expected a (min, max) pair, got {value!r}") from None
    lo = check_number(lo, f"{what} min", low=low, strict=strict)
    hi = check_number(hi, f"{what} max", low=low, strict=strict)
    if hi < lo:
        raise ValidationError(f"{what}: min {lo:g} > max {hi:g}")
    return lo, hi


def check_band(value: Any, what: str = "band") -> tuple[float, float] | None:
    """A frequency band ``(fmin, fmax)`` in Hz, validated; None stays None.

    Two finite numbers with ``0 <= fmin < fmax`` (the band is inclusive at both ends). The
    message names ``what`` and the band: ``"band 300:200 Hz is empty or inverted"``.
    """
    if value is None:
        return None
    if isinstance(value, str):
        raise ValidationError(f"{what}: expected (fmin, fmax) in Hz, got the string {value!r}")
    try:
        lo, hi = (float(x) for x in value)
    except (TypeError, ValueError):
        raise ValidationError(f"{what}: expected (fmin, fmax) in Hz, got {value!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise ValidationError(f"{what} {lo:g}:{hi:g} Hz: not finite")
    if lo < 0:
        raise ValidationError(f"{what} {lo:g}:{hi:g} Hz: negative frequency")
    if hi <= lo:
        raise ValidationError(f"{what} {lo:g}:{hi:g} Hz is empty or inverted")
    return lo, hi
