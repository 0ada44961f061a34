"""What the farm's speed benchmarks share: the services' processes by kind, their CPU time and
resident memory (psutil), their JSON events, the machine's stall probes and which deadline
misses a stall of the machine explains.

Used by ``windfarm-apc bench scale`` (``bench/scale.py``) and
``windfarm_apc/tools/bench/networked.py``.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

import psutil

# the module a service process runs -> its kind in the reports
SERVICE_KINDS = {
    "windfarm_apc_services.plant": "plant",
    "windfarm_apc_services.turbine_agent": "agent",
    "windfarm_apc_services.farm_controller": "farm_controller",
    "windfarm_apc_services.telemetry": "telemetry",
    "windfarm_apc_services.tso_api": "tso_api",
}

# A missed tick is put down to the machine when a stall of the machine (stall_probe) ended
# between ``STALL_WINDOW_S`` before the tick's readings went out and the tick's deadline: the
# plant catches up on its fixed schedule, so a 70 ms stall at dt 0.02 s costs about 4 ticks.
STALL_WINDOW_S = 0.2


def load() -> list[float]:
    """The machine's load average (1, 5, 15 min)."""
    return [round(x, 2) for x in os.getloadavg()]


def process_kind(cmdline: list[str] | None) -> str | None:
    """The service kind of a process from its command line (``-m windfarm_apc_services.X``)."""
    command = " ".join(cmdline or [])
    for module, kind in SERVICE_KINDS.items():
        if f"-m {module}" in command:
            return kind
    return None


def service_processes(root: psutil.Process | None = None) -> dict[int, tuple[str, psutil.Process]]:
    """Every farm service process (pid -> (kind, process)): the descendants of ``root``, or
    every process of this machine without it."""
    if root is not None:
        candidates = root.children(recursive=True)
    else:
        candidates = list(psutil.process_iter())
    found = {}
    for process in candidates:
        try:
            kind = process_kind(process.cmdline())
        except psutil.Error:
            continue
        if kind is not None:
            found[process.pid] = (kind, process)
    return found


def cpu_s(process: psutil.Process) -> float:
    """User + system CPU seconds of a process so far."""
    times = process.cpu_times()
    return times.user + times.system


def finished_events(path: Path) -> list[dict]:
    """The ``{"event": "finished", ...}`` lines a service printed."""
    return events(path, "finished")


def events(path: Path, name: str) -> list[dict]:
    """The JSON event lines named ``name`` in a service's stdout file."""
    found = []
    prefix = f'{{"event": "{name}"'
    try:
        text = Path(path).read_text(errors="replace")
    except OSError:
        return found
    for line in text.splitlines():
        if line.startswith(prefix):
            try:
                found.append(json.loads(line))
            except json.JSONDecodeError:  # a line still being written
                pass
    return found


class CpuSampler:
    """CPU time of this process (router + recorder) and of every farm service over a window of a
    run (from ``start_s`` after the sampler starts, for ``window_s``), as CPU seconds per wall
    second, the mean over the processes of a kind; one thread, psutil."""

    def __init__(self, start_s: float = 2.0, window_s: float = 3.0) -> None:
        self.start_s, self.window_s = start_s, window_s
        self.result: dict[str, float] = {}
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        time.sleep(self.start_s)
        me = psutil.Process()
        services = service_processes()
        try:
            before = {pid: cpu_s(p) for pid, (_, p) in services.items()}
            me_before, wall_before = cpu_s(me), time.perf_counter()
            time.sleep(self.window_s)
            after = {pid: cpu_s(p) for pid, (_, p) in services.items()}
            me_after, wall = cpu_s(me), time.perf_counter() - wall_before
        except psutil.Error:  # the run ended inside the window: no figure
            return
        shares: dict[str, list[float]] = {}
        for pid, (name, _) in services.items():
            shares.setdefault(name, []).append((after[pid] - before[pid]) / wall)
        self.result = {name: round(statistics.mean(v), 3) for name, v in shares.items()}
        self.result["router_and_recorder"] = round((me_after - me_before) / wall, 3)
        total_s = sum(after.values()) - sum(before.values()) + me_after - me_before
        self.result["total"] = round(total_s / wall, 3)

    def join(self) -> dict[str, float]:
        self._thread.join()
        return self.result


class StallProbes:
    """One stall probe (``windfarm_apc.tools.stall_probe``) pinned to each CPU of this process,
    for ``duration_s``, each writing its stalls to a file in ``folder`` (read after it stopped:
    a pipe read only at the end could fill up on a stalling machine and block the probe).
    A context manager; ``stalls()`` after it closed."""

    def __init__(self, folder: Path, duration_s: float) -> None:
        self.folder = Path(folder)
        self.duration_s = duration_s
        self.cpus = sorted(os.sched_getaffinity(0))
        self.paths = [self.folder / f"stall-probe-{cpu}.out" for cpu in self.cpus]
        self._probes: list[subprocess.Popen] = []

    def __enter__(self) -> StallProbes:
        self.folder.mkdir(parents=True, exist_ok=True)
        for cpu, path in zip(self.cpus, self.paths):
            with open(path, "w") as out:
                self._probes.append(
                    subprocess.Popen(
                        [
                            sys.executable,
                            "-m",
                            "windfarm_apc.tools.stall_probe",
                            "--cpu",
                            str(cpu),
                            "--duration",
                            str(self.duration_s),
                        ],
                        stdout=out,
                        text=True,
                    )
                )
        return self

    def __exit__(self, *exc) -> None:
        for probe in self._probes:
            if probe.poll() is None:
                probe.terminate()
        for probe in self._probes:
            probe.wait()

    @property
    def realtime_priority(self) -> bool | None:
        """Whether every probe runs at real-time priority (None: not started)."""
        if not self._probes:
            return None
        try:
            return all(os.sched_getscheduler(probe.pid) == os.SCHED_FIFO for probe in self._probes)
        except OSError:  # a probe already gone
            return None

    def stalls(self) -> list[dict]:
        found = []
        for path in self.paths:
            for line in path.read_text().splitlines():
                try:
                    found.append(json.loads(line))
                except json.JSONDecodeError:
                    pass
        return found


def agents_deadline_misses(finished: dict[str, dict]) -> dict:
    """The agents' own deadline misses (each agent counts the ticks it stepped without the farm
    controller's demand of the tick) from their ``finished`` events, by service name
    (``turbine-<id>``): the total and each agent's; ``None`` for an agent that reported none."""
    per_agent = {
        name: event.get("deadline_misses")
        for name, event in finished.items()
        if name.startswith("turbine-")
    }
    counts = [m for m in per_agent.values() if m is not None]
    total = sum(counts) if counts and len(counts) == len(per_agent) else None
    return {"total": total, "per_agent": per_agent}


def attribute_misses(plant_stats: dict, stalls: list[dict], dt_s: float) -> dict:
    """The plant's missed ticks split into those a machine stall explains and the others."""
    start_s = plant_stats.get("start_wall_clock_s")
    explained, unexplained = [], []
    for tick, _lateness_ms in plant_stats.get("missed_ticks") or []:
        if start_s is None:
            unexplained.append(tick)
            continue
        due_s = start_s + (tick + 1) * dt_s
        hit = any(due_s - dt_s - STALL_WINDOW_S <= s["end_wall_s"] <= due_s + 0.05 for s in stalls)
        (explained if hit else unexplained).append(tick)
    return {"explained": explained, "unexplained": unexplained}
