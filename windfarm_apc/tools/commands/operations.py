"""The farm's operations tools as ``windfarm-apc`` subcommands (one entry point for all):

- ``router``: a Zenoh router in a Python process (tests, benchmarks, a site without the router
  image);
- ``bus demo|ping|alive``: an echo service, the round trip to it, a service's liveliness (the
  compose health checks);
- ``access``: the Zenoh router's access-control section for a farm (JSON);
- ``certs``: a CA, the router's certificate and one per farm service;
- ``healthcheck URL``: exit 0 when URL answers 2xx (the compose health check of the services
  that serve HTTP: TSO API, web viewer).

Each takes the rest of the command line and parses it itself (its own ``--help``).
"""

from __future__ import annotations

import argparse
import sys
import urllib.error
import urllib.request
from collections.abc import Sequence

from windfarm_apc.base.access import IDENTIFY_BY, access_control, render
from windfarm_apc.base.certs import (
    DEFAULT_DAYS,
    DEFAULT_HOSTS,
    ensure_certs,
    make_certs,
    service_identities,
)
from windfarm_apc.base.zenoh_config import MeshPeer, mesh_access_control
from windfarm_apc.tools import bus_tools

HEALTHCHECK_HELP = "HTTP health check for containers: exit 0 when URL answers 2xx, 1 otherwise."


def _access(argv: Sequence[str]) -> int:
    parser = argparse.ArgumentParser(
        prog="windfarm-apc access",
        description="Print the Zenoh router's access_control section for the farm (JSON).",
    )
    parser.add_argument("--turbines", nargs="+", default=["T1", "T2", "T3"], metavar="ID")
    parser.add_argument(
        "--identify-by",
        choices=IDENTIFY_BY,
        default="cert_common_names",
        help="certificate common names (mutual TLS) or usrpwd user names",
    )
    parser.add_argument("--farm-id", default="*", help="the farm the rules cover (default: any)")
    parser.add_argument(
        "--peer",
        action="append",
        default=[],
        metavar="ROUTER=IDENTITY,...",
        help="another site's router meshed with this one and the services at its site, e.g. "
        "router-b=turbine-T1,turbine-T2 (repeatable; docs/deployment.md)",
    )
    args = parser.parse_args(argv)
    try:
        section = access_control(args.turbines, identify_by=args.identify_by, farm_id=args.farm_id)
        peers = []
        for peer in args.peer:
            name, _, hosted = peer.partition("=")
            if not name or not hosted:
                raise ValueError(f"--peer must look like ROUTER=IDENTITY,..., got {peer!r}")
            peers.append(MeshPeer(name, tuple(i for i in hosted.split(",") if i)))
        section = mesh_access_control(section, peers) if peers else section
    except ValueError as error:
        print(f"access: error: {error}", file=sys.stderr)
        return 2
    print(render(section))
    return 0


def _certs(argv: Sequence[str]) -> int:
    parser = argparse.ArgumentParser(
        prog="windfarm-apc certs",
        description="Make a CA, the router's server certificate and one client certificate "
        "per farm service (CN = the identity the Zenoh access control knows it by). A folder "
        "that holds a valid CA keeps it: only missing or expiring certificates are made, so "
        "`--name monitor` adds a read-only client (a dashboard) to a farm's folder.",
    )
    parser.add_argument("--out", required=True, help="folder for the .pem and .key files")
    parser.add_argument(
        "--turbines",
        nargs="+",
        default=["T1", "T2", "T3"],
        metavar="ID",
        help="turbine ids (one agent certificate each; default: T1 T2 T3)",
    )
    parser.add_argument(
        "--host",
        action="append",
        default=[],
        metavar="HOST",
        help="another name or address clients use for the router (repeatable; "
        "127.0.0.1 and localhost are always included), e.g. router",
    )
    parser.add_argument(
        "--name",
        action="append",
        default=[],
        metavar="IDENTITY",
        help="another client certificate (repeatable): an identity of the access control, "
        "e.g. monitor (reads only) for a dashboard",
    )
    parser.add_argument(
        "--router-name",
        default="router",
        metavar="NAME",
        help="the router's certificate (its CN; default router): one per site when routers "
        "are meshed, e.g. router-a (docs/deployment.md)",
    )
    parser.add_argument("--days", type=int, default=DEFAULT_DAYS, help="validity in days")
    parser.add_argument(
        "--new-ca", action="store_true", help="make a new CA and every certificate again"
    )
    args = parser.parse_args(argv)
    make = make_certs if args.new_ca else ensure_certs
    try:
        made = make(
            args.out,
            list(dict.fromkeys([*service_identities(args.turbines), *args.name])),
            router_name=args.router_name,
            hosts=(*DEFAULT_HOSTS, *args.host),
            days=args.days,
        )
    except (ValueError, RuntimeError) as error:
        print(f"certs: error: {error}", file=sys.stderr)
        return 1
    print(f"CA {made.ca_certificate} (keep {made.ca_key} off the farm's machines)")
    for name in made.names:
        state = "made" if name in made.made else "kept"
        print(f"{name}: {made.certificate(name)} {made.key(name)} ({state})")
    return 0


def _healthcheck(argv: Sequence[str]) -> int:
    parser = argparse.ArgumentParser(prog="windfarm-apc healthcheck", description=HEALTHCHECK_HELP)
    parser.add_argument("url", help="http://host:port/path to fetch")
    parser.add_argument("--timeout-s", type=float, default=3.0, help="give up after this long")
    args = parser.parse_args(argv)
    if not args.url.startswith(("http://", "https://")):
        parser.error(f"url must start with http:// or https://, got {args.url!r}")
    try:
        with urllib.request.urlopen(args.url, timeout=args.timeout_s) as response:
            status = response.status
    except (urllib.error.URLError, OSError) as error:
        print(f"healthcheck: {args.url}: {error}", file=sys.stderr)
        return 1
    if not 200 <= status < 300:
        print(f"healthcheck: {args.url}: HTTP {status}", file=sys.stderr)
        return 1
    return 0


TOOLS = {
    "router": (
        "run a Zenoh router in this process until SIGINT/SIGTERM",
        lambda argv: bus_tools.router_main(argv, prog="windfarm-apc router"),
    ),
    "bus": (
        "bus tools: demo (echo service), ping (round trip to it), alive (a liveliness check)",
        lambda argv: bus_tools.main(argv, prog="windfarm-apc bus"),
    ),
    "access": ("print the Zenoh router's access_control section for the farm (JSON)", _access),
    "certs": ("make a CA, the router's and every farm service's certificate", _certs),
    "healthcheck": (HEALTHCHECK_HELP, _healthcheck),
}


def register(subparsers) -> None:
    """Listed in ``windfarm-apc --help``; ``windfarm_apc.tools.cli`` hands each its arguments
    untouched (``run_tool``), so its own parser reads them, ``--help`` included."""
    for name, (summary, run) in TOOLS.items():
        parser = subparsers.add_parser(name, help=summary, add_help=False)
        parser.set_defaults(func=lambda args, run=run: run([]))


def run_tool(name: str, argv: Sequence[str]) -> int:
    return int(TOOLS[name][1](list(argv)) or 0)
