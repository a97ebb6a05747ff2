"""The reflex simulator and the motion curve of a video (DESIGN.md section 8).

Pure numpy, no web code; the server and the browser demo call these.

* :func:`finger_max` turns per-taxel forces (or magnitudes) into the
  per-finger maximum force magnitude, frame by frame.
* :func:`simulate_reflex` runs the reflex over a whole sequence of
  per-finger forces; :class:`ReflexStream` runs the same state machine one
  frame at a time, for a live stream. Both give the same events.
* :func:`motion_curve` / :class:`MotionStream`: the frame-difference motion
  curve (mean absolute difference of consecutive grey frames).

The reflex, per finger: when its force *exceeds* the threshold (default
0.2 N) while the finger is ready, the finger flicks (a :class:`FlickEvent`
at that frame). It is ready again once its force has stayed at or below the
threshold for the reset time (default 0.5 s), measured on the frames' time
stamps. A frame without a value (NaN, e.g. the first K-1 frames of a video,
which have no full window) changes nothing: it neither fires nor counts
towards the reset. Finger forces are magnitudes: a negative one is refused
(:class:`ReflexInputError`), as are two fingers of one name.

An event's ``force`` is the finger's force at the frame it fired; its
``peak`` is the largest force until the finger first went back below the
threshold. A stream reports an event when it fires (``peak`` then equals
``force``) and keeps raising the same event's ``peak`` while the excursion
lasts, so a finished stream's events equal the whole-sequence ones.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

DEFAULT_THRESHOLD = 0.2  # newtons
DEFAULT_RESET_S = 0.5  # seconds below threshold before a finger is ready again
_EPS = 1e-9  # seconds: frame times like 7/10 - 2/10 fall a hair short of 0.5
GREY_WEIGHTS = np.array([0.299, 0.587, 0.114])  # ITU-R BT.601 luma


class ReflexInputError(ValueError):
    """Input the reflex simulator cannot run on; the message says why."""


@dataclass(frozen=True)
class ReflexConfig:
    threshold: float = DEFAULT_THRESHOLD
    reset_s: float = DEFAULT_RESET_S

    def __post_init__(self):
        if not (math.isfinite(self.threshold) and self.threshold >= 0):
            raise ReflexInputError(f"threshold must be a finite force >= 0 N; got {self.threshold}")
        if not (math.isfinite(self.reset_s) and self.reset_s >= 0):
            raise ReflexInputError(f"reset time must be a finite number of seconds >= 0; got {self.reset_s}")


@dataclass
class FlickEvent:
    """One flick: at ``time`` seconds (frame ``frame``) finger ``finger`` crossed the threshold."""

    time: float
    frame: int
    finger: int
    finger_name: str
    force: float
    peak: float

    def to_dict(self) -> dict:
        return asdict(self)


def finger_max(forces, taxel_finger, n_fingers: int | None = None) -> np.ndarray:
    """Per-finger max taxel force magnitude, frame by frame.

    ``forces``: (T, N, 3) force vectors or (T, N) magnitudes -> (T, F)
    newtons. A finger with no taxels feels nothing (0); a frame without
    values (NaN) stays NaN.
    """
    a = np.asarray(forces, dtype=np.float64)
    tf = np.asarray(taxel_finger, dtype=np.int64).reshape(-1)
    if a.ndim == 3:
        if a.shape[-1] != 3:
            raise ReflexInputError(f"force vectors must be (T, N, 3); got shape {a.shape}")
        a = np.linalg.norm(a, axis=-1)
    if a.ndim != 2:
        raise ReflexInputError(f"forces must be (T, N, 3) vectors or (T, N) magnitudes; got shape {np.shape(forces)}")
    if a.shape[1] != tf.shape[0]:
        raise ReflexInputError(f"forces have {a.shape[1]} taxels, the hand has {tf.shape[0]}")
    f = int(n_fingers if n_fingers is not None else (tf.max() + 1 if tf.size else 0))
    out = np.zeros((a.shape[0], f))
    for i in range(f):
        idx = np.flatnonzero(tf == i)
        if idx.size:
            out[:, i] = a[:, idx].max(axis=1)
    out[np.isnan(a).all(axis=1)] = np.nan
    return out


def _times(n: int, times=None, fps: float | None = None) -> np.ndarray:
    if times is not None:
        t = np.asarray(times, dtype=np.float64).reshape(-1)
        if t.shape[0] != n:
            raise ReflexInputError(f"{t.shape[0]} time stamps for {n} frames")
        if not np.isfinite(t).all():
            raise ReflexInputError("time stamps hold NaN or infinite values")
        if n > 1 and (np.diff(t) < 0).any():
            raise ReflexInputError("time stamps must not decrease")
        return t
    if fps is None:
        raise ReflexInputError("give the frames' time stamps or their frame rate")
    if not (math.isfinite(fps) and fps > 0):
        raise ReflexInputError(f"frame rate must be a positive number; got {fps}")
    return np.arange(n) / float(fps)


class ReflexStream:
    """The reflex state machine, one frame at a time.

    ``push(t, values)`` takes the time (s) and the per-finger forces (F,)
    of one frame and returns the events that fired at that frame.
    """

    def __init__(self, fingers: list[str] | int, config: ReflexConfig | None = None):
        self.fingers = [f"finger{i}" for i in range(fingers)] if isinstance(fingers, int) else list(fingers)
        for i, name in enumerate(self.fingers):  # events of two fingers of one name could not be told apart
            if name in self.fingers[:i]:
                raise ReflexInputError(f"finger {i} is named {name!r}, as finger {self.fingers.index(name)} is: each finger needs its own name")
        self.config = config or ReflexConfig()
        self.events: list[FlickEvent] = []
        self.reset()

    def reset(self) -> None:
        n = len(self.fingers)
        self._ready = [True] * n
        self._above = [False] * n  # still in the excursion that fired
        self._below_since: list[float | None] = [None] * n
        self._open: list[FlickEvent | None] = [None] * n
        self._frame = -1
        self._last_t = -math.inf
        self.events = []

    @property
    def ready(self) -> list[bool]:
        return list(self._ready)

    def push(self, t: float, values, frame: int | None = None) -> list[FlickEvent]:
        v = np.asarray(values, dtype=np.float64).reshape(-1)
        if v.shape[0] != len(self.fingers):
            raise ReflexInputError(f"{v.shape[0]} finger values for {len(self.fingers)} fingers")
        t = float(t)
        if not math.isfinite(t):
            raise ReflexInputError("the time stamp is NaN or infinite")
        if t < self._last_t:
            raise ReflexInputError(f"time went backwards ({t} s after {self._last_t} s)")
        if np.isinf(v).any():
            raise ReflexInputError("finger forces hold infinite values")
        if (v < 0).any():  # a magnitude: a negative one is a sign error upstream, and would read as "no touch"
            i = int(np.argmax(v < 0))
            raise ReflexInputError(f"finger {i} ({self.fingers[i]!r}) has a force of {v[i]} N: finger forces are magnitudes, 0 or more")
        self._last_t = t
        self._frame = self._frame + 1 if frame is None else int(frame)
        thr, reset = self.config.threshold, self.config.reset_s
        fired = []
        for i, x in enumerate(v):
            if math.isnan(x):
                continue  # no reading: nothing changes
            below = x <= thr
            if not self._ready[i] and self._below_since[i] is not None and t - self._below_since[i] >= reset - _EPS:
                self._ready[i], self._below_since[i], self._open[i] = True, None, None  # below long enough
            if below:
                self._above[i] = False
                if not self._ready[i] and self._below_since[i] is None:
                    self._below_since[i] = t
                continue
            self._below_since[i] = None
            if self._ready[i]:
                ev = FlickEvent(t, self._frame, i, self.fingers[i], float(x), float(x))
                self._ready[i], self._above[i], self._open[i] = False, True, ev
                self.events.append(ev)
                fired.append(ev)
            elif self._above[i] and self._open[i] is not None and x > self._open[i].peak:
                self._open[i].peak = float(x)
        return fired


def simulate_reflex(finger_forces, times=None, fps: float | None = None, fingers: list[str] | None = None,
                    config: ReflexConfig | None = None) -> list[FlickEvent]:  # fmt: skip
    """Run the reflex over a whole sequence of per-finger forces (T, F) -> its flick events.

    Give the frames' ``times`` (s) or their ``fps``.
    """
    a = np.asarray(finger_forces, dtype=np.float64)
    if a.ndim != 2:
        raise ReflexInputError(f"per-finger forces must be (T, F); got shape {a.shape}")
    if (a < 0).any():  # said here with its frame; push would name the finger only
        f, i = (int(x) for x in np.argwhere(a < 0)[0])
        raise ReflexInputError(f"frame {f}, finger {i}: a force of {a[f, i]} N; finger forces are magnitudes, 0 or more")
    t = _times(a.shape[0], times, fps)
    stream = ReflexStream(fingers if fingers is not None else a.shape[1], config)
    if len(stream.fingers) != a.shape[1]:
        raise ReflexInputError(f"{len(stream.fingers)} finger names for {a.shape[1]} fingers")
    for i in range(a.shape[0]):
        stream.push(t[i], a[i], frame=i)
    return stream.events


# ----------------------------------------------------------------------------- motion curve
def grey(frames) -> np.ndarray:
    """RGB (..., H, W, 3) -> grey (..., H, W) float64 in grey levels 0..255 (BT.601 luma)."""
    a = np.asarray(frames)
    if a.shape[-1] != 3:
        raise ReflexInputError(f"frames must be RGB (..., H, W, 3); got shape {a.shape}")
    if np.issubdtype(a.dtype, np.floating):
        a = a * 255.0 if np.nanmax(a, initial=0.0) <= 1.0 else a
    return a.astype(np.float64) @ GREY_WEIGHTS


def motion_curve(frames) -> np.ndarray:
    """(T, H, W, 3) RGB frames -> (T,) mean absolute difference of consecutive
    grey frames, in grey levels; frame 0 has nothing before it and gets 0."""
    a = np.asarray(frames)
    if a.ndim != 4:
        raise ReflexInputError(f"frames must be (T, H, W, 3); got shape {a.shape}")
    out = np.zeros(a.shape[0])
    prev = None
    for i in range(a.shape[0]):  # frame by frame: a long video never needs two float copies
        g = grey(a[i])
        if prev is not None:
            out[i] = np.abs(g - prev).mean()
        prev = g
    return out


@dataclass
class MotionStream:
    """The motion curve one frame at a time: ``push(frame) -> float``."""

    _prev: np.ndarray | None = field(default=None, repr=False)

    def push(self, frame) -> float:
        g = grey(frame)
        if g.ndim != 2:
            raise ReflexInputError(f"push one (H, W, 3) frame at a time; got shape {np.shape(frame)}")
        value = 0.0 if self._prev is None or self._prev.shape != g.shape else float(np.abs(g - self._prev).mean())
        self._prev = g
        return value

    def reset(self) -> None:
        self._prev = None
