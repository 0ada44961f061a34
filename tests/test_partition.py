"""A network partition, for real: Linux network namespaces and veth pairs on this machine.

Three "hosts" (namespaces): the router's (with the plant, agents T1 and T3 and a watcher that
prints every FarmState), the farm controller's and agent T2's, each joined to the router's by
its own veth pair with addresses of 10.231.0.0/16, which exist only inside these namespaces
(nothing is routed anywhere else; the machine's own namespace is not touched). The test cuts
T2's link (``ip link set ... down`` inside its namespace: no FIN, no RST, the packets just stop),
checks that the farm drops T2 within the lease and keeps tracking, restores the link and checks
that T2 rejoins by itself; then the same for the farm controller's link (the agents hold their
demands, then the fallback; the controller resumes without a jump). Namespaces are removed
whatever happens (the namespace plumbing is shared: ``tests/support/netns.py``).

It needs root and the ``ip`` command (CI runs as root); elsewhere it is skipped with the reason.
Run with ``-s`` to see the measured figures (``FAULT FIGURE`` lines).
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import pytest

from tests.support import netns
from tests.support.netns import Hosts, NamespaceChild
from windfarm_apc.base.quantities import MW

LEASE_MS = 1500
STATUS_MAX_AGE_S = 1.0
DEMAND_HOLD_S = 2.0
TRACKING_BOUND_W = 0.15 * MW  # 0.5 % of the installed 30 MW, as in test_faults
PORT = 7447  # inside the router's namespace: nothing else listens there
ROLES = ("router", "fc", "agent")
LINKS = (("router", "fc"), ("router", "agent"))  # fc and agent each linked to router


def _endpoint(hosts: Hosts, role: str) -> str:
    """Where a process of ``role`` finds the router: across its link, or on loopback."""
    address = "127.0.0.1" if role == "router" else hosts.address("router", role)
    return f"tcp/{address}:{PORT}"


def _settled_after(
    watcher: NamespaceChild, t0: float, timeout_s: float, hold_s: float = 3.0
) -> float:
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
    with netns.hosts(ROLES, LINKS, "network partition test") as made:
        yield made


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
    children: list[NamespaceChild] = []

    def start(role: str, *args: str) -> NamespaceChild:
        child = NamespaceChild(hosts.ns[role], list(args))
        children.append(child)
        return child

    def service(role: str, module: str, *extra: str) -> NamespaceChild:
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
            _endpoint(hosts, role),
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
        watcher = start(  # as a module: ``tests.support`` is found from the repository root
            "router", "-m", "tests.test_partition", "watch", _endpoint(hosts, "router"), farm_id
        )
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
        share_w = states(watcher.between(0.0, 1e18))[-1]["p_gen_w"]["T2"]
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
        time.sleep(3.0)
        # the flow loses T2's token as when its agent is killed (its turbine, simulated in the
        # agent's process, is cut off from the flow's wind): T2 trips, at most its share is
        # missing while the others ramp up, and the export stays within the operator's limit
        during = states(watcher.between(t_cut, time.monotonic()))
        assert max(abs(r["error_w"]) for r in during) < share_w + TRACKING_BOUND_W
        assert all(
            r["pcc_w"] <= r["reference_w"] + TRACKING_BOUND_W
            for r in during
            if r["pcc_w"] is not None
        )
        assert all(r["complete"] for r in during)  # T2 measured by the flow meanwhile
        t_heal = time.monotonic()
        hosts.set_link("agent", up=True)
        t_back, _ = watcher.wait_for(lambda r: r.get("offline") == [], 20.0, "T2 back", t_heal)
        t_settled = _settled_after(watcher, t_back, 30.0)
        rejoin = states(watcher.between(t_heal, t_settled))
        # the flow starts the tripped turbine again (no generator torque): the farm controller
        # raises it from there, the export within the operator's limit
        assert max(abs(r["error_w"]) for r in rejoin) < share_w + TRACKING_BOUND_W
        assert all(
            r["pcc_w"] <= r["reference_w"] + TRACKING_BOUND_W
            for r in rejoin
            if r["pcc_w"] is not None
        )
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
                        "pcc_w": state.pcc_power_w,
                        "p_gen_w": {x.turbine_id: x.p_gen_w for x in state.turbines},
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
