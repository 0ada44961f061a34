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


# ---------------------------------------------------------------------------- the lock file

LOCK = REPO_ROOT / "requirements-test.lock"


def _locked() -> dict[str, tuple[str, int]]:
    """name -> (pinned version, number of hashes) of every package in the lock file."""
    locked: dict[str, tuple[str, int]] = {}
    name = None
    for line in LOCK.read_text().splitlines():
        text = line.strip()
        if not text or text.startswith("#"):
            continue
        if text.startswith("--hash="):
            if name is not None:
                version, hashes = locked[name]
                locked[name] = (version, hashes + 1)
            continue
        requirement = Requirement(text.rstrip("\\").strip())
        (spec,) = requirement.specifier
        assert spec.operator == "==", f"the lock pins {requirement} loosely"
        name = requirement.name.lower().replace("_", "-")
        locked[name] = (spec.version, 0)
    return locked


def _direct_requirements() -> list[Requirement]:
    project = tomllib.loads((REPO_ROOT / "pyproject.toml").read_text())["project"]
    return [
        Requirement(r)
        for r in (*project["dependencies"], *project["optional-dependencies"]["test"])
    ]


def test_the_lock_pins_every_dependency_with_its_hashes() -> None:
    """make test installs from requirements-test.lock (--require-hashes) and then the project
    without its dependencies: a dependency of pyproject.toml missing from the lock would be
    missing on a fresh machine (`make lock` regenerates it)."""
    locked = _locked()
    assert all(hashes > 0 for _, hashes in locked.values()), "a package without a hash"
    for requirement in _direct_requirements():
        name = requirement.name.lower().replace("_", "-")
        assert name in locked, f"{requirement} is not in {LOCK.name}: run `make lock`"
        assert requirement.specifier.contains(locked[name][0], prereleases=True), (
            f"{LOCK.name} pins {name}=={locked[name][0]}, outside {requirement}: run `make lock`"
        )
    makefile = (REPO_ROOT / "Makefile").read_text()
    assert "--require-hashes -r requirements-test.lock" in makefile
    assert "--no-deps -e ." in makefile
