"""The return after a curtailment ramps: whatever ends it (a stop released, an absolute
constraint, schedule or reserve cleared or at the end of its window), the reference rises no
faster than the release gradient, or the operator's power gradient if one is in force. Before,
only a stop and the fallback ramped: clearing a 6 MW limit jumped to the scenario's 9 MW at
once (``test_clearing_an_absolute_limit_ramps_back`` and the property failed then)."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from windfarm_apc.base.grid_code import (
    AbsoluteConstraint,
    DeltaConstraint,
    GradientConstraint,
    PointSchedule,
    ReferenceManager,
    StopCommand,
)
from windfarm_apc.base.quantities import MW

CAPACITY_W = 30 * MW
SCENARIO_W = 9 * MW
DT_S = 0.1


def test_clearing_an_absolute_limit_ramps_back_at_the_release_gradient():
    m = ReferenceManager(CAPACITY_W)  # default: 10 % of 30 MW a minute = 50 kW/s
    m.apply(AbsoluteConstraint(power_w=6 * MW))
    assert m.step(0.0, DT_S, scenario_reference_w=SCENARIO_W).reference_w == 6 * MW
    m.clear("absolute")
    d = m.step(0.1, DT_S, scenario_reference_w=SCENARIO_W)
    assert (d.reference_w, d.winner) == (pytest.approx(6 * MW + 5e3), "release")
    assert d.lowest_limit_w == SCENARIO_W  # what it returns to
    levels = [
        m.step(0.1 + DT_S * k, DT_S, scenario_reference_w=SCENARIO_W).reference_w
        for k in range(1, 700)
    ]
    assert max(b - a for a, b in zip(levels, levels[1:])) <= 5e3 + 1e-6
    assert levels[-1] == SCENARIO_W and not m.releasing  # 60 s later: there, the release over


def test_the_end_of_a_window_ramps_back_and_a_stricter_gradient_rules_the_release():
    m = ReferenceManager(CAPACITY_W)
    m.apply(GradientConstraint(ramp_up_w_per_s=1 * MW, ramp_down_w_per_s=100 * MW))
    m.apply(AbsoluteConstraint(power_w=6 * MW, end_s=1.0))
    m.step(0.0, DT_S, scenario_reference_w=SCENARIO_W)
    d = m.step(1.0, DT_S, scenario_reference_w=SCENARIO_W)  # the window ends
    # the release gradient (50 kW/s), not the operator's faster 1 MW/s
    assert (d.reference_w, d.winner) == (pytest.approx(6 * MW + 5e3), "release")
    # the operator's gradient stricter than the release gradient: it rules the return
    r = ReferenceManager(CAPACITY_W, release_gradient_w_per_s=10 * MW)
    r.apply(GradientConstraint(ramp_up_w_per_s=0.5 * MW, ramp_down_w_per_s=100 * MW))
    r.apply(DeltaConstraint(delta_w=4 * MW))
    assert r.step(0.0, DT_S, available_power_w=10 * MW).reference_w == 6 * MW
    r.clear("delta")
    assert r.step(0.1, DT_S, available_power_w=10 * MW).reference_w == pytest.approx(6.05 * MW)


def test_a_release_survives_a_restart_and_going_down_is_never_slowed():
    m = ReferenceManager(CAPACITY_W)
    m.apply(PointSchedule(points=((0.0, 3 * MW),), interpolation="hold"))
    m.step(0.0, DT_S, scenario_reference_w=SCENARIO_W)
    m.clear("schedule")
    first = m.step(0.1, DT_S, scenario_reference_w=SCENARIO_W)
    restored = ReferenceManager(CAPACITY_W)
    restored.restore(m.snapshot())
    d = restored.step(0.2, DT_S, scenario_reference_w=SCENARIO_W)
    assert (d.reference_w, d.winner) == (pytest.approx(first.reference_w + 5e3), "release")
    restored.apply(AbsoluteConstraint(power_w=1 * MW))  # a new curtailment acts at once
    assert restored.step(0.3, DT_S, scenario_reference_w=SCENARIO_W).reference_w == 1 * MW


# ------------------------------------------------------------------ the release as a property

_power = st.floats(0.0, CAPACITY_W, allow_nan=False)
_duration = st.one_of(st.none(), st.floats(0.5, 20.0))
_command = st.one_of(
    st.tuples(st.just("absolute"), _power, _duration),
    st.tuples(st.just("delta"), st.floats(0.0, 10 * MW), _duration),
    st.tuples(st.just("schedule"), _power, st.none()),
    st.tuples(st.just("gradient"), st.floats(1e4, 5 * MW), st.none()),
    st.tuples(st.just("stop"), st.none(), st.none()),
    st.tuples(
        st.just("clear"),
        st.sampled_from(["absolute", "delta", "schedule", "gradient", "stop"]),
        st.none(),
    ),
)
_ticks = st.integers(0, 300)


@settings(max_examples=300, deadline=None)
@given(
    commands=st.lists(st.tuples(_ticks, _command), max_size=14),
    available_w=st.floats(1 * MW, 25 * MW),
    scenario_w=st.floats(0.0, CAPACITY_W),
    release_w_per_s=st.one_of(st.none(), st.floats(1e4, 2 * MW)),
    restart_tick=st.integers(0, 400),
)
def test_no_release_lifts_the_reference_faster_than_the_release_rate(
    commands, available_w, scenario_w, release_w_per_s, restart_tick
):
    """Random curtailments (absolute constraints and reserves with windows, held schedules,
    stops), gradients and clears of every kind, with a restart from the snapshot somewhere:
    from a tick where a curtailment ended (found from the commands alone) until the reference
    reaches the lowest limit in force, it rises at most the release rate a tick: the release
    gradient, or the operator's gradient up rate while one is in force and stricter."""
    m = ReferenceManager(CAPACITY_W, release_gradient_w_per_s=release_w_per_s)
    default_rate = m.release_gradient_w_per_s
    by_tick: dict[int, list] = {}
    for tick, command in commands:
        by_tick.setdefault(tick, []).append(command)
    in_force: dict[str, float | None] = {"absolute": None, "delta": None, "schedule": None}
    ends: dict[str, float | None] = {"absolute": None, "delta": None}
    stopped, gradient_up, releasing, previous_w = False, None, False, None
    for k in range(420):
        t_s = round(k * DT_S, 9)
        ended = False
        for kind, value, duration_s in by_tick.get(k, []):
            if kind == "clear":
                if value == "gradient":
                    gradient_up = None
                elif value == "stop":
                    ended, stopped = ended or stopped, False
                else:
                    ended = ended or in_force[value] is not None
                    in_force[value] = None
                m.clear(value)
            elif kind == "stop":
                m.apply(StopCommand())
                stopped = True
            elif kind == "gradient":
                m.apply(GradientConstraint(ramp_up_w_per_s=value))
                gradient_up = value
            elif kind == "schedule":
                m.apply(PointSchedule(points=((0.0, value),), interpolation="hold"))
                in_force[kind] = value
            else:
                end_s = None if duration_s is None else t_s + duration_s
                cls = AbsoluteConstraint if kind == "absolute" else DeltaConstraint
                field = "power_w" if kind == "absolute" else "delta_w"
                m.apply(cls(**{field: value, "end_s": end_s}))
                in_force[kind], ends[kind] = value, end_s
        for kind, ends_s in ends.items():  # a window's end is a release (a new one replaces it)
            if in_force[kind] is not None and ends_s is not None and t_s >= ends_s - 1e-9:
                in_force[kind], ends[kind], ended = None, None, True
        if k == restart_tick:  # a restart of the farm controller: the snapshot is all it has
            restored = ReferenceManager(CAPACITY_W, release_gradient_w_per_s=release_w_per_s)
            restored.restore(m.snapshot())
            m = restored
        d = m.step(t_s, DT_S, available_power_w=available_w, scenario_reference_w=scenario_w)
        releasing = releasing or ended
        if releasing and not stopped and previous_w is not None:
            rate = default_rate if gradient_up is None else min(default_rate, gradient_up)
            assert d.reference_w - previous_w <= rate * DT_S + 1e-6, (t_s, previous_w, d)
        if not stopped and d.reference_w >= d.lowest_limit_w - 1e-6:
            releasing = False
        previous_w = d.reference_w
