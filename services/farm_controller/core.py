"""Wind farm power-tracking controller of the reference study (its section 2.2; docs/physics.md,
"Farm controller law").

Pure core: no I/O, no clock. The caller passes the farm reference and the turbine statuses of
tick k and gets the demanded powers for tick k back:

    P_dem_i[k] = alpha_i r[k] + du_i[k],           sum(alpha_i) = 1
    u[k]       = u[k-1] + K_I e[k] dt,             e[k] = r[k] - sum_i P_gen_i[k]
    du_i[k]    = u[k] if turbine i is not saturated, else 0
    K_I        = 1 / (N dt)                        (one-sample-delay plant, docs/physics.md)

The integrator is held (anti-windup) while every turbine is saturated and reset to zero while
none is. No gain scheduling on the number of saturated turbines: the study leaves it out on
purpose, so with n_sat saturated turbines the error shrinks by a factor n_sat/N per tick
instead of vanishing in one tick.

Two comparison laws of the study's Table 3 share the interface: ``"open_loop"`` (case 0,
``P_dem_i = alpha_i r``) and ``"greedy"`` (case 4, every turbine asked for its rated power).

``"closed_loop_aw"`` is the farm's default law for operation (the study's structure, made safe
against windup; docs/farm-control.md has the equations and why):

- **Targets that know the limits.** ``T_i = clip(alpha_i lambda, 0, cap_i)`` with one
  ``lambda`` such that ``sum T_i = r + C`` (a water-fill): a turbine that cannot take its share
  (saturated: its measured power; otherwise its available power, less a headroom while others
  have room) passes the rest to the others in the same tick, so a setpoint change is carried
  by the feed-forward, not by an integrator. When even the caps fall short (a lull near the
  farm's limit) every turbine is asked past its estimate, the saturated ones their
  ``alpha_i (r + C)`` as in the study's law: their saturation flags say what they can make.
- **A transition within reach.** What each turbine makes next tick is the same fill within
  one tick of the ramps it can follow; the others make up for a turbine still on its way,
  which is sent its target so that it ramps as fast as it can. A step down that even every
  turbine at its down-reach overshoots brings them all down, the saturated ones too.
- **A disturbance observer for C.** ``C = sum c_i``; each ``c_i`` tends to the gap between
  what turbine i was asked and what it made (``c_i += g (gap_i - c_i)``, ``g = N K_I dt``)
  while it follows, held while it is on its way or its status is old: no reference kick, no
  windup, bounded by the installed capacity; it starts at 0 from the measured state.

The shares alpha (every law): ``alpha_mode="fixed"`` keeps the scenario's alpha (the study's).
``alpha_mode="available"`` makes them follow each turbine's available power A_i:

    a_i*[k] = (1 - sum_{j unknown} alpha_j) A_i[k] / sum_{j known} A_j[k]   (A_i known)
            = alpha_i                                                 (A_i None: its fixed share)
    a_i[k]  = a_i[k-1] + (1 - exp(-dt / tau)) (a_i*[k] - a_i[k-1]),     tau = alpha_time_constant_s

over the turbines whose fixed alpha (the supervisor's, renormalised over the controlled ones)
is positive; the shares sum to 1 because both terms do. The lag makes them bumpless: they start
from the alpha in force (``reset_shares``) and move at most ``dt/tau`` of the way per tick.
``saturation_gain`` (``closed_loop`` only): ``K_I N / (N - n_sat)`` while 0 < n_sat < N, so the
correction on the unsaturated turbines removes the error in one tick again.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from windfarm_apc.base.dtu10mw import RATED_POWER_W

LAWS = ("closed_loop", "closed_loop_aw", "open_loop", "greedy")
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
#: ... and "no net way" is less than this fraction of the ramp rate it is expected to follow.
STALL_RATE_FRACTION = 0.01
#: ``closed_loop_aw``: the demand ramps a DTU 10 MW follows sample by sample (README, step test:
#: +138..147 / -657 kW/s in mode II), what the fill expects of a turbine on its way.
DEFAULT_TURBINE_RAMP_UP_W_S = 140e3
DEFAULT_TURBINE_RAMP_DOWN_W_S = 650e3
ALPHA_SUM_TOLERANCE = 1e-6
ALPHA_MODES = ("fixed", "available")
#: ``alpha_mode="available"``: the time constant of the shares' lag towards the available-power
#: proportions (docs/farm-control.md, "Shares that follow the available power").
DEFAULT_ALPHA_TIME_CONSTANT_S = 10.0


def _validated_alpha(alpha: Sequence[float], n_turbines: int) -> tuple[float, ...]:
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


@dataclass(frozen=True)
class FarmControllerParams:
    """Farm controller settings; ``alpha=None`` means the uniform distribution 1/N."""

    n_turbines: int
    dt_s: float
    alpha: tuple[float, ...] | None = None
    integrator_gain_per_s: float | None = None  # None: K_I = 1 / (N dt)
    rated_power_w: float = RATED_POWER_W  # per turbine; demands are clipped to [0, rated]
    law: str = "closed_loop"
    headroom_fraction: float = (
        DEFAULT_HEADROOM_FRACTION  # closed_loop_aw: kept while others have room
    )
    stall_time_s: float = DEFAULT_STALL_TIME_S  # closed_loop_aw: a ramp that does not move
    lag_tolerance_w: float = DEFAULT_LAG_TOLERANCE_W  # closed_loop_aw: |P_dem - P_gen| on the way
    turbine_ramp_up_w_s: float = DEFAULT_TURBINE_RAMP_UP_W_S  # closed_loop_aw
    turbine_ramp_down_w_s: float = DEFAULT_TURBINE_RAMP_DOWN_W_S  # closed_loop_aw
    alpha_mode: str = "fixed"  # "available": the shares follow each turbine's available power
    alpha_time_constant_s: float = DEFAULT_ALPHA_TIME_CONSTANT_S  # alpha_mode "available"
    saturation_gain: bool = False  # closed_loop: K_I N / (N - n_sat)

    def __post_init__(self) -> None:
        if isinstance(self.n_turbines, bool) or not isinstance(self.n_turbines, int | np.integer):
            raise ValueError(f"n_turbines must be an integer, got {self.n_turbines!r}")
        if self.n_turbines < 1:
            raise ValueError(f"n_turbines must be >= 1, got {self.n_turbines}")
        object.__setattr__(self, "n_turbines", int(self.n_turbines))
        if not _is_finite_number(self.dt_s) or self.dt_s <= 0.0:
            raise ValueError(f"dt_s must be a finite number > 0, got {self.dt_s!r}")
        if self.alpha is None:
            alpha = tuple(1.0 / self.n_turbines for _ in range(self.n_turbines))
        else:
            alpha = _validated_alpha(self.alpha, self.n_turbines)
        object.__setattr__(self, "alpha", alpha)
        if self.integrator_gain_per_s is not None and (
            not _is_finite_number(self.integrator_gain_per_s) or self.integrator_gain_per_s <= 0.0
        ):
            raise ValueError(
                "integrator_gain_per_s must be None or a finite number > 0, "
                f"got {self.integrator_gain_per_s!r}"
            )
        if not _is_finite_number(self.rated_power_w) or self.rated_power_w <= 0.0:
            raise ValueError(
                f"rated_power_w must be a finite number > 0, got {self.rated_power_w!r}"
            )
        if not _is_finite_number(self.headroom_fraction) or not 0.0 <= self.headroom_fraction < 1.0:
            raise ValueError(f"headroom_fraction must be in [0, 1), got {self.headroom_fraction!r}")
        if not _is_finite_number(self.lag_tolerance_w) or self.lag_tolerance_w <= 0.0:
            raise ValueError(
                f"lag_tolerance_w must be a finite number > 0, got {self.lag_tolerance_w!r}"
            )
        if not _is_finite_number(self.stall_time_s) or self.stall_time_s <= 0.0:
            raise ValueError(f"stall_time_s must be a finite number > 0, got {self.stall_time_s!r}")
        for name in ("turbine_ramp_up_w_s", "turbine_ramp_down_w_s"):
            value = getattr(self, name)
            if not _is_finite_number(value) or value <= 0.0:
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        if self.law not in LAWS:
            raise ValueError(f"law must be one of {', '.join(LAWS)}; got {self.law!r}")
        if self.alpha_mode not in ALPHA_MODES:
            raise ValueError(
                f"alpha_mode must be one of {', '.join(ALPHA_MODES)}; got {self.alpha_mode!r}"
            )
        if not _is_finite_number(self.alpha_time_constant_s) or self.alpha_time_constant_s <= 0.0:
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


@dataclass(frozen=True)
class FarmControllerOutput:
    """Demands for tick k plus the terms worth plotting."""

    p_dem_w: tuple[float, ...]
    error_w: float  # e[k] = r[k] - sum P_gen[k]
    integrator_w: float  # u[k] after this step
    n_saturated: int
    correction_w: tuple[float, ...]  # du given to each turbine (0 for saturated ones)
    law: str
    integrator_mode: str  # "integrating" | "held" (all saturated) | "reset" (none) | "off"
    reference_w: float
    p_farm_w: float  # sum P_gen[k]
    alpha: tuple[float, ...] = ()  # the shares used this tick (the fixed alpha unless adaptive)


class FarmController:
    """The study's farm controller; call :meth:`step` once per tick with that tick's dt."""

    def __init__(self, params: FarmControllerParams) -> None:
        if not isinstance(params, FarmControllerParams):
            raise ValueError(f"params must be a FarmControllerParams, got {type(params).__name__}")
        self._params = params
        self._integrator_w = 0.0
        # closed_loop_aw: whether each turbine was saturated or sent a target beyond its reach
        # last tick, what it was sent, its power then
        self._last_saturated: np.ndarray | None = None
        self._last_ramping: np.ndarray | None = None
        self._last_demand_w: np.ndarray | None = None
        self._last_power_w: np.ndarray | None = None
        self._correction_w = np.zeros(params.n_turbines)  # c_i, C = sum c_i
        self._lag_window_s = np.zeros(params.n_turbines)  # how long each has lagged so far
        self._lag_start_w = np.zeros(params.n_turbines)  # its power when that window began
        self._lag_direction = np.zeros(params.n_turbines)  # the side its demand was on
        self._shares = np.asarray(params.alpha, dtype=float)  # alpha_mode "available": a_i

    @property
    def params(self) -> FarmControllerParams:
        return self._params

    @property
    def alpha(self) -> tuple[float, ...]:
        return self._params.alpha  # type: ignore[return-value]

    @property
    def shares(self) -> tuple[float, ...]:
        """The shares in force: the fixed alpha, or with ``alpha_mode="available"`` the
        lagged available-power shares of the last step."""
        if self._params.alpha_mode == "fixed":
            return self.alpha
        return tuple(float(a) for a in self._shares)

    def reset_shares(self, shares: Sequence[float]) -> None:
        """``alpha_mode="available"``: the shares start again from ``shares`` (the alpha in
        force when the live set changes, so the demands in force stay as they are)."""
        self._shares = np.asarray(_validated_alpha(shares, self._params.n_turbines), dtype=float)

    @property
    def integrator_w(self) -> float:
        """Integrator state u (W)."""
        return self._integrator_w

    def reset(self, integrator_w: float = 0.0) -> None:
        """Set the integrator state, e.g. to resume a restarted controller where it was."""
        if not _is_finite_number(integrator_w):
            raise ValueError(f"integrator_w must be a finite number, got {integrator_w!r}")
        self._integrator_w = float(integrator_w)

    def resume(
        self,
        p_dem_w: Sequence[float],
        p_gen_w: Sequence[float],
        saturated: Sequence[bool],
        following: Sequence[bool],
    ) -> None:
        """``closed_loop_aw`` taking over a running farm (a restarted controller): the demands
        the turbines apply now are taken as this law's last ones, and each ``following``
        turbine's gap between its demand and its power as the correction it needs, so the next
        step asks the same of every turbine. The others start as on their way (no correction).
        The other laws keep no such state (the study's resumes through ``bumpless_alpha``)."""
        n = self._params.n_turbines
        demand = np.clip(
            np.asarray(_finite_vector(p_dem_w, n, "p_dem_w")), 0.0, self._params.rated_power_w
        )
        power = np.asarray(_finite_vector(p_gen_w, n, "p_gen_w"))
        sat = np.asarray(_bool_vector(saturated, n))
        follows = np.asarray(_bool_vector(following, n, "following")) & ~sat
        self._last_demand_w = demand
        self._last_power_w = power
        self._last_saturated = sat
        self._last_ramping = ~follows & ~sat
        self._correction_w = np.where(follows, demand - power, 0.0)
        self._integrator_w = float(np.sum(self._correction_w))
        self._lag_window_s = np.zeros(n)
        self._lag_start_w = power.copy()
        self._lag_direction = np.zeros(n)

    def set_alpha(self, alpha: Sequence[float]) -> None:
        """Switch the nominal distribution bumplessly: the integrator state is kept."""
        self._params = dataclasses.replace(self._params, alpha=tuple(alpha))

    def step(
        self,
        reference_w: float,
        p_gen_w: Sequence[float],
        saturated: Sequence[bool],
        dt_s: float | None = None,
        *,
        freeze_integrator: bool = False,
        available_w: Sequence[float | None] | None = None,
        new_status: Sequence[bool] | None = None,
        applied_w: Sequence[float | None] | None = None,
    ) -> FarmControllerOutput:
        """One tick: the farm reference r[k] and the statuses of tick k -> P_dem[k].

        ``dt_s`` overrides the nominal step for this tick (a late tick integrates longer);
        K_I stays the one from the parameters. ``freeze_integrator`` keeps u as it is this tick
        (mode ``"frozen"``; the correction still applies): for a tick whose farm power
        measurement is incomplete, so a missing turbine does not wind the integrator up.
        ``available_w``: each turbine's available power (None where unknown: rated is assumed),
        the cap ``closed_loop_aw`` gives an unsaturated turbine; the other laws ignore it.
        ``new_status``: per turbine, whether its status is of this tick (False: an older one
        used again, e.g. a late agent); ``closed_loop_aw`` reads no gap from a repeated power.
        ``applied_w``: per turbine, the demand its controller applied last tick (its status's
        ``p_dem_w``; None where unknown): ``closed_loop_aw`` reads each turbine's gap against
        it rather than against what it sent, so a demand that came too late to be applied (a
        real-time tick stepped on the clock) is not read as a disturbance. In the one-sample
        loop the two are the same.
        """
        p = self._params
        n = p.n_turbines
        if not _is_finite_number(reference_w) or reference_w < 0.0:
            raise ValueError(f"reference_w must be a finite number >= 0, got {reference_w!r}")
        if dt_s is None:
            dt_s = p.dt_s
        elif not _is_finite_number(dt_s) or dt_s <= 0.0:
            raise ValueError(f"dt_s must be a finite number > 0, got {dt_s!r}")
        p_gen = _finite_vector(p_gen_w, n, "p_gen_w")
        sat = _bool_vector(saturated, n)

        r = float(reference_w)
        p_farm_w = math.fsum(p_gen)
        error_w = r - p_farm_w
        n_saturated = sum(sat)
        alpha = p.alpha
        assert alpha is not None
        if p.alpha_mode == "available":
            alpha = self._advance_shares(available_w, float(dt_s))

        if p.law == "closed_loop":
            if freeze_integrator:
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
                self._integrator_w += gain * error_w * float(dt_s)
                mode = "integrating"
            u = self._integrator_w
            correction = tuple(0.0 if s else u for s in sat)
            raw = [a * r + du for a, du in zip(alpha, correction, strict=True)]
        elif p.law == "closed_loop_aw":
            new = (
                np.ones(n, dtype=bool)
                if new_status is None
                else np.asarray(_bool_vector(new_status, n, "new_status"))
            )
            raw, mode = self._step_anti_windup(
                alpha,
                r,
                p_gen,
                sat,
                float(dt_s),
                freeze_integrator,
                _available_vector(available_w, n, p.rated_power_w),
                new,
                _optional_vector(applied_w, n, "applied_w"),
            )
            correction = tuple(d - a * r for d, a in zip(raw, alpha))
        elif p.law == "open_loop":
            mode = "off"
            correction = (0.0,) * n
            raw = [a * r for a in alpha]
        else:  # greedy
            mode = "off"
            correction = (0.0,) * n
            raw = [p.rated_power_w] * n

        p_dem = tuple(min(max(x, 0.0), p.rated_power_w) for x in raw)
        return FarmControllerOutput(
            p_dem_w=p_dem,
            error_w=error_w,
            integrator_w=self._integrator_w,
            n_saturated=n_saturated,
            correction_w=correction,
            law=p.law,
            integrator_mode=mode,
            reference_w=r,
            p_farm_w=p_farm_w,
            alpha=tuple(float(a) for a in alpha),
        )

    def _advance_shares(self, available_w, dt_s: float) -> tuple[float, ...]:
        """``alpha_mode="available"``: move the shares towards the available-power proportions
        (module docstring) and return them."""
        p = self._params
        target = available_shares(p.alpha, available_w)
        step = 1.0 - math.exp(-dt_s / p.alpha_time_constant_s)
        shares = np.maximum(self._shares + step * (target - self._shares), 0.0)
        self._shares = shares / float(np.sum(shares))
        return tuple(float(a) for a in self._shares)

    def _step_anti_windup(
        self,
        alpha_in_force: Sequence[float],
        r: float,
        p_gen: tuple[float, ...],
        sat: tuple[bool, ...],
        dt_s: float,
        freeze: bool,
        available: np.ndarray,
        new_status: np.ndarray,
        applied: np.ndarray | None = None,
    ) -> tuple[list[float], str]:
        """``closed_loop_aw`` (module docstring): targets water-filled against what each turbine
        can make, the next tick's fill within each turbine's reach, and the correction C as a
        disturbance observer on the turbines that follow. Returns the demands and the mode."""
        p = self._params
        n = p.n_turbines
        power = np.asarray(p_gen, dtype=float)
        saturated = np.asarray(sat, dtype=bool)
        alpha = np.asarray(alpha_in_force, dtype=float)
        rated = p.rated_power_w
        # What each turbine is expected to make next tick for a demand d: min(d, cap). A
        # saturated turbine makes its present power; another one up to its available power,
        # less a headroom fraction while the others have room.
        available_cap = np.clip(available, 0.0, rated)
        cap = np.where(saturated, np.clip(power, 0.0, rated), available_cap)
        soft_cap = np.where(saturated, cap, cap * (1.0 - p.headroom_fraction))
        # C estimates the disturbance, turbine by turbine: c_i tends to the gap between what
        # turbine i was asked and what it made, c_i[k] = c_i[k-1] + g (gap_i - c_i[k-1]),
        # g = N K_I dt (1 with the study's K_I: a constant bias is gone in one tick), and
        # C = sum c_i goes through the fill. c_i is held while the turbine is still on its
        # way to its demand (a rate-limited or accelerating rotor owes the gap; it is no
        # disturbance), unless it made no net way over stall_time_s (it falls short
        # unflagged: the others make up for it), and while its status is an old one used
        # again (a repeated power shows no gap); it is 0 while saturated (the fill uses its
        # new power already). The reference is not in it: a setpoint change goes through the
        # fill alone, no kick.
        base = power.copy()  # where each turbine's reach for the next tick starts
        on_way = np.zeros(n, dtype=bool)
        if freeze:
            mode = "frozen"
        elif self._last_demand_w is None:
            mode = "starting"  # nothing expected yet: start from the measured state, C = 0
        else:
            last_demand = self._last_demand_w
            if applied is not None:  # what each turbine did apply, where its status says
                last_demand = np.where(np.isnan(applied), last_demand, applied)
            gap = last_demand - power
            # on its way: sent a target beyond its reach last tick, or off its demand by more
            # than its known gap c_i and moving towards it (however slowly: a turbine slower
            # than the ramp rates assumed is still no disturbance); one that stays where it is
            # shows its gap
            moved_towards = (power - self._last_power_w) * np.sign(last_demand - self._last_power_w)
            off_demand = np.abs(gap - self._correction_w) > p.lag_tolerance_w
            on_way = (
                ~saturated
                & ~self._last_saturated
                & (self._last_ramping | (off_demand & (moved_towards > 0.0)))
            )
            # how far each turbine on its way got towards its demand in the present window (a
            # new window when it starts on its way, or its demand turns to the other side)
            direction = np.sign(last_demand - self._last_power_w)
            new_window = ~on_way | (self._lag_window_s <= 0.0) | (direction != self._lag_direction)
            self._lag_window_s = np.where(new_window, dt_s, self._lag_window_s + dt_s)
            self._lag_window_s[~on_way] = 0.0
            self._lag_start_w = np.where(new_window, self._last_power_w, self._lag_start_w)
            self._lag_direction = direction
            net_w = (power - self._lag_start_w) * direction
            window_over = self._lag_window_s >= p.stall_time_s - 1e-9
            stalled = (
                on_way
                & window_over
                & (net_w < STALL_RATE_FRACTION * p.turbine_ramp_up_w_s * self._lag_window_s)
            )
            self._lag_window_s = np.where(window_over, 0.0, self._lag_window_s)  # judge anew
            following = ~saturated & ~self._last_saturated & (~on_way | stalled) & new_status
            g = n * p.k_i_per_s * dt_s
            # held ones fade out over stall_time_s: a gap seen once (a lull at the cap) must not
            # stay in C while the turbine is on its way; a real bias is read again on arrival
            fade = math.exp(-dt_s / p.stall_time_s)
            self._correction_w = np.where(
                following,
                self._correction_w + g * (gap - self._correction_w),
                np.where(saturated, 0.0, self._correction_w * fade),
            )
            self._integrator_w = float(np.sum(self._correction_w))
            mode = "integrating"
            # a turbine that follows moves on from what it was asked (its power differs by
            # its gap, which C makes up for); one on its way, from where it is
            base[following] = last_demand[following]
        # C tends to the gap it sees, never beyond it: it cannot wind up, and a capacity cut
        # (r + C more than the farm can make) leaves it as it is; the fill gives the caps.
        if r + self._integrator_w > float(np.sum(cap)):
            mode = "capped"
        installed_w = n * rated
        self._integrator_w = min(max(self._integrator_w, -installed_w), installed_w)
        # a zero reference (a stop) asks for nothing: no correction is owed below zero
        wanted_w = r + self._integrator_w if r > 0.0 else 0.0
        # Short even with every turbine at its available power: ask those not saturated past
        # their estimate, and keep the saturated ones asked past it, as the study's law does.
        # A turbine derated until then makes more than its steady available power for a while
        # as it saturates (its rotor's stored energy); its own saturation flag, not the
        # estimate, then says what it can make.
        farm_short = wanted_w > float(np.sum(cap)) + 1.0
        if farm_short:
            cap = np.where(saturated, cap, rated)
            soft_cap = cap
        # where the farm settles: the reference shared by alpha up to what each can make,
        # keeping the headroom unless the farm needs it
        target = water_fill(alpha, np.zeros(n), soft_cap, wanted_w)
        needs_headroom = float(np.sum(target)) < wanted_w - 1.0
        if needs_headroom:
            target = water_fill(alpha, target, cap, wanted_w)
        # What it makes next tick: the same share, each turbine within one tick of the ramp
        # rates it follows (step test) from where it starts, or, on its way, of the step it
        # just took (slower or faster than those rates); a turbine making more than its
        # available power (its wind just dropped) still makes what its down rate leaves
        up_w = np.full(n, p.turbine_ramp_up_w_s * dt_s)
        down_w = np.full(n, p.turbine_ramp_down_w_s * dt_s)
        if self._last_power_w is not None:
            moved = power - self._last_power_w
            rising = on_way & (moved > 0.0)
            falling = on_way & (moved < 0.0)
            up_w[rising] = moved[rising]
            down_w[falling] = -moved[falling]
        reach_lo = np.maximum(base - down_w, 0.0)
        reach_hi = np.maximum(np.minimum(base + up_w, cap), reach_lo)
        expected = water_fill(
            alpha, reach_lo, np.clip(target, reach_lo, reach_hi), wanted_w, reach_hi
        )
        # The demand sent: what the turbine is expected to make, except for a turbine whose
        # reach binds towards its target: it gets the target, so it ramps as fast as it can.
        # A saturated turbine the farm needs all of keeps its share of the fill's level, up to
        # its available power (less the headroom, unless the farm needs it, as for the others):
        # it makes what it can, and leaves saturation once that share falls below it.
        ramping = ~saturated & (
            ((target > expected + 1.0) & (expected >= reach_hi - 1.0))
            | ((target < expected - 1.0) & (expected <= reach_lo + 1.0))
        )
        demand = np.where(ramping, target, expected)
        level = _fill_level(alpha, target, cap)
        share_cap = available_cap if needs_headroom else available_cap * (1.0 - p.headroom_fraction)
        # One the farm needs less of than it makes is sent its target.
        keep_share = np.maximum(target, np.minimum(alpha * level, share_cap))
        if farm_short:  # its alpha share of what the farm wants, as the study's alpha_i r
            keep_share = np.maximum(target, np.minimum(alpha * wanted_w, rated))
        demand = np.where(saturated, np.where(target < cap - 1.0, target, keep_share), demand)
        # Even every turbine at its down-reach makes more than the farm wants (a step down
        # beyond what the turbines with room can shed alone): every turbine sheds at its down
        # rate, the saturated ones too, so that the farm comes down at all its turbines' rate;
        # the fill takes them back to their shares once the farm is there.
        if not farm_short and float(np.sum(reach_lo)) > wanted_w + 1.0:
            demand = np.where(ramping, demand, np.minimum(demand, reach_lo))
        demand = np.clip(demand, 0.0, rated)
        self._last_saturated = saturated
        self._last_ramping = ramping
        self._last_demand_w = demand
        self._last_power_w = power
        return demand.tolist(), mode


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
        if not (_is_finite_number(v) and v >= 0.0):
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


def _fill_level(alpha: np.ndarray, contribution: np.ndarray, cap: np.ndarray) -> float:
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
        if not _is_finite_number(ramp_s) or ramp_s < 0.0:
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


def _is_finite_number(x: object) -> bool:
    if isinstance(x, bool) or not isinstance(x, int | float | np.integer | np.floating):
        return False
    return math.isfinite(float(x))


def _finite_vector(values: Sequence[float], n: int, name: str) -> tuple[float, ...]:
    try:
        out = tuple(float(v) for v in values)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a sequence of numbers, got {values!r}") from exc
    if len(out) != n:
        raise ValueError(f"{name} must have n_turbines = {n} entries, got {len(out)}")
    if not all(math.isfinite(v) for v in out):
        raise ValueError(f"{name} must be finite, got {out}")
    return out


def _available_vector(values, n: int, rated_w: float) -> np.ndarray:
    """Each turbine's available power [W]; unknown (None, or no vector) is taken as rated."""
    if values is None:
        return np.full(n, float(rated_w))
    items = list(values)
    if len(items) != n:
        raise ValueError(f"available_w must have n_turbines = {n} entries, got {len(items)}")
    out = np.empty(n)
    for i, v in enumerate(items):
        if v is None:
            out[i] = rated_w
        elif _is_finite_number(v) and v >= 0.0:
            out[i] = float(v)
        else:
            raise ValueError(f"available_w entries must be None or finite numbers >= 0, got {v!r}")
    return out


def _optional_vector(values, n: int, name: str) -> np.ndarray | None:
    """Finite numbers or None (-> NaN), n of them; None for no vector at all."""
    if values is None:
        return None
    out = np.array([np.nan if v is None else v for v in values], dtype=float)
    if out.shape != (n,) or np.any(np.isinf(out)):
        raise ValueError(f"{name} must have {n} finite numbers or None, got {values!r}")
    return out


def _bool_vector(values: Sequence[bool], n: int, name: str = "saturated") -> tuple[bool, ...]:
    try:
        items = list(values)
    except TypeError as exc:
        raise ValueError(f"{name} must be a sequence of booleans, got {values!r}") from exc
    if len(items) != n:
        raise ValueError(f"{name} must have n_turbines = {n} entries, got {len(items)}")
    out = []
    for v in items:
        if isinstance(v, bool | np.bool_):
            out.append(bool(v))
        elif isinstance(v, int | np.integer) and v in (0, 1):
            out.append(bool(v))
        else:
            raise ValueError(f"{name} entries must be booleans, got {v!r}")
    return tuple(out)
