"""The dependency rules of docs/architecture.md, checked on the source."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def imported_modules(folder: Path) -> dict[Path, set[str]]:
    found: dict[Path, set[str]] = {}
    for path in folder.rglob("*.py"):
        names: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names.update(alias.name for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.module:
                names.add(node.module)
        found[path] = names
    return found


@pytest.mark.parametrize(
    ("folder", "forbidden"),
    [
        ("services/core", ("zentrack.services.", "zentrack.cli", "zenoh", "mcap", "typer", "matplotlib")),
        ("schemas", ("zentrack.services", "zentrack.cli", "zenoh", "numpy", "mcap", "typer")),
    ],
)
def test_layer_imports_nothing_above_it(folder: str, forbidden: tuple[str, ...]) -> None:
    for path, names in imported_modules(REPO / folder).items():
        for name in names:
            if name.startswith("zentrack.services.core"):
                continue
            assert not name.startswith(forbidden), f"{path.relative_to(REPO)} imports {name}"


def test_services_never_import_the_cli() -> None:
    for path, names in imported_modules(REPO / "services").items():
        assert not any(n.startswith("zentrack.cli") for n in names), f"{path.relative_to(REPO)} imports the CLI"


SERVICES = ("planner", "controller", "robot_sim", "recorder", "ros2", "viewer")
SUPPORT = ("core", "runtime", "fleet", "deploy", "logs")
"""The folders of ``services/`` that are no service: the maths, what the nodes share, running a fleet,
deploying it over hosts, the recordings. docs/architecture.md's map holds each."""


def test_every_folder_of_services_is_a_service_or_a_support_package() -> None:
    """A new folder is held to a rule: a service's (logic.py + node.py, no Zenoh in the logic) or named here."""
    folders = {p.parent.name for p in (REPO / "services").glob("*/__init__.py")}
    assert folders == set(SERVICES) | set(SUPPORT), folders ^ (set(SERVICES) | set(SUPPORT))
    assert not set(SERVICES) & set(SUPPORT)
    architecture = (REPO / "docs" / "architecture.md").read_text()
    for folder in sorted(folders):
        assert f"  {folder}/ " in architecture, f"docs/architecture.md's map has no services/{folder}/"


@pytest.mark.parametrize("service", SERVICES)
def test_a_service_is_a_logic_module_and_a_node(service: str) -> None:
    """Each service folder holds its decisions (``logic.py``) apart from its Zenoh node (``node.py``)."""
    folder = REPO / "services" / service
    assert (folder / "logic.py").is_file() and (folder / "node.py").is_file()


@pytest.mark.system
@pytest.mark.parametrize("service", SERVICES)
def test_a_service_logic_runs_without_zenoh(service: str) -> None:
    """Importing a service's logic, and everything it imports, loads no Zenoh: unit tests and benchmarks
    drive it with no session. Checked in a fresh interpreter, so a transitive import counts too."""
    module = f"zentrack.services.{service}.logic"
    probe = f"import sys, {module}; print(sorted(m for m in sys.modules if m == 'zenoh' or m.startswith('zenoh.')))"
    result = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=False, timeout=60)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "[]", f"{module} loads {result.stdout.strip()}"


def test_every_package_folder_is_installed() -> None:
    """A folder with an ``__init__.py`` that pyproject.toml does not list is left out of a non-editable install."""
    import msgspec

    listed = set(msgspec.toml.decode((REPO / "pyproject.toml").read_bytes())["tool"]["setuptools"]["packages"])
    for top in ("schemas", "services", "cli"):
        for init in (REPO / top).rglob("__init__.py"):
            package = ".".join(("zentrack", *init.parent.relative_to(REPO).parts))
            assert package in listed, f"{package} is missing from [tool.setuptools] packages"
