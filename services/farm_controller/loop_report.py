"""What the farm state says of the real-time loop, for whoever watches it (``up``'s status line).

The agents count their own deadline misses and send the count in each ``TurbineStatus``; every
message carries its sender's send stamp (``sent_wall_time_s``). From those the farm controller
puts two things in each real-time ``FarmState``, so that a watcher reads one message a tick
instead of every status and every demand:

- the farm's deadline misses: the sum over the turbines it heard of each one's latest count.
  An agent that starts again counts from 0: what it had counted before stays in the sum, so
  the farm's count never goes back.
- the loop latency of the tick just answered, per turbine the time from its status of tick k
  sent to the farm controller's demand of tick k sent (the definition of the agents' own
  ``loop_latency_ms`` and of ``bench scale``), as the median (nearest rank) and the largest
  over the turbines whose status of the tick was in when the demands went out.

Pure: the stamps come in with the messages, no clock is read here.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

__all__ = ["LoopReport", "LoopReportFields"]

KEPT_TICKS = 50  # statuses of ticks this far behind the newest answered one are forgotten


@dataclass(frozen=True)
class LoopReportFields:
    """The ``FarmState`` fields of one tick (None: not known)."""

    deadline_misses: int | None = None
    loop_latency_p50_ms: float | None = None
    loop_latency_max_ms: float | None = None

    def as_update(self) -> dict[str, int | float | None]:
        return {
            "deadline_misses": self.deadline_misses,
            "loop_latency_p50_ms": self.loop_latency_p50_ms,
            "loop_latency_max_ms": self.loop_latency_max_ms,
        }


@dataclass
class LoopReport:
    """Each turbine's latest miss count and its statuses' send stamps, until their tick is
    answered (:meth:`answered`)."""

    kept_ticks: int = KEPT_TICKS
    _misses: dict[str, int] = field(default_factory=dict)  # turbine -> its latest count
    _misses_before: dict[str, int] = field(default_factory=dict)  # counted before a restart
    _sent_s: dict[int, dict[str, float]] = field(default_factory=dict)  # tick -> turbine -> s

    def status(
        self, turbine_id: str, tick: int, sent_wall_time_s: float, deadline_misses: int | None
    ) -> None:
        """A status received: its send stamp (the first of its tick counts) and its count."""
        if deadline_misses is not None:
            if deadline_misses < 0:
                raise ValueError(
                    f"deadline_misses of {turbine_id} must be >= 0, not {deadline_misses}"
                )
            latest = self._misses.get(turbine_id, 0)
            if deadline_misses < latest:  # the agent started again, counting from 0
                self._misses_before[turbine_id] = self._misses_before.get(turbine_id, 0) + latest
            self._misses[turbine_id] = deadline_misses
        self._sent_s.setdefault(tick, {}).setdefault(turbine_id, sent_wall_time_s)

    @property
    def deadline_misses(self) -> int | None:
        """The farm's misses so far (None: no turbine reported a count)."""
        if not self._misses:
            return None
        return sum(self._misses.values()) + sum(self._misses_before.values())

    def answered(self, tick: int, demands_sent_s: Mapping[str, float]) -> LoopReportFields:
        """The demands of ``tick`` went out (turbine -> send stamp): the fields of its state."""
        statuses = self._sent_s.pop(tick, {})
        for old in [k for k in self._sent_s if k < tick - self.kept_ticks]:
            del self._sent_s[old]
        latencies_ms = sorted(
            (demands_sent_s[t] - sent_s) * 1e3
            for t, sent_s in statuses.items()
            if t in demands_sent_s
        )
        if not latencies_ms:
            return LoopReportFields(deadline_misses=self.deadline_misses)
        median = latencies_ms[max(1, math.ceil(0.5 * len(latencies_ms))) - 1]
        return LoopReportFields(
            deadline_misses=self.deadline_misses,
            loop_latency_p50_ms=median,
            loop_latency_max_ms=latencies_ms[-1],
        )
