"""Trust no single report: implausible statuses refused, the claims checked against the PCC meter.

Unit tests of the cores (``farm_controller.trust``, ``base.pcc``), the protocol's bounds, and
the farm in process with one turbine's statuses replaced as a faulty or hostile agent would:
absurd numbers, a plausible 0 W from a running turbine, silence, replays. The property: no
status stream from any one turbine keeps the farm's metered export more than 0.3 MW above the
limit for longer than the meter's latency plus 2 s.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.support.messages import example_messages
from windfarm_apc.base import access, dtu10mw, protocol
from windfarm_apc.base.pcc import PCC_LATENCY_S, PccMeter
from windfarm_apc.base.scenario import load_scenario
from windfarm_apc.tools.simulator import run_in_process
from windfarm_apc_services.farm_controller.trust import (
    MAX_POWER_RATE_W_S,
    PCC_TOLERANCE_W,
    PccCheck,
    StatusPlausibility,
    cap_demand_rise,
)

LIMIT_MW = 6.0
DT_S = 0.1
ABOVE_MW = 0.3  # the operator's tolerance above the limit
LONGEST_ABOVE_S = PCC_LATENCY_S + 2.0
# The farm starts greedy and comes down to the limit at its turbines' rate: the statuses are
# tampered with, and the farm's export judged, from this tick on.
SETTLED_TICK = 150


@dataclasses.dataclass(frozen=True)
class _Status:
    turbine_id: str
    tick: int
    p_gen_w: float
    p_dem_w: float = 3e6
    available_power_w: float | None = 3.5e6


def _example(cls, tick: int):
    """The example message of ``cls`` (tests/support/messages.py) of T1 at ``tick``."""
    return next(m for m in example_messages("farm1", "T1", tick) if isinstance(m, cls))


# ---------------------------------------------------------------------------- the cores


def test_a_status_outside_a_turbines_range_or_not_finite_is_refused() -> None:
    judge = StatusPlausibility(DT_S)
    assert judge.judge(_Status("T1", 0, 3e6)) is None
    for p in (-1e12, 1e12, math.nan, math.inf, 1.2 * dtu10mw.RATED_POWER_W):
        assert judge.judge(_Status("T1", 1, p)) is not None
    assert judge.judge(_Status("T1", 1, 3e6, available_power_w=math.nan)) is not None
    assert judge.refused == 6
    assert judge.implausible(1) == ("T1",)
    assert judge.implausible(1 + round(10.0 / DT_S)) == ()  # listed for a while only


def test_a_status_faster_than_the_turbine_can_change_is_refused_then_believed_in_time() -> None:
    judge = StatusPlausibility(DT_S)
    assert judge.judge(_Status("T1", 0, 3e6)) is None
    assert judge.judge(_Status("T1", 1, 2.95e6)) is None  # turbulence: fine
    assert "more than a turbine can" in judge.judge(_Status("T1", 2, 0.0))
    # judged against the last accepted status: the allowance grows with the time since it
    ticks = math.ceil((2.95e6 - 0.5e6) / MAX_POWER_RATE_W_S / DT_S) + 1
    assert judge.judge(_Status("T1", 1 + ticks, 0.0)) is None


def test_the_pcc_check_alarms_beyond_its_tolerance_and_steers_on_the_meter() -> None:
    check = PccCheck()
    assert check.view(0, 6e6).power_w is None  # no meter heard
    check.take(0, 6.05e6)
    quiet = check.view(1, 6e6)
    assert quiet.discrepancy_w == pytest.approx(0.05e6) and not quiet.alarm
    assert quiet.correction_w == 0.0
    check.take(1, 9e6)  # the claims of tick 1 say 6 MW; the meter 9 MW
    loud = check.view(2, 6e6)
    assert loud.alarm and loud.correction_w == pytest.approx(3e6) and check.alarms == 1
    check.take(2, 6e6 + 0.7 * PCC_TOLERANCE_W)  # within the tolerance, not yet half of it
    assert check.view(3, 6e6).alarm
    check.take(3, 6e6)
    assert not check.view(4, 6e6).alarm
    check.take(1, 20e6)  # a late, older reading replaces nothing
    assert check.view(5, 6e6).power_w == 6e6


def test_the_rise_cap_keeps_the_sum_of_the_controlled_demands() -> None:
    out = cap_demand_rise([3e6, 2e6, 4e6], [2e6, 2.5e6, 4e6], [True, True, True])
    assert math.fsum(out) == pytest.approx(8.5e6)
    assert out[1] == 2e6 and out[0] == pytest.approx(2.5e6)
    # falling only: untouched; offline turbines are not counted
    assert cap_demand_rise([1e6, 2e6], [2e6, 2e6], [True, True]) == [1e6, 2e6]
    assert cap_demand_rise([5e6, 1e6], [2e6, 2e6], [False, True]) == [5e6, 1e6]


def test_the_meter_reports_its_latency_late() -> None:
    meter = PccMeter(DT_S)
    n = meter.latency_ticks
    assert n == round(PCC_LATENCY_S / DT_S) >= 1
    readings = [meter.measure(k, [k * 1e6, 1.0]) for k in range(n + 3)]
    assert readings[:n] == [None] * n
    assert readings[n].measured_tick == 0 and readings[n + 2].export_power_w == 2e6 + 1.0
    with pytest.raises(ValueError, match="latency_s"):
        PccMeter(DT_S, latency_s=-1.0)


def test_the_protocol_bounds_a_status_and_only_the_plant_or_meter_publish_the_pcc() -> None:
    decoder = protocol.Decoder("farm1")
    refused = []
    decoder.on_reject = lambda reason, key, detail: refused.append((reason, key))
    good = _example(protocol.TurbineStatus, 3)
    key = protocol.TurbineStatus.key("farm1", "T1")
    assert decoder.decode(protocol.TurbineStatus, key, protocol.encode(good)) is not None
    lie = json.dumps({**json.loads(protocol.encode(good)), "p_gen_w": -1e12})
    assert decoder.decode(protocol.TurbineStatus, key, lie) is None
    assert refused == [("invalid", key)]
    publishers = [
        who for who, (classes, _) in access.PUBLISHES.items() if protocol.PccMeasurement in classes
    ]
    assert sorted(publishers) == ["grid-meter", "plant"]
    assert protocol.PccMeasurement not in access.TURBINE_PUBLISHES


# ---------------------------------------------------------------------------- the farm, in process


def _limited_farm(duration_s: float = 50.0):
    scenario = load_scenario("study-realtime")
    return scenario.model_copy(
        update={
            "duration_s": duration_s,
            "warmup_s": 0.0,
            "reference": scenario.reference.model_copy(update={"power_mw": LIMIT_MW}),
        }
    )


def _farm_power_mw(result) -> np.ndarray:
    table = result.trace.to_pandas()
    turbines = table[table.turbine_id != "farm"]
    power_mw = turbines.groupby("tick").p_gen_w.sum().to_numpy() / 1e6
    return power_mw[SETTLED_TICK:]


def _longest_above_s(power_mw: np.ndarray) -> float:
    longest = run = 0
    for above in power_mw > LIMIT_MW + ABOVE_MW:
        run = run + 1 if above else 0
        longest = max(longest, run)
    return longest * DT_S


def _lying(turbine_id: str, p_gen_w: float, from_tick: int = SETTLED_TICK):
    def tamper(tick, statuses):
        if tick >= from_tick and turbine_id in statuses:
            statuses = dict(statuses)
            statuses[turbine_id] = dataclasses.replace(statuses[turbine_id], p_gen_w=p_gen_w)
        return statuses

    return tamper


@pytest.mark.parametrize("p_gen_w", [-1e12, 1e12, 0.0])
def test_one_lying_turbine_does_not_lift_the_farm_above_its_limit(p_gen_w: float) -> None:
    # Before: T1 claiming -1e12 W made the law ask T2 and T3 for 10 MW each (the farm rose to
    # 9.5 MW under a 6 MW limit); +1e12 shed it to 0; 0 W (plausible) lifted it by T1's power.
    result = run_in_process(_limited_farm(), tamper_statuses=_lying("T1", p_gen_w))
    power_mw = _farm_power_mw(result)
    assert np.all(np.isfinite(power_mw))
    assert power_mw.max() <= LIMIT_MW + ABOVE_MW
    # and it still delivers: under the alarm the turbines in the loop are asked for no more
    # than the limit between them, so a farm with saturated turbines falls a little short
    assert power_mw[-100:].mean() >= 0.9 * LIMIT_MW


_ACTIONS = st.one_of(
    st.just(("honest",)),
    st.just(("silent",)),
    st.tuples(st.just("replay"), st.integers(1, 80)),
    st.tuples(st.just("claim"), st.floats(allow_nan=True, allow_infinity=True)),
    st.tuples(st.just("claim"), st.floats(-0.2e6, 11e6)),
    st.tuples(st.just("scale"), st.floats(-1.0, 3.0)),
)


def _hostile(turbine_id: str, segments):
    """A status stream of ``turbine_id``: segments of (ticks, action), once settled."""
    plan: list[tuple] = []
    for ticks, action in segments:
        plan += [action] * ticks
    history: dict[int, object] = {}

    def tamper(tick, statuses):
        honest = statuses.get(turbine_id)
        if honest is not None:
            history[tick] = honest
        k = tick - SETTLED_TICK
        if honest is None or k < 0 or k >= len(plan):
            return statuses
        action = plan[k]
        statuses = dict(statuses)
        if action[0] == "silent":
            del statuses[turbine_id]
        elif action[0] == "replay":
            old = history.get(tick - action[1])
            if old is not None:
                statuses[turbine_id] = old
        elif action[0] == "claim":
            statuses[turbine_id] = dataclasses.replace(honest, p_gen_w=action[1])
        elif action[0] == "scale":
            statuses[turbine_id] = dataclasses.replace(honest, p_gen_w=honest.p_gen_w * action[1])
        return statuses

    return tamper


@settings(
    max_examples=10,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(
    turbine_id=st.sampled_from(["T1", "T2", "T3"]),
    segments=st.lists(st.tuples(st.integers(5, 120), _ACTIONS), min_size=1, max_size=5),
)
def test_no_single_turbines_statuses_keep_the_farm_above_its_limit(turbine_id, segments) -> None:
    result = run_in_process(_limited_farm(), tamper_statuses=_hostile(turbine_id, segments))
    power_mw = _farm_power_mw(result)
    assert np.all(np.isfinite(power_mw))
    assert _longest_above_s(power_mw) <= LONGEST_ABOVE_S


# ---------------------------------------------------------------------------- sizes on the bus


def test_an_oversized_message_is_refused_before_it_reaches_a_service(client_config, farm_id):
    # Before: Zenoh's default 1 GiB bound; T1's 16 MiB status reached the farm controller,
    # whose memory grew by 10 MB before its decoder refused it.
    import threading

    import zenoh

    from windfarm_apc.base.zenoh_config import MAX_MESSAGE_BYTES, open_session

    key = protocol.TurbineStatus.key(farm_id, "T1")
    received: list[int] = []
    arrived = threading.Event()

    def on_sample(sample: zenoh.Sample) -> None:
        received.append(len(sample.payload))
        arrived.set()

    big = b"x" * (16 * 1024 * 1024)
    # the sender takes as much as it likes: the bound is the receivers'
    sender_config = client_config(extra_json5={"transport/link/rx/max_message_size": 1 << 30})
    with open_session(client_config()) as service, open_session(sender_config) as sender:
        subscriber = service.declare_subscriber(key, on_sample)
        time.sleep(0.5)  # the subscription reaches the router
        # BLOCK: a sender that insists (with DROP a large message may be dropped on the way)
        block = zenoh.CongestionControl.BLOCK
        sender.put(key, big, congestion_control=block)
        sender.put(key, b"y" * (MAX_MESSAGE_BYTES // 2), congestion_control=block)  # arrives
        assert arrived.wait(10.0)
        time.sleep(1.0)
        subscriber.undeclare()
    assert received == [MAX_MESSAGE_BYTES // 2]


# ---------------------------------------------------------------------------- the telemetry's clock


def test_the_telemetry_refuses_statuses_far_ahead_of_the_plant() -> None:
    # Before: 20,000 far-ahead statuses left 40,002 open ticks and slowed every message 700x.
    from windfarm_apc_services.telemetry.recording import TickAssembler

    assembler = TickAssembler()
    assembler.add(_example(protocol.SensorReading, 10))
    for tick in range(1000, 21000):
        assembler.add(_example(protocol.TurbineStatus, tick))
    assert assembler.n_ahead == 20000
    assert len(assembler._open) <= 2
    # within the bound a status is kept as before
    assembler.add(_example(protocol.TurbineStatus, 10 + protocol.MAX_TICKS_AHEAD))
    assert assembler.n_ahead == 20000
