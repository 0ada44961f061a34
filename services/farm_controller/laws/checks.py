"""The checks of what a farm law is given: numbers, vectors and shares, each error naming the
value it is about (``ValueError``)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

ALPHA_SUM_TOLERANCE = 1e-6


def is_finite_number(x: object) -> bool:
    if type(x) is float:  # the common case, asked per turbine per tick
        return math.isfinite(x)
    if isinstance(x, bool) or not isinstance(x, int | float | np.integer | np.floating):
        return False
    return math.isfinite(float(x))


def validated_alpha(alpha: Sequence[float], n_turbines: int) -> tuple[float, ...]:
    """The shares alpha: ``n_turbines`` finite numbers >= 0 that sum to 1."""
    try:
        values = tuple(float(a) for a in alpha)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"alpha must be a sequence of numbers, got {alpha!r}") from exc
    if len(values) != n_turbines:
        raise ValueError(f"alpha must have n_turbines = {n_turbines} entries, got {len(values)}")
    if not all(math.isfinite(a) for a in values):
        raise ValueError(f"alpha must be finite, got {values}")
    if any(a < 0.0 for a in values):
        raise ValueError(f"alpha must be non-negative, got {values}")
    total = math.fsum(values)
    if abs(total - 1.0) > ALPHA_SUM_TOLERANCE:
        raise ValueError(
            f"alpha must sum to 1 (within {ALPHA_SUM_TOLERANCE:g}), it sums to {total:.9g}"
        )
    return values


def finite_vector(values: Sequence[float], n: int, name: str) -> tuple[float, ...]:
    try:
        out = tuple(float(v) for v in values)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a sequence of numbers, got {values!r}") from exc
    if len(out) != n:
        raise ValueError(f"{name} must have n_turbines = {n} entries, got {len(out)}")
    if not all(math.isfinite(v) for v in out):
        raise ValueError(f"{name} must be finite, got {out}")
    return out


def available_vector(values, n: int) -> np.ndarray:
    """Each turbine's available power [W], NaN where unknown (None, or no vector at all)."""
    if values is None:
        return np.full(n, np.nan)
    items = list(values)
    if len(items) != n:
        raise ValueError(f"available_w must have n_turbines = {n} entries, got {len(items)}")
    out = np.empty(n)
    for i, v in enumerate(items):
        if v is None:
            out[i] = np.nan
        elif is_finite_number(v) and v >= 0.0:
            out[i] = float(v)
        else:
            raise ValueError(f"available_w entries must be None or finite numbers >= 0, got {v!r}")
    return out


def optional_vector(values, n: int, name: str) -> np.ndarray:
    """Finite numbers or None (-> NaN), n of them; all NaN for no vector at all."""
    if values is None:
        return np.full(n, np.nan)
    out = np.array([np.nan if v is None else v for v in values], dtype=float)
    if out.shape != (n,) or np.any(np.isinf(out)):
        raise ValueError(f"{name} must have {n} finite numbers or None, got {values!r}")
    return out


def bool_vector(values: Sequence[bool], n: int, name: str = "saturated") -> tuple[bool, ...]:
    try:
        items = list(values)
    except TypeError as exc:
        raise ValueError(f"{name} must be a sequence of booleans, got {values!r}") from exc
    if len(items) != n:
        raise ValueError(f"{name} must have n_turbines = {n} entries, got {len(items)}")
    out = []
    for v in items:
        if v is True or v is False:  # the common case, per turbine per tick
            out.append(v)
        elif isinstance(v, bool | np.bool_):
            out.append(bool(v))
        elif isinstance(v, int | np.integer) and v in (0, 1):
            out.append(bool(v))
        else:
            raise ValueError(f"{name} entries must be booleans, got {v!r}")
    return tuple(out)
