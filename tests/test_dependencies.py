"""The dependency floors that keep known-vulnerable releases out (docs/dependencies.md,
"Security floors"): declared in pyproject.toml, and met by what is installed."""

from __future__ import annotations

import tomllib
from importlib import metadata
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.version import Version

REPO_ROOT = Path(__file__).resolve().parents[1]
FLOORS = {"h11": "0.16.0", "starlette": "1.3.1"}


def _declared() -> dict[str, Requirement]:
    project = tomllib.loads((REPO_ROOT / "pyproject.toml").read_text())["project"]
    requirements = [Requirement(r) for r in project["dependencies"]]
    return {r.name.lower(): r for r in requirements}


@pytest.mark.parametrize(("package", "floor"), sorted(FLOORS.items()))
def test_a_floor_above_the_vulnerable_releases_is_declared(package: str, floor: str) -> None:
    requirement = _declared().get(package)
    assert requirement is not None, f"{package} has no requirement in pyproject.toml"
    release = Version(floor).release
    just_below = ".".join(str(x) for x in (*release[:-1], release[-1] - 1))
    for old in ("0.1", just_below):
        assert not requirement.specifier.contains(old, prereleases=True), (
            f"{requirement} admits {old}, below the floor {floor}"
        )
    assert requirement.specifier.contains(floor), f"{requirement} refuses the floor {floor}"


@pytest.mark.parametrize(("package", "floor"), sorted(FLOORS.items()))
def test_the_installed_release_meets_the_floor(package: str, floor: str) -> None:
    assert Version(metadata.version(package)) >= Version(floor)
