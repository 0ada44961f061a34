"""Service settings: flags over environment variables over defaults, failing at start on a wrong
value with a message naming the field (exit code 2)."""

from __future__ import annotations

import json
import os

import pytest
from pydantic import Field

from windfarm_apc.base.settings import (
    DEFAULT_LEASE_MS,
    DEFAULT_ZENOH_CONNECT,
    ServiceSettings,
    TurbineId,
    settings_from_args,
)


class AgentLikeSettings(ServiceSettings):
    """A service with a required field of its own."""

    turbine_id: TurbineId = Field(description="turbine this agent controls")
    verbose: bool = Field(False, description="talk more")


@pytest.fixture(autouse=True)
def clean_env(monkeypatch):
    for name in list(os.environ):
        if name.startswith("WINDFARM_APC_"):
            monkeypatch.delenv(name)


def test_defaults() -> None:
    settings = settings_from_args(ServiceSettings, [])
    assert settings.farm_id == "farm1"
    assert settings.zenoh_connect == [DEFAULT_ZENOH_CONNECT]
    assert settings.zenoh_mode == "client"
    assert settings.dt_s == 0.1
    assert (
        settings.lease_ms == DEFAULT_LEASE_MS == 1500
    )  # the farm network's lease: an agent cut off is dropped within 1.5 s
    assert settings.log_level == "INFO"


def test_env_vars_apply_and_flags_win(monkeypatch) -> None:
    monkeypatch.setenv("WINDFARM_APC_FARM_ID", "north")
    monkeypatch.setenv("WINDFARM_APC_DT_S", "0.02")
    monkeypatch.setenv("WINDFARM_APC_ZENOH_CONNECT", "tcp/10.0.0.1:7447,tcp/10.0.0.2:7447")
    monkeypatch.setenv("WINDFARM_APC_LOG_LEVEL", "debug")
    from_env = settings_from_args(ServiceSettings, [])
    assert (from_env.farm_id, from_env.dt_s, from_env.log_level) == ("north", 0.02, "DEBUG")
    assert from_env.zenoh_connect == ["tcp/10.0.0.1:7447", "tcp/10.0.0.2:7447"]
    flags = settings_from_args(
        ServiceSettings,
        [
            "--farm-id",
            "south",
            "--zenoh-connect",
            "tcp/127.0.0.1:1",
            "--zenoh-connect",
            "tcp/127.0.0.1:2",
            "--lease-ms",
            "500",
        ],
    )
    assert flags.farm_id == "south"
    assert flags.dt_s == 0.02  # from the env var: no flag given
    assert flags.zenoh_connect == ["tcp/127.0.0.1:1", "tcp/127.0.0.1:2"]
    assert flags.lease_ms == 500
    monkeypatch.setenv("WINDFARM_APC_ZENOH_CONNECT", json.dumps(["tcp/h:1"]))
    assert settings_from_args(ServiceSettings, []).zenoh_connect == ["tcp/h:1"]


@pytest.mark.parametrize(
    "argv,field",
    [
        (["--farm-id", "a/b"], "farm_id"),
        (["--farm-id", "*"], "farm_id"),
        (["--dt-s", "0"], "dt_s"),
        (["--dt-s", "nan"], "dt_s"),
        (["--dt-s", "fast"], "dt_s"),
        (["--zenoh-connect", "127.0.0.1:7447"], "zenoh_connect"),
        (["--zenoh-mode", "router"], "zenoh_mode"),
        (["--zenoh-config-file", "/no/such/file.json5"], "zenoh_config_file"),
        (["--lease-ms", "10"], "lease_ms"),
        (["--log-level", "LOUD"], "log_level"),
    ],
)
def test_a_wrong_value_exits_2_naming_the_field(argv, field, capsys) -> None:
    with pytest.raises(SystemExit) as stop:
        settings_from_args(ServiceSettings, argv, prog="svc")
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert f"{field} (--{field.replace('_', '-')} / WINDFARM_APC_{field.upper()})" in err


def test_a_wrong_env_var_fails_too(monkeypatch, capsys) -> None:
    monkeypatch.setenv("WINDFARM_APC_DT_S", "-1")
    with pytest.raises(SystemExit) as stop:
        settings_from_args(ServiceSettings, [])
    assert stop.value.code == 2
    assert "dt_s" in capsys.readouterr().err


def test_unknown_flag_exits_2(capsys) -> None:
    with pytest.raises(SystemExit) as stop:
        settings_from_args(ServiceSettings, ["--farm", "x"])
    assert stop.value.code == 2


def test_subclass_fields_become_flags(monkeypatch) -> None:
    settings = settings_from_args(AgentLikeSettings, ["--turbine-id", "T2", "--verbose"])
    assert (settings.turbine_id, settings.verbose) == ("T2", True)
    monkeypatch.setenv("WINDFARM_APC_TURBINE_ID", "T3")
    assert settings_from_args(AgentLikeSettings, ["--no-verbose"]).turbine_id == "T3"
    with pytest.raises(SystemExit):
        settings_from_args(AgentLikeSettings, ["--turbine-id", "T/3"])


def test_missing_required_field_is_named(capsys) -> None:
    with pytest.raises(SystemExit):
        settings_from_args(AgentLikeSettings, [])
    err = capsys.readouterr().err
    assert "turbine_id (--turbine-id / WINDFARM_APC_TURBINE_ID): Field required" in err


def test_help_lists_every_field_with_its_env_var(capsys) -> None:
    with pytest.raises(SystemExit) as stop:
        settings_from_args(AgentLikeSettings, ["--help"], prog="agent")
    assert stop.value.code == 0
    out = capsys.readouterr().out
    for name in AgentLikeSettings.model_fields:
        assert f"--{name.replace('_', '-')}" in out
        assert f"WINDFARM_APC_{name.upper()}" in out.replace("\n", " ").replace("  ", "")


def test_zenoh_config_from_settings(tmp_path) -> None:
    settings = settings_from_args(
        ServiceSettings, ["--zenoh-connect", "tcp/127.0.0.1:9", "--lease-ms", "700"]
    )
    config = settings.zenoh_config()
    assert json.loads(config.get_json("connect/endpoints")) == ["tcp/127.0.0.1:9"]
    assert json.loads(config.get_json("transport/link/tx/lease")) == 700
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False

    config_file = tmp_path / "client.json5"
    config_file.write_text(
        '{ mode: "client", connect: { endpoints: ["tcp/router:7447"], timeout_ms: -1 } }'
    )
    from_file = settings_from_args(
        ServiceSettings, ["--zenoh-config-file", str(config_file)]
    ).zenoh_config()
    # defaults do not override the file...
    assert json.loads(from_file.get_json("connect/endpoints")) == ["tcp/router:7447"]
    assert json.loads(from_file.get_json("connect/timeout_ms")) == -1
    # ...what is given explicitly does
    explicit = settings_from_args(
        ServiceSettings,
        ["--zenoh-config-file", str(config_file), "--zenoh-connect", "tcp/10.1.1.1:7447"],
    ).zenoh_config()
    assert json.loads(explicit.get_json("connect/endpoints")) == ["tcp/10.1.1.1:7447"]
