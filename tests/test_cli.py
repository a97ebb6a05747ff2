"""The command line as a user runs it (subprocesses, real files)."""

import os
import subprocess
import sys

import av
import numpy as np

from mtnet.data import format as fmt


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "mtnet.cli", *args], capture_output=True, text=True, env={**os.environ, "PYTHONPATH": os.getcwd()})


def write_video(path, frames, rate=30):
    with av.open(str(path), "w") as container:
        stream = container.add_stream("libx264", rate=rate)
        stream.width, stream.height, stream.pix_fmt = frames.shape[2], frames.shape[1], "yuv420p"
        for f in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(f, format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)


def test_import_command_round_trip_and_refusal(tmp_path, robot_hand):
    T = 12
    frames = np.random.default_rng(0).integers(0, 255, (T, 48, 64, 3), dtype=np.uint8)
    video = tmp_path / "rec.mp4"
    write_video(video, frames)
    forces = np.zeros((T, robot_hand.n_taxels, 3), np.float32)
    forces[5:8, :40, 0] = 0.3
    tactile = tmp_path / "rec.npy"
    np.save(tactile, forces)
    out = tmp_path / "mine"
    res = run_cli("data", "import", "--out", str(out), "--video", str(video), "--tactile", str(tactile))
    assert res.returncode == 0, res.stderr
    ep = fmt.read_episode(out / "vt/ep_00000.npz", fmt.hand_sizes(robot_hand))
    np.testing.assert_array_equal(ep.forces, forces)
    assert ep.contact[5:8, 0].all() and not ep.contact[:5].any()
    before = (out / "dataset.json").read_bytes()
    np.save(tactile, forces[:, :-1])  # one taxel short
    res = run_cli("data", "import", "--out", str(out), "--video", str(video), "--tactile", str(tactile))
    assert res.returncode == 1 and "rec.npy" in res.stderr and "1139" in res.stderr and "Traceback" not in res.stderr
    assert (out / "dataset.json").read_bytes() == before
    info = run_cli("data", "info", str(out), "--json")
    assert '"episodes": 1' in info.stdout


def test_hand_export_and_info(tmp_path):
    path = tmp_path / "hand.json"
    assert run_cli("hand", "export", str(path)).returncode == 0
    res = run_cli("hand", "info", str(path))
    assert res.returncode == 0 and "1140 taxels, 11 sensors, 4 fingers" in res.stdout
