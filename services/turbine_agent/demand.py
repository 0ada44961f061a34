"""The demand a turbine agent steps on: the farm controller's, held, or a fallback (pure core).

``DemandInForce`` decides, for each reading, the ``P_dem`` the agent's controller steps on and
where it came from (``TurbineStatus.demand_source``):

- **Before the first demand** (``"initial"``): the turbine's present power, fixed on the first
  reading and kept until a demand arrives or ``reset``, so it starts or joins without a jump (a
  farm starting, or an agent joining a running farm: restarted, or back from a partition). At a
  farm's start (tick 0) the feed-forward share ``start_w`` is the limit until the farm
  controller sends one: its first demand comes a tick or two later in real time, and sending a
  turbine making 5 MW to its 1.5 MW share for that long only kicks its pitch and thrust.
- **A demand of the reading's tick** (``"farm"``), or the last one received for an earlier tick
  (``"hold"``). A demand older (by tick) than the one in force is *late*: ignored and counted
  (``late``); late data never replaces newer.
- **The farm controller silent**: the demand in force (or the initial one) is held for
  ``hold_s`` after the last demand received (at start: after ``start_s``), then ``fallback``
  applies: ``last`` (keep the last valid demand, ``"fallback-last"``), ``cap`` (at most
  ``cap_w``, ``"fallback-cap"``) or ``greedy`` (``rated_w``: the turbine makes what the wind
  gives, ``"fallback-greedy"``). Each entry into the fallback is counted (``fallbacks``). A
  demand arriving ends it. No fallback exceeds the **last limit** received with a demand
  (``TurbineDemand.limit_w``: the turbine's share of the farm's reference, so the farm stays
  within the operator's limit while its controller is gone); before any limit, the farm start's
  ``start_w`` (else the initial demand) is the limit, and a demand without one leaves the last
  in force.

Time is passed in (``now_s``: any monotonic clock, in seconds); the core reads no clock and
logs nothing: entering and leaving the fallback are returned as ``DemandEvent``s
(``pop_events``) for the node to log.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from windfarm_apc.base import dtu10mw, quantities
from windfarm_apc.base.protocol import tick_too_far_ahead

FALLBACKS = ("last", "cap", "greedy")

SOURCE_INITIAL = "initial"
SOURCE_FARM = "farm"
SOURCE_HOLD = "hold"


@dataclass(frozen=True)
class DemandEvent:
    """The demand in force entered its fallback (``"fallback"``: ``p_dem_w`` the demand it
    held) or a demand ended it (``"fallback-over"``: ``p_dem_w`` that demand), at ``time_s``."""

    kind: Literal["fallback", "fallback-over"]
    time_s: float
    p_dem_w: float


class DemandInForce:
    """The demand an agent uses: the farm controller's, held, or the fallback after silence.

    ``take`` on every demand received, ``for_reading`` on every reading (and for a re-step);
    ``forget_tick`` when the plant restarted, ``reset`` when the link was down.
    """

    def __init__(
        self,
        *,
        hold_s: float,
        fallback: str,
        cap_w: float,
        start_w: float,
        start_s: float,
        rated_w: float = dtu10mw.RATED_POWER_W,
    ) -> None:
        if fallback not in FALLBACKS:
            raise ValueError(f"fallback {fallback!r}: use one of {FALLBACKS}")
        self.hold_s = quantities.number("hold_s", hold_s, above=0.0)
        self.fallback = fallback
        self.cap_w = quantities.number("cap_w", cap_w, minimum=0.0)
        self.rated_w = quantities.number("rated_w", rated_w, above=0.0)
        self.start_w = quantities.number("start_w", start_w, minimum=0.0)
        self.p_dem_w: float | None = None  # the last valid demand received
        self.limit_w: float | None = None  # the last limit received (None: none yet)
        self.tick = -1  # its tick
        self.received_s = float(start_s)  # the silence counts from the start
        self.initial_w: float | None = None  # before any demand: set on the first reading
        self.start_limit_w: float | None = None  # a farm starting: start_w, until a limit
        self.fallbacks = 0
        self.late = 0  # demands older than the one in force, ignored
        self.ahead = 0  # demands of a tick too far ahead of the agent's readings, ignored
        self._in_fallback = False
        self._events: list[DemandEvent] = []

    @property
    def in_fallback(self) -> bool:
        return self._in_fallback

    def pop_events(self) -> list[DemandEvent]:
        """The fallback's entries and ends since the last call, oldest first."""
        events, self._events = self._events, []
        return events

    def take(
        self,
        tick: int,
        p_dem_w: float,
        now_s: float,
        clock_tick: int | None = None,
        limit_w: float | None = None,
    ) -> bool:
        """Use the demand of ``tick`` (and its ``limit_w``, if any) from now on; False
        (ignored) for one older than the demand in force (counted in ``late``) or further
        ahead of ``clock_tick`` (the agent's last reading) than ``protocol.MAX_TICKS_AHEAD``
        (counted in ``ahead``)."""
        if tick_too_far_ahead(tick, clock_tick):
            self.ahead += 1
            return False
        if tick < self.tick:
            self.late += 1
            return False
        if self._in_fallback:
            self._events.append(DemandEvent("fallback-over", now_s, float(p_dem_w)))
        self.p_dem_w, self.tick = float(p_dem_w), int(tick)
        if limit_w is not None:
            self.limit_w = float(limit_w)
        self.received_s = float(now_s)
        self._in_fallback = False
        return True

    def forget_tick(self) -> None:
        """The plant restarted (its ticks begin again): the next demand is new whatever its tick."""
        self.tick = -1

    def reset(self, now_s: float) -> None:
        """Forget the demand (the link was down): the next reading sets a bumpless one, and
        the farm controller gets the hold time again to send a fresh one."""
        self.p_dem_w, self.tick, self.initial_w, self.limit_w = None, -1, None, None
        self.start_limit_w = None
        self.received_s = float(now_s)
        self._in_fallback = False

    def for_reading(self, tick: int, p_gen_w: float, now_s: float) -> tuple[float, str]:
        """(P_dem, source) for the reading of ``tick`` whose generator power is ``p_gen_w``."""
        if self.p_dem_w is None:
            if self.initial_w is None:
                self.initial_w = max(float(p_gen_w), 0.0)
                if tick == 0:
                    self.start_limit_w = self.start_w
            p_dem_w, source = self.initial_w, SOURCE_INITIAL
        else:
            p_dem_w = self.p_dem_w
            source = SOURCE_FARM if self.tick == tick else SOURCE_HOLD
        if now_s - self.received_s <= self.hold_s:
            return p_dem_w, source
        if not self._in_fallback:
            self._in_fallback = True
            self.fallbacks += 1
            self._events.append(DemandEvent("fallback", now_s, p_dem_w))
        limit_w = self.limit_w
        if limit_w is None:
            limit_w = p_dem_w if self.start_limit_w is None else self.start_limit_w
        if self.fallback == "cap":
            return min(p_dem_w, self.cap_w, limit_w), "fallback-cap"
        if self.fallback == "greedy":
            return min(self.rated_w, limit_w), "fallback-greedy"
        return min(p_dem_w, limit_w), "fallback-last"
