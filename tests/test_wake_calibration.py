"""The ``study`` wake preset against more of Table 3 (``windfarm-apc calibrate-wakes``): the
third knob (the added turbulence's exponent on the induction), its bounds, the targets, the
residuals and the rotor difference (docs/physics.md, "Wake presets")."""

from __future__ import annotations

import json
import math
from dataclasses import fields, replace

import numpy as np
import pytest

from windfarm_apc.base import wake as wk
from windfarm_apc.base.dtu10mw import ROTOR_DIAMETER_M
from windfarm_apc.tools.cli import main
from windfarm_apc.tools.wake_calibration import (
    STUDY_WAKE_KNOBS,
    fit_study_wake_table3,
    rotor_difference,
    study_row_layout,
    study_wake_table3,
    study_wake_targets,
)
from windfarm_apc_services.plant.farm import FarmPlant, steady_state_farm

D = ROTOR_DIAMETER_M
#: T1's settled (power, Ct) at the thrust ratios of cases 1-3 (what the command finds with the
#: controller, Ct within 1e-4): fixed here so the fit's tests run without the controller.
T1_POINTS = {1: (4.507e6, 0.5645), 2: (5.054e6, 0.6860), 3: (4.372e6, 0.5406)}


# --- the third knob: the exponent on the induction, defaults unchanged, bounds enforced ---
def test_knob_defaults_are_the_previous_model():
    # the knob is WakeParams.ti_ai; both presets keep FLORIS's 0.8 and the floris preset is
    # WakeParams()'s defaults, field by field (its FLORIS cross-check: test_floris_crosscheck)
    assert wk.FLORIS_WAKE == wk.WakeParams()
    assert wk.wake_params("floris").ti_ai == wk.wake_params("study").ti_ai == 0.8
    for f in fields(wk.WakeParams):
        if f.name not in ("alpha", "ka"):
            assert getattr(wk.wake_params("study"), f.name) == f.default, f.name
    # the added turbulence is the formula with a^0.8, in the steady solve and the plant
    x, y = study_row_layout()
    steady = steady_state_farm(x, y, 9.0, 0.05, "study")
    ct, ti, dx = steady.ct[0], 0.05, np.array([5.0, 10.0]) * D
    a = (1.0 - math.sqrt(1.0 - ct)) / 2.0
    expect = 0.5 * a**0.8 * ti**0.1 * (dx / D) ** -0.32
    np.testing.assert_allclose(wk.crespo_hernandez_ti(dx, ct, ti, D), expect, rtol=1e-12)
    np.testing.assert_allclose(steady.turbulence_intensity[1], math.hypot(expect[0], ti), 1e-12)
    plant = FarmPlant(x, y, wind_speed_m_s=9.0, turbulence_intensity=0.05, fluctuations=False)
    # T2's turbulence comes from T1's wake alone (T1's Ct the same); T3's from T2's, whose Ct
    # the plant takes from its rotor rather than the greedy curve (1e-4 apart)
    plant_ti = plant.rotor_turbulence_intensity
    np.testing.assert_allclose(plant_ti[:2], steady.turbulence_intensity[:2], rtol=1e-9)
    np.testing.assert_allclose(plant_ti, steady.turbulence_intensity, rtol=1e-3)


@pytest.mark.parametrize("value", [0.0, 0.5, 0.79, 0.84, 1.0])
def test_ti_ai_outside_the_published_range_is_refused(value):
    with pytest.raises(ValueError, match=r"ti_ai must be in \[0.8, 0.8325\].*Crespo"):
        replace(wk.FLORIS_WAKE, ti_ai=value)


def test_ti_ai_inside_the_published_range_is_accepted():
    assert replace(wk.FLORIS_WAKE, ti_ai=0.8325).ti_ai == 0.8325


def test_knob_bounds_hold_both_presets_and_have_reasons():
    names = [k.name for k in STUDY_WAKE_KNOBS]
    assert names == ["alpha", "ka", "ti_ai"]
    for knob in STUDY_WAKE_KNOBS:
        assert knob.lower < knob.upper and len(knob.reason) > 40
        for preset in ("floris", "study"):
            assert knob.lower <= getattr(wk.wake_params(preset), knob.name) <= knob.upper
    assert (STUDY_WAKE_KNOBS[2].lower, STUDY_WAKE_KNOBS[2].upper) == wk.TI_AI_RANGE
    # alpha's upper bound: the far wake of a greedy rotor at TI 5 % would start 2 D behind it
    top = replace(wk.FLORIS_WAKE, alpha=STUDY_WAKE_KNOBS[0].upper)
    assert wk.near_wake_length_m(0.777, 0.05, D, top) / D == pytest.approx(2.0, abs=2e-3)


# --- targets and residuals ---
def test_targets_are_table3s_thrust_ratios():
    targets = {name: value for name, value, _ in study_wake_targets()}
    assert targets["greedy_total_power_mw"] == 9.834
    assert targets["case4_t3_over_t2_thrust"] == pytest.approx(5.73 / 5.01)
    assert targets["case3_t2_thrust_vs_greedy"] == pytest.approx(6.83 / 5.01)  # U2 +16.8 %
    assert targets["case3_t3_thrust_vs_greedy"] == pytest.approx(5.99 / 5.73)  # U3 +2.2 %
    assert len(targets) == 8


def test_study_preset_residuals_reproduce_the_stated_numbers():
    result = study_wake_table3(wk.wake_params("study"), T1_POINTS)
    assert result["residuals"]["greedy_total_power_mw"] == pytest.approx(0.0, abs=1e-5)
    case3 = result["cases"][3]
    # T1's thrust -30 %: U2 about +9 % and U3 about -1.6 % on our plant (Table 3: +17, +2 %)
    assert case3["u2_change"] == pytest.approx(0.096, abs=0.003)
    assert case3["u3_change"] == pytest.approx(-0.016, abs=0.002)
    assert case3["gain_vs_greedy_mw"] < 0.0
    assert result["rms_residual"] == pytest.approx(0.079, abs=0.002)


def test_extended_fit_finds_no_room_in_the_third_knob_and_no_gain_from_derating():
    fit = fit_study_wake_table3(T1_POINTS)
    knobs = {k["name"]: k for k in fit["knobs"]}
    assert knobs["ti_ai"]["value"] == pytest.approx(0.8, abs=1e-6) and knobs["ti_ai"]["at_bound"]
    for k in fit["knobs"]:
        assert k["lower"] <= k["value"] <= k["upper"]
    preset = study_wake_table3(wk.wake_params("study"), T1_POINTS)
    assert fit["rms_residual"] < preset["rms_residual"]
    # ... but only by giving up some of the greedy total, and derating T1 still loses
    assert fit["residuals"]["greedy_total_power_mw"] < -0.02
    assert fit["cases"][3]["gain_vs_greedy_mw"] < 0.0
    assert set(fit["jacobian"]) == set(fit["residuals"])


def test_bad_inputs_are_named():
    with pytest.raises(ValueError, match="t1_points must give cases 1, 2, 3"):
        study_wake_table3(wk.wake_params("study"), {1: T1_POINTS[1]})
    with pytest.raises(ValueError, match="exclude: unknown targets"):
        fit_study_wake_table3(T1_POINTS, exclude=("case5_t2",))


def test_rotor_difference():
    r = rotor_difference(9.834e6)
    assert r["cp_max_ours"] == pytest.approx(0.4704, abs=5e-4)
    assert r["cp_scale"] == pytest.approx(0.495 / 0.4704, rel=2e-3)
    assert r["greedy_total_same_wakes_les_cp_mw"] == pytest.approx(10.35, abs=0.01)
    assert r["rotor_consistent_target_mw"] == pytest.approx(9.345, abs=0.005)
    assert r["t1_ct_implied_by_les_thrust"] > 0.9 > r["t1_ct_ours"]
    assert r["les_t1_cp_if_one_rotor"] > 0.495  # the LES's thrusts and powers do not close


# --- the command ---
def test_calibrate_wakes_command_writes_json_with_residuals(tmp_path):
    assert main(["calibrate-wakes", "--out", str(tmp_path), "--workers", "1"]) == 0
    result = json.loads((tmp_path / "wake_calibration.json").read_text())
    names = [t["name"] for t in result["targets"]]
    assert [k["name"] for k in result["knobs"]] == ["alpha", "ka", "ti_ai"]
    assert all("lower" in k and "upper" in k and k["reason"] for k in result["knobs"])
    for label in ("study_preset", "floris_preset", "fit", "fit_rotor_consistent_total"):
        evaluation = result["evaluations"][label]
        assert list(evaluation["residuals"]) == names
        assert math.isfinite(evaluation["rms_residual"])
    for case, t1 in result["t1"].items():
        assert t1["ct"] == pytest.approx(T1_POINTS[int(case)][1], abs=2e-4)
    assert result["rotor_difference"]["rotor_consistent_target_mw"] == pytest.approx(9.345, 5e-3)
    text = (tmp_path / "wake_calibration.md").read_text()
    assert "windfarm-apc calibrate-wakes" in text and "RMS residual" in text
