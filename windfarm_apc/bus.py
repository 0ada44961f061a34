"""Zenoh plumbing shared by every service: config, session, publish/receive, liveliness, shutdown.

The shape every service node takes (see the demo service at the bottom)::

    def run(settings, stop):                       # stop: threading.Event set by SIGINT/SIGTERM
        with Bus(settings.zenoh_config(), settings.farm_id) as bus:
            bus.declare_token(alive_plant_key(settings.farm_id))
            bus.subscribe(ActuatorCommand)                   # every turbine's commands
            while not stop.is_set():
                message = bus.receive(timeout_s=0.05)        # decoded and validated, or None
                ...
                bus.publish(SensorReading(...))              # key from the message itself

    sys.exit(run_service("plant", PlantSettings, run))

Design choices (zenoh-python 1.10.2):

- Receiving is pull-style on the service's own thread: each subscriber's callback only puts
  ``(type, key, payload bytes)`` on one queue, and ``Bus.receive`` takes from it with a timeout,
  so a loop wakes within its poll period to notice ``stop``. A blocking ``Handler.recv()`` is not
  used because a signal does not interrupt it (the handler runs only when a sample arrives).
- Callbacks run directly on Zenoh's receive thread (``indirect=False``): lower tail latency than
  one Python thread per sample, and a process whose callback subscriber was not undeclared
  exits instead of hanging (zenoh-python issue 434 hangs with indirect callbacks).
- ``Bus.close`` undeclares every subscriber, token and publisher, newest first, before closing
  the session (issues 412/434/624 in reference.md section 7).
- Decoding (size limit, strict validation, farm/turbine checks) happens on the service thread
  through ``protocol.Decoder``; a bad payload is dropped, counted and logged, never raised.
- A recorder that only drains now and then (``Bus(..., pull=True)``) keeps its samples in
  Zenoh's own ring channels instead: no Python runs on Zenoh's receive threads for them, and
  those threads also route for a router in the same process (``run_networked``), so a
  recorder waiting for the GIL never holds the farm's messages.
- Zenoh keeps its default runtime. Running its link reader on the application thread
  (``ZENOH_RUNTIME="(rx: (handover: app), app: (worker_threads: 1))"``) cut the CPU of a round
  trip by 20 % (``benchmarks/bench_bus.py`` measures both), but with one thread a Python
  callback waiting for the GIL holds every other sample and timer: the fault tests saw a
  controller hang at exit after a router restart, and handing the transmit runtime over too
  deadlocks a lockstep run. Not worth it.
- Publishers are not ``express``: Zenoh may put messages published back to back (a plant's
  readings of every turbine, a controller's demands) in one batch, one write and one wake-up
  for the router instead of several. A message is held back only while its link is busy
  (Zenoh's batching ``time_limit``); a lockstep run went 14 % faster.
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import json
import logging
import math
import os
import queue
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, Literal, TypeVar

import zenoh
from pydantic import Field, model_validator

from windfarm_apc import protocol
from windfarm_apc.protocol import (
    Decoder,
    Message,
    TurbineDemand,
    TurbineStatus,
    validate_id,
)
from windfarm_apc.settings import DEFAULT_LEASE_MS, ServiceSettings, TurbineId, settings_from_args

__all__ = [
    "DEFAULT_POLL_S",
    "Bus",
    "LivenessTracker",
    "ServiceRunner",
    "free_tcp_port",
    "freeze_heap",
    "main",
    "parse_tcp_endpoint",
    "run_router",
    "run_service",
    "wait_for_endpoint",
    "zenoh_config",
]

logger = logging.getLogger(__name__)

DEFAULT_POLL_S = 0.05  # how often a waiting loop looks at its stop event
DEFAULT_QUEUE_CAPACITY = 100_000  # received samples waiting for the service thread
# Callbacks run on Zenoh's receive thread rather than one Python thread per sample (see above).
_CALLBACK_INDIRECT = False

M = TypeVar("M", bound=Message)
Mode = Literal["client", "peer", "router"]


# ---------------------------------------------------------------------------- config


def _insert(config: zenoh.Config, key: str, value: Any) -> None:
    try:
        config.insert_json5(key, json.dumps(value))
    except zenoh.ZError as error:
        raise ValueError(f"zenoh config {key} = {value!r} rejected: {error}") from None


def zenoh_config(
    mode: Mode | None = "client",
    connect: Sequence[str] | None = None,
    listen: Sequence[str] | None = None,
    *,
    config_file: str | Path | None = None,
    connect_timeout_ms: int | None = None,
    lease_ms: int | None = None,
    reconnect_ms: int | None = None,
    multicast_scouting: bool | None = False,
    extra_json5: Mapping[str, Any] | None = None,
) -> zenoh.Config:
    """One Zenoh config builder for every service, router and test.

    Starts from ``config_file`` (JSON5) if given, else Zenoh's defaults; then every argument
    that is not None overrides it. ``multicast_scouting=False`` (the default) keeps a session
    from finding routers and peers of other processes on the machine: it talks only to the
    endpoints it is given. ``extra_json5`` maps config paths to values (JSON-encoded here),
    e.g. ``{"transport/link/tx/keep_alive": 4}``. A bad value raises ValueError naming the key.

    ``lease_ms`` is the lease this session *announces* (``transport/link/tx/lease``): the other
    end of each link closes it after that long without a message or keep-alive (sent every
    lease / ``keep_alive`` = 4), and a router then drops the session's liveliness tokens. So
    the router's lease bounds how fast its clients notice it is gone, and each client's lease
    how fast the router (and everyone through it) notices that client is gone. A closed TCP
    connection (a killed process) is noticed at once, whatever the lease.

    ``reconnect_ms``: a client that loses its router keeps its session and every declaration
    and retries (``connect/retry``) from every ``reconnect_ms``, doubling up to four times that;
    on reconnection its subscribers and tokens are declared again by Zenoh itself.
    """
    if config_file is not None:
        path = Path(config_file)
        if not path.is_file():
            raise ValueError(f"config_file {str(path)!r} does not exist")
        try:
            config = zenoh.Config.from_file(str(path))
        except zenoh.ZError as error:
            raise ValueError(f"config_file {str(path)!r} is not a valid Zenoh config: {error}") from None
    else:
        config = zenoh.Config()
    if mode is not None:
        if mode not in ("client", "peer", "router"):
            raise ValueError(f"mode must be 'client', 'peer' or 'router', got {mode!r}")
        _insert(config, "mode", mode)
    if connect is not None:
        _insert(config, "connect/endpoints", [str(e) for e in connect])
    if listen is not None:
        _insert(config, "listen/endpoints", [str(e) for e in listen])
    if connect_timeout_ms is not None:
        if not (isinstance(connect_timeout_ms, int) and connect_timeout_ms >= -1):
            raise ValueError(f"connect_timeout_ms must be an int >= -1, got {connect_timeout_ms!r}")
        _insert(config, "connect/timeout_ms", connect_timeout_ms)
    if lease_ms is not None:
        if not (isinstance(lease_ms, int) and lease_ms >= 100):
            raise ValueError(f"lease_ms must be an int >= 100, got {lease_ms!r}")
        _insert(config, "transport/link/tx/lease", lease_ms)
    if reconnect_ms is not None:
        if not (isinstance(reconnect_ms, int) and reconnect_ms >= 10):
            raise ValueError(f"reconnect_ms must be an int >= 10, got {reconnect_ms!r}")
        _insert(config, "connect/retry", {"period_init_ms": reconnect_ms,
                                          "period_max_ms": 4 * reconnect_ms,
                                          "period_increase_factor": 2.0})
    if multicast_scouting is not None:
        _insert(config, "scouting/multicast/enabled", bool(multicast_scouting))
    for key, value in (extra_json5 or {}).items():
        _insert(config, key, value)
    return config


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """A TCP port nobody listens on right now (the OS picks it; tiny race until it is used)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        return int(sock.getsockname()[1])


def parse_tcp_endpoint(endpoint: str) -> tuple[str, int]:
    """``"tcp/127.0.0.1:7447"`` -> ``("127.0.0.1", 7447)``; ValueError for anything else."""
    protocol_name, _, address = str(endpoint).partition("/")
    address = address.split("?", 1)[0].split("#", 1)[0]
    host, _, port = address.rpartition(":")
    if protocol_name != "tcp" or not host or not port.isdigit():
        raise ValueError(f"endpoint must look like 'tcp/<host>:<port>', got {endpoint!r}")
    return host.strip("[]"), int(port)


def wait_for_endpoint(endpoint: str, timeout_s: float = 10.0) -> None:
    """Block until something accepts TCP connections on ``endpoint``; TimeoutError if not."""
    host, port = parse_tcp_endpoint(endpoint)
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with socket.create_connection((host, port), timeout=0.2):
                return
        except OSError:
            if time.monotonic() >= deadline:
                raise TimeoutError(f"nothing listens on {endpoint} after {timeout_s:g} s") from None
            time.sleep(0.02)


def _open(config: zenoh.Config) -> zenoh.Session:
    try:
        return zenoh.open(config)
    except zenoh.ZError as error:
        raise ConnectionError(f"cannot open a Zenoh session: {error}") from None


@contextlib.contextmanager
def run_router(
    listen: str | Sequence[str] | None,
    *,
    config_file: str | Path | None = None,
    lease_ms: int | None = None,
    extra_json5: Mapping[str, Any] | None = None,
) -> Iterator[zenoh.Session]:
    """A Zenoh router inside this process (``"mode": "router"``), listening on ``listen``
    (None: the config file's endpoints).

    Services and tests connect to it as clients; leaving the block closes it.
    """
    endpoints = [listen] if isinstance(listen, str) else (None if listen is None else list(listen))
    config = zenoh_config(
        "router",
        listen=endpoints,
        config_file=config_file,
        lease_ms=lease_ms,
        extra_json5=extra_json5,
    )
    session = _open(config)
    try:
        yield session
    finally:
        session.close()


# ---------------------------------------------------------------------------- liveliness


class LivenessTracker:
    """The set of liveliness tokens alive under a key expression.

    Subscribes with history, so tokens declared before it are reported too; a PUT sample adds
    a key, a DELETE (token undeclared, or its session lost after the lease) removes it.
    """

    def __init__(
        self,
        session: zenoh.Session,
        key_expr: str,
        *,
        on_change: Callable[[str, bool], Any] | None = None,
    ) -> None:
        self.key_expr = str(key_expr)
        self._on_change = on_change
        self._alive: set[str] = set()
        self._changed = threading.Condition()
        self.n_events = 0
        self._subscriber = session.liveliness().declare_subscriber(
            self.key_expr,
            zenoh.handlers.Callback(self._on_sample, indirect=_CALLBACK_INDIRECT),
            history=True,
        )

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        alive = sample.kind == zenoh.SampleKind.PUT
        with self._changed:
            if alive:
                self._alive.add(key)
            else:
                self._alive.discard(key)
            self.n_events += 1
            self._changed.notify_all()
        if self._on_change is not None:
            try:
                self._on_change(key, alive)
            except Exception:  # a callback must not break Zenoh's receive thread
                logger.exception("liveliness on_change callback failed for %s", key)

    def alive(self) -> frozenset[str]:
        """The keys of the tokens alive now."""
        with self._changed:
            return frozenset(self._alive)

    def turbine_ids(self) -> frozenset[str]:
        """The turbine ids of the alive tokens that name a turbine."""
        ids = (protocol.turbine_id_from_key(key) for key in self.alive())
        return frozenset(i for i in ids if i is not None)

    def wait_until(
        self,
        predicate: Callable[[frozenset[str]], bool],
        timeout_s: float,
        stop: threading.Event | None = None,
    ) -> bool:
        """Wait until ``predicate(alive keys)`` holds; False on timeout or when ``stop`` is set."""
        deadline = time.monotonic() + timeout_s
        with self._changed:
            while not predicate(frozenset(self._alive)):
                remaining = deadline - time.monotonic()
                if remaining <= 0 or (stop is not None and stop.is_set()):
                    return False
                self._changed.wait(min(remaining, DEFAULT_POLL_S))
            return True

    def undeclare(self) -> None:
        if self._subscriber is not None:
            self._subscriber.undeclare()
            self._subscriber = None

    def __enter__(self) -> LivenessTracker:
        return self

    def __exit__(self, *exc: object) -> None:
        self.undeclare()


# ---------------------------------------------------------------------------- the bus


class Bus:
    """One service's Zenoh session and everything it declared on it.

    ``publish`` sends a message on its own key (stamping ``sent_wall_time_s``); ``subscribe``
    routes a message type's samples to one queue that ``receive`` drains on the caller's thread,
    decoded and validated by ``decoder``. Leaving the ``with`` block (or ``close``) undeclares
    everything, newest first, then closes the session.

    ``pull=True`` (recorders): each subscription keeps up to ``queue_capacity`` samples in a
    Zenoh ring channel (the oldest dropped beyond that, counted by nobody: size it for the run)
    and ``receive_all`` drains them, ordered by tick; ``receive`` polls every ``DEFAULT_POLL_S``.
    """

    def __init__(
        self,
        config: zenoh.Config,
        farm_id: str,
        *,
        decoder: Decoder | None = None,
        queue_capacity: int = DEFAULT_QUEUE_CAPACITY,
        congestion_control: zenoh.CongestionControl = zenoh.CongestionControl.BLOCK,
        express: bool = False,
        pull: bool = False,
    ) -> None:
        self.farm_id = validate_id(farm_id, "farm_id")
        self.decoder = decoder if decoder is not None else Decoder(self.farm_id)
        if self.decoder.farm_id != self.farm_id:
            raise ValueError(f"decoder is for farm {self.decoder.farm_id!r}, not {self.farm_id!r}")
        if not (isinstance(queue_capacity, int) and queue_capacity > 0):
            raise ValueError(f"queue_capacity must be a positive int, got {queue_capacity!r}")
        self._config = config
        self._queue: queue.Queue[tuple[type[Message], str, bytes | None, str]] = queue.Queue(
            queue_capacity
        )
        self._congestion_control = congestion_control
        self._express = express
        self.pull = bool(pull)
        self._pending: list[Message] = []  # pull mode: drained, not yet handed out by receive
        self._queue_capacity = queue_capacity
        self._channels: list[tuple[type[Message], zenoh.Subscriber]] = []  # pull mode, oldest first
        self._session: zenoh.Session | None = None
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._declared: list[Any] = []  # subscribers, tokens, trackers, publishers; newest last
        self.n_queue_overflows = 0  # samples dropped because the service thread fell behind
        self.n_published = 0

    # -- lifetime
    def open(self) -> Bus:
        if self._session is None:
            self._session = _open(self._config)
        return self

    def close(self) -> None:
        """Undeclare everything (newest first), then close the session. Safe to call twice."""
        session, self._session = self._session, None
        if session is None:
            return
        declared, self._declared = self._declared, []
        self._publishers.clear()
        self._channels.clear()
        for entity in reversed(declared):
            try:
                entity.undeclare()
            except Exception:  # keep undeclaring the rest; the session close cleans up
                logger.exception("undeclaring %r failed", entity)
        session.close()

    def __enter__(self) -> Bus:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def session(self) -> zenoh.Session:
        if self._session is None:
            raise RuntimeError("the bus is not open (use it as a context manager)")
        return self._session

    # -- sending
    def publish(self, message: Message, *, stamp: bool = True) -> Message:
        """Publish ``message`` on its key; returns it as sent (with ``sent_wall_time_s`` set)."""
        if message.farm_id != self.farm_id:
            raise ValueError(f"message is for farm {message.farm_id!r}, this bus is {self.farm_id!r}")
        if stamp:
            message = message.model_copy(update={"sent_wall_time_s": time.time()})
        self.publisher(protocol.key_of(message)).put(protocol.encode(message))
        self.n_published += 1
        return message

    def publisher(self, key: str) -> zenoh.Publisher:
        """The declared publisher of ``key`` (declared on first use, undeclared on close)."""
        publisher = self._publishers.get(key)
        if publisher is None:
            publisher = self.session.declare_publisher(
                key, congestion_control=self._congestion_control, express=self._express
            )
            self._publishers[key] = publisher
            self._declared.append(publisher)
        return publisher

    def declare_publishers(self, *keys: str) -> None:
        """Declare the publishers of ``keys`` now rather than on first use, so that the first
        message of a real-time loop does not wait for its declaration."""
        for key in keys:
            self.publisher(key)

    def put_raw(self, key: str, payload: bytes) -> None:
        """Publish raw bytes (tests and tools: hostile payloads, foreign publishers)."""
        self.publisher(key).put(payload)

    # -- receiving
    def subscribe(self, cls: type[Message], key_expr: str | None = None) -> str:
        """Route samples of ``cls`` on ``key_expr`` (default: every one in the farm) to
        ``receive``. Returns the key expression subscribed."""
        key_expr = key_expr or protocol.subscription_key(cls, self.farm_id)
        if self.pull:
            subscriber = self.session.declare_subscriber(
                key_expr, zenoh.handlers.RingChannel(self._queue_capacity)
            )
            self._declared.append(subscriber)
            self._channels.append((cls, subscriber))
            return key_expr

        def on_sample(sample: zenoh.Sample) -> None:  # Zenoh's thread: enqueue only
            try:
                self._queue.put_nowait(self._item(cls, sample))
            except queue.Full:
                self.n_queue_overflows += 1

        subscriber = self.session.declare_subscriber(
            key_expr, zenoh.handlers.Callback(on_sample, indirect=_CALLBACK_INDIRECT)
        )
        self._declared.append(subscriber)
        return key_expr

    def receive(self, timeout_s: float | None = DEFAULT_POLL_S) -> Message | None:
        """The next valid message received, waiting at most ``timeout_s`` (None: no wait).

        Invalid payloads met on the way are dropped and counted by ``decoder``.
        """
        if self.pull:
            return self._receive_polling(timeout_s)
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while True:
            try:
                if deadline is None:
                    item = self._queue.get_nowait()
                else:
                    item = self._queue.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                return None
            message = self._decode(item)
            if message is not None:
                return message

    def receive_all(self, max_messages: int | None = None) -> list[Message]:
        """Every valid message already received (no waiting), oldest first (pull mode: by tick)."""
        if self.pull:
            self._pending.extend(self._drain_channels())
            take = len(self._pending) if max_messages is None else max_messages
            messages, self._pending = self._pending[:take], self._pending[take:]
            return messages
        messages: list[Message] = []
        while max_messages is None or len(messages) < max_messages:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                break
            message = self._decode(item)
            if message is not None:
                messages.append(message)
        return messages

    def _drain_channels(self) -> list[Message]:
        # Newest subscription first: what a later stage published (a farm state) is taken before
        # what came before it (its sensors), so a drain never holds a tick's end without its start.
        drained: list[tuple[int, int, Message]] = []
        for order in reversed(range(len(self._channels))):
            cls, subscriber = self._channels[order]
            while (sample := subscriber.try_recv()) is not None:
                message = self._decode(self._item(cls, sample))
                if message is not None:
                    drained.append((message.tick, order, message))
        drained.sort(key=lambda entry: entry[:2])  # by tick, then subscription order; stable
        return [message for _, _, message in drained]

    def _receive_polling(self, timeout_s: float | None) -> Message | None:
        deadline = time.monotonic() + (timeout_s or 0.0)
        while not self._pending:
            self._pending.extend(self._drain_channels())
            remaining = deadline - time.monotonic()
            if self._pending or remaining <= 0:
                break
            time.sleep(min(remaining, DEFAULT_POLL_S))
        return self._pending.pop(0) if self._pending else None

    def _item(self, cls: type[Message], sample: zenoh.Sample) -> tuple[type[Message], str, bytes | None, str]:
        """What a subscription hands the service thread for one sample (decoded by ``_decode``)."""
        key = str(sample.key_expr)
        if sample.kind != zenoh.SampleKind.PUT:
            return (cls, key, None, "delete")
        if len(sample.payload) > self.decoder.max_payload_bytes:  # do not copy a huge payload
            return (cls, key, None, f"too_large:{len(sample.payload)}")
        return (cls, key, sample.payload.to_bytes(), "")

    def _decode(self, item: tuple[type[Message], str, bytes | None, str]) -> Message | None:
        cls, key, payload, problem = item
        if problem == "delete":
            return self.decoder.reject("delete", key)
        if problem.startswith("too_large"):
            size = problem.partition(":")[2]
            return self.decoder.reject(
                "too_large", key, f"{size} bytes > {self.decoder.max_payload_bytes} bytes"
            )
        return self.decoder.decode(cls, key, payload)

    # -- liveliness
    def declare_token(self, key: str) -> zenoh.LivelinessToken:
        """Declare a liveliness token, alive until the bus closes (or the process dies)."""
        token = self.session.liveliness().declare_token(key)
        self._declared.append(token)
        return token

    def track_liveliness(
        self, key_expr: str, *, on_change: Callable[[str, bool], Any] | None = None
    ) -> LivenessTracker:
        """A :class:`LivenessTracker` on this session, undeclared when the bus closes."""
        tracker = LivenessTracker(self.session, key_expr, on_change=on_change)
        self._declared.append(tracker)
        return tracker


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
        logger.warning("garbage collection of generation %d took %.1f ms (%d collected)",
                       info.get("generation", -1), took_s * 1e3, info.get("collected", 0))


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


# ---------------------------------------------------------------------------- tools (CLI)


class DemoSettings(ServiceSettings):
    """Echo service: answers each TurbineDemand of its turbine with a TurbineStatus."""

    turbine_id: TurbineId = Field("T1", description="turbine id this demo serves")


def _emit(event: str, **fields: Any) -> None:
    """One JSON line on stdout, for the process that started us."""
    print(json.dumps({"event": event, **fields}), flush=True)


def run_demo(settings: DemoSettings, stop: threading.Event) -> int:
    """A minimal service: token, one subscription, a reply per message, clean shutdown."""
    farm_id, turbine_id = settings.farm_id, settings.turbine_id
    with Bus(settings.zenoh_config(), farm_id) as bus:
        bus.declare_token(protocol.alive_turbine_key(farm_id, turbine_id))
        bus.subscribe(TurbineDemand, protocol.demand_key(farm_id, turbine_id))
        # a liveliness subscriber too, so the shutdown tests cover every kind of declaration
        bus.track_liveliness(protocol.alive_key_all(farm_id))
        _emit("ready", turbine_id=turbine_id)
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
    _emit("stopped", **counts)
    return 0


class PingSettings(ServiceSettings):
    """Round-trip latency through the router: demands to a demo service, its echoed statuses back."""

    turbine_id: TurbineId = Field("T1", description="turbine id of the demo service to ping")
    count: int = Field(1000, gt=0, description="round trips to measure")
    warmup: int = Field(50, ge=0, description="round trips before measuring")
    timeout_s: float = Field(2.0, gt=0.0, description="give up on one round trip after this")


def _percentile(sorted_values: Sequence[float], q: float) -> float:
    """Nearest-rank percentile of already sorted values."""
    rank = max(1, math.ceil(q / 100.0 * len(sorted_values)))
    return sorted_values[rank - 1]


def run_ping(settings: PingSettings, stop: threading.Event) -> int:
    farm_id, turbine_id = settings.farm_id, settings.turbine_id
    round_trips_s: list[float] = []
    with Bus(settings.zenoh_config(), farm_id) as bus:
        bus.subscribe(TurbineStatus, protocol.status_key(farm_id, turbine_id))
        tracker = bus.track_liveliness(protocol.alive_turbine_key(farm_id, turbine_id))
        if not tracker.wait_until(bool, settings.timeout_s * 5, stop):
            logger.error("no demo service alive for turbine %s", turbine_id)
            return 1
        for tick in range(settings.warmup + settings.count):
            if stop.is_set():
                return 1
            sent_s = time.perf_counter()
            bus.publish(TurbineDemand(farm_id=farm_id, tick=tick, time_s=0.0, turbine_id=turbine_id, p_dem_w=1e6))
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
    _emit(
        "latency",
        count=len(ordered),
        p50_ms=_percentile(ordered, 50) * 1e3,
        p99_ms=_percentile(ordered, 99) * 1e3,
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


def _router_main(argv: Sequence[str]) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m windfarm_apc.bus router",
        description="Run a Zenoh router in this Python process until SIGINT/SIGTERM.",
    )
    parser.add_argument("--listen", action="append", help="endpoint, e.g. tcp/127.0.0.1:7447 (repeatable)")
    parser.add_argument("--config-file", help="Zenoh JSON5 config file for the router")
    parser.add_argument("--lease-ms", type=int, default=DEFAULT_LEASE_MS,
                        help="link lease the router announces (transport/link/tx/lease): its "
                        f"clients notice it is gone after this long (default {DEFAULT_LEASE_MS})")
    args = parser.parse_args(argv)
    listen = args.listen or ([] if args.config_file else ["tcp/127.0.0.1:7447"])
    logging.basicConfig(level=logging.INFO, format="%(asctime)s router %(levelname)s %(message)s")
    zenoh.try_init_log_from_env()
    with ServiceRunner("router") as runner:
        try:
            with run_router(listen or None, config_file=args.config_file, lease_ms=args.lease_ms):
                _emit("ready", listen=listen, pid=os.getpid())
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


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m windfarm_apc.bus {router,demo,ping,alive} [--help]``."""
    args = list(sys.argv[1:] if argv is None else argv)
    usage = "usage: python -m windfarm_apc.bus {router,demo,ping,alive} [--help]"
    if not args or args[0] in ("-h", "--help"):
        print(usage)
        print("  router  run a Zenoh router in a Python process")
        print("  demo    echo service: answers demands with statuses (shutdown and hostile-payload tests)")
        print("  ping    measure the round-trip latency to a demo service through the router")
        print("  alive   health check: is a service's liveliness token seen")
        return 0 if args else 2
    tool, rest = args[0], args[1:]
    if tool == "router":
        return _router_main(rest)
    if tool not in _TOOLS:
        print(f"{usage}\nerror: unknown tool {tool!r}", file=sys.stderr)
        return 2
    settings_cls, body = _TOOLS[tool]
    return run_service(f"bus-{tool}", settings_cls, body, rest, prog=f"python -m windfarm_apc.bus {tool}")


if __name__ == "__main__":
    sys.exit(main())
