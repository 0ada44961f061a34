"""A restart never lifts a curtailment it cannot prove ended. The farm controller's state file
carries an HMAC (a key of its own, kept beside the certificates): an edited file is refused and
reported, and the farm starts curtailed (from zero, rising at the release gradient); a stale
file keeps its limits. Before, a file older than its maximum age was ignored and the farm
started at the scenario's reference at once (a stop plus a limit saved 2 h ago restarted at
the scenario's reference), and a stop removed by hand was "restored"; both tests below of a
restart failed then."""

from __future__ import annotations

import json
import os
import time

import pytest

from tests.test_faults import REFERENCE_W, IdealFarm, make_node
from windfarm_apc.base import persistence
from windfarm_apc.base.grid_code import AbsoluteConstraint, StopCommand
from windfarm_apc.base.quantities import MW

RELEASE_STEP_W = 30 * MW * 0.10 / 60.0 * 0.1  # 10 % of 30 MW a minute, a tick of 0.1 s


def events(capsys) -> list[dict]:
    out = capsys.readouterr().out.splitlines()
    return [json.loads(line) for line in out if line.startswith("{")]


def curtailed_and_saved(state_file, saved_ago_s: float = 0.0):
    """A farm controller that got a stop and a 3 MW limit, its state saved ``saved_ago_s``
    ago (with its key: a genuine file, only old); the tick the plant is at."""
    node, bus, _ = make_node(state_file=state_file, state_max_age_s=600.0)
    farm = IdealFarm(node, bus)
    farm.run(5)
    node.tso.manager.apply(AbsoluteConstraint(power_w=3 * MW))
    node.tso.manager.apply(StopCommand())
    node.tso.functions_changed = True
    assert farm.run(3)[-1].reference_w == 0.0
    node.persist(force=True)
    node.close_state()
    if saved_ago_s:
        document = json.loads(state_file.read_text())
        persistence.write_json_atomic(
            state_file,
            document["kind"],
            document["data"],
            key=node.state_writer.key,
            now_s=time.time() - saved_ago_s,
        )
    return farm.tick


def restart(state_file, tick: int, ticks: int = 20):
    """A new farm controller on the file, ``ticks`` ticks of it (the plant kept running)."""
    node, bus, _ = make_node(state_file=state_file, state_max_age_s=600.0)
    node.restore_state()
    farm = IdealFarm(node, bus)
    farm.tick = tick
    return farm, farm.run(ticks)


def test_a_stop_and_a_limit_saved_two_hours_ago_restart_curtailed(tmp_path, capsys):
    state_file = tmp_path / "fc.json"
    tick = curtailed_and_saved(state_file, saved_ago_s=7200.0)
    capsys.readouterr()
    farm, states = restart(state_file, tick)
    node = farm.node
    # the stop and the limit are still in force: the farm stays stopped
    assert all(s.reference_w == 0.0 for s in states), [s.reference_w for s in states]
    assert states[0].reference_source == "stop"
    stale = [e for e in events(capsys) if e.get("event") == "state_file_stale"]
    assert stale and "more than the 600 s" in stale[-1]["reason"]
    # the operator's release: the reference rises at the release gradient to the 3 MW limit
    node.tso.manager.clear("stop")
    rise = [s.reference_w for s in farm.run(5)]
    node.close_state()
    assert rise == pytest.approx([RELEASE_STEP_W * (k + 1) for k in range(5)])
    limits = {s.source: s.limit_w for s in node.tso.last_decision.active_sources}
    assert limits["absolute"] == 3 * MW and "release" in limits


def test_a_hand_edited_state_file_is_refused_reported_and_the_farm_starts_curtailed(
    tmp_path, capsys
):
    state_file = tmp_path / "fc.json"
    tick = curtailed_and_saved(state_file)
    document = json.loads(state_file.read_text())
    functions = document["data"]["tso"]["functions"]
    functions["stop"], functions["absolute"] = None, None  # the stop and the limit removed
    functions["reference_in_force_w"] = REFERENCE_W
    state_file.write_text(json.dumps(document))
    capsys.readouterr()
    farm, states = restart(state_file, tick)
    farm.node.close_state()
    refused = [e for e in events(capsys) if e.get("event") == "state_file_refused"]
    assert refused and refused[-1]["tampered"] is True
    assert "integrity check (HMAC) failed" in refused[-1]["reason"]
    # not trusted: the farm starts from zero and rises at the release gradient
    assert states[0].reference_source == "release"
    assert [s.reference_w for s in states] == pytest.approx(
        [RELEASE_STEP_W * (k + 1) for k in range(len(states))]
    )


def test_an_unreadable_or_keyless_file_is_refused_too_and_a_genuine_one_restores(tmp_path, capsys):
    state_file = tmp_path / "fc.json"
    tick = curtailed_and_saved(state_file)
    farm, states = restart(state_file, tick, ticks=2)  # genuine and fresh: restored as it was
    farm.node.close_state()
    assert [s.reference_w for s in states] == [0.0, 0.0]
    assert states[0].reference_source == "stop"
    for text in (b"\x00{not json", None):
        if text is None:  # a file written without the key (an older version, another tool)
            document = json.loads(state_file.read_text())
            persistence.write_json_atomic(state_file, document["kind"], document["data"])
        else:
            state_file.write_bytes(text)
        capsys.readouterr()
        farm, states = restart(state_file, tick, ticks=2)
        farm.node.close_state()  # it saved its own state: done before the file is changed
        refused = [e for e in events(capsys) if e.get("event") == "state_file_refused"]
        assert refused, text
        assert ("not a JSON" if text else "no integrity check") in refused[-1]["reason"]
        assert states[0].reference_w == pytest.approx(RELEASE_STEP_W)


def test_the_state_key_is_made_private_and_a_key_open_to_others_is_refused(tmp_path):
    key_file = tmp_path / "certs" / "farm-controller-state.key"
    key = persistence.load_or_create_key(key_file)
    assert len(key) == persistence.STATE_KEY_BYTES
    assert os.stat(key_file).st_mode & 0o777 == 0o600
    assert persistence.load_or_create_key(key_file) == key  # kept, never remade
    path = tmp_path / "s.json"
    persistence.write_json_atomic(path, "k", {"v": 1}, key=key)
    assert persistence.read_json_state(path, "k", key=key) == {"v": 1}
    with pytest.raises(persistence.StateFileTampered, match="HMAC"):
        persistence.read_json_state(path, "k", key=bytes(32))  # another key
    key_file.chmod(0o644)
    with pytest.raises(persistence.StateFileError, match="open to others"):
        persistence.load_or_create_key(key_file)
    key_file.chmod(0o600)
    key_file.write_text("not a key\n")
    with pytest.raises(persistence.StateFileError, match="not a state key"):
        persistence.load_or_create_key(key_file)


@pytest.mark.system  # it makes the farm's certificates (openssl)
def test_up_keeps_the_state_key_beside_the_certificates(tmp_path, monkeypatch):
    from windfarm_apc.tools.launch_plan import prepare_up

    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "state"))
    monkeypatch.delenv("WINDFARM_APC_STATE_FILE", raising=False)
    setup = prepare_up(run_dir=tmp_path / "run")
    try:
        args = setup.plan.farm_controller_args
        key_file = args[args.index("--state-key-file") + 1]
        assert key_file == str(
            tmp_path / "state" / "windfarm-apc" / "certs" / "farm-controller-state.key"
        )
        assert args[args.index("--state-file") + 1].startswith(str(tmp_path / "run"))
    finally:
        setup.cleanup()
