"""What a user or an operator of the demo sees when something goes wrong on the server's side: a failed
job's reason without the server's internals, and a stop (Ctrl+C) with a page's progress stream open
without a traceback."""

from __future__ import annotations

import asyncio
import logging

from server.jobs.sqlite import SQLiteJobQueue
from server.jobs.worker import WorkerPool
from server.uploads import BodyLimitMiddleware


def test_a_job_that_fails_inside_the_server_says_so_without_its_internals(tmp_path, caplog):
    queue = SQLiteJobQueue(tmp_path / "jobs.sqlite3")
    secret = str(tmp_path / "data" / "jobs" / "abc" / "input.video")

    def broken(job, pool):
        raise FileNotFoundError(2, "No such file or directory", secret)

    def refused(job, pool):
        raise ValueError("the video has no frames")

    pool = WorkerPool(queue, {"broken": broken, "refused": refused})
    a, b = queue.submit("broken", {}), queue.submit("refused", {})
    with caplog.at_level(logging.ERROR, logger="server.jobs"):
        pool._run(queue.claim())
        pool._run(queue.claim())
    failed = queue.get(a.id)
    assert failed.state == "failed"
    assert secret not in failed.error and str(tmp_path) not in failed.error  # what the page shows, to remote users too
    assert failed.error.startswith("internal error") and "server's log" in failed.error
    assert secret in caplog.text  # the operator keeps the detail
    assert queue.get(b.id).error == "the video has no frames"  # the video's own fault is said as it is
    queue.close()


def test_a_stopping_server_ends_an_open_progress_stream_quietly():
    """uvicorn cancels the responses still open after its grace period; a page's job-progress stream
    (server-sent events) never ends by itself. The cancelled stream ends its response instead of
    raising (which uvicorn logs as a 60-line "Exception in ASGI application")."""
    sent = []
    started = None  # an asyncio.Event of the running loop

    async def sse_app(scope, receive, send):
        await send({"type": "http.response.start", "status": 200, "headers": [(b"content-type", b"text/event-stream")]})
        await send({"type": "http.response.body", "body": b": job events\n\n", "more_body": True})
        started.set()
        await asyncio.sleep(3600)  # waiting for the job's next event

    async def not_started_app(scope, receive, send):
        started.set()
        await asyncio.sleep(3600)

    async def receive():
        await asyncio.sleep(3600)

    async def send(msg):
        sent.append(msg)

    async def run(app):
        nonlocal started
        started = asyncio.Event()
        mw = BodyLimitMiddleware(app, limit=(1000, "max_body_bytes"))
        task = asyncio.create_task(mw({"type": "http", "path": "/v1/jobs/x/events", "headers": []}, receive, send))
        await started.wait()
        task.cancel(msg="Task cancelled, timeout graceful shutdown exceeded")
        try:
            await task
        except asyncio.CancelledError:
            return "cancelled"
        return "ended"

    assert asyncio.run(run(sse_app)) == "ended"
    assert sent[-1] == {"type": "http.response.body", "body": b"", "more_body": False}  # the response is complete
    # a request whose answer has not begun is still cancelled as it was (nothing to complete)
    assert asyncio.run(run(not_started_app)) == "cancelled"


def test_a_stop_waits_its_time_for_all_the_workers_together(tmp_path):
    """Workers busy in steps that outlast the stop: it waited its timeout for each of them in turn
    (four workers, four times as long), past a container's 10 s before its kill."""
    import threading
    import time

    queue = SQLiteJobQueue(tmp_path / "jobs.sqlite3")
    release, busy = threading.Event(), threading.Semaphore(0)

    def long_step(job, pool):
        busy.release()
        release.wait(60)  # a step that does not call pool.check()
        return {}

    pool = WorkerPool(queue, {"slow": long_step}, workers=4)
    jobs = [queue.submit("slow", {}) for _ in range(4)]
    pool.start()
    try:
        for _ in jobs:
            assert busy.acquire(timeout=60)
        began = time.monotonic()
        pool.stop(timeout=1.0)
        waited = time.monotonic() - began
        assert waited < 3.0, waited  # 4.0 s when each worker was waited for in turn
        assert [queue.get(j.id).state for j in jobs] == ["queued"] * 4  # given back at once
    finally:
        release.set()
        for t in pool._threads:
            t.join(60)
        queue.close()
