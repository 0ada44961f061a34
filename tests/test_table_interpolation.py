"""The controller's tables on plain floats (``TableInterpolation``) are ``np.interp`` bit for
bit: at the knots, between them, at and beyond both ends, on the shipped tables and on drawn
ones, so moving the controller off numpy changes no value of any trace."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from windfarm_apc.base import dtu10mw
from windfarm_apc.base.turbine_controller import PowerTrackingController, TableInterpolation


def _bits(value: float) -> str:
    """The exact IEEE value, sign of zero included."""
    return float(value).hex()


def _assert_is_numpy(table: TableInterpolation, x: float, xp, fp) -> None:
    expected = float(np.interp(x, xp, fp))
    got = table(x)
    assert type(got) is float
    if math.isnan(expected):
        assert math.isnan(got), (x, got)
    else:
        assert got == expected and _bits(got) == _bits(expected), (x, got, expected)


finite = dict(allow_nan=False, allow_infinity=False)


@st.composite
def tables_and_points(draw):
    """A strictly increasing table and points on its knots, between them, outside it."""
    n = draw(st.integers(1, 12))
    xp = sorted(set(draw(st.lists(st.floats(-1e6, 1e6, **finite), min_size=n, max_size=n))))
    fp = draw(
        st.lists(
            st.one_of(st.floats(-1e7, 1e7, **finite), st.sampled_from([0.0, -0.0])),
            min_size=len(xp),
            max_size=len(xp),
        )
    )
    inside = st.floats(xp[0], xp[-1], **finite)
    outside = st.one_of(
        st.floats(max_value=xp[0], **finite),
        st.floats(min_value=xp[-1], **finite),
        st.sampled_from([-math.inf, math.inf, math.nan]),
    )
    knots = st.sampled_from(xp)
    near_knots = knots.map(lambda v: math.nextafter(v, math.inf)) | knots.map(
        lambda v: math.nextafter(v, -math.inf)
    )
    points = draw(st.lists(st.one_of(inside, outside, knots, near_knots), min_size=1, max_size=8))
    return xp, fp, points


@settings(max_examples=400, deadline=None)
@given(tables_and_points())
def test_a_drawn_table_is_np_interp_bit_for_bit(case) -> None:
    xp, fp, points = case
    table = TableInterpolation(xp, fp)
    for x in points + [-0.0, 0.0]:
        _assert_is_numpy(table, x, xp, fp)


SHIPPED = [
    dtu10mw.rotor_speed_reference_table("constt"),
    dtu10mw.rotor_speed_reference_table("constp"),
    (dtu10mw.pitch_gain_schedule()[0], dtu10mw.pitch_gain_schedule()[1]),
    (dtu10mw.pitch_gain_schedule()[0], dtu10mw.pitch_gain_schedule()[2]),
]


@settings(max_examples=300, deadline=None)
@given(st.integers(0, len(SHIPPED) - 1), st.data())
def test_the_shipped_tables_are_np_interp_bit_for_bit(index: int, data) -> None:
    xp, fp = SHIPPED[index]
    table = TableInterpolation(xp, fp)
    low, high = float(xp[0]), float(xp[-1])
    span = high - low
    x = data.draw(
        st.one_of(
            st.floats(low - 0.1 * span, high + 0.1 * span, **finite),
            st.sampled_from([float(v) for v in xp]),
        )
    )
    _assert_is_numpy(table, x, xp, fp)


def test_every_knot_and_both_ends_of_the_shipped_tables() -> None:
    for xp, fp in SHIPPED:
        table = TableInterpolation(xp, fp)
        midpoints = 0.5 * (xp[1:] + xp[:-1])
        ends = [float(xp[0]) - 1.0, float(xp[-1]) + 1.0, -math.inf, math.inf]
        for x in [*(float(v) for v in xp), *(float(v) for v in midpoints), *ends]:
            _assert_is_numpy(table, x, xp, fp)


def test_the_controller_reads_its_tables_as_np_interp() -> None:
    controller = PowerTrackingController()
    power_w, speed_rad_s = dtu10mw.rotor_speed_reference_table("constt")
    pitch_deg, kp_s, ki = dtu10mw.pitch_gain_schedule()
    for p_w in (-1.0, 0.0, 1.234567e6, 5e6, 9999802.547198, 1e7, 2e7):
        assert controller.rotor_speed_reference_rad_s(p_w) == float(
            np.interp(p_w, power_w, speed_rad_s)
        )
    for pitch in (-3.0, float(pitch_deg[0]), 7.0, float(pitch_deg[5]), 22.9, 40.0):
        assert controller.pitch_gains(pitch) == (
            float(np.interp(pitch, pitch_deg, kp_s)),
            float(np.interp(pitch, pitch_deg, ki)),
        )


@pytest.mark.parametrize(
    ("xp", "fp", "problem"),
    [
        ([], [], "one length"),
        ([0.0, 1.0], [1.0], "one length"),
        ([0.0, 0.0], [1.0, 2.0], "strictly increasing"),
        ([1.0, 0.0], [1.0, 2.0], "strictly increasing"),
        ([0.0, math.nan], [1.0, 2.0], "finite"),
        ([0.0, 1.0], [1.0, math.inf], "values must be finite"),
    ],
)
def test_a_bad_table_is_refused_with_its_problem(xp, fp, problem) -> None:
    with pytest.raises(ValueError, match=problem):
        TableInterpolation(xp, fp)
