"""Errors a user can act on. The CLI prints them without a traceback and exits non-zero."""
from __future__ import annotations

import math


class TouchgraspError(Exception):
    """Base of every error caused by input (a file, a flag, a recipe), not by a bug."""


def check_non_negative(value, what: str, unit: str) -> None:
    """Refuse ``value`` unless it is None or a finite number >= 0, before any work is done; the
    message names it (``what``: the parameter and its flag) and its ``unit``."""
    if value is None:
        return
    try:
        ok = math.isfinite(float(value)) and float(value) >= 0
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise TouchgraspError(f"{what} must be a finite number of {unit} >= 0, found {value!r}")


def check_count(value, what: str, minimum: int = 1) -> int:
    """``value`` as an int, refused (naming ``what``: the parameter and its flag) unless it is a
    whole number >= ``minimum``; a bool or a float such as 1.5 is refused, not rounded."""
    import numbers

    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < minimum:
        raise TouchgraspError(f"{what} must be a whole number >= {minimum}, found {value!r}")
    return int(value)


class AnnotationError(TouchgraspError, ValueError):
    """An object annotation (USD file or recipe) that is missing, malformed or inconsistent."""


class GraspFileError(TouchgraspError, ValueError):
    """A grasp-set file that is missing, malformed or of an unknown schema version."""
