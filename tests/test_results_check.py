"""scripts/results_check.py: a stored result is stale when a line of code it runs changed since
it was made, not when a comment or the layout did; a result made today carries its provenance
(commit, command, the fingerprint of every input) and is judged by it."""

from __future__ import annotations

import importlib.util
import json
import shutil
import subprocess

import pytest
from conftest import REPO_ROOT

from windfarm_apc.tools.bench import provenance
from windfarm_apc.tools.bench.registry import RESULTS

LAW = "services/farm_controller/laws/closed_loop_aw.py"  # the default law's module
CONTROL = "benchmarks/results/control"
CONTROL_RESULTS = (CONTROL, "benchmarks/results/control-shares")


@pytest.fixture(scope="module")
def results_check():
    spec = importlib.util.spec_from_file_location(
        "results_check", REPO_ROOT / "scripts" / "results_check.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_a_comment_or_the_layout_keeps_the_fingerprint_a_line_of_code_does_not():
    code = b"def f(x):\n    return 2 * x\n"
    same = (
        b'"""Doubles."""\n# a comment\ndef f(x):  # another\n    """x twice."""\n    return 2*x\n'
    )
    other = b"def f(x):\n    x += 1\n    return 2 * x\n"
    fingerprint = provenance.fingerprint
    assert fingerprint("a.py", code) == fingerprint("a.py", same)
    assert fingerprint("a.py", code) != fingerprint("a.py", other)
    assert fingerprint("a.yaml", b"a: 1\n") != fingerprint("a.yaml", b"a: 1 # x\n")
    assert fingerprint("a.py", None) == "absent"


@pytest.fixture(scope="module")
def copied_tree(tmp_path_factory):
    """A git checkout holding the control results' inputs as they are now, each result with the
    provenance a run of today would leave: the real tree is never edited."""
    root = tmp_path_factory.mktemp("tree")
    files = sorted({p for result in CONTROL_RESULTS for p in provenance.inputs(result)})
    for path in files:
        (root / path).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(REPO_ROOT / path, root / path)
    git = ["git", "-C", str(root), "-c", "user.name=t", "-c", "user.email=t@t"]
    subprocess.run([*git, "init", "-q"], check=True)
    subprocess.run([*git, "add", "."], check=True)
    subprocess.run([*git, "commit", "-q", "-m", "inputs"], check=True)
    for result in CONTROL_RESULTS:
        out = root / result
        out.mkdir(parents=True)
        command = ["windfarm-apc", "bench", "control", "--out", str(out)]
        assert provenance.record(out, command, root=root) == out / "provenance.json"
    return root


def test_a_result_records_its_commit_command_and_inputs(copied_tree):
    entry = json.loads((copied_tree / CONTROL / "provenance.json").read_text())
    head = subprocess.run(
        ["git", "-C", str(copied_tree), "rev-parse", "HEAD"], capture_output=True, text=True
    ).stdout.strip()
    assert entry["commit"] == head and entry["uncommitted_inputs"] == []
    assert entry["command"] == ["windfarm-apc", "bench", "control", "--out", CONTROL]
    assert LAW in entry["inputs"] and entry["fingerprint"] == provenance.combined(entry["inputs"])


def test_the_control_results_go_stale_when_the_default_law_gains_a_line_of_code(
    results_check, copied_tree, capsys
):
    """Fresh as made; the default law's module gains a line of code: both control results are
    stale, naming it, and results-check exits 1; only a comment: fresh again."""
    law = copied_tree / LAW
    original = law.read_text()
    argv = [*CONTROL_RESULTS, "--root", str(copied_tree)]
    try:
        assert results_check.main(argv) == 0, capsys.readouterr().out
        capsys.readouterr()
        law.write_text(original + "\n_UNUSED = 1\n")
        assert results_check.main(argv) == 1
        shown = capsys.readouterr().out
        for result in CONTROL_RESULTS:
            assert f"STALE {result} " in shown
            assert provenance.check(result, copied_tree)["changed"] == [LAW]
        assert LAW in shown
        law.write_text(original + "\n# only a comment\n")
        assert results_check.main(argv) == 0
    finally:
        law.write_text(original)


def test_a_result_outside_the_declared_ones_gets_no_sidecar(tmp_path):
    assert provenance.declared_result(tmp_path / "x") is None
    assert provenance.record(tmp_path / "x", ["windfarm-apc", "paper"]) is None
    assert not (tmp_path / "x").exists()
    assert provenance.declared_result(REPO_ROOT / CONTROL / "control.json") == CONTROL


def test_the_stale_ones_are_rerun_with_their_declared_command(copied_tree):
    # the registry's command, not the one the sidecar recorded: a changed declaration is run
    declared = [list(c) for c in RESULTS[CONTROL].commands]
    assert declared and declared != [["windfarm-apc", "bench", "control", "--out", CONTROL]]
    assert provenance.commands(CONTROL, copied_tree) == declared
    runnable = provenance.runnable(["windfarm-apc", "paper"])
    assert runnable[1:] == ["-m", "windfarm_apc.tools.cli", "paper"]


def test_an_undeclared_result_is_refused_naming_the_declared_ones(results_check, capsys):
    with pytest.raises(SystemExit):
        results_check.main(["benchmarks/results/nothing.json"])
    assert "not a declared result: benchmarks/results/nothing.json" in capsys.readouterr().err


def test_a_readme_figure_outside_the_generated_blocks_is_named(results_check):
    text = (
        "The farm made 9.1 MW.\n<!-- results: control -->\nRMS 0.02 MW\n<!-- /results -->\n"
        "```\nmake run  # 3 s\n```\nflag `--dt 0.1 s`\n"
    )
    assert results_check.untraced_figures(text) == ["9.1 MW"]


def test_every_declared_benchmark_module_imports():
    # a benchmark is run only when its result is remade: a message it names that the services
    # no longer send would otherwise surface hours later, in make results
    from windfarm_apc.tools.bench.registry import RESULTS

    for name, result in RESULTS.items():
        for module in result.modules:
            assert importlib.import_module(module) is not None, f"{name}: {module}"
