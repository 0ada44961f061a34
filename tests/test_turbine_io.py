"""The turbine-I/O interface and the farm's flow at its own rate (windfarm_apc/base/turbine_io.py,
services/plant/flow.py): one simulated turbine per agent, coupled to the flow once per flow
step, is the in-process plant value for value."""

from __future__ import annotations

import numpy as np
import pytest

from windfarm_apc.base.dtu10mw import ROTOR_DIAMETER_M
from windfarm_apc.base.rotor import RotorState
from windfarm_apc.base.turbine_controller import TurbineCommands
from windfarm_apc.base.turbine_io import MissingRotorWind, SimulatedTurbine
from windfarm_apc_services.plant.farm import FarmPlant
from windfarm_apc_services.plant.flow import ticks_per_flow_step

D = ROTOR_DIAMETER_M
ROW = ([0.0, 5 * D, 10 * D], [0.0, 0.0, 0.0])
GRID = (
    [i * 7 * D for i in range(3) for _ in range(3)],
    [j * 7 * D for _ in range(3) for j in range(3)],
)


def _commands(rng, s, n):
    pitch = np.clip(s.pitch_deg + rng.normal(0.0, 1.0, n), 0.0, 30.0)
    torque = np.clip(s.generator_torque_n_m * (1.0 + 0.1 * rng.normal(0.0, 1.0, n)), 0.0, None)
    return pitch, torque


@pytest.mark.parametrize("layout", [ROW, GRID], ids=["row of 3", "3 x 3 grid"])
def test_turbines_of_their_own_coupled_to_the_flow_are_the_plant_value_for_value(layout):
    x, y = layout
    n = len(x)
    settings = dict(
        wind_speed_m_s=9.0,
        turbulence_intensity=0.06,
        wind_direction_deg=272.0,
        duration_s=120.0,
        seed=4,
        flow_dt_s=1.0,
    )
    plant = FarmPlant(x, y, **settings)
    # the networked split: the flow of its own plant, a SimulatedTurbine per turbine
    split = FarmPlant(x, y, **settings)
    flow = split.flow
    s0 = split.sensors()
    turbines = [
        SimulatedTurbine(
            RotorState(s0.rotor_speed_rad_s[i], s0.pitch_deg[i], s0.generator_torque_n_m[i]),
            float(s0.rotor_wind_speed_m_s[i]),
            dt_s=split.dt_s,
        )
        for i in range(n)
    ]
    k_flow = flow.ticks_per_step
    for step in range(flow.lookahead_steps + 1):
        window = flow.window(step)
        for i, t in enumerate(turbines):
            t.take_rotor_wind(window.first_tick, window.rotor_wind_speed_m_s[:, i])
    rng = np.random.default_rng(1)
    sensors = plant.sensors()
    for tick in range(1, 400):
        pitch, torque = _commands(rng, sensors, n)
        sensors = plant.step(pitch, torque)
        for i, t in enumerate(turbines):
            t.apply(TurbineCommands(pitch[i], torque[i]))
            r = t.step(split.dt_s)
            assert r.generator_power_w == sensors.generator_power_w[i]
            assert r.rotor_speed_rad_s == sensors.rotor_speed_rad_s[i]
            assert r.pitch_deg == sensors.pitch_deg[i]
            assert t.truth == (
                sensors.rotor_wind_speed_m_s[i],
                sensors.thrust_n[i],
                sensors.ct[i],
            )
        if tick % k_flow == 0:  # the flow's boundary: wake states in, the coming winds out
            for i, t in enumerate(turbines):
                samples = t.pop_samples()
                assert samples.first_tick == (0 if tick == k_flow else tick - k_flow + 1)
                flow.take_wake_state(i, samples.first_tick, samples.ct)
            window = flow.advance()
            for i, t in enumerate(turbines):
                t.take_rotor_wind(window.first_tick, window.rotor_wind_speed_m_s[:, i])


def test_a_turbine_without_the_flow_s_wind_does_not_step():
    t = SimulatedTurbine(RotorState(0.9, 0.0, 1e5), 8.0, dt_s=0.1)
    t.take_rotor_wind(1, [8.0, 8.1])
    t.step(0.1)
    t.step(0.1)
    with pytest.raises(MissingRotorWind, match="tick 3"):
        t.step(0.1)
    with pytest.raises(ValueError, match="steps at 0.1 s"):
        t.step(0.2)
    with pytest.raises(ValueError, match="finite"):
        t.take_rotor_wind(3, [float("nan")])


def test_flow_dt_must_be_a_whole_multiple_of_dt():
    assert ticks_per_flow_step(0.1, 1.0) == 10
    assert ticks_per_flow_step(0.02, 1.0) == 50
    with pytest.raises(ValueError, match="whole multiple"):
        ticks_per_flow_step(0.3, 1.0)
    with pytest.raises(ValueError, match="flow_dt_s"):
        FarmPlant(*ROW, wind_speed_m_s=9.0, turbulence_intensity=0.05, flow_dt_s=0.25)


def test_a_flow_step_needs_every_turbine_s_wake_state():
    plant = FarmPlant(*ROW, wind_speed_m_s=9.0, turbulence_intensity=0.05, flow_dt_s=1.0)
    flow = FarmPlant(*ROW, wind_speed_m_s=9.0, turbulence_intensity=0.05, flow_dt_s=1.0).flow
    assert plant.flow.known_tick == 0
    flow.take_wake_state(0, 0, [0.8] * 11)
    flow.take_wake_state(1, 0, [0.8] * 11)
    with pytest.raises(ValueError, match=r"missing for \[2\]"):
        flow.advance()
    with pytest.raises(ValueError, match="a gap"):
        flow.take_wake_state(2, 5, [0.8])
    with pytest.raises(ValueError, match="not computed"):
        flow.window(3)


def test_wakes_every_tick_are_the_plant_as_it_stepped_before():
    """flow_dt_s == dt_s (look-ahead 0) and flow_dt_s 1 s give the same rotors wherever every
    wake travels two flow steps or more (here: 5 D, 99 s)."""
    a = FarmPlant(*ROW, wind_speed_m_s=9.0, turbulence_intensity=0.06, seed=2)
    b = FarmPlant(*ROW, wind_speed_m_s=9.0, turbulence_intensity=0.06, seed=2, flow_dt_s=1.0)
    assert a.flow.ticks_per_step == 1 and b.flow.ticks_per_step == 10
    assert b.flow.short_pairs == 0
    rng = np.random.default_rng(3)
    s = a.sensors()
    for _ in range(300):
        pitch, torque = _commands(rng, s, 3)
        s = a.step(pitch, torque)
        t = b.step(pitch, torque)
        np.testing.assert_array_equal(s.rotor_wind_speed_m_s, t.rotor_wind_speed_m_s)
        np.testing.assert_array_equal(s.generator_power_w, t.generator_power_w)


@pytest.mark.parametrize(
    "along_m, across_d",
    [(10.0, 1.0), (10.0, 0.6), (15.0, 0.5)],
    ids=["10m-1D", "10m-0.6D", "15m-0.5D"],
)
def test_turbines_side_by_side_read_the_newest_wake_state_a_little_late(along_m, across_d):
    """A wake shorter than the look-ahead (two turbines nearly side by side along the wind)
    reads the newest wake state the flow holds, up to two flow steps late: against the plant
    stepping the wakes every tick, 120 s of the same random commands differ a little (measured:
    at most 0.19-0.23 m/s of rotor wind and 3-10 kW of power, docs/architecture.md)."""
    x, y = [0.0, along_m], [0.0, across_d * D]
    settings = dict(wind_speed_m_s=9.0, turbulence_intensity=0.06, seed=2, wind_direction_deg=270.0)
    a = FarmPlant(x, y, **settings)
    b = FarmPlant(x, y, **settings, flow_dt_s=1.0)
    assert b.flow.short_pairs == 1
    rng = np.random.default_rng(3)
    s = a.sensors()
    wind, power = [], []
    for _ in range(1200):
        pitch, torque = _commands(rng, s, 2)
        s = a.step(pitch, torque)
        t = b.step(pitch, torque)
        wind.append(np.abs(s.rotor_wind_speed_m_s - t.rotor_wind_speed_m_s).max())
        power.append(np.abs(s.generator_power_w - t.generator_power_w).max())
    assert 0.0 < max(wind) < 0.3 and max(power) < 15e3
