"""``windfarm-apc up``: the whole farm on one machine, supervised.

An embedded Zenoh router (or ``--connect`` to an existing one), then one child process per
service, each ``python -m services.<name> ...`` built from a :class:`ChildSpec`. The services are
listed once, in ``SERVICES``: each entry is a function of the :class:`LaunchPlan` returning the
specs of that service (one per turbine for the agents). A later service (TSO API, telemetry)
joins by appending one function to ``SERVICES``; ``run_networked`` uses ``FARM_SERVICES`` only
(the loop that makes the trace). The TSO API (real time only) gets the bearer token through its
environment; ``up`` generates one when ``WINDFARM_APC_API_TOKEN`` is not set and prints it with
a ``curl`` example.

The supervisor prints what runs where, reports a child that exits (with its code) and, with
``restart``, starts it again after a back-off. On SIGINT/SIGTERM it stops every child:
SIGTERM to all, wait up to ``STOP_GRACE_S``, SIGKILL whoever is left. Children run in their own
session (a terminal's Ctrl-C reaches the launcher only, which then stops them in order) and, on
Linux, get SIGTERM if the launcher itself dies.

Faults (a service cut off, a controller restarted): the embedded router announces the farm
network's link lease (``settings.DEFAULT_LEASE_MS``, or ``WINDFARM_APC_LEASE_MS``), as every
service does, so a service cut off is dropped within it. The farm controller keeps the last
valid reference in ``farm-controller-state.json`` in the run folder
(``WINDFARM_APC_STATE_FILE`` chooses another file), so a farm controller restarted by
``--restart`` keeps it.
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import math
import os
import secrets
import shlex
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from windfarm_apc.base import dtu10mw
from windfarm_apc.base.runtime import DEFAULT_LOCKSTEP_TIMEOUT_S, DEFAULT_SCENARIO, scenario_yaml
from windfarm_apc.base.scenario import Scenario, load_scenario
from windfarm_apc.base.settings import check_api_token

REPO_ROOT = Path(__file__).resolve().parents[2]  # the services run from the checkout

__all__ = [
    "FARM_SERVICES",
    "SERVICES",
    "STOP_GRACE_S",
    "Child",
    "ChildSpec",
    "LaunchPlan",
    "Supervisor",
    "farm_specs",
    "row_scenario",
    "run_up",
]

logger = logging.getLogger(__name__)

STOP_GRACE_S = 5.0  # a child gets this long after SIGTERM before SIGKILL
RESTART_BACKOFF_S = (1.0, 2.0, 5.0, 10.0)  # delays before successive restarts of one child
ROW_SPACING_D = 5.0  # --turbines N: a row at the study's spacing


@dataclass(frozen=True)
class LaunchPlan:
    """What every child is told: which scenario, which clock, where the router is."""

    scenario: str  # name or path, passed to every service as --scenario
    clock: str  # "lockstep" | "realtime"
    connect: str  # the Zenoh endpoint every child connects to
    turbine_ids: tuple[str, ...]
    farm_id: str | None = None
    lockstep_timeout_s: float = DEFAULT_LOCKSTEP_TIMEOUT_S
    log_level: str | None = None
    extra_args: tuple[str, ...] = ()  # appended to every farm service's command (e.g. --dt-s)
    api_host: str = "127.0.0.1"
    api_port: int | None = None  # the TSO API's port; None: no API
    api_token: str | None = field(default=None, repr=False)  # given to the API's environment
    # the telemetry service (live viewer and the run's trace); None: no telemetry
    telemetry_args: tuple[str, ...] | None = None
    # appended to the farm controller's command (e.g. --state-file)
    farm_controller_args: tuple[str, ...] = ()

    def common_args(self) -> list[str]:
        args = ["--scenario", self.scenario, "--clock", self.clock,
                "--zenoh-connect", self.connect,
                "--lockstep-timeout-s", repr(float(self.lockstep_timeout_s))]
        if self.farm_id is not None:
            args += ["--farm-id", self.farm_id]
        if self.log_level is not None:
            args += ["--log-level", self.log_level]
        return args + list(self.extra_args)


@dataclass(frozen=True)
class ChildSpec:
    """One child process: a name for the reports and the module with its arguments."""

    name: str
    module: str
    args: tuple[str, ...] = ()
    env: tuple[tuple[str, str], ...] = field(default=(), repr=False)  # added to the child's

    def argv(self, python: str = sys.executable) -> list[str]:
        return [python, "-m", self.module, *self.args]


def plant_specs(plan: LaunchPlan) -> list[ChildSpec]:
    return [ChildSpec("plant", "windfarm_apc_services.plant", tuple(plan.common_args()))]


def turbine_agent_specs(plan: LaunchPlan) -> list[ChildSpec]:
    return [
        ChildSpec(f"turbine-{t}", "windfarm_apc_services.turbine_agent",
                  tuple(plan.common_args() + ["--turbine-id", t]))
        for t in plan.turbine_ids
    ]


def farm_controller_specs(plan: LaunchPlan) -> list[ChildSpec]:
    return [ChildSpec("farm-controller", "windfarm_apc_services.farm_controller",
                      tuple(plan.common_args() + list(plan.farm_controller_args)))]


def tso_api_specs(plan: LaunchPlan) -> list[ChildSpec]:
    """The TSO API, in real time (a lockstep run ends; the API would not)."""
    if plan.api_port is None or plan.clock != "realtime":
        return []
    args = ["--scenario", plan.scenario, "--zenoh-connect", plan.connect,
            "--api-host", plan.api_host, "--api-port", str(plan.api_port)]
    if plan.farm_id is not None:
        args += ["--farm-id", plan.farm_id]
    if plan.log_level is not None:
        args += ["--log-level", plan.log_level]
    env = (("WINDFARM_APC_API_TOKEN", plan.api_token),) if plan.api_token else ()
    return [ChildSpec("tso-api", "windfarm_apc_services.tso_api", tuple(args), env)]


def telemetry_specs(plan: LaunchPlan) -> list[ChildSpec]:
    """The telemetry service: keeps every tick in the run folder, feeds the live viewer."""
    if plan.telemetry_args is None:
        return []
    farm_id = plan.farm_id or load_scenario(plan.scenario).farm_id
    args = ["--farm-id", farm_id, "--zenoh-connect", plan.connect]
    if plan.log_level is not None:
        args += ["--log-level", plan.log_level]
    if plan.clock == "lockstep":
        args += ["--stop-when-plant-leaves"]  # the run ends: finish the trace and exit
    return [ChildSpec("telemetry", "windfarm_apc_services.telemetry", tuple(args + list(plan.telemetry_args)))]


SpecBuilder = Callable[[LaunchPlan], list[ChildSpec]]
# The loop of the simulation: what run_networked starts.
FARM_SERVICES: list[SpecBuilder] = [plant_specs, turbine_agent_specs, farm_controller_specs]
# Everything `up` starts; later services append their builder here.
SERVICES: list[SpecBuilder] = [*FARM_SERVICES, tso_api_specs, telemetry_specs]


def farm_specs(plan: LaunchPlan, builders: Sequence[SpecBuilder] = FARM_SERVICES) -> list[ChildSpec]:
    return [spec for build in builders for spec in build(plan)]


# ---------------------------------------------------------------------------- children


def _parent_death_signal() -> Callable[[], None] | None:
    """A preexec function asking Linux to SIGTERM the child when this process dies."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl  # resolved here, not after fork
    except (OSError, AttributeError):
        return None
    pr_set_pdeathsig = 1
    sigterm = int(signal.SIGTERM)

    def preexec() -> None:
        prctl(pr_set_pdeathsig, sigterm)

    return preexec


_PREEXEC = _parent_death_signal()


@dataclass
class Child:
    """A running (or finished) child process of one spec."""

    spec: ChildSpec
    process: subprocess.Popen
    stdout_path: Path | None = None
    stderr_path: Path | None = None
    started_s: float = field(default_factory=time.monotonic)
    _files: list = field(default_factory=list, repr=False)

    @classmethod
    def start(cls, spec: ChildSpec, *, log_dir: Path | None = None, python: str = sys.executable,
              own_session: bool = True) -> Child:
        """Start ``spec``. With ``log_dir`` its stdout/stderr go to ``<name>.out``/``.err``
        there; without, the child shares this process's stdout and stderr."""
        files = []
        stdout_path = stderr_path = None
        stdout = stderr = None
        if log_dir is not None:
            stdout_path = Path(log_dir) / f"{spec.name}.out"
            stderr_path = Path(log_dir) / f"{spec.name}.err"
            stdout = open(stdout_path, "w")
            stderr = open(stderr_path, "w")
            files = [stdout, stderr]
        process = subprocess.Popen(
            spec.argv(python),
            cwd=REPO_ROOT,
            env={**os.environ, "PYTHONUNBUFFERED": "1", **dict(spec.env)},
            stdin=subprocess.DEVNULL,
            stdout=stdout,
            stderr=stderr,
            start_new_session=own_session,
            preexec_fn=_PREEXEC,
        )
        return cls(spec, process, stdout_path, stderr_path, _files=files)

    @property
    def pid(self) -> int:
        return self.process.pid

    def poll(self) -> int | None:
        return self.process.poll()

    def terminate(self) -> None:
        if self.process.poll() is None:
            try:
                self.process.send_signal(signal.SIGTERM)
            except ProcessLookupError:
                pass

    def stop(self, grace_s: float = STOP_GRACE_S) -> int:
        """Terminate, wait, kill. Returns the exit code."""
        self.terminate()
        try:
            self.process.wait(grace_s)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait(grace_s)
        self.close_files()
        return self.process.returncode

    def close_files(self) -> None:
        for handle in self._files:
            handle.close()
        self._files = []


def stop_all(children: Sequence[Child], grace_s: float = STOP_GRACE_S) -> dict[str, int]:
    """SIGTERM every child at once, wait for all up to ``grace_s``, SIGKILL the rest."""
    for child in children:
        child.terminate()
    deadline = time.monotonic() + grace_s
    for child in children:
        try:
            child.process.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            pass
    codes = {}
    for child in children:
        if child.process.poll() is None:
            logger.warning("%s (pid %d) did not stop within %g s: killing it",
                           child.spec.name, child.pid, grace_s)
            child.process.kill()
            child.process.wait(grace_s)
        child.close_files()
        codes[child.spec.name] = child.process.returncode
    return codes


# ---------------------------------------------------------------------------- scenarios


def row_scenario(scenario: Scenario, n_turbines: int) -> Scenario:
    """``scenario`` with its turbines replaced by a row of ``n_turbines`` (T1..TN).

    The row starts at the first turbine of the scenario and runs downwind, 5 rotor diameters
    apart (the study's spacing), so every turbine is waked by the one before it. The nominal
    distribution ``alpha`` is kept if it has N entries, else it becomes uniform.
    """
    if not isinstance(n_turbines, int) or isinstance(n_turbines, bool) or n_turbines < 1:
        raise ValueError(f"n_turbines must be an int >= 1, got {n_turbines!r}")
    data = scenario.model_dump()
    first = scenario.turbines[0]
    # Meteorological direction: wind from 270 deg blows towards +x.
    towards_rad = math.radians(270.0 - scenario.inflow.wind_direction_deg)
    spacing_m = ROW_SPACING_D * dtu10mw.ROTOR_DIAMETER_M
    data["turbines"] = [
        {"id": f"T{i + 1}",
         "x_m": round(first.x_m + i * spacing_m * math.cos(towards_rad), 6),
         "y_m": round(first.y_m + i * spacing_m * math.sin(towards_rad), 6)}
        for i in range(n_turbines)
    ]
    alpha = data["farm_controller"].get("alpha")
    if alpha is not None and len(alpha) != n_turbines:
        data["farm_controller"]["alpha"] = None
    if n_turbines != scenario.n_turbines:
        data["name"] = f"{scenario.name}-row{n_turbines}"[:64]
    return Scenario.model_validate(data)


# ---------------------------------------------------------------------------- supervisor


class Supervisor:
    """Starts the children, reports the ones that exit, restarts them if asked, stops them all."""

    def __init__(self, specs: Sequence[ChildSpec], *, restart: bool = False,
                 python: str = sys.executable, out=None) -> None:
        self.specs = list(specs)
        self.restart = restart
        self.python = python
        self.out = out if out is not None else sys.stdout
        self.children: dict[str, Child] = {}
        self.exit_codes: dict[str, int] = {}
        self.restarts: dict[str, int] = {}
        self._restart_at: dict[str, float] = {}

    def say(self, text: str) -> None:
        print(f"up: {text}", file=self.out, flush=True)

    def start_all(self) -> None:
        """Start every spec not started yet."""
        for spec in self.specs:
            if spec.name not in self.children:
                self._start(spec)

    def _start(self, spec: ChildSpec) -> None:
        child = Child.start(spec, python=self.python)
        self.children[spec.name] = child
        self.say(f"started {spec.name:<18} pid {child.pid:<7} {' '.join(spec.argv('python'))}")

    def running(self) -> list[Child]:
        return [c for c in self.children.values() if c.poll() is None]

    def poll_once(self, stopping: bool = False) -> None:
        """Report children that exited; schedule and perform restarts."""
        now = time.monotonic()
        for spec in self.specs:
            child = self.children.get(spec.name)
            if child is not None:
                code = child.poll()
                if code is None:
                    continue
                child.close_files()
                del self.children[spec.name]
                self.exit_codes[spec.name] = code
                uptime_s = now - child.started_s
                self.say(f"{spec.name} (pid {child.pid}) exited with code {code} "
                         f"after {uptime_s:.1f} s")
                if self.restart and not stopping:
                    n = self.restarts.get(spec.name, 0)
                    if uptime_s > 60.0:  # it ran fine for a while: start the back-off afresh
                        n = 0
                    delay_s = RESTART_BACKOFF_S[min(n, len(RESTART_BACKOFF_S) - 1)]
                    self.restarts[spec.name] = n + 1
                    self._restart_at[spec.name] = now + delay_s
                    self.say(f"restarting {spec.name} in {delay_s:g} s")
            elif spec.name in self._restart_at and not stopping and now >= self._restart_at[spec.name]:
                del self._restart_at[spec.name]
                self._start(spec)

    def pending_restarts(self) -> bool:
        return bool(self._restart_at)

    def stop(self, grace_s: float = STOP_GRACE_S) -> dict[str, int]:
        children = list(self.children.values())
        self._restart_at.clear()
        if children:
            self.say(f"stopping {len(children)} children (SIGTERM, then SIGKILL after {grace_s:g} s)")
        codes = stop_all(children, grace_s)
        for name, code in codes.items():
            self.exit_codes[name] = code
            self.say(f"{name} stopped with code {code}")
        self.children.clear()
        return codes


def run_up(
    *,
    scenario: str = DEFAULT_SCENARIO,
    n_turbines: int | None = None,
    clock: str = "realtime",
    connect: str | None = None,
    router_listen: str = "tcp/127.0.0.1:7447",
    restart: bool = False,
    duration_s: float | None = None,
    dt_s: float | None = None,
    lockstep_timeout_s: float = DEFAULT_LOCKSTEP_TIMEOUT_S,
    log_level: str | None = None,
    api_host: str = "127.0.0.1",
    api_port: int | None = 8000,
    telemetry: bool = True,
    viewer: str = "auto",
    record: str | Path | None = None,
    run_dir: str | Path | None = None,
    web_port: int = 9090,
    grpc_port: int = 9876,
    poll_s: float = 0.2,
    out=None,
) -> int:
    """The ``up`` command: returns the exit code (0 after a clean stop or a finished lockstep run;
    1 if a child failed and was not brought back)."""
    from windfarm_apc.base.zenoh_config import run_router, wait_for_endpoint
    from windfarm_apc.base.runtime import ServiceRunner

    out = out if out is not None else sys.stdout
    if clock not in ("realtime", "lockstep"):
        raise ValueError(f"clock must be 'realtime' or 'lockstep', got {clock!r}")
    if restart and clock == "lockstep":
        raise ValueError("--restart works in real time only: a restarted service cannot rejoin "
                         "a lockstep run")
    loaded = load_scenario(scenario)  # fail early, naming the file
    workdir = None
    scenario_arg = scenario
    if n_turbines is not None:
        loaded = row_scenario(loaded, n_turbines)
        workdir = tempfile.TemporaryDirectory(prefix="windfarm-up-")
        path = Path(workdir.name) / f"{loaded.name}.yaml"
        path.write_text(scenario_yaml(loaded))
        scenario_arg = str(path)
    extra: list[str] = []
    if duration_s is not None:
        extra += ["--duration", repr(float(duration_s))]
    if dt_s is not None:
        extra += ["--dt-s", repr(float(dt_s))]
    endpoint = connect if connect is not None else router_listen
    lease_ms = _lease_ms_from_env()
    api_token = os.environ.get("WINDFARM_APC_API_TOKEN") or None
    if api_token is not None:
        try:
            check_api_token(api_token)
        except ValueError as error:
            raise ValueError(f"WINDFARM_APC_API_TOKEN: {error}") from None
    token_generated = api_token is None
    if token_generated:
        api_token = secrets.token_urlsafe(24)
    telemetry_args = None
    if telemetry:
        from windfarm_apc_services.telemetry.node import default_run_dir
        from windfarm_apc_services.telemetry.viewer import VIEWER_MODES, default_viewer_mode

        if viewer not in VIEWER_MODES:
            raise ValueError(f"viewer must be one of {VIEWER_MODES}, got {viewer!r}")
        viewer = default_viewer_mode() if viewer == "auto" else viewer
        # children run in the repository: their paths must not be relative to our cwd
        run_dir = Path(run_dir or default_run_dir(loaded.farm_id)).resolve()
        # the run's scenario beside its trace: `report` takes the warm-up and layout from it
        from windfarm_apc.base.runtime import apply_overrides

        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / "scenario.yaml").write_text(
            scenario_yaml(apply_overrides(loaded, duration_s=duration_s, dt_s=dt_s)))
        telemetry_args = ("--viewer", viewer, "--run-dir", str(run_dir),
                          "--web-port", str(web_port), "--grpc-port", str(grpc_port))
        if record is not None:
            record = Path(record).resolve()
            telemetry_args += ("--record", str(record))
    farm_controller_args: tuple[str, ...] = ()
    if clock == "realtime" and not os.environ.get("WINDFARM_APC_STATE_FILE"):
        if run_dir is None:  # no telemetry: the state lives as long as this launcher
            workdir = workdir or tempfile.TemporaryDirectory(prefix="windfarm-up-")
            state_dir = Path(workdir.name)
        else:
            state_dir = Path(run_dir)
        farm_controller_args = ("--state-file", str(state_dir / "farm-controller-state.json"))
    plan = LaunchPlan(
        scenario=scenario_arg, clock=clock, connect=endpoint, turbine_ids=tuple(loaded.turbine_ids),
        lockstep_timeout_s=lockstep_timeout_s, log_level=log_level, extra_args=tuple(extra),
        api_host=api_host, api_port=api_port, api_token=api_token,
        telemetry_args=telemetry_args, farm_controller_args=farm_controller_args,
    )
    supervisor = Supervisor(farm_specs(plan, SERVICES), restart=restart, out=out)
    say = supervisor.say
    stop_reason = None
    try:
        with contextlib.ExitStack() as stack:
            runner = stack.enter_context(ServiceRunner("up"))
            router = None
            if connect is None:
                router = stack.enter_context(run_router(router_listen, lease_ms=lease_ms))
                wait_for_endpoint(router_listen, 10.0)
                say(f"zenoh router embedded in this process (pid {os.getpid()}), "
                    f"listening on {router_listen}, link lease {lease_ms} ms")
            else:
                say(f"every service connects to the zenoh router at {connect}")
            say(f"scenario {loaded.name} ({scenario_arg}): {loaded.n_turbines} turbines "
                f"{', '.join(loaded.turbine_ids)}, farm {loaded.farm_id}, clock {clock}, "
                f"dt {dt_s or loaded.plant.dt_s:g} s")
            stack.callback(supervisor.stop)  # before the router closes
            _start_telemetry_first(supervisor, endpoint, loaded.farm_id, router, say)
            supervisor.start_all()
            if tso_api_specs(plan):
                _say_api(say, plan, token_generated)
            if telemetry_args is not None:
                _say_telemetry(say, viewer, run_dir, record, web_port, grpc_port)
            say("running; Ctrl-C stops everything")
            while not runner.stop_event.is_set():
                supervisor.poll_once()
                if not supervisor.running() and not supervisor.pending_restarts():
                    break
                runner.stop_event.wait(poll_s)
            stop_reason = runner.stop_reason
    except ConnectionError as error:
        print(f"up: error: {error}", file=sys.stderr, flush=True)
        return 1
    finally:
        supervisor.stop()
        if workdir is not None:
            workdir.cleanup()
    if stop_reason is not None:
        say(f"stopped ({stop_reason}); nothing left running")
        return 0
    failed = {name: code for name, code in supervisor.exit_codes.items() if code != 0}
    if failed:
        say(f"finished with failures: {failed}")
        return 1
    say("every service finished (exit 0)")
    return 0


TELEMETRY_START_TIMEOUT_S = 30.0


def _lease_ms_from_env() -> int:
    """The embedded router's lease: ``WINDFARM_APC_LEASE_MS`` (as the services read it) or the
    farm network's default."""
    from windfarm_apc.base.settings import DEFAULT_LEASE_MS

    text = os.environ.get("WINDFARM_APC_LEASE_MS", "").strip()
    if not text:
        return DEFAULT_LEASE_MS
    try:
        value = int(text)
    except ValueError:
        raise ValueError(f"WINDFARM_APC_LEASE_MS must be an integer of ms, got {text!r}") from None
    if value < 100:
        raise ValueError(f"WINDFARM_APC_LEASE_MS must be >= 100, got {value}")
    return value


def _start_telemetry_first(supervisor: Supervisor, endpoint: str, farm_id: str, router,
                           say: Callable[[str], None]) -> None:
    """Start the telemetry and wait for its liveliness token (declared once it listens)
    before the farm starts, so its trace holds the run from tick 0."""
    spec = next((s for s in supervisor.specs if s.name == "telemetry"), None)
    if spec is None:
        return
    from windfarm_apc.base import protocol
    from windfarm_apc.base.zenoh_config import zenoh_config
    from windfarm_apc.base.bus import Bus, LivenessTracker

    supervisor._start(spec)
    key = protocol.alive_telemetry_key(farm_id)
    with contextlib.ExitStack() as stack:
        if router is not None:
            session = router
        else:
            config = zenoh_config("client", connect=[endpoint], connect_timeout_ms=10_000)
            session = stack.enter_context(Bus(config, farm_id)).session
        tracker = stack.enter_context(LivenessTracker(session, key))
        if not tracker.wait_until(bool, TELEMETRY_START_TIMEOUT_S):
            say(f"telemetry not listening after {TELEMETRY_START_TIMEOUT_S:g} s: the farm "
                "starts anyway (its first ticks may be missing from the trace)")


def _say_telemetry(say: Callable[[str], None], viewer: str, run_dir: Path, record: Path | None,
                   web_port: int, grpc_port: int) -> None:
    """Where the trace goes and how to open the live view."""
    say(f"every tick is kept in {run_dir}/trace.parts/ (trace.parquet at a clean stop; "
        f"`windfarm-apc report {run_dir} --out DIR` draws it)")
    if viewer == "web":
        say(f"live view: open http://127.0.0.1:{web_port}/?url=rerun+http://127.0.0.1:"
            f"{grpc_port}/proxy in a browser")
    elif viewer == "spawn":
        say("live view: the native rerun viewer opens on this display")
    else:
        say("live view: none (--viewer none)")
    if record is not None:
        say(f"the live view is also saved to {record} (open it with `rerun {record}`)")


def _say_api(say: Callable[[str], None], plan: LaunchPlan, token_generated: bool) -> None:
    """Where the TSO API listens, its token (when generated here) and a curl to paste."""
    url = f"http://{plan.api_host}:{plan.api_port}"
    say(f"TSO API on {url} (docs {url}/docs, state {url}/v1/farm)")
    if token_generated:
        say(f"API token (generated; set WINDFARM_APC_API_TOKEN to choose one): {plan.api_token}")
        auth = shlex.quote(f"Authorization: Bearer {plan.api_token}")
    else:
        say("API token: the one in WINDFARM_APC_API_TOKEN")
        auth = '"Authorization: Bearer $WINDFARM_APC_API_TOKEN"'
    say(f"try: curl -X POST {url}/v1/setpoints -H {auth} "
        f"-H 'Content-Type: application/json' -d '{{\"power_mw\": 8}}'")
