"""The server's stored state when things go wrong under it: the job store failing under a worker
(a full disk, a data directory turned read-only), a full disk at an upload or a result, an
upload removed from disk behind the server's back, the files a kill leaves, a job database
that is corrupt or from a newer server."""

from __future__ import annotations

import logging
import threading

from server_helpers import wait_for

from server.jobs.sqlite import SQLiteJobQueue
from server.jobs.worker import WorkerPool


def _writes(queue: SQLiteJobQueue, on: bool) -> None:
    """Let the store's connection write, or not: every write then fails as on a file system
    remounted read-only (SQLite's own query_only switch, on the queue's real connection)."""
    with queue._lock:
        queue._db.execute(f"PRAGMA query_only = {0 if on else 1}")


def test_a_worker_outlives_a_job_store_that_fails_under_it(tmp_path, caplog):
    queue = SQLiteJobQueue(tmp_path / "jobs.sqlite3")
    ran = threading.Event()

    def store_fails_meanwhile(job, pool):
        _writes(queue, False)  # the disk fills (or turns read-only) while the job runs
        ran.set()
        return {"frames": 1}

    pool = WorkerPool(queue, {"a": store_fails_meanwhile, "b": lambda job, pool: {"frames": 2}})
    a, b = queue.submit("a", {}), queue.submit("b", {})
    with caplog.at_level(logging.ERROR, logger="server.jobs"):
        pool.start()
        try:
            assert ran.wait(60)
            (worker,) = pool._threads
            wait_for(lambda: "cannot record the end of job" in caplog.text or not worker.is_alive(), "the failed write")
            assert worker.is_alive()  # it died here, and every later job waited for ever
            assert queue.get(a.id).state == "running"  # not recorded yet, not lost either
            _writes(queue, True)  # the operator frees the disk
            wait_for(lambda: queue.get(b.id).state == "done", "the next job done", limit=60)
            assert queue.get(a.id).state == "done" and queue.get(a.id).result == {"frames": 1}
        finally:
            pool.stop()
            queue.close()
