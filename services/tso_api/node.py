"""``python -m windfarm_apc_services.tso_api``: the TSO API under uvicorn.

Settings from flags over ``WINDFARM_APC_*`` environment variables (``--help`` lists them); the
token is best given as ``WINDFARM_APC_API_TOKEN`` (a flag shows in the process list). Prints one
JSON line ``{"event": "ready", "url": ...}`` once it listens; SIGINT/SIGTERM stop it (uvicorn's
graceful shutdown, open event streams end) with exit code 0.
"""

from __future__ import annotations

import logging
import signal
import sys
from collections.abc import Sequence

import uvicorn
import zenoh

from windfarm_apc.base.runtime import emit
from windfarm_apc.base.settings import settings_from_args
from windfarm_apc_services.tso_api.app import create_app
from windfarm_apc_services.tso_api.settings import (
    TsoApiSettings,
    get_settings,
    resolved_farm_id,
)

__all__ = ["main", "serve"]

logger = logging.getLogger(__name__)

GRACEFUL_SHUTDOWN_S = 3.0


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
