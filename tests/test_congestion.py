"""A stalled subscriber of the farm's non-control traffic cannot hold the control loop.

The real farm (its own router, the plant, three agents, the farm controller) runs in real time.
A small subscriber child takes the farm state and the wind field, the way a viewer or the TSO
API watches them, and is then frozen with SIGSTOP: its socket stops being read, so the router's
link to it fills. A filler child publishes large wind fields (the largest a ``WindField`` may
be, about 44 KB each, up to 200 a second: about 190 measured) so that the link fills within
seconds: with every class published BLOCK (four runs) the plant's first deadline miss came
4.7-4.8 s after the SIGSTOP and the farm state then stopped for 5.3-5.4 s (144-159
turbine-ticks missed), until the router closed the frozen link. Without the
filler, the plant's one wind field a second and the farm controller's ten farm states a second
did not fill the loopback socket buffers and Zenoh's queue (``transport/link/tx/queue``: 2
batches of 64 KiB per priority) in 40 s of a frozen subscriber: no miss.

Zenoh's router forwards each message with its publisher's congestion control. A BLOCK message
for a full link waits (up to ``congestion_control/block/wait_before_close``, 5 s, then the link
is closed) on the router's reader of the publisher's link, which holds everything else that
publisher sends: the plant's readings and clock behind its wind field, the farm controller's
demands behind its farm state. With the non-control classes published DROP
(``Message.CONGESTION`` in ``windfarm_apc.base.protocol``), the router drops what the frozen
link cannot take and the loop keeps its deadlines: the plant's deadline misses stay at 0 and
the farm keeps tracking its reference while the subscriber is frozen.
"""

from __future__ import annotations

import json
import re
import signal
import time
from pathlib import Path

import pytest
import zenoh

from tests.support import PYTHON, BusWatcher, Farm, router_spec
from windfarm_apc.base import dtu10mw, protocol
from windfarm_apc.base.bus import Bus
from windfarm_apc.base.protocol import FarmState, PlantTruth, WindField
from windfarm_apc.base.quantities import MW
from windfarm_apc.base.runtime import scenario_yaml
from windfarm_apc.base.scenario import Scenario, load_scenario
from windfarm_apc.base.zenoh_config import free_tcp_port
from windfarm_apc.tools.farm_watch import deadline_misses_in
from windfarm_apc.tools.launcher import LaunchPlan
from windfarm_apc_services.plant.node import MISSED_TICKS_REPORTED

pytestmark = pytest.mark.usefixtures("no_leftover_children")

TURBINES = ("T1", "T2", "T3")  # scenarios/study-realtime.yaml
# Every turbine's share (0.5 / 1 / 1.5 MW) stays within its reach through the frozen window; at
# 4.5 MW one turbine saturated at 9-10 s of farm time (an error of 0.47 MW, no congestion in it).
REFERENCE_W = 3.0 * MW
# The grid code's setpoint accuracy: 0.5 % of the installed 30 MW (docs/grid-code.md).
TRACKING_BOUND_W = 0.005 * 3 * dtu10mw.RATED_POWER_W
FROZEN_S = 15.0  # how long the subscriber stays frozen while the loop is watched
FILL_INTERVAL_S = 0.005  # the filler's publish interval: about 9 MB/s of wind fields
MAX_MISSES = 2  # turbine-ticks missed while the subscriber is frozen (a loaded machine's slack)
MAX_STATE_GAP_S = 0.5  # the farm state (dt 0.1 s) never pauses longer than this

# A viewer-like subscriber of the farm state and the wind field; prints "receiving" once both
# arrived (so the router routes both to it), then takes everything until SIGTERM.
SUBSCRIBER = """
import json, signal, sys, threading
from windfarm_apc.base.bus import Bus
from windfarm_apc.base.protocol import FarmState, WindField
from windfarm_apc.base.zenoh_config import zenoh_config

endpoint, farm_id = sys.argv[1:3]
stop = threading.Event()
signal.signal(signal.SIGTERM, lambda *_: stop.set())
seen, n = set(), 0
with Bus(zenoh_config("client", [endpoint], connect_timeout_ms=10000), farm_id) as bus:
    bus.subscribe(FarmState)
    bus.subscribe(WindField)
    print(json.dumps({"event": "ready"}), flush=True)
    while not stop.is_set():
        message = bus.receive(timeout_s=0.05)
        if message is None:
            continue
        n += 1
        if type(message) not in seen:
            seen.add(type(message))
            if len(seen) == 2:
                print(json.dumps({"event": "receiving"}), flush=True)
print(json.dumps({"event": "finished", "received": n}), flush=True)
"""

# Publishes the largest wind field a WindField may carry every interval, through Bus.publish
# (so with the congestion control the bus gives a WindField), until SIGTERM.
FILLER = """
import json, signal, sys, threading, time
import numpy as np
from windfarm_apc.base.bus import Bus
from windfarm_apc.base.protocol import MAX_WIND_FIELD_CELLS, WindField, encode
from windfarm_apc.base.zenoh_config import zenoh_config

endpoint, farm_id, interval_s = sys.argv[1], sys.argv[2], float(sys.argv[3])
stop = threading.Event()
signal.signal(signal.SIGTERM, lambda *_: stop.set())
nx, ny = 128, MAX_WIND_FIELD_CELLS // 128
rng = np.random.default_rng(1)
field = WindField.from_grid(
    farm_id=farm_id, tick=0, time_s=0.0, x_m=np.arange(nx) * 10.0, y_m=np.arange(ny) * 10.0,
    speed_m_s=rng.uniform(5.0, 10.0, (ny, nx)), wind_direction_deg=270.0,
    turbine_ids=(), turbine_x_m=(), turbine_y_m=(),
)
n, started_s = 0, time.monotonic()
with Bus(zenoh_config("client", [endpoint], connect_timeout_ms=10000), farm_id) as bus:
    bus.publish(field)
    print(json.dumps({"event": "ready", "bytes": len(encode(field))}), flush=True)
    while not stop.is_set():
        bus.publish(field)
        n += 1
        time.sleep(interval_s)
elapsed_s = time.monotonic() - started_s
print(json.dumps({"event": "finished", "published": n, "rate_hz": n / elapsed_s}), flush=True)
"""


def test_only_what_is_watched_is_published_drop(client_config) -> None:
    drop = {FarmState, WindField, PlantTruth}  # watched, never controlled on
    assert {cls for cls in protocol.MESSAGE_TYPES if cls.CONGESTION == "drop"} == drop
    with Bus(client_config(), "farm1") as bus:
        for cls in protocol.MESSAGE_TYPES:
            turbine = "T1" if "{turbine_id}" in cls.KEY_LAYOUT else None
            declared = bus.publisher(cls.key("farm1", turbine)).congestion_control
            expected = (
                zenoh.CongestionControl.DROP if cls in drop else zenoh.CongestionControl.BLOCK
            )
            assert declared == expected, cls.__name__
        assert bus.congestion_of("windfarm/farm1/no/such/key") == zenoh.CongestionControl.BLOCK
    forced = Bus(client_config(), "farm1", congestion_control=zenoh.CongestionControl.BLOCK)
    assert forced.congestion_of(FarmState.key("farm1")) == zenoh.CongestionControl.BLOCK


def test_a_lockstep_farm_service_drops_nothing() -> None:
    """A lockstep run is a record: its farm state and plant truth are not dropped either (a
    dropped truth under load wrote a tick unlike the in-process one)."""
    from windfarm_apc.base.runtime import farm_service_congestion

    assert farm_service_congestion("lockstep") == zenoh.CongestionControl.BLOCK
    assert farm_service_congestion("realtime") is None


def congestion_scenario() -> Scenario:
    """The study farm (9 m/s, TI 5 %) at a constant reference it can make."""
    data = load_scenario("study-realtime").model_dump(mode="json")
    data["name"] = "congestion"
    data["reference"] = {"kind": "constant", "power_mw": REFERENCE_W / MW}
    # the fixed case-3 shares, each within its turbine's reach (above): with shares following
    # the available power T1's share climbs from 0.5 to about 1.5 MW over the first 20 s, more
    # slowly than the law expects of a rotor pitched to 15 deg, and the farm runs up to 0.19 MW
    # short for a few seconds (docs/farm-control.md) whether or not anything is frozen
    data["farm_controller"]["alpha_mode"] = "fixed"
    return Scenario.model_validate(data)


def plant_misses(farm: Farm) -> tuple[int, list[int]]:
    """The turbine-ticks the plant logged as deadline misses so far, and the ticks missed (it
    logs the first ``MISSED_TICKS_REPORTED`` ticks with a miss)."""
    total, ticks = 0, []
    for line in farm.stderr("plant").splitlines():
        found = re.search(r"tick (\d+): deadline missed", line)
        if found:
            total += deadline_misses_in(line[found.start() :])
            ticks.append(int(found.group(1)))
    return total, ticks


def test_a_frozen_subscriber_of_the_farm_state_and_wind_field_holds_no_deadline(
    tmp_path: Path, processes
) -> None:
    port = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    scenario_path = tmp_path / "congestion.yaml"
    scenario = congestion_scenario()
    dt_s = scenario.plant.dt_s
    scenario_path.write_text(scenario_yaml(scenario))
    plan = LaunchPlan(
        scenario=str(scenario_path),
        clock="realtime",
        connect=endpoint,
        turbine_ids=TURBINES,
        farm_id=f"congestion{port}",
        log_level="WARNING",
        extra_args=("--zenoh-connect-timeout-ms", "10000"),
    )
    farm = Farm(plan, tmp_path / "logs", router=router_spec(endpoint))
    subscriber = filler = None
    try:
        farm.start_all()
        with BusWatcher(endpoint, plan.farm_id, (FarmState,)) as watcher:
            watcher.settled_after(
                0.0,
                lambda s: abs(s.error_w) <= TRACKING_BOUND_W and s.measurement_complete,
                3.0,
                60.0,
                "the farm settled at start",
            )
            args = (endpoint, plan.farm_id)
            subscriber = processes.spawn([PYTHON, "-c", SUBSCRIBER, *args], name="subscriber")
            processes.reader(subscriber).wait_for_event("receiving", 20.0)
            filler = processes.spawn(
                [PYTHON, "-c", FILLER, *args, repr(FILL_INTERVAL_S)], name="filler"
            )
            processes.reader(filler).wait_for_event("ready", 20.0)

            misses_before, _ = plant_misses(farm)
            tick_at_stop = watcher.latest().tick
            subscriber.send_signal(signal.SIGSTOP)
            t_stop = time.monotonic()
            time.sleep(FROZEN_S)
            t_end = time.monotonic()
            misses_after, missed_ticks = plant_misses(farm)
            subscriber.send_signal(signal.SIGCONT)

            with watcher.lock:
                arrivals = [t_stop] + [t for t, _ in watcher.since(FarmState, t_stop) if t <= t_end]
            states = watcher.states_between(t_stop, t_end)
        gaps_s = [b - a for a, b in zip(arrivals, [*arrivals[1:], t_end])]
        max_gap_s = max(gaps_s)
        max_error_w = max((abs(s.error_w) for s in states), default=float("inf"))
        n_misses = misses_after - misses_before
        frozen_misses = [tick for tick in missed_ticks if tick > tick_at_stop]
        print(
            "CONGESTION FIGURE "
            + json.dumps(
                {
                    "frozen_s": FROZEN_S,
                    "deadline_misses": n_misses,
                    "first_miss_after_stop_s": (
                        round((frozen_misses[0] - tick_at_stop) * dt_s, 1)
                        if frozen_misses
                        else None
                    ),
                    "states": len(states),
                    "max_state_gap_s": round(max_gap_s, 3),
                    "max_error_mw": round(max_error_w / MW, 3),
                }
            )
        )
        assert len(missed_ticks) < MISSED_TICKS_REPORTED, "the plant's log no longer counts"
        assert n_misses <= MAX_MISSES, (n_misses, frozen_misses)
        assert max_gap_s < MAX_STATE_GAP_S, max_gap_s
        assert max_error_w <= TRACKING_BOUND_W, max_error_w
        assert len(states) >= 0.8 * FROZEN_S / dt_s, len(states)
    finally:
        if subscriber is not None:
            subscriber.send_signal(signal.SIGCONT)
        child_codes = processes.stop_all()
        codes = farm.stop()
    assert all(code == 0 for code in codes.values()), codes
    assert child_codes == [0, 0], child_codes  # the filler, the subscriber
    print("FILLER " + json.dumps(processes.reader(filler).events()[-1]))
    print("SUBSCRIBER " + json.dumps(processes.reader(subscriber).events()[-1]))
