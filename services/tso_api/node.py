"""``python -m windfarm_apc_services.tso_api``: the TSO API under uvicorn.

Settings from flags over ``WINDFARM_APC_*`` environment variables (``--help`` lists them); the
token is best given as ``WINDFARM_APC_API_TOKEN`` (a flag shows in the process list). Prints one
JSON line ``{"event": "ready", "url": ...}`` once it listens; SIGINT/SIGTERM stop it (uvicorn's
graceful shutdown, open event streams end) with exit code 0.

Slow clients: an idle keep-alive connection is closed after ``keep_alive_timeout_s`` (uvicorn's
``timeout_keep_alive``), and a request must arrive in full, head and body, within
``request_read_timeout_s`` of the server waiting for it (:class:`ReadDeadlineProtocol`): a
client that connects and sends nothing, or trickles its body, holds a connection that long at
most.
"""

from __future__ import annotations

import asyncio
import logging
import signal
import sys
from collections.abc import Sequence

import h11
import uvicorn
import zenoh
from uvicorn.protocols.http.h11_impl import H11Protocol

from windfarm_apc.base.runtime import emit
from windfarm_apc.base.settings import settings_from_args
from windfarm_apc_services.tso_api.app import create_app
from windfarm_apc_services.tso_api.settings import (
    TsoApiSettings,
    get_settings,
    resolved_farm_id,
)

__all__ = ["ReadDeadlineProtocol", "main", "serve", "with_read_timeout"]

logger = logging.getLogger(__name__)

GRACEFUL_SHUTDOWN_S = 3.0


class ReadDeadlineProtocol(H11Protocol):
    """uvicorn's h11 protocol with a read deadline: from the moment the server waits for a
    request (the connection opened, or the previous response ended), the request's head and
    body must arrive within :attr:`read_timeout_s`; else the connection is closed, with a 408
    if part of the request came. A request read in full disarms it (its response, an event
    stream too, may then take as long as it takes)."""

    read_timeout_s: float = 5.0  # set by :func:`with_read_timeout`

    _deadline: asyncio.TimerHandle | None = None

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self._follow_request()

    def data_received(self, data: bytes) -> None:
        super().data_received(data)
        self._follow_request()

    def on_response_complete(self) -> None:
        super().on_response_complete()
        self._follow_request()

    def connection_lost(self, exc: Exception | None) -> None:
        self._disarm()
        super().connection_lost(exc)

    def _follow_request(self) -> None:
        """Armed while a request is awaited or being read (the client's side IDLE or sending
        its body), disarmed once it is read in full or the connection closes."""
        reading = self.conn.their_state in (h11.IDLE, h11.SEND_BODY)
        if reading and not self.transport.is_closing():
            if self._deadline is None:
                self._deadline = self.loop.call_later(self.read_timeout_s, self._expired)
        else:
            self._disarm()

    def _disarm(self) -> None:
        if self._deadline is not None:
            self._deadline.cancel()
            self._deadline = None

    def _expired(self) -> None:
        self._deadline = None
        if self.transport.is_closing():
            return
        started = self.conn.their_state is h11.SEND_BODY or bool(self.conn.trailing_data[0])
        if started and self.conn.our_state in (h11.IDLE, h11.SEND_RESPONSE):
            body = b"request not read in time"
            self.transport.write(
                b"HTTP/1.1 408 Request Timeout\r\ncontent-type: text/plain; charset=utf-8\r\n"
                b"content-length: %d\r\nconnection: close\r\n\r\n%s" % (len(body), body)
            )
        self.logger.log(
            logging.INFO if started else logging.DEBUG,  # an idle connection is no news
            "closing a connection: no complete request within %g s",
            self.read_timeout_s,
        )
        self.transport.close()


def with_read_timeout(read_timeout_s: float) -> type[ReadDeadlineProtocol]:
    """:class:`ReadDeadlineProtocol` with this deadline (uvicorn makes one per connection)."""
    return type("ReadDeadlineProtocol", (ReadDeadlineProtocol,), {"read_timeout_s": read_timeout_s})


class _Server(uvicorn.Server):
    """uvicorn's server, telling its parent when it listens."""

    def __init__(self, config: uvicorn.Config, farm_id: str) -> None:
        super().__init__(config)
        self.farm_id = farm_id

    async def startup(self, sockets=None) -> None:
        await super().startup(sockets)
        if self.started:
            url = f"http://{self.config.host}:{self.config.port}"
            emit("ready", url=url, farm_id=self.farm_id)


def serve(settings: TsoApiSettings) -> int:
    """Run the API until SIGINT/SIGTERM; the exit code."""
    app = create_app()
    app.dependency_overrides[get_settings] = lambda: settings
    config = uvicorn.Config(
        app,
        host=settings.api_host,
        port=settings.api_port,
        log_level=settings.log_level.lower(),
        access_log=settings.access_log,
        http=with_read_timeout(settings.request_read_timeout_s),
        timeout_keep_alive=settings.keep_alive_timeout_s,  # type: ignore[arg-type]
        timeout_graceful_shutdown=GRACEFUL_SHUTDOWN_S,
        log_config=None,  # our logging format (configure_logging), not uvicorn's
    )
    server = _Server(config, resolved_farm_id(settings))
    # uvicorn handles SIGINT/SIGTERM itself (graceful shutdown), then raises the signal again
    # under the handlers it found: these record it, so the process exits 0 instead of dying.
    received: list[str] = []

    def record(signum: int, _frame: object) -> None:
        received.append(signal.Signals(signum).name)

    previous = {signum: signal.signal(signum, record) for signum in (signal.SIGINT, signal.SIGTERM)}
    try:
        server.run()
    except (ConnectionError, ValueError) as error:
        logger.error("tso-api: %s", error)
        return 1
    except SystemExit as exit_:  # uvicorn exits 3 when the lifespan (the Zenoh session) fails
        logger.error("tso-api: could not start (uvicorn exit %s)", exit_.code)
        return 1
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    if received:
        logger.info("tso-api: stopped (%s)", ", ".join(received))
    return 0 if server.started else 1


def main(argv: Sequence[str] | None = None) -> int:
    settings = settings_from_args(
        TsoApiSettings, argv, prog="python -m windfarm_apc_services.tso_api"
    )
    settings.configure_logging("tso-api")
    zenoh.try_init_log_from_env()
    return serve(settings)


if __name__ == "__main__":
    sys.exit(main())
