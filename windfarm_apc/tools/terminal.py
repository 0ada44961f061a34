"""``up``'s terminal for people (``--log-format text``, the default).

Three parts, each a pure function of what ``up`` knows plus the :class:`Terminal` that prints:

1. the start-up block (:func:`startup_lines`): what runs where (router, each service and its
   pid, the TSO API and its token with a curl to paste, the viewer), and the run folder;
2. one status line a second (:func:`status_text`, numbers from the farm state, read by
   ``farm_watch.FarmWatch``), in place on a terminal, else a line every ``status_interval_s``
   (10 s);
3. at the stop, a table (:func:`stop_table`): per service its exit code and key numbers, from
   the ``finished``/``stopped`` events it emitted, and where the full logs are.

The services' event lines and logs go to files in the run folder (``service_output``); their
warnings and errors come to stderr here, one line each, prefixed by the service's name.
"""

from __future__ import annotations

import shlex
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path

from windfarm_apc.tools.farm_watch import FarmStatus, FarmWatch, deadline_misses_in
from windfarm_apc.tools.launch_plan import UpSetup
from windfarm_apc.tools.process_supervision import Supervisor
from windfarm_apc.tools.processes import log_paths
from windfarm_apc.tools.progress import LiveLine
from windfarm_apc.tools.service_output import ServiceOutput

__all__ = ["Terminal", "key_numbers", "startup_lines", "status_text", "stop_table"]

STATUS_PERIOD_S = 1.0  # the status line's numbers are read (and shown on a tty) once a second
LABEL_WIDTH = 17


def _row(label: str, text: str) -> str:
    return f"  {label + ':':<{LABEL_WIDTH}} {text}"


# ---------------------------------------------------------------------------- start-up block


def viewer_text(setup: UpSetup) -> str:
    if setup.viewer is None:
        return "no viewer (--no-telemetry)"
    if setup.viewer == "web":
        return (
            f"http://127.0.0.1:{setup.web_port}/?url=rerun+http://127.0.0.1:"
            f"{setup.grpc_port}/proxy (open it in a browser)"
        )
    if setup.viewer == "spawn":
        return "the native rerun viewer, on this display"
    return "no viewer (--viewer none)"


def curl_example(setup: UpSetup, *, token_file=None, in_log: bool = False) -> str:
    """A curl that posts a set-point to the TSO API, ready to paste into a shell. ``in_log``:
    for a log, which never holds the token (it reads ``token_file``, or the environment)."""
    plan = setup.plan
    if setup.token_generated and not in_log:
        auth = shlex.quote(f"Authorization: Bearer {plan.api_token}")
    elif setup.token_generated and token_file is not None:
        auth = f'"Authorization: Bearer $(cat {shlex.quote(str(token_file))})"'
    else:
        auth = '"Authorization: Bearer $WINDFARM_APC_API_TOKEN"'
    return (
        f"curl -X POST http://{plan.api_host}:{plan.api_port}/v1/setpoints -H {auth} "
        "-H 'Content-Type: application/json' -d '{\"power_mw\": 8}'"
    )


def api_lines(setup: UpSetup) -> list[str]:
    """The TSO API's URL, its token (when generated here) and a curl line to paste."""
    plan = setup.plan
    url = f"http://{plan.api_host}:{plan.api_port}"
    if setup.token_generated:
        token = f"{plan.api_token} (generated; set WINDFARM_APC_API_TOKEN to choose one)"
    else:
        token = "the one in WINDFARM_APC_API_TOKEN"
    return [
        _row("TSO API", f"{url} (docs {url}/docs, state {url}/v1/farm)"),
        _row("API token", token),
        _row("try", curl_example(setup)),
    ]


def startup_lines(setup: UpSetup, pids: Mapping[str, int], router_pid: int | None) -> list[str]:
    """What runs where, in the order an operator reads it."""
    s = setup.scenario
    lines = [
        f"up: {s.name}: {s.n_turbines} turbines ({', '.join(s.turbine_ids)}), farm "
        f"{s.farm_id}, clock {setup.plan.clock}, dt {setup.dt_s:g} s"
    ]
    if setup.connect is None:
        lines.append(
            _row(
                "zenoh router",
                f"{setup.router_listen}, embedded (pid {router_pid}), "
                f"link lease {setup.lease_ms} ms",
            )
        )
    else:
        lines.append(_row("zenoh router", f"{setup.connect} (--connect)"))
    lines.append(_row("zenoh links", setup.security))
    for name, pid in pids.items():
        lines.append(_row(name, f"pid {pid}"))
    if "tso-api" in pids:
        lines.extend(api_lines(setup))
    else:
        why = "lockstep" if setup.plan.clock == "lockstep" else "--no-api"
        lines.append(_row("TSO API", f"none ({why})"))
    lines.append(_row("viewer", viewer_text(setup)))
    if setup.record is not None:
        lines.append(_row("recording", f"{setup.record} (open it with `rerun {setup.record}`)"))
    if setup.run_dir is not None:
        kept = (
            "every tick in trace.parts/, trace.parquet at a clean stop; "
            if setup.viewer is not None
            else ""
        )
        lines.append(_row("run folder", f"{setup.run_dir} ({kept}logs in logs/)"))
    lines.append(
        "Ctrl-C stops everything."
        if setup.plan.clock == "realtime"
        else "The run ends with its scenario; Ctrl-C stops it before."
    )
    return lines


# ---------------------------------------------------------------------------- status line


def status_text(status: FarmStatus, *, lockstep: bool = False) -> str:
    """One line: farm time, reference, power, saturated turbines, deadline misses, loop latency."""
    if status.time_s is None:
        head = "waiting for the farm's first state"
    else:
        head = (
            f"t {status.time_s:7.1f} s | ref {status.reference_mw:6.2f} MW | power "
            f"{status.power_mw:6.2f} MW | saturated {status.n_saturated}/{status.n_turbines}"
        )
    # None: no farm state yet, or lockstep (the plant waits for everyone: no deadlines)
    misses = "-" if status.deadline_misses is None else str(status.deadline_misses)
    if lockstep:
        loop = "loop: lockstep"
    elif status.latency_ms is None:
        loop = "loop -"
    else:
        loop = f"loop p50 {status.latency_ms[0]:.1f} / p99 {status.latency_ms[1]:.1f} ms"
    return f"{head} | deadline misses {misses} | {loop}"


# ---------------------------------------------------------------------------- stop table


def _count(value) -> str:
    return f"{value:,}".replace(",", " ") if isinstance(value, int) else str(value)


def key_numbers(events: Mapping[str, dict]) -> str:
    """A service's key numbers from its last ``finished``/``stopped``/``failed`` events."""
    parts: list[str] = []
    failed = events.get("failed")
    summary = events.get("finished") or events.get("stopped")
    if summary is not None:
        if summary.get("interrupted"):
            parts.append("stopped before its first tick")
        elif "ticks" in summary:
            kept = " kept" if "late_messages" in summary else ""
            parts.append(f"{_count(summary['ticks'])} ticks{kept}")
        misses = summary.get("deadline_misses")  # an agent's count, or a total per turbine
        if isinstance(misses, dict):
            misses = misses.get("total")
        if misses is not None:
            parts.append(f"deadline misses {misses}")
        latency = summary.get("loop_latency_ms") or {}
        if latency.get("p50") is not None:
            parts.append(f"loop latency p50 {latency['p50']:.1f} / p99 {latency['p99']:.1f} ms")
        for key, label in (
            ("overruns", "overruns"),
            ("missing_statuses", "missing statuses"),
            ("live_set_changes", "live-set changes"),
            ("frozen_ticks", "frozen ticks"),
            ("demand_fallbacks", "fallbacks"),
            ("late_demands", "late demands"),
            ("late_messages", "late messages"),
            ("queue_overflows", "queue overflows"),
        ):
            value = summary.get(key)
            if isinstance(value, dict):  # per turbine
                value = sum(v for v in value.values() if isinstance(v, int))
            if value:
                parts.append(f"{label} {_count(value)}")
        if summary.get("trace"):
            parts.append(f"trace {Path(summary['trace']).name}")
    if failed is not None:
        parts.append(f"failed: {str(failed.get('reason', ''))[:120]}")
    return ", ".join(parts) if parts else "-"


def stop_table(rows: Sequence[tuple[str, int | None, int, str]], log_dir: Path | None) -> list[str]:
    """Rows of (service, exit code or None if never started, restarts, key numbers)."""
    width = max([len("service"), *(len(name) for name, *_ in rows)])
    lines = [f"  {'service':<{width}}  exit  key numbers"]
    for name, code, restarts, numbers in rows:
        shown = "-" if code is None else str(code)
        again = f" (restarted {restarts}x)" if restarts else ""
        lines.append(f"  {name:<{width}}  {shown:>4}  {numbers}{again}")
    if log_dir is not None:
        lines.append(
            f"full logs: {log_dir}/ (<service>.out: events, <service>.err: log, "
            "up.log: the launcher's)"
        )
    return lines


# ---------------------------------------------------------------------------- the terminal


class Terminal:
    """Prints ``up``'s block, status line, the services' warnings and the stop table.

    ``out`` (stdout) gets the block, the status line and the table; ``err`` (stderr) the
    warnings and errors, each after erasing the status line so the two never mix.
    """

    def __init__(
        self,
        setup: UpSetup,
        supervisor: Supervisor,
        *,
        out=None,
        err=None,
        status_interval_s: float = 10.0,
        clock=None,
    ) -> None:
        import time

        self.setup = setup
        self.supervisor = supervisor
        self.out = out if out is not None else sys.stdout
        self.err = err if err is not None else sys.stderr
        self.clock = clock or time.monotonic
        self.line = LiveLine(
            self.out,
            tty_interval_s=STATUS_PERIOD_S,
            log_interval_s=status_interval_s,
            clock=self.clock,
        )
        self.watch: FarmWatch | None = None  # set once the bus is open
        self.outputs: dict[str, ServiceOutput] = {}
        self._read_at: float | None = None

    def print(self, text: str = "") -> None:
        self.line.clear()
        print(text, file=self.out, flush=True)
        self.line.restore()

    def notify(self, text: str, name: str = "up") -> None:
        """One line on stderr, prefixed by who says it."""
        self.line.clear()
        print(f"{name}: {text}", file=self.err, flush=True)
        self.line.restore()

    def startup(self, router_pid: int | None) -> None:
        for text in startup_lines(self.setup, self.supervisor.pids, router_pid):
            self.print(text)

    def _follow_outputs(self) -> None:
        log_dir = self.setup.log_dir
        if log_dir is None:
            return
        for name in self.supervisor.pids:  # the services started so far
            output = self.outputs.get(name)
            if output is None:
                output = self.outputs[name] = ServiceOutput(name, *log_paths(log_dir, name))
            for line in output.poll():
                if name.startswith("turbine-") and deadline_misses_in(line.text):
                    # the status line counts them (the farm state's sum of the agents' counts):
                    # at N = 100 the agents' lines would fill the terminal; each is in its log
                    continue
                self.notify(f"{line.level} {line.text}", name)

    def poll(self) -> None:
        """Each turn of up's loop: the services' new lines; once a second, the status line."""
        self._follow_outputs()
        now = self.clock()
        if self._read_at is not None and now - self._read_at < STATUS_PERIOD_S:
            return
        self._read_at = now
        if self.watch is None:
            return
        self.watch.poll()
        status = self.watch.status()
        if status.time_s is None and not self.line.tty:
            return  # a log gets its first line with the farm's first numbers
        self.line.show(status_text(status, lockstep=self.setup.plan.clock == "lockstep"))

    def finish(self) -> None:
        """After every child stopped: the last lines of their files, then the table."""
        self._follow_outputs()
        self.line.close()
        supervisor = self.supervisor
        if not supervisor.pids:  # nothing started (the router did not open): no table
            return
        rows = []
        for spec in supervisor.specs:
            output = self.outputs.get(spec.name)
            rows.append(
                (
                    spec.name,
                    supervisor.exit_codes.get(spec.name),
                    supervisor.restarts.get(spec.name, 0),
                    key_numbers(output.events) if output is not None else "-",
                )
            )
        for text in stop_table(rows, self.setup.log_dir):
            self.print(text)
