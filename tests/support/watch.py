"""A bus watcher: one thread subscribed to a farm's messages, every one kept with the time it
arrived, and the waits the system tests and benchmarks use on them."""

from __future__ import annotations

import bisect
import threading
import time
from collections.abc import Callable, Iterable
from typing import Self

from windfarm_apc.base.bus import Bus
from windfarm_apc.base.protocol import (
    ClockTick,
    FarmState,
    SensorReading,
    SetpointCommand,
    TurbineDemand,
    TurbineSamples,
    TurbineStatus,
)
from windfarm_apc.base.zenoh_config import zenoh_config

WAKE_S = 0.2  # a wait looks again at least this often, whatever arrived


class BusWatcher:
    """Records what the farm publishes: ``received[cls]`` is a list of ``(arrival_s, message)``
    in arrival order; ``states``, ``statuses``, ``demands``, ``readings``, ``commands``,
    ``ticks`` and ``samples`` name the lists of the usual classes. Arrival times are
    ``clock()`` (``time.monotonic`` unless told, ``time.time`` to compare with the messages'
    ``sent_wall_time_s``). Read the lists under ``lock`` (the waits' predicates already are)."""

    def __init__(
        self,
        endpoint: str,
        farm_id: str,
        messages: Iterable[type] = (FarmState, TurbineDemand, TurbineStatus, SensorReading),
        *,
        clock: Callable[[], float] = time.monotonic,
        connect_timeout_ms: int = 10_000,
        **config,
    ) -> None:
        self.bus = Bus(
            zenoh_config("client", [endpoint], connect_timeout_ms=connect_timeout_ms, **config),
            farm_id,
        )
        self.classes = tuple(messages)
        self.clock = clock
        self.received: dict[type, list[tuple[float, object]]] = {cls: [] for cls in self.classes}
        # the first demand of each turbine per tick: {tick: {turbine_id: (arrival_s, demand)}}
        self.demands_by_tick: dict[int, dict[str, tuple[float, TurbineDemand]]] = {}
        self.readings_by_tick: dict[int, dict[str, SensorReading]] = {}
        self.lock = threading.Condition()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _list(self, cls: type) -> list:
        return self.received.get(cls, [])

    states = property(lambda self: self._list(FarmState))
    statuses = property(lambda self: self._list(TurbineStatus))
    demands = property(lambda self: self._list(TurbineDemand))
    readings = property(lambda self: self._list(SensorReading))
    commands = property(lambda self: self._list(SetpointCommand))
    ticks = property(lambda self: self._list(ClockTick))
    samples = property(lambda self: self._list(TurbineSamples))

    def __enter__(self) -> Self:
        self.bus.open()
        for cls in self.classes:
            self.bus.subscribe(cls)
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self.bus.close()

    def _run(self) -> None:
        while not self._stop.is_set():
            message = self.bus.receive(timeout_s=0.05)
            if message is None:
                continue
            now = self.clock()
            with self.lock:
                self.on_message(now, message)
                self.lock.notify_all()

    def on_message(self, arrival_s: float, message) -> None:
        """Keep ``message`` (called under the lock). A long run that needs only counts per tick
        overrides it and keeps those instead."""
        self.received[type(message)].append((arrival_s, message))
        if isinstance(message, TurbineDemand):
            self.demands_by_tick.setdefault(message.tick, {}).setdefault(
                message.turbine_id, (arrival_s, message)
            )
        elif isinstance(message, SensorReading):
            self.readings_by_tick.setdefault(message.tick, {})[message.turbine_id] = message
        elif isinstance(message, TurbineSamples):  # a turbine's readings of a flow step
            for reading in message.readings():
                self.readings_by_tick.setdefault(reading.tick, {})[reading.turbine_id] = reading

    # ------------------------------------------------------------------ waits

    def wait(
        self, predicate: Callable[[], object], timeout_s: float = 10.0, what: str = "condition"
    ):
        """The first value ``predicate()`` returns that is not None (called under the lock)."""
        deadline = time.monotonic() + timeout_s
        with self.lock:
            while True:
                found = predicate()
                if found is not None:
                    return found
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    last = self.states[-1][1] if self.states else None
                    raise AssertionError(
                        f"{what}: not seen within {timeout_s} s; last state {last}"
                    )
                self.lock.wait(min(remaining, WAKE_S))

    def since(self, cls: type, t0: float) -> list[tuple[float, object]]:
        """The ``(arrival_s, message)`` of ``cls`` that came at or after ``t0`` (under the lock)."""
        items = self._list(cls)
        return items[bisect.bisect_left(items, t0, key=lambda item: item[0]) :]

    def latest(self, timeout_s: float = 10.0) -> FarmState:
        return self.wait(lambda: self.states[-1][1] if self.states else None, timeout_s, "a state")

    def state_after(
        self,
        t0: float,
        predicate: Callable[[FarmState], bool],
        timeout_s: float = 10.0,
        what: str = "state",
    ) -> tuple[float, FarmState]:
        """``(arrival_s, state)`` of the first state that came at or after ``t0`` and matches."""
        return self.wait(
            lambda: next(((t, s) for t, s in self.since(FarmState, t0) if predicate(s)), None),
            timeout_s,
            what,
        )

    def wait_state(
        self, predicate: Callable[[FarmState], bool], timeout_s: float = 10.0, what: str = "state"
    ) -> FarmState:
        """The first state that arrives from now on and matches."""
        with self.lock:
            start = len(self.states)
        return self.wait(
            lambda: next((s for _, s in self.states[start:] if predicate(s)), None), timeout_s, what
        )

    def state_applying(self, command_id: str, timeout_s: float = 10.0) -> FarmState:
        """The first state that lists ``command_id`` among its applied commands."""
        return self.wait(
            lambda: next((s for _, s in self.states if command_id in s.applied_command_ids), None),
            timeout_s,
            f"a state applying {command_id}",
        )

    def command(self, command_id: str, timeout_s: float = 10.0) -> tuple[float, SetpointCommand]:
        """``(arrival_s, command)`` of the setpoint command ``command_id`` seen on the bus."""
        return self.wait(
            lambda: next(((t, c) for t, c in self.commands if c.command_id == command_id), None),
            timeout_s,
            f"command {command_id}",
        )

    def demands_at(
        self, tick: int, n_turbines: int, timeout_s: float = 10.0
    ) -> dict[str, tuple[float, TurbineDemand]]:
        """The first demand of each of ``n_turbines`` turbines for ``tick``."""
        return self.wait(
            lambda: (
                self.demands_by_tick.get(tick)
                if len(self.demands_by_tick.get(tick, {})) >= n_turbines
                else None
            ),
            timeout_s,
            f"the demands of tick {tick}",
        )

    def settled_after(
        self,
        t0: float,
        predicate: Callable[[FarmState], bool],
        hold_s: float,
        timeout_s: float = 30.0,
        what: str = "settled",
    ) -> tuple[float, FarmState]:
        """``(arrival_s, state)`` of the first state after ``t0`` from which ``predicate`` held
        for ``hold_s`` of farm time."""

        def settled():
            since = None
            for t, state in self.since(FarmState, t0):
                if not predicate(state):
                    since = None
                elif since is None:
                    since = (t, state)
                elif state.time_s - since[1].time_s >= hold_s:
                    return since
            return None

        return self.wait(settled, timeout_s, what)

    def states_between(self, t0: float, t1: float) -> list[FarmState]:
        with self.lock:
            return [s for t, s in self.since(FarmState, t0) if t <= t1]
