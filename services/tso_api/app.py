"""The TSO API: the grid operator sets the farm's power over HTTP (FastAPI).

Routes (one router per resource; writes need ``Authorization: Bearer <token>``):

- ``POST /v1/setpoints`` absolute production constraint (``power_mw``, optional
  ``ramp_mw_per_min``, ``start_s``, ``end_s``); ``DELETE /v1/setpoints`` clears it;
  ``POST|DELETE /v1/setpoints/delta`` (reserve), ``/v1/setpoints/gradient`` (ramp limiter),
  ``/v1/setpoints/stop`` (POST stops, DELETE releases);
- ``POST /v1/schedule`` points ``(offset_s, power_mw)`` or a regulation signal
  ``r = base_mw + capacity_mw * s(t)``; ``DELETE /v1/schedule``;
- ``POST /v1/frequency`` a measured grid frequency; ``PUT /v1/frequency/response`` the
  LFSM-O / LFSM-U / FSM settings;
- ``GET /v1/farm`` the farm's state, ``GET /v1/farm/stream`` the same as server-sent events;
- ``GET /healthz``, ``GET /metrics`` (Prometheus text format), ``/docs`` (OpenAPI).

Times are farm time: the ``time_s`` that ``GET /v1/farm`` reports (seconds since the plant
started). The API talks to the farm only over Zenoh (``link.FarmLink``): it publishes the
commands and follows the ``FarmState``; the farm controller applies them through its
``grid_code.ReferenceManager``. A write answers 200 with what is in force once the farm
state confirms the command (within ``ack_timeout_s``), else 202 (sent, not yet confirmed).

Every bad input is a 422 whose ``message`` names the field, and nothing is published; a
missing or wrong token is a 401 and nothing is published; a body larger than
``max_body_bytes`` is a 413.
"""

from __future__ import annotations

import asyncio
import hmac
import json
import logging
import threading
import uuid
from collections import Counter
from collections.abc import AsyncIterator, Awaitable, Callable
from contextlib import asynccontextmanager
from functools import lru_cache
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Body, Depends, FastAPI, HTTPException, Query, Request, status
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, PlainTextResponse, Response, StreamingResponse
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from pydantic import BaseModel, ConfigDict, Field, SecretStr, ValidationInfo, field_validator, model_validator

from windfarm_apc.base.grid_code import FrequencyResponseSettings
from windfarm_apc_services.tso_api.link import SOURCE_NAME, FarmLink, FarmSnapshot
from windfarm_apc.base import dtu10mw, protocol
from windfarm_apc.base.protocol import (
    MAX_PAYLOAD_BYTES,
    MAX_SCHEDULE_POINTS,
    FarmState,
    FrequencyMeasurement,
    FrequencyResponseCommand,
    Message,
    ScheduleCommand,
    SetpointCommand,
)
from windfarm_apc.base.settings import FarmId, ServiceSettings, check_api_token

__all__ = [
    "TsoApiSettings",
    "create_app",
    "get_farm_link",
    "get_settings",
    "installed_capacity_w",
    "resolved_farm_id",
]

logger = logging.getLogger(__name__)

MW = 1e6
DEFAULT_N_TURBINES = 3  # the study's farm, when neither a scenario nor a capacity is given
DEFAULT_FARM_ID = "farm1"


# ---------------------------------------------------------------------------- settings


class TsoApiSettings(ServiceSettings):
    """The TSO API: HTTP listener, token, and the farm it talks to over Zenoh."""

    farm_id: FarmId | None = Field(
        None, description="farm id (default: the scenario's farm_id, else farm1)"
    )
    scenario: str | None = Field(
        None, description="scenario name or path: gives the farm id and the installed capacity"
    )
    installed_capacity_mw: float | None = Field(
        None, gt=0.0, allow_inf_nan=False,
        description="installed capacity [MW] (default: the scenario's N x 10 MW, else 30 MW)",
    )
    api_host: str = Field("127.0.0.1", description="address the HTTP server listens on")
    api_port: int = Field(8000, ge=1, le=65535, description="TCP port of the HTTP server")
    api_token: SecretStr | None = Field(
        None, description="bearer token writes must carry (prefer the environment variable; "
        "without one every write is refused)",
    )
    @field_validator("api_token")
    @classmethod
    def _long_enough(cls, token: SecretStr | None) -> SecretStr | None:
        if token is None or token.get_secret_value() == "":
            return None  # an empty variable (compose without one) is no token: writes refused
        check_api_token(token.get_secret_value())
        return token

    max_body_bytes: int = Field(
        128 * 1024, ge=1024, le=1024 * 1024, description="largest request body accepted"
    )
    ack_timeout_s: float = Field(
        1.0, ge=0.0, le=30.0, allow_inf_nan=False,
        description="how long a write waits for the farm state that confirms it",
    )
    stream_period_s: float = Field(
        0.5, gt=0.0, le=1.0, allow_inf_nan=False, description="period of /v1/farm/stream events"
    )
    heartbeat_period_s: float = Field(
        1.0, gt=0.0, le=60.0, allow_inf_nan=False,
        description="period of the TsoHeartbeat sent to the farm controller",
    )
    farm_state_stale_s: float = Field(
        5.0, gt=0.0, allow_inf_nan=False,
        description="a farm state older than this is reported stale by /healthz",
    )
    access_log: bool = Field(True, description="log every request (never its headers)")

    @field_validator("scenario")
    @classmethod
    def _scenario_loads(cls, value: str | None) -> str | None:
        if value is not None:
            _scenario_facts(value)  # ValueError naming the file and the problem
        return value


@lru_cache
def get_settings() -> TsoApiSettings:
    """The settings from the environment (tests and ``python -m windfarm_apc_services.tso_api`` override
    this dependency with ``app.dependency_overrides``)."""
    return TsoApiSettings()


@lru_cache(maxsize=16)
def _scenario_facts(name: str) -> tuple[str, int]:
    from windfarm_apc.base.scenario import load_scenario

    scenario = load_scenario(name)
    return scenario.farm_id, scenario.n_turbines


def resolved_farm_id(settings: TsoApiSettings) -> str:
    if settings.farm_id is not None:
        return settings.farm_id
    if settings.scenario is not None:
        return _scenario_facts(settings.scenario)[0]
    return DEFAULT_FARM_ID


def installed_capacity_w(settings: TsoApiSettings) -> float:
    """N x rated power: the setting, else the scenario's turbines, else the study's three."""
    if settings.installed_capacity_mw is not None:
        return settings.installed_capacity_mw * MW
    n = _scenario_facts(settings.scenario)[1] if settings.scenario is not None else DEFAULT_N_TURBINES
    return n * dtu10mw.RATED_POWER_W


SettingsDep = Annotated[TsoApiSettings, Depends(get_settings)]


def get_farm_link(request: Request) -> FarmLink:
    return request.app.state.farm_link


FarmLinkDep = Annotated[FarmLink, Depends(get_farm_link)]


# ---------------------------------------------------------------------------- metrics


class Metrics:
    """Counters for /metrics (thread-safe)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.requests: Counter[tuple[str, str, int]] = Counter()
        self.auth_failures = 0
        self.validation_failures = 0

    def count_request(self, method: str, route: str, status_code: int) -> None:
        with self._lock:
            self.requests[(method, route, status_code)] += 1

    def count_auth_failure(self) -> None:
        with self._lock:
            self.auth_failures += 1

    def count_validation_failure(self) -> None:
        with self._lock:
            self.validation_failures += 1


def _metrics(request: Request) -> Metrics:
    return request.app.state.metrics


# ---------------------------------------------------------------------------- auth

_bearer = HTTPBearer(auto_error=False, description="the API token (WINDFARM_APC_API_TOKEN)")


def require_token(
    request: Request,
    settings: SettingsDep,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> None:
    """401 unless the request carries the configured bearer token (constant-time compare)."""
    expected = settings.api_token.get_secret_value() if settings.api_token is not None else ""
    given = credentials.credentials if credentials is not None else ""
    if expected and hmac.compare_digest(given.encode("utf-8"), expected.encode("utf-8")):
        return
    _metrics(request).count_auth_failure()
    detail = (
        "writes are disabled: the server has no API token (set WINDFARM_APC_API_TOKEN)"
        if not expected
        else "missing or wrong bearer token"
    )
    raise HTTPException(status.HTTP_401_UNAUTHORIZED, detail=detail,
                        headers={"WWW-Authenticate": "Bearer"})


WRITE_DEPENDENCIES = [Depends(require_token)]


# ---------------------------------------------------------------------------- bodies


class _Body(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True)


NonNegative = Annotated[float, Field(ge=0.0)]
Positive = Annotated[float, Field(gt=0.0)]


def _end_after_start(end_s: float | None, info: ValidationInfo) -> float | None:
    start_s = info.data.get("start_s")
    if end_s is not None and start_s is not None and end_s <= start_s:
        raise ValueError(f"end_s must be after start_s ({start_s:g} s)")
    return end_s


class AbsoluteSetpointRequest(_Body):
    """Absolute production constraint: the farm makes at most ``power_mw``."""

    power_mw: NonNegative = Field(description="farm power limit [MW], at most the installed capacity")
    ramp_mw_per_min: Positive | None = Field(
        None, description="move to the new limit at this rate [MW/min] (default: at once)")
    start_s: NonNegative | None = Field(None, description="farm time it starts [s] (default: now)")
    end_s: NonNegative | None = Field(None, description="farm time it ends [s] (default: never)")

    _end = field_validator("end_s")(_end_after_start)


class DeltaRequest(_Body):
    """Delta (reserve) constraint: ``r = P_available - delta_mw``."""

    delta_mw: NonNegative = Field(description="reserve kept below the available power [MW]")
    start_s: NonNegative | None = Field(None, description="farm time it starts [s] (default: now)")
    end_s: NonNegative | None = Field(None, description="farm time it ends [s] (default: never)")

    _end = field_validator("end_s")(_end_after_start)


class GradientRequest(_Body):
    """Power gradient constraint: the reference in force changes at most this fast."""

    ramp_up_mw_per_min: Positive = Field(description="largest rise [MW/min]")
    ramp_down_mw_per_min: Positive | None = Field(
        None, description="largest fall [MW/min] (default: the rise)")


class StopRequest(_Body):
    """Stop: ramp the farm to zero."""

    ramp_mw_per_min: Positive | None = Field(
        None, description="rate [MW/min] (default: the gradient constraint's fall, else at once)")


class SchedulePoint(_Body):
    offset_s: NonNegative = Field(description="seconds after the schedule's start")
    power_mw: NonNegative = Field(description="farm power [MW]")


class PointsScheduleRequest(_Body):
    """A reference as points ``(offset_s, power_mw)`` after ``start_s``."""

    kind: Literal["points"]
    start_s: NonNegative | None = Field(None, description="farm time of offset 0 [s] (default: now)")
    interpolation: Literal["linear", "hold"] = Field(
        "linear", description="linear between points, or hold each until the next")
    points: list[SchedulePoint] = Field(
        min_length=1, max_length=MAX_SCHEDULE_POINTS,
        description="strictly increasing offsets; the last value holds after the last point")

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
    start_s: NonNegative | None = Field(None, description="farm time of the first sample [s] (default: now)")
    base_mw: NonNegative = Field(description="base point P_base [MW]")
    capacity_mw: Positive = Field(description="regulation capacity R [MW], at most base_mw")
    signal: list[Annotated[float, Field(ge=-1.0, le=1.0)]] = Field(
        min_length=1, max_length=MAX_SCHEDULE_POINTS,
        description="normalised signal s in [-1, 1], one value per signal_period_s (held); "
        "after the last one the base point holds")
    signal_period_s: Positive = Field(2.0, description="sample period of the signal [s]")

    @field_validator("capacity_mw")
    @classmethod
    def _not_below_zero(cls, capacity_mw: float, info: ValidationInfo) -> float:
        base_mw = info.data.get("base_mw")
        if base_mw is not None and capacity_mw > base_mw:
            raise ValueError(f"capacity_mw must be at most base_mw ({base_mw:g} MW): "
                             "s = -1 would ask for negative power")
        return capacity_mw


ScheduleRequest = Annotated[PointsScheduleRequest | RegulationScheduleRequest, Field(discriminator="kind")]


class FrequencyRequest(_Body):
    """A measured grid frequency."""

    frequency_hz: float = Field(gt=40.0, lt=70.0, description="grid frequency [Hz]")


class FrequencyResponseRequest(_Body):
    """Frequency response settings; droops are fractions (0.05 = 5 %)."""

    nominal_frequency_hz: Positive = 50.0
    lfsm_o_enabled: bool = True
    lfsm_o_threshold_hz: Positive = 50.2
    lfsm_o_droop: Annotated[float, Field(gt=0.0, le=1.0)] = 0.05
    lfsm_o_basis: Literal["reference", "rated"] = Field(
        "reference", description="LFSM-O reduces relative to the pre-disturbance reference or "
        "to the installed capacity")
    lfsm_u_enabled: bool = True
    lfsm_u_threshold_hz: Positive = 49.8
    lfsm_u_droop: Annotated[float, Field(gt=0.0, le=1.0)] = 0.05
    fsm_enabled: bool = False
    fsm_droop: Annotated[float, Field(gt=0.0, le=1.0)] = 0.05
    fsm_deadband_hz: NonNegative = 0.01
    measurement_timeout_s: Positive = Field(
        10.0, description="a frequency measurement older than this is ignored")

    @model_validator(mode="after")
    def _consistent(self) -> FrequencyResponseRequest:
        FrequencyResponseSettings(**self.model_dump())  # the core's cross-field rules
        return self


def _examples(**examples: dict) -> dict[str, dict]:
    return {name: {"summary": name.replace("_", " "), "value": value} for name, value in examples.items()}


ABSOLUTE_EXAMPLES = _examples(
    limit_now={"power_mw": 8.0},
    ramped_window={"power_mw": 6.0, "ramp_mw_per_min": 3.0, "start_s": 600.0, "end_s": 1800.0},
)
DELTA_EXAMPLES = _examples(reserve={"delta_mw": 1.5})
GRADIENT_EXAMPLES = _examples(symmetric={"ramp_up_mw_per_min": 2.0},
                              asymmetric={"ramp_up_mw_per_min": 2.0, "ramp_down_mw_per_min": 6.0})
STOP_EXAMPLES = _examples(at_gradient={}, ramped={"ramp_mw_per_min": 10.0})
SCHEDULE_EXAMPLES = _examples(
    points={"kind": "points", "interpolation": "linear",
            "points": [{"offset_s": 0.0, "power_mw": 6.0}, {"offset_s": 300.0, "power_mw": 9.0}]},
    regulation={"kind": "regulation", "base_mw": 7.0, "capacity_mw": 2.0, "signal_period_s": 2.0,
                "signal": [0.0, 0.12, 0.25, 0.31, -0.2, -0.65]},
)
FREQUENCY_EXAMPLES = _examples(over_frequency={"frequency_hz": 50.35}, nominal={"frequency_hz": 50.0})
FREQUENCY_RESPONSE_EXAMPLES = _examples(
    lfsm_only={"lfsm_o_enabled": True, "lfsm_u_enabled": True, "fsm_enabled": False},
    with_fsm={"fsm_enabled": True, "fsm_droop": 0.05, "fsm_deadband_hz": 0.01, "lfsm_o_droop": 0.05},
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


class FarmView(BaseModel):
    """The farm as its controller last reported it."""

    farm_id: str
    tick: int
    time_s: float = Field(description="farm time [s]: the clock start_s and end_s refer to")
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
        description="the reference in force after it was applied (or the latest, if unconfirmed)")


def _sources(state: FarmState) -> list[SourceView]:
    return [SourceView(source=s.source, limit_mw=s.limit_w / MW) for s in state.active_sources]


def farm_view(snapshot: FarmSnapshot, capacity_w: float) -> FarmView:
    state = snapshot.state
    return FarmView(
        farm_id=state.farm_id,
        tick=state.tick,
        time_s=state.time_s,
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
            TurbineView(id=t.turbine_id, p_gen_mw=t.p_gen_w / MW, p_dem_mw=t.p_dem_w / MW,
                        saturated=t.saturated, mode=t.mode, last_seen_s=t.last_seen_s)
            for t in state.turbines
        ],
    )


def _in_force(state: FarmState | None) -> InForce | None:
    if state is None:
        return None
    return InForce(time_s=state.time_s, reference_mw=state.reference_w / MW,
                   reference_source=state.reference_source, active_sources=_sources(state))


# ---------------------------------------------------------------------------- helpers


def _invalid(field: str, message: str, value: Any) -> RequestValidationError:
    """A 422 naming ``field`` (a dotted body path), like pydantic's own."""
    return RequestValidationError(
        [{"type": "value_error", "loc": ("body", *field.split(".")), "msg": message, "input": value}]
    )


def _check_at_most_capacity(field: str, value_mw: float, capacity_w: float) -> None:
    if value_mw * MW > capacity_w * (1.0 + 1e-12):
        raise _invalid(field, f"must be at most the installed capacity, {capacity_w / MW:g} MW", value_mw)


def _check_end_not_past(end_s: float | None, link: FarmLink) -> None:
    if end_s is None or link.snapshot() is None:
        return
    _, now_s = link.farm_clock()
    if end_s <= now_s:
        raise _invalid("end_s", f"is in the past: the farm time is {now_s:.1f} s", end_s)


def _per_s(rate_mw_per_min: float | None) -> float | None:
    return None if rate_mw_per_min is None else rate_mw_per_min * MW / 60.0


def _send(link: FarmLink, settings: TsoApiSettings, response: Response,
          build: Callable[[dict[str, Any]], Message]) -> CommandResponse:
    """Publish the command ``build`` makes, wait for its confirmation, answer 200 or 202."""
    tick, time_s = link.farm_clock()
    command_id = uuid.uuid4().hex[:16]
    common = {"farm_id": link.farm_id, "tick": tick, "time_s": time_s, "command_id": command_id,
              "source": SOURCE_NAME}
    try:
        message = build(common)
    except ValueError as error:  # the message's own rules (pydantic ValidationError is one)
        raise _invalid("<body>", str(error), None) from None
    encoded = protocol.encode(message)
    if len(encoded) > MAX_PAYLOAD_BYTES:
        raise HTTPException(status.HTTP_413_CONTENT_TOO_LARGE,
                            detail=f"the command is {len(encoded)} bytes on the bus, more than "
                            f"{MAX_PAYLOAD_BYTES}: send fewer points")
    link.publish(message)
    logger.info("published %s %s", type(message).__name__, command_id)
    confirmed = link.wait_for_command(command_id, settings.ack_timeout_s) if settings.ack_timeout_s > 0 else None
    if confirmed is None:
        response.status_code = status.HTTP_202_ACCEPTED
        snapshot = link.snapshot()
        latest = snapshot.state if snapshot is not None else None
    else:
        latest = confirmed
    fields = message.model_dump(exclude={"farm_id", "tick", "time_s", "sent_wall_time_s", "source"})
    return CommandResponse(command_id=command_id, applied=confirmed is not None,
                           command={k: v for k, v in fields.items() if v is not None and v != ()},
                           in_force=_in_force(latest))


def _setpoint(function: str, action: str = "set", **fields: Any) -> Callable[[dict], Message]:
    return lambda common: SetpointCommand(**common, function=function, action=action, **fields)


# ---------------------------------------------------------------------------- routers

setpoints = APIRouter(prefix="/v1/setpoints", tags=["setpoints"], dependencies=WRITE_DEPENDENCIES)
schedule = APIRouter(prefix="/v1/schedule", tags=["schedule"], dependencies=WRITE_DEPENDENCIES)
frequency = APIRouter(prefix="/v1/frequency", tags=["frequency"], dependencies=WRITE_DEPENDENCIES)
farm = APIRouter(prefix="/v1/farm", tags=["farm"])
service = APIRouter(tags=["service"])

WRITE_RESPONSES: dict[int | str, dict[str, Any]] = {
    202: {"description": "sent; the farm did not confirm it within ack_timeout_s", "model": CommandResponse},
    400: {"description": "the body cannot be read (not UTF-8) or a bad Content-Length: nothing changed"},
    401: {"description": "missing or wrong bearer token: nothing changed"},
    413: {"description": "request body too large: nothing changed"},
    422: {"description": "invalid input, the message names the field: nothing changed"},
}


@setpoints.post("", response_model=CommandResponse, responses=WRITE_RESPONSES,
                summary="Absolute production constraint")
def post_setpoint(
    body: Annotated[AbsoluteSetpointRequest, Body(openapi_examples=ABSOLUTE_EXAMPLES)],
    settings: SettingsDep, link: FarmLinkDep, response: Response,
) -> CommandResponse:
    _check_at_most_capacity("power_mw", body.power_mw, installed_capacity_w(settings))
    _check_end_not_past(body.end_s, link)
    return _send(link, settings, response, _setpoint(
        "absolute", power_w=body.power_mw * MW, ramp_w_per_s=_per_s(body.ramp_mw_per_min),
        start_s=body.start_s, end_s=body.end_s))


@setpoints.delete("", response_model=CommandResponse, responses=WRITE_RESPONSES,
                  summary="Clear the absolute production constraint")
def delete_setpoint(settings: SettingsDep, link: FarmLinkDep, response: Response) -> CommandResponse:
    return _send(link, settings, response, _setpoint("absolute", "clear"))


@setpoints.post("/delta", response_model=CommandResponse, responses=WRITE_RESPONSES,
                summary="Delta (reserve) constraint")
def post_delta(
    body: Annotated[DeltaRequest, Body(openapi_examples=DELTA_EXAMPLES)],
    settings: SettingsDep, link: FarmLinkDep, response: Response,
) -> CommandResponse:
    _check_at_most_capacity("delta_mw", body.delta_mw, installed_capacity_w(settings))
    _check_end_not_past(body.end_s, link)
    return _send(link, settings, response, _setpoint(
        "delta", delta_w=body.delta_mw * MW, start_s=body.start_s, end_s=body.end_s))


@setpoints.delete("/delta", response_model=CommandResponse, responses=WRITE_RESPONSES,
                  summary="Clear the delta constraint")
def delete_delta(settings: SettingsDep, link: FarmLinkDep, response: Response) -> CommandResponse:
    return _send(link, settings, response, _setpoint("delta", "clear"))


@setpoints.post("/gradient", response_model=CommandResponse, responses=WRITE_RESPONSES,
                summary="Power gradient constraint")
def post_gradient(
    body: Annotated[GradientRequest, Body(openapi_examples=GRADIENT_EXAMPLES)],
    settings: SettingsDep, link: FarmLinkDep, response: Response,
) -> CommandResponse:
    return _send(link, settings, response, _setpoint(
        "gradient", ramp_up_w_per_s=_per_s(body.ramp_up_mw_per_min),
        ramp_down_w_per_s=_per_s(body.ramp_down_mw_per_min)))


@setpoints.delete("/gradient", response_model=CommandResponse, responses=WRITE_RESPONSES,
                  summary="Clear the power gradient constraint")
def delete_gradient(settings: SettingsDep, link: FarmLinkDep, response: Response) -> CommandResponse:
    return _send(link, settings, response, _setpoint("gradient", "clear"))


@setpoints.post("/stop", response_model=CommandResponse, responses=WRITE_RESPONSES,
                summary="Stop: ramp the farm to zero")
def post_stop(
    settings: SettingsDep, link: FarmLinkDep, response: Response,
    body: Annotated[StopRequest | None, Body(openapi_examples=STOP_EXAMPLES)] = None,
) -> CommandResponse:
    rate = None if body is None else body.ramp_mw_per_min
    return _send(link, settings, response, _setpoint("stop", ramp_w_per_s=_per_s(rate)))


@setpoints.delete("/stop", response_model=CommandResponse, responses=WRITE_RESPONSES,
                  summary="Release the stop")
def delete_stop(settings: SettingsDep, link: FarmLinkDep, response: Response) -> CommandResponse:
    return _send(link, settings, response, _setpoint("stop", "clear"))


@schedule.post("", response_model=CommandResponse, responses=WRITE_RESPONSES,
               summary="Reference schedule: points or a regulation signal")
def post_schedule(
    body: Annotated[ScheduleRequest, Body(openapi_examples=SCHEDULE_EXAMPLES)],
    settings: SettingsDep, link: FarmLinkDep, response: Response,
) -> CommandResponse:
    capacity_w = installed_capacity_w(settings)
    if isinstance(body, PointsScheduleRequest):
        for i, point in enumerate(body.points):
            _check_at_most_capacity(f"points.{i}.power_mw", point.power_mw, capacity_w)

        def build(common: dict) -> Message:
            return ScheduleCommand(**common, kind="points", start_s=body.start_s,
                                   interpolation=body.interpolation,
                                   points=tuple((p.offset_s, p.power_mw * MW) for p in body.points))
    else:
        if (body.base_mw + body.capacity_mw) * MW > capacity_w * (1.0 + 1e-12):
            raise _invalid("base_mw", f"base_mw + capacity_mw must be at most the installed "
                           f"capacity, {capacity_w / MW:g} MW", body.base_mw)

        def build(common: dict) -> Message:
            return ScheduleCommand(**common, kind="regulation", start_s=body.start_s,
                                   base_point_w=body.base_mw * MW,
                                   regulation_capacity_w=body.capacity_mw * MW,
                                   signal=tuple(body.signal), signal_period_s=body.signal_period_s)
    return _send(link, settings, response, build)


@schedule.delete("", response_model=CommandResponse, responses=WRITE_RESPONSES,
                 summary="End the schedule in force")
def delete_schedule(settings: SettingsDep, link: FarmLinkDep, response: Response) -> CommandResponse:
    return _send(link, settings, response, lambda common: ScheduleCommand(**common, action="clear"))


class FrequencyAccepted(BaseModel):
    frequency_hz: float
    sent: bool


@frequency.post("", response_model=FrequencyAccepted, responses=WRITE_RESPONSES,
                summary="A measured grid frequency (also accepted from a meter on the bus)")
def post_frequency(
    body: Annotated[FrequencyRequest, Body(openapi_examples=FREQUENCY_EXAMPLES)],
    link: FarmLinkDep,
) -> FrequencyAccepted:
    tick, time_s = link.farm_clock()
    link.publish(FrequencyMeasurement(farm_id=link.farm_id, tick=tick, time_s=time_s,
                                      frequency_hz=body.frequency_hz, source=SOURCE_NAME))
    return FrequencyAccepted(frequency_hz=body.frequency_hz, sent=True)


@frequency.put("/response", response_model=CommandResponse, responses=WRITE_RESPONSES,
               summary="Frequency response settings (LFSM-O, LFSM-U, FSM)")
def put_frequency_response(
    body: Annotated[FrequencyResponseRequest, Body(openapi_examples=FREQUENCY_RESPONSE_EXAMPLES)],
    settings: SettingsDep, link: FarmLinkDep, response: Response,
) -> CommandResponse:
    return _send(link, settings, response,
                 lambda common: FrequencyResponseCommand(**common, **body.model_dump()))


def _require_snapshot(link: FarmLink) -> FarmSnapshot:
    snapshot = link.snapshot()
    if snapshot is None:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE,
                            detail="no farm state received yet: is the farm controller running?")
    return snapshot


@farm.get("", response_model=FarmView, summary="The farm's state")
def get_farm(settings: SettingsDep, link: FarmLinkDep) -> FarmView:
    return farm_view(_require_snapshot(link), installed_capacity_w(settings))


@farm.get("/stream", summary="The farm's state as server-sent events (event 'farm')",
          response_class=StreamingResponse,
          responses={200: {"content": {"text/event-stream": {}},
                           "description": "one `event: farm` with the JSON of GET /v1/farm "
                           "every stream_period_s (at least 1 Hz)"}})
async def stream_farm(
    request: Request, settings: SettingsDep, link: FarmLinkDep,
    limit: Annotated[int | None, Query(ge=1, description="stop after this many events")] = None,
) -> StreamingResponse:
    capacity_w = installed_capacity_w(settings)
    period_s = settings.stream_period_s
    shutdown: asyncio.Event = request.app.state.shutdown

    async def events() -> AsyncIterator[str]:
        sent = 0
        yield "retry: 1000\n\n"
        while not shutdown.is_set() and not await request.is_disconnected():
            snapshot = link.snapshot()
            if snapshot is None:
                yield ": no farm state yet\n\n"
            else:
                data = farm_view(snapshot, capacity_w).model_dump_json()
                yield f"id: {snapshot.state.tick}\nevent: farm\ndata: {data}\n\n"
                sent += 1
                if limit is not None and sent >= limit:
                    return
            try:
                await asyncio.wait_for(shutdown.wait(), timeout=period_s)
            except TimeoutError:
                pass

    return StreamingResponse(events(), media_type="text/event-stream",
                             headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})


@service.get("/healthz", summary="Liveness, and whether the farm state is fresh")
def healthz(settings: SettingsDep, link: FarmLinkDep) -> JSONResponse:
    snapshot = link.snapshot()
    if snapshot is None:
        farm_status, age = "unknown", None
    else:
        age = snapshot.age_s()
        farm_status = "live" if age <= settings.farm_state_stale_s else "stale"
    ok = link.is_open
    return JSONResponse(
        {"status": "ok" if ok else "down", "zenoh": "open" if ok else "closed",
         "farm_id": link.farm_id, "farm": farm_status, "farm_state_age_s": age},
        status_code=200 if ok else 503,
    )


def _label(value: object) -> str:
    return str(value).replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n")


@service.get("/metrics", response_class=PlainTextResponse, summary="Prometheus metrics")
def metrics(request: Request, settings: SettingsDep, link: FarmLinkDep) -> PlainTextResponse:
    counters = _metrics(request)
    lines: list[str] = []

    def metric(name: str, kind: str, help_text: str, samples: list[tuple[dict, float]]) -> None:
        lines.append(f"# HELP windfarm_apc_{name} {help_text}")
        lines.append(f"# TYPE windfarm_apc_{name} {kind}")
        for labels, value in samples:
            text = ",".join(f'{k}="{_label(v)}"' for k, v in labels.items())
            lines.append(f"windfarm_apc_{name}{{{text}}} {float(value)!r}" if text
                         else f"windfarm_apc_{name} {float(value)!r}")

    with counters._lock:
        requests = sorted(counters.requests.items())
        auth_failures, validation_failures = counters.auth_failures, counters.validation_failures
    metric("api_requests_total", "counter", "HTTP requests by method, route and status.",
           [({"method": m, "route": r, "status": s}, n) for (m, r, s), n in requests])
    metric("api_auth_failures_total", "counter", "Writes refused for a missing or wrong token.",
           [({}, auth_failures)])
    metric("api_validation_failures_total", "counter", "Requests refused as invalid (422).",
           [({}, validation_failures)])
    metric("api_commands_published_total", "counter", "Messages published to the farm, by type.",
           [({"type": t}, n) for t, n in sorted(link.published.items())])
    metric("api_farm_states_received_total", "counter", "FarmState messages received.",
           [({}, link.n_states)])
    metric("api_bus_payloads_total", "counter", "Payloads received on the bus, by outcome.",
           [({"outcome": k}, v) for k, v in link.decoder_counts().items()])
    metric("farm_installed_capacity_watts", "gauge", "Installed capacity.",
           [({}, installed_capacity_w(settings))])
    snapshot = link.snapshot()
    if snapshot is not None:
        state = snapshot.state
        metric("farm_state_age_seconds", "gauge", "Wall time since the latest farm state.",
               [({}, snapshot.age_s())])
        metric("farm_time_seconds", "gauge", "Farm time of the latest farm state.", [({}, state.time_s)])
        metric("farm_reference_watts", "gauge", "Farm reference in force, by winning source.",
               [({"source": state.reference_source}, state.reference_w)])
        metric("farm_power_watts", "gauge", "Total generated power.", [({}, state.total_power_w)])
        if state.available_power_w is not None:
            metric("farm_available_power_watts", "gauge", "Available power (estimate).",
                   [({}, state.available_power_w)])
        metric("farm_source_limit_watts", "gauge", "Limit set by each active source.",
               [({"source": s.source}, s.limit_w) for s in state.active_sources])
        metric("farm_saturated_turbines", "gauge", "Saturated turbines.", [({}, state.n_saturated)])
        metric("farm_live_turbines", "gauge", "Live turbines.", [({}, len(state.live_turbines))])
        metric("turbine_power_watts", "gauge", "Generated power per turbine.",
               [({"turbine": t.turbine_id}, t.p_gen_w) for t in state.turbines])
        metric("turbine_demand_watts", "gauge", "Demanded power per turbine.",
               [({"turbine": t.turbine_id}, t.p_dem_w) for t in state.turbines])
        if state.frequency_hz is not None:
            metric("grid_frequency_hertz", "gauge", "Grid frequency in force.", [({}, state.frequency_hz)])
    return PlainTextResponse("\n".join(lines) + "\n", media_type="text/plain; version=0.0.4")


# ---------------------------------------------------------------------------- body size limit


class BodySizeLimit:
    """ASGI middleware: a request body over ``max_bytes`` (declared or streamed) is a 413.

    The body is read here in full (it is small by then) and replayed to the app, so a body
    sent without Content-Length is refused before the app sees any of it.
    """

    def __init__(self, app: Callable[..., Awaitable[None]], max_bytes: Callable[[], int]) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: dict, receive: Callable, send: Callable) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        limit = self.max_bytes()
        declared = dict(scope.get("headers") or []).get(b"content-length")
        if declared is not None:
            try:
                too_large = int(declared) > limit
            except ValueError:
                await _plain_error(send, 400, "invalid Content-Length")
                return
            if too_large:
                await _plain_error(send, 413, f"request body larger than {limit} bytes")
                return
        chunks: list[bytes] = []
        received = 0
        while True:
            message = await receive()
            if message["type"] != "http.request":  # the client left
                return
            chunk = message.get("body", b"")
            received += len(chunk)
            if received > limit:
                await _plain_error(send, 413, f"request body larger than {limit} bytes")
                return
            chunks.append(chunk)
            if not message.get("more_body", False):
                break
        replayed = False

        async def replay() -> dict:
            nonlocal replayed
            if not replayed:
                replayed = True
                return {"type": "http.request", "body": b"".join(chunks), "more_body": False}
            return await receive()

        await self.app(scope, replay, send)


async def _plain_error(send: Callable, status_code: int, detail: str) -> None:
    body = json.dumps({"detail": detail}).encode()
    await send({"type": "http.response.start", "status": status_code,
                "headers": [(b"content-type", b"application/json"),
                            (b"content-length", str(len(body)).encode())]})
    await send({"type": "http.response.body", "body": body})


class RequestCounter:
    """ASGI middleware: counts every HTTP request by method, route template and status."""

    def __init__(self, app: Callable[..., Awaitable[None]], metrics: Metrics) -> None:
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope: dict, receive: Callable, send: Callable) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        status_code = 500

        async def tracking_send(message: dict) -> None:
            nonlocal status_code
            if message["type"] == "http.response.start":
                status_code = int(message["status"])
            await send(message)

        try:
            await self.app(scope, receive, tracking_send)
        finally:
            route = getattr(scope.get("route"), "path", "unmatched")
            self.metrics.count_request(scope.get("method", ""), route, status_code)


# ---------------------------------------------------------------------------- the app


def _field_name(loc: tuple | list) -> str:
    parts = [str(p) for p in loc if p != "body"]
    return ".".join(parts) or "body"


async def _validation_error(request: Request, error: RequestValidationError) -> JSONResponse:
    request.app.state.metrics.count_validation_failure()
    details = []
    for item in error.errors():
        loc = item.get("loc", ())
        msg = str(item.get("msg", "invalid"))
        kind = item.get("type", "value_error")
        if kind == "json_invalid":  # loc is ("body", character position)
            field, msg = "body", f"{msg} at character {loc[-1] if len(loc) > 1 else '?'}"
        else:
            field = _field_name(loc)
        details.append({"field": field, "loc": list(loc), "msg": msg, "type": kind})
    message = "; ".join(f"{d['field']}: {d['msg']}" for d in details)
    return JSONResponse({"message": message, "detail": details},
                        status_code=status.HTTP_422_UNPROCESSABLE_CONTENT)


def _resolve_settings(app: FastAPI) -> TsoApiSettings:
    return app.dependency_overrides.get(get_settings, get_settings)()


@asynccontextmanager
async def lifespan(app: FastAPI) -> AsyncIterator[None]:
    """Open the Zenoh session (the farm link) for the app's lifetime, close it after."""
    settings = _resolve_settings(app)
    farm_id = resolved_farm_id(settings)
    link = FarmLink(settings.zenoh_config(), farm_id, heartbeat_period_s=settings.heartbeat_period_s)
    await asyncio.to_thread(link.open)
    app.state.farm_link = link
    app.state.shutdown = asyncio.Event()
    if settings.api_token is None:
        logger.warning("no API token set (WINDFARM_APC_API_TOKEN): every write will be refused")
    logger.info("TSO API for farm %s, installed capacity %.1f MW", farm_id,
                installed_capacity_w(settings) / MW)
    try:
        yield
    finally:
        app.state.shutdown.set()
        await asyncio.to_thread(link.close)


def create_app() -> FastAPI:
    """The FastAPI app; its settings come from the ``get_settings`` dependency."""
    app = FastAPI(
        title="windfarm-apc TSO API",
        version="1",
        summary="The grid operator sets the wind farm's active power: setpoints, schedules, "
        "reserve, ramp limits, stop and frequency response.",
        description=__doc__,
        lifespan=lifespan,
    )
    app.state.metrics = Metrics()
    app.add_exception_handler(RequestValidationError, _validation_error)
    for router in (setpoints, schedule, frequency, farm, service):
        app.include_router(router)
    app.add_middleware(BodySizeLimit, max_bytes=lambda: _resolve_settings(app).max_body_bytes)
    app.add_middleware(RequestCounter, metrics=app.state.metrics)
    return app


app = create_app()
