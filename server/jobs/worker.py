"""A bounded pool of worker threads inside the server process, taking jobs from a :class:`JobQueue`.

Threads, not processes: the model is loaded once and shared (inference does not
change it), and PyTorch releases the GIL while it computes. A graceful stop sets
``stopping`` and puts the running jobs back in the queue at once, as a stop's (not
a crash's); a handler checks ``stopping`` between chunks and ends there. Given back
first, not when the handler's step ends: a step longer than the stop waits for it
(a long chunk, the result's write) left the job ``running`` in the store, and the
next start counted the stop as a crash. A hard kill leaves the job ``running``,
and the next start's ``recover`` deals with it.

The job store can fail under a worker (the disk full, the data directory turned
read-only): a worker then logs it and tries again, and keeps trying to record how a
job ended, so that neither the worker thread nor the job is lost to one error.
"""

from __future__ import annotations

import logging
import threading
import time
import traceback
from collections.abc import Callable

from server.disk import no_room
from server.jobs.queue import Job, JobGone, JobQueue
from server.memory import trim_heap

log = logging.getLogger("server.jobs")
STORE_RETRY_S = 1.0  # between tries of a job store that failed
STOPPED = "the server was stopped while the job ran; it starts again from the beginning"


class Stopping(Exception):
    """The server is shutting down; the job goes back to the queue."""


class WorkerPool:
    def __init__(self, queue: JobQueue, handlers: dict[str, Callable[[Job, WorkerPool], dict]], workers: int = 1):
        self.queue, self.handlers, self.n = queue, handlers, workers
        self.stopping = threading.Event()
        self._wake = threading.Event()
        self._threads: list[threading.Thread] = []
        self._lock = threading.Lock()
        self._running: dict[str, str] = {}  # worker thread's name -> the id of the job it runs
        self._given_back: set[str] = set()  # jobs the stop put back while their worker still ran them

    def start(self) -> None:
        for i in range(self.n):
            t = threading.Thread(target=self._loop, name=f"job-worker-{i}", daemon=True)
            t.start()
            self._threads.append(t)

    def wake(self) -> None:
        self._wake.set()

    def stop(self, timeout: float = 10.0) -> None:
        self.stopping.set()
        self._wake.set()
        with self._lock:
            held = list(self._running.values())
            self._given_back.update(held)
        for job_id in held:  # queued again now: a stop that outlasts the join below is still a stop
            self._record(self.queue.requeue, job_id, STOPPED)
        deadline = time.monotonic() + timeout  # for all the workers together, not each in turn
        for t in self._threads:
            t.join(max(0.0, deadline - time.monotonic()))

    def check(self) -> None:
        """Handlers call this between steps."""
        if self.stopping.is_set():
            raise Stopping()

    def _loop(self) -> None:
        while not self.stopping.is_set():
            try:
                job = self.queue.claim()
            except Exception:  # noqa: BLE001 - the store failed (disk full, read-only): the worker must live on
                log.exception("the job store cannot take a job; trying again in %g s", STORE_RETRY_S)
                self.stopping.wait(STORE_RETRY_S)
                continue
            if job is None:
                self._wake.wait(0.5)
                self._wake.clear()
                continue
            name = threading.current_thread().name
            with self._lock:
                self._running[name] = job.id
            try:
                self._run(job)
            finally:
                with self._lock:
                    self._running.pop(name, None)

    def _run(self, job: Job) -> None:
        handler = self.handlers.get(job.kind)
        try:
            if handler is None:
                raise ValueError(f"no handler for jobs of kind {job.kind!r}")
            result = handler(job, self)
        except Stopping:
            self._record(self.queue.requeue, job.id, STOPPED)  # nothing when the stop gave it back already
        except JobGone:
            if job.id not in self._given_back:
                log.info("job %s was deleted while it ran", job.id)
        except Exception as exc:  # noqa: BLE001 - a job's failure must never take the worker down
            if job.id in self._given_back:  # queued again by the stop; what failed since is the stop's (a closed store)
                log.info("job %s, given back to the queue by the stop, ended with %s", job.id, type(exc).__name__)
                return
            # a ValueError is the video's fault and says so; anything else is the server's, and its message
            # (file paths, internals) is for the server's log, not for whoever reads the job (a remote user too)
            full = no_room(exc)
            if isinstance(exc, ValueError):
                reason = str(exc)
            elif full:  # not the video's fault, and not a bug: the job can run again once there is room
                reason = f"the server ran out of disk space ({full}); upload the video again once its operator has freed some"
            else:
                reason = f"internal error ({type(exc).__name__}); the server's log has the details"
            if not isinstance(exc, ValueError):
                log.error("job %s failed:\n%s", job.id, traceback.format_exc())
            self._record(self.queue.fail, job.id, reason)
        else:
            self._record(self.queue.complete, job.id, result)
        finally:
            trim_heap()

    def _record(self, change, job_id: str, arg) -> None:
        """How the job ended, written to the store; tried again while the store fails. Given up only
        when the server stops: the job is then still ``running``, and the next start's ``recover``
        puts it back."""
        while True:
            try:
                change(job_id, arg)
                return
            except Exception:  # noqa: BLE001
                log.exception("cannot record the end of job %s in the job store; trying again in %g s", job_id, STORE_RETRY_S)
                if self.stopping.wait(STORE_RETRY_S):
                    return
