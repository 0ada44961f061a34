"""The test lanes of tests/lanes.py: every test module is in one, the names it declares exist,
and a unit test that starts a process, uses a socket or opens a Zenoh session fails."""

from __future__ import annotations

import ast
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import zenoh

from tests import lanes

TESTS = Path(__file__).resolve().parent


def _functions(module: str) -> set[str]:
    tree = ast.parse((TESTS / module).read_text())
    return {
        node.name
        for node in ast.walk(tree)
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef)
    }


def test_every_test_module_is_in_exactly_one_lane() -> None:
    on_disk = {path.name for path in TESTS.glob("test_*.py")}
    declared = lanes.declared_modules()  # raises if a module is in two
    assert sorted(on_disk - set(declared)) == [], "in no lane of tests/lanes.py"
    assert sorted(set(declared) - on_disk) == [], "declared in tests/lanes.py, not on disk"


@pytest.mark.parametrize(
    "table", ["SYSTEM_TESTS", "SLOW_TESTS", "SLOW_FIXTURES", "MODULE_SYSTEM_FIXTURES"]
)
def test_the_tests_and_fixtures_named_exist_in_their_modules(table: str) -> None:
    for module, names in getattr(lanes, table).items():
        assert module in lanes.declared_modules(), f"{table}: {module} is in no lane"
        missing = sorted(names - _functions(module))
        assert not missing, f"{table}[{module!r}] names what does not exist: {missing}"
    for module in (*lanes.SYSTEM_TESTS, *lanes.MODULE_SYSTEM_FIXTURES):
        assert module in lanes.MIXED_MODULES, f"{module} is named by test or fixture: not mixed"


def test_a_module_in_no_lane_is_refused_naming_the_file() -> None:
    with pytest.raises(ValueError, match=r"test_new\.py is in no test lane.*tests/lanes\.py"):
        lanes.lane_of("test_new.py", "test_x", (), marked_system=False)


def test_in_a_mixed_module_a_system_fixture_or_name_makes_a_system_test() -> None:
    assert lanes.lane_of("test_layouts.py", "test_x", ("tmp_path",), False) == lanes.UNIT
    assert lanes.lane_of("test_layouts.py", "test_x", ("processes",), False) == lanes.SYSTEM
    assert lanes.lane_of("test_layouts.py", "test_x", (), True) == lanes.SYSTEM
    killed = "test_simulate_killed_mid_way_keeps_every_tick_up_to_its_last_flush"
    assert lanes.lane_of("test_recording.py", killed, (), False) == lanes.SYSTEM
    assert lanes.lane_of("test_bus.py", "test_x", ("tmp_path",), False) == lanes.SYSTEM


def test_this_module_runs_in_the_unit_lane(request) -> None:
    assert request.node.get_closest_marker(lanes.UNIT) is not None
    assert request.node.get_closest_marker(lanes.SYSTEM) is None


def test_a_unit_test_cannot_start_a_process() -> None:
    with pytest.raises(AssertionError, match=r"starts a process.*tests/lanes\.py"):
        subprocess.run([sys.executable, "-c", "pass"], check=True)


def test_a_unit_test_cannot_fork_a_pool() -> None:
    import multiprocessing

    with pytest.raises(AssertionError, match=r"forks a process.*tests/lanes\.py"):
        multiprocessing.get_context("fork").Pool(1)


def test_a_unit_test_cannot_bind_or_connect_a_socket() -> None:
    with socket.socket() as sock:  # making one is allowed: using it on the network is not
        with pytest.raises(AssertionError, match=r"calls socket\.bind"):
            sock.bind(("127.0.0.1", 0))
        with pytest.raises(AssertionError, match=r"calls socket\.connect"):
            sock.connect(("127.0.0.1", 9))
    with pytest.raises(AssertionError, match=r"calls socket\.connect"):
        socket.create_connection(("127.0.0.1", 9), timeout=0.1)


def test_a_unit_test_cannot_open_a_zenoh_session() -> None:
    with pytest.raises(AssertionError, match="opens a Zenoh session"):
        zenoh.open(zenoh.Config())
