"""Helpers several test files share: a tiny model configuration, a small hand
cut out of the default one, and writing real MP4 files."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mtnet.hand.description import HandDescription
from mtnet.models.mtnet import MTNetConfig

H, W, K = 24, 32, 3


def tiny_config(**kw) -> MTNetConfig:
    """A model small enough to train in a test: K=3 frames of 24x32."""
    base = {
        "k": K, "image_height": H, "image_width": W, "channels": (4, 8), "feature_dim": 16, "latent_dim": 8,
        "tactile_hidden": (16, 16), "decoder_hidden": 16, "decoder_rank": 8, "taxel_frequencies": 2, "contrast_dim": 8,
    }  # fmt: skip
    base.update(kw)
    return MTNetConfig(**base)


# A run of the demo preset's window (K = 5 at 160 x 120) on a tiny network, trained for 2 steps (seconds)
TINY_RUN = {"steps": 2, "runs_per_batch": 2, "run_length": 4, "warmup_steps": 1, "log_every": 1, "checkpoint_every": 2, "threads": 1, "val_every": 0,
            "model": {"channels": [4, 8], "blocks_per_stage": 1, "feature_dim": 16, "latent_dim": 8, "tactile_hidden": [8, 16], "decoder_hidden": 16, "contrast_dim": 8}}  # fmt: skip


def train_tiny_run(data, out: Path, **over) -> Path:
    """Train :data:`TINY_RUN` (``over`` on top: ``seed=5``, say) on ``data`` into ``out``."""
    import json

    import torch

    from mtnet.train import TrainConfig, train

    torch.set_num_threads(1)
    d = {**json.loads(json.dumps(TINY_RUN)), **over}
    cfg = TrainConfig.from_dict({**TrainConfig().to_dict(), **{k: v for k, v in d.items() if k != "model"}, "model": {**MTNetConfig().to_dict(), **d["model"]}})
    return train(data, out, cfg, progress=False)


def two_sensor_hand(robot_hand, keep=("index_distal", "thumb_distal"), stride=8) -> HandDescription:
    """A small hand cut out of the default one: two sensors, every ``stride``-th taxel."""
    d = robot_hand.to_dict()
    names = [s["name"] for s in d["sensors"]]
    old = [names.index(k) for k in keep]
    sensors = [d["sensors"][i] for i in old]
    fingers = [f for f in d["fingers"] if any(s["finger"] == f for s in sensors)]
    links = [link for link in d["links"] if link["finger"] is None or link["finger"] in fingers]
    t = d["taxels"]
    sensor = np.asarray(t["sensor"])
    sel, new_sensor = [], []
    for j, i in enumerate(old):
        idx = np.flatnonzero(sensor == i)[::stride]
        sel.extend(idx.tolist())
        new_sensor.extend([j] * len(idx))
    taxels = {k: [t[k][i] for i in sel] for k in ("pos", "normal", "shear_u")}
    taxels["sensor"] = new_sensor
    taxels["finger"] = [fingers.index(sensors[s]["finger"]) for s in new_sensor]
    d.update(name="toy-two-sensor-hand", fingers=fingers, sensors=sensors, links=links, taxels=taxels)
    return HandDescription.from_dict(d, source="two-sensor test hand")


def scaled_hand(hand: HandDescription, scale: float) -> HandDescription:
    """``hand`` made ``scale`` times larger about the hand frame's origin: links,
    joints, geoms, taxels and the segments' sizes (another robot's hand, as a
    user's own hand file would describe it)."""
    d = hand.to_dict()
    for link in d["links"]:
        link["pos"] = [v * scale for v in link["pos"]]
        if link["joint"]:
            link["joint"]["pos"] = [v * scale for v in link["joint"]["pos"]]
        for g in link["geoms"]:
            g["pos"], g["size"] = [v * scale for v in g["pos"]], [v * scale for v in g["size"]]
    d["taxels"]["pos"] = [[v * scale for v in p] for p in d["taxels"]["pos"]]
    d["meta"]["pitch_m"] *= scale
    for seg in d["meta"]["segments"].values():
        seg["length"] *= scale
        seg["surface_z"] *= scale
    d["name"] = f"{hand.name}-x{scale:g}"
    return HandDescription.from_dict(d)


def renamed_joints_hand(hand: HandDescription) -> HandDescription:
    """``hand`` with its joints named j1, j2 ... along each finger instead of by segment."""
    d = hand.to_dict()
    count: dict = {}
    for link in d["links"]:
        if link["joint"]:
            count[link["finger"]] = count.get(link["finger"], 0) + 1
            link["joint"]["name"] = f"{link['finger']}_j{count[link['finger']]}"
    d["name"] = f"{hand.name}-renamed-joints"
    return HandDescription.from_dict(d)


def write_mp4(path: Path, frames: np.ndarray, fps: int = 30, faststart: bool = False, lossless: bool = False,
              rotation: int = 0) -> Path:
    """Encode (T, H, W, 3) uint8 RGB frames as an H.264 MP4 with PyAV; ``rotation``: a display
    matrix saying to turn them that many degrees counter-clockwise, as a phone writes one."""
    import av

    options = {"movflags": "faststart"} if faststart else {}
    with av.open(str(path), "w", options=options) as container:
        stream = container.add_stream("libx264", rate=fps)
        stream.width, stream.height, stream.pix_fmt = frames.shape[2], frames.shape[1], "yuv420p"
        if rotation:
            stream.set_display_rotation(rotation)
        stream.options = {"preset": "ultrafast", **({"crf": "0"} if lossless else {})}
        for img in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    return Path(path)


def write_mkv(path: Path, frames: np.ndarray, pts_ms=None) -> Path:
    """(T, H, W, 3) uint8 RGB frames as MJPEG in Matroska, whose time base is 1 ms:
    frame i at ``pts_ms[i]`` ms (by default i / 30 s rounded to the millisecond, as
    a muxer stores a 30 Hz video)."""
    from fractions import Fraction

    import av

    pts_ms = [round(i * 1000 / 30) for i in range(len(frames))] if pts_ms is None else pts_ms
    with av.open(str(path), "w", format="matroska") as c:
        s = c.add_stream("mjpeg", rate=30)
        s.width, s.height, s.pix_fmt, s.time_base = frames.shape[2], frames.shape[1], "yuvj420p", Fraction(1, 1000)
        for img, pts in zip(frames, pts_ms):
            for pkt in s.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                pkt.pts, pkt.dts, pkt.time_base = pts, pts, s.time_base
                c.mux(pkt)
    return Path(path)


# A writer of the project's own, to be killed mid-write: atomic_path's temporary file
# is then left behind (readers ignore it). It waits on stdin until it is killed.
WRITER = """
import sys
from mtnet.io import atomic_path
with atomic_path(sys.argv[1]) as tmp:
    tmp.write_bytes(b"half an episode " * 4096)
    print("writing", flush=True)
    sys.stdin.read()
"""


def start_writer(target: Path):
    """A process writing ``target`` with :func:`mtnet.io.atomic_path`, stopped inside the write."""
    import os
    import subprocess
    import sys

    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(target)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            env={**os.environ, "PYTHONPATH": os.getcwd()})  # fmt: skip
    assert proc.stdout.readline() == b"writing\n"
    return proc


def write_ts(path, frames: int = 60, options: dict | None = None, codec: str = "libx264"):
    """A real MPEG-TS file (PyAV) of ``frames`` noisy 160 x 120 frames at 30 fps."""
    import av

    rng = np.random.default_rng(0)
    with av.open(str(path), "w", format="mpegts", options=options or {}) as c:
        s = c.add_stream(codec, rate=30)
        s.width, s.height, s.pix_fmt = 160, 120, "yuv420p"
        for i in range(frames):
            img = rng.integers(0, 60, (120, 160, 3), dtype=np.uint8)
            img[20:50, i : i + 30] = 255
            for p in s.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                c.mux(p)
        for p in s.encode():
            c.mux(p)
    return path
