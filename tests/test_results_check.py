"""scripts/results_check.py: a stored result is stale when a line of code it runs changed since
it was made, not when a comment or the layout did."""

from __future__ import annotations

import importlib.util

import pytest
from conftest import REPO_ROOT

LAW = "services/farm_controller/laws/closed_loop_aw.py"  # the default law's module
CONTROL = "benchmarks/results/control"


@pytest.fixture(scope="module")
def results_check():
    spec = importlib.util.spec_from_file_location(
        "results_check", REPO_ROOT / "scripts" / "results_check.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_a_comment_or_the_layout_keeps_the_fingerprint_a_line_of_code_does_not(results_check):
    code = b"def f(x):\n    return 2 * x\n"
    same = b"# a comment\ndef f(x):  # another\n\n    return 2*x\n"
    other = b"def f(x):\n    x += 1\n    return 2 * x\n"
    fingerprint = results_check.fingerprint
    assert fingerprint("a.py", code) == fingerprint("a.py", same)
    assert fingerprint("a.py", code) != fingerprint("a.py", other)
    assert fingerprint("a.yaml", b"a: 1\n") != fingerprint("a.yaml", b"a: 1 # x\n")
    assert fingerprint("a.py", None) == "absent"


def test_the_control_results_go_stale_when_the_default_law_gains_a_line_of_code(
    results_check, monkeypatch
):
    """As if the control results were made now (every input at its present content): fresh;
    then the default law's module gains a line of code: stale, naming it; a comment: fresh."""
    now = results_check._now
    monkeypatch.setattr(results_check, "_at", lambda commit, path: now(path))
    assert results_check.check(CONTROL)["state"] == "fresh"

    def edited(extra: bytes):
        return lambda path: now(path) + extra if path == LAW else now(path)

    monkeypatch.setattr(results_check, "_now", edited(b"\n_UNUSED = 1\n"))
    entry = results_check.check(CONTROL)
    assert entry["state"] == "stale" and entry["changed"] == [LAW]
    assert results_check.main([CONTROL]) == 1
    monkeypatch.setattr(results_check, "_now", edited(b"\n# only a comment\n"))
    assert results_check.check(CONTROL)["state"] == "fresh"


def test_an_undeclared_result_is_refused_naming_the_declared_ones(results_check, capsys):
    with pytest.raises(SystemExit):
        results_check.main(["benchmarks/results/nothing.json"])
    assert "not a declared result: benchmarks/results/nothing.json" in capsys.readouterr().err
