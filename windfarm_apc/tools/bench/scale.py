"""``windfarm-apc bench scale``: the networked farm in real time at N turbines, for N in a list.

For each N: ``windfarm-apc up --layout SPEC --viewer none --no-api`` (``--layout-kind grid``,
the default: the squarest ``grid:RxC`` of N turbines at 7 D, a row at 5 D when N has no such
grid; ``row``: a row of N at 5 D as ``--turbines N``; each turbine agent its own process, the
embedded router on a free port, mutual TLS with access control unless ``--insecure``) runs for ``--wall-s`` seconds of wall time once every service is ready,
and is stopped with SIGINT as an operator would. Measured:

- start-up: seconds from the launch of ``up`` to each service's ``ready`` event, the last of
  them (every agent, the plant and the farm controller ready) and the plant's first tick;
- the agents' figures at the stop (each steps its own turbine on the farm's schedule): deadline
  misses (a tick whose demand was not at the agent by its deadline, of ticks x N), loop latency
  p50 / p99 (an agent's status k sent to the farm controller's demand k sent), each missed tick
  put down to a stall of the machine (stall probes on every CPU) or not;
- CPU per tick by process kind (plant, agent, farm controller, telemetry, and ``up`` itself:
  the embedded router, the launcher and its status watch), from psutil's CPU times over the
  measurement window (``--wall-s`` after a settling of ``SETTLE_S``), per process and summed
  over the processes of a kind;
- resident memory by process kind (psutil, sampled every ``RSS_PERIOD_S``; the largest);
- messages received per tick by the services (the decoders' counts at the stop, over the ticks)
  and messages per agent per tick (what each agent received and sent, over its ticks; the
  design's target is at most 2.2: status out, demand in, and once per flow step its samples
  out and its winds in);
- tracking: RMS of reference - farm power from the run's trace after ``WARMUP_S``.

Writes DIR/scale.json, DIR/scale.md and DIR/scale.png (cost against N), and keeps each run's
folder (logs, trace) under DIR/runs/nN. The machine's load (``uptime``) is recorded before and
after each size: the machine is shared, read the numbers with it.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path

from windfarm_apc.base.quantities import positive_arg

SETTLE_S = 5.0  # after every service is ready, before the measurement window
RSS_PERIOD_S = 2.0
WARMUP_S = 10.0  # farm time left out of the tracking RMS
STARTUP_TIMEOUT_S = 420.0  # a loaded machine starts a hundred agents slowly
STOP_TIMEOUT_S = 90.0
KINDS = ("plant", "agent", "farm_controller", "telemetry", "up")

TARGETS = {
    "n": 100,
    "deadline_miss_fraction_max": 0.001,
    "loop_latency_p99_ms_max": 50.0,
    "agent_rss_mb_max": 80.0,
    "messages_per_agent_per_tick_max": 2.2,
    "startup_all_ready_s_max": 60.0,
    "farm_controller_cpu_ms_per_tick_max": 5.0,
}

DEFINITIONS = {
    "startup_all_ready_s": "launch of up to the last ready event of the plant, the farm "
    "controller and every agent",
    "deadline_miss_fraction": "ticks an agent stepped without the farm controller's demand of "
    "the tick (not in by its deadline) / the ticks the agents stepped, over the whole run",
    "loop_latency_ms": "an agent's status k sent to the farm controller's demand k sent (p50: "
    "the median of the agents' medians; p99, max: the largest of theirs)",
    "messages_per_agent_per_tick": "messages an agent received (decoded) and sent over its "
    "run / its ticks; the median over the agents (max: the largest)",
    "cpu_ms_per_tick": "CPU (user + system) over the window / ticks in it; 'per_process' the "
    "mean over the processes of a kind, 'total' their sum; 'up' is the embedded router, the "
    "launcher and its status watch",
    "rss_mb": "largest resident set sampled, per process; per kind the largest and the median",
    "messages_received_per_tick": "messages the plant, the agents and the farm controller "
    "decoded over the run / ticks (the telemetry's not counted)",
    "tracking_rms_mw": f"RMS of reference - farm power from the trace after {WARMUP_S:g} s "
    f"(every tick when the trace is shorter than {2 * WARMUP_S:g} s)",
}


def uptime() -> str:
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True, timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""


def _ready_times(log_dir: Path, seen: dict[str, float], t0: float) -> None:
    from windfarm_apc.tools.farm_bench import events

    for path in sorted(log_dir.glob("*.out")):
        name = path.stem
        if name in seen or name == "up":
            continue
        if events(path, "ready"):
            seen[name] = time.monotonic() - t0


LAYOUT_KINDS = ("grid", "row")


def layout_for(n: int, kind: str = "grid") -> str:
    """The layout spec ``up`` runs at size ``n``: the squarest grid ``grid:RxC`` (R <= C,
    R x C = n) unless ``kind`` is ``row`` or n has no grid of two rows or more (``row:n``).
    A grid is what a real farm looks like; a row of 100 is 88 km long, and the plant keeps the
    wake and turbulence history of its whole length."""
    if kind not in LAYOUT_KINDS:
        raise ValueError(f"layout kind must be one of {', '.join(LAYOUT_KINDS)}, got {kind!r}")
    rows = max((r for r in range(2, int(n**0.5) + 1) if n % r == 0), default=1)
    if kind == "row" or rows == 1:
        return f"row:{n}"
    return f"grid:{rows}x{n // rows}"


def run_size(
    n: int,
    wall_s: float,
    out: Path,
    *,
    dt_s: float | None = None,
    insecure: bool = False,
    layout_kind: str = "grid",
) -> dict:
    """One size: ``up --layout layout_for(n)`` for ``wall_s`` of measurement; its figures."""
    import psutil

    from windfarm_apc.base.zenoh_config import free_tcp_port
    from windfarm_apc.tools.farm_bench import (
        StallProbes,
        attribute_misses,
        cpu_s,
        finished_events,
        load,
        service_processes,
    )

    run_dir = out / "runs" / f"n{n}"
    if run_dir.exists():
        import shutil

        shutil.rmtree(run_dir)
    run_dir.mkdir(parents=True)
    log_dir = run_dir / "logs"
    scheme = "tcp" if insecure else "tls"
    argv = [
        sys.executable,
        "-m",
        "windfarm_apc.tools.cli",
        "up",
        "--layout",
        layout_for(n, layout_kind),
        "--viewer",
        "none",
        "--no-api",
        "--run-dir",
        str(run_dir),
        "--router-listen",
        f"{scheme}/127.0.0.1:{free_tcp_port()}",
        "--status-interval",
        "3600",
    ]
    if insecure:
        argv.append("--insecure")
    if dt_s is not None:
        argv += ["--dt", repr(dt_s)]
    uptime_before, load_before = uptime(), load()
    ready: dict[str, float] = {}
    rss: dict[int, float] = {}
    kinds: dict[int, str] = {}
    result: dict = {
        "n": n,
        "layout": layout_for(n, layout_kind),
        "argv": argv[2:],
        "uptime_before": uptime_before,
    }
    probes = StallProbes(run_dir / "stalls", STARTUP_TIMEOUT_S + wall_s + STOP_TIMEOUT_S)
    with probes, open(run_dir / "up.stdout", "w") as up_out:
        t0 = time.monotonic()
        up = subprocess.Popen(
            argv,
            stdout=up_out,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        try:
            up_process = psutil.Process(up.pid)
            needed = {"plant", "farm-controller", *(f"turbine-T{i + 1}" for i in range(n))}
            while not needed <= set(ready):
                if up.poll() is not None:
                    raise RuntimeError(
                        f"bench scale: up --layout {layout_for(n, layout_kind)} exited ({up.returncode}) during "
                        f"start-up; see {run_dir / 'up.stdout'}"
                    )
                if time.monotonic() - t0 > STARTUP_TIMEOUT_S:
                    break  # measured as it is: the missing services are named
                if log_dir.is_dir():
                    _ready_times(log_dir, ready, t0)
                time.sleep(0.1)
            not_ready = sorted(needed - set(ready))
            all_ready_s = max(ready[name] for name in needed) if not not_ready else None
            time.sleep(SETTLE_S)
            services = service_processes(up_process)
            processes = {pid: p for pid, (_, p) in services.items()}
            kinds = {pid: kind for pid, (kind, _) in services.items()}
            processes[up.pid], kinds[up.pid] = up_process, "up"
            before = {pid: cpu_s(p) for pid, p in processes.items()}
            wall0 = time.perf_counter()
            end = time.monotonic() + wall_s
            while time.monotonic() < end:
                for pid, p in processes.items():
                    try:
                        rss[pid] = max(rss.get(pid, 0.0), p.memory_info().rss / 1e6)
                    except psutil.Error:
                        pass
                time.sleep(min(RSS_PERIOD_S, max(0.0, end - time.monotonic())))
            after = {}
            for pid, p in processes.items():
                try:
                    after[pid] = cpu_s(p)
                except psutil.Error:
                    pass
            window_s = time.perf_counter() - wall0
            # without it the probes starve on a full machine and "explain" the farm's misses
            result["stall_probes_realtime_priority"] = probes.realtime_priority
        finally:
            if up.poll() is None:
                up.send_signal(signal.SIGINT)
            try:
                up.wait(STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                up.kill()
                up.wait()
    result["exit_code"] = up.returncode
    result["uptime_after"] = uptime()
    result["load_before"], result["load_after"] = load_before, load()
    plant = (finished_events(log_dir / "plant.out") or [{}])[-1]
    dt = plant.get("dt_s") or dt_s or 0.1
    ticks_in_window = window_s / dt
    cpu_by_kind: dict[str, list[float]] = {}
    for pid, cpu in after.items():
        cpu_by_kind.setdefault(kinds[pid], []).append((cpu - before[pid]) / ticks_in_window * 1e3)
    rss_by_kind: dict[str, list[float]] = {}
    for pid, mb in rss.items():
        rss_by_kind.setdefault(kinds[pid], []).append(mb)
    stalls = probes.stalls()
    ticks = plant.get("ticks") or 0
    # each agent steps its own turbine and counts its own misses (services/turbine_agent)
    agents = [
        event
        for path in sorted(log_dir.glob("turbine-*.out"))
        for event in finished_events(path)[-1:]
    ]
    misses = sum(a.get("deadline_misses") or 0 for a in agents) if agents else None
    agent_ticks = sum(a.get("ticks") or 0 for a in agents)
    missed = sorted({tuple(m) for a in agents for m in a.get("missed_ticks") or []})
    attributed = attribute_misses(
        {"start_wall_clock_s": plant.get("start_wall_clock_s"), "missed_ticks": missed},
        stalls,
        dt,
    )
    latencies = [
        a["loop_latency_ms"] for a in agents if (a.get("loop_latency_ms") or {}).get("count")
    ]
    received = 0
    for path in log_dir.glob("*.out"):
        if path.stem in ("plant", "farm-controller") or path.stem.startswith("turbine-"):
            for event in finished_events(path)[-1:]:
                received += (event.get("decoder") or {}).get("accepted", 0)
    # per agent per tick: what it received (its demands, the flow's winds) and what it sent
    # (its statuses and samples)
    agent_messages = [
        ((a.get("decoder") or {}).get("accepted", 0) + (a.get("messages_published") or 0))
        / a["ticks"]
        for a in agents
        if a.get("ticks")
    ]
    result.update(
        {
            "dt_s": dt,
            "startup": {
                "all_ready_s": None if all_ready_s is None else round(all_ready_s, 2),
                "not_ready": not_ready,
                "services_ready": len(ready),
                "plant_ready_s": ready.get("plant"),
                "farm_controller_ready_s": ready.get("farm-controller"),
                "first_agent_ready_s": round(
                    min((v for k, v in ready.items() if k.startswith("turbine-")), default=-1), 2
                ),
                "telemetry_ready_s": ready.get("telemetry"),
            },
            "window_s": round(window_s, 2),
            "ticks": ticks,
            "deadline_misses": misses,
            # over the ticks the agents stepped: a plant that overruns steps fewer than they do
            "deadline_miss_fraction": (misses / agent_ticks)
            if agent_ticks and misses is not None
            else None,
            "missed_ticks_reported": len(missed),
            "missed_ticks_during_machine_stalls": len(attributed["explained"]),
            "missed_ticks_not_explained": len(attributed["unexplained"]),
            "machine_stalls": len(stalls),
            "machine_stall_max_ms": max((s["gap_ms"] for s in stalls), default=0.0),
            "overruns": plant.get("overruns"),
            "max_lateness_ms": plant.get("max_lateness_ms"),
            # status k sent -> the farm controller's demand k sent, per agent: the median of
            # the agents' medians, the largest of their p99 and max
            "loop_latency_ms": {
                "p50": round(statistics.median(x["p50"] for x in latencies), 2),
                "p99": round(max(x["p99"] for x in latencies), 2),
                "max": round(max(x["max"] for x in latencies), 2),
                "count": sum(x["count"] for x in latencies),
            }
            if latencies
            else None,
            "messages_per_agent_per_tick": round(statistics.median(agent_messages), 3)
            if agent_messages
            else None,
            "messages_per_agent_per_tick_max": round(max(agent_messages), 3)
            if agent_messages
            else None,
            "cpu_ms_per_tick": {
                kind: {
                    "per_process": round(statistics.mean(values), 3),
                    "total": round(sum(values), 3),
                    "processes": len(values),
                }
                for kind, values in sorted(cpu_by_kind.items())
            },
            "cpu_ms_per_tick_total": round(sum(sum(v) for v in cpu_by_kind.values()), 2),
            "rss_mb": {
                kind: {
                    "max": round(max(values), 1),
                    "median": round(statistics.median(values), 1),
                    "total": round(sum(values), 1),
                }
                for kind, values in sorted(rss_by_kind.items())
            },
            "messages_received_per_tick": round(received / ticks, 1) if ticks else None,
            "tracking": _tracking(run_dir),
        }
    )
    return result


def _tracking(run_dir: Path) -> dict | None:
    path = run_dir / "trace.parquet"
    if not path.exists():
        return None
    try:
        from windfarm_apc.base import trace
        from windfarm_apc.base.metrics import summarise

        table = trace.read_trace(path)
        warmup_s = WARMUP_S
        if trace.farm_series(table, "time_s").max(initial=0.0) < 2 * WARMUP_S:
            warmup_s = 0.0  # a short run (a test): every tick
        summary = summarise(table, warmup_s=warmup_s)
    except (ValueError, OSError, KeyError) as error:
        return {"error": str(error)[:300]}
    return {
        "rms_error_mw": summary["rms_error_mw"],
        "mean_reference_mw": summary["mean_reference_mw"],
        "mean_power_mw": summary["mean_power_mw"],
        "farm_time_s": summary["duration_s"],
        "warmup_s": warmup_s,
    }


def checks(sizes: list[dict]) -> dict:
    """The targets at N = TARGETS['n'] (when it ran)."""
    run = next((r for r in sizes if r["n"] == TARGETS["n"]), None)
    if run is None:
        return {}
    p99 = (run.get("loop_latency_ms") or {}).get("p99")
    fraction = run.get("deadline_miss_fraction")
    agent_rss = (run["rss_mb"].get("agent") or {}).get("max")
    farm_cpu = (run["cpu_ms_per_tick"].get("farm_controller") or {}).get("per_process")
    return {
        "deadline_misses_le_0.1_pct": fraction is not None
        and fraction <= TARGETS["deadline_miss_fraction_max"],
        "loop_latency_p99_le_50_ms": p99 is not None and p99 <= TARGETS["loop_latency_p99_ms_max"],
        "agent_rss_le_80_mb": agent_rss is not None and agent_rss <= TARGETS["agent_rss_mb_max"],
        "all_ready_le_60_s": run["startup"]["all_ready_s"] is not None
        and run["startup"]["all_ready_s"] <= TARGETS["startup_all_ready_s_max"],
        "farm_controller_cpu_le_5_ms_per_tick": farm_cpu is not None
        and farm_cpu <= TARGETS["farm_controller_cpu_ms_per_tick_max"],
        "messages_per_agent_per_tick_le_2.2": run.get("messages_per_agent_per_tick") is not None
        and run["messages_per_agent_per_tick"] <= TARGETS["messages_per_agent_per_tick_max"],
    }


def _fmt(value, spec: str = ".3g") -> str:
    return "-" if value is None else format(value, spec)


def markdown(report: dict) -> str:
    lines = [
        f"# bench scale ({report['command']})",
        "",
        f"Machine: {report['machine']['cpus']} CPUs, {report['machine']['uptime_at_start']}",
        "",
        "| N (layout) | ready [s] | misses | miss % | unexplained missed ticks | latency p50 / p99 [ms] "
        "| CPU ms/tick: plant | agent (each) | farm ctrl | telemetry | up (router) | total "
        "| RSS MB: agent | plant | farm ctrl | msgs/tick | msgs/agent/tick | RMS [MW] | load |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in report["sizes"]:
        cpu = r["cpu_ms_per_tick"]
        rss = r["rss_mb"]
        latency = r.get("loop_latency_ms") or {}
        fraction = r.get("deadline_miss_fraction")
        tracking = r.get("tracking") or {}

        def c(kind: str, key: str = "per_process", cpu=cpu) -> str:
            return _fmt((cpu.get(kind) or {}).get(key), ".2f")

        def m(kind: str, rss=rss) -> str:
            return _fmt((rss.get(kind) or {}).get("max"), ".0f")

        lines.append(
            f"| {r['n']} ({r.get('layout', '-')}) | {_fmt(r['startup']['all_ready_s'], '.1f')} "
            f"| {_fmt(r['deadline_misses'], 'd')} "
            f"| {_fmt(None if fraction is None else 100 * fraction, '.3f')} "
            f"| {r['missed_ticks_not_explained']} "
            f"| {_fmt(latency.get('p50'), '.1f')} / {_fmt(latency.get('p99'), '.1f')} "
            f"| {c('plant')} | {c('agent')} | {c('farm_controller')} | {c('telemetry')} "
            f"| {c('up')} | {r['cpu_ms_per_tick_total']:.1f} "
            f"| {m('agent')} | {m('plant')} | {m('farm_controller')} "
            f"| {_fmt(r['messages_received_per_tick'], '.0f')} "
            f"| {_fmt(r.get('messages_per_agent_per_tick'), '.2f')} "
            f"| {_fmt(tracking.get('rms_error_mw'), '.3f')} "
            f"| {' '.join(str(x) for x in r['load_before'])} |"
        )
    lines += ["", "Definitions:", ""]
    lines += [f"- `{key}`: {text}" for key, text in report["definitions"].items()]
    if report.get("checks"):
        lines += ["", f"Targets at N = {TARGETS['n']}:", ""]
        lines += [
            f"- {name}: {'met' if ok else 'NOT met'}" for name, ok in report["checks"].items()
        ]
    return "\n".join(lines) + "\n"


def plot(report: dict, path: Path) -> None:
    from windfarm_apc.tools.plotting import plt

    sizes = report["sizes"]
    ns = [r["n"] for r in sizes]
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.2))
    ax = axes[0]
    for kind in KINDS:
        values = [(r["cpu_ms_per_tick"].get(kind) or {}).get("total") for r in sizes]
        if any(v is not None for v in values):
            ax.plot(ns, [v if v is not None else float("nan") for v in values], "o-", label=kind)
    ax.plot(ns, [r["cpu_ms_per_tick_total"] for r in sizes], "k--", label="all")
    dt_ms = 1e3 * sizes[0]["dt_s"]
    cpus = report["machine"]["cpus"] or 1
    ax.axhline(dt_ms * cpus, color="grey", lw=0.8, ls=":", label=f"{cpus} CPUs x dt")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("turbines N")
    ax.set_ylabel("CPU per tick [ms] (all processes of a kind)")
    ax.legend(fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    ax = axes[1]
    for key, style in (("p50", "o-"), ("p99", "s-")):
        ax.plot(
            ns,
            [(r.get("loop_latency_ms") or {}).get(key) or float("nan") for r in sizes],
            style,
            label=f"loop latency {key}",
        )
    ax.axhline(dt_ms, color="grey", lw=0.8, ls=":", label="dt")
    ax.set_xscale("log")
    ax.set_xlabel("turbines N")
    ax.set_ylabel("loop latency [ms]")
    ax.grid(True, which="both", alpha=0.3)
    twin = ax.twinx()
    twin.plot(
        ns,
        [100 * (r.get("deadline_miss_fraction") or 0.0) for r in sizes],
        "r^--",
        label="deadline misses",
    )
    twin.set_ylabel("deadline misses [% of commands]", color="r")
    ax.legend(fontsize=8, loc="upper left")
    ax = axes[2]
    for kind in ("agent", "plant", "farm_controller", "telemetry", "up"):
        values = [(r["rss_mb"].get(kind) or {}).get("max") for r in sizes]
        if any(v is not None for v in values):
            ax.plot(ns, [v if v is not None else float("nan") for v in values], "o-", label=kind)
    ax2 = ax.twinx()
    ax2.plot(
        ns,
        [r["startup"]["all_ready_s"] or float("nan") for r in sizes],
        "k^--",
        label="all ready",
    )
    ax2.set_ylabel("start-up to all ready [s]")
    ax.set_xscale("log")
    ax.set_xlabel("turbines N")
    ax.set_ylabel("resident memory per process [MB] (largest)")
    ax.legend(fontsize=8, loc="upper left")
    ax.grid(True, which="both", alpha=0.3)
    fig.suptitle(
        "windfarm-apc up --layout (grid or row of N), real time, dt {sizes[0]['dt_s']:g} s, "
        f"{report['wall_s']:g} s per size",
        fontsize=11,
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _sizes(text: str) -> list[int]:
    try:
        sizes = [int(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--sizes must be comma-separated whole numbers, got {text!r}"
        ) from None
    if not sizes or any(n < 1 for n in sizes):
        raise argparse.ArgumentTypeError(f"--sizes must be turbine counts >= 1, got {text!r}")
    return sizes


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "scale",
        help="the networked farm in real time at N = 3, 10, 30, 100 turbines: deadline misses, "
        "latency, CPU and memory by process kind, start-up, tracking",
        description="For each N in --sizes run `windfarm-apc up --layout SPEC --viewer none "
        "--no-api` (a grid of N, or a row) in real time for --wall-s seconds once every service is ready; write "
        "DIR/scale.json, DIR/scale.md and DIR/scale.png (cost against N).",
    )
    parser.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    parser.add_argument(
        "--sizes", type=_sizes, default=[3, 10, 30, 100], metavar="N,N,...", help="(3,10,30,100)"
    )
    parser.add_argument(
        "--wall-s",
        type=positive_arg,
        default=60.0,
        metavar="S",
        help="seconds of measurement per size, after start-up (60)",
    )
    parser.add_argument("--dt", type=positive_arg, default=None, metavar="S", help="time step")
    parser.add_argument(
        "--insecure", action="store_true", help="plain TCP, no access control (default: TLS)"
    )
    parser.add_argument(
        "--layout-kind",
        choices=LAYOUT_KINDS,
        default="grid",
        help="grid: the squarest grid of N at 7 D (a row when N has none); row: N in a row at 5 D",
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    started = time.perf_counter()
    command = (
        f"windfarm-apc bench scale --out {args.out} --sizes {','.join(map(str, args.sizes))} "
        f"--wall-s {args.wall_s:g}"
        + (f" --dt {args.dt:g}" if args.dt else "")
        + (" --insecure" if args.insecure else "")
        + (f" --layout-kind {args.layout_kind}" if args.layout_kind != "grid" else "")
    )
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    from windfarm_apc.tools.farm_bench import load

    report = {
        "command": command,
        "machine": {
            "python": platform.python_version(),
            "cpus": os.cpu_count(),
            "machine": platform.machine(),
            "uptime_at_start": uptime(),
            "load_at_start": load(),
        },
        "wall_s": args.wall_s,
        "targets": TARGETS,
        "definitions": DEFINITIONS,
        "sizes": [],
    }
    for n in args.sizes:
        t = time.perf_counter()
        result = run_size(
            n, args.wall_s, out, dt_s=args.dt, insecure=args.insecure, layout_kind=args.layout_kind
        )
        report["sizes"].append(result)
        latency = result.get("loop_latency_ms") or {}
        print(
            f"bench scale: N={n}: ready {_fmt(result['startup']['all_ready_s'], '.1f')} s "
            f"({result['startup']['services_ready']} services), misses "
            f"{result['deadline_misses']} of {result['ticks']} ticks x {n}, latency p50 "
            f"{_fmt(latency.get('p50'), '.1f')} p99 {_fmt(latency.get('p99'), '.1f')} ms, CPU "
            f"{result['cpu_ms_per_tick_total']:.1f} ms/tick, {time.perf_counter() - t:.0f} s",
            flush=True,
        )
        # written after every size: a long run interrupted keeps what it measured
        report["checks"] = checks(report["sizes"])
        report["machine"]["uptime_at_end"] = uptime()
        report["wall_time_s"] = round(time.perf_counter() - started, 1)
        (out / "scale.json").write_text(json.dumps(report, indent=1))
    (out / "scale.md").write_text(markdown(report))
    plot(report, out / "scale.png")
    print(
        f"bench scale: wrote {out / 'scale.json'}, {out / 'scale.md'}, {out / 'scale.png'} in "
        f"{report['wall_time_s']:.0f} s",
        flush=True,
    )
    return 0
