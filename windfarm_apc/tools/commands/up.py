"""``windfarm-apc up``: start the whole farm on this machine and supervise it (see
``windfarm_apc.tools.launcher``)."""

from __future__ import annotations

import argparse

from windfarm_apc.tools.commands.simulate import (
    LAYOUT_HELP,
    SPACING_HELP,
    layout_spec,
    positive_float,
)


def positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text}")
    return value


def turbine_count(text: str) -> int:
    from windfarm_apc.base.layouts import MAX_TURBINES

    value = positive_int(text)
    if value > MAX_TURBINES:
        raise argparse.ArgumentTypeError(
            f"{value} turbines, more than the {MAX_TURBINES} a farm may have here"
        )
    return value


def register(subparsers) -> None:
    from windfarm_apc.base.runtime import DEFAULT_LOCKSTEP_TIMEOUT_S, DEFAULT_SCENARIO

    parser = subparsers.add_parser(
        "up",
        help="start the whole farm (router, plant, one agent per turbine, farm controller, TSO "
        "API, telemetry with the live viewer)",
        description="Start the farm on this machine: an embedded Zenoh router (or --connect to "
        "one), the plant, one turbine agent process per turbine and the farm controller, each "
        "its own process, and the telemetry (every tick kept in a run folder, the live rerun view "
        "per --viewer). Prints what runs where, then a status line (farm time, reference, power, "
        "saturated turbines, deadline misses, loop latency), reports a service that exits "
        "(--restart brings it back), stops everything on Ctrl-C or SIGTERM and prints each "
        "service's exit code and key numbers. Real time by default (runs "
        "until stopped); --lockstep runs the scenario as fast as the messages allow and exits "
        "when it ends. The Zenoh links are closed by default: the embedded router serves mutual "
        "TLS with the farm's access control (each service may publish only its own messages), "
        "each service connects with its own client certificate (made on first use in "
        "$XDG_STATE_HOME/windfarm-apc/certs, ~/.local/state/windfarm-apc/certs without it, and "
        "reused; or --certs DIR); --insecure runs plain TCP as before.",
    )
    parser.add_argument(
        "--scenario",
        default=DEFAULT_SCENARIO,
        metavar="S",
        help=f"scenario name or YAML path (default: {DEFAULT_SCENARIO}, the "
        "study's 3-turbine farm tracking 9 MW)",
    )
    farm = parser.add_mutually_exclusive_group()
    farm.add_argument(
        "--turbines",
        type=turbine_count,
        metavar="N",
        help="replace the scenario's turbines by a row of N (T1..TN) at 5 rotor "
        "diameters downwind of each other from its first turbine; alpha "
        "becomes uniform unless the scenario has N values (the same as --layout row:N)",
    )
    farm.add_argument(
        "--layout",
        type=layout_spec,
        metavar="SPEC",
        help=LAYOUT_HELP + "; a named layout starts at the scenario's first turbine",
    )
    parser.add_argument(
        "--spacing-d", type=positive_float, metavar="D", dest="spacing_d", help=SPACING_HELP
    )
    clock = parser.add_mutually_exclusive_group()
    clock.add_argument(
        "--realtime",
        dest="clock",
        action="store_const",
        const="realtime",
        help="the plant steps every dt of wall time (default)",
    )
    clock.add_argument(
        "--lockstep",
        dest="clock",
        action="store_const",
        const="lockstep",
        help="the plant is the clock: run the scenario as fast as possible",
    )
    parser.set_defaults(clock="realtime")
    parser.add_argument(
        "--connect",
        metavar="ENDPOINT",
        help="use the Zenoh router at ENDPOINT instead of embedding one: with --certs DIR over "
        "mutual TLS (tls/10.0.0.5:7447, DIR holding that router's CA as ca.pem and each "
        "service's certificate), else plain TCP (tcp/10.0.0.5:7447)",
    )
    parser.add_argument(
        "--router-listen",
        metavar="ENDPOINT",
        help="where the embedded router listens (default: tls/127.0.0.1:7447; "
        "tcp/127.0.0.1:7447 with --insecure)",
    )
    links = parser.add_mutually_exclusive_group()
    links.add_argument(
        "--certs",
        metavar="DIR",
        help="take the CA (ca.pem), the router's and every service's certificate and key "
        "(<identity>.pem/.key, made by `windfarm-apc certs`) from DIR, as they are, instead "
        "of the per-user folder up manages",
    )
    links.add_argument(
        "--insecure",
        action="store_true",
        help="plain TCP and no access control: any process on this machine can publish a "
        "turbine demand (the links of before; said so at start-up)",
    )
    parser.add_argument(
        "--restart",
        action="store_true",
        help="restart a service that exits (real time only), with a back-off",
    )
    parser.add_argument(
        "--law",
        metavar="NAME",
        help="the farm law instead of the scenario's: built-in, an installed entry point of the "
        "group windfarm_apc.farm_laws, or module:Class (docs/writing-a-farm-law.md)",
    )
    parser.add_argument(
        "--turbine-controller",
        choices=("study", "rosco"),
        help="every turbine's controller instead of the scenario's: the study's power tracking "
        "or NREL ROSCO (the rosco extra; docs/rosco.md)",
    )
    parser.add_argument(
        "--duration",
        type=positive_float,
        metavar="S",
        help="override the scenario's duration [s] (lockstep: the run's length; "
        "real time: the period of the turbulence)",
    )
    parser.add_argument(
        "--dt",
        type=positive_float,
        metavar="S",
        dest="dt_s",
        help="override the scenario's time step [s]",
    )
    parser.add_argument(
        "--lockstep-timeout",
        type=positive_float,
        metavar="S",
        default=DEFAULT_LOCKSTEP_TIMEOUT_S,
        help="lockstep: a service waiting this long names who did not answer "
        f"and fails (default: {DEFAULT_LOCKSTEP_TIMEOUT_S:g})",
    )
    parser.add_argument(
        "--log-level",
        choices=["DEBUG", "INFO", "WARNING", "ERROR"],
        help="log level of every service",
    )
    parser.add_argument(
        "--api-host",
        default="127.0.0.1",
        metavar="HOST",
        help="where the TSO API listens (default: 127.0.0.1)",
    )
    parser.add_argument(
        "--api-port",
        type=positive_int,
        default=8000,
        metavar="PORT",
        help="TCP port of the TSO API (default: 8000); writes need the bearer "
        "token in WINDFARM_APC_API_TOKEN, generated and printed if not set",
    )
    parser.add_argument(
        "--no-api", action="store_true", help="do not start the TSO API (lockstep runs never do)"
    )
    parser.add_argument(
        "--viewer",
        choices=["auto", "spawn", "web", "none"],
        default="auto",
        help="the live rerun view: spawn the native viewer, serve the web viewer "
        "(prints its URL), or none; auto (default) = spawn where there is a "
        "display, web where there is none",
    )
    parser.add_argument(
        "--record", metavar="FILE.rrd", help="also save the live view to this rerun recording"
    )
    parser.add_argument(
        "--run-dir",
        metavar="DIR",
        help="where the telemetry keeps every tick (default: runs/<farm>-<UTC time>)",
    )
    parser.add_argument(
        "--web-port",
        type=positive_int,
        default=9090,
        metavar="PORT",
        help="web viewer port (default: 9090)",
    )
    parser.add_argument(
        "--grpc-port",
        type=positive_int,
        default=9876,
        metavar="PORT",
        help="rerun gRPC port the viewer reads from (default: 9876)",
    )
    parser.add_argument(
        "--no-telemetry",
        action="store_true",
        help="do not start the telemetry service (no live view, no trace)",
    )
    parser.add_argument(
        "--log-format",
        choices=["text", "json"],
        default="text",
        help="text (default): a start-up block, a status line a second and a "
        "table at the stop, the services' events and logs in files in the run "
        "folder (logs/), their warnings and errors on stderr; json: every "
        "service's JSON event lines and logs on this stdout/stderr, with up's "
        "own 'up: ...' lines, for machines",
    )
    parser.add_argument(
        "--status-interval",
        type=positive_float,
        default=10.0,
        metavar="S",
        help="text format, stdout not a terminal (a pipe, CI): one status line "
        "every S seconds (default: 10; on a terminal the line is rewritten "
        "every second)",
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from windfarm_apc.tools.launcher import run_up

    return run_up(
        scenario=args.scenario,
        n_turbines=args.turbines,
        layout=args.layout,
        spacing_d=args.spacing_d,
        clock=args.clock,
        connect=args.connect,
        router_listen=args.router_listen,
        insecure=args.insecure,
        certs=args.certs,
        restart=args.restart,
        duration_s=args.duration,
        dt_s=args.dt_s,
        law=args.law,
        turbine_controller=args.turbine_controller,
        lockstep_timeout_s=args.lockstep_timeout,
        log_level=args.log_level,
        api_host=args.api_host,
        api_port=None if args.no_api else args.api_port,
        telemetry=not args.no_telemetry,
        viewer=args.viewer,
        record=args.record,
        run_dir=args.run_dir,
        web_port=args.web_port,
        grpc_port=args.grpc_port,
        log_format=args.log_format,
        status_interval_s=args.status_interval,
    )
