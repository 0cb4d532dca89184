"""The dependency rules of docs/architecture.md, checked on the source."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


FOLDERS = ("schemas", "services", "cli")
"""The repository's folders that are installed as ``zentrack.<folder>`` (pyproject.toml's package-dir)."""


def package_of(path: Path) -> list[str]:
    """The dotted package a source file belongs to, as the installed name: services/core/x.py is in
    zentrack.services.core, services/core/__init__.py is that package itself."""
    return ["zentrack", *path.relative_to(REPO).parent.parts]


def absolute(path: Path, node: ast.ImportFrom) -> str:
    """The module an ``from ... import`` names, relative ones resolved against the file's package."""
    if not node.level:
        return node.module or ""
    package = package_of(path)
    assert node.level <= len(package), f"{path.relative_to(REPO)}: an import climbs above zentrack"
    base = package[: len(package) - node.level + 1]
    return ".".join([*base, *([node.module] if node.module else [])])


def imported_modules(folder: Path) -> dict[Path, set[str]]:
    """Every module each file imports, by its installed name (relative imports resolved)."""
    found: dict[Path, set[str]] = {}
    for path in folder.rglob("*.py"):
        names: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names.update(alias.name for alias in node.names)
            elif isinstance(node, ast.ImportFrom):
                module = absolute(path, node)
                names.add(module)
                if not node.module:  # from . import x: x is a module of the package
                    names.update(f"{module}.{alias.name}" for alias in node.names)
        found[path] = names
    return found


def source_of(module: str) -> Path | None:
    """The file or folder an installed module name is read from, or None when it is none of the repository's."""
    parts = module.split(".")
    if parts[0] != "zentrack" or len(parts) < 2 or parts[1] not in FOLDERS:
        return None
    base = REPO.joinpath(*parts[1:])
    for candidate in (base.with_suffix(".py"), base / "__init__.py"):
        if candidate.is_file():
            return candidate
    return base


@pytest.mark.parametrize("folder", FOLDERS)
def test_the_package_imports_itself_relatively(folder: str) -> None:
    """Inside the package an import names its folder by dots (``from ..core.pairer import Pairer``), so the
    import graph reads from the files: ``zentrack.services`` is a package-dir mapping a text search cannot follow."""
    for path in (REPO / folder).rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and not node.level:
                assert not (node.module or "").startswith("zentrack"), (
                    f"{path.relative_to(REPO)}:{node.lineno} imports {node.module} absolutely"
                )
            if isinstance(node, ast.Import):
                for alias in node.names:
                    assert not alias.name.startswith("zentrack"), f"{path.relative_to(REPO)}:{node.lineno}"


@pytest.mark.parametrize("folder", FOLDERS)
def test_relative_imports_resolve_to_the_folders(folder: str) -> None:
    """Every relative import names a file or package of the repository: the dots count right."""
    for path, names in imported_modules(REPO / folder).items():
        for name in names:
            source = source_of(name)
            if source is None:
                continue
            if not source.exists():  # from . import name: name may be a function of the package
                parent = source_of(name.rsplit(".", 1)[0])
                assert parent is not None and parent.is_file(), f"{path.relative_to(REPO)}: {name} is nowhere"
                assert name.rsplit(".", 1)[1] in parent.read_text(), f"{path.relative_to(REPO)}: {name} is nowhere"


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
