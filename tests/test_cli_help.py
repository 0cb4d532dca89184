"""Every command's --help reads right at 80 columns: nothing the help text says is swallowed as Rich markup."""

from __future__ import annotations

import re
from typing import Any

import pytest
from typer.main import get_command
from typer.testing import CliRunner

from zentrack.cli.main import app

ROOT = get_command(app)


def commands(group: Any = ROOT, path: tuple[str, ...] = ()) -> list[tuple[tuple[str, ...], Any]]:
    found = [(path, group)]
    for name, sub in sorted(getattr(group, "commands", {}).items()):
        found += commands(sub, (*path, name))
    return found


def raw_texts(command: Any) -> list[str]:
    """What the help is written from: the command's own text and every option's."""
    texts = [command.help or "", command.short_help or ""]
    texts += [getattr(p, "help", None) or "" for p in command.params]
    return texts


# A table name in a help text, as the user types it in a fleet file: [services], [robots.ros2], [[robots]].
TABLE = re.compile(r"\\?(\[\[?[a-z][a-z0-9_.]*\]?\])")  # escaped (\[services]) or not, as it must show


@pytest.mark.parametrize(("path", "command"), commands(), ids=lambda v: " ".join(v) if isinstance(v, tuple) else "")
def test_help_shows_every_table_name_it_is_written_with(path: tuple[str, ...], command: Any) -> None:
    result = CliRunner().invoke(app, [*path, "--help"], env={"COLUMNS": "80", "NO_COLOR": "1"})
    assert result.exit_code == 0, result.output
    shown = result.output
    written = [m.group(1) for text in raw_texts(command) for m in TABLE.finditer(text)]
    for name in written:
        assert name in shown, f"zentrack {' '.join(path)} --help swallows {name} (escape it: \\{name})"
    assert "()" not in shown, f"zentrack {' '.join(path)} --help shows '()', a bracket swallowed:\n{shown}"
