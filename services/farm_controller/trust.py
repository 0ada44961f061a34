"""Trust no single report: the turbines' statuses judged, and checked against the PCC meter.

Pure cores, no bus, no clock; ``supervisor.FarmSupervisor`` calls them each tick.

- ``StatusPlausibility``: a status whose power is not finite, outside what a turbine can make
  (``protocol.STATUS_POWER_MAX_W``, ``MOTORING_POWER_MAX_W``; the bus refuses these before
  they arrive, the simulator's statuses are judged here), or that moved from the turbine's
  last accepted one faster than its rotor and generator can change power, is refused: the
  farm treats the turbine as silent (its last accepted status while fresh, then offline, its
  power the plant's measurement, no correction taken from it) and reports it.
- ``PccCheck``: the sum of the turbines' claims for a tick against the meter's export for the
  same tick. Beyond ``PCC_TOLERANCE_W`` it alarms and the farm steers on the meter: the law's
  reference for the turbines it controls is lowered by the excess the meter shows (a turbine
  that says it makes less than it does no longer lifts the farm), the controlled turbines are
  asked for no more than the limit between them, and while the meter reads at or above the
  limit in force no step raises the sum of the demands.

docs/farm-control.md ("Trust") says why these numbers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from windfarm_apc.base import dtu10mw
from windfarm_apc.base.protocol import MOTORING_POWER_MAX_W, STATUS_POWER_MAX_W

# How fast a turbine's electrical power can change [W/s]: the generator torque slews at most
# MAX_TORQUE_RATE_N_M_S (0.7 MW/s at rated speed) and the speed at most as the rotor's whole
# rated torque accelerates its inertia (about 0.7 MW/s more); twice that, for margin.
MAX_POWER_RATE_W_S = 2.0 * (
    dtu10mw.MAX_TORQUE_RATE_N_M_S * dtu10mw.RATED_GENERATOR_SPEED_RPM * math.pi / 30.0
    + dtu10mw.RATED_POWER_W
    / (dtu10mw.RATED_GENERATOR_SPEED_RPM * math.pi / 30.0 / dtu10mw.GEARBOX_RATIO)
    / dtu10mw.DRIVETRAIN_INERTIA_KG_M2
    * dtu10mw.MAX_GENERATOR_TORQUE_N_M
    * dtu10mw.GEARBOX_RATIO
)
# What a status may move beyond that rate: measurement noise and a tick's timing [W].
STATUS_STEP_TOLERANCE_W = 0.05 * dtu10mw.RATED_POWER_W
# How long a refused turbine stays listed as implausible in the farm state [s].
IMPLAUSIBLE_LISTED_S = 5.0
# Claims and meter may differ by this before the meter is trusted over the claims [W]: timing
# between a status and the meter's sample in real time; 2 % of a turbine's rating.
PCC_TOLERANCE_W = 0.02 * dtu10mw.RATED_POWER_W


def status_problem(p_gen_w: float, p_dem_w: float, available_power_w: float | None) -> str | None:
    """Why a status's numbers are no turbine's (None: they could be)."""
    # the common case first (every status of every tick): floats within range, none NaN
    if (
        type(p_gen_w) is float
        and type(p_dem_w) is float
        and -MOTORING_POWER_MAX_W <= p_gen_w <= STATUS_POWER_MAX_W
        and 0.0 <= p_dem_w <= STATUS_POWER_MAX_W
        and (
            available_power_w is None
            or (type(available_power_w) is float and 0.0 <= available_power_w <= STATUS_POWER_MAX_W)
        )
    ):
        return None
    for name, value in (
        ("p_gen_w", p_gen_w),
        ("p_dem_w", p_dem_w),
        ("available_power_w", available_power_w),
    ):
        if value is None:
            continue
        if not isinstance(value, int | float) or not math.isfinite(value):
            return f"{name} is not a finite number ({value!r})"
    if not -MOTORING_POWER_MAX_W <= p_gen_w <= STATUS_POWER_MAX_W:
        return f"p_gen_w {p_gen_w:.4g} W is outside what a turbine makes"
    if not 0.0 <= p_dem_w <= STATUS_POWER_MAX_W:
        return f"p_dem_w {p_dem_w:.4g} W is outside a turbine's range"
    if available_power_w is not None and not 0.0 <= available_power_w <= STATUS_POWER_MAX_W:
        return f"available_power_w {available_power_w:.4g} W is outside a turbine's range"
    return None


class StatusPlausibility:
    """Judges each turbine's statuses against its last accepted one."""

    def __init__(
        self,
        dt_s: float,
        *,
        max_power_rate_w_s: float = MAX_POWER_RATE_W_S,
        tolerance_w: float = STATUS_STEP_TOLERANCE_W,
    ) -> None:
        self.dt_s = float(dt_s)
        self.max_power_rate_w_s = float(max_power_rate_w_s)
        self.tolerance_w = float(tolerance_w)
        self._accepted: dict[str, tuple[int, float]] = {}  # turbine -> (tick, p_gen_w)
        self._refused_at: dict[str, int] = {}  # turbine -> tick of its last refused status
        self.refused = 0
        self.last_problem: dict[str, str] = {}

    def judge(self, status) -> str | None:
        """Accept (None) or refuse (the reason) one status; counts the refusal."""
        problem = status_problem(status.p_gen_w, status.p_dem_w, status.available_power_w)
        last = self._accepted.get(status.turbine_id)
        if problem is None and last is not None and status.tick >= last[0]:
            elapsed_s = (status.tick - last[0]) * self.dt_s
            allowed_w = self.max_power_rate_w_s * elapsed_s + self.tolerance_w
            if abs(status.p_gen_w - last[1]) > allowed_w:
                problem = (
                    f"p_gen_w moved {status.p_gen_w - last[1]:+.4g} W in {elapsed_s:g} s, "
                    f"more than a turbine can ({allowed_w:.4g} W)"
                )
        if problem is None:
            if last is None or status.tick >= last[0]:
                self._accepted[status.turbine_id] = (status.tick, float(status.p_gen_w))
            return None
        self.note_refused(status.turbine_id, status.tick, problem)
        return problem

    def note_refused(self, turbine_id: str, tick: int, problem: str) -> None:
        """Count one refused status: judged here, or refused before it came here (the bus: out
        of the protocol's bounds)."""
        self.refused += 1
        self._refused_at[turbine_id] = tick
        self.last_problem[turbine_id] = problem

    def forget(self, turbine_id: str | None = None) -> None:
        """A plant restart (every turbine) or an agent back (one): judge from scratch."""
        if turbine_id is None:
            self._accepted.clear()
        else:
            self._accepted.pop(turbine_id, None)

    def implausible(self, tick: int) -> tuple[str, ...]:
        """The turbines with a status refused in the last ``IMPLAUSIBLE_LISTED_S``."""
        window = IMPLAUSIBLE_LISTED_S / self.dt_s
        return tuple(sorted(t for t, k in self._refused_at.items() if 0 <= tick - k <= window))


@dataclass(frozen=True, slots=True)
class PccView:
    """The meter as a step sees it: its latest export [W] (None: none heard), the export less
    the claims for the same tick [W] (None: no claims kept for it), the alarm, and the
    correction the farm steers by [W] (the discrepancy while alarmed, else 0)."""

    power_w: float | None = None
    discrepancy_w: float | None = None
    alarm: bool = False
    correction_w: float = 0.0


class PccCheck:
    """The turbines' claimed total against the PCC meter, tick by tick."""

    def __init__(self, *, tolerance_w: float = PCC_TOLERANCE_W, keep_ticks: int = 100) -> None:
        self.tolerance_w = float(tolerance_w)
        self.keep_ticks = int(keep_ticks)
        self._claimed: dict[int, float] = {}
        self._latest: tuple[int, float] | None = None  # (measured tick, export W)
        self._alarm = False
        self.alarms = 0  # how many times the alarm was raised

    @property
    def alarm(self) -> bool:
        """Whether the claims and the meter disagreed at the last view."""
        return self._alarm

    def take(self, measured_tick: int, export_power_w: float) -> None:
        """A meter reading arrived (a late, older one never replaces a newer)."""
        if not math.isfinite(export_power_w):
            return
        if self._latest is None or measured_tick >= self._latest[0]:
            self._latest = (int(measured_tick), float(export_power_w))

    def forget(self) -> None:
        """The plant restarted: ticks start again."""
        self._claimed.clear()
        self._latest = None
        self._alarm = False

    def view(self, tick: int, claimed_total_w: float) -> PccView:
        """Keep this tick's claimed total, and compare the latest reading with the claims of
        its tick."""
        self._claimed[tick] = float(claimed_total_w)
        for old in [k for k in self._claimed if k < tick - self.keep_ticks]:
            del self._claimed[old]
        if self._latest is None or self._latest[0] > tick:
            return PccView()
        measured_tick, power_w = self._latest
        claimed_w = self._claimed.get(measured_tick)
        if claimed_w is None:
            return PccView(power_w=power_w)
        discrepancy_w = power_w - claimed_w
        if abs(discrepancy_w) > self.tolerance_w:
            if not self._alarm:
                self.alarms += 1
            self._alarm = True
        elif abs(discrepancy_w) < 0.5 * self.tolerance_w:
            self._alarm = False
        return PccView(
            power_w=power_w,
            discrepancy_w=discrepancy_w,
            alarm=self._alarm,
            correction_w=discrepancy_w if self._alarm else 0.0,
        )


def cap_demand_rise(
    demands_w: list[float], previous_w: list[float | None], controlled: list[bool]
) -> list[float]:
    """The demands, their rises scaled so that the controlled ones' sum does not exceed the
    previous sum (the meter reads at or above the limit: nothing may push the farm higher)."""
    idx = [i for i, c in enumerate(controlled) if c and previous_w[i] is not None]
    rise = math.fsum(max(demands_w[i] - previous_w[i], 0.0) for i in idx)
    fall = math.fsum(min(demands_w[i] - previous_w[i], 0.0) for i in idx)
    if rise <= 0.0 or rise + fall <= 0.0:
        return demands_w
    scale = max(-fall, 0.0) / rise
    out = list(demands_w)
    for i in idx:
        if demands_w[i] > previous_w[i]:
            out[i] = previous_w[i] + scale * (demands_w[i] - previous_w[i])
    return out


def cap_demand_sum(demands_w: list[float], controlled: list[bool], budget_w: float) -> list[float]:
    """The demands, the controlled ones scaled down together so that their sum is at most
    ``budget_w`` (the limit in force less the offline turbines' power)."""
    total = math.fsum(d for d, c in zip(demands_w, controlled) if c)
    budget_w = max(budget_w, 0.0)
    if total <= budget_w or total <= 0.0:
        return demands_w
    scale = budget_w / total
    return [d * scale if c else d for d, c in zip(demands_w, controlled)]
