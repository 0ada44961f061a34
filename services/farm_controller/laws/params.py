"""The farm controller's settings (:class:`FarmControllerParams`): what every law is built
from, checked once. A law reads what applies to it (``n_turbines``, ``dt_s``, ``rated_power_w``
and ``k_i_per_s`` for any; the ``closed_loop_aw`` fields for that law)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from windfarm_apc.base.dtu10mw import RATED_POWER_W
from windfarm_apc.base.farm_laws import DEFAULT_LAW, check_law_name
from windfarm_apc_services.farm_controller.laws.checks import is_finite_number, validated_alpha

#: ``closed_loop_aw`` asks an unsaturated turbine for at most this fraction below its available
#: power while others have room, so a lull does not cut its output at once (docs/farm-control.md,
#: "Targets"); the last fraction is used only when the farm needs it.
DEFAULT_HEADROOM_FRACTION = 0.05
#: ``closed_loop_aw``: a turbine sent towards a target that has not moved towards it for this
#: long is no longer taken to be on its way (a mode II rotor accelerating moves every tick).
DEFAULT_STALL_TIME_S = 1.0
#: ``closed_loop_aw``: a turbine moving towards its last demand and further than this from it
#: is on its way there (the noise floor of the power measurement).
DEFAULT_LAG_TOLERANCE_W = 1e-4 * RATED_POWER_W
#: ``closed_loop_aw``: the demand ramps a DTU 10 MW follows sample by sample (README, step test:
#: +138..147 / -657 kW/s in mode II), what the fill expects of a turbine on its way.
DEFAULT_TURBINE_RAMP_UP_W_S = 140e3
DEFAULT_TURBINE_RAMP_DOWN_W_S = 650e3
#: ``closed_loop_aw``: the fastest a demand sent to one turbine falls [W/s] (from the lower of its
#: last demand and its power). Sent the whole of a down-step at once, a DTU 10 MW sheds at its
#: 650 kW/s by pitching at its 10 deg/s limit, the pitch overshoots and the thrust swings
#: negative (-200 kN on setpoint-steps, seed 1): the largest thrust cycle of the run.
#: docs/farm-control.md, "Fatigue", has the measurements and the trade-off this value is read from.
DEFAULT_DEMAND_RAMP_DOWN_W_S: float | None = 450e3
#: ``closed_loop_aw``: the fastest power is moved from one turbine to another while the farm's
#: total is right [W/s per turbine] (None: at once, as the fill has it). docs/farm-control.md,
#: "Fatigue".
DEFAULT_REDISTRIBUTION_RATE_W_S: float | None = 20e3
ALPHA_MODES = ("fixed", "available")
#: ``alpha_mode="available"``: the time constant of the shares' lag towards the available-power
#: proportions (docs/farm-control.md, "Shares that follow the available power").
DEFAULT_ALPHA_TIME_CONSTANT_S = 10.0


@dataclass(frozen=True)
class FarmControllerParams:
    """Farm controller settings; ``alpha=None`` means the uniform distribution 1/N. ``law``: a
    name of ``windfarm_apc.base.farm_laws`` (built-in, entry point or ``module:Class``)."""

    n_turbines: int
    dt_s: float
    alpha: tuple[float, ...] | None = None
    integrator_gain_per_s: float | None = None  # None: K_I = 1 / (N dt)
    rated_power_w: float = RATED_POWER_W  # per turbine; demands are clipped to [0, rated]
    law: str = DEFAULT_LAW
    headroom_fraction: float = (
        DEFAULT_HEADROOM_FRACTION  # closed_loop_aw: kept while others have room
    )
    stall_time_s: float = DEFAULT_STALL_TIME_S  # closed_loop_aw: a ramp that does not move
    lag_tolerance_w: float = DEFAULT_LAG_TOLERANCE_W  # closed_loop_aw: |P_dem - P_gen| on the way
    turbine_ramp_up_w_s: float = DEFAULT_TURBINE_RAMP_UP_W_S  # closed_loop_aw
    turbine_ramp_down_w_s: float = DEFAULT_TURBINE_RAMP_DOWN_W_S  # closed_loop_aw
    # closed_loop_aw: the fastest a demand falls [W/s]; None: as the fill has it
    demand_ramp_down_w_s: float | None = DEFAULT_DEMAND_RAMP_DOWN_W_S
    # closed_loop_aw: power moved between turbines while the total is right [W/s]; None: at once
    redistribution_rate_w_s: float | None = DEFAULT_REDISTRIBUTION_RATE_W_S
    alpha_mode: str = "fixed"  # "available": the shares follow each turbine's available power
    alpha_time_constant_s: float = DEFAULT_ALPHA_TIME_CONSTANT_S  # alpha_mode "available"
    saturation_gain: bool = False  # closed_loop: K_I N / (N - n_sat)

    def __post_init__(self) -> None:
        if isinstance(self.n_turbines, bool) or not isinstance(self.n_turbines, int | np.integer):
            raise ValueError(f"n_turbines must be an integer, got {self.n_turbines!r}")
        if self.n_turbines < 1:
            raise ValueError(f"n_turbines must be >= 1, got {self.n_turbines}")
        object.__setattr__(self, "n_turbines", int(self.n_turbines))
        if not is_finite_number(self.dt_s) or self.dt_s <= 0.0:
            raise ValueError(f"dt_s must be a finite number > 0, got {self.dt_s!r}")
        if self.alpha is None:
            alpha = tuple(1.0 / self.n_turbines for _ in range(self.n_turbines))
        else:
            alpha = validated_alpha(self.alpha, self.n_turbines)
        object.__setattr__(self, "alpha", alpha)
        if self.integrator_gain_per_s is not None and (
            not is_finite_number(self.integrator_gain_per_s) or self.integrator_gain_per_s <= 0.0
        ):
            raise ValueError(
                "integrator_gain_per_s must be None or a finite number > 0, "
                f"got {self.integrator_gain_per_s!r}"
            )
        if not is_finite_number(self.rated_power_w) or self.rated_power_w <= 0.0:
            raise ValueError(
                f"rated_power_w must be a finite number > 0, got {self.rated_power_w!r}"
            )
        if not is_finite_number(self.headroom_fraction) or not 0.0 <= self.headroom_fraction < 1.0:
            raise ValueError(f"headroom_fraction must be in [0, 1), got {self.headroom_fraction!r}")
        if not is_finite_number(self.lag_tolerance_w) or self.lag_tolerance_w <= 0.0:
            raise ValueError(
                f"lag_tolerance_w must be a finite number > 0, got {self.lag_tolerance_w!r}"
            )
        if not is_finite_number(self.stall_time_s) or self.stall_time_s <= 0.0:
            raise ValueError(f"stall_time_s must be a finite number > 0, got {self.stall_time_s!r}")
        for name in ("turbine_ramp_up_w_s", "turbine_ramp_down_w_s"):
            value = getattr(self, name)
            if not is_finite_number(value) or value <= 0.0:
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        for name in ("demand_ramp_down_w_s", "redistribution_rate_w_s"):
            value = getattr(self, name)
            if value is not None and (not is_finite_number(value) or value <= 0.0):
                raise ValueError(f"{name} must be None or a finite number > 0, got {value!r}")
        check_law_name(self.law)
        if self.alpha_mode not in ALPHA_MODES:
            raise ValueError(
                f"alpha_mode must be one of {', '.join(ALPHA_MODES)}; got {self.alpha_mode!r}"
            )
        if not is_finite_number(self.alpha_time_constant_s) or self.alpha_time_constant_s <= 0.0:
            raise ValueError(
                "alpha_time_constant_s must be a finite number > 0, "
                f"got {self.alpha_time_constant_s!r}"
            )
        if not isinstance(self.saturation_gain, bool):
            raise ValueError(f"saturation_gain must be a boolean, got {self.saturation_gain!r}")
        if self.saturation_gain and self.law != "closed_loop":
            raise ValueError(
                "saturation_gain applies to law closed_loop only (closed_loop_aw's fill hands "
                f"the correction to the unsaturated turbines already); got law {self.law!r}"
            )

    @property
    def k_i_per_s(self) -> float:
        """Integrator gain K_I in 1/s (the study's 1/(N dt) unless set)."""
        if self.integrator_gain_per_s is not None:
            return float(self.integrator_gain_per_s)
        return 1.0 / (self.n_turbines * self.dt_s)
