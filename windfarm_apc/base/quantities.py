"""Quantities: the megawatt (``MW``) and the small numeric checks, one home for them. A value
that is not a finite number, or is outside its bounds, raises ``ValueError`` naming the field
(``number("dt_s", dt, above=0.0)``); the command line's argparse types (``positive_arg``, ...)
raise ``argparse.ArgumentTypeError`` instead."""

from __future__ import annotations

import argparse
import math

import numpy as np

__all__ = ["MW", "finite", "finite_arg", "non_negative_arg", "number", "positive_arg"]

MW = 1e6  # watts in a megawatt: ``9 * MW``, ``power_w / MW``


def finite(name: str, value) -> float:
    """``value`` as a finite float; anything ``float()`` reads (a number, a numeric string)
    but a bool."""
    if isinstance(value, bool):
        raise ValueError(f"{name} must be a number, got {value!r}")
    try:
        number_ = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(number_):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return number_


def number(name: str, value, minimum: float | None = None, above: float | None = None) -> float:
    """``value`` as a float: a number (int, float, numpy scalar; not a bool, not a string),
    finite, ``>= minimum`` and ``> above`` where given."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.number):
        raise ValueError(f"{name} must be a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value}")
    if minimum is not None and value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value}")
    if above is not None and value <= above:
        raise ValueError(f"{name} must be > {above}, got {value}")
    return value


def finite_arg(text: str) -> float:
    """argparse type: a finite number."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text}")
    return value


def positive_arg(text: str) -> float:
    """argparse type: a finite number > 0."""
    value = finite_arg(text)
    if value <= 0.0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return value


def non_negative_arg(text: str) -> float:
    """argparse type: a finite number >= 0."""
    value = finite_arg(text)
    if value < 0.0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return value
