"""The planner's answers to missions, sent from a thread of their own once the journal has them on disk.

A mission is given in the reference loop, at the step it takes effect; what
follows it waits on the disk (``journal.Journal.sync``: an ``fsync``, a few
milliseconds, and on a busy disk up to a second). Done in the loop, that
wait held up every robot's next reference. Here the loop hands each step's
journal lines, replies and mission states to this thread and goes on; the
thread writes and syncs them, all that has gathered at once, and only then
replies and publishes, so no sender hears "accepted" before its mission is
durable, and the references never wait on the disk.
"""

from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Callable
from dataclasses import dataclass, field

import zenoh

from ...schemas.missions import JournalEntry, MissionReply, MissionStatus
from ..runtime.robot_events import RobotEvents
from .journal import Journal

log = logging.getLogger("zentrack.planner")

TOLD_EVERY_S = 10.0
"""s: each kind of mission answer is logged robot by robot for the first few in this long, then as one line
with the count (an operator sending 100 missions a second would bury the log; the journal, the mission
states and the recording keep every one)."""


@dataclass
class Answers:
    """One step's outcome of missions: what to journal, whom to answer, which states to publish."""

    step: int
    entries: list[JournalEntry] = field(default_factory=list)
    replies: list[tuple[zenoh.Query, MissionReply]] = field(default_factory=list)
    statuses: list[MissionStatus] = field(default_factory=list)


class Replier:
    """The thread that makes each step's missions durable, then answers and publishes them."""

    def __init__(
        self,
        journal: Journal | None,
        reply: Callable[[zenoh.Query, MissionReply], None],
        publish: Callable[[list[MissionStatus]], None],
        on_journal_failure: Callable[[], None],
    ) -> None:
        self.journal = journal
        self._reply, self._publish, self._failed = reply, publish, on_journal_failure
        self.events = RobotEvents(log, interval=TOLD_EVERY_S)
        self._queue: queue.SimpleQueue[Answers | None] = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._run, name="mission-replies", daemon=True)
        self._thread.start()

    def put(self, answers: Answers) -> None:
        if answers.entries or answers.replies or answers.statuses:
            self._queue.put(answers)

    def close(self, timeout: float = 5.0) -> None:
        """Answer what is queued, then stop (the journal stays open: its owner closes it)."""
        self._queue.put(None)
        self._thread.join(timeout)
        self.events.flush()

    def _run(self) -> None:
        stopping = False
        while not stopping:
            batch = [self._queue.get()]
            while True:  # all that gathered while the last batch was on its way to disk: one sync
                try:
                    batch.append(self._queue.get_nowait())
                except queue.Empty:
                    break
            stopping = None in batch
            work = [answers for answers in batch if answers is not None]
            try:
                self._answer(work)
            except Exception as exc:  # a reply or a put to a closing session: the missions stand
                log.warning("mission replies failed: %s", exc)

    def _answer(self, work: list[Answers]) -> None:
        if self.journal is not None and any(answers.entries for answers in work):
            for answers in work:
                for entry in answers.entries:
                    self.journal.add(entry)
            try:
                self.journal.sync()  # on disk before anyone hears "accepted"
            except OSError as exc:
                self._failed()
                log.error("mission journal %s: %s: these missions hold but a restart would lose them",
                          self.journal.path, exc)  # fmt: skip
        for answers in work:
            for query, reply in answers.replies:
                try:
                    self._reply(query, reply)
                except Exception as exc:  # the sender may have gone: the mission stands
                    log.warning("mission reply to %s failed: %s", reply.robot, exc)
                if reply.accepted:
                    self.events.tell(logging.INFO, f": {reply.kind} mission accepted", [reply.robot])
                else:
                    self.events.tell(logging.WARNING, f": mission refused ({reply.reason.split(':')[0]})",
                                     [reply.robot])  # fmt: skip
            self._publish(answers.statuses)
        self.events.flush(due_only=True)
