"""The farm's available power in waked conditions (windfarm_apc/base/farm_available_power.py):
what the farm would make if every turbine ran greedy now, from each turbine's rotor wind and
present thrust, against the plant's ground truth (``FarmPlant.greedy_steady_state``) and FLORIS.

The study farm (3 turbines in a row at 5 D, 9 m/s, TI 5 %, ``study`` wakes) with T1 derated to
30-90 % of its available power by its own controller, T2 and T3 greedy, driven on the real
dynamic plant until the wakes have crossed the farm (T1 -> T3: 198 s).
"""

from __future__ import annotations

import copy
from functools import cache

import numpy as np
import pytest

from windfarm_apc.base import dtu10mw
from windfarm_apc.base.dtu10mw import (
    AIR_DENSITY_KG_M3,
    HUB_HEIGHT_M,
    RATED_POWER_W,
    ROTOR_DIAMETER_M,
)
from windfarm_apc.base.factories import build_turbine_controller
from windfarm_apc.base.farm_available_power import (
    FarmAvailablePowerEstimator,
    GreedyTable,
    estimate_farm_available_power,
    operating_point_thrust_coefficient,
)
from windfarm_apc.base.scenario import load_scenario
from windfarm_apc.tools.simulator import measurements
from windfarm_apc.tools.wake_calibration import study_row_layout
from windfarm_apc_services.plant.factories import build_plant, greedy_farm_power_now_w
from windfarm_apc_services.plant.farm import FarmPlant, default_greedy_curve, steady_state_farm

D = ROTOR_DIAMETER_M
ROW_X, ROW_Y = study_row_layout()
GRID_7D = (
    [7 * D * i for i in range(3) for _ in range(3)],
    [7 * D * j for _ in range(3) for j in range(3)],
)
# three columns 6 D apart, rows 5 D apart, the middle column shifted by 2.5 D
STAGGERED = (
    [6 * D * i for i in range(3) for _ in range(3)],
    [5 * D * j + (2.5 * D if i % 2 else 0.0) for i in range(3) for j in range(3)],
)
DERATES = (0.3, 0.6, 0.9)
# The naive sum above the greedy farm's power in the mean-flow steady state, T1 derated
NAIVE_OVERSTATEMENT = {0.3: 0.183, 0.6: 0.110, 0.9: 0.037}
SETTLE_S = 230.0  # the wake of T1's new thrust reaches T3 after 198 s
RUN_S = 300.0


def study_estimator(**overrides) -> FarmAvailablePowerEstimator:
    options = dict(wind_direction_deg=270.0, turbulence_intensity=0.05, wake="study")
    options.update(overrides)
    return FarmAvailablePowerEstimator(ROW_X, ROW_Y, **options)


@cache
def derated_run(fraction: float, turbulent: bool) -> dict:
    """T1 asked for ``fraction`` of its available power, T2 and T3 greedy, on the real plant:
    ``build_plant`` of the study farm (turbulent), or the same plant without its turbulent
    fluctuations (mean flow). Once a second after ``SETTLE_S``: the estimate from the rotor
    winds the plant reports (the true ones standing in for the estimated ones) and each
    turbine's Ct from its operating point."""
    scenario = load_scenario("study-realtime")
    if turbulent:
        plant = build_plant(scenario)
    else:
        plant = FarmPlant(
            ROW_X, ROW_Y, wind_speed_m_s=9.0, turbulence_intensity=0.05, fluctuations=False
        )
    truth = plant.greedy_steady_state()
    s = plant.sensors()
    controllers = [
        build_turbine_controller(scenario, s.generator_speed_rad_s[i], s.pitch_deg[i])
        for i in range(plant.n_turbines)
    ]
    demand = [fraction * truth.power_w[0], RATED_POWER_W, RATED_POWER_W]
    estimator = study_estimator()
    pitch = np.empty(plant.n_turbines)
    torque = np.empty(plant.n_turbines)
    rows = []
    ticks_per_s = round(1.0 / plant.dt_s)
    for k in range(1, round(RUN_S / plant.dt_s) + 1):
        for i, controller in enumerate(controllers):
            commands, _ = controller.step(measurements(s, i), demand[i], plant.dt_s)
            pitch[i] = commands.pitch_deg
            torque[i] = commands.generator_torque_n_m
        s = plant.step(pitch, torque)
        if k * plant.dt_s >= SETTLE_S and k % ticks_per_s == 0:
            wind = s.rotor_wind_speed_m_s
            ct = operating_point_thrust_coefficient(s.rotor_speed_rad_s, s.pitch_deg, wind)
            np.testing.assert_allclose(ct, s.ct, rtol=1e-12)  # the plant's own lookup
            per_turbine = estimator.estimate(wind, ct)
            uniform = estimator.estimate(wind, ct, free_stream="uniform")
            rows.append((per_turbine.power_w, uniform.power_w, per_turbine.naive_power_w))
    p_gen_t1 = s.generator_power_w[0]
    assert p_gen_t1 == pytest.approx(demand[0], rel=0.05)  # T1 is derated as asked
    values = np.array(rows)
    return {
        "truth_w": truth.total_power_w,
        "per_turbine_w": values[:, 0],
        "uniform_w": values[:, 1],
        "naive_w": values[:, 2],
    }


# --- the greedy solve is the plant's steady state ---
@pytest.mark.parametrize("preset", ["study", "floris"])
@pytest.mark.parametrize(
    "layout, direction",
    [((ROW_X, ROW_Y), 270.0), (GRID_7D, 270.0), (GRID_7D, 250.0), (STAGGERED, 13.0)],
    ids=["row", "grid", "grid_250deg", "staggered_13deg"],
)
def test_greedy_solve_is_the_plants_steady_state(preset, layout, direction):
    steady = steady_state_farm(*layout, 9.0, 0.06, preset, wind_direction_deg=direction)
    estimator = FarmAvailablePowerEstimator(
        *layout, wind_direction_deg=direction, turbulence_intensity=0.06, wake=preset
    )
    wind, ct = estimator.greedy_inflow(9.0)
    np.testing.assert_allclose(wind, steady.rotor_wind_speed_m_s, rtol=1e-12)
    np.testing.assert_allclose(ct, steady.ct, rtol=1e-12)
    # and the greedy state explains itself: the free stream 9 m/s everywhere
    result = estimator.estimate(steady.rotor_wind_speed_m_s, steady.ct)
    np.testing.assert_allclose(result.free_stream_m_s, 9.0, rtol=1e-12)
    assert result.power_w == pytest.approx(steady.total_power_w, rel=1e-12)
    assert result.naive_power_w == pytest.approx(result.power_w, rel=1e-12)


def test_the_plants_ground_truth_is_its_greedy_steady_state():
    plant = build_plant(load_scenario("study-realtime"))
    truth = plant.greedy_steady_state()
    assert truth.total_power_w == pytest.approx(9.834e6, rel=1e-4)  # the study's Table 3, case 4
    np.testing.assert_array_equal(
        truth.power_w, steady_state_farm(ROW_X, ROW_Y, 9.0, 0.05, "study").power_w
    )
    assert plant.greedy_steady_state() is truth  # computed once


def test_the_greedy_farm_power_of_a_tick_is_the_steady_state_in_the_turbulence_of_the_tick():
    # a mean-flow plant: the steady greedy solve at every tick, whatever the turbines do
    calm = FarmPlant(
        ROW_X, ROW_Y, wind_speed_m_s=9.0, turbulence_intensity=0.05, fluctuations=False
    )
    assert greedy_farm_power_now_w(calm) == pytest.approx(
        calm.greedy_steady_state().total_power_w, rel=1e-12
    )
    scenario = load_scenario("study-realtime").with_overrides(duration_s=60.0)
    # a turbulent one: the gusts and lulls of the tick move it (by several percent over the
    # minutes a realisation stays above or below the nominal wind), around the steady solve
    plant = build_plant(scenario)
    steady_w = plant.greedy_steady_state().total_power_w
    sensors = plant.sensors()
    pitch, torque = sensors.pitch_deg.copy(), sensors.generator_torque_n_m.copy()
    powers = []
    for _ in range(300):
        plant.step(pitch, torque)
        powers.append(greedy_farm_power_now_w(plant))
    assert np.ptp(powers) > 0.02 * steady_w
    assert np.mean(powers) == pytest.approx(steady_w, rel=0.1)
    # each turbine at its rotor wind of the greedy steady state plus its fluctuation of now
    fluctuation = plant.sensors().rotor_wind_speed_m_s - plant.mean_rotor_wind_speed_m_s
    winds = plant.greedy_steady_state().rotor_wind_speed_m_s + fluctuation
    assert powers[-1] == pytest.approx(float(np.sum(GreedyTable.from_curve().power_at(winds))))


def test_greedy_table_interpolates_as_the_plants_greedy_curve():
    table = GreedyTable.from_curve()
    curve = default_greedy_curve()
    speeds = np.linspace(0.0, 30.0, 301)
    np.testing.assert_array_equal(table.power_at(speeds), curve.power_at(speeds))
    np.testing.assert_array_equal(table.ct_at(speeds), curve.ct_at(speeds))
    assert GreedyTable.from_curve(curve).power_w.tolist() == table.power_w.tolist()


# --- T1 derated on the real plant ---
@pytest.mark.parametrize("fraction", DERATES)
def test_mean_flow_plant_derated_t1(fraction):
    """Without turbulence the steady state is the wake model's: the estimate is exact once the
    wakes have settled (within 0.1 % from 230 s, 3e-6 at 300 s)."""
    run = derated_run(fraction, turbulent=False)
    truth = run["truth_w"]
    for key in ("per_turbine_w", "uniform_w"):
        np.testing.assert_allclose(run[key], truth, rtol=2e-3)
        assert run[key][-1] == pytest.approx(truth, rel=1e-5)
    # the naive sum overstates by 18.3 %, 11.0 %, 3.7 % at 30, 60, 90 %
    naive_error = np.mean(run["naive_w"]) / truth - 1.0
    assert naive_error == pytest.approx(NAIVE_OVERSTATEMENT[fraction], abs=0.002)


@pytest.mark.parametrize("fraction", DERATES)
def test_turbulent_study_plant_derated_t1(fraction):
    """With the plant's turbulence (TI 5 %), estimates once a second over the last 70 s. Their
    mean is within 5 % of the truth (measured per turbine +0.1, +0.3, +1.9 % at 30, 60, 90 %;
    uniform -0.8, -0.3, +1.2 %: a 70 s window's mean wind is not the free stream's), each
    second's within -6.5/+7.4 %; the naive sum is off by more (+17.2, +10.5, +3.7 %). At 90 %
    the turbulence biases the estimate up (T1's thrust swings as it leaves and rejoins its
    derated point in the gusts, while T2 sees the wake of 99 s ago)."""
    run = derated_run(fraction, turbulent=True)
    truth = run["truth_w"]
    naive_error = np.mean(run["naive_w"]) / truth - 1.0
    for key in ("per_turbine_w", "uniform_w"):
        error = np.mean(run[key]) / truth - 1.0
        assert abs(error) < 0.05
        assert naive_error > abs(error)
        assert np.mean(run["naive_w"] - run[key]) > 0.0
        assert np.max(np.abs(run[key] / truth - 1.0)) < 0.10  # each second's estimate


# --- against FLORIS ---
@pytest.fixture(scope="module")
def floris_derating_turbine() -> dict:
    pytest.importorskip("floris")
    from floris.turbine_library import build_cosine_loss_turbine_dict

    curve = default_greedy_curve()
    turbine = build_cosine_loss_turbine_dict(
        {
            "wind_speed": curve.wind_speed_m_s.tolist(),
            "power": (curve.power_w / 1e3).tolist(),  # kW
            "thrust_coefficient": curve.ct.tolist(),
        },
        "dtu10mw",
        hub_height=HUB_HEIGHT_M,
        rotor_diameter=ROTOR_DIAMETER_M,
        TSR=8.0,
        ref_air_density=AIR_DENSITY_KG_M3,
    )
    turbine = copy.deepcopy(turbine)
    # FLORIS's derating: power capped at the setpoint, Ct scaled by the power fraction
    turbine["operation_model"] = "simple-derating"
    return turbine


def floris_run(turbine, layout, ti, power_setpoints_w=None):
    """(rotor-averaged wind speeds, Ct, powers [W]) of a FLORIS defaults solve, 9 m/s from 270."""
    from floris import FlorisModel

    fm = FlorisModel("defaults")
    fm.set(
        layout_x=layout[0],
        layout_y=layout[1],
        turbine_type=[turbine],
        wind_speeds=[9.0],
        wind_directions=[270.0],
        turbulence_intensities=[ti],
        reference_wind_height=HUB_HEIGHT_M,
        wind_shear=0.0,
    )
    if power_setpoints_w is not None:
        fm.set(power_setpoints=np.array([power_setpoints_w]))
    fm.run()
    return (
        np.asarray(fm.turbine_average_velocities[0]),
        np.asarray(fm.get_turbine_thrust_coefficients()[0]),
        np.asarray(fm.get_turbine_powers()[0]),
    )


@pytest.mark.parametrize("fraction", DERATES)
@pytest.mark.parametrize(
    "layout, ti",
    [((ROW_X, ROW_Y), 0.05), (GRID_7D, 0.06), (STAGGERED, 0.06)],
    ids=["row_5D", "grid_3x3_7D", "staggered"],
)
def test_greedy_farm_from_a_floris_derated_farm_matches_floris_greedy(
    floris_derating_turbine, layout, ti, fraction
):
    """FLORIS derates the front turbines; from its rotor winds and thrusts the estimate of the
    greedy farm matches FLORIS's greedy solve within 3 % (measured: within 0.12 % of the farm,
    0.44 % of any turbine), where the naive sum is 1-25 % above it."""
    _, _, greedy_power = floris_run(floris_derating_turbine, layout, ti)
    front = np.asarray(layout[0]) == 0.0
    setpoints = np.where(front, fraction * greedy_power, 1e12)
    wind, ct, derated_power = floris_run(floris_derating_turbine, layout, ti, setpoints)
    assert derated_power.sum() < greedy_power.sum()
    estimator = FarmAvailablePowerEstimator(*layout, turbulence_intensity=ti, wake="floris")
    for mode in ("per_turbine", "uniform"):
        result = estimator.estimate(wind, ct, free_stream=mode)
        assert result.power_w == pytest.approx(greedy_power.sum(), rel=0.03)
        assert result.power_w == pytest.approx(greedy_power.sum(), rel=0.005)  # in practice
        np.testing.assert_allclose(result.turbine_power_w, greedy_power, rtol=0.03)
        assert result.naive_power_w > greedy_power.sum() * 1.005


# --- shape and inputs ---
def test_one_call_function_equals_the_estimator():
    wind, ct = np.array([9.0, 8.2, 6.8]), np.array([0.3, 0.777, 0.8])
    once = estimate_farm_available_power(
        ROW_X, ROW_Y, wind, ct, turbulence_intensity=0.05, wake="study"
    )
    assert once.power_w == study_estimator().estimate(wind, ct).power_w
    assert once.wake_loss_of_derating_w == pytest.approx(once.naive_power_w - once.power_w)
    assert once.wake_loss_of_derating_w > 0.0


def test_a_still_farm_has_no_available_power():
    result = study_estimator().estimate([0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    assert result.power_w == 0.0
    np.testing.assert_array_equal(result.free_stream_m_s, 0.0)


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(rotor_wind_speed_m_s=[9.0, 8.0]), "rotor_wind_speed_m_s"),
        (dict(rotor_wind_speed_m_s=[9.0, -1.0, 7.0]), "rotor_wind_speed_m_s"),
        (dict(rotor_wind_speed_m_s=[9.0, float("nan"), 7.0]), "rotor_wind_speed_m_s"),
        (dict(rotor_wind_speed_m_s="9 8 7"), "rotor_wind_speed_m_s"),
        (dict(thrust_coefficient=[0.8, -0.1, 0.8]), "thrust_coefficient"),
        (dict(thrust_coefficient=[0.8, 0.8, 0.8, 0.8]), "thrust_coefficient"),
        (dict(thrust_coefficient=[[0.8], None, 0.8]), "thrust_coefficient"),
        (dict(free_stream="median"), "free_stream"),
    ],
)
def test_bad_estimate_inputs_name_the_argument(kwargs, name):
    args = dict(rotor_wind_speed_m_s=[9.0, 7.0, 7.0], thrust_coefficient=[0.5, 0.8, 0.8])
    args.update(kwargs)
    with pytest.raises(ValueError, match=name):
        study_estimator().estimate(
            args.pop("rotor_wind_speed_m_s"), args.pop("thrust_coefficient"), **args
        )


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(x_m=[0.0, 1.0]), "x_m"),
        (dict(x_m=[0.0, 0.0, 0.0], y_m=[0.0, 0.0, 0.0]), "same position"),
        (dict(y_m=[0.0, float("inf"), 0.0]), "y_m"),
        (dict(wind_direction_deg=float("nan")), "wind_direction_deg"),
        (dict(turbulence_intensity=-0.01), "turbulence_intensity"),
        (dict(turbulence_intensity=1.5), "turbulence_intensity"),
        (dict(turbulence_intensity="0.05"), "turbulence_intensity"),
        (dict(wake="les"), "wake preset"),
        (dict(greedy_curve={"wind_speed_m_s": [4.0, 5.0], "power_w": [1.0, 2.0]}), "ct"),
        (dict(rotor_diameter_m=0.0), "rotor_diameter_m"),
    ],
)
def test_bad_farm_inputs_name_the_argument(kwargs, name):
    args = dict(x_m=ROW_X, y_m=ROW_Y, turbulence_intensity=0.05)
    args.update(kwargs)
    with pytest.raises(ValueError, match=name):
        FarmAvailablePowerEstimator(args.pop("x_m"), args.pop("y_m"), **args)


@pytest.mark.parametrize(
    "args, name",
    [
        (([-0.1], [0.0], [9.0]), "rotor_speed_rad_s"),
        (([0.8], [0.0, 1.0], [9.0]), "pitch_deg"),
        (([0.8], [0.0], [-9.0]), "wind_speed_m_s"),
    ],
)
def test_bad_operating_points_name_the_argument(args, name):
    with pytest.raises(ValueError, match=name):
        operating_point_thrust_coefficient(*args)


def test_operating_point_ct_at_the_greedy_point_is_the_curves():
    curve = dtu10mw.greedy_power_curve()
    k = int(np.argmin(np.abs(curve["wind_speed_m_s"] - 9.0)))
    ct = operating_point_thrust_coefficient(
        curve["rotor_speed_rad_s"][k], curve["pitch_deg"][k], curve["wind_speed_m_s"][k]
    )
    assert ct[0] == pytest.approx(curve["ct"][k], abs=2e-3)


@pytest.mark.parametrize("wind_direction_deg", [270.0, 250.0, 180.0])
def test_a_layer_of_side_by_side_turbines_solved_at_once_gives_the_same_bits(
    wind_direction_deg: float,
) -> None:
    # The solve takes the turbines no more than 0.1 m apart downstream (no wake between them)
    # as one layer: a 10 x 10 grid across the wind is 10 layers, not 100 sources one by one
    # (2.4 x faster). Forced one source at a time, every output is the same to the bit.
    d = dtu10mw.ROTOR_DIAMETER_M
    gx, gy = np.meshgrid(np.arange(10) * 5 * d, np.arange(10) * 5 * d)
    layered = FarmAvailablePowerEstimator(
        gx.ravel(), gy.ravel(), wind_direction_deg=wind_direction_deg, turbulence_intensity=0.06
    )
    one_by_one = copy.copy(layered)
    one_by_one._layers = [(k, k + 1) for k in range(layered.n_turbines)]
    if wind_direction_deg == 270.0:
        assert len(layered._layers) == 10
    rng = np.random.default_rng(7)
    for _ in range(3):
        wind = rng.uniform(5.0, 11.0, 100)
        ct = rng.uniform(0.3, 0.9, 100)
        for free_stream in ("per_turbine", "uniform"):
            a = layered.estimate(wind, ct, free_stream=free_stream)
            b = one_by_one.estimate(wind, ct, free_stream=free_stream)
            for field in ("turbine_power_w", "greedy_ct", "free_stream_m_s", "waked_fraction"):
                assert np.array_equal(getattr(a, field), getattr(b, field)), field


@pytest.mark.parametrize("layout", ["row", "grid", "staggered", "scattered"])
def test_the_present_thrust_solve_without_the_walk_gives_the_sequential_bits(
    layout: str, monkeypatch
) -> None:
    # With the thrusts given, the solve finds the rotor TIs as a fixed point and evaluates
    # every wake at once (3 x faster at a row of 100); the sequential walk source by source
    # gives the same bits, and so does the hand-over to it when the fixed point is cut short.
    from windfarm_apc.base import farm_available_power as fap

    d = dtu10mw.ROTOR_DIAMETER_M
    rng = np.random.default_rng(11)
    gx, gy = np.meshgrid(np.arange(6) * 5 * d, np.arange(6) * 4 * d)
    x, y = {
        "row": (np.arange(40) * 5 * d, np.zeros(40)),
        "grid": (gx.ravel(), gy.ravel()),
        "staggered": STAGGERED,
        "scattered": (rng.uniform(0, 40 * d, 40), rng.uniform(0, 8 * d, 40)),
    }[layout]
    for wind_direction_deg, ti in ((270.0, 0.05), (255.0, 0.08)):
        estimator = FarmAvailablePowerEstimator(
            x, y, wind_direction_deg=wind_direction_deg, turbulence_intensity=ti
        )
        for _ in range(3):
            wind = rng.uniform(4.0, 13.0, estimator.n_turbines)
            ct = rng.uniform(0.0, 0.95, estimator.n_turbines)
            sequential = estimator._solve(wind, ct)
            for iterations in (fap._MAX_TI_ITERATIONS, 1):
                monkeypatch.setattr(fap, "_MAX_TI_ITERATIONS", iterations)
                estimator._last_rotor_ti = None  # from no guess: the fixed point's whole walk
                fast = estimator._solve_given_thrusts(wind, ct)
                for a, b in zip(sequential, fast, strict=True):
                    assert np.array_equal(a, b)
            # the same thrusts in another free stream (the wakes kept from the call before)
            for scale in (1.0, 1.02, 0.01, 1.5):  # 0.01: no overlap counted, other TIs
                sequential = estimator._solve(wind * scale, ct)
                fast = estimator._solve_given_thrusts(wind * scale, ct)
                for a, b in zip(sequential, fast, strict=True):
                    assert np.array_equal(a, b)
