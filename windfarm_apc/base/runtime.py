"""What every farm service shares: its settings (:class:`FarmNodeSettings`), the scenario it
resolves from them, and the helpers of its loop (lockstep waits, the JSON event line, latency
summaries).

The lockstep protocol (the farm controller's tick and the flow's step are the barriers; the
simulator's tick contract, docs/architecture.md):

- plant (the farm's flow): waits until every agent and the farm controller is live (liveliness
  tokens), then sends each turbine its start (``RotorWind`` with its state at tick 0 and its
  first two flow steps of wind). At each flow step's boundary B it waits for every agent's
  ``TurbineSamples`` up to B, publishes the PCC meter's reading of B, and the winds of the flow
  step after next (``RotorWind``, one per turbine) and the plant's truth of its ticks. After the
  last boundary it waits for every agent's closing status and the farm controller's
  ``FarmState`` of the last tick, then exits 0.
- turbine agent: its process hosts its turbine. For each tick k: at a flow step's boundary it
  publishes its ``TurbineSamples``; it publishes ``TurbineStatus`` k (its turbine's power, its
  controller's saturation latch as step k-1 left it), waits for its ``TurbineDemand`` k, steps
  its controller, applies the commands and steps its turbine into k+1 on the flow's wind. The
  last tick's readout is answered with a closing status only.
- farm controller: waits until every agent is live, then for each tick k waits for every
  ``TurbineStatus`` k (and the meter's reading when one is due), steps and publishes the demands
  of tick k and ``FarmState`` k.

So within tick k: status k -> demand k -> commands k -> each turbine steps, the study's
one-sample loop of ``simulator.run_in_process``. A status describes the controller as its last
step left it, so the trace's controller columns of tick k (demand used, saturated, mode) come
from the statuses of tick k+1; the closing statuses give the last tick's.

Whoever waits longer than ``lockstep_timeout_s`` for a participant names it (turbine ids, "farm
controller", "plant") and exits 1. A waiting participant re-publishes its last outputs every
``RESEND_INTERVAL_S`` (consumers keep the first message of a tick and drop copies), so a message
lost while Zenoh declarations were still propagating at start-up cannot stall the run. Agents and
the farm controller exit 0 once they have done the last tick and the plant has left.
"""

from __future__ import annotations

import gc
import json
import logging
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal, TypeVar

import yaml
import zenoh
from pydantic import Field, ValidationError, field_validator, model_validator

from windfarm_apc.base import protocol
from windfarm_apc.base.bus import DEFAULT_POLL_S, Bus
from windfarm_apc.base.scenario import Scenario, load_scenario
from windfarm_apc.base.settings import FarmId, ServiceSettings, settings_from_args

logger = logging.getLogger(__name__)

CLOCKS = ("lockstep", "realtime")
DEFAULT_SCENARIO = "study-realtime"
DEFAULT_LOCKSTEP_TIMEOUT_S = 10.0
# A lockstep participant waiting longer than this re-publishes its last outputs (see above).
RESEND_INTERVAL_S = 0.5


# ---------------------------------------------------------------------------- settings


def apply_overrides(
    scenario: Scenario,
    *,
    duration_s: float | None = None,
    seed: int | None = None,
    dt_s: float | None = None,
) -> Scenario:
    """The scenario with command-line overrides applied (and validated again)."""
    scenario = scenario.with_overrides(duration_s=duration_s, seed=seed)
    if dt_s is not None and dt_s != scenario.plant.dt_s:
        data = scenario.model_dump()
        data["plant"]["dt_s"] = dt_s
        scenario = Scenario.model_validate(data)
    return scenario


class FarmNodeSettings(ServiceSettings):
    """Settings every farm service shares: the scenario, its overrides and the clock."""

    farm_id: FarmId | None = Field(
        None, description="farm id, the <farm> chunk of every key (default: the scenario's farm_id)"
    )
    scenario: str = Field(
        DEFAULT_SCENARIO,
        description="scenario name (a file of scenarios/) or path to a scenario YAML; every "
        "service of a farm must load the same one",
    )
    duration: float | None = Field(
        None,
        gt=0.0,
        allow_inf_nan=False,
        description="override the scenario's duration [s] (lockstep: the run's length)",
    )
    seed: int | None = Field(None, ge=0, description="override the scenario's turbulence seed")
    dt_s: float | None = Field(
        None,
        gt=0.0,
        allow_inf_nan=False,
        description="override the scenario's time step [s] (give every service the same)",
    )
    clock: Literal["lockstep", "realtime"] = Field(
        "realtime",
        description="lockstep: the plant is the clock and everyone waits for everyone; "
        "realtime: the plant steps every dt of wall time",
    )
    lockstep_timeout_s: float = Field(
        DEFAULT_LOCKSTEP_TIMEOUT_S,
        gt=0.0,
        allow_inf_nan=False,
        description="lockstep: fail, naming who did not answer, after waiting this long",
    )

    @field_validator("scenario")
    @classmethod
    def _scenario_loads(cls, value: str) -> str:
        load_scenario(value)  # ValueError naming the file and the problem
        return value

    @model_validator(mode="after")
    def _overrides_fit(self) -> FarmNodeSettings:
        try:
            node_scenario(self)
        except ValidationError as error:
            problems = "; ".join(
                f"{'.'.join(str(p) for p in item['loc']) or 'scenario'}: {item['msg']}"
                for item in error.errors(include_url=False)
            )
            raise ValueError(
                f"duration / seed / dt_s do not fit the scenario: {problems}"
            ) from None
        return self


def node_scenario(settings: FarmNodeSettings) -> Scenario:
    """The scenario a service runs: the file with the settings' overrides applied."""
    return apply_overrides(
        load_scenario(settings.scenario),
        duration_s=settings.duration,
        seed=settings.seed,
        dt_s=settings.dt_s,
    )


def node_farm_id(settings: FarmNodeSettings, scenario: Scenario) -> str:
    return settings.farm_id if settings.farm_id is not None else scenario.farm_id


def scenario_yaml(scenario: Scenario) -> str:
    """The scenario as a YAML file that ``load_scenario`` reads back to an equal scenario."""
    return yaml.safe_dump(scenario.model_dump(mode="json"), sort_keys=False)


# ---------------------------------------------------------------------------- loop helpers


class LockstepTimeout(RuntimeError):
    """A lockstep participant did not answer in time; ``missing`` names who."""

    def __init__(self, what: str, missing: Sequence[str], timeout_s: float) -> None:
        self.missing = list(missing)
        self.timeout_s = timeout_s
        super().__init__(
            f"lockstep: {what}: no answer within {timeout_s:g} s from {', '.join(self.missing)}"
        )


def participant_names(
    farm_id: str, turbine_ids: Iterable[str], *, farm_controller: bool = True, plant: bool = False
) -> dict[str, str]:
    """Liveliness key -> the name a timeout message uses ("turbine T2", "farm controller")."""
    names = {protocol.alive_turbine_key(farm_id, t): f"turbine {t}" for t in turbine_ids}
    if farm_controller:
        names[protocol.alive_farm_controller_key(farm_id)] = "farm controller"
    if plant:
        names[protocol.alive_plant_key(farm_id)] = "plant"
    return names


def wait_for_participants(
    tracker, names: Mapping[str, str], timeout_s: float, stop: threading.Event
) -> list[str]:
    """Wait until every key of ``names`` is alive; the names of those still missing."""
    tracker.wait_until(lambda alive: set(names) <= alive, timeout_s, stop)
    alive = tracker.alive()
    return [name for key, name in names.items() if key not in alive]


class LockstepWait:
    """The waits of a lockstep participant, one loop for all: receive and take messages until
    what it waits for is there, re-publishing its last outputs every ``RESEND_INTERVAL_S``
    (the module docstring says why), and fail naming who did not answer after the timeout.
    With ``plant_alive`` (the plant's liveliness), a plant that was seen and then left ends
    the wait at once: the run is over, nobody will answer."""

    def __init__(self, bus, stop: threading.Event, timeout_s: float, plant_alive=None) -> None:
        self.bus = bus
        self.stop = stop
        self.timeout_s = timeout_s
        self.plant_alive = plant_alive
        self._plant_seen = False

    def until(
        self,
        done: Callable[[], bool],
        take: Callable[[Any], None],
        *,
        what: str,
        missing: Callable[[], list[str]],
        resend: Callable[[], None] = lambda: None,
        tick: int | None = None,
        wait_s: float | None = None,
        check: Callable[[], None] | None = None,
    ) -> bool:
        """Wait until ``done()``: each message received goes to ``take``; ``check`` (if given)
        may raise after each; ``resend`` runs every ``RESEND_INTERVAL_S``. False if the
        service was asked to stop; LockstepTimeout (``what``, ``missing()``) after ``wait_s``
        (default: the timeout)."""
        wait_s = self.timeout_s if wait_s is None else wait_s
        now_s = time.monotonic()
        deadline_s, resend_s = now_s + wait_s, now_s + RESEND_INTERVAL_S
        while not done():
            message = self.bus.receive(timeout_s=DEFAULT_POLL_S)
            if self.stop.is_set():
                return False
            if message is not None:
                take(message)
            if done():
                break
            if check is not None:
                check()
            self._check_plant(tick)
            now_s = time.monotonic()
            if now_s > deadline_s:
                raise LockstepTimeout(what, missing(), wait_s)
            if now_s > resend_s:
                resend()
                resend_s = now_s + RESEND_INTERVAL_S
        return True

    def linger(self, take: Callable[[Any], None], resend: Callable[[], None]) -> None:
        """After the last tick: stay while the plant is there (at most twice the timeout),
        taking messages and re-sending the last outputs it may still wait for."""
        now_s = time.monotonic()
        deadline_s, resend_s = now_s + 2 * self.timeout_s, now_s + RESEND_INTERVAL_S
        while self.plant_alive.alive() and not self.stop.is_set() and time.monotonic() < deadline_s:
            message = self.bus.receive(timeout_s=DEFAULT_POLL_S)
            if message is not None:
                take(message)
            if time.monotonic() > resend_s:
                resend()
                resend_s = time.monotonic() + RESEND_INTERVAL_S

    def _check_plant(self, tick: int | None) -> None:
        if self.plant_alive is None:
            return
        plant_up = bool(self.plant_alive.alive())
        self._plant_seen = self._plant_seen or plant_up
        if self._plant_seen and not plant_up:
            raise LockstepTimeout(f"the plant left before tick {tick}", ["plant"], self.timeout_s)


def emit(event: str, **fields: Any) -> None:
    """One JSON line on stdout, for the process that started the service.

    One ``write`` of the whole line: services sharing a pipe (``up``) never interleave lines.
    """
    sys.stdout.write(json.dumps({"event": event, **fields}, default=str) + "\n")
    sys.stdout.flush()


def nearest_rank(sorted_values: Sequence[float], q: float) -> float:
    """The nearest-rank q-th percentile (0 < q <= 100) of values sorted ascending."""
    rank = max(1, math.ceil(q / 100.0 * len(sorted_values)))
    return sorted_values[rank - 1]


def latency_summary_ms(latencies_s: Iterable[float]) -> dict[str, float | int | None]:
    """p50, p99 (nearest rank) and max of latencies given in seconds, in milliseconds."""
    ordered = sorted(latencies_s)
    if not ordered:
        return {"count": 0, "p50": None, "p99": None, "max": None}
    return {
        "count": len(ordered),
        "p50": nearest_rank(ordered, 50) * 1e3,
        "p99": nearest_rank(ordered, 99) * 1e3,
        "max": ordered[-1] * 1e3,
    }


# ---------------------------------------------------------------------------- a farm service


@dataclass
class FarmServiceLoops:
    """What a farm service's start-up hands the runtime (:func:`run_farm_service`).

    ``token_key``: its liveliness key, declared once it has subscribed and declared its
    publishers (a peer that sees the token can talk to it). ``lockstep`` / ``realtime``: its
    loop for each clock, ``loop(stop) -> stats``. ``identity``: fields of each of its events
    (a turbine agent's ``turbine_id``); ``ready``: more fields of its ``ready`` event.
    ``progress``: fields saying how far it got, for the ``failed`` event and the stats of a
    run a lockstep timeout ended. ``summary``: its closing numbers, added to the stats.
    """

    token_key: str
    lockstep: Callable[[threading.Event], dict]
    realtime: Callable[[threading.Event], dict]
    identity: dict[str, Any] = field(default_factory=dict)
    ready: dict[str, Any] = field(default_factory=dict)
    progress: Callable[[], dict] = dict
    summary: Callable[[], dict] = dict


def farm_service_congestion(clock: str) -> zenoh.CongestionControl | None:
    """The congestion control a farm service's bus forces on every key, or None for each
    message class's own. In lockstep nothing is dropped: the run is a record that must equal
    the in-process one, and there is no deadline to protect from a slow subscriber of what is
    only watched."""
    return zenoh.CongestionControl.BLOCK if clock == "lockstep" else None


def run_farm_service(
    role: str,
    settings: FarmNodeSettings,
    stop: threading.Event,
    start: Callable[[Bus, Scenario, str], FarmServiceLoops],
) -> int:
    """The life of a farm service (plant, turbine agent, farm controller), the same for each:
    its scenario and bus; ``start(bus, scenario, farm_id)`` subscribes, builds the node and
    declares the publishers; then the liveliness token, the heap frozen, the ``ready`` event,
    the loop of its clock, and the ``finished`` event with its stats. A lockstep timeout ends
    the run with exit code 1 and a ``failed`` event naming who did not answer."""
    scenario = node_scenario(settings)
    farm_id = node_farm_id(settings, scenario)
    with Bus(
        settings.zenoh_config(), farm_id, congestion_control=farm_service_congestion(settings.clock)
    ) as bus:
        loops = start(bus, scenario, farm_id)
        bus.declare_token(loops.token_key)
        freeze_heap()  # start-up done: no full collection stalls the loop
        emit(
            "ready",
            role=role,
            farm_id=farm_id,
            clock=settings.clock,
            pid=os.getpid(),
            **loops.identity,
            **loops.ready,
        )
        loop = loops.lockstep if settings.clock == "lockstep" else loops.realtime
        code = 0
        try:
            stats = loop(stop)
        except LockstepTimeout as error:
            logger.error("%s", error)
            emit(
                "failed",
                reason=str(error),
                missing=error.missing,
                **loops.identity,
                **loops.progress(),
            )
            stats, code = loops.progress(), 1
        stats.update(
            clock=settings.clock,
            **loops.summary(),
            decoder=bus.decoder.counts(),
            queue_overflows=bus.n_queue_overflows,
        )
    logger.info(
        "%s finished: %s",
        role.replace("_", " "),
        {k: v for k, v in stats.items() if k != "decoder"},
    )
    emit("finished", **loops.identity, **stats)
    return code


# ---------------------------------------------------------------------------- heap


def freeze_heap() -> int:
    """Collect once, then move every object alive now out of the garbage collector's reach.

    Called by a real-time service when its start-up is done: the imported libraries (numpy,
    scipy, pydantic, zenoh) leave ~55,000 tracked objects, and a full collection over them took
    ~20 ms here, which at dt 0.02 s is a deadline miss for every turbine. Frozen objects are
    never scanned again (nor freed: they live as long as the process anyway). From then on a
    collection that takes longer than ``SLOW_COLLECTION_S`` is logged. Returns how many objects
    are frozen.
    """
    gc.collect()
    gc.freeze()
    if _log_slow_collection not in gc.callbacks:
        gc.callbacks.append(_log_slow_collection)
    return gc.get_freeze_count()


SLOW_COLLECTION_S = 0.005
_collection_started_s = 0.0


def _log_slow_collection(phase: str, info: dict) -> None:
    global _collection_started_s
    if phase == "start":
        _collection_started_s = time.perf_counter()
        return
    took_s = time.perf_counter() - _collection_started_s
    if took_s > SLOW_COLLECTION_S:
        logger.warning(
            "garbage collection of generation %d took %.1f ms (%d collected)",
            info.get("generation", -1),
            took_s * 1e3,
            info.get("collected", 0),
        )


# ---------------------------------------------------------------------------- shutdown


class ServiceRunner:
    """Turns SIGINT and SIGTERM into ``stop_event`` for the service loop to poll.

    A second signal raises KeyboardInterrupt, for a loop that does not poll. Handlers are
    installed on entering the ``with`` block (main thread only) and restored on leaving it.
    """

    def __init__(self, name: str, signals: Sequence[int] = (signal.SIGINT, signal.SIGTERM)) -> None:
        self.name = name
        self.signals = tuple(signals)
        self.stop_event = threading.Event()
        self.stop_reason: str | None = None
        self._previous: dict[int, Any] = {}

    def _handle(self, signum: int, _frame: object) -> None:
        if self.stop_event.is_set():
            raise KeyboardInterrupt(f"{self.name}: second {signal.Signals(signum).name}")
        self.stop(signal.Signals(signum).name)

    def stop(self, reason: str = "requested") -> None:
        if not self.stop_event.is_set():
            self.stop_reason = reason
            logger.info("%s: stopping (%s)", self.name, reason)
        self.stop_event.set()

    def __enter__(self) -> ServiceRunner:
        if threading.current_thread() is threading.main_thread():
            for signum in self.signals:
                self._previous[signum] = signal.signal(signum, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        for signum, previous in self._previous.items():
            signal.signal(signum, previous)
        self._previous.clear()


S = TypeVar("S", bound=ServiceSettings)


def run_service(
    name: str,
    settings_cls: type[S],
    body: Callable[[S, threading.Event], int | None],
    argv: Sequence[str] | None = None,
    *,
    prog: str | None = None,
    description: str | None = None,
) -> int:
    """The ``main`` of a service: settings from flags/env (exit 2 on a wrong value), logging,
    signal handling, then ``body(settings, stop_event)``. Returns the exit code: body's result,
    0 by default, 1 if the Zenoh session could not be opened or the body raised."""
    settings = settings_from_args(settings_cls, argv, prog=prog or name, description=description)
    settings.configure_logging(name)
    zenoh.try_init_log_from_env()  # Zenoh's own logs only when RUST_LOG is set
    with ServiceRunner(name) as runner:
        try:
            code = body(settings, runner.stop_event)
        except ConnectionError as error:
            logger.error("%s: %s", name, error)
            return 1
        except KeyboardInterrupt:
            logger.warning("%s: interrupted", name)
            return 130
        except Exception:
            logger.exception("%s: failed", name)
            return 1
    return int(code or 0)
