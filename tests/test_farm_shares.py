"""Shares that follow each turbine's available power (``farm_controller.alpha_mode``).

The core's lag towards the available-power proportions (sum 1, convergence, a turbine with no
estimate keeps its fixed share, bumpless), the supervisor's restart of the shares at the
demands in force when the live set changes, the scenario field, and in process: the farm
reaching a reference near its limit that the study's fixed alpha does not.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from windfarm_apc.base.protocol import SensorReading, TurbineStatus
from windfarm_apc.base.quantities import MW
from windfarm_apc.base.scenario import load_scenario, parse_scenario
from windfarm_apc_services.farm_controller.core import (
    FarmController,
    FarmControllerParams,
    available_shares,
)
from windfarm_apc_services.farm_controller.supervisor import FarmSupervisor

DT = 0.1
CASE3 = (1 / 6, 1 / 3, 1 / 2)


def shares_law(law="open_loop", alpha=CASE3, tau_s=10.0, **kw) -> FarmController:
    return FarmController(
        FarmControllerParams(
            n_turbines=len(alpha),
            dt_s=DT,
            alpha=alpha,
            law=law,
            alpha_mode="available",
            alpha_time_constant_s=tau_s,
            **kw,
        )
    )


availability = st.one_of(st.none(), st.floats(0.0, 12 * MW))


@settings(max_examples=200, deadline=None)
@given(
    controlled=st.lists(st.booleans(), min_size=2, max_size=5).filter(any),
    ticks=st.lists(
        st.tuples(st.floats(0.01, 2.0), st.lists(availability, min_size=5, max_size=5)),
        min_size=1,
        max_size=30,
    ),
)
def test_the_shares_sum_to_1_over_the_controlled_turbines(controlled, ticks):
    n = len(controlled)
    fixed = np.array([1.0 if c else 0.0 for c in controlled])
    fixed /= fixed.sum()
    farm = shares_law(alpha=tuple(fixed))
    for dt_s, available in ticks:
        out = farm.step(5 * MW, [0.0] * n, [False] * n, dt_s, available_w=available[:n])
        assert math.fsum(out.alpha) == pytest.approx(1.0, abs=1e-9)
        assert all(a >= 0.0 for a in out.alpha)
        assert all(a == 0.0 for a, c in zip(out.alpha, controlled) if not c)
        assert out.p_dem_w == pytest.approx([a * 5 * MW for a in out.alpha])


def test_a_controller_starting_from_rest_starts_its_shares_at_the_available_power():
    """No demand is in force to keep at the first step: starting the shares at the fixed alpha
    would move power off the upstream turbine and back over tau (a start-up cycle of its
    thrust), so they start where they tend."""
    farm = shares_law(tau_s=10.0)
    available = [5.2 * MW, 2.1 * MW, 2.6 * MW]
    out = farm.step(9 * MW, [0.0] * 3, [False] * 3, DT, available_w=available)
    assert np.array(out.alpha) == pytest.approx(np.array(available) / sum(available), abs=1e-12)
    # with no estimate yet, the fixed alpha is where they start (and then lag from)
    farm = shares_law(tau_s=10.0)
    out = farm.step(9 * MW, [0.0] * 3, [False] * 3, DT, available_w=[None] * 3)
    assert out.alpha == pytest.approx(CASE3, abs=1e-12)


def test_the_shares_converge_to_the_available_power_proportions_with_the_stated_lag():
    tau_s = 10.0
    farm = shares_law(tau_s=tau_s)
    farm.reset_shares(CASE3)  # a live-set change: the shares start at the alpha in force
    available = [5.2 * MW, 2.1 * MW, 2.6 * MW]
    proportions = np.array(available) / sum(available)
    start = np.array(CASE3)
    for _ in range(int(round(tau_s / DT))):
        out = farm.step(9 * MW, [0.0] * 3, [False] * 3, DT, available_w=available)
    # one time constant: 1 - 1/e of the way
    assert np.array(out.alpha) == pytest.approx(
        proportions + (start - proportions) * math.exp(-1.0), abs=1e-9
    )
    for _ in range(int(round(10 * tau_s / DT))):
        out = farm.step(9 * MW, [0.0] * 3, [False] * 3, DT, available_w=available)
    assert np.array(out.alpha) == pytest.approx(proportions, abs=1e-4)
    # the study's T3 is asked for what it can make, not 4.5 MW
    assert out.p_dem_w[2] == pytest.approx(9 * MW * 2.6 / 9.9, rel=1e-3)
    assert farm.shares == pytest.approx(out.alpha)


def test_a_turbine_with_no_estimate_keeps_its_fixed_share():
    farm = shares_law()
    for k in range(2000):
        available = [5 * MW + 1e5 * math.sin(k / 30), None, 2 * MW]
        out = farm.step(8 * MW, [0.0] * 3, [False] * 3, DT, available_w=available)
        assert out.alpha[1] == pytest.approx(CASE3[1], abs=1e-12)
    rest = 1.0 - CASE3[1]
    assert out.alpha[0] / out.alpha[2] == pytest.approx(5 / 2, rel=0.03)
    assert out.alpha[0] + out.alpha[2] == pytest.approx(rest)
    # no estimate at all: the fixed alpha
    assert tuple(available_shares(CASE3, None)) == pytest.approx(CASE3)
    assert tuple(available_shares(CASE3, [None, None, None])) == pytest.approx(CASE3)


@settings(max_examples=40, deadline=None)
@given(
    before=st.lists(st.floats(0.5 * MW, 10 * MW), min_size=3, max_size=3),
    after=st.lists(st.floats(0.0, 10 * MW), min_size=3, max_size=3),
    reference_w=st.floats(1 * MW, 30 * MW),
    tau_s=st.floats(1.0, 20.0),
)
def test_a_change_in_the_available_power_moves_the_demands_gradually(
    before, after, reference_w, tau_s
):
    """A step in every turbine's available power: each tick's demands move by at most
    ``dt/tau`` of the farm reference (no jump), and they get there."""
    farm = shares_law(tau_s=tau_s)
    for _ in range(int(8 * tau_s / DT)):
        last = farm.step(reference_w, [0.0] * 3, [False] * 3, DT, available_w=before).p_dem_w
    bound_w = (1.0 - math.exp(-DT / tau_s)) * reference_w + 1.0
    for _ in range(int(8 * tau_s / DT)):
        now = farm.step(reference_w, [0.0] * 3, [False] * 3, DT, available_w=after).p_dem_w
        assert max(abs(a - b) for a, b in zip(now, last)) <= bound_w
        last = now


def test_the_saturation_aware_gain_removes_the_error_in_one_tick():
    """closed_loop, one of three saturated: with the gain the two unsaturated turbines take the
    whole error at once (the study's K_I takes two thirds of it)."""
    for gain, expected in ((False, 2 / 3), (True, 1.0)):
        farm = shares_law("closed_loop", alpha=(1 / 3,) * 3, saturation_gain=gain)
        out = farm.step(9 * MW, [3 * MW, 3 * MW, 2.1 * MW], [False, False, True], DT)
        correction_w = sum(out.correction_w)
        assert correction_w == pytest.approx(expected * 0.9 * MW), gain
    with pytest.raises(ValueError, match="saturation_gain applies to law closed_loop only"):
        shares_law("closed_loop_aw", saturation_gain=True)
    with pytest.raises(ValueError, match="alpha_mode must be one of fixed, available"):
        FarmControllerParams(n_turbines=3, dt_s=DT, alpha_mode="adaptive")


# ---------------------------------------------------------------------------- the supervisor


def _status(tick, turbine_id, p_gen_w, p_dem_w, available_w):
    return TurbineStatus(
        farm_id="f",
        tick=tick,
        time_s=tick * DT,
        turbine_id=turbine_id,
        p_gen_w=p_gen_w,
        saturated=False,
        mode="tracking",
        p_dem_w=p_dem_w,
        available_power_w=available_w,
        pitch_deg=0.0,
        rotor_speed_rad_s=0.8,
        rotor_speed_reference_rad_s=0.8,
        demand_source="farm",
    )


def _reading(tick, turbine_id, p_w, available_w):
    """The plant's reading of a turbine (with the available power where the protocol still
    carries it: an offline turbine's is not what these tests are about)."""
    fields = dict(
        farm_id="f",
        tick=tick,
        time_s=tick * DT,
        turbine_id=turbine_id,
        rotor_wind_speed_m_s=8.0,
        rotor_speed_rad_s=0.8,
        generator_speed_rad_s=40.0,
        pitch_deg=0.0,
        generator_torque_n_m=1e5,
        generator_power_w=p_w,
        thrust_n=5e5,
        available_power_w=available_w,
        online=True,
    )
    return SensorReading(**{k: v for k, v in fields.items() if k in SensorReading.model_fields})


@pytest.mark.parametrize("law_name", ["closed_loop_aw", "closed_loop"])
def test_a_turbine_lost_and_back_keeps_the_demands_in_force(law_name):
    """T3's agent is lost for 30 s and comes back: at each change of the live set every
    controlled turbine's demand stays where it was (the shares restart at the demands in
    force and move from there with their lag); without that restart T3 came back at a share
    near 0 and was asked for nothing."""
    ids = ("T1", "T2", "T3")
    available = {"T1": 5.5 * MW, "T2": 3.0 * MW, "T3": 3.2 * MW}
    supervisor = FarmSupervisor(
        "f", ids, DT, shares_law(law_name, tau_s=5.0), np.full(10, 9.0 * MW)
    )
    power = {"T1": 3.0 * MW, "T2": 3.0 * MW, "T3": 3.0 * MW}
    demand = dict(power)
    jumps = {}
    live = set(ids)
    for tick in range(1200):
        phase = "lost" if 300 <= tick < 600 else "back" if tick >= 600 else "all"
        live = {"T1", "T2"} if phase == "lost" else set(ids)
        got = {t: _status(tick, t, power[t], demand[t], available[t]) for t in ids if t in live}
        for t in ids:
            supervisor.take_reading(_reading(tick, t, power[t], available[t]))
        step = supervisor.step(tick, got, frozenset(live))
        new = dict(zip(ids, step.demands_w))
        if tick in (300, 600):
            jumps[phase] = {t: abs(new[t] - demand[t]) for t in live}
        demand = new
        power = {t: min(demand[t], available[t]) for t in ids}  # the one-sample loop
    for phase, by_turbine in jumps.items():
        for t, jump_w in by_turbine.items():
            assert jump_w < 0.05 * MW, (phase, t, jump_w)
    # and then the shares follow the available power again
    total = sum(available.values())
    assert supervisor.farm.shares == pytest.approx([available[t] / total for t in ids], abs=1e-3)
    assert sum(power.values()) == pytest.approx(9.0 * MW, abs=0.01 * MW)


# ---------------------------------------------------------------------------- the scenario


def test_the_scenario_names_a_wrong_alpha_mode():
    data = load_scenario("study-realtime").model_dump()
    data["farm_controller"]["alpha_mode"] = "adaptive"
    with pytest.raises(ValueError, match=r"farm_controller\.alpha_mode: Input should be"):
        parse_scenario(data)
    data["farm_controller"].update(alpha_mode="available", saturation_gain=True)
    with pytest.raises(ValueError, match=r"farm_controller\.saturation_gain: applies to law"):
        parse_scenario(data)
    data["farm_controller"].update(law="closed_loop")
    assert parse_scenario(data).farm_controller.saturation_gain


# ---------------------------------------------------------------------------- in process


def _near_limit_error_mw(alpha_mode: str) -> np.ndarray:
    """P_farm - r after the warm-up, the study's law with case-3 alpha at 9.3 MW."""
    from windfarm_apc.base import trace
    from windfarm_apc.tools.simulator import run_in_process

    data = load_scenario("study-realtime").model_dump()
    data["farm_controller"].update(law="closed_loop", alpha_mode=alpha_mode)
    data["reference"] = {"kind": "constant", "power_mw": 9.3}  # 95 % of greedy's 9.77 MW
    data["duration_s"], data["warmup_s"] = 480.0, 240.0
    scenario = parse_scenario(data)
    table = run_in_process(scenario).trace
    t = trace.farm_series(table, "time_s")
    error = trace.farm_series(table, "p_gen_w") - trace.farm_series(table, "reference_w")
    return error[t >= scenario.warmup_s] / MW


def test_near_its_limit_the_farm_tracks_with_available_shares_not_with_fixed_ones():
    """The study's law, case-3 alpha, 9.3 MW: fixed alpha asks T3 for 4.65 MW where it makes
    about 2.6 and two turbines sit saturated, the correction on T1 alone; shares that follow
    the available power keep the farm within the benchmark's 0.3 MW band."""
    fixed, available = _near_limit_error_mw("fixed"), _near_limit_error_mw("available")
    rms = {
        k: float(np.sqrt(np.mean(e**2))) for k, e in (("fixed", fixed), ("available", available))
    }
    inside = {
        k: float(np.mean(np.abs(e) <= 0.3)) for k, e in (("fixed", fixed), ("available", available))
    }
    assert rms["available"] < 0.5 * rms["fixed"], rms  # 0.10 against 0.29 MW (seed 1)
    assert inside["available"] > inside["fixed"] + 0.1, inside  # 95 % against 81 %
