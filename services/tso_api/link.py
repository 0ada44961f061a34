"""The TSO API's only link to the farm: a Zenoh session that publishes TSO commands and keeps
the latest ``FarmState``.

One background thread drains the bus (pull-style ``Bus.receive``); request threads publish
commands (and the TSO's heartbeats) under a lock and may wait for the farm state that confirms
one (``wait_for_command``). The API sends no heartbeat of its own: the farm controller measures
the silence of the TSO, not whether this process is alive.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from dataclasses import dataclass

import zenoh

from windfarm_apc.base import protocol
from windfarm_apc.base.bus import Bus
from windfarm_apc.base.protocol import FarmState, Message

__all__ = ["FarmLink", "FarmSnapshot", "SOURCE_NAME"]

logger = logging.getLogger(__name__)

SOURCE_NAME = "tso-api"  # the ``source`` of what the API publishes


@dataclass(frozen=True)
class FarmSnapshot:
    """The latest farm state and when (monotonic clock of this process) it arrived."""

    state: FarmState
    received_monotonic_s: float

    def age_s(self) -> float:
        return time.monotonic() - self.received_monotonic_s


class FarmLink:
    """Publishes TSO commands to the farm and follows its ``FarmState`` (use as a context
    manager, or ``open``/``close``)."""

    def __init__(
        self,
        config: zenoh.Config,
        farm_id: str,
        *,
        poll_s: float = 0.02,
    ) -> None:
        self.farm_id = protocol.validate_id(farm_id, "farm_id")
        self._poll_s = poll_s
        self._bus = Bus(config, self.farm_id)
        self._publish_lock = threading.Lock()
        self._changed = threading.Condition()
        self._snapshot: FarmSnapshot | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.n_states = 0
        self.published: Counter[str] = Counter()  # by message type

    # -- lifetime
    def open(self) -> FarmLink:
        self._bus.open()
        self._bus.subscribe(FarmState)
        self._stop.clear()
        self._thread = threading.Thread(target=self._pump, name="farm-link", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
            self._thread = None
        self._bus.close()

    def __enter__(self) -> FarmLink:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def is_open(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    # -- the farm's state
    def snapshot(self) -> FarmSnapshot | None:
        with self._changed:
            return self._snapshot

    def farm_clock(self) -> tuple[int, float]:
        """The tick and farm time of the latest state (0, 0.0 before any)."""
        snapshot = self.snapshot()
        if snapshot is None:
            return 0, 0.0
        return snapshot.state.tick, snapshot.state.time_s

    def wait_for_command(self, command_id: str, timeout_s: float) -> FarmState | None:
        """The first farm state that lists ``command_id`` as applied, or None after the timeout."""
        deadline = time.monotonic() + timeout_s
        with self._changed:
            while True:
                if (
                    self._snapshot is not None
                    and command_id in self._snapshot.state.applied_command_ids
                ):
                    return self._snapshot.state
                remaining = deadline - time.monotonic()
                if remaining <= 0.0:
                    return None
                self._changed.wait(remaining)

    # -- publishing
    def publish(self, message: Message) -> Message:
        """Publish ``message`` (stamped with the wall time); returns it as sent."""
        with self._publish_lock:
            sent = self._bus.publish(message)
        self.published[type(message).__name__] += 1
        return sent

    def decoder_counts(self) -> dict[str, int]:
        return self._bus.decoder.counts()

    # -- the pump thread
    def _pump(self) -> None:
        while not self._stop.is_set():
            try:
                message = self._bus.receive(timeout_s=self._poll_s)
                if isinstance(message, FarmState):
                    with self._changed:
                        self._snapshot = FarmSnapshot(message, time.monotonic())
                        self.n_states += 1
                        self._changed.notify_all()
            except Exception:  # keep following the farm
                logger.exception("farm link: pump iteration failed")
                self._stop.wait(0.5)
