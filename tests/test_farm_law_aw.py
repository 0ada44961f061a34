"""The operator's farm law ``closed_loop_aw``: no windup, setpoints carried by the feed-forward.

Most tests run the law against a small ideal plant: each turbine makes its demand one tick later
(the one-sample loop), within its available power and within its own ramp rates, and reports
itself saturated when its demand is above what it can make. Where the study's literal law
(``closed_loop``) fails an anti-windup case, the test runs it too and asserts that it fails
(the reference above capacity: it overshoots on the way back; the rate-limited up-step: its
integrator winds up), which shows the test can fail. The other cases check ``closed_loop_aw``
alone.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from windfarm_apc_services.farm_controller.core import (
    FarmController,
    FarmControllerParams,
    water_fill,
)
from windfarm_apc_services.farm_controller.laws.params import DEFAULT_DEMAND_RAMP_DOWN_W_S

MW = 1e6
RATED = 10 * MW
DT = 0.1
# the law's own limit on a demand's fall (laws/params.py): a farm above its reference sheds at
# the slower of that and the turbines' own down rate
DEMAND_RAMP_W_S = DEFAULT_DEMAND_RAMP_DOWN_W_S


class IdealPlant:
    """P_gen[k+1] = clip(P_dem[k], P_gen[k] - down dt, P_gen[k] + up dt), at most available."""

    def __init__(self, available_w, power_w, up_w_s=140e3, down_w_s=650e3) -> None:
        self.available = np.asarray(available_w, dtype=float)
        self.power = np.asarray(power_w, dtype=float)
        self.up = np.broadcast_to(np.asarray(up_w_s, dtype=float), self.power.shape)
        self.down = np.broadcast_to(np.asarray(down_w_s, dtype=float), self.power.shape)
        self.saturated = np.zeros(self.power.size, dtype=bool)

    def step(self, demand_w) -> None:
        d = np.asarray(demand_w, dtype=float)
        moved = np.clip(d, self.power - self.down * DT, self.power + self.up * DT)
        self.saturated = d > self.available + 1.0
        self.power = np.minimum(moved, self.available)


class LatchingPlant(IdealPlant):
    """As the turbine controller flags it: a saturated turbine leaves saturation only once it
    is asked for less than its available power by the exit margin (0.5 %)."""

    def step(self, demand_w) -> None:
        was = self.saturated.copy()
        super().step(demand_w)
        d = np.asarray(demand_w, dtype=float)
        self.saturated |= was & (d > 0.995 * self.available)


def law(name: str, n: int = 3, alpha=None, **settings) -> FarmController:
    return FarmController(
        FarmControllerParams(n_turbines=n, dt_s=DT, alpha=alpha, law=name, **settings)
    )


def run(controller: FarmController, plant: IdealPlant, reference_w, n_ticks: int):
    """Closed loop for n_ticks; returns farm power, integrator, demand sums per tick."""
    ref = np.broadcast_to(np.asarray(reference_w, dtype=float), (n_ticks,))
    power, integrator, demands = [], [], []
    for k in range(n_ticks):
        out = controller.step(
            float(ref[k]),
            plant.power.tolist(),
            plant.saturated.tolist(),
            DT,
            available_w=plant.available.tolist(),
        )
        power.append(float(plant.power.sum()))
        integrator.append(out.integrator_w)
        demands.append(out.p_dem_w)
        plant.step(out.p_dem_w)
    return np.asarray(power), np.asarray(integrator), np.asarray(demands)


def step_reference(before_w: float, after_w: float, at_tick: int, n_ticks: int) -> np.ndarray:
    ref = np.full(n_ticks, after_w)
    ref[:at_tick] = before_w
    return ref


# --- the fill ----------------------------------------------------------------------------


def test_water_fill_shares_by_weight_and_passes_what_a_capped_turbine_cannot_take():
    x = water_fill([1 / 6, 1 / 3, 1 / 2], [0, 0, 0], [10 * MW, 10 * MW, 2 * MW], 9 * MW)
    assert x.sum() == pytest.approx(9 * MW)
    assert x[2] == pytest.approx(2 * MW)
    assert x[1] / x[0] == pytest.approx(2.0)  # the rest in the ratio of their weights


def test_water_fill_returns_the_bounds_when_the_total_cannot_be_met():
    assert water_fill([0.5, 0.5], [0, 0], [1 * MW, 2 * MW], 9 * MW) == pytest.approx([MW, 2 * MW])
    assert water_fill([0.5, 0.5], [1 * MW, 1 * MW], [5 * MW] * 2, 0.0) == pytest.approx([MW, MW])


def test_water_fill_uses_the_reserve_ceiling_only_when_the_first_falls_short():
    soft, hard = [4.75 * MW, 4.75 * MW], [5 * MW, 5 * MW]
    assert water_fill([0.5, 0.5], [0, 0], soft, 9 * MW, hard) == pytest.approx([4.5 * MW] * 2)
    assert water_fill([0.5, 0.5], [0, 0], soft, 9.8 * MW, hard) == pytest.approx([4.9 * MW] * 2)


# --- anti-windup cases ---------------------------------------------------------------------


def test_clip_reference_above_capacity_the_integrator_stays_bounded_and_recovers_at_once():
    """r above what the farm can make for 60 s, then a reachable r: no overshoot after it."""
    n_ticks, at = 900, 600
    ref = step_reference(40 * MW, 7 * MW, at, n_ticks)
    worst = {}
    for name in ("closed_loop_aw", "closed_loop"):
        plant = IdealPlant([4 * MW, 3 * MW, 3 * MW], [4 * MW, 3 * MW, 3 * MW])
        power, integrator, demands = run(law(name), plant, ref, n_ticks)
        assert np.all(demands <= RATED) and np.all(demands >= 0.0)
        shed = 20  # ticks: the study's law has no demand ramp
        if name == "closed_loop_aw":  # from 10 to 7 MW at three demand ramps
            shed = int(math.ceil(3 * MW / (3 * DEMAND_RAMP_W_S * DT))) + 2
        worst[name] = (np.max(np.abs(integrator)), np.max(power[at + shed :] - 7 * MW))
    assert worst["closed_loop_aw"][0] <= 30 * MW  # never more than the installed capacity
    assert worst["closed_loop_aw"][1] < 0.05 * MW
    assert worst["closed_loop"][1] > 0.2 * MW  # the study's law overshoots on the same plant


def test_rate_limited_turbines_an_up_step_winds_nothing_up():
    """4 -> 7.5 MW with turbines that ramp at 140 kW/s: no overshoot above the new setpoint."""
    n_ticks, at = 1200, 100
    ref = step_reference(4 * MW, 7.5 * MW, at, n_ticks)
    overshoot, integrator_peak = {}, {}
    for name in ("closed_loop_aw", "closed_loop"):
        plant = IdealPlant([5 * MW, 4 * MW, 3.5 * MW], [4 / 6 * MW, 4 / 3 * MW, 2 * MW])
        power, integrator, _ = run(law(name, alpha=(1 / 6, 1 / 3, 1 / 2)), plant, ref, n_ticks)
        overshoot[name] = np.max(power[at:] - 7.5 * MW)
        integrator_peak[name] = np.max(np.abs(integrator[at:]))
        if name == "closed_loop_aw":  # within 0.3 MW once three turbines at 140 kW/s made it
            inside = np.abs(power - 7.5 * MW) <= 0.3 * MW
            first = at + int(np.argmax(inside[at:]))
            assert inside[first:].all()
            assert (first - at) * DT < (3.5 - 0.3) * MW / (3 * 140e3) + 3.0
    assert overshoot["closed_loop_aw"] < 0.05 * MW
    assert integrator_peak["closed_loop_aw"] < 0.1 * MW
    assert integrator_peak["closed_loop"] > 10 * MW  # the study's law winds up on the same plant


def test_all_saturated_the_integrator_holds_and_the_demands_stay_within_rated():
    plant = IdealPlant([2 * MW] * 3, [2 * MW] * 3)
    controller = law("closed_loop_aw")
    power, integrator, demands = run(controller, plant, 9 * MW, 300)
    assert np.max(np.abs(integrator)) <= 30 * MW
    assert integrator[-1] == pytest.approx(integrator[-2])  # nothing to integrate
    # short of the reference with every turbine at its available power: each is asked its
    # alpha share, as the study's law asks, every tick alike (no flapping in and out of
    # saturation), and no more than rated
    assert np.all(demands <= RATED)
    assert np.all(demands[2:] == pytest.approx(3 * MW))
    assert power[-1] == pytest.approx(6 * MW)


def test_a_down_step_sheds_at_every_turbines_rate_the_saturated_ones_too():
    """Case-3-like shares: T2 and T3 asked for more than they make (saturated), T1 not. A step
    down beyond what T1 can shed in a tick brings every turbine down at its down rate, so the
    farm is in the band about when three turbines' rate allows, not one's."""
    plant = LatchingPlant([6 * MW, 2.5 * MW, 2.2 * MW], [4.3 * MW, 2.5 * MW, 2.2 * MW])
    plant.saturated[1:] = True  # as the farm runs them: asked their share, more than they make
    controller = law("closed_loop_aw", alpha=(1 / 6, 1 / 3, 1 / 2))
    ref = step_reference(9 * MW, 6 * MW, 100, 300)
    power, _, _ = run(controller, plant, ref, ref.size)
    assert abs(power[99] - 9 * MW) < 0.05 * MW  # settled at 9 MW, T2 and T3 saturated
    inside = np.abs(power[100:] - 6 * MW) <= 0.3 * MW
    first = int(np.argmax(inside))
    assert inside[first:].all()
    # every turbine at the slower of its 650 kW/s and the demand ramp: 2.0 s; T1 alone: 6 s
    three_turbines_s = (3 * MW - 0.3 * MW) / (3 * min(650e3, DEMAND_RAMP_W_S))
    assert first * DT <= three_turbines_s + 0.5


def test_none_saturated_a_constant_bias_is_removed_in_one_tick():
    """Each turbine makes 5 kW less than asked (the size of its one-sample tracking error):
    once the demands are reached, the farm is back on r one tick later."""
    controller = law("closed_loop_aw")
    errors = []
    power = np.array([8 / 3 * MW] * 3)
    for _ in range(20):
        out = controller.step(8 * MW, power.tolist(), [False] * 3, DT, available_w=[6 * MW] * 3)
        errors.append(out.error_w)
        power = np.asarray(out.p_dem_w) - 5e3
    assert errors[1] == pytest.approx(15e3)
    assert np.max(np.abs(errors[2:])) < 1.0


def test_a_setpoint_step_moves_the_feed_forward_not_the_integrator():
    plant = IdealPlant([6 * MW] * 3, [3 * MW] * 3, up_w_s=1e9, down_w_s=1e9)
    controller = law("closed_loop_aw", demand_ramp_down_w_s=None)
    ref = step_reference(9 * MW, 6 * MW, 50, 100)
    power, integrator, _ = run(controller, plant, ref, 100)
    assert np.max(np.abs(integrator)) < 1e3
    assert power[51] == pytest.approx(6 * MW)  # one tick after the step: on the new setpoint


def test_no_demand_falls_faster_than_the_demand_ramp():
    """The same step with the default demand ramp (450 kW/s): each turbine comes down at that
    rate, not at once, the farm at three times it, and still without the integrator."""
    plant = IdealPlant([6 * MW] * 3, [3 * MW] * 3, up_w_s=1e9, down_w_s=1e9)
    controller = law("closed_loop_aw")
    rate_w_s = controller.params.demand_ramp_down_w_s
    ref = step_reference(9 * MW, 6 * MW, 50, 150)
    power, integrator, _ = run(controller, plant, ref, 150)
    assert np.max(np.abs(integrator)) < 1e3
    falls = -np.diff(power[49:])
    assert np.max(falls) <= 3 * rate_w_s * DT + 1.0
    ticks = int(np.ceil(3 * MW / (3 * rate_w_s * DT)))
    assert power[50 + ticks + 1] == pytest.approx(6 * MW)


def test_a_farm_starting_from_greedy_comes_down_at_the_demand_ramp():
    """The first step (nothing sent yet) of a farm making 9.8 MW asked for 9 MW: no turbine is
    sent more than one tick of the demand ramp below what it makes (the start-up kicks a
    real-time start showed before: T1 from 5.2 to 4.6 MW in one tick)."""
    controller = law("closed_loop_aw", alpha=(1 / 6, 1 / 3, 1 / 2), alpha_mode="available")
    power = [5.24 * MW, 2.06 * MW, 2.52 * MW]
    available = [5.24 * MW, 2.07 * MW, 2.53 * MW]
    out = controller.step(9 * MW, power, [False] * 3, DT, available_w=available)
    step_w = controller.params.demand_ramp_down_w_s * DT
    assert np.all(np.asarray(out.p_dem_w) >= np.asarray(power) - step_w - 1.0)


def test_rejoin_a_turbine_back_from_saturation_takes_its_share_without_a_jump():
    """T3 saturated (its wind dropped), then its wind returns: the farm stays on r."""
    plant = IdealPlant([5 * MW, 5 * MW, 1 * MW], [3 * MW, 3 * MW, 1 * MW])
    controller = law("closed_loop_aw")
    farm = []
    for k in range(1200):
        if k == 300:
            plant.available = np.array([5 * MW, 5 * MW, 5 * MW])
        out = controller.step(
            8 * MW,
            plant.power.tolist(),
            plant.saturated.tolist(),
            DT,
            available_w=plant.available.tolist(),
        )
        farm.append(plant.power.sum())
        plant.step(out.p_dem_w)
    farm = np.asarray(farm)
    assert np.max(np.abs(farm[100:] - 8 * MW)) < 0.05 * MW
    assert plant.power[2] > 2 * MW  # it took its share back


def test_start_up_begins_from_the_measured_power():
    """The turbines run greedy (9.8 MW) when the controller starts for 9 MW: no dip."""
    plant = IdealPlant([2.9 * MW, 3.4 * MW, 3.5 * MW], [2.9 * MW, 3.4 * MW, 3.5 * MW])
    power, _, demands = run(law("closed_loop_aw", alpha=(1 / 6, 1 / 3, 1 / 2)), plant, 9 * MW, 300)
    assert np.min(power) > 8.9 * MW
    assert np.max(np.abs(power[20:] - 9 * MW)) < 0.05 * MW


# --- properties ----------------------------------------------------------------------------


@settings(max_examples=60, deadline=None)
@given(
    references=st.lists(st.floats(0.0, 35.0), min_size=1, max_size=6),
    hold_ticks=st.integers(5, 200),
    available=st.lists(st.floats(0.0, 10.0), min_size=3, max_size=3),
    up_w_s=st.floats(20e3, 2e6),
    down_w_s=st.floats(100e3, 2e6),
    wind_changes=st.lists(
        st.tuples(st.integers(0, 1199), st.integers(0, 2), st.floats(0.0, 10.0)), max_size=6
    ),
)
def test_integrator_bounded_and_demands_within_what_the_law_allows(
    references, hold_ticks, available, up_w_s, down_w_s, wind_changes
):
    n_ticks = hold_ticks * len(references)
    ref = np.repeat(np.asarray(references) * MW, hold_ticks)
    plant = IdealPlant(np.asarray(available) * MW, np.asarray(available) * MW, up_w_s, down_w_s)
    controller = law("closed_loop_aw", alpha=(0.2, 0.3, 0.5))
    changes = {k: (i, v * MW) for k, i, v in wind_changes}
    farm = []
    for k in range(n_ticks):
        if k in changes:
            i, value = changes[k]
            plant.available[i] = value
        can_make = np.where(plant.saturated, plant.power, np.minimum(plant.available, RATED))
        out = controller.step(
            float(ref[k]),
            plant.power.tolist(),
            plant.saturated.tolist(),
            DT,
            available_w=plant.available.tolist(),
        )
        demand = np.asarray(out.p_dem_w)
        assert abs(out.integrator_w) <= 3 * RATED
        assert np.all(demand >= 0.0) and np.all(demand <= RATED)
        wanted = ref[k] + out.integrator_w if ref[k] > 0.0 else 0.0
        if wanted <= can_make.sum() + 1.0:
            # while the farm can make what it wants, no turbine is asked for more than it can
            # (short of it, each may be asked past its estimate, up to rated: checked above)
            assert np.all(demand <= np.maximum(plant.available, plant.power) + 1.0)
        farm.append(plant.power.sum())
        plant.step(demand)
    # the operator's limit: once the turbines had the time their down rate needs to shed what
    # they made above it, the farm stays below r, give or take one tick of the turbines' ramps
    farm = np.asarray(farm)
    margin = 3 * up_w_s * DT + 1e3
    for j in range(len(references)):
        start = j * hold_ticks
        excess = max(farm[start] - ref[start], 0.0)
        # as if one turbine held it all, at the slower of its rate and the law's demand ramp
        shed = int(math.ceil(excess / (min(down_w_s, DEMAND_RAMP_W_S) * DT))) + 2
        window = farm[start + shed : start + hold_ticks]
        if window.size:
            assert np.max(window - ref[start]) <= margin


@settings(max_examples=40, deadline=None)
@given(
    references=st.lists(st.floats(0.5, 9.0), min_size=2, max_size=5),
    up_w_s=st.floats(140e3, 1e6),
)
def test_once_reachable_the_farm_never_exceeds_the_reference_by_more_than_a_ramp_tick(
    references, up_w_s
):
    """Turbines as fast or faster than the law assumes: above r by at most their extra ramp."""
    hold = 400
    ref = np.repeat(np.asarray(references) * MW, hold)
    plant = IdealPlant([4 * MW] * 3, [2 * MW] * 3, up_w_s=up_w_s, down_w_s=650e3)
    power, _, _ = run(law("closed_loop_aw"), plant, ref, ref.size)
    margin = 3 * (up_w_s - 140e3) * DT + 1e3
    for j in range(len(references)):
        start = j * hold
        excess = max(power[start] - ref[start], 0.0)
        shed_ticks = int(math.ceil(excess / (3 * min(650e3, DEMAND_RAMP_W_S) * DT))) + 2
        window = slice(start + shed_ticks, start + hold)
        assert np.max(power[window] - ref[start]) <= margin


def test_a_status_used_again_shows_no_gap():
    """A late agent's old status is used again: its repeated power is no disturbance."""

    def run_with(new_status):
        controller = law("closed_loop_aw")
        plant = IdealPlant([6 * MW] * 3, [3 * MW] * 3)
        reported = plant.power.copy()
        for k in range(60):  # 9 MW, then 8 MW from tick 10; T1's status stops at tick 10
            if k < 10:
                reported = plant.power.copy()
            else:
                reported[1:] = plant.power[1:]  # T1's last status stays as it was
            out = controller.step(
                9 * MW if k < 10 else 8 * MW,
                reported.tolist(),
                [False] * 3,
                DT,
                available_w=[6 * MW] * 3,
                new_status=None if k < 10 else new_status,
            )
            plant.step(out.p_dem_w)
        return out.integrator_w

    assert run_with([False, True, True]) == pytest.approx(0.0, abs=1.0)
    assert abs(run_with(None)) > 0.1 * MW  # read as new, the repeated power winds C


def test_a_stop_asks_every_turbine_for_nothing():
    """r = 0 with a correction in force and a saturated turbine: every demand is 0 at once."""
    controller = law("closed_loop_aw")
    for _ in range(30):  # T3 saturated at 2 MW; T1 and T2 stay short of their demands
        out = controller.step(
            8 * MW,
            [2.95 * MW, 2.95 * MW, 2 * MW],
            [False, False, True],
            DT,
            available_w=[6 * MW, 6 * MW, 2 * MW],
        )
    assert out.integrator_w > 50e3  # a correction is in force
    out = controller.step(
        0.0,
        [2.95 * MW, 2.95 * MW, 2 * MW],
        [False, False, True],
        DT,
        available_w=[6 * MW, 6 * MW, 2 * MW],
    )
    assert out.p_dem_w == (0.0, 0.0, 0.0)


def _status(tick, turbine_id, p_gen_w, p_dem_w, source="farm"):
    from windfarm_apc.base.protocol import TurbineStatus

    return TurbineStatus(
        farm_id="f",
        tick=tick,
        time_s=tick * DT,
        turbine_id=turbine_id,
        p_gen_w=p_gen_w,
        saturated=False,
        mode="tracking",
        p_dem_w=p_dem_w,
        available_power_w=6 * MW,
        pitch_deg=0.0,
        rotor_speed_rad_s=0.8,
        rotor_speed_reference_rad_s=0.8,
        demand_source=source,
    )


def _supervisor(law_name: str):
    from windfarm_apc_services.farm_controller.supervisor import FarmSupervisor

    return FarmSupervisor(
        "f",
        ("T1", "T2", "T3"),
        DT,
        law(law_name, alpha=(1 / 6, 1 / 3, 1 / 2)),
        np.full(10, 4.5 * MW),
    )


def test_a_restarted_controller_asks_every_turbine_what_it_already_applies():
    """The agents apply a previous controller's demands, each turbine short of its demand by a
    steady gap (a bias the old controller had learnt): the new one starts from them. (The
    study's law resets u when no turbine is saturated, so it cannot keep demands that sum to
    more than r: tests/test_faults.py checks its restart with saturated turbines.)"""
    law_name = "closed_loop_aw"
    in_force = {"T1": 1.0 * MW, "T2": 1.6 * MW, "T3": 2.1 * MW}
    gaps = {"T1": 0.05 * MW, "T2": 0.08 * MW, "T3": 0.02 * MW}
    got = {t: _status(500, t, in_force[t] - gaps[t], in_force[t]) for t in in_force}
    step = _supervisor(law_name).step(500, got, frozenset(in_force))
    error_w = 4.5 * MW - sum(s.p_gen_w for s in got.values())
    for t, demand_w in zip(("T1", "T2", "T3"), step.demands_w):
        # the same demand, give or take this tick's integral action on the farm's error
        assert demand_w == pytest.approx(in_force[t], abs=abs(error_w) + 1e3), t


def test_a_fresh_start_is_not_a_resume():
    """At a farm's start the agents ask for the feed-forward ("initial"): that is not a demand
    in force to keep, so the law starts from the measured power (no gap read as a bias)."""
    got = {
        t: _status(0, t, 0.5 * MW, p, source="initial")
        for t, p in zip(("T1", "T2", "T3"), (0.75 * MW, 1.5 * MW, 2.25 * MW))
    }
    supervisor = _supervisor("closed_loop_aw")
    supervisor.step(0, got, frozenset(got))
    assert supervisor.farm.integrator_w == 0.0
