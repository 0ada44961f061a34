"""The operator's limits hold against every input the grid-code core takes: functions dated in
the future, implausible frequency readings, releases of a stop or of a fallback. Each test
failed on the core before its fix."""

from __future__ import annotations

import pytest

from windfarm_apc.base.grid_code import (
    AbsoluteConstraint,
    DeltaConstraint,
    ReferenceManager,
)
from windfarm_apc.base.quantities import MW

CAPACITY_W = 30 * MW


def run(m: ReferenceManager, t0_s: float, t1_s: float, dt_s: float = 0.1, **step) -> list:
    decisions, k = [], 0
    while t0_s + k * dt_s < t1_s - 1e-9:
        decisions.append(m.step(t0_s + k * dt_s, dt_s, **step))
        k += 1
    return decisions


def test_a_future_setpoint_waits_beside_the_one_in_force_and_takes_over_at_its_start():
    m = ReferenceManager(CAPACITY_W)
    m.apply(AbsoluteConstraint(power_w=5 * MW))
    run(m, 0.0, 10.0, scenario_reference_w=9 * MW)
    m.apply(AbsoluteConstraint(power_w=3 * MW, start_s=3600.0))  # 3 MW in an hour
    before = run(m, 10.0, 20.0, scenario_reference_w=9 * MW)
    assert {d.reference_w for d in before} == {5 * MW}  # the 5 MW stay in force meanwhile
    assert m.step(3599.9, 0.1, scenario_reference_w=9 * MW).reference_w == 5 * MW
    assert m.step(3600.0, 0.1, scenario_reference_w=9 * MW).reference_w == 3 * MW


def test_several_future_setpoints_take_over_in_turn_and_survive_a_snapshot():
    m = ReferenceManager(CAPACITY_W)
    m.apply(AbsoluteConstraint(power_w=8 * MW))
    m.step(0.0, 0.1)
    m.apply(AbsoluteConstraint(power_w=4 * MW, start_s=100.0, end_s=200.0))
    m.apply(AbsoluteConstraint(power_w=6 * MW, start_s=50.0))
    restored = ReferenceManager(CAPACITY_W)
    restored.restore(m.snapshot())
    for manager in (m, restored):
        assert manager.step(10.0, 0.1).reference_w == 8 * MW
        assert manager.step(50.0, 0.1).reference_w == 6 * MW
        assert manager.step(100.0, 0.1).reference_w == 4 * MW
        # the 4 MW window ends: nothing of the replaced ones comes back; the return to the
        # capacity ramps at the release gradient
        d = manager.step(200.0, 0.1)
        assert (d.winner, d.lowest_limit_w) == ("release", CAPACITY_W)
        assert manager.step(800.0, 600.0).reference_w == CAPACITY_W  # 26 MW at 50 kW/s


def test_a_future_reserve_waits_too_and_clearing_takes_out_the_waiting_ones():
    m = ReferenceManager(CAPACITY_W)
    m.apply(DeltaConstraint(delta_w=1 * MW))
    m.step(0.0, 0.1, available_power_w=10 * MW)
    m.apply(DeltaConstraint(delta_w=3 * MW, start_s=60.0))
    assert m.step(1.0, 0.1, available_power_w=10 * MW).reference_w == 9 * MW
    assert m.step(60.0, 0.1, available_power_w=10 * MW).reference_w == 7 * MW
    m.apply(AbsoluteConstraint(power_w=2 * MW, start_s=100.0))
    m.clear("absolute")
    assert m.step(100.0, 0.1, available_power_w=10 * MW).reference_w == 7 * MW


@pytest.mark.parametrize("reading_hz", [40.5, 46.9, 52.1, 60.0])
def test_an_implausible_frequency_reading_is_rejected_and_counted(reading_hz):
    m = ReferenceManager(CAPACITY_W)
    m.apply(AbsoluteConstraint(power_w=5 * MW))
    m.step(0.0, 0.1, frequency_hz=50.0, available_power_w=10.5 * MW)
    d = m.step(0.1, 0.1, frequency_hz=reading_hz, available_power_w=10.5 * MW)
    assert d.reference_w == 5 * MW
    assert d.frequency_hz == 50.0  # the last plausible reading stays in force
    assert m.rejected_frequency_readings == 1


def test_a_frequency_jumping_faster_than_any_grid_is_rejected():
    m = ReferenceManager(CAPACITY_W)
    m.apply(AbsoluteConstraint(power_w=5 * MW))
    m.step(0.0, 0.1, frequency_hz=50.0, available_power_w=10 * MW)
    d = m.step(0.1, 0.1, frequency_hz=48.0, available_power_w=10 * MW)  # 20 Hz/s
    assert d.reference_w == 5 * MW and m.rejected_frequency_readings == 1
    # a real under-frequency event (well below 1 Hz/s here) is followed (two meters agree)
    for k in range(2, 12):
        m.measure_frequency(50.0 - 0.05 * (k - 1), source="meter-2")
        d = m.step(0.1 * k, 0.1, frequency_hz=50.0 - 0.05 * (k - 1), available_power_w=10 * MW)
    assert d.frequency_hz == pytest.approx(49.5) and d.reference_w > 5 * MW
    assert m.rejected_frequency_readings == 1


def test_lfsm_u_never_raises_the_reference_without_a_known_available_power():
    m = ReferenceManager(CAPACITY_W)
    m.apply(AbsoluteConstraint(power_w=5 * MW))
    m.measure_frequency(49.0, source="meter-2")  # two meters agree
    d = m.step(0.0, 0.1, frequency_hz=49.0)  # a plausible under-frequency, no available power
    assert d.reference_w == 5 * MW
    m.measure_frequency(49.0, source="meter-2")
    d = m.step(0.1, 0.1, frequency_hz=49.0, available_power_w=6 * MW)
    assert 5 * MW < d.reference_w <= 6 * MW  # from the reserve, up to what the farm can make


# ------------------------------------------------------------------ the limit as a property

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

DT_S = 0.5
HORIZON_S = 60.0

_times = st.floats(0.0, HORIZON_S, allow_nan=False).map(lambda t: round(t / DT_S) * DT_S)
_power = st.floats(0.0, CAPACITY_W, allow_nan=False)
_absolute = st.tuples(
    st.just("absolute"),
    _power,
    st.one_of(st.none(), _times),
    st.one_of(st.none(), st.floats(1.0, 30.0)),
)
_delta = st.tuples(
    st.just("delta"), st.floats(0.0, 10 * MW), st.one_of(st.none(), _times), st.none()
)
_clear = st.tuples(st.just("clear"), st.sampled_from(["absolute", "delta"]), st.none(), st.none())
_frequency = st.tuples(st.just("frequency"), st.floats(30.0, 70.0), st.none(), st.none())
_stop = st.tuples(st.sampled_from(["stop", "release"]), st.none(), st.none(), st.none())
_commands = st.lists(
    st.tuples(_times, st.one_of(_absolute, _delta, _clear, _frequency, _stop)), max_size=12
)


class Oracle:
    """The functions in force, from the commands alone: of each kind, the one with the latest
    effective start (its start_s, or when it was applied if that is later) that has come, unless
    it has ended or a clear came after it; a later one replaces it even if it asks for more."""

    def __init__(self) -> None:
        self.applied: dict[str, list] = {"absolute": [], "delta": []}
        self.n_applied = 0  # the order of application breaks ties

    def apply(self, at_s, kind, value, start_s, duration_s) -> None:
        effective = at_s if start_s is None or start_s <= at_s else start_s
        end_s = None if duration_s is None else effective + duration_s
        self.n_applied += 1
        self.applied[kind].append((effective, self.n_applied, value, end_s))

    def clear(self, at_s, kind) -> None:
        self.applied[kind] = []  # the waiting ones too

    def in_force(self, kind, t_s):
        started = [a for a in self.applied[kind] if a[0] <= t_s + 1e-9]
        if not started:
            return None
        latest = max(started, key=lambda a: (a[0], a[1]))
        return None if latest[3] is not None and t_s >= latest[3] - 1e-9 else latest[2]


@settings(max_examples=300, deadline=None)
@given(
    commands=_commands,
    available_w=st.floats(1 * MW, 25 * MW),
    scenario_w=st.floats(0.0, CAPACITY_W),
)
def test_the_reference_never_exceeds_the_lowest_limit_in_force(commands, available_w, scenario_w):
    """Random absolute setpoints (windows, future starts), reserves, clears, stops and releases
    and frequency readings (plausible or not) on a clock, with a restart from the snapshot half
    way: the reference never exceeds the lowest limit in force by more than the upward
    frequency response allows (up to the available power, only with a plausible
    under-frequency), and after a release it rises no faster than the release gradient."""
    from windfarm_apc.base.grid_code import StopCommand

    m, oracle = ReferenceManager(CAPACITY_W), Oracle()
    release_step_w = m.release_gradient_w_per_s * DT_S
    stopped, releasing, previous_w = False, False, None
    by_time: dict[float, list] = {}
    for at_s, command in commands:
        by_time.setdefault(at_s, []).append(command)
    n_ticks = int(HORIZON_S / DT_S) + 20
    for k in range(n_ticks):
        t_s = k * DT_S
        frequency = None
        for kind, value, start_s, duration_s in by_time.get(t_s, []):
            if kind == "clear":
                m.clear(value)
                oracle.clear(t_s, value)
            elif kind == "frequency":
                frequency = value
            elif kind == "stop":
                m.apply(StopCommand())
                stopped = True
            elif kind == "release":
                m.clear("stop")
                releasing, stopped = releasing or stopped, False
            else:
                start = None if start_s is None else start_s
                end = None if duration_s is None else (max(start or t_s, t_s) + duration_s)
                if kind == "absolute":
                    m.apply(AbsoluteConstraint(power_w=value, start_s=start, end_s=end))
                else:
                    m.apply(DeltaConstraint(delta_w=value, start_s=start, end_s=end))
                oracle.apply(t_s, kind, value, start_s, duration_s)
        if k == n_ticks // 2:  # a restart of the farm controller: the snapshot is all it has
            restored = ReferenceManager(CAPACITY_W)
            restored.restore(m.snapshot())
            m = restored
        d = m.step(
            t_s,
            DT_S,
            available_power_w=available_w,
            frequency_hz=frequency,
            scenario_reference_w=scenario_w,
        )
        limit = CAPACITY_W
        absolute = oracle.in_force("absolute", t_s)
        if absolute is not None:
            limit = min(limit, absolute)
        else:
            limit = min(limit, scenario_w)
        delta = oracle.in_force("delta", t_s)
        if delta is not None:
            limit = min(limit, max(available_w - delta, 0.0))
        if stopped:
            limit = 0.0  # a stop without a rate: at once
        allowed = limit
        responding = d.frequency_hz is not None and d.frequency_hz < 50.0
        if responding:
            assert 47.0 <= d.frequency_hz  # an implausible reading never gets in force
            allowed = max(limit, available_w)  # the upward response, from the reserve only
        assert d.reference_w <= allowed + 1e-6, (t_s, d)
        # after a release the reference rises no faster than the release gradient (the
        # frequency functions act after it, and are not slowed: ticks with one in force, or
        # just after one, are not judged)
        plain = d.frequency_hz is None
        if releasing and plain and previous_w is not None:
            assert d.reference_w - previous_w <= release_step_w + 1e-6, (t_s, d)
            releasing = d.reference_w < limit - 1e-6
        previous_w = d.reference_w if plain else None


def test_releasing_a_stop_ramps_back_at_the_release_gradient():
    from windfarm_apc.base.grid_code import StopCommand

    m = ReferenceManager(CAPACITY_W)  # default: 10 % of 30 MW a minute = 50 kW/s
    m.step(0.0, 0.1, scenario_reference_w=9 * MW)
    m.apply(StopCommand())
    assert m.step(0.1, 0.1, scenario_reference_w=9 * MW).reference_w == 0.0
    m.clear("stop")
    d = m.step(0.2, 0.1, scenario_reference_w=9 * MW)
    assert (d.reference_w, d.winner) == (pytest.approx(5e3), "release")
    # a restart in the middle keeps the ramp going
    restored = ReferenceManager(CAPACITY_W)
    restored.restore(m.snapshot())
    levels = [
        restored.step(0.2 + 0.1 * k, 0.1, scenario_reference_w=9 * MW).reference_w
        for k in range(1, 2000)
    ]
    steps = [b - a for a, b in zip(levels, levels[1:])]
    assert max(steps) <= 5e3 + 1e-6  # never faster than the release gradient
    assert levels[-1] == 9 * MW  # 180 s later: back at the reference, the release over
    # going down is never slowed
    assert restored.step(400.0, 0.1, scenario_reference_w=4 * MW).reference_w == 4 * MW


def test_the_release_follows_a_stricter_gradient_and_a_return_from_fallback_ramps_too():
    from windfarm_apc.base.grid_code import (
        FallbackSettings,
        GradientConstraint,
        StopCommand,
    )

    m = ReferenceManager(CAPACITY_W, release_gradient_w_per_s=1 * MW)
    m.apply(StopCommand())  # at once
    m.step(0.0, 0.1, scenario_reference_w=9 * MW)
    m.apply(GradientConstraint(ramp_up_w_per_s=0.2 * MW))
    m.clear("stop")
    assert m.step(0.1, 0.1, scenario_reference_w=9 * MW).reference_w == pytest.approx(0.02 * MW)

    f = ReferenceManager(
        CAPACITY_W, fallback=FallbackSettings(silence_s=5.0, mode="default", default_power_w=2 * MW)
    )
    f.apply(AbsoluteConstraint(power_w=8 * MW))
    f.note_contact(0.0)
    for k in range(100):  # 10 s without the TSO: the default 2 MW
        d = f.step(0.1 * k, 0.1)
    assert d.reference_w == 2 * MW
    f.note_contact(10.0)  # the TSO is back: 8 MW again, rising at 50 kW/s
    d = f.step(10.0, 0.1)
    assert (d.reference_w, d.winner) == (pytest.approx(2 * MW + 5e3), "release")


def test_one_waiting_function_too_many_is_refused_and_nothing_changes():
    from windfarm_apc.base.protocol import SetpointCommand
    from windfarm_apc_services.farm_controller.tso_link import TsoLink

    link = TsoLink(CAPACITY_W)
    link.step(0.0, 0.1)
    for k in range(40):  # a schedule of setpoints, one a minute
        link.handle(
            SetpointCommand(
                farm_id="f",
                tick=0,
                time_s=0.0,
                command_id=f"c{k}",
                function="absolute",
                power_w=(1 + k % 5) * MW,
                start_s=60.0 * (k + 1),
            )
        )
    from windfarm_apc.base.grid_code import MAX_WAITING_PER_KIND

    assert len(link.manager.waiting["absolute"]) == MAX_WAITING_PER_KIND
    assert link.counts["refused"] == 40 - MAX_WAITING_PER_KIND
    assert link.step(60.0, 0.1).reference_w == 1 * MW


def test_a_limit_below_a_ramping_stop_holds_at_once():
    """Found by tests/test_grid_code_properties.py: a stop ramping down from 29.9 MW kept the
    reference at 29.7 MW while a schedule asked for 13.2 MW (the stop replaced the limits)."""
    from windfarm_apc.base.grid_code import GradientConstraint, StopCommand

    m = ReferenceManager(CAPACITY_W)
    m.step(0.0, 0.1, scenario_reference_w=10 * MW)
    m.apply(StopCommand(ramp_w_per_s=1 * MW))  # 0.1 MW a tick
    assert m.step(0.1, 0.1, scenario_reference_w=10 * MW).reference_w == pytest.approx(9.9 * MW)
    m.apply(AbsoluteConstraint(power_w=2 * MW))
    d = m.step(0.2, 0.1, scenario_reference_w=10 * MW)
    assert (d.reference_w, d.winner) == (2 * MW, "absolute")  # a stop only takes the farm down
    d = m.step(0.3, 0.1, scenario_reference_w=10 * MW)
    assert (d.reference_w, d.winner) == (pytest.approx(1.9 * MW), "stop")
    # with a gradient constraint the lower limit is followed at its down rate
    g = ReferenceManager(CAPACITY_W)
    g.apply(GradientConstraint(ramp_up_w_per_s=1 * MW, ramp_down_w_per_s=5 * MW))
    g.step(0.0, 0.1, scenario_reference_w=10 * MW)
    g.apply(StopCommand(ramp_w_per_s=1 * MW))
    g.apply(AbsoluteConstraint(power_w=2 * MW))
    d = g.step(0.1, 0.1, scenario_reference_w=10 * MW)
    assert (d.reference_w, d.winner) == (pytest.approx(9.5 * MW), "gradient")


@pytest.mark.parametrize("supervision", ["start", "heartbeat"])
def test_a_fallback_in_force_is_kept_across_a_restart(supervision):
    """Found by tests/test_grid_code_properties.py: in the fallback at a restart, the restored
    farm controller left it at once (its silence counted from its start), without the release
    gradient: the default 2 MW jumped back to the operator's 8 MW in one tick. Supervised from
    the TSO's first heartbeat, it left it too (unsupervised until the next heartbeat), rising
    while the TSO was still silent."""
    import json

    from windfarm_apc.base.grid_code import FallbackSettings
    from windfarm_apc.base.protocol import SetpointCommand, TsoHeartbeat
    from windfarm_apc_services.farm_controller.tso_link import TsoLink

    def link() -> TsoLink:
        fallback = FallbackSettings(
            silence_s=5.0, mode="default", default_power_w=2 * MW, supervision=supervision
        )
        return TsoLink(CAPACITY_W, fallback=fallback)

    old = link()
    old.handle(TsoHeartbeat(farm_id="f", tick=0, time_s=0.0, source="tso"))
    old.handle(
        SetpointCommand(
            farm_id="f", tick=0, time_s=0.0, command_id="c1", function="absolute", power_w=8 * MW
        )
    )
    for k in range(60):  # 6 s without the operator: the default 2 MW
        d = old.step(0.1 * k, 0.1)
    assert (d.reference_w, d.in_fallback) == (2 * MW, True)
    new = link()
    new.restore(json.loads(json.dumps(old.snapshot())))
    for k in range(60, 70):  # still silent: both stay in the fallback
        assert new.step(0.1 * k, 0.1) == old.step(0.1 * k, 0.1)
    assert (new.last_decision.reference_w, new.last_decision.in_fallback) == (2 * MW, True)
    new.manager.note_contact()  # the operator is back: rising at the release gradient
    d = new.step(7.0, 0.1)
    assert (d.reference_w, d.winner, d.in_fallback) == (pytest.approx(2.005 * MW), "release", False)


def test_after_a_restart_a_setpoint_dated_in_the_past_acts_at_once():
    """Found by tests/test_grid_code_properties.py: 32 setpoints waiting, a restart, then an
    absolute 0 MW dated 0.075 s earlier was refused (the restored core took farm time 0 for
    "now" and counted it as one waiting too many); and of two setpoints sent together after a
    restart the later one, dated in the past, lost to the earlier one."""
    import json

    from windfarm_apc.base.protocol import SetpointCommand
    from windfarm_apc_services.farm_controller.tso_link import TsoLink

    def absolute(n: int, power_w: float, **fields) -> SetpointCommand:
        common = {"farm_id": "f", "tick": 0, "time_s": 0.0, "command_id": f"c{n}"}
        return SetpointCommand(**common, function="absolute", power_w=power_w, **fields)

    def restarted(link: TsoLink) -> TsoLink:
        fresh = TsoLink(CAPACITY_W)
        fresh.restore(json.loads(json.dumps(link.snapshot())))
        return fresh

    old = TsoLink(CAPACITY_W)
    old.step(10.0, 0.1)
    for k in range(32):
        old.handle(absolute(k, 1 * MW, start_s=60.0 * (k + 1)))
    new = restarted(old)
    for link in (old, new):
        link.handle(absolute(99, 0.0, start_s=9.95))
        assert link.counts["refused"] == 0
        assert link.step(10.1, 0.1).reference_w == 0.0
    old = TsoLink(CAPACITY_W)
    old.step(10.0, 0.1)
    new = restarted(old)
    for link in (old, new):
        link.handle(absolute(1, 5 * MW))
        link.handle(absolute(2, 3 * MW, start_s=9.95))  # the later one wins
        assert link.step(10.1, 0.1).reference_w == 3 * MW


def test_a_release_under_a_stricter_gradient_goes_on_when_the_gradient_is_cleared():
    """Found with the model of tests/test_grid_code_properties.py: a stop released under a
    gradient constraint stricter than the release gradient ended the release at once (the
    gradient, not the release, held the reference); clearing the gradient then let the
    reference jump from 3 kW to the scenario's 10 MW in one tick."""
    from windfarm_apc.base.grid_code import GradientConstraint, StopCommand

    m = ReferenceManager(CAPACITY_W)  # release gradient: 50 kW/s
    m.step(0.0, 0.1, scenario_reference_w=10 * MW)
    m.apply(StopCommand())
    assert m.step(0.1, 0.1, scenario_reference_w=10 * MW).reference_w == 0.0
    m.apply(GradientConstraint(ramp_up_w_per_s=1e4))  # 10 kW/s: stricter
    m.clear("stop")
    for k in range(2, 5):
        d = m.step(0.1 * k, 0.1, scenario_reference_w=10 * MW)
        assert d.reference_w == pytest.approx(1e3 * (k - 1))
    m.clear("gradient")
    d = m.step(0.5, 0.1, scenario_reference_w=10 * MW)
    assert (d.reference_w, d.winner) == (pytest.approx(3e3 + 5e3), "release")
    levels = [m.step(0.5 + 0.1 * k, 0.1, scenario_reference_w=10 * MW) for k in range(1, 2100)]
    assert levels[-1].reference_w == 10 * MW and levels[-1].winner == "scenario"  # released
    m.apply(AbsoluteConstraint(power_w=20 * MW))  # the release is over: at once
    assert m.step(300.0, 0.1, scenario_reference_w=10 * MW).reference_w == 20 * MW
