"""The study's literal law (Gonzalez Silva et al., TORQUE 2022, section 2.2; docs/physics.md,
"Farm controller law"):

    P_dem_i[k] = alpha_i r[k] + du_i[k],           sum(alpha_i) = 1
    u[k]       = u[k-1] + K_I e[k] dt,             e[k] = r[k] - sum_i P_gen_i[k]
    du_i[k]    = u[k] if turbine i is not saturated, else 0
    K_I        = 1 / (N dt)                        (one-sample-delay plant, docs/physics.md)

The integrator is held (anti-windup) while every turbine is saturated and reset to zero while
none is. No gain scheduling on the number of saturated turbines: the study leaves it out on
purpose, so with n_sat saturated turbines the error shrinks by a factor n_sat/N per tick
instead of vanishing in one tick. ``saturation_gain``: ``K_I N / (N - n_sat)`` while
0 < n_sat < N, so the correction on the unsaturated turbines removes the error in one tick
again.
"""

from __future__ import annotations

from windfarm_apc_services.farm_controller.laws.params import FarmControllerParams
from windfarm_apc_services.farm_controller.laws.protocol import FarmTick, LawStep


class ClosedLoop:
    """``closed_loop`` (module docstring)."""

    name = "closed_loop"

    def __init__(self, params: FarmControllerParams) -> None:
        self._params = params
        self._integrator_w = 0.0

    @property
    def integrator_w(self) -> float:
        return self._integrator_w

    def reset(self, integrator_w: float) -> None:
        self._integrator_w = float(integrator_w)

    def step(self, tick: FarmTick) -> LawStep:
        p = self._params
        n = tick.n_turbines
        sat = [bool(s) for s in tick.saturated]
        n_saturated = sum(sat)
        if not tick.measurement_complete:
            mode = "frozen"
        elif n_saturated == 0:
            self._integrator_w = 0.0
            mode = "reset"
        elif n_saturated == n:
            mode = "held"  # anti-windup: no turbine could take more anyway
        else:
            gain = p.k_i_per_s
            if p.saturation_gain:  # the correction acts on N - n_sat turbines only
                gain *= n / (n - n_saturated)
            self._integrator_w += gain * tick.error_w * float(tick.dt_s)
            mode = "integrating"
        u = self._integrator_w
        correction = tuple(0.0 if s else u for s in sat)
        r = tick.reference_w
        alpha = [float(a) for a in tick.alpha]
        raw = [a * r + du for a, du in zip(alpha, correction, strict=True)]
        return LawStep(raw, mode, self._integrator_w, correction)
