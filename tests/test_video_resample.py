"""Resampling a video's frames to 30 Hz (mtnet.video.resample_indices) and batched windows (Predictor.predict_windows)."""

from __future__ import annotations

import numpy as np
import pytest

from mtnet.video import VideoError, resample_indices
from helpers import write_ts


def test_thirty_hz_needs_no_resampling():
    assert resample_indices(np.arange(90) / 30.0) is None
    assert resample_indices(np.arange(90) / 30.0 + 5.0) is None  # the first time stamp need not be 0
    assert resample_indices(np.arange(90) / 30.005) is None  # within the tolerance


def test_time_stamps_rounded_to_a_time_base_lose_no_frame():
    """Matroska's 1 ms time base stores frame i of a 30 Hz video at round(i / 30, 3) s: a
    third of the lengths ended short of (n - 1) / 30 and lost their last frame, and a short
    clip's rate, measured from its time stamps, was off 30 Hz by more than 0.01 Hz."""
    for n in range(2, 120):
        assert resample_indices(np.round(np.arange(n) / 30, 3)) is None, n


def test_slower_video_repeats_frames():
    idx = resample_indices(np.arange(11) / 10.0)  # 10 Hz, 1 s
    assert idx.shape == (31,)  # 0, 1/30, ..., 1.0
    assert idx.tolist()[:7] == [0, 0, 1, 1, 1, 2, 2]  # nearest in time (ties go to the earlier frame)
    assert idx[-1] == 10 and (np.diff(idx) >= 0).all()


def test_faster_video_drops_frames():
    idx = resample_indices(np.arange(61) / 60.0)  # 60 Hz, 1 s
    assert idx.tolist() == list(range(0, 61, 2))


def test_29_97_hz_is_resampled():
    """29.97 Hz falls behind 30 Hz by a frame in 1,000: once it is half a frame behind
    (at frame 500) a frame is repeated; before, every frame is the nearest to its place."""
    t = np.arange(1200) / (30000 / 1001)
    idx = resample_indices(t)
    assert idx is not None and idx.size == int(np.floor(t[-1] * 30 + 0.25)) + 1 == 1201
    assert np.abs(t[idx] - np.arange(idx.size) / 30.0).max() <= 0.5 / 29.97
    assert (idx[:501] == np.arange(501)).all() and np.flatnonzero(np.diff(idx) == 0).tolist() == [500]  # once, none dropped
    assert (np.diff(idx) <= 1).all() and resample_indices(t[:300]) is None


def test_single_frame_and_bad_time_stamps():
    assert resample_indices([0.0]).tolist() == [0]
    with pytest.raises(VideoError, match="increase"):
        resample_indices([0.0, 0.1, 0.1])
    with pytest.raises(VideoError, match="no frames"):
        resample_indices([])


def test_predict_windows_equals_predict_window(robot_hand, tmp_path):
    import torch
    from helpers import H, K, W, tiny_config

    from mtnet.checkpoint import save_checkpoint
    from mtnet.models.mtnet import MTNet
    from mtnet.predict import PredictionInputError, Predictor, preprocess

    torch.set_num_threads(1)
    torch.manual_seed(0)
    save_checkpoint(tmp_path / "run", MTNet(robot_hand, tiny_config()).eval(), robot_hand, {})
    p = Predictor(tmp_path / "run")
    rng = np.random.default_rng(0)
    wins = rng.integers(0, 256, (4, K, H, W, 3), dtype=np.uint8)
    x = torch.stack([preprocess(w, H, W) for w in wins])
    batch = p.predict_windows(x)
    assert batch.forces.shape == (4, robot_hand.n_taxels, 3) and batch.contact_prob.shape == (4, robot_hand.n_sensors)
    for i, w in enumerate(wins):
        one = p.predict_window(w)
        assert np.allclose(batch.forces[i], one.forces[0], atol=1e-5)
        assert np.allclose(batch.contact_prob[i], one.contact_prob[0], atol=1e-6)
    with pytest.raises(PredictionInputError, match="windows must be"):
        p.predict_windows(x[:, :2])


@pytest.mark.parametrize("kind", ["ts", "m2ts", "mpeg2"])
def test_an_mpeg_ts_stream_cut_short_decodes_with_a_warning(tmp_path, kind):
    """MPEG-TS declares no length (FFmpeg estimates it from the file's own last
    time stamps), so a cut file decoded silently as a shorter video; a file that
    ends inside a transport packet now comes with a warning that frames were lost,
    from the library's decoder and the server's probe alike."""
    from server.media import VideoLimits, probe_video
    from mtnet.video import decode_video

    options = {"mpegts_m2ts_mode": "1"} if kind == "m2ts" else None
    whole = write_ts(tmp_path / "whole.ts", options=options, codec="mpeg2video" if kind == "mpeg2" else "libx264")
    data = whole.read_bytes()
    full = decode_video(whole)
    assert len(full["frames"]) == 60 and full["warnings"] == []
    limits = VideoLimits(60.0, 4096, 4096)
    assert "warnings" not in probe_video(whole, limits)
    cut = tmp_path / "cut.ts"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    short = decode_video(cut)
    assert 0 < len(short["frames"]) < 60
    (warning,) = short["warnings"]
    assert warning.startswith(f"{cut}: it ends inside an MPEG-TS packet") and "cut short" in warning and "lost" in warning
    probed = probe_video(cut, limits)
    assert probed["frames"] == len(short["frames"]) and "cut short" in probed["warnings"][0]
    assert str(tmp_path) not in probed["warnings"][0]  # the server names no path of its own
    # a stream captured from its middle (junk before the first whole packet) is whole all the same
    led = tmp_path / "led.ts"
    led.write_bytes(b"\x00" * 100 + data)
    assert decode_video(led)["warnings"] == []
