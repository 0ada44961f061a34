"""The bus every service talks on: publish and receive validated messages, liveliness, over one
Zenoh session (its config: ``windfarm_apc.base.zenoh_config``; a service's life around it:
``windfarm_apc.base.runtime``).

The shape of a service node (``windfarm-apc bus demo`` in ``windfarm_apc.tools.bus_tools`` is one)::

    def run(settings, stop):                       # stop: threading.Event set by SIGINT/SIGTERM
        with Bus(settings.zenoh_config(), settings.farm_id) as bus:
            bus.declare_token(alive_plant_key(settings.farm_id))
            bus.subscribe(TurbineSamples)                    # every turbine's samples
            while not stop.is_set():
                message = bus.receive(timeout_s=0.05)        # decoded and validated, or None
                ...
                bus.publish(RotorWind(...))                  # key from the message itself

    sys.exit(run_service("plant", PlantSettings, run))

Design choices (zenoh-python 1.10.2):

- Receiving is pull-style on the service's own thread: each subscriber's callback only puts
  ``(type, key, payload bytes)`` on one queue, and ``Bus.receive`` takes from it with a timeout,
  so a loop wakes within its poll period to notice ``stop``. A blocking ``Handler.recv()`` is not
  used because a signal does not interrupt it (the handler runs only when a sample arrives).
- Callbacks run directly on Zenoh's receive thread (``indirect=False``): lower tail latency than
  one Python thread per sample, and a process whose callback subscriber was not undeclared
  exits instead of hanging (a known zenoh-python exit hang, docs/dependencies.md).
- ``Bus.close`` undeclares every subscriber, token and publisher, newest first, before closing
  the session (zenoh-python's exit hangs otherwise: docs/dependencies.md).
- Decoding (size limit, strict validation, farm/turbine checks) happens on the service thread
  through ``protocol.Decoder``; a bad payload is dropped, counted and logged, never raised.
- A recorder that only drains now and then (``Bus(..., pull=True)``) keeps its samples in
  Zenoh's own ring channels instead: no Python runs on Zenoh's receive threads for them, and
  those threads also route for a router in the same process (``run_networked``), so a
  recorder waiting for the GIL never holds the farm's messages.
- Zenoh keeps its default runtime. Running its link reader on the application thread
  (``ZENOH_RUNTIME="(rx: (handover: app), app: (worker_threads: 1))"``) cut the CPU of a round
  trip by 20 % (``windfarm_apc/tools/bench/bus.py`` measures both), but with one thread a Python
  callback waiting for the GIL holds every other sample and timer: the fault tests saw a
  controller hang at exit after a router restart, and handing the transmit runtime over too
  deadlocks a lockstep run. Not worth it.
- Congestion control per message class (``Message.CONGESTION``): the control loop's messages
  BLOCK (never dropped), what is only watched (``FarmState``, ``WindField``) DROPs, so that a
  frozen subscriber of it cannot hold the publisher's link, and the loop, at the router
  (``tests/test_congestion.py``). ``Bus(..., congestion_control=...)`` sets one for every key:
  the farm services in lockstep BLOCK everything (``runtime.run_farm_service``), their run being
  a record that must be complete.
- Publishers are not ``express``: Zenoh may put messages published back to back (a plant's
  readings of every turbine, a controller's demands) in one batch, one write and one wake-up
  for the router instead of several. A message is held back only while its link is busy
  (Zenoh's batching ``time_limit``); a lockstep run went 14 % faster.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from typing import Any, Literal, TypeVar

import zenoh

from windfarm_apc.base import protocol
from windfarm_apc.base.protocol import (
    Decoder,
    Message,
    validate_id,
)
from windfarm_apc.base.zenoh_config import open_session

__all__ = ["DEFAULT_POLL_S", "Bus", "LivenessTracker"]

logger = logging.getLogger(__name__)

DEFAULT_POLL_S = 0.05  # how often a waiting loop looks at its stop event
DEFAULT_QUEUE_CAPACITY = 100_000  # received samples waiting for the service thread
# Callbacks run on Zenoh's receive thread rather than one Python thread per sample (see above).
_CALLBACK_INDIRECT = False

# A message class's CONGESTION (protocol.Message) as Zenoh's congestion control.
_CONGESTION = {"block": zenoh.CongestionControl.BLOCK, "drop": zenoh.CongestionControl.DROP}

M = TypeVar("M", bound=Message)
Mode = Literal["client", "peer", "router"]


# ---------------------------------------------------------------------------- liveliness


class LivenessTracker:
    """The set of liveliness tokens alive under a key expression.

    Subscribes with history, so tokens declared before it are reported too; a PUT sample adds
    a key, a DELETE (token undeclared, or its session lost after the lease) removes it.

    ``alive()`` and ``turbine_ids()`` hand out one frozen set per change of the set, not a new
    one per call: a service asks on every message (the plant per command, the farm controller
    per status), and a copy of N keys per message made a tick cost O(N^2) (at 100 turbines
    the farm controller spent 29 % of its CPU here).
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
        self._frozen: frozenset[str] | None = None  # the set as of the last change
        self._ids: tuple[frozenset[str], frozenset[str]] | None = None  # (alive, their ids)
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
            self._frozen = None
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
            return self._frozen_now()

    def turbine_ids(self) -> frozenset[str]:
        """The turbine ids of the alive tokens that name a turbine."""
        alive = self.alive()
        cached = self._ids
        if cached is not None and cached[0] is alive:
            return cached[1]
        ids = (protocol.turbine_id_from_key(key) for key in alive)
        found = frozenset(i for i in ids if i is not None)
        self._ids = (alive, found)
        return found

    def wait_until(
        self,
        predicate: Callable[[frozenset[str]], bool],
        timeout_s: float,
        stop: threading.Event | None = None,
    ) -> bool:
        """Wait until ``predicate(alive keys)`` holds; False on timeout or when ``stop`` is set."""
        deadline = time.monotonic() + timeout_s
        with self._changed:
            while not predicate(self._frozen_now()):
                remaining = deadline - time.monotonic()
                if remaining <= 0 or (stop is not None and stop.is_set()):
                    return False
                self._changed.wait(min(remaining, DEFAULT_POLL_S))
            return True

    def _frozen_now(self) -> frozenset[str]:
        # the lock held
        if self._frozen is None:
            self._frozen = frozenset(self._alive)
        return self._frozen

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
        congestion_control: zenoh.CongestionControl | None = None,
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
        self._keys: dict[tuple[type, str | None], str] = {}  # (class, turbine) -> its key
        self._declared: list[Any] = []  # subscribers, tokens, trackers, publishers; newest last
        self.n_queue_overflows = 0  # samples dropped because the service thread fell behind
        self.n_published = 0

    # -- lifetime
    def open(self) -> Bus:
        if self._session is None:
            self._session = open_session(self._config)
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
            raise ValueError(
                f"message is for farm {message.farm_id!r}, this bus is {self.farm_id!r}"
            )
        if stamp:
            message = message.model_copy(update={"sent_wall_time_s": time.time()})
        # a message's key depends on its class and turbine only (the farm is the bus's): built
        # once each, not per message (3 us of id checks each time; a farm controller of 100
        # turbines publishes 101 messages a tick)
        which = (type(message), getattr(message, "turbine_id", None))
        key = self._keys.get(which)
        if key is None:
            key = self._keys[which] = protocol.key_of(message)
        self.publisher(key).put(protocol.encode(message))
        self.n_published += 1
        return message

    def publisher(self, key: str) -> zenoh.Publisher:
        """The declared publisher of ``key`` (declared on first use, undeclared on close), with
        the congestion control of the message class the key belongs to (``congestion_of``)."""
        publisher = self._publishers.get(key)
        if publisher is None:
            publisher = self.session.declare_publisher(
                key, congestion_control=self.congestion_of(key), express=self._express
            )
            self._publishers[key] = publisher
            self._declared.append(publisher)
        return publisher

    def congestion_of(self, key: str) -> zenoh.CongestionControl:
        """The congestion control a publisher of ``key`` gets: the bus's own if it was given
        one, else its message class's ``CONGESTION`` (BLOCK for a key of no message class)."""
        if self._congestion_control is not None:
            return self._congestion_control
        cls = next((c for c in protocol.MESSAGE_TYPES if protocol.parse_key(c, key)), None)
        return _CONGESTION[cls.CONGESTION if cls is not None else "block"]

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

    def _item(
        self, cls: type[Message], sample: zenoh.Sample
    ) -> tuple[type[Message], str, bytes | None, str]:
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
