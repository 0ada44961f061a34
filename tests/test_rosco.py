"""NREL ROSCO in the loop: the wheel's libdiscon.so really loads and steps our rotor, and the
P_dem -> R mapping holds its bounds (windfarm_apc/base/rosco.py, docs/rosco.md)."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from windfarm_apc.base import dtu10mw
from windfarm_apc.base.rosco import (
    RoscoController,
    RoscoError,
    rating_from_demand,
    rosco_data_dir,
    set_discon_value,
)
from windfarm_apc.base.turbine_controller import TurbineMeasurements

RATED = dtu10mw.RATED_POWER_W
powers = st.floats(min_value=-2 * RATED, max_value=3 * RATED, allow_nan=False)


@given(p_dem=powers, p_av=powers)
def test_rating_within_bounds(p_dem, p_av):
    r = rating_from_demand(p_dem, p_av)
    assert 0.0 <= r.r_pitch <= 1.0 and 0.0 <= r.r_torque <= 1.0
    assert 0.0 <= r.p_dem_w <= RATED
    # one channel at a time: the other is at its greedy value
    assert r.r_pitch == 1.0 or r.r_torque == 1.0


@given(a=powers, b=powers, p_av=powers)
def test_rating_monotone_in_demand(a, b, p_av):
    low, high = sorted((a, b))
    r_low, r_high = rating_from_demand(low, p_av), rating_from_demand(high, p_av)
    assert r_low.r_pitch <= r_high.r_pitch and r_low.r_torque <= r_high.r_torque
    assert r_low.saturated <= r_high.saturated


def test_rating_values_and_saturation():
    below = rating_from_demand(4.0e6, 5.0e6)
    assert below.r_pitch == pytest.approx(0.8) and below.r_torque == 1.0 and not below.saturated
    assert rating_from_demand(6.0e6, 5.0e6).saturated  # more than the wind gives
    assert rating_from_demand(6.0e6, 5.0e6).r_pitch == 1.0
    above = rating_from_demand(4.0e6, 12.0e6)  # estimate above rated: through the torque
    assert above.r_torque == pytest.approx(0.4) and above.r_pitch == 1.0
    assert rating_from_demand(0.0, 5.0e6).r_pitch == 0.0
    with pytest.raises(ValueError, match="p_available_w"):
        rating_from_demand(1.0e6, math.nan)


def test_set_discon_value_names_a_missing_line():
    text = (rosco_data_dir() / "DISCON.IN").read_text()
    assert "0.500000" in set_discon_value(text, "PRC_R_Pitch", 0.5)
    with pytest.raises(ValueError, match="NO_SUCH"):
        set_discon_value(text, "NO_SUCH", 1.0)


# --- the library itself (the rosco extra; make test installs it) ---

rosco = pytest.importorskip("rosco", reason="the rosco extra is not installed")

from windfarm_apc.base.rotor import RotorParams  # noqa: E402
from windfarm_apc.tools.single_turbine import RoscoClosedLoopTurbine  # noqa: E402


def _settle(turbine, wind, demand, seconds):
    powers, statuses = [], []
    for _ in range(int(round(seconds / turbine.dt_s))):
        out, status = turbine.step(wind, demand)
        powers.append(float(out.generator_power_w[0]))
        statuses.append(status)
    return np.array(powers), statuses


def test_rosco_greedy_at_9_m_s_matches_our_curve():
    turbine = RoscoClosedLoopTurbine(9.0, RotorParams())
    try:
        powers, statuses = _settle(turbine, 9.0, RATED, 60.0)
    finally:
        turbine.close()
    ours = float(
        np.interp(9.0, *(dtu10mw.greedy_power_curve()[k] for k in ("wind_speed_m_s", "power_w")))
    )
    assert powers[-100:].mean() == pytest.approx(ours, rel=0.01)
    assert statuses[-1].saturated and not statuses[-1].fallback


def test_rosco_derates_to_the_demand_and_back():
    """4 MW asked at 9 m/s (5.2 MW available): ROSCO's R_Pitch raises the fine pitch and the
    turbine makes the demand; back to rated demand it returns to greedy."""
    turbine = RoscoClosedLoopTurbine(9.0, RotorParams())
    try:
        _settle(turbine, 9.0, RATED, 20.0)
        powers, statuses = _settle(turbine, 9.0, 4.0e6, 150.0)
        assert powers[-200:].mean() == pytest.approx(4.0e6, rel=0.01)
        assert not statuses[-1].saturated and 0.6 < statuses[-1].r_pitch < 0.9
        assert turbine.controller.rating_changes >= 1
        # the rating ROSCO acted on at its last call is the one asked for
        r_torque, r_pitch = turbine.controller.library.rating_in_use()
        assert (r_torque, r_pitch) == (statuses[-1].r_torque, statuses[-1].r_pitch)
        assert not list(turbine.controller.library.work_dir.glob("*.chkp"))  # no checkpoint
        greedy, _ = _settle(turbine, 9.0, RATED, 120.0)
        assert greedy[-100:].mean() > 5.1e6
        work_dir = turbine.controller.library.work_dir
    finally:
        turbine.close()
    assert not work_dir.exists()
    with pytest.raises(RoscoError, match="shut down"):
        turbine.controller.library.call(
            1,
            0.0,
            generator_speed_rad_s=40.0,
            rotor_speed_rad_s=0.8,
            pitch_rad=0.0,
            generator_torque_n_m=1.0e5,
            wind_speed_m_s=9.0,
        )


def test_two_instances_in_one_process_keep_their_own_state():
    a = RoscoClosedLoopTurbine(9.0, RotorParams())
    b = RoscoClosedLoopTurbine(9.0, RotorParams())
    try:
        for _ in range(1500):
            out_a, _ = a.step(9.0, RATED)
            out_b, _ = b.step(9.0, 3.0e6)
    finally:
        a.close()
        b.close()
    assert float(out_a.generator_power_w[0]) > 5.1e6
    assert float(out_b.generator_power_w[0]) == pytest.approx(3.0e6, rel=0.02)


def test_rosco_rejecting_its_input_is_a_clear_error():
    text = set_discon_value((rosco_data_dir() / "DISCON.IN").read_text(), "PRC_Mode", 7)
    text = text.replace("7.000000", "7", 1)
    with pytest.raises(RoscoError, match="PRC_Mode must be 0, 1, or 2"):
        RoscoController(
            dt_s=0.1,
            initial=TurbineMeasurements(generator_speed_rad_s=40.0, pitch_deg=0.75),
            initial_generator_torque_n_m=1.0e5,
            initial_wind_speed_m_s=9.0,
            discon_text=text,
        )


def test_restore_redoes_the_step_from_rosco_own_state():
    """snapshot, step, restore, step again: the redo starts from ROSCO's state before the step
    (its LocalVar and objInst, copied in memory); two redos of the same step give the same
    commands, and a redo of the first step's own demand gives the first step's commands."""
    turbine = RoscoClosedLoopTurbine(9.0, RotorParams())
    try:
        _settle(turbine, 9.0, RATED, 10.0)
        out = turbine.outputs
        measured = TurbineMeasurements(
            generator_speed_rad_s=float(out.generator_speed_rad_s[0]),
            pitch_deg=float(out.pitch_deg[0]),
        )
        kwargs = {
            "generator_torque_n_m": float(out.generator_torque_n_m[0]),
            "p_available_w": 5.24e6,
            "wind_speed_m_s": 9.0,
        }
        controller = turbine.controller
        state = controller.snapshot()
        first, _ = controller.step(measured, RATED, 0.1, **kwargs)
        after_first = controller.library.state()
        controller.restore(state)
        derated, status = controller.step(measured, 3.0e6, 0.1, **kwargs)
        assert status.rating_changed and status.r_pitch == pytest.approx(3.0 / 5.24, abs=1e-9)
        assert controller.library.rating_in_use()[1] == pytest.approx(3.0 / 5.24, abs=1e-12)
        controller.restore(state)
        again, _ = controller.step(measured, 3.0e6, 0.1, **kwargs)
        assert again == derated
        controller.restore(state)
        same, _ = controller.step(measured, RATED, 0.1, **kwargs)
        assert same == first and controller.library.state() == after_first
        # the fine pitch raised at once, as fast as the pitch rate allows (10 deg/s)
        assert derated.pitch_deg > first.pitch_deg + 0.9
    finally:
        turbine.close()


def _open_loop_rating_discon(tmp_path, schedule, dt_s):
    """DISCON.IN whose ratings come from ROSCO's own open-loop input (``PRC_Comm = 1``,
    ``OL_Mode = 1``), a table keyed by time: each rating in ``schedule`` ``(t_s, r_torque,
    r_pitch)`` holds from its sample on (the breakpoints fall between samples)."""
    rows = []
    for i, (t_s, r_torque, r_pitch) in enumerate(schedule):
        if i:
            rows.append((t_s - 0.6 * dt_s, *schedule[i - 1][1:]))
        rows.append((t_s - 0.4 * dt_s if i else -1.0, r_torque, r_pitch))
    rows.append((1.0e6, *schedule[-1][1:]))
    table = tmp_path / "ratings.dat"
    table.write_text(
        "! time R_Torque R_Pitch\n" + "".join(f"{t!r} {a!r} {b!r}\n" for t, a, b in rows)
    )
    text = (rosco_data_dir() / "DISCON.IN").read_text()
    text = re.sub(r'^"unused"(\s+! OL_Filename)', f'"{table}"\\1', text, flags=re.MULTILINE)
    for name, value in (
        ("OL_Mode", 1),
        ("PRC_Comm", 1),
        ("Ind_Breakpoint", 1),
        ("Ind_R_Torque", 2),
        ("Ind_R_Pitch", 3),
    ):
        text = re.sub(rf"^\S+(\s+! {name}\b)", f"{value}\\1", text, count=1, flags=re.MULTILINE)
    return text


def test_a_rating_written_in_memory_is_rosco_own_open_loop_rating(tmp_path):
    """The rating written into ROSCO's CntrPar before a call (``DisconLibrary.set_rating``)
    gives, value for value, the commands ROSCO gives when it reads the same ratings from its
    own open-loop input table: two instances on the same measurements, 40 s of a closed loop
    at 9 m/s through four ratings."""
    from windfarm_apc.base.rosco import DisconLibrary
    from windfarm_apc.base.rotor import RotorBank

    dt = 0.1
    schedule = [(0.0, 1.0, 0.9999), (8.0, 1.0, 0.55), (20.0, 0.7, 0.8), (30.0, 1.0, 0.25)]
    base = (rosco_data_dir() / "DISCON.IN").read_text()
    ours = DisconLibrary(set_discon_value(base, "PRC_R_Pitch", 0.9999), dt_s=dt)
    table = DisconLibrary(_open_loop_rating_discon(tmp_path, schedule, dt), dt_s=dt)
    rotor = RotorBank.in_equilibrium(1, 9.0, tip_speed_ratio=8.0, pitch_deg=0.0)
    differ, pitches = [], []
    out = rotor.outputs(9.0)
    try:
        for k in range(400):
            t = k * dt
            sample = {
                "generator_speed_rad_s": float(out.generator_speed_rad_s[0]),
                "rotor_speed_rad_s": float(out.generator_speed_rad_s[0]) / dtu10mw.GEARBOX_RATIO,
                "pitch_rad": math.radians(float(out.pitch_deg[0])),
                "generator_torque_n_m": float(out.generator_torque_n_m[0]),
                "wind_speed_m_s": 9.0,
            }
            _, r_torque, r_pitch = [row for row in schedule if row[0] <= t + 1e-9][-1]
            ours.set_rating(r_torque=r_torque, r_pitch=r_pitch)
            a = ours.call(0 if k == 0 else 1, t, **sample)
            b = table.call(0 if k == 0 else 1, t, **sample)
            assert a.fail >= 0 and b.fail >= 0, (a.message, b.message)
            assert ours.rating_in_use() == table.rating_in_use() == (r_torque, r_pitch)
            if (a.pitch_rad, a.generator_torque_n_m) != (b.pitch_rad, b.generator_torque_n_m):
                differ.append(k)
            pitches.append(a.pitch_rad)
            out = rotor.step(9.0, math.degrees(a.pitch_rad), a.generator_torque_n_m, dt)
    finally:
        ours.close()
        table.close()
    assert differ == []
    # the ratings acted: the fine pitch rose for R = 0.55 and rose further for R = 0.25
    assert pitches[190] > pitches[70] + math.radians(3.0) and pitches[-1] > pitches[190]


def test_in_process_farm_runs_on_rosco(tmp_path, monkeypatch):
    """The study's farm with turbine_controller kind rosco, 60 s in process: every turbine's
    ROSCO steps, the farm follows its reference, no instance is left behind."""
    import tempfile

    from windfarm_apc.base.scenario import load_scenario
    from windfarm_apc.tools.simulator import run_in_process

    scenario = load_scenario("setpoint-steps")
    scenario = type(scenario).model_validate(
        {
            **scenario.model_dump(),
            "turbine_controller": {"kind": "rosco"},
            "duration_s": 60.0,
        }
    )
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # where the instances live
    result = run_in_process(scenario)
    assert not list(tmp_path.glob("rosco_*"))
    table = result.trace.to_pydict()
    farm = [
        (t, ref, err)
        for t, ref, err in zip(table["time_s"], table["reference_w"], table["error_w"])
        if ref is not None
    ]
    late = [abs(err) for t, _, err in farm if t >= 40.0]
    # 9 MW asked, ~9.8 MW available: ROSCO settles slower than the study's controller
    assert late and max(late) < 0.05 * 9.0e6 and sum(late) / len(late) < 0.02 * 9.0e6
    for turbine in ("T1", "T2", "T3"):
        assert result.summary["turbines"][turbine]["mean_power_mw"] > 1.0


def test_agent_runs_rosco_and_shuts_it_down():
    """The turbine agent's core with turbine_controller kind rosco: it steps ROSCO on its
    readings once a tick (its turbine applies the commands), and ``close`` makes ROSCO's final
    call and removes its directory."""
    from windfarm_apc.base.rosco import RoscoController
    from windfarm_apc.base.scenario import load_scenario
    from windfarm_apc_services.plant.factories import build_plant, sensor_reading
    from windfarm_apc_services.turbine_agent.node import TurbineAgent

    scenario = load_scenario("paper-case3-ti5").with_overrides(
        duration_s=30.0, turbine_controller="rosco"
    )
    plant = build_plant(scenario)
    sensors = plant.sensors()
    agent = TurbineAgent(scenario, scenario.farm_id, "T1")
    dt = scenario.plant.dt_s
    try:
        for tick in range(200):
            reading = sensor_reading(scenario.farm_id, tick, tick * dt, "T1", sensors, 0, True)
            agent.status(reading, 3.0e6)
            command = agent.step(reading, 3.0e6)
            pitch = sensors.pitch_deg.astype(float).copy()
            torque = sensors.generator_torque_n_m.astype(float).copy()
            pitch[0], torque[0] = command.pitch_deg, command.generator_torque_n_m
            sensors = plant.step(pitch, torque)
        assert isinstance(agent.controller, RoscoController)
        assert float(sensors.generator_power_w[0]) == pytest.approx(3.0e6, rel=0.05)
        work_dir = agent.controller.library.work_dir
    finally:
        agent.close()
    assert agent.controller is None and not work_dir.exists()


def test_bench_estimation_reads_roscos_own_wind_estimate(tmp_path):
    """bench estimation's ROSCO turbines: ROSCO's WE_Vw from its debug output, one value a
    step, near the plant's true rotor wind once both estimators have settled."""
    from windfarm_apc.tools.bench.estimation import rosco_case_metrics, run_case

    series = run_case(9.0, 0.05, 0.6, 30.0, turbine_controller="rosco", rosco_dir=tmp_path)
    assert series["wind_rosco"].shape == series["wind"].shape == (300, 3)
    assert list(tmp_path.glob("T*/rosco.RO.dbg"))
    for row in rosco_case_metrics(series):
        assert 0.0 < row["rosco_wind_rms_m_s"] < 0.5 and row["wind_rms_m_s"] < 0.1
