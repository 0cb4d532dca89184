"""Fixtures shared by every test module, and the test tiers.

Tiers: a test that starts processes, network namespaces or TLS routers, or
takes seconds, is marked ``system`` (registered in pyproject.toml, where
``--strict-markers`` makes a misspelt marker an error). ``pytest -m "not
system"`` runs the fast tier: unit tests and in-process Zenoh sessions only.
The full suite (plain ``pytest``) runs both.
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest
import zenoh
from support import loopback_session


@pytest.fixture
def session() -> Iterator[zenoh.Session]:
    """A peer session that reaches nobody: it listens on a free loopback port, scouting off; always closed."""
    with loopback_session() as opened:
        yield opened
