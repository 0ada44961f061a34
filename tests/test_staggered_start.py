"""A large farm starts staggered (``tools.process_supervision.Supervisor.start_all(ready=...)``): at most
``max_starting`` children are starting (started, not ready) at once, the plant comes after every
other child is ready, and a small farm starts at once as before. Real child processes that say
they are ready by writing a file (``tests/support/ready_child.py``)."""

from __future__ import annotations

import io
import time
from pathlib import Path

from windfarm_apc.tools.process_supervision import Supervisor, farm_ready
from windfarm_apc.tools.processes import ChildSpec


def _specs(folder: Path, names: list[str], delay_s: float) -> list[ChildSpec]:
    return [
        ChildSpec(name, "tests.support.ready_child", (str(folder), name, repr(delay_s)))
        for name in names
    ]


def _times(folder: Path, name: str) -> tuple[float, float]:
    started = float((folder / f"{name}.started").read_text())
    ready = float((folder / f"{name}.ready").read_text())
    return started, ready


def test_a_large_farm_starts_a_few_at_a_time_and_the_plant_last(
    tmp_path, no_leftover_children
) -> None:
    names = ["plant", *(f"turbine-T{i}" for i in range(1, 9)), "farm-controller"]
    supervisor = Supervisor(_specs(tmp_path, names, 0.3), out=io.StringIO())
    try:
        supervisor.start_all(
            lambda name: (tmp_path / f"{name}.ready").exists(), max_starting=3, timeout_s=60.0
        )
        for name in names:  # every child started; wait for the plant's ready too
            assert supervisor.children[name].poll() is None
        end = time.monotonic() + 30.0
        while not (tmp_path / "plant.ready").exists():
            assert time.monotonic() < end, "the plant never said it was ready"
            time.sleep(0.05)
        spans = {name: _times(tmp_path, name) for name in names}
    finally:
        supervisor.stop()
    # at no start were more than three children starting (started and not yet ready)
    for name, (started, _) in spans.items():
        starting = [n for n, (s, r) in spans.items() if s <= started < r and n != name]
        assert len(starting) <= 2, (name, starting)
    # the plant started once every other child was ready
    plant_started = spans["plant"][0]
    assert all(r <= plant_started for n, (_, r) in spans.items() if n != "plant")


def test_a_small_farm_starts_at_once_in_order(tmp_path, no_leftover_children) -> None:
    names = ["plant", "turbine-T1", "turbine-T2", "farm-controller"]
    supervisor = Supervisor(_specs(tmp_path, names, 5.0), out=io.StringIO())
    try:
        supervisor.start_all(lambda name: False, max_starting=4)
        assert list(supervisor.children) == names  # nobody waited for a ready
    finally:
        supervisor.stop()


def test_farm_ready_maps_children_to_their_liveliness_tokens() -> None:
    alive = {"windfarm/f1/alive/turbine/T2", "windfarm/f1/alive/plant"}
    ready = farm_ready(lambda: alive, "f1")
    assert ready("turbine-T2") and ready("plant")
    assert not ready("turbine-T1") and not ready("farm-controller")
    assert ready("tso-api") and ready("telemetry")  # no token: ready once started
