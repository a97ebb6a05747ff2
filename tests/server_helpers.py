"""Helpers of the server tests: a tiny checkpoint, a real server process on a free loopback port, videos, images."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
K5 = 5  # the server tests use K = 5 frames, as the demo model does, so the README examples run unchanged


def make_checkpoint(path: Path, hand) -> Path:
    """A tiny untrained MTNet (K=5 frames of 24x32) saved as a run directory."""
    import torch
    from helpers import tiny_config

    from mtnet.checkpoint import save_checkpoint
    from mtnet.models.mtnet import MTNet

    torch.manual_seed(0)
    model = MTNet(hand, tiny_config(k=K5))
    with torch.no_grad():
        model.contact_head[-1].bias.add_(3.0)  # "contact": forces that are not tiny
    model.eval()
    return save_checkpoint(path, model, hand, {"note": "server tests"})


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def stop_process(proc: subprocess.Popen | None) -> None:
    """SIGINT (a clean shutdown, as Ctrl-C), then SIGKILL if it has not ended in 30 s."""
    if proc and proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(30)


class Server:
    """``mtnet serve`` in a subprocess, on a free loopback port."""

    def __init__(self, data_dir: Path, checkpoint: Path | None, token: str | None = None, file_size_limit: int | None = None,
                 **settings):
        self.data_dir, self.checkpoint, self.token, self.settings = Path(data_dir), checkpoint, token, settings
        self.file_size_limit = file_size_limit  # RLIMIT_FSIZE of the process: a write past it fails, as on a full disk
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.proc: subprocess.Popen | None = None
        self.log = self.data_dir.parent / f"server-{self.port}.log"

    @property
    def headers(self) -> dict:
        return {"Authorization": f"Bearer {self.token}"} if self.token else {}

    def client(self, **kw) -> httpx.Client:
        return httpx.Client(base_url=self.url, headers=self.headers, timeout=60, **kw)

    def start(self, wait: float = 120.0) -> Server:
        env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
        env.update({f"MTNET_{k.upper()}": str(v) for k, v in self.settings.items()})
        cmd = [sys.executable, "-m", "mtnet.cli", "serve", "--host", "127.0.0.1", "--port", str(self.port),
               "--data-dir", str(self.data_dir), "--log-level", "warning"]  # fmt: skip
        if self.checkpoint is not None:  # None: the shipped demo model
            cmd += ["--checkpoint", str(self.checkpoint)]
        if self.token:
            cmd += ["--token", self.token]
        self.data_dir.parent.mkdir(parents=True, exist_ok=True)
        self._logfh = open(self.log, "ab")  # noqa: SIM115 - open for the life of the process
        # preexec_fn only where a limit needs it: it runs Python in the forked child before exec, which can
        # deadlock there when another thread forks at the same time (two servers started together)
        limits = self._limits if self.file_size_limit is not None else None
        self.proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=self._logfh, stderr=subprocess.STDOUT, preexec_fn=limits)
        deadline = time.monotonic() + wait  # a start-up limit, not a timed assertion
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"the server exited with {self.proc.returncode}:\n{self.log.read_text()[-3000:]}")
            try:
                if httpx.get(self.url + "/v1/ready", headers=self.headers, timeout=2).status_code == 200:
                    return self
            except httpx.TransportError:
                pass
            time.sleep(0.2)
        self.kill()
        raise RuntimeError(f"the server did not become ready:\n{self.log.read_text()[-3000:]}")

    def _limits(self) -> None:
        if self.file_size_limit is not None:  # Python ignores SIGXFSZ: the write fails with EFBIG instead
            import resource

            resource.setrlimit(resource.RLIMIT_FSIZE, (self.file_size_limit, self.file_size_limit))

    def kill(self) -> None:
        """SIGKILL: the process dies at once, as in a crash."""
        if self.proc and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(30)
        self._close()

    def stop(self) -> None:
        stop_process(self.proc)
        self._close()

    def _close(self) -> None:
        fh = getattr(self, "_logfh", None)
        if fh:
            fh.close()
            self._logfh = None


def frames(t: int, h: int = 48, w: int = 64, seed: int = 0) -> np.ndarray:
    """(T, h, w, 3) uint8 RGB: a bright bar moving over a noisy background."""
    rng = np.random.default_rng(seed)
    out = rng.integers(0, 60, (t, h, w, 3), dtype=np.uint8)
    for i in range(t):
        x = (5 * i) % (w - 10)
        out[i, :, x : x + 10] = (220, 180, 40)
    return out


def png(img: np.ndarray) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", np.ascontiguousarray(img[..., ::-1]))
    assert ok
    return buf.tobytes()


def sse_events(client: httpx.Client, path: str, **kw) -> list[dict]:
    """Read a server-sent-event stream to its end -> [{"id", "event", "data"}]."""
    out, cur = [], {}
    with client.stream("GET", path, **kw) as r:
        assert r.status_code == 200, r.read()
        assert r.headers["content-type"].startswith("text/event-stream")
        for line in r.iter_lines():
            if line == "":
                if cur:
                    out.append(cur)
                cur = {}
            elif line.startswith(":"):
                continue
            else:
                key, _, value = line.partition(": ")
                cur[key] = json.loads(value) if key == "data" else int(value) if key == "id" else value
    if cur:
        out.append(cur)
    return out


def wait_for(predicate, what: str, limit: float = 120.0, every: float = 0.1):
    """Poll until ``predicate()`` is truthy (a safety limit, not a timed assertion)."""
    deadline = time.monotonic() + limit
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(every)
    raise AssertionError(f"never happened: {what}")
