"""The video job: decode, resample to 30 Hz, predict every frame, reflex, motion curve, one result file.

The result is ``DATA/jobs/ID/result.npz`` (written atomically), with the
arrays below (T = frames after resampling; the first K-1 have no window and
hold NaN) and ``meta`` (JSON):

``forces`` (T, N, 3) N, ``contact_prob`` (T, S), ``contact`` (T, S) bool,
``finger_max`` (T, F) N, ``motion`` (T,) grey levels, ``times`` (T,) s,
``source_frame`` (T,) index of the decoded frame each one is.

The NPZ is stored uncompressed: predicted forces are dense float32 noise to
zlib (it saved 5 % of the size and cost a second per minute of video).

Where the time went (cProfile, a 60 s video, one thread): 80 % in the frame
encoder, 10 % in compressing the NPZ, the rest decoding, resizing and the motion
curve. So the job thread decodes, resamples and computes the motion curve
while ``threads`` encoder threads encode whole chunks, each PyTorch call on
``torch_threads`` threads (inter-op parallelism rather than OpenMP inside each
convolution: on 2 shared cores an OpenMP team stalls whenever one of its
threads is descheduled, and the setting would change every other thread's
PyTorch too). Chunks are encoded independently and collected in order, so the
result equals a single-threaded pass.
"""

from __future__ import annotations

import json
import time
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np
import torch

from mtnet.io import atomic_path
from mtnet.metrics import DEFAULT_THRESHOLD as CONTACT_THRESHOLD
from mtnet.metrics import sensor_max
from mtnet.predict import PredictionInputError, Predictor, preprocess
from mtnet.reflex import MotionStream, ReflexConfig, finger_max, simulate_reflex
from mtnet.video import VideoError, frames_at_rate
from server.jobs.queue import Job, JobGone
from server.media import Resampler, iter_frames

TARGET_FPS = 30.0
RESULT = "result.npz"
ENCODE_BATCH = 16


def job_dir(data_dir: Path, job_id: str) -> Path:
    return Path(data_dir) / "jobs" / job_id


def run_video_job(job: Job, pool, predictor: Predictor, queue, data_dir: Path, chunk: int, throttle_s: float = 0.0,
                  threads: int = 2) -> dict:
    """Frames are decoded, resampled and encoded a chunk at a time: memory holds at most
    ``threads + 1`` chunks of frames, the per-frame features and the predictions, never the
    whole decoded video."""
    t0 = time.time()
    d = job_dir(data_dir, job.id)
    video = d / job.params["file"]
    probed = job.params.get("video") or {}
    fps = float(probed.get("fps") or TARGET_FPS)
    expected = frames_at_rate((max(int(probed.get("frames") or 1), 1) - 1) / fps, TARGET_FPS)  # for the progress
    k = predictor.k
    queue.progress(job.id, 0.0, "decoding")  # first: a job deleted meanwhile is JobGone, not a missing file
    if not video.is_file():
        raise ValueError("the uploaded video is gone from the server's data directory (removed outside the server); upload it again")
    resampler = Resampler(TARGET_FPS)
    source: list[int] = []
    motion = MotionStream()
    motion_values: list[float] = []
    tail: torch.Tensor | None = None  # features of the last K-1 frames
    forces: list[np.ndarray] = []
    probs: list[np.ndarray] = []
    pending: list[np.ndarray] = []
    encoding: deque[tuple[Future, int]] = deque()  # (features of a chunk, frames done once it is in), in order

    def encode(frames: np.ndarray) -> torch.Tensor:
        # 16 frames per forward pass: the activations of 64 took ~100 MB per encoder thread;
        # the features are bitwise the same whatever the batch (checked on the demo model)
        return predictor.features(preprocess(frames, predictor.height, predictor.width), batch=ENCODE_BATCH)

    def collect() -> None:
        """The oldest chunk's features -> its predictions (needs the K-1 frames before it)."""
        nonlocal tail
        fut, done = encoding.popleft()
        feats = fut.result()
        feats = feats if tail is None else torch.cat([tail, feats])
        if len(feats) >= k:
            pred = predictor.from_features(feats)
            forces.append(pred.forces)
            probs.append(pred.contact_prob)
        tail = feats[-(k - 1) :] if k > 1 else feats[:0]
        queue.progress(job.id, round(min(0.95, 0.95 * done / expected), 4), "predicting", {"frames_done": done, "frames": expected})
        if throttle_s:
            time.sleep(throttle_s)
        pool.check()

    def flush() -> None:
        if pending:
            encoding.append((encoder.submit(encode, np.stack(pending)), len(source)))
            pending.clear()
        while len(encoding) > threads:  # bounded: at most `threads` chunks in the encoders, one more being decoded
            collect()

    def take(pairs) -> None:
        for i, frame in pairs:
            source.append(i)
            motion_values.append(motion.push(frame))
            pending.append(frame)
            if len(pending) >= chunk:
                flush()

    with ThreadPoolExecutor(max(1, threads), thread_name_prefix=f"job-{job.id[:8]}-encode") as encoder:
        try:
            for t, frame in iter_frames(video, (predictor.width, predictor.height)):
                take(resampler.push(t, frame))
            take(resampler.finish())
            flush()
            while encoding:
                collect()
        finally:  # a failure or a stop: drop the chunks not started yet
            for fut, _ in encoding:
                fut.cancel()
    t = len(source)
    n_in = resampler.n_in
    if probed.get("frames") and n_in < int(probed["frames"]):  # the decoder ends quietly at a cut: no part-video result
        raise VideoError(f"the stored video decoded to {n_in} of the {probed['frames']} frames it held at the upload: it was "
                         "damaged since; upload it again")
    if t < k:
        raise PredictionInputError(f"the video has {t} frame(s) at 30 Hz; a prediction needs at least {k}")
    source_arr = np.asarray(source, np.int64)
    resampled = None
    if t != n_in or not np.array_equal(source_arr, np.arange(n_in)):  # as mtnet predict: the frames are not taken one to one
        resampled = {"from_fps": fps, "to_fps": TARGET_FPS, "source_frames": n_in, "frames": t}
    times = np.arange(t) / TARGET_FPS
    motion_arr = np.asarray(motion_values)
    hand = predictor.hand
    forces = _assemble(forces, t, k, (hand.n_taxels, 3))
    prob = _assemble(probs, t, k, (hand.n_sensors,))
    mag = np.linalg.norm(forces, axis=-1)
    peak = np.zeros((t, hand.n_sensors))
    peak[k - 1 :] = sensor_max(mag[k - 1 :], hand.taxel_sensor, hand.n_sensors)
    contact = peak > CONTACT_THRESHOLD
    fmax = finger_max(mag, hand.taxel_finger, hand.n_fingers).astype(np.float32)
    cfg = ReflexConfig(job.params["reflex_threshold"], job.params["reflex_reset_s"])
    events = [e.to_dict() for e in simulate_reflex(fmax, times=times, fingers=hand.fingers, config=cfg)]
    meta = {
        "job": job.id,
        "filename": job.params.get("filename"),
        "fps": TARGET_FPS,
        "source_fps": fps,
        "resampled": resampled,
        "frames": t,
        "duration_s": t / TARGET_FPS,
        "first_predicted_frame": k - 1,
        "fingers": hand.fingers,
        "sensors": hand.sensor_names,
        "n_taxels": hand.n_taxels,
        "hand_identity": hand.identity(),
        "reflex": {"threshold": cfg.threshold, "reset_s": cfg.reset_s, "events": events},
        "contact_threshold": CONTACT_THRESHOLD,
        "units": {"forces": "N, per taxel (normal, shear-u, shear-v)", "finger_max": "N", "motion": "grey levels (0-255)"},
        "processing_s": None,
    }
    meta["processing_s"] = round(time.time() - t0, 3)
    with atomic_path(d / RESULT) as tmp, open(tmp, "wb") as fh:
        np.savez(
            fh, forces=forces, contact_prob=prob, contact=contact, finger_max=fmax, motion=motion_arr.astype(np.float32),
            times=times.astype(np.float64), source_frame=source_arr, meta=np.array(json.dumps(meta)),
        )  # fmt: skip
    if queue.get(job.id) is None:  # deleted while it ran: leave nothing behind
        import shutil

        shutil.rmtree(d, ignore_errors=True)
        raise JobGone(job.id)
    return {
        "frames": t,
        "fps": TARGET_FPS,
        "source_fps": fps,
        "resampled": resampled is not None,
        "duration_s": t / TARGET_FPS,
        "events": len(events),
        "processing_s": meta["processing_s"],
    }


def _assemble(chunks: list[np.ndarray], t: int, k: int, shape: tuple) -> np.ndarray:
    """The chunks' predictions as one (T, *shape) array, NaN for the first K-1 frames; each chunk
    is let go once copied, so memory holds the predictions about once, not twice."""
    out = np.empty((t, *shape), np.float32)
    out[: k - 1] = np.nan
    i = k - 1
    chunks.reverse()
    while chunks:
        c = chunks.pop()
        out[i : i + len(c)] = c
        i += len(c)
    if i != t:  # every frame from K-1 on has exactly one prediction
        raise RuntimeError(f"internal error: {i - (k - 1)} predictions for {t - (k - 1)} frames")
    return out


class ResultDamaged(Exception):
    """A job's result file that no longer reads (cut or changed since it was written)."""


DAMAGED = "the job's result file is damaged (changed or cut since it was written): delete the job and upload the video again"


def load_result(data_dir: Path, job_id: str) -> dict:
    import zipfile

    try:
        with np.load(job_dir(data_dir, job_id) / RESULT, allow_pickle=False) as z:
            out = {k: z[k] for k in z.files if k != "meta"}
            out["meta"] = json.loads(str(z["meta"]))
    except FileNotFoundError:
        raise
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError) as exc:  # a bare 500 was the answer
        raise ResultDamaged(DAMAGED) from exc
    return out


def result_readable(path: Path) -> bool:
    """Whether the result file's zip directory reads (at its end: a cut file fails at once), before it is sent whole."""
    import zipfile

    try:
        with zipfile.ZipFile(path) as z:
            return bool(z.namelist())
    except (zipfile.BadZipFile, OSError):
        return False
