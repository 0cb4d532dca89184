"""The shell commands and Python snippets of README.md, docs/ and deploy/README.md, and how the tests run each.

A documented command is a line of a fenced ``sh`` block (continuation lines
joined, the trailing ``# comment`` cut). ``HOW`` says, for each one by page
and exact text, how ``tests/test_doc_commands.py`` runs it: as written, or
with the few substitutions a test needs (a short ``--duration`` where a
command runs a fleet for long, free loopback ports where it names fixed ones
or another host's address), or not at all, with the reason (a real robot, a
second host). A test fails when a page has a command ``HOW`` does not know
or ``HOW`` names one no page has, so the table and the docs cannot drift.

Each block runs as a unit, its commands in order, in one working folder
that holds a copy of ``docs/`` and ``deploy/`` (so ``docs/examples/...``
resolves, and a command that writes into ``docs/`` writes into the copy).
A documented command ending in ``&`` is started in the background; the block
ends by waiting for those, then stopping commands that run until stopped.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PAGES = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md")), REPO / "deploy" / "README.md"]


@dataclass(frozen=True)
class DocCommand:
    page: str  # relative to the repository
    line: int  # of the command's first line
    text: str  # as documented, without its comment


@dataclass(frozen=True)
class DocBlock:
    page: str
    line: int  # of the opening fence
    commands: tuple[DocCommand, ...]

    @property
    def name(self) -> str:
        return f"{self.page}:{self.line}"


@dataclass(frozen=True)
class DocSnippet:
    page: str
    line: int
    source: str

    @property
    def name(self) -> str:
        return f"{self.page}:{self.line}"


_FENCE = re.compile(r"^```(?P<lang>[a-z0-9]*)\n(?P<body>.*?)^```$", flags=re.S | re.M)
_COMMENT = re.compile(r"\s+#\s.*$|\s+#$")


def _strip_comment(line: str) -> str:
    # A `#` after whitespace starts a comment; no documented command quotes one.
    return _COMMENT.sub("", line).rstrip()


def _commands(page: str, first_line: int, body: str) -> tuple[DocCommand, ...]:
    found: list[DocCommand] = []
    pending: list[str] = []
    start = 0
    for offset, raw in enumerate(body.splitlines()):
        if not pending:
            start = first_line + offset
        if raw.rstrip().endswith("\\"):
            pending.append(raw.rstrip()[:-1].strip())
            continue
        text = " ".join([*pending, _strip_comment(raw).strip()]).strip()
        pending = []
        if text and not text.startswith("#"):
            found.append(DocCommand(page, start, text))
    return tuple(found)


def _fenced(lang: str) -> list[tuple[str, int, str]]:
    blocks = []
    for page in PAGES:
        text = page.read_text(encoding="utf-8")
        name = str(page.relative_to(REPO))
        for match in _FENCE.finditer(text):
            if match.group("lang") == lang:
                blocks.append((name, text[: match.start()].count("\n") + 1, match.group("body")))
    return blocks


def doc_blocks() -> list[DocBlock]:
    """Every fenced ``sh`` block of the documentation, with its commands."""
    return [DocBlock(page, line, _commands(page, line + 1, body)) for page, line, body in _fenced("sh")]


def doc_snippets() -> list[DocSnippet]:
    """Every fenced ``python`` block of the documentation."""
    return [DocSnippet(page, line, body) for page, line, body in _fenced("python")]


@dataclass(frozen=True)
class How:
    """How a test runs one documented command.

    ``run``: the command as run, when it differs from the documented one
    (``{port}``, ``{port2}``: free loopback ports, the same within a block).
    ``not_run``: why it is not run here. ``before``: a command the docs
    assume is running already (a fleet next to which this one runs), started
    in the background first. ``after_fleet``: a fleet (name, port) whose
    services must be up before this command starts. ``background``: started
    and left running while the block goes on (a documented ``&``).
    ``until_stopped``: runs until it is stopped, which the block does with
    SIGINT once its background commands have ended. ``exit_code``: what it
    must exit with; ``expect``: patterns its output must match; ``files``:
    what it must leave in the working folder (an ``.mcap`` must be complete).
    ``in_repo``: runs in the repository instead of the working folder.
    """

    run: str | None = None
    not_run: str | None = None
    before: str | None = None
    after_fleet: tuple[str, str] | None = None
    background: bool = False
    until_stopped: bool = False
    exit_code: int = 0
    expect: tuple[str, ...] = ()
    files: tuple[str, ...] = ()
    in_repo: bool = False
    timeout: float = 120.0


AS_WRITTEN = How()
# The default fleet run by `fleet launch` with no file: 4 robots; 3 s of it is enough to see every service step.
SHORT = "--duration 3"
ROBOT = "needs a ROS 2 robot on the network (CI has none); tests/test_ros2.py runs such a fleet against a stand-in"
SECOND_HOST = "acts on another host of a deployment; tests/test_deploy_netns.py runs a rendered deployment's hosts"

ROBUSTNESS_SWEEPS = (
    "zentrack compare --sets paper --duration 40 --sweep lag=0:0.4:0.1 --sweep latency=0:0.08:0.02 "
    "--sweep odometry_latency=0:0.08:0.04 --sweep jitter=0:0.04:0.02 --sweep position_noise=0:0.02:0.01 "
    "--sweep heading_noise=0:0.02:0.01 --sweep drift=0:0.02:0.01 --sweep slip=0:0.1:0.05 "
    "--json-out docs/robustness.json --plot-dir docs/img"
)

HOW: dict[tuple[str, str], How] = {
    # -- README.md: set up --------------------------------------------------------------------------------
    ("README.md", "python3 -m venv .venv && .venv/bin/pip install -c constraints.txt . && .venv/bin/zentrack fleet "
                  "launch"): How(
        run=f"zentrack fleet launch {SHORT}",  # the install is the suite's own: .ci/run makes .venv from the lock
        expect=(r"r0", r"r3")),
    ("README.md", "python3 -m venv .venv && .venv/bin/pip install -c constraints.txt '.[test]' && "
                  ".venv/bin/python -m pytest"): How(
        not_run="is the suite itself: .ci/run runs exactly this command"),
    ("README.md", '.venv/bin/python -m pytest -m "not system" -n 2'): How(
        # The full suite holds the fast tier; collecting it shows the marker expression selects the unit tests
        # (and that -n, pytest-xdist's, is an option the installed suite knows).
        run='python -m pytest -m "not system" -n 0 --collect-only -q -p no:cacheprovider', in_repo=True,
        expect=(r"\d{3,}/\d+ tests collected \(\d+ deselected\)",)),
    # -- README.md: quick start -----------------------------------------------------------------------------
    ("README.md", ". .venv/bin/activate"): How(not_run="sets PATH; every command here runs with the venv's bin first"),
    ("README.md", "zentrack simulate --json"): How(expect=(r'"settle_time_s"',)),
    ("README.md", "zentrack simulate --law kanayama --json"): How(expect=(r'"settled": true',)),
    ("README.md", "zentrack simulate --path circle --plot circle.png --trace circle.csv"): How(
        files=("circle.png", "circle.csv")),
    ("README.md", "zentrack simulate --scenario paper --plot-dir figures"): How(
        expect=(r"line-A1", r"circle-A5"), files=("figures/paper-line-A1.png",)),
    ("README.md", "zentrack compare --json-out rows.json --plot-dir figures"): How(
        # 200 robots: 47 s
        run="zentrack compare --json-out rows.json --plot-dir figures --robot-count 3 --duration 6 --hold 1",
        files=("rows.json",)),
    ("README.md", "zentrack fleet launch --robot-count 10 --path mixed --duration 30 --json-out run.json"): How(
        run="zentrack fleet launch --robot-count 10 --path mixed --duration 3 --json-out run.json",
        files=("run.json",)),
    ("README.md", "zentrack fleet launch docs/examples/fleet.toml --clock lockstep --record run.mcap"): How(
        run="zentrack fleet launch docs/examples/fleet.toml --clock lockstep --record run.mcap --duration 5",
        expect=(r"r1", r"r3"), files=("run.mcap",)),
    ("README.md", "zentrack fleet launch --foxglove 8765"): How(
        not_run="the same command as docs/foxglove.md's first block, which runs it"),
    ("README.md", "zentrack simulate --fleet docs/examples/fleet.toml --robot r3"): How(expect=(r"r3",)),
    ("README.md", "zentrack fleet launch --restart never"): How(run=f"zentrack fleet launch --restart never {SHORT}"),
    ("README.md", "zentrack log report run.mcap --out report/"): How(
        files=("report/metrics.md", "report/metrics.json")),
    ("README.md", "zentrack log check run.mcap"): AS_WRITTEN,
    ("README.md", "zentrack fleet launch --listen tcp/0.0.0.0:7447"): How(
        run="zentrack fleet launch --listen tcp/127.0.0.1:{port} --duration 12", background=True),
    ("README.md", "zentrack fleet status --connect tcp/127.0.0.1:7447"): How(
        run="zentrack fleet status --connect tcp/127.0.0.1:{port}", after_fleet=("demo", "{port}"),
        expect=(r"controller", r"planner", r"robot-sim")),
    ("README.md", "zentrack mission send r0 --goto 40,10,90 --connect tcp/127.0.0.1:7447"): How(
        run="zentrack mission send r0 --goto 40,10,90 --connect tcp/127.0.0.1:{port}", after_fleet=("demo", "{port}"),
        expect=(r"r0: goto accepted as m1",)),
    ("README.md", "zentrack mission status --connect tcp/127.0.0.1:7447"): How(
        run="zentrack mission status --connect tcp/127.0.0.1:{port}", after_fleet=("demo", "{port}"),
        expect=(r"r0", r"goto", r"active")),
    ("README.md", "zentrack fleet launch docs/examples/ros2_fleet.toml --ros2-connect tcp/ROBOT:7447"): How(
        not_run=ROBOT),
    ("README.md", "zentrack --help"): How(expect=(r"fleet", r"simulate", r"log")),
    # -- docs/controller.md ---------------------------------------------------------------------------------
    ("docs/controller.md", "zentrack simulate --fleet docs/examples/missions.toml --duration 60"): How(
        expect=(r"r1", r"r2", r"r3")),
    # -- docs/comparison.md ---------------------------------------------------------------------------------
    ("docs/comparison.md", "zentrack compare --json-out docs/comparison.json --plot-dir docs/img"): How(
        files=("docs/comparison.json",), timeout=240.0),  # the page's tables are checked against this JSON
    # -- docs/robustness.md ---------------------------------------------------------------------------------
    ("docs/robustness.md", "zentrack compare --sets paper,random --model lag=0.2,latency=0.04,position_noise=0.01,"
                           "heading_noise=0.01 --json-out docs/robustness-base.json"): How(
        # 60 s of 200 robots and the paper's cases, six laws: 45 s; the page's table is checked against the JSON
        run="zentrack compare --sets paper,random --model lag=0.2,latency=0.04,position_noise=0.01,heading_noise=0.01"
            " --robot-count 3 --duration 11 --hold 1 --json-out docs/robustness-base.json",
        expect=(r"xu-yang-predicted",), files=("docs/robustness-base.json",)),
    ("docs/robustness.md", ROBUSTNESS_SWEEPS): How(
        # 28 values of 8 effects, 40 s each: 15 min; one effect at two values shows the command and its figure
        run="zentrack compare --sets paper --duration 11 --hold 1 --sweep lag=0:0.2:0.2 "
            "--json-out docs/robustness.json --plot-dir docs/img",
        files=("docs/robustness.json", "docs/img/robustness-lag.png")),
    # -- docs/foxglove.md -----------------------------------------------------------------------------------
    ("docs/foxglove.md", "zentrack fleet launch --foxglove 8765"): How(
        run=f"zentrack fleet launch --foxglove 127.0.0.1:{{port}} {SHORT}"),
    ("docs/foxglove.md", "zentrack fleet launch docs/examples/fleet.toml --foxglove 0.0.0.0:8765 --record run.mcap"):
        How(run=f"zentrack fleet launch docs/examples/fleet.toml --foxglove 127.0.0.1:{{port}} --record run.mcap "
                f"{SHORT}", files=("run.mcap",)),
    ("docs/foxglove.md", "zentrack viewer --fleet docs/examples/fleet.toml --connect tcp/10.0.0.1:7447"): How(
        before="zentrack fleet launch docs/examples/fleet.toml --listen tcp/127.0.0.1:{port2} --duration 6",
        after_fleet=("yard", "{port2}"), until_stopped=True,
        run="zentrack viewer --fleet docs/examples/fleet.toml --connect tcp/127.0.0.1:{port2} "
            "--foxglove 127.0.0.1:{port3}"),
    ("docs/foxglove.md", "zentrack fleet launch docs/examples/fleet.toml --foxglove 8765 --foxglove-publish"): How(
        run=f"zentrack fleet launch docs/examples/fleet.toml --foxglove 127.0.0.1:{{port}} --foxglove-publish "
            f"{SHORT}"),
    ("docs/foxglove.md",
     "zentrack viewer --fleet docs/examples/fleet.toml --foxglove 8765 --foxglove-publish --connect tcp/10.0.0.1:7447"):
        How(before="zentrack fleet launch docs/examples/fleet.toml --listen tcp/127.0.0.1:{port2} --duration 6",
            after_fleet=("yard", "{port2}"), until_stopped=True,
            run="zentrack viewer --fleet docs/examples/fleet.toml --connect tcp/127.0.0.1:{port2} "
                "--foxglove 127.0.0.1:{port3} --foxglove-publish"),
    ("docs/foxglove.md", "zentrack viewer --fleet docs/examples/fleet.toml --layout my-layout.json"): How(
        files=("my-layout.json",)),
    # -- docs/logs.md ---------------------------------------------------------------------------------------
    ("docs/logs.md", "zentrack fleet launch docs/examples/fleet.toml --clock lockstep --record run.mcap"): How(
        run="zentrack fleet launch docs/examples/fleet.toml --clock lockstep --record run.mcap --duration 5",
        files=("run.mcap",)),
    ("docs/logs.md", "zentrack log info run.mcap"): How(expect=(r"fleet 'yard' \(lockstep\)", r"OdometryColumns")),
    ("docs/logs.md", "zentrack log report run.mcap --out report/"): How(
        files=("report/metrics.md", "report/metrics.json")),
    ("docs/logs.md", "zentrack log check run.mcap --A 5"): How(exit_code=1),
    ("docs/logs.md", "zentrack log replay run.mcap --speed 2 --connect tcp/127.0.0.1:7447"): How(
        run="zentrack log replay run.mcap --speed 2 --connect tcp/127.0.0.1:{port}", expect=(r"replayed \d+ of \d+",)),
    ("docs/logs.md", "zentrack log recover cut.mcap -o fixed.mcap"): How(
        # A recording cut short, as a kill -9 leaves it: the one above without its last 200 bytes (its footer
        # and the end of its summary), so that every chunk is whole however the recorder cut them.
        run="head -c -200 run.mcap > cut.mcap && zentrack log recover cut.mcap -o fixed.mcap",
        files=("fixed.mcap",)),
    ("docs/logs.md", "zentrack recorder --out yard.mcap --fleet docs/examples/fleet.toml --clock real-time --connect "
                     "tcp/10.0.0.1:7447"): How(
        before="zentrack fleet launch docs/examples/fleet.toml --listen tcp/127.0.0.1:{port} --duration 6",
        after_fleet=("yard", "{port}"), until_stopped=True, files=("yard.mcap",),
        run="zentrack recorder --out yard.mcap --fleet docs/examples/fleet.toml --clock real-time "
            "--connect tcp/127.0.0.1:{port}"),
    # -- docs/protocol.md -----------------------------------------------------------------------------------
    ("docs/protocol.md", "zentrack fleet launch docs/examples/visitor.toml --listen tcp/127.0.0.1:7447 --duration 20 "
                         "&"): How(
        run="zentrack fleet launch docs/examples/visitor.toml --listen tcp/127.0.0.1:{port} --duration 12 "
            "--json-out visitor.json",
        background=True, files=("visitor.json",)),
    ("docs/protocol.md", "python docs/examples/outside_robot.py tcp/127.0.0.1:7447 demo visitor"): How(
        run="python docs/examples/outside_robot.py tcp/127.0.0.1:{port} demo visitor", until_stopped=True),
    # -- docs/ros2.md ---------------------------------------------------------------------------------------
    ("docs/ros2.md", "zentrack fleet launch docs/examples/ros2_fleet.toml --ros2-connect tcp/ROBOT:7447 --duration 60"):
        How(not_run=ROBOT),
    ("docs/ros2.md", "zentrack fleet launch docs/examples/ros2_yard.toml --ros2-connect tcp/192.168.1.20:7447 "
                     "--duration 60 --record yard.mcap"): How(not_run=ROBOT),
    ("docs/ros2.md", "zentrack fleet status --connect tcp/127.0.0.1:7447"): How(
        not_run="asks the ROS 2 fleet of the command above (" + ROBOT + ")"),
    # -- deploy/README.md -----------------------------------------------------------------------------------
    ("deploy/README.md", "useradd --system --home-dir /etc/zentrack --shell /usr/sbin/nologin zentrack"): How(
        not_run=SECOND_HOST),
    ("deploy/README.md", "rsync -a out/host-b/ host-b:/etc/zentrack/"): How(not_run=SECOND_HOST),
    ("deploy/README.md", "ssh host-b 'chown -R zentrack: /etc/zentrack && cp /etc/zentrack/systemd/*.service "
                         "/etc/systemd/system/ && systemctl daemon-reload && systemctl enable --now zentrack-router "
                         "zentrack-robot-sim'"): How(not_run=SECOND_HOST),
    ("deploy/README.md", "deploy/make-certs.sh /etc/zentrack/certs router-a=DNS:host-a,DNS:localhost,IP:127.0.0.1 "
                         "router-b=DNS:host-b,DNS:localhost,IP:127.0.0.1 planner controller robot-sim"): How(
        run="deploy/make-certs.sh certs router-a=DNS:host-a,DNS:localhost,IP:127.0.0.1 "
            "router-b=DNS:host-b,DNS:localhost,IP:127.0.0.1 planner controller robot-sim",
        files=("certs/ca.pem", "certs/planner.pem")),
    ("deploy/README.md", "cd /etc/zentrack"): How(not_run=SECOND_HOST),
    ("deploy/README.md", "zentrack router --zenoh-config mtls/router-b.json5"): How(not_run=SECOND_HOST),
    ("deploy/README.md", "zentrack robot-sim --fleet fleet.toml --zenoh-mode client --zenoh-config "
                         "mtls/robot-sim.json5"): How(not_run=SECOND_HOST),
}  # fmt: skip
