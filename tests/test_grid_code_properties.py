"""The operator's limit as a property of the real grid-code core, driven through the farm
controller's ``TsoLink`` with real bus messages (``windfarm_apc.base.protocol``).

Hypothesis draws sequences of ticks. Each tick advances grid time (from 0, as in a simulation,
or from a UTC origin, as in real time; one tick of 0.05, 0.1, 0.2 or 0.5 s, or many at once after a stall, passed on as the supervisor does, at most two ticks'
``dt_s``, or as one long step), may restart the farm controller (snapshot, JSON round trip, a
fresh ``TsoLink`` restored from it, as ``services/farm_controller/node.py`` does with its state
file), hands the link that tick's messages (absolute setpoints with windows, future starts and
ramps, plain references, delta, gradient, stop, the clears the API's DELETE routes send, point
and regulation schedules, frequency response settings, heartbeats, frequency readings plausible
or not, bursts of future setpoints beyond the waiting limit) and steps it with a random
available power (or none).

A model in this file keeps, from the messages alone, which functions are in force (of each
timed kind the one with the latest effective start: its ``start_s`` if it was dated after the
last step, else the step that first saw it; later application breaks ties; gone once ended or
cleared), the stop, the gradient, the frequency reading in force (the plausibility rules of
docs/grid-code.md, "Frequency response"), the communication-loss fallback and whether the core
is surely releasing a stop or a fallback. From them it computes, tick by tick, an upper bound of
the reference *before* the frequency response, ``U``:

* ``L``: the lowest limit in force: capacity; the fallback's default setpoint, else the
  absolute constraint (a ramped one as a limit that itself moves at its ramp towards
  ``power_w``, from the reference in force when it started, frozen during a default fallback)
  and the schedule's value; the scenario's reference while the operator sets no level; the
  delta constraint below a known available power;
* the power gradient constraint: ``U <= clamp(L, P - down dt, P + up dt)`` with ``P`` the
  previous reference (exact when it was observable, else the previous bound);
* a stop: ``U <= max(P - rate dt, 0)`` (its own rate, else the gradient's down rate, else 0)
  *and* the limits and gradient above: a stop only takes the farm down;
* a release (after a stop or a fallback, until the reference is back at the limits in force,
  also while a stricter gradient holds it): ``U <= P + min(release, up) dt``.

Properties, on every tick:

1. ``0 <= r <= capacity`` and ``r <= U``, or ``r <= max(U, P_available)`` while a plausible
   reading in force asks for an upward response (LFSM-U below ``f_u``, FSM below
   ``f_n - deadband``) and the available power is known: no upward response at all
   otherwise, and none during a stop;
2. between two ticks whose reference the frequency response leaves alone (no reading in force,
   or one that asks for nothing, or a stop), the reference rises at most ``up dt`` of the
   gradient constraint in force, ``min(release, up) dt`` while releasing, not at all during a
   stop; and drops at most ``down dt`` of the gradient constraint unless a stop is in force
   (a stop ramps at its own rate, documented). ``dt`` is the step's ``dt_s``, never more than
   the time elapsed;
3. after a restart the next reference equals the one the un-restarted link gives at that tick
   (fed the same messages);
4. a command the core refuses (frequency response settings against its rules, one waiting
   function too many) is counted as refused and changes nothing; a command the protocol's
   constructor refuses never exists.

Documented behaviour that the properties as first stated would flag, left out here on purpose:

* LFSM-O, LFSM-U and FSM are not slowed by any gradient (docs/grid-code.md, "Functions"): the
  rate property only judges ticks the frequency response leaves alone;
* an absolute constraint's ramp moves the constraint, not the reference: where a lower limit
  held the reference and is lifted, the reference jumps up to the ramp's current value (it
  never exceeds it: property 1);
* a restart keeps neither the frequency reading in force nor the time of the last contact with
  the operator (``ReferenceManager.snapshot``: facts of the moment): property 3 is not judged
  when a plausible reading is in force at the restart or the tick after, nor when the
  un-restarted link enters the fallback at the tick after (the restarted one waits the whole
  silence from its start, and under heartbeat supervision for the next heartbeat). A fallback
  in force at the restart is kept (docs/grid-code.md, "Communication-loss fallback").

Each core fix this property led to has a plain example in tests/test_grid_code_limits.py.
"""

from __future__ import annotations

import copy
import json
import math
from dataclasses import dataclass

import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from windfarm_apc.base.grid_code import (
    MAX_WAITING_PER_KIND,
    FallbackSettings,
    FrequencyResponseSettings,
)
from windfarm_apc.base.protocol import (
    FrequencyMeasurement,
    FrequencyResponseCommand,
    ReferenceCommand,
    ScheduleCommand,
    SetpointCommand,
    TsoHeartbeat,
)
from windfarm_apc.base.quantities import MW
from windfarm_apc_services.farm_controller.tso_link import TsoLink

CAPACITY_W = 30 * MW
UNIT_S = 0.05  # farm time counts in units of 0.05 s; windows start and end between units
TOL_W = 1e-3
EPS_S = 1e-9  # the core's tolerance on times (the same comparisons, on the same floats)
FARM = "f"


def half_unit_s(units: int) -> float:
    """A time between two ticks' units (windows, silences, timeouts)."""
    return (max(units, 0) + 0.5) * UNIT_S


# ---------------------------------------------------------------------------- the model


@dataclass
class Timed:
    """One absolute, delta or schedule function as sent."""

    kind: str
    value: object  # absolute: (power_w, ramp); delta: delta_w; schedule: ("points"|..., ...)
    start_s: float | None
    end_s: float | None
    order: int
    key_s: float | None  # effective start (None: the next step's time)
    waiting: bool  # dated after the last step when it came


def point_value_w(points, interpolation, offset_s):
    times = [t for t, _ in points]
    i = max((j for j, t in enumerate(times) if t <= offset_s + EPS_S), default=0)
    if interpolation == "hold" or i == len(points) - 1:
        return points[i][1]
    (t0, p0), (t1, p1) = points[i], points[i + 1]
    return p0 + (p1 - p0) * (offset_s - t0) / (t1 - t0)


def regulation_value_w(base_w, capacity_w, signal, period_s, offset_s):
    j = math.floor(max(offset_s, 0.0) / period_s)
    s = signal[j] if j < len(signal) else 0.0
    return base_w + capacity_w * s


class Model:
    """What the operator set, from the messages alone, and the bound it implies."""

    def __init__(self, fallback: FallbackSettings, frequency: dict, release_w_per_s: float):
        self.fallback = fallback
        self.frequency = dict(frequency)  # the frequency response settings' fields
        self.release_w_per_s = release_w_per_s
        self.timed: dict[str, list[Timed]] = {"absolute": [], "delta": [], "schedule": []}
        self.order = 0
        self.gradient: tuple[float, float] | None = None
        self.stop: tuple[float | None] | None = None
        self.releasing = False  # surely releasing (a stop or a fallback)
        self.last_step_s: float | None = None
        self.last_contact_s: float | None = None
        self.pending_contact = False
        self.heartbeat_seen = False  # supervision "heartbeat" counts the silence from the first
        self.reading: tuple[float, float] | None = None  # last plausible (f, time)
        self.pending_reading: float | None = None
        self.in_fallback = False
        self.absolute_in_force: Timed | None = None
        self.absolute_value_w: float | None = None  # upper bound of the ramping absolute
        self.previous_w: float | None = None  # the previous reference before frequency (exact)
        self.previous_bound_w: float | None = None  # ... or an upper bound of it
        self.previous_neutral = False

    # -- messages
    def now_s(self) -> float:
        return 0.0 if self.last_step_s is None else self.last_step_s

    def would_refuse(self, message) -> bool:
        if isinstance(message, FrequencyResponseCommand):
            f_n = message.nominal_frequency_hz
            f_o, f_u = message.lfsm_o_threshold_hz, message.lfsm_u_threshold_hz
            return not (
                f_o > f_n and f_u < f_n and message.fsm_deadband_hz < min(f_o - f_n, f_n - f_u)
            )
        if isinstance(message, SetpointCommand | ScheduleCommand) and message.action == "set":
            kind = "schedule" if isinstance(message, ScheduleCommand) else message.function
            if kind in self.timed and message.start_s is not None:
                start = message.start_s
                if start > self.now_s() + EPS_S:
                    others = {
                        r.start_s
                        for r in self.timed[kind]
                        if self.still_waiting(r) and abs(r.start_s - start) > EPS_S
                    }
                    return len(others) >= MAX_WAITING_PER_KIND
        return False

    def handle(self, message) -> None:
        """A message the link accepts."""
        if isinstance(message, FrequencyMeasurement):
            self.pending_reading = message.frequency_hz
            return
        self.pending_contact = True
        if isinstance(message, TsoHeartbeat):
            self.heartbeat_seen = True
            return
        if isinstance(message, ReferenceCommand):
            self._timed("absolute", (message.reference_w, None), None, None)
            return
        if isinstance(message, FrequencyResponseCommand):
            self.frequency = {k: getattr(message, k) for k in self.frequency}
            return
        if isinstance(message, ScheduleCommand):
            if message.action == "clear":
                self.timed["schedule"] = []
            elif message.kind == "points":
                value = ("points", message.points, message.interpolation)
                self._timed("schedule", value, message.start_s, None)
            else:
                value = (
                    "regulation",
                    message.base_point_w,
                    message.regulation_capacity_w,
                    message.signal,
                    message.signal_period_s,
                )
                self._timed("schedule", value, message.start_s, None)
            return
        function = message.function
        if message.action == "clear":
            if function in self.timed:
                self.timed[function] = []
            elif function == "gradient":
                self.gradient = None
            else:
                if self.stop is not None:
                    self.releasing = True
                self.stop = None
            return
        if function == "absolute":
            value = (message.power_w, message.ramp_w_per_s)
            self._timed("absolute", value, message.start_s, message.end_s)
        elif function == "delta":
            self._timed("delta", message.delta_w, message.start_s, message.end_s)
        elif function == "gradient":
            down = message.ramp_down_w_per_s or message.ramp_up_w_per_s
            self.gradient = (message.ramp_up_w_per_s, down)
        else:
            self.stop = (message.ramp_w_per_s,)

    def _timed(self, kind, value, start_s, end_s) -> None:
        self.order += 1
        waiting = start_s is not None and start_s > self.now_s() + EPS_S
        if waiting:  # one waiting with the same start is replaced
            self.timed[kind] = [
                r
                for r in self.timed[kind]
                if not (self.still_waiting(r) and abs(r.start_s - start_s) <= EPS_S)
            ]
        key = start_s if waiting else None
        self.timed[kind].append(Timed(kind, value, start_s, end_s, self.order, key, waiting))

    def still_waiting(self, record: Timed) -> bool:
        return record.waiting and record.start_s > self.now_s() + EPS_S

    def in_force(self, kind: str, t_s: float) -> Timed | None:
        started = [r for r in self.timed[kind] if r.key_s <= t_s + EPS_S]
        if not started:
            return None
        latest = max(started, key=lambda r: (r.key_s, r.order))
        if latest.end_s is not None and t_s >= latest.end_s - EPS_S:
            return None
        return latest

    def restart(self) -> None:
        """What a restarted farm controller forgets: the facts of the moment (documented)."""
        self.reading = None
        self.pending_reading = None
        # the fallback is kept across a restart; outside it, the silence counts from the start
        # (and a heartbeat supervision starts again at the next heartbeat)
        self.last_contact_s = -math.inf if self.in_fallback else None
        self.heartbeat_seen = self.in_fallback

    # -- the tick
    def frequency_in_force(self, t_s: float) -> float | None:
        if self.reading is None:
            return None
        f, at_s = self.reading
        if t_s - at_s > self.frequency["measurement_timeout_s"] + EPS_S:
            return None
        return f

    def asks_response(self, f: float) -> tuple[bool, bool]:
        """(any response, an upward one) the reading ``f`` asks for."""
        fr = self.frequency
        f_n = fr["nominal_frequency_hz"]
        over = fr["lfsm_o_enabled"] and f > fr["lfsm_o_threshold_hz"]
        under = fr["lfsm_u_enabled"] and f < fr["lfsm_u_threshold_hz"]
        fsm = fr["fsm_enabled"] and abs(f - f_n) > fr["fsm_deadband_hz"]
        return over or under or fsm, under or (fsm and f < f_n)

    def step(self, t_s: float, dt_s: float, available_w, scenario_w, decision) -> None:
        """Advance the model to the tick at ``t_s`` and check the link's ``decision``."""
        ref = decision.reference_w
        # readings, contact, fallback
        if self.pending_reading is not None:
            f = self.pending_reading
            plausible = 47.0 <= f <= 52.0
            if plausible and self.reading is not None:
                elapsed = max(t_s - self.reading[1], 0.1)
                plausible = abs(f - self.reading[0]) / elapsed <= 5.0
            if plausible:
                self.reading = (f, t_s)
            self.pending_reading = None
        if self.pending_contact or self.last_contact_s is None:
            self.last_contact_s = t_s
            self.pending_contact = False
        was_in_fallback = self.in_fallback
        silence = self.fallback.silence_s
        supervised = silence is not None and (
            self.fallback.supervision == "start" or self.heartbeat_seen
        )
        self.in_fallback = supervised and t_s - self.last_contact_s >= silence - EPS_S
        if was_in_fallback and not self.in_fallback:
            self.releasing = True
        assert decision.in_fallback == self.in_fallback, (t_s, decision)
        if self.in_fallback:
            event("in the fallback")
        for record in (r for rs in self.timed.values() for r in rs):
            if record.key_s is None:
                record.key_s = t_s
        self.last_step_s = t_s
        # the lowest limit
        P = self.previous_w if self.previous_w is not None else self.previous_bound_w
        limit = CAPACITY_W
        default = self.in_fallback and self.fallback.mode == "default"
        absolute = self.in_force("absolute", t_s)
        if absolute is not self.absolute_in_force:
            self.absolute_in_force, self.absolute_value_w = absolute, None
        schedule = self.in_force("schedule", t_s)
        schedule_w = None if schedule is None else self.schedule_bound_w(schedule, t_s)
        if default:
            limit = min(limit, self.fallback.default_power_w)
        else:
            if absolute is not None:
                limit = min(limit, self.absolute_bound_w(absolute, P, dt_s))
            if schedule_w is not None:
                limit = min(limit, schedule_w)
        sets_level = default or absolute is not None or schedule_w is not None
        if scenario_w is not None and not sets_level:
            limit = min(limit, scenario_w)
        delta = self.in_force("delta", t_s)
        if delta is not None and available_w is not None:
            limit = min(limit, max(available_w - delta.value, 0.0))
        # gradient, stop, release
        bound = limit
        if self.gradient is not None and P is not None:
            up, down = self.gradient
            bound = min(max(limit, P - down * dt_s), P + up * dt_s)
        if self.stop is not None:
            rate = self.stop[0]
            if rate is None and self.gradient is not None:
                rate = self.gradient[1]
            start = limit if P is None else P
            bound = min(bound, 0.0 if rate is None else max(start - rate * dt_s, 0.0))
        release_w = None
        if self.releasing and self.stop is None:
            rate = self.release_w_per_s
            if self.gradient is not None:
                rate = min(rate, self.gradient[0])
            release_w = rate * dt_s
            bound = min(bound, (P if P is not None else 0.0) + release_w)
        # the frequency response on top
        f = self.frequency_in_force(t_s)
        acts, upward = (False, False) if f is None else self.asks_response(f)
        neutral = self.stop is not None or not acts
        allowed = bound
        if self.stop is None and upward and available_w is not None:
            allowed = max(bound, available_w)
            event("an upward frequency response allowed")
        allowed = min(allowed, CAPACITY_W)
        # 1. the limit
        assert 0.0 <= ref <= CAPACITY_W, (t_s, decision)
        assert ref <= allowed + TOL_W, ("limit", t_s, ref, allowed, bound, limit, decision)
        # 2. the rates, between two ticks the frequency response leaves alone
        if neutral and self.previous_neutral and self.previous_w is not None:
            rise = ref - self.previous_w
            event("rates judged")
            if self.stop is not None:
                assert rise <= TOL_W, ("rise during a stop", t_s, rise, decision)
            elif self.gradient is not None:
                event("a gradient judged")
                up, down = self.gradient
                assert rise <= up * dt_s + TOL_W, ("gradient up", t_s, rise, decision)
                assert -rise <= down * dt_s + TOL_W, ("gradient down", t_s, rise, decision)
            if release_w is not None:
                event("a release judged")
                assert rise <= release_w + TOL_W, ("release", t_s, rise, decision)
                if rise < release_w - TOL_W or ref >= limit - TOL_W:
                    self.releasing = False  # back at the limits in force
        if not neutral:
            self.releasing = False  # unobservable from here on: no longer judged
        self.previous_neutral = neutral
        self.previous_w = ref if neutral else None
        self.previous_bound_w = min(bound, CAPACITY_W)

    def absolute_bound_w(self, absolute: Timed, P: float | None, dt_s: float) -> float:
        target, ramp = absolute.value
        if ramp is None:
            self.absolute_value_w = target
        else:
            value = self.absolute_value_w
            if value is None:
                value = target if P is None else P
            step = ramp * dt_s
            self.absolute_value_w = value + min(max(target - value, -step), step)
        return self.absolute_value_w

    def schedule_bound_w(self, schedule: Timed, t_s: float) -> float | None:
        origin = schedule.start_s if schedule.start_s is not None else schedule.key_s
        offset = t_s - origin
        kind = schedule.value[0]
        if kind == "points":
            _, points, interpolation = schedule.value
            if offset < points[0][0] - EPS_S:
                return None
            values = [point_value_w(points, interpolation, o) for o in (offset - 1e-6, offset)]
            values.append(point_value_w(points, interpolation, offset + 1e-6))
        else:
            if offset < -EPS_S:
                return None
            _, base, capacity, signal, period = schedule.value
            values = [
                regulation_value_w(base, capacity, signal, period, o)
                for o in (offset - 1e-6, offset, offset + 1e-6)
            ]
        return max(max(values), 0.0)


# ---------------------------------------------------------------------------- the messages

_power = st.floats(0.0, 35 * MW, allow_nan=False)
_rate = st.one_of(
    st.floats(1e3, 3 * MW, allow_nan=False), st.sampled_from([2e3, 1e4, 4e4, 2e5, 1e6])
)
_optional_rate = st.one_of(st.none(), _rate)
# a start (in units from now, between two ticks), or None: when the farm applies it
_start = st.one_of(st.none(), st.integers(-200, 400))
_duration = st.one_of(st.none(), st.integers(0, 600))
_frequency_fields = st.fixed_dictionaries(
    {
        "lfsm_o_enabled": st.booleans(),
        "lfsm_o_threshold_hz": st.floats(50.05, 51.0),
        "lfsm_o_droop": st.floats(0.02, 0.12),
        "lfsm_o_basis": st.sampled_from(["reference", "rated"]),
        "lfsm_u_enabled": st.booleans(),
        "lfsm_u_threshold_hz": st.floats(49.0, 49.95),
        "lfsm_u_droop": st.floats(0.02, 0.12),
        "fsm_enabled": st.booleans(),
        "fsm_droop": st.floats(0.004, 0.1),
        "fsm_deadband_hz": st.floats(0.0, 0.04),
        "measurement_timeout_s": st.integers(20, 400).map(half_unit_s),  # 1 s and more
    }
)
# settings the protocol carries but the core refuses (its rules between the fields)
_refused_frequency_fields = st.sampled_from(
    [
        {"lfsm_o_threshold_hz": 49.9},
        {"lfsm_u_threshold_hz": 50.1},
        {"fsm_deadband_hz": 0.5},
    ]
)
_message = st.one_of(
    st.tuples(st.just("absolute"), _power, _optional_rate, _start, _duration),
    st.tuples(st.just("reference"), _power),
    st.tuples(st.just("delta"), st.floats(0.0, 20 * MW), _start, _duration),
    st.tuples(st.just("gradient"), _rate, _optional_rate),
    st.tuples(st.just("stop"), st.one_of(st.none(), st.floats(1e4, 5 * MW))),
    st.tuples(
        st.just("clear"), st.sampled_from(["absolute", "delta", "gradient", "stop", "schedule"])
    ),
    # stops, releases and gradients more often: their interplay is where the rates live
    st.tuples(st.just("clear"), st.sampled_from(["gradient", "stop"])),
    st.tuples(st.just("stop"), st.none()),
    st.tuples(st.just("gradient"), _rate, st.none()),
    st.tuples(
        st.just("points"),
        st.lists(st.tuples(st.integers(0, 600), _power), min_size=1, max_size=5),
        st.sampled_from(["linear", "hold"]),
        _start,
    ),
    st.tuples(
        st.just("regulation"),
        st.floats(1 * MW, 30 * MW),
        st.floats(0.01, 1.0),
        st.lists(st.floats(-1.0, 1.0), min_size=1, max_size=12),
        st.sampled_from([0.5, 1.0, 2.0, 4.0]),
        _start,
    ),
    st.tuples(st.just("frequency_response"), _frequency_fields),
    st.tuples(st.just("frequency_response_refused"), _refused_frequency_fields),
    st.tuples(st.just("heartbeat")),
    st.tuples(
        st.just("reading"),
        st.one_of(
            st.floats(49.0, 49.8),  # an under-frequency event (LFSM-U's default threshold)
            st.floats(49.3, 50.5),
            st.floats(46.0, 53.0),
            st.sampled_from([0.5, 30.0, 46.99, 52.01, 60.0, 99.9]),
        ),
    ),
    st.tuples(st.just("burst"), st.integers(MAX_WAITING_PER_KIND - 2, MAX_WAITING_PER_KIND + 4)),
    st.tuples(st.just("malformed"), st.integers(0, 5)),
)
_tick = st.fixed_dictionaries(
    {
        "dt_units": st.sampled_from([1, 2, 4, 10]),  # 0.05, 0.1, 0.2, 0.5 s
        "span": st.one_of(st.just(1), st.just(1), st.just(1), st.integers(2, 400)),
        "long_step": st.booleans(),  # a stall stepped as one long dt_s, else as two ticks
        "messages": st.one_of(st.just([]), st.lists(_message, min_size=1, max_size=4)),
        "available_w": st.one_of(
            st.floats(0.0, CAPACITY_W), st.floats(5 * MW, CAPACITY_W), st.none()
        ),
        "restart": st.integers(0, 7).map(lambda n: n == 0),
    }
)
_config = st.fixed_dictionaries(
    {
        "fallback": st.one_of(
            st.just(FallbackSettings()),
            st.builds(
                FallbackSettings,
                silence_s=st.integers(10, 200).map(half_unit_s),
                mode=st.just("last"),
                supervision=st.sampled_from(["start", "heartbeat"]),
            ),
            st.builds(
                FallbackSettings,
                silence_s=st.integers(10, 200).map(half_unit_s),
                mode=st.just("default"),
                default_power_w=st.floats(0.0, 35 * MW),
                supervision=st.sampled_from(["start", "heartbeat"]),
            ),
        ),
        "frequency": st.one_of(st.just({}), _frequency_fields),
        "release_w_per_s": st.one_of(st.none(), st.floats(1e3, 2 * MW)),
        "scenario_w": st.one_of(st.none(), st.floats(0.0, 35 * MW)),
        # grid time: the scenario's (from 0), or UTC in real time (docs/grid-code.md)
        "origin_s": st.sampled_from([0.0, 1_798_761_600.0]),
    }
)

# what the protocol's constructors refuse: never a message
MALFORMED = (
    lambda c: SetpointCommand(**c, function="absolute"),  # no power_w
    lambda c: SetpointCommand(**c, function="absolute", power_w=-1.0),
    lambda c: SetpointCommand(**c, function="delta", delta_w=1.0, start_s=9.0, end_s=8.0),
    lambda c: SetpointCommand(**c, function="gradient", ramp_up_w_per_s=math.nan),
    lambda c: ScheduleCommand(**c, kind="points", points=((1.0, 1.0), (1.0, 2.0))),
    lambda c: ScheduleCommand(
        **c, kind="regulation", base_point_w=1.0, regulation_capacity_w=2.0, signal=(0.0,)
    ),
)


class Messages:
    """Builds a drawn message with the protocol's validated constructors, at farm time ``t``."""

    def __init__(self, origin_s: float) -> None:
        self.n = 0
        self.origin_s = origin_s  # grid time of unit 0

    def at_s(self, units: int) -> float:
        return self.origin_s + half_unit_s(units)

    def common(self, tick: int, t_s: float, command: bool = True) -> dict:
        self.n += 1
        fields = {"farm_id": FARM, "tick": tick, "time_s": t_s}
        if command:
            fields["command_id"] = f"c{self.n}"
        return fields

    def build(self, spec: tuple, tick: int, t_units: int) -> list:
        t_s = self.origin_s + t_units * UNIT_S
        c = self.common(tick, t_s)
        kind = spec[0]

        def window(start, duration):
            start_s = None if start is None else self.at_s(t_units + start)
            end_s = None
            if duration is not None:
                end_s = self.at_s(
                    (t_units if start is None else max(t_units + start, 0)) + duration
                )
                if start_s is not None and end_s <= start_s:
                    end_s = None
            return start_s, end_s

        if kind == "absolute":
            _, power, ramp, start, duration = spec
            start_s, end_s = window(start, duration)
            fields = {"ramp_w_per_s": ramp, "start_s": start_s, "end_s": end_s}
            fields = {k: v for k, v in fields.items() if v is not None}
            return [SetpointCommand(**c, function="absolute", power_w=power, **fields)]
        if kind == "reference":
            c.pop("command_id")
            return [ReferenceCommand(**c, reference_w=spec[1], source="tso")]
        if kind == "delta":
            _, delta, start, duration = spec
            start_s, end_s = window(start, duration)
            fields = {
                k: v for k, v in {"start_s": start_s, "end_s": end_s}.items() if v is not None
            }
            return [SetpointCommand(**c, function="delta", delta_w=delta, **fields)]
        if kind == "gradient":
            down = {} if spec[2] is None else {"ramp_down_w_per_s": spec[2]}
            return [SetpointCommand(**c, function="gradient", ramp_up_w_per_s=spec[1], **down)]
        if kind == "stop":
            rate = {} if spec[1] is None else {"ramp_w_per_s": spec[1]}
            return [SetpointCommand(**c, function="stop", **rate)]
        if kind == "clear":  # what the API's DELETE routes send
            if spec[1] == "schedule":
                return [ScheduleCommand(**c, action="clear")]
            return [SetpointCommand(**c, function=spec[1], action="clear")]
        if kind == "points":
            _, points, interpolation, start = spec
            offsets = sorted({o for o, _ in points})
            powers = dict(points)
            points = tuple((o * UNIT_S, powers[o]) for o in offsets)
            start_s = None if start is None else self.at_s(t_units + start)
            return [
                ScheduleCommand(
                    **c, kind="points", points=points, interpolation=interpolation, start_s=start_s
                )
            ]
        if kind == "regulation":
            _, base, fraction, signal, period, start = spec
            start_s = None if start is None else self.at_s(t_units + start)
            return [
                ScheduleCommand(
                    **c,
                    kind="regulation",
                    base_point_w=base,
                    regulation_capacity_w=base * fraction,
                    signal=tuple(signal),
                    signal_period_s=period,
                    start_s=start_s,
                )
            ]
        if kind in ("frequency_response", "frequency_response_refused"):
            return [FrequencyResponseCommand(**c, **spec[1])]
        if kind == "heartbeat":
            c.pop("command_id")
            return [TsoHeartbeat(**c, source="tso")]
        if kind == "reading":
            c.pop("command_id")
            return [FrequencyMeasurement(**c, frequency_hz=spec[1], source="meter")]
        if kind == "burst":  # a schedule of setpoints, one a minute, beyond the waiting limit
            return [
                SetpointCommand(
                    **self.common(tick, t_s),
                    function="absolute",
                    power_w=(1 + k % 7) * MW,
                    start_s=self.at_s(t_units + 1200 * (k + 1)),
                )
                for k in range(spec[1])
            ]
        assert kind == "malformed"
        with pytest.raises(ValidationError):
            MALFORMED[spec[1]](c)
        return []


def make_link(config: dict) -> TsoLink:
    return TsoLink(
        CAPACITY_W,
        frequency_response=FrequencyResponseSettings(**config["frequency"]),
        fallback=config["fallback"],
        release_gradient_w_per_s=config["release_w_per_s"],
    )


def restarted(link: TsoLink, config: dict) -> TsoLink:
    """A fresh farm controller on the state file the old one wrote (JSON, as on disk)."""
    fresh = make_link(config)
    fresh.restore(json.loads(json.dumps({"farm_id": FARM, "tso": link.snapshot()}))["tso"])
    return fresh


def hand(link: TsoLink, model: Model, message) -> None:
    """``message`` to the link; a refused one changes nothing."""
    refused = model.would_refuse(message)
    before = (link.manager.snapshot(), list(link.applied_command_ids))
    n_refused = link.counts["refused"]
    assert link.handle(message)
    assert link.counts["refused"] - n_refused == int(refused), message
    if refused:
        event("a command refused by the core")
        assert (link.manager.snapshot(), list(link.applied_command_ids)) == before
        model.pending_contact = True  # a refused command is still the operator's voice
    else:
        model.handle(message)


@settings(max_examples=600, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(config=_config, ticks=st.lists(_tick, min_size=1, max_size=50))
def test_the_reference_keeps_the_operators_limit_and_gradients_through_restarts(config, ticks):
    origin_s = config["origin_s"]
    link, messages = make_link(config), Messages(origin_s)
    model = Model(
        config["fallback"],
        FrequencyResponseSettings(**config["frequency"]).model_dump(exclude={"lfsm_o_basis"}),
        link.manager.release_gradient_w_per_s,
    )
    scenario_w = config["scenario_w"]
    t_units = 0
    for k, tick in enumerate(ticks):
        dt_units = tick["dt_units"]
        if k == 0:
            dt_s = dt_units * UNIT_S
        else:
            span = tick["span"]
            t_units += span * dt_units
            steps = span if tick["long_step"] else min(span, 2)  # the supervisor: two at most
            dt_s = steps * dt_units * UNIT_S
        t_s = origin_s + t_units * UNIT_S
        twin = twin_model = None
        if tick["restart"] and k > 0:
            twin, twin_model = link, copy.deepcopy(model)
            link = restarted(link, config)
            model.restart()
        for spec in tick["messages"]:
            for message in messages.build(spec, k, t_units):
                hand(link, model, message)
                if twin is not None:
                    hand(twin, twin_model, message)
        step = {"scenario_reference_w": scenario_w}
        decision = link.step(t_s, dt_s, tick["available_w"], **step)
        model.step(t_s, dt_s, tick["available_w"], scenario_w, decision)
        if twin is not None:
            frequency_before = twin_model.frequency_in_force(twin_model.last_step_s)
            fallback_before = twin_model.in_fallback
            expected = twin.step(t_s, dt_s, tick["available_w"], **step)
            twin_model.step(t_s, dt_s, tick["available_w"], scenario_w, expected)
            facts_of_the_moment = (
                frequency_before is not None
                or twin_model.frequency_in_force(t_s) is not None
                or (twin_model.in_fallback and not fallback_before)
            )
            event(f"restart judged: {not facts_of_the_moment}")
            if not facts_of_the_moment:
                assert decision.reference_w == expected.reference_w, ("restart", t_s, decision)
