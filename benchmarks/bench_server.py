"""Is the inference server fast enough, and does its memory stay flat? ``python -m benchmarks server`` or
``python -m benchmarks.bench_server [--quick] [--soak S] [--repeats N] [--no-write]``.

Measured against a real ``mtnet serve`` on loopback (a subprocess), with httpx clients in threads,
first with batching off and one encoder thread per video job, then with the defaults (batching on,
2 encoder threads), side by side:

* ``/v1/predict``: predictions per second and p50/p99 latency at 1, 4 and 16 concurrent
  clients (``max_batch=1`` and no frame-feature cache against the defaults, ``max_batch=8``
  with a 5 ms bounded wait and the cache); each client sends its next request when the last
  one is answered, every request a window of frames never sent before;
* the same for 1 and 4 clients that each slide a window over a clip of their own, one frame
  further a request, as a camera's REST client does: with the cache the server encodes one
  frame a request instead of K;
* a video job: a 60 s, 30 Hz video (160x120, synthetic), ``--repeats`` jobs per setting,
  the median job time against real time (goal: >= 10x faster than real time on 2 cores);
* the memory soak (``--soak S``, default 600 s; 0 for none), on the defaults' server: 2
  clients predicting, a WebSocket stream at 30 frames/s and a 10 s video job every minute,
  the server's RSS every 5 s: start, median, end, and the slope after the first minute
  (the plot goes to docs/images/server_soak.png).

The model is ``--checkpoint RUN``, else the shipped demo model, else an *untrained* MTNet
of the demo preset's size (same compute, so the same speed). ``--quick`` uses a tiny model,
few requests, a 3 s video and a 20 s soak: it checks the benchmark runs, its figures mean
nothing. The section of docs/benchmarks.md is ``server`` (``server-quick``).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from benchmarks import REPO, Result, clean_env, exit_on_sigterm, load, machine, median, now, wait_ready, write_doc

GOAL_VIDEO_SPEEDUP = 10.0
DISTINCT_CLIENTS = (1, 4, 16)  # independent clients: every window new
SLIDING_CLIENTS = (1, 4)  # clients sliding a window over a clip of their own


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
        # the caller's own MTNET_* settings left out: a column called the defaults must be them
        env = {**clean_env(), "PYTHONPATH": str(REPO), **{f"MTNET_{k.upper()}": str(v) for k, v in settings.items()}}
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "mtnet.cli", "serve", "--port", str(self.port), "--data-dir", str(data),
             "--checkpoint", str(checkpoint), "--log-level", "warning"],
            cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        wait_ready(self.proc, self.url)

    def rss(self) -> int:
        for line in Path(f"/proc/{self.proc.pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
        return 0

    def cpu(self) -> float:
        """CPU seconds the server process has used (user + system, all its threads)."""
        fields = Path(f"/proc/{self.proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")

    def stop(self):
        self.proc.terminate()
        try:
            self.proc.wait(30)
        except subprocess.TimeoutExpired:
            self.proc.kill()


def _frame_pngs(n: int, h: int, w: int, seed: int = 0) -> list[bytes]:
    """``n`` random frames (the cost does not depend on the content) as PNG files."""
    import cv2

    rng = np.random.default_rng(seed)
    return [cv2.imencode(".png", rng.integers(0, 255, (h, w, 3), dtype=np.uint8))[1].tobytes() for _ in range(n)]


def _as_files(pngs: list[bytes]) -> list:
    return [("frames", (f"{i}.png", png, "image/png")) for i, png in enumerate(pngs)]


def _distinct_windows(n: int, k: int, h: int, w: int, seed: int = 0) -> list:
    """``n`` windows of K frames, no frame in two of them: each request costs the server K encodings."""
    pngs = _frame_pngs(n * k, h, w, seed)
    return [_as_files(pngs[i * k : (i + 1) * k]) for i in range(n)]


def _sliding_windows(clients: int, per_client: int, k: int, h: int, w: int, seed: int = 1) -> list[list]:
    """Per client, ``per_client`` windows sliding a frame at a time over a clip of its own."""
    out = []
    for c in range(clients):
        clip = _frame_pngs(per_client + k - 1, h, w, seed + c)
        out.append([_as_files(clip[i : i + k]) for i in range(per_client)])
    return out


# ------------------------------------------------------------------ measurements
def _load(url: str, windows: list[list], clients: int, per_client: int) -> dict:
    """``clients`` clients, each sending its ``per_client`` windows (``windows[c]``) in turn."""
    import httpx

    latencies: list[float] = []
    sizes: list[int] = []
    lock = threading.Lock()
    errors = []

    def client(mine: list):
        with httpx.Client(base_url=url, timeout=300) as c:
            for files in mine[:per_client]:
                t0 = time.perf_counter()
                r = c.post("/v1/predict", files=files, data={"include_forces": "false"})
                dt = time.perf_counter() - t0
                if r.status_code != 200:
                    errors.append(r.status_code)
                    continue
                with lock:
                    latencies.append(dt)
                    sizes.append(r.json()["batch"]["size"])

    threads = [threading.Thread(target=client, args=(windows[c],)) for c in range(clients)]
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
        "tail": "p99" if len(lat) >= 100 else "max",  # of fewer than 100 requests the "p99" is the slowest one
        "mean_batch": statistics.mean(sizes) if sizes else 0.0,
        "errors": len(errors),
    }


def _make_video(path: Path, seconds: float) -> Path:
    """A synthetic 30 Hz, 160x120 H.264 video: a bright bar moving over noise."""
    import av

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
    return path


def _video_job(server: _Server, path: Path) -> dict:
    """Upload ``path``, follow its events to the end -> the job's own run time, upload-to-done,
    and the server's CPU seconds from upload to done (validation and the job)."""
    import httpx

    cpu0 = server.cpu()
    with httpx.Client(base_url=server.url, timeout=600) as c:
        t0 = time.perf_counter()
        with open(path, "rb") as fh:
            job = c.post("/v1/videos", files={"file": (path.name, fh, "video/mp4")}).raise_for_status().json()
        with c.stream("GET", f"/v1/jobs/{job['id']}/events") as r:
            for _ in r.iter_lines():
                pass
        total = time.perf_counter() - t0
        info = c.get(f"/v1/jobs/{job['id']}").json()
    if info["state"] != "done":
        raise RuntimeError(f"the benchmark job ended {info['state']}: {info.get('error')}")
    return {"frames": info["result"]["frames"], "job": info["finished"] - info["started"], "upload_to_done": total, "cpu": server.cpu() - cpu0}


# ------------------------------------------------------------------ the memory soak
SOAK_SAMPLE_S = 5.0
SOAK_JOB_EVERY_S = 60.0
SOAK_WARMUP_S = 60.0
SOAK_FLAT_MIB_PER_MIN = 0.5  # the rule, fixed before the run: "no growth" when the slope after the warm-up is below this


def _soak(server: _Server, windows: list, frame_png: bytes, seconds: float, tmp: Path) -> dict:
    """Mixed load for ``seconds``: 2 clients predicting back to back (going round ``windows``,
    more frames than the feature cache holds, so that it fills and forgets), one WebSocket
    stream at 30 frames/s, and a 10 s video job every minute; the server's RSS every 5 s."""
    import httpx
    from websockets.sync.client import connect

    stop = threading.Event()
    counts = {"predict": 0, "predict_errors": 0, "stream": 0, "stream_errors": 0, "jobs": 0}
    job_times: list[float] = []
    lock = threading.Lock()
    video = _make_video(tmp / "soak.mp4", 10.0)
    t_start = time.monotonic()

    def predictor(start: int):
        with httpx.Client(base_url=server.url, timeout=300) as c:
            i = start
            while not stop.is_set():
                r = c.post("/v1/predict", files=windows[i % len(windows)], data={"include_forces": "false"})
                i += 1
                with lock:
                    counts["predict" if r.status_code == 200 else "predict_errors"] += 1

    def streamer():
        with connect(server.url.replace("http", "ws", 1) + "/v1/stream", max_size=None) as ws:
            ws.recv()  # hello
            next_t = time.monotonic()
            while not stop.is_set():
                ws.send(frame_png)
                reply = json.loads(ws.recv())
                with lock:
                    counts["stream" if reply.get("type") == "prediction" else "stream_errors"] += 1
                next_t += 1 / 30
                time.sleep(max(0.0, next_t - time.monotonic()))

    def jobs():
        while not stop.wait(0 if not job_times else SOAK_JOB_EVERY_S):
            job_times.append(time.monotonic() - t_start)
            _video_job(server, video)
            with lock:
                counts["jobs"] += 1

    samples = [(0.0, server.rss())]
    workers = [threading.Thread(target=f, args=a, daemon=True) for f, a in ((predictor, (0,)), (predictor, (len(windows) // 2,)), (streamer, ()), (jobs, ()))]
    for w in workers:
        w.start()
    while time.monotonic() - t_start < seconds:
        time.sleep(SOAK_SAMPLE_S)
        samples.append((time.monotonic() - t_start, server.rss()))
    stop.set()
    for w in workers:
        w.join(600)
    t = np.array([a for a, _ in samples])
    mib = np.array([b for _, b in samples]) / 2**20
    judged = t[-1] >= 2 * SOAK_WARMUP_S  # a slope "after the warm-up" needs as long again after it
    after = t >= SOAK_WARMUP_S
    slope = float(np.polyfit(t[after] / 60, mib[after], 1)[0]) if after.sum() >= 3 else float("nan")
    half = t >= t[-1] / 2
    slope_half = float(np.polyfit(t[half] / 60, mib[half], 1)[0]) if half.sum() >= 3 else float("nan")
    # between jobs: the least RSS of each whole minute (a sample that catches a job running is
    # its transient, the activations of a chunk being encoded, not what the server keeps)
    minutes = np.arange(int(t[-1] // 60))
    floor = np.array([mib[(t >= 60 * i) & (t < 60 * (i + 1))].min() for i in minutes]) if len(minutes) else np.array([])
    slope_floor = float(np.polyfit(minutes[1:], floor[1:], 1)[0]) if len(minutes) >= 4 else float("nan")
    return {"seconds": seconds, "t": t, "mib": mib, "slope": slope, "slope_half": slope_half, "counts": counts,
            "floor": floor, "slope_floor": slope_floor, "job_times": job_times,
            "flat": bool(slope < SOAK_FLAT_MIB_PER_MIN) if judged and np.isfinite(slope) else None}  # fmt: skip


def _soak_plot(soak: dict, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 2.6), dpi=110)
    ax.plot(soak["t"] / 60, soak["mib"], lw=1.2, color="#3465a4", label="server RSS")
    if len(soak["floor"]):
        ax.plot(np.arange(len(soak["floor"])) + 0.5, soak["floor"], "o", ms=3, color="#4e9a06", label="least RSS of each minute")
    for i, jt in enumerate(soak["job_times"]):
        ax.axvline(jt / 60, color="#cc6600", lw=0.6, alpha=0.6, label="a video job starts" if i == 0 else None)
    ax.set_xlabel("minutes")
    ax.set_ylabel("MiB")
    ax.set_title(f"Server memory under mixed load: slope {soak['slope']:+.2f} MiB/min after the first minute", fontsize=9)
    ax.legend(fontsize=7, loc="lower right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


# ------------------------------------------------------------------ the run
def run(checkpoint: str | None = None, quick: bool = False, soak: float = 600.0, video_s: float | None = None,
        repeats: int = 3, plot: Path | None = None) -> Result:  # fmt: skip
    import httpx

    m = machine()
    per_client = 5 if quick else 50
    video_s = video_s if video_s is not None else (3.0 if quick else 60.0)
    rows: list[list[str]] = []
    notes: list[str] = []
    loads = [load()]
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        ckpt, what = _checkpoint(checkpoint, quick, tmp)
        from mtnet.checkpoint import read_info

        cfg = read_info(ckpt)["model_config"]
        k, h, w = cfg["k"], cfg["image_height"], cfg["image_width"]
        print("[server] making the requests' frames ...", file=sys.stderr, flush=True)
        # every request of the independent clients a window never sent before, so that the
        # feature cache finds nothing: windows for the warm-up, then 1, 4 and 16 clients
        pool = _distinct_windows(2 + sum(DISTINCT_CLIENTS) * per_client, k, h, w)
        warm, start, distinct = pool[:2], 2, {}
        for clients in DISTINCT_CLIENTS:
            distinct[clients] = [pool[start + c * per_client : start + (c + 1) * per_client] for c in range(clients)]
            start += clients * per_client
        sliding = {n: _sliding_windows(n, per_client, k, h, w, seed=100 * (i + 1)) for i, n in enumerate(SLIDING_CLIENTS)}
        video = _make_video(tmp / "bench.mp4", video_s)
        results, jobs, soaked, cache_stats = {}, {}, None, {}
        # batching and the feature cache off, one encoder thread per job; then the defaults
        for label, settings in (("off", {"max_batch": 1, "feature_cache": 0, "job_threads": 1}), ("on", {})):
            s = _Server(tmp / f"data-{label}", ckpt, **settings)
            try:
                _load(s.url, [warm], 1, 2)  # warm-up
                for clients in DISTINCT_CLIENTS:
                    results[(label, clients)] = _load(s.url, distinct[clients], clients, per_client)
                    loads.append(load())
                for clients in SLIDING_CLIENTS:
                    results[(label, ("sliding", clients))] = _load(s.url, sliding[clients], clients, per_client)
                    loads.append(load())
                with httpx.Client(base_url=s.url, timeout=30) as c:
                    cache_stats[label] = c.get("/v1/metrics").json()["predict"]["feature_cache"]
                jobs[label] = [_video_job(s, video) for _ in range(repeats)]
                loads.append(load())
                if label == "on" and soak:
                    soaked = _soak(s, pool, warm[0][0][1][1], soak, tmp)
                    loads.append(load())
            finally:
                s.stop()
        for key in [*DISTINCT_CLIENTS, *(("sliding", n) for n in SLIDING_CLIENTS)]:
            sliding_row = isinstance(key, tuple)
            clients = key[1] if sliding_row else key
            off, on = results[("off", key)], results[("on", key)]
            who = f"{clients} client{'s' if clients > 1 else ''}" + (", each sliding its window a frame a request" if sliding_row else "")
            rows.append([f"/v1/predict, {who}",
                         f"{off['rate']:.1f} pred/s; p50 / {off['tail']} {off['p50']:.0f} / {off['p99']:.0f} ms",
                         f"{on['rate']:.1f} pred/s; p50 / {on['tail']} {on['p50']:.0f} / {on['p99']:.0f} ms (mean batch {on['mean_batch']:.1f})",
                         f"{on['rate'] / off['rate']:.2f}x" if off["rate"] else "-"])  # fmt: skip
        speeds = {k: [video_s / j["job"] for j in v] for k, v in jobs.items()}
        med = {k: median(j["job"] for j in v) for k, v in jobs.items()}
        rows.append([f"{video_s:.0f} s video job ({jobs['on'][0]['frames']} frames at 30 Hz), job time",
                     f"{med['off']:.2f} s = {video_s / med['off']:.1f}x real time (1 encoder thread)",
                     f"{med['on']:.2f} s = {video_s / med['on']:.1f}x real time (2 encoder threads)",
                     f"{med['off'] / med['on']:.2f}x"])  # fmt: skip
        goal = video_s / med["on"] >= GOAL_VIDEO_SPEEDUP
        notes.insert(0, f"Model: {what}; K = {cfg['k']} frames of {cfg['image_width']}x{cfg['image_height']}; "
                        f"{per_client} requests per client (PNG frames, forces not returned), after a warm-up; each client "
                        f"sends its next request when the last one is answered. Independent clients send windows of frames "
                        f"never sent before; sliding clients each a window one frame on from its last, over a clip of its own.")  # fmt: skip
        cs = cache_stats.get("on") or {}
        if cs:
            notes.insert(1, f"The defaults' frame-feature cache ({cs['capacity']} frames) over all the requests above: "
                            f"{cs['hits']:,} frames found, {cs['misses']:,} encoded; the server without it encodes every frame of every request.")  # fmt: skip
        notes.append(
            f"Video job: a synthetic {video_s:.0f} s, 30 Hz, 160x120 H.264 video, {repeats} jobs per setting, median of the job's own "
            f"run time (started to finished; the upload and its validation come before); real time / job time per run: "
            f"1 thread {', '.join(f'{x:.1f}x' for x in speeds['off'])}; 2 threads {', '.join(f'{x:.1f}x' for x in speeds['on'])}. "
            f"Goal >= {GOAL_VIDEO_SPEEDUP:.0f}x with the defaults: {'meets it' if goal else 'MISSES it'} (measured). "
            f"Upload to the last event (2 threads): {median(j['upload_to_done'] for j in jobs['on']):.2f} s. The server's CPU "
            f"time from upload to done: {median(j['cpu'] for j in jobs['off']):.2f} s (1 thread), {median(j['cpu'] for j in jobs['on']):.2f} s "
            f"(2 threads): on 2 free cores a job cannot take less than half of that."
        )
        errs = sum(r["errors"] for r in results.values())
        if errs:
            notes.append(f"{errs} requests were refused (429/5xx) and are not in the figures.")
        if soaked:
            mib, c = soaked["mib"], soaked["counts"]
            length = f"{soaked['seconds'] / 60:.0f} min" if soaked["seconds"] >= 120 else f"{soaked['seconds']:.0f} s"
            rows.append([f"memory soak, {length} of mixed load: server RSS",
                         f"start {mib[0]:.0f} MiB, median {np.median(mib):.0f} MiB, end {mib[-1]:.0f} MiB, max {mib.max():.0f} MiB",
                         f"slope {soaked['slope']:+.2f} MiB/min after the first minute ({soaked['slope_half']:+.2f} over the second half)"
                         if soaked["flat"] is not None else f"slope {soaked['slope_half']:+.2f} MiB/min over the second half",
                         {True: "no growth", False: "GROWS", None: f"too short to judge (under {2 * SOAK_WARMUP_S / 60:.0f} min)"}[soaked["flat"]]])  # fmt: skip
            notes.append(
                f"Soak: 2 clients predicting back to back ({c['predict']} answered, {c['predict_errors']} refused; going round "
                f"{len(pool)} windows, {len(pool) * k:,} frames, against the feature cache's {(cs or {}).get('capacity', 0):,}), one WebSocket "
                f"stream at 30 frames/s ({c['stream']} frames), a 10 s video job every minute ({c['jobs']} jobs); RSS from "
                f"/proc every {SOAK_SAMPLE_S:.0f} s ({len(mib)} samples). The rule, fixed before the run: no growth when the "
                f"least-squares slope after the first minute is below {SOAK_FLAT_MIB_PER_MIN} MiB/min. Samples that catch a "
                f"job running hold its transient (a chunk's activations being encoded)"
                + (f"; between jobs, the least RSS of each minute: {', '.join(f'{x:.0f}' for x in soaked['floor'])} MiB, slope "
                   f"{soaked['slope_floor']:+.2f} MiB/min from the second minute on." if len(soaked["floor"]) >= 4 else ".")
                + (f" Plot: `{plot.relative_to(REPO)}`." if plot else "")
            )
            if plot:
                _soak_plot(soaked, plot)
        notes.append(f"Load average (1 min) during the run: {', '.join(loads)}; other work on these cores slows every figure.")
    m["load_after"] = load()
    return Result(
        key="server" if not quick else "server-quick",
        title="Inference server: /v1/predict throughput and latency, video job speed, memory soak" + (" (quick check)" if quick else ""),
        header=["measure", "batching and feature cache off (max_batch 1, feature_cache 0), 1 encoder thread per job",
                "defaults: batching on (max 8, 5 ms), feature cache (1024 frames), 2 encoder threads", "ratio"],
        rows=rows, notes=notes, machine=m, date=now(),
    )  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_server", description=__doc__.split("\n")[0])
    p.add_argument("--checkpoint", default=None, help="run directory [default: the demo model, else an untrained demo-size model]")
    p.add_argument("--quick", action="store_true", help="tiny model, few requests, 3 s video, 20 s soak: checks that it runs")
    p.add_argument("--soak", type=float, default=None, help="seconds of the memory soak, 0 for none [default 600; 20 with --quick]")
    p.add_argument("--video-seconds", type=float, default=None, help="length of the benchmark video [default 60; 3 with --quick]")
    p.add_argument("--repeats", type=int, default=3, help="video jobs per setting [default 3]")
    p.add_argument("--no-write", action="store_true", help="print only; do not update docs/benchmarks.md")
    args = p.parse_args(argv)
    exit_on_sigterm()
    result = run_cli(args.checkpoint, args.quick, args.soak, args.video_seconds, args.repeats, write=not args.no_write)
    print(result.markdown(), flush=True)
    if not args.no_write:
        write_doc([result])
    return 0


def run_cli(checkpoint=None, quick=False, soak=None, video_s=None, repeats=3, write=True) -> Result:
    """What ``python -m benchmarks server`` and this module's ``main`` run."""
    soak = soak if soak is not None else (20.0 if quick else 600.0)
    plot = REPO / "docs" / "images" / "server_soak.png" if (write and soak and not quick) else None
    return run(checkpoint, quick, soak, video_s, repeats, plot)


if __name__ == "__main__":
    sys.exit(main())
