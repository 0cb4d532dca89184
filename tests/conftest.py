"""Fixtures shared by every test module, and the test tiers.

Tiers: a test that starts processes, network namespaces or TLS routers, or
takes seconds, is marked ``system`` (registered in pyproject.toml, where
``--strict-markers`` makes a misspelt marker an error). ``pytest -m "not
system"`` runs the fast tier: unit tests and in-process Zenoh sessions only.
The full suite (plain ``pytest``) runs both. A test without the marker that
starts a process fails, so the fast tier cannot slowly fill with them.
"""

from __future__ import annotations

import signal
import subprocess
from collections.abc import Iterator
from typing import Any

import pytest
import zenoh
from support import loopback_session


class _ProcessInAFastTest(subprocess.Popen[Any]):
    def __new__(cls, *args: Any, **kwargs: Any) -> _ProcessInAFastTest:
        # In __new__, not __init__: no half-made Popen is left for its __del__ and repr to trip over.
        raise AssertionError(f"this test starts a process ({args[0] if args else kwargs.get('args')}): "
                             "mark it @pytest.mark.system")  # fmt: skip


def pytest_configure(config: pytest.Config) -> None:
    # A suite started in a shell's background (`pytest &`, a script's `( ... ) &`) ignores SIGINT, and every
    # process it starts inherits that: a service, a launcher or a start.sh that a test stops with SIGINT would
    # never stop (bash cannot even trap a signal ignored at its start). A handler, unlike SIG_IGN, is reset to
    # the default at exec, so the processes the tests start get SIGINT as a terminal would give it.
    if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    # matplotlib builds its font cache on the first import of its font manager, and the
    # build runs `fc-list`: on a machine whose cache is empty (a fresh CI machine, a new
    # matplotlib release) the first fast test to draw a figure would trip the guard below.
    # Building it here, before any test, keeps that test's verdict independent of the order.
    from matplotlib.font_manager import findfont

    findfont("DejaVu Sans")


@pytest.fixture(autouse=True)
def _fast_tests_start_no_process(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> None:
    # subprocess.run, check_output and Popen all go through subprocess.Popen.
    if request.node.get_closest_marker("system") is None:
        monkeypatch.setattr(subprocess, "Popen", _ProcessInAFastTest)


@pytest.fixture
def session() -> Iterator[zenoh.Session]:
    """A peer session that reaches nobody: it listens on a free loopback port, scouting off; always closed."""
    with loopback_session() as opened:
        yield opened
