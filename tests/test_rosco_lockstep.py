"""NREL ROSCO through the real services: agents running ROSCO in lockstep over Zenoh give the
in-process run's trace value for value (windfarm_apc/base/rosco.py, docs/rosco.md)."""

from __future__ import annotations

import pytest

pytest.importorskip("rosco", reason="the rosco extra is not installed")

from conftest import assert_same_trace  # noqa: E402

from windfarm_apc.base.scenario import load_scenario  # noqa: E402
from windfarm_apc.tools.networked import run_networked  # noqa: E402
from windfarm_apc.tools.simulator import run_in_process  # noqa: E402


def test_lockstep_through_zenoh_with_rosco_equals_in_process(no_leftover_children):
    """The agents' ROSCO through the real services, in lockstep, value for value the
    in-process run: the same library calls in the same order."""
    scenario = load_scenario("paper-case3-ti5").with_overrides(
        duration_s=15.0, seed=3, turbine_controller="rosco"
    )
    local = run_in_process(scenario)
    remote = run_networked(scenario)
    assert_same_trace(local, remote, scenario)
    for key in ("mean_power_mw", "rms_error_mw", "turbines"):
        assert remote.summary[key] == local.summary[key]
