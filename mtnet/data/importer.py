"""Import a user recording (video + tactile arrays) as a VT episode.

:func:`import_recording` turns one real recording into one episode of the
dataset format (``mtnet/data/format.py``) and adds it to a dataset directory,
creating the dataset when the directory does not hold one yet.

Accepted files
--------------

* **Video** (``video=``): any file PyAV (FFmpeg) can decode; MP4/H.264 is
  the usual one. It is checked by decoding it, never by its name: a file that
  is not a video, has no video stream, has no frames, or is truncated (fewer
  frames decode than its header declares, or the decoder fails part-way) is
  rejected.
* **Frames** (``frames_dir=``) instead of a video: a directory of ``.png`` /
  ``.jpg`` / ``.jpeg`` images, one per frame, taken in name order (runs of
  digits compare as numbers, so ``f2.png`` comes before ``f10.png``; other
  files are ignored). All must decode and have the same size.
* **Tactile** (``tactile=``, required): the force on every taxel of the hand,
  newtons, in each taxel's own frame (normal, shear-u, shear-v), one row per
  frame:

  - ``.npy``: an array (T, N, 3), or (T, N) for normal force only (the two
    shear components are then stored as zero);
  - ``.npz``: the same array under the name ``forces``;
  - ``.csv``: one line per frame (an optional header line first), either
    N*3 columns in taxel-major order ``n0,u0,v0,n1,u1,v1,...`` or N columns
    (normal only).

  N must be the hand's taxel count; values must be finite. The normal
  component is positive when pressed (``docs/hand-format.md``): a normal force
  below ``-NEGATIVE_NORMAL_TOLERANCE`` (-0.01 N, a fifth of the contact
  threshold: the noise of a tared sensor passes, a sign mistake does not) is
  refused.
* **Contact** (``contact=``, optional): (T, S) 0/1 per sensor, ``.npy``,
  ``.npz`` (array ``contact``) or ``.csv``. Without it contact is computed
  from the forces with the documented rule: a sensor is in contact when its
  largest taxel force magnitude exceeds ``contact_threshold`` (0.05 N).
* **Joints** (``joints=``, optional): (T, J) joint angles in radians, in the
  hand's joint order, ``.npy``, ``.npz`` (array ``joints``) or ``.csv``,
  each within its limits in the hand description give or take
  ``JOINT_LIMIT_TOLERANCE`` (0.05 rad, about 3 degrees, for a calibration
  offset); one further out is refused, naming the joint and the frame.
  Without it the joints are stored as zeros and listed under ``missing`` in
  the episode meta (so are ``hand_pose``, stored as the identity pose, and
  ``object_pose``, stored with no objects).

Frame rate
----------

Every episode is at 30 Hz (``timestamps = arange(T) / 30``). ``fps`` is the
rate of the tactile rows; when it is not given the tactile rows are taken to
be one per video frame (one per image of a frames directory). The rule:

* if the video's rate equals the tactile rate (or frames come from a
  directory, which has no timing), the frame count must equal the tactile
  row count, one to one, and that rate must be 30 Hz (within 0.2 %, so an
  NTSC 29.97 fps video paired frame by frame counts as 30 Hz, with a note);
* if they differ, the video is resampled to 30 Hz (the frame nearest in
  time, the earlier on a tie), but only when ``fps=30`` says the tactile
  array is at 30 Hz; the two durations must then agree within a frame.

Any other combination is an error: resample the tactile rows to 30 Hz
yourself and pass ``fps=30``.

Image size
----------

A new dataset takes the recording's size, or ``width``/``height`` when given
(frames are resized; one of them alone keeps the aspect ratio, both may
change it, which the note then says). When appending, frames whose size
differs from the dataset's are resized to it and the episode meta notes it
(``notes``, ``original_size``), but only when the aspect ratio (width /
height) stays within ``ASPECT_TOLERANCE`` (1 %): resizing a 640x360 video to a
160x120 dataset would stretch it, so it is refused; crop it to the dataset's
aspect first.

Safety
------

Everything is read and checked before anything is written. A new dataset is
built in a temporary directory beside ``out_root`` and renamed into place; an
episode added to an existing dataset is written atomically first, then the
manifest atomically, under an exclusive lock on the dataset directory, and the
episode is removed again if the manifest cannot be written. On any error the
dataset directory is left as it was. A bad input, or a dataset it cannot be
added to, raises :class:`RecordingError` (a
:class:`~mtnet.data.format.DatasetFormatError`, so a ``ValueError``) naming
the file and the problem; a failure of the disk while writing raises the
``OSError`` itself, after the clean-up.
"""

from __future__ import annotations

import contextlib
import csv
import fcntl
import math
import os
import re
import shutil
import tempfile
from pathlib import Path
from typing import Callable, Iterator

import numpy as np

from mtnet.data import format as fmt
from mtnet.video import resize_frame as _resize

DATASET_FPS = 30
PAIRED_RATE_TOLERANCE = 0.002  # 29.97 fps paired frame by frame counts as 30 Hz
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
ARRAY_SUFFIXES = (".npy", ".npz", ".csv")
IMPORTED_OBJECT = "unknown"  # the manifest's "object" of an imported episode
IDENTITY_POSE = (0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)  # position, quaternion w, x, y, z
# A normal force below -0.01 N is a sign mistake, not noise: the normal is positive when
# pressed (docs/hand-format.md), a tared sensor's noise is a few mN, and a negated array
# would still make contact (the contact rule reads the magnitude, threshold 0.05 N)
NEGATIVE_NORMAL_TOLERANCE = 0.01  # N
# A fingertip taxel of about a square millimetre seldom carries more than a few
# newtons; one far above this is more likely millinewtons or raw counts read as
# newtons. Noted, not refused: a hand with large taxels may carry it.
LARGE_TAXEL_FORCE = 50.0  # N
JOINT_LIMIT_TOLERANCE = 0.05  # rad (about 3 degrees) beyond a joint's limits: a calibration offset
MODEL_WINDOW = 5  # K of the presets (MTNetConfig.k): a shorter recording holds no window
ASPECT_TOLERANCE = 0.01  # relative change of width / height that resizing an appended recording may make


# For the CLI's --help: the accepted files, in short.
IMPORT_HELP = """\
The accepted files (--out DIR: a dataset, created when DIR holds none):
  --video FILE     a video FFmpeg decodes (checked by decoding it), or
  --frames DIR     a directory of .png/.jpg frames, in name order, one size
  --tactile FILE   forces per frame, newtons, (normal, shear-u, shear-v) per taxel:
                   .npy (T,N,3) or (T,N) normal only; .npz array 'forces';
                   .csv one line per frame, N*3 columns n0,u0,v0,n1,... (or N);
                   the normal is positive when pressed (below -0.01 N is refused)
  --contact FILE   optional (T,S) 0/1 per sensor (.npy/.npz/.csv); else force > 0.05 N
  --joints FILE    optional (T,J) radians (.npy/.npz/.csv) in the hand's joint order,
                   within its limits (+-0.05 rad); else zeros
  --hand FILE      the hand JSON; appending uses the dataset's (a given one must match)
  --fps HZ         the tactile rate; 30 resamples a video at another rate to 30 Hz
Frames and tactile rows must pair one to one at 30 Hz unless --fps 30 resamples.
Appended frames are resized to the dataset's size if the aspect ratio stays (1 %);
crop a recording of another aspect first."""


def format_result(result: dict) -> str:
    """One line for the CLI about what :func:`import_recording` did."""
    verb = "created dataset with" if result["created"] else "added"
    line = f"{result['root']}: {verb} episode {result['id']} ({result['frames']} frames, {result['split']}) -> {result['file']}"
    lines = [line] + [f"  note: {n}" for n in result.get("notes", [])]
    count, size = result.get("removed_leftovers") or (0, 0)
    if count:
        lines.append(f"  removed {count} temporary file(s) ({size / 1e6:.1f} MB) left by an interrupted import or generate")
    return "\n".join(lines)


class RecordingError(fmt.DatasetFormatError):
    """A recording to import is unreadable or inconsistent; the message names the file."""


# ----------------------------------------------------------------- public API
def import_recording(
    out_root,
    *,
    video=None,
    frames_dir=None,
    tactile,
    hand=None,
    contact=None,
    joints=None,
    split: str = "train",
    fps: float | None = None,
    name: str | None = None,
    width: int | None = None,
    height: int | None = None,
    contact_threshold: float = 0.05,
) -> dict:
    """Add one recording to the dataset in ``out_root`` as a new VT episode.

    Give exactly one of ``video`` (a video file) or ``frames_dir`` (a
    directory of PNG/JPEG frames), and ``tactile`` (``.npy`` (T, N, 3) or
    (T, N) normal-only, ``.npz`` with array ``forces``, or ``.csv`` with N*3
    columns per frame, taxel-major ``n,u,v``). Optional: ``contact`` (T, S)
    0/1 and ``joints`` (T, J) as ``.npy``/``.npz``/``.csv``. ``hand`` is a
    :class:`~mtnet.hand.description.HandDescription` or a hand JSON path
    (default: the dataset's hand, or the default robot hand for a new
    dataset). ``fps`` is the tactile rate (see the module docstring for the
    30 Hz resampling rule); ``width``/``height`` set a new dataset's image
    size. The dataset is created (``"source": "imported"``) when
    ``out_root`` holds none.

    Returns the new manifest entry (``id``, ``file``, ``split``, ``object``,
    ``unseen_object``, ``frames``, ``stats``, ``source``, ``name``)
    plus ``root``, ``path`` (the episode file), ``created`` (whether the
    dataset was created) and ``notes``. Raises :class:`RecordingError`.
    """
    from mtnet.data.generate import _episode_stats
    from mtnet.sim.contact import sensor_max_force

    root = Path(out_root)
    if (video is None) == (frames_dir is None):
        raise RecordingError("give exactly one of a video file or a frames directory")
    if split not in fmt.SPLITS:
        raise RecordingError(f"split {split!r} is not one of {', '.join(fmt.SPLITS)}")
    if fps is not None:
        fps = _positive(fps, "fps")
    contact_threshold = _positive(contact_threshold, "contact_threshold")
    for key, value in (("width", width), ("height", height)):
        if value is not None and (isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1):
            raise RecordingError(f"{key} must be a positive whole number of pixels, got {value!r}")

    # ---- the dataset (if any) and the hand
    existing = _read_existing(root)
    hand = _resolve_hand(hand, root, existing)
    notes: list[str] = []
    if existing is not None:
        size = existing["image"]
        if (width is not None and width != size["width"]) or (height is not None and height != size["height"]):
            raise RecordingError(
                f"{root}: the dataset's images are {size['width']}x{size['height']}; "
                f"width/height {width}x{height} cannot change that (leave them out to resize to the dataset's size)"
            )

    def target_size(native_w: int, native_h: int) -> tuple[int, int]:
        if existing is not None:
            size = int(existing["image"]["width"]), int(existing["image"]["height"])
            if _aspect_change((native_w, native_h), size) > ASPECT_TOLERANCE:
                raise _AspectChanged((native_w, native_h), size, root)
            return size
        if width is not None and height is not None:
            return int(width), int(height)
        if width is not None:
            return int(width), max(1, round(native_h * width / native_w))
        if height is not None:
            return max(1, round(native_w * height / native_h)), int(height)
        return native_w, native_h

    # ---- the arrays
    tactile_label = _label(tactile)
    forces = _load_forces(tactile, hand)
    n_rows = forces.shape[0]

    # ---- the images
    if video is not None:
        clip = _decode_video(Path(video), target_size)
    else:
        clip = _read_frames_dir(Path(frames_dir), target_size)
    frames, source_label = clip["frames"], clip["label"]
    notes.extend(clip.get("warnings", []))  # a video stream cut short, say
    if clip["native"] != clip["size"]:
        (nw, nh), (w, h) = clip["native"], clip["size"]
        why = "the dataset's size" if existing is not None else "the requested width/height"
        stretch = ""
        if _aspect_change((nw, nh), (w, h)) > ASPECT_TOLERANCE:  # only a new dataset's width and height both given
            stretch = f"; the aspect ratio changed from {nw / nh:.3f} to {w / h:.3f}: the images are stretched"
        notes.append(f"frames resized from {nw}x{nh} to {w}x{h} ({why}){stretch}")

    # ---- frame rate: match frames to tactile rows
    src_fps = clip["fps"] if clip["fps"] is not None else (fps or DATASET_FPS)
    tact_fps = fps if fps is not None else src_fps
    resampled = False
    if video is not None and not _same_rate(src_fps, tact_fps):
        if not _same_rate(tact_fps, DATASET_FPS):
            raise RecordingError(
                f"{source_label} runs at {src_fps:g} fps but {tactile_label} at {tact_fps:g} Hz: dataset episodes are "
                f"{DATASET_FPS} Hz, and the importer resamples only the video: resample the tactile rows to {DATASET_FPS} Hz "
                f"and pass --fps {DATASET_FPS} (the video is then resampled to match)"
            )
        frames = _resample(frames, clip["times"], src_fps, n_rows, source_label, tactile_label)
        resampled = True
        notes.append(f"video resampled from {src_fps:g} fps to {DATASET_FPS} Hz (nearest frame)")
    elif frames.shape[0] != n_rows:
        hint = "" if video is None else (
            f"; if the tactile rows are at {DATASET_FPS} Hz and the video at another rate, pass fps={DATASET_FPS} (`mtnet data import --fps {DATASET_FPS}`) to resample the video"
        )
        raise RecordingError(
            f"{tactile_label} has {n_rows} rows (frames) but {source_label} has {frames.shape[0]} frames"
            f"{'' if video is None else f' at {src_fps:g} fps'}: they must match one to one{hint}"
            + "".join(f" (and {w})" for w in clip.get("warnings", []))
        )
    if not resampled:
        if abs(tact_fps - DATASET_FPS) > PAIRED_RATE_TOLERANCE * DATASET_FPS:
            what = f"{source_label} and {tactile_label} run" if video is not None else f"{tactile_label} runs"
            raise RecordingError(
                f"{what} at {tact_fps:g} Hz, but dataset episodes are {DATASET_FPS} Hz: resample the tactile rows "
                f"to {DATASET_FPS} Hz and pass fps={DATASET_FPS} (`mtnet data import --fps {DATASET_FPS}`; a video at another rate is then resampled to match)"
            )
        if not _same_rate(tact_fps, DATASET_FPS):
            notes.append(f"{tact_fps:g} Hz frames and rows paired one to one and stored as {DATASET_FPS} Hz")

    if n_rows < MODEL_WINDOW:
        notes.append(f"{n_rows} frames, fewer than the {MODEL_WINDOW} of the demo preset's window: no window of it can be "
                     "trained or scored (mtnet eval skips it)")
    largest = np.linalg.norm(forces, axis=-1)
    if largest.max() > LARGE_TAXEL_FORCE:
        t, k = np.unravel_index(int(np.argmax(largest)), largest.shape)
        notes.append(f"the largest taxel force is {largest[t, k]:.4g} N (frame {t}, taxel {k}), above {LARGE_TAXEL_FORCE:g} N: forces are "
                     "read as newtons; if the sensor reports millinewtons or raw counts, convert them and import again")

    # ---- contact and joints
    if contact is not None:
        contact_arr = _load_contact(contact, hand, n_rows)
        contact_source = "file"
    else:
        contact_arr = sensor_max_force(hand, forces) > contact_threshold
        contact_source = f"computed (largest taxel force magnitude > {contact_threshold:g} N)"
    missing = ["hand_pose", "object_pose"]
    if joints is not None:
        joints_arr = _load_joints(joints, hand, n_rows)
    else:
        joints_arr = np.zeros((n_rows, hand.n_joints), dtype=np.float32)
        missing.insert(0, "joints")

    stats = _episode_stats(hand, forces, contact_arr)
    rec_name = str(name) if name is not None else Path(video if video is not None else frames_dir).stem
    arrays = {
        "frames": frames,
        "forces": forces,
        "contact": contact_arr,
        "joints": joints_arr,
        "hand_pose": np.tile(np.asarray(IDENTITY_POSE, dtype=np.float32), (n_rows, 1)),
        "object_pose": np.zeros((n_rows, 0, 7), dtype=np.float32),
        "timestamps": np.arange(n_rows, dtype=np.float64) / DATASET_FPS,
    }
    meta = {
        "domain": "robot",
        "episode": None,  # filled in under the lock
        "split": split,
        "name": rec_name,
        "object": IMPORTED_OBJECT,
        "unseen_object": False,
        "objects": [],
        "events": [],
        "fps": DATASET_FPS,
        "hand_identity": hand.identity(),
        "joint_names": hand.joint_names,
        "contact_threshold_n": float(contact_threshold),
        "contact_source": contact_source,
        "camera": None,
        "stats": stats,
        "source": "imported",
        "missing": missing,
        "recording": {
            "video": Path(video).name if video is not None else None,
            "frames_dir": Path(frames_dir).name if frames_dir is not None else None,
            "tactile": _name(tactile),
            "contact": _name(contact) if contact is not None else None,
            "joints": _name(joints) if joints is not None else None,
            "source_fps": float(src_fps) if clip["fps"] is not None else None,
            "tactile_fps": float(tact_fps),
            "source_frames": int(clip["frames"].shape[0]),
            "resampled": resampled,
        },
        "original_size": {"width": clip["native"][0], "height": clip["native"][1]},
        "notes": notes,
    }
    entry = {
        "split": split,
        "object": IMPORTED_OBJECT,
        "unseen_object": False,
        "frames": int(n_rows),
        "stats": stats,
        "source": "imported",
        "name": rec_name,
        "recording_sha256": _digest(arrays),
    }
    removed = _remove_leftovers(root)
    if existing is None:
        path, created = _create_dataset(root, hand, meta, arrays, entry, clip["size"])
    else:
        path = _append(root, hand, existing, meta, arrays, entry)
        created = False
    return {**entry, "root": str(root), "path": str(path), "created": created, "notes": notes, "removed_leftovers": removed}


# ----------------------------------------------------------------- writing
def _digest(arrays: dict) -> str:
    """The stored frames and forces' sha256: the same recording imported twice has the same."""
    import hashlib

    h = hashlib.sha256()
    for name in ("frames", "forces"):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}{a.dtype.str}{a.shape}".encode())
        h.update(memoryview(a).cast("B"))
    return h.hexdigest()


def _check_not_listed(root: Path, episodes: list, entry: dict) -> None:
    """Refuse a recording the dataset holds already (imported twice, it could sit in
    train and test at once) or another under a name it holds (a name says which it is)."""
    for e in episodes:
        if e.get("source") != "imported":
            continue
        where = f"episode {e['id']}, {e['split']} split"
        if e.get("recording_sha256") == entry["recording_sha256"]:
            raise RecordingError(f"{root} already holds this recording, as {e.get('name')!r} ({where}): the same frames and "
                                 "forces imported again would be two episodes of one, in train and test alike")
        if e.get("name") == entry["name"]:
            raise RecordingError(f"{root} already holds a recording named {entry['name']!r} ({where}); import this one "
                                 "with --name NAME")


def _manifest_hand(hand) -> dict:
    return {
        "file": fmt.HAND_FILE,
        "identity": hand.identity(),
        "taxels": hand.n_taxels,
        "sensors": hand.n_sensors,
        "fingers": hand.n_fingers,
        "sensor_names": hand.sensor_names,
        "joint_names": hand.joint_names,
    }


def _with_totals(manifest: dict) -> dict:
    from mtnet.data.generate import totals

    manifest["totals"] = totals({"hand_sequences": [], **manifest})
    return manifest


def _ordered_entry(eid: int, file: str, entry: dict) -> dict:
    return {"id": eid, "file": file, **entry}


IMPORT_TMP = ".import.tmp"  # the suffix of the folder a new dataset is built in, beside it


def _remove_leftovers(root: Path) -> tuple[int, int]:
    """Delete what imports (or generates) into ``root`` that were killed
    mid-write left: the dataset's temporary files, and the folders beside it
    that an import creating it was building it in. Never anything being
    written (its writer holds a lock on it). -> (how many, bytes)."""
    from mtnet.io import disk_bytes, in_use

    count, size = fmt.remove_leftover_temp_files(root) if (root / fmt.MANIFEST).is_file() else (0, 0)
    building = re.compile(rf"\.{re.escape(root.name)}\.[a-z0-9_]{{8}}{re.escape(IMPORT_TMP)}")  # mkdtemp's name, below
    try:
        beside = sorted(root.parent.iterdir())
    except OSError:
        beside = []
    for d in beside:
        if building.fullmatch(d.name) and d.is_dir() and not d.is_symlink() and not in_use(d):
            size += disk_bytes(d)
            shutil.rmtree(d, ignore_errors=True)
            count += 1
    return count, size


def _create_dataset(root: Path, hand, meta: dict, arrays: dict, entry: dict, size: tuple[int, int]) -> tuple[Path, bool]:
    """Build the whole dataset in a temporary directory and rename it into place ->
    (the episode's path, True); (its path, False) when another import created the
    dataset meanwhile and the recording was appended to it."""
    if root.exists() and not root.is_dir():
        raise RecordingError(f"{root}: exists and is not a directory")
    root.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{root.name}.", suffix=IMPORT_TMP, dir=root.parent))
    # locked while it is built: a later import's clean-up then knows it from a dead import's leftover
    held = os.open(tmp, os.O_RDONLY)
    fcntl.flock(held, fcntl.LOCK_EX)
    joined = False
    try:
        eid, file = 0, fmt.episode_file(0)
        meta = {**meta, "episode": eid}
        hand.save(tmp / fmt.HAND_FILE)
        fmt.write_episode(tmp / file, meta, arrays, kind="vt")
        manifest = {
            "name": root.name,
            "source": "imported",
            "hand": _manifest_hand(hand),
            "fps": DATASET_FPS,
            "image": {"width": int(size[0]), "height": int(size[1])},
            "complete": True,
            "episodes": [_ordered_entry(eid, file, entry)],
            "hand_sequences": [],
        }
        fmt.write_manifest(tmp, _with_totals(manifest))
        os.chmod(tmp, 0o777 & ~_umask())
        try:
            # rename(2) onto an empty directory replaces it; onto a non-empty one it fails
            os.rename(tmp, root)
        except OSError as exc:
            if not (root / fmt.MANIFEST).is_file():
                raise RecordingError(
                    f"{root}: cannot create the dataset there ({exc.strerror}); "
                    "it must be a new or empty directory, or an existing Mirror Touch dataset"
                ) from None
            joined = True  # another import made the dataset meanwhile: this recording joins it
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    finally:
        os.close(held)
    if joined:
        shutil.rmtree(tmp, ignore_errors=True)
        return _join(root, hand, meta, arrays, entry, size), False
    entry.update(id=eid, file=file)
    return root / file, True


def _join(root: Path, hand, meta: dict, arrays: dict, entry: dict, size: tuple[int, int]) -> Path:
    """Append to the dataset another import created at ``root`` while this one built its own."""
    seen = fmt.read_manifest(root)
    if seen.get("hand", {}).get("identity") != hand.identity() or seen.get("image") != {"width": int(size[0]), "height": int(size[1])}:
        raise RecordingError(f"{root}: another import created a dataset there meanwhile, of another hand or frame size; "
                             "import this recording into another --out")
    return _append(root, hand, seen, meta, arrays, entry)


def _append(root: Path, hand, seen: dict, meta: dict, arrays: dict, entry: dict) -> Path:
    """Write the episode, then the manifest, under an exclusive lock on ``root``."""
    with _locked(root):
        manifest = fmt.read_manifest(root)  # again: it may have changed while we decoded
        if manifest.get("hand", {}).get("identity") != seen["hand"]["identity"] or manifest.get("image") != seen["image"]:
            raise RecordingError(f"{root / fmt.MANIFEST}: the dataset changed while the recording was read; import again")
        episodes = list(manifest.get("episodes", []))
        _check_not_listed(root, episodes, entry)
        ids = [int(e["id"]) for e in episodes]
        files = {e.get("file") for e in episodes}
        eid = max(ids, default=-1) + 1
        # never overwrite a file that exists but the manifest does not list
        while fmt.episode_file(eid) in files or (root / fmt.episode_file(eid)).exists():
            eid += 1
        file = fmt.episode_file(eid)
        path = root / file
        vt_dir = root / fmt.VT_DIR
        vt_created = not vt_dir.exists()
        try:
            fmt.write_episode(path, {**meta, "episode": eid}, arrays, kind="vt")
            manifest["episodes"] = episodes + [_ordered_entry(eid, file, entry)]
            fmt.write_manifest(root, _with_totals(manifest))
        except BaseException:
            with contextlib.suppress(OSError):
                path.unlink()
            if vt_created:
                with contextlib.suppress(OSError):
                    vt_dir.rmdir()
            raise
    entry.update(id=eid, file=file)
    return path


@contextlib.contextmanager
def _locked(root: Path) -> Iterator[None]:
    """An exclusive lock on the dataset directory itself (no lock file is created)."""
    fd = os.open(root, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # releases the lock


def _umask() -> int:
    try:  # read it without changing it (os.umask would, for a moment, for every thread)
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


# ----------------------------------------------------------------- the dataset and hand
def _read_existing(root: Path) -> dict | None:
    """The manifest of the dataset in ``root``; None when a new one may be made there."""
    if not root.exists():
        return None
    if not root.is_dir():
        raise RecordingError(f"{root}: exists and is not a directory")
    if not (root / fmt.MANIFEST).exists():
        if any(root.iterdir()):
            raise RecordingError(
                f"{root}: not a Mirror Touch dataset (no {fmt.MANIFEST}) and not empty; "
                "import into a new or empty directory or into an existing dataset"
            )
        return None
    manifest = fmt.read_manifest(root)
    if not manifest.get("complete", False):
        raise RecordingError(
            f"{root / fmt.MANIFEST}: the dataset is not complete (its generation has not finished); "
            "finish `mtnet data generate` first, or import into another directory"
        )
    image = manifest.get("image") or {}
    if not isinstance(image.get("width"), int) or not isinstance(image.get("height"), int):
        raise RecordingError(f"{root / fmt.MANIFEST}: no image size (image.width, image.height)")
    return manifest


def _resolve_hand(hand, root: Path, existing: dict | None):
    """The hand to import with, checked against the dataset's when appending."""
    from mtnet.hand.description import HandDescription, HandFormatError

    source = "the given hand"
    if hand is not None and not isinstance(hand, HandDescription):
        source = str(hand)
        try:
            hand = HandDescription.load(hand)
        except HandFormatError as exc:  # its message names the file
            raise RecordingError(str(exc)) from None
    if existing is None:
        if hand is None:
            from mtnet.hand.robot import default_robot_hand

            hand = default_robot_hand()
        return hand
    hand_path = root / fmt.HAND_FILE
    try:
        stored = fmt.load_hand(root)
    except HandFormatError as exc:
        raise RecordingError(f"{exc} (the dataset's hand)") from None
    recorded = existing.get("hand", {}).get("identity")
    if stored.identity() != recorded:
        raise RecordingError(
            f"{hand_path}: identity {stored.identity()} disagrees with the manifest's {recorded}; the dataset is inconsistent"
        )
    if hand is None:
        return stored
    if hand.identity() != stored.identity():
        raise RecordingError(
            f"{source}: hand {hand.name!r} (identity {hand.identity()}, {hand.n_taxels} taxels) is not the hand of "
            f"the dataset in {root} (hand {stored.name!r}, identity {stored.identity()}, {stored.n_taxels} taxels, "
            f"in {hand_path}); import into a new dataset directory, or leave the hand out to use the dataset's"
        )
    return hand


# ----------------------------------------------------------------- arrays
def _label(src) -> str:
    if isinstance(src, np.ndarray):
        return "the given array"
    return str(src)


def _name(src) -> str:
    """What the episode meta records of an input: its file name, never the local path."""
    return "array" if isinstance(src, np.ndarray) else Path(src).name


def _names(names: list[str], most: int = 4) -> str:
    return ", ".join(names) if len(names) <= most + 1 else f"{', '.join(names[:most])}, ... {names[-1]}"


def _positive(value, what: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise RecordingError(f"{what} must be a positive number, got {value!r}") from None
    if not math.isfinite(v) or v <= 0:
        raise RecordingError(f"{what} must be a positive number, got {value!r}")
    return v


def _load_array(src, key: str) -> tuple[np.ndarray, bool]:
    """Load ``src`` (.npy, .npz array ``key``, .csv) -> (array, came from CSV)."""
    if isinstance(src, np.ndarray):
        return src, False
    path = Path(src)
    if not path.is_file():
        raise RecordingError(f"{path}: file not found" if not path.exists() else f"{path}: not a file")
    suffix = path.suffix.lower()
    if suffix not in ARRAY_SUFFIXES:
        raise RecordingError(f"{path}: unsupported file type {path.suffix or '(none)'!r}; use .npy, .npz or .csv")
    if suffix == ".csv":
        return _read_csv(path), True
    try:
        with open(path, "rb") as fh:
            magic = fh.read(6)
            fh.seek(0)
            if magic != b"\x93NUMPY" and not magic.startswith(b"PK"):  # numpy takes anything else for a pickle
                kind = "an .npy array" if suffix == ".npy" else "an .npz archive"
                raise RecordingError(f"{path}: not {kind} (it does not begin as NumPy writes one: a file of another kind, renamed?)")
            loaded = np.load(fh, allow_pickle=False)
            if isinstance(loaded, np.ndarray):
                if suffix == ".npz":
                    raise RecordingError(f"{path}: not an .npz archive (it holds a single .npy array)")
                return loaded, False
            with loaded as z:
                if suffix == ".npy":
                    raise RecordingError(f"{path}: not an .npy array (it is an .npz archive)")
                if key not in z.files:
                    found = ", ".join(z.files) or "none"
                    raise RecordingError(f"{path}: no array named {key!r} (arrays found: {found})")
                return z[key], False
    except RecordingError:
        raise
    except ValueError as exc:
        if "pickle" in str(exc).lower():
            raise RecordingError(f"{path}: holds Python objects (pickled), not a numeric array") from None
        raise RecordingError(f"{path}: not a readable {suffix} file ({exc})") from None
    except Exception as exc:  # OSError, EOFError, zipfile.BadZipFile, truncated headers, ...
        raise RecordingError(f"{path}: not a readable {suffix} file ({type(exc).__name__}: {exc})") from None


def _read_csv(path: Path) -> np.ndarray:
    """A CSV of numbers -> (rows, columns) float64. A header line first is skipped: one of
    names, no cell a number (a first data line with a typo is an error, not a header). A
    UTF-8 byte-order mark (spreadsheets' "CSV UTF-8") is dropped."""
    rows: list[np.ndarray] = []
    width, header = None, None
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:
            for lineno, row in enumerate(csv.reader(fh), start=1):
                if not row or all(not c.strip() for c in row):
                    continue
                try:
                    values = np.asarray(row, dtype=np.float64)
                except ValueError:
                    if not rows and width is None and not any(_is_number(c) or _separator(c) for c in row):  # a header
                        width, header = -1, row
                        continue
                    bad = next(c for c in row if not _is_number(c)).strip()
                    sep = _separator(bad)
                    hint = f" (values separated by {sep!r}: separate them by commas)" if sep else ""
                    shown = bad if len(bad) <= 40 else bad[:37] + "..."
                    raise RecordingError(f"{path} line {lineno}: {shown!r} is not a number{hint}") from None
                if width in (None, -1):
                    width = len(values)
                elif len(values) != width:
                    raise RecordingError(f"{path} line {lineno}: {len(values)} values, but the first data line has {width}")
                rows.append(values)
    except UnicodeDecodeError:
        raise RecordingError(f"{path}: not a text (CSV) file") from None
    except OSError as exc:
        raise RecordingError(f"{path}: cannot read ({exc.strerror})") from None
    if not rows:
        raise RecordingError(f"{path}: no data lines")
    if header is not None:
        _check_column_order(path, header)
    return np.stack(rows)


def _check_column_order(path: Path, header: list[str]) -> None:
    """Refuse a header whose names number the columns component-major (n0..n1139,
    u0..u1139, v0..): the columns are read taxel-major (n0,u0,v0,n1,...), so such a
    file was imported scrambled, without a word. Names without numbers, or numbered
    in the order read, pass."""
    import re

    numbers = [re.search(r"(\d+)\s*$", c) for c in header]
    if len(header) % 3 or not all(numbers):
        return
    ids = [int(m.group(1)) for m in numbers]
    n = len(ids) // 3
    base = min(ids)  # 0- or 1-based
    if ids == [base + i % n for i in range(len(ids))] and n > 1:
        raise RecordingError(
            f"{path}: its header numbers the columns {header[0].strip()}, {header[1].strip()} ... {header[n].strip()}: "
            f"component by component ({n} of each), but the columns are read taxel by taxel (n0,u0,v0,n1,u1,v1,...): "
            "reorder them (an array of shape (T, 3, N): transpose it to (T, N, 3) and save it as .npy)")


def _separator(cell: str) -> str | None:
    """The separator of a cell that holds numbers separated by other than commas (a
    spreadsheet's ';' in a decimal-comma locale, a tab, a space), else None."""
    cell = cell.strip()
    return next((d for d in (";", "\t", " ") if d in cell and all(_is_number(v) for v in cell.split(d) if v)), None)


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _numeric(a: np.ndarray, label: str, what: str) -> None:
    if a.dtype.kind not in "fiu":
        raise RecordingError(f"{label}: {what} has dtype {a.dtype}, expected numbers (float)")


def _first_bad(a: np.ndarray) -> tuple[int, ...]:
    return tuple(int(i) for i in np.argwhere(~np.isfinite(a))[0])


def _load_forces(src, hand) -> np.ndarray:
    label = _label(src)
    a, from_csv = _load_array(src, "forces")
    _numeric(a, label, "the tactile array")
    n = hand.n_taxels
    layout = "(T, N, 3) forces (normal, shear-u, shear-v) or (T, N) normal forces"
    if from_csv:
        cols = a.shape[1]
        if cols == 3 * n:
            a = a.reshape(a.shape[0], n, 3)
        elif cols == n:
            pass  # normal only
        else:
            per = f"{cols / 3:g} taxels x 3" if cols % 3 == 0 else "not a multiple of 3"
            extra = (" (one column more than that: a time or frame-number column? remove it: rows are taken at the video's "
                     "rate, or --fps)") if cols in (3 * n + 1, n + 1) else ""
            raise RecordingError(
                f"{label}: {cols} columns per row ({per}), but hand {hand.name!r} has {n} taxels: expected "
                f"{3 * n} columns (n,u,v per taxel, taxel-major: n0,u0,v0,n1,...) or {n} (normal only){extra}"
            )
    if a.ndim == 3:
        if a.shape[2] != 3:
            raise RecordingError(f"{label}: shape {a.shape}: the last axis must hold 3 components (normal, shear-u, shear-v); expected {layout}")
    elif a.ndim != 2:
        raise RecordingError(f"{label}: shape {a.shape}, expected {layout}")
    if a.shape[0] == 0:
        raise RecordingError(f"{label}: no frames (0 rows)")
    if a.shape[1] != n:
        hint = " (a flattened (T, N*3) array? store it as (T, N, 3))" if a.ndim == 2 and a.shape[1] == 3 * n else ""
        hint = hint or ("; a recording of another hand is imported into a new dataset with --hand FILE, its description "
                        "(docs/hand-format.md)")
        raise RecordingError(f"{label}: {a.shape[1]} taxels per frame, but hand {hand.name!r} has {n}{hint}")
    if a.dtype.kind == "f" and not np.isfinite(a).all():
        t, k = _first_bad(a)[:2]
        raise RecordingError(f"{label}: NaN or infinite force at frame {t}, taxel {k}")
    with np.errstate(over="ignore"):
        forces = a.astype(np.float32)
        if not np.isfinite(forces).all():
            t, k = _first_bad(forces)[:2]
            raise RecordingError(f"{label}: force at frame {t}, taxel {k} is too large for float32 newtons")
        # the magnitude, |f| in float32 as everything downstream computes it, overflows far sooner (from ~1.8e19 N):
        # it would be stored as infinite, and dataset.json's statistics with it (not valid JSON)
        magnitude = np.linalg.norm(forces if forces.ndim == 3 else forces[..., None], axis=-1)
    if not np.isfinite(magnitude).all():
        t, k = _first_bad(magnitude)[:2]
        raise RecordingError(f"{label}: force at frame {t}, taxel {k} is too large ({float(np.abs(a[t, k]).max()):.3g}): its magnitude "
                             "overflows float32 newtons; convert the forces to newtons and import again")
    if forces.ndim == 2:
        forces = np.concatenate([forces[..., None], np.zeros(forces.shape + (2,), np.float32)], axis=-1)
    pulled = forces[..., 0] < -NEGATIVE_NORMAL_TOLERANCE
    if pulled.any():
        t, k = np.unravel_index(int(np.argmin(forces[..., 0])), pulled.shape)
        n = int(pulled.sum())
        raise RecordingError(
            f"{label}: normal force {forces[t, k, 0]:.4g} N at frame {t}, taxel {k}"
            f"{f' (the lowest of {n} below -{NEGATIVE_NORMAL_TOLERANCE:g} N)' if n > 1 else ''}: the normal component "
            f"is positive when pressed (docs/hand-format.md; noise down to -{NEGATIVE_NORMAL_TOLERANCE:g} N is accepted); "
            "if the sensor reports pressure as negative, negate the normal component before importing"
        )
    return np.ascontiguousarray(forces)


def _load_contact(src, hand, n_rows: int) -> np.ndarray:
    label = _label(src)
    a, _ = _load_array(src, "contact")
    if a.dtype.kind not in "biuf":
        raise RecordingError(f"{label}: contact has dtype {a.dtype}, expected 0/1 values")
    if a.ndim != 2:
        raise RecordingError(f"{label}: contact has shape {a.shape}, expected (T, S) = (frames, sensors)")
    if a.shape[1] != hand.n_sensors:
        raise RecordingError(f"{label}: {a.shape[1]} sensors per frame, but hand {hand.name!r} has {hand.n_sensors}")
    if a.shape[0] != n_rows:
        raise RecordingError(f"{label}: {a.shape[0]} rows (frames), but the tactile array has {n_rows}")
    if a.dtype.kind != "b":
        ok = (a == 0) | (a == 1)
        if not ok.all():
            t, s = (int(i) for i in np.argwhere(~ok)[0])
            raise RecordingError(f"{label}: contact must be 0 or 1, found {a[t, s].item():g} at frame {t}, sensor {s}")
    return np.ascontiguousarray(a.astype(bool))


def _load_joints(src, hand, n_rows: int) -> np.ndarray:
    label = _label(src)
    a, _ = _load_array(src, "joints")
    _numeric(a, label, "the joint array")
    if a.ndim != 2:
        raise RecordingError(f"{label}: joints have shape {a.shape}, expected (T, J) = (frames, joints) in radians")
    if a.shape[1] != hand.n_joints:
        raise RecordingError(f"{label}: {a.shape[1]} joints per frame, but hand {hand.name!r} has {hand.n_joints}")
    if a.shape[0] != n_rows:
        raise RecordingError(f"{label}: {a.shape[0]} rows (frames), but the tactile array has {n_rows}")
    out = a.astype(np.float32)
    if not np.isfinite(out).all():
        t, j = _first_bad(out)
        raise RecordingError(f"{label}: NaN or infinite joint angle at frame {t}, joint {j}")
    lim = hand.joint_limits
    outside = (out < lim[:, 0] - JOINT_LIMIT_TOLERANCE) | (out > lim[:, 1] + JOINT_LIMIT_TOLERANCE)
    if outside.any():
        t, j = (int(i) for i in np.argwhere(outside)[0])
        more = int(outside.sum()) - 1
        degrees = " (degrees? they must be radians)" if np.abs(out).max() > 2 * math.pi else ""
        raise RecordingError(
            f"{label}: joint {hand.joint_names[j]!r} (column {j}) is {out[t, j]:.4g} rad at frame {t}, outside its limits "
            f"[{lim[j, 0]:g}, {lim[j, 1]:g}] rad by more than {JOINT_LIMIT_TOLERANCE:g} rad"
            f"{f' ({more} more values are outside their limits)' if more else ''}{degrees}; "
            f"give radians in the hand's joint order ({_names(hand.joint_names)})"
        )
    return np.ascontiguousarray(out)


# ----------------------------------------------------------------- images
def _aspect_change(native: tuple[int, int], size: tuple[int, int]) -> float:
    """How much resizing ``native`` (w, h) to ``size`` changes width / height, relatively."""
    return abs((native[0] / native[1]) / (size[0] / size[1]) - 1.0)


class _AspectChanged(Exception):
    """Raised by ``target_size`` on the first frame (not a ValueError, so the
    decoder passes it on untouched); the caller turns it into a RecordingError."""

    def __init__(self, native: tuple[int, int], size: tuple[int, int], root: Path):
        super().__init__(native, size, root)
        self.native, self.size, self.root = native, size, root

    def message(self, label: str, video: bool) -> str:
        (nw, nh), (w, h) = self.native, self.size
        if nw * h > w * nh:  # wider than the dataset's: keep the height
            cw, ch = max(1, round(nh * w / h)), nh
        else:
            cw, ch = nw, max(1, round(nw * h / w))
        how = f" (e.g. `ffmpeg -i IN -vf crop={cw}:{ch} OUT`)" if video else ""
        return (
            f"{label}: {nw}x{nh} frames (aspect {nw / nh:.3f}) but the dataset in {self.root} is {w}x{h} "
            f"(aspect {w / h:.3f}): resizing would stretch them; crop the {'video' if video else 'frames'} to the "
            f"dataset's aspect first, to {cw}x{ch}{how}, or import into a new dataset directory"
        )


def _decode_video(path: Path, target_size: Callable[[int, int], tuple[int, int]]) -> dict:
    """Decode every frame of ``path`` (see :func:`mtnet.video.decode_video`)."""
    from mtnet.video import VideoError, decode_video

    try:
        return decode_video(path, target_size)
    except VideoError as exc:
        raise RecordingError(str(exc)) from None
    except _AspectChanged as exc:  # on the first frame: the rest is not decoded
        raise RecordingError(exc.message(str(path), video=True)) from None


def _natural_key(name: str) -> list:
    return [int(p) if p.isdigit() else p.lower() for p in re.split(r"(\d+)", name)]


def _read_frames_dir(path: Path, target_size: Callable[[int, int], tuple[int, int]]) -> dict:
    """Read every PNG/JPEG in ``path`` (name order) with OpenCV -> RGB frames."""
    import cv2

    if not path.is_dir():
        raise RecordingError(f"{path}: not a directory of frames" if path.exists() else f"{path}: directory not found")
    files = sorted(
        (p for p in path.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES and not p.name.startswith(".")),
        key=lambda p: _natural_key(p.name),
    )
    if not files:
        raise RecordingError(f"{path}: no .png or .jpg frames in it")
    frames = []
    native = size = None
    first = None
    for p in files:
        data = np.fromfile(p, dtype=np.uint8)
        img = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
        if img is None:
            raise RecordingError(f"{p}: not a readable image (it does not decode)")
        if native is None:
            native, first = (img.shape[1], img.shape[0]), p
            try:
                size = target_size(*native)
            except _AspectChanged as exc:
                raise RecordingError(exc.message(str(path), video=False)) from None
        elif (img.shape[1], img.shape[0]) != native:
            raise RecordingError(f"{p}: {img.shape[1]}x{img.shape[0]}, but the first frame {first.name} is {native[0]}x{native[1]}; all frames must have one size")
        frames.append(_resize(cv2.cvtColor(img, cv2.COLOR_BGR2RGB), size))
    return {"frames": np.stack(frames), "times": None, "fps": None, "native": native, "size": size, "label": str(path)}


# ----------------------------------------------------------------- timing
def _same_rate(a: float, b: float) -> bool:
    return abs(a - b) <= 1e-4 * max(a, b)


def _resample(frames: np.ndarray, times: np.ndarray, src_fps: float, n_rows: int, video_label: str, tactile_label: str) -> np.ndarray:
    """Pick, for each 30 Hz tactile row, the video frame nearest in time (the earlier on a tie)."""
    video_s = float(times[-1]) + 1 / src_fps  # its last frame's start, and that frame (a variable rate's own span)
    tactile_s = n_rows / DATASET_FPS
    if abs(video_s - tactile_s) > max(1 / src_fps, 1 / DATASET_FPS) + 1e-9:
        raise RecordingError(
            f"{video_label} lasts {video_s:.3f} s ({frames.shape[0]} frames at {src_fps:g} fps) but {tactile_label} "
            f"{tactile_s:.3f} s ({n_rows} rows at {DATASET_FPS} Hz): they must cover the same time"
        )
    want = np.arange(n_rows) / DATASET_FPS
    if len(times) == 1:
        return np.ascontiguousarray(np.repeat(frames, n_rows, axis=0))
    right = np.clip(np.searchsorted(times, want), 1, len(times) - 1)
    idx = np.where(want - times[right - 1] <= times[right] - want + 1e-9, right - 1, right)  # a tie: the earlier
    return np.ascontiguousarray(frames[idx])
