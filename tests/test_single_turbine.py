"""Closed-loop single-turbine experiments: the greedy power curve and the demand-step test."""

from __future__ import annotations

import json

import numpy as np
import pytest

from windfarm_apc.base import dtu10mw
from windfarm_apc.base.rotor import RotorParams
from windfarm_apc.base.turbine_controller import ControllerParams
from windfarm_apc.tools import single_turbine
from windfarm_apc.tools.cli import main


def test_greedy_steady_state_at_9_m_s_is_the_studys_operating_point():
    point = single_turbine.greedy_steady_state(9.0)
    assert point["settled"]
    assert point["power_w"] == pytest.approx(5.24e6, rel=0.01)
    assert point["tip_speed_ratio"] == pytest.approx(8.0, abs=0.1)
    assert point["pitch_deg"] == pytest.approx(dtu10mw.FINE_PITCH_DEG, abs=0.01)
    assert point["ct"] == pytest.approx(0.777, abs=0.01)


def test_above_rated_the_pitch_holds_rated_power():
    point = single_turbine.greedy_steady_state(15.0)
    assert point["power_w"] == pytest.approx(10e6, rel=1e-3)
    assert point["pitch_deg"] > 5.0
    assert point["rotor_speed_rad_s"] == pytest.approx(0.9334, rel=2e-3)


def test_shipped_greedy_curve_matches_a_fresh_closed_loop_run():
    shipped = dtu10mw.greedy_power_curve()
    for u in (5.0, 9.0, 11.0, 14.0, 20.0):
        i = int(np.flatnonzero(shipped["wind_speed_m_s"] == u)[0])
        fresh = single_turbine.greedy_steady_state(u)
        assert fresh["power_w"] == pytest.approx(shipped["power_w"][i], rel=1e-4)
        assert fresh["ct"] == pytest.approx(shipped["ct"][i], rel=1e-3)


def test_power_curve_command_writes_json_and_png(tmp_path, monkeypatch):
    # the full 43-point sweep is what the command runs; keep the test short with 3 points
    real = single_turbine.greedy_power_curve
    monkeypatch.setattr(single_turbine, "greedy_power_curve", lambda: real([8.0, 9.0, 12.0]))
    assert main(["power-curve", "--out", str(tmp_path)]) == 0
    curve = json.loads((tmp_path / "power_curve.json").read_text())
    assert [p["wind_speed_m_s"] for p in curve] == [8.0, 9.0, 12.0]
    for key in ("power_w", "ct", "pitch_deg", "rotor_speed_rad_s", "tip_speed_ratio"):
        assert all(np.isfinite(p[key]) for p in curve)
    assert (tmp_path / "power_curve.png").stat().st_size > 10_000


def test_mode_ii_tracks_demand_as_a_one_sample_delay_between_steps():
    result = single_turbine.step_test("II", 0.0)
    t, dem, gen = result.time_s, result.p_dem_w, result.p_gen_w
    # settled inside the 100-200 s step (2.5 MW, within what 9 m/s allows)
    window = (t > 170) & (t < 199)
    assert np.max(np.abs(gen[1:][window[1:]] - dem[:-1][window[1:]])) < 5e3
    # the 6.5 MW step is beyond the available ~5.24 MW: saturated at the greedy power
    beyond = (t > 480) & (t < 499)
    assert result.saturated[beyond].all()
    assert np.mean(gen[beyond]) == pytest.approx(5.24e6, rel=0.01)
    assert not result.saturated[(t > 50) & (t < 99)].any()


def ramp(direction, mode, margin):
    params = ControllerParams(torque_mode=mode, speed_reference_margin=margin)
    return single_turbine.fastest_followed_ramp_kw_s(direction, params, RotorParams())


def test_ramp_rates_with_the_studys_literal_law_mode_i_faster_up_than_mode_ii():
    up_ii, up_i = ramp(+1, "II", 0.0), ramp(+1, "I", 0.0)
    assert 0 < up_ii < up_i
    # the torque rate limit, 15 kN m/s at about 36 rad/s, bounds the decrease near 540 kW/s
    assert -800 < ramp(-1, "I", 0.0) < -400


def test_speed_margin_gives_mode_ii_the_studys_ramp_rates():
    # the study measured +112 / -592 kW/s in mode II; without headroom ours follows far less
    up, down = ramp(+1, "II", 0.05), ramp(-1, "II", 0.05)
    assert up > 100 and down < -500
    assert up > 3 * ramp(+1, "II", 0.0)


def test_step_test_mode_i_ramps_up_at_the_studys_rate(tmp_path, monkeypatch):
    # the study's mode I (forced tracking, no latch) follows +545 kW/s; with the latch in mode I
    # it was +135 (docs/turbine.md, "Step test"). The rate from the command's JSON; the 700 s step sequence
    # shortened to its first 100 s, and the down-rate's bisection (the torque rate limit's, not
    # the latch's) skipped: the up-rate is what the latch changed.
    monkeypatch.setattr(single_turbine, "STEP_TEST_DURATION_S", 100.0)
    real = single_turbine.fastest_followed_ramp_kw_s

    def up_only(direction, *args, **kwargs):
        return real(direction, *args, **kwargs) if direction > 0 else -1.0

    monkeypatch.setattr(single_turbine, "fastest_followed_ramp_kw_s", up_only)
    assert main(["step-test", "--mode", "I", "--ti", "0", "--out", str(tmp_path)]) == 0
    summary = json.loads((tmp_path / "step_test.json").read_text())
    assert summary["rate_up_kw_s"] == pytest.approx(545.0, rel=0.15)
    assert summary["study_rate_up_kw_s"] == 545.0
    assert not summary["saturation_latch_in_mode_i"]


def test_step_test_command_rejects_a_ti_the_study_did_not_run(capsys):
    with pytest.raises(SystemExit):
        main(["step-test", "--mode", "II", "--ti", "0.1", "--out", "/tmp/unused"])
    assert "--ti must be 0 or 0.05" in capsys.readouterr().err
