"""Every command's --help reads right at 80 columns.

* nothing the help text says is swallowed as Rich markup (a ``[table]`` name, a bracket) or cut short
  (``…``), and no line of it breaks in two;
* every option shows a metavar a person reads (FILE, ENDPOINT, SECONDS, ``line|circle``), a flag none:
  never Typer's made-up ``<bool>``, ``<path>``, ``<list[str]>`` nor Click's ``TEXT``, ``INTEGER``;
* ``--json`` means one thing in every command: print JSON to stdout (a flag); ``--json-out FILE`` writes
  it to a file; ``--robots`` is a list of robot ids wherever it is, a count is ``--robot-count``;
* ``fleet launch --help`` groups its options into panels, the common ones first.
"""

from __future__ import annotations

import functools
import inspect
import re
from pathlib import Path
from typing import Any

import pytest
from rich.text import Text
from typer import _click
from typer.core import TyperArgument, TyperOption
from typer.main import get_command
from typer.testing import CliRunner

from zentrack.cli.main import app

ROOT = get_command(app)
ROOT_DIR = Path(__file__).resolve().parents[1]
ENV = {"COLUMNS": "80", "NO_COLOR": "1"}


def commands(group: Any = ROOT, path: tuple[str, ...] = ()) -> list[tuple[tuple[str, ...], Any]]:
    found = [(path, group)]
    for name, sub in sorted(getattr(group, "commands", {}).items()):
        found += commands(sub, (*path, name))
    return found


COMMANDS = commands()
IDS = [" ".join(path) or "zentrack" for path, _ in COMMANDS]


@functools.cache
def help_of(path: tuple[str, ...]) -> str:
    result = CliRunner().invoke(app, [*path, "--help"], env=ENV)
    assert result.exit_code == 0, result.output
    return result.output


def raw_texts(command: Any) -> list[str]:
    """What the help is written from: the command's own text and every option's."""
    texts = [command.help or "", command.short_help or ""]
    texts += [getattr(p, "help", None) or "" for p in command.params]
    return texts


def shown_params(command: Any, path: tuple[str, ...]) -> tuple[Any, list[Any]]:
    """The context and the parameters of ``command`` (``--help`` included), its help drawn: the metavars that
    Typer would make up are settled as the help is drawn (cli/help_format.py)."""
    ctx = _click.Context(command, info_name=path[-1] if path else "zentrack")
    command.get_help(ctx)
    params = [p for p in command.get_params(ctx) if not getattr(p, "hidden", False)]
    return ctx, params


# A table name in a help text, as the user types it in a fleet file: [services], [robots.ros2], [[robots]].
TABLE = re.compile(r"\\?(\[\[?[a-z][a-z0-9_.]*\]?\])")  # escaped (\[services]) or not, as it must show

# What a metavar must not be: a made-up type in angle brackets, or a type's name.
TYPE_NAMES = {"TEXT", "STR", "STRING", "INTEGER", "INT", "FLOAT", "BOOLEAN", "BOOL", "PATH", "FILENAME", "LIST"}
TYPEISH = re.compile(r"<[^>]*>|\blist\[|\bint range\b|\bfloat range\b")


@pytest.mark.parametrize(("path", "command"), COMMANDS, ids=IDS)
def test_help_shows_every_word_it_is_written_with(path: tuple[str, ...], command: Any) -> None:
    shown = help_of(path)
    written = [m.group(1) for text in raw_texts(command) for m in TABLE.finditer(text)]
    for name in written:
        assert name in shown, f"zentrack {' '.join(path)} --help swallows {name} (escape it: \\{name})"
    assert "()" not in shown, f"zentrack {' '.join(path)} --help shows '()', a bracket swallowed:\n{shown}"
    assert "…" not in shown, f"zentrack {' '.join(path)} --help cuts a word or a flag short (…):\n{shown}"
    for text in raw_texts(command):
        # Rich reads [word] as markup and drops it: the words shown must be the words written, no gap left.
        plain = Text.from_markup(text).plain
        assert plain.split() == text.replace("\\[", "[").split(), f"{' '.join(path)}: markup swallowed in {text!r}"
        gaps = [line for line in plain.splitlines() if "  " in line.strip()]
        assert not gaps, f"{' '.join(path)}: a doubled space, where markup was swallowed: {gaps}"


@pytest.mark.parametrize(("path", "command"), COMMANDS, ids=IDS)
def test_help_text_lines_fit_80_columns(path: tuple[str, ...], command: Any) -> None:
    """Rich keeps a docstring's line breaks: a paragraph of several lines reads right only if each fits the
    page (78 columns inside its margins), else every long line breaks in two. A one-line paragraph wraps."""
    for paragraph in inspect.cleandoc(command.help or "").split("\n\n"):
        lines = paragraph.splitlines()
        long = [line for line in lines if len(line) > 78] if len(lines) > 1 else []
        assert not long, f"zentrack {' '.join(path)}: help lines over 78 columns: {long}"


@pytest.mark.parametrize(("path", "command"), COMMANDS, ids=IDS)
def test_every_metavar_is_one_a_person_reads(path: tuple[str, ...], command: Any) -> None:
    shown = help_of(path)
    ctx, params = shown_params(command, path)
    for param in params:
        name = param.opts[0] if param.opts else param.name
        if isinstance(param, TyperArgument):
            metavar = param.metavar or ""
            assert re.fullmatch(r"[A-Z][A-Z_]*", metavar), f"{' '.join(path)} {name}: argument metavar {metavar!r}"
            assert param.display_type_rich(ctx) is None, f"{' '.join(path)} {name}: a type beside {metavar}"
            assert metavar in shown
            continue
        assert isinstance(param, TyperOption), param
        metavar = param.display_type_rich(ctx) or ""
        if param.is_flag:
            assert metavar == "", f"{' '.join(path)} {name}: a flag shows the metavar {metavar!r}"
            continue
        assert metavar, f"{' '.join(path)} {name}: no metavar"
        assert not TYPEISH.search(metavar), f"{' '.join(path)} {name}: type-ish metavar {metavar!r}"
        assert metavar.upper() not in TYPE_NAMES, f"{' '.join(path)} {name}: type-ish metavar {metavar!r}"
        readable = metavar.isupper() or "|" in metavar  # FILE, [HOST:]PORT, M/S²; or the choices, line|circle
        assert readable, f"{' '.join(path)} {name}: metavar {metavar!r} is neither a NAME nor the choices"
    for typeish in ("<bool>", "<path>", "<int>", "<float>", "<str>", "list[str]", " TEXT ", " INTEGER ", " FLOAT "):
        assert typeish not in shown, f"zentrack {' '.join(path)} --help shows {typeish}:\n{shown}"


def options_named(flag: str) -> list[tuple[str, Any]]:
    return [(" ".join(path), p) for path, c in COMMANDS for p in c.params if flag in getattr(p, "opts", ())]


def test_json_prints_and_json_out_writes_in_every_command() -> None:
    """The rule (README, "The command line"): ``--json`` prints JSON to stdout; ``--json-out FILE`` writes it."""
    prints, writes = options_named("--json"), options_named("--json-out")
    assert {"simulate", "log info", "log check", "log recover", "fleet status"} <= {name for name, _ in prints}
    assert {"fleet launch", "compare"} <= {name for name, _ in writes}
    for name, option in prints:
        assert option.is_flag and option.help.startswith("Print"), f"{name} --json: {option.help!r}"
    for name, option in writes:
        assert not option.is_flag and option.metavar == "FILE", f"{name} --json-out"
        assert option.help.startswith("Write") and "file" in option.help, f"{name} --json-out: {option.help!r}"
    readme = " ".join((ROOT_DIR / "README.md").read_text().split())
    assert "`--json` prints JSON to stdout" in readme and "`--json-out FILE` writes it to a file" in readme


def test_robots_is_a_list_of_ids_in_every_command_and_a_count_is_robot_count() -> None:
    lists, counts = options_named("--robots"), options_named("--robot-count")
    assert {"planner", "controller", "robot-sim", "ros2-adapter", "log report"} <= {name for name, _ in lists}
    assert {"fleet launch", "compare"} <= {name for name, _ in counts}
    for name, option in lists:
        assert option.metavar == "IDS" and "comma-separated" in option.help, f"{name} --robots: {option.help!r}"
    for name, option in counts:
        assert option.metavar == "N" and option.type_descriptor.annotation is int, f"{name} --robot-count"


LAUNCH_PANELS = [
    "Arguments", "Fleet", "Clock", "Recording", "Live view", "ROS 2", "Supervision", "Verdict", "Zenoh connection"
]  # fmt: skip


def test_fleet_launch_groups_its_options_into_panels_the_common_ones_first() -> None:
    shown = help_of(("fleet", "launch"))
    panels = re.findall(r"^╭─ (.+?) ─", shown, flags=re.MULTILINE)
    assert panels == LAUNCH_PANELS, panels
    fleet_panel = shown.split("╭─ Fleet ─")[1].split("╰")[0]
    first = re.findall(r"^│ (--[a-z0-9-]+)", fleet_panel, flags=re.MULTILINE)[:4]
    assert first == ["--robot-count", "--path", "--duration", "--json-out"], first
    assert "--help" in fleet_panel  # with the first panel, not in a panel of its own
