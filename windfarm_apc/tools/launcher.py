"""``windfarm-apc up``: the whole farm on one machine, supervised.

An embedded Zenoh router (or ``--connect`` to an existing one), then one child process per
service, each ``python -m windfarm_apc_services.<name> ...``. The parts live in their modules:
``launch_plan`` (what runs, with which arguments: ``LaunchPlan``, ``SERVICES``, ``row_scenario``,
``prepare_up``), ``processes`` (``ChildSpec``, ``Child``, ``stop_all``), ``process_supervision`` (starts,
reports, restarts with ``--restart``, stops: SIGTERM to all, wait up to ``STOP_GRACE_S``, SIGKILL
whoever is left), ``terminal`` (what an operator sees) and ``farm_watch`` (the status line's
numbers, from the bus). This module runs them: :func:`run_up`.

Two outputs (``--log-format``): ``text`` (default) prints a start-up block, a status line and a
table at the stop, while every service's JSON events and log go to ``<name>.out``/``.err`` in
``<run folder>/logs/`` (its warnings and errors also to stderr) and the launcher's own ``up: ...``
lines to ``logs/up.log``; ``json`` keeps the stream of before for machines: every service shares
stdout and stderr, with the launcher's ``up: ...`` lines between. One pair of files per service
rather than one ``events.jsonl``: each service writes to its own files directly (no thread in
the launcher copies lines, a slow or paused terminal never blocks a service, the files are whole
even if the launcher dies) and a person reading one service's log reads only that service.

Faults: the embedded router announces the farm network's link lease
(``settings.DEFAULT_LEASE_MS``, or ``WINDFARM_APC_LEASE_MS``), as every service does, so a
service cut off is dropped within it.
"""

from __future__ import annotations

import contextlib
import os
import sys

from windfarm_apc.tools.launch_plan import (
    FARM_SERVICES,
    SERVICES,
    LaunchPlan,
    SpecBuilder,
    UpSetup,
    farm_controller_specs,
    farm_specs,
    plant_specs,
    prepare_up,
    row_scenario,
    telemetry_specs,
    tso_api_specs,
    turbine_agent_specs,
)
from windfarm_apc.tools.process_supervision import Supervisor, start_farm, start_telemetry_first
from windfarm_apc.tools.processes import REPO_ROOT, STOP_GRACE_S, Child, ChildSpec, stop_all

__all__ = [
    "FARM_SERVICES",
    "REPO_ROOT",
    "SERVICES",
    "STOP_GRACE_S",
    "Child",
    "ChildSpec",
    "LaunchPlan",
    "SpecBuilder",
    "Supervisor",
    "farm_controller_specs",
    "farm_specs",
    "plant_specs",
    "row_scenario",
    "run_up",
    "stop_all",
    "telemetry_specs",
    "tso_api_specs",
    "turbine_agent_specs",
]


def run_up(
    *,
    status_interval_s: float = 10.0,
    poll_s: float = 0.2,
    out=None,
    **options,
) -> int:
    """The ``up`` command: returns the exit code (0 after a clean stop or a finished lockstep run;
    1 if a child failed and was not brought back). ``options``: those of ``prepare_up``."""
    # A run folder holds the logs, the trace, the state file and the generated token: readable
    # by this user only, its children's files too (they inherit the mask)
    previous_umask = os.umask(0o077)
    try:
        setup = prepare_up(**options)
        return _run_up(setup, status_interval_s=status_interval_s, poll_s=poll_s, out=out)
    finally:
        os.umask(previous_umask)


def _run_up(setup, *, status_interval_s: float, poll_s: float, out) -> int:
    from windfarm_apc.base.runtime import ServiceRunner

    out = out if out is not None else sys.stdout
    terminal = None
    with contextlib.ExitStack() as files:
        if setup.log_dir is not None:  # text: the launcher's own lines go beside the services'
            say_to = files.enter_context(open(setup.log_dir / "up.log", "a"))
        else:
            say_to = out
        supervisor = Supervisor(
            farm_specs(setup.plan, SERVICES),
            restart=setup.restart,
            out=say_to,
            log_dir=setup.log_dir,
        )
        if setup.log_format == "text":
            from windfarm_apc.tools.terminal import Terminal

            terminal = Terminal(setup, supervisor, out=out, status_interval_s=status_interval_s)
            supervisor.notify = terminal.notify
        stop_reason = None
        try:
            with contextlib.ExitStack() as stack:
                runner = stack.enter_context(ServiceRunner("up"))
                _start(stack, setup, supervisor, terminal, runner.stop_event)
                if terminal is not None:
                    terminal.watch = stack.enter_context(_farm_watch(setup))
                while not runner.stop_event.is_set():
                    supervisor.poll_once()
                    if terminal is not None:
                        terminal.poll()
                    if not supervisor.running() and not supervisor.pending_restarts():
                        break
                    runner.stop_event.wait(poll_s)
                stop_reason = runner.stop_reason
                if terminal is not None and stop_reason is not None:
                    terminal.print(
                        f"up: {stop_reason}: stopping {len(supervisor.running())} services"
                    )
        except ConnectionError as error:
            print(f"up: error: {error}", file=sys.stderr, flush=True)
            return 1
        finally:
            supervisor.stop()
            setup.cleanup()
            if terminal is not None:
                terminal.finish()
        return _verdict(supervisor, stop_reason, terminal)


def _start(
    stack: contextlib.ExitStack, setup: UpSetup, supervisor: Supervisor, terminal, stop=None
):
    """The router (unless ``--connect``), the telemetry first, then every other service (a
    large farm staggered: ``supervisor.start_farm``); what runs where said on
    ``supervisor.say`` (and on the terminal). ``stop`` set ends a staggered start early."""
    from windfarm_apc.base.zenoh_config import run_router, wait_for_endpoint

    say = supervisor.say
    router = None
    if setup.connect is None:
        router = stack.enter_context(
            run_router(setup.router_listen, lease_ms=setup.lease_ms, extra_json5=setup.router_json5)
        )
        wait_for_endpoint(setup.router_listen, 10.0)
        say(
            f"zenoh router embedded in this process (pid {os.getpid()}), "
            f"listening on {setup.router_listen}, link lease {setup.lease_ms} ms"
        )
    else:
        say(f"every service connects to the zenoh router at {setup.connect}")
    say(f"zenoh links: {setup.security}")
    loaded = setup.scenario
    say(
        f"scenario {loaded.name} ({setup.scenario_arg}): {loaded.n_turbines} turbines "
        f"{', '.join(loaded.turbine_ids)}, farm {loaded.farm_id}, clock {setup.plan.clock}, "
        f"dt {setup.dt_s:g} s"
    )
    stack.callback(supervisor.stop)  # before the router closes
    start_telemetry_first(
        supervisor, setup.plan.connect, loaded.farm_id, router, extra_json5=setup.monitor_json5
    )
    start_farm(
        supervisor,
        setup.plan.connect,
        loaded.farm_id,
        router,
        extra_json5=setup.monitor_json5,
        stop=stop,
    )
    if tso_api_specs(setup.plan):
        _say_api(say, setup)
    if setup.viewer is not None:
        _say_telemetry(say, setup)
    say("running; Ctrl-C stops everything")
    if terminal is not None:
        terminal.startup(os.getpid() if router is not None else None)


def _farm_watch(setup: UpSetup):
    from windfarm_apc.tools.farm_watch import FarmWatch

    return FarmWatch(
        setup.plan.connect,
        setup.scenario.farm_id,
        setup.scenario.turbine_ids,
        dt_s=setup.dt_s,
        realtime=setup.plan.clock == "realtime",
        extra_json5=setup.monitor_json5,
    )


def _verdict(supervisor: Supervisor, stop_reason: str | None, terminal) -> int:
    """The last line (stopped, finished, failed) and the exit code."""
    if stop_reason is not None:
        text, code = f"stopped ({stop_reason}); nothing left running", 0
    else:
        failed = {name: c for name, c in supervisor.exit_codes.items() if c != 0}
        if failed:
            text, code = f"finished with failures: {failed}", 1
        else:
            text, code = "every service finished (exit 0)", 0
    supervisor.say(text)
    if terminal is not None:
        terminal.print(f"up: {text}")
    return code


def _say_telemetry(say, setup: UpSetup) -> None:
    """Where the trace goes and how to open the live view."""
    run_dir, record = setup.run_dir, setup.record
    say(
        f"every tick is kept in {run_dir}/trace.parts/ (trace.parquet at a clean stop; "
        f"`windfarm-apc report {run_dir} --out DIR` draws it)"
    )
    if setup.viewer == "web":
        say(
            f"live view: open http://127.0.0.1:{setup.web_port}/?url=rerun+http://127.0.0.1:"
            f"{setup.grpc_port}/proxy in a browser"
        )
    elif setup.viewer == "spawn":
        say("live view: the native rerun viewer opens on this display")
    else:
        say("live view: none (--viewer none)")
    if record is not None:
        say(f"the live view is also saved to {record} (open it with `rerun {record}`)")


def _say_api(say, setup: UpSetup) -> None:
    """Where the TSO API listens, its token (when generated here) and a curl to paste."""
    from windfarm_apc.tools.terminal import curl_example

    plan = setup.plan
    url = f"http://{plan.api_host}:{plan.api_port}"
    say(f"TSO API on {url} (docs {url}/docs, state {url}/v1/farm)")
    # no token in a log: a generated one goes to a file of the run readable by this user only
    # (and to the terminal, text format), never into up.log or the JSON stream
    token_file = None
    if setup.token_generated:
        token_file = _write_token_file(setup)
        where = f"in {token_file}" if token_file is not None else "on the terminal only"
        say(f"API token: generated ({where}; set WINDFARM_APC_API_TOKEN to choose one)")
    else:
        say("API token: the one in WINDFARM_APC_API_TOKEN")
    say(f"try: {curl_example(setup, token_file=token_file, in_log=True)}")


def _write_token_file(setup: UpSetup):
    """The generated API token in ``<run>/api-token`` (mode 0600); None without a run folder."""
    if setup.run_dir is None:
        return None
    path = setup.run_dir / "api-token"
    descriptor = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(descriptor, "w") as file:
        file.write(setup.plan.api_token + "\n")
    os.chmod(path, 0o600)
    return path
