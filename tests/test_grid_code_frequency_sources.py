"""One meter does not decide (docs/grid-code.md, "Frequency response"): the frequency in force is
what every fresh source agrees on, and one source alone lifts the reference only after a dwell
and by a capped amount. Before, a meter stuck at 47.2 Hz (ten readings a second) was accepted
after 0.5 s and LFSM-U lifted a 6 MW limit to the 20 MW available; the first two tests failed
then."""

from __future__ import annotations

import pytest

from windfarm_apc.base.grid_code import (
    PLAUSIBLE_FREQUENCY_HZ,
    SINGLE_SOURCE_DWELL_S,
    SINGLE_SOURCE_RAISE_FRACTION,
    AbsoluteConstraint,
    FrequencyResponseSettings,
    ReferenceManager,
    check_plausible_frequency,
)
from windfarm_apc.base.quantities import MW

CAPACITY_W = 30 * MW
DT_S = 0.1


def stuck_meter(m: ReferenceManager, seconds: float, *, healthy: float | None = None) -> list:
    """A meter falling at 5 Hz/s from 50 Hz to 47.2 Hz and stuck there, ten readings a second;
    ``healthy``: a second meter's steady reading beside it."""
    decisions = []
    for k in range(round(seconds / DT_S)):
        t_s = k * DT_S
        if healthy is not None:
            m.measure_frequency(healthy, t_s, source="meter-2")
        f = max(50.0 - 0.5 * k, 47.2)
        decisions.append(m.step(t_s, DT_S, frequency_hz=f, available_power_w=20 * MW))
    return decisions


def test_a_stuck_meter_alone_lifts_a_6_mw_limit_by_the_cap_at_most_and_only_after_a_dwell():
    m = ReferenceManager(CAPACITY_W)
    m.apply(AbsoluteConstraint(power_w=6 * MW))
    decisions = stuck_meter(m, 20.0)
    cap_w = SINGLE_SOURCE_RAISE_FRACTION * CAPACITY_W  # 1.5 MW
    assert max(d.reference_w for d in decisions) == pytest.approx(6 * MW + cap_w)
    # the under-frequency starts at the first reading below 49.8 Hz (t = 0.1 s): nothing for
    # the dwell after it
    early = [d for k, d in enumerate(decisions) if k * DT_S < 0.1 + SINGLE_SOURCE_DWELL_S - 1e-9]
    assert {d.reference_w for d in early} == {6 * MW}
    assert decisions[-1].winner == "lfsm_u" and decisions[-1].frequency_sources == 1


def test_two_meters_must_agree_a_healthy_one_keeps_the_stuck_one_out():
    m = ReferenceManager(CAPACITY_W)
    m.apply(AbsoluteConstraint(power_w=6 * MW))
    decisions = stuck_meter(m, 20.0, healthy=50.0)
    assert {d.reference_w for d in decisions} == {6 * MW}
    assert {d.frequency_hz for d in decisions} == {50.0} and decisions[-1].frequency_sources == 2
    # both agree on an under-frequency: the full LFSM-U, at once, on the milder of the two
    m2 = ReferenceManager(CAPACITY_W)
    m2.apply(AbsoluteConstraint(power_w=6 * MW))
    m2.measure_frequency(49.6, 0.0, source="meter-2")
    d = m2.step(0.0, DT_S, frequency_hz=49.5, available_power_w=20 * MW)
    # 30 MW * (49.8 - 49.6) / 50 / 0.05 = 2.4 MW (above the one-source cap)
    assert d.frequency_hz == 49.6 and d.reference_w == pytest.approx(8.4 * MW)


def test_readings_that_straddle_nominal_agree_on_nothing_and_lfsm_o_needs_agreement_too():
    m = ReferenceManager(CAPACITY_W)
    m.measure_frequency(50.5, 0.0, source="meter-2")
    d = m.step(0.0, DT_S, frequency_hz=49.5, scenario_reference_w=9 * MW, available_power_w=20 * MW)
    assert (d.frequency_hz, d.reference_w) == (50.0, 9 * MW)
    # a single source's over-frequency acts at once (lower is never above the limit)
    single = ReferenceManager(CAPACITY_W)
    d = single.step(0.0, DT_S, frequency_hz=50.5, scenario_reference_w=9 * MW)
    assert d.winner == "lfsm_o" and d.reference_w == pytest.approx(7.92 * MW)


def test_an_old_source_stops_counting_and_a_crowd_of_names_is_bounded():
    fr = FrequencyResponseSettings(measurement_timeout_s=1.0)
    m = ReferenceManager(CAPACITY_W, frequency_response=fr)
    m.measure_frequency(50.0, 0.0, source="meter-2")
    d = m.step(5.0, DT_S, frequency_hz=49.5, available_power_w=20 * MW)
    assert d.frequency_sources == 1  # meter-2 is 5 s old: only the fresh one counts
    for k in range(100):
        m.measure_frequency(49.5, 5.0 + k * 1e-3, source=f"m{k}")
    assert len(m._readings) <= 8


@pytest.mark.parametrize("f", [46.99, 52.01, 40.5, 69.0])
def test_the_plausibility_rule_has_one_home(f):
    with pytest.raises(ValueError, match="plausible 47-52 Hz"):
        check_plausible_frequency(f)
    assert check_plausible_frequency(PLAUSIBLE_FREQUENCY_HZ[0]) == 47.0
