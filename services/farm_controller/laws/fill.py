"""The water fill: ``x_i = clip(w_i lambda, lo_i, hi_i)`` with ``sum x`` a given total, solved
exactly (``closed_loop_aw``'s targets and reach, docs/farm-control.md, "Targets")."""

from __future__ import annotations

import numpy as np


def fill_level(alpha: np.ndarray, contribution: np.ndarray, cap: np.ndarray) -> float:
    """The common level lambda of a fill: contribution / alpha on a turbine below its cap."""
    free = (alpha > 0.0) & (contribution < cap - 1e-9)
    if np.any(free):
        return float(np.max(contribution[free] / alpha[free]))
    positive = alpha > 0.0
    return float(np.max(contribution[positive] / alpha[positive])) if np.any(positive) else 0.0


def water_fill(weights, lo, hi, total_w: float, reserve_hi=None) -> np.ndarray:
    """``x_i = clip(w_i lambda, lo_i, hi_i)`` with ``sum x = total_w`` (``lo <= hi``).

    ``reserve_hi`` (>= ``hi``): a second ceiling used only when the first falls short: the
    shortfall is filled again, by the same weights, between ``x`` and ``reserve_hi``.

    ``lambda >= 0`` is found exactly on the piecewise-linear, non-decreasing ``sum x(lambda)``.
    If even every turbine at ``hi`` falls short (or at ``lo`` overshoots) the bound is returned.
    Turbines of weight 0 stay at ``lo`` unless the weighted ones are all at ``hi``; then the
    remainder is spread evenly over the headroom that is left (a second fill, weights 1).
    """
    w = np.asarray(weights, dtype=float)
    lo = np.asarray(lo, dtype=float)
    hi = np.asarray(hi, dtype=float)
    x = _fill(w, lo, hi, total_w)
    if reserve_hi is not None and total_w > float(np.sum(x)):
        hi = np.maximum(np.asarray(reserve_hi, dtype=float), x)
        x = _fill(w, x, hi, total_w)
    short_w = total_w - float(np.sum(x))
    if short_w > 0.0 and np.any((w <= 0.0) & (hi > x)):
        x = _fill(np.ones_like(w), x, hi, total_w)
    return x


def _fill(w: np.ndarray, lo: np.ndarray, hi: np.ndarray, total_w: float) -> np.ndarray:
    def at(lam: float) -> np.ndarray:
        return np.clip(w * lam, lo, hi)

    if total_w <= float(np.sum(at(0.0))):
        return at(0.0)
    positive = w > 0.0
    if not np.any(positive):
        return at(0.0)
    breaks = np.unique(np.concatenate([lo[positive] / w[positive], hi[positive] / w[positive]]))
    breaks = breaks[breaks > 0.0]
    sums = np.clip(w * breaks[:, None], lo, hi).sum(axis=1)  # sum x at every breakpoint
    if breaks.size == 0 or total_w >= sums[-1]:
        return at(breaks[-1] if breaks.size else 0.0)
    j = int(np.searchsorted(sums, total_w))  # sums[j-1] < total <= sums[j]
    lam0, s0 = (0.0, float(np.sum(at(0.0)))) if j == 0 else (breaks[j - 1], sums[j - 1])
    lam1, s1 = breaks[j], sums[j]
    lam = lam1 if s1 <= s0 else lam0 + (lam1 - lam0) * (total_w - s0) / (s1 - s0)
    return at(lam)
