"""One turbine's rotor in plain floats (``ScalarRotor``, ``RotorCoefficients.cp_ct``) is the
vectorised bank's (windfarm_apc/base/rotor.py) bit for bit: the agent's own turbine and the
in-process plant must give the same trace, value for value."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from windfarm_apc.base.rotor import (
    RotorBank,
    RotorCoefficients,
    RotorOutputs,
    RotorParams,
    RotorState,
    ScalarRotor,
)
from windfarm_apc.base.turbine_controller import TurbineCommands
from windfarm_apc.base.turbine_io import SimulatedTurbine

COEFFICIENTS = RotorCoefficients()
PARAMS = RotorParams()
OUTPUT_FIELDS = list(RotorOutputs.__dataclass_fields__)


def _bits(value) -> str:
    """The exact IEEE value, sign of zero included."""
    return float(value).hex()


def _assert_lane_is_scalar(bank_outputs: RotorOutputs, lane: int, scalar) -> None:
    for name in OUTPUT_FIELDS:
        vector = getattr(bank_outputs, name)[lane]
        one = getattr(scalar, name)
        if name == "out_of_table":
            assert type(one) is bool and one == bool(vector), name
        else:
            assert type(one) is float, name
            assert one == vector and _bits(one) == _bits(vector), (name, one, float(vector))


finite = dict(allow_nan=False, allow_infinity=False)
params_strategy = st.builds(
    RotorParams,
    substeps=st.integers(1, 4),
    max_pitch_rate_deg_s=st.sampled_from([10.0, 2.5, 0.37]),
    max_torque_rate_n_m_s=st.sampled_from([15_000.0, 1.0e6]),
    inertia_kg_m2=st.sampled_from([1.601e8, 1.41e8, 3.0e6]),
)


@st.composite
def lanes(draw, params: RotorParams):
    """One rotor's state, wind, commands: in and out of the limits and the table, edges too."""
    omega = draw(st.one_of(st.floats(0.0, 2.5, **finite), st.sampled_from([0.0, -0.0, 1e-300])))
    pitch = draw(
        st.one_of(
            st.floats(params.min_pitch_deg, params.max_pitch_deg, **finite),
            st.sampled_from([params.min_pitch_deg, params.max_pitch_deg, 24.75, -0.0]),
        )
    )
    torque_max = params.max_generator_torque_n_m
    torque = draw(
        st.one_of(st.floats(0.0, torque_max, **finite), st.sampled_from([0.0, -0.0, torque_max]))
    )
    wind = draw(st.one_of(st.floats(0.0, 30.0, **finite), st.sampled_from([0.0, 1e-7, 1e-6])))
    pitch_command = draw(
        st.one_of(
            st.floats(-20.0, 120.0, **finite),
            st.sampled_from([pitch, params.min_pitch_deg, params.max_pitch_deg, -0.0]),
        )
    )
    torque_command = draw(
        st.one_of(
            st.floats(-1.0e5, 1.5 * torque_max, **finite),
            st.sampled_from([torque, 0.0, -0.0, torque_max]),
        )
    )
    return omega, pitch, torque, wind, pitch_command, torque_command


@settings(max_examples=300, deadline=None)
@given(data=st.data(), params=params_strategy, n=st.integers(1, 7), n_steps=st.integers(1, 4))
def test_the_scalar_step_is_each_lane_of_the_bank_bit_for_bit(data, params, n, n_steps):
    dt_s = data.draw(st.one_of(st.floats(1e-3, 1.0, **finite), st.sampled_from([0.1, 0.02])))
    initial = [data.draw(lanes(params)) for _ in range(n)]
    omega, pitch, torque = (np.array(column) for column in list(zip(*initial))[:3])
    bank = RotorBank(n, params, COEFFICIENTS, omega, pitch, torque)
    one = RotorBank(1, params, COEFFICIENTS, omega[:1], pitch[:1], torque[:1])
    scalars = [ScalarRotor(params, COEFFICIENTS, *lane[:3]) for lane in initial]
    winds = np.array([lane[3] for lane in initial])
    for i, rotor in enumerate(scalars):
        _assert_lane_is_scalar(bank.outputs(winds), i, rotor.outputs(float(winds[i])))
    for step in range(n_steps):
        inputs = initial if step == 0 else [data.draw(lanes(params)) for _ in range(n)]
        wind, pitch_command, torque_command = (
            np.array(column) for column in list(zip(*inputs))[3:]
        )
        out = bank.step(wind, pitch_command, torque_command, dt_s)
        out_one = one.step(wind[:1], pitch_command[:1], torque_command[:1], dt_s)
        for i, rotor in enumerate(scalars):
            sample = rotor.step(
                float(wind[i]), float(pitch_command[i]), float(torque_command[i]), dt_s
            )
            _assert_lane_is_scalar(out, i, sample)
            if i == 0:
                _assert_lane_is_scalar(out_one, 0, sample)
        state = bank.state
        for i, rotor in enumerate(scalars):
            assert _bits(rotor.rotor_speed_rad_s) == _bits(state.rotor_speed_rad_s[i])
            assert _bits(rotor.pitch_deg) == _bits(state.pitch_deg[i])
            assert _bits(rotor.generator_torque_n_m) == _bits(state.generator_torque_n_m[i])


@settings(max_examples=300, deadline=None)
@given(
    tsr=st.one_of(
        st.floats(-5.0, 30.0, **finite), st.sampled_from([3.0, 14.75, 2.9999999999, 0.0, -0.0])
    ),
    pitch=st.one_of(
        st.floats(-10.0, 95.0, **finite), st.sampled_from([-1.0, 24.75, 0.0, -0.0, 90.0])
    ),
)
def test_the_scalar_cp_ct_is_the_vectorised_lookup_bit_for_bit(tsr, pitch):
    cp, ct, tsr_clamped, out = COEFFICIENTS._cp_ct(np.array([tsr]), np.array([pitch]))
    s_cp, s_ct, s_tsr_clamped, s_out = COEFFICIENTS.cp_ct(tsr, pitch)
    assert _bits(s_cp) == _bits(cp[0]) and _bits(s_ct) == _bits(ct[0])
    assert _bits(s_tsr_clamped) == _bits(tsr_clamped[0])
    assert type(s_out) is bool and s_out == bool(out[0])
    assert COEFFICIENTS._cp_scalar(tsr, pitch) == (s_cp, s_tsr_clamped)
    assert COEFFICIENTS.cp_and_slope(tsr, pitch)[0] == s_cp


def test_table_edges_and_zero_wind():
    lo, hi = COEFFICIENTS.tip_speed_ratio_range
    wind = 9.0
    radius = PARAMS.rotor_radius_m
    cases = [
        (lo * wind / radius, 0.0, 1e5, wind),  # on the lowest tip-speed ratio
        (hi * wind / radius, 24.75, 1e5, wind),  # the upper corner of the table
        (1.0, 30.0, 1e5, wind),  # pitch above the table
        (0.0, 0.0, 0.0, wind),  # parked: tip-speed ratio 0, clamped to the table
        (1.0, 0.75, 1e5, 0.0),  # no wind: no torque, no thrust, tip-speed ratio huge
        (0.0, 0.0, 0.0, 0.0),  # nothing at all
    ]
    omega, pitch, torque, winds = (np.array(c) for c in zip(*cases))
    bank = RotorBank(len(cases), PARAMS, COEFFICIENTS, omega, pitch, torque)
    rotors = [ScalarRotor(PARAMS, COEFFICIENTS, *case[:3]) for case in cases]
    before = bank.outputs(winds)
    assert before.out_of_table.tolist() == [False, False, True, True, True, True]
    for i, rotor in enumerate(rotors):
        _assert_lane_is_scalar(before, i, rotor.outputs(cases[i][3]))
        assert rotor.outputs(cases[i][3]).out_of_table == bool(before.out_of_table[i])
    zero_wind = rotors[4].outputs(0.0)
    assert zero_wind.aero_torque_n_m == 0.0 and zero_wind.thrust_n == 0.0
    for _ in range(20):  # the torque command ramps; the rotors spin down or up
        after = bank.step(winds, pitch + 1.0, torque * 1.1, 0.1)
        for i, rotor in enumerate(rotors):
            _assert_lane_is_scalar(
                after, i, rotor.step(cases[i][3], pitch[i] + 1.0, torque[i] * 1.1, 0.1)
            )


def test_parameters_of_numpy_types_are_plain_floats_so_the_two_paths_agree():
    params = RotorParams(max_pitch_rate_deg_s=np.float32(2.5), substeps=np.int64(2))
    assert type(params.max_pitch_rate_deg_s) is float and type(params.substeps) is int
    bank = RotorBank(1, params, COEFFICIENTS, 0.9, 3.0, 1e5)
    rotor = ScalarRotor(params, COEFFICIENTS, 0.9, 3.0, 1e5)
    _assert_lane_is_scalar(bank.step(9.0, 10.0, 2e5, 0.1), 0, rotor.step(9.0, 10.0, 2e5, 0.1))


def test_bad_state_and_inputs_are_rejected_with_their_names():
    with pytest.raises(ValueError, match="rotor_speed_rad_s must be >= 0"):
        ScalarRotor(rotor_speed_rad_s=-0.1)
    with pytest.raises(ValueError, match="pitch_deg must be within"):
        ScalarRotor(pitch_deg=95.0)
    with pytest.raises(ValueError, match="generator_torque_n_m must be within"):
        ScalarRotor(generator_torque_n_m=3e5)
    with pytest.raises(ValueError, match="rotor_speed_rad_s must be numeric"):
        ScalarRotor(rotor_speed_rad_s="fast")
    with pytest.raises(ValueError, match="params"):
        ScalarRotor(params={"substeps": 2})
    rotor = ScalarRotor(rotor_speed_rad_s=0.8)
    with pytest.raises(ValueError, match="dt_s"):
        rotor.step(9.0, 0.75, 1e5, 0.0)
    with pytest.raises(ValueError, match="dt_s"):
        rotor.step(9.0, 0.75, 1e5, math.inf)
    with pytest.raises(ValueError, match="wind_speed_m_s must be >= 0"):
        rotor.step(-1.0, 0.75, 1e5, 0.1)
    with pytest.raises(ValueError, match="wind_speed_m_s must be finite"):
        rotor.step(math.nan, 0.75, 1e5, 0.1)
    with pytest.raises(ValueError, match="wind_speed_m_s must be finite"):
        rotor.outputs(math.inf)
    with pytest.raises(ValueError, match="pitch_command_deg must be finite"):
        rotor.step(9.0, math.nan, 1e5, 0.1)
    with pytest.raises(ValueError, match="generator_torque_command_n_m must be finite"):
        rotor.step(9.0, 0.75, -math.inf, 0.1)
    assert rotor.state == RotorState(0.8, 0.0, 0.0)  # a refused step moves nothing


def test_a_simulated_turbine_is_a_bank_of_one_value_for_value():
    rng = np.random.default_rng(7)
    winds = 9.0 + rng.normal(0.0, 1.5, 301).clip(-9.0, None)
    turbine = SimulatedTurbine(RotorState(0.85, 0.5, 1.5e5), float(winds[0]), dt_s=0.1)
    turbine.take_rotor_wind(1, winds[1:])
    bank = RotorBank(1, PARAMS, COEFFICIENTS, 0.85, 0.5, 1.5e5)
    for tick in range(1, 301):
        pitch = float(rng.uniform(-2.0, 8.0))
        torque = float(rng.uniform(0.0, 2.5e5))
        turbine.apply(TurbineCommands(pitch, torque))
        readout = turbine.step(0.1)
        out = bank.step(winds[tick], pitch, torque, 0.1)
        assert readout.tick == tick
        assert readout.rotor_speed_rad_s == out.rotor_speed_rad_s[0]
        assert readout.generator_speed_rad_s == out.generator_speed_rad_s[0]
        assert readout.pitch_deg == out.pitch_deg[0]
        assert readout.generator_torque_n_m == out.generator_torque_n_m[0]
        assert readout.generator_power_w == out.generator_power_w[0]
        assert turbine.truth == (winds[tick], out.thrust_n[0], out.ct[0])
