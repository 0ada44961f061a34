"""What ``up`` starts, decided before anything starts.

The services are listed once, in ``SERVICES``: each entry is a function of the
:class:`LaunchPlan` returning the specs of that service (one per turbine for the agents). A later
service (TSO API, telemetry) joins by appending one function to ``SERVICES``; ``run_networked``
uses ``FARM_SERVICES`` only (the loop that makes the trace). :func:`prepare_up` turns the
arguments of ``up`` into an :class:`UpSetup`: the plan, the scenario as the services get it
(``row_scenario`` for ``--turbines``, ``layout_scenario`` for ``--layout``), the API token and
the run folder.

The TSO API (real time only) gets the bearer token through its environment; ``up`` generates one
when ``WINDFARM_APC_API_TOKEN`` is not set. The farm controller keeps the last valid reference in
``farm-controller-state.json`` in the run folder (``WINDFARM_APC_STATE_FILE`` chooses another
file), so a farm controller restarted by ``--restart`` keeps it.

The Zenoh links are closed by default: the embedded router serves mutual TLS with the access
control of the farm's turbines (``zenoh_config.farm_router_json5``), and every child connects
with its own client certificate, named in a config file of its own in ``<run folder>/zenoh/``
(``<identity>.json5``: paths of ``ca.pem`` and its own pair, never the CA's key). The
certificates are made on first use in :func:`default_certs_dir` and reused after
(``certs.ensure_certs``), or taken as they are from ``--certs DIR`` (``certs.check_certs``).
``--insecure``: plain TCP, no access control, as before. ``--connect`` to another router
connects over TLS with ``--certs DIR``, else over plain TCP (that router's choice).
"""

from __future__ import annotations

import os
import re
import secrets
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from windfarm_apc.base import layouts
from windfarm_apc.base.runtime import DEFAULT_LOCKSTEP_TIMEOUT_S, DEFAULT_SCENARIO, scenario_yaml
from windfarm_apc.base.scenario import Scenario, load_scenario
from windfarm_apc.base.settings import check_api_token
from windfarm_apc.tools.processes import ChildSpec

__all__ = [
    "FARM_SERVICES",
    "LOG_FORMATS",
    "SERVICES",
    "LaunchPlan",
    "UpSetup",
    "farm_specs",
    "lease_ms_from_env",
    "default_certs_dir",
    "layout_scenario",
    "prepare_up",
    "row_scenario",
]

ROW_SPACING_D = layouts.ROW_SPACING_D  # --turbines N: a row at the study's spacing
LOG_FORMATS = ("text", "json")  # up's terminal: for people, or today's JSON stream for machines
LOGS_DIR = "logs"  # in the run folder: <service>.out (JSON events), <service>.err (its log)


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
    # (identity, Zenoh config file) of each child with its own TLS client config; empty: none
    zenoh_config_files: tuple[tuple[str, str], ...] = ()

    def zenoh_args(self, identity: str) -> list[str]:
        """How the child ``identity`` joins the router: the endpoint and its own config file."""
        files = dict(self.zenoh_config_files)
        args = ["--zenoh-connect", self.connect]
        return args + (["--zenoh-config-file", files[identity]] if identity in files else [])

    def common_args(self, identity: str | None = None) -> list[str]:
        args = [
            "--scenario",
            self.scenario,
            "--clock",
            self.clock,
            *(self.zenoh_args(identity) if identity else ["--zenoh-connect", self.connect]),
            "--lockstep-timeout-s",
            repr(float(self.lockstep_timeout_s)),
        ]
        if self.farm_id is not None:
            args += ["--farm-id", self.farm_id]
        if self.log_level is not None:
            args += ["--log-level", self.log_level]
        return args + list(self.extra_args)


def plant_specs(plan: LaunchPlan) -> list[ChildSpec]:
    return [ChildSpec("plant", "windfarm_apc_services.plant", tuple(plan.common_args("plant")))]


def turbine_agent_specs(plan: LaunchPlan) -> list[ChildSpec]:
    return [
        ChildSpec(
            f"turbine-{t}",
            "windfarm_apc_services.turbine_agent",
            tuple(plan.common_args(f"turbine-{t}") + ["--turbine-id", t]),
        )
        for t in plan.turbine_ids
    ]


def farm_controller_specs(plan: LaunchPlan) -> list[ChildSpec]:
    return [
        ChildSpec(
            "farm-controller",
            "windfarm_apc_services.farm_controller",
            tuple(plan.common_args("farm-controller") + list(plan.farm_controller_args)),
        )
    ]


def tso_api_specs(plan: LaunchPlan) -> list[ChildSpec]:
    """The TSO API, in real time (a lockstep run ends; the API would not)."""
    if plan.api_port is None or plan.clock != "realtime":
        return []
    args = [
        "--scenario",
        plan.scenario,
        *plan.zenoh_args("tso-api"),
        "--api-host",
        plan.api_host,
        "--api-port",
        str(plan.api_port),
    ]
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
    args = ["--farm-id", farm_id, *plan.zenoh_args("telemetry")]
    if plan.log_level is not None:
        args += ["--log-level", plan.log_level]
    if plan.clock == "lockstep":
        args += ["--stop-when-plant-leaves"]  # the run ends: finish the trace and exit
    return [
        ChildSpec(
            "telemetry", "windfarm_apc_services.telemetry", tuple(args + list(plan.telemetry_args))
        )
    ]


SpecBuilder = Callable[[LaunchPlan], list[ChildSpec]]
# The loop of the simulation: what run_networked starts.
FARM_SERVICES: list[SpecBuilder] = [plant_specs, turbine_agent_specs, farm_controller_specs]
# Everything `up` starts; later services append their builder here.
SERVICES: list[SpecBuilder] = [*FARM_SERVICES, tso_api_specs, telemetry_specs]


def farm_specs(
    plan: LaunchPlan, builders: Sequence[SpecBuilder] = FARM_SERVICES
) -> list[ChildSpec]:
    return [spec for build in builders for spec in build(plan)]


# ---------------------------------------------------------------------------- scenarios


def layout_scenario(
    scenario: Scenario, layout: str | layouts.LayoutSpec, spacing_d: float | None = None
) -> Scenario:
    """``scenario`` with its turbines replaced by ``layout`` (``grid:RxC``, ``staggered:RxC``,
    ``row:N`` or a CSV file; ``windfarm_apc.base.layouts``), ``spacing_d`` rotor diameters apart
    for a named one (default: its own, 7 for a grid, 5 for a row).

    A named layout starts at the scenario's first turbine (T1 there); a row runs downwind of it,
    along the scenario's inflow; a grid is fixed on the map (rows along +x). The inflow, the
    reference and the rest are kept; the nominal distribution ``alpha`` too if it has one value
    per turbine, else it becomes uniform. The name says the layout (``<name>-grid10x10``).
    """
    spec = layout if isinstance(layout, layouts.LayoutSpec) else layouts.parse_layout_spec(layout)
    first = scenario.turbines[0]
    placed = layouts.layout_from_spec(
        spec,
        spacing_d=spacing_d,
        wind_direction_deg=scenario.inflow.wind_direction_deg,
        origin_m=(first.x_m, first.y_m),
    )
    label = spec.path.stem if spec.path is not None else spec.text
    return _with_layout(scenario, placed, f"{scenario.name}-{label}")


def row_scenario(scenario: Scenario, n_turbines: int, spacing_d: float = ROW_SPACING_D) -> Scenario:
    """``scenario`` with its turbines replaced by a row of ``n_turbines`` (T1..TN).

    The row starts at the first turbine of the scenario and runs downwind, 5 rotor diameters
    apart (the study's spacing) unless ``spacing_d`` says otherwise, so every turbine is waked
    by the one before it. The nominal distribution ``alpha`` is kept if it has N entries, else
    it becomes uniform.
    """
    if not isinstance(n_turbines, int) or isinstance(n_turbines, bool) or n_turbines < 1:
        raise ValueError(f"n_turbines must be an int >= 1, got {n_turbines!r}")
    first = scenario.turbines[0]
    row = layouts.row_layout(
        n_turbines,
        spacing_d=spacing_d,
        wind_direction_deg=scenario.inflow.wind_direction_deg,
        origin_m=(first.x_m, first.y_m),
    )
    name = scenario.name
    if n_turbines != scenario.n_turbines:
        name = f"{scenario.name}-row{n_turbines}"
    return _with_layout(scenario, row, name)


def _with_layout(scenario: Scenario, layout: layouts.Layout, name: str) -> Scenario:
    data = scenario.model_dump()
    data["turbines"] = layout.sites()
    alpha = data["farm_controller"].get("alpha")
    if alpha is not None and len(alpha) != layout.n_turbines:
        data["farm_controller"]["alpha"] = None
    # the name is a file name too (the services' scenario file): no ':' or '/'
    data["name"] = re.sub(r"[^A-Za-z0-9_.-]+", "", name)[:64] or scenario.name
    return Scenario.model_validate(data)


# ---------------------------------------------------------------------------- up's setup


def lease_ms_from_env() -> int:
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


def default_certs_dir() -> Path:
    """Where ``up`` keeps the farm's certificates: ``$XDG_STATE_HOME/windfarm-apc/certs``, else
    ``~/.local/state/windfarm-apc/certs`` (mode 0700, keys 0600)."""
    state = os.environ.get("XDG_STATE_HOME", "").strip()
    base = Path(state) if state else Path.home() / ".local" / "state"
    return base / "windfarm-apc" / "certs"


def _endpoints(
    insecure: bool, certs: str | Path | None, connect: str | None, router_listen: str | None
) -> tuple[bool, str]:
    """Whether the links are TLS, and where the embedded router listens; a ValueError names
    the argument that does not fit the mode."""
    if insecure and certs is not None:
        raise ValueError("--insecure and --certs exclude each other")
    secure = not insecure and (connect is None or certs is not None)
    scheme = "tls" if secure else "tcp"
    listen = router_listen or f"{scheme}/127.0.0.1:7447"
    for flag, endpoint in (("--connect", connect), ("--router-listen", listen)):
        if endpoint is None or (flag == "--router-listen" and connect is not None):
            continue
        if secure and not endpoint.startswith("tls/"):
            raise ValueError(
                f"{flag} {endpoint}: the farm's links are TLS (tls/HOST:PORT) unless --insecure"
            )
        if not secure and endpoint.startswith("tls/"):
            why = "--insecure" if insecure else "without --certs DIR"
            raise ValueError(f"{flag} {endpoint}: {why} the links are plain TCP (tcp/HOST:PORT)")
    return secure, listen


def _secure_links(
    setup: UpSetup, certs: str | Path | None, config_dir: Path, lease_ms: int
) -> None:
    """The certificates (made or reused, or checked), every child's client config file, the
    embedded router's TLS and access control: filled into ``setup``."""
    from dataclasses import replace

    from windfarm_apc.base.access import identities
    from windfarm_apc.base.certs import check_certs, ensure_certs
    from windfarm_apc.base.settings import DEFAULT_RECONNECT_MS
    from windfarm_apc.base.zenoh_config import (
        config_json,
        farm_client_json5,
        farm_router_json5,
        zenoh_config,
    )

    plan = setup.plan
    names = identities(plan.turbine_ids)
    if certs is not None:
        pki = check_certs(certs, names, router_name=None if setup.connect else "router")
        where = f"certificates from {pki.directory} (--certs)"
    else:
        try:
            pki = ensure_certs(default_certs_dir(), names)
        except (RuntimeError, OSError) as error:
            raise ValueError(f"cannot make the farm's certificates: {error}") from None
        what = f"made {len(pki.made)}" if pki.made else "reused"
        where = f"certificates in {pki.directory} ({what})"
    config_dir.mkdir(parents=True, exist_ok=True)
    files = []
    for identity in names:
        config = zenoh_config(
            "client",
            [plan.connect],
            connect_timeout_ms=10_000,
            lease_ms=lease_ms,
            reconnect_ms=DEFAULT_RECONNECT_MS,
            extra_json5=farm_client_json5(pki, identity),
        )
        path = config_dir / f"{identity}.json5"
        path.write_text(config_json(config))
        files.append((identity, str(path)))
    extra = plan.farm_controller_args
    if "--state-file" in extra:  # its HMAC key beside the certificates, not the state file
        extra += ("--state-key-file", str(Path(pki.directory) / "farm-controller-state.key"))
    setup.plan = replace(plan, zenoh_config_files=tuple(files), farm_controller_args=extra)
    setup.monitor_json5 = farm_client_json5(pki, "monitor")
    if setup.connect is None:
        # the rules name this farm: on a router shared by farms, no identity acts in another
        setup.router_json5 = farm_router_json5(
            pki, plan.turbine_ids, farm_id=plan.farm_id or setup.scenario.farm_id
        )
    setup.security = (
        f"mutual TLS and access control, one certificate per service; {where}; "
        f"client configs in {config_dir}"
    )


@dataclass
class UpSetup:
    """Everything ``up`` decided before starting a process."""

    plan: LaunchPlan
    scenario: Scenario  # as the services run it (--turbines applied)
    scenario_arg: str  # what they are given: a name, or the path of the edited file
    connect: str | None  # --connect: the router used; None: one embedded here
    router_listen: str
    lease_ms: int
    dt_s: float
    restart: bool
    token_generated: bool
    viewer: str | None  # spawn | web | none; None: no telemetry
    run_dir: Path | None  # the telemetry's folder (and the logs' in the text format)
    record: Path | None
    web_port: int
    grpc_port: int
    log_format: str
    log_dir: Path | None  # text format: every service's stdout and stderr, as files
    workdir: tempfile.TemporaryDirectory | None = None  # removed at the end of up
    # the Zenoh links: what the terminal says of them, the embedded router's TLS and access
    # control, and the launcher's own sessions' TLS (identity monitor); None: plain TCP
    security: str = "insecure: plain TCP, no access control"
    router_json5: dict | None = None
    monitor_json5: dict | None = None

    def cleanup(self) -> None:
        if self.workdir is not None:
            self.workdir.cleanup()
            self.workdir = None


def prepare_up(
    *,
    scenario: str = DEFAULT_SCENARIO,
    n_turbines: int | None = None,
    layout: str | None = None,
    spacing_d: float | None = None,
    clock: str = "realtime",
    connect: str | None = None,
    router_listen: str | None = None,
    insecure: bool = False,
    certs: str | Path | None = None,
    restart: bool = False,
    duration_s: float | None = None,
    dt_s: float | None = None,
    law: str | None = None,
    turbine_controller: str | None = None,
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
    log_format: str = "text",
) -> UpSetup:
    """Check the arguments of ``up`` (a ValueError names the wrong one), write the files the
    services read (an edited scenario, the run folder's scenario.yaml) and build the plan."""
    if clock not in ("realtime", "lockstep"):
        raise ValueError(f"clock must be 'realtime' or 'lockstep', got {clock!r}")
    if log_format not in LOG_FORMATS:
        raise ValueError(f"log_format must be one of {LOG_FORMATS}, got {log_format!r}")
    if restart and clock == "lockstep":
        raise ValueError(
            "--restart works in real time only: a restarted service cannot rejoin a lockstep run"
        )
    secure, router_listen = _endpoints(insecure, certs, connect, router_listen)
    if n_turbines is not None and layout is not None:
        raise ValueError("--turbines and --layout exclude each other (--layout row:N is a row)")
    loaded = load_scenario(scenario)  # fail early, naming the file
    workdir = None
    scenario_arg = scenario
    if spacing_d is not None and n_turbines is None and layout is None:
        raise ValueError("--spacing-d applies to --layout or --turbines, neither is given")
    if n_turbines is not None or layout is not None:
        if layout is not None:
            loaded = layout_scenario(loaded, layout, spacing_d)
        else:
            spacing = ROW_SPACING_D if spacing_d is None else spacing_d
            loaded = row_scenario(loaded, n_turbines, spacing)
        workdir = tempfile.TemporaryDirectory(prefix="windfarm-up-")
        path = Path(workdir.name) / f"{loaded.name}.yaml"
        path.write_text(scenario_yaml(loaded))
        scenario_arg = str(path)
    if law is not None or turbine_controller is not None:  # the services read it from a copy
        # another farm law or turbine controller than the scenario's; an unknown name fails here
        loaded = loaded.with_overrides(law=law, turbine_controller=turbine_controller)
        workdir = workdir or tempfile.TemporaryDirectory(prefix="windfarm-up-")
        path = Path(workdir.name) / f"{loaded.name}.yaml"
        path.write_text(scenario_yaml(loaded))
        scenario_arg = str(path)
    extra: list[str] = []
    if duration_s is not None:
        extra += ["--duration", repr(float(duration_s))]
    if dt_s is not None:
        extra += ["--dt-s", repr(float(dt_s))]
    endpoint = connect if connect is not None else router_listen
    lease_ms = lease_ms_from_env()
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
    viewer_mode = None
    if telemetry:
        from windfarm_apc_services.telemetry.node import default_run_dir
        from windfarm_apc_services.telemetry.viewer import VIEWER_MODES, default_viewer_mode

        if viewer not in VIEWER_MODES:
            raise ValueError(f"viewer must be one of {VIEWER_MODES}, got {viewer!r}")
        viewer_mode = default_viewer_mode() if viewer == "auto" else viewer
        # children run in the repository: their paths must not be relative to our cwd
        run_dir = Path(run_dir or default_run_dir(loaded.farm_id)).resolve()
        # the run's scenario beside its trace: `report` takes the warm-up and layout from it
        from windfarm_apc.base.runtime import apply_overrides

        run_dir.mkdir(parents=True, exist_ok=True)
        run_dir.chmod(0o700)  # logs, trace, state and token: this user's only
        (run_dir / "scenario.yaml").write_text(
            scenario_yaml(apply_overrides(loaded, duration_s=duration_s, dt_s=dt_s))
        )
        telemetry_args = (
            "--viewer",
            viewer_mode,
            "--run-dir",
            str(run_dir),
            "--web-port",
            str(web_port),
            "--grpc-port",
            str(grpc_port),
        )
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
    log_dir = None
    if log_format == "text":  # a run folder for the logs, with or without the telemetry
        from windfarm_apc_services.telemetry.node import default_run_dir

        run_dir = Path(run_dir or default_run_dir(loaded.farm_id)).resolve()
        log_dir = run_dir / LOGS_DIR
        log_dir.mkdir(parents=True, exist_ok=True)
        run_dir.chmod(0o700)
        log_dir.chmod(0o700)
    elif not telemetry:
        run_dir = None
    plan = LaunchPlan(
        scenario=scenario_arg,
        clock=clock,
        connect=endpoint,
        turbine_ids=tuple(loaded.turbine_ids),
        lockstep_timeout_s=lockstep_timeout_s,
        log_level=log_level,
        extra_args=tuple(extra),
        api_host=api_host,
        api_port=api_port,
        api_token=api_token,
        telemetry_args=telemetry_args,
        farm_controller_args=farm_controller_args,
    )
    setup = UpSetup(
        plan=plan,
        scenario=loaded,
        scenario_arg=scenario_arg,
        connect=connect,
        router_listen=router_listen,
        lease_ms=lease_ms,
        dt_s=dt_s or loaded.plant.dt_s,
        restart=restart,
        token_generated=token_generated,
        viewer=viewer_mode,
        run_dir=Path(run_dir) if run_dir is not None else None,
        record=Path(record) if record is not None else None,
        web_port=web_port,
        grpc_port=grpc_port,
        log_format=log_format,
        log_dir=log_dir,
        workdir=workdir,
    )
    if not secure:
        setup.security = (
            f"insecure: plain TCP to the router at {connect}, no client certificates "
            "(--certs DIR connects with TLS)"
            if connect is not None
            else "insecure: plain TCP, no access control: any process on this machine can "
            "publish on the farm's bus (--insecure)"
        )
        return setup
    if run_dir is not None:
        config_dir = Path(run_dir) / "zenoh"
    else:
        setup.workdir = setup.workdir or tempfile.TemporaryDirectory(prefix="windfarm-up-")
        config_dir = Path(setup.workdir.name) / "zenoh"
    try:
        _secure_links(setup, certs, config_dir, lease_ms)
    except Exception:
        setup.cleanup()
        raise
    return setup
