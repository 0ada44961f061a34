"""Turbines that have lost their agent, and what they do meanwhile (pure core).

A turbine's own safety layer: it runs beside each simulated turbine (the agent's process in
the networked farm, ``windfarm_apc.base.turbine_io``; the in-process simulator for all of
them), below the agent's controller.

``LostAgents`` keeps, for each turbine of the plant, whether it is *online* (its agent in
control) and, when it is not, overwrites its commands:

- **Lost**: a turbine whose agent's liveliness token is gone (at once), or from which no command
  arrived for ``timeout_s`` (the start counts as a command), goes *offline*: its readings say
  ``online: false`` and it holds its last commands (as a turbine whose controller link froze).
  The hold time rides out a router restart; open-loop commands are never kept longer.
- **The policy**: after ``hold_s`` offline the turbine's own local ``PowerTrackingController``
  takes over, started bumplessly from the present operating point (speed, pitch, torque), and
  goes to its safe derated state: ``hold`` asks for the power the turbine made when it went
  offline (never more: the farm's limit held then, and a wind rising meanwhile does not lift
  it), ``stop`` for zero (a controlled derate to zero power at the turbine's rate limits).
- **Back**: the agent's first command while its token is alive makes the turbine online again
  (the local controller is dropped; the agent's commands apply).

Time is passed in (``now_s``: any monotonic clock, in seconds; ``dt_s``: the plant's step); the
core reads no clock, knows no bus and logs nothing: the node computes each turbine's "agent
alive" from the liveliness tokens, reads ``online`` for its readings, and logs the
``LostAgentEvent``s (``pop_events``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from windfarm_apc.base import quantities
from windfarm_apc.base.turbine_controller import (
    ControllerParams,
    PowerTrackingController,
    TurbineMeasurements,
)

POLICIES = ("hold", "stop")
# The defaults (the plant's --lost-agent, --agent-timeout-s, --lost-agent-hold-s)
LOST_AGENT_POLICY = "hold"
AGENT_TIMEOUT_S = 1.0
LOST_AGENT_HOLD_S = 5.0


@dataclass(frozen=True)
class LostAgentEvent:
    """Turbine ``turbine`` (its index) went ``"offline"`` (``token_lost``: its agent's token
    gone, else silent for the timeout), its local controller took over (``"local"``), or it is
    ``"online"`` again, at ``time_s``."""

    kind: Literal["offline", "local", "online"]
    turbine: int
    time_s: float
    token_lost: bool = False


class LostAgents:
    """Which turbines have lost their agent, and what they do meanwhile (``policy``).

    ``command_arrived`` on every command applied; ``step`` once per plant tick, before the plant
    steps, on the commands it is about to apply (overwritten in place for the lost turbines).
    """

    def __init__(
        self,
        n_turbines: int,
        policy: str,
        *,
        timeout_s: float,
        hold_s: float,
        controller_params: ControllerParams,
        start_s: float,
    ) -> None:
        if policy not in POLICIES:
            raise ValueError(f"policy {policy!r}: use one of {POLICIES}")
        if int(n_turbines) != n_turbines or n_turbines < 1:
            raise ValueError(f"n_turbines must be a positive integer, got {n_turbines!r}")
        self.n_turbines = int(n_turbines)
        self.policy = policy
        self.timeout_s = quantities.number("timeout_s", timeout_s, above=0.0)
        self.hold_s = quantities.number("hold_s", hold_s, minimum=0.0)
        self.controller_params = controller_params
        n = self.n_turbines
        self.online = [True] * n
        self.went_offline = [0] * n  # how often each went offline
        self.last_command_s = [float(start_s)] * n  # the start counts as a command
        self.offline_since_s = [0.0] * n
        self.power_when_lost_w = [0.0] * n  # what each made when it last went offline
        self.local: list[PowerTrackingController | None] = [None] * n
        self._events: list[LostAgentEvent] = []

    @property
    def modes(self) -> list[str]:
        """Per turbine: ``"online"``, ``"holding"`` (offline, its last commands) or ``"local"``
        (offline, its local controller in the policy's derated state)."""
        return [
            "online" if on else "local" if local is not None else "holding"
            for on, local in zip(self.online, self.local)
        ]

    def pop_events(self) -> list[LostAgentEvent]:
        """What changed since the last call, oldest first."""
        events, self._events = self._events, []
        return events

    def command_arrived(self, i: int, agent_alive: bool, now_s: float) -> None:
        """A command of turbine ``i``'s agent was applied at ``now_s``; with its token alive it
        brings an offline turbine online again."""
        self.last_command_s[i] = float(now_s)
        if not self.online[i] and agent_alive:
            self.online[i] = True
            self.local[i] = None
            self._events.append(LostAgentEvent("online", i, float(now_s)))

    def step(
        self,
        now_s: float,
        dt_s: float,
        agent_alive: Sequence[bool],
        sensors: Any,
        pitch_deg: np.ndarray,
        torque_n_m: np.ndarray,
    ) -> None:
        """Mark the lost turbines offline and overwrite their commands (``pitch_deg``,
        ``torque_n_m``, in place) per the policy. ``sensors``: the plant's present readings
        (``generator_speed_rad_s``, ``pitch_deg``, ``generator_torque_n_m``,
        ``generator_power_w``: a sequence per field, one value per turbine)."""
        if len(agent_alive) != self.n_turbines:
            raise ValueError(
                f"agent_alive has {len(agent_alive)} entries for {self.n_turbines} turbines"
            )
        for i in range(self.n_turbines):
            lost_token = not agent_alive[i]
            silent = now_s - self.last_command_s[i] > self.timeout_s
            if self.online[i] and (lost_token or silent):
                self.online[i] = False
                self.went_offline[i] += 1
                self.offline_since_s[i] = float(now_s)
                self.power_when_lost_w[i] = max(float(sensors.generator_power_w[i]), 0.0)
                self._events.append(LostAgentEvent("offline", i, float(now_s), lost_token))
            if (
                not self.online[i]
                and self.local[i] is None
                and now_s - self.offline_since_s[i] >= self.hold_s
            ):
                self._events.append(LostAgentEvent("local", i, float(now_s)))
                self.local[i] = PowerTrackingController(
                    self.controller_params,
                    initial_generator_speed_rad_s=float(sensors.generator_speed_rad_s[i]),
                    initial_pitch_deg=float(sensors.pitch_deg[i]),
                    initial_generator_torque_n_m=float(sensors.generator_torque_n_m[i]),
                )
            controller = self.local[i]
            if not self.online[i] and controller is not None:
                p_dem_w = self.power_when_lost_w[i] if self.policy == "hold" else 0.0
                measured = TurbineMeasurements(
                    generator_speed_rad_s=float(sensors.generator_speed_rad_s[i]),
                    pitch_deg=float(sensors.pitch_deg[i]),
                )
                commands, _ = controller.step(measured, p_dem_w, dt_s)
                pitch_deg[i] = commands.pitch_deg
                torque_n_m[i] = commands.generator_torque_n_m
