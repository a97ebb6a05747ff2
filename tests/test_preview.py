"""The tactile map renderers and the dataset preview (contact sheet + MP4s)."""

from __future__ import annotations


import numpy as np
import pytest

from mtnet.data import format as fmt
from mtnet.hand.description import Geom, HandDescription, Link, Sensor
from mtnet.viz import (
    TactileMapRenderer,
    abbreviate_sensor_names,
    draw_tactile_map,
    finger_max_force,
    render_tactile_map,
    taxel_layout,
)

H, W = 48, 64  # small camera frames keep the test fast


# ---------------------------------------------------------------- helpers
def small_hand() -> HandDescription:
    """Two sensors of 2 x 2 taxels (2 mm pitch) on a box palm, one finger each."""
    pos, sensor = [], []
    for s, x0 in enumerate((0.0, 0.012)):
        for i in range(2):
            for j in range(2):
                pos.append((x0 + 0.002 * j, 0.002 * i, 0.0))
                sensor.append(s)
    n = len(pos)
    hand = HandDescription(
        name="tiny-two-pad-hand",
        fingers=["left", "right"],
        links=[Link("palm", None, None, geoms=(Geom("box", (0.012, 0.006, 0.002), (0.007, 0.001, -0.002)),))],
        sensors=[Sensor("left_pad", "left", "palm"), Sensor("right_pad", "right", "palm")],
        taxel_pos=np.array(pos, dtype=np.float64),
        taxel_normal=np.tile([0.0, 0.0, 1.0], (n, 1)),
        taxel_shear_u=np.tile([0.0, 1.0, 0.0], (n, 1)),
        taxel_sensor=np.array(sensor, dtype=np.int64),
        taxel_finger=np.array(sensor, dtype=np.int64),
    )
    hand.validate("tiny test hand")
    return hand


def heat(img: np.ndarray, px: np.ndarray) -> np.ndarray:
    """Brightness of the image at pixel positions (x, y): inferno grows in R and luminance."""
    x = np.clip(np.round(px[:, 0] - 0.5).astype(int), 0, img.shape[1] - 1)
    y = np.clip(np.round(px[:, 1] - 0.5).astype(int), 0, img.shape[0] - 1)
    return img[y, x].astype(float).sum(1)


def make_episode(hand: HandDescription, t: int, rng, press: int | None, obj_colour) -> tuple[dict, dict]:
    """Synthetic VT arrays: a square moving over the image, ``press`` sensor touched mid-episode."""
    frames = np.full((t, H, W, 3), 90, np.uint8)
    frames[..., 0] = np.linspace(40, 200, W, dtype=np.uint8)[None, None, :]
    forces = np.zeros((t, hand.n_taxels, 3), np.float32)
    contact = np.zeros((t, hand.n_sensors), bool)
    for k in range(t):
        x = 4 + (W - 16) * k // max(1, t - 1)
        frames[k, 20:32, x : x + 10] = obj_colour
        if press is not None and t // 3 <= k < 2 * t // 3:
            idx = hand.sensor_taxels(press)
            forces[k, idx[: max(1, len(idx) // 4)], 0] = 0.4 * (1 + rng.random())
            forces[k, idx[: max(1, len(idx) // 4)], 1] = 0.05
            contact[k, press] = True
    arrays = {
        "frames": frames,
        "forces": forces,
        "contact": contact,
        "joints": np.zeros((t, hand.n_joints), np.float32),
        "hand_pose": np.tile(np.array([0, 0, 0, 1, 0, 0, 0], np.float32), (t, 1)),
        "object_pose": np.tile(np.array([0, 0, 0, 1, 0, 0, 0], np.float32), (t, 1, 1)),
        "timestamps": np.arange(t) / 30.0,
    }
    return arrays, {"contact_frames": contact.sum(0).astype(int).tolist()}


def build_dataset(root, hand: HandDescription, n_episodes: int = 3, human: bool = True, touch: bool = True, t: int = 14):
    """A tiny dataset written through the real format writers."""
    rng = np.random.default_rng(0)
    root.mkdir(parents=True, exist_ok=True)
    hand.save(root / fmt.HAND_FILE)
    objects = ["box_edge", "sphere", "torus"]
    splits = ["train", "val", "test"]
    episodes, sequences = [], []
    for i in range(n_episodes):
        press = (i % hand.n_sensors) if touch and i != 1 else None  # episode 1 never touches
        arrays, stats = make_episode(hand, t + i, rng, press, (30 * i, 200, 255 - 40 * i))
        item = {"id": i, "file": fmt.episode_file(i), "split": splits[i % 3], "object": objects[i % 3], "unseen_object": i == 2}
        meta = {"domain": "robot", "episode": i, "split": item["split"], "object": item["object"], "unseen_object": item["unseen_object"],
                "fps": 30, "contact_threshold_n": 0.05, "stats": stats}
        fmt.write_episode(root / item["file"], meta, arrays, kind="vt")
        item["frames"] = t + i
        if i != 0:  # episode 0's summary lacks stats: the preview must read the file
            item["stats"] = stats
        episodes.append(item)
    if human:
        ep = 0
        th = t + 4
        arrays = {
            "frames": np.full((th, H, W, 3), 160, np.uint8),
            "joints": np.zeros((th, 3), np.float32),
            "hand_pose": np.tile(np.array([0, 0, 0, 1, 0, 0, 0], np.float32), (th, 1)),
            "object_pose": np.tile(np.array([0, 0, 0, 1, 0, 0, 0], np.float32), (th, 1, 1)),
            "timestamps": np.arange(th) / 30.0,
            # human frames 2.. show robot frames 0..; the first two have no pair
            "pairs": np.stack([np.arange(2, 2 + t), np.arange(t)], 1).astype(np.int32),
        }
        arrays["frames"][:, 10:20, 10:30] = (250, 200, 180)
        item = {"id": 0, "file": fmt.sequence_file(0), "truth": fmt.truth_file(0), "episode": ep, "split": episodes[ep]["split"], "frames": th}
        fmt.write_episode(root / item["file"], {"domain": "human", "sequence": 0, "episode": ep, "split": item["split"],
                                               "object": episodes[ep]["object"], "fps": 30}, arrays, kind="human")
        sequences.append(item)
    fmt.write_manifest(root, {
        "name": root.name,
        "source": "synthetic",
        "hand": {"file": fmt.HAND_FILE, "identity": hand.identity(), "taxels": hand.n_taxels, "sensors": hand.n_sensors,
                 "fingers": hand.n_fingers, "sensor_names": hand.sensor_names, "joint_names": hand.joint_names},
        "fps": 30,
        "image": {"width": W, "height": H},
        "complete": True,
        "episodes": episodes,
        "hand_sequences": sequences,
    })
    return root


def decode(path):
    import av

    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        assert stream.codec_context.name == "h264"
        frames = [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]
        pix_fmt = stream.codec_context.pix_fmt
    return frames, pix_fmt


def read_png(path) -> np.ndarray:
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    assert img is not None, f"{path} is not a readable image"
    return img[..., ::-1]


# ---------------------------------------------------------------- tactile map
def test_map_is_hot_where_the_force_is(robot_hand):
    r = TactileMapRenderer(robot_hand, height=300, max_force=0.6)
    pressed = robot_hand.sensor_taxels(robot_hand.sensor_names.index("index_distal"))
    forces = np.zeros((robot_hand.n_taxels, 3), np.float32)
    forces[pressed, 0] = 0.5
    contact = np.zeros(robot_hand.n_sensors, bool)
    contact[robot_hand.taxel_sensor[pressed[0]]] = True
    img = r.render(forces, contact)
    idle = r.render(np.zeros(robot_hand.n_taxels))
    assert img.shape == (300, r.width, 3) and img.dtype == np.uint8
    px = r.taxel_pixels()
    others = np.setdiff1d(np.arange(robot_hand.n_taxels), pressed)
    hot, cold = heat(img, px[pressed]), heat(img, px[others])
    assert np.median(hot) > np.median(cold) + 200, (np.median(hot), np.median(cold))
    # more red/hot pixels than with no force, and only there
    red = lambda im: (im[..., 0] > 180) & (im[..., 2] < 120)  # noqa: E731
    assert red(img).sum() > red(idle).sum() + 0.5 * len(pressed)
    assert np.array_equal(heat(idle, px[others]), heat(img, px[others]))
    # the contacted sensor gets its highlight outline (cyan)
    cyan = lambda im: (im[..., 1] > 200) & (im[..., 2] > 200) & (im[..., 0] < 80)  # noqa: E731
    assert cyan(img).sum() > 20 and cyan(idle).sum() == 0
    # magnitudes may be passed instead of vectors
    assert np.array_equal(r.render(np.linalg.norm(forces, axis=1), contact), img)


def test_map_follows_the_force_scale(robot_hand):
    forces = np.zeros(robot_hand.n_taxels, np.float32)
    forces[robot_hand.sensor_taxels(0)] = 0.3
    px = TactileMapRenderer(robot_hand, height=200).taxel_pixels()[robot_hand.sensor_taxels(0)]
    half = heat(render_tactile_map(robot_hand, forces, height=200, max_force=0.6), px)
    full = heat(render_tactile_map(robot_hand, forces, height=200, max_force=0.3), px)
    assert np.median(full) > np.median(half)
    # forces above the scale are clipped, not wrapped
    over = heat(render_tactile_map(robot_hand, forces * 10, height=200, max_force=0.3), px)
    assert np.array_equal(over, full)


def test_layout_of_the_default_hand(robot_hand):
    lay = taxel_layout(robot_hand)
    assert lay.pos.shape == (robot_hand.n_taxels, 2)
    assert len(lay.outlines) == len(lay.labels) == robot_hand.n_sensors
    assert len(set(lay.labels)) == robot_hand.n_sensors
    assert lay.labels[robot_hand.sensor_names.index("index_proximal")] == "IP"
    # somatotopic: distal pads above proximal ones, the thumb to the right of the index finger
    y = {n: lay.pos[robot_hand.sensor_taxels(s), 1].mean() for s, n in enumerate(robot_hand.sensor_names)}
    x = {n: lay.pos[robot_hand.sensor_taxels(s), 0].mean() for s, n in enumerate(robot_hand.sensor_names)}
    assert y["index_distal"] > y["index_middle"] > y["index_proximal"]
    assert x["thumb_distal"] > x["index_distal"] > x["middle_distal"] > x["ring_distal"]
    # pads keep their centres when magnified
    true = taxel_layout(robot_hand, pad_scale=1.0)
    for s in range(robot_hand.n_sensors):
        idx = robot_hand.sensor_taxels(s)
        assert np.allclose(lay.pos[idx].mean(0), true.pos[idx].mean(0))
    assert np.allclose(true.pos, robot_hand.taxel_pos[:, :2])
    assert lay.silhouette, "the default hand has shell geometry to outline"


def test_custom_small_hand():
    hand = small_hand()
    lay = taxel_layout(hand)
    assert lay.labels == ["LP", "RP"]
    assert np.allclose(np.median(lay.pitch) / lay.pad_scale, 0.002)
    r = TactileMapRenderer(hand, height=120, max_force=0.6)
    forces = np.zeros((hand.n_taxels, 3), np.float32)
    forces[hand.sensor_taxels(1), 0] = 0.6
    img = r.render(forces, np.array([False, True]))
    assert img.shape == (120, r.width, 3)
    px = r.taxel_pixels()
    assert heat(img, px[hand.sensor_taxels(1)]).min() > heat(img, px[hand.sensor_taxels(0)]).max()
    assert finger_max_force(hand, forces).tolist() == pytest.approx([0.0, 0.6])
    # no geometry at all still draws
    bare = HandDescription(hand.name, hand.fingers, [Link("palm", None, None)], hand.sensors, hand.taxel_pos, hand.taxel_normal,
                           hand.taxel_shear_u, hand.taxel_sensor, hand.taxel_finger)
    assert TactileMapRenderer(bare, height=64, colorbar=False, labels=False).render(forces).shape[0] == 64
    with pytest.raises(ValueError, match="forces must have shape"):
        r.render(np.zeros((3, 3)))


def test_matplotlib_renderer(robot_hand, tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(6, 3), dpi=80)
    forces = np.zeros((robot_hand.n_taxels, 3), np.float32)
    forces[robot_hand.sensor_taxels(2), 0] = 0.4
    coll = draw_tactile_map(axes[0], robot_hand, forces, np.eye(robot_hand.n_sensors, dtype=bool)[2], colorbar=True)
    assert coll.get_array().max() == pytest.approx(0.4)
    draw_tactile_map(axes[1], small_hand(), np.ones(8), max_force=2.0)
    fig.savefig(tmp_path / "maps.png")
    plt.close(fig)
    img = read_png(tmp_path / "maps.png")
    assert img.std() > 10


def test_abbreviations_are_unique():
    assert abbreviate_sensor_names(["index_proximal", "thumb_distal"]) == ["IP", "TD"]
    short = abbreviate_sensor_names(["palm_left", "palm_lower", "pinky"])
    assert len(set(short)) == 3
    assert len(set(abbreviate_sensor_names(["a", "a_b", "ab"]))) == 3


# ---------------------------------------------------------------- frame sampling
def test_sample_frames_prefers_contacts():
    from mtnet.data.preview import sample_frames

    contact = np.zeros((60, 3), bool)
    contact[20:26, 0] = True
    contact[40:44, 2] = True
    weight = contact * 0.1
    weight[23, 0] = 0.5
    weight[41, 2] = 0.3
    picks = sample_frames(contact, weight, 6)
    assert len(picks) == 6 and np.all(np.diff(picks) > 0)
    assert 23 in picks and 41 in picks
    assert contact[picks].any(1).sum() >= 4
    assert picks.min() < 20 and picks.max() > 43  # before the first touch and after the last release
    assert sample_frames(np.zeros(10, bool), np.zeros(10), 6).tolist() == [0, 2, 4, 5, 7, 9]
    assert sample_frames(np.ones(3, bool), np.ones(3), 6).tolist() == [0, 1, 2]


# ---------------------------------------------------------------- preview
def check_mp4(path, n_frames, width, height):
    frames, pix_fmt = decode(path)
    assert len(frames) == n_frames
    assert frames[0].shape == (height, width, 3)
    assert width % 2 == 0 and height % 2 == 0
    assert pix_fmt == "yuv420p"
    assert np.std(frames[len(frames) // 2]) > 5


def test_write_preview(tmp_path, robot_hand):
    from mtnet.data.preview import FPS, VIDEO_UPSCALE, write_preview

    root = build_dataset(tmp_path / "tiny", robot_hand, n_episodes=3, human=True)
    paths = write_preview(root, n_episodes=3)
    assert set(paths) == {"contact_sheet", "episode_video", "sequence_video"}
    assert all(p.parent == root / "preview" and p.exists() for p in paths.values())

    sheet = read_png(paths["contact_sheet"])
    assert sheet.shape[1] >= 1200 and sheet.shape[0] >= 600
    assert sheet.std() > 20 and len(np.unique(sheet.reshape(-1, 3), axis=0)) > 100
    # the maps light up somewhere on the sheet: inferno's hot end
    assert ((sheet[..., 0] > 200) & (sheet[..., 1] > 80) & (sheet[..., 2] < 100)).sum() > 10

    # the episode with most contact gets the video: episode 0 or 2 (1 never touches)
    ep_id = int(paths["episode_video"].stem.split("_")[1])
    assert ep_id in (0, 2)
    map_w = TactileMapRenderer(robot_hand, height=H * VIDEO_UPSCALE).width
    width = W * VIDEO_UPSCALE + map_w
    frames, _ = decode(paths["episode_video"])
    height = frames[0].shape[0]
    assert height > H * VIDEO_UPSCALE
    check_mp4(paths["episode_video"], 14 + ep_id, width + width % 2, height + height % 2)
    with __import__("av").open(str(paths["episode_video"])) as c:
        assert c.streams.video[0].average_rate == FPS

    seq = fmt.read_episode(root / fmt.sequence_file(0))
    width = 2 * W * VIDEO_UPSCALE + map_w
    check_mp4(paths["sequence_video"], seq.n_frames, width + width % 2, height)


def test_preview_without_human_sequences_or_contact(tmp_path, robot_hand):
    from mtnet.data.preview import write_preview

    root = build_dataset(tmp_path / "quiet", robot_hand, n_episodes=2, human=False, touch=False)
    out = tmp_path / "elsewhere"
    paths = write_preview(root, out_dir=out, video_episode=1)
    assert set(paths) == {"contact_sheet", "episode_video"}
    assert paths["episode_video"].name == "episode_00001.mp4"
    assert all(p.parent == out for p in paths.values())
    assert read_png(paths["contact_sheet"]).std() > 10
    frames, _ = decode(paths["episode_video"])
    assert len(frames) == 15
    with pytest.raises(ValueError, match="no episode 7"):
        write_preview(root, episodes=[7])


def test_preview_with_a_custom_hand(tmp_path):
    from mtnet.data.preview import write_preview

    hand = small_hand()
    root = build_dataset(tmp_path / "custom", hand, n_episodes=3, human=True, t=8)
    paths = write_preview(root, episodes=[0, 2], sequences=[0])
    assert set(paths) == {"contact_sheet", "episode_video", "sequence_video"}
    frames, _ = decode(paths["sequence_video"])
    assert len(frames) == 12


def test_preview_reports_unreadable_episodes_and_shows_the_others(tmp_path, robot_hand):
    """A truncated episode file, and one that is not an episode, do not stop the
    preview: it shows other episodes in their place, names each bad file with
    what is wrong, and the command exits 1 after writing the rest."""
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path

    from mtnet.data.preview import PreviewIncomplete, write_preview

    root = build_dataset(tmp_path / "bad", robot_hand, n_episodes=5, human=True)
    truncated = root / fmt.episode_file(2)  # listed with its stats: chosen, read only when drawn
    truncated.write_bytes(truncated.read_bytes()[:2000])
    np.savez(root / fmt.episode_file(4), meta=np.array(json.dumps({"format": "something-else"})))
    with pytest.raises(PreviewIncomplete) as info:
        write_preview(root, n_episodes=4)
    problems = info.value.problems
    assert set(problems) == {fmt.episode_file(2), fmt.episode_file(4)}
    assert "corrupt or truncated episode file" in problems[fmt.episode_file(2)]
    assert "not a Mirror Touch file" in problems[fmt.episode_file(4)]
    assert set(info.value.written) == {"contact_sheet", "episode_video", "sequence_video"}
    assert all(p.is_file() for p in info.value.written.values())
    assert "2 episode or sequence file(s) could not be read" in str(info.value)

    res = subprocess.run([sys.executable, "-m", "mtnet.cli", "data", "preview", str(root), "--out", str(tmp_path / "p")],
                         capture_output=True, text=True, env={**os.environ, "PYTHONPATH": os.getcwd()})  # fmt: skip
    assert res.returncode == 1 and "Traceback" not in res.stderr
    assert "ep_00002.npz: corrupt or truncated" in res.stderr and "ep_00004.npz: not a Mirror Touch file" in res.stderr
    shown = [Path(line) for line in res.stdout.split()]
    assert {p.name for p in shown} >= {"contact_sheet.png", "sequence_00000.mp4"} and all(p.is_file() for p in shown)

    # a requested episode that cannot be read is reported too; with none readable, nothing is written
    with pytest.raises(PreviewIncomplete, match="no preview was made"):
        write_preview(root, out_dir=tmp_path / "none", episodes=[2, 4], sequences=[], video_episode=2)
    assert not (tmp_path / "none").exists()


def test_preview_removes_what_a_killed_preview_left_half_written(tmp_path, robot_hand):
    """A preview killed while it encoded its video left the temporary file (as large as the video)
    beside the others; the next preview removes it, and nothing else that is not its own."""
    import signal

    from helpers import start_writer

    from mtnet.data.preview import write_preview

    root = build_dataset(tmp_path / "ds", robot_hand, n_episodes=2, human=False, touch=False)
    out = tmp_path / "preview"
    out.mkdir()
    for name in ("episode_00001.mp4", "contact_sheet.png"):
        proc = start_writer(out / name)
        proc.send_signal(signal.SIGKILL)
        proc.wait(30)
    left = sorted(p.name for p in out.iterdir())
    assert len(left) == 2 and all(n.endswith(".tmp") for n in left)
    mine = out / ".notes.txt.abcdefgh.tmp"  # not a preview file's: kept
    mine.write_text("the user's own")
    alive = start_writer(out / "episode_00000.mp4")  # a preview being written meanwhile: kept
    try:
        writing = {p.name for p in out.iterdir()} - set(left) - {mine.name}
        write_preview(root, out_dir=out, video_episode=1)
        assert {p.name for p in out.iterdir()} == {"contact_sheet.png", "episode_00001.mp4", mine.name, *writing}
    finally:
        alive.kill()
        alive.wait(30)
