"""Grid time: the clock of the TSO's functions is UTC in real time and runs on across a restart
of the plant (whose ticks, and farm time, start again at 0), so a window or a schedule set on
the operator's timeline keeps applying (``supervisor.FarmSupervisor.take_clock``)."""

from __future__ import annotations

import pytest

from tests.test_farm_law_aw import _status, _supervisor
from windfarm_apc.base.protocol import SetpointCommand
from windfarm_apc.base.quantities import MW

T0_UTC_S = 1_797_000_000.0  # 2026-12-11 (any UTC time)
DT_S = 0.1
LIVE = frozenset({"T1", "T2", "T3"})


def _statuses(tick: int) -> dict:
    return {t: _status(tick, t, 1.5 * MW, 1.5 * MW) for t in LIVE}


def test_a_window_on_the_operators_clock_survives_a_plant_restart() -> None:
    supervisor = _supervisor("closed_loop_aw")  # scenario reference 4.5 MW
    assert supervisor.take_clock(0, LIVE, now_utc_s=T0_UTC_S) == []
    assert supervisor.grid_time_s(0) == T0_UTC_S
    # the operator: 3 MW from T0 + 10 s to T0 + 40 s (UTC)
    supervisor.tso.handle(
        SetpointCommand(
            farm_id="f",
            tick=0,
            time_s=0.0,
            command_id="window01",
            function="absolute",
            power_w=3 * MW,
            start_s=T0_UTC_S + 10.0,
            end_s=T0_UTC_S + 40.0,
        )
    )
    references = {}
    for tick in range(1, 301):  # 30 s of the first plant run
        step = supervisor.step(tick, _statuses(tick), LIVE)
        references[round(step.state.grid_time_s - T0_UTC_S, 3)] = step.state.reference_w
    assert references[5.0] == 4.5 * MW and references[20.0] == 3 * MW
    assert step.state.grid_time_s == pytest.approx(T0_UTC_S + 30.0)

    # the plant restarts 2 s later: its ticks begin again at 0, grid time goes on
    supervisor.take_clock(0, LIVE, now_utc_s=T0_UTC_S + 32.0)
    for tick in range(1, 201):  # 20 s of the new run: T0 + 32 .. 52 s
        step = supervisor.step(tick, _statuses(tick), LIVE)
        offset_s = round(step.state.grid_time_s - T0_UTC_S, 3)
        assert step.state.time_s == pytest.approx(tick * DT_S)  # farm time started again
        if offset_s < 40.0 - 1e-6:
            assert step.state.reference_w == 3 * MW, offset_s
        else:  # the window's end: back towards 4.5 MW at the release gradient, 5 kW a tick
            ticks_after = round((offset_s - 40.0) / DT_S) + 1
            assert step.state.reference_source == "release", offset_s
            assert step.state.reference_w == pytest.approx(3 * MW + 5e3 * ticks_after), offset_s
    # and the window ended on the operator's clock, not 40 s into the new run
    assert step.state.grid_time_s == pytest.approx(T0_UTC_S + 52.0)


def test_without_a_wall_clock_grid_time_is_the_scenarios_time() -> None:
    supervisor = _supervisor("closed_loop_aw")
    supervisor.take_clock(0, LIVE)  # lockstep and the simulator pass no wall clock
    step = supervisor.step(7, _statuses(7), LIVE)
    assert step.state.grid_time_s == pytest.approx(0.7) == step.state.time_s
    with pytest.raises(ValueError, match="now_utc_s must be a finite number >= 0"):
        supervisor.take_clock(0, LIVE, now_utc_s=float("nan"))
