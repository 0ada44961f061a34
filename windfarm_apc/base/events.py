"""A scenario's scripted events by tick: which agents are gone, whose statuses are frozen, which
TSO commands arrive.

The in-process simulator and every lockstep service read the same ``ScriptedEvents``, so a
scripted fault runs the same arithmetic in process and through Zenoh: the plant stops waiting
for a lost agent's commands and hands its turbine to the lost-agent core, the agent stays
silent and joins again as a fresh agent, the farm controller leaves the turbine out of its live
set (and takes the plant's reading of it) or stops receiving its statuses, and the TSO's
commands reach the farm controller at their tick. An event at ``at_s`` takes effect at the
first tick at or after it; ``until_s`` ends it the same way. A lost agent dies after its status
of its first lost tick, before its step. The plant's lost-agent handling runs on farm time with
the plant's default settings in process (``windfarm_apc.base.lost_agents``), and with its
``--lost-agent`` settings in lockstep (the same unless changed).
"""

from __future__ import annotations

import math

from windfarm_apc.base.protocol import SetpointCommand
from windfarm_apc.base.scenario import (
    AgentLostEvent,
    LinkCutEvent,
    Scenario,
    SetpointEvent,
    StatusFrozenEvent,
)


def _tick_at(time_s: float, dt_s: float) -> int:
    """The first tick at or after ``time_s`` (a tolerance for times written in decimals)."""
    return int(math.ceil(time_s / dt_s - 1e-9))


class ScriptedEvents:
    """The events of ``scenario`` as tick windows (pure: ask it about a tick)."""

    def __init__(self, scenario: Scenario, farm_id: str | None = None) -> None:
        dt_s = scenario.plant.dt_s
        self.farm_id = scenario.farm_id if farm_id is None else farm_id
        # (turbine, first tick, end tick, first tick without its token)
        self._lost: list[tuple[str, int, float, float]] = []
        self._frozen: list[tuple[str, int, float]] = []
        self._commands: dict[int, list[SetpointCommand]] = {}
        for k, event in enumerate(scenario.events):
            start = _tick_at(event.at_s, dt_s)
            if isinstance(event, SetpointEvent):
                self._commands.setdefault(start, []).append(
                    event.command(self.farm_id, start, dt_s, f"scenario-{k}")
                )
                continue
            end = math.inf if event.until_s is None else _tick_at(event.until_s, dt_s)
            if isinstance(event, AgentLostEvent):
                self._lost.append((event.turbine, start, end, start))
            elif isinstance(event, LinkCutEvent):
                token_gone = min(_tick_at(event.at_s + event.lease_s, dt_s), end)
                self._lost.append((event.turbine, start, end, token_gone))
            elif isinstance(event, StatusFrozenEvent):
                self._frozen.append((event.turbine, start, end))

    @property
    def any(self) -> bool:
        return bool(self._lost or self._frozen or self._commands)

    def agent_lost(self, turbine_id: str, tick: int) -> bool:
        """Whether the agent is gone or cut off at ``tick``: it hears nothing, sends nothing."""
        return any(t == turbine_id and a <= tick < b for t, a, b, _ in self._lost)

    def token_alive(self, turbine_id: str, tick: int) -> bool:
        """Whether its liveliness token is alive (a cut link's lives on for the lease)."""
        return not any(t == turbine_id and g <= tick < b for t, _, b, g in self._lost)

    def agent_back(self, turbine_id: str, tick: int) -> bool:
        """Whether a lost agent of this turbine comes back at ``tick``: a fresh agent, or one
        whose link is back (it restarts from the turbine as it is, as after a long gap)."""
        return not self.agent_lost(turbine_id, tick) and any(
            t == turbine_id and b == tick for t, _, b, _ in self._lost
        )

    def publishes_status(self, turbine_id: str, tick: int) -> bool:
        """Whether the agent publishes a status of ``tick``: while it runs, and at the tick it is
        lost (it dies after its status, before its step: the status describes the controller
        as the tick before left it, which the trace records; the farm controller does not use
        it)."""
        return not self.agent_lost(turbine_id, tick) or (
            tick > 0 and not self.agent_lost(turbine_id, tick - 1)
        )

    def status_frozen(self, turbine_id: str, tick: int) -> bool:
        return any(t == turbine_id and a <= tick < b for t, a, b in self._frozen)

    def live(self, turbine_ids, tick: int) -> frozenset[str]:
        """The turbines whose agent's liveliness token is alive at ``tick``."""
        return frozenset(t for t in turbine_ids if self.token_alive(t, tick))

    def status_reaches_farm(self, turbine_id: str, tick: int) -> bool:
        return not (self.agent_lost(turbine_id, tick) or self.status_frozen(turbine_id, tick))

    def commands(self, tick: int) -> list[SetpointCommand]:
        """The TSO commands arriving at ``tick`` (before the farm steps it)."""
        return self._commands.get(tick, [])
