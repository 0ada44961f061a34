"""``windfarm-apc up``'s terminal for people (``--log-format text``): the start-up block, the status
line, the services' warnings on stderr, the stop table and the run folder's logs, through the real
launcher; the JSON stream of ``--log-format json``; and the pieces (status line, stop table, log
following, loop latency, the progress line) on their own."""

from __future__ import annotations

import io
import json
import os
import pty
import re
import select
import signal
import subprocess
import sys
import time

import psutil
import pytest

from windfarm_apc.base.zenoh_config import free_tcp_port
from windfarm_apc.tools import farm_watch, progress, service_output, terminal

pytestmark = pytest.mark.usefixtures("no_leftover_children")

PYTHON = sys.executable
STATUS = re.compile(
    r"^t +(\d+\.\d) s \| ref +(\d+\.\d\d) MW \| power +(-?\d+\.\d\d) MW \| saturated (\d+)/(\d+) "
    r"\| deadline misses (\d+|-) \| (loop p50 \d+\.\d / p99 \d+\.\d ms|loop -|loop: lockstep)$"
)
TABLE_ROW = re.compile(r"^  (\S+) +(-?\d+|-)  (.*)$")
BLOCK_PID = re.compile(r"^  (\S+): +pid (\d+)$")


def _up(processes, run_dir, *args: str):
    return processes.python_module(
        "windfarm_apc.tools.cli",
        "up",
        "--router-listen",
        f"tls/127.0.0.1:{free_tcp_port()}",
        "--no-api",
        "--viewer",
        "none",
        "--run-dir",
        str(run_dir),
        *args,
    )


def _wait(processes, process, predicate, timeout_s: float = 30.0) -> list[str]:
    return processes.wait_for_lines(process, predicate, timeout_s)


def _table(lines: list[str]) -> dict[str, tuple[str, str]]:
    start = next(i for i, line in enumerate(lines) if line.startswith("  service "))
    rows = {}
    for line in lines[start + 1 :]:
        match = TABLE_ROW.match(line)
        if not match:
            break
        rows[match.group(1)] = (match.group(2), match.group(3))
    return rows


def test_up_prints_a_block_a_status_line_a_crash_and_a_table(processes, tmp_path) -> None:
    run_dir = tmp_path / "run"
    up = _up(processes, run_dir, "--log-level", "WARNING", "--status-interval", "1")
    lines = _wait(processes, up, lambda ls: sum(bool(STATUS.match(line)) for line in ls) >= 3)
    block = lines[: lines.index("Ctrl-C stops everything.") + 1]
    assert block[0].startswith("up: study-realtime: 3 turbines (T1, T2, T3), farm ")
    pids = {
        m.group(1).rstrip(":"): int(m.group(2)) for line in block if (m := BLOCK_PID.match(line))
    }
    assert set(pids) == {
        "telemetry",
        "plant",
        "turbine-T1",
        "turbine-T2",
        "turbine-T3",
        "farm-controller",
    }
    assert {p.pid for p in psutil.Process(up.pid).children()} == set(pids.values())
    assert any(line.startswith("  zenoh router:") and "embedded" in line for line in block)
    assert "  TSO API:          none (--no-api)" in block
    assert "  viewer:           no viewer (--viewer none)" in block
    assert any(line.startswith(f"  run folder:       {run_dir}") for line in block)
    assert not any(line.startswith("{") for line in lines)  # no JSON on the terminal

    # the status line: the study's 9 MW reference, 3 turbines, the loop's latency in real time
    status = [STATUS.match(line) for line in lines if STATUS.match(line)]
    last = status[-1]
    assert float(last.group(2)) == pytest.approx(9.0)
    assert 0.0 < float(last.group(3)) < 15.0 and last.group(5) == "3"
    # the farm state's sum of the agents' counts (a loaded machine may miss a few): checked
    # against what the agents logged below; its latency too is the farm state's
    assert last.group(6).isdigit()
    shown_misses = int(last.group(6))
    assert any(m.group(7).startswith("loop p50 ") for m in status)
    assert float(status[-1].group(1)) > float(status[0].group(1))  # farm time goes on

    # a service that crashes is on stderr at once, with its exit code
    psutil.Process(pids["turbine-T2"]).kill()
    deadline = time.monotonic() + 10.0
    while f"turbine-T2 (pid {pids['turbine-T2']}) exited with code -9" not in processes.stderr(up):
        assert time.monotonic() < deadline, processes.stderr(up)
        time.sleep(0.05)
    # the farm controller's warning about it, one line prefixed by its name
    deadline = time.monotonic() + 15.0
    while not re.search(r"^farm-controller: WARNING ", processes.stderr(up), re.MULTILINE):
        assert time.monotonic() < deadline, processes.stderr(up)
        time.sleep(0.1)

    up.send_signal(signal.SIGINT)
    assert up.wait(20.0) == 0
    lines = _wait(processes, up, lambda ls: ls and ls[-1] == "")
    for pid in pids.values():
        assert not psutil.pid_exists(pid) or psutil.Process(pid).status() == psutil.STATUS_ZOMBIE
    table = _table(lines)
    assert set(table) == set(pids)
    assert table["turbine-T2"][0] == "-9"
    assert all(code == "0" for name, (code, _) in table.items() if name != "turbine-T2")
    # each agent steps its own turbine and counts its own misses (the plant, its ticks)
    for name in ("turbine-T1", "turbine-T3"):
        assert re.match(r"\d+ ticks, deadline misses \d+, loop latency p50 ", table[name][1])
    assert re.match(r"\d+ ticks", table["plant"][1])
    assert re.match(r"\d+ ticks kept", table["telemetry"][1])
    assert f"full logs: {run_dir / 'logs'}/ " in "\n".join(lines)
    assert lines[-2] == "up: stopped (SIGINT); nothing left running"

    # the run folder holds every service's events and log, and the launcher's own lines
    logs = run_dir / "logs"
    finished = [
        json.loads(line)
        for line in (logs / "plant.out").read_text().splitlines()
        if line.startswith('{"event": "finished"')
    ]
    assert len(finished) == 1 and finished[0]["ticks"] > 0
    # the status line showed the agents' counts, no more than they logged by then (each logs
    # its first 100, more than a few seconds' ticks); the table says each agent's total
    logged = sum(
        farm_watch.deadline_misses_in(line.split(" WARNING ", 1)[-1])
        for t in ("T1", "T2", "T3")
        for line in (logs / f"turbine-{t}.err").read_text().splitlines()
    )
    assert shown_misses <= logged
    # counted on the status line, not printed: one line per agent's miss fills the terminal
    assert "deadline missed" not in processes.stderr(up)
    for t in ("T1", "T3"):
        agent = [
            json.loads(line)
            for line in (logs / f"turbine-{t}.out").read_text().splitlines()
            if line.startswith('{"event": "finished"')
        ]
        assert f"deadline misses {agent[0]['deadline_misses']}, " in table[f"turbine-{t}"][1]
    assert "up: started plant" in (logs / "up.log").read_text()
    assert (logs / "turbine-T1.err").exists()


def test_up_in_lockstep_ends_with_the_table_and_json_goes_to_the_files(processes, tmp_path) -> None:
    run_dir = tmp_path / "run"
    up = _up(
        processes, run_dir, "--lockstep", "--duration", "5", "--turbines", "2", "--no-telemetry"
    )
    assert up.wait(60.0) == 0
    lines = _wait(processes, up, lambda ls: ls and ls[-1] == "")
    assert not any(line.startswith("{") for line in lines)
    assert lines[0].startswith("up: study-realtime-row2: 2 turbines (T1, T2)")
    assert "  viewer:           no viewer (--no-telemetry)" in lines
    table = _table(lines)
    assert list(table) == ["plant", "turbine-T1", "turbine-T2", "farm-controller"]
    assert all(code == "0" and numbers.startswith("50 ticks") for code, numbers in table.values())
    assert lines[-2] == "up: every service finished (exit 0)"
    for name in table:
        events = [
            json.loads(line) for line in (run_dir / "logs" / f"{name}.out").read_text().splitlines()
        ]
        assert [e["event"] for e in events] == ["ready", "finished"]


def test_up_log_format_json_keeps_the_stream_for_machines(processes, tmp_path) -> None:
    run_dir = tmp_path / "run"
    up = _up(
        processes,
        run_dir,
        "--lockstep",
        "--duration",
        "2",
        "--turbines",
        "2",
        "--no-telemetry",
        "--log-format",
        "json",
    )
    assert up.wait(60.0) == 0
    lines = _wait(processes, up, lambda ls: ls and ls[-1] == "")
    events = [json.loads(line) for line in lines if line.startswith("{")]
    assert sorted(e["event"] for e in events) == ["finished"] * 4 + ["ready"] * 4
    assert sum(line.startswith("up: started ") for line in lines) == 4
    assert lines[-2] == "up: every service finished (exit 0)"
    assert not (run_dir / "logs").exists()  # nothing but the stream


def test_up_in_a_terminal_rewrites_its_status_line_in_place(tmp_path) -> None:
    leader, follower = pty.openpty()
    up = subprocess.Popen(
        [
            PYTHON,
            "-m",
            "windfarm_apc.tools.cli",
            "up",
            "--router-listen",
            f"tls/127.0.0.1:{free_tcp_port()}",
            "--no-api",
            "--no-telemetry",
            "--log-level",
            "WARNING",
            "--run-dir",
            str(tmp_path / "run"),
        ],
        stdout=follower,
        stderr=follower,
        stdin=subprocess.DEVNULL,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    os.close(follower)
    seen = b""
    try:
        deadline = time.monotonic() + 40.0
        while seen.count(b"\r\x1b[Kt ") < 3:
            assert time.monotonic() < deadline and up.poll() is None, seen
            if select.select([leader], [], [], 0.2)[0]:
                seen += os.read(leader, 65536)
        up.send_signal(signal.SIGINT)
        deadline = time.monotonic() + 20.0
        while up.poll() is None or select.select([leader], [], [], 0.2)[0]:
            assert time.monotonic() < deadline, seen
            try:
                chunk = os.read(leader, 65536)
            except OSError:  # the terminal's other end closed
                break
            if not chunk:
                break
            seen += chunk
    finally:
        if up.poll() is None:
            up.kill()
        up.wait(10.0)
        os.close(leader)
    assert up.returncode == 0
    text = seen.decode()
    lines = text.replace("\r\n", "\n").split("\n")
    in_place = [line for line in lines if "\r\x1b[Kt " in line]
    assert in_place and in_place[0].count("\r\x1b[K") >= 3  # one line, rewritten
    assert STATUS.match(in_place[0].split("\r\x1b[K")[-2])
    assert "up: stopped (SIGINT); nothing left running" in text
    assert "  farm-controller " in text


# ---------------------------------------------------------------------------- the pieces


def test_status_text_names_every_number() -> None:
    status = farm_watch.FarmStatus(
        time_s=12.34,
        reference_mw=9.0,
        power_mw=8.987,
        n_saturated=1,
        n_turbines=3,
        deadline_misses=2,
        latency_ms=(1.25, 7.5),
    )
    assert terminal.status_text(status) == (
        "t    12.3 s | ref   9.00 MW | power   8.99 MW | saturated 1/3 | deadline misses 2 | "
        "loop p50 1.2 / p99 7.5 ms"
    )
    waiting = terminal.status_text(farm_watch.FarmStatus(deadline_misses=None))
    assert waiting == "waiting for the farm's first state | deadline misses - | loop -"
    lockstep = farm_watch.FarmStatus(
        time_s=1.0, reference_mw=1.0, power_mw=1.0, n_saturated=0, n_turbines=2
    )
    assert "deadline misses - | loop: lockstep" in terminal.status_text(lockstep, lockstep=True)


def test_stop_table_gives_codes_key_numbers_and_the_logs() -> None:
    plant = {
        "finished": {
            "ticks": 1200,
            "deadline_misses": {"total": 3, "per_turbine": {}},
            "loop_latency_ms": {"count": 1200, "p50": 2.04, "p99": 9.96},
            "overruns": 0,
        }
    }
    farm = {
        "finished": {"ticks": 1201, "missing_statuses": {"T1": 2, "T2": 0}, "live_set_changes": 1}
    }
    agent = {"failed": {"reason": "lockstep: nobody answered"}, "finished": {}}
    assert terminal.key_numbers(plant) == (
        "1 200 ticks, deadline misses 3, loop latency p50 2.0 / p99 10.0 ms"
    )
    assert terminal.key_numbers(farm) == "1 201 ticks, missing statuses 2, live-set changes 1"
    assert terminal.key_numbers(agent) == "failed: lockstep: nobody answered"
    assert terminal.key_numbers({}) == "-"
    lines = terminal.stop_table(
        [("plant", 0, 0, "a"), ("turbine-T1", -9, 2, "b"), ("tso-api", None, 0, "-")], None
    )
    assert lines == [
        "  service     exit  key numbers",
        "  plant          0  a",
        "  turbine-T1    -9  b (restarted 2x)",
        "  tso-api        -  -",
    ]


def test_service_output_shows_warnings_errors_and_crashes_once_each(tmp_path) -> None:
    out, err = tmp_path / "plant.out", tmp_path / "plant.err"
    out.write_text('{"event": "ready", "pid": 1}\n')
    err.write_text(
        "2026-01-01 10:00:00,000 plant INFO started\n"
        "2026-01-01 10:00:00,100 plant WARNING tick 7: deadline missed by T1, T3 "
        "(the plant 0.2 ms late)\n"
        "2026-01-01 10:00:00,200 plant ERROR plant: failed\n"
        'Traceback (most recent call last):\n  File "x.py", line 1\nValueError: logged\n'
    )
    output = service_output.ServiceOutput("plant", out, err)
    shown = output.poll()
    assert [(s.level, s.text) for s in shown] == [
        ("WARNING", "tick 7: deadline missed by T1, T3 (the plant 0.2 ms late)"),
        ("ERROR", "plant: failed"),
    ]
    assert farm_watch.deadline_misses_in(shown[0].text) == 2
    assert output.events["ready"]["pid"] == 1
    with open(err, "a") as handle:  # an uncaught crash: its exception's line; a half line waits
        handle.write("Traceback (most recent call last):\n  File \"y.py\"\nKeyError: 'T9'\nWARN")
    with open(out, "a") as handle:
        handle.write('{"event": "finished", "ticks": 5}\n')
    assert [(s.level, s.text) for s in output.poll()] == [("ERROR", "KeyError: 'T9'")]
    assert output.events["finished"]["ticks"] == 5
    assert output.poll() == []
    assert service_output.classify_log_line("WARNING:  uvicorn says") == ("WARNING", "uvicorn says")


def _farm_state(tick: int, misses: int | None, p50_ms: float | None, max_ms: float | None):
    from windfarm_apc.base.protocol import FarmState, TurbineSummary

    return FarmState(
        farm_id="f1",
        tick=tick,
        time_s=0.1 * tick,
        reference_w=9e6,
        reference_source="scenario",
        total_power_w=8.9e6,
        error_w=0.1e6,
        integrator_w=0.0,
        n_saturated=1,
        live_turbines=("T1", "T2"),
        turbines=tuple(
            TurbineSummary(
                turbine_id=t,
                p_gen_w=4.45e6,
                p_dem_w=4.5e6,
                saturated=t == "T2",
                mode="track",
                last_seen_s=0.1 * tick,
            )
            for t in ("T1", "T2")
        ),
        deadline_misses=misses,
        loop_latency_p50_ms=p50_ms,
        loop_latency_max_ms=max_ms,
    )


def test_farm_watch_reads_misses_and_latency_from_the_farm_state_alone() -> None:
    watch = farm_watch.FarmWatch("tcp/127.0.0.1:1", "f1", ["T1", "T2"], dt_s=0.1, realtime=True)
    assert watch.status() == farm_watch.FarmStatus()  # nothing heard yet
    for tick in range(100):  # 10 s of ticks: the window keeps the last 5 s (ticks 50..99)
        slow = {10: 100.0, 97: 40.0}.get(tick, 0.0)  # a slow turbine: before, in the window
        watch.take(_farm_state(tick, 0, 2.0 if tick % 4 else 3.0, 5.0 + slow))
    status = watch.status()
    assert status.deadline_misses == 0  # the agents reported no miss: 0, not unknown
    assert (status.time_s, status.n_saturated, status.n_turbines) == (pytest.approx(9.9), 1, 2)
    assert status.latency_ms == (pytest.approx(2.0), pytest.approx(45.0))
    assert terminal.status_text(status).endswith("deadline misses 0 | loop p50 2.0 / p99 45.0 ms")
    watch.take(_farm_state(100, 7, 3.0, 4.0))
    watch.take(_farm_state(98, 5, 3.0, 4.0))  # an older state: the newest one's count stays
    assert watch.status().deadline_misses == 7
    # a lockstep farm reports no deadlines: its status line shows none
    lockstep = farm_watch.FarmWatch("tcp/127.0.0.1:1", "f1", ["T1"], dt_s=0.1, realtime=False)
    lockstep.take(_farm_state(3, None, None, None))
    assert lockstep.status().deadline_misses is None and lockstep.status().latency_ms is None
    with pytest.raises(ValueError, match="dt_s"):
        farm_watch.FarmWatch("tcp/127.0.0.1:1", "f1", ["T1"], dt_s=0.0, realtime=True)


def test_loop_latency_window_starts_again_when_farm_time_goes_back() -> None:
    window = farm_watch.LoopLatencyWindow(window_s=1.0)
    assert window.summary_ms() is None
    for tick in range(20):
        window.add(0.1 * tick, 3.0, 8.0 if tick < 9 else 6.0)
    assert window.summary_ms() == (3.0, 6.0)  # the ticks of the last second only
    window.add(0.0, 1.0, 2.0)  # the plant started again
    assert window.summary_ms() == (1.0, 2.0)
    window.add(0.1, -0.5, -0.2)  # clocks of two machines a hair apart: no negative latency
    assert window.summary_ms() == (0.0, 2.0)


def test_live_line_in_place_on_a_terminal_and_every_10_s_elsewhere() -> None:
    now = [0.0]
    tty, log = io.StringIO(), io.StringIO()
    on_tty = progress.LiveLine(tty, tty=True, clock=lambda: now[0])
    in_log = progress.LiveLine(log, tty=False, clock=lambda: now[0])
    for step in range(25):
        now[0] = step * 0.5
        on_tty.show(f"a{step}")
        in_log.show(f"b{step}")
    assert tty.getvalue() == "".join(f"\r\x1b[Ka{s}" for s in range(0, 25, 2))
    assert log.getvalue() == "b0\nb20\n"
    on_tty.close()
    assert tty.getvalue().endswith("\r\x1b[K")


def test_progress_reports_cases_and_simulated_time() -> None:
    now = [0.0]
    stream = io.StringIO()
    with progress.Progress("paper", stream=stream, tty=True, clock=lambda: now[0]) as shown:
        shown.step("case 1/10 (case 0 TI 5 %)")
        for tick in range(100):
            now[0] = tick * 0.05
            shown.simulated(tick * 6.0, 600.0)
    frames = stream.getvalue().split("\r\x1b[K")
    assert frames[1] == "paper: case 1/10 (case 0 TI 5 %) [0 s]"
    assert "paper: case 1/10 (case 0 TI 5 %) 120/600 s simulated (20 %) [1 s]" in frames
    assert len(frames) <= 2 + 5 + 1  # at most one a second, then erased
    log = io.StringIO()
    now[0] = 0.0
    quiet = progress.Progress("bench control", stream=log, tty=False, clock=lambda: now[0])
    quiet.step("run 1/4")
    now[0] = 5.0
    quiet.step("run 2/4")
    now[0] = 10.0
    quiet.step("run 3/4")
    now[0] = 19.0
    quiet.step("run 4/4")
    assert log.getvalue() == "bench control: run 3/4 [10 s]\n"  # none in the first 10 s
