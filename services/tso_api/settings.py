"""The TSO API's settings (``WINDFARM_APC_*`` environment variables, or flags) and what follows
from them: the farm id and the installed capacity."""

from __future__ import annotations

from functools import lru_cache
from typing import Annotated, Any

from fastapi import Depends
from pydantic import BeforeValidator, Field, SecretStr, field_validator
from pydantic_settings import NoDecode

from windfarm_apc.base import dtu10mw
from windfarm_apc.base.quantities import MW
from windfarm_apc.base.settings import FarmId, ServiceSettings, check_api_token

__all__ = [
    "DEFAULT_FARM_ID",
    "DEFAULT_N_TURBINES",
    "MW",
    "SettingsDep",
    "TsoApiSettings",
    "allowed_hosts",
    "get_settings",
    "installed_capacity_w",
    "resolved_farm_id",
]

DEFAULT_N_TURBINES = 3  # the study's farm, when neither a scenario nor a capacity is given
DEFAULT_FARM_ID = "farm1"
# Host headers always accepted besides --api-host: the API as reached from its own machine.
LOCAL_HOSTS = ("localhost", "127.0.0.1", "::1")


def _split_hosts(value: Any) -> Any:
    """A list, or a comma-separated string (handy in an environment variable)."""
    if isinstance(value, str):
        return [part.strip() for part in value.split(",") if part.strip()]
    return value


Hosts = Annotated[list[str], NoDecode, BeforeValidator(_split_hosts)]


class TsoApiSettings(ServiceSettings):
    """The TSO API: HTTP listener, token, and the farm it talks to over Zenoh."""

    farm_id: FarmId | None = Field(
        None, description="farm id (default: the scenario's farm_id, else farm1)"
    )
    scenario: str | None = Field(
        None, description="scenario name or path: gives the farm id and the installed capacity"
    )
    installed_capacity_mw: float | None = Field(
        None,
        gt=0.0,
        allow_inf_nan=False,
        description="installed capacity [MW] (default: the scenario's N x 10 MW, else 30 MW)",
    )
    api_host: str = Field("127.0.0.1", description="address the HTTP server listens on")
    api_port: int = Field(8000, ge=1, le=65535, description="TCP port of the HTTP server")
    api_token: SecretStr | None = Field(
        None,
        description="bearer token writes must carry (prefer the environment variable; "
        "without one every write is refused)",
    )

    api_read_token: SecretStr | None = Field(
        None,
        description="bearer token every GET but /healthz must carry (or the write token); "
        "unset: reads are open (prefer the environment variable)",
    )

    @field_validator("api_token", "api_read_token")
    @classmethod
    def _long_enough(cls, token: SecretStr | None) -> SecretStr | None:
        if token is None or token.get_secret_value() == "":
            return None  # an empty variable (compose without one) is no token: writes refused
        check_api_token(token.get_secret_value())
        return token

    max_body_bytes: int = Field(
        128 * 1024, ge=1024, le=1024 * 1024, description="largest request body accepted"
    )
    ack_timeout_s: float = Field(
        1.0,
        ge=0.0,
        le=30.0,
        allow_inf_nan=False,
        description="how long a write waits for the farm state that confirms it",
    )
    stream_period_s: float = Field(
        0.5, gt=0.0, le=1.0, allow_inf_nan=False, description="period of /v1/farm/stream events"
    )
    farm_state_stale_s: float = Field(
        5.0,
        gt=0.0,
        allow_inf_nan=False,
        description="a farm state older than this is reported stale by /healthz",
    )
    access_log: bool = Field(True, description="log every request (never its headers)")
    max_concurrent_requests: int = Field(
        32,
        ge=1,
        le=10_000,
        description="requests in flight at most; the next is answered 503 with Retry-After",
    )
    max_stream_clients: int = Field(
        8, ge=1, le=1000, description="clients of /v1/farm/stream at most; the next gets 503"
    )
    request_read_timeout_s: float = Field(
        5.0,
        gt=0.0,
        le=300.0,
        allow_inf_nan=False,
        description="a request (head and body) must arrive in full within this long of the "
        "server waiting for it, else the connection is closed (408 if part of it came)",
    )
    keep_alive_timeout_s: float = Field(
        5.0,
        gt=0.0,
        le=300.0,
        allow_inf_nan=False,
        description="an idle keep-alive connection is closed after this long",
    )
    allowed_hosts: Hosts = Field(
        default_factory=list,
        description="Host headers accepted (repeat the flag, or comma-separate; '*' any, "
        "'*.example.org' a domain); default: --api-host, localhost, 127.0.0.1, ::1; "
        "another Host is a 400",
    )

    @field_validator("scenario")
    @classmethod
    def _scenario_loads(cls, value: str | None) -> str | None:
        if value is not None:
            _scenario_facts(value)  # ValueError naming the file and the problem
        return value


@lru_cache
def get_settings() -> TsoApiSettings:
    """The settings from the environment (tests and ``python -m windfarm_apc_services.tso_api`` override
    this dependency with ``app.dependency_overrides``)."""
    return TsoApiSettings()


@lru_cache(maxsize=16)
def _scenario_facts(name: str) -> tuple[str, int]:
    from windfarm_apc.base.scenario import load_scenario

    scenario = load_scenario(name)
    return scenario.farm_id, scenario.n_turbines


def allowed_hosts(settings: TsoApiSettings) -> list[str]:
    """The Host headers the API answers: the setting, else ``api_host`` and the local names."""
    if settings.allowed_hosts:
        return list(settings.allowed_hosts)
    return list(dict.fromkeys([settings.api_host, *LOCAL_HOSTS]))


def resolved_farm_id(settings: TsoApiSettings) -> str:
    if settings.farm_id is not None:
        return settings.farm_id
    if settings.scenario is not None:
        return _scenario_facts(settings.scenario)[0]
    return DEFAULT_FARM_ID


def installed_capacity_w(settings: TsoApiSettings) -> float:
    """N x rated power: the setting, else the scenario's turbines, else the study's three."""
    if settings.installed_capacity_mw is not None:
        return settings.installed_capacity_mw * MW
    n = (
        _scenario_facts(settings.scenario)[1]
        if settings.scenario is not None
        else DEFAULT_N_TURBINES
    )
    return n * dtu10mw.RATED_POWER_W


SettingsDep = Annotated[TsoApiSettings, Depends(get_settings)]
