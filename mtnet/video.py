"""Video files: decoding (PyAV, FFmpeg inside) with validation."""

from __future__ import annotations

import math
from fractions import Fraction
from pathlib import Path
from typing import Callable

import cv2
import numpy as np


class VideoError(ValueError):
    """A file that does not decode as a usable video; the message says why."""


END_SLACK = 0.25  # of a frame at the target rate: see frames_at_rate
VARIABLE_RATE_TOLERANCE = 0.01  # of a frame step: the time stamps' typical step against the header's; beyond it (and a time-base tick), theirs is the rate


def quarter_turns(frame) -> int:
    """How many quarter turns counter-clockwise a player gives a decoded PyAV frame: a phone
    stores a portrait video as landscape frames and a display matrix saying to turn them
    (``frame.rotation``, degrees counter-clockwise, as FFmpeg's ``av_display_rotation_get``)."""
    return round((getattr(frame, "rotation", 0) or 0) / 90) % 4  # an older PyAV has no frame.rotation


def upright_rgb(frame) -> np.ndarray:
    """A decoded PyAV frame -> (H, W, 3) RGB uint8, turned as a player shows it
    (:func:`quarter_turns`). Mirroring, which no camera writes, is not applied."""
    img = frame.to_ndarray(format="rgb24")
    turns = quarter_turns(frame)
    return np.ascontiguousarray(np.rot90(img, turns)) if turns else img


def resize_frame(img: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Resize an image to ``size`` (w, h): area interpolation to shrink, linear to grow."""
    w, h = size
    if img.shape[1] == w and img.shape[0] == h:
        return img
    shrink = w * h < img.shape[0] * img.shape[1]
    return cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)


def declared_duration(container, stream) -> float | None:
    """The video stream's length in seconds as the file's header gives it:
    the stream's own duration, else the container's when the video is its
    only stream (with audio beside it, the container's is the longer of the
    two); None when the header gives none (a live recording's WebM)."""
    if stream.duration is not None and stream.time_base:
        return float(stream.duration * stream.time_base)
    if container.duration and len(container.streams) == 1:
        return container.duration / 1e6
    return None


def truncation(n: int, declared: int, span: float | None, fps: float | None, duration: float | None) -> str | None:
    """Why ``n`` decoded frames, ``span`` seconds from the first time stamp
    to the last, fall short of what the header declares (a frame count, as
    MP4 gives, or a duration, as Matroska and WebM give), or None. Files cut
    short (an interrupted copy or download) decode without an error up to
    where they end."""
    if declared and n < declared:
        return f"only {n} of the {declared} frames its header declares decode"
    if duration and fps and span is not None:
        covered = span + 1.0 / fps
        if covered < 0.9 * duration - 0.1:  # slack for rounding in the header and a last frame's length
            return f"its frames cover {covered:.2f} s of the {duration:.2f} s its header declares"
    return None


# An MPEG-TS file is a run of fixed-size packets: 188 bytes, 192 for Blu-ray's and
# AVCHD's M2TS (a 4-byte time stamp first), 204 with Reed-Solomon bytes after.
TS_PACKET_SIZES = ((188, 0), (192, 4), (204, 0))  # (size, where the 0x47 sync byte lies in it)


def ts_cut_short(path: str | Path, container) -> str | None:
    """Why the MPEG-TS file ``path`` was cut short, or None. A stream format
    has no index nor declared length (FFmpeg estimates the duration from the
    file's own last time stamps), and its decoder logs the half-delivered last
    frame without reporting it, so a truncated file decodes as a shorter
    video; but a file that ends inside a packet was cut (an interrupted copy,
    download or recording). One cut at a packet's boundary cannot be told."""
    if container.format.name != "mpegts":
        return None
    path = Path(path)
    size = path.stat().st_size
    with open(path, "rb") as fh:
        head = fh.read(204 * 6 + 204)
    for packet, sync in TS_PACKET_SIZES:
        for start in range(packet):  # a capture may begin inside a packet: where the first whole one starts
            at = range(start + sync, start + sync + 5 * packet + 1, packet)
            if at[-1] < len(head) and all(head[i] == 0x47 for i in at):
                tail = (size - start) % packet
                if not tail:
                    return None
                return (f"it ends inside an MPEG-TS packet ({tail} of its {packet} bytes): the file was cut short (an interrupted "
                        "copy, download or recording), so the frames after the cut are lost and the last may be damaged")
    return None


def decode_video(path: str | Path, target_size: Callable[[int, int], tuple[int, int]] | None = None) -> dict:
    """Decode every frame of ``path`` with PyAV -> dict with ``frames`` (T, H, W, 3)
    RGB uint8, ``times`` (s, from 0), ``fps``, ``native`` and ``size`` (w, h),
    and ``warnings`` (a list of sentences).

    The file is validated by decoding it, not by its name: a file that is not
    a video, holds no video stream, has no frames, changes size or is
    truncated raises :class:`VideoError`; an MPEG-TS stream cut short, which
    declares no length to hold it against, decodes up to the cut with a
    warning (:func:`ts_cut_short`). ``target_size(w, h) -> (w, h)`` resizes
    the frames (area interpolation)."""
    import av

    path = Path(path)
    if target_size is None:
        target_size = lambda w, h: (w, h)  # noqa: E731

    if not path.is_file():
        raise VideoError(f"{path}: file not found" if not path.exists() else f"{path}: not a file")
    if path.stat().st_size == 0:
        raise VideoError(f"{path}: empty file, not a video")
    frames: list[np.ndarray] = []
    times: list[float | None] = []
    native = size = None
    try:
        container = av.open(str(path))
    except (av.error.FFmpegError, OSError, UnicodeDecodeError) as exc:
        raise VideoError(f"{path}: not a video file FFmpeg can read, or truncated ({_av_reason(exc)})") from None
    with container:
        if not container.streams.video:
            raise VideoError(f"{path}: holds no video stream")
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        declared = int(stream.frames or 0)
        duration = declared_duration(container, stream)
        rate = stream.average_rate or stream.guessed_rate
        tick = float(stream.time_base) if stream.time_base else 0.0
        cut = ts_cut_short(path, container)
        try:
            for frame in container.decode(stream):
                img = upright_rgb(frame)
                if native is None:
                    native = (img.shape[1], img.shape[0])
                    size = target_size(*native)
                elif (img.shape[1], img.shape[0]) != native:
                    raise VideoError(
                        f"{path}: frame {len(frames)} is {img.shape[1]}x{img.shape[0]}, but the video started at {native[0]}x{native[1]}"
                    )
                frames.append(resize_frame(img, size))
                times.append(frame.time)
        except VideoError:
            raise
        except (av.error.FFmpegError, OSError, ValueError) as exc:
            raise VideoError(
                f"{path}: decoding failed at frame {len(frames)} ({_av_reason(exc)}); the video is truncated or corrupt"
            ) from None
    if not frames:
        raise VideoError(f"{path}: the video has no frames")
    fps = float(Fraction(rate)) if rate else None
    known = [t for t in times if t is not None]
    if fps is None or not math.isfinite(fps) or fps <= 0:
        if len(known) >= 2 and known[-1] > known[0]:
            fps = (len(known) - 1) / (known[-1] - known[0])
        else:
            raise VideoError(f"{path}: the video's frame rate is unknown; convert it to a constant-rate video")
    short = truncation(len(frames), declared, known[-1] - known[0] if known else None, fps, duration)
    if short:
        raise VideoError(f"{path}: {short}; the video is truncated")
    warnings = [f"{path}: {cut}"] if cut else []
    if any(t is None for t in times):
        t = np.arange(len(frames)) / fps
    else:
        t = np.asarray(times, dtype=np.float64)
        t = t - t[0]
        steps = np.diff(t)
        # judged by the typical step, which a frame lost here and there (a stream cut short) leaves as it is,
        # give or take one tick of the time base the stamps are rounded to (Matroska's 1 ms: 33/33/34 ms at 30 Hz)
        slack = max(VARIABLE_RATE_TOLERANCE / fps, tick)
        if t.size > 2 and (steps > 0).all() and abs(np.median(steps) - 1 / fps) > slack:
            measured = (t.size - 1) / t[-1]  # a variable-rate video, or a header that is wrong
            warnings.append(f"{path}: its frames' time stamps run at {measured:.4g} fps on average, not the {fps:.4g} fps its "
                            f"header declares (a variable frame rate?): taken at {measured:.4g} fps")
            fps = measured
    return {"frames": np.stack(frames), "times": t, "fps": fps, "native": native, "size": size, "label": str(path), "warnings": warnings}


def frames_at_rate(last_time: float, fps: float = 30.0) -> int:
    """How many frames at ``fps`` (at 0, 1/fps, ...) a video whose last frame starts at
    ``last_time`` s (from its first) is resampled to: those up to its last time stamp, and
    a quarter of a frame past it, since a container stores its time stamps rounded to its
    time base (Matroska's is 1 ms: the 20th frame of a 30 Hz clip is stored at 0.633 s,
    short of 19/30 s, and would otherwise be lost)."""
    return int(math.floor(last_time * fps + END_SLACK)) + 1


def resample_indices(times, target_fps: float = 30.0) -> np.ndarray | None:
    """Source frame for each frame of a ``target_fps`` sequence (nearest in time), or
    None when that would take every frame once, in order: each frame is already the
    nearest to its place at that rate (a 29.97 Hz video for its first ~500 frames).

    ``times`` are the source frames' time stamps (s, increasing). The
    resampled sequence covers the same duration: :func:`frames_at_rate` frames
    (a slower video repeats frames, a faster one drops them).
    """
    t = np.asarray(times, dtype=np.float64).reshape(-1)
    if t.size == 0:
        raise VideoError("no frames to resample")
    t = t - t[0]
    if t.size > 1 and (np.diff(t) <= 0).any():
        raise VideoError("frame time stamps must increase to resample the video")
    target = np.arange(frames_at_rate(t[-1], target_fps)) / target_fps
    if t.size == 1:
        return np.zeros(target.size, np.int64)
    right = np.clip(np.searchsorted(t, target), 1, t.size - 1)
    left = right - 1
    idx = np.where(np.abs(t[left] - target) <= np.abs(t[right] - target), left, right).astype(np.int64)
    if idx.size == t.size and (idx == np.arange(t.size)).all():
        return None
    return idx


def _av_reason(exc: Exception) -> str:
    msg = getattr(exc, "strerror", None) or str(exc)
    return f"{type(exc).__name__}: {msg}"
