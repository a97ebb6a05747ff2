"""How many 3D viewers does one server hold at 30 Hz? ``python -m benchmarks viewer [--quick] [--no-write]``.

Against a real ``mtnet demo`` on loopback (a subprocess) with the shipped model and a
finished job (the bundled sample clip ``robot-touch-a``). Each simulated viewer is what a
browser tab of the Predict page is, without the browser:

* a raw WebSocket to ``/viewer/s/SESSION`` speaking viser's subprotocol through the
  server's proxy: it sends a camera message, as a browser does (viser counts a client as
  connected from then on), then receives the scene and every update, decodes each (viser's
  wire format: zstd-compressed msgpack plus binary buffers), and counts the updates that carry
  taxel colours different from the last ones it received, and
* a control WebSocket to ``/viewer/control/SESSION`` that loads the job and then plays it as
  the page does: a ``play`` message, a resync (``play`` at its own clock's time) every second,
  and a ``seek`` when it loops. The server runs the clock and draws each frame. It plays, in a
  loop, the clip's longest stretch of frames whose every frame's colours differ from the one
  before, so that every frame at 30 Hz is a real update (~3.5 kB of colours), the worst
  case of a video; a whole clip has stretches without change, which cost nothing.

For N viewers at once the benchmark reports the new-colour updates each viewer received per
second (median and 10th percentile), the bytes per viewer per second, the control messages
each sent per second, and the server process's CPU (% of one core, from /proc) and the
simulated viewers' own. A count of viewers is *held* when the median viewer gets at least
95 % of 30 updates/s and the 10th percentile at least 90 %. The viewers all run in this
process's one asyncio loop, on the same 2 cores as the server. The section of
docs/benchmarks.md is ``viewer``.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import secrets
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks import REPO, Result, clean_env, exit_on_sigterm, load, machine, now, wait_ready, write_doc

RATE = 30.0
RESYNC_S = 1.0  # the page resyncs the server's clock this often while playing (webui/predict.js RESYNC_MS)
GOAL_VIEWERS = 50
SAMPLE = REPO / "webui" / "samples" / "robot-touch-a.mp4"


class _Server:
    def __init__(self, data: Path):
        import socket

        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            self.port = s.getsockname()[1]
        self.url = f"http://127.0.0.1:{self.port}"
        env = {**clean_env(), "PYTHONPATH": str(REPO)}  # the server's defaults, whatever MTNET_* the caller has set
        self.proc = subprocess.Popen([sys.executable, "-m", "mtnet.cli", "demo", "--port", str(self.port), "--data-dir", str(data),
                                      "--no-browser"], cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
        wait_ready(self.proc, self.url)

    def cpu_seconds(self) -> float:
        fields = Path(f"/proc/{self.proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime + stime

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(30)
        except subprocess.TimeoutExpired:
            self.proc.kill()


def _job(url: str) -> tuple[str, tuple[int, int], int]:
    """Run the sample clip as a job; -> its id, the longest stretch (first, last frame) whose every
    frame's colours differ from the frame before, and how many frames of the clip change colour."""
    import httpx

    from server.viewer.scene import colours, nice_scale

    c = httpx.Client(base_url=url, timeout=300)
    with open(SAMPLE, "rb") as fh:
        job = c.post("/v1/videos", files={"file": (SAMPLE.name, fh, "video/mp4")}).json()["id"]
    while c.get(f"/v1/jobs/{job}").json()["state"] not in ("done", "failed"):
        time.sleep(0.2)
    r = c.get(f"/v1/jobs/{job}/result", params={"forces": "true"}).json()
    f = np.array([[[np.nan] * 3 if v is None else v for v in frame] for frame in r["forces"]], dtype=np.float32)
    mag = np.linalg.norm(f, axis=-1)
    scale = nice_scale(float(np.nanpercentile(mag, 99.9)))  # as the viewer scales this job
    cols = [colours(m, scale) for m in mag]
    changes = [i for i in range(1, len(cols)) if not np.array_equal(cols[i], cols[i - 1])]
    best, start = (0, 0), None
    for k, i in enumerate(changes):
        if start is None or i != changes[k - 1] + 1:
            start = i
        if i - start > best[1] - best[0]:
            best = (start, i)
    return job, best, len(changes)


_ZSTD = None


def _colour_digest(msg: bytes) -> int | None:
    """The hash of the taxel colours a viser message carries, None if it carries none."""
    global _ZSTD
    import msgspec
    import zstandard

    if len(msg) < 16:
        return None
    if _ZSTD is None:
        _ZSTD = zstandard.ZstdDecompressor()
    size, clen = int.from_bytes(msg[:8], "little"), int.from_bytes(msg[8:16], "little")
    inner = msgspec.msgpack.decode(_ZSTD.decompress(msg[16 : 16 + clen], max_output_size=size))
    ref = None
    for m in inner.get("messages", ()):
        if m.get("type") == "SceneNodeUpdateMessage" and m.get("name") == "/taxels" and "colors" in m.get("updates", {}):
            ref = m["updates"]["colors"]  # the last one wins
    if not isinstance(ref, dict) or "__binary_index" not in ref:
        return None
    offset = 16 + clen
    for k, n in enumerate(inner["binaryBufferLengths"]):
        offset += (8 - offset % 8) % 8
        if k == ref["__binary_index"]:
            return hash(msg[offset : offset + n])
        offset += n
    return None


def _camera_message() -> bytes:
    """What a browser tab sends first: its camera (viser's own message class, msgpack as on the wire)."""
    import msgspec
    from viser import _messages

    msg = _messages.ViewerCameraMessage(wxyz=(1.0, 0.0, 0.0, 0.0), position=(0.0, 0.0, 3.0), fov=1.0, near=0.01, far=100.0,
                                        image_height=480, image_width=640, look_at=(0.0, 0.0, 0.0), up_direction=(0.0, 1.0, 0.0))  # fmt: skip
    return msgspec.msgpack.encode(msg.as_serializable_dict())


async def _viewer(ws_base: str, job: str, stretch: tuple[int, int], stats: dict, start_at: float, stop_at: float) -> None:
    import viser
    import websockets

    sid = secrets.token_hex(8)
    # compression offered as a browser does (the server declines it)
    async with websockets.connect(f"{ws_base}/viewer/s/{sid}", subprotocols=[f"viser-v{viser.__version__}"], max_size=None,
                                  open_timeout=60) as scene:  # fmt: skip
        await asyncio.wait_for(scene.recv(), 60)  # the shared scene has arrived
        await scene.send(_camera_message())  # viser counts a client as connected at its first camera message

        async def receive():
            last = None
            async for msg in scene:
                digest = _colour_digest(msg) if isinstance(msg, bytes) else None
                fresh = digest is not None and digest != last
                if digest is not None:
                    last = digest
                if start_at <= time.monotonic() < stop_at:
                    stats["frames"] += fresh  # only updates that carry new colours count
                    stats["bytes"] += len(msg)

        rx = asyncio.create_task(receive())
        async with websockets.connect(f"{ws_base}/viewer/control/{sid}", open_timeout=60) as ctl:
            await ctl.send(json.dumps({"type": "job", "job": job}))
            reply = json.loads(await asyncio.wait_for(ctl.recv(), 60))
            assert reply["type"] == "job", reply
            # the page's playback: play, a resync every RESYNC_S, a seek back at the end of the
            # stretch (one frame early, so that a late seek still lands before the frames that repeat)
            first, last = stretch
            t0, length = first / RATE, (last - first) / RATE
            began = time.monotonic()
            msg = {"type": "play", "t": t0, "rate": 1.0}
            loop = 0
            while True:
                await ctl.send(json.dumps(msg))
                if start_at <= time.monotonic() < stop_at:
                    stats["sent"] += 1
                now = time.monotonic()
                next_loop = began + (loop + 1) * length
                next_resync = now + RESYNC_S
                wake = min(next_loop, next_resync, stop_at)
                await asyncio.sleep(max(0.0, wake - time.monotonic()))
                if time.monotonic() >= stop_at:
                    break
                if wake == next_loop:
                    loop += 1
                    msg = {"type": "seek", "t": t0}
                else:
                    msg = {"type": "play", "t": t0 + (time.monotonic() - began - loop * length), "rate": 1.0}
        rx.cancel()


async def _round(url: str, job: str, stretch: tuple[int, int], n: int, warm: float, seconds: float) -> list[dict]:
    ws_base = url.replace("http://", "ws://")
    t0 = time.monotonic()
    start_at, stop_at = t0 + warm, t0 + warm + seconds
    stats = [{"frames": 0, "bytes": 0, "sent": 0} for _ in range(n)]
    # connect in small groups: n tabs opening at the same instant is not what is measured
    tasks = []
    for k in range(n):
        tasks.append(asyncio.create_task(_viewer(ws_base, job, stretch, stats[k], start_at, stop_at)))
        if k % 10 == 9:
            await asyncio.sleep(0.2)
    await asyncio.gather(*tasks)
    return stats


def run(quick: bool = False, counts: list[int] | None = None, seconds: float | None = None) -> Result:
    m = machine()
    counts = counts or ([1, 5] if quick else [1, 10, 25, 50, 75, 100])
    seconds = seconds or (4.0 if quick else 10.0)
    warm = max(4.0, 0.1 * max(counts))
    rows, held = [], 0
    with tempfile.TemporaryDirectory() as tmp:
        s = _Server(Path(tmp) / "data")
        try:
            job, stretch, n_changes = _job(s.url)
            for n in counts:
                c0, w0, p0 = s.cpu_seconds(), time.monotonic(), time.process_time()
                stats = asyncio.run(_round(s.url, job, stretch, n, warm, seconds))
                wall = time.monotonic() - w0
                cpu = (s.cpu_seconds() - c0) / wall * 100
                client_cpu = (time.process_time() - p0) / wall * 100
                rates = np.array([st["frames"] / seconds for st in stats])
                sent = np.array([st["sent"] / seconds for st in stats])
                bps = np.array([st["bytes"] / seconds for st in stats])
                ok = np.median(rates) >= 0.95 * RATE and np.percentile(rates, 10) >= 0.9 * RATE
                if ok and n > held:
                    held = n
                rows.append([str(n), f"{np.median(sent):.1f}", f"{np.median(rates):.1f}", f"{np.percentile(rates, 10):.1f}",
                             f"{np.median(bps) / 1024:.0f}", f"{np.median(bps) / max(np.median(rates), 1e-9) / 1024:.2f}",
                             f"{cpu:.0f}", f"{client_cpu:.0f}", "yes" if ok else "no"])  # fmt: skip
                print(" | ".join(rows[-1]), flush=True)
        finally:
            s.stop()
    m["load_after"] = load()
    from mtnet.checkpoint import read_info
    from mtnet.predict import demo_checkpoint

    model = read_info(demo_checkpoint())
    notes = [
        (f"Each viewer: a raw viser WebSocket through the server's proxy, counting the updates that carry taxel colours "
         f"different from the last it received, plus a control WebSocket that plays the job as the page does (the server "
         f"runs the clock): a play message, a resync every {RESYNC_S:.0f} s and a seek back at each loop over frames "
         f"{stretch[0]}-{stretch[1]} of the sample clip, its longest stretch whose every frame changes colour ({n_changes} "
         f"of its frames change colour); {seconds:.0f} s measured after {warm:.0f} s of connecting and warming up. CPU is the "
         "server process only (including its viser thread); the viewers run in the benchmark's own process on the same cores."),
        (f"Model: the shipped demo model (`mtnet/assets/demo_model`, step {model['step']}, saved {model['saved']}): the stretch "
         "played, and whether its frames hold reflex flicks (which add the moved taxels and link rotations to an update), depend on it."),
        (f"Viewers held at {RATE:.0f} Hz (median >= 95 %, 10th percentile >= 90 % of {RATE:.0f} updates/s): **{held}** of the "
         f"counts tried (goal >= {GOAL_VIEWERS})."),
    ]
    return Result(
        key="viewer" if not quick else "viewer-quick",
        title="3D viewer: updates per second and bytes per viewer at 30 Hz" + (" (quick check)" if quick else ""),
        header=["viewers", "control messages sent/s (median)", "new-colour updates received/s (median)", "10th percentile", "KiB/s per viewer",
                "KiB per update", "server CPU (% of a core)", "viewers' CPU (% of a core)", "held at 30 Hz"],
        rows=rows, notes=notes, machine=m, date=now(),
    )  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_viewer", description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="1 and 5 viewers for 4 s: checks that it runs")
    p.add_argument("--viewers", type=int, nargs="+", default=None, help="viewer counts to try [default 1 10 25 50 75 100]")
    p.add_argument("--seconds", type=float, default=None, help="seconds measured per count [default 10; 4 with --quick]")
    p.add_argument("--no-write", action="store_true", help="print only; do not update docs/benchmarks.md")
    args = p.parse_args(argv)
    exit_on_sigterm()
    result = run(args.quick, args.viewers, args.seconds)
    print(result.markdown(), flush=True)
    if not args.no_write:
        write_doc([result])
    return 0


if __name__ == "__main__":
    sys.exit(main())
