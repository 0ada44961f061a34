"""The farm laws' one interface (services/farm_controller/laws/protocol.py) and the registry:
every built-in law satisfies it and reports only the modes it names; a law from outside is
found by ``module:Class``; a bad name, a class that is no law, a law that raises or returns
NaN is an error naming it; and in a running farm a law that fails is replaced by the fallback,
which keeps the reference (the operator's limit) and the turbines' limits as any law would."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.support import farm_law_plugins
from tests.test_farm_law_aw import DT, MW, RATED, IdealPlant, _status
from windfarm_apc.base import farm_laws
from windfarm_apc.base.scenario import FarmControllerSettings
from windfarm_apc_services.farm_controller.core import FarmController, FarmControllerParams
from windfarm_apc_services.farm_controller.laws import (
    INTEGRATOR_MODES,
    LAW_CLASSES,
    FarmLawError,
    check_law_class,
    law_class,
)
from windfarm_apc_services.farm_controller.supervisor import FarmSupervisor

HERE = "tests.support.farm_law_plugins"
IDS = ("T1", "T2", "T3")
ALPHA = (1 / 6, 1 / 3, 1 / 2)


def farm(law: str, on_law_error="raise", n: int = 3) -> FarmController:
    params = FarmControllerParams(
        n_turbines=n, dt_s=DT, alpha=ALPHA[:n] if n == 3 else None, law=law
    )
    return FarmController(params, on_law_error=on_law_error)


# --- one source of names, one registry -----------------------------------------------------


def test_the_registry_has_every_built_in_name_and_each_is_a_law() -> None:
    assert tuple(LAW_CLASSES) == farm_laws.BUILTIN_LAWS
    for name, cls in LAW_CLASSES.items():
        assert check_law_class(cls, name) is cls
        assert law_class(name) is cls
    assert set(farm_laws.BENCH_LAWS) <= set(farm_laws.BUILTIN_LAWS)
    # the scenario and the farm controller's settings default to the same law
    assert FarmControllerSettings().law == farm_laws.DEFAULT_LAW
    assert FarmControllerParams(n_turbines=3, dt_s=DT).law == farm_laws.DEFAULT_LAW


@pytest.mark.parametrize("name", [n for n in farm_laws.BUILTIN_LAWS if n != "hycon"] + ["hycon"])
def test_every_built_in_law_reports_only_the_modes_it_names(name: str) -> None:
    if name == "hycon":
        pytest.importorskip("hycon")
    controller = farm(name)
    plant = IdealPlant([4 * MW, 3 * MW, 2.5 * MW], [2 * MW, 2 * MW, 2 * MW])
    seen = set()
    for k in range(80):
        reference_w = 9 * MW if k < 40 else 4 * MW
        out = controller.step(
            reference_w,
            plant.power.tolist(),
            plant.saturated.tolist(),
            freeze_integrator=k == 20,
            available_w=plant.available.tolist(),
        )
        assert out.integrator_mode in INTEGRATOR_MODES
        assert all(0.0 <= d <= RATED for d in out.p_dem_w) and out.law == name
        seen.add(out.integrator_mode)
        plant.step(out.p_dem_w)
    assert seen


def test_closed_loop_aw_reports_frozen_on_an_incomplete_measurement_even_when_capped() -> None:
    controller = farm("closed_loop_aw")
    controller.step(9 * MW, [2 * MW] * 3, [False] * 3, available_w=[2 * MW] * 3)
    out = controller.step(
        9 * MW, [2 * MW] * 3, [False] * 3, freeze_integrator=True, available_w=[2 * MW] * 3
    )
    assert out.integrator_mode == "frozen"  # r + C = 9 MW > the 6 MW it can make: not "capped"
    out = controller.step(9 * MW, [2 * MW] * 3, [False] * 3, available_w=[2 * MW] * 3)
    assert out.integrator_mode == "capped"


# --- laws from outside, and what is wrong with them ------------------------------------------


def test_a_law_by_module_and_class_runs_in_the_farm_controller() -> None:
    controller = farm(f"{HERE}:HalfLaw")
    out = controller.step(6 * MW, [2 * MW] * 3, [False] * 3)
    assert out.p_dem_w == pytest.approx(tuple(a * 6 * MW for a in ALPHA))
    assert out.law == f"{HERE}:HalfLaw" and out.integrator_mode == "off"
    assert out.correction_w == pytest.approx((0.0, 0.0, 0.0))  # p_dem - alpha r


def test_a_law_reporting_a_mode_it_does_not_name_fails() -> None:
    with pytest.raises(FarmLawError, match=r"WrongModeLaw.*integrator_mode 'winding'.*integrating"):
        farm(f"{HERE}:WrongModeLaw").step(6 * MW, [2 * MW] * 3, [False] * 3)


def test_a_law_reporting_its_integrator_as_text_fails() -> None:
    with pytest.raises(FarmLawError, match=r"TextIntegratorLaw.*integrator_w '0.0'"):
        farm(f"{HERE}:TextIntegratorLaw").step(6 * MW, [2 * MW] * 3, [False] * 3)


@pytest.mark.parametrize(
    ("name", "message"),
    [
        ("no_such_law", r"unknown farm law 'no_such_law'; one of closed_loop, closed_loop_aw"),
        ("tests.no_such_module:Law", r"'tests.no_such_module:Law' could not be loaded"),
        (f"{HERE}:Missing", r"could not be loaded: AttributeError"),
        (f"{HERE}:BAD", r"is dict .* not a class"),
        (f"{HERE}:NoStepLaw", r"NoStepLaw.*has no step\(tick\) method"),
        (f"{HERE}:NeedsTwoArguments", r"must be built as NeedsTwoArguments\(params\)"),
    ],
)
def test_a_bad_name_or_a_class_that_is_no_law_is_an_error_naming_it(name, message) -> None:
    with pytest.raises(ValueError, match=message):
        farm(name)


def test_a_scenario_names_its_law_the_same_way() -> None:
    assert FarmControllerSettings(law=f"{HERE}:HalfLaw").law == f"{HERE}:HalfLaw"
    with pytest.raises(ValueError, match=r"unknown farm law 'closed-loop'.*module:Class"):
        FarmControllerSettings(law="closed-loop")


@pytest.mark.parametrize(
    ("name", "message"),
    [
        ("NaNLaw", r"farm law '.*NaNLaw' returned non-finite demands \[nan"),
        ("RaisingLaw", r"farm law '.*RaisingLaw' raised RuntimeError: my law's own bug"),
    ],
)
def test_in_process_a_law_that_raises_or_returns_nan_stops_with_its_name(name, message) -> None:
    with pytest.raises(FarmLawError, match=message):
        farm(f"{HERE}:{name}").step(6 * MW, [2 * MW] * 3, [False] * 3)


def test_in_a_running_farm_a_failing_law_falls_back_and_says_so(caplog) -> None:
    controller = farm(f"{HERE}:RaisingLaw", on_law_error="fallback")
    with caplog.at_level("ERROR", logger="farm_controller"):
        out = controller.step(6 * MW, [2 * MW] * 3, [False] * 3, available_w=[5 * MW] * 3)
    assert out.law == farm_laws.FALLBACK_LAW == controller.params.law
    assert "RaisingLaw" in controller.fallback_reason
    assert (
        "falls back to the law closed_loop_aw" in caplog.text and "my law's own bug" in caplog.text
    )
    # from that very tick, what a fresh closed_loop_aw asks for
    fresh = farm(farm_laws.FALLBACK_LAW).step(
        6 * MW, [2 * MW] * 3, [False] * 3, available_w=[5 * MW] * 3
    )
    assert out.p_dem_w == fresh.p_dem_w
    # once fallen back, the fallback is the law: the plug-in is not called again
    out = controller.step(6 * MW, [2 * MW] * 3, [False] * 3, available_w=[5 * MW] * 3)
    assert out.law == farm_laws.FALLBACK_LAW


# --- any law keeps the operator's limit (property) ---------------------------------------


def _supervisor(law: str) -> FarmSupervisor:
    controller = farm(law, on_law_error="fallback")
    return FarmSupervisor("f", IDS, DT, controller, np.full(400, 9 * MW))


@settings(deadline=None, max_examples=60)
@given(
    fail_at=st.integers(0, 30),
    how=st.sampled_from(["raise", "nan", "length", "mode", "not_a_step"]),
    start=st.tuples(*(st.floats(0.0, RATED) for _ in IDS)),
    # each turbine's power moves as a turbine's can (the farm controller refuses a status that
    # jumps faster: services/farm_controller/trust.py), up or down by up to 0.5 MW a tick
    steps=st.lists(
        st.tuples(*(st.floats(-0.5 * MW, 0.5 * MW) for _ in IDS)), min_size=4, max_size=39
    ),
    limit_w=st.floats(0.0, 30 * MW),
)
def test_a_bad_plugin_never_stops_the_farm_nor_lifts_the_operators_limit(
    fail_at, how, start, steps, limit_w
) -> None:
    """A plug-in that fails at any tick, in any way: the farm controller keeps stepping, every
    demand is a number in [0, rated], and the reference (the operator's limit in it) and each
    turbine's limit are those of the same farm under the fallback law from the start."""
    from windfarm_apc.base.protocol import SetpointCommand

    farm_law_plugins.BAD.update(fail_at=fail_at, how=how)
    bad, good = _supervisor(f"{HERE}:BadPlugin"), _supervisor(farm_laws.FALLBACK_LAW)
    limit = SetpointCommand(
        farm_id="f", tick=0, time_s=0.0, command_id="c1", function="absolute", power_w=limit_w
    )
    for supervisor in (bad, good):
        assert supervisor.tso.handle(limit)
    powers = [start]
    for step_w in steps:
        powers.append(tuple(min(max(p + dp, 0.0), RATED) for p, dp in zip(powers[-1], step_w)))
    demands = {t: 0.0 for t in IDS}
    for k, row in enumerate(powers):
        got = {t: _status(k, t, p, demands[t]) for t, p in zip(IDS, row)}
        step = bad.step(k, got, frozenset(IDS))
        twin = good.step(k, got, frozenset(IDS))
        assert step.state.reference_w == twin.state.reference_w
        assert step.limits_w == pytest.approx(twin.limits_w)
        assert all(np.isfinite(step.demands_w))
        assert all(0.0 <= d <= RATED for d in step.demands_w)
        demands = dict(zip(IDS, step.demands_w))
        if k >= fail_at:
            assert step.law.law == farm_laws.FALLBACK_LAW
            assert "BadPlugin" in bad.farm.fallback_reason
        else:
            assert step.law.law == f"{HERE}:BadPlugin"


def test_up_gives_the_services_the_law_it_is_told() -> None:
    from windfarm_apc.base.scenario import load_scenario
    from windfarm_apc.tools import launch_plan

    options = {"insecure": True, "viewer": "none", "telemetry": False, "log_format": "json"}
    setup = launch_plan.prepare_up(law=f"{HERE}:HalfLaw", **options)
    try:
        assert setup.scenario.farm_controller.law == f"{HERE}:HalfLaw"
        # every service reads the edited copy of the scenario
        assert load_scenario(setup.plan.scenario).farm_controller.law == f"{HERE}:HalfLaw"
    finally:
        setup.cleanup()
    with pytest.raises(ValueError, match=r"unknown farm law 'closed-loop-aw'"):
        launch_plan.prepare_up(law="closed-loop-aw", **options)
