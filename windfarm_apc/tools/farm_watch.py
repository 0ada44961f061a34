"""What ``up``'s status line shows, read from the bus.

:class:`FarmWatch` is one more subscriber on the farm's router, in pull mode
(``Bus(..., pull=True)``): the samples wait in Zenoh's ring channel, no Python runs on Zenoh's
threads (those also route for the router embedded in ``up``), and ``up`` drains them once a
second. A ring keeps the newest samples only, so a lagging reader loses old ones, never slows
the farm. It reads the farm controller's ``FarmState`` alone, one message a tick whatever the
farm's size: farm time, reference, farm power, saturated turbines, and in real time the
agents' deadline misses (the sum of the counts in their statuses) and the loop latency of the
tick (each turbine's status k sent -> the farm controller's demand k sent: the median and the
largest over the turbines), which :class:`LoopLatencyWindow` summarises over the last 5 s.

The agents also log a tick whose demand missed its deadline (a warning, their first
``MISSED_TICKS_REPORTED``): :func:`deadline_misses_in` reads one such line, so that ``up``
keeps them off the terminal (the status line counts them).
"""

from __future__ import annotations

import math
import re
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

__all__ = ["FarmStatus", "FarmWatch", "LoopLatencyWindow", "deadline_misses_in"]

LATENCY_WINDOW_S = 5.0  # the status line's p50/p99 are over the ticks of the last 5 s
RING_SPAN_S = 3.0  # the ring holds about this long of real-time farm states (drained every second)
_MISSED = re.compile(r"^tick \d+: deadline missed by (.+?) \(")


def deadline_misses_in(message: str) -> int:
    """The turbines named by one of the agents' deadline-miss warnings (0 for another line)."""
    match = _MISSED.match(message)
    return len(match.group(1).split(", ")) if match else 0


def _nearest_rank(ordered: Sequence[float], q: float) -> float:
    return ordered[max(1, math.ceil(q / 100.0 * len(ordered))) - 1]


class LoopLatencyWindow:
    """The loop latency of the last ``window_s`` of ticks, from their farm states.

    Each farm state gives its tick's median and largest latency over the turbines; the window's
    p50 is the median of the ticks' medians, its p99 the 99th percentile (nearest rank) of the
    ticks' largest: at least the p99 over every turbine and tick, so a slow turbine shows."""

    def __init__(self, window_s: float = LATENCY_WINDOW_S) -> None:
        self.window_s = float(window_s)
        self._ticks: deque[tuple[float, float, float]] = deque()  # (time [s], p50, max [ms])

    def add(self, time_s: float, p50_ms: float, max_ms: float) -> None:
        """One tick's latency (its farm time; a time that goes back, a restarted plant, starts
        the window again)."""
        if self._ticks and time_s < self._ticks[-1][0]:
            self._ticks.clear()
        self._ticks.append((time_s, max(0.0, p50_ms), max(0.0, max_ms)))  # clocks a hair apart
        while self._ticks[0][0] < time_s - self.window_s:
            self._ticks.popleft()

    def summary_ms(self) -> tuple[float, float] | None:
        """(p50, p99) in ms over the window; None if no tick had a latency."""
        if not self._ticks:
            return None
        medians = sorted(p50 for _, p50, _ in self._ticks)
        largest = sorted(m for _, _, m in self._ticks)
        return _nearest_rank(medians, 50), _nearest_rank(largest, 99)


@dataclass(frozen=True)
class FarmStatus:
    """The numbers of one status line (None: not known yet, or not in a lockstep run)."""

    time_s: float | None = None
    reference_mw: float | None = None
    power_mw: float | None = None
    n_saturated: int | None = None
    n_turbines: int | None = None
    deadline_misses: int | None = None
    latency_ms: tuple[float, float] | None = None  # p50, p99


class FarmWatch:
    """A pull-mode subscriber of the farm's state."""

    def __init__(
        self,
        endpoint: str,
        farm_id: str,
        turbine_ids: Sequence[str],
        *,
        dt_s: float,
        realtime: bool,
        extra_json5: dict | None = None,
    ) -> None:
        """``extra_json5``: the session's TLS (``zenoh_config``) on a secured farm."""
        if not dt_s > 0.0:
            raise ValueError(f"dt_s must be > 0, got {dt_s}")
        self.endpoint = endpoint
        self.extra_json5 = extra_json5
        self.farm_id = farm_id
        self.turbine_ids = list(turbine_ids)
        self.realtime = realtime
        self.capacity = int(min(4096, max(64, math.ceil(RING_SPAN_S / dt_s))))
        self.latency = LoopLatencyWindow()
        self.state = None  # the newest FarmState
        self._bus = None

    def __enter__(self) -> FarmWatch:
        from windfarm_apc.base.bus import Bus
        from windfarm_apc.base.protocol import FarmState
        from windfarm_apc.base.zenoh_config import zenoh_config

        config = zenoh_config(
            "client",
            connect=[self.endpoint],
            connect_timeout_ms=10_000,
            extra_json5=self.extra_json5,
        )
        self._bus = Bus(config, self.farm_id, queue_capacity=self.capacity, pull=True).open()
        try:
            self._bus.subscribe(FarmState)
        except Exception:
            self._bus.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        if self._bus is not None:
            self._bus.close()
            self._bus = None

    def poll(self) -> None:
        """Take what arrived since the last poll."""
        if self._bus is None:
            return
        for message in self._bus.receive_all():
            self.take(message)

    def take(self, message) -> None:
        """One farm state (anything else is no concern of the status line)."""
        from windfarm_apc.base.protocol import FarmState

        if not isinstance(message, FarmState):
            return
        if self.state is None or message.tick >= self.state.tick:
            self.state = message
        if message.loop_latency_p50_ms is not None and message.loop_latency_max_ms is not None:
            self.latency.add(
                message.time_s, message.loop_latency_p50_ms, message.loop_latency_max_ms
            )

    def status(self) -> FarmStatus:
        state = self.state
        latency = self.latency.summary_ms() if self.realtime else None
        if state is None:
            return FarmStatus(latency_ms=latency)
        return FarmStatus(
            time_s=state.time_s,
            reference_mw=state.reference_w / 1e6,
            power_mw=state.total_power_w / 1e6,
            n_saturated=state.n_saturated,
            n_turbines=len(state.turbines) or len(self.turbine_ids),
            deadline_misses=state.deadline_misses,
            latency_ms=latency,
        )
