"""Helpers of the demo tests: ``mtnet demo`` in a subprocess, Debian's Chromium through Playwright, screenshots."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from pathlib import Path

import httpx
from server_helpers import ROOT, free_port, stop_process

CHROMIUM = "/usr/bin/chromium"
# headless Chromium with software WebGL (SwiftShader); nothing reaches the network
CHROMIUM_ARGS = [
    "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
    "--disable-component-update", "--disable-sync", "--enable-unsafe-swiftshader",
    # a camera that exists and a permission that is granted: the Live page's fake webcam
    "--use-fake-ui-for-media-stream", "--use-fake-device-for-media-stream",
]  # fmt: skip
SHOTS = Path(os.environ.get("MTNET_TEST_OUTPUT", ROOT / "test-output")) / "screenshots"


class Demo:
    """``mtnet demo`` on a free port; ``urls`` are what it printed."""

    def __init__(self, data_dir: Path, host: str = "127.0.0.1", checkpoint: Path | None = None):
        self.data_dir, self.host, self.checkpoint = Path(data_dir), host, checkpoint
        self.port = free_port()
        self.base = f"http://127.0.0.1:{self.port}"
        self.log = self.data_dir.parent / f"demo-{self.port}.log"
        self.urls: dict[str, str] = {}
        self.proc = None

    def start(self, wait: float = 180.0) -> Demo:
        env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
        cmd = [sys.executable, "-m", "mtnet.cli", "demo", "--host", self.host, "--port", str(self.port),
               "--data-dir", str(self.data_dir), "--no-browser"]  # fmt: skip
        if self.checkpoint is not None:
            cmd += ["--checkpoint", str(self.checkpoint)]
        self.data_dir.parent.mkdir(parents=True, exist_ok=True)
        self._fh = open(self.log, "wb")  # noqa: SIM115 - open for the life of the process
        self.proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=self._fh, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + wait  # a start-up limit, not a timed assertion
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"mtnet demo exited with {self.proc.returncode}:\n{self.log.read_text()[-3000:]}")
            text = self.log.read_text(errors="replace")
            self.urls = dict(re.findall(r"^  ([A-Za-z][^:]*): (http\S+)$", text, re.MULTILINE))
            token = self.token
            try:
                r = httpx.get(self.base + "/v1/ready", headers={"Authorization": f"Bearer {token}"} if token else {}, timeout=2)
                if r.status_code == 200 and "Predict" in self.urls:
                    return self
            except httpx.TransportError:
                pass
            time.sleep(0.3)
        self.stop()
        raise RuntimeError(f"mtnet demo did not become ready:\n{self.log.read_text()[-3000:]}")

    @property
    def token(self) -> str | None:
        m = re.search(r"[?&]token=([^&\s]+)", self.urls.get("Predict", ""))
        return m.group(1) if m else None

    def stop(self) -> None:
        stop_process(self.proc)
        if getattr(self, "_fh", None):
            self._fh.close()
            self._fh = None


def shot(page, name: str) -> Path:
    SHOTS.mkdir(parents=True, exist_ok=True)
    path = SHOTS / f"{name}.png"
    # the page's content, not the tall viewport's empty rest
    vw, vh = page.viewport_size["width"], page.viewport_size["height"]
    h = page.evaluate("() => Math.ceil(document.querySelector('main') ? document.querySelector('main').getBoundingClientRect().bottom + 8 : document.documentElement.scrollHeight)")
    if h < vh:
        page.screenshot(path=str(path), clip={"x": 0, "y": 0, "width": vw, "height": h})
    else:
        page.screenshot(path=str(path), full_page=True)
    return path


def dismiss_webgl_notice(page, frame: str = "#viewer") -> None:
    """viser warns about software WebGL (SwiftShader, as here): hide that notice for the screenshot."""
    page.evaluate(
        """(sel) => {
          const f = sel ? document.querySelector(sel) : null;
          const doc = f ? f.contentWindow.document : document;
          const hit = [...doc.querySelectorAll('p, div, span')].find(e => e.childElementCount === 0 && e.textContent.startsWith('Software WebGL'));
          let el = hit;
          while (el && !el.querySelector('button')) el = el.parentElement;
          if (el) el.style.display = 'none';
        }""",
        frame,
    )
