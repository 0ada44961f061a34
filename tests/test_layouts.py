"""Farm layouts (windfarm_apc/base/layouts.py): CSV files and the named layouts (row, grid,
staggered) parse to the right positions, bad layouts are refused naming the problem, scenarios
take ``layout:``, the wind direction decides which turbines of a grid are waked (plant, steady
solver and the farm's available-power estimate), and ``simulate`` and ``up`` run a grid."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
import yaml

from windfarm_apc.base import dtu10mw, layouts
from windfarm_apc.base.farm_available_power import FarmAvailablePowerEstimator
from windfarm_apc.base.layouts import (
    grid_layout,
    layout_from_spec,
    parse_layout_csv,
    parse_layout_spec,
    read_layout_csv,
    row_layout,
)
from windfarm_apc.base.scenario import SCENARIO_DIR, available_scenarios, load_scenario
from windfarm_apc.base.zenoh_config import free_tcp_port
from windfarm_apc.tools import cli
from windfarm_apc.tools.launch_plan import layout_scenario, prepare_up, row_scenario

D = dtu10mw.ROTOR_DIAMETER_M  # 178.3 m
S7 = 1248.1  # 7 D, the grids' default spacing


# --- CSV files ---
def test_a_csv_layout_gives_its_ids_and_positions(tmp_path) -> None:
    path = tmp_path / "farm.csv"
    path.write_text("# a farm\nid,name,y_m,x_m\n\nWT01,north,1000,0\nWT02,south, -250.5 ,891.5\n")
    layout = read_layout_csv(path)
    assert layout.ids == ("WT01", "WT02")
    assert layout.x_m == (0.0, 891.5) and layout.y_m == (1000.0, -250.5)
    plain = parse_layout_csv("x_m,y_m\n0,0\n891.5,0\n1783,0\n")  # no id column: T1..TN
    assert plain.ids == ("T1", "T2", "T3")
    assert plain.x_m == (0.0, 891.5, 1783.0)
    assert plain.sites()[1] == {"id": "T2", "x_m": 891.5, "y_m": 0.0}


def test_layout_with_extra_columns_comments_and_blank_lines() -> None:
    x, y = parse_layout_csv("# farm\nid,y_m,x_m\n\nT1,0,0\nT2, 5.5 ,891.5\n").positions()
    np.testing.assert_array_equal(x, [0.0, 891.5])
    np.testing.assert_array_equal(y, [0.0, 5.5])


@pytest.mark.parametrize(
    "text, problem",
    [
        ("", "empty"),
        ("x_m,z_m\n0,0\n", "line 1: missing column 'y_m'"),
        ("x_m,y_m\n0,0\n1000,abc\n", "line 3: y_m 'abc' is not a number"),
        ("x_m,y_m\n0,0\nnan,5\n", "line 3: x_m 'nan' is not finite"),
        ("x_m,y_m\n0,0\n1000,5\ninf,0\n", "line 4: x_m 'inf' is not finite"),
        ("x_m,y_m\n0,0\n1000,5\n0,0\n", "line 4: .* duplicates the one on line 2"),
        ("x_m,y_m\n", "no turbines"),
        ("x_m,y_m\n0,0,7\n", "line 2: 3 fields"),
        (
            "id,x_m,y_m\nA,0,0\nB,1000,0\nC,1100,50\n",
            r"turbines B \(line 3\) and C \(line 4\) overlap: 111.8 m apart, closer than 1 "
            r"rotor diameter \(178.3 m\)",
        ),
        ("id,x_m,y_m\nA,0,0\nA,1000,0\n", r"turbines A \(line 2\) and A \(line 3\) share the id"),
        ("id,x_m,y_m\nA,0,0\nB/2,1000,0\n", "line 3: id 'B/2': letters, digits"),
    ],
)
def test_malformed_layout_names_file_line_and_problem(tmp_path, text, problem) -> None:
    layout = tmp_path / "bad.csv"
    layout.write_text(text)
    with pytest.raises(ValueError, match=f"bad.csv: {problem}"):
        read_layout_csv(layout)


def test_too_many_turbines_in_a_file_are_refused(tmp_path) -> None:
    path = tmp_path / "huge.csv"
    path.write_text(
        "x_m,y_m\n" + "".join(f"{1000 * (i % 30)},{1000 * (i // 30)}\n" for i in range(501))
    )
    with pytest.raises(ValueError, match="huge.csv: 501 turbines, more than the 500"):
        read_layout_csv(path)


def test_a_missing_file_is_named(tmp_path) -> None:
    with pytest.raises(ValueError, match="layout 'nowhere.csv': no such file"):
        parse_layout_spec("nowhere.csv", base_dir=tmp_path)
    with pytest.raises(ValueError, match="nowhere.csv: cannot read the layout"):
        read_layout_csv(tmp_path / "nowhere.csv")


# --- named layouts ---
def test_a_grid_counts_along_its_rows_west_to_east_then_north() -> None:
    grid = layout_from_spec("grid:2x3")
    assert grid.ids == ("T1", "T2", "T3", "T4", "T5", "T6")
    assert grid.x_m == (0.0, S7, 2 * S7, 0.0, S7, 2 * S7)
    assert grid.y_m == (0.0, 0.0, 0.0, S7, S7, S7)
    assert grid.x_m == (0.0, 1248.1, 2496.2, 0.0, 1248.1, 2496.2)  # rounded to the micrometre
    wide = layout_from_spec("grid:2x2", spacing_d=5.0)
    assert wide.x_m == (0.0, 891.5, 0.0, 891.5) and wide.y_m == (0.0, 0.0, 891.5, 891.5)
    assert grid_layout(1, 1).sites() == [{"id": "T1", "x_m": 0.0, "y_m": 0.0}]


def test_a_staggered_grid_shifts_every_second_row_by_half_a_spacing() -> None:
    staggered = layout_from_spec("staggered:3x2")
    assert staggered.x_m == (0.0, 1248.1, 624.05, 1872.15, 0.0, 1248.1)
    assert staggered.y_m == (0.0, 0.0, 1248.1, 1248.1, 2496.2, 2496.2)
    assert layout_from_spec("staggered:4x5").n_turbines == 20


def test_a_row_runs_downwind_along_the_inflow() -> None:
    east = layout_from_spec("row:3")  # from the west (270): along +x, 5 D apart
    assert east.x_m == (0.0, 891.5, 1783.0) and east.y_m == (0.0, 0.0, 0.0)
    south = layout_from_spec("row:2", wind_direction_deg=0.0, spacing_d=7.0)  # from the north
    assert south.x_m == (0.0, 0.0) and south.y_m == (0.0, -S7)
    moved = row_layout(2, origin_m=(100.0, 50.0))
    assert moved.x_m == (100.0, 991.5) and moved.y_m == (50.0, 50.0)


@pytest.mark.parametrize(
    "spec, problem",
    [
        ("grid:0x3", r"R \(rows\) must be >= 1, got 0"),
        ("grid:3x0", r"C \(columns\) must be >= 1, got 0"),
        ("grid:ax3", r"R \(rows\) 'a' is not a whole number"),
        ("grid:3x-1", r"C \(columns\) '-1' is not a whole number"),
        ("grid:3", "expected grid:RxC"),
        ("staggered:2x2x2", "expected staggered:RxC"),
        ("row:0", r"N \(turbines\) must be >= 1, got 0"),
        ("row:many", r"N \(turbines\) 'many' is not a whole number"),
        ("hex:3x3", "unknown kind 'hex'"),
        ("grid:30x30", "900 turbines, more than the 500 a farm may have here"),
        ("", "empty layout"),
    ],
)
def test_malformed_specs_are_refused_naming_the_problem(spec, problem) -> None:
    with pytest.raises(ValueError, match=problem):
        parse_layout_spec(spec)


def test_overlapping_turbines_of_a_named_layout_are_refused() -> None:
    with pytest.raises(ValueError, match=r"grid:2x2: turbines T1 and T2 overlap: 89.2 m apart"):
        layout_from_spec("grid:2x2", spacing_d=0.5)
    with pytest.raises(ValueError, match="spacing_d must be > 0"):
        layout_from_spec("row:2", spacing_d=0.0)
    with pytest.raises(ValueError, match="no turbines"):
        layouts.Layout(ids=(), x_m=(), y_m=())


def test_a_file_takes_no_spacing(tmp_path) -> None:
    path = tmp_path / "two.csv"
    path.write_text("x_m,y_m\n0,0\n1000,0\n")
    assert layout_from_spec(str(path)).n_turbines == 2
    with pytest.raises(ValueError, match="a spacing applies to a named layout"):
        layout_from_spec(str(path), spacing_d=7.0)


# --- scenarios ---
def _scenario_file(folder: Path, layout: dict | None, **extra) -> Path:
    data = {
        "name": "layout-test",
        "inflow": {"wind_speed_m_s": 9.0, "wind_direction_deg": 270.0},
        "reference": {"kind": "constant", "power_mw": 9.0},
        "duration_s": 10.0,
        **extra,
    }
    if layout is not None:
        data["layout"] = layout
    path = folder / "scenario.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_a_scenario_takes_a_named_layout_or_a_file_beside_it(tmp_path) -> None:
    grid = load_scenario(_scenario_file(tmp_path, {"spec": "grid:3x4", "spacing_d": 5}))
    assert grid.turbine_ids == [f"T{i}" for i in range(1, 13)]
    assert [t.x_m for t in grid.turbines[:4]] == [0.0, 891.5, 1783.0, 2674.5]
    assert [t.y_m for t in grid.turbines[::4]] == [0.0, 891.5, 1783.0]
    assert grid.alpha == pytest.approx((1 / 12,) * 12)

    (tmp_path / "site").mkdir()
    (tmp_path / "site" / "farm.csv").write_text("id,x_m,y_m\nA,0,0\nB,0,1000\n")
    from_file = load_scenario(_scenario_file(tmp_path, {"file": "site/farm.csv"}))
    assert from_file.turbine_ids == ["A", "B"]
    assert [(t.x_m, t.y_m) for t in from_file.turbines] == [(0.0, 0.0), (0.0, 1000.0)]

    # a row follows the inflow: from the south (180) it runs north
    row = load_scenario(
        _scenario_file(
            tmp_path,
            {"spec": "row:2"},
            inflow={"wind_speed_m_s": 9.0, "wind_direction_deg": 180.0},
        )
    )
    assert [(t.x_m, t.y_m) for t in row.turbines] == [(0.0, 0.0), (0.0, 891.5)]
    # what the services get (a dump written back) loads the same, as a turbines list
    again = load_scenario(_write(tmp_path / "again.yaml", grid.model_dump(mode="json")))
    assert again == grid


def _write(path: Path, data: dict) -> Path:
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.mark.parametrize(
    "layout, extra, problem",
    [
        (
            {"spec": "grid:2x2"},
            {"turbines": [{"id": "T1", "x_m": 0.0, "y_m": 0.0}]},
            "turbines and layout: give one of the two, not both",
        ),
        (None, {}, "turbines: missing; give the turbines as turbines:"),
        ({}, {}, "layout: give one of spec"),
        ({"spec": "grid:2x2", "file": "a.csv"}, {}, "layout: give one of spec"),
        ({"spec": "grid:0x3"}, {}, r"layout: layout 'grid:0x3': R \(rows\) must be >= 1"),
        ({"spec": "farm.csv"}, {}, "not a named layout .* given as file: PATH"),
        ({"file": "missing.csv"}, {}, "layout: layout 'missing.csv': no such file"),
        ({"spec": "grid:2x2", "spacing_d": 0}, {}, "layout.spacing_d: Input should be greater"),
        ({"spec": "grid:2x2", "spacing": 7}, {}, "layout.spacing: Extra inputs"),
        ({"spec": "grid:2x2", "spacing_d": 0.5}, {}, "turbines T1 and T2 overlap"),
    ],
)
def test_a_bad_scenario_layout_is_refused_naming_it(tmp_path, layout, extra, problem) -> None:
    with pytest.raises(ValueError, match=problem):
        load_scenario(_scenario_file(tmp_path, layout, **extra))


def test_every_shipped_scenario_keeps_its_turbines_list() -> None:
    for name in available_scenarios():
        written = yaml.safe_load((SCENARIO_DIR / f"{name}.yaml").read_text())["turbines"]
        loaded = load_scenario(name)
        assert [t.model_dump() for t in loaded.turbines] == [
            {"id": t["id"], "x_m": float(t["x_m"]), "y_m": float(t["y_m"])} for t in written
        ], name


def test_up_layouts_replace_the_turbines_as_row_scenario_does() -> None:
    study = load_scenario("study-realtime")
    grid = layout_scenario(study, "grid:2x2")
    assert grid.name == "study-realtime-grid2x2"
    assert grid.turbine_ids == ["T1", "T2", "T3", "T4"]
    assert [(t.x_m, t.y_m) for t in grid.turbines] == [
        (0.0, 0.0),
        (S7, 0.0),
        (0.0, S7),
        (S7, S7),
    ]
    assert grid.alpha == pytest.approx((0.25,) * 4)  # the study's three values do not fit four
    assert grid.inflow == study.inflow and grid.reference == study.reference
    assert layout_scenario(study, "row:5").turbines == row_scenario(study, 5).turbines
    assert layout_scenario(study, "row:3").alpha == study.alpha  # kept when it fits


def test_prepare_up_runs_the_layout_it_is_given() -> None:
    setup = prepare_up(
        layout="staggered:2x3",
        spacing_d=6.0,
        clock="lockstep",
        insecure=True,
        api_port=None,
        telemetry=False,
        log_format="json",
    )
    try:
        assert setup.plan.turbine_ids == ("T1", "T2", "T3", "T4", "T5", "T6")
        services = load_scenario(setup.scenario_arg)  # the file the services are given
        assert services == setup.scenario
        assert [t.x_m for t in services.turbines[3:]] == [534.9, 1604.7, 2674.5]  # 3 D, 9 D, 15 D
    finally:
        setup.cleanup()
    for kwargs, problem in (
        ({"layout": "grid:2x2", "n_turbines": 4}, "--turbines and --layout exclude each other"),
        ({"spacing_d": 7.0}, "--spacing-d applies to --layout or --turbines"),
    ):
        with pytest.raises(ValueError, match=problem):
            prepare_up(insecure=True, api_port=None, telemetry=False, log_format="json", **kwargs)


# --- the wind direction decides which turbines are waked ---
def _waked(rotor_wind_m_s: np.ndarray, free_stream_m_s: float) -> list[int]:
    return [i + 1 for i, u in enumerate(rotor_wind_m_s) if u < 0.97 * free_stream_m_s]


def test_turning_the_wind_90_degrees_wakes_the_other_turbines_of_a_grid() -> None:
    from windfarm_apc_services.plant.factories import build_plant
    from windfarm_apc_services.plant.farm import steady_state_farm

    grid = layout_from_spec("grid:2x2", spacing_d=5.0)  # T1 T2 south, T3 T4 north
    x, y = grid.positions()
    expected = {270.0: [2, 4], 180.0: [3, 4], 90.0: [1, 3], 0.0: [1, 2]}  # downwind of the others
    for direction, waked in expected.items():
        steady = steady_state_farm(x, y, 9.0, 0.05, "study", wind_direction_deg=direction)
        assert _waked(steady.rotor_wind_speed_m_s, 9.0) == waked, direction
        # the farm's estimate, from the rotors' winds and thrusts, finds the same free stream
        # everywhere and the same waked turbines
        estimator = FarmAvailablePowerEstimator(
            x, y, wind_direction_deg=direction, turbulence_intensity=0.05
        )
        estimate = estimator.estimate(steady.rotor_wind_speed_m_s, steady.ct)
        np.testing.assert_allclose(estimate.free_stream_m_s, 9.0, rtol=0.02)
        assert [i + 1 for i, f in enumerate(estimate.waked_fraction) if f < 0.97] == waked
        # the dynamic plant of a scenario with that inflow starts in the same wakes
        study = load_scenario("study-realtime")
        scenario = layout_scenario(
            study.model_copy(
                update={"inflow": study.inflow.model_copy(update={"wind_direction_deg": direction})}
            ),
            "grid:2x2",
            5.0,
        )
        plant = build_plant(scenario)
        assert _waked(plant.mean_rotor_wind_speed_m_s, scenario.inflow.wind_speed_m_s) == waked


# --- commands ---
def test_layout_flags_are_checked_by_argparse(capsys, tmp_path) -> None:
    bad_csv = tmp_path / "bad.csv"
    bad_csv.write_text("x_m,y_m\n0,0\n10,0\n")
    for argv, said in (
        (["up", "--layout", "grid:0x3"], r"argument --layout: layout 'grid:0x3': R \(rows\)"),
        (["up", "--layout", "grid:3"], "argument --layout: layout 'grid:3': expected grid:RxC"),
        (["up", "--layout", str(bad_csv)], "argument --layout: .*bad.csv: turbines T1"),
        (["up", "--layout", "nowhere.csv"], "argument --layout: layout 'nowhere.csv': no such"),
        (["up", "--turbines", "2", "--layout", "row:2"], "argument --layout: not allowed with"),
        (["up", "--turbines", "501"], "argument --turbines: 501 turbines, more than the 500"),
        (["up", "--spacing-d", "0"], "argument --spacing-d: must be a finite number > 0"),
        (
            ["simulate", "study-realtime", "--out", str(tmp_path), "--layout", "grid:ax2"],
            r"argument --layout: layout 'grid:ax2': R \(rows\) 'a' is not a whole number",
        ),
    ):
        with pytest.raises(SystemExit) as exited:
            cli.main(argv)
        assert exited.value.code == 2
        assert len(re.findall(said, capsys.readouterr().err)) == 1, argv
    assert cli.main(["simulate", "study-realtime", "--out", str(tmp_path), "--spacing-d", "7"]) == 2
    assert "--spacing-d applies to --layout" in capsys.readouterr().err


def test_simulate_runs_a_grid_in_process(tmp_path, capsys) -> None:
    import pyarrow.parquet as pq

    out = tmp_path / "out"
    argv = ["simulate", "study-realtime", "--layout", "grid:2x2", "--duration", "3"]
    assert cli.main([*argv, "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["scenario"] == "study-realtime-grid2x2"
    assert summary["n_ticks"] == 30 and list(summary["turbines"]) == ["T1", "T2", "T3", "T4"]
    ids = pq.read_table(out / "trace.parquet", columns=["turbine_id"]).column(0).to_pylist()
    assert sorted(set(ids)) == ["T1", "T2", "T3", "T4", "farm"]
    assert "study-realtime-grid2x2: mean power" in capsys.readouterr().out


@pytest.mark.usefixtures("no_leftover_children")
def test_a_grid_through_the_services_gives_the_in_process_trace() -> None:
    from conftest import assert_same_trace

    from windfarm_apc.tools.networked import run_networked
    from windfarm_apc.tools.simulator import run_in_process

    study = load_scenario("study-realtime")
    scenario = layout_scenario(
        study.model_copy(
            update={"inflow": study.inflow.model_copy(update={"wind_direction_deg": 200.0})}
        ),
        "staggered:2x2",
    ).with_overrides(duration_s=2.0)
    assert_same_trace(run_in_process(scenario), run_networked(scenario), scenario)


@pytest.mark.usefixtures("no_leftover_children")
def test_up_runs_a_grid_through_the_launcher_in_lockstep(processes, tmp_path) -> None:
    run_dir = tmp_path / "run"
    up = processes.python_module(
        "windfarm_apc.tools.cli",
        "up",
        "--lockstep",
        "--duration",
        "2",
        "--layout",
        "grid:2x2",
        "--no-api",
        "--viewer",
        "none",
        "--no-telemetry",
        "--router-listen",
        f"tls/127.0.0.1:{free_tcp_port()}",
        "--run-dir",
        str(run_dir),
    )
    assert up.wait(120.0) == 0, processes.stderr(up)
    lines = processes.wait_for_lines(up, lambda ls: ls and ls[-1] == "", 10.0)
    assert lines[0].startswith("up: study-realtime-grid2x2: 4 turbines (T1, T2, T3, T4)")
    assert lines[-2] == "up: every service finished (exit 0)"
    started = [
        line
        for line in (run_dir / "logs" / "up.log").read_text().splitlines()
        if line.startswith("up: started turbine-")
    ]
    assert [line.split()[2] for line in started] == [f"turbine-T{i}" for i in range(1, 5)]
    for i in range(1, 5):
        events = (run_dir / "logs" / f"turbine-T{i}.out").read_text().splitlines()
        assert [json.loads(e)["event"] for e in events] == ["ready", "finished"]
