"""`windfarm-apc bench control`: the quick run's outputs, the plant PI's anti-windup, the hycon
adapter against hycon's own code, and the damage-equivalent load."""

from __future__ import annotations

import json
import math

import pytest

from windfarm_apc.tools.bench.control import (
    LAWS,
    WORSE_HIGH,
    damage_equivalent_load,
    rate_limited_settling_s,
    settle_time,
)
from windfarm_apc.tools.cli import main
from windfarm_apc_services.farm_controller.laws import FarmTick
from windfarm_apc_services.farm_controller.laws.plant_pi import PlantPIController, PlantPIParams

MW = 1e6


def test_quick_run_writes_the_three_files(tmp_path):
    out = tmp_path / "bench"
    scenarios = "setpoint-steps,startup,pjm-rega"
    assert (
        main(
            [
                "bench",
                "control",
                "--quick",
                "--seeds",
                "1",
                "--scenarios",
                scenarios,
                "--out",
                str(out),
            ]
        )
        == 0
    )
    report = json.loads((out / "control.json").read_text())
    assert {
        "command",
        "laws",
        "seeds",
        "turbulence_intensity",
        "results",
        "definitions",
        "hycon",
        "peer_wins",
    } <= report.keys()
    assert report["seeds"] == [1] and report["quick"] is True
    assert report["command"].startswith("windfarm-apc bench control")
    assert "version" in report["hycon"], report["hycon"]
    assert set(report["results"]) == set(scenarios.split(","))
    for key, by_law in report["results"].items():
        assert list(by_law) == list(LAWS)
        for law, result in by_law.items():
            assert "error" not in result, (key, law, result)
            assert set(result["median"]) == set(WORSE_HIGH)
            seed = result["per_seed"]["1"]
            assert set(seed["del_thrust_kn"]) == {"T1", "T2", "T3"}
            assert all(v > 0 for v in seed["del_thrust_kn"].values())
            assert set(seed["del_torque_knm"]) == {"T1", "T2", "T3"}
            assert all(v > 0 for v in seed["del_torque_knm"].values())
            assert seed["del_torque_max_knm"] == max(seed["del_torque_knm"].values())
    steps = report["results"]["setpoint-steps"]["closed_loop_aw"]["per_seed"]["1"]
    assert steps["n_steps"] == 2 and steps["settling_median_s"] is not None
    # the quick sequence is 9 -> 6 -> 8 MW: one down-step, judged against the rate limits
    down = [step for step in steps["steps"] if step["down"]]
    assert len(down) == 1 and down[0]["rate_limited_s"] > 1.0
    assert steps["down_step_beyond_rate_worst_s"] == pytest.approx(
        down[0]["settling_s"] - down[0]["rate_limited_s"]
    )
    assert (
        report["results"]["startup"]["closed_loop_aw"]["median"]["startup_settling_s"] is not None
    )
    assert 0.0 < report["results"]["pjm-rega"]["closed_loop_aw"]["median"]["pjm_composite"] <= 1.0
    md = (out / "control.md").read_text()
    for key in scenarios.split(","):
        assert f"## {key}" in md
    for law in LAWS:
        assert f"| {law} |" in md
    png = (out / "control_steps.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000


def _saturated_farm_run(freeze: bool) -> PlantPIController:
    """A farm stuck at 6 MW (it cannot make more) asked for 9 MW for 60 s."""
    pi = PlantPIController(
        PlantPIParams(
            n_turbines=3,
            dt_s=0.1,
            freeze_at_limits=freeze,
            ramp_up_w_s=math.inf,
            ramp_down_w_s=math.inf,
            rated_power_w=5e6,
        )
    )  # installed 15 MW
    for _ in range(600):
        out = pi.step(FarmTick.of(9e6, [2e6, 2e6, 2e6], [True] * 3, 0.1))
    assert out.p_dem_w == (5e6, 5e6, 5e6)  # the output sits at its limit
    return pi


def test_plant_pi_integrator_freezes_at_its_limits():
    frozen = _saturated_farm_run(freeze=True)
    windup = _saturated_farm_run(freeze=False)
    # without the freeze the integrator runs away (3 MW error x 0.3/s x 60 s = 54 MW)
    assert windup.integrator_w > 40e6
    # with it, I stops where the output reached the 15 MW limit: 15 - 9 (feed-forward) - 0.2 x 3
    assert frozen.integrator_w <= 15e6 - 9e6 - 0.2 * 3e6 + 0.3 * 3e6 * 0.1 + 1.0
    # so once the farm can follow again the output leaves the limit at once (no unwinding)
    out = frozen.step(FarmTick.of(9e6, [3e6, 3e6, 3e6], [False] * 3, 0.1))
    assert sum(out.p_dem_w) < 15e6 - 1e3
    out = windup.step(FarmTick.of(9e6, [3e6, 3e6, 3e6], [False] * 3, 0.1))
    assert sum(out.p_dem_w) == pytest.approx(15e6)  # still pinned by the wound-up integrator


def test_plant_pi_holds_at_the_lower_limit_and_ramps_the_reference():
    pi = PlantPIController(
        PlantPIParams(n_turbines=2, dt_s=0.1, ramp_up_w_s=1e6, ramp_down_w_s=1e6)
    )
    first = pi.step(FarmTick.of(8e6, [2e6, 2e6], [False, False], 0.1))
    assert pi.ramped_reference_w == pytest.approx(4e6 + 1e5)  # from the measured 4 MW, +1 MW/s
    assert first.integrator_mode == "integrating"
    for _ in range(50):
        out = pi.step(FarmTick.of(0.0, [5e6, 5e6], [False, False], 0.1))
    assert out.p_dem_w == (0.0, 0.0) and out.integrator_mode == "held"
    held = pi.integrator_w
    for _ in range(100):  # 10 s more at the lower limit: the integrator does not move
        pi.step(FarmTick.of(0.0, [5e6, 5e6], [False, False], 0.1))
    assert pi.integrator_w == held


def test_hycon_adapter_returns_hycons_own_setpoints():
    pytest.importorskip("hycon")
    from hycon.controllers.wind_farm_power_tracking_controller import (
        WindFarmPowerTrackingController,
    )

    from windfarm_apc_services.farm_controller.laws.hycon import (
        CNAME,
        HyconPowerTracking,
        make_interface,
        measurements_dict,
    )

    adapter = HyconPowerTracking(3, 0.1, proportional_gain=0.7, ramp_rate_limit_kw_s=300.0)
    direct = WindFarmPowerTrackingController(
        make_interface(3, 0.1),
        CNAME,
        controller_parameters={"proportional_gain": 0.7, "ramp_rate_limit": 300.0},
    )
    ticks = [
        (9e6, [3.1e6, 2.4e6, 2.9e6]),
        (6e6, [3.0e6, 2.5e6, 3.0e6]),
        (6e6, [2.9e6, 2.5e6, 2.8e6]),
        (7.5e6, [2.2e6, 2.0e6, 2.1e6]),
    ]
    for reference_w, powers in ticks:
        out = adapter.step(FarmTick.of(reference_w, powers, [False] * 3, 0.1))
        expected_kw = direct.compute_controls(
            {
                CNAME: {
                    "turbine_powers": [p / 1e3 for p in powers],
                    "power_reference": reference_w / 1e3,
                }
            }
        )[CNAME]["power_setpoint"]
        assert out.p_dem_w == pytest.approx([x * 1e3 for x in expected_kw], rel=1e-12)
        assert adapter.last_hycon_setpoints_kw == pytest.approx(expected_kw, rel=1e-12)
    assert measurements_dict(9e6, [1e6])[CNAME] == {"turbine_powers": [1e3], "power_reference": 9e3}
    # hycon's law by hand on the first tick: P_i + (K / N) e, in kW
    first = HyconPowerTracking(3, 0.1, proportional_gain=0.7)
    out = first.step(FarmTick.of(9e6, [3.1e6, 2.4e6, 2.9e6], [False] * 3, 0.1))
    e_kw = 9000.0 - 8400.0
    assert out.p_dem_w == pytest.approx(
        [(p + 0.7 / 3 * e_kw) * 1e3 for p in (3100.0, 2400.0, 2900.0)]
    )


def test_damage_equivalent_load_by_hand():
    pytest.importorskip("rainflow")
    # 0 -> 3 -> 1 -> 3 -> 0: one full cycle of range 2 (3 -> 1 -> 3) and two half cycles of
    # range 3 (0 -> 3, 3 -> 0): sum n S^4 = 1 x 2^4 + 1 x 3^4 = 97; N_eq = 97 s x 1 Hz -> DEL 1
    assert damage_equivalent_load([0.0, 3.0, 1.0, 3.0, 0.0], 97.0) == pytest.approx(1.0)
    # 0 -> 2 -> 0 -> 2 -> 0: two cycles of range 2: (2 x 16 / 2)^(1/4) = 2 over 2 s
    assert damage_equivalent_load([0.0, 2.0, 0.0, 2.0, 0.0], 2.0) == pytest.approx(2.0)
    # m = 1: the summed ranges per equivalent cycle, (1 x 2 + 1 x 3) / 5
    assert damage_equivalent_load([0.0, 3.0, 1.0, 3.0, 0.0], 5.0, m=1.0) == pytest.approx(1.0)
    with pytest.raises(ValueError):
        damage_equivalent_load([0.0, 1.0], 0.0)


def test_the_torque_del_counts_the_generator_torque_with_exponent_10():
    """The shaft's DEL: the same rainflow on the generator torque, Woehler exponent 10, so one
    large cycle outweighs many small ones far more than in the thrust's (m = 4)."""
    pytest.importorskip("rainflow")
    from windfarm_apc.tools.bench.control import WOEHLER_M_TORQUE

    assert WOEHLER_M_TORQUE == 10.0
    # one cycle of range 2 and two half cycles of range 3: (2^10 + 3^10) / N_eq
    n_eq = 2.0**10 + 3.0**10
    series = [0.0, 3.0, 1.0, 3.0, 0.0]
    assert damage_equivalent_load(series, n_eq, m=WOEHLER_M_TORQUE) == pytest.approx(1.0)


def test_settle_time():
    import numpy as np

    t = np.arange(0.0, 60.0, 0.1)
    err = np.where(t < 12.0, 1e6, 0.0)
    err[(t > 14.0) & (t < 14.5)] = 0.5e6  # a brief excursion restarts the 10 s hold
    assert settle_time(t, err, 10.0, 60.0) == pytest.approx(4.5, abs=0.11)
    assert settle_time(t, err, 10.0, 20.0) is None  # not 10 s in band before the next step


def test_the_rate_limits_allow_a_down_step_faster_than_an_up_step():
    # 9 -> 6 MW, three turbines: (3 - 0.3) MW at 3 x 650 kW/s
    assert rate_limited_settling_s(9e6, 6e6, 3) == pytest.approx(2.7e6 / 1.95e6)
    # 4 -> 7.5 MW: (3.5 - 0.3) MW at 3 x 140 kW/s
    assert rate_limited_settling_s(4e6, 7.5e6, 3) == pytest.approx(3.2e6 / 0.42e6)
    assert rate_limited_settling_s(6e6, 6.2e6, 3) == 0.0  # already in the band


def test_a_law_at_available_runs_on_available_power_shares(capsys, tmp_path):
    from windfarm_apc.tools.bench.control import bench_scenario, make_controller, split_law

    assert split_law("closed_loop_aw@available") == ("closed_loop_aw", "available")
    assert split_law("hycon") == ("hycon", None)
    scenario = bench_scenario("setpoint-steps", 1, 0.05, quick=True)
    assert make_controller("closed_loop_aw@available", scenario).params.alpha_mode == "available"
    assert make_controller("closed_loop_aw", scenario).params.alpha_mode == "fixed"
    # a mode that is none: an error naming it, before any run
    code = main(
        [
            "bench",
            "control",
            "--quick",
            "--laws",
            "closed_loop_aw@sometimes",
            "--out",
            str(tmp_path),
        ]
    )
    assert code == 2
    assert "'closed_loop_aw@sometimes'" in capsys.readouterr().err
    assert not (tmp_path / "control.json").exists()
