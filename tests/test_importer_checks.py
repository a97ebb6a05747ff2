"""The importer's physical checks, its CLI help and errors, and what the
dataset tools say of imported and mixed datasets (mtnet/data/importer.py,
format.py, info.py). Datasets here are tiny: a few episodes at 64x48."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from mtnet.data import format as fmt
from mtnet.data.importer import JOINT_LIMIT_TOLERANCE, import_recording
from mtnet.data.info import dataset_info, format_info
from test_import import make_forces, make_frames, rejected, small_hand, write_mp4, write_pngs

W, H = 64, 48


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "mtnet.cli", *args], capture_output=True, text=True, env={**os.environ, "PYTHONPATH": os.getcwd()})


@pytest.fixture
def tiny():
    return small_hand()


@pytest.fixture
def imported(tmp_path, tiny):
    """A dataset of one imported recording (64x48) and the files that made it."""
    t = 6
    np.save(tmp_path / "ok.npy", make_forces(tiny, t))
    write_mp4(tmp_path / "ok.mp4", make_frames(t))
    import_recording(tmp_path / "ds", video=tmp_path / "ok.mp4", tactile=tmp_path / "ok.npy", hand=tiny)
    return tmp_path / "ds"


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    """A real synthetic dataset: 2 episodes at 64x48, no Hand part."""
    from mtnet.data.generate import GenerateConfig, generate

    root = tmp_path_factory.mktemp("synthetic") / "syn"
    generate(root, GenerateConfig(episodes=2, hand_sequences=0, seed=4, width=W, height=H), workers=1, progress=False)
    return root


@pytest.fixture
def mixed(tmp_path, synthetic, robot_hand):
    """The synthetic dataset with one recording imported into it."""
    root = tmp_path / "mixed"
    shutil.copytree(synthetic, root)
    t = 8
    np.save(tmp_path / "rec.npy", make_forces(robot_hand, t))
    write_mp4(tmp_path / "rec.mp4", make_frames(t))
    import_recording(root, video=tmp_path / "rec.mp4", tactile=tmp_path / "rec.npy")
    return root


# ----------------------------------------------------------------- physical checks
def test_negative_normal_forces_are_refused(tmp_path, imported, tiny):
    forces = make_forces(tiny, 6)
    np.save(tmp_path / "negated.npy", -forces)  # a sign mistake: pressure reported negative
    msg = rejected(imported, "negated.npy: normal force", video=tmp_path / "ok.mp4", tactile=tmp_path / "negated.npy")
    t, k = np.unravel_index(np.argmin(-forces[..., 0]), forces.shape[:2])
    assert f"at frame {t}, taxel {k}" in msg and "positive when pressed" in msg and "negate the normal" in msg
    np.save(tmp_path / "normal_only.npy", -forces[..., 0])  # (T, N) normal only: the same check
    rejected(imported, "normal_only.npy: normal force", video=tmp_path / "ok.mp4", tactile=tmp_path / "normal_only.npy")
    # the noise of a tared sensor passes, and is stored as given; negative shear is fine
    noisy = forces.copy()
    noisy[forces[..., 0] == 0, 0] = -0.005
    noisy[..., 1] = -np.abs(noisy[..., 1])
    np.save(tmp_path / "noisy.npy", noisy)
    out = import_recording(imported, video=tmp_path / "ok.mp4", tactile=tmp_path / "noisy.npy", name="noisy")
    np.testing.assert_array_equal(fmt.read_episode(imported / out["file"]).forces, noisy)


def test_joint_angles_outside_the_limits_are_refused(tmp_path, imported, tiny):
    ok = {"video": tmp_path / "ok.mp4", "tactile": tmp_path / "ok.npy"}
    np.save(tmp_path / "five.npy", np.full((6, tiny.n_joints), 5.0))
    msg = rejected(imported, "five.npy: joint 'f_j1' (column 0) is 5 rad at frame 0, outside its limits [0, 1.5] rad", joints=tmp_path / "five.npy", **ok)
    assert "radians in the hand's joint order (f_j1, f_j2)" in msg
    late = np.full((6, tiny.n_joints), 0.5)
    late[4, 1] = -0.3
    np.save(tmp_path / "late.npy", late)
    rejected(imported, "late.npy: joint 'f_j2' (column 1) is -0.3 rad at frame 4", joints=tmp_path / "late.npy", **ok)
    np.save(tmp_path / "degrees.npy", np.full((6, tiny.n_joints), 45.0))
    rejected(imported, "(degrees? they must be radians)", joints=tmp_path / "degrees.npy", **ok)
    # at the limits, and a calibration offset just past them, pass
    edge = np.tile([0.0, 1.5 + 0.8 * JOINT_LIMIT_TOLERANCE], (6, 1))
    edge[0, 0] = -0.8 * JOINT_LIMIT_TOLERANCE
    np.save(tmp_path / "edge.npy", edge)
    out = import_recording(tmp_path / "fresh", joints=tmp_path / "edge.npy", hand=tiny, **ok)  # ok itself is in `imported`
    np.testing.assert_array_equal(fmt.read_episode(tmp_path / "fresh" / out["file"]).joints, edge.astype(np.float32))


def test_appending_frames_of_another_aspect_is_refused(tmp_path, imported):
    wide = write_mp4(tmp_path / "wide.mp4", make_frames(6, w=96, h=54))  # 16:9 into a 4:3 dataset
    msg = rejected(imported, "wide.mp4: 96x54 frames (aspect 1.778) but the dataset in", video=wide, tactile=tmp_path / "ok.npy")
    assert "is 64x48 (aspect 1.333)" in msg and "crop the video to the dataset's aspect first, to 72x54" in msg
    tall = write_pngs(tmp_path / "tall", make_frames(6, w=64, h=64))
    msg = rejected(imported, "tall: 64x64 frames (aspect 1.000)", frames_dir=tall, tactile=tmp_path / "ok.npy")
    assert "crop the frames to the dataset's aspect first, to 64x48" in msg
    # within 1 % the frames are resized as before: 65x48 is 1.6 % off, 130x97 0.5 %
    rejected(imported, "65x48 frames", frames_dir=write_pngs(tmp_path / "off", make_frames(6, w=65, h=48)), tactile=tmp_path / "ok.npy")
    out = import_recording(imported, frames_dir=write_pngs(tmp_path / "near", make_frames(6, w=130, h=97)), tactile=tmp_path / "ok.npy")
    assert out["notes"] == ["frames resized from 130x97 to 64x48 (the dataset's size)"]


def test_a_new_dataset_stretched_on_request_says_so(tmp_path, tiny):
    np.save(tmp_path / "f.npy", make_forces(tiny, 4))
    out = import_recording(tmp_path / "ds", frames_dir=write_pngs(tmp_path / "fr", make_frames(4)), tactile=tmp_path / "f.npy", hand=tiny, width=32, height=32)
    assert "the aspect ratio changed from 1.333 to 1.000: the images are stretched" in out["notes"][0]


# ----------------------------------------------------------------- the command line
def test_cli_help_shows_the_accepted_files_and_the_hand_default():
    res = run_cli("data", "import", "--help")
    assert res.returncode == 0, res.stderr
    text = " ".join(res.stdout.split())
    assert "n0,u0,v0,n1" in text and "positive when pressed" in text  # importer.IMPORT_HELP, the taxel-major CSV order
    assert "[default: the built-in robot hand]" not in text and "the dataset's own hand when appending" in text


def test_cli_hand_mismatch_names_the_hand_file(tmp_path, imported):
    other = small_hand(shift=0.001).save(tmp_path / "other_hand.json")
    res = run_cli("data", "import", "--out", str(imported), "--video", str(tmp_path / "ok.mp4"), "--tactile", str(tmp_path / "ok.npy"), "--hand", str(other))
    assert res.returncode == 1 and "Traceback" not in res.stderr
    assert f"{other}: hand 'tiny-test-hand'" in res.stderr and "the given hand" not in res.stderr
    assert "is not the hand of the dataset" in res.stderr


# ----------------------------------------------------------------- corrupt-episode advice
def _truncate(path):
    path.write_bytes(path.read_bytes()[:300])


def test_corrupt_episode_advice_follows_its_source(tmp_path, imported, synthetic, mixed):
    _truncate(imported / "vt/ep_00000.npz")
    with pytest.raises(fmt.DatasetFormatError) as info:
        fmt.read_episode(imported / "vt/ep_00000.npz")
    assert "corrupt or truncated" in str(info.value) and "import the recording again" in str(info.value)
    assert "mtnet data generate" not in str(info.value)

    # a mixed dataset: generate refuses it, so neither episode is told to run it there
    _truncate(mixed / "vt/ep_00002.npz")  # the imported one
    with pytest.raises(fmt.DatasetFormatError, match="it is imported recording 'rec'.*import the recording again"):
        fmt.read_episode(mixed / "vt/ep_00002.npz")
    _truncate(mixed / "vt/ep_00000.npz")  # a synthetic one
    with pytest.raises(fmt.DatasetFormatError, match="holds 1 imported recording.*refuses it: generate the same synthetic dataset.*into another directory"):
        fmt.read_episode(mixed / "vt/ep_00000.npz")

    pure = tmp_path / "pure"
    shutil.copytree(synthetic, pure)
    _truncate(pure / "vt/ep_00001.npz")
    with pytest.raises(fmt.DatasetFormatError, match="delete it and run `mtnet data generate` again with the same settings"):
        fmt.read_episode(pure / "vt/ep_00001.npz")


# ----------------------------------------------------------------- mtnet data info
def test_info_reports_the_mix_of_sources(mixed, imported):
    info = dataset_info(mixed)
    assert info["sources"] == {"synthetic": 2, "imported": 1} and info["episodes"] == 3
    text = format_info(info)
    assert "(file format v1, 2 synthetic + 1 imported; generator v3)" in text
    assert "64x48 at 30 Hz, synthetic episodes aliased" in text
    only = format_info(dataset_info(imported))
    assert "(file format v1, imported)" in only and "aliased" not in only and "generator" not in only


def test_info_of_an_interrupted_dataset_counts_the_files_on_disk(tmp_path, synthetic):
    root = tmp_path / "cut"
    shutil.copytree(synthetic, root)
    manifest = json.loads((root / fmt.MANIFEST).read_text())
    frames = [e["frames"] for e in manifest["episodes"]]
    manifest["complete"] = False
    for e in manifest["episodes"]:  # saved before any episode finished, as a run starting does
        e.pop("frames")
        e.pop("stats")
    (root / fmt.MANIFEST).write_text(json.dumps(manifest))
    (root / "vt/ep_00001.npz").unlink()

    info = dataset_info(root)
    assert not info["complete"] and info["unfinished_episodes"] == 1
    assert info["frames"] == frames[0] and "sensor_stats" in info
    text = format_info(info)
    assert "INCOMPLETE: 1 of 2 episodes unfinished" in text and f"2 episodes, {frames[0]} frames" in text

    manifest["complete"] = True  # a finished manifest is believed, with no file read
    manifest["episodes"] = json.loads((synthetic / fmt.MANIFEST).read_text())["episodes"]
    (root / fmt.MANIFEST).write_text(json.dumps(manifest))
    assert dataset_info(root)["frames"] == sum(frames)


# ----------------------------------------------------------------- read_pairs
def test_read_pairs_of_datasets_without_a_hand_part(synthetic, imported):
    for root in (synthetic, imported):
        assert not (root / fmt.PAIRS_FILE).exists()
        pairs = fmt.read_pairs(root)
        assert pairs.shape == (0, 4) and pairs.dtype == np.int64
