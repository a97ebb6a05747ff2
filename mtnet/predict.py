"""Prediction: from frames to per-taxel forces, for scripts and the server.

* :func:`preprocess` turns frames of any size, RGB or BGR, uint8 or float,
  into the model's input: RGB uint8, resized (area interpolation to shrink,
  linear to grow, as a decoded video) to the
  size the model was trained on, channels first.
* :class:`Predictor` loads a checkpoint and predicts one window, or a whole
  video in batches, encoding every frame once.
* :class:`StreamingPredictor` takes one frame at a time and keeps the
  per-frame features of the last K-1 frames, so each new frame costs one
  frame encoding instead of K.
* ``Predictor(..., feature_cache=N)`` keeps the per-frame features of the
  last N distinct frames it was given as windows (:class:`FrameFeatureCache`):
  a client that sends overlapping windows, frames t-K+1 .. t and then
  t-K+2 .. t+1, sends every frame K times, and each is encoded once.
* ``Predictor(..., fast=True)`` compiles the frame encoder (nearly all of the
  model's FLOPs) for the live shapes, one window and one streamed frame
  (``predict_window``, a single window of ``predict_windows``, the stream's
  ``push``): see :func:`compile_encoder`. Videos and batches stay eager.

Every prediction is the visual prior's mean (inference uses ``p_v`` alone).
The first K-1 frames of a video have no full window: they get no prediction.
"""

from __future__ import annotations

import hashlib
import threading
from collections import OrderedDict, deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch


class PredictionInputError(ValueError):
    """Frames that cannot be predicted from; the message says why."""


#: How far float frames may stray outside [0, 1] (rounding in a user's
#: conversion) before they are refused rather than clipped.
FLOAT_SLACK = 1e-3

#: Frames are checked, converted and resized this many bytes of input at a time
#: (at least one frame): a whole float video at once held its float temporaries,
#: each as large as the video (a minute of 640 x 480 float32 is 6.6 GB).
PREPROCESS_CHUNK_BYTES = 16 * 2**20


def preprocess(frames, height: int, width: int, bgr: bool = False) -> torch.Tensor:
    """(T, H, W, 3) or (H, W, 3) frames -> uint8 tensor (T, 3, height, width), RGB.

    Accepts uint8 in [0, 255] or float in [0, 1]; any size (resized as a
    decoded video is, :func:`mtnet.video.resize_frame`: area interpolation to
    shrink, linear to grow; aspect ratio not kept: the camera must frame the
    hand as in training); ``bgr=True`` for OpenCV's channel order.
    """
    from mtnet.video import resize_frame

    if isinstance(frames, torch.Tensor):
        frames = frames.detach().cpu().numpy()
    kinds = {str(np.asarray(f).dtype) for f in frames} if isinstance(frames, (list, tuple)) else set()
    if len(kinds) > 1:  # numpy would promote them all
        raise PredictionInputError(f"the frames differ in type ({', '.join(sorted(kinds))}); "
                                   "give every frame as uint8 in [0, 255], or every one as float in [0, 1]")
    try:
        a = np.asarray(frames)
    except ValueError:  # a list of frames of different sizes
        raise PredictionInputError("the frames differ in shape; every frame of a window or video must have the same size") from None
    if a.dtype == object:
        raise PredictionInputError("the frames differ in shape; every frame of a window or video must have the same size")
    given = a.shape
    if a.ndim == 3:
        a = a[None]
    if a.ndim != 4 or a.shape[-1] != 3:
        hint = "; channels first, as preprocess returns them? Those go to Predictor.predict_windows, a window axis in front" if a.ndim == 4 and a.shape[1] == 3 else ""
        raise PredictionInputError(f"frames must have shape (T, H, W, 3) or (H, W, 3), colour last; got {given}{hint}")
    if a.shape[0] == 0:
        raise PredictionInputError("no frames given")
    if a.shape[1] == 0 or a.shape[2] == 0:
        raise PredictionInputError(f"frames of {a.shape[2]} x {a.shape[1]} pixels hold no image")
    step = max(1, PREPROCESS_CHUNK_BYTES // max(1, a[0].nbytes))
    chunks = [slice(i, i + step) for i in range(0, a.shape[0], step)]
    if a.dtype != np.uint8:
        if not np.issubdtype(a.dtype, np.floating):
            raise PredictionInputError(f"frames must be uint8 or float in [0, 1]; got dtype {a.dtype}")
        if not all(np.isfinite(a[c]).all() for c in chunks):
            raise PredictionInputError("frames hold NaN or infinite values")
        lo, hi = float(a.min()), float(a.max())
        if lo < -FLOAT_SLACK or hi > 1 + FLOAT_SLACK:  # clipped, 0-255 values would all turn white
            hint = " (values of 0-255? divide them by 255, or pass uint8)" if hi > 1.5 else ""
            raise PredictionInputError(f"float frames must lie in [0, 1]; these span {lo:g} to {hi:g}{hint}")
    resize = a.shape[1:3] != (height, width)
    if a.dtype == np.uint8 and not resize:
        out = a[..., ::-1] if bgr else a
    else:  # a chunk at a time, into the model's size: memory holds the input, the output and one chunk
        out = np.empty((a.shape[0], height, width, 3), np.uint8)
        for c in chunks:
            part = a[c]
            if part.dtype != np.uint8:
                part = (np.clip(part, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
            if bgr:
                part = part[..., ::-1]
            if resize:
                for j, f in enumerate(part, start=c.start):
                    out[j] = resize_frame(f, (width, height))
            else:
                out[c] = part
    return torch.from_numpy(np.ascontiguousarray(out.transpose(0, 3, 1, 2)))


@dataclass
class Prediction:
    """Forces (T, N, 3) newtons in each taxel's frame (normal, shear-u,
    shear-v), contact probabilities (T, S); a streamed frame's are one
    frame's, (N, 3) and (S,)."""

    forces: np.ndarray
    contact_prob: np.ndarray

    @property
    def magnitude(self) -> np.ndarray:
        return np.linalg.norm(self.forces, axis=-1)


class FrameFeatureCache:
    """The per-frame features of the last ``capacity`` distinct frames, keyed
    by a hash of their pixels (least recently used ones go first).

    Windows that overlap share frames, and a frame's features do not depend
    on the frames around it (the encoder is per frame; fusion comes after),
    so a frame seen before needs no second encoding. The key is a 128-bit
    BLAKE2b digest of the preprocessed frame's bytes and shape: the same
    pixels give the same features, whoever sent them.

    The features live in rows of one (capacity, C) tensor, made at the first
    frame and reused as entries come and go: a few hundred floats a frame
    (about 1.3 KB for the demo model, 1.3 MB for 1,024 frames), and no small
    allocation per entry left between a server's large transient ones (glibc
    then cannot give their memory back). Safe to share between threads.
    """

    def __init__(self, capacity: int):
        if capacity < 1:
            raise ValueError(f"a feature cache holds at least 1 frame; got {capacity}")
        self.capacity = capacity
        self.hits = 0
        self.misses = 0
        self._rows: OrderedDict[bytes, int] = OrderedDict()  # key -> its row of _store, oldest first
        self._store: torch.Tensor | None = None
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self._rows)

    @staticmethod
    def key(frame: torch.Tensor) -> bytes:
        h = hashlib.blake2b(digest_size=16)
        h.update(repr((tuple(frame.shape), str(frame.dtype))).encode())
        h.update(frame.contiguous().numpy().tobytes())
        return h.digest()

    def features(self, frames: torch.Tensor, encode) -> torch.Tensor:
        """(T, 3, H, W) preprocessed frames -> their features (T, C): the cached
        ones looked up, the others (each distinct frame once) from ``encode``."""
        keys = [self.key(f) for f in frames]
        found: dict[bytes, torch.Tensor] = {}
        with self._lock:
            known = list(dict.fromkeys(k for k in keys if k in self._rows))
            if known:  # copied out: another call may reuse the rows once the lock is let go
                found.update(zip(known, self._store[[self._rows[k] for k in known]]))
        todo = list(dict.fromkeys(k for k in keys if k not in found))  # distinct, in order
        if todo:
            first = {k: i for i, k in reversed(list(enumerate(keys)))}
            encoded = encode(frames[[first[k] for k in todo]])
            found.update(zip(todo, encoded))
        with self._lock:
            self.hits += len(keys) - len(todo)
            self.misses += len(todo)
            if todo and self._store is None:
                self._store = torch.empty(self.capacity, encoded.shape[1], dtype=encoded.dtype)
            for k in list(dict.fromkeys(reversed(keys)))[::-1]:  # the frames of this call become the most recent, by their last use
                if k in self._rows:
                    self._rows.move_to_end(k)
                    continue
                if len(self._rows) < self.capacity:
                    row = len(self._rows)
                else:  # the least recently used frame gives up its row
                    row = self._rows.popitem(last=False)[1]
                self._store[row] = found[k]
                self._rows[k] = row
        return torch.stack([found[k] for k in keys])

    def stats(self) -> dict:
        with self._lock:
            return {"capacity": self.capacity, "frames": len(self._rows), "hits": self.hits, "misses": self.misses}


class Predictor:
    """A loaded MTNet checkpoint ready to predict (``checkpoint=None``: the shipped demo model).

    ``hand``: the hand the caller means to drive (or its file); a checkpoint trained for
    another one is refused (:func:`mtnet.checkpoint.load_checkpoint`).
    ``threads``: PyTorch's intra-op thread count, set for the whole process
    (``torch.set_num_threads``; it stays so for every later predictor), or
    None to leave it as it is. ``feature_cache``: how many distinct frames'
    features to keep for :meth:`predict_window` and :meth:`predict_windows`
    (0: none), see :class:`FrameFeatureCache`."""

    def __init__(self, checkpoint: str | Path | None = None, hand=None, threads: int | None = None, fast: bool = False,
                 feature_cache: int = 0):  # fmt: skip
        from mtnet.checkpoint import load_checkpoint

        if threads is not None:
            if not isinstance(threads, int) or isinstance(threads, bool) or threads < 1:
                raise ValueError(f"threads must be a whole number >= 1 (or None to leave PyTorch's setting), not {threads!r}")
        if not isinstance(feature_cache, int) or isinstance(feature_cache, bool) or feature_cache < 0:
            raise ValueError(f"feature_cache must be a whole number of frames >= 0 (0: no cache), not {feature_cache!r}")
        if checkpoint is None:
            checkpoint = demo_checkpoint()
        if threads is not None:
            torch.set_num_threads(threads)
        self.checkpoint = Path(checkpoint)
        self.model, self.info = load_checkpoint(checkpoint, hand=hand)
        cfg = self.model.config
        self.k, self.height, self.width = cfg.k, cfg.image_height, cfg.image_width
        from mtnet.hand.description import HandDescription

        self.hand = HandDescription.from_dict(self.info["hand"])
        # batch size -> the compiled encoder for it; other sizes run eagerly
        self.compiled: dict[int, object] = compile_encoder(self.model, (1, self.k)) if fast else {}
        self.cache = FrameFeatureCache(feature_cache) if feature_cache else None

    @property
    def fast(self) -> bool:
        return bool(self.compiled)

    @torch.no_grad()
    def features(self, frames: torch.Tensor, batch: int = 64) -> torch.Tensor:
        """(T, 3, H, W) uint8 -> per-frame features (T, C), float32 and eager
        (videos and batches: the same answer whatever their length)."""
        return torch.cat([self.model.encode_frames(frames[i : i + batch]) for i in range(0, len(frames), batch)])

    @torch.no_grad()
    def live_features(self, frames: torch.Tensor) -> torch.Tensor:
        """:meth:`features` of one window or one streamed frame, through the
        compiled encoder when the predictor is fast."""
        compiled = self.compiled.get(len(frames))
        return compiled(frames) if compiled is not None else self.features(frames)

    def window_features(self, frames: torch.Tensor) -> torch.Tensor:
        """:meth:`live_features` of windows' frames, through the feature cache
        when there is one (only the frames not seen lately are encoded)."""
        return self.cache.features(frames, self.live_features) if self.cache is not None else self.live_features(frames)

    @torch.no_grad()
    def window_latents(self, feats: torch.Tensor) -> torch.Tensor:
        """(T, C) features of consecutive frames -> Z_v (T-K+1, D), one per full window."""
        if len(feats) < self.k:
            raise PredictionInputError(f"need at least {self.k} frames for one window, got {len(feats)}")
        return self.model.fuse(feats.unfold(0, self.k, 1).permute(0, 2, 1))  # windows (T-K+1, K, C)

    @torch.no_grad()
    def from_features(self, feats: torch.Tensor) -> Prediction:
        """(T, C) features of consecutive frames -> predictions for frames K-1 .. T-1."""
        out = self.model.forward_features(self.window_latents(feats))
        return _finite(Prediction(out.forces_visual.numpy(), torch.sigmoid(out.contact_visual).numpy()))

    def predict_window(self, frames, bgr: bool = False) -> Prediction:
        """Exactly K frames -> the prediction for the last one (T = 1)."""
        x = preprocess(frames, self.height, self.width, bgr)
        if len(x) != self.k:
            raise PredictionInputError(f"a window is {self.k} frames; got {len(x)}")
        return self.from_features(self.window_features(x))

    @torch.no_grad()
    def predict_windows(self, windows: torch.Tensor) -> Prediction:
        """B independent windows (B, K, 3, H, W) uint8, already preprocessed ->
        one prediction per window (T = B). The server batches requests with it;
        in eval mode a window's prediction does not depend on its batch."""
        if isinstance(windows, np.ndarray):
            windows = torch.from_numpy(np.ascontiguousarray(windows))
        if not isinstance(windows, torch.Tensor):
            raise PredictionInputError(f"windows must be a tensor or array (B, {self.k}, 3, {self.height}, {self.width}), "
                                       f"as preprocess makes them; got {type(windows).__name__}")
        if windows.ndim != 5 or windows.shape[1] != self.k or tuple(windows.shape[2:]) != (3, self.height, self.width):
            raise PredictionInputError(f"windows must be (B, {self.k}, 3, {self.height}, {self.width}); got {tuple(windows.shape)}")
        if windows.dtype != torch.uint8:  # what preprocess makes; a float window of 0-255 would saturate silently
            raise PredictionInputError(f"windows must be uint8, as preprocess makes them; got {windows.dtype}")
        b = windows.shape[0]
        if b == 0:
            raise PredictionInputError("no windows given")
        # a lone window (b = 1) is K frames, and a window after its predecessor
        # one new frame: live_features compiles those; other counts run eagerly
        feats = self.window_features(windows.reshape(b * self.k, 3, self.height, self.width)).view(b, self.k, -1)
        out = self.model.forward_features(self.model.fuse(feats))
        return _finite(Prediction(out.forces_visual.numpy(), torch.sigmoid(out.contact_visual).numpy()))

    def predict_video(self, frames, bgr: bool = False) -> Prediction:
        """T >= K consecutive frames -> predictions for frames K-1 .. T-1."""
        x = preprocess(frames, self.height, self.width, bgr)
        return self.from_features(self.features(x))

    def stream(self) -> "StreamingPredictor":
        return StreamingPredictor(self)


def _finite(pred: Prediction) -> Prediction:
    """``pred``, refused if any value is NaN or infinite: the inputs are
    checked and the weights were at load, so that would be a broken model,
    and a NaN force reads as "no contact" to anything that thresholds it."""
    if not (np.isfinite(pred.forces).all() and np.isfinite(pred.contact_prob).all()):
        raise RuntimeError("the model predicted NaN or infinite values from finite frames; the checkpoint is broken")
    return pred


class StreamingPredictor:
    """One frame in, one prediction out (None until K frames have arrived)."""

    def __init__(self, predictor: Predictor):
        self.p = predictor
        self._feats: deque[torch.Tensor] = deque(maxlen=predictor.k)

    def reset(self) -> None:
        self._feats.clear()

    def push(self, frame, bgr: bool = False) -> Prediction | None:
        x = preprocess(frame, self.p.height, self.p.width, bgr)
        if len(x) != 1:
            raise PredictionInputError(f"push one frame at a time; got {len(x)}")
        self._feats.append(self.p.live_features(x)[0])
        if len(self._feats) < self.p.k:
            return None
        pred = self.p.from_features(torch.stack(list(self._feats)))
        return Prediction(pred.forces[0], pred.contact_prob[0])


def native_bfloat16() -> bool:
    """Whether this CPU runs bfloat16 natively (AMX or AVX-512 BF16): fast
    inference then encodes frames in bfloat16, otherwise in float32."""
    return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())


def compile_encoder(model, batch_sizes) -> dict[int, object]:
    """The model's frame encoder compiled for each of ``batch_sizes``.

    ``torch.compile`` (inductor) with frozen weights: the convolutions'
    weights are packed once for oneDNN and the normalisations fused into
    them. On a CPU with native bfloat16 (AMX or AVX-512 BF16) the encoder
    runs under bfloat16 autocast; its features come back as float32, and the
    fusion, prior and decoder stay float32 and eager. Measured on the demo
    model (``python -m benchmarks model``): a window about 1.8x faster, the
    features within 1 % (relative norm) of float32's.

    One graph per batch size (``dynamic=False``: shape-specialised kernels
    are the fast ones); compiling takes tens of seconds each, so only the
    live shapes are compiled and every other batch runs eagerly. The weights
    are baked into the graphs: the model must not change afterwards. Needs a
    C++ compiler (inductor generates C++); without one this raises
    RuntimeError saying so.
    """
    import torch._inductor.config as inductor_config

    bf16 = native_bfloat16()
    model.eval()

    def encode(frames: torch.Tensor) -> torch.Tensor:
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            return model.encode_frames(frames).float()

    cfg = model.config
    compiled = {}
    with torch.no_grad(), inductor_config.patch(freezing=True):
        for b in sorted(set(batch_sizes)):
            fn = torch.compile(encode, dynamic=False)
            try:  # compile now, not on the first real frame
                fn(torch.zeros(b, 3, cfg.image_height, cfg.image_width, dtype=torch.uint8))
            except Exception as e:  # inductor's errors: a missing compiler, an unsupported platform
                raise RuntimeError(f"fast inference could not compile the frame encoder ({type(e).__name__}: {e}); "
                                   "it needs a C++ compiler (e.g. Debian's g++); run without fast") from e
            compiled[b] = fn
    return compiled


def stretch_warning(width: int, height: int, model_width: int, model_height: int) -> str | None:
    """A warning when frames of ``width`` x ``height`` are stretched to the model's
    size: the aspect ratio is not kept (:func:`preprocess`), so a 16:9 or portrait
    video reaches a 4:3 model squashed, as no training frame was, and its
    predictions suffer without a word (T-IoU 0.20 and 0.00 on two such recordings)."""
    have, want = width / height, model_width / model_height
    if abs(have / want - 1) <= 0.01:
        return None
    return (f"the frames are {width} x {height} (aspect {have:.2f}), the model's {model_width} x {model_height} ({want:.2f}): "
            "they are stretched to fit, which no training frame was; crop them to the model's aspect for predictions as "
            "good as the model's")


def demo_checkpoint() -> Path:
    """The demo model shipped inside the package."""
    path = Path(__file__).parent / "assets" / "demo_model"
    if not (path / "model.safetensors").exists():
        raise FileNotFoundError(f"the shipped demo model is missing ({path}); pass --checkpoint RUN")
    return path


def check_output_path(out: str | Path) -> Path:
    """``out`` as :func:`predict_video_file` writes it: a .npz or .json file
    that can be written. Raises ValueError saying what is wrong."""
    from mtnet.io import writable_path

    out = writable_path(out)
    if out.suffix.lower() not in (".npz", ".json"):
        raise ValueError(f"{out}: the output is .npz (every array) or .json (the summaries); "
                         f"name the file so, not {out.suffix or 'without an extension'}")
    return out


def predict_video_file(predictor: Predictor, video: str | Path, out: str | Path) -> dict:
    """Decode ``video``, predict every frame, write ``out`` (.npz or .json).

    The frames are resized to the model's size as they are decoded (memory
    stays a few hundred kB a second of video, whatever its resolution) and
    resampled to the training data's 30 Hz, nearest frame in time, as the
    server's video jobs are: the K-frame window spans a fixed time. Written
    arrays, one row per 30 Hz frame (T); the first K-1 have no window:
    ``forces`` (T, N, 3) newtons (NaN there), ``contact_prob`` (T, S) (NaN),
    ``contact`` (T, S) bool (largest predicted taxel force above 0.05 N, as
    the metrics define it; False there), ``finger_max`` (T, F) newtons
    (NaN), ``predicted`` (T,) bool (whether the row has a window),
    ``timestamps`` (T,) seconds, ``source_frame`` (T,) the video frame each
    row is, and ``meta`` (JSON: fps, names, the checkpoint). The .json holds
    ``meta`` and, per row, ``timestamps``, ``source_frame``, ``finger_max``,
    ``contact`` and ``contact_prob``, with null where a row has no window.
    docs/model.md ("Predicting a video file") has the same list.
    """
    import json

    from mtnet.data.importer import DATASET_FPS
    from mtnet.io import atomic_path, atomic_write_text
    from mtnet.metrics import DEFAULT_THRESHOLD, sensor_max
    from mtnet.video import decode_video, resample_indices

    out = check_output_path(out)
    decoded = decode_video(video, target_size=lambda w, h: (predictor.width, predictor.height))
    source = resample_indices(decoded["times"], DATASET_FPS)
    n_source = len(decoded["frames"])
    if source is None:  # already 30 Hz
        source = np.arange(n_source)
        times = decoded["times"]
        resampled = None
    else:
        times = np.arange(len(source)) / DATASET_FPS
        resampled = {"from_fps": decoded["fps"], "to_fps": float(DATASET_FPS), "source_frames": n_source, "frames": len(source)}
    frames = decoded["frames"] if resampled is None else decoded["frames"][source]
    if len(frames) < predictor.k:
        image = " (an image? this takes a video; send single frames to Predictor.predict_window)" if n_source == 1 else ""
        at = f" at {DATASET_FPS} Hz" if resampled else ""
        raise PredictionInputError(f"{video}: {len(frames)} frame{'s' if len(frames) != 1 else ''}{at}, and a prediction needs "
                                   f"at least {predictor.k} frames (one window){image}")
    stretched = stretch_warning(*decoded["native"], predictor.width, predictor.height)
    if stretched:
        decoded["warnings"].append(stretched)
    pred = predictor.predict_video(frames)
    hand, k = predictor.hand, predictor.k
    t = len(frames)
    predicted = np.arange(t) >= k - 1
    forces = np.full((t, hand.n_taxels, 3), np.nan, dtype=np.float32)
    forces[k - 1 :] = pred.forces
    prob = np.full((t, hand.n_sensors), np.nan, dtype=np.float32)
    prob[k - 1 :] = pred.contact_prob
    sensor_peak = np.full((t, hand.n_sensors), np.nan, dtype=np.float32)
    sensor_peak[k - 1 :] = sensor_max(np.linalg.norm(pred.forces, axis=-1), hand.taxel_sensor, hand.n_sensors)
    contact = np.nan_to_num(sensor_peak, nan=0.0) > DEFAULT_THRESHOLD  # False in the rows without a window
    finger_of = hand.sensor_finger_index()
    finger_max = np.full((t, hand.n_fingers), np.nan, dtype=np.float32)
    for f in range(hand.n_fingers):  # a finger without sensors feels nothing
        on = finger_of == f
        finger_max[k - 1 :, f] = sensor_peak[k - 1 :, on].max(axis=1) if on.any() else 0.0
    meta = {
        "video": str(video),
        "fps": float(DATASET_FPS),
        "resampled": resampled,
        "frames": t,
        "first_predicted_frame": k - 1,
        "fingers": hand.fingers,
        "sensors": hand.sensor_names,
        "hand_identity": hand.identity(),
        "checkpoint": str(predictor.checkpoint),
        "checkpoint_step": predictor.info.get("step"),
        "checkpoint_saved": predictor.info.get("saved"),
        "contact_threshold_n": DEFAULT_THRESHOLD,
        "units": "newtons, per taxel (normal, shear-u, shear-v)",
        "warnings": decoded["warnings"],  # a video stream cut short, say
    }
    if out.suffix.lower() == ".json":
        def rows(a):  # null where a row has no window
            return [r.tolist() if ok else None for r, ok in zip(a, predicted)]

        payload = {"meta": meta, "timestamps": np.round(times, 6).tolist(), "source_frame": source.tolist(),
                   "finger_max": rows(finger_max), "contact": rows(contact), "contact_prob": rows(prob)}
        atomic_write_text(out, json.dumps(payload))
    else:
        with atomic_path(out) as tmp:
            with open(tmp, "wb") as fh:
                np.savez_compressed(fh, forces=forces, contact_prob=prob, contact=contact, finger_max=finger_max, predicted=predicted,
                                    timestamps=np.asarray(times, np.float64), source_frame=source.astype(np.int64), meta=np.array(json.dumps(meta)))
    return {"frames": t, "predicted": len(pred.forces), "source_frames": n_source, "resampled": resampled, "path": str(out),
            "warnings": decoded["warnings"]}
