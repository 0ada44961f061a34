"""The two test lanes, declared in one place: ``unit`` and ``system``.

- ``unit``: pure cores and files; no child process, no socket, no Zenoh session. While a unit
  test runs, starting a process, connecting or binding a socket, or opening a Zenoh session
  fails it, naming this file (``guard_unit_test``): the lane is checked, not only declared.
- ``system``: real processes, Zenoh routers and sessions, HTTP on a port, network namespaces,
  containers.

``slow`` (a unit test that takes more than a few seconds, e.g. minutes of farm time in the
in-process simulator) is the third marker: ``make test-fast`` runs ``unit and not slow``, ``make
test`` runs everything. Every test module is named below exactly once
(``tests/test_lanes.py`` checks it; until then a module named nowhere runs as ``system``), so a
new module is classified by whoever writes it.

A module in ``MIXED_MODULES`` holds both kinds: its tests are unit unless they ask (directly or
through another fixture) for a fixture of ``SYSTEM_FIXTURES`` or of the module's own
``MODULE_SYSTEM_FIXTURES``, carry ``@pytest.mark.system``, or are named in ``SYSTEM_TESTS``.
"""

from __future__ import annotations

import os
import socket
import subprocess

import pytest

UNIT = "unit"
SYSTEM = "system"
SLOW = "slow"

UNIT_MODULES = frozenset(
    {
        "test_agent_demand_core.py",
        "test_bench_estimation.py",
        "test_cli_help.py",
        "test_dependencies.py",
        "test_derate_scan.py",
        "test_docs_citations.py",
        "test_docs_figures.py",
        "test_estimation_cost.py",
        "test_farm_available_power.py",
        "test_farm_controller.py",
        "test_farm_law_aw.py",
        "test_farm_loop_report.py",
        "test_farm_laws.py",
        "test_farm_plant.py",
        "test_farm_shares.py",
        "test_floris_crosscheck.py",
        "test_grid_code.py",
        "test_grid_code_limits.py",
        "test_grid_code_properties.py",
        "test_grid_code_frequency_sources.py",
        "test_grid_code_release.py",
        "test_grid_time.py",
        "test_lanes.py",
        "test_pjm.py",
        "test_plant_lost_agents_core.py",
        "test_protocol.py",
        "test_quantities.py",
        "test_records.py",
        "test_report.py",
        "test_rosco.py",
        "test_rotor.py",
        "test_rotor_scalar.py",
        "test_score.py",
        "test_settings.py",
        "test_single_turbine.py",
        "test_table_interpolation.py",
        "test_tick_limits.py",
        "test_truth_isolation.py",
        "test_turbine_controller.py",
        "test_turbine_limits.py",
        "test_turbine_io.py",
        "test_wake.py",
        "test_wake_calibration.py",
        "test_wind.py",
        "test_wind_estimator.py",
        "test_wind_estimator_status.py",
    }
)

SYSTEM_MODULES = frozenset(
    {
        "test_access.py",
        "test_agent_imports.py",
        "test_api_fuzz.py",
        "test_api_hardening.py",
        "test_bus.py",
        "test_rosco_lockstep.py",
        "test_rosco_realtime.py",
        "test_certs.py",
        "test_compose_files.py",
        "test_compose_system.py",
        "test_congestion.py",
        "test_deploy.py",
        "test_hostile_input.py",
        "test_launcher.py",
        "test_multisite.py",
        "test_networked.py",
        "test_partition.py",
        "test_results_check.py",
        "test_services.py",
        "test_stall_probe.py",
        "test_terminal.py",
        "test_tso_api.py",
        "test_tso_link_supervision.py",
        "test_tso_system.py",
        "test_viewer_screenshot.py",
        "test_writing_a_farm_law.py",
        "test_trust_system.py",
    }
)

MIXED_MODULES = frozenset(
    {
        "test_bench_control.py",
        "test_bench_scale.py",
        "test_faults.py",
        "test_layouts.py",
        "test_paper.py",
        "test_recording.py",
        "test_scripted_faults.py",
        "test_staggered_start.py",
        "test_state_restore.py",
        "test_telemetry.py",
        "test_trust.py",
    }
)

# the fixtures that start processes or open sessions (tests/conftest.py and the modules' own)
SYSTEM_FIXTURES = frozenset(
    {
        "processes",
        "make_farm",
        "zenoh_router",
        "router_endpoint",
        "start_router",
        "client_config",
        "no_leftover_children",
    }
)

# a mixed module's own fixtures that start the farm's processes
MODULE_SYSTEM_FIXTURES: dict[str, frozenset[str]] = {
    "test_faults.py": frozenset({"farm"}),
}

# tests of a mixed module that start a process or a session themselves (no fixture says so)
SYSTEM_TESTS: dict[str, frozenset[str]] = {
    "test_bench_control.py": frozenset({"test_quick_run_writes_the_three_files"}),
    "test_paper.py": frozenset({"test_paper_command_writes_table_and_figures"}),
    "test_recording.py": frozenset(
        {
            "test_simulate_killed_mid_way_keeps_every_tick_up_to_its_last_flush",
            "test_networked_simulate_killed_mid_way_keeps_its_ticks",
        }
    ),
}

# unit tests that take 2 s of CPU or more (all their parameters together, measured one by
# one with a timing plugin on this machine): not in ``make test-fast``
SLOW_TESTS: dict[str, frozenset[str]] = {
    "test_rosco.py": frozenset({"test_in_process_farm_runs_on_rosco"}),
    "test_bench_estimation.py": frozenset(
        {
            "test_bench_estimation_writes_its_report",
        }
    ),
    "test_derate_scan.py": frozenset(
        {
            "test_derate_scan_command_writes_json_and_table",
            "test_steady_scan_at_the_reviews_points",
        }
    ),
    "test_estimation_cost.py": frozenset(
        {
            "test_oracle_and_estimated_runs_both_run_and_differ_slightly",
        }
    ),
    "test_farm_available_power.py": frozenset(
        {
            "test_greedy_farm_from_a_floris_derated_farm_matches_floris_greedy",
            "test_mean_flow_plant_derated_t1",
            "test_turbulent_study_plant_derated_t1",
        }
    ),
    "test_farm_law_aw.py": frozenset(
        {
            "test_integrator_bounded_and_demands_within_what_the_law_allows",
            "test_once_reachable_the_farm_never_exceeds_the_reference_by_more_than_a_ramp_tick",
        }
    ),
    "test_farm_plant.py": frozenset(
        {
            "test_settled_greedy_operation_matches_the_steady_solver",
        }
    ),
    "test_farm_shares.py": frozenset(
        {
            "test_a_change_in_the_available_power_moves_the_demands_gradually",
            "test_near_its_limit_the_farm_tracks_with_available_shares_not_with_fixed_ones",
        }
    ),
    "test_grid_code_limits.py": frozenset(
        {
            "test_the_reference_never_exceeds_the_lowest_limit_in_force",
        }
    ),
    "test_grid_code_properties.py": frozenset(
        {
            "test_the_reference_keeps_the_operators_limit_and_gradients_through_restarts",
        }
    ),
    "test_grid_code_release.py": frozenset(
        {
            "test_no_release_lifts_the_reference_faster_than_the_release_rate",
        }
    ),
    "test_recording.py": frozenset(
        {
            "test_in_process_run_with_a_recorder_writes_the_trace_it_returns",
        }
    ),
    "test_rotor.py": frozenset(
        {
            "test_dt_0_1_agrees_with_a_much_finer_reference",
        }
    ),
    "test_rotor_scalar.py": frozenset(
        {
            "test_the_scalar_step_is_each_lane_of_the_bank_bit_for_bit",
        }
    ),
    "test_scripted_faults.py": frozenset(
        {
            "test_the_default_law_rejoins_a_lost_agent_without_a_swing",
        }
    ),
    "test_single_turbine.py": frozenset(
        {
            "test_mode_ii_tracks_demand_as_a_one_sample_delay_between_steps",
            "test_ramp_rates_with_the_studys_literal_law_mode_i_faster_up_than_mode_ii",
            "test_speed_margin_gives_mode_ii_the_studys_ramp_rates",
            "test_step_test_mode_i_ramps_up_at_the_studys_rate",
        }
    ),
    "test_trust.py": frozenset(
        {
            "test_no_single_turbines_statuses_keep_the_farm_above_its_limit",
            "test_one_lying_turbine_does_not_lift_the_farm_above_its_limit",
            "test_the_telemetry_refuses_statuses_far_ahead_of_the_plant",
        }
    ),
    "test_wake_calibration.py": frozenset(
        {
            "test_calibrate_wakes_command_writes_json_with_residuals",
        }
    ),
    "test_wind_estimator.py": frozenset(
        {
            "test_tracks_turbulent_wind_greedy_and_derated",
        }
    ),
}

# a module's own fixtures that cost more than a few seconds (a whole farm run, computed once
# for the module): every test that asks for one is slow
SLOW_FIXTURES: dict[str, frozenset[str]] = {
    "test_paper.py": frozenset({"at_10_mw", "at_9_mw", "at_headroom"}),
}


def declared_modules() -> dict[str, str]:
    """Every declared module -> its lane (``unit``, ``system`` or ``mixed``)."""
    lanes: dict[str, str] = {}
    for lane, modules in ((UNIT, UNIT_MODULES), (SYSTEM, SYSTEM_MODULES), ("mixed", MIXED_MODULES)):
        for module in modules:
            if module in lanes:
                raise ValueError(f"tests/lanes.py: {module} is in two lanes")
            lanes[module] = lane
    return lanes


def lane_of(module: str, test_name: str, fixtures, marked_system) -> str:
    """The lane of one test: ``test_name`` without its parameters (``test_x``, not
    ``test_x[a]``); ``module`` the file's name."""
    declared = declared_modules().get(module)
    if declared is None:
        raise ValueError(
            f"{module} is in no test lane: add it to UNIT_MODULES, SYSTEM_MODULES or "
            "MIXED_MODULES in tests/lanes.py"
        )
    if declared != "mixed":
        return declared
    system_fixtures = SYSTEM_FIXTURES | MODULE_SYSTEM_FIXTURES.get(module, frozenset())
    if marked_system or system_fixtures & set(fixtures):
        return SYSTEM
    if test_name in SYSTEM_TESTS.get(module, ()):
        return SYSTEM
    return UNIT


def mark(items) -> None:
    """Give every collected test its lane's marker (and ``slow`` where declared)."""
    for item in items:
        module = item.path.name
        if not module.startswith("test_"):
            continue
        name = getattr(item, "originalname", None) or item.name.split("[")[0]
        if module not in declared_modules():  # tests/test_lanes.py fails, naming it
            lane = SYSTEM
        else:
            lane = lane_of(module, name, item.fixturenames, item.get_closest_marker(SYSTEM))
        item.add_marker(lane)
        if name in SLOW_TESTS.get(module, ()) or SLOW_FIXTURES.get(module, frozenset()) & set(
            item.fixturenames
        ):
            item.add_marker(SLOW)


def _refuse(what: str, nodeid: str):
    def refused(*_args, **_kwargs):
        raise AssertionError(
            f"{nodeid} is in the unit lane but {what}: move it to the system lane (tests/lanes.py)"
        )

    return refused


def guard_unit_test(item, monkeypatch: pytest.MonkeyPatch) -> None:
    """While a unit test runs: no child process (started or forked), no socket connected or
    bound, no Zenoh session (each raises, naming the test)."""
    nodeid = item.nodeid
    monkeypatch.setattr(subprocess.Popen, "__init__", _refuse("starts a process", nodeid))
    monkeypatch.setattr(os, "fork", _refuse("forks a process", nodeid))  # multiprocessing too
    for method in ("connect", "connect_ex", "bind"):
        monkeypatch.setattr(socket.socket, method, _refuse(f"calls socket.{method}", nodeid))
    import zenoh

    monkeypatch.setattr(zenoh, "open", _refuse("opens a Zenoh session", nodeid))
