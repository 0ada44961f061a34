"""What the farm controller decides each tick, as a pure core: no bus, no clock.

``FarmSupervisor`` wraps the farm law (``core.FarmController``) and the grid-code functions
(``tso_link.TsoLink``) with what a real farm needs around them, the same in every clock: the
networked node (lockstep and real time) and the in-process simulator feed it the statuses
they got and the turbines whose agents are alive, and publish or record what it returns.

- **The live set.** A turbine is *controlled* while its agent is alive and its last status is at
  most ``status_max_age_s`` old (a status of tick k is used for a later tick only within that
  age: stale data is never used). The others are *offline*: their power is the plant's own
  measurement of them (``SensorReading``, standing in for the farm's meter), they take no
  correction, their alpha is 0 and the controlled turbines share ``r - P_offline``; their demand
  is their present power (so an agent that comes back starts where its turbine is). When the
  set changes, alpha starts where every demand in force stays as it is (the study's law:
  alpha and the integrator from ``core.bumpless_alpha``; ``closed_loop_aw``: alpha at the
  shares of the demands in force) and then moves to the nominal shares renormalised over the
  controlled turbines in ``alpha_ramp_s`` (``core.AlphaBlend``). A controller that starts on a
  running farm (the agents' statuses say they apply a farm's demands) does the same from those
  demands, and ``closed_loop_aw`` resumes them (``FarmController.resume``): no power jump.
- **Joining turbines.** A turbine that rejoins takes no correction (it counts as saturated)
  while alpha moves to its shares and until it makes its demand: one spinning up after a stop
  is slow, and the integrator hands its shortfall to the others.
- **An incomplete measurement** (a turbine with neither a fresh status nor a fresh plant
  reading): the integrator is frozen (``measurement_complete: false``).
- **Trust no single report** (``trust``): an implausible status is refused and the turbine
  counts as silent; the claims of each tick are checked against the PCC meter's export, and
  while they disagree the farm steers on the meter (docs/farm-control.md, "Trust").
- **When a tick is stepped** (real time, ``take_status`` / ``take_clock``): as soon as every
  status of tick k expected is in (the turbines alive with a recent status), or, if one is
  missing, when the plant's clock tick of a later tick arrives; the miss is counted per
  turbine. A skipped tick integrates over the ticks it spans, at most ``MAX_SPAN_TICKS``. The
  first step waits for the plant's clock and every live agent's status of a tick (a status age
  at most), so that it sees every running agent. A clock that goes back
  (against the plant's last clock tick, or further behind the ticks stepped than a status may
  be old) means the plant restarted: older statuses and readings mean nothing any more; a
  plant clock a few ticks late against the agents' statuses is none. A status or a
  clock tick further ahead of the plant's clock than ``protocol.MAX_TICKS_AHEAD`` is rejected
  and counted: farm time advances only with the plant's clock, tick by tick.
- **Grid time** (the clock of the TSO's functions: their start and end times, schedules,
  ramps): ``grid_origin_s + tick * dt``. In real time the node passes the wall clock (UTC
  seconds since the Unix epoch) with the plant's first clock tick, and again when the plant
  restarts, so grid time is UTC and runs on across a plant restart (farm time starts again at
  tick 0; a schedule set on the old timeline keeps applying). Lockstep and the simulator keep
  ``grid_origin_s`` 0: grid time is the scenario's time.

Lockstep and the in-process simulator call :meth:`FarmSupervisor.step` once per tick with every
status of that tick; real time calls ``take_status`` / ``take_clock`` as messages arrive.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass, field

import numpy as np

from windfarm_apc.base import dtu10mw
from windfarm_apc.base.farm_available_power import (
    FarmAvailablePowerEstimator,
    operating_point_thrust_coefficient,
)
from windfarm_apc.base.grid_code import FallbackSettings
from windfarm_apc.base.protocol import (
    MAX_TICKS_AHEAD,
    FarmState,
    SensorReading,
    TurbineStatus,
    tick_too_far_ahead,
)
from windfarm_apc_services.farm_controller.core import (
    AlphaBlend,
    FarmController,
    FarmControllerOutput,
    bumpless_alpha,
    target_alpha,
)
from windfarm_apc_services.farm_controller.trust import (
    PccCheck,
    StatusPlausibility,
    cap_demand_rise,
    cap_demand_sum,
)
from windfarm_apc_services.farm_controller.tso_link import TsoLink

logger = logging.getLogger("farm_controller")

# A joining turbine is "at its demand" once within this of it (2 % of rated power).
TRANSITION_SHORTFALL_W = 0.02 * dtu10mw.RATED_POWER_W


def clip_demand_w(p_w: float) -> float:
    return min(max(float(p_w), 0.0), dtu10mw.RATED_POWER_W)


def _applies_a_farm_demand(status) -> bool:
    """Whether a status says its turbine applies a farm controller's demand (not the bumpless
    one an agent asks for before any, ``initial``; an in-process status carries no source)."""
    return status is not None and getattr(status, "demand_source", None) not in (None, "initial")


@dataclass(frozen=True)
class FarmStep:
    """What one step decided: each turbine's demand and limit (in turbine order), the farm
    state to publish, and the law's output (its terms, for the trace).

    A turbine's *limit* is the most it may make if the farm controller falls silent (its
    agent's fallback never exceeds it): its present power plus its share (alpha) of the farm's
    headroom ``r - sum(P)``, so the limits add up to the reference (:func:`turbine_limits_w`)."""

    tick: int
    demands_w: tuple[float, ...]
    state: FarmState
    law: FarmControllerOutput
    limits_w: tuple[float, ...] = ()


def turbine_limits_w(
    reference_w: float,
    p_w: Sequence[float],
    controlled: Sequence[bool],
    alpha: Sequence[float],
    rated_w: float,
) -> tuple[float, ...]:
    """Each turbine's limit: the controlled ones their power plus their share of the headroom
    (alpha over the controlled turbines; equal shares if alpha gives them none), the others
    their power. The limits add up to ``reference_w`` unless a clip to [0, rated] bites."""
    weights = [max(a, 0.0) if c else 0.0 for a, c in zip(alpha, controlled)]
    if math.fsum(weights) <= 0.0:
        weights = [1.0 if c else 0.0 for c in controlled]
    total = math.fsum(weights)
    headroom_w = reference_w - math.fsum(p_w)
    return tuple(
        # the share first: headroom * w underflows for a subnormal weight, w / total does not
        min(max(p + (headroom_w * (w / total) if total > 0.0 else 0.0), 0.0), rated_w)
        for p, w in zip(p_w, weights)
    )


# The farm's available power in its wakes is solved again this often (farm_available_power).
FARM_AVAILABLE_PERIOD_S = 1.0
# ... and passed through a first-order lag of this time constant: the steady solve assumes
# settled wakes, but a thrust change reaches the next turbine only after dx/U (about 100 s per
# 5 D at 9 m/s). Unsmoothed, the delta function closes a loop through it (its reference follows
# the estimate, the thrusts follow the reference, the estimate follows the thrusts): the farm
# held 1.5 MW of a 1 MW reserve (benchmarks/results/estimation-cost/reading.md).
FARM_AVAILABLE_TIME_CONSTANT_S = 60.0

# A tick stepped after a gap integrates over at most this many ticks: a stall of the farm
# controller is no reason for a larger integrator step than the loop was designed for.
MAX_SPAN_TICKS = 2


@dataclass
class _Counters:
    live_set_changes: int = 0
    frozen_ticks: int = 0
    missing_statuses: dict[str, int] = field(default_factory=dict)
    # statuses and clock ticks further ahead of the plant's clock than protocol.MAX_TICKS_AHEAD
    ticks_ahead_rejected: int = 0


class FarmSupervisor:
    """The farm controller's decisions: live set, joining turbines, bumpless alpha, stale or
    missing statuses, frozen integrator, late-tick span, and when a tick is stepped."""

    def __init__(
        self,
        farm_id: str,
        turbine_ids: Sequence[str],
        dt_s: float,
        farm,
        scenario_reference_w: np.ndarray,
        *,
        status_max_age_s: float = 1.0,
        alpha_ramp_s: float = 10.0,
        fallback: FallbackSettings | None = None,
        release_gradient_w_per_s: float | None = None,
        farm_available: FarmAvailablePowerEstimator | None = None,
        farm_available_w: Callable[[int], float | None] | None = None,
    ) -> None:
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise ValueError(f"dt_s must be a finite number > 0, got {dt_s!r}")
        if not (math.isfinite(status_max_age_s) and status_max_age_s > 0.0):
            raise ValueError(
                f"status_max_age_s must be a finite number > 0, got {status_max_age_s!r}"
            )
        self.farm_id = farm_id
        self.ids = tuple(turbine_ids)
        self.dt_s = float(dt_s)
        # the law: ours (``FarmController``, alpha and integrator handled here when the live
        # set changes) or a peer's with the same ``step`` (it distributes by itself)
        self.farm = farm
        self.shares_alpha = isinstance(farm, FarmController)
        # alpha_mode "available": the law's shares lag towards the available power by themselves
        self.adaptive_shares = self.shares_alpha and farm.params.alpha_mode == "available"
        self.reference = np.asarray(scenario_reference_w, dtype=float)
        # the grid-code functions; the scenario's reference is their default setpoint
        self.tso = TsoLink(
            len(self.ids) * dtu10mw.RATED_POWER_W,
            fallback=fallback,
            release_gradient_w_per_s=release_gradient_w_per_s,
        )
        self.max_age_ticks = status_max_age_s / self.dt_s
        self.alpha_ramp_s = float(alpha_ramp_s)
        n = len(self.ids)
        self.nominal_alpha = farm.alpha if self.shares_alpha else (1.0 / n,) * n
        self.blend = AlphaBlend(self.nominal_alpha)
        self.controlled: tuple[bool, ...] | None = None
        self.joining: set[str] = set()  # rejoined, not yet at their shares and demands
        self.latest_status: dict[str, TurbineStatus] = {}
        self.readings: dict[str, dict[int, SensorReading]] = {t: {} for t in self.ids}
        self.last_demands_w: dict[str, float] = {}
        self.counters = _Counters(missing_statuses=dict.fromkeys(self.ids, 0))
        # real-time stepping: statuses by tick not yet stepped, the last tick stepped
        self.pending: dict[int, dict[str, TurbineStatus]] = {}
        self._blocker: tuple[int, str] | None = None  # (tick, a turbine its step waits for)
        self.last_stepped = -1
        self.first_clock_tick: int | None = None
        # statuses that came before the first clock (each agent runs on its own turbine's
        # schedule, so tick 0's may come first): the last few per turbine, judged at that clock
        self._before_clock: dict[str, list[TurbineStatus]] = {}
        self.clock_tick: int | None = None  # the plant's latest clock tick
        self._clock_candidate: int | None = None  # a tick far ahead, waiting for a second
        self.grid_origin_s = 0.0  # grid time of tick 0 (UTC in real time; see the module)
        # the farm's greedy power in its wakes (None: the sum of the turbines' estimates)
        self.farm_available = farm_available
        if farm_available is not None:
            # the rotor's Ct tables are built on their first lookup (7 ms): at the start, not
            # in the first real-time step (a first step of 17 ms at 100 turbines, 10 after)
            operating_point_thrust_coefficient([0.0], [0.0], [1.0])
        self.farm_available_every_ticks = max(round(FARM_AVAILABLE_PERIOD_S / self.dt_s), 1)
        self._farm_available: tuple[int, float | None] = (-(10**9), None)  # (tick, W)
        self._farm_available_lag = min(
            FARM_AVAILABLE_PERIOD_S / FARM_AVAILABLE_TIME_CONSTANT_S, 1.0
        )
        # the farm's available power given from outside, tick -> W (None: estimate it as
        # above). Only the in-process simulator's oracle run passes one; no node does
        self.farm_available_w = farm_available_w
        # trust no single report: each status judged, the claims checked against the PCC meter
        self.plausibility = StatusPlausibility(self.dt_s)
        self.pcc = PccCheck()

    # -- inputs

    def grid_time_s(self, tick: int) -> float:
        """Grid time of ``tick`` [s]: UTC in real time, the scenario's time otherwise."""
        return self.grid_origin_s + tick * self.dt_s

    def _anchor_grid_time(self, tick: int, now_utc_s: float | None) -> None:
        """Tick ``tick`` of a plant run began at ``now_utc_s`` (None: keep grid time as is)."""
        if now_utc_s is None:
            return
        if not (math.isfinite(now_utc_s) and now_utc_s >= 0.0):
            raise ValueError(f"now_utc_s must be a finite number >= 0, got {now_utc_s!r}")
        self.grid_origin_s = max(float(now_utc_s) - tick * self.dt_s, 0.0)

    def _available_power_w(
        self, tick: int, statuses: list[TurbineStatus | None], available: list[float | None]
    ) -> float | None:
        """The farm's available power: what it would make if every turbine ran greedy now.
        With the wake estimator, its steady solve on each turbine's estimated wind and present
        thrust (the agents' statuses; a turbine without a fresh one, its last), once every
        ``FARM_AVAILABLE_PERIOD_S`` (the wakes change over minutes), smoothed over
        ``FARM_AVAILABLE_TIME_CONSTANT_S``; without it, or without an
        estimate of every turbine, the sum of the turbines' own estimates (None if one is
        missing). A ``farm_available_w`` given replaces the solve, not its period or lag."""
        if self.farm_available is not None or self.farm_available_w is not None:
            if tick - self._farm_available[0] < self.farm_available_every_ticks and (
                tick >= self._farm_available[0]
            ):
                if self._farm_available[1] is not None:
                    return self._farm_available[1]
            else:
                known = [s or self.latest_status.get(t) for s, t in zip(statuses, self.ids)]
                value = None
                if self.farm_available_w is not None:
                    value = self.farm_available_w(tick)
                elif all(k is not None and k.rotor_wind_speed_m_s is not None for k in known):
                    winds = [k.rotor_wind_speed_m_s for k in known]
                    ct = operating_point_thrust_coefficient(
                        [max(k.rotor_speed_rad_s, 0.0) for k in known],
                        [k.pitch_deg for k in known],
                        winds,
                    )
                    # a pitched-out rotor's tabulated Ct is negative: it casts no wake
                    ct = np.maximum(ct, 0.0)
                    value = float(self.farm_available.estimate(winds, ct).power_w)
                before = self._farm_available[1]
                if value is not None and before is not None:
                    value = before + (value - before) * self._farm_available_lag
                self._farm_available = (tick, value)
                if value is not None:
                    return value
        return math.fsum(available) if all(a is not None for a in available) else None

    def scenario_reference_w(self, tick: int) -> float:
        """The scenario's reference at ``tick``; beyond its duration the series repeats."""
        return float(self.reference[tick % self.reference.size])

    def take_reading(self, reading: SensorReading) -> None:
        """Keep the plant's recent readings (its measurement of offline turbines)."""
        kept = self.readings.get(reading.turbine_id)
        if kept is None:
            return
        kept[reading.tick] = reading
        if len(kept) > 2 * self.max_age_ticks + 4:
            del kept[min(kept)]

    def take_pcc(self, measured_tick: int, export_power_w: float) -> None:
        """The PCC meter's export of ``measured_tick`` [W] (``protocol.PccMeasurement``)."""
        if tick_too_far_ahead(measured_tick, self.clock_tick):
            self.counters.ticks_ahead_rejected += 1
            return
        self.pcc.take(measured_tick, export_power_w)

    def forget_ticks(self) -> None:
        """The plant restarted (ticks went back): older statuses and readings mean nothing."""
        self.latest_status.clear()
        self._before_clock.clear()
        self.plausibility.forget()
        self.pcc.forget()
        for kept in self.readings.values():
            kept.clear()
        self.pending.clear()
        self.last_stepped = -1

    def fresh(self, message_tick: int, tick: int) -> bool:
        return tick - message_tick <= self.max_age_ticks + 1e-9

    def expected(self, tick: int, live: Collection[str]) -> set[str]:
        """The turbines whose status of ``tick`` is waited for: alive, and heard from lately."""
        return {t for t, s in self.latest_status.items() if t in live and self.fresh(s.tick, tick)}

    def _all_expected_in(
        self, tick: int, live: Collection[str], got: dict[str, TurbineStatus]
    ) -> bool:
        """``expected(tick, live) <= set(got)``, asked on every status: the turbine found
        missing last time is looked at first, and the others only once it is in, so a tick of
        N statuses costs about O(N) instead of the O(N^2) of building the expected set per
        status (at 100 turbines 2.5 ms a tick, the farm controller's largest part)."""
        blocker = self._blocker
        if blocker is not None and blocker[0] == tick and blocker[1] not in got:
            latest = self.latest_status.get(blocker[1])
            if latest is not None and blocker[1] in live and self.fresh(latest.tick, tick):
                return False
        # newest first: the plant sends the readings, so the agents their statuses, in id order
        for turbine_id in reversed(self.latest_status):
            latest = self.latest_status[turbine_id]
            if turbine_id not in got and turbine_id in live and self.fresh(latest.tick, tick):
                self._blocker = (tick, turbine_id)
                return False
        return True

    # -- real time: when a tick is stepped

    def take_status(self, status: TurbineStatus, live: Collection[str]) -> list[FarmStep]:
        """A status arrived; returns the steps it completes (none, or older open ticks first)."""
        if status.turbine_id not in self.readings:
            return []
        if self.first_clock_tick is None:  # no clock heard yet: nothing to judge its tick by
            kept = self._before_clock.setdefault(status.turbine_id, [])
            kept.append(status)
            del kept[:-4]
            return []
        if tick_too_far_ahead(status.tick, self.clock_tick):
            self.counters.ticks_ahead_rejected += 1
            return []
        if self._refuse(status):
            return []
        self._note_status(status)
        if status.tick <= self.last_stepped:
            return []
        got = self.pending.setdefault(status.tick, {})
        got.setdefault(status.turbine_id, status)
        if self.last_stepped < 0:
            # the first step, as soon as every live turbine's status of a tick is in (its clock
            # heard): waiting for the next clock as well made every agent miss that tick
            if status.tick < self.first_clock_tick or any(
                t not in got for t in live if t in self.readings
            ):
                return []
            for old in [t for t in self.pending if t < status.tick]:
                del self.pending[old]
            return [self._step_pending(status.tick, live)]
        if not self._all_expected_in(status.tick, live, got):
            return []
        steps = [self._step_pending(t, live) for t in sorted(self.pending) if t < status.tick]
        steps.append(self._step_pending(status.tick, live))
        return steps

    def take_clock(
        self, tick: int, live: Collection[str], now_utc_s: float | None = None
    ) -> list[FarmStep]:
        """The plant's clock says tick ``tick`` started (``now_utc_s``: the wall clock now, for
        grid time; None: grid time stays the scenario's); returns the steps now due (every
        earlier tick still open, complete or not, and the tick just over if nobody reported)."""
        if now_utc_s is not None and not (math.isfinite(now_utc_s) and now_utc_s >= 0.0):
            raise ValueError(f"now_utc_s must be a finite number >= 0, got {now_utc_s!r}")
        if self._plant_restarted(tick):
            logger.warning("the clock went back to tick %d: the plant restarted", tick)
            self.forget_ticks()
            self.first_clock_tick = self.clock_tick = tick
            self._anchor_grid_time(tick, now_utc_s)
            return []
        if tick_too_far_ahead(tick, self.clock_tick):
            # The plant steps tick by tick: one tick far ahead is no clock of this farm. Ticks
            # lost meanwhile (a router restart) make the next ones jump too, but those follow
            # each other: a second tick just after the first is taken as the clock again.
            candidate, self._clock_candidate = self._clock_candidate, tick
            if candidate is None or not candidate < tick <= candidate + MAX_TICKS_AHEAD:
                self.counters.ticks_ahead_rejected += 1
                return []
        self._clock_candidate = None
        self.clock_tick = tick
        if self.first_clock_tick is None:
            self.first_clock_tick = tick  # listen one tick before the first step
            self._anchor_grid_time(tick, now_utc_s)
            early = [s for kept in self._before_clock.values() for s in kept]
            self._before_clock.clear()
            steps: list[FarmStep] = []
            for status in early:  # judged now as any other (too far ahead: refused)
                steps += self.take_status(status, live)
            return steps  # the whole farm's first statuses kept: its first step at once
        if self.last_stepped < 0:  # the first step: the tick just over, nothing older
            for old in [t for t in self.pending if t < tick - 1]:
                del self.pending[old]
            # and from the whole farm: each agent sends its status on its own turbine's
            # schedule, so the first clock may come before some of them (a restarted farm
            # controller would start as if those turbines made nothing); a status age at most
            got = self.pending.get(tick - 1, {})
            if tick - self.first_clock_tick <= self.max_age_ticks and any(
                t not in got for t in live if t in self.readings
            ):
                return []
        steps = [
            self._step_pending(t, live)
            for t in sorted(t for t in self.pending if self.last_stepped < t < tick)
        ]
        if self.last_stepped < tick - 1:  # a tick nobody reported: the farm still runs
            steps.append(self._step_pending(tick - 1, live))
        return steps

    def _plant_restarted(self, tick: int) -> bool:
        """Whether a clock tick ``tick`` says the plant restarted: it goes back against the
        plant's own last clock tick or its first one, or further behind the ticks stepped
        than a status may be old. A plant clock a few ticks behind the ticks stepped is no
        restart: in real time the farm steps on the agents' statuses, and a plant whose loop
        ran late (a loaded machine) sends its clock late; that tick steps nothing."""
        if self.clock_tick is not None and tick < self.clock_tick:
            return True
        if self.first_clock_tick is not None and tick < self.first_clock_tick:
            return True
        return tick < self.last_stepped - self.max_age_ticks

    def _step_pending(self, tick: int, live: Collection[str]) -> FarmStep:
        got = self.pending.get(tick, {})
        for turbine_id in self.expected(tick, live):
            if turbine_id not in got:
                self.counters.missing_statuses[turbine_id] += 1
        step = self._step(tick, got, live)  # judged as they came (take_status)
        for old in [t for t in self.pending if t <= tick]:
            del self.pending[old]
        return step

    # -- the step

    def step(self, tick: int, got: dict[str, TurbineStatus], live: Collection[str]) -> FarmStep:
        """Step tick k on the statuses of k received (``got``), the latest fresh ones of the
        others and the plant's readings of the offline ones. A tick after a gap integrates
        over the ticks it spans. An implausible status of ``got`` is refused (``trust``)."""
        return self._step(tick, {t: s for t, s in got.items() if not self._refuse(s)}, live)

    def _step(self, tick: int, got: dict[str, TurbineStatus], live: Collection[str]) -> FarmStep:
        for status in got.values():
            self._note_status(status)
        span = tick - self.last_stepped if self.last_stepped >= 0 else 1
        dt_s = min(max(span, 1), MAX_SPAN_TICKS) * self.dt_s
        self.last_stepped = tick
        n = len(self.ids)
        p_w, saturated, controlled, known, available = [], [], [], [], []
        statuses: list[TurbineStatus | None] = []
        for turbine_id in self.ids:
            status = got.get(turbine_id)
            if status is None:
                latest = self.latest_status.get(turbine_id)
                if latest is not None and latest.tick <= tick and self.fresh(latest.tick, tick):
                    status = latest
            statuses.append(status)
            if status is not None and turbine_id in live:
                controlled.append(True)
                p_w.append(status.p_gen_w)
                saturated.append(status.saturated)
                known.append(True)
                available.append(status.available_power_w)
                continue
            controlled.append(False)
            saturated.append(True)  # out of the loop: no correction
            reading = self._reading_near(turbine_id, tick)
            if reading is not None:  # measured by the plant; its agent's last estimate, if any
                p_w.append(reading.generator_power_w)
                known.append(True)
                last = self.latest_status.get(turbine_id)
                available.append(last.available_power_w if last is not None else None)
            elif status is not None:  # token just lost, status still fresh
                p_w.append(status.p_gen_w)
                known.append(True)
                available.append(status.available_power_w)
            else:
                last = self.latest_status.get(turbine_id)
                p_w.append(last.p_gen_w if last is not None else 0.0)
                known.append(False)
                available.append(None)
        # the meter's word over the claims: what it shows beyond them is no turbine's to add
        was_alarmed = self.pcc.alarm
        pcc = self.pcc.view(tick, math.fsum(p_w))
        # while the farm steers on the meter, the meter completes the measurement: a turbine
        # unknown now (say, one whose statuses are refused) is in the meter's export
        complete = all(known) or pcc.alarm
        if not complete:
            self.counters.frozen_ticks += 1
        available_w = self._available_power_w(tick, statuses, available)
        decision = self.tso.step(
            self.grid_time_s(tick),
            dt_s,
            available_w,
            scenario_reference_w=self.scenario_reference_w(tick),
        )
        reference_w = decision.reference_w
        offline_w = math.fsum(p for p, c in zip(p_w, controlled) if not c)
        if pcc.alarm != was_alarmed:
            if pcc.alarm:
                logger.warning(
                    "PCC alarm: the meter reads %.3f MW, %+.3f MW from the turbines' claims: "
                    "steering on the meter",
                    pcc.power_w / 1e6,
                    pcc.discrepancy_w / 1e6,
                )
            else:
                logger.warning("PCC alarm cleared: the meter and the turbines' claims agree")
        reference_controlled_w = max(reference_w - offline_w - pcc.correction_w, 0.0)
        self._update_live_set(tuple(controlled), statuses, p_w, saturated, reference_controlled_w)
        alpha = self.blend.advance(dt_s)
        if self.shares_alpha and alpha != self.farm.alpha:
            self.farm.set_alpha(alpha)
        out = self.farm.step(
            reference_controlled_w,
            [p if c else 0.0 for p, c in zip(p_w, controlled)],
            saturated,
            dt_s,
            freeze_integrator=not complete,
            available_w=available,
            new_status=[t in got for t in self.ids],
            applied_w=[
                s.p_dem_w if s is not None and c else None for s, c in zip(statuses, controlled)
            ],
        )
        alpha = getattr(out, "alpha", None) or alpha  # the shares the law used
        demands = [out.p_dem_w[i] if controlled[i] else clip_demand_w(p_w[i]) for i in range(n)]
        if pcc.alarm:
            # the meter disagrees with the claims: the turbines in the loop are asked for no
            # more than the limit in force between them, and while the meter reads at or above
            # it no step pushes the farm higher (while they agree, the law's error is the
            # meter's and neither applies)
            demands = cap_demand_sum(demands, list(controlled), reference_w - offline_w)
            if pcc.power_w >= reference_w:
                demands = cap_demand_rise(
                    demands, [self.last_demands_w.get(t) for t in self.ids], list(controlled)
                )
        demands_w = tuple(demands)
        self.last_demands_w = dict(zip(self.ids, demands_w))
        total_w = math.fsum(p_w)
        # each turbine's summary as its fields: the FarmState validates them all at once
        # (pydantic-core, a third faster at 100 turbines than a TurbineSummary each)
        summaries = []
        for i, turbine_id in enumerate(self.ids):
            status = statuses[i] or self.latest_status.get(turbine_id)
            summaries.append(
                dict(
                    turbine_id=turbine_id,
                    p_gen_w=p_w[i],
                    p_dem_w=demands_w[i]
                    if not controlled[i]
                    else (status.p_dem_w if status is not None else demands_w[i]),
                    saturated=bool(controlled[i] and saturated[i]),
                    mode=(status.mode if controlled[i] and status is not None else "offline"),
                    last_seen_s=status.time_s if status is not None else 0.0,
                    online=controlled[i],
                )
            )
        state = FarmState(
            farm_id=self.farm_id,
            tick=tick,
            time_s=tick * self.dt_s,
            grid_time_s=self.grid_time_s(tick),
            **self.tso.farm_state_fields(decision),
            total_power_w=total_w,
            available_power_w=available_w,
            error_w=reference_w - total_w,
            integrator_w=out.integrator_w,
            n_saturated=sum(1 for c, s in zip(controlled, saturated) if c and s),
            live_turbines=tuple(sorted(t for t in live if t in self.readings)),
            turbines=tuple(summaries),
            offline_turbines=tuple(t for t, c in zip(self.ids, controlled) if not c),
            measurement_complete=complete,
            integrator_mode=out.integrator_mode,
            alpha=tuple(max(a, 0.0) for a in alpha),
            pcc_power_w=pcc.power_w,
            pcc_discrepancy_w=pcc.discrepancy_w,
            pcc_alarm=pcc.alarm,
            implausible_turbines=self.plausibility.implausible(tick),
            refused_statuses=self.plausibility.refused,
        )
        limits_w = turbine_limits_w(reference_w, p_w, controlled, alpha, dtu10mw.RATED_POWER_W)
        return FarmStep(tick=tick, demands_w=demands_w, state=state, law=out, limits_w=limits_w)

    def _refuse(self, status: TurbineStatus) -> bool:
        """Whether ``status`` is implausible (refused, counted, and said)."""
        problem = self.plausibility.judge(status)
        if problem is None:
            return False
        if self.plausibility.refused & (self.plausibility.refused - 1) == 0:  # 1, 2, 4, 8, ...
            logger.warning(
                "refused an implausible status of %s (tick %d): %s [%d refused so far]",
                status.turbine_id,
                status.tick,
                problem,
                self.plausibility.refused,
            )
        return True

    def note_refused_status(self, turbine_id: str, tick: int, problem: str) -> None:
        """A status of ``turbine_id`` the bus refused as invalid (out of the protocol's bounds)."""
        if turbine_id in self.readings:
            self.plausibility.note_refused(turbine_id, tick, problem)

    def _note_status(self, status: TurbineStatus) -> None:
        """Keep the newest status of each turbine (a late, older one never replaces it)."""
        previous = self.latest_status.get(status.turbine_id)
        if previous is None or status.tick >= previous.tick:
            self.latest_status[status.turbine_id] = status

    def _reading_near(self, turbine_id: str, tick: int) -> SensorReading | None:
        kept = self.readings.get(turbine_id, {})
        if tick in kept:
            return kept[tick]
        older = [k for k in kept if k <= tick]
        if not older:
            return None
        reading = kept[max(older)]
        return reading if self.fresh(reading.tick, tick) else None

    def _update_live_set(
        self, controlled: tuple[bool, ...], statuses, p_w, saturated, reference_w: float
    ) -> None:
        """Track who joins; mark joining turbines saturated (in place); switch on a change."""
        changed = controlled != self.controlled
        if changed:
            if self.controlled is not None:
                self.joining |= {
                    t for i, t in enumerate(self.ids) if controlled[i] and not self.controlled[i]
                }
            self.joining -= {t for i, t in enumerate(self.ids) if not controlled[i]}
            if self.joining >= {t for i, t in enumerate(self.ids) if controlled[i]}:
                self.joining.clear()  # all back at once (a router restart): nobody to hand to
        joined = False
        for i, turbine_id in enumerate(self.ids):
            if turbine_id not in self.joining:
                continue
            status = statuses[i]
            if (
                not changed
                and not self.blend.active
                and status.p_gen_w >= status.p_dem_w - TRANSITION_SHORTFALL_W
            ):
                self.joining.discard(turbine_id)
                joined = True
            else:
                saturated[i] = True
        if changed or joined:
            self._switch_live_set(controlled, statuses, p_w, saturated, reference_w)

    def _switch_live_set(self, controlled, statuses, p_w, saturated, reference_w) -> None:
        """Turbines left or joined the loop: keep every demand in force, then ramp alpha."""
        before = self.controlled
        self.controlled = controlled
        self.counters.live_set_changes += 1
        demands_w = []
        for i, turbine_id in enumerate(self.ids):
            if turbine_id in self.last_demands_w:
                demands_w.append(self.last_demands_w[turbine_id])
            elif statuses[i] is not None:  # a restarted controller: what the agent uses
                demands_w.append(statuses[i].p_dem_w)
            else:
                demands_w.append(clip_demand_w(p_w[i]))
        target = target_alpha(self.nominal_alpha, controlled)
        law = self.farm.params.law if self.shares_alpha else None
        solved = None
        # a controller starting on a running farm: the agents already apply a farm's demands
        applying = [_applies_a_farm_demand(s) for s in statuses]
        resuming = before is None and any(applying)
        if law == "closed_loop":
            solved = bumpless_alpha(
                demands_w, saturated, controlled, reference_w, self.farm.integrator_w
            )
        elif law == "closed_loop_aw" and (
            resuming or (before is not None and controlled != before)
        ):
            # the fill shares the reference in proportion to alpha: alpha at the shares of the
            # demands in force keeps them (a rejoining turbine is not asked for nothing)
            shares = [d if c else 0.0 for d, c in zip(demands_w, controlled)]
            if resuming:
                self.farm.resume(
                    shares, [p if c else 0.0 for p, c in zip(p_w, controlled)], saturated, applying
                )
            total = math.fsum(shares)
            if total > 0.0:
                solved = (tuple(x / total for x in shares), self.farm.integrator_w)
        if solved is None:
            start = self.farm.alpha if before is not None else target
            ramp_s = self.alpha_ramp_s if before is not None else 0.0
        else:
            start, integrator_w = solved
            self.farm.reset(integrator_w)  # type: ignore[union-attr]
            ramp_s = self.alpha_ramp_s
        if self.adaptive_shares:
            # the fixed alpha goes to its target at once; the shares start at the demands in
            # force where there are some (else the core's first step starts them at the
            # available power) and their own lag (core.py, alpha_time_constant_s) is the ramp
            if solved is not None:
                self.farm.reset_shares(start)
            start, ramp_s = target, 0.0
        self.blend.start(start, target, ramp_s)
        logger.log(*_live_set_news(self.ids, before, controlled, self.joining))


# A live-set line names at most this many turbines in each list, then counts the rest: at 100
# turbines a line listing every live id made the terminal unreadable.
LIVE_SET_IDS_SHOWN = 8


def _ids(ids: Sequence[str]) -> str:
    shown = ", ".join(ids[:LIVE_SET_IDS_SHOWN])
    more = len(ids) - LIVE_SET_IDS_SHOWN
    return f"{shown} (+{more} more)" if more > 0 else shown


def _live_set_news(
    ids: Sequence[str],
    before: tuple[bool, ...] | None,
    controlled: tuple[bool, ...],
    joining: Collection[str],
) -> tuple[int, str]:
    """The log level and line of a live-set change: what changed (lost, back, joining) and the
    count controlled. Lost turbines are a warning; the first live set of a run and turbines
    coming back are news only (info), unless the run starts short of the whole farm."""
    n = len(ids)
    in_loop = sum(controlled)
    if before is None:
        offline = [t for t, c in zip(ids, controlled) if not c]
        level = logging.WARNING if offline else logging.INFO
        line = f"live set: {in_loop} of {n} turbines controlled"
        return level, line + (f"; offline: {_ids(offline)}" if offline else "")
    lost = [t for t, c, b in zip(ids, controlled, before) if b and not c]
    back = [t for t, c, b in zip(ids, controlled, before) if c and not b]
    parts = [f"live set: {in_loop} of {n} turbines controlled"]
    if lost:
        parts.append(f"lost {_ids(lost)}")
    if back:
        parts.append(f"back {_ids(back)}")
    if joining:
        parts.append(f"joining {_ids(sorted(joining))}")
    return (logging.WARNING if lost else logging.INFO), "; ".join(parts)
