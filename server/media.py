"""Validating uploads by decoding them (never by file name) and decoding images."""

from __future__ import annotations

import base64
import binascii
import io
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image

from mtnet.video import frames_at_rate, quarter_turns


class MediaError(ValueError):
    """An upload that is not what it should be; ``status`` is the HTTP status to answer."""

    def __init__(self, message: str, status: int = 422):
        super().__init__(message)
        self.status = status


@dataclass
class VideoLimits:
    max_duration_s: float
    max_width: int
    max_height: int

    def check_size(self, w: int, h: int) -> None:
        long_, short = max(w, h), min(w, h)
        lim_long, lim_short = max(self.max_width, self.max_height), min(self.max_width, self.max_height)
        if long_ > lim_long or short > lim_short:
            raise MediaError(f"the video is {w}x{h}; the largest this server accepts is {lim_long}x{lim_short}", 413)


STILL_IMAGE_FORMATS = {"image2", "png_pipe", "jpeg_pipe", "webp_pipe", "bmp_pipe", "tiff_pipe", "gif", "apng"}


def check_header(head: bytes, limits: VideoLimits) -> bool:
    """Judge the first bytes of an upload that is still arriving: when they hold the
    container's header (MKV/WebM, an MP4 written with its index first, ...), refuse a video
    over the resolution or duration limit at once (413). -> whether the header was readable;
    an unreadable one decides nothing (the whole upload is validated when it has arrived)."""
    import av

    try:
        with av.open(io.BytesIO(head)) as container:
            if not container.streams.video:
                return False
            stream = container.streams.video[0]
            w, h = stream.codec_context.width, stream.codec_context.height
            duration = None
            if stream.duration is not None and stream.time_base:
                duration = float(stream.duration * stream.time_base)
            elif container.duration:
                duration = container.duration / 1e6
    except Exception:  # noqa: BLE001 - a partial file may fail in any way; that decides nothing
        return False
    if w and h:
        limits.check_size(w, h)
    if duration is not None and duration > limits.max_duration_s + 1e-6:
        raise MediaError(f"the video lasts {duration:.1f} s; the longest this server accepts is {limits.max_duration_s:g} s", 413)
    return bool(w and h)


def probe_video(path: str | Path, limits: VideoLimits, min_frames: int = 1) -> dict:
    """Check ``path`` is a decodable video within ``limits``: the container's
    header first (size, duration), then every frame is decoded (not converted),
    stopping as soon as a limit is passed. -> fps, frames, width, height, duration_s, and
    warnings where one was found (an MPEG-TS stream cut short: :func:`mtnet.video.ts_cut_short`)."""
    import av

    from mtnet.video import declared_duration, truncation, ts_cut_short

    path = Path(path)
    if path.stat().st_size == 0:
        raise MediaError("the upload is empty, not a video")
    try:
        container = av.open(str(path))
    except EOFError:
        raise MediaError("the file ends before any frame: a zero-frame or truncated video") from None
    except (av.error.FFmpegError, OSError, UnicodeDecodeError) as exc:
        reason = getattr(exc, "strerror", None) or "unreadable"  # FFmpeg's own words ("Invalid data found ..."), not a class name
        raise MediaError(f"not a video file that FFmpeg can read, or truncated ({reason.rstrip('.').lower()}); "
                         "export it again as MP4 (H.264) and upload that.") from None
    with container:
        fmt = container.format.name or ""
        if fmt in STILL_IMAGE_FORMATS or fmt.endswith("_pipe"):
            raise MediaError(f"this is an image ({fmt}), not a video; send a video, or the frames to /v1/predict")
        if not container.streams.video:
            raise MediaError("the file holds no video stream")
        stream = container.streams.video[0]
        w, h = stream.codec_context.width, stream.codec_context.height
        if w and h:
            limits.check_size(w, h)
        rate = stream.average_rate or stream.guessed_rate
        fps = float(rate) if rate else None
        declared = int(stream.frames or 0)
        declared_duration_s = declared_duration(container, stream)
        cut = ts_cut_short(path, container)  # a stream format cut short: no header to hold it against
        duration = None
        if stream.duration is not None and stream.time_base:
            duration = float(stream.duration * stream.time_base)
        elif container.duration:
            duration = container.duration / 1e6
        if duration is not None and duration > limits.max_duration_s + 1e-6:
            raise MediaError(f"the video lasts {duration:.1f} s; the longest this server accepts is {limits.max_duration_s:g} s", 413)
        if fps and declared and declared / fps > limits.max_duration_s + 1.0 / fps:
            raise MediaError(f"the video lasts {declared / fps:.1f} s; the longest this server accepts is {limits.max_duration_s:g} s", 413)
        n, first_t, last_t, turned = 0, None, None, False
        try:
            for frame in container.decode(stream):
                if (frame.width, frame.height) != (w, h):
                    if n == 0:
                        w, h = frame.width, frame.height
                        limits.check_size(w, h)
                    else:
                        raise MediaError(f"frame {n} is {frame.width}x{frame.height}, but the video started at {w}x{h}")
                if n == 0:  # a portrait video stored as landscape frames and a display matrix (mtnet.video.upright_rgb)
                    turned = quarter_turns(frame) % 2 == 1
                t = frame.time
                if t is not None:
                    if last_t is not None and t <= last_t:  # the job's 30 Hz resampling needs them in order
                        raise MediaError(f"frame time stamps must increase (frame {n} at {t - first_t:.4f} s after "
                                         f"{last_t - first_t:.4f} s); re-encode the video at a constant frame rate")
                    first_t = t if first_t is None else first_t
                    last_t = t
                    if last_t - first_t > limits.max_duration_s + 1e-6:
                        raise MediaError(f"the video lasts more than {limits.max_duration_s:g} s, the longest this server accepts", 413)
                n += 1
                if fps and n > (limits.max_duration_s + 1) * fps:
                    raise MediaError(f"the video has more than {n - 1} frames, over {limits.max_duration_s:g} s", 413)
        except MediaError:
            raise
        except (av.error.FFmpegError, OSError, ValueError) as exc:
            raise MediaError(f"decoding failed at frame {n} ({type(exc).__name__}); the video is truncated or corrupt") from None
    if n == 0:
        raise MediaError("the video has no frames")
    if not fps or not math.isfinite(fps) or fps <= 0:
        if first_t is not None and last_t is not None and last_t > first_t:
            fps = (n - 1) / (last_t - first_t)
        else:
            raise MediaError("the video's frame rate is unknown; convert it to a constant-rate video")
    short = truncation(n, declared, last_t - first_t if first_t is not None else None, fps, declared_duration_s)
    if short:
        raise MediaError(f"{short}; the video is truncated")
    span = last_t - first_t if first_t is not None else (n - 1) / fps  # from the first frame's start to the last's
    at_30 = frames_at_rate(span)  # frames after resampling to 30 Hz, as the job will count them
    if at_30 < min_frames:
        raise MediaError(f"the video has {n} frame(s) ({at_30} at 30 Hz); a prediction needs at least {min_frames}")
    w, h = (h, w) if turned else (w, h)  # the size a player shows, and the job's frames have
    info = {"fps": fps, "frames": n, "width": w, "height": h, "duration_s": span + 1 / fps}
    if cut:  # accepted, as the frames up to the cut are whole: the job says what was lost
        info["warnings"] = [f"the upload: {cut}"]
    return info


def iter_frames(path: str | Path, size: tuple[int, int]):
    """Decode ``path`` frame by frame -> (time s from the first frame, RGB uint8 frame resized to ``size`` (w, h)).

    For an upload :func:`probe_video` already accepted; memory stays one frame."""
    import av

    from mtnet.video import VideoError, resize_frame, upright_rgb

    first = None
    try:
        container = av.open(str(path))
    except (av.error.FFmpegError, OSError, ValueError) as exc:  # its text names the server's path: not for the job's reader
        reason = (getattr(exc, "strerror", None) or "unreadable").rstrip(".").lower()
        raise VideoError(f"the stored video cannot be opened any more ({reason}): it was damaged after the upload; "
                         "upload it again") from None
    with container:
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        rate = stream.average_rate or stream.guessed_rate
        fps = float(rate) if rate else 30.0
        try:
            for i, frame in enumerate(container.decode(stream)):
                t = frame.time if frame.time is not None else i / fps
                first = t if first is None else first
                yield t - first, resize_frame(upright_rgb(frame), size)
        except (av.error.FFmpegError, OSError, ValueError) as exc:
            raise VideoError(f"decoding failed while predicting ({type(exc).__name__}); the video is truncated or corrupt") from None


class Resampler:
    """Frames at any rate in, frames at ``fps`` out: for each output time j/fps (up to the
    last input time) the input frame nearest in time (ties: the earlier), as
    :func:`mtnet.video.resample_indices` picks them, but one frame at a time."""

    def __init__(self, fps: float = 30.0):
        self.fps = fps
        self.j = 0
        self.prev: tuple[int, float, np.ndarray] | None = None
        self.n_in = 0

    def push(self, t: float, frame: np.ndarray) -> list[tuple[int, np.ndarray]]:
        """-> the (source index, frame) pairs that are now decided."""
        i = self.n_in
        self.n_in += 1
        out = []
        if self.prev is not None:
            pi, pt, pf = self.prev
            if t <= pt:
                raise MediaError(f"frame time stamps must increase (frame {i} at {t:.4f} s after {pt:.4f} s)")
            while self.j / self.fps < t - 1e-9:
                target = self.j / self.fps
                out.append((pi, pf) if abs(pt - target) <= abs(t - target) else (i, frame))
                self.j += 1
        self.prev = (i, t, frame)
        return out

    def finish(self) -> list[tuple[int, np.ndarray]]:
        if self.prev is None:
            return []
        pi, pt, pf = self.prev
        out = []
        while self.j < frames_at_rate(pt, self.fps):
            out.append((pi, pf))
            self.j += 1
        return out


IMAGE_FORMATS = "PNG, JPEG, WebP, BMP, TIFF ..."


# The server judges an image's size itself (max_image_pixels, below), from the header
# alone; Pillow's own decompression-bomb check (a warning, then an error past twice its
# limit) would only stand in the way of reading that header, so it is off in this process.
Image.MAX_IMAGE_PIXELS = None


def image_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) from an image's header, its pixels not decoded; None when
    Pillow does not recognise the format or its header is broken."""
    try:
        with Image.open(io.BytesIO(data)) as im:
            return im.size
    except Exception:  # noqa: BLE001 - a crafted header makes Pillow's plugins raise anything (NotImplementedError, AttributeError, ...)
        return None


def json_error(exc: Exception) -> str:
    """What is wrong with a JSON document that ``json.loads`` refused with ``exc``."""
    if isinstance(exc, RecursionError):  # not a ValueError: arrays or objects nested past Python's recursion limit
        return "nested too deeply (arrays or objects inside each other, past Python's recursion limit)"
    return str(exc)


def loads_json(data: str | bytes, what: str = "JSON") -> object:
    """``json.loads``, with each way it fails (a syntax error, bytes that are not
    UTF-8, nesting too deep) a :class:`MediaError` (422) that says what is wrong."""
    try:
        return json.loads(data)
    except (ValueError, RecursionError) as exc:
        raise MediaError(f"malformed {what}: {json_error(exc)}") from None


def decode_image(data: bytes, what: str = "image", max_pixels: int | None = None, max_bytes: int | None = None) -> np.ndarray:
    """PNG/JPEG/... bytes -> (H, W, 3) RGB uint8 (validated by decoding). With
    ``max_pixels``, the header's size is checked first (413 over it), so a small
    file that expands into a huge image is refused before its pixels take memory;
    with ``max_bytes``, a file larger than that is refused (413) before it is read."""
    import cv2

    if not data:
        raise MediaError(f"{what} is empty")
    if max_bytes is not None and len(data) > max_bytes:
        raise MediaError(f"{what} is {len(data)} bytes; an image is at most {max_bytes} bytes "
                         "(setting max_image_bytes, MTNET_MAX_IMAGE_BYTES)", 413)
    if max_pixels is not None:
        size = image_size(data)
        if size is None:
            raise MediaError(f"{what} does not decode as an image ({IMAGE_FORMATS})")
        w, h = size
        if w * h > max_pixels:
            raise MediaError(
                f"{what} is {w}x{h} ({w * h / 1e6:.1f} megapixels); the most this server decodes is {max_pixels / 1e6:.1f} megapixels a frame "
                "(setting max_image_pixels, MTNET_MAX_IMAGE_PIXELS); send smaller frames: the model resizes each to its own far smaller input", 413)
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise MediaError(f"{what} does not decode as an image ({IMAGE_FORMATS})")
    return np.ascontiguousarray(img[..., ::-1])


def decode_base64_image(text: str, what: str = "image", max_pixels: int | None = None, max_bytes: int | None = None) -> np.ndarray:
    """A base64 string (or a ``data:`` URL) of an image's bytes -> as :func:`decode_image`."""
    if not isinstance(text, str):
        raise MediaError(f"{what} must be a base64 string")
    if text.startswith("data:"):
        text = text.partition(",")[2]
    try:
        data = base64.b64decode(text, validate=True)
    except (binascii.Error, ValueError):
        raise MediaError(f"{what} is not valid base64") from None
    return decode_image(data, what, max_pixels, max_bytes)
