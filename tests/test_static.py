"""ruff and mypy (strict) over the whole code base, as part of the suite."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.system  # runs ruff and mypy over the repository, tens of seconds

REPO = Path(__file__).resolve().parents[1]


def _tool(name: str) -> list[str]:
    return [sys.executable, "-m", name]


@pytest.mark.timeout(120)
def test_ruff_is_clean() -> None:
    result = subprocess.run(
        [*_tool("ruff"), "check", "schemas", "services", "cli", "tests", "bench"],
        cwd=REPO, capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert result.returncode == 0, result.stdout + result.stderr


@pytest.mark.timeout(300)
def test_mypy_strict_is_clean(tmp_path: Path) -> None:
    # The folders are installed as zentrack.<folder>; mypy needs the same
    # layout on disk, so it checks a tree of links to the sources.
    package = tmp_path / "zentrack"
    package.mkdir()
    for folder in ("schemas", "services", "cli"):
        (package / folder).symlink_to(REPO / folder, target_is_directory=True)
    shutil.copy(REPO / "pyproject.toml", tmp_path / "pyproject.toml")
    # The package, then the benchmarks (scripts that import it), in two runs:
    # mypy takes either a package or files, not both.
    for targets in (["-p", "zentrack"], [str(p) for p in sorted((REPO / "bench").glob("*.py"))]):
        result = subprocess.run(
            [*_tool("mypy"), "--config-file", "pyproject.toml", "--cache-dir", str(tmp_path / ".mypy_cache"), *targets],
            cwd=tmp_path,
            capture_output=True,
            text=True,
            check=False,
        )
        assert result.returncode == 0, result.stdout + result.stderr
