"""Every message the farm's services exchange, and every key expression they use.

The networked farm is a set of processes talking over Zenoh:

    turbine agent    --SensorReading-->    farm controller (plant/turbine/<id>/sensors, offline)
    turbine agent    --TurbineStatus-->    farm controller (turbine/<id>/status)
    farm controller  --TurbineDemand-->    turbine agent   (turbine/<id>/demand)
    TSO API          --ReferenceCommand--> farm controller (reference)
    TSO API          --SetpointCommand-->  farm controller (tso/setpoint)
    TSO API          --ScheduleCommand-->  farm controller (tso/schedule)
    TSO API          --FrequencyResponseCommand--> farm controller (tso/frequency_response)
    TSO API          --TsoHeartbeat-->     farm controller (tso/heartbeat, the TSO's)
    TSO API, meter   --FrequencyMeasurement--> farm controller (grid/frequency)
    farm controller  --FarmState-->        everyone        (farm/state)
    plant            --ClockTick-->        everyone        (clock)
    plant            --WindField-->        viewers         (plant/wind_field, about 1 Hz)
    plant            --PlantTruth-->       recorders       (plant/truth: no controller reads it)
    plant (the flow) --RotorWind-->        turbine agent   (plant/turbine/<id>/rotor_wind)
    turbine agent    --TurbineSamples-->   plant, recorders (telemetry/turbine/<id>/samples)

The plant is the farm's flow (``windfarm_apc_services.plant.flow``): once per flow step it
sends each turbine its rotor-effective wind for a coming flow step (``RotorWind``), and each
agent, whose process hosts its turbine's physics (``windfarm_apc.base.turbine_io``), sends its
wake state and readings of the flow step back (``TurbineSamples``). Per tick an agent sends
its status and receives its demand; a ``SensorReading`` goes out only for a turbine whose
agent is lost (the farm's measurement of an offline turbine).

Every key sits under ``windfarm/<farm>/``; 1.x key expressions have no leading slash and
wildcards appear only on the subscribing side (``*_key_all`` builders). Each message class
holds its key layout once (``KEY_LAYOUT``); the plain builder functions below are derived from
it, so no key string is typed twice.

Wire format: the model's JSON (pydantic's serializer writes the shortest repr of each float, so
floats round-trip exactly). A received payload goes through a :class:`Decoder`, which validates
it strictly, checks the farm and turbine it claims against the key it arrived on, and counts and
logs (rate-limited) whatever it rejects. The decoder never raises.

No I/O and no clock here, except the monotonic clock the decoder uses to rate-limit its logs.
"""

from __future__ import annotations

import base64
import logging
import math
import re
import time
from collections import Counter
from collections.abc import Callable
from typing import Annotated, Any, ClassVar, Literal, NamedTuple, TypeVar, get_args

import numpy as np
from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    StringConstraints,
    ValidationError,
    model_validator,
)

from windfarm_apc.base import dtu10mw
from windfarm_apc.base.grid_code import FrequencyResponseFields

__all__ = [
    "ID_PATTERN",
    "KEY_ROOT",
    "MAX_PAYLOAD_BYTES",
    "MAX_WIND_FIELD_CELLS",
    "MESSAGE_TYPES",
    "REJECT_REASONS",
    "MAX_SCHEDULE_POINTS",
    "SCHEDULE_KINDS",
    "SETPOINT_FUNCTIONS",
    "ScheduleKind",
    "SetpointFunction",
    "TsoCommand",
    "ActiveSource",
    "ClockTick",
    "CommandAction",
    "FrequencyMeasurement",
    "FrequencyResponseCommand",
    "PccMeasurement",
    "ScheduleCommand",
    "SetpointCommand",
    "TsoHeartbeat",
    "Decoder",
    "FarmState",
    "KeyFields",
    "Message",
    "ReferenceCommand",
    "SensorReading",
    "TurbineDemand",
    "TurbineStatus",
    "TurbineSummary",
    "PlantTruth",
    "RotorWind",
    "TurbineSamples",
    "WindField",
    "alive_farm_controller_key",
    "alive_key_all",
    "alive_plant_key",
    "alive_telemetry_key",
    "alive_turbine_key",
    "alive_turbine_key_all",
    "decode",
    "encode",
    "farm_id_from_key",
    "farm_key_all",
    "key_of",
    "message_key",
    "message_types_by_name",
    "parse_key",
    "subscription_key",
    "turbine_id_from_key",
    "validate_id",
]

logger = logging.getLogger(__name__)

KEY_ROOT = "windfarm"
# Farm and turbine ids are single key-expression chunks: no '/', no wildcard or special chars.
ID_PATTERN = r"^[A-Za-z0-9_-]{1,64}$"
_ID_RE = re.compile(ID_PATTERN)
# A message is a few hundred bytes; FarmState of a few hundred turbines stays well under this.
MAX_PAYLOAD_BYTES = 64 * 1024
# A message of a tick further ahead of the receiver's clock (the plant's ticks as it last heard
# them) is no message of this farm's present: rejected and counted, so that one well-formed
# message with a huge tick cannot latch a service on a time that never comes.
MAX_TICKS_AHEAD = 5


def tick_too_far_ahead(message_tick: int, clock_tick: int | None) -> bool:
    """Whether ``message_tick`` is more than ``MAX_TICKS_AHEAD`` ahead of ``clock_tick`` (a
    receiver that has not heard the clock yet judges nothing)."""
    return clock_tick is not None and message_tick > clock_tick + MAX_TICKS_AHEAD


# Placeholders of KEY_LAYOUT; the farm chunk is implicit (KEY_ROOT/<farm>/<layout>).
_TURBINE_PLACEHOLDER = "{turbine_id}"


def validate_id(value: str, name: str = "id") -> str:
    """Return ``value`` if it is a valid farm/turbine id, else raise ValueError naming ``name``."""
    if not isinstance(value, str) or not _ID_RE.fullmatch(value):
        raise ValueError(
            f"{name} must be 1-64 characters of [A-Za-z0-9_-] (no '/', '*', '$', '?', '#'), "
            f"got {value!r}"
        )
    return value


def _check_id(value: str) -> str:
    return validate_id(value, "id")


Id = Annotated[str, StringConstraints(strict=True), AfterValidator(_check_id)]
# Finite floats only: the model config forbids NaN and inf (allow_inf_nan=False).
NonNegativeFloat = Annotated[float, Field(ge=0.0)]
NonNegativeInt = Annotated[int, Field(ge=0)]
ShortText = Annotated[str, StringConstraints(min_length=1, max_length=64)]
PositiveFloat = Annotated[float, Field(gt=0.0)]
# A TSO command's id: the farm state echoes the ids it applied, so the API can confirm them.
CommandId = Annotated[str, StringConstraints(strict=True, pattern=r"^[A-Za-z0-9_-]{1,64}$")]
# Points of a schedule, samples of a regulation signal: 2048 keep a ScheduleCommand well
# under MAX_PAYLOAD_BYTES (an hour of a 2 s signal is 1800).
MAX_SCHEDULE_POINTS = 2048


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class Message(_Strict):
    """Fields every message carries.

    ``sent_wall_time_s`` is the sender's wall clock (Unix time) when it published the message;
    ``windfarm_apc.base.bus.Bus.publish`` stamps it, so a message built in a pure core may leave it
    at 0. Simulated time is ``time_s`` at tick ``tick``.
    """

    # Key layout under windfarm/<farm>/, set by each concrete message class.
    KEY_LAYOUT: ClassVar[str] = ""
    # Zenoh congestion control of the class's publishers (``Bus.publisher``). "block": a
    # message of the control loop (readings, commands, statuses, demands, the clock, the TSO's
    # commands) is never dropped; a full link makes its publisher wait. "drop": what only
    # viewers, recorders and the TSO API watch (FarmState, WindField) is dropped by the router
    # or the sender when a link stays full, so a stalled subscriber of it (a frozen viewer)
    # cannot hold the publisher's link, and the loop behind it, at the router
    # (tests/test_congestion.py). The lockstep plant's wait for the last farm state does not
    # rely on one message: the farm controller re-sends it until the plant leaves.
    CONGESTION: ClassVar[Literal["block", "drop"]] = "block"

    farm_id: Id
    tick: NonNegativeInt
    time_s: NonNegativeFloat
    sent_wall_time_s: NonNegativeFloat = 0.0

    @classmethod
    def key(cls, farm_id: str, turbine_id: str | None = None) -> str:
        """The key one message of this class is published on (``message_key``)."""
        return message_key(cls, farm_id, turbine_id)

    @classmethod
    def key_all(cls, farm_id: str) -> str:
        """The key expression of every message of this class in the farm (``subscription_key``)."""
        return subscription_key(cls, farm_id)


class SensorReading(Message):
    """What a turbine measures at tick k (plant -> agent): no wind speed at the rotor and no
    available power (the agent estimates both; the plant's truth is ``PlantTruth``)."""

    KEY_LAYOUT: ClassVar[str] = "plant/turbine/{turbine_id}/sensors"

    turbine_id: Id
    rotor_speed_rad_s: float
    generator_speed_rad_s: float
    pitch_deg: float
    generator_torque_n_m: float
    generator_power_w: float
    thrust_n: float
    online: bool


# The powers a turbine's status may claim [W]: a turbine motors a little at low speed, and
# makes at most its rating and a small margin (the plant caps the generator at rated power). A
# status outside is no turbine's: refused at the bus, counted, and the farm sees it as silent.
MOTORING_POWER_MAX_W = 0.05 * dtu10mw.RATED_POWER_W
STATUS_POWER_MAX_W = 1.1 * dtu10mw.RATED_POWER_W
StatusPower = Annotated[float, Field(ge=-MOTORING_POWER_MAX_W, le=STATUS_POWER_MAX_W)]
StatusDemand = Annotated[float, Field(ge=0.0, le=STATUS_POWER_MAX_W)]


class TurbineStatus(Message):
    """What the farm controller needs from one turbine (agent -> farm)."""

    KEY_LAYOUT: ClassVar[str] = "turbine/{turbine_id}/status"

    turbine_id: Id
    p_gen_w: StatusPower
    saturated: bool
    mode: ShortText
    p_dem_w: StatusDemand  # the demand the turbine controller used this tick
    # the agent's estimates from its readings (wind_estimator): the rotor-effective wind speed
    # and the power the turbine would make greedy at it (None: no estimate)
    available_power_w: StatusDemand | None = None
    rotor_wind_speed_m_s: Annotated[float, Field(ge=0.0, le=100.0)] | None = None
    pitch_deg: Annotated[float, Field(ge=-30.0, le=100.0)]
    rotor_speed_rad_s: Annotated[float, Field(ge=-10.0, le=10.0)]
    rotor_speed_reference_rad_s: Annotated[float, Field(ge=-10.0, le=10.0)]
    # where p_dem_w came from: "farm" (a demand of the farm controller, fresh), "initial" (none
    # received yet: the feed-forward share at tick 0, else the turbine's present power), "hold"
    # (the last demand, older than a tick), "fallback-last" / "fallback-cap" / "fallback-greedy"
    # (the farm controller silent for longer than the agent's hold time)
    demand_source: ShortText | None = None
    # real time: the ticks this agent stepped without the farm controller's demand in by its
    # deadline, since it started (cumulative; None: lockstep, where no tick has a deadline)
    deadline_misses: NonNegativeInt | None = None


class TurbineDemand(Message):
    """The power demanded of one turbine (farm -> agent), and its limit: the most the turbine
    may make should the farm controller fall silent (its share of the farm's reference; the
    agent's fallback never exceeds the last one received; None: the demand carries none, the
    last one stays in force)."""

    KEY_LAYOUT: ClassVar[str] = "turbine/{turbine_id}/demand"

    turbine_id: Id
    p_dem_w: NonNegativeFloat
    limit_w: NonNegativeFloat | None = None


class ReferenceCommand(Message):
    """The farm's power reference set by the TSO (API -> farm controller).

    Later issues add ramps and schedules as new optional fields; unknown fields stay rejected.
    """

    KEY_LAYOUT: ClassVar[str] = "reference"

    reference_w: NonNegativeFloat
    source: ShortText


class TurbineSummary(_Strict):
    """One turbine's line in :class:`FarmState`; ``last_seen_s`` is the simulated time of the
    last status received from it."""

    turbine_id: Id
    p_gen_w: float
    p_dem_w: NonNegativeFloat
    saturated: bool
    mode: ShortText
    last_seen_s: NonNegativeFloat
    # False: the farm controller does not control it now (agent gone, or its status too old);
    # p_gen_w is then the plant's measurement of it and p_dem_w what it is asked to hold
    online: bool = True


class ActiveSource(_Strict):
    """One grid-code source in force and the farm power it asks for (see FarmState)."""

    source: ShortText
    limit_w: NonNegativeFloat


class PendingFunction(_Strict):
    """A grid-code function dated in the future, waiting beside the one in force (see
    FarmState): its kind, its start (and end) in grid time, what it asks for (an absolute
    constraint's power, a reserve's delta; None for a schedule)."""

    function: Literal["absolute", "schedule", "delta"]
    start_s: NonNegativeFloat
    end_s: NonNegativeFloat | None = None
    power_w: NonNegativeFloat | None = None


# At most this many functions wait (grid_code.MAX_WAITING_PER_KIND of each of the 3 kinds).
MAX_PENDING_FUNCTIONS = 96


class FarmState(Message):
    """The farm controller's view after tick k (farm -> everyone).

    ``reference_source`` is the source that set ``reference_w`` (the winner of the
    grid-code arbitration); ``active_sources`` lists every source in force with its limit;
    ``frequency_hz`` is the grid frequency measurement in force; ``applied_command_ids`` the
    ids of the last TSO commands applied (newest last), so the API can confirm a command.
    """

    KEY_LAYOUT: ClassVar[str] = "farm/state"
    CONGESTION: ClassVar[Literal["block", "drop"]] = "drop"  # watched, not in the loop

    reference_w: NonNegativeFloat
    reference_source: ShortText
    total_power_w: float
    available_power_w: NonNegativeFloat | None = None
    error_w: float
    integrator_w: float
    n_saturated: NonNegativeInt
    live_turbines: tuple[Id, ...]
    turbines: tuple[TurbineSummary, ...]
    active_sources: tuple[ActiveSource, ...] = ()
    frequency_hz: PositiveFloat | None = None
    applied_command_ids: Annotated[tuple[CommandId, ...], Field(max_length=16)] = ()
    # Faults (a lost TSO link, agent or reading). tso_link: "ok" (the TSO's heartbeats
    # arrive), "unsupervised" (no silence set, or no heartbeat yet), or the communication-loss
    # fallback in force ("fallback-default": the configured default setpoint;
    # "fallback-last": the last valid reference kept). offline_turbines: the turbines out of the control loop (their share of
    # alpha redistributed over the others). measurement_complete False: some turbine's power is
    # unknown (no fresh status, no plant reading), so the integrator is frozen.
    tso_link: ShortText | None = None
    # The clock of the TSO's functions (their start_s and end_s, schedules) at this tick: UTC
    # seconds since the Unix epoch in real time, the scenario's time in a simulation; it runs on
    # across a plant restart, where time_s starts again (None: a farm controller without it).
    grid_time_s: NonNegativeFloat | None = None
    offline_turbines: tuple[Id, ...] = ()
    measurement_complete: bool = True
    integrator_mode: ShortText | None = None
    alpha: tuple[NonNegativeFloat, ...] = ()
    # Trust (services/farm_controller/trust.py): the farm's export at the point of common
    # coupling as last metered (None: no meter heard), the metered power less the turbines'
    # claims for the same tick, and whether they disagree beyond the tolerance (an alarm: the
    # farm then steers on the meter); the turbines whose statuses were refused lately as
    # implausible, and how many statuses were refused in all.
    pcc_power_w: float | None = None
    pcc_discrepancy_w: float | None = None
    pcc_alarm: bool = False
    implausible_turbines: tuple[Id, ...] = ()
    refused_statuses: NonNegativeInt = 0
    # The TSO's functions dated in the future, in start order (they take over at their start).
    pending_functions: Annotated[
        tuple[PendingFunction, ...], Field(max_length=MAX_PENDING_FUNCTIONS)
    ] = ()
    # The real-time loop, for watchers (None in lockstep, where no tick has a deadline; wall
    # clock metadata, like sent_wall_time_s, outside the trace): the deadline misses the agents
    # reported (the sum of each turbine's latest count), and this tick's loop latency, each
    # turbine's status of the tick sent -> its demand of the tick sent [ms], the median and the
    # largest over the turbines whose status was in (None: none was).
    deadline_misses: NonNegativeInt | None = None
    loop_latency_p50_ms: float | None = None
    loop_latency_max_ms: float | None = None


class ClockTick(Message):
    """The plant's clock: tick k starts at ``time_s`` and lasts ``dt_s``."""

    KEY_LAYOUT: ClassVar[str] = "clock"

    dt_s: Annotated[float, Field(gt=0.0)]
    clock: Literal["lockstep", "realtime"]


class PlantTruth(Message):
    """What the plant knows and no turbine measures, for the records and scoring only (plant ->
    recorder, telemetry): each turbine's rotor-effective wind speed and available power (its
    greedy steady power at that wind), tick k, in ``turbine_ids`` order, and the farm's greedy
    power. No controller reads
    it: the agents estimate both from what a turbine measures."""

    KEY_LAYOUT: ClassVar[str] = "plant/truth"
    CONGESTION: ClassVar[Literal["block", "drop"]] = "drop"  # records, not control

    turbine_ids: tuple[Id, ...]
    rotor_wind_speed_m_s: tuple[NonNegativeFloat, ...]
    available_power_w: tuple[NonNegativeFloat, ...]
    # the farm's greedy power of the tick (every turbine greedy in the settled greedy wakes and
    # the turbulence it sees now: what it could make at once), to score the farm controller's
    # estimate; None: not computed
    greedy_farm_power_w: NonNegativeFloat | None = None

    @model_validator(mode="after")
    def _one_value_per_turbine(self) -> PlantTruth:
        n = len(self.turbine_ids)
        for name in ("rotor_wind_speed_m_s", "available_power_w"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"{name} must have one value per turbine ({n})")
        return self

    def by_turbine(self) -> dict[str, tuple[float, float]]:
        """``turbine_id -> (rotor_wind_speed_m_s, available_power_w)``."""
        return {
            t: (u, p)
            for t, u, p in zip(self.turbine_ids, self.rotor_wind_speed_m_s, self.available_power_w)
        }


# ---------------------------------------------------------------------------- TSO commands
# Units: W, W/s; ``start_s`` and ``end_s`` in s of grid time (``FarmState.grid_time_s``: UTC
# seconds since the Unix epoch in real time, the scenario's time in a simulation). The
# ``tick`` and ``time_s`` of a TSO message are the farm tick and time its sender last saw
# (0 before it saw any); ``command_id`` is unique per command.


class TsoCommand(Message):
    """What every TSO command carries besides the farm's tick: its id, which the farm state
    echoes once applied (``FarmState.applied_command_ids``), and who sent it."""

    command_id: CommandId
    source: ShortText = "tso"


# The grid-code function a SetpointCommand sets (the farm controller maps each to its
# grid-code constraint, the TSO API has one route per function).
SetpointFunction = Literal["absolute", "delta", "gradient", "stop"]
SETPOINT_FUNCTIONS: tuple[SetpointFunction, ...] = get_args(SetpointFunction)
# What a ScheduleCommand with action "set" carries.
ScheduleKind = Literal["points", "regulation"]
SCHEDULE_KINDS: tuple[ScheduleKind, ...] = get_args(ScheduleKind)
CommandAction = Literal["set", "clear"]
# Fields each setpoint function may carry (``action="set"``); the first ones are required.
_SETPOINT_FIELDS: dict[SetpointFunction, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "absolute": (("power_w",), ("ramp_w_per_s", "start_s", "end_s")),
    "delta": (("delta_w",), ("start_s", "end_s")),
    "gradient": (("ramp_up_w_per_s",), ("ramp_down_w_per_s",)),
    "stop": ((), ("ramp_w_per_s",)),
}
assert set(_SETPOINT_FIELDS) == set(SETPOINT_FUNCTIONS), "a setpoint function without its fields"
_SETPOINT_OPTIONAL = (
    "power_w",
    "delta_w",
    "ramp_w_per_s",
    "ramp_up_w_per_s",
    "ramp_down_w_per_s",
    "start_s",
    "end_s",
)


class SetpointCommand(TsoCommand):
    """A grid-code production constraint from the TSO (API -> farm controller).

    ``function``: ``absolute`` (``power_w``, optional ``ramp_w_per_s``, ``start_s``,
    ``end_s``), ``delta`` (reserve ``delta_w``, optional ``start_s``, ``end_s``), ``gradient``
    (``ramp_up_w_per_s``, optional ``ramp_down_w_per_s``), ``stop`` (optional
    ``ramp_w_per_s``). ``action="clear"`` takes the function out of force (releases a stop)
    and carries no other field.
    """

    KEY_LAYOUT: ClassVar[str] = "tso/setpoint"

    function: SetpointFunction
    action: CommandAction = "set"
    power_w: NonNegativeFloat | None = None
    delta_w: NonNegativeFloat | None = None
    ramp_w_per_s: PositiveFloat | None = None
    ramp_up_w_per_s: PositiveFloat | None = None
    ramp_down_w_per_s: PositiveFloat | None = None
    start_s: NonNegativeFloat | None = None
    end_s: NonNegativeFloat | None = None

    @model_validator(mode="after")
    def _fields_of_the_function(self) -> SetpointCommand:
        required, optional = _SETPOINT_FIELDS[self.function]
        allowed = () if self.action == "clear" else required + optional
        for name in _SETPOINT_OPTIONAL:
            given = getattr(self, name) is not None
            if given and name not in allowed:
                raise ValueError(f"{name} is not a field of {self.action} {self.function}")
            if not given and self.action == "set" and name in required:
                raise ValueError(f"{name} is required to set {self.function}")
        if self.start_s is not None and self.end_s is not None and self.end_s <= self.start_s:
            raise ValueError(f"end_s ({self.end_s}) must be after start_s ({self.start_s})")
        return self


class ScheduleCommand(TsoCommand):
    """A reference schedule from the TSO (API -> farm controller).

    ``kind="points"``: ``points`` of ``(offset_s, power_w)`` after ``start_s`` (strictly
    increasing offsets), ``interpolation`` ``linear`` or ``hold``; ``kind="regulation"``:
    ``r = base_point_w + regulation_capacity_w * s`` with ``signal`` values in [-1, 1] held
    for ``signal_period_s`` each from ``start_s``. ``start_s`` None: when the farm applies it.
    ``action="clear"`` ends the schedule in force.
    """

    KEY_LAYOUT: ClassVar[str] = "tso/schedule"

    action: CommandAction = "set"
    kind: ScheduleKind | None = None
    start_s: NonNegativeFloat | None = None
    interpolation: Literal["linear", "hold"] = "linear"
    points: Annotated[
        tuple[tuple[NonNegativeFloat, NonNegativeFloat], ...], Field(max_length=MAX_SCHEDULE_POINTS)
    ] = ()
    base_point_w: NonNegativeFloat | None = None
    regulation_capacity_w: PositiveFloat | None = None
    signal: Annotated[
        tuple[Annotated[float, Field(ge=-1.0, le=1.0)], ...], Field(max_length=MAX_SCHEDULE_POINTS)
    ] = ()
    signal_period_s: PositiveFloat = 2.0

    @model_validator(mode="after")
    def _consistent(self) -> ScheduleCommand:
        if self.action == "clear":
            if self.kind is not None or self.points or self.signal:
                raise ValueError("a clear carries no kind, points or signal")
            return self
        if self.kind == "points":
            if not self.points:
                raise ValueError("points must hold at least one (offset_s, power_w) pair")
            offsets = [t for t, _ in self.points]
            if any(b <= a for a, b in zip(offsets, offsets[1:])):
                raise ValueError("points: offsets must be strictly increasing")
            if (
                self.signal
                or self.base_point_w is not None
                or self.regulation_capacity_w is not None
            ):
                raise ValueError(
                    "a points schedule carries no signal, base_point_w or regulation_capacity_w"
                )
        elif self.kind == "regulation":
            if not self.signal:
                raise ValueError("signal must hold at least one value")
            if self.base_point_w is None or self.regulation_capacity_w is None:
                raise ValueError("base_point_w and regulation_capacity_w are required")
            if self.regulation_capacity_w > self.base_point_w:
                raise ValueError("regulation_capacity_w must not exceed base_point_w")
            if self.points:
                raise ValueError("a regulation schedule carries no points")
        else:
            raise ValueError("kind is required to set a schedule ('points' or 'regulation')")
        return self


class FrequencyResponseCommand(FrequencyResponseFields, TsoCommand):
    """Frequency response settings (API -> farm controller): LFSM-O above
    ``lfsm_o_threshold_hz``, LFSM-U below ``lfsm_u_threshold_hz``, FSM outside
    ``fsm_deadband_hz``; droops as fractions (0.05 = 5 %). The fields are
    ``grid_code.FrequencyResponseFields``; the rules between them are the core's
    (``grid_code.FrequencyResponseSettings``), applied where the farm controller takes the
    settings in."""

    KEY_LAYOUT: ClassVar[str] = "tso/frequency_response"


# A flow step's samples in one message: at most this many ticks (scenario.py keeps
# flow_dt_s / dt_s at most MAX_TICKS_PER_FLOW_STEP; a start message holds two flow steps and
# the tick it starts at).
MAX_TICKS_PER_FLOW_STEP = 100
MAX_FLOW_SAMPLES = 2 * MAX_TICKS_PER_FLOW_STEP + 1
FlowSamples = Annotated[
    tuple[Annotated[float, Field(ge=-1e9, le=1e10)], ...],
    Field(min_length=1, max_length=MAX_FLOW_SAMPLES),
]


class RotorWind(Message):
    """The farm's flow's rotor-effective wind for one turbine (plant -> its agent): the
    samples of ticks ``tick, tick + 1, ...`` it steps into, a flow step at a time.

    A start message (``rotor_speed_rad_s`` set) also gives the turbine's state at ``tick``:
    where its simulated turbine starts (the run's start, or a turbine joining a running farm);
    in real time ``start_wall_clock_s`` is the Unix time tick 0 is due at, the farm's one
    schedule (tick k at ``start_wall_clock_s + k dt_s``)."""

    KEY_LAYOUT: ClassVar[str] = "plant/turbine/{turbine_id}/rotor_wind"

    turbine_id: Id
    rotor_wind_speed_m_s: Annotated[
        tuple[NonNegativeFloat, ...], Field(min_length=1, max_length=MAX_FLOW_SAMPLES)
    ]
    rotor_speed_rad_s: NonNegativeFloat | None = None
    pitch_deg: Annotated[float, Field(ge=-90.0, le=90.0)] | None = None
    generator_torque_n_m: NonNegativeFloat | None = None
    start_wall_clock_s: NonNegativeFloat | None = None

    @property
    def is_start(self) -> bool:
        return self.rotor_speed_rad_s is not None

    @model_validator(mode="after")
    def _a_whole_state(self) -> RotorWind:
        given = [
            v is not None
            for v in (self.rotor_speed_rad_s, self.pitch_deg, self.generator_torque_n_m)
        ]
        if any(given) and not all(given):
            raise ValueError(
                "a start message gives rotor_speed_rad_s, pitch_deg and generator_torque_n_m"
            )
        return self


class TurbineSamples(Message):
    """A turbine's ticks ``tick, tick + 1, ...`` of a flow step (agent -> the flow, recorders,
    viewers; the farm controller may not read it): its wake state (``ct``) for the flow, its
    readings and the truth no controller reads (its rotor wind, its thrust) for the records.
    ``online``: its agent controlled it over these ticks."""

    KEY_LAYOUT: ClassVar[str] = "telemetry/turbine/{turbine_id}/samples"

    turbine_id: Id
    ct: FlowSamples
    rotor_wind_speed_m_s: FlowSamples
    thrust_n: FlowSamples
    generator_power_w: FlowSamples
    rotor_speed_rad_s: FlowSamples
    pitch_deg: FlowSamples
    generator_torque_n_m: FlowSamples
    dt_s: PositiveFloat
    online: bool = True

    @model_validator(mode="after")
    def _one_value_per_tick(self) -> TurbineSamples:
        n = len(self.ct)
        for name in (
            "rotor_wind_speed_m_s",
            "thrust_n",
            "generator_power_w",
            "rotor_speed_rad_s",
            "pitch_deg",
            "generator_torque_n_m",
        ):
            if len(getattr(self, name)) != n:
                raise ValueError(f"{name} must have one value per tick ({n})")
        return self

    @property
    def last_tick(self) -> int:
        return self.tick + len(self.ct) - 1

    def readings(self) -> list[SensorReading]:
        """The samples as the turbine's readings of each tick (for the records)."""
        return [
            SensorReading.model_construct(
                farm_id=self.farm_id,
                tick=self.tick + k,
                time_s=(self.tick + k) * self.dt_s,
                sent_wall_time_s=self.sent_wall_time_s,
                turbine_id=self.turbine_id,
                rotor_speed_rad_s=self.rotor_speed_rad_s[k],
                generator_speed_rad_s=self.rotor_speed_rad_s[k] * dtu10mw.GEARBOX_RATIO,
                pitch_deg=self.pitch_deg[k],
                generator_torque_n_m=self.generator_torque_n_m[k],
                generator_power_w=self.generator_power_w[k],
                thrust_n=self.thrust_n[k],
                online=self.online,
            )
            for k in range(len(self.ct))
        ]


class PccMeasurement(Message):
    """The farm's export power metered at the point of common coupling (grid meter -> farm
    controller): the physical side's word on what the farm makes, not the turbines' claims.
    ``tick`` is when it was published, ``measured_tick`` the tick it measured (earlier by the
    meter's latency)."""

    KEY_LAYOUT: ClassVar[str] = "grid/pcc"

    measured_tick: NonNegativeInt
    export_power_w: Annotated[float, Field(ge=-1e9, le=1e10)]
    source: ShortText


class FrequencyMeasurement(Message):
    """A measured grid frequency (plant meter or API -> farm controller)."""

    KEY_LAYOUT: ClassVar[str] = "grid/frequency"

    frequency_hz: Annotated[float, Field(gt=0.0, lt=100.0)]
    source: ShortText


class TsoHeartbeat(Message):
    """The TSO's sign of life (its ``POST /v1/heartbeat``, relayed by the API), on which the
    farm controller measures the TSO link's silence (the communication-loss fallback)."""

    KEY_LAYOUT: ClassVar[str] = "tso/heartbeat"

    source: ShortText


# A wind field of this many float32 cells is 4/3 * 4 * 8192 = 43,700 bytes of base64: the
# message stays under MAX_PAYLOAD_BYTES with a few hundred turbines' positions beside it.
MAX_WIND_FIELD_CELLS = 8192


class WindField(Message):
    """The plant's hub-height mean wind speed on a regular grid, for maps (plant -> viewers).

    Published about once a second of wall time, never in the control loop's path. The grid is
    ``nx`` columns from ``x0_m`` every ``dx_m`` by ``ny`` rows from ``y0_m`` every ``dy_m``
    (metres, the scenario's frame); ``speed_m_s_f32`` is the base64 of the row-major
    (ny, nx) float32 little-endian speeds. The turbines' ids and positions ride along so a
    viewer needs no scenario file. Build one with :meth:`from_grid`, read it with
    :meth:`speed_m_s`.
    """

    KEY_LAYOUT: ClassVar[str] = "plant/wind_field"
    CONGESTION: ClassVar[Literal["block", "drop"]] = "drop"  # for maps only

    x0_m: float
    y0_m: float
    dx_m: Annotated[float, Field(gt=0.0)]
    dy_m: Annotated[float, Field(gt=0.0)]
    nx: Annotated[int, Field(ge=1)]
    ny: Annotated[int, Field(ge=1)]
    speed_m_s_f32: Annotated[
        str, StringConstraints(max_length=4 * MAX_WIND_FIELD_CELLS * 4 // 3 + 4)
    ]
    wind_direction_deg: float
    turbine_ids: tuple[Id, ...]
    turbine_x_m: tuple[float, ...]
    turbine_y_m: tuple[float, ...]

    @model_validator(mode="after")
    def _consistent(self) -> WindField:
        if self.nx * self.ny > MAX_WIND_FIELD_CELLS:
            raise ValueError(f"nx * ny must be <= {MAX_WIND_FIELD_CELLS}, got {self.nx * self.ny}")
        if not (len(self.turbine_ids) == len(self.turbine_x_m) == len(self.turbine_y_m)):
            raise ValueError("turbine_ids, turbine_x_m and turbine_y_m must have the same length")
        try:
            raw = base64.b64decode(self.speed_m_s_f32, validate=True)
        except ValueError:
            raise ValueError("speed_m_s_f32 is not valid base64") from None
        if len(raw) != 4 * self.nx * self.ny:
            raise ValueError(
                f"speed_m_s_f32 holds {len(raw)} bytes, nx * ny float32 are {4 * self.nx * self.ny}"
            )
        speed = np.frombuffer(raw, dtype="<f4")
        if not np.all(np.isfinite(speed)) or np.any(speed < 0.0):
            raise ValueError("speed_m_s_f32: every speed must be finite and >= 0")
        return self

    @classmethod
    def from_grid(
        cls,
        *,
        farm_id: str,
        tick: int,
        time_s: float,
        x_m,
        y_m,
        speed_m_s,
        wind_direction_deg: float,
        turbine_ids,
        turbine_x_m,
        turbine_y_m,
    ) -> WindField:
        """A message from the grid's axes ``x_m`` (nx,) and ``y_m`` (ny,), evenly spaced, and
        the speeds ``speed_m_s`` (ny, nx), e.g. ``plant.wind_field(*np.meshgrid(x_m, y_m))``."""
        x = np.asarray(x_m, dtype=float).reshape(-1)
        y = np.asarray(y_m, dtype=float).reshape(-1)
        speed = np.asarray(speed_m_s, dtype=float)
        if speed.shape != (y.size, x.size):
            raise ValueError(
                f"speed_m_s must have shape (len(y_m), len(x_m)) = "
                f"{(y.size, x.size)}, got {speed.shape}"
            )
        return cls(
            farm_id=farm_id,
            tick=tick,
            time_s=time_s,
            x0_m=float(x[0]),
            y0_m=float(y[0]),
            dx_m=float(x[1] - x[0]) if x.size > 1 else 1.0,
            dy_m=float(y[1] - y[0]) if y.size > 1 else 1.0,
            nx=int(x.size),
            ny=int(y.size),
            speed_m_s_f32=base64.b64encode(speed.astype("<f4").tobytes()).decode("ascii"),
            wind_direction_deg=float(wind_direction_deg),
            turbine_ids=tuple(turbine_ids),
            turbine_x_m=tuple(float(v) for v in turbine_x_m),
            turbine_y_m=tuple(float(v) for v in turbine_y_m),
        )

    def speed_m_s(self) -> np.ndarray:
        """The speeds as a float32 array of shape (ny, nx); row j is at ``y0_m + j dy_m``."""
        raw = base64.b64decode(self.speed_m_s_f32)
        return np.frombuffer(raw, dtype="<f4").reshape(self.ny, self.nx).copy()

    def x_m(self) -> np.ndarray:
        return self.x0_m + self.dx_m * np.arange(self.nx)

    def y_m(self) -> np.ndarray:
        return self.y0_m + self.dy_m * np.arange(self.ny)


MESSAGE_TYPES: tuple[type[Message], ...] = (
    SensorReading,
    TurbineStatus,
    TurbineDemand,
    ReferenceCommand,
    FarmState,
    ClockTick,
    WindField,
    PlantTruth,
    RotorWind,
    TurbineSamples,
    SetpointCommand,
    ScheduleCommand,
    FrequencyResponseCommand,
    FrequencyMeasurement,
    PccMeasurement,
    TsoHeartbeat,
)

M = TypeVar("M", bound=Message)


# ---------------------------------------------------------------------------- key expressions


def _farm_prefix(farm_id: str) -> str:
    return f"{KEY_ROOT}/{validate_id(farm_id, 'farm_id')}"


def _has_turbine(cls: type[Message]) -> bool:
    return _TURBINE_PLACEHOLDER in cls.KEY_LAYOUT


def message_key(cls: type[Message], farm_id: str, turbine_id: str | None = None) -> str:
    """The key one message of ``cls`` is published on (turbine messages need ``turbine_id``)."""
    if not cls.KEY_LAYOUT:
        raise ValueError(f"cls must be a concrete message class, got {cls.__name__}")
    layout = cls.KEY_LAYOUT
    if _has_turbine(cls):
        if turbine_id is None:
            raise ValueError(f"turbine_id is required for {cls.__name__} keys")
        layout = layout.replace(_TURBINE_PLACEHOLDER, validate_id(turbine_id, "turbine_id"))
    elif turbine_id is not None:
        raise ValueError(f"{cls.__name__} keys take no turbine_id, got {turbine_id!r}")
    return f"{_farm_prefix(farm_id)}/{layout}"


def subscription_key(cls: type[Message], farm_id: str) -> str:
    """The key expression matching every message of ``cls`` in the farm (``*`` for the id)."""
    if not cls.KEY_LAYOUT:
        raise ValueError(f"cls must be a concrete message class, got {cls.__name__}")
    return f"{_farm_prefix(farm_id)}/{cls.KEY_LAYOUT.replace(_TURBINE_PLACEHOLDER, '*')}"


def key_of(message: Message) -> str:
    """The key ``message`` is published on, from its own farm_id (and turbine_id)."""
    cls = type(message)
    return message_key(cls, message.farm_id, getattr(message, "turbine_id", None))


class KeyFields(NamedTuple):
    farm_id: str
    turbine_id: str | None


def parse_key(cls: type[Message], key: str) -> KeyFields | None:
    """The farm and turbine ids of a concrete ``key`` of ``cls``, or None if it is not one."""
    chunks = str(key).split("/")
    layout = [KEY_ROOT, "{farm_id}", *cls.KEY_LAYOUT.split("/")]
    if not cls.KEY_LAYOUT or len(chunks) != len(layout):
        return None
    farm_id = turbine_id = None
    for chunk, expected in zip(chunks, layout):
        if expected == "{farm_id}":
            farm_id = chunk
        elif expected == _TURBINE_PLACEHOLDER:
            turbine_id = chunk
        elif chunk != expected:
            return None
    if not _ID_RE.fullmatch(farm_id or ""):
        return None
    if turbine_id is not None and not _ID_RE.fullmatch(turbine_id):
        return None
    return KeyFields(farm_id, turbine_id)


def farm_id_from_key(key: str) -> str | None:
    """The farm id of any ``windfarm/<farm>/...`` key, or None."""
    chunks = str(key).split("/")
    if len(chunks) >= 2 and chunks[0] == KEY_ROOT and _ID_RE.fullmatch(chunks[1]):
        return chunks[1]
    return None


def turbine_id_from_key(key: str) -> str | None:
    """The turbine id of a ``windfarm/<farm>/.../turbine/<id>[/...]`` key (sensors, actuators,
    status, demand, liveliness), or None for a key that names no turbine."""
    chunks = str(key).split("/")
    if farm_id_from_key(key) is None:
        return None
    for index in range(2, len(chunks) - 1):
        if chunks[index] == "turbine":
            candidate = chunks[index + 1]
            return candidate if _ID_RE.fullmatch(candidate) else None
    return None


def farm_key_all(farm_id: str) -> str:
    """Everything published in the farm (recorders, viewers)."""
    return f"{_farm_prefix(farm_id)}/**"


# Liveliness tokens: windfarm/<farm>/alive/turbine/<id>, .../alive/farm_controller, .../alive/plant
def _alive_prefix(farm_id: str) -> str:
    return f"{_farm_prefix(farm_id)}/alive"


def alive_turbine_key(farm_id: str, turbine_id: str) -> str:
    return f"{_alive_prefix(farm_id)}/turbine/{validate_id(turbine_id, 'turbine_id')}"


def alive_turbine_key_all(farm_id: str) -> str:
    return f"{_alive_prefix(farm_id)}/turbine/*"


def alive_farm_controller_key(farm_id: str) -> str:
    return f"{_alive_prefix(farm_id)}/farm_controller"


def alive_plant_key(farm_id: str) -> str:
    return f"{_alive_prefix(farm_id)}/plant"


def alive_telemetry_key(farm_id: str) -> str:
    return f"{_alive_prefix(farm_id)}/telemetry"


def alive_key_all(farm_id: str) -> str:
    return f"{_alive_prefix(farm_id)}/**"


# ---------------------------------------------------------------------------- encoding


def encode(message: Message) -> bytes:
    """The message's JSON bytes (floats written as their shortest round-trip repr)."""
    return message.model_dump_json().encode("utf-8")


def decode(cls: type[M], payload: bytes | bytearray | memoryview | str) -> M:
    """Strictly validate ``payload`` as ``cls`` (raises pydantic.ValidationError).

    No key checks: use :class:`Decoder` on received data.
    """
    return cls.model_validate_json(payload, strict=True)


# Reasons a Decoder rejects a payload, in the order it checks them.
REJECT_REASONS = (
    "delete",  # a Zenoh DELETE sample on a message key: carries no message
    "too_large",
    "wrong_key",  # the key is not one of this message type's keys
    "wrong_farm",  # the key, or the farm_id claimed in the payload, is another farm's
    "not_json",
    "invalid",  # JSON that is not a valid message: wrong fields, types, NaN/inf, ranges
    "wrong_turbine",  # the payload claims another turbine than its key names
)


class Decoder:
    """Validates received payloads for one farm; drops, counts and logs what is not valid.

    ``decode`` returns the message or None, and never raises. Rejections are counted per reason
    in ``rejected`` (a Counter over REJECT_REASONS) and logged with the key, at most once per
    ``log_interval_s`` per reason (the log line says how many were suppressed in between).
    """

    def __init__(
        self,
        farm_id: str,
        *,
        max_payload_bytes: int = MAX_PAYLOAD_BYTES,
        log: logging.Logger | None = None,
        log_interval_s: float = 10.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.farm_id = validate_id(farm_id, "farm_id")
        if not (isinstance(max_payload_bytes, int) and max_payload_bytes > 0):
            raise ValueError(f"max_payload_bytes must be a positive int, got {max_payload_bytes!r}")
        if not (math.isfinite(log_interval_s) and log_interval_s >= 0.0):
            raise ValueError(f"log_interval_s must be finite and >= 0, got {log_interval_s!r}")
        self.max_payload_bytes = max_payload_bytes
        self.log = log if log is not None else logger
        self.log_interval_s = float(log_interval_s)
        self._clock = clock
        self.accepted = 0
        self.rejected: Counter[str] = Counter()
        self._last_log_s: dict[str, float] = {}
        self._suppressed: Counter[str] = Counter()
        # told of every rejection (reason, key, detail), e.g. so that the farm controller
        # reports a turbine whose statuses are refused; None: nobody
        self.on_reject: Callable[[str, str, str], None] | None = None

    @property
    def n_rejected(self) -> int:
        return sum(self.rejected.values())

    def decode(self, cls: type[M], key: str, payload: Any) -> M | None:
        """The message of type ``cls`` in ``payload`` received on ``key``, or None if rejected."""
        try:
            return self._decode(cls, str(key), payload)
        except Exception as error:  # never raise into a service loop
            self.reject("invalid", str(key), f"unexpected {type(error).__name__}: {error}")
            return None

    def _decode(self, cls: type[M], key: str, payload: Any) -> M | None:
        if isinstance(payload, str):
            payload = payload.encode("utf-8", errors="surrogateescape")
        elif not isinstance(payload, bytes | bytearray):
            payload = bytes(payload)
        if len(payload) > self.max_payload_bytes:
            return self.reject(
                "too_large", key, f"{len(payload)} bytes > {self.max_payload_bytes} bytes"
            )
        fields = parse_key(cls, key)
        if fields is None:
            return self.reject("wrong_key", key, f"not a {cls.__name__} key")
        if fields.farm_id != self.farm_id:
            return self.reject("wrong_farm", key, f"key is farm {fields.farm_id!r}")
        try:
            message = decode(cls, payload)
        except ValidationError as error:
            reason = "not_json" if _is_json_error(error) else "invalid"
            return self.reject(reason, key, _short_errors(error))
        if message.farm_id != self.farm_id:
            return self.reject("wrong_farm", key, f"payload claims farm {message.farm_id!r}")
        claimed = getattr(message, "turbine_id", None)
        if claimed != fields.turbine_id:
            return self.reject("wrong_turbine", key, f"payload claims turbine {claimed!r}")
        self.accepted += 1
        return message

    def reject(self, reason: str, key: str, detail: str = "") -> None:
        """Count (and, rate-limited, log) one rejected payload; returns None for convenience."""
        if reason not in REJECT_REASONS:
            raise ValueError(f"reason must be one of {REJECT_REASONS}, got {reason!r}")
        self.rejected[reason] += 1
        if self.on_reject is not None:
            self.on_reject(reason, key, detail)
        now_s = self._clock()
        last_s = self._last_log_s.get(reason)
        if last_s is not None and now_s - last_s < self.log_interval_s:
            self._suppressed[reason] += 1
            return None
        suppressed = self._suppressed.pop(reason, 0)
        self._last_log_s[reason] = now_s
        self.log.warning(
            "dropped payload on %s: %s%s%s",
            key,
            reason,
            f" ({detail})" if detail else "",
            f" [{suppressed} more '{reason}' dropped since the last report]" if suppressed else "",
        )
        return None

    def counts(self) -> dict[str, int]:
        """Accepted and rejected counts, for a service's exit log or summary."""
        return {"accepted": self.accepted, **{r: self.rejected[r] for r in REJECT_REASONS}}


def _is_json_error(error: ValidationError) -> bool:
    return any(item.get("type") == "json_invalid" for item in error.errors())


def _short_errors(error: ValidationError, limit: int = 3) -> str:
    items = error.errors(include_url=False, include_input=False)
    parts = [
        f"{'.'.join(str(p) for p in item['loc']) or '<root>'}: {item['msg']}" for item in items
    ]
    extra = f"; +{len(parts) - limit} more" if len(parts) > limit else ""
    return "; ".join(parts[:limit]) + extra


def message_types_by_name() -> dict[str, type[Message]]:
    """``{"SensorReading": SensorReading, ...}`` for tools that name a message type."""
    return {cls.__name__: cls for cls in MESSAGE_TYPES}
