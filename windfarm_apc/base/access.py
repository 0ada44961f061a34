"""Who may publish what on the farm's Zenoh network: the router's ``access_control`` section.

The router enforces it (zenoh 1.10 ACL, ``default_permission: "deny"``): every service is a
*subject* named by its identity — the common name of the client certificate it presents over
mutual TLS (``identify_by="cert_common_names"``, the deployment's choice), or its
``transport/auth/usrpwd`` user name (``identify_by="usernames"``) — and may

- subscribe to what it needs and have it delivered: a turbine agent only its own turbine's
  keys (its rotor wind, its demand) and the farm's liveliness tokens (``TURBINE_READS``: T1
  never hears T2's demands); the farm controller what it steers on (``FARM_CONTROLLER_READS``:
  never the turbines' samples or the plant's truth, which only the flow and the records
  read); every other service the whole farm (the plant, recorders and viewers read widely);
- publish only its own messages (``PUBLISHES``): a turbine agent its own status and samples,
  the farm controller the demands and the farm state, the TSO API the reference and the TSO
  commands, the plant (the farm's flow) the rotor winds, clock, truth and wind field;
- declare only its own liveliness token.

``monitor`` publishes nothing: the identity of a client that only watches (``up``'s status
line, a dashboard; ``windfarm-apc certs --out DIR --name monitor`` makes it a certificate).

A session with no known identity can do nothing. The key expressions come from the message
classes' ``KEY_LAYOUT`` and the liveliness key builders of ``windfarm_apc.base.protocol``, so no key
is typed twice; a message type nobody may publish fails ``access_control`` (a new message must
be given a publisher here). Pure: no I/O.

    windfarm-apc access --turbines T1 T2 T3 [--identify-by usernames]

prints the JSON (valid JSON5) that ``deploy/zenoh/router-secure.json5`` holds.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any, Literal

from windfarm_apc.base import protocol
from windfarm_apc.base.protocol import (
    ClockTick,
    FarmState,
    FrequencyMeasurement,
    FrequencyResponseCommand,
    Message,
    PccMeasurement,
    PlantTruth,
    ReferenceCommand,
    RotorWind,
    ScheduleCommand,
    SensorReading,
    SetpointCommand,
    TsoHeartbeat,
    TurbineDemand,
    TurbineSamples,
    TurbineStatus,
    WindField,
)

__all__ = [
    "IDENTIFY_BY",
    "PUBLISHES",
    "ROLES",
    "access_control",
    "identities",
    "render",
    "turbine_identity",
]

IDENTIFY_BY = ("cert_common_names", "usernames")
# Services other than the turbine agents, by identity: the messages each publishes and its
# liveliness token (None: it declares none).
PUBLISHES: dict[str, tuple[tuple[type[Message], ...], str | None]] = {
    # the plant also stands in for the grid meter at the point of common coupling: the PCC
    # measurement comes from the physical side, never from a turbine's agent
    # (the farm's flow: it also measures a turbine whose agent is gone, SensorReading)
    "plant": (
        (SensorReading, ClockTick, WindField, PlantTruth, PccMeasurement, RotorWind),
        "plant",
    ),
    "farm-controller": ((TurbineDemand, FarmState), "farm_controller"),
    "tso-api": (
        (
            ReferenceCommand,
            SetpointCommand,
            ScheduleCommand,
            FrequencyResponseCommand,
            TsoHeartbeat,
            FrequencyMeasurement,
        ),
        None,
    ),
    "grid-meter": ((FrequencyMeasurement, PccMeasurement), None),  # a meter on the bus
    "telemetry": ((), "telemetry"),
    # reads only: ``up``'s status line, a dashboard, ``bus alive`` from outside the services
    "monitor": ((), None),
}
# A turbine agent (identity ``turbine-<id>``) publishes these for its own turbine only.
# Its turbine's physics run in its process: its samples go to the flow and the records, its
# SensorReading only while its agent is lost (the farm's measurement of an offline turbine).
TURBINE_PUBLISHES: tuple[type[Message], ...] = (TurbineStatus, TurbineSamples, SensorReading)
# ... and reads these of its own turbine only (and the farm's liveliness tokens).
TURBINE_READS: tuple[type[Message], ...] = (RotorWind, TurbineDemand)
# The farm controller reads what it steers on, never the turbines' samples or the plant's
# truth (the records' keys): its statuses, the meter, the clock, the TSO's messages, and the
# measurement of an offline turbine.
FARM_CONTROLLER_READS: tuple[type[Message], ...] = (
    TurbineStatus,
    SensorReading,
    PccMeasurement,
    ClockTick,
    ReferenceCommand,
    SetpointCommand,
    ScheduleCommand,
    FrequencyResponseCommand,
    TsoHeartbeat,
    FrequencyMeasurement,
)
ROLES = (*PUBLISHES, "turbine")

_READ = ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"]
_DELIVER = [
    "put",
    "delete",
    "declare_subscriber",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "reply",
]
_SAMPLE_FARM = "farm"  # a valid id the builders accept, replaced by the farm pattern


def turbine_identity(turbine_id: str) -> str:
    """``turbine-T1``: the identity of turbine T1's agent."""
    return f"turbine-{protocol.validate_id(turbine_id, 'turbine_id')}"


def identities(turbine_ids: Sequence[str]) -> tuple[str, ...]:
    """Every service identity of a farm with these turbines."""
    return (*PUBLISHES, *(turbine_identity(t) for t in turbine_ids))


def _in_farm(key: str, farm: str) -> str:
    chunks = key.split("/")
    chunks[1] = farm
    return "/".join(chunks)


def _message_key(cls: type[Message], farm: str, turbine_id: str | None = None) -> str:
    if turbine_id is None:
        key = protocol.subscription_key(cls, _SAMPLE_FARM)  # ``*`` for a turbine chunk
    else:
        key = protocol.message_key(cls, _SAMPLE_FARM, turbine_id)
    return _in_farm(key, farm)


def _token_key(token: str, farm: str, turbine_id: str | None = None) -> str:
    builders = {
        "plant": protocol.alive_plant_key,
        "farm_controller": protocol.alive_farm_controller_key,
        "telemetry": protocol.alive_telemetry_key,
    }
    key = (
        protocol.alive_turbine_key(_SAMPLE_FARM, turbine_id)
        if token == "turbine"
        else builders[token](_SAMPLE_FARM)
    )
    return _in_farm(key, farm)


def access_control(
    turbine_ids: Sequence[str],
    *,
    identify_by: Literal["cert_common_names", "usernames"] = "cert_common_names",
    farm_id: str = "*",
) -> dict[str, Any]:
    """The router's ``access_control`` section for a farm with ``turbine_ids``.

    ``farm_id``: the farm whose keys it covers (``*``: any farm id, one key chunk).
    """
    if identify_by not in IDENTIFY_BY:
        raise ValueError(f"identify_by must be one of {IDENTIFY_BY}, got {identify_by!r}")
    if farm_id != "*":
        protocol.validate_id(farm_id, "farm_id")
    turbine_ids = list(turbine_ids)
    if not turbine_ids:
        raise ValueError("turbine_ids must name at least one turbine")
    if len(set(turbine_ids)) != len(turbine_ids):
        raise ValueError(f"turbine_ids must be unique, got {turbine_ids}")
    published = {cls for classes, _ in PUBLISHES.values() for cls in classes} | set(
        TURBINE_PUBLISHES
    )
    orphans = [cls.__name__ for cls in protocol.MESSAGE_TYPES if cls not in published]
    if orphans:
        raise ValueError(
            f"no service may publish {', '.join(orphans)}: give it a publisher "
            "in windfarm_apc.base.access.PUBLISHES"
        )
    everything = f"{protocol.KEY_ROOT}/{farm_id}/**"
    rules: list[dict[str, Any]] = [
        {
            "id": "read",
            "permission": "allow",
            "flows": ["ingress"],
            "messages": _READ,
            "key_exprs": [everything],
        },
        {
            "id": "deliver",
            "permission": "allow",
            "flows": ["egress"],
            "messages": _DELIVER,
            "key_exprs": [everything],
        },
    ]
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []

    def add(
        identity: str, keys: list[str], token: str | None, reads: list[str] | None = None
    ) -> None:
        names = ["read", "deliver"]
        if reads is not None:  # it reads only these keys (and the liveliness tokens)
            names = [f"read {identity}", f"deliver {identity}"]
            for rule_id, flow, messages in (
                (names[0], "ingress", _READ),
                (names[1], "egress", _DELIVER),
            ):
                rules.append(
                    {
                        "id": rule_id,
                        "permission": "allow",
                        "flows": [flow],
                        "messages": messages,
                        "key_exprs": reads,
                    }
                )
            # told of every subscriber (a client puts only where one listens): a key
            # expression, no data
            rules.append(
                {
                    "id": f"subscribers {identity}",
                    "permission": "allow",
                    "flows": ["egress"],
                    "messages": ["declare_subscriber", "declare_liveliness_subscriber"],
                    "key_exprs": [everything],
                }
            )
            names.append(f"subscribers {identity}")
        if keys:
            rules.append(
                {
                    "id": f"publish {identity}",
                    "permission": "allow",
                    "flows": ["ingress"],
                    "messages": ["put"],
                    "key_exprs": keys,
                }
            )
            names.append(f"publish {identity}")
        if token is not None:
            rules.append(
                {
                    "id": f"token {identity}",
                    "permission": "allow",
                    "flows": ["ingress"],
                    "messages": ["liveliness_token"],
                    "key_exprs": [token],
                }
            )
            names.append(f"token {identity}")
        subjects.append({"id": identity, identify_by: [identity]})
        policies.append({"id": identity, "rules": names, "subjects": [identity]})

    alive = f"{protocol.KEY_ROOT}/{farm_id}/alive/**"
    for identity, (classes, token) in PUBLISHES.items():
        reads = None
        if identity == "farm-controller":
            reads = [*(_message_key(cls, farm_id) for cls in FARM_CONTROLLER_READS), alive]
        add(
            identity,
            [_message_key(cls, farm_id) for cls in classes],
            None if token is None else _token_key(token, farm_id),
            reads=reads,
        )
    for turbine_id in turbine_ids:
        add(
            turbine_identity(turbine_id),
            [_message_key(cls, farm_id, turbine_id) for cls in TURBINE_PUBLISHES],
            _token_key("turbine", farm_id, turbine_id),
            reads=[*(_message_key(cls, farm_id, turbine_id) for cls in TURBINE_READS), alive],
        )
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def render(section: dict[str, Any], indent: str = "  ") -> str:
    """``section`` as JSON (valid JSON5) with one rule, subject or policy per line."""
    lines = ["{"]
    for name, value in section.items():
        if isinstance(value, list):
            lines.append(f"{indent}{json.dumps(name)}: [")
            lines += [f"{indent}{indent}{json.dumps(item)}," for item in value]
            lines[-1] = lines[-1].rstrip(",") if value else lines[-1]
            lines.append(f"{indent}],")
        else:
            lines.append(f"{indent}{json.dumps(name)}: {json.dumps(value)},")
    lines[-1] = lines[-1].rstrip(",")
    return "\n".join([*lines, "}"])
