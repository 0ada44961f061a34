"""Settings shared by every service: one validated object from flags and environment variables.

Each service subclasses :class:`ServiceSettings` (the plant adds its scenario, the agent its
``turbine_id``, ...) and builds it with :func:`settings_from_args`, which turns the model's fields
into ``--flag`` options so ``python -m services.<name> --help`` lists them all. Precedence:
flags, then ``WINDFARM_APC_<FIELD>`` environment variables, then defaults. A wrong value stops
the service at start with a message naming the field and exit code 2.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import types
import typing
from collections.abc import Sequence
from typing import Annotated, Any, Literal, TypeVar

from pydantic import AfterValidator, BeforeValidator, Field, FilePath, ValidationError
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from windfarm_apc.base.protocol import validate_id

__all__ = [
    "DEFAULT_LEASE_MS",
    "DEFAULT_RECONNECT_MS",
    "DEFAULT_ZENOH_CONNECT",
    "ENV_PREFIX",
    "FarmId",
    "ServiceSettings",
    "TurbineId",
    "build_parser",
    "ZENOH_PROTOCOLS",
    "settings_from_args",
]

ENV_PREFIX = "WINDFARM_APC_"
DEFAULT_ZENOH_CONNECT = "tcp/127.0.0.1:7447"
# The farm network's link lease: a turbine agent cut off is dropped within 1.5 s (Zenoh's
# default is 10 s); keep-alives go 4 times per lease, so one late keep-alive is harmless.
DEFAULT_LEASE_MS = 1500
DEFAULT_RECONNECT_MS = 250
# The TSO API's bearer token: at least this long (``up`` generates 32 characters), so that it
# cannot be guessed by trying; a shorter one is refused at start, naming the rule.
MIN_API_TOKEN_CHARS = 24


def check_api_token(token: str) -> str:
    """``token`` if it is long enough, else ValueError saying why (never the token itself)."""
    if len(token) < MIN_API_TOKEN_CHARS:
        raise ValueError(
            f"the API token has {len(token)} characters; at least {MIN_API_TOKEN_CHARS} are needed"
        )
    return token


# Link protocols a Zenoh endpoint may name (<protocol>/<address>[?metadata][#config]).
ZENOH_PROTOCOLS = (
    "tcp",
    "udp",
    "tls",
    "quic",
    "ws",
    "unixsock-stream",
    "unixpipe",
    "serial",
    "vsock",
)

S = TypeVar("S", bound="ServiceSettings")


def _split_endpoints(value: Any) -> Any:
    """Accept a list, a JSON list or a comma-separated string (handy in env vars)."""
    if isinstance(value, str):
        text = value.strip()
        if text.startswith("["):
            return json.loads(text)
        return [part.strip() for part in text.split(",") if part.strip()]
    return value


def _check_endpoints(endpoints: list[str]) -> list[str]:
    for endpoint in endpoints:
        protocol, slash, address = endpoint.partition("/")
        if not slash or not address or protocol not in ZENOH_PROTOCOLS:
            raise ValueError(
                f"{endpoint!r} is not a Zenoh endpoint '<protocol>/<address>' "
                f"with protocol one of {', '.join(ZENOH_PROTOCOLS)}"
            )
    return endpoints


def _farm_id(value: str) -> str:
    return validate_id(value, "farm_id")


def _turbine_id(value: str) -> str:
    return validate_id(value, "turbine_id")


# Validated id types for settings fields (subclasses: ``turbine_id: TurbineId``).
FarmId = Annotated[str, AfterValidator(_farm_id)]
TurbineId = Annotated[str, AfterValidator(_turbine_id)]


def _upper(value: Any) -> Any:
    return value.upper() if isinstance(value, str) else value


Endpoints = Annotated[
    list[str], NoDecode, BeforeValidator(_split_endpoints), AfterValidator(_check_endpoints)
]


class ServiceSettings(BaseSettings):
    """What every service needs to join the farm's Zenoh network and run its loop."""

    model_config = SettingsConfigDict(env_prefix=ENV_PREFIX, extra="forbid", frozen=True)

    farm_id: FarmId = Field(
        "farm1", description="farm id, the <farm> chunk of every key expression"
    )
    zenoh_mode: Literal["client", "peer"] = Field(
        "client", description="Zenoh mode of this service's session"
    )
    zenoh_connect: Endpoints = Field(
        default_factory=lambda: [DEFAULT_ZENOH_CONNECT],
        description="Zenoh endpoints to connect to (repeat the flag, or comma-separate)",
    )
    zenoh_listen: Endpoints = Field(
        default_factory=list, description="Zenoh endpoints to listen on (peers)"
    )
    zenoh_config_file: FilePath | None = Field(
        None,
        description="Zenoh JSON5 config file; flags and env vars given explicitly override it",
    )
    zenoh_connect_timeout_ms: int = Field(
        10_000,
        ge=-1,
        description="how long to keep trying to reach the endpoints at start (-1: forever)",
    )
    lease_ms: int | None = Field(
        DEFAULT_LEASE_MS,
        ge=100,
        description="Zenoh link lease (transport/link/tx/lease) this session announces: the "
        "router drops its link, and its liveliness tokens, after this long without hearing "
        "from it (keep-alives every lease/4); None: Zenoh's 10000",
    )
    zenoh_reconnect_ms: int | None = Field(
        DEFAULT_RECONNECT_MS,
        ge=10,
        description="after losing its router the session retries every this many ms (doubling "
        "up to 4 times as long; Zenoh's connect/retry); None: Zenoh's default (1000)",
    )
    dt_s: float = Field(0.1, gt=0.0, allow_inf_nan=False, description="control time step")
    log_level: Annotated[Literal["DEBUG", "INFO", "WARNING", "ERROR"], BeforeValidator(_upper)] = (
        Field("INFO", description="log level")
    )

    def zenoh_config(self, **overrides: Any):
        """The Zenoh config of this service (see ``windfarm_apc.base.zenoh_config.zenoh_config``).

        With a config file, only the Zenoh settings given explicitly (flag or env var)
        override it; without one, every setting applies.
        """
        # zenoh_config imports zenoh: settings stay importable without it
        from windfarm_apc.base.zenoh_config import zenoh_config as build_config

        explicit = self.model_fields_set
        from_file = self.zenoh_config_file is not None

        def chosen(name: str, value: Any) -> Any:
            return value if (not from_file or name in explicit) else None

        kwargs: dict[str, Any] = {
            "mode": chosen("zenoh_mode", self.zenoh_mode),
            "connect": chosen("zenoh_connect", self.zenoh_connect),
            "listen": chosen("zenoh_listen", self.zenoh_listen),
            "config_file": self.zenoh_config_file,
            "connect_timeout_ms": chosen("zenoh_connect_timeout_ms", self.zenoh_connect_timeout_ms),
            "lease_ms": chosen("lease_ms", self.lease_ms),
            "reconnect_ms": chosen("zenoh_reconnect_ms", self.zenoh_reconnect_ms),
            "multicast_scouting": None if from_file else False,
        }
        kwargs.update(overrides)
        return build_config(**kwargs)

    def configure_logging(self, name: str | None = None) -> None:
        """One log format for every service, on stderr."""
        logging.basicConfig(
            level=getattr(logging, self.log_level),
            format=f"%(asctime)s {name or '%(name)s'} %(levelname)s %(message)s",
            stream=sys.stderr,
            force=True,
        )


# ---------------------------------------------------------------------------- flags


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _env_name(cls: type[BaseSettings], name: str) -> str:
    return (cls.model_config.get("env_prefix") or "") + name.upper()


def _is_list(annotation: Any) -> bool:
    origin = typing.get_origin(annotation)
    if origin is Annotated:
        return _is_list(typing.get_args(annotation)[0])
    if origin in (typing.Union, types.UnionType):
        return any(_is_list(a) for a in typing.get_args(annotation) if a is not type(None))
    return origin in (list, tuple, set, frozenset)


def _is_bool(annotation: Any) -> bool:
    if annotation is bool:
        return True
    origin = typing.get_origin(annotation)
    if origin is Annotated:
        return _is_bool(typing.get_args(annotation)[0])
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(annotation) if a is not type(None)]
        return len(args) == 1 and _is_bool(args[0])
    return False


def _choices(annotation: Any) -> tuple[Any, ...] | None:
    origin = typing.get_origin(annotation)
    if origin is Literal:
        return typing.get_args(annotation)
    if origin is Annotated:
        return _choices(typing.get_args(annotation)[0])
    if origin in (typing.Union, types.UnionType):
        for arg in typing.get_args(annotation):
            found = _choices(arg)
            if found:
                return found
    return None


def build_parser(
    cls: type[ServiceSettings], *, prog: str | None = None, description: str | None = None
) -> argparse.ArgumentParser:
    """An argparse parser with one flag per settings field (defaults left to the model)."""
    parser = argparse.ArgumentParser(
        prog=prog,
        allow_abbrev=False,  # '--farm' is not '--farm-id': a typo fails instead of guessing
        description=description or (cls.__doc__ or "").strip().splitlines()[0],
        epilog=f"Every flag can also be set by an environment variable {ENV_PREFIX}<FIELD>; "
        "flags win over environment variables.",
    )
    for name, field in cls.model_fields.items():
        annotation = field.annotation
        default = (
            "required"
            if field.is_required()
            else f"default: {field.get_default(call_default_factory=True)!r}"
        )
        help_text = f"{field.description or name} ({default}; env {_env_name(cls, name)})"
        kwargs: dict[str, Any] = {"dest": name, "default": argparse.SUPPRESS, "help": help_text}
        if _is_bool(annotation):
            kwargs["action"] = argparse.BooleanOptionalAction
        elif _is_list(annotation):
            kwargs["action"] = "append"
            kwargs["metavar"] = name.split("_")[-1].upper()
        else:
            choices = _choices(annotation)
            kwargs["metavar"] = (
                "{" + ",".join(str(c) for c in choices) + "}"
                if choices
                else name.split("_")[-1].upper()
            )
        parser.add_argument(_flag(name), **kwargs)
    return parser


def _format_errors(cls: type[ServiceSettings], error: ValidationError) -> str:
    lines = []
    for item in error.errors(include_url=False):
        name = str(item["loc"][0]) if item["loc"] else "<settings>"
        where = f"{_flag(name)} / {_env_name(cls, name)}" if name in cls.model_fields else name
        field = cls.model_fields.get(name)
        secret = field is not None and "SecretStr" in str(field.annotation)
        given = (
            ""
            if item.get("type") == "missing"
            else " (the value is not shown: it is a secret)"
            if secret
            else f" (got {item['input']!r})"
        )
        lines.append(f"{name} ({where}): {item['msg']}{given}")
    return "invalid settings: " + "; ".join(lines)


def settings_from_args(
    cls: type[S],
    argv: Sequence[str] | None = None,
    *,
    prog: str | None = None,
    description: str | None = None,
) -> S:
    """Build ``cls`` from command-line flags over environment variables over defaults.

    ``--help`` prints every field with its env var; a wrong value exits with code 2 and a
    message naming the field (argparse's ``error``).
    """
    parser = build_parser(cls, prog=prog, description=description)
    args = parser.parse_args(list(sys.argv[1:] if argv is None else argv))
    values: dict[str, Any] = {}
    for name, value in vars(args).items():
        if isinstance(value, list):  # repeated flags, each possibly comma-separated
            value = [
                part.strip() for item in value for part in str(item).split(",") if part.strip()
            ]
        values[name] = value
    try:
        return cls(**values)
    except ValidationError as error:
        parser.error(_format_errors(cls, error))
    raise AssertionError("unreachable")  # parser.error exits
