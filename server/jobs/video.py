"""The video job: decode, resample to 30 Hz, predict every frame, reflex, motion curve, one result file.

The result is ``DATA/jobs/ID/result.npz`` (written atomically), with the
arrays below (T = frames after resampling; the first K-1 have no window and
hold NaN) and ``meta`` (JSON):

``forces`` (T, N, 3) N, ``contact_prob`` (T, S), ``contact`` (T, S) bool,
``finger_max`` (T, F) N, ``motion`` (T,) grey levels, ``times`` (T,) s,
``source_frame`` (T,) index of the decoded frame each one is.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import torch

from mtnet.io import atomic_path
from mtnet.metrics import DEFAULT_THRESHOLD as CONTACT_THRESHOLD
from mtnet.metrics import sensor_max
from mtnet.predict import PredictionInputError, Predictor, preprocess
from mtnet.reflex import ReflexConfig, finger_max, motion_curve, simulate_reflex
from mtnet.video import decode_video, resample_indices
from server.jobs.queue import Job, JobGone

TARGET_FPS = 30.0
RESULT = "result.npz"


def job_dir(data_dir: Path, job_id: str) -> Path:
    return Path(data_dir) / "jobs" / job_id


def run_video_job(job: Job, pool, predictor: Predictor, queue, data_dir: Path, chunk: int, throttle_s: float = 0.0) -> dict:
    t0 = time.time()
    d = job_dir(data_dir, job.id)
    video = d / job.params["file"]
    queue.progress(job.id, 0.0, "decoding")
    decoded = decode_video(video, target_size=lambda w, h: (predictor.width, predictor.height))
    frames, times, fps = decoded["frames"], decoded["times"], float(decoded["fps"])
    pool.check()
    idx = resample_indices(times, TARGET_FPS)
    resampled = None
    if idx is None:
        source = np.arange(len(frames))
    else:
        source = idx
        resampled = {"from_fps": fps, "to_fps": TARGET_FPS, "source_frames": len(frames), "frames": len(idx)}
        frames = frames[idx]
        times = np.arange(len(idx)) / TARGET_FPS
    t = len(frames)
    k = predictor.k
    if t < k:
        raise PredictionInputError(f"the video has {t} frame(s) at 30 Hz; a prediction needs at least {k}")
    motion = motion_curve(frames)
    feats = []
    for i in range(0, t, chunk):
        feats.append(predictor.features(preprocess(frames[i : i + chunk], predictor.height, predictor.width)))
        done = min(i + chunk, t)
        queue.progress(job.id, round(0.95 * done / t, 4), "predicting", {"frames_done": done, "frames": t})
        if throttle_s:
            time.sleep(throttle_s)
        pool.check()
    pred = predictor.from_features(torch.cat(feats))
    hand = predictor.hand
    forces = np.full((t, hand.n_taxels, 3), np.nan, np.float32)
    forces[k - 1 :] = pred.forces
    prob = np.full((t, hand.n_sensors), np.nan, np.float32)
    prob[k - 1 :] = pred.contact_prob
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
        np.savez_compressed(
            fh, forces=forces, contact_prob=prob, contact=contact, finger_max=fmax, motion=motion.astype(np.float32),
            times=times.astype(np.float64), source_frame=np.asarray(source, np.int64), meta=np.array(json.dumps(meta)),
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


def load_result(data_dir: Path, job_id: str) -> dict:
    with np.load(job_dir(data_dir, job_id) / RESULT, allow_pickle=False) as z:
        out = {k: z[k] for k in z.files if k != "meta"}
        out["meta"] = json.loads(str(z["meta"]))
    return out
