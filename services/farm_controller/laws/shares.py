"""The shares alpha: following the available power (``alpha_mode="available"``), renormalised
over the turbines in the loop, solved so that a change of the live set keeps the demands in
force, and blended from one to another (docs/farm-control.md)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from windfarm_apc_services.farm_controller.laws.checks import is_finite_number


def available_shares(fixed_alpha: Sequence[float], available_w) -> np.ndarray:
    """The shares alpha tends to with ``alpha_mode="available"``: over the turbines with a
    positive fixed share, those whose available power is unknown (None) keep their fixed share
    and the others share the rest in proportion to their available power (in proportion to
    their fixed shares if all of theirs is 0). Sums to 1 when ``fixed_alpha`` does."""
    fixed = np.asarray(fixed_alpha, dtype=float)
    n = fixed.size
    if available_w is None:
        return fixed.copy()
    items = list(available_w)
    if len(items) != n:
        raise ValueError(f"available_w must have n_turbines = {n} entries, got {len(items)}")
    known = np.zeros(n, dtype=bool)
    avail = np.zeros(n)
    for i, v in enumerate(items):
        if v is None:
            continue
        if not (is_finite_number(v) and v >= 0.0):
            raise ValueError(f"available_w entries must be None or finite numbers >= 0, got {v!r}")
        known[i] = True
        avail[i] = float(v)
    known &= fixed > 0.0
    out = np.where(known, 0.0, fixed)
    rest = float(np.sum(fixed)) - float(np.sum(out))
    weights = np.where(known, avail, 0.0)
    if float(np.sum(weights)) <= 0.0:
        weights = np.where(known, fixed, 0.0)
    total = float(np.sum(weights))
    if total > 0.0:
        out = out + rest * weights / total
    return out


# ---------------------------------------------------------------------------- live set
# When turbines leave or join the control loop (an agent lost or back, a controller restarted)
# the distribution changes. Done naively this is a power jump: alpha_i r moves by MW at once.
# ``bumpless_alpha`` finds the alpha and integrator that reproduce the demands in force, and
# ``AlphaBlend`` moves alpha from there to the new target over a ramp while the integrator
# keeps the farm on its reference.


def target_alpha(nominal_alpha: Sequence[float], controlled: Sequence[bool]) -> tuple[float, ...]:
    """The nominal distribution over the controlled turbines only: 0 for the others, the rest
    renormalised to sum 1 (uniform over the controlled ones if their nominal shares are all 0;
    the nominal one if none is controlled)."""
    alpha = [float(a) for a in nominal_alpha]
    mask = [bool(c) for c in controlled]
    if len(mask) != len(alpha):
        raise ValueError(f"controlled must have {len(alpha)} entries, got {len(mask)}")
    if not any(mask):
        return tuple(alpha)
    kept = [a if c else 0.0 for a, c in zip(alpha, mask)]
    total = math.fsum(kept)
    if total <= 0.0:
        share = 1.0 / sum(mask)
        return tuple(share if c else 0.0 for c in mask)
    return tuple(a / total for a in kept)


def bumpless_alpha(
    p_dem_w: Sequence[float],
    saturated: Sequence[bool],
    controlled: Sequence[bool],
    reference_w: float,
    integrator_w: float,
) -> tuple[tuple[float, ...], float] | None:
    """Alpha and integrator u under which the law reproduces the demands in force.

    ``p_dem_w`` are the demands in force (the last ones sent); ``saturated`` the turbines' flags
    (a turbine that is not ``controlled`` gets alpha 0 and counts as saturated: no correction);
    ``reference_w`` the reference the controlled turbines share. Unsaturated turbines need
    ``alpha_i r + u = P_dem_i``, saturated ones ``alpha_i r = P_dem_i``, and the alphas sum to 1:
    ``u = (sum P_dem - r) / n_unsaturated``. When the law will reset u (no turbine saturated or
    out of control), u = 0 and alpha is the demands' shares. Negative shares are clipped and
    the rest renormalised (then not exactly bumpless). None when nothing can be solved (no
    controlled turbine, r = 0, or no demand at all).
    """
    d = [float(x) for x in p_dem_w]
    n = len(d)
    sat = [bool(s) for s in saturated]
    ctrl = [bool(c) for c in controlled]
    if len(sat) != n or len(ctrl) != n:
        raise ValueError(f"saturated and controlled must have {n} entries")
    r = float(reference_w)
    if not any(ctrl) or not (r > 0.0) or not math.isfinite(r):
        return None
    unsat = [i for i in range(n) if ctrl[i] and not sat[i]]
    resets = len(unsat) == n  # every turbine controlled and none saturated
    if resets:
        u = 0.0
    elif unsat:
        u = (math.fsum(d[i] for i in range(n) if ctrl[i]) - r) / len(unsat)
    else:
        u = float(integrator_w)  # held: no turbine takes the correction anyway
    alpha = []
    for i in range(n):
        if not ctrl[i]:
            alpha.append(0.0)
        elif sat[i] or resets:
            alpha.append(max(d[i] / r, 0.0))
        else:
            alpha.append(max((d[i] - u) / r, 0.0))
    total = math.fsum(alpha)
    if total <= 0.0:
        return None
    return tuple(a / total for a in alpha), u


class AlphaBlend:
    """Moves alpha linearly from a start to a target over ``ramp_s`` (of farm time)."""

    def __init__(self, alpha: Sequence[float]) -> None:
        self._start = tuple(float(a) for a in alpha)
        self._target = self._start
        self._ramp_s = 0.0
        self._elapsed_s = 0.0

    @property
    def target(self) -> tuple[float, ...]:
        return self._target

    @property
    def active(self) -> bool:
        return self._elapsed_s < self._ramp_s

    def start(self, start: Sequence[float], target: Sequence[float], ramp_s: float) -> None:
        if not is_finite_number(ramp_s) or ramp_s < 0.0:
            raise ValueError(f"ramp_s must be a finite number >= 0, got {ramp_s!r}")
        self._start = tuple(float(a) for a in start)
        self._target = tuple(float(a) for a in target)
        if len(self._start) != len(self._target):
            raise ValueError("start and target must have the same length")
        self._ramp_s = float(ramp_s)
        self._elapsed_s = 0.0

    def value(self) -> tuple[float, ...]:
        if self._ramp_s <= 0.0 or self._elapsed_s >= self._ramp_s:
            return self._target
        f = self._elapsed_s / self._ramp_s
        blended = [a + (b - a) * f for a, b in zip(self._start, self._target)]
        total = math.fsum(blended)
        return tuple(x / total for x in blended)

    def advance(self, dt_s: float) -> tuple[float, ...]:
        """Alpha for this tick, then move on by ``dt_s``."""
        alpha = self.value()
        self._elapsed_s += float(dt_s)
        return alpha
