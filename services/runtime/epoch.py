"""The fleet's epoch without typing it on every host: the planner answers it, the others ask it at start.

In real time every path starts at the fleet's *epoch* (a Unix time). A
planner answers it on ``zentrack/<fleet>/@epoch`` (a queryable, ``EpochAnswer``
JSON). Started without ``--epoch``, a planner first asks that key (another
planner's answer, e.g. the one it replaces) and otherwise picks now + its start
delay; a robot-sim or recorder without ``--epoch`` asks until a planner answers,
for at most ``startup_timeout``. An explicit ``--epoch`` always wins.
``choose_epoch`` is the decision, the rest its Zenoh side.
"""

from __future__ import annotations

import logging
import threading
import time

import msgspec
import zenoh

from ...schemas.errors import ZentrackError
from ...schemas.messages import EpochAnswer
from ...schemas.topics import epoch_key
from .transport import JSON

log = logging.getLogger("zentrack.epoch")

ASK_TIMEOUT_S = 1.0
"""How long one query waits for answers: a planner across two router hops answers in milliseconds."""
ASK_INTERVAL_S = 0.5
DEFAULT_START_DELAY_S = 3.0
"""A planner's default time from its start to the paths' epoch, when it finds none to join."""

_decode = msgspec.json.Decoder(EpochAnswer).decode


class NoEpochError(ZentrackError):
    """No planner answered the fleet's epoch in time."""


class StoppedWaiting(Exception):  # noqa: N818 - not an error: SIGINT or SIGTERM came first
    """A stop signal arrived while the service waited for the epoch."""


def choose_epoch(given: float | None, answered: list[float], *, now: float, start_delay: float | None) -> float | None:
    """The epoch a service uses: ``given`` (--epoch) first, else the earliest answer heard, else for a planner
    (``start_delay`` not None) now + its start delay; None: a follower that must ask again."""
    if given is not None:
        return given
    if answered:
        return min(answered)  # several planners answering different epochs: all followers pick the same one
    return None if start_delay is None else now + start_delay


def ask_epoch(session: zenoh.Session, fleet: str, *, timeout: float = ASK_TIMEOUT_S) -> list[float]:
    """The epochs the planners of ``fleet`` answer now (empty: none is up, or none is reachable)."""
    found = []
    # Every planner's answer, none merged away: a sharded fleet has several planners on the one key, and
    # the default (one best-matching queryable, replies consolidated by key) would hide all but one of
    # them, so two planners with different epochs could not be noticed, nor the earliest chosen.
    replies = session.get(
        epoch_key(fleet),
        target=zenoh.QueryTarget.ALL,
        consolidation=zenoh.ConsolidationMode.NONE,
        timeout=timeout,
    )
    for reply in replies:
        if reply.ok is None:
            continue
        try:
            found.append(_decode(reply.ok.payload.to_bytes()).epoch)
        except (msgspec.DecodeError, msgspec.ValidationError) as exc:
            log.warning("ignoring an epoch answer that does not decode: %s", exc)
    if len(set(found)) > 1:
        log.warning("planners answer different epochs %s: using the earliest", sorted(found))
    return found


def planner_epoch(session: zenoh.Session, fleet: str, *, given: float | None, start_delay: float) -> float:
    """A planner's epoch: ``given``, another planner's, or now + ``start_delay``."""
    answered = [] if given is not None else ask_epoch(session, fleet)
    epoch = choose_epoch(given, answered, now=time.time(), start_delay=start_delay)
    assert epoch is not None
    origin = "--epoch" if given is not None else "joined a planner's" if answered else f"now + {start_delay:g} s"
    log.info("epoch %r (%s)", epoch, origin)
    return epoch


def follower_epoch(
    session: zenoh.Session, fleet: str, *, given: float | None, timeout: float, stop: threading.Event | None = None
) -> float:
    """A robot-sim's or recorder's epoch: ``given``, else a planner's answer, asked until ``timeout``."""
    deadline = time.monotonic() + timeout
    waited = False
    while True:
        answered = [] if given is not None else ask_epoch(session, fleet)
        epoch = choose_epoch(given, answered, now=time.time(), start_delay=None)
        if epoch is not None:
            log.info("epoch %r (%s)", epoch, "--epoch" if given is not None else "from the planner")
            return epoch
        if stop is not None and stop.is_set():
            raise StoppedWaiting
        if time.monotonic() >= deadline:
            raise NoEpochError(
                f"no planner answered {epoch_key(fleet)} within {timeout:g} s: start the fleet's planner "
                "(any host), or give --epoch"
            )
        if not waited:
            log.info("waiting for a planner to answer %s", epoch_key(fleet))
            waited = True
        if stop is not None:
            stop.wait(ASK_INTERVAL_S)
        else:
            time.sleep(ASK_INTERVAL_S)


def declare_epoch_queryable(session: zenoh.Session, fleet: str, epoch: float, sender: str) -> zenoh.Queryable[None]:
    """The planner's answer to every ask, for as long as it runs."""
    payload = msgspec.json.encode(EpochAnswer(epoch=epoch, sender=sender))

    def answer(query: zenoh.Query) -> None:
        try:
            query.reply(query.key_expr, payload, encoding=JSON)
        except Exception as exc:  # an answer must never take the planner down
            log.warning("epoch query failed: %s", exc)

    return session.declare_queryable(epoch_key(fleet), answer)
