"""The bus's command-line tools, run as ``windfarm-apc router`` and ``windfarm-apc bus {demo,ping,alive}``.

- router: a Zenoh router in a Python process (tests, benchmarks, the compose router's stand-in);
- demo: an echo service answering demands with statuses (shutdown and hostile-payload tests);
- ping: the round-trip latency to a demo service through the router;
- alive: a container health check: is a service's liveliness token seen.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any, Literal

import zenoh
from pydantic import Field, model_validator

from windfarm_apc.base import protocol
from windfarm_apc.base.bus import DEFAULT_POLL_S, Bus
from windfarm_apc.base.protocol import TurbineDemand, TurbineStatus
from windfarm_apc.base.runtime import ServiceRunner, emit, nearest_rank, run_service
from windfarm_apc.base.settings import DEFAULT_LEASE_MS, ServiceSettings, TurbineId
from windfarm_apc.base.zenoh_config import run_router

logger = logging.getLogger(__name__)


class DemoSettings(ServiceSettings):
    """Echo service: answers each TurbineDemand of its turbine with a TurbineStatus."""

    turbine_id: TurbineId = Field("T1", description="turbine id this demo serves")


def run_demo(settings: DemoSettings, stop: threading.Event) -> int:
    """A minimal service: token, one subscription, a reply per message, clean shutdown."""
    farm_id, turbine_id = settings.farm_id, settings.turbine_id
    with Bus(settings.zenoh_config(), farm_id) as bus:
        bus.declare_token(protocol.alive_turbine_key(farm_id, turbine_id))
        bus.subscribe(TurbineDemand, protocol.TurbineDemand.key(farm_id, turbine_id))
        # a liveliness subscriber too, so the shutdown tests cover every kind of declaration
        bus.track_liveliness(protocol.alive_key_all(farm_id))
        emit("ready", turbine_id=turbine_id)
        while not stop.is_set():
            demand = bus.receive(timeout_s=DEFAULT_POLL_S)
            if demand is None:
                continue
            bus.publish(
                TurbineStatus(
                    farm_id=farm_id,
                    tick=demand.tick,
                    time_s=demand.time_s,
                    turbine_id=turbine_id,
                    p_gen_w=demand.p_dem_w,
                    saturated=False,
                    mode="echo",
                    p_dem_w=demand.p_dem_w,
                    pitch_deg=0.0,
                    rotor_speed_rad_s=0.0,
                    rotor_speed_reference_rad_s=0.0,
                )
            )
        counts = bus.decoder.counts()
    logger.info("demo %s stopped: %s", turbine_id, counts)
    emit("stopped", **counts)
    return 0


class PingSettings(ServiceSettings):
    """Round-trip latency through the router: demands to a demo service, its echoed statuses back."""

    turbine_id: TurbineId = Field("T1", description="turbine id of the demo service to ping")
    count: int = Field(1000, gt=0, description="round trips to measure")
    warmup: int = Field(50, ge=0, description="round trips before measuring")
    timeout_s: float = Field(2.0, gt=0.0, description="give up on one round trip after this")


def run_ping(settings: PingSettings, stop: threading.Event) -> int:
    farm_id, turbine_id = settings.farm_id, settings.turbine_id
    round_trips_s: list[float] = []
    with Bus(settings.zenoh_config(), farm_id) as bus:
        bus.subscribe(TurbineStatus, protocol.TurbineStatus.key(farm_id, turbine_id))
        tracker = bus.track_liveliness(protocol.alive_turbine_key(farm_id, turbine_id))
        if not tracker.wait_until(bool, settings.timeout_s * 5, stop):
            logger.error("no demo service alive for turbine %s", turbine_id)
            return 1
        for tick in range(settings.warmup + settings.count):
            if stop.is_set():
                return 1
            sent_s = time.perf_counter()
            bus.publish(
                TurbineDemand(
                    farm_id=farm_id, tick=tick, time_s=0.0, turbine_id=turbine_id, p_dem_w=1e6
                )
            )
            deadline = sent_s + settings.timeout_s
            while True:
                reply = bus.receive(timeout_s=max(0.0, deadline - time.perf_counter()))
                if reply is None:
                    logger.error("no reply to tick %d within %g s", tick, settings.timeout_s)
                    return 1
                if reply.tick == tick:
                    break
            if tick >= settings.warmup:
                round_trips_s.append(time.perf_counter() - sent_s)
    ordered = sorted(round_trips_s)
    emit(
        "latency",
        count=len(ordered),
        p50_ms=nearest_rank(ordered, 50) * 1e3,
        p99_ms=nearest_rank(ordered, 99) * 1e3,
        max_ms=ordered[-1] * 1e3,
    )
    return 0


class AliveSettings(ServiceSettings):
    """Health check: exit 0 if the named service's liveliness token is seen, else 1."""

    role: Literal["plant", "farm_controller", "turbine"] = Field(
        "plant", description="whose liveliness token to look for"
    )
    turbine_id: TurbineId | None = Field(None, description="turbine id (role turbine)")
    timeout_s: float = Field(2.0, gt=0.0, description="how long to wait for the token")

    @model_validator(mode="after")
    def _turbine_needs_id(self) -> AliveSettings:
        if self.role == "turbine" and self.turbine_id is None:
            raise ValueError("turbine_id is required for role turbine")
        return self


def run_alive(settings: AliveSettings, stop: threading.Event) -> int:
    farm_id = settings.farm_id
    if settings.role == "plant":
        key = protocol.alive_plant_key(farm_id)
    elif settings.role == "farm_controller":
        key = protocol.alive_farm_controller_key(farm_id)
    else:
        key = protocol.alive_turbine_key(farm_id, settings.turbine_id)
    with Bus(settings.zenoh_config(), farm_id) as bus:
        tracker = bus.track_liveliness(key)
        alive = tracker.wait_until(bool, settings.timeout_s, stop)
    print(f"{key}: {'alive' if alive else 'not alive'}", flush=True)
    return 0 if alive else 1


def router_main(argv: Sequence[str], prog: str = "windfarm-apc router") -> int:
    parser = argparse.ArgumentParser(
        prog=prog,
        description="Run a Zenoh router in this Python process until SIGINT/SIGTERM.",
    )
    parser.add_argument(
        "--listen", action="append", help="endpoint, e.g. tcp/127.0.0.1:7447 (repeatable)"
    )
    parser.add_argument("--config-file", help="Zenoh JSON5 config file for the router")
    parser.add_argument(
        "--lease-ms",
        type=int,
        default=DEFAULT_LEASE_MS,
        help="link lease the router announces (transport/link/tx/lease): its "
        f"clients notice it is gone after this long (default {DEFAULT_LEASE_MS})",
    )
    args = parser.parse_args(argv)
    listen = args.listen or ([] if args.config_file else ["tcp/127.0.0.1:7447"])
    logging.basicConfig(level=logging.INFO, format="%(asctime)s router %(levelname)s %(message)s")
    zenoh.try_init_log_from_env()
    with ServiceRunner("router") as runner:
        try:
            with run_router(listen or None, config_file=args.config_file, lease_ms=args.lease_ms):
                emit("ready", listen=listen, pid=os.getpid())
                runner.stop_event.wait()
        except (ConnectionError, ValueError) as error:
            print(f"router: error: {error}", file=sys.stderr)
            return 1
    return 0


_TOOLS: dict[str, tuple[type[ServiceSettings], Callable[[Any, threading.Event], int | None]]] = {
    "demo": (DemoSettings, run_demo),
    "ping": (PingSettings, run_ping),
    "alive": (AliveSettings, run_alive),
}


def main(argv: Sequence[str], prog: str = "windfarm-apc bus") -> int:
    """``windfarm-apc bus {demo,ping,alive} [--help]``."""
    args = list(argv)
    usage = f"usage: {prog} {{demo,ping,alive}} [--help]"
    if not args or args[0] in ("-h", "--help"):
        print(usage)
        print(
            "  demo    echo service: answers demands with statuses (shutdown and hostile-payload tests)"
        )
        print("  ping    measure the round-trip latency to a demo service through the router")
        print("  alive   health check: is a service's liveliness token seen")
        return 0 if args else 2
    tool, rest = args[0], args[1:]
    if tool not in _TOOLS:
        print(f"{usage}\nerror: unknown tool {tool!r}", file=sys.stderr)
        return 2
    settings_cls, body = _TOOLS[tool]
    return run_service(f"bus-{tool}", settings_cls, body, rest, prog=f"{prog} {tool}")
