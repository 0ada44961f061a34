"""Records that survive full disks: the farm controller's state file.

- a write that fails (read-only folder, a path under a file, ENOSPC) is logged as an error and
  counted in the node's finished stats, never reported as saved;
- the write happens on a thread of its own (latest wins, at most one in flight): a slow disk
  does not hold up the control tick;
- with every write failing the control goes on publishing its demands every tick, and the
  failure is logged at most once a minute.

The trace's side (a restarted telemetry keeps its earlier trace) is in ``test_recording`` and
``test_telemetry``.
"""

from __future__ import annotations

import errno
import json
import logging
import os
import threading
import time

import pytest

from windfarm_apc.base import persistence
from windfarm_apc.base.grid_code import AbsoluteConstraint
from windfarm_apc.base.protocol import Decoder, FarmState, TurbineDemand, TurbineStatus
from windfarm_apc.base.scenario import Scenario, load_scenario
from windfarm_apc_services.farm_controller import node as fc_node
from windfarm_apc_services.farm_controller.node import (
    FarmControllerNode,
    FarmControllerNodeSettings,
)

TURBINES = ("T1", "T2", "T3")
FARM_LOGGER = "farm_controller"


class FakeBus:
    """Records what the node publishes (no Zenoh)."""

    def __init__(self) -> None:
        self.published: list = []
        self.decoder = Decoder("farm1")  # the node reports what it refuses through it

    def publish(self, message):
        self.published.append(message)
        return message

    def of(self, cls, tick: int) -> list:
        return [m for m in self.published if isinstance(m, cls) and m.tick == tick]


class FakeLive:
    def turbine_ids(self) -> frozenset[str]:
        return frozenset(TURBINES)


class FakeClock:
    def __init__(self) -> None:
        self.now_s = 1000.0

    def __call__(self) -> float:
        return self.now_s


def make_node(state_file) -> tuple[FarmControllerNode, FakeBus]:
    data = load_scenario("study-realtime").model_dump(mode="json")
    data["reference"] = {"kind": "constant", "power_mw": 4.5}
    scenario = Scenario.model_validate(data)
    bus = FakeBus()
    settings = FarmControllerNodeSettings(clock="realtime", state_file=state_file)
    return FarmControllerNode(scenario, scenario.farm_id, bus, FakeLive(), settings), bus


def status(tick: int, turbine_id: str) -> TurbineStatus:
    return TurbineStatus(
        farm_id="farm1",
        tick=tick,
        time_s=tick * 0.1,
        turbine_id=turbine_id,
        p_gen_w=1.5e6,
        saturated=False,
        mode="tracking",
        p_dem_w=1.5e6,
        pitch_deg=2.0,
        rotor_speed_rad_s=0.8,
        rotor_speed_reference_rad_s=0.8,
        demand_source="farm",
    )


def tick_with_a_new_setpoint(node: FarmControllerNode, tick: int) -> float:
    """A TSO setpoint that changes every tick (so every tick has a state to save), then the
    control step and its publication; returns how long the step and publication took [s]."""
    node.tso.manager.apply(AbsoluteConstraint(power_w=4e6 + 1e3 * tick))
    node.tso.functions_changed = True
    started = time.perf_counter()
    node.publish(node.core.step(tick, {t: status(tick, t) for t in TURBINES}, node.live()))
    return time.perf_counter() - started


def settle(node: FarmControllerNode) -> None:
    """Wait until the state writer has tried the newest state (the end of the run)."""
    writer = getattr(node, "state_writer", None)
    if writer is not None:
        assert writer.flush(timeout_s=5.0)


def state_errors(caplog) -> list[logging.LogRecord]:
    return [
        r
        for r in caplog.records
        if r.name == FARM_LOGGER and r.levelno >= logging.ERROR and "state file" in r.getMessage()
    ]


def said_saved(caplog) -> list[str]:
    return [r.getMessage() for r in caplog.records if "saved" in r.getMessage().lower()]


def enospc(*args, **kwargs):
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


# ---------------------------------------------------------------------------- failed writes


def test_write_json_atomic_raises_on_a_full_disk_and_leaves_the_old_file(
    tmp_path, monkeypatch
) -> None:
    path = tmp_path / "state.json"
    persistence.write_json_atomic(path, "k", {"v": 1})
    monkeypatch.setattr(persistence.os, "replace", enospc)
    with pytest.raises(OSError) as raised:
        persistence.write_json_atomic(path, "k", {"v": 2})
    assert raised.value.errno == errno.ENOSPC
    assert persistence.read_json_state(path, "k") == {"v": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["state.json"]  # no temporary left


@pytest.mark.parametrize("where", ["full disk", "under a file", "read-only folder"])
def test_a_failed_state_write_is_logged_and_counted_never_saved(
    where, tmp_path, monkeypatch, caplog
) -> None:
    caplog.set_level(logging.DEBUG)
    state_file = tmp_path / "state" / "fc.json"
    if where == "full disk":
        monkeypatch.setattr(persistence.os, "replace", enospc)
    elif where == "under a file":  # works as root too, where chmod stops nothing
        (tmp_path / "a-file").write_text("not a folder")
        state_file = tmp_path / "a-file" / "fc.json"
    else:
        if os.geteuid() == 0:
            pytest.skip("root writes into a read-only folder")
        state_file.parent.mkdir()
        state_file.parent.chmod(0o500)
    try:
        node, bus = make_node(state_file)
        for tick in range(3):
            tick_with_a_new_setpoint(node, tick)
            assert len(bus.of(TurbineDemand, tick)) == 3 and bus.of(FarmState, tick)
        node.persist(force=True)
        settle(node)
        assert not state_file.exists()
        assert state_errors(caplog), caplog.text
        assert said_saved(caplog) == []
        stats = node.state_counts()
        assert stats["state_write_failures"] >= 1 and stats["state_writes"] == 0
    finally:
        if state_file.parent.exists():
            state_file.parent.chmod(0o700)
        if "node" in locals():
            node.close_state()


def test_the_finished_stats_count_the_failed_writes(tmp_path, monkeypatch) -> None:
    """The realtime loop's stats, which the node prints in its finished event."""
    monkeypatch.setattr(persistence.os, "replace", enospc)
    node, _ = make_node(tmp_path / "fc.json")
    node.tso.manager.apply(AbsoluteConstraint(power_w=3e6))
    node.tso.functions_changed = True
    stop = threading.Event()
    stop.set()  # the loop ends at once, with its forced save

    class NoMessages:
        def receive(self, timeout_s):
            return None

    node.bus = NoMessages()
    stats = fc_node._with_state_file(node, lambda stop: fc_node._realtime(node, stop))(stop)
    # the forced save at the end of the loop, and the one more try when the writer closes
    assert stats["state_write_failures"] >= 1 and stats["state_writes"] == 0
    json.dumps(stats)  # it goes into a JSON event line


# ---------------------------------------------------------------------------- off the tick


def test_a_slow_state_write_does_not_delay_the_tick(tmp_path, monkeypatch) -> None:
    real_write = persistence.write_json_atomic
    in_flight, most_in_flight, written = [0], [0], []
    lock = threading.Lock()

    def slow_write(path, kind, data, **options):
        with lock:
            in_flight[0] += 1
            most_in_flight[0] = max(most_in_flight[0], in_flight[0])
        try:
            time.sleep(0.5)
            written.append(data["tso"]["reference_w"])
            return real_write(path, kind, data, **options)
        finally:
            with lock:
                in_flight[0] -= 1

    monkeypatch.setattr(persistence, "write_json_atomic", slow_write)
    monkeypatch.setattr(fc_node, "write_json_atomic", slow_write, raising=False)
    state_file = tmp_path / "fc.json"
    node, bus = make_node(state_file)
    try:
        durations = [tick_with_a_new_setpoint(node, tick) for tick in range(10)]
        # a tick waits STATE_WAIT_S at most for a command's state, never for the 0.5 s write
        assert fc_node.STATE_WAIT_S <= 0.05 and max(durations) < 0.1, durations
        node.persist(force=True)  # the end of a run: waits for the newest state
        settle(node)
        assert most_in_flight[0] == 1  # one write at a time
        assert len(written) < 10  # latest wins: states waiting behind a slow write are skipped
        saved = persistence.read_json_state(state_file, fc_node.STATE_FILE_KIND)
        assert saved["tso"] == node.tso.snapshot()  # the newest one is on disk
        assert node.state_counts()["state_writes_superseded"] >= 1
    finally:
        node.close_state()


# ---------------------------------------------------------------------------- disk full


def test_a_full_disk_keeps_the_control_running_and_is_logged_once_a_minute(
    tmp_path, monkeypatch, caplog
) -> None:
    caplog.set_level(logging.INFO)
    monkeypatch.setattr(persistence.os, "replace", enospc)
    node, bus = make_node(tmp_path / "fc.json")
    clock = FakeClock()
    node.clock = clock
    try:
        for tick in range(300):  # 30 s of ticks, each with a state to save, each write failing
            clock.now_s += 0.1
            tick_with_a_new_setpoint(node, tick)
            assert len(bus.of(TurbineDemand, tick)) == 3 and bus.of(FarmState, tick), tick
            settle(node)
        assert len(state_errors(caplog)) == 1  # once, not every tick
        assert node.state_counts()["state_write_failures"] >= 100
        clock.now_s += 60.0  # a minute later it is said again
        tick_with_a_new_setpoint(node, 300)
        settle(node)
        errors = state_errors(caplog)
        assert len(errors) == 2 and "failed" in errors[-1].getMessage()
        assert said_saved(caplog) == []
    finally:
        node.close_state()
