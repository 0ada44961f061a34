"""What ``up``'s status line shows, read from the bus.

:class:`FarmWatch` is one more subscriber on the farm's router, in pull mode
(``Bus(..., pull=True)``): the samples wait in Zenoh's ring channels, no Python runs on Zenoh's
threads (those also route for the router embedded in ``up``), and ``up`` drains them once a
second. A ring keeps the newest samples only, so a lagging reader loses old ones, never slows
the farm. It reads:

- the farm controller's ``FarmState``: farm time, reference, farm power, saturated turbines;
- in real time only, the agents' ``TurbineStatus`` and the farm controller's
  ``TurbineDemand``: the loop latency of tick k is the time from the first agent sending its
  status of tick k to the farm controller sending the last demand of tick k (both stamped by
  ``Bus.publish``, ``sent_wall_time_s``). A lockstep run leaves these two alone (thousands of
  messages a second would cost the router).

Deadline misses are not on the bus: each agent logs a tick whose demand missed its deadline (a
warning; its first ``MISSED_TICKS_REPORTED``), which ``up`` reads from its log
(:func:`deadline_misses_in`).
"""

from __future__ import annotations

import math
import re
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

__all__ = ["FarmStatus", "FarmWatch", "LoopLatencyWindow", "deadline_misses_in"]

LATENCY_WINDOW_S = 5.0  # the status line's p50/p99 are over the ticks of the last 5 s
RING_SPAN_S = 3.0  # each ring holds about this long of real-time ticks (drained every second)
_MISSED = re.compile(r"^tick \d+: deadline missed by (.+?) \(")


def deadline_misses_in(message: str) -> int:
    """The turbines named by one of the agents' deadline-miss warnings (0 for another line);
    their sum is the agents' deadline misses."""
    match = _MISSED.match(message)
    return len(match.group(1).split(", ")) if match else 0


def _nearest_rank_ms(ordered_s: Sequence[float], q: float) -> float:
    rank = max(1, math.ceil(q / 100.0 * len(ordered_s)))
    return ordered_s[rank - 1] * 1e3


class LoopLatencyWindow:
    """Loop latency per tick from the messages' send stamps, over a sliding window of ticks."""

    def __init__(self, turbine_ids: Sequence[str], window_s: float = LATENCY_WINDOW_S) -> None:
        self.ids = frozenset(turbine_ids)
        self.window_s = float(window_s)
        self._sensors_s: dict[int, float] = {}  # tick -> the first reading's send time
        self._commands_s: dict[int, dict[str, float]] = {}  # tick -> turbine -> first command
        self._done: deque[tuple[float, float]] = deque()  # (sensors sent [s], latency [s])
        self._newest_tick = -1

    def add_reading(self, tick: int, sent_s: float) -> None:
        self._sensors_s[tick] = min(sent_s, self._sensors_s.get(tick, sent_s))
        self._newest_tick = max(self._newest_tick, tick)
        self._complete(tick)

    def add_command(self, tick: int, turbine_id: str, sent_s: float) -> None:
        if turbine_id not in self.ids:
            return
        commands = self._commands_s.setdefault(tick, {})
        commands[turbine_id] = min(sent_s, commands.get(turbine_id, sent_s))
        self._complete(tick)

    def _complete(self, tick: int) -> None:
        commands = self._commands_s.get(tick)
        if tick in self._sensors_s and commands is not None and len(commands) == len(self.ids):
            sent_s = self._sensors_s.pop(tick)
            del self._commands_s[tick]
            self._done.append((sent_s, max(commands.values()) - sent_s))

    def summary_ms(self) -> tuple[float, float] | None:
        """(p50, p99) in ms of the ticks sent within the window before the newest; None if none."""
        # a tick some turbine never answered (agent lost) stays out, as in the plant's count
        old = self._newest_tick - 1000
        for pending in (self._sensors_s, self._commands_s):
            for k in [k for k in pending if k < old]:
                del pending[k]
        if not self._done:
            return None
        newest_s = self._done[-1][0]
        while self._done and self._done[0][0] < newest_s - self.window_s:
            self._done.popleft()
        ordered = sorted(max(0.0, latency) for _, latency in self._done)
        return _nearest_rank_ms(ordered, 50), _nearest_rank_ms(ordered, 99)


@dataclass(frozen=True)
class FarmStatus:
    """The numbers of one status line (None: not known yet)."""

    time_s: float | None = None
    reference_mw: float | None = None
    power_mw: float | None = None
    n_saturated: int | None = None
    n_turbines: int | None = None
    deadline_misses: int | None = None
    misses_capped: bool = False  # the plant stopped logging misses: there may be more
    latency_ms: tuple[float, float] | None = None  # p50, p99


class FarmWatch:
    """A pull-mode subscriber of the farm's state (and, in real time, of its loop)."""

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
        self.endpoint = endpoint
        self.extra_json5 = extra_json5
        self.farm_id = farm_id
        self.turbine_ids = list(turbine_ids)
        self.realtime = realtime
        n = max(1, len(self.turbine_ids))
        self.capacity = int(min(4096, max(64, math.ceil(RING_SPAN_S / dt_s) * n)))
        self.latency = LoopLatencyWindow(self.turbine_ids)
        self.state = None  # the newest FarmState
        self._bus = None

    def __enter__(self) -> FarmWatch:
        from windfarm_apc.base.bus import Bus
        from windfarm_apc.base.protocol import FarmState, TurbineDemand, TurbineStatus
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
            if self.realtime:
                self._bus.subscribe(TurbineStatus)
                self._bus.subscribe(TurbineDemand)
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
        from windfarm_apc.base.protocol import FarmState, TurbineDemand, TurbineStatus

        if self._bus is None:
            return
        for message in self._bus.receive_all():
            if isinstance(message, FarmState):
                if self.state is None or message.tick >= self.state.tick:
                    self.state = message
            elif isinstance(message, TurbineStatus):
                self.latency.add_reading(message.tick, message.sent_wall_time_s)
            elif isinstance(message, TurbineDemand):
                self.latency.add_command(message.tick, message.turbine_id, message.sent_wall_time_s)

    def status(self, deadline_misses: int | None, misses_capped: bool = False) -> FarmStatus:
        state = self.state
        latency = self.latency.summary_ms() if self.realtime else None
        if state is None:
            return FarmStatus(
                deadline_misses=deadline_misses, misses_capped=misses_capped, latency_ms=latency
            )
        return FarmStatus(
            time_s=state.time_s,
            reference_mw=state.reference_w / 1e6,
            power_mw=state.total_power_w / 1e6,
            n_saturated=state.n_saturated,
            n_turbines=len(state.turbines) or len(self.turbine_ids),
            deadline_misses=deadline_misses,
            misses_capped=misses_capped,
            latency_ms=latency,
        )
