"""The TSO API: the grid operator sets the farm's power over HTTP (FastAPI).

Routes (one router per resource; writes need ``Authorization: Bearer <token>``):

- ``POST /v1/setpoints`` absolute production constraint (``power_mw``, optional
  ``ramp_mw_per_min``, ``start_time``, ``end_time``); ``DELETE /v1/setpoints`` clears it;
  ``POST|DELETE /v1/setpoints/delta`` (reserve), ``/v1/setpoints/gradient`` (ramp limiter),
  ``/v1/setpoints/stop`` (POST stops, DELETE releases);
- ``POST /v1/schedule`` points ``(offset_s, power_mw)`` or a regulation signal
  ``r = base_mw + capacity_mw * s(t)``; ``DELETE /v1/schedule``;
- ``POST /v1/frequency`` a measured grid frequency; ``PUT /v1/frequency/response`` the
  LFSM-O / LFSM-U / FSM settings;
- ``GET /v1/farm`` the farm's state, ``GET /v1/farm/stream`` the same as server-sent events;
- ``GET /healthz``, ``GET /metrics`` (Prometheus text format), ``/docs`` (OpenAPI, Swagger UI
  served from the package: no CDN).

Times are UTC date-times (RFC 3339 with an offset): the farm controller's grid time, which
``GET /v1/farm`` reports as ``grid_time``; it runs on across a restart of the plant. The API talks to the farm only over Zenoh (``link.FarmLink``): it publishes the
commands and follows the ``FarmState``; the farm controller applies them through its
``grid_code.ReferenceManager``. A write answers 200 with what is in force once the farm
state confirms the command (within ``ack_timeout_s``), else 202 (sent, not yet confirmed).

Every bad input is a 422 whose ``message`` names the field, and nothing is published; a
missing or wrong token is a 401 and nothing is published; a body larger than
``max_body_bytes`` is a 413.

On a plant network: at most ``max_concurrent_requests`` requests in flight (the next is a 503
with Retry-After), at most ``max_stream_clients`` event streams (503), a Host header outside
``allowed_hosts`` is a 400, and with ``api_read_token`` set every GET but ``/healthz`` needs it
or the write token (401). The node's server cuts a request not read in full within
``request_read_timeout_s`` and an idle connection after ``keep_alive_timeout_s``.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI
from fastapi.exceptions import RequestValidationError

from windfarm_apc_services.tso_api.errors import validation_error
from windfarm_apc_services.tso_api.link import FarmLink
from windfarm_apc_services.tso_api.metrics import ApiMetrics, RequestCounter
from windfarm_apc_services.tso_api.middleware import (
    BodySizeLimit,
    ConcurrencyLimit,
    HostCheck,
    TokenCheck,
)
from windfarm_apc_services.tso_api.routes import ROUTERS, StreamClients
from windfarm_apc_services.tso_api.security import read_allowed, write_refusal
from windfarm_apc_services.tso_api.settings import (
    MW,
    TsoApiSettings,
    allowed_hosts,
    get_settings,
    installed_capacity_w,
    resolved_farm_id,
)

__all__ = ["create_app", "lifespan"]

logger = logging.getLogger(__name__)


def _resolve_settings(app: FastAPI) -> TsoApiSettings:
    return app.dependency_overrides.get(get_settings, get_settings)()


@asynccontextmanager
async def lifespan(app: FastAPI) -> AsyncIterator[None]:
    """Open the Zenoh session (the farm link) for the app's lifetime, close it after."""
    settings = _resolve_settings(app)
    farm_id = resolved_farm_id(settings)
    link = FarmLink(settings.zenoh_config(), farm_id)
    await asyncio.to_thread(link.open)
    app.state.farm_link = link
    app.state.shutdown = asyncio.Event()
    app.state.metrics.follow(link, installed_capacity_w(settings))
    if settings.api_token is None:
        logger.warning("no API token set (WINDFARM_APC_API_TOKEN): every write will be refused")
    logger.info(
        "TSO API for farm %s, installed capacity %.1f MW",
        farm_id,
        installed_capacity_w(settings) / MW,
    )
    try:
        yield
    finally:
        app.state.shutdown.set()
        app.state.metrics.follow(None, None)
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
        docs_url=None,  # routes.docs serves /docs with its assets from the package
        redoc_url=None,  # ReDoc loads its script from a CDN: not served
    )
    app.state.metrics = ApiMetrics()
    app.state.stream_clients = StreamClients()
    app.add_exception_handler(RequestValidationError, validation_error)
    for router in ROUTERS:
        app.include_router(router)
    # the last added is the outermost: counted, Host checked, tokens (before a slot is taken
    # or a body read), bounded per pool, body size
    app.add_middleware(BodySizeLimit, max_bytes=lambda: _resolve_settings(app).max_body_bytes)
    app.add_middleware(
        ConcurrencyLimit, max_requests=lambda: _resolve_settings(app).max_concurrent_requests
    )
    app.add_middleware(
        TokenCheck,
        read_allowed=lambda authorization: read_allowed(_resolve_settings(app), authorization),
        write_allowed=lambda authorization: write_refusal(_resolve_settings(app), authorization),
        on_refused=app.state.metrics.count_auth_failure,
        routes=lambda: [route for router in ROUTERS for route in router.routes],
    )
    app.add_middleware(HostCheck, allowed_hosts=lambda: allowed_hosts(_resolve_settings(app)))
    app.add_middleware(RequestCounter, metrics=app.state.metrics)
    return app


app = create_app()
