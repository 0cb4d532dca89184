"""Every shell command and Python snippet of README.md, docs/ and deploy/README.md runs as written.

The commands are listed, with how each is run, in ``doc_commands.HOW``. The
fast tests here check that the table and the pages agree, that the fleet
files the pages show are files of the repository, and that every command
not run names its reason; the ``system`` tests run each block, in a
working folder with a copy of docs/ and deploy/, against the installed CLI.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from doc_commands import HOW, REPO, DocBlock, DocCommand, DocSnippet, How, doc_blocks, doc_snippets
from fleet_helpers import child_env, free_port, kill_group, signal_group
from support import loopback_session, wait_for
from typer.main import get_command
from typer.testing import CliRunner

from zentrack.cli.main import app
from zentrack.schemas.columnar import COLUMNAR_KINDS
from zentrack.schemas.topics import alive_all
from zentrack.services.logs.reader import McapLog
from zentrack.services.runtime import columnar

BLOCKS = doc_blocks()
COMMANDS = [command for block in BLOCKS for command in block.commands]


def how(command: DocCommand) -> How:
    return HOW[(command.page, command.text)]


def runnable(block: DocBlock) -> bool:
    # A command HOW does not know is reported by the first test below, not at collection.
    return any(HOW.get((c.page, c.text), How(not_run="unknown")).not_run is None for c in block.commands)


# -- the table and the pages agree ---------------------------------------------------------------------------


def test_every_documented_command_has_its_way_of_running() -> None:
    documented = {(c.page, c.text) for c in COMMANDS}
    unknown = sorted(documented - set(HOW))
    stale = sorted(set(HOW) - documented)
    assert not unknown, f"documented commands tests/doc_commands.py's HOW does not know: {unknown}"
    assert not stale, f"HOW names commands no page has (changed or removed): {stale}"


def test_a_command_not_run_says_why_and_runs_nothing_else() -> None:
    for command in COMMANDS:
        entry = how(command)
        if entry.not_run is not None:
            assert len(entry.not_run) > 20, (command, entry.not_run)
            assert entry.run is None and not entry.expect and not entry.files, command


def test_a_command_not_run_as_the_same_as_another_pages_is_run_there() -> None:
    for command in COMMANDS:
        reason = how(command).not_run or ""
        if reason.startswith("the same command as "):
            page = reason.removeprefix("the same command as ").split("'")[0]
            twins = [c for c in COMMANDS if c.page == page and c.text == command.text]
            assert twins and all(how(c).not_run is None for c in twins), (command, reason)


def test_most_documented_commands_run() -> None:
    run = [c for c in COMMANDS if how(c).not_run is None]
    # The exceptions are the set-up of the suite itself, a robot, and another host: a few, never most.
    assert len(run) >= 3 * (len(COMMANDS) - len(run)) // 2, [c.text for c in COMMANDS if how(c).not_run]


def test_a_fleet_file_the_pages_show_whole_is_a_file_of_the_repository() -> None:
    examples = {path.read_text(encoding="utf-8"): path for path in (REPO / "docs" / "examples").glob("*.toml")}
    for page in (REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))):
        text = page.read_text(encoding="utf-8")
        for match in re.finditer(r"^```toml\n(.*?)^```$", text, flags=re.S | re.M):
            body = match.group(1)
            if body.startswith("name = ") and "[[robots]]" in body:  # a whole fleet file, not one table of it
                line = text[: match.start()].count("\n") + 1
                assert body in examples, f"{page.name}:{line} shows a fleet file that is not in docs/examples/"
                mentioned = examples[body].relative_to(REPO).as_posix()
                assert mentioned in text, f"{page.name}:{line} does not say it shows {mentioned}"


def test_every_file_a_command_names_in_docs_examples_exists() -> None:
    for command in COMMANDS:
        for name in re.findall(r"docs/examples/[\w.-]+", command.text):
            assert (REPO / name).is_file(), f"{command.page}:{command.line} names {name}, which does not exist"


# -- running them ---------------------------------------------------------------------------------------------


class _Ports(dict[str, str]):
    """``{port}``, ``{port2}``, ...: a free loopback port each, chosen on first use, the same within a block."""

    def __missing__(self, key: str) -> str:
        self[key] = str(free_port())
        return self[key]


class _BlockRun:
    """One block's commands, in order, in one working folder; every process stopped by its group."""

    def __init__(self, block: DocBlock, folder: Path) -> None:
        self.block, self.folder = block, folder
        self.ports = _Ports()
        self.background: list[tuple[str, subprocess.Popen[bytes], Path]] = []
        self.until_stopped: list[tuple[str, subprocess.Popen[bytes], Path, How]] = []
        self.env = dict(child_env())
        # `. .venv/bin/activate`: the venv's bin (this interpreter's) comes first on PATH.
        self.env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{self.env.get('PATH', '')}"
        self.count = 0

    def text(self, template: str) -> str:
        return re.sub(r"\{(port\d*)\}", lambda m: self.ports[m.group(1)], template)

    def start(self, shell: str, *, cwd: Path) -> tuple[subprocess.Popen[bytes], Path]:
        self.count += 1
        log = self.folder / f".command-{self.count}.log"
        with log.open("wb") as out:
            popen = subprocess.Popen(["bash", "-c", shell], cwd=cwd, stdin=subprocess.DEVNULL, stdout=out,
                                     stderr=subprocess.STDOUT, env=self.env, start_new_session=True)  # fmt: skip
        return popen, log

    def wait_fleet(self, fleet: str, port: str) -> None:
        endpoint = f"tcp/127.0.0.1:{self.text(port)}"
        roles = ("planner", "controller", "robot-sim")

        def up() -> bool:
            for name, popen, log in self.background:
                assert popen.poll() is None, f"{name} ended before its fleet was up:\n{log.read_text()}"
            replies = session.liveliness().get(alive_all(fleet), timeout=1.0)
            alive = {str(r.ok.key_expr).split("/")[3] for r in replies if r.ok}
            return all(role in alive for role in roles)

        with loopback_session(connect=[endpoint]) as session:
            wait_for(up, timeout=60.0, what=f"fleet {fleet}'s services on {endpoint}", interval=0.2)

    def run(self, command: DocCommand) -> None:
        entry = how(command)
        shell = self.text(entry.run or command.text)
        where = f"{command.page}:{command.line}: {shell}"
        cwd = REPO if entry.in_repo else self.folder
        if entry.before is not None:
            self.background.append((self.text(entry.before), *self.start(self.text(entry.before), cwd=cwd)))
        if entry.after_fleet is not None:
            self.wait_fleet(entry.after_fleet[0], entry.after_fleet[1])
        if entry.background or shell.endswith("&"):
            self.background.append((where, *self.start(shell.rstrip("& "), cwd=cwd)))
            return
        popen, log = self.start(shell, cwd=cwd)
        if entry.until_stopped:
            self.until_stopped.append((where, popen, log, entry))
            return
        try:
            code = popen.wait(timeout=entry.timeout)
        except subprocess.TimeoutExpired:
            kill_group(popen)
            raise AssertionError(f"{where} did not finish in {entry.timeout} s:\n{log.read_text()}") from None
        self.check(where, entry, code, log, stopped=False)

    def check(self, where: str, entry: How, code: int, log: Path, *, stopped: bool) -> None:
        output = log.read_text(errors="replace")
        # Stopped by SIGINT, a program may exit 0 or by the signal (130, -2, or 1 from a Python script's traceback).
        allowed = {entry.exit_code, 130, -signal.SIGINT, 1} if stopped else {entry.exit_code}
        assert code in allowed, f"{where} exited {code}, expected {entry.exit_code}:\n{output}"
        for pattern in entry.expect:
            assert re.search(pattern, output), f"{where}: no {pattern!r} in its output:\n{output}"
        for name in entry.files:
            path = self.folder / name
            assert path.exists() and path.stat().st_size > 0, f"{where} did not write {name}:\n{output}"
            if path.suffix == ".mcap":
                with McapLog(path) as recording:  # complete: summary, indexes, footer
                    assert recording.statistics.message_count > 0, f"{where}: {name} holds no message"

    def finish(self) -> None:
        """Wait for the background commands to end, then stop the ones that run until stopped."""
        try:
            for where, popen, log in self.background:
                try:
                    code = popen.wait(timeout=120.0)
                except subprocess.TimeoutExpired:
                    raise AssertionError(f"{where} still running after 120 s:\n{log.read_text()}") from None
                assert code == 0, f"{where} exited {code}:\n{log.read_text()}"
            for where, popen, log, entry in self.until_stopped:
                assert popen.poll() is None, f"{where} ended before it was stopped:\n{log.read_text()}"
                signal_group(popen, signal.SIGINT)
                try:
                    code = popen.wait(timeout=20.0)
                except subprocess.TimeoutExpired:
                    raise AssertionError(f"{where} did not stop within 20 s of SIGINT:\n{log.read_text()}") from None
                self.check(where, entry, code, log, stopped=True)
        finally:
            for popen in [p for _, p, _ in self.background] + [p for _, p, _, _ in self.until_stopped]:
                kill_group(popen)


def working_folder(tmp_path: Path) -> Path:
    folder = tmp_path / "work"
    folder.mkdir()
    shutil.copytree(REPO / "docs", folder / "docs")
    shutil.copytree(REPO / "deploy", folder / "deploy", symlinks=True)
    return folder


@pytest.mark.system
@pytest.mark.timeout(600)
@pytest.mark.parametrize("block", [b for b in BLOCKS if runnable(b)], ids=lambda b: b.name)
def test_a_documented_block_runs(block: DocBlock, tmp_path: Path) -> None:
    folder = working_folder(tmp_path)
    run = _BlockRun(block, folder)
    try:
        for command in block.commands:
            if how(command).not_run is None:
                run.run(command)
    finally:
        run.finish()
    if block.page == "docs/protocol.md":
        visitor = json.loads((folder / "visitor.json").read_text())["robots"]["visitor"]
        assert visitor["final_position_error_m"] < 0.05, visitor  # the outside robot converged onto its path
    if block.page == "docs/comparison.md":
        _compare_rows_equal_the_documented_ones(folder / "docs" / "comparison.json")


CHATTER = {"rms_jerk_angular": 0.05, "final_heading_error_worst_rad": 0.2}
"""Figures of the Xu–Yang law that its bang-bang chatter makes hang on the last bits of floating point (a CPU's
vector unit, numpy's summation order): relative tolerances. Every other figure agrees to 6 digits."""


def _compare_rows_equal_the_documented_ones(generated: Path) -> None:
    """docs/comparison.md's numbers are docs/comparison.json's: the documented command gives that file again."""
    documented = json.loads((REPO / "docs" / "comparison.json").read_text())
    fresh = json.loads(generated.read_text())
    assert len(fresh) == len(documented)
    for new, old in zip(fresh, documented, strict=True):
        assert new.keys() == old.keys(), (new, old)
        for key, value in old.items():
            where = (new["controller"], new["scenario"], key)
            if isinstance(value, float):
                chatter = CHATTER.get(key, 0.0) if new["controller"].startswith("xu-yang") else 0.0
                assert new[key] == pytest.approx(value, rel=max(chatter, 1e-6), abs=1e-9), where
            else:
                assert new[key] == value, where


# -- the Python snippets --------------------------------------------------------------------------------------

SNIPPETS = doc_snippets()
OUTSIDE_ROBOT = "docs/protocol.md"  # the outside robot: docs/examples/outside_robot.py, run by its page's command


@pytest.fixture(scope="module")
def yard_recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """run.mcap as docs/logs.md's first command records it (lockstep, so the same every time)."""
    folder = tmp_path_factory.mktemp("snippets")
    shutil.copytree(REPO / "docs", folder / "docs")
    result = subprocess.run(
        [sys.executable, "-m", "zentrack.cli", "fleet", "launch", "docs/examples/fleet.toml", "--clock", "lockstep",
         "--record", "run.mcap", "--duration", "5"],
        cwd=folder, capture_output=True, text=True, timeout=120, env=child_env(), check=False,
    )  # fmt: skip
    assert result.returncode == 0, result.stdout + result.stderr
    return folder


def test_every_snippet_is_run() -> None:
    pages = {snippet.page for snippet in SNIPPETS}
    assert pages <= {"docs/logs.md", OUTSIDE_ROBOT}, f"a Python snippet on a page no test runs: {pages}"


@pytest.mark.system
@pytest.mark.timeout(120)
@pytest.mark.parametrize("snippet", [s for s in SNIPPETS if s.page != OUTSIDE_ROBOT], ids=lambda s: s.name)
def test_a_documented_snippet_runs(snippet: DocSnippet, yard_recording: Path) -> None:
    started = time.monotonic()
    result = subprocess.run([sys.executable, "-c", snippet.source], cwd=yard_recording, capture_output=True,
                            text=True, timeout=60, env=child_env(), check=False)  # fmt: skip
    assert result.returncode == 0, f"{snippet.name} failed:\n{result.stderr}"
    # Each snippet prints what it read: a snippet that silently reads nothing fails here.
    assert re.search(r"r1\W+\d", result.stdout), f"{snippet.name} printed {result.stdout!r}"
    assert time.monotonic() - started < 60


# -- the Foxglove plot paths of docs/logs.md ------------------------------------------------------------------

JSON_PATH = re.compile(r'`(?P<topic>/derived/yard/errors)\.items\[:\]\{robot_id=="(?P<robot>\w+)"\}\.(?P<field>\w+)`')
COLUMN_PATH = re.compile(r'`"(?P<topic>zentrack/yard/@batch/[\w/-]+)"\.(?P<field>\w+)\[(?P<index>\d+)\]`')


def plot_paths() -> tuple[list[re.Match[str]], list[re.Match[str]]]:
    text = (REPO / "docs" / "logs.md").read_text(encoding="utf-8")
    return list(JSON_PATH.finditer(text)), list(COLUMN_PATH.finditer(text))


def test_logs_md_gives_plot_paths_for_both_kinds_of_channel() -> None:
    json_paths, column_paths = plot_paths()
    assert json_paths and len(column_paths) >= 2, (json_paths, column_paths)


@pytest.mark.system
@pytest.mark.timeout(120)
def test_logs_md_plot_paths_address_the_recorded_channels(yard_recording: Path) -> None:
    json_paths, column_paths = plot_paths()
    with McapLog(yard_recording / "run.mcap") as log:
        topics = {channel.topic: channel for channel in log.channels.values()}
        for path in json_paths:
            channel = topics[path["topic"]]
            assert channel.message_encoding == "json", path.group(0)
            message = next(log.messages([path["topic"]])).message
            items = [i for i in json.loads(message.data)["items"] if i["robot_id"] == path["robot"]]
            assert len(items) == 1 and isinstance(items[0][path["field"]], float), (path.group(0), items)
        for path in column_paths:
            channel = topics[path["topic"]]
            kind = COLUMNAR_KINDS[channel.metadata["kind"]]
            assert f"float64[] {path['field']}" in log.schemas[channel.schema_id].data.decode(), path.group(0)
            columns = columnar.decode(kind, next(log.messages([path["topic"]])).message.data)
            # The doc's index is r1's, the robot its paths are for.
            assert columns.robot_ids[int(path["index"])] == "r1", (path.group(0), columns.robot_ids)
            assert len(columns.column(path["field"])) == len(columns.robot_ids)


NAMED_COMMAND = re.compile(r"(?:^|`)zentrack ([a-z][a-z0-9-]*)(?: ([a-z][a-z0-9-]*))?", flags=re.M)


def test_every_zentrack_command_the_pages_name_exists() -> None:
    """`zentrack <group> <command>` in code, in the prose as in the blocks: a renamed command leaves no stale name."""
    root = get_command(app)
    assert hasattr(root, "commands")
    for page in (REPO / "README.md", *sorted((REPO / "docs").glob("*.md")), REPO / "deploy" / "README.md"):
        for match in NAMED_COMMAND.finditer(page.read_text(encoding="utf-8")):
            group, sub = match.group(1), match.group(2)
            if group not in root.commands:
                continue  # a key (`zentrack/...`), a package (`zentrack.services`) or prose, not a command
            command = root.commands[group]
            subcommands = getattr(command, "commands", None)
            if subcommands is not None and sub is not None:
                where = page.relative_to(REPO)
                assert sub in subcommands, f"{where} names `zentrack {group} {sub}`, which does not exist"


# -- output the pages quote -----------------------------------------------------------------------------------

PAPER_CASES = {"line, A = 1": "line-A1", "circle, A = 1": "circle-A1", "line, A = 5": "line-A5",
               "circle, A = 5": "circle-A5"}  # fmt: skip


def quoted_paper_rows(page: Path) -> dict[str, tuple[str, str]]:
    """The (settle, final position error) cells of a page's table of the paper's cases."""
    rows = {}
    for line in page.read_text(encoding="utf-8").splitlines():
        cells = [c.strip() for c in re.split(r"(?<!\\)\|", line)[1:-1]]
        if cells:
            case = re.sub(r" \(.*?\)", "", cells[0])  # "circle (ω_t = ..., radius 10 m), A = 1"
            if case in PAPER_CASES:
                rows[PAPER_CASES[case]] = (cells[1], cells[2])
    return rows


@pytest.fixture(scope="module")
def paper_cases() -> dict[str, dict[str, float]]:
    result = CliRunner().invoke(app, ["simulate", "--scenario", "paper", "--json"], env={"COLUMNS": "200"})
    assert result.exit_code == 0, result.output
    cases: dict[str, dict[str, float]] = json.loads(result.stdout)["cases"]
    return cases


@pytest.mark.system  # the paper's cases simulated: a second or more, the fast tier stays under a minute
@pytest.mark.parametrize("page", ["README.md", "docs/controller.md"])
def test_the_paper_table_is_what_simulate_prints(page: str, paper_cases: dict[str, dict[str, float]]) -> None:
    cases = paper_cases
    quoted = quoted_paper_rows(REPO / page)
    assert set(quoted) == set(PAPER_CASES.values()), quoted
    for case, (settle, error) in quoted.items():
        assert settle == f"{cases[case]['settle_time_s']:.2f}", (page, case, settle, cases[case])
        assert error == f"{cases[case]['final_position_error_m']:.4f}", (page, case, error, cases[case])


def test_every_markdown_table_of_the_pages_has_as_many_cells_a_row_as_its_header() -> None:
    """GFM splits a row at every unescaped `|`, inside code spans too: `|a|` in a cell must be written `\\|a\\|`."""
    for page in (REPO / "README.md", *sorted((REPO / "docs").glob("*.md")), REPO / "deploy" / "README.md"):
        # Code blocks are blanked, their lines kept, so that the numbers below are the page's.
        text = re.sub(r"^```.*?^```$", lambda m: "\n" * m.group(0).count("\n"), page.read_text(encoding="utf-8"),
                      flags=re.S | re.M)  # fmt: skip
        header: int | None = None
        for number, line in enumerate(text.splitlines(), 1):
            if not line.startswith("|"):
                header = None
                continue
            cells = len(re.split(r"(?<!\\)\|", line.strip())) - 2
            if header is None:
                header = cells
            assert cells == header, f"{page.relative_to(REPO)}:{number}: {cells} cells, the table's header {header}"


HEADLINE_COLUMNS = {
    "settle median of the settled (s)": "settle_time_median_s", "settle worst (s)": "settle_time_worst_s",
    "final pos. error worst (m)": "final_position_error_worst_m", "max \\|a\\| commanded": "max_abs_linear_accel",
    "max \\|β\\| commanded": "max_abs_angular_accel", "steps over the box": "box_exceeded_steps",
    "RMS jerk v (m/s³)": "rms_jerk_linear", "RMS jerk ω (rad/s³)": "rms_jerk_angular",
    "path / reference": "path_length_ratio_median",
}  # fmt: skip


def _agrees(shown: str, value: object) -> bool:
    """A number as a table shows it is ``value`` to the digits shown (half a unit of its last digit)."""
    if not re.fullmatch(r"-?[\d.]+(e-?\d+)?", shown):
        return value is None  # "not settled" and the like: the JSON has no number either
    if not isinstance(value, (int, float)):
        return False
    mantissa = shown.split("e")[0]
    decimals = len(mantissa.split(".")[1]) if "." in mantissa else 0
    exponent = int(shown.split("e")[1]) if "e" in shown else 0
    return abs(float(shown) - value) <= 0.5 * 10.0 ** (exponent - decimals) * (1 + 1e-9)


def test_comparison_md_headline_table_is_comparison_json() -> None:
    text = (REPO / "docs" / "comparison.md").read_text(encoding="utf-8")
    section = text.split("## Headline table\n", 1)[1].split("\n## ", 1)[0]
    table = [line for line in section.splitlines() if line.startswith("|")]
    header = [c.strip() for c in re.split(r"(?<!\\)\|", table[0])[1:-1]]
    rows = {(r["scenario"], r["controller"]): r for r in json.loads((REPO / "docs" / "comparison.json").read_text())}
    assert len(table) - 2 == len(rows), "the headline table has a row for every row of comparison.json"
    for line in table[2:]:
        cells = dict(zip(header, (c.strip() for c in re.split(r"(?<!\\)\|", line)[1:-1]), strict=True))
        row = rows[(cells["scenario"], cells["controller"])]
        assert cells["converged"] == f"{row['converged']}/{row['robots']}", (cells, row)
        assert cells["settled"] == f"{row['settled']}/{row['robots']}", (cells, row)
        for column, key in HEADLINE_COLUMNS.items():
            assert _agrees(cells[column], row[key]), f"{cells['scenario']} {cells['controller']} {column}: " \
                f"the page shows {cells[column]}, comparison.json has {row[key]}"  # fmt: skip
