"""Is the inference server fast enough? ``python -m benchmarks.bench_server [--quick] [--soak S] [--no-write]``.

Measured against a real ``mtnet serve`` on loopback (a subprocess), with httpx clients in threads:

* ``/v1/predict``: predictions per second and p50/p99 latency at 1, 4 and 16 concurrent
  clients, with batching off (``max_batch=1``) and on (``max_batch=8``, 5 ms bounded wait),
  side by side; each client sends its next request when the last one is answered;
* a video job: a 60 s, 30 Hz video (160x120, synthetic) from upload to ``done``, against
  real time (goal: >= 10x faster than real time on 2 cores);
* with ``--soak S``: the server's resident memory while 4 clients predict for S seconds
  (the issue asks for 600 s: no growth).

The model is ``--checkpoint RUN``, else the shipped demo model, else an *untrained* MTNet
of the demo preset's size (same compute, so the same speed). ``--quick`` uses a tiny model
and few requests: it checks the benchmark runs, its figures mean nothing.
The section of docs/benchmarks.md is ``server``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from benchmarks import REPO, Result, load, machine, now, write_doc

GOAL_VIDEO_SPEEDUP = 10.0


# ------------------------------------------------------------------ set-up
def _checkpoint(arg: str | None, quick: bool, tmp: Path) -> tuple[Path, str]:
    if arg:
        return Path(arg), f"checkpoint {arg}"
    if not quick:
        try:
            from mtnet.predict import demo_checkpoint

            return demo_checkpoint(), "the shipped demo model"
        except FileNotFoundError:
            pass
    import torch

    from mtnet.checkpoint import save_checkpoint
    from mtnet.hand.robot import default_robot_hand
    from mtnet.models.mtnet import MTNet, MTNetConfig
    from mtnet.train import preset

    hand = default_robot_hand()
    torch.manual_seed(0)
    if quick:
        cfg = MTNetConfig(k=5, image_height=24, image_width=32, channels=(4, 8), feature_dim=16, latent_dim=8,
                          tactile_hidden=(16, 16), decoder_hidden=16, decoder_rank=8, taxel_frequencies=2, contrast_dim=8)  # fmt: skip
        what = "a tiny untrained model (--quick: figures mean nothing)"
    else:
        cfg = preset("demo").model
        what = "an untrained MTNet of the demo preset's size (no demo model shipped yet)"
    path = save_checkpoint(tmp / "run", MTNet(hand, cfg).eval(), hand, {"note": "server benchmark"})
    return path, what


class _Server:
    def __init__(self, data: Path, checkpoint: Path, **settings):
        import socket

        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            self.port = s.getsockname()[1]
        self.url = f"http://127.0.0.1:{self.port}"
        env = {**os.environ, "PYTHONPATH": str(REPO), **{f"MTNET_{k.upper()}": str(v) for k, v in settings.items()}}
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "mtnet.cli", "serve", "--port", str(self.port), "--data-dir", str(data),
             "--checkpoint", str(checkpoint), "--log-level", "warning"],
            cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        import httpx

        deadline = time.monotonic() + 300
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"the server exited with {self.proc.returncode}")
            try:
                if httpx.get(self.url + "/v1/ready", timeout=2).status_code == 200:
                    return
            except httpx.TransportError:
                pass
            time.sleep(0.2)
        raise RuntimeError("the server did not become ready")

    def rss(self) -> int:
        for line in Path(f"/proc/{self.proc.pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
        return 0

    def stop(self):
        self.proc.terminate()
        try:
            self.proc.wait(30)
        except subprocess.TimeoutExpired:
            self.proc.kill()


def _window_files(k: int, h: int, w: int, seed: int = 0) -> list:
    import cv2

    rng = np.random.default_rng(seed)
    files = []
    for i in range(k):
        img = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
        files.append(("frames", (f"{i}.png", cv2.imencode(".png", img)[1].tobytes(), "image/png")))
    return files


# ------------------------------------------------------------------ measurements
def _load(url: str, files, clients: int, per_client: int) -> dict:
    import httpx

    latencies: list[float] = []
    sizes: list[int] = []
    lock = threading.Lock()
    errors = []

    def client():
        with httpx.Client(base_url=url, timeout=300) as c:
            for _ in range(per_client):
                t0 = time.perf_counter()
                r = c.post("/v1/predict", files=files, data={"include_forces": "false"})
                dt = time.perf_counter() - t0
                if r.status_code != 200:
                    errors.append(r.status_code)
                    continue
                with lock:
                    latencies.append(dt)
                    sizes.append(r.json()["batch"]["size"])

    threads = [threading.Thread(target=client) for _ in range(clients)]
    t0 = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    wall = time.perf_counter() - t0
    lat = sorted(latencies)
    return {
        "rate": len(lat) / wall if wall else 0.0,
        "p50": lat[len(lat) // 2] * 1000 if lat else float("nan"),
        "p99": lat[min(len(lat) - 1, round(0.99 * (len(lat) - 1)))] * 1000 if lat else float("nan"),
        "mean_batch": statistics.mean(sizes) if sizes else 0.0,
        "errors": len(errors),
    }


def _video_job(url: str, seconds: float, tmp: Path) -> dict:
    import av
    import httpx

    path = tmp / "bench.mp4"
    n = int(seconds * 30)
    rng = np.random.default_rng(0)
    with av.open(str(path), "w") as container:
        stream = container.add_stream("libx264", rate=30)
        stream.width, stream.height, stream.pix_fmt = 160, 120, "yuv420p"
        stream.options = {"preset": "ultrafast"}
        base = rng.integers(0, 60, (120, 160, 3), dtype=np.uint8)
        for i in range(n):
            img = base.copy()
            x = (3 * i) % 140
            img[:, x : x + 20] = (220, 180, 40)
            for p in stream.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                container.mux(p)
        for p in stream.encode():
            container.mux(p)
    with httpx.Client(base_url=url, timeout=600) as c:
        t0 = time.perf_counter()
        with open(path, "rb") as fh:
            job = c.post("/v1/videos", files={"file": ("bench.mp4", fh, "video/mp4")}).raise_for_status().json()
        with c.stream("GET", f"/v1/jobs/{job['id']}/events") as r:
            for _ in r.iter_lines():
                pass
        total = time.perf_counter() - t0
        info = c.get(f"/v1/jobs/{job['id']}").json()
    if info["state"] != "done":
        raise RuntimeError(f"the benchmark job ended {info['state']}: {info.get('error')}")
    run = info["finished"] - info["started"]
    return {"frames": n, "seconds": seconds, "upload_to_done": total, "job": run}


def _soak(server: _Server, files, seconds: float) -> list[int]:
    """4 clients predicting for ``seconds``; the server's RSS every 10 s."""
    rss = [server.rss()]
    stop = threading.Event()

    def sample():
        while not stop.wait(10):
            rss.append(server.rss())

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        _load(server.url, files, 4, 10)
    stop.set()
    sampler.join()
    rss.append(server.rss())
    return rss


def run(checkpoint: str | None = None, quick: bool = False, soak: float = 0.0, video_s: float | None = None) -> Result:
    m = machine()
    per_client = 5 if quick else 50
    video_s = video_s if video_s is not None else (3.0 if quick else 60.0)
    rows: list[list[str]] = []
    notes: list[str] = []
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        ckpt, what = _checkpoint(checkpoint, quick, tmp)
        from mtnet.checkpoint import read_info

        cfg = read_info(ckpt)["model_config"]
        files = _window_files(cfg["k"], cfg["image_height"], cfg["image_width"])
        results = {}
        for label, settings in (("off", {"max_batch": 1}), ("on", {"max_batch": 8, "max_batch_wait_ms": 5})):
            s = _Server(tmp / f"data-{label}", ckpt, **settings)
            try:
                _load(s.url, files, 1, 2)  # warm-up
                for clients in (1, 4, 16):
                    results[(label, clients)] = _load(s.url, files, clients, per_client)
                if label == "on":
                    v = _video_job(s.url, video_s, tmp)
                    if soak:
                        rss = _soak(s, files, soak)
                        notes.append(
                            f"Soak: {soak:.0f} s of 4 clients predicting; server RSS {rss[0] / 2**20:.0f} MiB at the start, "
                            f"{rss[-1] / 2**20:.0f} MiB at the end, {max(rss) / 2**20:.0f} MiB at most ({len(rss)} samples)."
                        )
            finally:
                s.stop()
        for clients in (1, 4, 16):
            off, on = results[("off", clients)], results[("on", clients)]
            rows.append([str(clients), f"{off['rate']:.1f}", f"{off['p50']:.0f} / {off['p99']:.0f}",
                         f"{on['rate']:.1f}", f"{on['p50']:.0f} / {on['p99']:.0f}", f"{on['mean_batch']:.1f}"])  # fmt: skip
        speed = v["seconds"] / v["job"] if v["job"] else float("inf")
        notes.insert(0, f"Model: {what}; K = {cfg['k']} frames of {cfg['image_width']}x{cfg['image_height']}; "
                        f"{per_client} requests per client (PNG frames, forces not returned), after a warm-up.")  # fmt: skip
        notes.append(
            f"Video job: a {v['seconds']:.0f} s, 30 Hz video ({v['frames']} frames, 160x120) ran in {v['job']:.2f} s "
            f"({speed:.1f}x real time; goal >= {GOAL_VIDEO_SPEEDUP:.0f}x); {v['upload_to_done']:.2f} s from upload to the last event."
        )
        errs = sum(r["errors"] for r in results.values())
        if errs:
            notes.append(f"{errs} requests were refused (429/5xx) and are not in the figures.")
    m["load_after"] = load()
    return Result(
        key="server" if not quick else "server-quick",
        title="Inference server: /v1/predict throughput and latency, video job speed" + (" (quick check)" if quick else ""),
        header=["clients", "no batching: predictions/s", "p50 / p99 ms", "batching (max 8, 5 ms): predictions/s", "p50 / p99 ms", "mean batch"],
        rows=rows, notes=notes, machine=m, date=now(),
    )  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_server", description=__doc__.split("\n")[0])
    p.add_argument("--checkpoint", default=None, help="run directory [default: the demo model, else an untrained demo-size model]")
    p.add_argument("--quick", action="store_true", help="tiny model, few requests, 3 s video: checks that it runs")
    p.add_argument("--soak", type=float, default=0.0, help="seconds of the memory soak (the issue asks for 600) [default: none]")
    p.add_argument("--video-seconds", type=float, default=None, help="length of the benchmark video [default 60; 3 with --quick]")
    p.add_argument("--no-write", action="store_true", help="print only; do not update docs/benchmarks.md")
    args = p.parse_args(argv)
    result = run(args.checkpoint, args.quick, args.soak, args.video_seconds)
    print(result.markdown(), flush=True)
    if not args.no_write:
        write_doc([result])
    return 0


if __name__ == "__main__":
    sys.exit(main())
