"""constraints.txt, the lock of the test environment, agrees with pyproject.toml.

The README's commands install with ``-c constraints.txt``; a dependency added to
pyproject.toml without regenerating the lock (``.ci/lock``) would install unpinned,
and a pin outside pyproject.toml's range would make the install fail. Both are
caught here, in the fast tier, from the two files alone.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
from packaging.markers import default_environment
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - the backport on 3.10
    import tomli as tomllib

REPO = Path(__file__).resolve().parents[1]
PYTHONS = ("3.10", "3.11", "3.12", "3.13")


def _project() -> dict[str, object]:
    with (REPO / "pyproject.toml").open("rb") as file:
        project: dict[str, object] = tomllib.load(file)["project"]
    return project


def _requirements() -> list[Requirement]:
    project = _project()
    extras = project["optional-dependencies"]
    assert isinstance(extras, dict)
    dependencies = project["dependencies"]
    assert isinstance(dependencies, list)
    return [Requirement(line) for line in [*dependencies, *extras["test"]]]


def _pins() -> list[Requirement]:
    pins = []
    for raw in (REPO / "constraints.txt").read_text(encoding="utf-8").splitlines():
        line = raw.split("#", 1)[0].strip()
        if line:
            pins.append(Requirement(line))
    return pins


def _environment(python: str) -> dict[str, str]:
    environment = dict(default_environment())
    environment.update(python_version=python, python_full_version=f"{python}.0", sys_platform="linux")
    return environment


def _pinned_for(python: str) -> dict[str, Version]:
    """The lock as pip reads it on ``python``: one exact version a package."""
    pinned: dict[str, Version] = {}
    for pin in _pins():
        if pin.marker is not None and not pin.marker.evaluate(_environment(python)):
            continue
        (specifier,) = pin.specifier
        assert specifier.operator == "==", f"{pin}: the lock pins exact versions"
        name = canonicalize_name(pin.name)
        assert name not in pinned, f"{pin.name} is pinned twice for Python {python}"
        pinned[name] = Version(specifier.version)
    return pinned


@pytest.mark.parametrize("python", PYTHONS)
def test_every_requirement_is_locked_within_its_range(python: str) -> None:
    pinned = _pinned_for(python)
    for requirement in _requirements():
        if requirement.marker is not None and not requirement.marker.evaluate(_environment(python)):
            continue
        name = canonicalize_name(requirement.name)
        assert name in pinned, f"{requirement.name} is not in constraints.txt: run .ci/lock"
        assert requirement.specifier.contains(pinned[name], prereleases=True), (
            f"constraints.txt pins {requirement.name}=={pinned[name]}, outside pyproject.toml's "
            f"'{requirement.specifier}': run .ci/lock"
        )


def test_the_checkers_are_pinned_exactly() -> None:
    # mypy's and ruff's rules change between releases: the suite asserts their verdicts.
    checkers = {canonicalize_name(r.name): r for r in _requirements() if canonicalize_name(r.name) in {"mypy", "ruff"}}
    assert set(checkers) == {"mypy", "ruff"}
    for requirement in checkers.values():
        (specifier,) = requirement.specifier
        assert specifier.operator == "==", f"{requirement}: pin the checker exactly"


def test_the_readme_and_ci_install_from_the_lock() -> None:
    readme = (REPO / "README.md").read_text(encoding="utf-8")
    ci = (REPO / ".ci" / "run").read_text(encoding="utf-8")
    venv = "python3 -m venv .venv && .venv/bin/pip install -c constraints.txt"
    test_command = f"{venv} '.[test]' && .venv/bin/python -m pytest"
    assert test_command in readme
    assert test_command in ci
    assert f"{venv} . && .venv/bin/zentrack fleet launch" in readme
