"""The measured figures of the docs are the stored results'.

- docs/turbine.md's and docs/farm.md's turbine and farm figures (``scripts/docs_figures.py``): a
  behaviour change re-measured with ``make docs-figures`` and not carried into the pages fails
  here, naming each figure and the text the results give.
- The README's headline blocks and ``docs/results/*.md`` are what ``scripts/docs_results.py``
  writes from the stored results (``make docs-results``), and the README has no figure outside
  those blocks (``scripts/results_check.py``)."""

from __future__ import annotations

import importlib.util
import json
import shutil
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]


def _script(name: str):
    spec = importlib.util.spec_from_file_location(name, REPO_ROOT / "scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_every_checked_figure_of_the_pages_is_the_stored_results() -> None:
    figures = _script("docs_figures")
    missing = figures.missing_figures(figures.pages_text())
    assert not missing, "docs differ from benchmarks/results (make docs-figures):\n" + "\n".join(
        f"  {group}: {text}" for group, text in missing
    )


def test_a_changed_result_is_caught_naming_the_figure(tmp_path) -> None:
    figures = _script("docs_figures")
    results = tmp_path / "results"
    for part in ("docs-figures", "derate-scan", "paper"):
        shutil.copytree(figures.RESULTS / part, results / part)
    path = results / "docs-figures" / "step-test" / "I-ti0" / "step_test.json"
    row = json.loads(path.read_text())
    row["rate_up_kw_s"] += 50.0  # a controller change re-measured, the page not mended
    path.write_text(json.dumps(row))
    missing = figures.missing_figures(figures.pages_text(), results)
    assert [group for group, _ in missing] == ["step-test table"]
    assert f"{row['rate_up_kw_s']:+.0f} / " in missing[0][1]


def test_a_missing_result_says_how_to_make_it(tmp_path) -> None:
    with pytest.raises(FileNotFoundError, match="make docs-figures"):
        _script("docs_figures").missing_figures("", tmp_path)


def test_the_readme_blocks_and_docs_results_are_what_the_stored_results_give() -> None:
    found = _script("docs_results").differences()
    assert not found, "regenerate with make docs-results: " + ", ".join(found)


def test_a_changed_stored_result_is_caught_naming_the_readme_block(tmp_path) -> None:
    docs_results = _script("docs_results")
    results = tmp_path / "benchmarks" / "results"
    shutil.copytree(docs_results.RESULTS_DIR, results)
    path = results / "control" / "control.json"
    data = json.loads(path.read_text())
    median = data["results"]["setpoint-steps"]["closed_loop_aw"]["median"]
    median["steady_rms_mw"] += 0.01
    path.write_text(json.dumps(data))
    found = docs_results.differences(results)
    assert [what for what in found if what.startswith("README")] == ["README.md block 'control'"]
    changed = f"| {median['steady_rms_mw']:.3f} |"
    assert changed in docs_results.readme_text((REPO_ROOT / "README.md").read_text(), results)


def test_the_readme_is_a_door_every_figure_in_it_from_a_stored_result() -> None:
    readme = (REPO_ROOT / "README.md").read_text()
    assert len(readme.splitlines()) < 250
    assert _script("results_check").untraced_figures(readme) == []
    blocks = _script("docs_results").blocks_in(readme)
    assert {"control", "pjm", "scale", "estimation", "table3", "rosco"} <= set(blocks)


def test_the_held_out_page_marks_a_figure_moved_beyond_the_tuned_seeds_spread(tmp_path) -> None:
    docs_results = _script("docs_results")

    def control(seeds, rms_by_seed):
        per_seed = {str(s): {"steady_rms_mw": v} for s, v in zip(seeds, rms_by_seed)}
        median = sorted(rms_by_seed)[len(rms_by_seed) // 2]
        law = {"median": {"steady_rms_mw": median}, "per_seed": per_seed}
        return {"seeds": seeds, "results": {"startup": {"hycon": law}}}

    for name, data in (
        ("control", control([1, 2, 3], [0.010, 0.012, 0.014])),  # spread 0.004
        ("control-heldout", control([21, 22, 23], [0.011, 0.020, 0.030])),  # median 0.020
    ):
        (tmp_path / name).mkdir()
        (tmp_path / name / "control.json").write_text(json.dumps(data))
    text = "\n".join(docs_results.heldout_section(tmp_path))
    assert "| hycon | steady_rms_mw | 0.020 | 0.012 (0.010-0.014) | **moved** |" in text
    assert "moved by more than the tuned seeds' spread: 1." in text
    # within the spread: not marked
    held = control([21, 22, 23], [0.011, 0.013, 0.030])
    (tmp_path / "control-heldout" / "control.json").write_text(json.dumps(held))
    text = "\n".join(docs_results.heldout_section(tmp_path))
    assert "| hycon | steady_rms_mw | 0.013 | 0.012 (0.010-0.014) |  |" in text
    assert "spread: 0." in text
