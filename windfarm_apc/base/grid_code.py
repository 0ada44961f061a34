"""Grid-code active power functions of the plant controller (docs/grid-code.md).

Pure core: no I/O, no clock. The farm controller service calls :meth:`ReferenceManager.step`
once per tick with that tick's time and ``dt_s``; it returns the farm reference ``r[k]`` the
study's farm controller (``core.FarmController``) then tracks, with every source that set a
limit and the one that won.

Functions (Energinet TR 3.2.5 names), all powers in W, all rates in W/s, times in grid time
(the farm controller's clock: UTC seconds since the Unix epoch in real time, the scenario's
time in a simulation; ``FarmState.grid_time_s``):

* absolute production constraint: the farm makes at most ``power_w``; with ``ramp_w_per_s``
  the constraint moves from the reference in force when it starts to ``power_w`` at that rate;
  optional ``start_s`` (None: when applied) and ``end_s`` (None: until cleared);
* schedule: ``points`` ``(offset_s, power_w)`` after ``start_s``, interpolated ``linear`` or
  held (``hold``, zero-order); or a normalised regulation signal, ``r = P_base + R s(t)`` with
  ``s`` sampled every ``signal_period_s`` and held (as PJM sends it). Before its first point a
  schedule sets no limit; after its last one it holds the last value (points) or the base
  point (regulation) until cleared or replaced;
* delta (reserve) constraint: ``r = P_available - delta_w`` (needs an available-power
  estimate; without one it sets no limit and is reported in ``waiting``);
* power gradient constraint: the reference in force moves at most ``ramp_up_w_per_s`` up and
  ``ramp_down_w_per_s`` down (it does not slow the frequency functions, which grid codes want
  fully active within seconds);
* stop: ramp to zero at the stop's own rate, else the gradient constraint's down rate, else at
  once;
* release: whenever a curtailment ends (a stop released; an absolute constraint, schedule or
  reserve cleared or at the end of its window; the return from the communication-loss
  fallback) the reference returns to the other limits at the release gradient (source
  ``release``): ``release_gradient_w_per_s`` (default 10 % of the installed capacity per
  minute), or the up rate of the operator's power gradient constraint if that is stricter
  (a gradient in force also rules the release; a faster one does not hurry it). It ends
  when the reference reaches the lowest limit in force; going down is never slowed by it, and a
  new command of the TSO that asks for more during a release rises at it too;
* a function dated in the future (``start_s`` ahead) waits beside the one in force and takes
  over at its start;
* frequency response on the grid frequency ``f`` every source with a fresh reading (newer
  than ``measurement_timeout_s``) agrees on: the reading closest to nominal, ``f_n`` itself
  when they straddle it (one meter does not decide; on one source alone the upward response
  waits ``SINGLE_SOURCE_DWELL_S`` and is capped at ``SINGLE_SOURCE_RAISE_FRACTION`` of the
  installed capacity), nominal ``f_n`` = 50 Hz:

  - LFSM-O above ``f_o`` = 50.2 Hz: a limit ``P_ref (1 - (f - f_o) / f_n / droop)`` with
    ``P_ref`` the pre-disturbance reference, frozen when ``f`` first exceeds ``f_o``
    (``lfsm_o_basis="reference"``, the grid-code choice for a power park module), or the
    installed capacity (``"rated"``);
  - LFSM-U below ``f_u`` = 49.8 Hz: a raise ``P_installed (f_u - f) / f_n / droop`` (relative
    to the maximum capacity, as RfG has it for LFSM-U), taken from the reserve: never above
    the available power when it is known;
  - FSM: ``-P_installed (f - f_n -+ deadband) / f_n / droop`` outside the deadband (both
    directions), with the deviation clipped to the LFSM thresholds so that beyond them LFSM
    adds its own part and nothing is counted twice.

Arbitration: the *limits* (installed capacity, the scenario's reference, absolute, schedule,
delta, communication-loss fallback, LFSM-O) are combined by the lowest wins; the scenario's
reference is the default setpoint, in force only while the TSO sets neither an absolute
constraint nor a schedule. Stage order: lowest limit (LFSM-O excepted) -> gradient -> stop
(never above the limits and the gradient: a stop only takes the farm down) -> LFSM-O -> FSM and
LFSM-U -> clip to [0, installed]. The decision reports every active source
with the value it asks for and the *winner*: the source whose stage set the final value.

Communication-loss fallback (hook, off by default): after ``silence_s`` without any TSO
message (``note_contact``), ``mode="default"`` replaces the TSO's absolute constraint and
schedule by ``default_power_w`` (source ``fallback``); ``mode="last"`` keeps the last valid
ones. Contact again ends the fallback.
"""

from __future__ import annotations

import bisect
import dataclasses
import math
from dataclasses import dataclass
from typing import Literal, get_args

from pydantic import BaseModel, ConfigDict, Field, model_validator

from windfarm_apc.base.quantities import number

# Source names, as reported in decisions and in the farm state.
SOURCE_CAPACITY = "capacity"
SOURCE_SCENARIO = "scenario"
SOURCE_ABSOLUTE = "absolute"
SOURCE_SCHEDULE = "schedule"
SOURCE_DELTA = "delta"
SOURCE_FALLBACK = "fallback"
SOURCE_STOP = "stop"
SOURCE_GRADIENT = "gradient"
SOURCE_LFSM_O = "lfsm_o"
SOURCE_LFSM_U = "lfsm_u"
SOURCE_FSM = "fsm"
SOURCE_RELEASE = "release"
SOURCES = (
    SOURCE_CAPACITY,
    SOURCE_SCENARIO,
    SOURCE_ABSOLUTE,
    SOURCE_SCHEDULE,
    SOURCE_DELTA,
    SOURCE_FALLBACK,
    SOURCE_STOP,
    SOURCE_GRADIENT,
    SOURCE_LFSM_O,
    SOURCE_LFSM_U,
    SOURCE_FSM,
    SOURCE_RELEASE,
)
# The release gradient's default: 10 % of the installed capacity per minute.
DEFAULT_RELEASE_FRACTION_PER_MIN = 0.10
# Functions that can be cleared by name.
CLEARABLE = (SOURCE_ABSOLUTE, SOURCE_SCHEDULE, SOURCE_DELTA, SOURCE_GRADIENT, SOURCE_STOP)
# Ties between equal limits go to the first in this order (the most specific).
_LIMIT_PRIORITY = (
    SOURCE_FALLBACK,
    SOURCE_ABSOLUTE,
    SOURCE_SCHEDULE,
    SOURCE_DELTA,
    SOURCE_SCENARIO,
    SOURCE_CAPACITY,
)
INTERPOLATIONS = ("linear", "hold")
LfsmOBasis = Literal["reference", "rated"]
LFSM_O_BASES: tuple[str, ...] = get_args(LfsmOBasis)
FALLBACK_MODES = ("default", "last")
SUPERVISION_MODES = ("start", "heartbeat")
_EPS_S = 1e-9
# Functions with a window: one dated later than now waits beside the one in force.
TIMED_FUNCTIONS = (SOURCE_ABSOLUTE, SOURCE_SCHEDULE, SOURCE_DELTA)
MAX_WAITING_PER_KIND = 32  # a schedule of setpoints, not an unbounded queue
# A frequency reading outside this band, or moving faster than this from the last plausible
# one, is a faulty meter, not the grid (an islanded grid's worst rate of change of frequency
# is a few Hz/s; the continental grid's under 1 Hz/s): rejected and counted.
PLAUSIBLE_FREQUENCY_HZ = (47.0, 52.0)
MAX_FREQUENCY_RATE_HZ_S = 5.0
FREQUENCY_READING_PERIOD_S = 0.1  # a grid meter's reporting period (10 Hz)
# One meter does not decide (docs/grid-code.md, "Frequency response"): the frequency in force is
# what every fresh source agrees on (the reading closest to nominal; none off nominal if they
# straddle it). On one source alone, the upward response (LFSM-U, FSM's raise) waits for
# SINGLE_SOURCE_DWELL_S of a continuous under-frequency and is capped at
# SINGLE_SOURCE_RAISE_FRACTION of the installed capacity; the downward response (LFSM-O, FSM's
# reduction) never exceeds the operator's limit and acts at once.
DEFAULT_FREQUENCY_SOURCE = "meter"
MAX_FREQUENCY_SOURCES = 8  # sources kept by name; a new one beyond replaces the oldest
SINGLE_SOURCE_DWELL_S = 2.0
SINGLE_SOURCE_RAISE_FRACTION = 0.05


def check_plausible_frequency(frequency_hz: float) -> float:
    """``frequency_hz`` if a grid could have it (``PLAUSIBLE_FREQUENCY_HZ``), else ValueError
    naming the band: the rule the farm controller applies to every reading and the TSO API to
    every posted one."""
    f = _finite(frequency_hz, "frequency_hz")
    low, high = PLAUSIBLE_FREQUENCY_HZ
    if not low <= f <= high:
        raise ValueError(
            f"frequency_hz must be within the plausible {low:g}-{high:g} Hz (a reading outside "
            f"is a faulty meter, not the grid), got {f!r}"
        )
    return f


def check_frequency_reading(
    frequency_hz: float, last: tuple[float, float] | None, time_s: float
) -> float:
    """``frequency_hz`` at ``time_s`` if plausible after ``last`` (the same source's last
    plausible ``(frequency_hz, time_s)``, None: none), else ValueError with the reason: outside
    ``PLAUSIBLE_FREQUENCY_HZ``, or moving faster than ``MAX_FREQUENCY_RATE_HZ_S`` (readings
    closer together judged over ``FREQUENCY_READING_PERIOD_S``). The farm controller's rule
    for every reading, and the TSO API's for every posted one."""
    f = check_plausible_frequency(frequency_hz)
    if last is not None:
        elapsed_s = max(time_s - last[1], FREQUENCY_READING_PERIOD_S)
        rate = abs(f - last[0]) / elapsed_s
        if rate > MAX_FREQUENCY_RATE_HZ_S:
            raise ValueError(
                f"frequency_hz {f!r} moves {rate:.3g} Hz/s from the last reading "
                f"({last[0]!r}), faster than any grid ({MAX_FREQUENCY_RATE_HZ_S:g} Hz/s)"
            )
    return f


def check_room_to_wait(
    kind: str, start_s: float | None, now_s: float, waiting_starts: list[float]
) -> None:
    """ValueError if a function of ``kind`` dated ``start_s`` would wait (a start after
    ``now_s``) beside ``MAX_WAITING_PER_KIND`` others already waiting (``waiting_starts``; one
    with the same start is replaced, not added): the farm controller's rule, and the TSO
    API's before it sends the command."""
    if start_s is None or start_s <= now_s + _EPS_S:
        return
    others = {s for s in waiting_starts if abs(s - start_s) > _EPS_S}
    if len(others) >= MAX_WAITING_PER_KIND:
        raise ValueError(f"at most {MAX_WAITING_PER_KIND} {kind} functions may wait")


def _timed_kind(function: object) -> str | None:
    """The kind of a function with a window (``TIMED_FUNCTIONS``), else None."""
    if isinstance(function, AbsoluteConstraint):
        return SOURCE_ABSOLUTE
    if isinstance(function, PointSchedule | RegulationSchedule):
        return SOURCE_SCHEDULE
    if isinstance(function, DeltaConstraint):
        return SOURCE_DELTA
    return None


# ---------------------------------------------------------------------------- validation


# (value, name) as ``_optional`` calls them; the checks are base/quantities.py's
def _finite(value: object, name: str) -> float:
    return number(name, value)


def _non_negative(value: object, name: str) -> float:
    return number(name, value, minimum=0.0)


def _positive(value: object, name: str) -> float:
    return number(name, value, above=0.0)


def _optional(check, value: object, name: str) -> float | None:
    return None if value is None else check(value, name)


def _check_window(start_s: float | None, end_s: float | None) -> None:
    if start_s is not None and end_s is not None and end_s <= start_s:
        raise ValueError(f"end_s ({end_s!r}) must be after start_s ({start_s!r})")


def _set(obj: object, name: str, value: object) -> None:
    object.__setattr__(obj, name, value)


# ---------------------------------------------------------------------------- functions


@dataclass(frozen=True)
class AbsoluteConstraint:
    """The farm makes at most ``power_w`` from ``start_s`` to ``end_s``."""

    power_w: float
    ramp_w_per_s: float | None = None  # None: at once
    start_s: float | None = None  # None: from the tick it is applied at
    end_s: float | None = None  # None: until cleared or replaced

    def __post_init__(self) -> None:
        _set(self, "power_w", _non_negative(self.power_w, "power_w"))
        _set(self, "ramp_w_per_s", _optional(_positive, self.ramp_w_per_s, "ramp_w_per_s"))
        _set(self, "start_s", _optional(_non_negative, self.start_s, "start_s"))
        _set(self, "end_s", _optional(_non_negative, self.end_s, "end_s"))
        _check_window(self.start_s, self.end_s)


@dataclass(frozen=True)
class PointSchedule:
    """``points`` of ``(offset_s, power_w)`` after ``start_s``; strictly increasing offsets."""

    points: tuple[tuple[float, float], ...]
    interpolation: Literal["linear", "hold"] = "linear"
    start_s: float | None = None

    def __post_init__(self) -> None:
        try:
            pairs = [tuple(p) for p in self.points]
        except TypeError:
            raise ValueError(
                f"points must be (offset_s, power_w) pairs, got {self.points!r}"
            ) from None
        if not pairs:
            raise ValueError("points must hold at least one (offset_s, power_w) pair")
        checked = []
        for i, pair in enumerate(pairs):
            if len(pair) != 2:
                raise ValueError(f"points[{i}] must be an (offset_s, power_w) pair, got {pair!r}")
            checked.append(
                (
                    _non_negative(pair[0], f"points[{i}].offset_s"),
                    _non_negative(pair[1], f"points[{i}].power_w"),
                )
            )
        for i in range(1, len(checked)):
            if checked[i][0] <= checked[i - 1][0]:
                raise ValueError(
                    f"points[{i}].offset_s must be after points[{i - 1}].offset_s "
                    f"(strictly increasing), got {checked[i][0]!r} <= {checked[i - 1][0]!r}"
                )
        _set(self, "points", tuple(checked))
        if self.interpolation not in INTERPOLATIONS:
            raise ValueError(
                f"interpolation must be one of {', '.join(INTERPOLATIONS)}; got {self.interpolation!r}"
            )
        _set(self, "start_s", _optional(_non_negative, self.start_s, "start_s"))

    def value_w(self, offset_s: float) -> float | None:
        """The scheduled power ``offset_s`` after the start; None before the first point."""
        times = [t for t, _ in self.points]
        if offset_s < times[0] - _EPS_S:
            return None
        i = bisect.bisect_right(times, offset_s + _EPS_S) - 1
        if self.interpolation == "hold" or i >= len(times) - 1:
            return self.points[i][1]
        (t0, p0), (t1, p1) = self.points[i], self.points[i + 1]
        return p0 + (p1 - p0) * (offset_s - t0) / (t1 - t0)


@dataclass(frozen=True)
class RegulationSchedule:
    """``r = base_point_w + capacity_w * s`` with ``s[j]`` (in [-1, 1]) held over
    ``[start_s + j T, start_s + (j + 1) T)``, T = ``signal_period_s``."""

    base_point_w: float
    capacity_w: float
    signal: tuple[float, ...]
    signal_period_s: float = 2.0
    start_s: float | None = None

    def __post_init__(self) -> None:
        _set(self, "base_point_w", _non_negative(self.base_point_w, "base_point_w"))
        _set(self, "capacity_w", _positive(self.capacity_w, "capacity_w"))
        try:
            values = tuple(self.signal)
        except TypeError:
            raise ValueError(f"signal must be a sequence of numbers, got {self.signal!r}") from None
        if not values:
            raise ValueError("signal must hold at least one value")
        checked = []
        for j, s in enumerate(values):
            s = _finite(s, f"signal[{j}]")
            if not -1.0 <= s <= 1.0:
                raise ValueError(f"signal[{j}] must be in [-1, 1], got {s!r}")
            checked.append(s)
        _set(self, "signal", tuple(checked))
        _set(self, "signal_period_s", _positive(self.signal_period_s, "signal_period_s"))
        _set(self, "start_s", _optional(_non_negative, self.start_s, "start_s"))
        if self.base_point_w - self.capacity_w < 0.0:
            raise ValueError(
                f"base_point_w - capacity_w must be >= 0 (the signal's -1 asks for "
                f"{self.base_point_w - self.capacity_w!r} W)"
            )

    def value_w(self, offset_s: float) -> float | None:
        if offset_s < -_EPS_S:
            return None
        j = int(math.floor(offset_s / self.signal_period_s + 1e-9))
        s = self.signal[j] if j < len(self.signal) else 0.0  # after the end: the base point
        return self.base_point_w + self.capacity_w * s

    @property
    def duration_s(self) -> float:
        return len(self.signal) * self.signal_period_s


Schedule = PointSchedule | RegulationSchedule


@dataclass(frozen=True)
class DeltaConstraint:
    """Keep ``delta_w`` in reserve: ``r = P_available - delta_w``."""

    delta_w: float
    start_s: float | None = None
    end_s: float | None = None

    def __post_init__(self) -> None:
        _set(self, "delta_w", _non_negative(self.delta_w, "delta_w"))
        _set(self, "start_s", _optional(_non_negative, self.start_s, "start_s"))
        _set(self, "end_s", _optional(_non_negative, self.end_s, "end_s"))
        _check_window(self.start_s, self.end_s)


@dataclass(frozen=True)
class GradientConstraint:
    """The reference in force changes at most this fast (down defaults to up)."""

    ramp_up_w_per_s: float
    ramp_down_w_per_s: float | None = None

    def __post_init__(self) -> None:
        _set(self, "ramp_up_w_per_s", _positive(self.ramp_up_w_per_s, "ramp_up_w_per_s"))
        down = self.ramp_up_w_per_s if self.ramp_down_w_per_s is None else self.ramp_down_w_per_s
        _set(self, "ramp_down_w_per_s", _positive(down, "ramp_down_w_per_s"))


@dataclass(frozen=True)
class StopCommand:
    """Ramp the farm to zero at ``ramp_w_per_s`` (None: the gradient's down rate, else at once)."""

    ramp_w_per_s: float | None = None

    def __post_init__(self) -> None:
        _set(self, "ramp_w_per_s", _optional(_positive, self.ramp_w_per_s, "ramp_w_per_s"))


class FrequencyResponseFields(BaseModel):
    """The frequency response settings' fields, declared once (defaults: docs/grid-code.md,
    "Frequency response"): the core's :class:`FrequencyResponseSettings`, the bus message
    (``protocol.FrequencyResponseCommand``) and the TSO API's body take them from here."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    nominal_frequency_hz: float = Field(50.0, gt=0.0, description="nominal grid frequency f_n [Hz]")
    lfsm_o_enabled: bool = Field(True, description="LFSM-O (over-frequency) on")
    lfsm_o_threshold_hz: float = Field(
        50.2, gt=0.0, description="LFSM-O acts above this frequency f_o [Hz], above f_n"
    )
    lfsm_o_droop: float = Field(
        0.05, gt=0.0, le=1.0, description="LFSM-O droop, a fraction (0.05 = 5 %)"
    )
    lfsm_o_basis: LfsmOBasis = Field(
        "reference",
        description="LFSM-O reduces relative to the pre-disturbance reference or "
        "to the installed capacity",
    )
    lfsm_u_enabled: bool = Field(True, description="LFSM-U (under-frequency) on")
    lfsm_u_threshold_hz: float = Field(
        49.8, gt=0.0, description="LFSM-U acts below this frequency f_u [Hz], below f_n"
    )
    lfsm_u_droop: float = Field(
        0.05, gt=0.0, le=1.0, description="LFSM-U droop, a fraction (0.05 = 5 %)"
    )
    fsm_enabled: bool = Field(False, description="FSM (both directions, outside the deadband) on")
    fsm_droop: float = Field(0.05, gt=0.0, le=1.0, description="FSM droop, a fraction (0.05 = 5 %)")
    fsm_deadband_hz: float = Field(
        0.01, ge=0.0, description="FSM deadband around f_n [Hz], inside the LFSM thresholds"
    )
    measurement_timeout_s: float = Field(
        10.0, gt=0.0, description="a frequency measurement older than this is ignored [s]"
    )


class FrequencyResponseSettings(FrequencyResponseFields):
    """LFSM-O, LFSM-U and FSM settings in force: the fields of
    :class:`FrequencyResponseFields` (strictly typed: a flag is a bool, a frequency a number)
    and the rules between them. Invalid settings raise ``ValueError`` naming the field."""

    model_config = ConfigDict(strict=True)

    @model_validator(mode="after")
    def _consistent(self) -> FrequencyResponseSettings:
        f_n, f_o, f_u = (
            self.nominal_frequency_hz,
            self.lfsm_o_threshold_hz,
            self.lfsm_u_threshold_hz,
        )
        if not f_o > f_n:
            raise ValueError(f"lfsm_o_threshold_hz must be above nominal_frequency_hz, got {f_o!r}")
        if not f_u < f_n:
            raise ValueError(f"lfsm_u_threshold_hz must be below nominal_frequency_hz, got {f_u!r}")
        if self.fsm_deadband_hz >= min(f_o - f_n, f_n - f_u):
            raise ValueError(
                f"fsm_deadband_hz must be inside the LFSM thresholds, got {self.fsm_deadband_hz!r}"
            )
        return self


@dataclass(frozen=True)
class FallbackSettings:
    """What to do after ``silence_s`` without a TSO message (None: never fall back).

    ``supervision``: when the silence starts to count: ``"start"`` (from the first step: a
    TSO that never makes contact is a lost link too) or ``"heartbeat"`` (from the TSO's first
    heartbeat: a TSO that keeps its link alive is supervised, one that never sends a heartbeat
    is not)."""

    silence_s: float | None = None
    mode: Literal["default", "last"] = "last"
    default_power_w: float | None = None
    supervision: Literal["start", "heartbeat"] = "start"

    def __post_init__(self) -> None:
        _set(self, "silence_s", _optional(_positive, self.silence_s, "silence_s"))
        if self.mode not in FALLBACK_MODES:
            raise ValueError(f"mode must be one of {', '.join(FALLBACK_MODES)}; got {self.mode!r}")
        if self.supervision not in SUPERVISION_MODES:
            raise ValueError(
                f"supervision must be one of {', '.join(SUPERVISION_MODES)}; "
                f"got {self.supervision!r}"
            )
        _set(
            self,
            "default_power_w",
            _optional(_non_negative, self.default_power_w, "default_power_w"),
        )
        if self.mode == "default" and self.silence_s is not None and self.default_power_w is None:
            raise ValueError("default_power_w is required with mode 'default'")


GridCodeFunction = (
    AbsoluteConstraint
    | PointSchedule
    | RegulationSchedule
    | DeltaConstraint
    | GradientConstraint
    | StopCommand
    | FrequencyResponseSettings
)


# ---------------------------------------------------------------------------- decision


@dataclass(frozen=True)
class SourceLimit:
    """One active source and the farm power it asks for [W]."""

    source: str
    limit_w: float


@dataclass(frozen=True)
class ReferenceDecision:
    """The farm reference of one tick, and why."""

    reference_w: float
    winner: str
    active_sources: tuple[SourceLimit, ...]
    lowest_limit_w: float  # the lowest limit before stop, gradient and frequency
    frequency_hz: float | None  # the measurement in force (None: none, or too old)
    frequency_adjustment_w: float  # FSM + LFSM-U (additive part), after clipping
    in_fallback: bool
    waiting: tuple[str, ...] = ()  # functions set but unable to act (delta without P_available)
    frequency_sources: int = 0  # frequency sources with a fresh reading (the agreement)

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


# ---------------------------------------------------------------------------- the manager


class ReferenceManager:
    """Holds the grid-code functions in force and arbitrates them into the farm reference.

    Set functions with :meth:`apply` (or :meth:`clear` by name) at any time; they act from the
    next :meth:`step`. ``installed_capacity_w`` (N x rated) is the top limit.
    """

    def __init__(
        self,
        installed_capacity_w: float,
        *,
        frequency_response: FrequencyResponseSettings | None = None,
        fallback: FallbackSettings | None = None,
        release_gradient_w_per_s: float | None = None,
    ) -> None:
        self.installed_capacity_w = _positive(installed_capacity_w, "installed_capacity_w")
        self.release_gradient_w_per_s = (
            self.installed_capacity_w * DEFAULT_RELEASE_FRACTION_PER_MIN / 60.0
            if release_gradient_w_per_s is None
            else _positive(release_gradient_w_per_s, "release_gradient_w_per_s")
        )
        self._releasing = False  # after a curtailment ended: rising at the release rate
        self._was_in_fallback = False
        self.frequency_response = frequency_response or FrequencyResponseSettings()
        if not isinstance(self.frequency_response, FrequencyResponseSettings):
            raise ValueError("frequency_response must be a FrequencyResponseSettings")
        self.fallback = fallback or FallbackSettings()
        if not isinstance(self.fallback, FallbackSettings):
            raise ValueError("fallback must be a FallbackSettings")
        self.absolute: AbsoluteConstraint | None = None
        self.schedule: Schedule | None = None
        self.delta: DeltaConstraint | None = None
        self.gradient: GradientConstraint | None = None
        self.stop: StopCommand | None = None
        self._absolute_value_w: float | None = None  # the ramping absolute constraint
        self._gradient_state_w: float | None = None  # reference after the gradient stage
        # the last plausible reading of each frequency source: (f, time), by source name
        self._readings: dict[str, tuple[float, float]] = {}
        self._single_raise_since_s: float | None = None  # one source asking up, since
        self._lfsm_o_basis_w: float | None = None  # frozen pre-disturbance reference
        self._last_contact_s: float | None = None
        self._heartbeat_seen = False  # the TSO keeps its link alive (supervision "heartbeat")
        self._time_s: float | None = None  # time of the last step
        self._pending_contact = False
        self._pending_frequency: dict[str, float] = {}  # by source, timed by the next step
        # functions dated later than the last step, by kind, in start order, each with its place
        # in the order of application, which settles equal starts (the later one wins); the
        # place of the one in force of each kind
        self.waiting: dict[str, list[tuple[int, object]]] = {k: [] for k in TIMED_FUNCTIONS}
        self._n_applied = 0
        # (the step it first acted at, its place) of the one in force of each kind
        self._in_force_key: dict[str, tuple] = dict.fromkeys(TIMED_FUNCTIONS, (-math.inf, 0))
        self.rejected_frequency_readings = 0

    # -- setting functions
    def apply(self, function: GridCodeFunction) -> None:
        """Put a function in force (replacing the one of its kind). One dated later than the
        last step (``start_s`` ahead) waits beside the one in force and takes over at its start
        (a later one of the same kind and start replaces it)."""
        kind = _timed_kind(function)
        start_s = getattr(function, "start_s", None)
        now_s = self._time_s if self._time_s is not None else 0.0
        if kind is not None:
            self._n_applied += 1
        if kind is not None and start_s is not None and start_s > now_s + _EPS_S:
            check_room_to_wait(kind, start_s, now_s, [f.start_s for _, f in self.waiting[kind]])
            queue = [(n, f) for n, f in self.waiting[kind] if abs(f.start_s - start_s) > _EPS_S]
            queue.append((self._n_applied, function))
            queue.sort(key=lambda entry: entry[1].start_s)
            self.waiting[kind] = queue
            return
        if kind is not None:
            self._in_force_key[kind] = (None, self._n_applied)  # None: the next step
        if isinstance(function, AbsoluteConstraint):
            self.absolute = function
            self._absolute_value_w = None
        elif isinstance(function, PointSchedule | RegulationSchedule):
            self.schedule = function
        elif isinstance(function, DeltaConstraint):
            self.delta = function
        elif isinstance(function, GradientConstraint):
            self.gradient = function
        elif isinstance(function, StopCommand):
            self.stop = function
        elif isinstance(function, FrequencyResponseSettings):
            self.frequency_response = function
            self._lfsm_o_basis_w = None
        else:
            raise ValueError(
                f"function must be a grid-code function, got {type(function).__name__}"
            )

    def clear(self, function: str) -> None:
        """Take a function out of force: one of ``CLEARABLE`` ('stop' releases the stop)."""
        if function not in CLEARABLE:
            raise ValueError(f"function must be one of {', '.join(CLEARABLE)}; got {function!r}")
        if function != SOURCE_GRADIENT and getattr(self, function) is not None:
            self._releasing = True  # a curtailment ends: the return ramps (a gradient is none)
        setattr(self, function, None)
        if function in self.waiting:
            self.waiting[function] = []  # the ones waiting go too
        if function == SOURCE_ABSOLUTE:
            self._absolute_value_w = None

    def release_rate_w_per_s(self) -> float:
        """How fast the reference returns after a curtailment ends: the release gradient, or
        the up rate of the operator's power gradient constraint where that is stricter."""
        if self.gradient is not None:
            return min(self.release_gradient_w_per_s, self.gradient.ramp_up_w_per_s)
        return self.release_gradient_w_per_s

    def start_curtailed(self) -> None:
        """Start from zero and rise at the release rate: what a restart does when it cannot
        know the curtailments in force (a state file refused: edited, foreign, unreadable). A
        stop it could not see is then the worst case it holds; the functions set since act as
        ever, and the frequency response on top of it."""
        self._gradient_state_w = 0.0
        self._releasing = True

    def hold_stale(self) -> None:
        """After :meth:`restore` of a state too old to be the operator's last word, yet no proof
        that its curtailments ended: every limit it holds stays (until the operator clears it
        or its window ends), and the reference rises from the one in force then (zero if none)
        only at the release rate."""
        if self._gradient_state_w is None:
            self._gradient_state_w = 0.0
        self._releasing = True

    @property
    def releasing(self) -> bool:
        """Whether a release is under way (the reference rises at the release rate)."""
        return self._releasing

    def measure_frequency(
        self,
        frequency_hz: float,
        time_s: float | None = None,
        source: str = DEFAULT_FREQUENCY_SOURCE,
    ) -> None:
        """A grid frequency measurement of ``source`` (a meter's name; taken at ``time_s``,
        default: the next step's time). One outside ``PLAUSIBLE_FREQUENCY_HZ``, or moving
        faster than ``MAX_FREQUENCY_RATE_HZ_S`` from the source's last plausible one, is
        rejected (counted in ``rejected_frequency_readings``); that one stays in force."""
        f = _positive(frequency_hz, "frequency_hz")
        if not isinstance(source, str) or not 0 < len(source) <= 64:
            raise ValueError(f"source must be a name of 1-64 characters, got {source!r:.80}")
        if time_s is None:
            self._pending_frequency[source] = f
            return
        time_s = _non_negative(time_s, "time_s")
        try:
            check_frequency_reading(f, self._readings.get(source), time_s)
        except ValueError:
            self.rejected_frequency_readings += 1
            return
        self._readings[source] = (f, time_s)
        if len(self._readings) > MAX_FREQUENCY_SOURCES:  # the one heard of longest ago goes
            del self._readings[min(self._readings, key=lambda name: self._readings[name][1])]

    def note_contact(self, time_s: float | None = None, *, heartbeat: bool = False) -> None:
        """A message from the TSO arrived (for the communication-loss fallback); ``heartbeat``:
        it was the TSO's heartbeat (it starts the supervision ``"heartbeat"``)."""
        if heartbeat:
            self._heartbeat_seen = True
        if time_s is None:
            self._pending_contact = True
        else:
            self._last_contact_s = _non_negative(time_s, "time_s")

    # -- persistence (the last valid reference survives a restart of the farm controller)
    def snapshot(self) -> dict:
        """The functions in force and the ramp states, as plain JSON-able data.

        Start times are grid times (already resolved), so a restarted controller of a farm that
        kept running resumes every window and schedule where it was (and knows the time of its
        last step: a function dated before it acts at once). Frequency measurements
        and the time of the last TSO contact are not kept: they are facts of the moment; a
        communication-loss fallback in force is (it holds until the TSO is heard again).
        """

        def function(value) -> dict | None:
            if value is None:
                return None
            fields = (
                value.model_dump() if isinstance(value, BaseModel) else dataclasses.asdict(value)
            )
            return {"type": type(value).__name__, **fields}

        return {
            "absolute": function(self.absolute),
            "schedule": function(self.schedule),
            "delta": function(self.delta),
            "gradient": function(self.gradient),
            "stop": function(self.stop),
            "frequency_response": function(self.frequency_response),
            "absolute_value_w": self._absolute_value_w,
            "reference_in_force_w": self._gradient_state_w,
            "waiting": {
                kind: [function(f) for _, f in queue] for kind, queue in self.waiting.items()
            },
            "releasing": self._releasing,
            "in_fallback": self._was_in_fallback,
            "time_s": self._time_s,
        }

    def restore(self, snapshot: dict) -> None:
        """Put the functions of a :meth:`snapshot` back in force (ValueError, naming the entry,
        for anything that is not a valid snapshot; nothing changes then)."""
        if not isinstance(snapshot, dict):
            raise ValueError("snapshot must be a dict")
        types = {
            cls.__name__: cls
            for cls in (
                AbsoluteConstraint,
                PointSchedule,
                RegulationSchedule,
                DeltaConstraint,
                GradientConstraint,
                StopCommand,
                FrequencyResponseSettings,
            )
        }
        allowed = {
            "absolute": ("AbsoluteConstraint",),
            "schedule": ("PointSchedule", "RegulationSchedule"),
            "delta": ("DeltaConstraint",),
            "gradient": ("GradientConstraint",),
            "stop": ("StopCommand",),
            "frequency_response": ("FrequencyResponseSettings",),
        }

        def parse(name: str, entry, type_names):
            if not isinstance(entry, dict) or entry.get("type") not in type_names:
                raise ValueError(f"snapshot {name} must be one of {type_names}, got {entry!r:.80}")
            fields = {k: v for k, v in entry.items() if k != "type"}
            for key in ("points",):  # JSON has lists where the functions hold tuples
                if key in fields and isinstance(fields[key], list):
                    fields[key] = tuple(tuple(p) if isinstance(p, list) else p for p in fields[key])
            if "signal" in fields and isinstance(fields["signal"], list):
                fields["signal"] = tuple(fields["signal"])
            try:
                return types[entry["type"]](**fields)
            except TypeError as error:
                raise ValueError(f"snapshot {name}: {error}") from None

        restored: dict[str, object] = {}
        for name, type_names in allowed.items():
            entry = snapshot.get(name)
            restored[name] = None if entry is None else parse(name, entry, type_names)
        waiting_entry = snapshot.get("waiting") or {}
        if not isinstance(waiting_entry, dict) or not set(waiting_entry) <= set(TIMED_FUNCTIONS):
            raise ValueError(f"snapshot waiting must map {TIMED_FUNCTIONS} to lists")
        waiting: dict[str, list] = {kind: [] for kind in TIMED_FUNCTIONS}
        for kind, entries in waiting_entry.items():
            if not isinstance(entries, list) or len(entries) > MAX_WAITING_PER_KIND:
                raise ValueError(
                    f"snapshot waiting {kind} must be a list of at most "
                    f"{MAX_WAITING_PER_KIND} functions"
                )
            functions = [parse(f"waiting {kind}", e, allowed[kind]) for e in entries]
            if any(f.start_s is None for f in functions):
                raise ValueError(f"snapshot waiting {kind}: every waiting function has a start_s")
            # in the order they were saved, after the ones in force (which started before)
            waiting[kind] = sorted(enumerate(functions, start=1), key=lambda e: e[1].start_s)
        absolute_value = _optional(
            _non_negative, snapshot.get("absolute_value_w"), "absolute_value_w"
        )
        in_force = _optional(
            _non_negative, snapshot.get("reference_in_force_w"), "reference_in_force_w"
        )
        releasing = snapshot.get("releasing", False)
        if not isinstance(releasing, bool):
            raise ValueError(f"snapshot releasing must be a bool, got {releasing!r:.40}")
        in_fallback = snapshot.get("in_fallback", False)
        if not isinstance(in_fallback, bool):
            raise ValueError(f"snapshot in_fallback must be a bool, got {in_fallback!r:.40}")
        time_s = _optional(_non_negative, snapshot.get("time_s"), "time_s")
        for name, value in restored.items():
            if name == "frequency_response":
                self.frequency_response = value or FrequencyResponseSettings()
            else:
                setattr(self, name, value)
        self.waiting = waiting
        self._releasing = releasing
        self._was_in_fallback = in_fallback
        if in_fallback:  # silent since before the restart: until the TSO is heard again
            self._last_contact_s, self._heartbeat_seen = -math.inf, True
        # the farm time of the last step: what is dated before it acts at once
        self._time_s = time_s
        self._n_applied = sum(len(queue) for queue in waiting.values())
        self._in_force_key = dict.fromkeys(TIMED_FUNCTIONS, (-math.inf, 0))
        self._absolute_value_w = absolute_value if self.absolute is not None else None
        self._gradient_state_w = in_force
        self._lfsm_o_basis_w = None

    # -- the tick
    def step(
        self,
        time_s: float,
        dt_s: float,
        available_power_w: float | None = None,
        frequency_hz: float | None = None,
        scenario_reference_w: float | None = None,
    ) -> ReferenceDecision:
        """The reference at ``time_s``; ``frequency_hz`` is a new measurement (None: none this
        tick), ``scenario_reference_w`` the plant's own default setpoint (None: none)."""
        time_s = _non_negative(time_s, "time_s")
        dt_s = _positive(dt_s, "dt_s")
        available = _optional(_non_negative, available_power_w, "available_power_w")
        scenario_w = _optional(_non_negative, scenario_reference_w, "scenario_reference_w")
        pending, self._pending_frequency = self._pending_frequency, {}
        for source, f in pending.items():
            if frequency_hz is None or source != DEFAULT_FREQUENCY_SOURCE:
                self.measure_frequency(f, time_s, source)
        if frequency_hz is not None:
            self.measure_frequency(frequency_hz, time_s)
        if self._pending_contact or self._last_contact_s is None:
            self._last_contact_s = time_s
            self._pending_contact = False
        self._time_s = time_s
        capacity = self.installed_capacity_w
        previous_w = self._gradient_state_w

        self._resolve_start_times(time_s)
        self._take_over_waiting(time_s)
        self._expire(time_s)
        in_fallback = self._in_fallback(time_s)
        if self._was_in_fallback and not in_fallback:
            self._releasing = True
        self._was_in_fallback = in_fallback
        active: list[SourceLimit] = [SourceLimit(SOURCE_CAPACITY, capacity)]
        waiting: list[str] = []

        # 1. limits: lowest wins
        tso_absolute = self.absolute is not None and self.absolute.start_s <= time_s + _EPS_S
        schedule_w = self._schedule_value_w(time_s)
        fallback_default = in_fallback and self.fallback.mode == "default"
        if fallback_default:
            active.append(
                SourceLimit(SOURCE_FALLBACK, min(self.fallback.default_power_w, capacity))
            )
        else:
            if tso_absolute:
                active.append(SourceLimit(SOURCE_ABSOLUTE, self._absolute_step_w(previous_w, dt_s)))
            if schedule_w is not None:
                active.append(SourceLimit(SOURCE_SCHEDULE, schedule_w))
        tso_sets_level = fallback_default or tso_absolute or schedule_w is not None
        if scenario_w is not None and not tso_sets_level:
            active.append(SourceLimit(SOURCE_SCENARIO, scenario_w))
        if self.delta is not None and self.delta.start_s <= time_s + _EPS_S:
            if available is None:
                waiting.append(SOURCE_DELTA)
            else:
                active.append(SourceLimit(SOURCE_DELTA, max(available - self.delta.delta_w, 0.0)))
        lowest = min(active, key=lambda s: (s.limit_w, _LIMIT_PRIORITY.index(s.source)))
        reference_w, winner = lowest.limit_w, lowest.source

        # 2. gradient and 3. stop act on the reference in force (previous tick's, after them)
        if self.gradient is not None and previous_w is not None:
            change = reference_w - previous_w
            limited = previous_w + min(
                max(change, -self.gradient.ramp_down_w_per_s * dt_s),
                self.gradient.ramp_up_w_per_s * dt_s,
            )
            active.append(SourceLimit(SOURCE_GRADIENT, limited))
            if limited != reference_w:
                reference_w, winner = limited, SOURCE_GRADIENT
        if self.stop is not None:  # only ever lower: a limit below the stop's ramp holds
            rate = self.stop.ramp_w_per_s
            if rate is None and self.gradient is not None:
                rate = self.gradient.ramp_down_w_per_s
            start_w = reference_w if previous_w is None else previous_w
            stop_w = 0.0 if rate is None else max(start_w - rate * dt_s, 0.0)
            active.append(SourceLimit(SOURCE_STOP, stop_w))
            if stop_w <= reference_w:
                reference_w, winner = stop_w, SOURCE_STOP
        if self._releasing and self.stop is None:  # from zero if no reference was in force
            previous = previous_w if previous_w is not None else 0.0
            ceiling = previous + self.release_rate_w_per_s() * dt_s
            if reference_w > ceiling:
                reference_w, winner = ceiling, SOURCE_RELEASE
                active.append(SourceLimit(SOURCE_RELEASE, ceiling))
            elif reference_w >= lowest.limit_w:  # not while a stricter gradient holds it
                self._releasing = False  # back at the limits in force
        self._gradient_state_w = reference_w

        # 4. frequency response
        frequency, n_sources = self._frequency_in_force(time_s)
        adjustment_w = 0.0
        if self.stop is None and frequency is not None:
            reference_w, winner, adjustment_w = self._frequency_response(
                frequency, reference_w, winner, available, active, time_s, n_sources
            )
        else:
            self._single_raise_since_s = None
            if frequency is None or frequency <= self.frequency_response.lfsm_o_threshold_hz:
                self._lfsm_o_basis_w = None

        reference_w = min(max(reference_w, 0.0), capacity)
        return ReferenceDecision(
            reference_w=reference_w,
            winner=winner,
            active_sources=tuple(active),
            lowest_limit_w=lowest.limit_w,
            frequency_hz=frequency,
            frequency_adjustment_w=adjustment_w,
            in_fallback=in_fallback,
            waiting=tuple(waiting),
            frequency_sources=n_sources,
        )

    # -- internals
    def _resolve_start_times(self, time_s: float) -> None:
        """A function sent without a start time starts at the first tick that sees it."""
        for name in ("absolute", "schedule", "delta"):
            function = getattr(self, name)
            if function is not None and function.start_s is None:
                end_s = getattr(function, "end_s", None)
                if end_s is not None and end_s <= time_s + _EPS_S:
                    setattr(self, name, None)  # its end has already passed
                    if name == SOURCE_ABSOLUTE:
                        self._absolute_value_w = None
                else:
                    setattr(self, name, dataclasses.replace(function, start_s=time_s))

    def _take_over_waiting(self, time_s: float) -> None:
        """Waiting functions whose start has come replace the one in force: of those that
        started, the one that started last (of equal starts, the one applied last) is in force."""
        for kind, queue in self.waiting.items():
            acted_s, order = self._in_force_key[kind]
            if acted_s is None:  # applied since the last step: it acts from this one
                self._in_force_key[kind] = acted_s, order = time_s, order
            due = [(f.start_s, n, f) for n, f in queue if f.start_s <= time_s + _EPS_S]
            if not due:
                continue
            self.waiting[kind] = [(n, f) for n, f in queue if f.start_s > time_s + _EPS_S]
            start_s, newest_order, newest = max(due, key=lambda entry: entry[:2])
            if getattr(self, kind) is None or (start_s, newest_order) > (acted_s, order):
                setattr(self, kind, newest)
                self._in_force_key[kind] = (start_s, newest_order)
                if kind == SOURCE_ABSOLUTE:
                    self._absolute_value_w = None

    def _expire(self, time_s: float) -> None:
        if (
            self.absolute is not None
            and self.absolute.end_s is not None
            and time_s >= self.absolute.end_s - _EPS_S
        ):
            self.absolute, self._absolute_value_w = None, None  # the waiting ones stay
            self._releasing = True  # the end of its window: the return ramps
        if (
            self.delta is not None
            and self.delta.end_s is not None
            and time_s >= self.delta.end_s - _EPS_S
        ):
            self.delta = None
            self._releasing = True

    @property
    def supervised(self) -> bool:
        """Whether the TSO's silence counts now (a silence set, and its supervision started)."""
        return self.fallback.silence_s is not None and (
            self.fallback.supervision == "start" or self._heartbeat_seen
        )

    def _in_fallback(self, time_s: float) -> bool:
        return self.supervised and time_s - self._last_contact_s >= self.fallback.silence_s - _EPS_S

    def _schedule_value_w(self, time_s: float) -> float | None:
        if self.schedule is None:
            return None
        value = self.schedule.value_w(time_s - self.schedule.start_s)
        return None if value is None else max(value, 0.0)

    def _absolute_step_w(self, previous_w: float | None, dt_s: float) -> float:
        target = self.absolute.power_w
        rate = self.absolute.ramp_w_per_s
        if rate is None:
            self._absolute_value_w = target
        else:
            value = self._absolute_value_w
            if value is None:  # the ramp starts from the reference in force
                value = target if previous_w is None else previous_w
            step = rate * dt_s
            self._absolute_value_w = value + min(max(target - value, -step), step)
        return self._absolute_value_w

    def _frequency_in_force(self, time_s: float) -> tuple[float | None, int]:
        """The frequency every fresh source agrees on, and how many sources are fresh: of
        their readings the one closest to nominal (nominal itself when they straddle it)."""
        timeout_s = self.frequency_response.measurement_timeout_s + _EPS_S
        fresh = [f for f, at_s in self._readings.values() if time_s - at_s <= timeout_s]
        if not fresh:
            return None, 0
        f_n = self.frequency_response.nominal_frequency_hz
        if min(fresh) < f_n < max(fresh):
            return f_n, len(fresh)
        return min(fresh, key=lambda f: abs(f - f_n)), len(fresh)

    def _frequency_response(
        self,
        f: float,
        reference_w: float,
        winner: str,
        available: float | None,
        active: list[SourceLimit],
        time_s: float,
        n_sources: int,
    ):
        fr = self.frequency_response
        f_n = fr.nominal_frequency_hz
        capacity = self.installed_capacity_w
        # LFSM-O: a limit relative to the frozen pre-disturbance reference
        if fr.lfsm_o_enabled and f > fr.lfsm_o_threshold_hz:
            if self._lfsm_o_basis_w is None:
                self._lfsm_o_basis_w = reference_w if fr.lfsm_o_basis == "reference" else capacity
            basis = self._lfsm_o_basis_w
            limit = max(basis * (1.0 - (f - fr.lfsm_o_threshold_hz) / f_n / fr.lfsm_o_droop), 0.0)
            active.append(SourceLimit(SOURCE_LFSM_O, limit))
            if limit < reference_w:
                reference_w, winner = limit, SOURCE_LFSM_O
        else:
            self._lfsm_o_basis_w = None
        # FSM (deviation clipped at the LFSM thresholds) and LFSM-U: additive
        adjustment_w = 0.0
        fsm_w = 0.0
        if fr.fsm_enabled:
            deviation = min(
                max(f - f_n, fr.lfsm_u_threshold_hz - f_n), fr.lfsm_o_threshold_hz - f_n
            )
            beyond = max(abs(deviation) - fr.fsm_deadband_hz, 0.0)
            fsm_w = -math.copysign(beyond, deviation) * capacity / f_n / fr.fsm_droop
        lfsm_u_w = 0.0
        if fr.lfsm_u_enabled and f < fr.lfsm_u_threshold_hz:
            lfsm_u_w = capacity * (fr.lfsm_u_threshold_hz - f) / f_n / fr.lfsm_u_droop
        adjustment_w = fsm_w + lfsm_u_w
        if adjustment_w > 0.0 and n_sources < 2:  # one source alone: a dwell, then a cap
            if self._single_raise_since_s is None:
                self._single_raise_since_s = time_s
            if time_s - self._single_raise_since_s < SINGLE_SOURCE_DWELL_S - _EPS_S:
                cap_w = 0.0
            else:
                cap_w = SINGLE_SOURCE_RAISE_FRACTION * capacity
            if adjustment_w > cap_w:
                scale = cap_w / adjustment_w
                fsm_w, lfsm_u_w, adjustment_w = fsm_w * scale, lfsm_u_w * scale, cap_w
        else:
            self._single_raise_since_s = None
        if adjustment_w != 0.0:
            adjusted = reference_w + adjustment_w
            if adjustment_w > 0.0:  # only from the reserve, which must be known
                adjusted = min(
                    adjusted, reference_w if available is None else max(reference_w, available)
                )
            adjusted = min(max(adjusted, 0.0), capacity)
            adjustment_w = adjusted - reference_w
            if fsm_w != 0.0:
                active.append(SourceLimit(SOURCE_FSM, adjusted))
            if lfsm_u_w != 0.0:
                active.append(SourceLimit(SOURCE_LFSM_U, adjusted))
            if adjustment_w != 0.0:
                reference_w = adjusted
                winner = SOURCE_LFSM_U if lfsm_u_w != 0.0 else SOURCE_FSM
        return reference_w, winner, adjustment_w


def mw_per_min_to_w_per_s(rate_mw_per_min: float) -> float:
    """A ramp rate as grid codes write it (MW/min) in W/s."""
    return float(rate_mw_per_min) * 1e6 / 60.0
