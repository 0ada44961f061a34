"""Unit tests of the farm controller core (the study's law: docs/physics.md, "Farm controller law")."""

from __future__ import annotations

import math

import numpy as np
import pytest

from windfarm_apc.base.dtu10mw import RATED_POWER_W
from windfarm_apc.base.quantities import MW
from windfarm_apc_services.farm_controller.core import FarmController, FarmControllerParams


def controller(n=3, dt_s=0.1, **kwargs) -> FarmController:
    kwargs.setdefault("law", "closed_loop")  # the study's law unless a test names another
    return FarmController(FarmControllerParams(n_turbines=n, dt_s=dt_s, **kwargs))


# --- parameters -------------------------------------------------------------------------


def test_defaults_uniform_alpha_k_i_and_rated_power():
    p = FarmControllerParams(n_turbines=3, dt_s=0.1)
    assert p.alpha == pytest.approx((1 / 3, 1 / 3, 1 / 3))
    assert p.k_i_per_s == pytest.approx(1.0 / (3 * 0.1))
    assert p.rated_power_w == RATED_POWER_W == 10e6
    assert p.law == "closed_loop_aw"  # windfarm_apc.base.farm_laws.DEFAULT_LAW, as a scenario's
    custom = FarmControllerParams(n_turbines=2, dt_s=0.5, integrator_gain_per_s=0.25)
    assert custom.k_i_per_s == 0.25


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"alpha": (0.5, 0.5)}, "3 entries, got 2"),
        ({"alpha": (0.5, 0.6, -0.1)}, "non-negative"),
        ({"alpha": (0.5, float("nan"), 0.5)}, "finite"),
        ({"alpha": (0.5, 0.3, 0.3)}, "sums to 1.1"),
        ({"dt_s": 0.0}, "dt_s"),
        ({"dt_s": float("inf")}, "dt_s"),
        ({"n_turbines": 0}, "n_turbines must be >= 1"),
        ({"law": "pid"}, "closed_loop, closed_loop_aw, open_loop, greedy"),
        ({"integrator_gain_per_s": -1.0}, "integrator_gain_per_s"),
        ({"rated_power_w": 0.0}, "rated_power_w"),
    ],
)
def test_parameter_validation_names_the_problem(kwargs, message):
    args = {"n_turbines": 3, "dt_s": 0.1} | kwargs
    with pytest.raises(ValueError, match=message):
        FarmControllerParams(**args)


def test_alpha_sum_tolerance_is_1e_6():
    FarmControllerParams(n_turbines=2, dt_s=1.0, alpha=(0.5, 0.5 + 5e-7))
    with pytest.raises(ValueError, match="sums to"):
        FarmControllerParams(n_turbines=2, dt_s=1.0, alpha=(0.5, 0.5 + 5e-6))


# --- the three branches of the law, hand-computed -----------------------------------------


def test_no_turbine_saturated_resets_and_is_pure_feedforward():
    c = controller(alpha=(0.5, 0.3, 0.2))
    c.reset(integrator_w=1.5 * MW)
    out = c.step(10 * MW, [3 * MW, 3 * MW, 3 * MW], [False, False, False])
    assert out.integrator_w == 0.0 == c.integrator_w
    assert out.integrator_mode == "reset"
    assert out.error_w == pytest.approx(1 * MW)
    assert out.p_dem_w == pytest.approx((5 * MW, 3 * MW, 2 * MW))
    assert out.correction_w == (0.0, 0.0, 0.0)
    assert out.n_saturated == 0


def test_one_saturated_integrates_e_over_n_and_feeds_only_the_others():
    c = controller()  # N = 3, dt = 0.1 s, K_I = 1/(N dt)
    r = 9 * MW
    # e = 9 - (2 + 3 + 3) = 1 MW -> u = e/N = 1/3 MW
    out = c.step(r, [2 * MW, 3 * MW, 3 * MW], [True, False, False])
    assert out.integrator_mode == "integrating"
    assert out.error_w == pytest.approx(1 * MW)
    assert out.integrator_w == pytest.approx(MW / 3)
    assert out.correction_w == pytest.approx((0.0, MW / 3, MW / 3))
    assert out.p_dem_w == pytest.approx((3 * MW, 3 * MW + MW / 3, 3 * MW + MW / 3))
    # second tick, e = 0.5 MW -> u = 1/3 + 0.5/3 = 0.5 MW
    out = c.step(r, [2 * MW, 3.25 * MW, 3.25 * MW], [True, False, False])
    assert out.integrator_w == pytest.approx(0.5 * MW)
    assert out.p_dem_w == pytest.approx((3 * MW, 3.5 * MW, 3.5 * MW))


def test_all_saturated_holds_the_integrator():
    c = controller()
    c.reset(integrator_w=0.4 * MW)
    out = c.step(9 * MW, [2 * MW, 2 * MW, 2 * MW], [True, True, True])
    assert out.integrator_mode == "held"
    assert out.error_w == pytest.approx(3 * MW)
    assert out.integrator_w == pytest.approx(0.4 * MW)
    # saturated turbines get the feedforward only
    assert out.correction_w == (0.0, 0.0, 0.0)
    assert out.p_dem_w == pytest.approx((3 * MW, 3 * MW, 3 * MW))


def test_dt_override_integrates_longer_with_the_nominal_gain():
    c = controller(dt_s=0.1)
    out = c.step(9 * MW, [2 * MW, 3 * MW, 3 * MW], [True, False, False], dt_s=0.2)
    assert out.integrator_w == pytest.approx((1 / 0.3) * 1 * MW * 0.2)


def test_demands_are_clipped_to_zero_and_rated():
    c = controller(alpha=(0.8, 0.1, 0.1), rated_power_w=5 * MW)
    out = c.step(10 * MW, [4 * MW, 1 * MW, 1 * MW], [True, False, False])
    assert out.p_dem_w[0] == 5 * MW  # 8 MW feedforward clipped to rated
    c.reset(integrator_w=-3 * MW)  # farm over-producing: negative correction
    out = c.step(10 * MW, [5 * MW, 5 * MW, 5 * MW], [True, False, False])
    # u = -3 + (10 - 15)/3 MW = -4.667 MW; 1 MW - 4.667 MW < 0 -> 0
    assert out.integrator_w == pytest.approx(-3 * MW - 5 * MW / 3)
    assert out.p_dem_w == (5 * MW, 0.0, 0.0)


def test_open_loop_and_greedy_laws():
    ol = controller(alpha=(0.5, 0.3, 0.2), law="open_loop")
    out = ol.step(10 * MW, [1 * MW, 1 * MW, 1 * MW], [True, False, False])
    assert out.p_dem_w == pytest.approx((5 * MW, 3 * MW, 2 * MW))
    assert out.error_w == pytest.approx(7 * MW)
    assert out.integrator_w == 0.0 and out.integrator_mode == "off" and out.law == "open_loop"
    gr = controller(law="greedy", rated_power_w=8 * MW)
    out = gr.step(2 * MW, [1 * MW, 1 * MW, 1 * MW], [False, False, False])
    assert out.p_dem_w == (8 * MW, 8 * MW, 8 * MW)
    assert out.error_w == pytest.approx(-1 * MW)


def test_set_alpha_is_bumpless_and_validated():
    c = controller()
    c.step(9 * MW, [2 * MW, 3 * MW, 3 * MW], [True, False, False])
    u = c.integrator_w
    c.set_alpha((0.0, 0.5, 0.5))  # turbine 1 lost: redistribute
    assert c.integrator_w == u
    assert c.alpha == (0.0, 0.5, 0.5)
    with pytest.raises(ValueError, match="sums to 0.9"):
        c.set_alpha((0.0, 0.5, 0.4))
    assert c.alpha == (0.0, 0.5, 0.5)
    out = c.step(9 * MW, [0.0, 4.5 * MW, 4.5 * MW], [True, False, False])
    assert out.p_dem_w == pytest.approx((0.0, 4.5 * MW + u, 4.5 * MW + u))


@pytest.mark.parametrize(
    ("args", "message"),
    [
        ((10 * MW, [1.0, 1.0], [False] * 3), "p_gen_w must have n_turbines = 3"),
        ((10 * MW, [1.0] * 3, [False] * 2), "saturated must have n_turbines = 3"),
        ((10 * MW, [1.0, math.nan, 1.0], [False] * 3), "p_gen_w must be finite"),
        ((-1.0, [1.0] * 3, [False] * 3), "reference_w"),
        ((math.inf, [1.0] * 3, [False] * 3), "reference_w"),
        ((10 * MW, [1.0] * 3, [False, 2, False]), "saturated entries"),
    ],
)
def test_step_validates_inputs(args, message):
    with pytest.raises(ValueError, match=message):
        controller().step(*args)


def test_bad_dt_and_reset_values_raise():
    with pytest.raises(ValueError, match="dt_s"):
        controller().step(1.0, [0.0] * 3, [False] * 3, dt_s=-0.1)
    with pytest.raises(ValueError, match="integrator_w"):
        controller().reset(math.nan)


# --- closed loop against an ideal one-sample-delay plant ----------------------------------


def run_ideal_plant(law: str, caps_w, reference_w: float, n_steps: int, alpha=None):
    """Each turbine: P_gen[k+1] = min(P_dem[k], cap_i), saturated[k+1] = P_dem[k] > cap_i."""
    caps = np.asarray(caps_w, dtype=float)
    c = controller(n=len(caps), alpha=alpha, law=law)
    p_gen = np.zeros(len(caps))
    saturated = np.zeros(len(caps), dtype=bool)
    errors = []
    for _ in range(n_steps):
        out = c.step(reference_w, p_gen, saturated)
        errors.append(out.error_w)
        p_dem = np.asarray(out.p_dem_w)
        p_gen = np.minimum(p_dem, caps)
        saturated = p_dem > caps
    return np.asarray(errors), c


def test_closed_loop_removes_the_error_of_a_capped_turbine():
    caps = [2.0 * MW, 10 * MW, 10 * MW]  # turbine 1 can make 2 MW of its 3 MW share
    errors, c = run_ideal_plant("closed_loop", caps, 9 * MW, n_steps=12)
    deficit = 1.0 * MW
    # tick 0 sees zeros (start-up), tick 1 the plain 1 MW deficit
    assert errors[1] == pytest.approx(deficit)
    # then e[k+1] = d - 2 u[k] with u[k+1] = u[k]/3 + d/3: the error shrinks by 1/3 per tick
    assert errors[2] == pytest.approx(deficit / 3)
    assert errors[3] == pytest.approx(deficit / 9)
    expected = deficit / 3.0 ** np.arange(11)
    assert errors[1:] == pytest.approx(expected, rel=1e-9)
    assert abs(errors[7]) < 2e-3 * deficit  # ~0 within a few ticks
    assert c.integrator_w == pytest.approx(deficit / 2, rel=1e-4)  # the two others share it


def test_open_loop_keeps_a_constant_error():
    caps = [2.0 * MW, 10 * MW, 10 * MW]
    errors, _ = run_ideal_plant("open_loop", caps, 9 * MW, n_steps=12)
    assert errors[1:] == pytest.approx(np.full(11, 1.0 * MW))


def test_closed_loop_with_all_capped_holds_and_tracks_availability():
    caps = [2.0 * MW, 2.0 * MW, 2.0 * MW]
    errors, c = run_ideal_plant("closed_loop", caps, 9 * MW, n_steps=6)
    assert c.integrator_w == 0.0  # held from the start: never integrated
    assert errors[-1] == pytest.approx(3 * MW)


def test_a_live_set_line_says_what_changed_and_stays_short_at_a_hundred_turbines() -> None:
    # Before: each change logged every live turbine's id as a warning (at N = 100, 120 lines
    # of ~600 characters in two minutes of `up`).
    import logging

    from windfarm_apc_services.farm_controller.supervisor import _live_set_news

    ids = [f"T{i}" for i in range(1, 101)]
    everyone = (True,) * 100
    assert _live_set_news(ids, None, everyone, ()) == (
        logging.INFO,
        "live set: 100 of 100 turbines controlled",
    )
    one_lost = tuple(t != "T7" for t in ids)
    level, line = _live_set_news(ids, everyone, one_lost, ())
    assert level == logging.WARNING and line == "live set: 99 of 100 turbines controlled; lost T7"
    level, line = _live_set_news(ids, one_lost, everyone, {"T7"})
    assert level == logging.INFO and line.endswith("back T7; joining T7")
    half = tuple(i % 2 == 0 for i in range(100))
    level, line = _live_set_news(ids, everyone, half, ())
    assert level == logging.WARNING and "(+42 more)" in line and len(line) < 120
