"""Importing user recordings (mtnet/data/importer.py) with real files.

Every input here is a real file written by the test: MP4s encoded with PyAV
(libx264), PNG frames written with OpenCV, .npy/.npz/.csv tactile arrays.
Two hands are used, the default robot hand (1,140 taxels) and a small custom
one (5 taxels), so nothing may assume the default hand's sizes.
"""

from __future__ import annotations

import json
from pathlib import Path

import av
from helpers import write_mp4 as _write_mp4
import cv2
import numpy as np
import pytest

from mtnet.data import format as fmt
from mtnet.data import importer
from mtnet.data.importer import RecordingError, import_recording
from mtnet.hand.description import Geom, HandDescription, Joint, Link, Sensor
from mtnet.hand.robot import default_robot_hand
from mtnet.sim.contact import sensor_max_force

W, H = 64, 48


# ----------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def robot():
    return default_robot_hand()


def small_hand(name: str = "tiny-test-hand", shift: float = 0.0) -> HandDescription:
    """Two sensors on one two-joint finger, 5 taxels in all."""
    links = [
        Link("palm", None, None, geoms=(Geom("box", (0.02, 0.02, 0.005)),)),
        Link("f_prox", "palm", Joint("f_j1", (1, 0, 0), 0.0, 1.5, pos=(0.0, 0.02, 0.0)), finger="f"),
        Link("f_dist", "f_prox", Joint("f_j2", (1, 0, 0), 0.0, 1.5, pos=(0.0, 0.03, 0.0)), finger="f"),
    ]
    pos = np.array([[0, 0.03, 0.01], [0.002, 0.03, 0.01], [0.004, 0.03, 0.01], [0, 0.06, 0.01], [0.002, 0.06, 0.01]]) + shift
    n = len(pos)
    hand = HandDescription(
        name=name,
        fingers=["f"],
        links=links,
        sensors=[Sensor("s_prox", "f", "f_prox"), Sensor("s_dist", "f", "f_dist")],
        taxel_pos=pos,
        taxel_normal=np.tile([0.0, 0.0, 1.0], (n, 1)),
        taxel_shear_u=np.tile([0.0, 1.0, 0.0], (n, 1)),
        taxel_sensor=np.array([0, 0, 0, 1, 1]),
        taxel_finger=np.zeros(n, dtype=np.int64),
    )
    hand.validate("small test hand")
    return hand


@pytest.fixture
def tiny():
    return small_hand()


def make_frames(t: int, w: int = W, h: int = H, seed: int = 0) -> np.ndarray:
    """Smooth frames whose brightness encodes the frame index (survives lossy coding)."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w]
    out = np.empty((t, h, w, 3), np.uint8)
    for i in range(t):
        out[i, ..., 0] = (xx * 255 // max(w - 1, 1)).astype(np.uint8)
        out[i, ..., 1] = (yy * 255 // max(h - 1, 1)).astype(np.uint8)
        out[i, ..., 2] = min(250, 8 * i)
        x0 = int(rng.integers(0, w - 8))
        out[i, 10:18, x0 : x0 + 8] = (255, 255, 255)
    return out


def write_mp4(path: Path, frames: np.ndarray, fps: int = 30, faststart: bool = False) -> Path:
    return _write_mp4(path, frames, fps, faststart=faststart, lossless=True)


def decode_all(path: Path) -> np.ndarray:
    with av.open(str(path)) as c:
        return np.stack([f.to_ndarray(format="rgb24") for f in c.decode(video=0)])


def write_pngs(folder: Path, frames: np.ndarray, pad: bool = True) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for i, img in enumerate(frames):
        name = f"frame_{i:04d}.png" if pad else f"f{i}.png"
        assert cv2.imwrite(str(folder / name), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    return folder


def make_forces(hand: HandDescription, t: int, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    f = np.zeros((t, hand.n_taxels, 3), np.float32)
    touched = rng.random((t, hand.n_taxels)) < 0.3
    f[..., 0] = np.where(touched, rng.uniform(0.0, 0.6, (t, hand.n_taxels)), 0.0)
    f[..., 1:] = np.where(touched[..., None], rng.uniform(-0.1, 0.1, (t, hand.n_taxels, 2)), 0.0)
    return f


def snapshot(root: Path) -> dict:
    """Every path under ``root`` (hidden ones too) -> its bytes (None for a directory)."""
    if not root.exists():
        return {}
    return {str(p.relative_to(root)): (None if p.is_dir() else p.read_bytes()) for p in sorted(root.rglob("*"))}


def check_episode(root: Path, hand: HandDescription, entry: dict) -> fmt.Episode:
    ep = fmt.read_episode(root / entry["file"], hand_sizes=fmt.hand_sizes(hand))
    assert ep.meta["source"] == "imported"
    assert ep.meta["hand_identity"] == hand.identity()
    assert ep.n_frames == entry["frames"]
    return ep


# ----------------------------------------------------------------- round trips
def test_mp4_and_npy_round_trip(tmp_path, robot):
    t = 12
    frames = make_frames(t)
    video = write_mp4(tmp_path / "take1.mp4", frames)
    forces = make_forces(robot, t)
    np.save(tmp_path / "tactile.npy", forces)
    root = tmp_path / "ds"

    out = import_recording(root, video=video, tactile=tmp_path / "tactile.npy", hand=robot)

    assert out["created"] and out["id"] == 0 and out["frames"] == t and out["split"] == "train"
    assert out["name"] == "take1" and Path(out["path"]) == root / "vt/ep_00000.npz"
    manifest = fmt.read_manifest(root)
    assert manifest["source"] == "imported" and manifest["complete"] is True
    assert manifest["hand"]["identity"] == robot.identity() and manifest["hand"]["taxels"] == 1140
    assert manifest["image"] == {"width": W, "height": H} and manifest["fps"] == 30
    assert [e["id"] for e in manifest["episodes"]] == [0]
    assert manifest["totals"]["episodes"] == 1 and manifest["totals"]["frames"] == t
    assert manifest["totals"]["train_episodes"] == 1
    assert fmt.load_hand(root).identity() == robot.identity()

    ep = check_episode(root, robot, manifest["episodes"][0])
    np.testing.assert_array_equal(ep.frames, decode_all(video))  # exactly what PyAV decodes
    assert np.abs(ep.frames.astype(int) - frames.astype(int)).mean() < 3  # and close to what was encoded
    np.testing.assert_array_equal(ep.forces, forces)
    np.testing.assert_array_equal(ep.contact, sensor_max_force(robot, forces) > 0.05)
    assert ep.contact.any() and ep.contact.shape == (t, robot.n_sensors)
    np.testing.assert_allclose(ep.timestamps, np.arange(t) / 30)
    assert ep.joints.shape == (t, robot.n_joints) and not ep.joints.any()
    assert ep.object_pose.shape == (t, 0, 7)
    np.testing.assert_array_equal(ep.hand_pose, np.tile([0, 0, 0, 1, 0, 0, 0], (t, 1)))
    assert set(ep.meta["missing"]) == {"joints", "hand_pose", "object_pose"}
    assert ep.meta["stats"] == manifest["episodes"][0]["stats"]
    assert ep.meta["recording"]["video"] == "take1.mp4" and ep.meta["notes"] == []
    assert importer.format_result(out).startswith(f"{root}: created dataset with episode 0 (12 frames, train)")
    # nothing left behind beside the dataset
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds", "tactile.npy", "take1.mp4"]


def test_forces_far_above_a_taxels_range_are_noted_as_maybe_not_newtons(tmp_path, robot):
    """Millinewtons read as newtons (a press of 0.6 N stored as 600) import without a word
    otherwise: the note says what was read and what to do, and the recording is kept."""
    t = 12
    video = write_mp4(tmp_path / "take.mp4", make_frames(t))
    np.save(tmp_path / "mN.npy", make_forces(robot, t) * 1000.0)
    out = import_recording(tmp_path / "ds", video=video, tactile=tmp_path / "mN.npy", hand=robot)
    note = [n for n in out["notes"] if "largest taxel force" in n]
    assert len(note) == 1 and "millinewtons" in note[0] and "above 50 N" in note[0]
    assert "note: the largest taxel force" in importer.format_result(out)
    assert fmt.read_episode(tmp_path / "ds" / out["file"]).meta["notes"] == out["notes"]


def test_frames_directory_of_pngs_custom_hand(tmp_path, tiny):
    t = 12
    frames = make_frames(t, seed=3)
    folder = write_pngs(tmp_path / "shots", frames, pad=False)  # f0 .. f11: needs number-aware order
    (folder / "notes.txt").write_text("not a frame")
    forces = make_forces(tiny, t)
    np.savez(tmp_path / "tactile.npz", forces=forces, other=np.zeros(3))
    joints = np.random.default_rng(5).uniform(0, 1, (t, tiny.n_joints)).astype(np.float32)
    np.save(tmp_path / "joints.npy", joints)
    root = tmp_path / "ds"

    out = import_recording(root, frames_dir=folder, tactile=tmp_path / "tactile.npz", joints=tmp_path / "joints.npy", hand=tiny, split="val")

    assert out["split"] == "val" and out["frames"] == t
    manifest = fmt.read_manifest(root)
    assert manifest["hand"]["taxels"] == 5 and manifest["hand"]["sensors"] == 2
    ep = check_episode(root, tiny, manifest["episodes"][0])
    np.testing.assert_array_equal(ep.frames, frames)  # PNG is lossless and BGR -> RGB was undone
    np.testing.assert_array_equal(ep.forces, forces)
    np.testing.assert_array_equal(ep.joints, joints)
    assert "joints" not in ep.meta["missing"]
    assert ep.forces.shape == (t, 5, 3) and ep.contact.shape == (t, 2)


def test_csv_tactile_taxel_major_and_contact_file(tmp_path, tiny):
    t = 6
    forces = make_forces(tiny, t, seed=7)
    header = ",".join(f"{c}{k}" for k in range(tiny.n_taxels) for c in "nuv")
    rows = [",".join(repr(float(v)) for v in forces[i].reshape(-1)) for i in range(t)]  # taxel-major n,u,v
    (tmp_path / "tactile.csv").write_text(header + "\n" + "\n".join(rows) + "\n")
    contact = np.zeros((t, tiny.n_sensors), int)
    contact[2:4, 1] = 1
    (tmp_path / "contact.csv").write_text("\n".join(",".join(str(v) for v in r) for r in contact) + "\n")
    folder = write_pngs(tmp_path / "frames", make_frames(t))

    out = import_recording(tmp_path / "ds", frames_dir=folder, tactile=tmp_path / "tactile.csv", contact=tmp_path / "contact.csv", hand=tiny)

    ep = check_episode(tmp_path / "ds", tiny, out)
    np.testing.assert_array_equal(ep.forces, forces)
    assert ep.forces[0, 1, 2] == forces.reshape(t, -1)[0, 3 * 1 + 2]  # column 3k+c is taxel k, component c
    np.testing.assert_array_equal(ep.contact, contact.astype(bool))
    assert ep.meta["contact_source"] == "file"
    # a spreadsheet's "CSV UTF-8" begins with a byte-order mark: its first line of numbers is a frame, not a header
    (tmp_path / "bom.csv").write_text("\n".join(rows) + "\n", encoding="utf-8-sig")
    out = import_recording(tmp_path / "ds2", frames_dir=folder, tactile=tmp_path / "bom.csv", hand=tiny)
    np.testing.assert_array_equal(check_episode(tmp_path / "ds2", tiny, out).forces, forces)


def test_normal_only_tactile_gets_zero_shear(tmp_path, tiny):
    t = 5
    normal = np.random.default_rng(2).uniform(0, 1, (t, tiny.n_taxels))  # float64 on purpose
    np.save(tmp_path / "normal.npy", normal)
    out = import_recording(tmp_path / "ds", frames_dir=write_pngs(tmp_path / "fr", make_frames(t)), tactile=tmp_path / "normal.npy", hand=tiny)
    ep = check_episode(tmp_path / "ds", tiny, out)
    np.testing.assert_array_equal(ep.forces[..., 0], normal.astype(np.float32))
    assert not ep.forces[..., 1:].any()


def test_append_second_recording_and_resize(tmp_path, tiny):
    root = tmp_path / "ds"
    forces1, forces2 = make_forces(tiny, 8, seed=1), make_forces(tiny, 10, seed=2)
    np.save(tmp_path / "a.npy", forces1)
    np.save(tmp_path / "b.npy", forces2)
    import_recording(root, video=write_mp4(tmp_path / "a.mp4", make_frames(8)), tactile=tmp_path / "a.npy", hand=tiny)
    first = (root / "vt/ep_00000.npz").read_bytes()
    hand_bytes = (root / fmt.HAND_FILE).read_bytes()

    # the second is 80x60: it is resized to the dataset's 64x48; no hand given: the dataset's is used
    video2 = write_mp4(tmp_path / "b.mp4", make_frames(10, w=80, h=60))
    out = import_recording(root, video=video2, tactile=tmp_path / "b.npy", split="test", name="second take")

    assert not out["created"] and out["id"] == 1 and out["file"] == "vt/ep_00001.npz"
    assert out["name"] == "second take" and any("resized from 80x60 to 64x48" in n for n in out["notes"])
    manifest = fmt.read_manifest(root)
    assert [e["id"] for e in manifest["episodes"]] == [0, 1]
    assert manifest["totals"]["episodes"] == 2 and manifest["totals"]["frames"] == 18
    assert manifest["totals"]["test_episodes"] == 1 and manifest["image"] == {"width": W, "height": H}
    assert (root / "vt/ep_00000.npz").read_bytes() == first
    assert (root / fmt.HAND_FILE).read_bytes() == hand_bytes
    ep = check_episode(root, tiny, manifest["episodes"][1])
    assert ep.frames.shape == (10, H, W, 3)
    assert ep.meta["original_size"] == {"width": 80, "height": 60}
    assert any("resized" in n for n in ep.meta["notes"])
    np.testing.assert_array_equal(ep.forces, forces2)
    # the same hand passed explicitly is accepted too
    np.save(tmp_path / "c.npy", make_forces(tiny, 10, seed=3))
    out3 = import_recording(root, video=video2, tactile=tmp_path / "c.npy", hand=small_hand(), name="third")
    assert out3["id"] == 2


def test_the_same_recording_or_name_twice_is_refused(tmp_path, tiny):
    """Imported again, a recording sat in train and in test at once (or twice in one split), without a word."""
    root = tmp_path / "ds"
    np.save(tmp_path / "a.npy", make_forces(tiny, 8, seed=1))
    video = write_mp4(tmp_path / "a.mp4", make_frames(8))
    import_recording(root, video=video, tactile=tmp_path / "a.npy", hand=tiny)
    before = snapshot(root)
    for kw, says in (({"split": "test"}, r"already holds this recording, as 'a' \(episode 0, train split\)"),
                     ({"name": "again"}, r"already holds this recording, as 'a'")):
        with pytest.raises(RecordingError, match=says):
            import_recording(root, video=video, tactile=tmp_path / "a.npy", **kw)
    np.save(tmp_path / "b.npy", make_forces(tiny, 8, seed=2))  # another recording under a name the dataset holds
    with pytest.raises(RecordingError, match=r"already holds a recording named 'a' \(episode 0, train split\); import this one with --name"):
        import_recording(root, video=video, tactile=tmp_path / "b.npy")
    assert snapshot(root) == before
    out = import_recording(root, video=video, tactile=tmp_path / "b.npy", name="b")
    assert out["id"] == 1 and len(fmt.read_manifest(root)["episodes"][1]["recording_sha256"]) == 64


def test_a_component_major_csv_header_is_refused_and_a_time_column_named(tmp_path, tiny):
    """The header was skipped unread: columns numbered n0..nN-1, u0.. were read as n0,u0,v0,n1 and imported
    scrambled; a time column in front got only 'not a multiple of 3'."""
    t, n = 5, tiny.n_taxels
    forces = make_forces(tiny, t, seed=4)
    folder = write_pngs(tmp_path / "frames", make_frames(t))
    by_component = forces.transpose(0, 2, 1).reshape(t, -1)
    header = ",".join(f"{c}{k}" for c in "nuv" for k in range(n))
    (tmp_path / "cm.csv").write_text(header + "\n" + "\n".join(",".join(map(repr, r.tolist())) for r in by_component) + "\n")
    with pytest.raises(RecordingError, match=rf"cm.csv: its header numbers the columns n0, n1 ... u0: component by component \({n} of each\)"):
        import_recording(tmp_path / "ds", frames_dir=folder, tactile=tmp_path / "cm.csv", hand=tiny)
    timed = np.hstack([np.arange(t)[:, None] / 30, forces.reshape(t, -1)])
    (tmp_path / "timed.csv").write_text("\n".join(",".join(map(repr, r.tolist())) for r in timed) + "\n")
    with pytest.raises(RecordingError, match=r"one column more than that: a time or frame-number column\? remove it"):
        import_recording(tmp_path / "ds", frames_dir=folder, tactile=tmp_path / "timed.csv", hand=tiny)
    assert not (tmp_path / "ds").exists()


def test_a_recording_shorter_than_a_window_is_noted(tmp_path, tiny):
    np.save(tmp_path / "f.npy", make_forces(tiny, 4))
    out = import_recording(tmp_path / "ds", frames_dir=write_pngs(tmp_path / "fr", make_frames(4)), tactile=tmp_path / "f.npy", hand=tiny)
    assert any("4 frames, fewer than the 5 of the demo preset's window" in n for n in out["notes"])


def test_an_import_that_finds_the_dataset_made_meanwhile_joins_it(tmp_path, tiny):
    """Two imports creating one dataset at once: the second said it 'must be a new or empty directory, or an
    existing Mirror Touch dataset' (which it by then was), and its recording was lost."""
    np.save(tmp_path / "a.npy", make_forces(tiny, 6, seed=1))
    np.save(tmp_path / "b.npy", make_forces(tiny, 6, seed=2))
    frames = write_pngs(tmp_path / "fr", make_frames(6))
    import_recording(tmp_path / "ds", frames_dir=frames, tactile=tmp_path / "a.npy", hand=tiny)  # the other import, first
    first = import_recording(tmp_path / "ds2", frames_dir=frames, tactile=tmp_path / "b.npy", hand=tiny)  # for its meta and arrays
    ep = fmt.read_episode(tmp_path / "ds2" / first["file"])
    entry = {k: v for k, v in first.items() if k in ("split", "object", "unseen_object", "frames", "stats", "source", "name",
                                                      "recording_sha256")}
    entry["name"] = "b"
    path, created = importer._create_dataset(tmp_path / "ds", tiny, ep.meta, ep.arrays, entry, (W, H))
    assert not created and path == tmp_path / "ds" / fmt.episode_file(1)
    assert [e["name"] for e in fmt.read_manifest(tmp_path / "ds")["episodes"]] == [first["name"], "b"]
    assert not list(tmp_path.glob(".ds.*.import.tmp"))


def test_cli_import_takes_width_and_height(tmp_path, tiny):
    from click.testing import CliRunner

    from mtnet.cli import main

    tiny.save(tmp_path / "hand.json")
    np.save(tmp_path / "f.npy", make_forces(tiny, 5))
    res = CliRunner().invoke(main, ["data", "import", "--out", str(tmp_path / "ds"), "--frames", str(write_pngs(tmp_path / "fr", make_frames(5))),
                                    "--tactile", str(tmp_path / "f.npy"), "--hand", str(tmp_path / "hand.json"), "--width", "32", "--height", "24"])
    assert res.exit_code == 0, res.output
    assert fmt.read_manifest(tmp_path / "ds")["image"] == {"width": 32, "height": 24}


def test_width_height_for_a_new_dataset(tmp_path, tiny):
    t = 4
    np.save(tmp_path / "f.npy", make_forces(tiny, t))
    (tmp_path / "ds").mkdir()  # an existing empty directory is fine too
    out = import_recording(tmp_path / "ds", frames_dir=write_pngs(tmp_path / "fr", make_frames(t)), tactile=tmp_path / "f.npy", hand=tiny, width=32)
    assert fmt.read_manifest(tmp_path / "ds")["image"] == {"width": 32, "height": 24}
    assert check_episode(tmp_path / "ds", tiny, out).frames.shape == (t, 24, 32, 3)


def test_a_variable_rate_video_is_taken_at_its_time_stamps_rate(tmp_path, tiny):
    """A Matroska header declaring 30 fps over frames stamped 15 a second: it was paired one to one
    with 30 Hz rows (half the time, unsaid), and --fps 30 could not resample it."""
    from helpers import write_mkv

    frames = np.ascontiguousarray(np.broadcast_to((np.arange(20, dtype=np.uint8) * 10)[:, None, None, None], (20, H, W, 3)))
    video = write_mkv(tmp_path / "vfr.mkv", frames, [round(i * 1000 / 15) for i in range(20)])
    np.save(tmp_path / "f20.npy", make_forces(tiny, 20))
    np.save(tmp_path / "f39.npy", make_forces(tiny, 39))  # its 1.27 s at 30 Hz
    root = tmp_path / "ds"
    with pytest.raises(RecordingError, match=r"vfr\.mkv and .*f20\.npy run at 14\.99\d* Hz, but dataset episodes are 30 Hz"):
        import_recording(root, video=video, tactile=tmp_path / "f20.npy", hand=tiny)
    out = import_recording(root, video=video, tactile=tmp_path / "f39.npy", hand=tiny, fps=30)
    ep = check_episode(root, tiny, out)
    assert ep.frames.shape[0] == 39 and ep.meta["recording"]["resampled"] is True
    assert ep.meta["recording"]["source_fps"] == pytest.approx(15, rel=1e-3)
    assert any("time stamps run at 15 fps on average, not the 30 fps its header declares" in n for n in out["notes"]), out["notes"]
    np.testing.assert_allclose(ep.frames.mean(axis=(1, 2, 3))[::2], 10 * np.arange(20), atol=3)  # each frame twice


def test_video_at_25_fps_resampled_to_30_hz_only_when_told(tmp_path, tiny):
    frames = np.repeat((np.arange(25, dtype=np.uint8) * 10)[:, None, None, None], 3, axis=3)
    frames = np.ascontiguousarray(np.broadcast_to(frames, (25, H, W, 3)))  # 1 s at 25 fps; grey level = 10 x index
    video = write_mp4(tmp_path / "v25.mp4", frames, fps=25)
    np.save(tmp_path / "f30.npy", make_forces(tiny, 30))  # 1 s at 30 Hz
    root = tmp_path / "ds"

    with pytest.raises(RecordingError, match=r"f30\.npy has 30 rows .*v25\.mp4 has 25 frames at 25 fps.*fps=30"):
        import_recording(root, video=video, tactile=tmp_path / "f30.npy", hand=tiny)
    assert not root.exists()

    out = import_recording(root, video=video, tactile=tmp_path / "f30.npy", hand=tiny, fps=30)
    ep = check_episode(root, tiny, out)
    assert ep.frames.shape[0] == 30 and ep.meta["recording"]["resampled"] is True
    assert ep.meta["fps"] == 30 and ep.meta["recording"]["source_fps"] == 25
    np.testing.assert_allclose(ep.timestamps, np.arange(30) / 30)
    # the nearest 25 fps frame of each 30 Hz row, the earlier one on a tie (rows 3, 9, 15, ...)
    src = np.floor(np.round(np.arange(30) * 25 / 30, 6) + 0.5 - 1e-6).astype(int)
    np.testing.assert_allclose(ep.frames.mean(axis=(1, 2, 3)), 10 * src, atol=2)

    # the advice said to resample either; the importer resamples only the video, to 30 Hz rows
    with pytest.raises(RecordingError, match=r"v25\.mp4 runs at 25 fps but .*f30\.npy at 60 Hz: .*resample the tactile rows to 30 Hz and pass --fps 30"):
        import_recording(root, video=video, tactile=tmp_path / "f30.npy", hand=tiny, fps=60)
    # 25 Hz tactile paired one to one with a 25 fps video: not a 30 Hz episode
    np.save(tmp_path / "f25.npy", make_forces(tiny, 25))
    with pytest.raises(RecordingError, match=r"v25\.mp4 and .*f25\.npy run at 25 Hz, but dataset episodes are 30 Hz"):
        import_recording(root, video=video, tactile=tmp_path / "f25.npy", hand=tiny)
    with pytest.raises(RecordingError, match=r"f25\.npy runs at 25 Hz"):
        import_recording(root, frames_dir=write_pngs(tmp_path / "fr", frames), tactile=tmp_path / "f25.npy", hand=tiny, fps=25)
    np.save(tmp_path / "f60.npy", make_forces(tiny, 60))  # 2 s: does not cover the same time
    with pytest.raises(RecordingError, match=r"v25\.mp4 lasts 1\.000 s .*f60\.npy 2\.000 s"):
        import_recording(root, video=video, tactile=tmp_path / "f60.npy", hand=tiny, fps=30)


# ----------------------------------------------------------------- rejections
@pytest.fixture
def dataset(tmp_path, tiny):
    """An existing dataset (two episodes) and the files for a good third import (new.mp4, new.npy)."""
    root = tmp_path / "ds"
    for i, t in enumerate((6, 7)):
        np.save(tmp_path / f"ok{i}.npy", make_forces(tiny, t, seed=i))
        import_recording(root, video=write_mp4(tmp_path / f"ok{i}.mp4", make_frames(t)), tactile=tmp_path / f"ok{i}.npy", hand=tiny)
    np.save(tmp_path / "new.npy", make_forces(tiny, 6, seed=9))
    write_mp4(tmp_path / "new.mp4", make_frames(6))
    return root


def rejected(root: Path, match: str, **kwargs) -> str:
    """Import must fail with ``match`` in the message and leave ``root`` byte-identical."""
    before = snapshot(root)
    siblings = sorted(p.name for p in root.parent.iterdir())
    with pytest.raises(RecordingError) as info:
        import_recording(root, **kwargs)
    msg = str(info.value)
    assert match in msg, msg
    assert snapshot(root) == before
    assert sorted(p.name for p in root.parent.iterdir()) == siblings  # no temporary leftovers
    return msg


def test_reject_wrong_taxel_count(tmp_path, dataset, tiny, robot):
    np.save(tmp_path / "tactile.npy", make_forces(tiny, 6)[:, :4])
    msg = rejected(dataset, "tactile.npy: 4 taxels per frame, but hand 'tiny-test-hand' has 5", video=tmp_path / "ok0.mp4", tactile=tmp_path / "tactile.npy")
    assert str(tmp_path / "tactile.npy") in msg
    # the same with the default robot hand, into a new dataset (which must then not appear)
    np.save(tmp_path / "robot.npy", np.zeros((6, 1139, 3), np.float32))
    new = tmp_path / "new"
    rejected(new, "robot.npy: 1139 taxels per frame, but hand 'mtnet-default-robot-hand' has 1140", video=tmp_path / "ok0.mp4", tactile=tmp_path / "robot.npy", hand=robot)
    assert not new.exists()


def test_reject_frame_row_count_mismatch(tmp_path, dataset, tiny):
    np.save(tmp_path / "short.npy", make_forces(tiny, 5))
    rejected(dataset, "short.npy has 5 rows (frames) but", video=tmp_path / "ok0.mp4", tactile=tmp_path / "short.npy")
    msg = rejected(dataset, "ok0.mp4 has 6 frames", video=tmp_path / "ok0.mp4", tactile=tmp_path / "short.npy")
    folder = write_pngs(tmp_path / "fr", make_frames(4))
    rejected(dataset, "fr has 4 frames", frames_dir=folder, tactile=tmp_path / "short.npy")
    assert "match one to one" in msg


def test_reject_nan_and_inf(tmp_path, dataset, tiny):
    f = make_forces(tiny, 6)
    f[3, 2, 1] = np.nan
    np.save(tmp_path / "nan.npy", f)
    rejected(dataset, "nan.npy: NaN or infinite force at frame 3, taxel 2", video=tmp_path / "ok0.mp4", tactile=tmp_path / "nan.npy")
    f[3, 2, 1] = np.inf
    rows = "\n".join(",".join(str(v) for v in r.reshape(-1)) for r in f)
    (tmp_path / "inf.csv").write_text(rows + "\n")
    rejected(dataset, "inf.csv: NaN or infinite force at frame 3, taxel 2", video=tmp_path / "ok0.mp4", tactile=tmp_path / "inf.csv")


def test_reject_wrong_dtype_shape_and_csv_columns(tmp_path, dataset, tiny):
    video = tmp_path / "ok0.mp4"
    np.save(tmp_path / "bool.npy", np.zeros((6, 5, 3), bool))
    rejected(dataset, "bool.npy: the tactile array has dtype bool", video=video, tactile=tmp_path / "bool.npy")
    np.save(tmp_path / "two.npy", np.zeros((6, 5, 2), np.float32))
    rejected(dataset, "two.npy: shape (6, 5, 2)", video=video, tactile=tmp_path / "two.npy")
    np.save(tmp_path / "flat.npy", np.zeros((6, 15), np.float32))
    rejected(dataset, "flat.npy: 15 taxels per frame, but hand 'tiny-test-hand' has 5 (a flattened", video=video, tactile=tmp_path / "flat.npy")
    np.save(tmp_path / "four.npy", np.zeros((6, 5, 3, 1), np.float32))
    rejected(dataset, "four.npy: shape (6, 5, 3, 1)", video=video, tactile=tmp_path / "four.npy")
    np.savez(tmp_path / "noforces.npz", f=np.zeros((6, 5, 3)))
    rejected(dataset, "noforces.npz: no array named 'forces' (arrays found: f)", video=video, tactile=tmp_path / "noforces.npz")
    np.save(tmp_path / "obj.npy", np.array([{"a": 1}] * 6, dtype=object))
    rejected(dataset, "obj.npy: holds Python objects", video=video, tactile=tmp_path / "obj.npy")
    (tmp_path / "text.npy").write_text("hello world")  # numpy took anything not .npy for a pickle
    rejected(dataset, "text.npy: not an .npy array (it does not begin as NumPy writes one", video=video, tactile=tmp_path / "text.npy")
    np.save(tmp_path / "huge.npy", np.full((6, 5, 3), 1e30))  # a float32, but its magnitude is not
    rejected(dataset, "huge.npy: force at frame 0, taxel 0 is too large (1e+30): its magnitude overflows float32 newtons",
             video=video, tactile=tmp_path / "huge.npy")
    (tmp_path / "cols.csv").write_text("\n".join(",".join(["0.1"] * 14) for _ in range(6)) + "\n")
    rejected(dataset, "cols.csv: 14 columns per row", video=video, tactile=tmp_path / "cols.csv")
    (tmp_path / "ragged.csv").write_text("\n".join(",".join(["0.1"] * (15 if i != 3 else 12)) for i in range(6)) + "\n")
    rejected(dataset, "ragged.csv line 4: 12 values", video=video, tactile=tmp_path / "ragged.csv")
    (tmp_path / "word.csv").write_text("\n".join(",".join(["0.1"] * 14 + (["x"] if i == 2 else ["0"])) for i in range(6)) + "\n")
    rejected(dataset, "word.csv line 3: 'x' is not a number", video=video, tactile=tmp_path / "word.csv")
    # a first data line with a typo was taken for a header, and a frame lost without a word
    (tmp_path / "typo.csv").write_text("\n".join(",".join(["0.1"] * 14 + (["O.2"] if i == 0 else ["0"])) for i in range(6)) + "\n")
    rejected(dataset, "typo.csv line 1: 'O.2' is not a number", video=video, tactile=tmp_path / "typo.csv")
    (tmp_path / "semi.csv").write_text("\n".join(";".join(["0.125"] * 15) for _ in range(6)) + "\n")
    msg = rejected(dataset, "semi.csv line 1: '0.125;0.125;0.125;0.125;0.125;0.125;0...' is not a number (values separated by ';': "
                            "separate them by commas)", video=video, tactile=tmp_path / "semi.csv")
    assert len(msg) < 300  # the line is shortened, not dumped whole
    (tmp_path / "tactile.txt").write_text("1,2,3\n")
    rejected(dataset, "tactile.txt: unsupported file type", video=video, tactile=tmp_path / "tactile.txt")
    rejected(dataset, "missing.npy: file not found", video=video, tactile=tmp_path / "missing.npy")


def test_reject_bad_contact_and_joints(tmp_path, dataset, tiny):
    video, tactile = tmp_path / "ok0.mp4", tmp_path / "ok0.npy"
    bad = np.zeros((6, 2))
    bad[1, 1] = 0.5
    np.save(tmp_path / "contact.npy", bad)
    rejected(dataset, "contact.npy: contact must be 0 or 1, found 0.5 at frame 1, sensor 1", video=video, tactile=tactile, contact=tmp_path / "contact.npy")
    np.save(tmp_path / "c3.npy", np.zeros((6, 3)))
    rejected(dataset, "c3.npy: 3 sensors per frame, but hand 'tiny-test-hand' has 2", video=video, tactile=tactile, contact=tmp_path / "c3.npy")
    np.save(tmp_path / "joints.npy", np.zeros((5, 2)))
    rejected(dataset, "joints.npy: 5 rows (frames), but the tactile array has 6", video=video, tactile=tactile, joints=tmp_path / "joints.npy")


def test_reject_text_file_named_mp4(tmp_path, dataset):
    (tmp_path / "fake.mp4").write_text("this is a text file, not a video\n" * 20)
    rejected(dataset, "fake.mp4: not a video file", video=tmp_path / "fake.mp4", tactile=tmp_path / "ok0.npy")
    (tmp_path / "empty.mp4").write_bytes(b"")
    rejected(dataset, "empty.mp4: empty file", video=tmp_path / "empty.mp4", tactile=tmp_path / "ok0.npy")


@pytest.mark.parametrize("faststart", [False, True], ids=["index-at-end", "faststart"])
@pytest.mark.parametrize("keep", [0.2, 0.5, 0.9])
def test_reject_truncated_mp4(tmp_path, dataset, faststart, keep):
    data = write_mp4(tmp_path / "whole.mp4", make_frames(6), faststart=faststart).read_bytes()
    (tmp_path / "cut.mp4").write_bytes(data[: int(len(data) * keep)])
    msg = rejected(dataset, "cut.mp4:", video=tmp_path / "cut.mp4", tactile=tmp_path / "ok0.npy")
    assert "truncated" in msg


def test_reject_zero_frame_and_audio_only_video(tmp_path, dataset):
    path = tmp_path / "zero.avi"
    c = av.open(str(path), "w")
    s = c.add_stream("mpeg4", rate=30)
    s.width, s.height, s.pix_fmt = W, H, "yuv420p"
    c.start_encoding()
    for p in s.encode():
        c.mux(p)
    c.close()
    with av.open(str(path)) as probe:  # a real video container with a video stream and no frames
        assert len(probe.streams.video) == 1
    rejected(dataset, "zero.avi: the video has no frames", video=path, tactile=tmp_path / "ok0.npy")

    audio = tmp_path / "sound.mp4"
    with av.open(str(audio), "w") as c:
        s = c.add_stream("aac", rate=8000)
        frame = av.AudioFrame.from_ndarray(np.zeros((1, 1024), np.float32), format="fltp", layout="mono")
        frame.sample_rate = 8000
        for p in s.encode(frame):
            c.mux(p)
        for p in s.encode():
            c.mux(p)
    rejected(dataset, "sound.mp4: holds no video stream", video=audio, tactile=tmp_path / "ok0.npy")


def test_reject_image_that_does_not_decode(tmp_path, dataset):
    folder = write_pngs(tmp_path / "fr", make_frames(6))
    (folder / "frame_0003.png").write_bytes(b"\x89PNG\r\n\x1a\n but then garbage")
    rejected(dataset, "frame_0003.png: not a readable image", frames_dir=folder, tactile=tmp_path / "ok0.npy")
    folder2 = write_pngs(tmp_path / "fr2", make_frames(6))
    cv2.imwrite(str(folder2 / "frame_0002.png"), np.zeros((10, 10, 3), np.uint8))
    rejected(dataset, "frame_0002.png: 10x10, but the first frame frame_0000.png is 64x48", frames_dir=folder2, tactile=tmp_path / "ok0.npy")
    empty = tmp_path / "nothing"
    empty.mkdir()
    rejected(dataset, "nothing: no .png or .jpg frames", frames_dir=empty, tactile=tmp_path / "ok0.npy")


def test_reject_other_hand_when_appending(tmp_path, dataset, robot):
    other = small_hand(shift=0.001)  # same sizes, other geometry: another identity
    assert other.identity() != small_hand().identity()
    msg = rejected(dataset, "robot_hand.json", video=tmp_path / "ok0.mp4", tactile=tmp_path / "ok0.npy", hand=other)
    assert "is not the hand of the dataset" in msg and other.identity() in msg
    path = other.save(tmp_path / "other_hand.json")
    rejected(dataset, "other_hand.json: hand 'tiny-test-hand'", video=tmp_path / "ok0.mp4", tactile=tmp_path / "ok0.npy", hand=path)
    rejected(dataset, "is not the hand of the dataset", video=tmp_path / "ok0.mp4", tactile=tmp_path / "ok0.npy", hand=robot)


def test_reject_size_options_and_bad_arguments(tmp_path, dataset):
    ok = {"video": tmp_path / "ok0.mp4", "tactile": tmp_path / "ok0.npy"}
    rejected(dataset, "the dataset's images are 64x48", width=100, height=50, **ok)
    rejected(dataset, "split 'holdout'", split="holdout", **ok)
    rejected(dataset, "fps must be a positive number", fps=0, **ok)
    rejected(dataset, "exactly one of", frames_dir=tmp_path, **ok)


def test_reject_non_dataset_directory(tmp_path, tiny):
    stuff = tmp_path / "stuff"
    stuff.mkdir()
    (stuff / "keep.txt").write_text("mine")
    np.save(tmp_path / "f.npy", make_forces(tiny, 6))
    write_mp4(tmp_path / "v.mp4", make_frames(6))
    rejected(stuff, "not a Mirror Touch dataset", video=tmp_path / "v.mp4", tactile=tmp_path / "f.npy", hand=tiny)


def test_failure_while_writing_the_manifest_leaves_dataset_unchanged(tmp_path, dataset, monkeypatch):
    def broken(root, manifest):
        raise OSError(28, "No space left on device")

    before = snapshot(dataset)
    monkeypatch.setattr(importer.fmt, "write_manifest", broken)
    with pytest.raises(OSError):
        import_recording(dataset, video=tmp_path / "new.mp4", tactile=tmp_path / "new.npy")
    assert snapshot(dataset) == before  # the episode written first was removed again
    monkeypatch.undo()
    out = import_recording(dataset, video=tmp_path / "new.mp4", tactile=tmp_path / "new.npy")
    assert out["id"] == 2


def test_failure_while_creating_leaves_nothing(tmp_path, tiny, monkeypatch):
    np.save(tmp_path / "f.npy", make_forces(tiny, 6))
    write_mp4(tmp_path / "v.mp4", make_frames(6))

    def broken(root, manifest):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(importer.fmt, "write_manifest", broken)
    with pytest.raises(OSError):
        import_recording(tmp_path / "new", video=tmp_path / "v.mp4", tactile=tmp_path / "f.npy", hand=tiny)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.npy", "v.mp4"]


def test_unlisted_episode_file_is_never_overwritten(tmp_path, dataset):
    stray = dataset / "vt/ep_00002.npz"
    stray.write_bytes(b"someone else's file")
    out = import_recording(dataset, video=tmp_path / "new.mp4", tactile=tmp_path / "new.npy")
    assert out["file"] == "vt/ep_00003.npz" and stray.read_bytes() == b"someone else's file"
    assert json.loads((dataset / fmt.MANIFEST).read_text())["episodes"][-1]["id"] == 3


def test_ntsc_video_paired_frame_by_frame_counts_as_30_hz(tmp_path, tiny):
    from fractions import Fraction

    t = 9
    video = tmp_path / "ntsc.mp4"
    frames = make_frames(t)
    with av.open(str(video), "w") as c:
        s = c.add_stream("libx264", rate=Fraction(30000, 1001))
        s.width, s.height, s.pix_fmt = W, H, "yuv420p"
        for img in frames:
            for p in s.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                c.mux(p)
        for p in s.encode():
            c.mux(p)
    np.save(tmp_path / "f.npy", make_forces(tiny, t))
    out = import_recording(tmp_path / "ds", video=video, tactile=tmp_path / "f.npy", hand=tiny)
    ep = check_episode(tmp_path / "ds", tiny, out)
    assert ep.n_frames == t and ep.meta["fps"] == 30 and not ep.meta["recording"]["resampled"]
    assert any("29.97" in n for n in out["notes"])


def test_imported_recordings_train_without_a_camera(tmp_path, robot):
    """An imported recording has no camera calibration, so no touch map can be
    projected for it: training leaves those frames out of the touch-map loss
    instead of failing (it used to stop with a TypeError in the data loader)."""
    import torch
    from test_train_eval import tiny_config

    from mtnet.train import train

    for i in range(2):
        t = 20
        np.save(tmp_path / f"f{i}.npy", make_forces(robot, t, seed=i))
        import_recording(tmp_path / "ds", video=write_mp4(tmp_path / f"take{i}.mp4", make_frames(t, seed=i)), tactile=tmp_path / f"f{i}.npy", hand=robot)
    assert all(fmt.read_episode(tmp_path / "ds" / e["file"]).meta["camera"] is None for e in fmt.read_manifest(tmp_path / "ds")["episodes"])
    torch.set_num_threads(1)
    train(tmp_path / "ds", tmp_path / "run", tiny_config(steps=3, checkpoint_every=3), progress=False)
    rows = (tmp_path / "run" / "losses.csv").read_text().strip().splitlines()
    header, last = rows[0].split(","), rows[-1].split(",")
    assert int(last[0]) == 3 and float(last[header.index("touch_map")]) == 0.0  # present, and zero: no frame has a map
    assert np.isfinite(float(last[header.index("total")]))


def test_leftovers_of_killed_imports_are_removed_by_the_next_import(tmp_path, dataset, tiny):
    """An import killed (SIGKILL) while it writes leaves atomic_path's temporary
    file in the dataset, or, creating a dataset, the folder it was building it
    in beside it; the next import there removes them, and nothing else."""
    import os
    import signal
    import subprocess
    import sys
    import time

    from helpers import start_writer

    # appending: a write of the episode cut short
    writer = start_writer(dataset / "vt/ep_00002.npz")
    writer.send_signal(signal.SIGKILL)
    writer.wait(30)
    assert len(list(dataset.glob("vt/.ep_00002.npz.*.tmp"))) == 1
    out = import_recording(dataset, video=tmp_path / "new.mp4", tactile=tmp_path / "new.npy")
    assert out["removed_leftovers"][0] == 1 and "removed 1 temporary file(s)" in importer.format_result(out)
    assert not list(dataset.rglob(".*.tmp")) and out["file"] == "vt/ep_00002.npz"

    # creating: a real `mtnet data import` killed while it builds the dataset
    frames = make_frames(400, 320, 240)
    write_pngs(tmp_path / "big", frames + np.random.default_rng(0).integers(0, 40, frames.shape, dtype=np.uint8))
    np.save(tmp_path / "big.npy", make_forces(tiny, 400))
    tiny.save(tmp_path / "tiny.json")
    root = tmp_path / "new"
    cmd = [sys.executable, "-m", "mtnet.cli", "data", "import", "--out", str(root), "--frames", str(tmp_path / "big"),
           "--tactile", str(tmp_path / "big.npy"), "--hand", str(tmp_path / "tiny.json")]  # fmt: skip
    building = []
    for _ in range(5):  # the kill can come as the folder is renamed into place: then again
        proc = subprocess.Popen(cmd, env={**os.environ, "PYTHONPATH": os.getcwd()}, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        deadline = time.monotonic() + 120  # a safety limit, not a timed assertion
        while not building and proc.poll() is None and time.monotonic() < deadline:
            building = list(tmp_path.glob(".new.*.import.tmp"))
            time.sleep(0.002)
        proc.send_signal(signal.SIGKILL)
        proc.wait(30)
        if building and building[0].is_dir() and not root.exists():
            break
        import shutil

        shutil.rmtree(root, ignore_errors=True)
        building = []
    assert building and building[0].is_dir(), "the import was not killed while it built the dataset"
    others = [tmp_path / ".new.abc.import.tmp", tmp_path / ".other.abcdefgh.import.tmp"]  # not that import's: kept
    for d in others:
        d.mkdir()
    out = import_recording(root, video=tmp_path / "ok0.mp4", tactile=tmp_path / "ok0.npy", hand=tiny)
    assert out["created"] and out["removed_leftovers"][0] == 1  # the folder; its size is what the kill left in it, maybe nothing
    assert not building[0].exists() and all(d.is_dir() for d in others)


def test_an_mpeg_ts_recording_cut_short_is_noted_or_named_in_the_refusal(tmp_path, tiny):
    """A .ts recording cut off mid-stream decodes as a shorter video: with as
    many tactile rows as it still has frames, the import notes the loss; with
    the recording's full count, the refusal says why the frames are fewer."""
    from helpers import write_ts

    data = write_ts(tmp_path / "whole.ts", frames=30).read_bytes()
    (tmp_path / "cut.ts").write_bytes(data[: int(len(data) * 0.7)])
    with av.open(str(tmp_path / "cut.ts")) as c:
        kept = sum(1 for _ in c.decode(video=0))
    assert 0 < kept < 30
    np.save(tmp_path / "kept.npy", make_forces(tiny, kept))
    out = import_recording(tmp_path / "ds", video=tmp_path / "cut.ts", tactile=tmp_path / "kept.npy", hand=tiny)
    assert any("cut.ts: it ends inside an MPEG-TS packet" in n and "lost" in n for n in out["notes"])
    assert "cut short" in importer.format_result(out)
    assert "cut short" in " ".join(fmt.read_episode(tmp_path / "ds" / out["file"]).meta["notes"])
    np.save(tmp_path / "all.npy", make_forces(tiny, 30))
    msg = rejected(tmp_path / "ds", "has 30 rows (frames) but", video=tmp_path / "cut.ts", tactile=tmp_path / "all.npy")
    assert "ends inside an MPEG-TS packet" in msg
