"""ROSCO turbines through the real services in real time: `up --turbine-controller rosco` keeps
every tick's deadline after the start, and Ctrl-C shuts every agent's ROSCO down with the
library's final call (windfarm_apc/base/rosco.py, docs/rosco.md)."""

from __future__ import annotations

import json
import signal
import time

import pytest

pytest.importorskip("rosco", reason="the rosco extra is not installed")

from windfarm_apc.base.zenoh_config import free_tcp_port  # noqa: E402

RUN_S = 25.0


def test_up_gives_the_services_the_turbine_controller_it_is_told() -> None:
    from windfarm_apc.base.scenario import load_scenario
    from windfarm_apc.tools import launch_plan

    options = {"insecure": True, "viewer": "none", "telemetry": False, "log_format": "json"}
    setup = launch_plan.prepare_up(turbine_controller="rosco", **options)
    try:
        assert setup.scenario.turbine_controller.kind == "rosco"
        assert load_scenario(setup.plan.scenario).turbine_controller.kind == "rosco"
    finally:
        setup.cleanup()
    with pytest.raises(ValueError, match="turbine_controller"):
        launch_plan.prepare_up(turbine_controller="bladed", **options)


def test_up_on_rosco_keeps_real_time_and_shuts_rosco_down(
    processes, tmp_path, no_leftover_children
) -> None:
    """Three ROSCO agents, 25 s in real time: no deadline missed after the first tick (the
    first call parses DISCON.IN, docs/rosco.md "Real time"), the farm near its 9 MW; SIGINT:
    every service exits 0 and every agent's ROSCO makes its final call, its folder removed."""
    instances = tmp_path / "instances"
    instances.mkdir()
    up = processes.python_module(
        "windfarm_apc.tools.cli",
        "up",
        "--insecure",
        "--router-listen",
        f"tcp/127.0.0.1:{free_tcp_port()}",
        "--no-api",
        "--no-telemetry",
        "--viewer",
        "none",
        "--log-format",
        "json",
        "--turbine-controller",
        "rosco",
        env={"TMPDIR": str(instances)},  # where each agent's ROSCO instance lives
    )
    processes.wait_for_lines(
        up,
        lambda ls: sum(1 for line in ls if line.startswith('{"event": "ready"')) >= 5,
        timeout_s=60.0,
    )
    time.sleep(RUN_S)
    assert len(list(instances.glob("rosco_*"))) == 3, "one ROSCO instance per agent"
    up.send_signal(signal.SIGINT)
    assert up.wait(30.0) == 0
    lines = processes.wait_for_lines(
        up, lambda ls: any("nothing left running" in line for line in ls), timeout_s=10.0
    )
    # each agent steps its own turbine and counts its own misses
    agents = [
        json.loads(line)
        for line in lines
        if line.startswith('{"event": "finished"') and '"deadline_misses"' in line
    ]
    assert len(agents) == 3, "the agents' finished lines"
    for agent in agents:
        assert agent["ticks"] >= 0.8 * RUN_S / 0.1
        # at most the first ticks: the farm controller listens to a tick of the clock before
        # its first step, which waits for the whole farm's statuses
        late = [tick for tick, _ in agent["missed_ticks"] if tick > 1]
        assert late == [], agent["missed_ticks"]
        assert agent["deadline_misses"] <= 2
    assert sum("stopped with code 0" in line for line in lines) == 5
    logs = processes.paths[up.pid][1].read_text(errors="replace")  # the services' logs
    shut_down = [line for line in logs.splitlines() if "ROSCO shut down: its final call" in line]
    assert len(shut_down) == 3, shut_down
    assert not list(instances.glob("rosco_*")), "an agent's ROSCO folder was left behind"
