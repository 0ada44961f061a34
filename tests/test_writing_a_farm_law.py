"""docs/writing-a-farm-law.md, run: the example package (examples/my_farm_law) installed with
pip into a fresh virtual environment that sees this one's packages, then the tutorial's
commands: the entry point is found, bench control puts its row beside the built-in law's, and
the lockstep run through the real services gives the in-process trace value for value.

The environment the suite runs in is left as it was: the example goes into a throwaway venv
(its site-packages first, then this one's, through a .pth file), installed from a copy."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "writing-a-farm-law.md"
EXAMPLE = ROOT / "examples" / "my_farm_law"
CLI = ".venv/bin/windfarm-apc"  # as the tutorial writes it

pytestmark = pytest.mark.usefixtures("no_leftover_children")


def _run(argv: list[str], cwd: Path, timeout_s: float = 600.0) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    done = subprocess.run(
        argv, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout_s, check=False
    )
    assert done.returncode == 0, f"{' '.join(argv)}\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
    return done


@pytest.fixture(scope="module")
def venv(tmp_path_factory) -> Path:
    """A fresh venv with the example installed as the tutorial says (``pip install -e``)."""
    base = tmp_path_factory.mktemp("farm-law")
    _run([sys.executable, "-m", "venv", str(base / "venv")], base)
    python = base / "venv" / "bin" / "python"
    site = _run(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], base
    ).stdout.strip()
    ours = sysconfig.get_paths()["purelib"]  # this environment's packages, windfarm-apc's too
    Path(site, "windfarm_apc_env.pth").write_text(f"import site; site.addsitedir({ours!r})\n")
    shutil.copytree(EXAMPLE, base / "examples" / "my_farm_law", ignore=_built)
    (base / "scenarios").symlink_to(ROOT / "scenarios")  # the tutorial's paths, from its root
    install = _tutorial_command("pip install -e examples/my_farm_law")
    _run([str(python), *install[1:]], base)
    return base


def _built(_dir: str, names: list[str]) -> list[str]:
    return [n for n in names if n.endswith(".egg-info") or n in ("build", "__pycache__")]


def _tutorial_command(fragment: str) -> list[str]:
    """The tutorial's command line that contains ``fragment`` (it must be there, verbatim)."""
    lines = [line for line in DOC.read_text().splitlines() if fragment in line]
    assert lines, f"docs/writing-a-farm-law.md has no command with {fragment!r}"
    return lines[0].strip().split()


def _cli(venv: Path, fragment: str) -> list[str]:
    """A tutorial command of windfarm-apc, run with the throwaway venv's Python."""
    argv = _tutorial_command(fragment)
    assert argv[0] == CLI, argv
    return [str(venv / "venv" / "bin" / "python"), "-m", "windfarm_apc.tools.cli", *argv[1:]]


def test_the_installed_example_is_a_law_by_its_entry_point_name(venv: Path) -> None:
    code = (
        "from windfarm_apc.base.farm_laws import installed_laws, check_law_name\n"
        "from windfarm_apc_services.farm_controller.laws import law_class\n"
        "print(installed_laws()['my_p_law'].value, check_law_name('my_p_law'),"
        " law_class('my_p_law').__name__)"
    )
    done = _run([str(venv / "venv" / "bin" / "python"), "-c", code], venv)
    assert done.stdout.split() == ["my_farm_law:ProportionalLaw", "my_p_law", "ProportionalLaw"]
    # ... and this environment is left without it
    from windfarm_apc.base.farm_laws import installed_laws

    assert "my_p_law" not in installed_laws()


def test_bench_control_puts_the_plug_in_beside_the_built_in_law(venv: Path) -> None:
    _run(_cli(venv, "--law my_p_law --scenarios startup"), venv)
    table = (venv / "runs" / "p-bench-small" / "control.md").read_text()
    rows = [line.split("|")[1].strip() for line in table.splitlines() if line.startswith("| ")]
    assert "closed_loop_aw" in rows and "my_p_law" in rows, table
    assert "a plug-in law: entry point my_farm_law:ProportionalLaw" in table


def test_lockstep_through_the_services_gives_the_in_process_trace(venv: Path) -> None:
    import pyarrow.parquet as pq

    from windfarm_apc.base.trace import sort_trace

    _run(_cli(venv, "--law my_p_law --duration 20 --out runs/p-inproc"), venv)
    _run(_cli(venv, "--law my_p_law --duration 20 --networked"), venv)
    local = sort_trace(pq.read_table(venv / "runs" / "p-inproc" / "trace.parquet"))
    remote = sort_trace(pq.read_table(venv / "runs" / "p-lockstep" / "trace.parquet"))
    assert local.num_rows == remote.num_rows > 0
    for column in local.column_names:
        assert local[column].equals(remote[column]), f"column {column} differs"
    summary = json.loads((venv / "runs" / "p-inproc" / "summary.json").read_text())
    assert summary["law"] == "my_p_law"
