"""The Mirror Touch dataset format (version 1), its writer and its readers.

A dataset is a directory (full reference: ``docs/data-format.md``)::

    dataset.json            manifest: format, version, hand, splits, episode list
    robot_hand.json         the hand description every tactile array refers to
    vt/ep_00000.npz         one VT episode per file (robot domain)
    human/seq_00000.npz     one Hand-dataset sequence per file (human domain)
    human/truth/seq_00000.json  the true time alignment of that sequence
    human/pairs.csv         frame pairs: sequence, human_frame, episode, robot_frame

Every ``.npz`` holds plain arrays (never pickled objects; read them with
``np.load(path, allow_pickle=False)``) and a ``meta`` array holding one JSON
string. Readers check the format name and version, every array's dtype and
shape, and that the tactile arrays agree with the hand; a failure raises
:class:`DatasetFormatError` naming the file and the problem.
"""

from __future__ import annotations

import json
import re
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mtnet.io import atomic_savez, atomic_write_text, read_json, remove_files, stale_temp_files

FORMAT_NAME = "mtnet-dataset"
FORMAT_VERSION = 1
MANIFEST = "dataset.json"
HAND_FILE = "robot_hand.json"
VT_DIR = "vt"
HUMAN_DIR = "human"
TRUTH_DIR = "human/truth"
PAIRS_FILE = "human/pairs.csv"
PAIRS_HEADER = "sequence,human_frame,episode,robot_frame"
SPLITS = ("train", "val", "test")


class DatasetFormatError(ValueError):
    """A dataset file is missing, corrupt or inconsistent; the message names it."""


# field -> (dtype kind, shape with symbols): T frames, H, W, N taxels, S sensors,
# J joints, O objects, M pairs
VT_FIELDS = {
    "frames": (np.uint8, ("T", "H", "W", 3)),
    "forces": (np.float32, ("T", "N", 3)),
    "contact": (np.bool_, ("T", "S")),
    "joints": (np.float32, ("T", "J")),
    "hand_pose": (np.float32, ("T", 7)),
    "object_pose": (np.float32, ("T", "O", 7)),
    "timestamps": (np.float64, ("T",)),
}
HUMAN_FIELDS = {
    "frames": (np.uint8, ("T", "H", "W", 3)),
    "joints": (np.float32, ("T", "J")),
    "hand_pose": (np.float32, ("T", 7)),
    "object_pose": (np.float32, ("T", "O", 7)),
    "timestamps": (np.float64, ("T",)),
    "pairs": (np.int32, ("M", 2)),
}


@dataclass
class Episode:
    """One episode or sequence as read from disk (arrays as stored)."""

    path: Path
    meta: dict
    arrays: dict[str, np.ndarray]

    def __getattr__(self, name: str) -> np.ndarray:
        arrays = self.__dict__.get("arrays", {})
        if name in arrays:
            return arrays[name]
        raise AttributeError(name)

    @property
    def n_frames(self) -> int:
        return int(self.meta["frames"])


def episode_file(index: int) -> str:
    return f"{VT_DIR}/ep_{index:05d}.npz"


def sequence_file(index: int) -> str:
    return f"{HUMAN_DIR}/seq_{index:05d}.npz"


def truth_file(index: int) -> str:
    return f"{TRUTH_DIR}/seq_{index:05d}.json"


# --------------------------------------------------------------------- writing
def write_episode(path: str | Path, meta: dict, arrays: dict[str, np.ndarray], kind: str = "vt", compress: bool = True) -> None:
    """Check ``arrays`` against the schema and write them atomically."""
    fields = VT_FIELDS if kind == "vt" else HUMAN_FIELDS
    meta = {"format": FORMAT_NAME, "version": FORMAT_VERSION, "kind": kind, **meta}
    out = {}
    for name, (dtype, _) in fields.items():
        if name not in arrays:
            raise DatasetFormatError(f"{path}: missing array {name!r}")
        out[name] = np.ascontiguousarray(arrays[name], dtype=dtype)
    meta["frames"] = int(out["frames"].shape[0])
    _check(Path(path), meta, out, fields, hand_sizes=None)
    out["meta"] = np.array(json.dumps(meta))
    atomic_savez(path, compress=compress, **out)


# --------------------------------------------------------------------- reading
def read_episode(path: str | Path, hand_sizes: dict | None = None, frames: bool = True) -> Episode:
    """Read and validate one ``.npz`` (VT episode or human sequence).

    ``hand_sizes`` ({"N": taxels, "S": sensors, "J": joints}) makes the
    tactile shapes be checked against the hand; ``frames=False`` skips
    decoding the images (fast, for statistics). The hand itself is taken
    for its sizes too.
    """
    path = Path(path)
    if hand_sizes is not None and not isinstance(hand_sizes, dict):
        if not all(hasattr(hand_sizes, a) for a in ("n_taxels", "n_sensors", "n_joints")):
            raise TypeError(f"hand_sizes must be a hand or its sizes (mtnet.data.format.hand_sizes(hand)), not {type(hand_sizes).__name__}")
        hand_sizes = {"N": hand_sizes.n_taxels, "S": hand_sizes.n_sensors, "J": hand_sizes.n_joints}
    if hand_sizes is not None and not set(hand_sizes) <= {"N", "S", "J"}:
        raise TypeError(f"hand_sizes has keys {sorted(hand_sizes)}; it takes N (taxels), S (sensors) and J (joints)")
    opened = False  # np.load reads a file that is no zip as a pickle, and refuses it as it refuses object arrays
    try:
        with np.load(path, allow_pickle=False) as z:
            opened = True
            if "meta" not in z.files:
                raise DatasetFormatError(f"{path}: not a Mirror Touch episode (no 'meta' array)")
            raw = z["meta"]
            if raw.dtype.kind != "U" or raw.ndim != 0:  # str() of bytes or of an array is no JSON: it read as "corrupt"
                raise DatasetFormatError(f"{path}: its 'meta' is a {raw.dtype} array of shape {raw.shape}; the format stores "
                                         "it as a 0-d string array of JSON (np.array(json.dumps(meta)))")
            meta = json.loads(str(raw))
            if not isinstance(meta, dict):
                raise DatasetFormatError(f"{path}: not a Mirror Touch episode (its 'meta' is not a JSON object)")
            check_version(meta, path)
            check_meta(meta, path)
            fields = VT_FIELDS if meta["kind"] == "vt" else HUMAN_FIELDS
            names = [n for n in fields if frames or n != "frames"]
            missing = [n for n in names if n not in z.files]
            if missing:
                kind = "a robot episode's (kind \"vt\")" if meta["kind"] == "vt" else "a human sequence's (kind \"human\")"
                raise DatasetFormatError(f"{path}: missing arrays {', '.join(missing)}, which {kind} meta calls for")
            arrays = {n: z[n] for n in names}
    except FileNotFoundError:
        raise DatasetFormatError(f"{path}: file not found; {_rewrite_advice(path, missing=True)}") from None
    except DatasetFormatError:
        raise
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError) as exc:  # JSONDecodeError is a ValueError
        if opened and isinstance(exc, ValueError) and "allow_pickle" in str(exc):  # whole, but of a kind never loaded
            raise DatasetFormatError(f"{path}: holds an array of Python objects, which is never loaded (unpickling runs code); "
                                     "store numbers in numeric arrays and the meta as a 0-d string array of JSON") from None
        raise DatasetFormatError(
            f"{path}: corrupt or truncated episode file ({type(exc).__name__}: {exc}); {_rewrite_advice(path)}"
        ) from None
    _check(path, meta, arrays, {n: f for n, f in fields.items() if n in arrays}, hand_sizes)
    return Episode(path, meta, arrays)


def _rewrite_advice(path: Path, missing: bool = False) -> str:
    """How to replace the unreadable (or ``missing``) episode file ``path``, by
    where it came from: the manifest of the dataset it lies in
    (``DIR/vt/ep_XXXXX.npz``) says whether it is an imported recording or a
    synthetic episode, and whether the dataset also holds imported recordings
    (generate refuses it)."""
    delete = "" if missing else "delete it and "
    root, rel = path.parent.parent, f"{path.parent.name}/{path.name}"
    try:
        manifest = read_json(root / MANIFEST, DatasetFormatError)
        entries = list(manifest.get("episodes", [])) + list(manifest.get("hand_sequences", []))
        entry = next((e for e in entries if e.get("file") == rel), None)
        imported = [e for e in manifest.get("episodes", []) if e.get("source") == "imported"]
    except Exception:  # no manifest, or a broken one: advice for either kind
        entry = None
    if entry is None:
        return (f"{delete}rewrite it: a synthetic episode with `mtnet data generate` and the dataset's settings, "
                "an imported recording with `mtnet data import`")
    if entry.get("source") == "imported" or (manifest.get("source") == "imported" and "source" not in entry):
        return (f"it is imported recording {entry.get('name', entry.get('id'))!r}: {'' if missing else 'delete the file, '}remove its entry "
                f"(id {entry.get('id')}) from {root / MANIFEST}, and import the recording again (`mtnet data import --out {root} ...`)")
    if imported:
        return (f"it is synthetic, but {root} also holds {len(imported)} imported recording(s), so `mtnet data generate` "
                f"refuses it: generate the same synthetic dataset (the settings in {MANIFEST}'s `generator`) into another "
                f"directory and copy {rel} from there (a seed gives the same files)")
    return f"{delete}run `mtnet data generate` again with the same settings to rewrite it"


def fill_from_file(root: str | Path, item: dict, kind: str, made_by: str | None = None, unsigned: bool = True) -> bool:
    """Whether the file(s) of manifest entry ``item`` (a VT episode, ``kind``
    "vt", or a human sequence, "human") exist whole; if so, fills in the summary
    (``frames``, and ``stats`` or ``pairs``) that a manifest saved before the file
    was written lacks. `mtnet data generate` resumes by it, `mtnet data info`
    counts by it.

    ``made_by``: the digest of what would make this file now (the generator's
    ``made_by``); a file whose meta records another is not it. One that records
    none (written before files did) counts only if ``unsigned``."""
    root = Path(root)
    if kind == "human" and not (root / item["truth"]).exists():
        return False
    try:
        ep = read_episode(root / item["file"], frames=False)
    except DatasetFormatError:
        return False
    if made_by is not None:
        found = ep.meta.get("made_by")
        if found != made_by and (found is not None or not unsigned):
            return False
    item["frames"] = ep.n_frames
    if kind == "vt" and "stats" not in ep.meta:  # a file another tool wrote: work them out as the writers do
        from mtnet.data.generate import _episode_stats

        item["stats"] = _episode_stats(load_hand(root), ep.forces, ep.contact)
    elif kind == "vt":
        item["stats"] = ep.meta["stats"]
    else:
        item["pairs"] = int(len(ep.pairs))
    return True


def check_split_files(root: str | Path, split: str, hand=None) -> int:
    """Read every episode of ``split`` but its frames, and return how many: a
    file missing, damaged or made for another hand is a :class:`DatasetFormatError`
    now (training checks its val split so, before its first step, not at its
    first validation)."""
    root = Path(root)
    manifest = read_manifest(root)
    hand = hand if hand is not None else load_hand(root)
    identity = hand.identity()
    check_manifest_hand(root, manifest, identity)
    items = [e for e in manifest["episodes"] if e["split"] == split]
    for e in items:
        try:
            ep = read_episode(root / e["file"], hand, frames=False)
        except DatasetFormatError as exc:
            raise unfinished(manifest, exc) from None
        check_episode_hand(ep.path, ep.meta, identity)
    return len(items)


def check_manifest_hand(root: Path, manifest: dict, identity: str) -> None:
    """The manifest's hand identity is that of the dataset's hand file."""
    want = (manifest.get("hand") or {}).get("identity")
    if want is not None and want != identity:
        raise DatasetFormatError(f"{Path(root) / HAND_FILE}: hand identity {identity} differs from the manifest's {want}")


def check_episode_hand(path: Path, meta: dict, identity: str) -> None:
    """A robot episode that records the hand it was made for was made for this one."""
    found = meta.get("hand_identity")
    if meta.get("kind") == "vt" and found is not None and found != identity:
        raise DatasetFormatError(f"{path}: was made for hand {found}, but the dataset's hand ({HAND_FILE}) is {identity}")


def empty_split(root: Path, manifest: dict, split: str) -> ValueError:
    """The error for a split without episodes, saying which splits hold some
    (`mtnet data import` puts a recording in train unless --split says otherwise)."""
    counts = {s: sum(e["split"] == s for e in manifest["episodes"]) for s in SPLITS}
    held = ", ".join(f"{s} {n}" for s, n in counts.items())
    most = max(counts, key=counts.get)
    hint = f"; --split {most} takes the {counts[most]} there" if any(counts.values()) else ""
    imported = " (an imported recording goes to the split `mtnet data import --split` names, train by default)" if any(
        e.get("source") == "imported" for e in manifest["episodes"]) else ""  # fmt: skip
    return ValueError(f"{root}: no episodes in split {split!r} (episodes by split: {held}){hint}{imported}")


def unfinished(manifest: dict, exc: DatasetFormatError) -> DatasetFormatError:
    """``exc``, saying so when the dataset's generation never finished: then
    the file is most likely one not yet written, not a damaged one."""
    if manifest.get("complete", True):
        return exc
    return DatasetFormatError(f"{exc} (the manifest says generation has not finished: run it again to finish)")


def check_meta(meta: dict, path: Path) -> None:
    """The meta keys every reader relies on: ``kind``, ``frames`` and, where
    present, ``episode`` (the readers' KeyError or int() error, or a robot
    episode of another kind read as a human sequence, were the alternative)."""
    if meta.get("kind") not in ("vt", "human"):
        raise DatasetFormatError(f"{path}: its meta 'kind' is {meta.get('kind')!r}; it must be \"vt\" (a robot episode) or "
                                 "\"human\" (a human sequence)")
    for key in ("frames", "episode"):
        value = meta.get(key)
        if (key == "frames" or key in meta) and (not isinstance(value, int) or isinstance(value, bool) or value < 0):
            what = "a frame count" if key == "frames" else "an episode id"
            raise DatasetFormatError(f"{path}: its meta {key!r} is {'missing' if value is None else repr(value)}; it must be {what} (an integer >= 0)")


def check_version(meta: dict, path: Path) -> None:
    if meta.get("format") != FORMAT_NAME:
        raise DatasetFormatError(f"{path}: not a Mirror Touch file (format {meta.get('format')!r})")
    if meta.get("version") != FORMAT_VERSION:
        raise DatasetFormatError(
            f"{path}: dataset format version {meta.get('version')!r}, but this mtnet reads version "
            f"{FORMAT_VERSION}; regenerate the data or use a matching mtnet release"
        )


def _check(path: Path, meta: dict, arrays: dict, fields: dict, hand_sizes: dict | None) -> None:
    """``arrays`` against ``fields`` and the hand; ``meta`` is :func:`check_meta`'s already (the reader's) or the writer's own."""
    sizes: dict[str, int] = dict(hand_sizes or {})
    sizes.setdefault("T", meta["frames"])
    for name, (dtype, shape) in fields.items():
        a = arrays[name]
        if a.dtype != np.dtype(dtype):
            raise DatasetFormatError(f"{path}: array {name!r} has dtype {a.dtype}, expected {np.dtype(dtype)}")
        if a.ndim != len(shape):
            raise DatasetFormatError(f"{path}: array {name!r} has shape {a.shape}, expected {len(shape)} dimensions {shape}")
        for axis, (dim, want) in enumerate(zip(a.shape, shape)):
            if isinstance(want, int):
                ok = dim == want
            else:
                ok = sizes.setdefault(want, dim) == dim
            if not ok:
                what = {"N": "taxels (the hand's count)", "S": "sensors (the hand's count)", "J": "joints (the hand's count)", "T": "frames"}.get(str(want), str(want))
                should = want if isinstance(want, int) else f"{sizes[want]} {what}"  # a fixed axis (3 channels, 7 pose values) has no count to name
                raise DatasetFormatError(f"{path}: array {name!r} has shape {a.shape}: axis {axis} is {dim} but should be {should} "
                                         f"(the format's shape: {_shape_text(shape)})")
        # object_pose alone may hold NaN (an object out of the scene); a NaN hand pose
        # would silently turn every touch map and proximity of the episode into NaN
        if a.dtype.kind == "f" and name in ("forces", "timestamps", "joints", "hand_pose") and not np.isfinite(a).all():
            raise DatasetFormatError(f"{path}: array {name!r} holds NaN or infinite values")
        if name in ("hand_pose", "object_pose"):
            _check_pose(path, name, a)


def _shape_text(shape: tuple) -> str:
    return "(" + ", ".join(map(str, shape)) + ")"


def _check_pose(path: Path, name: str, pose: np.ndarray) -> None:
    """Positions finite and quaternions of unit length (NaN only where an object
    is out of the scene, every value of that pose then NaN): a zero quaternion
    rotates every point to the origin, and the touch maps and proximity drawn
    from it were silently empty or NaN."""
    present = ~np.isnan(pose).any(-1)
    if name == "object_pose" and not np.isnan(pose[~present]).all():
        raise DatasetFormatError(f"{path}: array {name!r} has poses partly NaN; an object out of the scene has all 7 values NaN")
    poses = pose[present]
    if not np.isfinite(poses).all():
        raise DatasetFormatError(f"{path}: array {name!r} holds infinite values")
    norm = np.linalg.norm(poses[..., 3:], axis=-1)
    if norm.size and np.abs(norm - 1).max() > 1e-3:
        worst = float(norm.flat[np.abs(norm - 1).argmax()])
        raise DatasetFormatError(f"{path}: array {name!r} holds a quaternion of length {worst:.4g}; each pose is a position (m) "
                                 "and a unit quaternion (w, x, y, z)")


# --------------------------------------------------------------------- manifest
def read_manifest(root: str | Path, structure: bool = True) -> dict:
    """The manifest of the dataset in ``root``, its format and version checked,
    and (``structure``) its episode lists, :func:`check_manifest`."""
    root = Path(root)
    path = root / MANIFEST
    if not path.exists():
        raise DatasetFormatError(f"{root}: not a Mirror Touch dataset (no {MANIFEST}); create one with `mtnet data generate --out {root}`")
    manifest = read_json(path, DatasetFormatError)
    if not isinstance(manifest, dict):
        raise DatasetFormatError(f"{path}: not a Mirror Touch manifest (not a JSON object)")
    check_version(manifest, path)
    if structure:
        check_manifest(manifest, path)
    return manifest


def check_manifest(manifest: dict, path: Path) -> None:
    """The manifest's structure that every reader relies on: each episode entry
    an object with an integer ``id`` (no two alike), a ``file`` inside the
    dataset and a ``split`` of :data:`SPLITS`; each human sequence entry the same
    and the ``episode`` it reproduces. A damaged manifest raises naming the
    entry, instead of a bare KeyError in whichever reader meets it first (or an
    episode of a misspelt split silently left out of training and evaluation)."""

    def damaged(what: str) -> DatasetFormatError:
        return DatasetFormatError(
            f"{path}: {what}; the manifest is damaged: correct it, or make the dataset again "
            "(a synthetic one: `mtnet data generate` with the settings in its `generator`)"
        )

    episode_splits: dict = {}  # filled from the episodes, which are checked first
    for key, required in (("episodes", True), ("hand_sequences", False)):
        if key not in manifest and not required:
            continue
        entries = manifest.get(key)
        if not isinstance(entries, list):
            raise damaged(f"{key!r} is {'missing' if entries is None else 'not a list'}")
        ids, files = set(), set()
        for i, entry in enumerate(entries):
            where = f"{key}[{i}]"
            if not isinstance(entry, dict):
                raise damaged(f"{where} is not a JSON object")
            ident = entry.get("id")
            if not isinstance(ident, int) or isinstance(ident, bool):
                raise damaged(f"{where} has no integer 'id'")
            where = f"{where} (id {ident})"
            if ident in ids:
                raise damaged(f"{where}: the id is listed twice")
            file = entry.get("file")
            if not isinstance(file, str) or not file or Path(file).is_absolute() or ".." in Path(file).parts:
                raise damaged(f"{where} has 'file' {file!r}, not a path inside the dataset")
            if file in files:
                raise damaged(f"{where}: its file {file} is listed twice")
            if entry.get("split") not in SPLITS:
                raise damaged(f"{where} has 'split' {entry.get('split')!r}, not one of {', '.join(SPLITS)}")
            if key == "hand_sequences" and (not isinstance(entry.get("episode"), int) or isinstance(entry.get("episode"), bool)):
                raise damaged(f"{where} has no integer 'episode' (the VT episode it reproduces)")
            if key == "hand_sequences" and entry["episode"] in episode_splits and entry["split"] != episode_splits[entry["episode"]]:
                # a sequence whose targets are a train episode's would leak it into another split
                raise damaged(f"{where} has 'split' {entry['split']!r}, but the episode it reproduces ({entry['episode']}) is in "
                              f"{episode_splits[entry['episode']]!r}; a sequence belongs to its episode's split")
            ids.add(ident)
            files.add(file)
            if key == "episodes":
                episode_splits[ident] = entry["split"]


def write_manifest(root: str | Path, manifest: dict) -> None:
    manifest = {"format": FORMAT_NAME, "version": FORMAT_VERSION, **manifest}
    atomic_write_text(Path(root) / MANIFEST, json.dumps(manifest, indent=1))


def load_hand(root: str | Path):
    from mtnet.hand.description import HandDescription

    return HandDescription.load(Path(root) / HAND_FILE)


def hand_sizes(hand) -> dict:
    return {"N": hand.n_taxels, "S": hand.n_sensors, "J": hand.n_joints}


def read_pairs(root: str | Path) -> np.ndarray:
    """(M, 4) int64 array: sequence, human_frame, episode, robot_frame.

    A dataset without a Hand part (made with ``--hand-sequences 0``, or
    imported recordings) has no ``human/pairs.csv``: its pairs are the empty
    (0, 4) array. A missing file is an error when the manifest lists human
    sequences."""
    path = Path(root) / PAIRS_FILE
    if not path.exists():
        sequences = read_manifest(root).get("hand_sequences") or []
        if not sequences:
            return np.zeros((0, 4), dtype=np.int64)
        raise DatasetFormatError(
            f"{path}: file not found, but {Path(root) / MANIFEST} lists {len(sequences)} human sequence(s); the dataset is "
            "unfinished or damaged (an unfinished synthetic one: run `mtnet data generate` again with the same settings)"
        )
    try:
        with open(path, encoding="utf-8-sig") as f:
            header = f.readline().strip()
        if header.replace(" ", "") != PAIRS_HEADER:  # skipped unread, a file without it lost its first pair
            raise DatasetFormatError(f"{path}: its first line is {header[:60]!r}, not the header {PAIRS_HEADER!r}")
        data = np.loadtxt(path, delimiter=",", skiprows=1, dtype=np.int64, ndmin=2)
    except DatasetFormatError:
        raise
    except (OSError, ValueError, UnicodeDecodeError) as exc:
        raise DatasetFormatError(f"{path}: cannot read frame pairs ({exc})") from None
    if data.size and data.shape[1] != 4:
        raise DatasetFormatError(f"{path}: expected 4 columns (sequence, human_frame, episode, robot_frame)")
    return data.reshape(-1, 4)


# --------------------------------------------------------------------- leftovers
# the files of a dataset, by folder, whose atomic writes may leave a temporary file
_DATASET_FILES = {
    ".": re.compile(rf"{re.escape(MANIFEST)}|{re.escape(HAND_FILE)}"),
    VT_DIR: re.compile(r"ep_\d+\.npz"),
    HUMAN_DIR: re.compile(r"seq_\d+\.npz|pairs\.csv"),
    TRUTH_DIR: re.compile(r"seq_\d+\.json"),
}


def leftover_temp_files(root: str | Path) -> list[Path]:
    """The temporary files that writers of the dataset in ``root`` killed
    mid-write (a kill -9 of `mtnet data generate` or import) left there:
    readers ignore them, but an episode's is as large as the episode. Only
    the temporary files of the dataset's own files count, and none being
    written (:func:`mtnet.io.stale_temp_files`)."""
    root = Path(root)
    return [p for folder, names in _DATASET_FILES.items() for p in stale_temp_files(root / folder, names.fullmatch)]


def remove_leftover_temp_files(root: str | Path) -> tuple[int, int]:
    """Delete :func:`leftover_temp_files`; return how many and their bytes."""
    return remove_files(leftover_temp_files(root))


def write_pairs(root: str | Path, rows: np.ndarray) -> None:
    lines = [PAIRS_HEADER] + [",".join(str(int(v)) for v in r) for r in rows]
    atomic_write_text(Path(root) / PAIRS_FILE, "\n".join(lines) + "\n")
