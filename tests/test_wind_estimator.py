"""Unit tests of the turbine's wind-speed estimator (``windfarm_apc.base.wind_estimator``).

The estimator is driven by the real plant model (``build_plant`` of a one-turbine farm made
from the ``study-realtime`` scenario) under the real turbine controller
(``build_turbine_controller``), greedy and derated; it sees only what a turbine measures
(generator speed, pitch, generator torque) and is judged against the plant's truth
(``rotor_wind_speed_m_s``, ``available_power_w``).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from windfarm_apc.base import dtu10mw
from windfarm_apc.base.factories import build_turbine_controller
from windfarm_apc.base.rotor_coefficients import RotorCoefficients
from windfarm_apc.base.scenario import Scenario, load_scenario
from windfarm_apc.base.wind_estimator import (
    EstimatorParams,
    GreedyAvailablePower,
    WindSpeedEstimator,
)
from windfarm_apc.tools.simulator import measurements
from windfarm_apc_services.plant.factories import build_plant
from windfarm_apc_services.plant.farm import default_greedy_curve

DT_S = 0.1


def one_turbine_scenario(wind_speed_m_s: float, ti: float, duration_s: float) -> Scenario:
    data = load_scenario("study-realtime").model_dump()
    data["turbines"] = data["turbines"][:1]
    data["farm_controller"]["alpha"] = None
    data["inflow"]["wind_speed_m_s"] = wind_speed_m_s
    data["inflow"]["turbulence_intensity"] = ti
    data["duration_s"] = duration_s
    data["warmup_s"] = min(data["warmup_s"], duration_s / 2.0)
    assert data["plant"]["dt_s"] == DT_S
    return Scenario.model_validate(data)


def run(
    wind_speed_m_s: float,
    ti: float,
    duration_s: float,
    *,
    derate: float | None = None,
    initial_wind_speed_m_s: float | None = None,
    speed_noise_rad_s: float = 0.0,
    with_torque_at_start: bool = True,
) -> dict:
    """One turbine of the real plant under its controller; greedy, or derated to ``derate``
    times the greedy power at its mean wind. The estimator is built from the first reading."""
    scenario = one_turbine_scenario(wind_speed_m_s, ti, duration_s)
    plant = build_plant(scenario)
    sensors = plant.sensors()
    controller = build_turbine_controller(
        scenario, sensors.generator_speed_rad_s[0], sensors.pitch_deg[0]
    )
    estimator = WindSpeedEstimator(
        initial_generator_speed_rad_s=float(sensors.generator_speed_rad_s[0]),
        initial_pitch_deg=float(sensors.pitch_deg[0]),
        initial_generator_torque_n_m=(
            float(sensors.generator_torque_n_m[0]) if with_torque_at_start else None
        ),
        initial_wind_speed_m_s=initial_wind_speed_m_s,
    )
    if derate is None:
        p_dem_w = dtu10mw.RATED_POWER_W
    else:
        p_dem_w = derate * float(plant.curve.power_at(plant.mean_rotor_wind_speed_m_s[0]))
    initial_wind_m_s = estimator.rotor_wind_speed_m_s
    rng = np.random.default_rng(7)
    rows = []
    for _ in range(round(duration_s / DT_S)):
        commands, _ = controller.step(measurements(sensors, 0), p_dem_w, DT_S)
        sensors = plant.step(
            np.array([commands.pitch_deg]), np.array([commands.generator_torque_n_m])
        )
        speed = float(sensors.generator_speed_rad_s[0])
        if speed_noise_rad_s:
            speed += dtu10mw.GEARBOX_RATIO * speed_noise_rad_s * rng.standard_normal()
        estimate = estimator.step(
            speed, float(sensors.pitch_deg[0]), float(sensors.generator_torque_n_m[0]), DT_S
        )
        rows.append(
            (
                sensors.time_s,
                sensors.rotor_wind_speed_m_s[0],
                estimate.rotor_wind_speed_m_s,
                sensors.available_power_w[0],
                estimate.available_power_w,
                sensors.pitch_deg[0],
                sensors.generator_power_w[0],
            )
        )
    a = np.array(rows)
    keys = ("time_s", "wind", "wind_hat", "available", "available_hat", "pitch", "power")
    return {"initial_wind_hat": initial_wind_m_s} | {key: a[:, i] for i, key in enumerate(keys)}


# ---------------------------------------------------------------------------- the model


def test_the_scalar_lookup_is_the_plants_lookup_bit_for_bit() -> None:
    coefficients = RotorCoefficients()
    rng = np.random.default_rng(0)
    tsr = rng.uniform(1.0, 17.0, 5000)  # beyond both ends of the table (3 .. 14.75)
    pitch = rng.uniform(-3.0, 27.0, 5000)  # and of its pitch (-1 .. 24.75)
    cp, ct, tsr_clamped, out = coefficients._cp_ct(tsr, pitch)
    scalar = [coefficients.cp_and_slope(float(x), float(y)) for x, y in zip(tsr, pitch)]
    np.testing.assert_array_equal(cp, [s[0] for s in scalar])
    np.testing.assert_array_equal(tsr_clamped, [s[2] for s in scalar])
    np.testing.assert_array_equal(out, [s[3] for s in scalar])
    # the slope is dcp/dlambda inside the table, 0 where lambda was clamped
    h = 1e-6
    for x, y in zip(rng.uniform(3.1, 14.6, 300), rng.uniform(-0.9, 24.6, 300)):
        numeric = (
            coefficients.cp_and_slope(x + h, y)[0] - coefficients.cp_and_slope(x - h, y)[0]
        ) / (2 * h)
        assert coefficients.cp_and_slope(x, y)[1] == pytest.approx(numeric, abs=1e-6)
    assert coefficients.cp_and_slope(16.0, 2.0)[1] == 0.0


def test_available_power_is_the_plants_truth_capped_at_rated() -> None:
    available = GreedyAvailablePower()
    curve = default_greedy_curve()
    wind = np.linspace(0.0, 30.0, 1201)
    expected = np.minimum(curve.power_at(wind), dtu10mw.RATED_POWER_W)
    np.testing.assert_allclose([available(float(u)) for u in wind], expected, rtol=1e-12)
    assert available(40.0) == dtu10mw.RATED_POWER_W


# ---------------------------------------------------------------------------- convergence


@pytest.mark.parametrize(
    ("wind", "start", "derate"),
    [(9.0, 5.0, None), (9.0, 13.0, None), (9.0, 5.0, 0.3), (15.0, 9.0, None)],
)
def test_converges_from_a_wrong_initial_wind_within_two_seconds(wind, start, derate) -> None:
    trace = run(wind, 0.05, 30.0, derate=derate, initial_wind_speed_m_s=start)
    assert trace["initial_wind_hat"] == start  # it did start wrong
    error = np.abs(trace["wind_hat"] - trace["wind"])
    after = trace["time_s"] >= 2.0
    assert error[after].max() <= 0.3


def test_starts_from_the_greedy_curve_without_the_torque_and_converges() -> None:
    trace = run(9.0, 0.05, 10.0, derate=0.3, with_torque_at_start=False)
    error = np.abs(trace["wind_hat"] - trace["wind"])
    assert error[trace["time_s"] >= 2.0].max() <= 0.3


def test_starts_at_the_steady_wind_of_its_first_reading() -> None:
    scenario = one_turbine_scenario(9.0, 0.0, 10.0)
    sensors = build_plant(scenario).sensors()
    estimator = WindSpeedEstimator(
        initial_generator_speed_rad_s=float(sensors.generator_speed_rad_s[0]),
        initial_pitch_deg=float(sensors.pitch_deg[0]),
        initial_generator_torque_n_m=float(sensors.generator_torque_n_m[0]),
    )
    assert estimator.rotor_wind_speed_m_s == pytest.approx(9.0, abs=0.02)


# ---------------------------------------------------------------------------- steady states


@pytest.mark.parametrize("wind", [5.0, 6.0, 7.0, 8.0, 9.0, 10.0, 11.0, 13.0, 15.0, 18.0])
def test_unbiased_in_steady_states_greedy_and_above_rated(wind) -> None:
    """Laminar inflow, the estimator started 2 m/s off: after 20 s it sits on the truth."""
    trace = run(wind, 0.0, 30.0, initial_wind_speed_m_s=wind - 2.0)
    late = trace["time_s"] >= 20.0
    if wind > 12.0:
        assert trace["pitch"][late].mean() > 5.0  # pitch-regulated at rated
    bias = np.mean(trace["wind_hat"][late] - trace["wind"][late])
    assert abs(bias) <= 0.01
    power_bias = np.mean(trace["available_hat"][late] - trace["available"][late])
    assert abs(power_bias) <= 0.002 * trace["available"][late].mean()


@pytest.mark.parametrize(
    ("wind", "ti", "derate"),
    [(9.0, 0.05, None), (9.0, 0.05, 0.3), (8.0, 0.10, None), (8.0, 0.10, 0.3), (15.0, 0.10, None)],
)
def test_tracks_turbulent_wind_greedy_and_derated(wind, ti, derate) -> None:
    trace = run(wind, ti, 600.0, derate=derate)
    if derate is not None:
        assert trace["power"].mean() == pytest.approx(derate * trace["available"].mean(), rel=0.05)
        assert trace["pitch"].mean() > 5.0  # far from the optimum: pitched, slower
    error = trace["wind_hat"] - trace["wind"]
    assert np.sqrt(np.mean(error**2)) <= 0.3
    assert abs(error.mean()) <= 0.02
    available_error = trace["available_hat"] - trace["available"]
    assert np.sqrt(np.mean(available_error**2)) <= 0.05 * trace["available"].mean()


def test_measurement_noise_costs_accuracy_but_stays_within_bounds() -> None:
    """Rotor-speed noise of the filter's own setting (1e-3 rad/s, 0.05 rad/s on the
    generator): the hardest case of the requirement still holds."""
    trace = run(8.0, 0.10, 300.0, derate=0.3, speed_noise_rad_s=1e-3)
    error = trace["wind_hat"] - trace["wind"]
    assert np.sqrt(np.mean(error**2)) <= 0.3
    available_error = trace["available_hat"] - trace["available"]
    assert np.sqrt(np.mean(available_error**2)) <= 0.05 * trace["available"].mean()


# ---------------------------------------------------------------------------- the core's contract


def an_estimator() -> WindSpeedEstimator:
    return WindSpeedEstimator(
        initial_generator_speed_rad_s=40.4,
        initial_pitch_deg=0.75,
        initial_generator_torque_n_m=1.3e5,
    )


@pytest.mark.parametrize(
    "argument", ["generator_speed_rad_s", "pitch_deg", "generator_torque_n_m", "dt_s"]
)
@pytest.mark.parametrize("bad", [math.nan, math.inf, "fast", None])
def test_a_bad_input_is_a_value_error_naming_it_and_changes_nothing(argument, bad) -> None:
    estimator = an_estimator()
    before = estimator.snapshot()
    arguments = dict(
        generator_speed_rad_s=40.4, pitch_deg=0.75, generator_torque_n_m=1.3e5, dt_s=0.1
    )
    arguments[argument] = bad
    with pytest.raises(ValueError, match=argument):
        estimator.step(**arguments)
    assert estimator.snapshot() == before


@pytest.mark.parametrize("dt_s", [0.0, -0.1])
def test_a_dt_not_positive_is_a_value_error(dt_s) -> None:
    with pytest.raises(ValueError, match="dt_s"):
        an_estimator().step(40.4, 0.75, 1.3e5, dt_s)


def test_bad_construction_is_a_value_error_naming_the_field() -> None:
    with pytest.raises(ValueError, match="initial_generator_speed_rad_s|generator_speed_rad_s"):
        WindSpeedEstimator(initial_generator_speed_rad_s=math.nan, initial_pitch_deg=0.75)
    with pytest.raises(ValueError, match="pitch_deg"):
        WindSpeedEstimator(initial_generator_speed_rad_s=40.0, initial_pitch_deg=math.inf)
    with pytest.raises(ValueError, match="wind_speed_m_s"):
        WindSpeedEstimator(
            initial_generator_speed_rad_s=40.0, initial_pitch_deg=0.75, initial_wind_speed_m_s=-1.0
        )
    with pytest.raises(ValueError, match="inertia_kg_m2"):
        EstimatorParams(inertia_kg_m2=0.0)
    with pytest.raises(ValueError, match="rotor_speed_noise_rad_s"):
        EstimatorParams(rotor_speed_noise_rad_s=math.nan)
    with pytest.raises(ValueError, match="min_wind_speed_m_s"):
        EstimatorParams(min_wind_speed_m_s=30.0, max_wind_speed_m_s=20.0)


def test_snapshot_and_restore_redo_a_step_exactly() -> None:
    estimator = an_estimator()
    estimator.step(40.5, 0.75, 1.3e5, 0.1)
    state = estimator.snapshot()
    first = estimator.step(40.7, 0.8, 1.31e5, 0.1)
    estimator.restore(state)
    assert estimator.step(40.7, 0.8, 1.31e5, 0.1) == first


def test_a_stopped_rotor_gives_finite_estimates() -> None:
    estimator = WindSpeedEstimator(
        initial_generator_speed_rad_s=0.0, initial_pitch_deg=90.0, initial_generator_torque_n_m=0.0
    )
    for _ in range(50):
        estimate = estimator.step(0.0, 90.0, 0.0, 0.1)
    assert math.isfinite(estimate.rotor_wind_speed_m_s)
    assert 0.0 <= estimate.available_power_w <= dtu10mw.RATED_POWER_W
