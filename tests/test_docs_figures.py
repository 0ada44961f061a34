"""The README's turbine and farm figures are the stored results' (``scripts/docs_figures.py``):
a behaviour change re-measured with ``make docs-figures`` and not carried into the README fails
here, naming each figure and the text the results give."""

from __future__ import annotations

import importlib.util
import json
import shutil
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]


def _docs_figures():
    spec = importlib.util.spec_from_file_location(
        "docs_figures", REPO_ROOT / "scripts" / "docs_figures.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_every_checked_readme_figure_is_the_stored_results() -> None:
    figures = _docs_figures()
    missing = figures.missing_figures((REPO_ROOT / "README.md").read_text())
    assert not missing, "README differs from benchmarks/results (make docs-figures):\n" + "\n".join(
        f"  {group}: {text}" for group, text in missing
    )


def test_a_changed_result_is_caught_naming_the_figure(tmp_path) -> None:
    figures = _docs_figures()
    results = tmp_path / "results"
    for part in ("docs-figures", "derate-scan", "paper"):
        shutil.copytree(figures.RESULTS / part, results / part)
    path = results / "docs-figures" / "step-test" / "I-ti0" / "step_test.json"
    row = json.loads(path.read_text())
    row["rate_up_kw_s"] += 50.0  # a controller change re-measured, the README not mended
    path.write_text(json.dumps(row))
    missing = figures.missing_figures((REPO_ROOT / "README.md").read_text(), results)
    assert [group for group, _ in missing] == ["step-test table"]
    assert f"{row['rate_up_kw_s']:+.0f} / " in missing[0][1]


def test_a_missing_result_says_how_to_make_it(tmp_path) -> None:
    with pytest.raises(FileNotFoundError, match="make docs-figures"):
        _docs_figures().missing_figures("", tmp_path)
