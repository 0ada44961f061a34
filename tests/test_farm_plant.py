"""Tests of the waked farm plant (services/plant/farm.py) and the steady-farm command."""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import replace

import numpy as np
import pytest

from windfarm_apc.base.dtu10mw import RATED_POWER_W, ROTOR_DIAMETER_M
from windfarm_apc.base.turbine_controller import (
    ControllerParams,
    PowerTrackingController,
    TurbineMeasurements,
)
from windfarm_apc.base.wake import wake_params
from windfarm_apc.tools import cli
from windfarm_apc.tools.commands import steady_farm
from windfarm_apc.tools.wake_calibration import study_row_layout
from windfarm_apc_services.plant.farm import (
    FarmPlant,
    GreedyCurve,
    default_greedy_curve,
    steady_state_farm,
)

D = ROTOR_DIAMETER_M
ROW_X, ROW_Y = study_row_layout()


def mean_plant(x=ROW_X, y=ROW_Y, **kwargs) -> FarmPlant:
    """A plant without turbulent fluctuations (mean flow), 9 m/s, TI 5 %, FLORIS wakes."""
    settings = dict(
        wind_speed_m_s=9.0, turbulence_intensity=0.05, wake="floris", fluctuations=False
    )
    settings.update(kwargs)
    return FarmPlant(x, y, **settings)


def hold(plant: FarmPlant, n_ticks: int, pitch_deg=None, torque_n_m=None):
    s = plant.sensors()
    pitch = s.pitch_deg.copy() if pitch_deg is None else pitch_deg
    torque = s.generator_torque_n_m.copy() if torque_n_m is None else torque_n_m
    readings = [plant.step(pitch, torque) for _ in range(n_ticks)]
    return readings


def run_greedy(plant: FarmPlant, n_ticks: int):
    """Close the loop with one greedy turbine controller per turbine (demand = rated)."""
    s = plant.sensors()
    controllers = [
        PowerTrackingController(
            ControllerParams(),
            initial_generator_speed_rad_s=float(s.generator_speed_rad_s[i]),
            initial_pitch_deg=float(s.pitch_deg[i]),
        )
        for i in range(plant.n_turbines)
    ]
    pitch = np.empty(plant.n_turbines)
    torque = np.empty(plant.n_turbines)
    for _ in range(n_ticks):
        for i, controller in enumerate(controllers):
            commands, _ = controller.step(
                TurbineMeasurements(float(s.generator_speed_rad_s[i]), float(s.pitch_deg[i])),
                RATED_POWER_W,
                plant.dt_s,
            )
            pitch[i] = commands.pitch_deg
            torque[i] = commands.generator_torque_n_m
        s = plant.step(pitch, torque)
    return s


# --- steady state ---
def test_single_turbine_sees_the_free_stream_and_makes_the_greedy_power():
    curve = default_greedy_curve()
    steady = steady_state_farm([0.0], [0.0], 9.0, 0.05, "floris")
    # the free stream (the cube root of a mean of cubes: exact to the last bits only with some
    # numpy builds' cbrt)
    assert steady.rotor_wind_speed_m_s[0] == pytest.approx(9.0, rel=1e-14)
    assert steady.power_w[0] == pytest.approx(
        float(np.interp(9.0, curve.wind_speed_m_s, curve.power_w))
    )
    assert steady.power_w[0] == pytest.approx(
        5.24e6, rel=0.01
    )  # docs/physics.md, "Rotor and drivetrain"
    assert steady.ct[0] == pytest.approx(0.777, abs=0.005)


def test_steady_state_is_independent_of_the_wind_direction_frame():
    along_x = steady_state_farm(ROW_X, ROW_Y, 9.0, 0.06, "study", wind_direction_deg=270.0)
    # the same row along +y with the wind from the south; and along the south-west diagonal
    along_y = steady_state_farm(ROW_Y, ROW_X, 9.0, 0.06, "study", wind_direction_deg=180.0)
    diag = np.asarray(ROW_X) / math.sqrt(2.0)
    along_diag = steady_state_farm(diag, diag, 9.0, 0.06, "study", wind_direction_deg=225.0)
    for other in (along_y, along_diag):
        np.testing.assert_allclose(
            other.rotor_wind_speed_m_s, along_x.rotor_wind_speed_m_s, rtol=1e-9
        )
    # reversed wind: the last turbine is now the free one
    reversed_row = steady_state_farm(ROW_X, ROW_Y, 9.0, 0.06, "study", wind_direction_deg=90.0)
    np.testing.assert_allclose(
        reversed_row.rotor_wind_speed_m_s[::-1], along_x.rotor_wind_speed_m_s, rtol=1e-9
    )
    assert along_x.rotor_wind_speed_m_s[0] == pytest.approx(9.0, rel=1e-14)
    assert along_x.rotor_wind_speed_m_s[1] < 7.0


def test_side_by_side_turbines_do_not_wake_each_other():
    steady = steady_state_farm([0.0, 0.0], [0.0, 3 * D], 9.0, 0.05, "floris")
    np.testing.assert_allclose(steady.rotor_wind_speed_m_s, [9.0, 9.0], rtol=1e-14)


def test_layout_checks():
    with pytest.raises(ValueError, match="same position"):
        steady_state_farm([0.0, 0.0], [5.0, 5.0], 9.0, 0.05)
    with pytest.raises(ValueError, match="equally long"):
        steady_state_farm([0.0, 1.0], [5.0], 9.0, 0.05)
    with pytest.raises(ValueError, match="turbulence_intensity"):
        steady_state_farm([0.0], [0.0], 9.0, -0.01)
    with pytest.raises(ValueError, match="valid|use one of"):
        steady_state_farm([0.0], [0.0], 9.0, 0.05, "jensen")


def test_greedy_curve_checks_and_extrapolation():
    curve = default_greedy_curve()
    with pytest.raises(ValueError, match="power_w"):
        GreedyCurve.from_mapping({"wind_speed_m_s": [4.0, 5.0]})
    # below cut-in: cubic in the wind speed; above the table: held
    p0 = curve.power_w[0]
    u0 = curve.wind_speed_m_s[0]
    assert curve.power_at(u0 / 2) == pytest.approx(p0 / 8)
    assert curve.power_at(40.0) == pytest.approx(curve.power_w[-1])


# --- the dynamic plant ---
def test_plant_starts_in_the_settled_steady_state():
    steady = steady_state_farm(ROW_X, ROW_Y, 9.0, 0.05, "floris")
    plant = mean_plant()
    s = plant.sensors()
    assert (s.tick, s.time_s) == (0, 0.0)
    np.testing.assert_allclose(s.rotor_wind_speed_m_s, steady.rotor_wind_speed_m_s, rtol=2e-3)
    np.testing.assert_allclose(s.generator_power_w, steady.power_w, rtol=1e-2)
    np.testing.assert_allclose(
        s.available_power_w, default_greedy_curve().power_at(s.rotor_wind_speed_m_s)
    )
    # holding the greedy operating point changes little
    last = hold(plant, 50)[-1]
    assert last.tick == 50 and last.time_s == pytest.approx(5.0)
    assert plant.sensors() is last
    np.testing.assert_allclose(last.generator_power_w, s.generator_power_w, rtol=2e-3)


def test_wake_delay_is_the_advection_time():
    assert mean_plant().wake_delay_ticks.tolist() == [991, 1981, 991]  # 5 D / 9 m/s = 99 s
    slow = mean_plant(wake_advection_factor=0.8)
    assert slow.wake_delay_ticks.tolist() == [
        round(5 * D / (0.8 * 9.0 * 0.1)),
        round(10 * D / (0.8 * 9.0 * 0.1)),
        round(5 * D / (0.8 * 9.0 * 0.1)),
    ]


def test_derating_upstream_by_pitch_reaches_downstream_after_the_delay():
    plant = mean_plant(x=ROW_X[:2], y=ROW_Y[:2])
    delay = int(plant.wake_delay_ticks[0])
    before = plant.sensors()
    pitch = before.pitch_deg.copy()
    pitch[0] = 8.0  # pitch the upstream rotor out of the wind
    readings = hold(plant, delay + 50, pitch_deg=pitch)
    ct = np.array([r.ct for r in readings])
    wind = np.array([r.rotor_wind_speed_m_s for r in readings])
    assert ct[-1, 0] < 0.6 * before.ct[0]  # the pitched rotor's thrust coefficient drops
    # the downstream rotor still sees the old wake until the wake has travelled 5 D...
    np.testing.assert_allclose(wind[: delay - 2, 1], before.rotor_wind_speed_m_s[1], rtol=1e-12)
    # ...then a weaker one
    assert wind[-1, 1] > before.rotor_wind_speed_m_s[1] + 0.5


def test_settled_greedy_operation_matches_the_steady_solver():
    """From a wrong start (every rotor in its free-stream greedy state) the closed loop with
    the greedy controller settles to the steady solver's waked inflow and powers."""
    steady = steady_state_farm(ROW_X, ROW_Y, 9.0, 0.05, "study")
    plant = mean_plant(wake="study", initial_wind_speed_m_s=9.0)
    assert plant.sensors().generator_power_w[1] > 2 * steady.power_w[1]  # far from settled
    s = run_greedy(plant, 6000)  # 600 s: three wake passages and the rotors' settling
    np.testing.assert_allclose(s.rotor_wind_speed_m_s, steady.rotor_wind_speed_m_s, rtol=1e-3)
    np.testing.assert_allclose(s.ct, steady.ct, rtol=5e-3)
    np.testing.assert_allclose(s.generator_power_w, steady.power_w, rtol=5e-3)


def test_frozen_turbulence_reaches_the_next_rotor_one_travel_time_later():
    # no wake-added turbulence: the downstream rotor's fluctuation is only the ambient one
    quiet_wakes = replace(wake_params("floris"), ti_constant=0.0)
    plant = FarmPlant(
        ROW_X[:2],
        ROW_Y[:2],
        wind_speed_m_s=9.0,
        turbulence_intensity=0.06,
        wake=quiet_wakes,
        duration_s=300.0,
        seed=11,
    )
    lag = int(plant.taylor_delay_ticks[1])
    assert lag == round(5 * D / (9.0 * 0.1))
    fluctuation = []
    for _ in range(lag + 200):
        s = hold(plant, 1)[0]
        fluctuation.append(s.rotor_wind_speed_m_s - plant.mean_rotor_wind_speed_m_s)
    fluctuation = np.array(fluctuation)
    np.testing.assert_allclose(fluctuation[lag:, 1], fluctuation[:-lag, 0], atol=1e-12)
    assert fluctuation[:, 0].std() > 0.1  # about 0.27 m/s at 9 m/s and TI 5 % (docs/physics.md)


def test_wake_added_fluctuation_and_independent_lanes():
    plant = FarmPlant(
        [0.0, 5 * D, 0.0],
        [0.0, 0.0, 5 * D],
        wind_speed_m_s=9.0,
        turbulence_intensity=0.06,
        wake="floris",
        duration_s=600.0,
        seed=5,
    )
    assert plant.lanes.tolist() == [0, 0, 1]
    readings = hold(plant, 6000)
    wind = np.array([r.rotor_wind_speed_m_s for r in readings])
    assert plant.rotor_turbulence_intensity[1] > 0.08  # the waked rotor's turbulence
    assert wind[:, 1].std() > 1.3 * wind[:, 0].std()  # plus its own wake-added fluctuation
    # the two free rotors sit in different lanes: independent series
    assert abs(np.corrcoef(wind[:, 0], wind[:, 2])[0, 1]) < 0.3


def test_turbulence_is_seeded():
    a = FarmPlant(
        ROW_X, ROW_Y, wind_speed_m_s=9.0, turbulence_intensity=0.05, seed=1, duration_s=60.0
    )
    b = FarmPlant(
        ROW_X, ROW_Y, wind_speed_m_s=9.0, turbulence_intensity=0.05, seed=1, duration_s=60.0
    )
    c = FarmPlant(
        ROW_X, ROW_Y, wind_speed_m_s=9.0, turbulence_intensity=0.05, seed=2, duration_s=60.0
    )
    wa, wb, wc = (np.array([r.rotor_wind_speed_m_s for r in hold(p, 100)]) for p in (a, b, c))
    np.testing.assert_array_equal(wa, wb)
    assert not np.allclose(wa, wc)


def test_zero_turbulence_has_no_ambient_fluctuation():
    plant = FarmPlant([0.0], [0.0], wind_speed_m_s=9.0, turbulence_intensity=0.0, duration_s=60.0)
    wind = np.array([r.rotor_wind_speed_m_s[0] for r in hold(plant, 100)])
    np.testing.assert_array_equal(wind, 9.0)


def test_wind_field_agrees_with_the_rotors_inflow():
    from windfarm_apc.base import wake as wk

    plant = mean_plant()
    dy, dz = wk.rotor_grid_offsets_m(D)
    # hub-height points only: compare at the hub of the second rotor's wake centre line
    field = plant.wind_field(np.array([-3 * D, 5 * D, 5 * D]), np.array([0.0, 0.0, 4 * D]))
    assert field[0] == 9.0  # upstream of everything
    assert field[1] < 0.75 * 9.0  # in the first rotor's wake
    assert field[2] == pytest.approx(9.0, abs=0.01)  # far aside
    # the field at the second rotor's grid points (z offsets folded into y: the wake is
    # axisymmetric) reproduces its rotor-effective wind speed
    r = np.hypot(dy, dz)
    points = plant.wind_field(np.full(r.size, 5 * D), r)
    assert wk.rotor_effective_wind_speed(points) == pytest.approx(
        plant.sensors().rotor_wind_speed_m_s[1], rel=1e-9
    )
    grid = plant.wind_field(*np.meshgrid(np.linspace(-D, 12 * D, 14), np.linspace(-D, D, 3)))
    assert grid.shape == (3, 14)


def test_plant_parameter_checks():
    with pytest.raises(ValueError, match="dt_s"):
        mean_plant(dt_s=0.0)
    with pytest.raises(ValueError, match="wake_advection_factor"):
        mean_plant(wake_advection_factor=-1.0)
    with pytest.raises(ValueError, match="seed"):
        mean_plant(seed=1.5)
    with pytest.raises(ValueError, match="initial_wind_speed_m_s"):
        mean_plant(initial_wind_speed_m_s=-3.0)


def test_hundred_turbines_run():
    rng = np.random.default_rng(0)
    x, y = rng.uniform(0, 60 * D, 100), rng.uniform(0, 60 * D, 100)
    plant = FarmPlant(
        x,
        y,
        wind_speed_m_s=10.0,
        wind_direction_deg=250.0,
        turbulence_intensity=0.08,
        wake="study",
        duration_s=20.0,
    )
    steady = steady_state_farm(x, y, 10.0, 0.08, "study", wind_direction_deg=250.0)
    np.testing.assert_allclose(
        plant.mean_rotor_wind_speed_m_s, steady.rotor_wind_speed_m_s, rtol=2e-3
    )
    s = hold(plant, 20)[-1]
    assert s.rotor_wind_speed_m_s.shape == (100,) and np.all(np.isfinite(s.generator_power_w))


# --- the steady-farm command ---
def _run_command(argv: list[str]) -> int:
    if "steady_farm" in cli.COMMAND_MODULES:
        return cli.main(argv)
    parser = argparse.ArgumentParser(prog="windfarm-apc")
    steady_farm.register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return args.func(args)


def test_steady_farm_command_writes_the_steady_state(tmp_path):
    layout = tmp_path / "row.csv"
    layout.write_text("x_m,y_m\n" + "".join(f"{x},{y}\n" for x, y in zip(ROW_X, ROW_Y)))
    out = tmp_path / "out"
    code = _run_command(
        [
            "steady-farm",
            "--layout",
            str(layout),
            "--wind-speed",
            "9",
            "--ti",
            "0.05",
            "--preset",
            "study",
            "--out",
            str(out),
        ]
    )
    assert code == 0
    result = json.loads((out / "steady.json").read_text())
    steady = steady_state_farm(ROW_X, ROW_Y, 9.0, 0.05, "study")
    turbines = result["turbines"]
    assert [t["x_m"] for t in turbines] == pytest.approx(ROW_X)
    assert [t["rotor_wind_speed_m_s"] for t in turbines] == pytest.approx(
        steady.rotor_wind_speed_m_s.tolist()
    )
    assert [t["power_w"] for t in turbines] == pytest.approx(steady.power_w.tolist())
    assert [t["ct"] for t in turbines] == pytest.approx(steady.ct.tolist())
    assert result["total_power_w"] == pytest.approx(9.834e6, rel=2e-3)


def test_steady_farm_command_rejects_a_percent_ti(tmp_path):
    layout = tmp_path / "one.csv"
    layout.write_text("x_m,y_m\n0,0\n")
    with pytest.raises(ValueError, match="--ti"):
        steady_farm.run(
            argparse.Namespace(
                layout=layout,
                wind_speed=9.0,
                ti=5.0,
                wind_direction=270.0,
                preset="study",
                out=tmp_path,
            )
        )
