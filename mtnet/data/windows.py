"""Training windows: K consecutive video frames and the tactile state at the last one.

:class:`WindowDataset` turns a dataset directory (``mtnet/data/format.py``)
into a ``torch.utils.data.Dataset`` of windows::

    ds = WindowDataset("data/quickstart", split="train", k=5)
    item = ds[0]
    item["frames"]   # uint8 (K, 3, H, W), channels first, frames t-K+1 .. t
    item["forces"]   # float32 (N, 3), the 3-axis force on every taxel at frame t
    item["contact"]  # float32 (S,), 1.0 where sensor s is in contact at frame t
    item["episode"]  # int, the VT episode id (manifest ``id``)
    item["frame"]    # int, t: the index of the window's LAST frame

Windows
    One window ends at every frame ``t`` with ``t >= K - 1`` of every episode
    of the split: the first window of an episode covers frames ``0 .. K-1`` and
    targets frame ``K-1``; frames ``0 .. K-2`` are never a target (no padding,
    no window crosses an episode boundary). An episode of ``T`` frames gives
    ``T - K + 1`` windows (none when ``T < K``).

Domains
    ``domain="robot"`` (default): windows of the VT episodes' robot frames,
    targeting the same episode's tactile arrays. ``domain="human"``: windows
    of the Hand-dataset sequences' human frames; a window ending at human
    frame ``i`` targets the PAIRED robot frame ``j`` of VT episode
    ``meta["episode"]`` (the sequence's ``pairs`` array, rows ``(i, j)``), and
    only human frames ``i >= K - 1`` that have a pair end a window (when a
    human frame is listed twice, its first pair counts). A sequence belongs
    to the split of the episode it reproduces.

    Every item also has ``sequence`` (the sequence id; -1 in the robot
    domain) and ``robot_frame`` (the target robot frame; equals ``frame`` in
    the robot domain), so that items of both domains collate together.

Memory and speed
    With ``cache=True`` (default) every episode is read and decompressed ONCE,
    at construction (in parallel threads), into one contiguous channels-first
    ``uint8`` array of all frames of the split, plus one array of all target
    forces and contacts; a window is then a slice (``len()`` and indexing do
    no I/O). A 500-episode dataset's train split (375 episodes, 19k windows)
    takes about 1.4 GiB (1.1 GiB frames, 0.3 GiB forces) and loads in a few
    seconds; the 2,000-episode default's (1,500 episodes) four times that (the
    demo preset's training held 7.0 GB resident; on 3,000 training episodes,
    12.4 GB). Items are copies: changing one never changes the cache.
    ``cache=False`` keeps only the index in memory and reads each item's
    episode from disk (remembering the last one or two files per process):
    far slower, for machines short of memory or quick looks.

    The arrays are plain torch tensors, so a ``DataLoader`` with
    ``num_workers > 0`` shares them with its workers: copy-on-write pages
    under ``fork`` (Linux default), shared memory under ``spawn``.
    Conversion of the frames to float is the model's job (the loader stays
    cheap); ``torch.utils.data.default_collate`` (the ``DataLoader``
    default) batches items.

Validation
    The dataset's hand (``robot_hand.json``) fixes the taxel and sensor
    counts; every file is checked against it, against the manifest (episode
    id, frame count, hand identity) and against the image size, and a bad or
    missing file raises :class:`~mtnet.data.format.DatasetFormatError` naming
    it.

Oversampling contact
    Most frames have no contact. ``has_contact`` marks windows whose target
    frame has any contact, ``contact_fraction`` is their share and
    ``sample_weights(contact_share)`` gives per-window weights for
    ``torch.utils.data.WeightedRandomSampler`` that draw contact windows with
    probability ``contact_share``.
"""

from __future__ import annotations

import operator
import os
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np
import torch
from torch.utils.data import Dataset, default_collate

from mtnet.data import format as fmt
from mtnet.data.format import DatasetFormatError

DOMAINS = ("robot", "human")

#: ``DataLoader(collate_fn=collate)``: the default collate (stacks every key).
collate = default_collate

__all__ = ["WindowDataset", "collate", "DOMAINS"]


class _Source:
    """One file that provides frames (an episode or a sequence) and its place in the stores."""

    __slots__ = ("path", "entry", "offset", "n_frames", "kind")

    def __init__(self, path: Path, entry: dict, kind: str):
        self.path = path
        self.entry = entry
        self.kind = kind
        self.offset = 0
        self.n_frames = 0


class WindowDataset(Dataset):
    """Windows of ``k`` consecutive frames with the tactile target at the last frame.

    Parameters
    ----------
    root:
        A dataset directory (with ``dataset.json``).
    split:
        ``"train"``, ``"val"``, ``"test"``, a sequence of them, or ``None``
        / ``"all"`` for every episode.
    k:
        Frames per window (>= 1).
    domain:
        ``"robot"`` (VT episodes) or ``"human"`` (Hand-dataset sequences,
        targets from their paired robot frames).
    cache:
        Load everything into memory at construction (fast items) or read
        from disk per item (low memory, slow).
    threads:
        Threads that read and decompress files at construction (default: the
        CPU count, at most 8).
    touch_maps:
        Also build the coarse per-frame maps of where the hand is touched
        (:mod:`mtnet.data.touch_maps`; robot domain with ``cache=True``);
        :meth:`run` then returns them as ``touch``.
    touch_cell:
        Pixels per cell of those maps: 8 (the encoder's stride-8 stage) or 4
        (a model with ``touch_map_stride`` 4).
    proximity:
        Also compute every frame's per-sensor closeness to the nearest object
        (:mod:`mtnet.data.proximity`: 1 at contact, 0 at 30 mm or more, NaN
        where the episode has no object poses); robot domain with
        ``cache=True``. :meth:`run` then returns it as ``proximity``.
    """

    def __init__(
        self,
        root: str | Path,
        split: str | Sequence[str] | None = "train",
        k: int = 5,
        domain: str = "robot",
        cache: bool = True,
        threads: int | None = None,
        touch_maps: bool = False,
        proximity: bool = False,
        touch_cell: int = 8,
    ):
        self.root = Path(root)
        self.k = int(k)
        if self.k < 1 or self.k != k:
            raise ValueError(f"k must be a positive integer, got {k!r}")
        if domain not in DOMAINS:
            raise ValueError(f"domain must be one of {DOMAINS}, got {domain!r}")
        self.domain = domain
        self.splits = _splits(split)
        self.cache = bool(cache)
        self.touch_maps = bool(touch_maps)
        if self.touch_maps and (domain != "robot" or not self.cache):
            raise ValueError("touch_maps need domain='robot' and cache=True")
        if touch_cell not in (4, 8):
            raise ValueError(f"touch_cell must be 4 or 8 pixels, got {touch_cell!r}")
        self.touch_cell = int(touch_cell)
        self._touch = None
        self.proximity = bool(proximity)
        if self.proximity and (domain != "robot" or not self.cache):
            raise ValueError("proximity needs domain='robot' and cache=True")
        self._proximity = None
        self._threads = max(1, int(threads or min(8, os.cpu_count() or 1)))

        self.manifest = fmt.read_manifest(self.root)
        self.hand = _load_hand(self.root, self.manifest)
        self._hand_identity = self.hand.identity()  # hashes the whole hand: compute once
        self.sizes = fmt.hand_sizes(self.hand)
        self.n_taxels = int(self.sizes["N"])
        self.n_sensors = int(self.sizes["S"])
        image = self.manifest.get("image") or {}
        self.height = int(image["height"]) if "height" in image else None
        self.width = int(image["width"]) if "width" in image else None

        episodes = {int(e["id"]): e for e in self.manifest.get("episodes", [])}
        if domain == "robot":
            chosen = [e for e in self.manifest.get("episodes", []) if self.splits is None or e.get("split") in self.splits]
            self._sources = [_Source(self.root / e["file"], e, "vt") for e in chosen]
            self._targets = self._sources
        else:
            seqs = [s for s in self.manifest.get("hand_sequences", []) if self.splits is None or s.get("split") in self.splits]
            self._sources = [_Source(self.root / s["file"], s, "human") for s in seqs]
            wanted = sorted({int(s["episode"]) for s in seqs})
            missing = [e for e in wanted if e not in episodes]
            if missing:
                raise DatasetFormatError(f"{self.root / fmt.MANIFEST}: hand sequences refer to episodes {missing} that the manifest does not list")
            self._targets = [_Source(self.root / episodes[e]["file"], episodes[e], "vt") for e in wanted]

        self._memo: dict = {}
        if self.cache:
            self._load_cached()
        else:
            self._load_index()

    # ------------------------------------------------------------ building
    def _read(self, src: _Source, frames: bool) -> fmt.Episode:
        sizes = self.sizes if src.kind == "vt" else None  # human joints are the human hand's
        try:
            ep = fmt.read_episode(src.path, hand_sizes=sizes, frames=frames)
        except DatasetFormatError as exc:
            raise fmt.unfinished(self.manifest, exc) from None
        self._check_meta(src, ep, frames)
        return ep

    def _check_meta(self, src: _Source, ep: fmt.Episode, frames: bool) -> None:
        path, meta, entry = src.path, ep.meta, src.entry
        want_kind = "vt" if src.kind == "vt" else "human"
        if meta.get("kind") != want_kind:
            raise DatasetFormatError(f"{path}: a {meta.get('kind')!r} file where the manifest lists a {want_kind!r} one")
        key = "episode" if src.kind == "vt" else "sequence"
        if key in meta and int(meta[key]) != int(entry["id"]):
            raise DatasetFormatError(f"{path}: holds {key} {meta[key]} but the manifest lists it as {key} {entry['id']}")
        if src.kind == "human" and int(meta.get("episode", -1)) != int(entry["episode"]):
            raise DatasetFormatError(f"{path}: reproduces episode {meta.get('episode')} but the manifest says episode {entry['episode']}")
        if "frames" in entry and int(entry["frames"]) != ep.n_frames:
            raise DatasetFormatError(f"{path}: holds {ep.n_frames} frames but the manifest says {entry['frames']}")
        fmt.check_episode_hand(path, meta, self._hand_identity)
        if frames:
            h, w = ep.frames.shape[1:3]
            if self.height is None:
                self.height, self.width = int(h), int(w)
            elif (h, w) != (self.height, self.width):
                raise DatasetFormatError(f"{path}: frames are {w}x{h} pixels but the dataset's images are {self.width}x{self.height}")

    def _frame_counts(self, sources: list[_Source]) -> None:
        """Frame count and store offset of every source (from the manifest; else from the file)."""
        offset = 0
        for src in sources:
            if "frames" in src.entry:
                src.n_frames = int(src.entry["frames"])
            else:
                try:
                    src.n_frames = _peek_frames(src.path)
                except DatasetFormatError as exc:
                    raise fmt.unfinished(self.manifest, exc) from None
            src.offset = offset
            offset += src.n_frames

    def _load_cached(self) -> None:
        same = self._targets is self._sources
        self._frame_counts(self._sources)
        if not same:
            self._frame_counts(self._targets)
        if self.height is None and self._sources:
            self._read(self._sources[0], frames=True)  # learns the image size (manifest lacks it)
        n_frames = sum(s.n_frames for s in self._sources)
        n_targets = sum(s.n_frames for s in self._targets)
        h, w = self.height or 0, self.width or 0
        self._frames = torch.empty((n_frames, 3, h, w), dtype=torch.uint8)
        self._forces = torch.empty((n_targets, self.n_taxels, 3), dtype=torch.float32)
        self._contact = torch.empty((n_targets, self.n_sensors), dtype=torch.float32)
        frames_np, forces_np, contact_np = self._frames.numpy(), self._forces.numpy(), self._contact.numpy()
        pairs: dict[int, np.ndarray] = {}
        if self.touch_maps or self.proximity:  # both pose the hand's taxels frame by frame
            from mtnet.hand.kinematics import Kinematics

            kin = Kinematics(self.hand)
        if self.touch_maps:
            from mtnet.data.touch_maps import UNKNOWN, episode_touch_maps, grid_size

            self._touch = torch.zeros((n_frames, self.n_sensors, *grid_size(h, w, self.touch_cell)), dtype=torch.uint8)
            touch_np = self._touch.numpy()
        if self.proximity:
            from mtnet.data.proximity import episode_closeness

            self._proximity = torch.full((n_frames, self.n_sensors), float("nan"), dtype=torch.float32)
            proximity_np = self._proximity.numpy()

        def load_source(i: int) -> None:
            src = self._sources[i]
            ep = self._read(src, frames=True)
            _check_count(src, ep)
            frames_np[src.offset : src.offset + src.n_frames] = ep.frames.transpose(0, 3, 1, 2)
            if self.touch_maps:
                rows = slice(src.offset, src.offset + src.n_frames)
                if ep.meta.get("camera") is None:  # an imported recording: no camera to project with
                    touch_np[rows] = UNKNOWN
                else:
                    touch_np[rows] = episode_touch_maps(
                        kin, ep.forces, ep.joints, ep.hand_pose, ep.meta["camera"], h, w, float(ep.meta.get("contact_threshold_n", 0.05)),
                        cell=self.touch_cell)
            if self.proximity:
                proximity_np[src.offset : src.offset + src.n_frames] = episode_closeness(kin, ep)
            if same:
                forces_np[src.offset : src.offset + src.n_frames] = ep.forces
                contact_np[src.offset : src.offset + src.n_frames] = ep.contact
            else:
                pairs[i] = np.asarray(ep.pairs)
            del ep

        def load_target(i: int) -> None:
            src = self._targets[i]
            ep = self._read(src, frames=False)
            _check_count(src, ep)
            forces_np[src.offset : src.offset + src.n_frames] = ep.forces
            contact_np[src.offset : src.offset + src.n_frames] = ep.contact

        jobs = [(load_source, i) for i in range(len(self._sources))]
        if not same:
            jobs += [(load_target, i) for i in range(len(self._targets))]
        _run_parallel(jobs, self._threads)
        self._target_contact = contact_np.any(1)
        self._build_index(pairs)

    def _load_index(self) -> None:
        """cache=False: read the small arrays once (validation, contact, pairs), keep only the index."""
        same = self._targets is self._sources
        self._frame_counts(self._sources)
        if not same:
            self._frame_counts(self._targets)
        target_contact = [None] * len(self._targets)
        pairs: dict[int, np.ndarray] = {}

        def load_source(i: int) -> None:
            src = self._sources[i]
            ep = self._read(src, frames=False)
            _check_count(src, ep)
            if same:
                target_contact[i] = ep.contact.any(1)
            else:
                pairs[i] = np.asarray(ep.pairs)

        def load_target(i: int) -> None:
            src = self._targets[i]
            ep = self._read(src, frames=False)
            _check_count(src, ep)
            target_contact[i] = ep.contact.any(1)

        jobs = [(load_source, i) for i in range(len(self._sources))]
        if not same:
            jobs += [(load_target, i) for i in range(len(self._targets))]
        _run_parallel(jobs, self._threads)
        self._target_contact = np.concatenate(target_contact) if target_contact else np.zeros(0, dtype=bool)
        self._build_index(pairs)

    def _build_index(self, pairs: dict[int, np.ndarray]) -> None:
        k = self.k
        ends, targets, src_idx, tgt_idx, frame, robot_frame = [], [], [], [], [], []
        if self.domain == "robot":
            for i, src in enumerate(self._sources):
                t = np.arange(k - 1, src.n_frames, dtype=np.int64)
                ends.append(src.offset + t)
                targets.append(src.offset + t)
                src_idx.append(np.full(len(t), i, dtype=np.int64))
                tgt_idx.append(np.full(len(t), i, dtype=np.int64))
                frame.append(t)
                robot_frame.append(t)
        else:
            target_of = {int(tg.entry["id"]): j for j, tg in enumerate(self._targets)}
            for i, src in enumerate(self._sources):
                j = target_of[int(src.entry["episode"])]
                tg = self._targets[j]
                p = pairs[i].reshape(-1, 2).astype(np.int64)
                bad = (p[:, 0] < 0) | (p[:, 0] >= src.n_frames) | (p[:, 1] < 0) | (p[:, 1] >= tg.n_frames)
                if bad.any():
                    h, r = p[np.argmax(bad)]
                    raise DatasetFormatError(
                        f"{src.path}: pair (human frame {h}, robot frame {r}) lies outside the sequence "
                        f"({src.n_frames} frames) or episode {tg.entry['id']} ({tg.n_frames} frames)"
                    )
                _, first = np.unique(p[:, 0], return_index=True)
                p = p[np.sort(first)]
                p = p[np.argsort(p[:, 0], kind="stable")]
                p = p[p[:, 0] >= k - 1]
                ends.append(src.offset + p[:, 0])
                targets.append(tg.offset + p[:, 1])
                src_idx.append(np.full(len(p), i, dtype=np.int64))
                tgt_idx.append(np.full(len(p), j, dtype=np.int64))
                frame.append(p[:, 0])
                robot_frame.append(p[:, 1])

        def cat(parts: list) -> np.ndarray:
            return np.concatenate(parts).astype(np.int64) if parts else np.zeros(0, dtype=np.int64)

        self._end = cat(ends)
        self._target = cat(targets)
        self._src = cat(src_idx)
        self._tgt = cat(tgt_idx)
        self._frame = cat(frame)
        self._robot_frame = cat(robot_frame)
        self._episode = np.array([int(s.entry["id"]) for s in self._targets], dtype=np.int64)[self._tgt] if len(self._tgt) else np.zeros(0, dtype=np.int64)
        if self.domain == "human":
            self._sequence = np.array([int(s.entry["id"]) for s in self._sources], dtype=np.int64)[self._src] if len(self._src) else np.zeros(0, dtype=np.int64)
        else:
            self._sequence = np.full(len(self._end), -1, dtype=np.int64)
        self._has_contact = self._target_contact[self._target] if len(self._target) else np.zeros(0, dtype=bool)
        # Python ints for the per-item scalars: cheaper than numpy scalars in the hot path.
        self._items = list(zip(self._end.tolist(), self._target.tolist(), self._episode.tolist(), self._frame.tolist(), self._sequence.tolist(), self._robot_frame.tolist()))

    # ------------------------------------------------------------ access
    def __len__(self) -> int:
        return len(self._items)

    def __getitem__(self, index: int) -> dict:
        try:  # a whole number of any kind (numpy's, a sampler's 0-d tensor); int() would take 1.7 and "3" too
            i = operator.index(index)
        except TypeError:
            raise TypeError(f"a window's index is a whole number, not {index!r}") from None
        end, target, episode, frame, sequence, robot_frame = self._items[i]
        if self.cache:
            # numpy copies: single-threaded, so no OpenMP start-up per item (that
            # degrades badly when the cores are busy); torch shares the copies' memory.
            # Fresh numpy views each time: pickling for a spawned worker moves the
            # tensors' storage into shared memory, which would leave kept views dangling.
            frames = torch.from_numpy(self._frames.numpy()[end - self.k + 1 : end + 1].copy())
            forces = torch.from_numpy(self._forces.numpy()[target].copy())
            contact = torch.from_numpy(self._contact.numpy()[target].copy())
        else:
            frames, forces, contact = self._from_disk(int(index))
        return {
            "frames": frames,
            "forces": forces,
            "contact": contact,
            "episode": episode,
            "frame": frame,
            "sequence": sequence,
            "robot_frame": robot_frame,
        }

    def _from_disk(self, index: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        if index < 0:
            index += len(self)
        src = self._sources[int(self._src[index])]
        tgt = self._targets[int(self._tgt[index])]
        t = int(self._frame[index])
        ep = self._memo_read(src, frames=True)
        frames = torch.from_numpy(np.ascontiguousarray(ep.frames[t - self.k + 1 : t + 1].transpose(0, 3, 1, 2)))
        tep = ep if tgt is src else self._memo_read(tgt, frames=False)
        r = int(self._robot_frame[index])
        forces = torch.from_numpy(np.array(tep.forces[r], dtype=np.float32))
        contact = torch.from_numpy(tep.contact[r].astype(np.float32))
        return frames, forces, contact

    def _memo_read(self, src: _Source, frames: bool) -> fmt.Episode:
        key = (str(src.path), frames)
        ep = self._memo.get(key)
        if ep is None:
            ep = self._read(src, frames=frames)
            _check_count(src, ep)
            if len(self._memo) >= 2:
                self._memo.pop(next(iter(self._memo)))
            self._memo[key] = ep
        return ep

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_memo"] = {}  # per-process file memo (cache=False) is not shipped to workers
        return state

    # ------------------------------------------------------------ index and statistics
    @property
    def episodes(self) -> list[int]:
        """Ids of the VT episodes whose tactile arrays this dataset targets."""
        return [int(s.entry["id"]) for s in self._targets]

    @property
    def sequences(self) -> list[int]:
        """Ids of the hand sequences (human domain; empty in the robot domain)."""
        return [int(s.entry["id"]) for s in self._sources] if self.domain == "human" else []

    @property
    def index(self) -> np.ndarray:
        """(len, 2) int64: episode id and last frame of every window (a copy)."""
        return np.stack([self._episode, self._frame], axis=1)

    @property
    def has_contact(self) -> np.ndarray:
        """(len,) bool: whether the window's target frame has contact at any sensor (a copy)."""
        return self._has_contact.copy()

    @property
    def contact_fraction(self) -> float:
        """Share of windows whose target frame has any contact (0.0 when empty)."""
        return float(self._has_contact.mean()) if len(self._has_contact) else 0.0

    def sample_weights(self, contact_share: float = 0.5) -> torch.Tensor:
        """Per-window weights (float64, sum 1) under which contact windows are drawn with
        probability ``contact_share``; for ``WeightedRandomSampler(weights, num_samples)``.

        Uniform when every window or none has contact.
        """
        if not 0.0 <= contact_share <= 1.0:
            raise ValueError(f"contact_share must lie in [0, 1], got {contact_share}")
        n = len(self)
        if n == 0:
            return torch.zeros(0, dtype=torch.float64)
        pos = self._has_contact
        n_pos = int(pos.sum())
        if n_pos in (0, n):
            return torch.full((n,), 1.0 / n, dtype=torch.float64)
        w = np.where(pos, contact_share / n_pos, (1.0 - contact_share) / (n - n_pos))
        return torch.from_numpy(w.astype(np.float64))

    # ------------------------------------------------------------ runs of consecutive windows
    def run_starts(self, length: int) -> np.ndarray:
        """Indices ``i`` such that windows ``i .. i + length - 1`` end on
        consecutive frames of one source: a *run*, whose ``length + K - 1``
        frames training encodes once each (see :meth:`run`)."""
        n = len(self)
        if length < 1 or n < length:
            return np.zeros(0, dtype=np.int64)
        starts = np.arange(n - length + 1)
        same = self._src[starts] == self._src[starts + length - 1]
        contiguous = self._end[starts + length - 1] - self._end[starts] == length - 1
        return starts[same & contiguous]

    def window_has_contact(self) -> np.ndarray:
        """(len,) bool: the window's target frame has a sensor in contact."""
        return self._has_contact

    def run(self, start: int, length: int) -> dict:
        """A run from :meth:`run_starts`: ``frames`` uint8 (length + K - 1, 3, H, W),
        ``forces`` (length, N, 3) and ``contact`` (length, S) of its windows' targets."""
        if not self.cache:
            raise ValueError("runs need cache=True")
        first_end, last = int(self._end[start]), start + length - 1
        if self._src[start] != self._src[last] or self._end[last] - first_end != length - 1:
            raise ValueError(f"windows {start}..{last} are not one run")
        frames = self._frames.numpy()[first_end - self.k + 1 : first_end + length].copy()
        targets = self._target[start : start + length]
        out = {
            "frames": torch.from_numpy(frames),
            "forces": torch.from_numpy(self._forces.numpy()[targets].copy()),
            "contact": torch.from_numpy(self._contact.numpy()[targets].copy()),
        }
        if self._touch is not None:  # per frame, like ``frames``
            out["touch"] = self._touch[first_end - self.k + 1 : first_end + length].clone()
        if self._proximity is not None:  # per frame too
            out["proximity"] = self._proximity[first_end - self.k + 1 : first_end + length].clone()
        return out

    @property
    def nbytes(self) -> int:
        """Bytes held in memory by the cached arrays (0 with cache=False)."""
        if not self.cache:
            return 0
        return sum(t.numel() * t.element_size() for t in (self._frames, self._forces, self._contact))

    def __repr__(self) -> str:
        splits = "all" if self.splits is None else ",".join(self.splits)
        return (
            f"WindowDataset({str(self.root)!r}, split={splits}, k={self.k}, domain={self.domain}, "
            f"windows={len(self)}, files={len(self._sources)}, contact_fraction={self.contact_fraction:.3f}, "
            f"cache={self.cache}, {self.nbytes / 2**20:.0f} MiB)"
        )


# ------------------------------------------------------------ helpers
def _splits(split: str | Iterable[str] | None) -> tuple[str, ...] | None:
    if split is None or split == "all":
        return None
    chosen = (split,) if isinstance(split, str) else tuple(split)
    bad = [s for s in chosen if s not in fmt.SPLITS]
    if bad or not chosen:
        raise ValueError(f"split must be one of {fmt.SPLITS}, a list of them, 'all' or None; got {split!r}")
    return chosen


def _load_hand(root: Path, manifest: dict):
    """The dataset's hand, checked against the manifest's hand identity."""
    path = root / fmt.HAND_FILE
    if not path.exists():
        raise DatasetFormatError(f"{path}: the dataset's hand description is missing")
    try:
        hand = fmt.load_hand(root)
    except DatasetFormatError:
        raise
    except (ValueError, OSError, KeyError, TypeError) as exc:
        raise DatasetFormatError(f"{path}: cannot read the hand description ({type(exc).__name__}: {exc})") from None
    fmt.check_manifest_hand(root, manifest, hand.identity())
    return hand


def _peek_frames(path: Path) -> int:
    """The frame count from a file's ``meta`` without decoding its arrays."""
    import json

    try:
        with np.load(path, allow_pickle=False) as z:
            return int(json.loads(str(z["meta"]))["frames"])
    except FileNotFoundError:
        raise DatasetFormatError(f"{path}: file not found") from None
    except Exception as exc:  # noqa: BLE001 - any failure here is a bad file
        raise DatasetFormatError(f"{path}: corrupt episode file ({type(exc).__name__}: {exc})") from None


def _check_count(src: _Source, ep: fmt.Episode) -> None:
    if ep.n_frames != src.n_frames:
        raise DatasetFormatError(f"{src.path}: holds {ep.n_frames} frames, expected {src.n_frames}")


def _run_parallel(jobs: list, threads: int) -> None:
    """Run ``fn(i)`` for every job; zlib and numpy copies release the GIL, so threads help."""
    if threads <= 1 or len(jobs) <= 1:
        for fn, i in jobs:
            fn(i)
        return
    with ThreadPoolExecutor(max_workers=threads) as pool:
        futures = [pool.submit(fn, i) for fn, i in jobs]
        for fut in futures:
            fut.result()  # re-raises the first error (in job order)
