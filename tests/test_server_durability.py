"""The server's stored state when things go wrong under it: the job store failing under a worker
(a full disk, a data directory turned read-only), a full disk at an upload or a result, an
upload removed from disk behind the server's back, the files a kill leaves, a job database
that is corrupt or from a newer server."""

from __future__ import annotations

import contextlib
import logging
import os
import re
import socket
import sqlite3
import threading
from pathlib import Path

import pytest
from helpers import write_mp4
from server_helpers import Server, frames, make_checkpoint, sse_events, wait_for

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


# ----------------------------------------------------------------------------- a full disk
@pytest.fixture(scope="module")
def checkpoint(robot_hand, tmp_path_factory):
    return make_checkpoint(tmp_path_factory.mktemp("ckpt") / "run", robot_hand)


def _upload(client, path):
    with open(path, "rb") as fh:
        return client.post("/v1/videos", files={"file": (path.name, fh, "video/mp4")})


FILE_LIMIT = 640 << 10  # no file of the server's may grow past this: as a disk with that much room


def test_a_full_disk_is_said_at_the_upload_and_at_the_result(checkpoint, tmp_path):
    small = write_mp4(tmp_path / "small.mp4", frames(60, seed=1))  # ~75 KB; its result ~0.9 MB
    middle = write_mp4(tmp_path / "middle.mp4", frames(150, 120, 160, seed=2))  # ~0.75 MB: held in memory, then stored
    large = write_mp4(tmp_path / "large.mp4", frames(300, 120, 160, seed=3))  # over 1 MB: spooled to disk as it arrives
    assert small.stat().st_size < FILE_LIMIT < middle.stat().st_size < 1 << 20 < large.stat().st_size
    s = Server(tmp_path / "data", checkpoint, file_size_limit=FILE_LIMIT).start()
    try:
        with s.client() as c:
            job = _upload(c, small).json()
            events = sse_events(c, f"/v1/jobs/{job['id']}/events")
            assert events[-1]["event"] == "failed"
            error = c.get(f"/v1/jobs/{job['id']}").json()["error"]
            assert error.startswith("the server ran out of disk space (") and "internal error" not in error
            assert str(tmp_path) not in error
            for video in (middle, large):
                r = _upload(c, video)
                assert r.status_code == 507, (video.name, r.status_code, r.text[:200])
                assert r.json()["detail"].startswith("the server has no room to store the upload (")
            assert sorted(p.name for p in (s.data_dir / "jobs").iterdir()) == [job["id"]]  # nothing half-stored left
            assert not [p for p in (s.data_dir / "jobs" / job["id"]).iterdir() if p.name != "input.video"]
            assert c.get("/v1/jobs").json()["counts"] == {"queued": 0, "running": 0, "done": 0, "failed": 1}
    finally:
        s.stop()


# ----------------------------------------------------------------------------- files changed behind the server's back
def test_a_stored_upload_removed_or_damaged_after_it_was_accepted_fails_its_job(checkpoint, tmp_path):
    """Uploads changed behind the server's back while their jobs wait: one removed (a clean-up script, an
    operator) fails saying so; one cut whose index comes first decoded partway and its job ended done with a
    part of the video, without a word; one cut whose index is at the end failed naming the server's own path."""
    whole = write_mp4(tmp_path / "clip.mp4", frames(40, seed=8), faststart=True)
    index_last = write_mp4(tmp_path / "late.mp4", frames(40, seed=9))
    s = Server(tmp_path / "data", checkpoint, job_chunk_frames=2, job_throttle_s=0.5).start()
    try:
        with s.client() as c:
            a = _upload(c, whole).json()["id"]
            wait_for(lambda: c.get(f"/v1/jobs/{a}").json()["state"] == "running", "job A running")
            gone, cut, cut_late = (_upload(c, v).json()["id"] for v in (whole, whole, index_last))  # wait behind A
            (s.data_dir / "jobs" / gone / "input.video").unlink()
            for job in (cut, cut_late):
                stored = s.data_dir / "jobs" / job / "input.video"
                stored.write_bytes(stored.read_bytes()[: stored.stat().st_size // 2])  # a disk error, a bad copy
            assert c.delete(f"/v1/jobs/{a}").status_code == 204  # their turn
            for job, says in ((gone, r"^the uploaded video is gone from the server's data directory"),
                              (cut, r"the stored video decoded to \d+ of the 40 frames it held at the upload: it was damaged since"),
                              (cut_late, r"the stored video cannot be opened any more \(.*\): it was damaged after the upload")):
                assert sse_events(c, f"/v1/jobs/{job}/events")[-1]["event"] == "failed"
                error = c.get(f"/v1/jobs/{job}").json()["error"]
                assert re.search(says, error) and str(s.data_dir) not in error, error
    finally:
        s.stop()


def test_a_result_file_damaged_since_it_was_written_is_said(checkpoint, tmp_path):
    """Cut by a disk error or a bad copy, a result answered a bare 500 as JSON, CSV and replay, and was sent broken as NPZ."""
    s, job, _ = _server_with_a_done_job(checkpoint, tmp_path, seed=10)
    try:
        with s.client() as c:
            result = s.data_dir / "jobs" / job / "result.npz"
            result.write_bytes(result.read_bytes()[: result.stat().st_size // 2])
            for path in (f"/v1/jobs/{job}/result", f"/v1/jobs/{job}/result?format=csv", f"/v1/jobs/{job}/result?format=npz",
                         f"/v1/jobs/{job}/replay.html"):  # fmt: skip
                r = c.get(path)
                assert r.status_code in (409, 500) and "the job's result file is damaged" in r.json()["detail"], (path, r.status_code, r.text[:200])
    finally:
        s.stop()


# ----------------------------------------------------------------------------- a client that goes away
def _spooled(pid: int) -> list[str]:
    """The server's open files that are deleted temporary files: an upload's spooled part on disk."""
    out = []
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        with contextlib.suppress(OSError):
            target = os.readlink(fd)
            if target.endswith("(deleted)") and "/jobs.sqlite3" not in target:
                out.append(target)
    return out


def test_a_client_that_goes_away_mid_upload_is_one_log_line_and_leaves_nothing(checkpoint, tmp_path):
    """Starlette's ClientDisconnect was logged as a 60-line 'Exception in ASGI application'."""
    video = write_mp4(tmp_path / "clip.mp4", frames(300, 120, 160, seed=6))
    data = video.read_bytes()
    assert len(data) > 1 << 20  # over the 1 MiB the multipart parser holds in memory: spooled to a file
    s = Server(tmp_path / "data", checkpoint).start()
    try:
        boundary = "b0undary"
        head = f'--{boundary}\r\nContent-Disposition: form-data; name="file"; filename="clip.mp4"\r\n\r\n'.encode()
        length = len(head) + len(data) + len(f"\r\n--{boundary}--\r\n")
        with socket.create_connection(("127.0.0.1", s.port), timeout=60) as sock:
            sock.sendall(f"POST /v1/videos HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Length: {length}\r\n"
                         f"Content-Type: multipart/form-data; boundary={boundary}\r\n\r\n".encode() + head)  # fmt: skip
            sock.sendall(data[: len(data) - 1000])  # all but the end
            wait_for(lambda: _spooled(s.proc.pid), "the upload spooled to a temporary file")
        # the connection is closed: the client went away
        line = "POST /v1/videos: the client (127.0.0.1:"
        wait_for(lambda: line in s.log.read_text() or "Traceback" in s.log.read_text(), "the server's word on it", limit=60)
        log = s.log.read_text()
        assert "Traceback" not in log and "ClientDisconnect" not in log, log[-3000:]
        (said,) = [x for x in log.splitlines() if line in x]
        assert said.endswith("went away during the upload, before its body had all arrived; nothing of it was kept"), said
        assert not (s.data_dir / "jobs").exists() or not list((s.data_dir / "jobs").iterdir())  # nothing half-stored
        wait_for(lambda: not _spooled(s.proc.pid), "the spooled part closed")
        with s.client() as c:
            assert c.get("/v1/jobs").json()["counts"] == {"queued": 0, "running": 0, "done": 0, "failed": 0}  # no job
            assert _upload(c, video).status_code == 202  # and the next upload is taken as ever
    finally:
        s.stop()


# ----------------------------------------------------------------------------- what a kill leaves
def _server_with_a_done_job(checkpoint, tmp_path, seed: int):
    """A running server on ``tmp_path/data`` with one finished job -> (server, job id, its video)."""
    video = write_mp4(tmp_path / "clip.mp4", frames(40, seed=seed))
    s = Server(tmp_path / "data", checkpoint).start()
    with s.client() as c:
        done = _upload(c, video).json()["id"]
        assert sse_events(c, f"/v1/jobs/{done}/events")[-1]["event"] == "done"
    return s, done, video


def test_a_restart_removes_what_a_killed_server_left_half_written(checkpoint, tmp_path):
    s, done, video = _server_with_a_done_job(checkpoint, tmp_path, seed=5)
    s.kill()
    jobs = s.data_dir / "jobs"
    # what a SIGKILL leaves: an upload being stored (its job not queued yet; seen by killing a server
    # then by hand), one being probed, and a result being written (both read from the code)
    storing, probing = jobs / ("a" * 32), jobs / ("b" * 32)
    storing.mkdir()
    (storing / ".uploading").touch()
    (storing / ".input.video.k1ll3d00.tmp").write_bytes(video.read_bytes())
    probing.mkdir()
    (probing / ".uploading").touch()  # marked from the folder's making until its job is in the database
    (probing / "input.video").write_bytes(video.read_bytes())
    half_result = jobs / done / ".result.npz.k1ll3d00.tmp"
    half_result.write_bytes(b"PK\x03\x04 cut short")
    theirs = jobs / "notes"  # not a job's folder: not the server's to remove
    theirs.mkdir()
    s2 = Server(s.data_dir, checkpoint).start()
    try:
        assert not storing.exists() and not probing.exists() and not half_result.exists()
        assert theirs.is_dir()
        assert sorted(p.name for p in (jobs / done).iterdir()) == ["input.video", "result.npz"]
        with s2.client() as c:
            assert c.get(f"/v1/jobs/{done}/result").status_code == 200
            assert c.get("/v1/jobs").json()["counts"]["done"] == 1
    finally:
        s2.stop()


def test_job_folders_a_lost_database_no_longer_lists_are_kept(checkpoint, tmp_path):
    """A job database moved away (as its refusal advises), emptied or replaced: the start took every job's
    folder for a killed upload's and deleted the uploads and results, so putting back a copy found nothing."""
    import shutil

    s, done, _ = _server_with_a_done_job(checkpoint, tmp_path, seed=6)
    s.stop()
    db = s.data_dir / "jobs.sqlite3"
    shutil.move(db, tmp_path / "jobs.sqlite3.copy")
    for suffix in ("-wal", "-shm"):
        (s.data_dir / f"jobs.sqlite3{suffix}").unlink(missing_ok=True)
    s2 = Server(s.data_dir, checkpoint).start()
    try:
        with s2.client() as c:
            assert c.get("/v1/jobs").json()["counts"]["done"] == 0
        assert sorted(p.name for p in (s.data_dir / "jobs" / done).iterdir()) == ["input.video", "result.npz"]
    finally:
        s2.stop()
    log = s2.log.read_text()
    assert f"1 job folder(s) in {s.data_dir / 'jobs'} have no job in the database ({done})" in log and "kept" in log
    shutil.move(tmp_path / "jobs.sqlite3.copy", db)
    s3 = Server(s.data_dir, checkpoint).start()
    try:
        with s3.client() as c:
            assert c.get(f"/v1/jobs/{done}/result").status_code == 200
    finally:
        s3.stop()


# ----------------------------------------------------------------------------- a job database it cannot use
def _refused(data_dir, checkpoint) -> str:
    s = Server(data_dir, checkpoint)
    with pytest.raises(RuntimeError, match="the server exited with"):
        s.start()
    return s.log.read_text()


def test_a_damaged_or_newer_job_database_is_one_line_at_start(checkpoint, tmp_path):
    damaged = tmp_path / "damaged" / "jobs.sqlite3"
    damaged.parent.mkdir()
    garbage = bytes(range(256)) * 32  # as a disk error or a bad copy leaves it
    damaged.write_bytes(garbage)
    newer = tmp_path / "newer" / "jobs.sqlite3"
    newer.parent.mkdir()
    with sqlite3.connect(newer) as db:  # a later server's store: other columns, a higher version
        db.executescript("CREATE TABLE jobs (id TEXT PRIMARY KEY, status TEXT); PRAGMA user_version = 9;")
    other = tmp_path / "other" / "jobs.sqlite3"
    other.parent.mkdir()
    with sqlite3.connect(other) as db:  # some other program's database of that name
        db.executescript("CREATE TABLE jobs (id TEXT PRIMARY KEY, status TEXT);")
    for path, says in ((damaged, "file is not a database"), (newer, "newer Mirror Touch server (schema 9"), (other, "no such column")):
        out = _refused(path.parent, checkpoint)
        assert says in out, out
        assert "Traceback" not in out and len(out.strip().splitlines()) == 1, out  # was a 77-line traceback, exit 3
    assert damaged.read_bytes() == garbage  # left as it was, for its owner to look at
    with sqlite3.connect(newer) as db:
        assert db.execute("PRAGMA user_version").fetchone()[0] == 9


def test_a_job_database_of_a_server_before_schema_versions_is_kept(checkpoint, tmp_path):
    from server.jobs.sqlite import SCHEMA

    data = tmp_path / "data"
    data.mkdir()
    with sqlite3.connect(data / "jobs.sqlite3") as db:  # as the servers before 2026-12-24 made it: user_version 0
        db.executescript(SCHEMA)
        db.execute("INSERT INTO jobs (id, kind, state, created, params) VALUES (?, 'video', 'failed', 1.0, '{}')", ("c" * 32,))
    s = Server(data, checkpoint).start()
    try:
        with s.client() as c:
            assert c.get(f"/v1/jobs/{'c' * 32}").json()["state"] == "failed"
    finally:
        s.stop()


# ----------------------------------------------------------------------------- two servers, one data directory
IN_USE = "another server is using the data directory"


def _start_both(a: Server, b: Server, before_b=None) -> dict:
    """Start ``a`` and ``b`` (``b`` once ``before_b()`` is true, else at once) -> which came up."""
    up = {}

    def start(s, name):
        try:
            s.start(wait=300)
            up[name] = True
        except RuntimeError:  # it exited
            up[name] = False

    first = threading.Thread(target=start, args=(a, "a"), daemon=True)  # a start that hangs must not hold pytest at its exit
    first.start()
    if before_b is not None:
        wait_for(before_b, "the first server past its start-up checks", limit=120)
    start(b, "b")
    first.join(330)
    return up


def test_two_servers_started_together_on_one_data_directory(checkpoint, tmp_path):
    """The second refuses in one line, whichever loses. The lock was let go between the start-up
    checks and the server's own start, so a second server could pass the checks in that gap and then
    fail inside uvicorn's start-up: a 75-line traceback (seen 1 time in 3 starting two at once)."""
    data = tmp_path / "data"
    pairs = [
        (Server(data, checkpoint), Server(data, checkpoint), None),  # at the same instant
        # the gap made wide: the first compiles its encoder (fast_inference) after its checks, and the
        # second starts once the first has passed them (it prints its address then)
        (a := Server(tmp_path / "data2", checkpoint, fast_inference=True), Server(tmp_path / "data2", checkpoint),
         lambda: a.log.exists() and "Mirror Touch server on" in a.log.read_text()),
    ]  # fmt: skip
    for a, b, before_b in pairs:
        try:
            up = _start_both(a, b, before_b)
            assert sorted(up.values()) == [False, True], up
            refused = b if up["a"] else a
            out = refused.log.read_text()
            assert IN_USE in out and "Traceback" not in out and len(out.strip().splitlines()) == 1, out[-3000:]
            running = a if up["a"] else b
            with running.client() as c:
                assert c.get("/v1/ready").status_code == 200
        finally:
            a.stop()
            b.stop()
    # the lock goes with the server: a server started after them finds the directory free
    s = Server(data, checkpoint).start()
    s.stop()


# ----------------------------------------------------------------------------- very many jobs
def test_listing_jobs_newest_first_reads_an_index_not_every_job(tmp_path):
    """The jobs list (the demo page polls it while a job runs) sorted every job for each page: 0.3 s
    a page at 100,000 jobs, with the store's lock held, so the workers' progress waited too."""
    queue = SQLiteJobQueue(tmp_path / "jobs.sqlite3")
    try:
        with queue._lock:
            plan = queue._db.execute("EXPLAIN QUERY PLAN SELECT * FROM jobs ORDER BY created DESC, id LIMIT 100 OFFSET 0").fetchall()
        steps = " / ".join(row[-1] for row in plan)
        assert "USING INDEX" in steps and "TEMP B-TREE" not in steps, steps
    finally:
        queue.close()


def test_a_job_database_on_a_full_disk_is_not_called_damaged(tmp_path, monkeypatch):
    """On a full disk SQLite says "disk I/O error", and the refusal advised moving a healthy database away."""
    import server.jobs.sqlite as store

    assert store._disk_short(tmp_path / "jobs.sqlite3", room=1 << 62) and not store._disk_short(tmp_path / "jobs.sqlite3", room=1)
    store.SQLiteJobQueue(tmp_path / "jobs.sqlite3").close()

    class FullDisk:  # what SQLite answers on a full disk, which a test cannot make without mounting one
        row_factory = None

        def execute(self, *a):
            raise sqlite3.OperationalError("disk I/O error")

        def close(self):
            pass

    monkeypatch.setattr(store, "_disk_short", lambda path, room=1 << 20: True)  # the file system's answer, not ours
    monkeypatch.setattr(store.sqlite3, "connect", lambda *a, **k: FullDisk())
    with pytest.raises(store.JobStoreError, match=r"\(disk I/O error\): the disk holding it is full; free some space .*do not move it"):
        store.SQLiteJobQueue(tmp_path / "jobs.sqlite3")


def test_a_data_directory_removed_under_a_running_server_is_said(checkpoint, tmp_path):
    """rm -rf of the data directory went unnoticed: /v1/ready said 200 and uploads got 202, their jobs written
    to the deleted database and lost at the next start."""
    import shutil

    video = write_mp4(tmp_path / "clip.mp4", frames(40, seed=7))
    s = Server(tmp_path / "data", checkpoint).start()
    try:
        with s.client() as c:
            assert c.get("/v1/ready").status_code == 200 and c.get("/v1/ready").json()["problem"] is None
            shutil.rmtree(s.data_dir)
            r = c.get("/v1/ready")
            assert r.status_code == 503 and "the job database" in r.json()["problem"] and "restart the server" in r.json()["problem"]
            r = _upload(c, video)
            assert r.status_code == 503 and "is gone (the data directory was removed or moved" in r.json()["detail"]
            assert "retry-after" in r.headers
    finally:
        s.stop()
