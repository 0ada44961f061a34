"""No controller reads the plant's ground truth: the agents, the farm controller and the TSO
API know the wind and the available power only from what a turbine measures (their own
estimates). The truth travels on its own key (``PlantTruth``) for the recorder and telemetry."""

from __future__ import annotations

import ast
from pathlib import Path

from conftest import REPO_ROOT

from windfarm_apc.base import protocol

CONTROLLERS = ("turbine_agent", "farm_controller", "tso_api")
# what only the plant knows, by the names its code and messages give it
TRUTH_NAMES = {"PlantTruth", "plant_truth", "greedy_steady_state"}
TRUTH_KEY = protocol.PlantTruth.KEY_LAYOUT


def _names_and_strings(path: Path) -> tuple[set[str], set[str]]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names, strings = set(), set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Name):
            names.add(node.id)
        elif isinstance(node, ast.Attribute):
            names.add(node.attr)
        elif isinstance(node, ast.alias):
            names.add(node.name.rsplit(".", 1)[-1])
        elif isinstance(node, ast.Constant) and isinstance(node.value, str):
            strings.add(node.value)
    return names, strings


def test_no_controller_imports_or_subscribes_to_the_ground_truth() -> None:
    checked = []
    for service in CONTROLLERS:
        for path in sorted((REPO_ROOT / "services" / service).rglob("*.py")):
            names, strings = _names_and_strings(path)
            assert not names & TRUTH_NAMES, (path, names & TRUTH_NAMES)
            assert not any(TRUTH_KEY in s for s in strings), path
            checked.append(path)
    assert len(checked) >= 3 * len(CONTROLLERS)  # not vacuous: every controller's modules


def test_a_turbine_reading_carries_only_what_a_turbine_measures() -> None:
    fields = set(protocol.SensorReading.model_fields)
    assert not fields & {"rotor_wind_speed_m_s", "available_power_w"}
    assert {"generator_speed_rad_s", "pitch_deg", "generator_torque_n_m"} <= fields
    # the truth is the plant's and the recorders': only the plant publishes it
    from windfarm_apc.base.access import PUBLISHES

    publishers = [who for who, (types, _) in PUBLISHES.items() if protocol.PlantTruth in types]
    assert publishers == ["plant"]


def test_the_checker_finds_a_controller_that_reads_the_truth(tmp_path) -> None:
    """The check above is not vacuous: a module that subscribes to the truth is caught."""
    bad = tmp_path / "node.py"
    bad.write_text(
        "from windfarm_apc.base.protocol import PlantTruth\n"
        "def start(bus):\n"
        "    bus.subscribe(PlantTruth)\n"
        f"    bus.subscribe(None, 'windfarm/farm1/{TRUTH_KEY}')\n"
    )
    names, strings = _names_and_strings(bad)
    assert names & TRUTH_NAMES == {"PlantTruth"}
    assert any(TRUTH_KEY in s for s in strings)
