"""NREL ROSCO's tests that start processes: agents running ROSCO in lockstep over Zenoh give the
in-process run's trace value for value, and ROSCO's toolbox (whose imports start processes)
rewrites the shipped DISCON.IN (windfarm_apc/base/rosco.py, docs/rosco.md)."""

from __future__ import annotations

import pytest

pytest.importorskip("rosco", reason="the rosco extra is not installed")

from conftest import assert_same_trace  # noqa: E402

from windfarm_apc.base.rosco import rosco_data_dir  # noqa: E402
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


def test_shipped_discon_is_what_rosco_tuning_writes(tmp_path):
    """scripts/tune_rosco_dtu10mw.py (ROSCO's toolbox) rewrites the shipped DISCON.IN and Cp
    surface exactly, but for the date in DISCON.IN's second line."""
    import importlib.util
    import shutil
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "scripts" / "tune_rosco_dtu10mw.py"
    spec = importlib.util.spec_from_file_location("tune_rosco_dtu10mw", script)
    tune = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tune)
    shutil.copy(rosco_data_dir() / "tuning.yaml", tmp_path / "tuning.yaml")
    tune.tune(tmp_path)
    fresh = (tmp_path / "DISCON.IN").read_text().splitlines()
    shipped = (rosco_data_dir() / "DISCON.IN").read_text().splitlines()
    assert fresh[:1] + fresh[2:] == shipped[:1] + shipped[2:]
    cp = "Cp_Ct_Cq.DTU10MW.txt"
    assert (tmp_path / cp).read_text() == (rosco_data_dir() / cp).read_text()
