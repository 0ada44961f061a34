"""Crash-safe traces: parts flushed every interval, whole ticks per part, a clean end combines
them, a reader reads either; and a real ``windfarm-apc simulate`` killed with SIGKILL mid-way
leaves a complete trace up to where it got."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pyarrow.parquet as pq
import pytest

from windfarm_apc.base import trace
from windfarm_apc_services.telemetry import recording
from windfarm_apc_services.telemetry.recording import ChunkedTraceWriter, read_run_trace, trace_gaps

REPO_ROOT = Path(__file__).resolve().parents[1]
IDS = ("T1", "T2", "T3")


def tick_rows(tick: int, ids=IDS) -> list[tuple]:
    rows = [
        trace.turbine_row(
            tick,
            tick * 0.1,
            i,
            p_dem_w=1e6 * (k + 1),
            p_gen_w=1e6 * k + tick,
            saturated=bool(tick % 2),
            mode="tracking",
            pitch_deg=0.5,
            rotor_speed_rad_s=0.8,
            rotor_wind_speed_m_s=8.0 + k,
            generator_torque_n_m=5e6,
            thrust_n=6e5,
            available_power_w=4e6,
        )
        for k, i in enumerate(ids)
    ]
    rows.append(
        trace.farm_row(
            tick,
            tick * 0.1,
            reference_w=1e7,
            total_p_dem_w=6e6,
            total_p_gen_w=3e6 + 3 * tick,
            total_available_power_w=1.2e7,
            total_thrust_n=1.8e6,
            error_w=7e6,
            integrator_w=tick * 10.0,
            n_saturated=tick % 2 * 3,
        )
    )
    return rows


class FakeClock:
    def __init__(self) -> None:
        self.now_s = 0.0

    def __call__(self) -> float:
        return self.now_s


def test_writer_flushes_whole_ticks_every_interval_and_combines_on_finish(tmp_path) -> None:
    clock = FakeClock()
    writer = ChunkedTraceWriter(tmp_path, flush_interval_s=1.0, clock=clock)
    for tick in range(50):
        clock.now_s = tick * 0.25  # four ticks per second of wall time
        writer.add_tick(tick_rows(tick))
    parts = sorted((tmp_path / recording.PARTS_DIR).glob("part-*.parquet"))
    # a flush when tick 4, 8, ... arrives (1 s after the last): ticks 0-4, 5-8, ...
    assert len(parts) == writer.n_parts == 12
    for part in parts:
        table = pq.read_table(part)
        counts = {}
        for t in table["tick"].to_pylist():
            counts[t] = counts.get(t, 0) + 1
        assert set(counts.values()) == {4}  # whole ticks only
    assert read_run_trace(tmp_path).num_rows == sum(pq.read_table(p).num_rows for p in parts)
    # the last ticks are pending, not on disk yet; poll() writes them once the interval passed
    assert read_run_trace(tmp_path)["tick"].to_pylist()[-1] < 49
    assert writer.poll() is None
    clock.now_s += 1.0
    assert writer.poll() is not None
    assert read_run_trace(tmp_path)["tick"].to_pylist()[-1] == 49
    path = writer.finish()
    assert path == tmp_path / "trace.parquet" and not (tmp_path / recording.PARTS_DIR).exists()
    expected = trace.TraceBuffer()
    for tick in range(50):
        expected.extend(tick_rows(tick))
    assert read_run_trace(tmp_path).equals(trace.sort_trace(expected.table()))
    assert read_run_trace(path).equals(read_run_trace(tmp_path))
    assert trace_gaps(read_run_trace(path))["missing_ticks"] == []


def test_reader_ignores_an_interrupted_part_and_a_new_writer_keeps_the_old_run(tmp_path) -> None:
    writer = ChunkedTraceWriter(tmp_path, flush_interval_s=0.0)
    for tick in range(3):
        writer.add_tick(tick_rows(tick))
    (tmp_path / recording.PARTS_DIR / "part-0001-000004.parquet.tmp").write_bytes(b"half a file")
    table = read_run_trace(tmp_path / recording.PARTS_DIR)
    assert sorted(set(table["tick"].to_pylist())) == [0, 1, 2]
    writer.finish()
    again = ChunkedTraceWriter(tmp_path)
    assert again.earlier_rows == 12  # the first run's trace is kept, not replaced
    again.add_tick(tick_rows(7))
    again.finish()
    assert read_run_trace(tmp_path)["tick"].to_pylist() == [0] * 4 + [1] * 4 + [2] * 4 + [7] * 4
    with pytest.raises(ValueError, match="no trace"):
        read_run_trace(tmp_path / "nothing-here")
    with pytest.raises(ValueError, match="flush_interval_s"):
        ChunkedTraceWriter(tmp_path / "x", flush_interval_s=-1.0)


def test_a_fresh_writer_replaces_the_folders_run(tmp_path) -> None:
    """simulate --out DIR twice into one folder: the second run's trace only."""
    for ticks in (range(3), range(5, 7)):
        writer = ChunkedTraceWriter(tmp_path, flush_interval_s=0.0, fresh=True)
        assert writer.earlier_rows == 0
        for tick in ticks:
            writer.add_tick(tick_rows(tick))
        if ticks.start == 5:
            break  # the second run killed before its finish: parts only
        writer.finish()
    assert sorted(set(read_run_trace(tmp_path)["tick"].to_pylist())) == [5, 6]


def test_writer_as_context_keeps_parts_after_an_error(tmp_path) -> None:
    with pytest.raises(RuntimeError):
        with ChunkedTraceWriter(tmp_path, flush_interval_s=10.0) as writer:
            writer.add_tick(tick_rows(0))
            raise RuntimeError("crash")
    assert not (tmp_path / "trace.parquet").exists()
    assert read_run_trace(tmp_path)["tick"].to_pylist() == [0] * 4


def test_each_start_writes_its_own_parts_and_the_reader_reads_every_start(tmp_path) -> None:
    """Three starts on one folder: a crashed one (parts left), a clean one, a running one.
    Nothing of an earlier start is deleted or overwritten; the reader reads them all."""
    parts = tmp_path / recording.PARTS_DIR
    first = ChunkedTraceWriter(tmp_path, flush_interval_s=0.0)
    for tick in range(3):
        first.add_tick(tick_rows(tick))
    first_parts = {p.name: p.read_bytes() for p in parts.glob("part-*.parquet")}
    assert sorted(first_parts) == [f"part-0001-00000{k}.parquet" for k in (1, 2, 3)]
    # killed: no finish; the next start keeps its parts, byte for byte, and adds its own
    second = ChunkedTraceWriter(tmp_path, flush_interval_s=0.0)
    assert second.start == 2 and second.earlier_rows == 12
    second.add_tick(tick_rows(3))
    assert {p.name: p.read_bytes() for p in parts.glob("part-0001-*")} == first_parts
    assert [p.name for p in parts.glob("part-0002-*")] == ["part-0002-000001.parquet"]
    assert read_run_trace(tmp_path)["tick"].to_pylist() == [t for t in range(4) for _ in range(4)]
    second.finish()  # a clean end combines every start's rows
    assert not parts.exists()
    assert read_run_trace(tmp_path)["tick"].to_pylist() == [t for t in range(4) for _ in range(4)]
    # the next start moves the finished trace into its parts folder before it writes
    third = ChunkedTraceWriter(tmp_path, flush_interval_s=0.0)
    assert third.earlier_rows == 16 and not (tmp_path / "trace.parquet").exists()
    third.add_tick(tick_rows(4))
    table = read_run_trace(tmp_path)
    assert table["tick"].to_pylist() == [t for t in range(5) for _ in range(4)]
    expected = trace.TraceBuffer()
    for tick in range(5):
        expected.extend(tick_rows(tick))
    assert table.equals(trace.sort_trace(expected.table()))
    # a recorder's own table at finish (simulate, run_networked) goes after the earlier rows
    own = trace.TraceBuffer()
    own.extend(tick_rows(4))
    third.finish(own.table())
    assert read_run_trace(tmp_path).equals(trace.sort_trace(expected.table()))


def test_a_start_after_a_finish_cut_short_does_not_count_its_rows_twice(tmp_path) -> None:
    """Killed between writing trace.parquet and removing the parts: the parts are already in
    the trace, which the next start keeps once."""
    writer = ChunkedTraceWriter(tmp_path, flush_interval_s=0.0)
    for tick in range(2):
        writer.add_tick(tick_rows(tick))
    parts = {p.name: p.read_bytes() for p in (tmp_path / recording.PARTS_DIR).iterdir()}
    writer.finish()
    (tmp_path / recording.PARTS_DIR).mkdir()
    for name, data in parts.items():  # as if the parts folder had not been removed yet
        (tmp_path / recording.PARTS_DIR / name).write_bytes(data)
    again = ChunkedTraceWriter(tmp_path, flush_interval_s=0.0)
    assert again.earlier_rows == 8
    again.add_tick(tick_rows(2))
    again.finish()
    assert read_run_trace(tmp_path)["tick"].to_pylist() == [t for t in range(3) for _ in range(4)]


def test_gaps_name_missing_ticks_and_turbine_rows() -> None:
    buffer = trace.TraceBuffer()
    for tick in (0, 1, 3):
        rows = tick_rows(tick)
        if tick == 1:
            rows = [r for r in rows if r[2] != "T2"]
        buffer.extend(rows)
    buffer.extend(tick_rows(3)[:1])  # T1 of tick 3 twice
    gaps = trace_gaps(buffer.table())
    assert gaps["missing_ticks"] == [2]
    assert gaps["missing_turbine_rows"] == [(1, "T2"), (2, "T1"), (2, "T2"), (2, "T3")]
    assert gaps["duplicate_rows"] == [(3, "T1")]
    assert gaps["first_tick"] == 0 and gaps["last_tick"] == 3 and gaps["n_ticks"] == 3


def test_in_process_run_with_a_recorder_writes_the_trace_it_returns(tmp_path) -> None:
    from windfarm_apc.base.scenario import load_scenario
    from windfarm_apc.tools.simulator import run_in_process

    scenario = load_scenario("paper-case3-ti5").with_overrides(duration_s=30.0)
    writer = ChunkedTraceWriter(tmp_path, flush_interval_s=0.0)  # a part per tick
    result = run_in_process(scenario, recorder=writer)
    assert writer.n_parts == scenario.n_ticks
    writer.finish()
    assert read_run_trace(tmp_path).equals(trace.sort_trace(result.trace))


def test_simulate_killed_mid_way_keeps_every_tick_up_to_its_last_flush(tmp_path) -> None:
    """SIGKILL a real ``windfarm-apc simulate``: what is on disk is complete up to a tick."""
    out = tmp_path / "run"
    stderr_path = tmp_path / "simulate.err"  # a file: a pipe read only on failure could fill up
    with open(stderr_path, "wb") as stderr:
        process = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "windfarm_apc.tools.cli",
                "simulate",
                "paper-case1-ti5",
                "--duration",
                "3600",
                "--out",
                str(out),
            ],
            cwd=REPO_ROOT,
            stdout=subprocess.DEVNULL,
            stderr=stderr,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
    try:
        parts_dir = out / recording.PARTS_DIR
        deadline = time.monotonic() + 60.0
        while len(list(parts_dir.glob("part-*.parquet"))) < 3:
            assert process.poll() is None, stderr_path.read_text()
            assert time.monotonic() < deadline, "no trace parts after 60 s"
            time.sleep(0.05)
        process.send_signal(signal.SIGKILL)
        process.wait(10.0)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait(10.0)
    assert process.returncode == -signal.SIGKILL
    assert not (out / "trace.parquet").exists()  # it never finished
    table = read_run_trace(out)
    gaps = trace_gaps(table, IDS)
    assert gaps["first_tick"] == 0
    assert gaps["missing_ticks"] == [] and gaps["missing_turbine_rows"] == []
    assert gaps["duplicate_rows"] == []
    n_ticks = gaps["last_tick"] + 1
    assert 100 < n_ticks < 36_000  # killed mid-way, after three flushes
    assert table.num_rows == 4 * n_ticks
    # the rows are the simulation's: finite, and the farm rows add up their turbines
    assert all(v is not None for v in table["p_gen_w"].to_pylist())
    farm = trace.farm_series(table, "available_power_w")
    turbines = sum(trace.turbine_series(table, i, "available_power_w") for i in IDS)
    assert abs(farm - turbines).max() < 1e-6 * farm.max()
    print(
        f"killed after {n_ticks} ticks ({n_ticks * 0.1:.0f} s simulated) kept in "
        f"{len(list((out / recording.PARTS_DIR).glob('part-*.parquet')))} parts"
    )


class ListBus:
    """A bus stand-in whose receive_all hands out messages fed by the test."""

    def __init__(self) -> None:
        import threading

        self._lock = threading.Lock()
        self._pending: list = []

    def feed(self, messages) -> None:
        with self._lock:
            self._pending.extend(messages)

    def receive_all(self):
        with self._lock:
            taken, self._pending = self._pending, []
        return taken


def test_bus_trace_recorder_keeps_ticks_on_disk_while_the_run_goes(tmp_path) -> None:
    from test_telemetry import messages_by_tick

    from windfarm_apc.base.scenario import load_scenario
    from windfarm_apc.tools.simulator import run_in_process

    scenario = load_scenario("paper-case1-ti5").with_overrides(duration_s=10.0)
    table = run_in_process(scenario).trace
    bus = ListBus()
    drain = recording.BusTraceRecorder(
        bus, ChunkedTraceWriter(tmp_path, flush_interval_s=0.0), poll_s=0.01
    )
    ticks = messages_by_tick(table, "farm1")
    for messages in ticks[:50]:
        bus.feed(messages)
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:  # every tick fed is complete: all on disk soon
        if (tmp_path / recording.PARTS_DIR).exists() and any(
            (tmp_path / recording.PARTS_DIR).glob("part-*.parquet")
        ):
            on_disk = read_run_trace(tmp_path)
            if on_disk["tick"].to_pylist()[-1] == 48:  # 49 waits for the statuses of 50
                break
        time.sleep(0.01)
    else:
        pytest.fail("the recorder did not write the ticks it had")
    for messages in ticks[50:]:
        bus.feed(messages)
    messages = drain.stop()
    # a tick: 3 readings, the plant's truth, 3 statuses, the farm state; + the closing statuses
    assert len(messages) == len(ticks) * 8 + 3 and drain.error is None
    drain.writer.finish()
    assert read_run_trace(tmp_path).equals(trace.sort_trace(table))


def _running(process: psutil.Process) -> bool:
    try:
        return process.status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


def test_networked_simulate_killed_mid_way_keeps_its_ticks(tmp_path) -> None:
    """SIGKILL a real ``windfarm-apc simulate --networked``: its recorder's parts are complete."""
    out = tmp_path / "net"
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "windfarm_apc.tools.cli",
            "simulate",
            "paper-case1-ti5",
            "--networked",
            "--duration",
            "600",
            "--out",
            str(out),
        ],
        cwd=REPO_ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        parts_dir = out / recording.PARTS_DIR
        deadline = time.monotonic() + 60.0
        # Two parts are not enough: the first seconds may flush a tick a part while the agents
        # join. Wait until the parts on disk hold more than five ticks.
        while len(list(parts_dir.glob("part-*.parquet"))) < 2 or (
            read_run_trace(out)["tick"].to_numpy().max() <= 5
        ):
            assert process.poll() is None, "simulate --networked ended early"
            assert time.monotonic() < deadline, "not six ticks in the trace parts after 60 s"
            time.sleep(0.1)
        services = psutil.Process(process.pid).children(recursive=True)
        process.send_signal(signal.SIGKILL)
        process.wait(10.0)
        # its services are told by their parent-death signal and stop: none is left running
        _, alive = psutil.wait_procs(services, timeout=20.0)
        assert not [p for p in alive if _running(p)], f"left running after the kill: {alive}"
    finally:
        if process.poll() is None:
            process.kill()
            process.wait(10.0)
    table = read_run_trace(out)
    gaps = trace_gaps(table, IDS)
    assert gaps["first_tick"] == 0 and gaps["last_tick"] > 5
    assert gaps["missing_ticks"] == [] and gaps["missing_turbine_rows"] == []
    assert gaps["duplicate_rows"] == []
    # the same numbers as the in-process run, as far as it got
    from windfarm_apc.base.scenario import load_scenario
    from windfarm_apc.tools.simulator import run_in_process

    local = trace.sort_trace(
        run_in_process(load_scenario("paper-case1-ti5").with_overrides(duration_s=600.0)).trace
    )
    assert local.slice(0, table.num_rows).equals(table)
    print(f"networked run killed after {gaps['last_tick'] + 1} ticks")
