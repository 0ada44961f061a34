"""A wind power plant (WPP) controller in the style of IEC 61400-27-1: a plant-level PI.

Pure core: no I/O, no clock; ``dt_s`` is passed in. A farm law (``laws/protocol.py``): the
law ``plant_pi`` is :class:`PlantPI`, built from the farm controller's settings with the default
gains; :class:`PlantPIController` takes its own (:class:`PlantPIParams`).

Structure. IEC 61400-27-1 (electrical simulation models of wind power generation) gives a
generic WPP control model whose active power part is: the plant's power reference passes a
ramp-rate limiter; the power measured at the point of connection (filtered by a first-order
lag) is subtracted from it; a PI controller (with a feed-forward of the reference) acts on
that error; its output is limited to the plant's range, with the integrator frozen while the
output sits at a limit (anti-windup); and the output is the active power reference the
plant's turbines are sent. This class follows that structure, in discrete time:

    r_ramp[k] = r_ramp[k-1] + clip(r[k] - r_ramp[k-1], -R_down dt, R_up dt)    ramp limiter
    P_f[k]    = P_f[k-1] + dt / (T_f + dt) (P_pcc[k] - P_f[k-1])                 (T_f = 0: P_f = P_pcc)
    e[k]      = r_ramp[k] - P_f[k],            P_pcc[k] = sum_i P_gen_i[k]
    v[k]      = K_ff r_ramp[k] + K_P e[k] + I[k-1] + K_I e[k] dt                 unlimited output
    u[k]      = clip(v[k], P_min, P_max),      P_min = 0, P_max = installed capacity
    I[k]      = I[k-1] + K_I e[k] dt           unless v[k] is beyond a limit and e[k] pushes it
                                               further out: then I[k] = I[k-1] (frozen)
    P_dem_i[k] = clip(alpha_i u[k], 0, rated)                                   dispatch by alpha

Here the point of connection is the sum of the turbines' generated powers (no collector grid
losses are modelled) and the dispatch of the plant reference to the turbines is the study's
alpha (IEC 61400-27-1 leaves the dispatch to the plant; an even or capacity-weighted split is
common).

Default gains. With the feed-forward K_ff = 1 and turbines that follow their demands within
a tick or two, the farm power is about u, so the error obeys (1 + K_P) de/dt = -K_I e: a first
order response with time constant tau = (1 + K_P) / K_I. The defaults K_P = 0.2, K_I = 0.3/s
give tau = 4 s, a plant-level loop a few times slower than the turbines' power response (the
DTU 10 MW turbines reach a demand within a second or two; README, step test), as plant
controllers are tuned so that they do not fight the turbines' own control. The reference
ramp limit defaults to 0.5 MW/s both ways (about 1.7 % of the 30 MW installed per second),
near what the three turbines follow upwards together (3 x 140 kW/s), and the measurement
filter is off (T_f = 0: the simulator's measurement is noise-free).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from windfarm_apc.base.dtu10mw import RATED_POWER_W
from windfarm_apc_services.farm_controller.laws.checks import validated_alpha
from windfarm_apc_services.farm_controller.laws.params import FarmControllerParams
from windfarm_apc_services.farm_controller.laws.protocol import FarmTick, LawStep

LAW_NAME = "plant_pi"
DEFAULT_KP = 0.2  # [-]
DEFAULT_KI_PER_S = 0.3  # [1/s]; tau = (1 + K_P) / K_I = 4 s
DEFAULT_RAMP_W_S = 0.5e6  # reference ramp limit, up and down [W/s]


@dataclass(frozen=True)
class PlantPIParams:
    """Settings of :class:`PlantPIController`; ``alpha=None`` is the uniform split 1/N."""

    n_turbines: int
    dt_s: float
    alpha: tuple[float, ...] | None = None
    kp: float = DEFAULT_KP
    ki_per_s: float = DEFAULT_KI_PER_S
    feed_forward_gain: float = 1.0  # K_ff: the reference's share passed straight through
    ramp_up_w_s: float = DEFAULT_RAMP_W_S  # R_up; math.inf: no limit
    ramp_down_w_s: float = DEFAULT_RAMP_W_S  # R_down; math.inf: no limit
    filter_time_constant_s: float = 0.0  # T_f of the measurement filter; 0: none
    rated_power_w: float = RATED_POWER_W  # per turbine
    freeze_at_limits: bool = True  # the anti-windup; False only to show what it prevents

    def __post_init__(self) -> None:
        if (
            isinstance(self.n_turbines, bool)
            or not isinstance(self.n_turbines, int)
            or self.n_turbines < 1
        ):
            raise ValueError(f"n_turbines must be an integer >= 1, got {self.n_turbines!r}")
        for name in ("dt_s", "rated_power_w", "ramp_up_w_s", "ramp_down_w_s"):
            value = getattr(self, name)
            if not isinstance(value, int | float) or math.isnan(value) or value <= 0.0:
                raise ValueError(f"{name} must be a number > 0, got {value!r}")
        for name in ("kp", "ki_per_s", "feed_forward_gain", "filter_time_constant_s"):
            value = getattr(self, name)
            if not isinstance(value, int | float) or not math.isfinite(value) or value < 0.0:
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        alpha = (
            tuple(1.0 / self.n_turbines for _ in range(self.n_turbines))
            if self.alpha is None
            else validated_alpha(self.alpha, self.n_turbines)
        )
        object.__setattr__(self, "alpha", alpha)

    @property
    def installed_w(self) -> float:
        """P_max, the output limit: the installed capacity."""
        return self.n_turbines * self.rated_power_w


class PlantPIController:
    """IEC 61400-27-1-style plant PI (module docstring); call :meth:`step` once per tick."""

    def __init__(self, params: PlantPIParams) -> None:
        self._p = params
        self._integrator_w = 0.0
        self._ramped_w: float | None = None  # None until the first tick (bumpless start)
        self._filtered_w: float | None = None

    @property
    def params(self) -> PlantPIParams:
        return self._p

    @property
    def integrator_w(self) -> float:
        return self._integrator_w

    @property
    def ramped_reference_w(self) -> float | None:
        return self._ramped_w

    def step(self, tick: FarmTick) -> LawStep:
        """One tick: the plant reference and the turbines' powers of tick k -> P_dem[k].

        The saturation flags, available powers, applied demands and freshness are not used (a
        plant controller sees the power at the point of connection only); an incomplete
        measurement holds I this tick (mode ``frozen``), as the farm's own law does. It
        dispatches by the tick's alpha.
        """
        p = self._p
        dt = float(tick.dt_s)
        r = float(tick.reference_w)
        p_pcc = math.fsum(float(x) for x in tick.p_gen_w)

        # ramp-rate limiter on the reference; it starts from the measured power (bumpless)
        if self._ramped_w is None:
            self._ramped_w = p_pcc
        step = min(max(r - self._ramped_w, -p.ramp_down_w_s * dt), p.ramp_up_w_s * dt)
        self._ramped_w += step
        r_ramp = self._ramped_w
        # measurement filter at the point of connection
        if self._filtered_w is None or p.filter_time_constant_s == 0.0:
            self._filtered_w = p_pcc
        else:
            self._filtered_w += dt / (p.filter_time_constant_s + dt) * (p_pcc - self._filtered_w)
        error_w = r_ramp - self._filtered_w

        candidate = self._integrator_w + p.ki_per_s * error_w * dt
        unlimited = p.feed_forward_gain * r_ramp + p.kp * error_w + candidate
        u = min(max(unlimited, 0.0), p.installed_w)
        pushing_out = (unlimited > p.installed_w and error_w > 0.0) or (
            unlimited < 0.0 and error_w < 0.0
        )
        if not tick.measurement_complete:
            mode = "frozen"
        elif pushing_out and p.freeze_at_limits:
            mode = "held"  # output at its limit: the integrator is frozen (anti-windup)
        else:
            self._integrator_w = candidate
            mode = "integrating"

        alpha = [float(a) for a in tick.alpha]
        p_dem = tuple(min(max(a * u, 0.0), p.rated_power_w) for a in alpha)
        correction = tuple(d - a * r for d, a in zip(p_dem, alpha))
        return LawStep(p_dem, mode, self._integrator_w, correction)


class PlantPI(PlantPIController):
    """The law ``plant_pi``: :class:`PlantPIController` with the default gains, built from the
    farm controller's settings."""

    name = LAW_NAME

    def __init__(self, params: FarmControllerParams) -> None:
        super().__init__(
            PlantPIParams(
                n_turbines=params.n_turbines,
                dt_s=params.dt_s,
                alpha=params.alpha,
                rated_power_w=params.rated_power_w,
            )
        )
