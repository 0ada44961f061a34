"""A network partition, for real: Linux network namespaces and veth pairs on this machine.

Three "hosts" (namespaces): the router's (with the plant, agents T1 and T3 and a watcher that
prints every FarmState), the farm controller's and agent T2's, each joined to the router's by
its own veth pair with addresses of 10.231.0.0/16, which exist only inside these namespaces
(nothing is routed anywhere else; the machine's own namespace is not touched). The test cuts
T2's link (``ip link set ... down`` inside its namespace: no FIN, no RST, the packets just stop),
checks that the farm drops T2 within the lease and keeps tracking, restores the link and checks
that T2 rejoins by itself; then the same for the farm controller's link (the agents hold their
demands, then the fallback; the controller resumes without a jump). Namespaces are removed
whatever happens.

It needs root and the ``ip`` command (CI runs as root); elsewhere it is skipped with the reason.
Run with ``-s`` to see the measured figures (``FAULT FIGURE`` lines).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
PYTHON = sys.executable
MW = 1e6
LEASE_MS = 1500
STATUS_MAX_AGE_S = 1.0
DEMAND_HOLD_S = 2.0
TRACKING_BOUND_W = 0.15 * MW  # 0.5 % of the installed 30 MW, as in test_faults
PORT = 7447  # inside the router's namespace: nothing else listens there
SUBNET = "10.231"


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10, check=check)


def _namespaces_unavailable() -> str | None:
    """Why this machine cannot run the test, or None."""
    if not sys.platform.startswith("linux"):
        return "network namespaces need Linux"
    if os.geteuid() != 0:
        return "network namespaces need root (CI runs as root)"
    if shutil.which("ip") is None:
        return "the 'ip' command (iproute2) is not installed"
    probe = f"wfprobe{os.getpid()}"
    try:
        result = _ip("netns", "add", probe, check=False)
        if result.returncode != 0:
            return f"'ip netns add' failed: {result.stderr.strip()}"
    finally:
        _ip("netns", "del", probe, check=False)
    return None


class Hosts:
    """Namespaces ``router``, ``fc`` and ``agent``; ``fc`` and ``agent`` each linked to ``router``."""

    def __init__(self) -> None:
        tag = str(os.getpid() % 100000)
        self.ns = {role: f"wf{role}{tag}" for role in ("router", "fc", "agent")}
        # (router-side interface, host-side interface, router address, host address)
        self.links = {
            "fc": (f"wfr{tag}f", f"wff{tag}", f"{SUBNET}.1.1", f"{SUBNET}.1.2"),
            "agent": (f"wfr{tag}a", f"wfa{tag}", f"{SUBNET}.2.1", f"{SUBNET}.2.2"),
        }
        self.created: list[str] = []

    def create(self) -> None:
        for name in self.ns.values():
            _ip("netns", "add", name)
            self.created.append(name)
            self.run(name, "ip", "link", "set", "lo", "up")
        router = self.ns["router"]
        for role, (router_if, host_if, router_addr, host_addr) in self.links.items():
            host = self.ns[role]
            # the pair is made inside the router's namespace, one end moved to the host's
            self.run(
                router, "ip", "link", "add", router_if, "type", "veth", "peer", "name", host_if
            )
            self.run(router, "ip", "link", "set", host_if, "netns", host)
            self.run(router, "ip", "addr", "add", f"{router_addr}/24", "dev", router_if)
            self.run(router, "ip", "link", "set", router_if, "up")
            self.run(host, "ip", "addr", "add", f"{host_addr}/24", "dev", host_if)
            self.run(host, "ip", "link", "set", host_if, "up")

    def run(self, ns: str, *command: str) -> None:
        result = subprocess.run(
            ["ip", "netns", "exec", ns, *command], capture_output=True, text=True, timeout=10
        )
        if result.returncode != 0:
            raise RuntimeError(f"in {ns}: {' '.join(command)}: {result.stderr.strip()}")

    def set_link(self, role: str, up: bool) -> None:
        """Cut (down) or restore (up) a host's link, from inside that host."""
        self.run(self.ns[role], "ip", "link", "set", self.links[role][1], "up" if up else "down")

    def endpoint(self, role: str) -> str:
        return (
            f"tcp/{self.links[role][2]}:{PORT}" if role in self.links else f"tcp/127.0.0.1:{PORT}"
        )

    def remove(self) -> list[str]:
        problems = []
        for name in reversed(self.created):  # deleting a namespace deletes its veth ends
            result = _ip("netns", "del", name, check=False)
            if result.returncode != 0:
                problems.append(f"{name}: {result.stderr.strip()}")
        self.created.clear()
        return problems


class Child:
    """A process in a namespace; its stdout JSON lines are collected with arrival times."""

    def __init__(self, ns: str, args: list[str]) -> None:
        self.process = subprocess.Popen(
            ["ip", "netns", "exec", ns, PYTHON, *args],
            cwd=REPO_ROOT,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
        )
        self.events: list[tuple[float, dict]] = []
        self._changed = threading.Condition()
        self._thread = threading.Thread(target=self._pump, daemon=True)
        self._thread.start()

    def _pump(self) -> None:
        for line in iter(self.process.stdout.readline, ""):
            if line.startswith("{"):
                try:
                    record = json.loads(line)
                except json.JSONDecodeError:
                    continue
                with self._changed:
                    self.events.append((time.monotonic(), record))
                    self._changed.notify_all()

    def wait_for(self, predicate, timeout_s: float, what: str, after_s: float = 0.0):
        deadline = time.monotonic() + timeout_s
        with self._changed:
            while True:
                for t, record in self.events:
                    if t >= after_s and predicate(record):
                        return t, record
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    last = self.events[-1][1] if self.events else None
                    raise AssertionError(f"{what}: not seen within {timeout_s} s; last {last}")
                self._changed.wait(min(remaining, 0.2))

    def between(self, t0: float, t1: float) -> list[dict]:
        with self._changed:
            return [r for t, r in self.events if t0 <= t <= t1]

    def stop(self) -> int | None:
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(5.0)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(5.0)
        self.process.stdout.close()
        return self.process.returncode


def _settled_after(watcher: Child, t0: float, timeout_s: float, hold_s: float = 3.0) -> float:
    """The arrival time of the first state after ``t0`` from which |error| stayed within the
    bound for ``hold_s`` of farm time."""

    deadline = time.monotonic() + timeout_s
    while True:
        since = None
        for record in watcher.between(t0, 1e18):
            if "error_w" not in record:
                continue
            if (
                abs(record["error_w"]) > TRACKING_BOUND_W
                or record["offline"]
                or not record["complete"]
            ):
                since = None
            elif since is None:
                since = record
            elif record["time_s"] - since["time_s"] >= hold_s:
                return since["t"]
        if time.monotonic() > deadline:
            raise AssertionError(f"not settled within {timeout_s} s after t0")
        time.sleep(0.2)


@pytest.fixture
def hosts():
    reason = _namespaces_unavailable()
    if reason is not None:
        pytest.skip(f"network partition test skipped: {reason}")
    made = Hosts()
    try:
        made.create()
        yield made
    finally:
        problems = made.remove()
        assert not problems, f"namespaces left behind: {problems}"


def _scenario_file(tmp_path: Path) -> Path:
    from windfarm_apc.base.runtime import scenario_yaml
    from windfarm_apc.base.scenario import Scenario, load_scenario

    data = load_scenario("study-realtime").model_dump(mode="json")
    data["name"] = "partition"
    data["reference"] = {"kind": "constant", "power_mw": 4.5}
    path = tmp_path / "partition.yaml"
    path.write_text(scenario_yaml(Scenario.model_validate(data)))
    return path


def states(records: list[dict]) -> list[dict]:
    """The FarmState lines among the watcher's lines."""
    return [r for r in records if "error_w" in r]


def figure(name: str, **values: float) -> None:
    print(
        "FAULT FIGURE " + json.dumps({"fault": name, **{k: round(v, 3) for k, v in values.items()}})
    )


def test_a_cut_link_drops_the_agent_and_the_controller_and_both_heal(hosts, tmp_path) -> None:
    scenario = _scenario_file(tmp_path)
    farm_id = f"partition{os.getpid()}"
    children: list[Child] = []

    def start(role: str, *args: str) -> Child:
        child = Child(hosts.ns[role], list(args))
        children.append(child)
        return child

    def service(role: str, module: str, *extra: str) -> Child:
        return start(
            role,
            "-m",
            module,
            "--scenario",
            str(scenario),
            "--clock",
            "realtime",
            "--farm-id",
            farm_id,
            "--zenoh-connect",
            hosts.endpoint(role),
            "--zenoh-connect-timeout-ms",
            "10000",
            "--lease-ms",
            str(LEASE_MS),
            "--log-level",
            "WARNING",
            *extra,
        )

    try:
        router = start(
            "router",
            "-m",
            "windfarm_apc.tools.cli",
            "router",
            "--listen",
            f"tcp/0.0.0.0:{PORT}",
            "--lease-ms",
            str(LEASE_MS),
        )
        router.wait_for(lambda r: r.get("event") == "ready", 15.0, "the router")
        watcher = start("router", __file__, "watch", hosts.endpoint("router"), farm_id)
        plant = service("router", "windfarm_apc_services.plant")
        agents = {
            t: service(
                "agent" if t == "T2" else "router",
                "windfarm_apc_services.turbine_agent",
                "--turbine-id",
                t,
                "--demand-hold-s",
                str(DEMAND_HOLD_S),
            )
            for t in ("T1", "T2", "T3")
        }
        fc = service(
            "fc",
            "windfarm_apc_services.farm_controller",
            "--status-max-age-s",
            str(STATUS_MAX_AGE_S),
        )
        for child in (plant, *agents.values(), fc):
            child.wait_for(lambda r: r.get("event") == "ready", 30.0, "a service ready")
        _settled_after(watcher, 0.0, 60.0)

        # -- T2 cut off: no FIN, no RST; the statuses stop, then the lease expires
        t_cut = time.monotonic()
        hosts.set_link("agent", up=False)
        t_off, _ = watcher.wait_for(
            lambda r: "T2" in r.get("offline", ()), 10.0, "T2 offline", t_cut
        )
        t_token, _ = watcher.wait_for(
            lambda r: "T2" not in r.get("live", ("T2",)), 10.0, "T2's token gone", t_cut
        )
        assert t_off - t_cut < STATUS_MAX_AGE_S + 1.0  # its status too old: out of the loop
        assert t_token - t_cut < LEASE_MS / 1000 + 1.5  # the router's lease on T2's link
        time.sleep(3.0)  # the plant holds T2's commands: the farm keeps its reference
        during = states(watcher.between(t_cut, time.monotonic()))
        assert max(abs(r["error_w"]) for r in during) < TRACKING_BOUND_W
        assert all(r["complete"] for r in during)  # T2 measured by the plant meanwhile
        t_heal = time.monotonic()
        hosts.set_link("agent", up=True)
        t_back, _ = watcher.wait_for(lambda r: r.get("offline") == [], 20.0, "T2 back", t_heal)
        t_settled = _settled_after(watcher, t_back, 30.0)
        rejoin = states(watcher.between(t_heal, t_settled))
        assert max(abs(r["error_w"]) for r in rejoin) < 2 * TRACKING_BOUND_W
        assert agents["T2"].process.poll() is None  # nobody restarted it
        figure(
            "agent link cut (veth down)",
            offline_s=t_off - t_cut,
            token_lost_s=t_token - t_cut,
            rejoined_after_heal_s=t_back - t_heal,
            settled_after_heal_s=t_settled - t_heal,
        )

        # -- the farm controller cut off: the agents hold, then the fallback; it resumes
        last = states(watcher.between(0.0, 1e18))[-1]
        t_cut = time.monotonic()
        hosts.set_link("fc", up=False)
        t_fallback, _ = watcher.wait_for(
            lambda r: r.get("demand_source") == "fallback-last",
            DEMAND_HOLD_S + 5.0,
            "the agents' fallback",
            t_cut,
        )
        assert DEMAND_HOLD_S - 0.5 < t_fallback - t_cut < DEMAND_HOLD_S + 2.0
        time.sleep(1.0)
        t_heal = time.monotonic()
        hosts.set_link("fc", up=True)
        t_first, first = watcher.wait_for(
            lambda r: "error_w" in r, 20.0, "a state after the heal", t_heal
        )
        assert abs(first["total_w"] - last["total_w"]) < TRACKING_BOUND_W  # held meanwhile
        t_settled = _settled_after(watcher, t_first, 30.0)
        resumed = states(watcher.between(t_first, t_settled))
        assert max(abs(r["error_w"]) for r in resumed) < 2 * TRACKING_BOUND_W
        assert fc.process.poll() is None
        figure(
            "farm controller link cut (veth down)",
            cut_s=t_heal - t_cut,
            agents_fallback_after_s=t_fallback - t_cut,
            first_state_after_heal_s=t_first - t_heal,
            settled_after_heal_s=t_settled - t_heal,
        )
    finally:
        for child in reversed(children):
            child.stop()


# ---------------------------------------------------------------------------- the watcher


def _watch(endpoint: str, farm_id: str) -> int:
    """Print one JSON line per FarmState, and one per change of a turbine's demand source
    (run inside the router's namespace)."""
    from windfarm_apc.base.bus import Bus
    from windfarm_apc.base.protocol import FarmState, TurbineStatus
    from windfarm_apc.base.runtime import ServiceRunner
    from windfarm_apc.base.zenoh_config import zenoh_config

    config = zenoh_config("client", [endpoint], connect_timeout_ms=10_000, lease_ms=LEASE_MS)
    sources: dict[str, str | None] = {}
    with ServiceRunner("watch") as runner, Bus(config, farm_id) as bus:
        bus.subscribe(FarmState)
        bus.subscribe(TurbineStatus)
        while not runner.stop_event.is_set():
            state = bus.receive(timeout_s=0.05)
            if state is None:
                continue
            if isinstance(state, TurbineStatus):
                if sources.get(state.turbine_id, "") != state.demand_source:
                    sources[state.turbine_id] = state.demand_source
                    print(
                        json.dumps(
                            {
                                "t": time.monotonic(),
                                "turbine": state.turbine_id,
                                "demand_source": state.demand_source,
                                "p_dem_w": state.p_dem_w,
                            }
                        ),
                        flush=True,
                    )
                continue
            print(
                json.dumps(
                    {
                        "t": time.monotonic(),
                        "tick": state.tick,
                        "time_s": state.time_s,
                        "error_w": state.error_w,
                        "total_w": state.total_power_w,
                        "reference_w": state.reference_w,
                        "live": list(state.live_turbines),
                        "offline": list(state.offline_turbines),
                        "complete": state.measurement_complete,
                    }
                ),
                flush=True,
            )
    return 0


if __name__ == "__main__":
    if len(sys.argv) == 4 and sys.argv[1] == "watch":
        sys.exit(_watch(sys.argv[2], sys.argv[3]))
    print(f"usage: {sys.argv[0]} watch ENDPOINT FARM_ID", file=sys.stderr)
    sys.exit(2)
