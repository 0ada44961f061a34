"""The farm controller's end of the TSO link: bus messages in, the grid-code reference out.

The farm controller node subscribes to :data:`TSO_MESSAGE_TYPES`, hands every one it receives
to :meth:`TsoLink.handle`, calls :meth:`TsoLink.step` once per tick instead of reading the
reference straight from the scenario, and adds :meth:`TsoLink.farm_state_fields` to its
``FarmState``::

    link = TsoLink(installed_capacity_w=scenario.n_turbines * dtu10mw.RATED_POWER_W)
    link.subscribe(bus)
    ...
    for message in bus.receive_all():
        if not link.handle(message):
            ...                                    # the node's own messages (statuses)
    decision = link.step(time_s, dt_s, available_power_w, scenario_reference_w=r_scenario)
    out = farm.step(decision.reference_w, p_gen, saturated, dt_s)
    bus.publish(FarmState(..., **link.farm_state_fields(decision)))

No I/O of its own (``subscribe`` only declares subscriptions on the bus it is given), no clock:
the messages' effects are timed by the ticks they are applied at.
"""

from __future__ import annotations

import logging
from collections import Counter, deque
from collections.abc import Callable
from typing import Any

from windfarm_apc.base.grid_code import (
    CLEARABLE,
    SOURCE_SCHEDULE,
    AbsoluteConstraint,
    DeltaConstraint,
    FallbackSettings,
    FrequencyResponseFields,
    FrequencyResponseSettings,
    GradientConstraint,
    GridCodeFunction,
    PointSchedule,
    ReferenceDecision,
    ReferenceManager,
    RegulationSchedule,
    Schedule,
    StopCommand,
)
from windfarm_apc.base.protocol import (
    SCHEDULE_KINDS,
    SETPOINT_FUNCTIONS,
    ActiveSource,
    FrequencyMeasurement,
    FrequencyResponseCommand,
    Message,
    PendingFunction,
    ReferenceCommand,
    ScheduleCommand,
    ScheduleKind,
    SetpointCommand,
    SetpointFunction,
    TsoHeartbeat,
)

__all__ = [
    "RECENT_COMMAND_IDS",
    "SCHEDULE_CONSTRUCTORS",
    "SETPOINT_CONSTRUCTORS",
    "TSO_MESSAGE_TYPES",
    "TsoLink",
    "cleared_function",
    "function_of",
]

logger = logging.getLogger(__name__)

TSO_MESSAGE_TYPES: tuple[type[Message], ...] = (
    SetpointCommand,
    ScheduleCommand,
    FrequencyResponseCommand,
    FrequencyMeasurement,
    TsoHeartbeat,
    ReferenceCommand,
)
RECENT_COMMAND_IDS = 16  # applied command ids every FarmState echoes (the protocol's limit): 100 posts/s is 10 a tick


# The grid-code function each setpoint function sets, built from the command's fields:
# one entry per protocol.SetpointFunction (checked below); the manager clears it by the same
# name (grid_code.CLEARABLE).
SETPOINT_CONSTRUCTORS: dict[SetpointFunction, Callable[[SetpointCommand], GridCodeFunction]] = {
    "absolute": lambda m: AbsoluteConstraint(
        power_w=m.power_w, ramp_w_per_s=m.ramp_w_per_s, start_s=m.start_s, end_s=m.end_s
    ),
    "delta": lambda m: DeltaConstraint(delta_w=m.delta_w, start_s=m.start_s, end_s=m.end_s),
    "gradient": lambda m: GradientConstraint(
        ramp_up_w_per_s=m.ramp_up_w_per_s, ramp_down_w_per_s=m.ramp_down_w_per_s
    ),
    "stop": lambda m: StopCommand(ramp_w_per_s=m.ramp_w_per_s),
}
# The schedule each protocol.ScheduleKind sets (cleared as grid_code.SOURCE_SCHEDULE).
SCHEDULE_CONSTRUCTORS: dict[ScheduleKind, Callable[[ScheduleCommand], Schedule]] = {
    "points": lambda m: PointSchedule(
        points=m.points, interpolation=m.interpolation, start_s=m.start_s
    ),
    "regulation": lambda m: RegulationSchedule(
        base_point_w=m.base_point_w,
        capacity_w=m.regulation_capacity_w,
        signal=m.signal,
        signal_period_s=m.signal_period_s,
        start_s=m.start_s,
    ),
}


def _check_covers(
    table: dict[str, object], names: tuple[str, ...], allowed: tuple[str, ...], what: str
) -> None:
    """Fail at import when a table misses a name of the protocol (or maps one the grid code
    cannot clear), not at the first command of that kind."""
    missing, unknown = set(names) - set(table), set(table) - set(names)
    if missing or unknown or not set(table) <= set(allowed):
        raise TypeError(
            f"{what}: no grid-code function for {sorted(missing)}, "
            f"unknown {sorted(unknown)}, not clearable {sorted(set(table) - set(allowed))}"
        )


_check_covers(SETPOINT_CONSTRUCTORS, SETPOINT_FUNCTIONS, CLEARABLE, "setpoint functions")
_check_covers(SCHEDULE_CONSTRUCTORS, SCHEDULE_KINDS, SCHEDULE_KINDS, "schedule kinds")


def function_of(
    message: SetpointCommand | ScheduleCommand | FrequencyResponseCommand,
) -> GridCodeFunction | None:
    """The grid-code function a TSO command sets, or None for a clear.

    Raises ValueError (naming the field) for what the core refuses but the message allows.
    """
    if isinstance(message, SetpointCommand):
        if message.action == "clear":
            return None
        return SETPOINT_CONSTRUCTORS[message.function](message)
    if isinstance(message, ScheduleCommand):
        if message.action == "clear":
            return None
        return SCHEDULE_CONSTRUCTORS[message.kind](message)
    if isinstance(message, FrequencyResponseCommand):
        # the message carries the settings' fields (FrequencyResponseFields); the core adds
        # the rules between them
        settings = message.model_dump(include=set(FrequencyResponseFields.model_fields))
        return FrequencyResponseSettings(**settings)
    raise ValueError(f"message must be a TSO command, got {type(message).__name__}")


def cleared_function(message: SetpointCommand | ScheduleCommand) -> str:
    """The name (``grid_code.CLEARABLE``) of the function a clear takes out of force."""
    return message.function if isinstance(message, SetpointCommand) else SOURCE_SCHEDULE


def _link_state(manager: ReferenceManager, decision: ReferenceDecision) -> str:
    """``FarmState.tso_link``: the fallback in force, ``ok`` (supervised, in contact) or
    ``unsupervised`` (no silence set, or the TSO never sent a heartbeat)."""
    if decision.in_fallback:
        return "fallback-" + manager.fallback.mode
    return "ok" if manager.supervised else "unsupervised"


class TsoLink:
    """A :class:`ReferenceManager` fed by bus messages, with the ids of the commands applied."""

    def __init__(
        self,
        installed_capacity_w: float,
        *,
        frequency_response: FrequencyResponseSettings | None = None,
        fallback: FallbackSettings | None = None,
        release_gradient_w_per_s: float | None = None,
    ) -> None:
        self.manager = ReferenceManager(
            installed_capacity_w,
            frequency_response=frequency_response,
            fallback=fallback,
            release_gradient_w_per_s=release_gradient_w_per_s,
        )
        self.applied_command_ids: deque[str] = deque(maxlen=RECENT_COMMAND_IDS)
        self.counts: Counter[str] = Counter()  # handled messages by type, and "refused"
        self.last_decision: ReferenceDecision | None = None
        # set when a command changed the functions in force (the node persists them then)
        self.functions_changed = False

    @staticmethod
    def subscribe(bus: Any) -> None:
        """Subscribe ``bus`` (a ``windfarm_apc.base.bus.Bus``) to every TSO message of its farm
        (``ReferenceCommand`` included)."""
        for cls in TSO_MESSAGE_TYPES:
            bus.subscribe(cls)

    def handle(self, message: Message) -> bool:
        """Apply ``message`` if it is a TSO message (True), else leave it to the caller (False).

        A command the core refuses is logged and counted as ``refused``; nothing changes.
        """
        if not isinstance(message, TSO_MESSAGE_TYPES):
            return False
        name = type(message).__name__
        self.counts[name] += 1
        manager = self.manager
        if isinstance(message, FrequencyMeasurement):
            manager.measure_frequency(message.frequency_hz, source=message.source)
            return True
        manager.note_contact(heartbeat=isinstance(message, TsoHeartbeat))
        if isinstance(message, TsoHeartbeat):
            return True
        if isinstance(message, ReferenceCommand):  # a plain farm reference: an absolute constraint
            manager.apply(AbsoluteConstraint(power_w=message.reference_w))
            self.functions_changed = True
            return True
        try:
            function = function_of(message)
            if function is not None:
                manager.apply(function)  # refuses, e.g., one waiting function too many
        except ValueError as error:
            self.counts["refused"] += 1
            logger.warning("refused %s %s: %s", name, message.command_id, error)
            return True
        if function is None:
            manager.clear(cleared_function(message))
        self.applied_command_ids.append(message.command_id)
        self.functions_changed = True
        logger.info("applied %s %s", name, message.command_id)
        return True

    def snapshot(self) -> dict[str, Any]:
        """What a restarted farm controller needs to keep the last valid reference: the
        grid-code functions in force (``ReferenceManager.snapshot``), the reference of the last
        tick and the recently applied command ids."""
        decision = self.last_decision
        return {
            "functions": self.manager.snapshot(),
            "reference_w": None if decision is None else decision.reference_w,
            "reference_source": None if decision is None else decision.winner,
            "applied_command_ids": list(self.applied_command_ids),
        }

    def restore(self, snapshot: dict[str, Any], *, stale: bool = False) -> None:
        """Put a :meth:`snapshot` back (ValueError for an invalid one; nothing changes then).
        ``stale``: the snapshot is too old to be the operator's last word: its limits are kept
        and the reference rises from it only at the release rate
        (``ReferenceManager.hold_stale``)."""
        if not isinstance(snapshot, dict):
            raise ValueError("snapshot must be a dict")
        ids = snapshot.get("applied_command_ids", [])
        if not isinstance(ids, list) or not all(
            isinstance(i, str) and 0 < len(i) <= 64 for i in ids
        ):
            raise ValueError("snapshot applied_command_ids must be a list of command ids")
        self.manager.restore(snapshot.get("functions"))
        if stale:
            self.manager.hold_stale()
        self.applied_command_ids.clear()
        self.applied_command_ids.extend(ids[-RECENT_COMMAND_IDS:])

    def start_curtailed(self) -> None:
        """No state to trust (``ReferenceManager.start_curtailed``): from zero at the release
        rate."""
        self.manager.start_curtailed()

    def step(
        self,
        time_s: float,
        dt_s: float,
        available_power_w: float | None = None,
        *,
        scenario_reference_w: float | None = None,
    ) -> ReferenceDecision:
        """The farm reference of this tick (see ``ReferenceManager.step``)."""
        self.last_decision = self.manager.step(
            time_s, dt_s, available_power_w, None, scenario_reference_w
        )
        return self.last_decision

    def farm_state_fields(self, decision: ReferenceDecision | None = None) -> dict[str, Any]:
        """``FarmState`` fields from a decision: reference, its source, the active sources,
        the frequency in force and the recently applied command ids."""
        decision = decision or self.last_decision
        if decision is None:
            raise ValueError("decision is required before the first step")
        return {
            "reference_w": decision.reference_w,
            "reference_source": decision.winner,
            "active_sources": tuple(
                ActiveSource(source=s.source, limit_w=max(s.limit_w, 0.0))
                for s in decision.active_sources
            ),
            "frequency_hz": decision.frequency_hz,
            "applied_command_ids": tuple(self.applied_command_ids),
            "tso_link": _link_state(self.manager, decision),
            "pending_functions": self.pending_functions(),
        }

    def pending_functions(self) -> tuple[PendingFunction, ...]:
        """The functions waiting for their start (``ReferenceManager.waiting``), in start
        order: what ``GET /v1/farm`` shows as pending."""
        pending = []
        for kind, queue in self.manager.waiting.items():
            for _, function in queue:
                power_w = getattr(function, "power_w", getattr(function, "delta_w", None))
                pending.append(
                    PendingFunction(
                        function=kind,
                        start_s=function.start_s,
                        end_s=getattr(function, "end_s", None),
                        power_w=power_w,
                    )
                )
        return tuple(sorted(pending, key=lambda p: (p.start_s, p.function)))
