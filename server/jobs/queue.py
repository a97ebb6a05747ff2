"""The job queue contract: one small interface, so that the embedded SQLite
store can later be swapped for a queue on an existing distributed engine.

A job moves ``queued -> running -> done | failed``. Every change is also an
event with a per-job sequence number, so progress can be replayed in order
(server-sent events) and survives a restart. ``recover`` runs once at start:
a job that was ``running`` when the server died is queued again or, after
``max_attempts`` starts, failed with the reason.
"""

from __future__ import annotations

import abc
from dataclasses import asdict, dataclass, field

STATES = ("queued", "running", "done", "failed")
TERMINAL = ("done", "failed")


class QueueFull(Exception):
    """No room for another job; try again later."""


class JobGone(Exception):
    """The job was deleted while it ran (or a stopping server gave it back to the queue)."""


@dataclass
class Job:
    id: str
    kind: str
    state: str
    created: float
    params: dict = field(default_factory=dict)
    progress: float = 0.0
    stage: str = "queued"
    attempts: int = 0
    started: float | None = None
    finished: float | None = None
    error: str | None = None
    result: dict | None = None

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class Event:
    seq: int
    type: str
    time: float
    data: dict


class JobQueue(abc.ABC):
    """What the server needs of a job store and queue."""

    @abc.abstractmethod
    def submit(self, kind: str, params: dict, job_id: str | None = None, limit: int | None = None) -> Job:
        """Queue a new job (raises :class:`QueueFull` when ``limit`` jobs already wait)."""

    @abc.abstractmethod
    def get(self, job_id: str) -> Job | None: ...

    @abc.abstractmethod
    def list(self, state: str | None = None, limit: int = 100, offset: int = 0) -> list[Job]:
        """Newest first."""

    @abc.abstractmethod
    def delete(self, job_id: str) -> bool: ...

    @abc.abstractmethod
    def claim(self) -> Job | None:
        """The oldest queued job, now ``running`` (atomically), or None."""

    @abc.abstractmethod
    def progress(self, job_id: str, progress: float, stage: str, data: dict | None = None) -> None:
        """Record progress (raises :class:`JobGone` when the job was deleted, or is no longer running)."""

    @abc.abstractmethod
    def complete(self, job_id: str, result: dict) -> None: ...

    @abc.abstractmethod
    def fail(self, job_id: str, reason: str) -> None: ...

    @abc.abstractmethod
    def requeue(self, job_id: str, reason: str) -> None:
        """Put a running job back (a graceful shutdown interrupted it); nothing when it is not running.
        Marked as a stop's, so that ``recover`` does not count it as a crash."""

    @abc.abstractmethod
    def events(self, job_id: str, after: int = 0) -> list[Event]:
        """The job's events with ``seq > after``, in order."""

    @abc.abstractmethod
    def recover(self, max_attempts: int) -> list[Job]:
        """At start: running jobs (the server died under them) back to queued, or failed
        once ``max_attempts`` of their starts ended that way. Starts that a graceful stop
        ended (``requeue``) are not the job's doing and do not count."""

    @abc.abstractmethod
    def counts(self) -> dict[str, int]: ...

    def close(self) -> None:
        pass
