"""Generate the synthetic VT and Hand datasets.

Deterministic for a seed (every episode draws from its own seed derived
from the dataset seed and its index, so the worker count does not matter),
parallel across processes, resumable (finished files are kept and skipped),
written atomically (a file exists whole or not at all).
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import shutil
import sys
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass, replace
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from mtnet.data import format as fmt
from mtnet.hand.description import HandDescription
from mtnet.io import disk_bytes
from mtnet.sim.objects import SEEN_OBJECTS, UNSEEN_OBJECTS
from mtnet.sim.render import MAX_ANTIALIAS  # a constant: importing the module touches no GL

# 2,000 rather than the first 500: with 375 training scenes the visual pathway overfitted
# (57 % of validation touches missed, 22 % of training ones); on 1,500 the demo preset's model
# found 72 % of the touches of data it never saw (a new seed), against 45 % (docs/model.md, run 10)
# and 4,000 gave no more within the demo preset's 4,000 steps (run 18), for twice the time and memory
# (at 8,000 steps, beyond the preset's hour, they raised S-CCC and not T-IoU: run 19)
MAX_IMAGE_SIDE = 4096  # a frame of 4096 x 4096 is 50 MB, an episode of them 2.7 GB in a worker's memory
DEFAULT_EPISODES = 2000
DEFAULT_HAND_SEQUENCES = 100


@dataclass(frozen=True)
class GenerateConfig:
    episodes: int = DEFAULT_EPISODES
    hand_sequences: int = DEFAULT_HAND_SEQUENCES
    seed: int = 0
    width: int = 160
    height: int = 120
    val_fraction: float = 0.1
    test_fraction: float = 0.15
    unseen_fraction_of_test: float = 0.5
    compress: bool = True
    # the key light casts shadows: an object held off a pad shows its shadow beside
    # it. Off by default: the demo preset trained on them scored T-IoU 0.370 on 800
    # unseen episodes against 0.415 without (docs/model.md, run 35)
    shadows: bool = False
    # multisamples per pixel (MuJoCo's offsamples): edges shaded by how much of
    # each pixel they cover, as a camera integrates light, instead of aliased
    antialias: int = 0

    def validate(self) -> None:
        if self.episodes < 1:
            raise ValueError("--episodes must be at least 1")
        if not 0 <= self.hand_sequences <= self.episodes:
            raise ValueError(f"--hand-sequences must lie in [0, episodes={self.episodes}] (each reproduces a distinct VT episode)")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"--seed must be an integer >= 0, not {self.seed!r}")
        if self.width < 32 or self.height < 24:
            raise ValueError("images must be at least 32 x 24 pixels")
        if max(self.width, self.height) > MAX_IMAGE_SIDE:  # past it the offscreen GL framebuffer fails, in words that blame the libraries
            raise ValueError(f"images are at most {MAX_IMAGE_SIDE} pixels a side (the renderer's limit), not {self.width} x {self.height}")
        if not 0 <= self.antialias <= MAX_ANTIALIAS:
            raise ValueError(f"--antialias must be 0 (off) to {MAX_ANTIALIAS} samples per pixel, not {self.antialias}")


# ------------------------------------------------------------------ disk space
# What a dataset takes on disk, measured on small datasets of every rendering
# (2026-12-27, seed 1, 4-8 episodes each; the default dataset's 6.4 KiB a frame in
# docs/benchmarks.md agrees): a compressed frame takes 5-17 % of its w x h x 3 bytes
# (0.11 at the default 160 x 120, more with anti-aliasing or shadows, whose gradients
# compress worse); a human frame about twice a robot one's; the other arrays about
# 0.3 bytes a taxel a frame (the forces are mostly zeros). Episodes last 46-62 frames.
FRAME_SHARE = 0.11
FRAME_SHARE_ANTIALIAS = 1.3  # times FRAME_SHARE
FRAME_SHARE_SHADOWS = 1.5
HUMAN_FRAME_FACTOR = 1.9
TACTILE_BYTES_PER_TAXEL = 0.3
VT_FRAMES, HUMAN_FRAMES = 54, 60  # the means
FIXED_BYTES = 250_000  # the manifest, the hand and pairs.csv


class NotEnoughSpace(OSError):
    """The dataset would clearly not fit on the disk; the message says by how much."""


def estimate_size(cfg: GenerateConfig, n_taxels: int) -> int:
    """The bytes the dataset of ``cfg`` typically takes on disk (see the constants above;
    a dataset whose scenes compress unusually well or badly differs by up to 2x)."""
    pixels = cfg.width * cfg.height * 3
    if cfg.compress:
        share = FRAME_SHARE * (FRAME_SHARE_ANTIALIAS if cfg.antialias else 1.0) * (FRAME_SHARE_SHADOWS if cfg.shadows else 1.0)
        robot = share * pixels + TACTILE_BYTES_PER_TAXEL * n_taxels
        human = share * HUMAN_FRAME_FACTOR * pixels
    else:  # raw arrays: the frame, float32 forces, and the small rest
        robot = pixels + 12 * n_taxels + 200
        human = pixels + 100
    return int(cfg.episodes * VT_FRAMES * robot + cfg.hand_sequences * HUMAN_FRAMES * human + FIXED_BYTES)


def check_disk_space(root: str | Path, cfg: GenerateConfig, n_taxels: int, free: int | None = None, restart: bool = False) -> str | None:
    """Refuse a dataset that clearly does not fit where it is to be written:
    raise :class:`NotEnoughSpace` when the free space (``free``, else
    ``shutil.disk_usage``) is below half of the :func:`estimate_size` of what
    is still to make (the episodes and sequences whose files are not in
    ``root`` yet, which a resume keeps; all of them when ``restart``, --force
    deleting the dataset there, whose room then counts as free); return a
    warning when it is below the whole estimate (it may not fit); None when it fits."""
    root = Path(root)
    if restart:
        left = cfg
        freed = sum(disk_bytes(root / d) for d in (fmt.VT_DIR, fmt.HUMAN_DIR, "preview", fmt.MANIFEST, fmt.HAND_FILE))
    else:
        left = replace(cfg, episodes=_missing(root, fmt.episode_file, cfg.episodes), hand_sequences=_missing(root, fmt.sequence_file, cfg.hand_sequences))
        freed = 0
    need = estimate_size(left, n_taxels) - (FIXED_BYTES if (root / fmt.MANIFEST).is_file() and not restart else 0)
    if free is None:
        free = shutil.disk_usage(next(p for p in (root, *root.parents) if p.is_dir())).free
    free += freed
    if free >= need:
        return None
    todo = f"{left.episodes} episodes" + (f" and {left.hand_sequences} human sequences" if left.hand_sequences else "")
    what = f"{todo} {'still to make ' if left != cfg else ''}of {cfg.width}x{cfg.height} frames need about {_size(need)}"
    if free < need / 2:
        raise NotEnoughSpace(errno.ENOSPC, f"not enough free space for {root}: {what}, and only {_size(free)} is free there; "
                             "free some space, choose another --out, or make fewer --episodes (or smaller frames); "
                             "--ignore-disk-space goes ahead anyway (a dataset cut short by a full disk is resumed, "
                             "its finished files kept)")
    return f"warning: {what}, and {_size(free)} is free at {root}: it may not fit (a run cut short by a full disk can be resumed)"


def _missing(root: Path, name, n: int) -> int:
    """How many of files ``name(0)`` .. ``name(n - 1)`` are not in ``root``."""
    folder = (root / name(0)).parent
    return sum(not (root / name(i)).is_file() for i in range(n)) if folder.is_dir() else n


def _size(n: float) -> str:
    for unit in ("bytes", "kB", "MB", "GB", "TB"):
        if n < 1000 or unit == "TB":
            return f"{n:.0f} {unit}" if unit == "bytes" else f"{n:.1f} {unit}"
        n /= 1000
    return ""


# ------------------------------------------------------------------ the plan
def _rng(seed: int, *key: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=key))


STREAM_PLAN, STREAM_SCRIPT, STREAM_LOOK, STREAM_HUMAN = 0, 1, 2, 3

# GenerateConfig fields added after datasets were made without them, each with the
# value that made those datasets, so that they still resume without --force
SETTINGS_BEFORE_THEY_EXISTED = {"shadows": False, "antialias": 0}


# Raised when the same seed and settings give other episodes, so that a dataset
# is never finished by a generator that would make its episodes otherwise.
# 2 (2026-12-23): a dual touch in an unseen-object episode lays an ellipsoid, not a
# capsule (a seen class), across the pads; manifests without the field are version 1.
# 3 (2026-12-24): a near miss holds its stand-off from its approach on (it came within 0.3-3 mm
# of the pad on the approach's last frame, then jumped back); events record what they touched.
GENERATOR_VERSION = 3


def generator_version(manifest: dict) -> int:
    return int(manifest.get("generator_version", 1))


def generator_settings(manifest: dict) -> dict:
    """The generator settings a dataset's manifest records, with the settings
    added since it was made filled in with the values that made it."""
    return {**SETTINGS_BEFORE_THEY_EXISTED, **(manifest.get("generator") or {})}


# the keys of a manifest entry that the plan sets (the rest, frames and stats, come from the file)
PLAN_KEYS = {"vt": ("id", "file", "split", "object", "unseen_object"), "human": ("id", "file", "truth", "episode", "split")}


def made_by(cfg_dict: dict, hand_identity: str, kind: str, item: dict) -> str:
    """A digest of all that makes the file of ``item``: the generator's version and
    settings, the hand, and the entry as planned. Each file records it, so a resume
    keeps a file only if this run would write the same one, even when the manifest
    that names the settings was lost (a file of another seed, size or hand is made anew)."""
    doc = {"version": GENERATOR_VERSION, "generator": cfg_dict, "hand": hand_identity, "kind": kind,
           "item": {k: item[k] for k in PLAN_KEYS[kind]}}
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:16]


def setting_differences(manifest: dict, settings: dict) -> list[str]:
    """``key: X there, Y asked`` for each generator setting (and the hand) in which the
    dataset of ``manifest`` differs from ``settings`` (generate's own)."""
    there = generator_settings(manifest)
    out = [f"{k}: {there.get(k)!r} there, {v!r} asked" for k, v in settings["generator"].items() if there.get(k) != v]
    identity = (manifest.get("hand") or {}).get("identity")
    if identity != settings["hand_identity"]:
        out.append(f"the hand: identity {identity} there, {settings['hand_identity']} asked")
    return out


def make_plan(cfg: GenerateConfig) -> dict:
    """Splits, objects and pairings of every episode and sequence, drawn up front."""
    rng = _rng(cfg.seed, STREAM_PLAN)
    n = cfg.episodes
    order = rng.permutation(n)
    n_test = int(round(n * cfg.test_fraction)) if n >= 3 else (1 if n >= 2 else 0)
    n_val = int(round(n * cfg.val_fraction)) if n >= 3 else 0
    split = np.array(["train"] * n, dtype=object)
    split[order[:n_test]] = "test"
    split[order[n_test : n_test + n_val]] = "val"
    test_ids = order[:n_test]
    unseen = set(test_ids[: int(round(len(test_ids) * cfg.unseen_fraction_of_test))].tolist())
    episodes = []
    for i in range(n):
        if i in unseen:
            obj = UNSEEN_OBJECTS[int(rng.integers(len(UNSEEN_OBJECTS)))]
        else:
            obj = SEEN_OBJECTS[int(rng.integers(len(SEEN_OBJECTS)))]
        episodes.append({"id": i, "file": fmt.episode_file(i), "split": str(split[i]), "object": obj, "unseen_object": obj in UNSEEN_OBJECTS})
    paired = np.sort(rng.choice(n, size=cfg.hand_sequences, replace=False)) if cfg.hand_sequences else []
    sequences = [
        {"id": j, "file": fmt.sequence_file(j), "truth": fmt.truth_file(j), "episode": int(e), "split": episodes[int(e)]["split"]}
        for j, e in enumerate(paired)
    ]
    return {"episodes": episodes, "hand_sequences": sequences}


# ------------------------------------------------------------------ workers
def _episode_stats(hand: HandDescription, forces: np.ndarray, contact: np.ndarray) -> dict:
    from mtnet.sim.contact import sensor_max_force

    onsets = (contact[1:] & ~contact[:-1]).sum(0) + contact[0]
    return {
        "contact_frames": contact.sum(0).astype(int).tolist(),
        "onsets": onsets.astype(int).tolist(),
        "max_force": np.round(sensor_max_force(hand, forces).max(0), 4).tolist(),
    }


def _robot_script(hand: HandDescription, cfg: GenerateConfig, item: dict):
    from mtnet.sim.episode import script_episode

    return script_episode(hand, _rng(cfg.seed, STREAM_SCRIPT, item["id"]), item["object"])


def commanded_joints(hand: HandDescription, cfg: GenerateConfig, item: dict) -> np.ndarray:
    """(T, J) joint angles VT episode ``item``'s script commands, before the
    pressed fingers give way (a dataset stores the yielded ones): their
    difference is what a press visibly moves a finger by."""
    return _robot_script(hand, cfg, item).q


def _render(hand, script, look, cfg) -> tuple[np.ndarray, dict]:
    from mtnet.hand.kinematics import Kinematics
    from mtnet.sim.episode import poses_7
    from mtnet.sim.render import SceneRenderer
    from mtnet.geometry import matrix_to_pose

    kin = Kinematics(hand)
    frames = np.empty((script.n_frames, cfg.height, cfg.width, 3), dtype=np.uint8)
    object_pose = np.empty((script.n_frames, len(script.objects), 7), dtype=np.float32)
    hand_pose = np.empty((script.n_frames, 7), dtype=np.float32)
    with SceneRenderer(hand, script.objects, look, width=cfg.width, height=cfg.height, antialias=cfg.antialias) as renderer:
        for t in range(script.n_frames):
            object_pose[t] = poses_7(script.object_world(kin, t))
            hand_pose[t] = matrix_to_pose(script.base[t])
            frames[t] = renderer.render(script.q[t], hand_pose[t], object_pose[t])
        camera = {"intrinsics": renderer.intrinsics().tolist(), "world_to_camera": renderer.world_to_camera().tolist()}
    return frames, {"camera": camera, "object_pose": object_pose, "hand_pose": hand_pose}


def simulate_vt_episode(hand: HandDescription, cfg: GenerateConfig, item: dict):
    """VT episode ``item`` of the plan, simulated but not rendered: its script
    (with the pressed fingers' give), forces, contact states, contact model
    and compliance parameters."""
    from mtnet.hand.kinematics import Kinematics
    from mtnet.sim.compliance import ComplianceParams, yielded_joints
    from mtnet.sim.contact import ContactModel
    from mtnet.sim.episode import simulate_forces

    script = _robot_script(hand, cfg, item)
    contact_model = ContactModel(hand, script.objects)
    forces = simulate_forces(hand, script, contact_model)
    contact = contact_model.sensor_contact(forces)
    # the pressed fingers give way (and the objects held in their frames follow)
    compliance = ComplianceParams()
    script = replace(script, q=yielded_joints(Kinematics(hand), script.q, script.base, forces, compliance))
    return script, forces, contact, contact_model, compliance


def vt_look(cfg: GenerateConfig, item: dict, hand: HandDescription):
    """The look VT episode ``item`` of ``hand`` is rendered in."""
    from mtnet.sim.render import SceneLook, camera_placement

    centre, distance = camera_placement(hand)
    return SceneLook.sample(_rng(cfg.seed, STREAM_LOOK, item["id"]), "robot", centre=centre, shadows=cfg.shadows, distance=distance)


def generate_vt_episode(root: str, hand_dict: dict, cfg_dict: dict, item: dict) -> dict:
    """Worker: simulate, render and write one VT episode; return its summary."""
    from mtnet.sim.episode import FPS, annotate_events

    hand = HandDescription.from_dict(hand_dict)
    cfg = GenerateConfig(**cfg_dict)
    script, forces, contact, contact_model, compliance = simulate_vt_episode(hand, cfg, item)
    look = vt_look(cfg, item, hand)
    frames, extra = _render(hand, script, look, cfg)
    stats = _episode_stats(hand, forces, contact)
    meta = {
        "domain": "robot",
        "episode": item["id"],
        "split": item["split"],
        "object": item["object"],
        "unseen_object": item["unseen_object"],
        "objects": [o.to_dict() for o in script.objects],
        "events": annotate_events(script.events, contact, hand.sensor_names),
        "fps": FPS,
        "hand_identity": hand.identity(),
        "joint_names": hand.joint_names,
        "contact_threshold_n": contact_model.params.contact_threshold,
        "contact_params": contact_model.params.to_dict(),
        "compliance": compliance.to_dict(),
        "look": look.to_dict(),
        "camera": extra["camera"],
        "stats": stats,
        "source": "synthetic",
        "made_by": made_by(cfg_dict, hand.identity(), "vt", item),
    }
    arrays = {
        "frames": frames,
        "forces": forces,
        "contact": contact,
        "joints": script.q.astype(np.float32),
        "hand_pose": extra["hand_pose"],
        "object_pose": extra["object_pose"],
        "timestamps": np.arange(script.n_frames) / FPS,
    }
    fmt.write_episode(Path(root) / item["file"], meta, arrays, kind="vt", compress=cfg.compress)
    return {"frames": script.n_frames, "stats": stats}


def generate_human_sequence(root: str, hand_dict: dict, cfg_dict: dict, item: dict, episode_item: dict) -> dict:
    """Worker: a human hand reproduces VT episode ``item['episode']``."""
    from mtnet.hand.human import human_hand
    from mtnet.sim.episode import FPS, reproduce_by_human
    from mtnet.sim.render import SceneLook
    from mtnet.io import atomic_write_text

    robot = HandDescription.from_dict(hand_dict)
    cfg = GenerateConfig(**cfg_dict)
    script = _robot_script(robot, cfg, episode_item)  # the same script the VT worker drew
    rng = _rng(cfg.seed, STREAM_HUMAN, item["id"])
    human = human_hand(rng)
    rep = reproduce_by_human(robot, human, script, rng)
    look = SceneLook.sample(rng, "human", shadows=cfg.shadows)
    frames, extra = _render(human, rep.script, look, cfg)
    pairs = rep.pairs(script.n_frames).astype(np.int32)
    truth = {
        "sequence": item["id"],
        "episode": item["episode"],
        "robot_time": np.round(rep.robot_time, 4).tolist(),
        "speed": rep.speed,
        "lead_frames": rep.lead_frames,
        "pose_error_rad": np.round(rep.pose_error, 5).tolist(),
        "note": "robot_time[i] is the (fractional) robot frame that human frame i shows; negative or past the end: no pair",
    }
    atomic_write_text(Path(root) / item["truth"], json.dumps(truth, indent=1))
    meta = {
        "domain": "human",
        "sequence": item["id"],
        "episode": item["episode"],
        "split": item["split"],
        "object": episode_item["object"],
        "unseen_object": episode_item["unseen_object"],
        "objects": [o.to_dict() for o in rep.script.objects],
        "fps": FPS,
        "human_hand": human.to_dict(),
        "joint_names": human.joint_names,
        "look": look.to_dict(),
        "camera": extra["camera"],
        "source": "synthetic",
        "made_by": made_by(cfg_dict, robot.identity(), "human", item),
    }
    arrays = {
        "frames": frames,
        "joints": rep.script.q.astype(np.float32),
        "hand_pose": extra["hand_pose"],
        "object_pose": extra["object_pose"],
        "timestamps": np.arange(rep.script.n_frames) / FPS,
        "pairs": pairs,
    }
    fmt.write_episode(Path(root) / item["file"], meta, arrays, kind="human", compress=cfg.compress)
    return {"frames": rep.script.n_frames, "pairs": int(len(pairs))}


def _worker_init(parent: int) -> None:
    # One llvmpipe thread per worker: the workers already fill the cores.
    os.environ.setdefault("LP_NUM_THREADS", "1")
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    _die_with(parent)


def _die_with(parent: int) -> None:
    """End this worker when the generating process dies (a kill -9, say): a pool's
    workers would otherwise wait for work, idle, for ever. Linux only (prctl)."""
    if not sys.platform.startswith("linux"):
        return
    import ctypes
    import signal

    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGTERM))  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if os.getppid() != parent:  # it died before the line above
        os._exit(1)


# ------------------------------------------------------------------ driver
def generate(root: str | Path, cfg: GenerateConfig, hand: HandDescription | None = None, workers: int | None = None, progress: bool = True, force: bool = False,
             check_space: bool = True) -> dict:
    """Generate (or finish generating) a dataset in ``root``; return its manifest.

    A dataset that clearly does not fit on the disk is refused before anything
    is written (:func:`check_disk_space`) unless ``check_space`` is False."""
    from tqdm import tqdm

    from mtnet.hand.robot import default_robot_hand
    from mtnet.sim.render import gl_backend

    cfg.validate()
    gl_backend()  # fail early, with the fix, when no GL library loads
    root = Path(root)
    hand = hand or default_robot_hand()
    if hand.domain != "robot" or hand.n_sensors == 0:  # else numpy's "high <= 0" as the first episode draws a sensor
        kind = "a human hand" if hand.domain != "robot" else "a hand without sensors"
        raise ValueError(f"hand {hand.name!r} is {kind}: a VT dataset needs a robot hand with tactile sensors "
                         "(`mtnet hand export FILE` writes the built-in one to edit)")
    if cfg.hand_sequences:
        from mtnet.hand.human import imitation_gaps

        gaps = imitation_gaps(hand)
        if gaps:
            raise ValueError(f"hand {hand.name!r} cannot be imitated by the Hand dataset's person, who copies the robot's joints "
                             f"and segments by name (docs/hand-format.md): {'; '.join(gaps[:3])}"
                             f"{f' (and {len(gaps) - 3} more)' if len(gaps) > 3 else ''}; pass --hand-sequences 0, or name "
                             "the links and joints as the built-in hand does")
    settings = {"generator": asdict(cfg), "hand_identity": hand.identity()}
    restart = False  # --force over another dataset: delete it first
    had_manifest = (root / fmt.MANIFEST).exists()  # whose settings were checked: only then are unsigned files kept
    if had_manifest:
        # the episode lists unchecked: a damaged one is what resuming (with the same
        # settings) repairs, as it rewrites the manifest from the plan
        try:
            old = fmt.read_manifest(root, structure=False)
        except fmt.DatasetFormatError as exc:  # not JSON, or not a manifest: its settings cannot be known
            if not force:
                raise fmt.DatasetFormatError(f"{exc}; pass --force to delete the dataset and start over") from None
            old = {"generator": {}}  # differs from any settings: forced, so started over
        entries = old.get("episodes") if isinstance(old.get("episodes"), list) else []
        imported = any(isinstance(e, dict) and e.get("source") == "imported" for e in entries) or old.get("source") == "imported"
        if imported and not force:
            raise FileExistsError(f"{root} holds imported recordings; generate synthetic data into another --out "
                                  "(or pass --force to delete the dataset, its recordings too, and start over)")
        other_version = generator_version(old) != GENERATOR_VERSION
        other_settings = {"generator": generator_settings(old), "hand_identity": old.get("hand", {}).get("identity")} != settings
        if (other_version or other_settings) and not force:
            if other_version:
                why = f"made by version {generator_version(old)} of the generator, whose episodes differ from this version's ({GENERATOR_VERSION})"
            else:
                why = f"made with other settings ({'; '.join(setting_differences(old, settings))})"
                if old.get("hand", {}).get("identity") != settings["hand_identity"] and (root / fmt.HAND_FILE).is_file():
                    why += f" (to finish it with its own hand: --hand {root / fmt.HAND_FILE})"
            raise FileExistsError(f"{root} already holds a dataset {why}; choose another --out, or pass --force to delete it and start over")
        restart = other_version or other_settings or imported
    if check_space:  # before anything is deleted or written
        warning = check_disk_space(root, cfg, hand.n_taxels, restart=restart)
        if warning and progress:
            print(warning, file=sys.stderr)
    if restart:
        # forced, start over: a resume would rewrite the manifest from the plan and
        # so drop the imported recordings from it, leaving their files orphaned
        _delete_dataset(root)
    root.mkdir(parents=True, exist_ok=True)
    removed, freed = fmt.remove_leftover_temp_files(root)
    if removed and progress:
        print(f"removed {removed} temporary file(s) ({freed / 1e6:.1f} MB) left by an interrupted run", file=sys.stderr)
    hand.save(root / fmt.HAND_FILE)
    plan = make_plan(cfg)
    manifest = {
        "name": root.name,
        "source": "synthetic",
        "generator": asdict(cfg),
        "generator_version": GENERATOR_VERSION,
        "hand": {"file": fmt.HAND_FILE, "identity": hand.identity(), "taxels": hand.n_taxels, "sensors": hand.n_sensors, "fingers": hand.n_fingers, "sensor_names": hand.sensor_names, "joint_names": hand.joint_names},
        "fps": 30,
        "image": {"width": cfg.width, "height": cfg.height},
        "complete": False,
        **plan,
    }
    fmt.write_manifest(root, manifest)

    hand_dict = hand.to_dict()
    cfg_dict = asdict(cfg)
    identity = settings["hand_identity"]
    jobs = [(kind, item) for kind, items in (("vt", manifest["episodes"]), ("human", manifest["hand_sequences"])) for item in items
            if not fmt.fill_from_file(root, item, kind, made_by(cfg_dict, identity, kind, item), unsigned=had_manifest)]
    skipped = len(manifest["episodes"]) + len(manifest["hand_sequences"]) - len(jobs)
    workers = max(1, min(workers or os.cpu_count() or 1, len(jobs) or 1))
    if skipped and progress:
        print(f"resuming: {skipped} finished files kept", file=sys.stderr)
    # no bar when nothing is left to make (a finished dataset resumed): it would print empty
    bar = tqdm(total=len(jobs), desc="episodes", unit="ep", disable=not progress or not jobs, initial=0)
    by_id = {e["id"]: e for e in manifest["episodes"]}
    done_since_save = 0
    with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn"), initializer=_worker_init, initargs=(os.getpid(),)) as pool:
        pending = {}
        for kind, item in jobs:
            if kind == "vt":
                fut = pool.submit(generate_vt_episode, str(root), hand_dict, cfg_dict, item)
            else:
                fut = pool.submit(generate_human_sequence, str(root), hand_dict, cfg_dict, item, by_id[item["episode"]])
            pending[fut] = item
        try:
            while pending:
                finished, _ = wait(pending, return_when=FIRST_COMPLETED)
                for fut in finished:
                    item = pending.pop(fut)
                    item.update(fut.result())  # re-raises a worker's error here
                    bar.update(1)
                    done_since_save += 1
                if done_since_save >= 25:  # so a resumed run knows what is finished
                    fmt.write_manifest(root, manifest)
                    done_since_save = 0
        except BaseException:
            # A worker's error or a Ctrl+C: leaving the block would wait for every
            # queued episode (the whole dataset, for an error in its first file).
            # Drop the ones not started; those running finish whole or not at all.
            pool.shutdown(wait=True, cancel_futures=True)
            raise
    bar.close()

    rows = []
    for s in manifest["hand_sequences"]:
        seq = fmt.read_episode(root / s["file"], frames=False)
        for h, r in seq.pairs:
            rows.append((s["id"], h, s["episode"], r))
    if manifest["hand_sequences"]:
        fmt.write_pairs(root, np.array(rows, dtype=np.int64).reshape(-1, 4))
    manifest["complete"] = True
    manifest["totals"] = totals(manifest)
    fmt.write_manifest(root, manifest)
    return manifest


def _delete_dataset(root: Path) -> None:
    """Delete the dataset in ``root`` (--force), and only it: --out may be a
    folder that holds other things too (notes, runs), which are kept."""
    for name in (fmt.VT_DIR, fmt.HUMAN_DIR, "preview"):
        if (root / name).is_dir():
            shutil.rmtree(root / name)
    for name in (fmt.MANIFEST, fmt.HAND_FILE):
        (root / name).unlink(missing_ok=True)


def totals(manifest: dict) -> dict:
    out = {"episodes": len(manifest["episodes"]), "frames": sum(e.get("frames", 0) for e in manifest["episodes"])}
    out["hand_sequences"] = len(manifest["hand_sequences"])
    out["hand_frames"] = sum(s.get("frames", 0) for s in manifest["hand_sequences"])
    out["pairs"] = sum(s.get("pairs", 0) for s in manifest["hand_sequences"])
    for split in fmt.SPLITS:
        out[f"{split}_episodes"] = sum(e["split"] == split for e in manifest["episodes"])
    return out
