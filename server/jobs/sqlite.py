"""The embedded job queue: SQLite in WAL mode, one file under the data directory.

Safe to use from the server's threads: each call takes a short lock and its
own transaction (``BEGIN IMMEDIATE`` for read-modify-write, so a claim is
atomic even with several processes on the same file).
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
import uuid
from pathlib import Path

from server.jobs.queue import Event, Job, JobGone, JobQueue, QueueFull

SCHEMA = """
CREATE TABLE IF NOT EXISTS jobs (
    id TEXT PRIMARY KEY,
    kind TEXT NOT NULL,
    state TEXT NOT NULL,
    created REAL NOT NULL,
    params TEXT NOT NULL,
    progress REAL NOT NULL DEFAULT 0,
    stage TEXT NOT NULL DEFAULT 'queued',
    attempts INTEGER NOT NULL DEFAULT 0,
    started REAL,
    finished REAL,
    error TEXT,
    result TEXT
);
CREATE INDEX IF NOT EXISTS jobs_state ON jobs(state, created);
CREATE INDEX IF NOT EXISTS jobs_newest ON jobs(created DESC, id);  -- the list, newest first
CREATE TABLE IF NOT EXISTS events (
    job_id TEXT NOT NULL,
    seq INTEGER NOT NULL,
    type TEXT NOT NULL,
    time REAL NOT NULL,
    data TEXT NOT NULL,
    PRIMARY KEY (job_id, seq)
);
"""


# The schema's version, in the file's user_version (0: a file of a server before versions, the same schema).
SCHEMA_VERSION = 1
COLUMNS = {"jobs": "id, kind, state, created, params, progress, stage, attempts, started, finished, error, result",
           "events": "job_id, seq, type, time, data"}  # fmt: skip


class JobStoreError(ValueError):
    """The job database cannot be used (damaged, not a job database, or a newer server's); the message says what to do."""


class SQLiteJobQueue(JobQueue):
    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._db = sqlite3.connect(str(self.path), check_same_thread=False, isolation_level=None, timeout=30)
        self._db.row_factory = sqlite3.Row
        try:
            self._open()
        except BaseException:
            self._db.close()
            raise

    def _open(self) -> None:
        """Checked here, so that a damaged file or a newer server's is one clear line at start,
        not a traceback from the first query (or a crash loop under a restarting container)."""
        try:
            version = self._db.execute("PRAGMA user_version").fetchone()[0]
            if version > SCHEMA_VERSION:
                raise JobStoreError(
                    f"{self.path} is the job database of a newer Mirror Touch server (schema {version}; this one knows "
                    f"{SCHEMA_VERSION}): run that server, or give this one another --data-dir"
                )
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=NORMAL")
            self._db.executescript(SCHEMA)
            for table, columns in COLUMNS.items():
                self._db.execute(f"SELECT {columns} FROM {table} LIMIT 0")
            if version < SCHEMA_VERSION:
                self._db.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
        except sqlite3.DatabaseError as exc:
            if isinstance(exc, sqlite3.OperationalError) and _disk_short(self.path):  # a healthy file on a full disk
                raise JobStoreError(f"cannot use {self.path} as the job database ({exc}): the disk holding it is full; free "
                                    "some space and start again (the database is most likely whole: do not move it)") from None
            raise JobStoreError(
                f"cannot use {self.path} as the job database ({exc}): if it is damaged or not this server's, move it "
                "away and put back a copy, or start with no jobs (the jobs' folders are kept, not listed)"
            ) from None

    # ------------------------------------------------------------------ helpers
    def _tx(self):
        return _Tx(self._db, self._lock)

    @staticmethod
    def _job(row) -> Job:
        return Job(
            id=row["id"], kind=row["kind"], state=row["state"], created=row["created"], params=json.loads(row["params"]),
            progress=row["progress"], stage=row["stage"], attempts=row["attempts"], started=row["started"],
            finished=row["finished"], error=row["error"], result=json.loads(row["result"]) if row["result"] else None,
        )  # fmt: skip

    @staticmethod
    def _event(db, job_id: str, type_: str, data: dict) -> None:
        seq = db.execute("SELECT COALESCE(MAX(seq), 0) + 1 FROM events WHERE job_id = ?", (job_id,)).fetchone()[0]
        db.execute("INSERT INTO events VALUES (?, ?, ?, ?, ?)", (job_id, seq, type_, time.time(), json.dumps(data)))

    # ------------------------------------------------------------------ interface
    def submit(self, kind, params, job_id=None, limit=None) -> Job:
        job_id = job_id or uuid.uuid4().hex
        now = time.time()
        with self._tx() as db:
            if limit is not None:
                waiting = db.execute("SELECT COUNT(*) FROM jobs WHERE state = 'queued'").fetchone()[0]
                if waiting >= limit:
                    raise QueueFull(f"{waiting} jobs are waiting already (the limit)")
            db.execute(
                "INSERT INTO jobs (id, kind, state, created, params) VALUES (?, ?, 'queued', ?, ?)",
                (job_id, kind, now, json.dumps(params)),
            )
            self._event(db, job_id, "queued", {"state": "queued", "progress": 0.0})
        return self.get(job_id)

    def get(self, job_id):
        with self._lock:
            row = self._db.execute("SELECT * FROM jobs WHERE id = ?", (job_id,)).fetchone()
        return self._job(row) if row else None

    def list(self, state=None, limit=100, offset=0):
        q, args = "SELECT * FROM jobs", []
        if state:
            q, args = q + " WHERE state = ?", [state]
        q += " ORDER BY created DESC, id LIMIT ? OFFSET ?"
        with self._lock:
            rows = self._db.execute(q, [*args, limit, offset]).fetchall()
        return [self._job(r) for r in rows]

    def delete(self, job_id):
        with self._tx() as db:
            n = db.execute("DELETE FROM jobs WHERE id = ?", (job_id,)).rowcount
            db.execute("DELETE FROM events WHERE job_id = ?", (job_id,))
        return n > 0

    def claim(self):
        with self._tx() as db:
            row = db.execute("SELECT id FROM jobs WHERE state = 'queued' ORDER BY created, id LIMIT 1").fetchone()
            if row is None:
                return None
            now = time.time()
            db.execute(
                "UPDATE jobs SET state = 'running', stage = 'starting', attempts = attempts + 1, started = ? WHERE id = ?",
                (now, row["id"]),
            )
            job = self._job(db.execute("SELECT * FROM jobs WHERE id = ?", (row["id"],)).fetchone())
            self._event(db, job.id, "running", {"state": "running", "attempt": job.attempts})
        return job  # read in the transaction: a claimed job is never lost to a failed read after it

    def progress(self, job_id, progress, stage, data=None):
        with self._tx() as db:
            # only while it runs: a job that a stopping server gave back to the queue is no longer this worker's
            n = db.execute("UPDATE jobs SET progress = ?, stage = ? WHERE id = ? AND state = 'running'", (progress, stage, job_id)).rowcount
            if n == 0:
                raise JobGone(job_id)
            self._event(db, job_id, "progress", {"progress": progress, "stage": stage, **(data or {})})

    def complete(self, job_id, result):
        with self._tx() as db:
            n = db.execute(
                "UPDATE jobs SET state = 'done', progress = 1, stage = 'done', finished = ?, result = ? WHERE id = ?",
                (time.time(), json.dumps(result), job_id),
            ).rowcount
            if n:
                self._event(db, job_id, "done", {"state": "done", "progress": 1.0})

    def fail(self, job_id, reason):
        with self._tx() as db:
            n = db.execute(
                "UPDATE jobs SET state = 'failed', stage = 'failed', finished = ?, error = ? WHERE id = ?",
                (time.time(), reason, job_id),
            ).rowcount
            if n:
                self._event(db, job_id, "failed", {"state": "failed", "error": reason})

    def requeue(self, job_id, reason):
        with self._tx() as db:
            n = db.execute(
                "UPDATE jobs SET state = 'queued', stage = 'queued', progress = 0 WHERE id = ? AND state = 'running'", (job_id,)
            ).rowcount
            if n:
                self._event(db, job_id, "requeued", {"state": "queued", "progress": 0.0, "reason": reason, "stopped": True})

    def events(self, job_id, after=0):
        with self._lock:
            rows = self._db.execute(
                "SELECT seq, type, time, data FROM events WHERE job_id = ? AND seq > ? ORDER BY seq", (job_id, after)
            ).fetchall()
        return [Event(r["seq"], r["type"], r["time"], json.loads(r["data"])) for r in rows]

    def recover(self, max_attempts):
        changed = []
        with self._tx() as db:
            for row in db.execute("SELECT id, attempts FROM jobs WHERE state = 'running'").fetchall():
                crashes = row["attempts"] - self._graceful_stops(db, row["id"])
                if crashes >= max_attempts:
                    reason = (
                        f"the server stopped while the job ran, {crashes} time(s); "
                        f"not retried again (job_max_attempts = {max_attempts})"
                    )
                    db.execute(
                        "UPDATE jobs SET state = 'failed', stage = 'failed', finished = ?, error = ? WHERE id = ?",
                        (time.time(), reason, row["id"]),
                    )
                    self._event(db, row["id"], "failed", {"state": "failed", "error": reason})
                else:
                    reason = "the server stopped while the job ran; it starts again from the beginning"
                    db.execute("UPDATE jobs SET state = 'queued', stage = 'queued', progress = 0 WHERE id = ?", (row["id"],))
                    self._event(db, row["id"], "requeued", {"state": "queued", "progress": 0.0, "reason": reason})
                changed.append(row["id"])
        return [self.get(i) for i in changed]

    @staticmethod
    def _graceful_stops(db, job_id) -> int:
        """Starts of ``job_id`` that a graceful stop ended (servers before 2026-12-23
        marked them by the reason alone)."""
        rows = db.execute("SELECT data FROM events WHERE job_id = ? AND type = 'requeued'", (job_id,)).fetchall()
        data = [json.loads(r[0]) for r in rows]  # in Python: SQLite's JSON functions are a build option
        return sum(bool(d.get("stopped")) or str(d.get("reason", "")).startswith("the server was stopped") for d in data)

    def counts(self):
        with self._lock:
            rows = self._db.execute("SELECT state, COUNT(*) FROM jobs GROUP BY state").fetchall()
        out = dict.fromkeys(("queued", "running", "done", "failed"), 0)
        out.update({r[0]: r[1] for r in rows})
        return out

    def close(self):
        with self._lock:
            self._db.close()


class _Tx:
    """``with`` block: the lock, then ``BEGIN IMMEDIATE`` ... ``COMMIT`` (``ROLLBACK`` on error)."""

    def __init__(self, db, lock):
        self.db, self.lock = db, lock

    def __enter__(self):
        self.lock.acquire()
        try:
            self.db.execute("BEGIN IMMEDIATE")
        except BaseException:
            self.lock.release()
            raise
        return self.db

    def __exit__(self, exc_type, exc, tb):
        try:
            self.db.execute("ROLLBACK" if exc_type else "COMMIT")
        finally:
            self.lock.release()
        return False


def _disk_short(path: Path, room: int = 1 << 20) -> bool:
    """Whether the file system holding ``path`` has under ``room`` bytes free (SQLite says only
    "disk I/O error" when it cannot write its journal)."""
    import shutil

    try:
        return shutil.disk_usage(path.parent).free < room
    except OSError:
        return False
