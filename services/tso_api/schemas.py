"""The TSO API's request bodies (MW, MW/min; times are UTC: RFC 3339 date-times with an offset,
``2026-12-18T12:00:00Z``; strict otherwise: no coercion, no NaN, no unknown field) with their
OpenAPI examples, and the views it answers with."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Annotated, Any, Literal

from pydantic import AwareDatetime, BaseModel, ConfigDict, Field, ValidationInfo, field_validator

from windfarm_apc.base.grid_code import PLAUSIBLE_FREQUENCY_HZ, FrequencyResponseSettings
from windfarm_apc.base.protocol import MAX_SCHEDULE_POINTS, FarmState
from windfarm_apc_services.tso_api.link import FarmSnapshot
from windfarm_apc_services.tso_api.settings import MW

__all__ = [
    "ABSOLUTE_EXAMPLES",
    "DELTA_EXAMPLES",
    "FREQUENCY_EXAMPLES",
    "FREQUENCY_RESPONSE_EXAMPLES",
    "GRADIENT_EXAMPLES",
    "SCHEDULE_EXAMPLES",
    "STOP_EXAMPLES",
    "AbsoluteSetpointRequest",
    "CommandResponse",
    "DeltaRequest",
    "FarmView",
    "FrequencyAccepted",
    "FrequencyRequest",
    "FrequencyResponseRequest",
    "GradientRequest",
    "HeartbeatAccepted",
    "InForce",
    "PointsScheduleRequest",
    "RegulationScheduleRequest",
    "SchedulePoint",
    "ScheduleRequest",
    "PendingView",
    "SourceView",
    "StopRequest",
    "TurbineView",
    "farm_view",
    "grid_seconds",
    "in_force",
]


# ---------------------------------------------------------------------------- bodies


class _Body(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True)


NonNegative = Annotated[float, Field(ge=0.0)]
Positive = Annotated[float, Field(gt=0.0)]


EPOCH = datetime(1970, 1, 1, tzinfo=UTC)
# The grid operator's clock: a UTC date-time, RFC 3339 with an offset (a JSON string; an
# offset other than Z is converted). Not strict: JSON has no date-time type of its own.
UtcTime = Annotated[AwareDatetime, Field(strict=False)]


def grid_seconds(when: datetime | None) -> float | None:
    """A request's date-time as the farm's grid time: UTC seconds since the Unix epoch."""
    return None if when is None else (when - EPOCH).total_seconds()


def _after_epoch(when: datetime | None, info: ValidationInfo) -> datetime | None:
    if when is not None and when <= EPOCH:
        raise ValueError(f"{info.field_name} must be after 1970-01-01T00:00:00Z")
    return when


def _end_after_start(end: datetime | None, info: ValidationInfo) -> datetime | None:
    start = info.data.get("start_time")
    if end is not None and start is not None and end <= start:
        raise ValueError(f"end_time must be after start_time ({start.isoformat()})")
    return end


_START = "UTC date-time it starts, e.g. 2026-12-18T12:00:00Z (default: now)"
_END = "UTC date-time it ends (default: never)"


class AbsoluteSetpointRequest(_Body):
    """Absolute production constraint: the farm makes at most ``power_mw``."""

    power_mw: NonNegative = Field(
        description="farm power limit [MW], at most the installed capacity"
    )
    ramp_mw_per_min: Positive | None = Field(
        None, description="move to the new limit at this rate [MW/min] (default: at once)"
    )
    start_time: UtcTime | None = Field(None, description=_START)
    end_time: UtcTime | None = Field(None, description=_END)

    _epoch = field_validator("start_time", "end_time")(_after_epoch)
    _end = field_validator("end_time")(_end_after_start)


class DeltaRequest(_Body):
    """Delta (reserve) constraint: ``r = P_available - delta_mw``."""

    delta_mw: NonNegative = Field(description="reserve kept below the available power [MW]")
    start_time: UtcTime | None = Field(None, description=_START)
    end_time: UtcTime | None = Field(None, description=_END)

    _epoch = field_validator("start_time", "end_time")(_after_epoch)
    _end = field_validator("end_time")(_end_after_start)


class GradientRequest(_Body):
    """Power gradient constraint: the reference in force changes at most this fast."""

    ramp_up_mw_per_min: Positive = Field(description="largest rise [MW/min]")
    ramp_down_mw_per_min: Positive | None = Field(
        None, description="largest fall [MW/min] (default: the rise)"
    )


class StopRequest(_Body):
    """Stop: ramp the farm to zero."""

    ramp_mw_per_min: Positive | None = Field(
        None, description="rate [MW/min] (default: the gradient constraint's fall, else at once)"
    )


class SchedulePoint(_Body):
    offset_s: NonNegative = Field(description="seconds after the schedule's start")
    power_mw: NonNegative = Field(description="farm power [MW]")


class PointsScheduleRequest(_Body):
    """A reference as points ``(offset_s, power_mw)`` after ``start_time``."""

    kind: Literal["points"]
    start_time: UtcTime | None = Field(None, description="UTC date-time of offset 0 (default: now)")
    _epoch = field_validator("start_time")(_after_epoch)
    interpolation: Literal["linear", "hold"] = Field(
        "linear", description="linear between points, or hold each until the next"
    )
    points: list[SchedulePoint] = Field(
        min_length=1,
        max_length=MAX_SCHEDULE_POINTS,
        description="strictly increasing offsets; the last value holds after the last point",
    )

    @field_validator("points")
    @classmethod
    def _ordered(cls, points: list[SchedulePoint]) -> list[SchedulePoint]:
        for i in range(1, len(points)):
            if points[i].offset_s <= points[i - 1].offset_s:
                raise ValueError(
                    f"points must have strictly increasing offset_s: points[{i}].offset_s = "
                    f"{points[i].offset_s:g} <= points[{i - 1}].offset_s = {points[i - 1].offset_s:g}"
                )
        return points


class RegulationScheduleRequest(_Body):
    """A normalised regulation signal: ``r = base_mw + capacity_mw * s(t)``."""

    kind: Literal["regulation"]
    start_time: UtcTime | None = Field(
        None, description="UTC date-time of the first sample (default: now)"
    )
    _epoch = field_validator("start_time")(_after_epoch)
    base_mw: NonNegative = Field(description="base point P_base [MW]")
    capacity_mw: Positive = Field(description="regulation capacity R [MW], at most base_mw")
    signal: list[Annotated[float, Field(ge=-1.0, le=1.0)]] = Field(
        min_length=1,
        max_length=MAX_SCHEDULE_POINTS,
        description="normalised signal s in [-1, 1], one value per signal_period_s (held); "
        "after the last one the base point holds",
    )
    signal_period_s: Positive = Field(2.0, description="sample period of the signal [s]")

    @field_validator("capacity_mw")
    @classmethod
    def _not_below_zero(cls, capacity_mw: float, info: ValidationInfo) -> float:
        base_mw = info.data.get("base_mw")
        if base_mw is not None and capacity_mw > base_mw:
            raise ValueError(
                f"capacity_mw must be at most base_mw ({base_mw:g} MW): "
                "s = -1 would ask for negative power"
            )
        return capacity_mw


ScheduleRequest = Annotated[
    PointsScheduleRequest | RegulationScheduleRequest, Field(discriminator="kind")
]


class FrequencyRequest(_Body):
    """A measured grid frequency."""

    # the farm controller's plausibility band (grid_code.PLAUSIBLE_FREQUENCY_HZ): what it would
    # refuse is a 422 here, not a "sent"; the rate rule is checked by the route
    # (grid_code.check_frequency_reading)
    frequency_hz: float = Field(
        ge=PLAUSIBLE_FREQUENCY_HZ[0],
        le=PLAUSIBLE_FREQUENCY_HZ[1],
        description="grid frequency [Hz]: a grid's (a reading outside "
        f"{PLAUSIBLE_FREQUENCY_HZ[0]:g}-{PLAUSIBLE_FREQUENCY_HZ[1]:g} Hz, or moving faster "
        "than a grid can from the last one posted, is a faulty meter: 422)",
    )


class FrequencyResponseRequest(FrequencyResponseSettings):
    """Frequency response settings; droops are fractions (0.05 = 5 %)."""

    # the core's fields and rules (grid_code.FrequencyResponseSettings), with a body's config
    model_config = _Body.model_config


def _examples(**examples: dict) -> dict[str, dict]:
    return {
        name: {"summary": name.replace("_", " "), "value": value}
        for name, value in examples.items()
    }


ABSOLUTE_EXAMPLES = _examples(
    limit_now={"power_mw": 8.0},
    ramped_window={
        "power_mw": 6.0,
        "ramp_mw_per_min": 3.0,
        "start_time": "2030-01-01T06:00:00Z",
        "end_time": "2030-01-01T06:30:00Z",
    },
)
DELTA_EXAMPLES = _examples(reserve={"delta_mw": 1.5})
GRADIENT_EXAMPLES = _examples(
    symmetric={"ramp_up_mw_per_min": 2.0},
    asymmetric={"ramp_up_mw_per_min": 2.0, "ramp_down_mw_per_min": 6.0},
)
STOP_EXAMPLES = _examples(at_gradient={}, ramped={"ramp_mw_per_min": 10.0})
SCHEDULE_EXAMPLES = _examples(
    points={
        "kind": "points",
        "interpolation": "linear",
        "points": [{"offset_s": 0.0, "power_mw": 6.0}, {"offset_s": 300.0, "power_mw": 9.0}],
    },
    regulation={
        "kind": "regulation",
        "base_mw": 7.0,
        "capacity_mw": 2.0,
        "signal_period_s": 2.0,
        "signal": [0.0, 0.12, 0.25, 0.31, -0.2, -0.65],
    },
)
FREQUENCY_EXAMPLES = _examples(
    over_frequency={"frequency_hz": 50.35}, nominal={"frequency_hz": 50.0}
)
FREQUENCY_RESPONSE_EXAMPLES = _examples(
    lfsm_only={"lfsm_o_enabled": True, "lfsm_u_enabled": True, "fsm_enabled": False},
    with_fsm={
        "fsm_enabled": True,
        "fsm_droop": 0.05,
        "fsm_deadband_hz": 0.01,
        "lfsm_o_droop": 0.05,
    },
)


# ---------------------------------------------------------------------------- responses


class SourceView(BaseModel):
    source: str
    limit_mw: float


class TurbineView(BaseModel):
    id: str
    p_gen_mw: float
    p_dem_mw: float
    saturated: bool
    mode: str
    last_seen_s: float


class PendingView(BaseModel):
    function: Literal["absolute", "schedule", "delta"]
    start_time: AwareDatetime | None = Field(description="its start (UTC; None in a simulation)")
    start_s: float = Field(description="its start in grid time [s]")
    end_time: AwareDatetime | None = None
    power_mw: float | None = Field(
        None, description="an absolute constraint's power, a reserve's delta (a schedule: None)"
    )


class FarmView(BaseModel):
    """The farm as its controller last reported it."""

    farm_id: str
    tick: int
    time_s: float = Field(description="farm time [s]: seconds since the plant (re)started")
    grid_time: AwareDatetime | None = Field(
        None,
        description="the farm controller's clock of the TSO's start and end times (UTC) at "
        "this state's tick",
    )
    age_s: float = Field(description="wall time since this state arrived [s]")
    reference_mw: float
    reference_source: str = Field(description="the source that set the reference (the winner)")
    winner: str
    active_sources: list[SourceView]
    power_mw: float
    available_mw: float | None
    frequency_hz: float | None
    saturated_turbines: int
    live_turbines: int
    live_turbine_ids: list[str]
    installed_capacity_mw: float
    turbines: list[TurbineView]
    tso_link: str | None = Field(
        None,
        description="the TSO link as the farm controller sees it: ok (heartbeats arrive), "
        "unsupervised (no heartbeat yet, or no silence set), fallback-default or fallback-last",
    )
    pending: list[PendingView] = Field(
        default_factory=list,
        description="functions dated in the future, waiting beside the one in force, in start "
        "order (each takes over at its start)",
    )
    pcc_power_mw: float | None = Field(
        None,
        description="the farm's export at the point of common coupling as the grid meter last "
        "reported it (None: no meter heard)",
    )
    pcc_discrepancy_mw: float | None = Field(
        None, description="the metered export less the turbines' own claims for the same tick"
    )
    pcc_alarm: bool = Field(
        False,
        description="the meter and the turbines' claims disagree beyond the tolerance: the farm "
        "steers on the meter",
    )
    implausible_turbines: list[str] = Field(
        default_factory=list,
        description="turbines whose statuses were refused lately as implausible (out of a "
        "turbine's range, or changing faster than a turbine can)",
    )
    refused_statuses: int = Field(0, description="statuses refused as implausible in all")


def _grid_datetime(state: FarmState, grid_s: float | None) -> datetime | None:
    """A grid time as UTC, where grid time is UTC (a farm with a wall clock)."""
    return (
        None if grid_s is None or state.grid_time_s is None else datetime.fromtimestamp(grid_s, UTC)
    )


def _pending(state: FarmState) -> list[PendingView]:
    return [
        PendingView(
            function=p.function,
            start_time=_grid_datetime(state, p.start_s),
            start_s=p.start_s,
            end_time=_grid_datetime(state, p.end_s),
            power_mw=None if p.power_w is None else p.power_w / MW,
        )
        for p in state.pending_functions
    ]


class InForce(BaseModel):
    time_s: float
    reference_mw: float
    reference_source: str
    active_sources: list[SourceView]


class CommandResponse(BaseModel):
    command_id: str
    applied: bool = Field(description="the farm state confirmed the command")
    command: dict[str, Any] = Field(description="what was sent to the farm controller")
    in_force: InForce | None = Field(
        description="the reference in force after it was applied (or the latest, if unconfirmed)"
    )


def _sources(state: FarmState) -> list[SourceView]:
    return [SourceView(source=s.source, limit_mw=s.limit_w / MW) for s in state.active_sources]


def farm_view(snapshot: FarmSnapshot, capacity_w: float) -> FarmView:
    state = snapshot.state
    return FarmView(
        farm_id=state.farm_id,
        tick=state.tick,
        time_s=state.time_s,
        grid_time=None
        if state.grid_time_s is None
        else datetime.fromtimestamp(state.grid_time_s, UTC),
        age_s=snapshot.age_s(),
        reference_mw=state.reference_w / MW,
        reference_source=state.reference_source,
        winner=state.reference_source,
        active_sources=_sources(state),
        power_mw=state.total_power_w / MW,
        available_mw=None if state.available_power_w is None else state.available_power_w / MW,
        frequency_hz=state.frequency_hz,
        saturated_turbines=state.n_saturated,
        live_turbines=len(state.live_turbines),
        live_turbine_ids=list(state.live_turbines),
        installed_capacity_mw=capacity_w / MW,
        turbines=[
            TurbineView(
                id=t.turbine_id,
                p_gen_mw=t.p_gen_w / MW,
                p_dem_mw=t.p_dem_w / MW,
                saturated=t.saturated,
                mode=t.mode,
                last_seen_s=t.last_seen_s,
            )
            for t in state.turbines
        ],
        tso_link=state.tso_link,
        pending=_pending(state),
        pcc_power_mw=None if state.pcc_power_w is None else state.pcc_power_w / MW,
        pcc_discrepancy_mw=None
        if state.pcc_discrepancy_w is None
        else state.pcc_discrepancy_w / MW,
        pcc_alarm=state.pcc_alarm,
        implausible_turbines=list(state.implausible_turbines),
        refused_statuses=state.refused_statuses,
    )


def in_force(state: FarmState | None) -> InForce | None:
    if state is None:
        return None
    return InForce(
        time_s=state.time_s,
        reference_mw=state.reference_w / MW,
        reference_source=state.reference_source,
        active_sources=_sources(state),
    )


class HeartbeatAccepted(BaseModel):
    sent: bool = Field(description="relayed to the farm controller")
    tso_link: str | None = Field(
        description="the TSO link in the latest farm state (before this heartbeat arrived)"
    )


class FrequencyAccepted(BaseModel):
    frequency_hz: float
    sent: bool
