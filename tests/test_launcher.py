"""``windfarm-apc up`` (run as ``python -m windfarm_apc.tools.launcher``): starts the whole farm,
supervises it, restarts a child that dies, stops everything on Ctrl-C; and its building blocks."""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys

import psutil
import pytest

from windfarm_apc.base import dtu10mw
from windfarm_apc.base.scenario import load_scenario
from windfarm_apc.base.zenoh_config import free_tcp_port
from windfarm_apc.tools import launch_plan, launcher

pytestmark = pytest.mark.usefixtures("no_leftover_children")

PYTHON = sys.executable
STARTED = re.compile(r"^up: started (\S+)\s+pid (\d+)")


def _start_up(processes, *args: str) -> subprocess.Popen:
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    # the TSO API and telemetry have their own tests of `up` (tests/test_tso_system.py,
    # tests/test_telemetry.py); the text format's (for people) are in tests/test_terminal.py
    return processes.python_module(
        "windfarm_apc.tools.cli",
        "up",
        "--insecure",  # the links of before; the default, TLS, in tests/test_access.py
        "--router-listen",
        endpoint,
        "--log-level",
        "WARNING",
        "--no-api",
        "--no-telemetry",
        "--log-format",
        "json",
        *args,
    )


def _wait_for_lines(processes, process, predicate, timeout_s: float = 20.0) -> list[str]:
    return processes.wait_for_lines(process, predicate, timeout_s)


def _started(lines: list[str]) -> dict[str, list[int]]:
    pids: dict[str, list[int]] = {}
    for line in lines:
        match = STARTED.match(line)
        if match:
            pids.setdefault(match.group(1), []).append(int(match.group(2)))
    return pids


def _ready_count(lines: list[str]) -> int:
    return sum(1 for line in lines if line.startswith('{"event": "ready"'))


def test_up_starts_the_farm_restarts_a_dead_child_and_ctrl_c_stops_everything(processes) -> None:
    up = _start_up(processes, "--restart")
    lines = _wait_for_lines(processes, up, lambda ls: _ready_count(ls) >= 5)
    pids = _started(lines)
    assert set(pids) == {"plant", "turbine-T1", "turbine-T2", "turbine-T3", "farm-controller"}
    assert any("listening on tcp/127.0.0.1:" in line for line in lines)
    assert any(line.startswith("up: zenoh links: insecure: plain TCP") for line in lines)
    assert not any("--zenoh-config-file" in line for line in lines)  # no TLS client config
    children = {p.pid for p in psutil.Process(up.pid).children()}
    assert {pid for [pid] in pids.values()} == children

    # A child that dies is reported with its exit code and brought back.
    dead = pids["turbine-T2"][0]
    psutil.Process(dead).kill()
    lines = _wait_for_lines(
        processes,
        up,
        lambda ls: len(_started(ls).get("turbine-T2", [])) == 2 and _ready_count(ls) >= 6,
    )
    assert any(f"turbine-T2 (pid {dead}) exited with code -9" in line for line in lines)
    assert any("restarting turbine-T2" in line for line in lines)
    every_pid = [pid for group in _started(lines).values() for pid in group]

    up.send_signal(signal.SIGINT)  # Ctrl-C
    assert up.wait(15.0) == 0
    lines = _wait_for_lines(
        processes, up, lambda ls: any("nothing left running" in line for line in ls)
    )
    for pid in every_pid:
        alive = psutil.pid_exists(pid) and psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
        assert not alive, f"child {pid} survived the launcher"
    assert sum("stopped with code 0" in line for line in lines) == 5


def test_up_in_lockstep_runs_the_scenario_to_its_end_and_exits_0(processes) -> None:
    up = _start_up(processes, "--lockstep", "--duration", "5", "--turbines", "2")
    assert up.wait(60.0) == 0
    lines = _wait_for_lines(processes, up, lambda ls: ls and ls[-1] == "")  # EOF
    assert set(_started(lines)) == {"plant", "turbine-T1", "turbine-T2", "farm-controller"}
    assert sum(" exited with code 0 " in line for line in lines) == 4
    assert any("every service finished (exit 0)" in line for line in lines)
    finished = [json.loads(line) for line in lines if line.startswith('{"event": "finished"')]
    assert len(finished) == 4 and all(f["ticks"] == 50 for f in finished)  # 5 s of 0.1 s
    # each agent measures its part of the loop: its status sent to its demand sent
    agents = [f for f in finished if "loop_latency_ms" in f]
    assert len(agents) == 2 and all(a["loop_latency_ms"]["count"] == 50 for a in agents)


def test_a_large_lockstep_farm_ends_with_every_agent_answering_the_closing_readings(
    processes, tmp_path
) -> None:
    """Thirty agents, started a few at a time: the plant leaves only once every agent has
    answered its closing readings. (It once counted the last tick's own statuses as closing
    ones and left early: 2 runs in 3 ended with an agent's "the plant left before tick 20".)"""
    endpoint = f"tls/127.0.0.1:{free_tcp_port()}"
    up = processes.python_module(
        "windfarm_apc.tools.cli",
        "up",  # over TLS, up's default: its slower links made the early leave likelier
        "--router-listen",
        endpoint,
        "--no-api",
        "--no-telemetry",
        "--log-format",
        "json",
        "--lockstep",
        "--duration",
        "2",
        "--layout",
        "grid:5x6",
        env={**os.environ, "XDG_STATE_HOME": str(tmp_path)},
    )
    assert up.wait(180.0) == 0
    lines = _wait_for_lines(processes, up, lambda ls: ls and ls[-1] == "")  # EOF
    assert not any("the plant left" in line for line in lines)
    finished = [json.loads(line) for line in lines if line.startswith('{"event": "finished"')]
    assert len(finished) == 32 and all(f["ticks"] == 20 for f in finished)


def test_up_refuses_restart_in_lockstep_and_a_bad_scenario() -> None:
    for args, said in (
        (["--lockstep", "--restart"], "real time only"),
        (["--scenario", "no-such-scenario"], "no-such-scenario"),
    ):
        result = subprocess.run(
            [PYTHON, "-m", "windfarm_apc.tools.cli", "up", *args],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert result.returncode == 2, result.stderr
        assert said in result.stderr


def test_row_scenario_puts_n_turbines_5_diameters_apart_downwind() -> None:
    study = load_scenario("study-realtime")
    row = launcher.row_scenario(study, 5)
    assert row.turbine_ids == ["T1", "T2", "T3", "T4", "T5"]
    spacing = 5 * dtu10mw.ROTOR_DIAMETER_M
    assert [t.x_m for t in row.turbines] == pytest.approx([i * spacing for i in range(5)])
    assert all(t.y_m == 0.0 for t in row.turbines)
    assert row.alpha == pytest.approx((0.2,) * 5)  # case 3's three values do not fit five
    assert row.inflow == study.inflow and row.reference == study.reference
    same = launcher.row_scenario(study, 3)
    assert same.alpha == study.alpha  # kept when it fits
    assert [t.x_m for t in same.turbines] == pytest.approx([t.x_m for t in study.turbines])
    north = study.model_copy(
        update={"inflow": study.inflow.model_copy(update={"wind_direction_deg": 0.0})}
    )
    column = launcher.row_scenario(north, 2)  # wind from the north blows towards -y
    assert column.turbines[1].x_m == pytest.approx(0.0, abs=1e-6)
    assert column.turbines[1].y_m == pytest.approx(-spacing)
    with pytest.raises(ValueError, match="n_turbines"):
        launcher.row_scenario(study, 0)


def test_services_are_one_entry_each_and_share_the_plan() -> None:
    plan = launcher.LaunchPlan(
        scenario="study-realtime",
        clock="lockstep",
        connect="tcp/127.0.0.1:7447",
        turbine_ids=("T1", "T2"),
        lockstep_timeout_s=3.0,
        extra_args=("--dt-s", "0.05"),
    )
    specs = launcher.farm_specs(plan)
    assert [s.name for s in specs] == ["plant", "turbine-T1", "turbine-T2", "farm-controller"]
    for spec in specs:
        argv = spec.argv("python")
        assert argv[:3] == ["python", "-m", spec.module]
        assert argv[argv.index("--scenario") + 1] == "study-realtime"
        assert argv[argv.index("--clock") + 1] == "lockstep"
        assert argv[argv.index("--zenoh-connect") + 1] == "tcp/127.0.0.1:7447"
        assert math.isclose(float(argv[argv.index("--lockstep-timeout-s") + 1]), 3.0)
        assert argv[argv.index("--dt-s") + 1] == "0.05"
    assert specs[2].args[-2:] == ("--turbine-id", "T2")
    # A later service joins with one builder.
    extra = [
        *launcher.SERVICES,
        lambda p: [launcher.ChildSpec("tso-api", "windfarm_apc_services.tso_api")],
    ]
    assert [s.name for s in launcher.farm_specs(plan, extra)][-1] == "tso-api"


# ---------------------------------------------------------------------------- the links: TLS


def _setup(**options):
    return launcher.prepare_up(viewer="none", log_format="json", telemetry=False, **options)


def _certificates(folder) -> dict[str, bytes]:
    return {path.name: path.read_bytes() for path in sorted(folder.iterdir())}


def test_up_makes_the_certificates_once_and_reuses_them(tmp_path, monkeypatch) -> None:
    from windfarm_apc.base.access import identities

    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "state"))
    folder = tmp_path / "state" / "windfarm-apc" / "certs"
    assert launch_plan.default_certs_dir() == folder
    first = _setup()
    try:
        assert "(made 10)" in first.security and str(folder) in first.security
        assert first.plan.connect == first.router_listen == "tls/127.0.0.1:7447"
        made = _certificates(folder)
        assert oct(folder.stat().st_mode & 0o777) == "0o700"
        assert all(oct((folder / n).stat().st_mode & 0o777) == "0o600" for n in made if ".key" in n)
        # each child its own client config, naming its own pair and the CA, never the CA's key
        files = dict(first.plan.zenoh_config_files)
        assert set(files) == set(identities(first.scenario.turbine_ids))
        for spec in launcher.farm_specs(first.plan):
            argv = spec.argv("python")
            path = argv[argv.index("--zenoh-config-file") + 1]
            assert path == files[spec.name]
            tls = json.loads(open(path).read())["transport"]["link"]["tls"]
            assert tls["connect_certificate"] == str(folder / f"{spec.name}.pem")
            assert tls["connect_private_key"] == str(folder / f"{spec.name}.key")
            assert tls["root_ca_certificate"] == str(folder / "ca.pem")
            assert "ca.key" not in open(path).read()
        assert first.router_json5["access_control"]["default_permission"] == "deny"
    finally:
        first.cleanup()
    second = _setup()
    try:
        assert "(reused)" in second.security
        assert _certificates(folder) == made  # nothing made again
    finally:
        second.cleanup()
    bigger = _setup(n_turbines=4)  # a fourth agent: its certificate only
    try:
        assert "(made 1)" in bigger.security
        assert _certificates(folder)["ca.pem"] == made["ca.pem"]
        assert "turbine-T4.pem" in _certificates(folder)
    finally:
        bigger.cleanup()


def test_up_refuses_a_bad_certs_folder_or_endpoint_naming_it(tmp_path) -> None:
    (tmp_path / "a-file").write_text("")
    (tmp_path / "empty").mkdir()
    for folder, why in (
        (tmp_path / "nowhere", "does not exist"),
        (tmp_path / "a-file", "is not a directory"),
        (tmp_path / "empty", "lacks ca.pem, router.pem, router.key, plant.pem"),
    ):
        result = subprocess.run(
            [PYTHON, "-m", "windfarm_apc.tools.cli", "up", "--certs", str(folder)],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert result.returncode == 2, result.stderr
        assert f"windfarm-apc up: error: certificate folder '{folder}' {why}" in result.stderr
    for options, message in (
        ({"router_listen": "tcp/127.0.0.1:7447"}, "TLS .* unless --insecure"),
        ({"insecure": True, "router_listen": "tls/127.0.0.1:7447"}, "plain TCP"),
        ({"connect": "tls/127.0.0.1:7447"}, "without --certs DIR"),
        ({"insecure": True, "certs": tmp_path}, "exclude each other"),
    ):
        with pytest.raises(ValueError, match=message):
            _setup(**options)
    plain = _setup(connect="tcp/127.0.0.1:7447")  # another router, plain as before
    assert plain.security.startswith("insecure: plain TCP to the router at tcp/127.0.0.1:7447")
    assert plain.plan.zenoh_config_files == () and plain.router_json5 is None
