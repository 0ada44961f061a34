"""The TSO API's routers, one per resource: ``setpoints``, ``schedule``, ``frequency`` (writes:
the bearer token, ``security.WRITE_DEPENDENCIES``), ``heartbeat`` (the TSO keeps its link alive;
a write too), ``farm`` (reads), ``service`` (health,
metrics) and ``docs`` (Swagger UI, its assets served from ``swagger_ui/`` beside this module).

Every write that commands the farm has the same shape, :class:`CommandSender`: the command
built with the farm's tick and a fresh id, published through the farm link, the farm state
that confirms it awaited, 200 (applied) or 202 (sent, not confirmed) with what is in force.
The handlers only check their body against the farm (installed capacity, its clock) and say
which command it makes.
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
import uuid
from collections.abc import AsyncIterator, Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Annotated, Any, Literal

from fastapi import (
    APIRouter,
    Body,
    Depends,
    HTTPException,
    Query,
    Request,
    Response,
    status,
)
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import (
    FileResponse,
    HTMLResponse,
    JSONResponse,
    PlainTextResponse,
    StreamingResponse,
)

from windfarm_apc.base import protocol
from windfarm_apc.base.grid_code import check_frequency_reading, check_room_to_wait
from windfarm_apc.base.protocol import (
    MAX_PAYLOAD_BYTES,
    CommandAction,
    FrequencyMeasurement,
    FrequencyResponseCommand,
    Message,
    ScheduleCommand,
    SetpointCommand,
    SetpointFunction,
    TsoHeartbeat,
)
from windfarm_apc_services.tso_api.errors import invalid
from windfarm_apc_services.tso_api.link import SOURCE_NAME, FarmLink, FarmSnapshot
from windfarm_apc_services.tso_api.metrics import CONTENT_TYPE, ApiMetrics
from windfarm_apc_services.tso_api.schemas import (
    ABSOLUTE_EXAMPLES,
    DELTA_EXAMPLES,
    FREQUENCY_EXAMPLES,
    FREQUENCY_RESPONSE_EXAMPLES,
    GRADIENT_EXAMPLES,
    SCHEDULE_EXAMPLES,
    STOP_EXAMPLES,
    AbsoluteSetpointRequest,
    CommandResponse,
    DeltaRequest,
    FarmView,
    FrequencyAccepted,
    FrequencyRequest,
    FrequencyResponseRequest,
    GradientRequest,
    HeartbeatAccepted,
    PointsScheduleRequest,
    ScheduleRequest,
    StopRequest,
    farm_view,
    grid_seconds,
    in_force,
)
from windfarm_apc_services.tso_api.security import WRITE_DEPENDENCIES
from windfarm_apc_services.tso_api.settings import MW, SettingsDep, installed_capacity_w

__all__ = [
    "ROUTERS",
    "CommandSender",
    "StreamClients",
    "docs",
    "farm",
    "frequency",
    "get_farm_link",
    "heartbeat",
    "schedule",
    "service",
    "setpoints",
]

logger = logging.getLogger(__name__)


def get_farm_link(request: Request) -> FarmLink:
    return request.app.state.farm_link


FarmLinkDep = Annotated[FarmLink, Depends(get_farm_link)]


def _per_s(rate_mw_per_min: float | None) -> float | None:
    return None if rate_mw_per_min is None else rate_mw_per_min * MW / 60.0


# ---------------------------------------------------------------------------- the write


class CommandSender:
    """The shared shape of the writes (a dependency: the settings, the farm link, the response)."""

    def __init__(self, settings: SettingsDep, link: FarmLinkDep, response: Response) -> None:
        self.settings = settings
        self.link = link
        self.response = response

    @property
    def capacity_w(self) -> float:
        return installed_capacity_w(self.settings)

    # -- checks against the farm (422 naming the field)
    def check_at_most_capacity(self, field: str, value_mw: float) -> None:
        capacity_w = self.capacity_w
        if value_mw * MW > capacity_w * (1.0 + 1e-12):
            raise invalid(
                field, f"must be at most the installed capacity, {capacity_w / MW:g} MW", value_mw
            )

    def check_end_not_past(self, end: datetime | None) -> None:
        snapshot = self.link.snapshot()
        if end is None or snapshot is None or snapshot.state.grid_time_s is None:
            return
        now_s = snapshot.state.grid_time_s
        if grid_seconds(end) <= now_s:
            now = datetime.fromtimestamp(now_s, UTC).isoformat()
            raise invalid("end_time", f"is in the past: the farm's clock is {now}", end.isoformat())

    def check_room_to_wait(self, kind: str, start: datetime | None) -> None:
        """A function dated ahead that the farm controller would refuse as one waiting too
        many (``grid_code.check_room_to_wait``, on the pending functions of its last state)."""
        snapshot = self.link.snapshot()
        if start is None or snapshot is None or snapshot.state.grid_time_s is None:
            return
        state = snapshot.state
        starts = [p.start_s for p in state.pending_functions if p.function == kind]
        try:
            check_room_to_wait(kind, grid_seconds(start), state.grid_time_s, starts)
        except ValueError as error:
            raise invalid("start_time", str(error), start.isoformat()) from None

    # -- sending
    def __call__(self, build: Callable[[dict[str, Any]], Message]) -> CommandResponse:
        """Publish the command ``build`` makes from the fields every TSO command carries, wait
        for its confirmation, answer 200 or 202."""
        link, settings = self.link, self.settings
        tick, time_s = link.farm_clock()
        command_id = uuid.uuid4().hex[:16]
        common = {
            "farm_id": link.farm_id,
            "tick": tick,
            "time_s": time_s,
            "command_id": command_id,
            "source": SOURCE_NAME,
        }
        try:
            message = build(common)
        except ValueError as error:  # the message's own rules (pydantic ValidationError is one)
            raise invalid("<body>", str(error), None) from None
        encoded = protocol.encode(message)
        if len(encoded) > MAX_PAYLOAD_BYTES:
            raise HTTPException(
                status.HTTP_413_CONTENT_TOO_LARGE,
                detail=f"the command is {len(encoded)} bytes on the bus, more than "
                f"{MAX_PAYLOAD_BYTES}: send fewer points",
            )
        link.publish(message)
        logger.info("published %s %s", type(message).__name__, command_id)
        confirmed = (
            link.wait_for_command(command_id, settings.ack_timeout_s)
            if settings.ack_timeout_s > 0
            else None
        )
        if confirmed is None:
            self.response.status_code = status.HTTP_202_ACCEPTED
            snapshot = link.snapshot()
            latest = snapshot.state if snapshot is not None else None
        else:
            latest = confirmed
        fields = message.model_dump(
            exclude={"farm_id", "tick", "time_s", "sent_wall_time_s", "source"}
        )
        return CommandResponse(
            command_id=command_id,
            applied=confirmed is not None,
            command={k: v for k, v in fields.items() if v is not None and v != ()},
            in_force=in_force(latest),
        )

    def setpoint(
        self, function: SetpointFunction, action: CommandAction = "set", **fields: Any
    ) -> CommandResponse:
        return self(
            lambda common: SetpointCommand(**common, function=function, action=action, **fields)
        )

    def clear(self, function: SetpointFunction | Literal["schedule"]) -> CommandResponse:
        """Take a setpoint function, or the schedule, out of force."""
        if function == "schedule":
            return self(lambda common: ScheduleCommand(**common, action="clear"))
        return self.setpoint(function, "clear")


SendDep = Annotated[CommandSender, Depends()]


# ---------------------------------------------------------------------------- routers

setpoints = APIRouter(prefix="/v1/setpoints", tags=["setpoints"], dependencies=WRITE_DEPENDENCIES)
schedule = APIRouter(prefix="/v1/schedule", tags=["schedule"], dependencies=WRITE_DEPENDENCIES)
frequency = APIRouter(prefix="/v1/frequency", tags=["frequency"], dependencies=WRITE_DEPENDENCIES)
heartbeat = APIRouter(prefix="/v1/heartbeat", tags=["link"], dependencies=WRITE_DEPENDENCIES)
farm = APIRouter(prefix="/v1/farm", tags=["farm"])
service = APIRouter(tags=["service"])
docs = APIRouter(include_in_schema=False)
ROUTERS = (setpoints, schedule, frequency, heartbeat, farm, service, docs)

WRITE_RESPONSES: dict[int | str, dict[str, Any]] = {
    202: {
        "description": "sent; the farm did not confirm it within ack_timeout_s",
        "model": CommandResponse,
    },
    400: {
        "description": "the body cannot be read (not UTF-8) or a bad Content-Length: nothing changed"
    },
    401: {"description": "missing or wrong bearer token: nothing changed"},
    413: {"description": "request body too large: nothing changed"},
    422: {"description": "invalid input, the message names the field: nothing changed"},
}
WRITE = {"response_model": CommandResponse, "responses": WRITE_RESPONSES}


def clear_route(
    router: APIRouter,
    path: str,
    function: SetpointFunction | Literal["schedule"],
    *,
    name: str,
    summary: str,
) -> None:
    """``DELETE path`` on ``router``: takes ``function`` out of force (``name``: the
    operation's name in the OpenAPI document)."""

    def clear(send: SendDep) -> CommandResponse:
        return send.clear(function)

    router.add_api_route(path, clear, methods=["DELETE"], name=name, summary=summary, **WRITE)


@setpoints.post("", summary="Absolute production constraint", **WRITE)
def post_setpoint(
    body: Annotated[AbsoluteSetpointRequest, Body(openapi_examples=ABSOLUTE_EXAMPLES)],
    send: SendDep,
) -> CommandResponse:
    send.check_at_most_capacity("power_mw", body.power_mw)
    send.check_end_not_past(body.end_time)
    send.check_room_to_wait("absolute", body.start_time)
    return send.setpoint(
        "absolute",
        power_w=body.power_mw * MW,
        ramp_w_per_s=_per_s(body.ramp_mw_per_min),
        start_s=grid_seconds(body.start_time),
        end_s=grid_seconds(body.end_time),
    )


clear_route(
    setpoints,
    "",
    "absolute",
    name="delete_setpoint",
    summary="Clear the absolute production constraint",
)


@setpoints.post("/delta", summary="Delta (reserve) constraint", **WRITE)
def post_delta(
    body: Annotated[DeltaRequest, Body(openapi_examples=DELTA_EXAMPLES)],
    send: SendDep,
) -> CommandResponse:
    send.check_at_most_capacity("delta_mw", body.delta_mw)
    send.check_end_not_past(body.end_time)
    send.check_room_to_wait("delta", body.start_time)
    return send.setpoint(
        "delta",
        delta_w=body.delta_mw * MW,
        start_s=grid_seconds(body.start_time),
        end_s=grid_seconds(body.end_time),
    )


clear_route(setpoints, "/delta", "delta", name="delete_delta", summary="Clear the delta constraint")


@setpoints.post("/gradient", summary="Power gradient constraint", **WRITE)
def post_gradient(
    body: Annotated[GradientRequest, Body(openapi_examples=GRADIENT_EXAMPLES)],
    send: SendDep,
) -> CommandResponse:
    return send.setpoint(
        "gradient",
        ramp_up_w_per_s=_per_s(body.ramp_up_mw_per_min),
        ramp_down_w_per_s=_per_s(body.ramp_down_mw_per_min),
    )


clear_route(
    setpoints,
    "/gradient",
    "gradient",
    name="delete_gradient",
    summary="Clear the power gradient constraint",
)


@setpoints.post("/stop", summary="Stop: ramp the farm to zero", **WRITE)
def post_stop(
    send: SendDep,
    body: Annotated[StopRequest | None, Body(openapi_examples=STOP_EXAMPLES)] = None,
) -> CommandResponse:
    return send.setpoint(
        "stop", ramp_w_per_s=_per_s(None if body is None else body.ramp_mw_per_min)
    )


clear_route(setpoints, "/stop", "stop", name="delete_stop", summary="Release the stop")


@schedule.post("", summary="Reference schedule: points or a regulation signal", **WRITE)
def post_schedule(
    body: Annotated[ScheduleRequest, Body(openapi_examples=SCHEDULE_EXAMPLES)],
    send: SendDep,
) -> CommandResponse:
    send.check_room_to_wait("schedule", body.start_time)
    if isinstance(body, PointsScheduleRequest):
        for i, point in enumerate(body.points):
            send.check_at_most_capacity(f"points.{i}.power_mw", point.power_mw)
        return send(
            lambda common: ScheduleCommand(
                **common,
                kind="points",
                start_s=grid_seconds(body.start_time),
                interpolation=body.interpolation,
                points=tuple((p.offset_s, p.power_mw * MW) for p in body.points),
            )
        )
    capacity_w = send.capacity_w
    if (body.base_mw + body.capacity_mw) * MW > capacity_w * (1.0 + 1e-12):
        raise invalid(
            "base_mw",
            f"base_mw + capacity_mw must be at most the installed capacity, {capacity_w / MW:g} MW",
            body.base_mw,
        )
    return send(
        lambda common: ScheduleCommand(
            **common,
            kind="regulation",
            start_s=grid_seconds(body.start_time),
            base_point_w=body.base_mw * MW,
            regulation_capacity_w=body.capacity_mw * MW,
            signal=tuple(body.signal),
            signal_period_s=body.signal_period_s,
        )
    )


clear_route(schedule, "", "schedule", name="delete_schedule", summary="End the schedule in force")


_FREQUENCY_LOCK = threading.Lock()  # posted readings judged one after the other


@frequency.post(
    "",
    response_model=FrequencyAccepted,
    responses=WRITE_RESPONSES,
    summary="A measured grid frequency (also accepted from a meter on the bus)",
)
def post_frequency(
    body: Annotated[FrequencyRequest, Body(openapi_examples=FREQUENCY_EXAMPLES)],
    link: FarmLinkDep,
    request: Request,
) -> FrequencyAccepted:
    """What the farm controller would refuse is a 422 here: outside the plausible band (the
    body's bounds) or moving faster than a grid can from the last reading posted (the farm
    controller's rule for this source, ``grid_code.check_frequency_reading``)."""
    with _FREQUENCY_LOCK:
        now_s = time.monotonic()
        last = getattr(request.app.state, "last_posted_frequency", None)
        try:
            check_frequency_reading(body.frequency_hz, last, now_s)
        except ValueError as error:
            raise invalid("frequency_hz", str(error), body.frequency_hz) from None
        request.app.state.last_posted_frequency = (body.frequency_hz, now_s)
    tick, time_s = link.farm_clock()
    link.publish(
        FrequencyMeasurement(
            farm_id=link.farm_id,
            tick=tick,
            time_s=time_s,
            frequency_hz=body.frequency_hz,
            source=SOURCE_NAME,
        )
    )
    return FrequencyAccepted(frequency_hz=body.frequency_hz, sent=True)


@frequency.put("/response", summary="Frequency response settings (LFSM-O, LFSM-U, FSM)", **WRITE)
def put_frequency_response(
    body: Annotated[FrequencyResponseRequest, Body(openapi_examples=FREQUENCY_RESPONSE_EXAMPLES)],
    send: SendDep,
) -> CommandResponse:
    return send(lambda common: FrequencyResponseCommand(**common, **body.model_dump()))


# ---------------------------------------------------------------------------- the TSO link


@heartbeat.post(
    "",
    response_model=HeartbeatAccepted,
    responses=WRITE_RESPONSES,
    summary="The TSO's heartbeat: keeps the link alive (the farm falls back after a silence)",
)
def post_heartbeat(link: FarmLinkDep) -> HeartbeatAccepted:
    """Relayed at once to the farm controller, which measures the TSO's silence on these (and
    on the commands); a farm controller set to supervise from the first heartbeat starts
    counting at this one. Send one every few seconds, well inside the farm's silence."""
    tick, time_s = link.farm_clock()
    link.publish(TsoHeartbeat(farm_id=link.farm_id, tick=tick, time_s=time_s, source=SOURCE_NAME))
    snapshot = link.snapshot()
    return HeartbeatAccepted(
        sent=True, tso_link=None if snapshot is None else snapshot.state.tso_link
    )


# ---------------------------------------------------------------------------- reads


def _require_snapshot(link: FarmLink) -> FarmSnapshot:
    snapshot = link.snapshot()
    if snapshot is None:
        raise HTTPException(
            status.HTTP_503_SERVICE_UNAVAILABLE,
            detail="no farm state received yet: is the farm controller running?",
        )
    return snapshot


@farm.get("", response_model=FarmView, summary="The farm's state")
def get_farm(settings: SettingsDep, link: FarmLinkDep) -> FarmView:
    return farm_view(_require_snapshot(link), installed_capacity_w(settings))


class StreamClients:
    """How many clients ``/v1/farm/stream`` serves now (``app.state.stream_clients``; used on
    the event loop's thread only, so no lock)."""

    def __init__(self) -> None:
        self.active = 0

    def release(self) -> None:
        self.active -= 1


class _CountedStream(StreamingResponse):
    """An event stream that gives its client's place back when it ends, however it ends."""

    def __init__(self, content: AsyncIterator[str], clients: StreamClients, **kwargs: Any) -> None:
        super().__init__(content, **kwargs)
        self._clients = clients

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        try:
            await super().__call__(scope, receive, send)
        finally:
            self._clients.release()


@farm.get(
    "/stream",
    summary="The farm's state as server-sent events (event 'farm')",
    response_class=StreamingResponse,
    responses={
        200: {
            "content": {"text/event-stream": {}},
            "description": "one `event: farm` with the JSON of GET /v1/farm "
            "every stream_period_s (at least 1 Hz)",
        },
        503: {"description": "max_stream_clients streams are open already: retry later"},
    },
)
async def stream_farm(
    request: Request,
    settings: SettingsDep,
    link: FarmLinkDep,
    limit: Annotated[int | None, Query(ge=1, description="stop after this many events")] = None,
) -> StreamingResponse:
    capacity_w = installed_capacity_w(settings)
    period_s = settings.stream_period_s
    shutdown: asyncio.Event = request.app.state.shutdown
    clients: StreamClients = request.app.state.stream_clients
    if clients.active >= settings.max_stream_clients:
        raise HTTPException(
            status.HTTP_503_SERVICE_UNAVAILABLE,
            detail=f"{settings.max_stream_clients} event streams are open already (the most "
            "served at once): retry later",
            headers={"Retry-After": "1"},
        )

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

    clients.active += 1  # given back by _CountedStream when the stream ends
    return _CountedStream(
        events(),
        clients,
        media_type="text/event-stream",
        headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
    )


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
        {
            "status": "ok" if ok else "down",
            "zenoh": "open" if ok else "closed",
            "farm_id": link.farm_id,
            "farm": farm_status,
            "farm_state_age_s": age,
        },
        status_code=200 if ok else 503,
    )


@service.get("/metrics", response_class=PlainTextResponse, summary="Prometheus metrics")
def metrics(request: Request) -> Response:
    registry: ApiMetrics = request.app.state.metrics
    return Response(registry.exposition(), media_type=CONTENT_TYPE)


# ---------------------------------------------------------------------------- docs

DOCS_ASSETS = "/swagger-ui"
# the Swagger UI files the page loads, vendored with their licence (swagger_ui/README.md): the
# page works on a network without a way out (FastAPI's default loads them from a CDN)
SWAGGER_UI_DIR = Path(__file__).with_name("swagger_ui")
_SWAGGER_FILES = {
    "swagger-ui-bundle.js": "text/javascript",
    "swagger-ui.css": "text/css",
    "favicon-32x32.png": "image/png",
}


@docs.get("/docs")
def swagger_ui(request: Request) -> HTMLResponse:
    return get_swagger_ui_html(
        openapi_url=request.app.openapi_url,
        title=f"{request.app.title} - Swagger UI",
        swagger_js_url=f"{DOCS_ASSETS}/swagger-ui-bundle.js",
        swagger_css_url=f"{DOCS_ASSETS}/swagger-ui.css",
        swagger_favicon_url=f"{DOCS_ASSETS}/favicon-32x32.png",
        oauth2_redirect_url=None,
    )


@docs.get(DOCS_ASSETS + "/{name}")
def swagger_asset(name: str) -> FileResponse:
    media_type = _SWAGGER_FILES.get(name)
    if media_type is None:  # only the files named above: no path from the request is opened
        raise HTTPException(status.HTTP_404_NOT_FOUND, detail="no such asset")
    return FileResponse(
        SWAGGER_UI_DIR / name,
        media_type=media_type,
        headers={"Cache-Control": "public, max-age=86400"},
    )
