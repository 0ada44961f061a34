"""The agent's status asks the wind estimator for its wind and available power alone
(``WindSpeedEstimator.step_wind``): the same two values as ``step`` and the same state after
it, bit for bit, over any run of readings, so the status and every later estimate are the
ones the full step gives."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from windfarm_apc.base.factories import TurbineEstimation
from windfarm_apc.base.wind_estimator import WindSpeedEstimator


def _bits(value: float) -> str:
    return float(value).hex()


finite = dict(allow_nan=False, allow_infinity=False)
reading = st.tuples(
    st.floats(0.0, 60.0, **finite),  # generator speed [rad/s], stopped to above rated
    st.floats(-5.0, 40.0, **finite),  # pitch [deg], inside and outside the Cp table
    st.floats(0.0, 2.5e5, **finite),  # generator torque [N m]
    st.sampled_from([0.1, 0.2, 0.05, 1.0]),  # dt [s]
)


@settings(max_examples=150, deadline=None)
@given(
    st.floats(20.0, 50.0, **finite),
    st.floats(0.0, 20.0, **finite),
    st.floats(2e4, 2e5, **finite),
    st.lists(reading, min_size=1, max_size=40),
)
def test_step_wind_is_step_bit_for_bit_and_leaves_the_same_state(
    speed0, pitch0, torque0, readings
) -> None:
    full = WindSpeedEstimator(
        initial_generator_speed_rad_s=speed0,
        initial_pitch_deg=pitch0,
        initial_generator_torque_n_m=torque0,
    )
    light = WindSpeedEstimator(
        initial_generator_speed_rad_s=speed0,
        initial_pitch_deg=pitch0,
        initial_generator_torque_n_m=torque0,
    )
    for speed, pitch, torque, dt_s in readings:
        estimate = full.step(speed, pitch, torque, dt_s)
        wind_m_s, available_w = light.step_wind(speed, pitch, torque, dt_s)
        assert _bits(wind_m_s) == _bits(estimate.rotor_wind_speed_m_s)
        assert _bits(available_w) == _bits(estimate.available_power_w)
        assert light.snapshot() == full.snapshot()


def test_the_status_estimate_is_the_full_steps() -> None:
    """``TurbineEstimation`` (what the agent's status reports) against the estimator's own
    ``step`` on the same readings, tick by tick."""
    estimation = TurbineEstimation(0.1)
    reference = None
    speed, pitch, torque = 40.0, 0.0, 1.2e5
    for tick in range(200):
        speed += 0.02 if tick % 7 < 4 else -0.03
        pitch = max(0.0, pitch + (0.05 if tick > 100 else -0.01))
        got = estimation.update(tick, speed, pitch, torque)
        if reference is None:
            reference = WindSpeedEstimator(
                initial_generator_speed_rad_s=speed,
                initial_pitch_deg=pitch,
                initial_generator_torque_n_m=torque,
            )
            wind = reference.rotor_wind_speed_m_s
            expected = (wind, reference.available_power(wind))
        else:
            estimate = reference.step(speed, pitch, torque, 0.1)
            expected = (estimate.rotor_wind_speed_m_s, estimate.available_power_w)
        assert type(got) is tuple and [_bits(v) for v in got] == [_bits(v) for v in expected]
