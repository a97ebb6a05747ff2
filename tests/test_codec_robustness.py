"""scripts/codec_robustness.py: the shipped model on frames that went through H.264 and JPEG."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "codec_robustness.py"
sys.path.insert(0, str(ROOT / "scripts"))
from codec_robustness import roundtrip  # noqa: E402


def test_each_codec_gives_back_the_frames_a_little_changed(tmp_path):
    rng = np.random.default_rng(0)
    # a smooth image with a sharp-edged square, moving: what a codec has to keep
    base = np.linspace(40, 200, 160, dtype=np.float32)[None, :, None].repeat(120, 0).repeat(3, 2)
    frames = np.repeat(base[None], 12, 0)
    for t in range(12):
        frames[t, 40:70, 50 + t : 80 + t] = (220, 60, 40)
    frames = np.clip(frames + rng.normal(0, 2, frames.shape), 0, 255).astype(np.uint8)
    assert roundtrip(frames, "lossless", tmp_path) is frames
    for codec in ("h264_crf18", "h264_crf28", "jpeg_q80"):
        out = roundtrip(frames, codec, tmp_path)
        assert out.shape == frames.shape and out.dtype == np.uint8, codec
        change = np.abs(out.astype(int) - frames).mean()
        assert 0 < change < 8, (codec, change)
    # a harder H.264 compression changes the frames more
    assert np.abs(roundtrip(frames, "h264_crf28", tmp_path).astype(int) - frames).mean() > np.abs(roundtrip(frames, "h264_crf18", tmp_path).astype(int) - frames).mean()
    with pytest.raises(ValueError, match="unknown codec"):
        roundtrip(frames, "png", tmp_path)


def test_the_shipped_model_scored_after_each_codec(small_dataset, tmp_path):
    out = tmp_path / "codecs.json"
    res = subprocess.run([sys.executable, str(SCRIPT), "--data", str(small_dataset), "--codec", "h264_crf23", "--codec", "jpeg_q80",
                          "--json", str(out), "--quiet"], capture_output=True, text=True, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    rows = {r["codec"]: r for r in json.loads(out.read_text())["codecs"]}
    assert list(rows) == ["lossless", "h264_crf23", "jpeg_q80"]
    assert rows["lossless"]["mean_abs_pixel_change"] == 0 and rows["lossless"]["contact_states_changed"] == 0
    for codec in ("h264_crf23", "jpeg_q80"):
        assert 0 < rows[codec]["mean_abs_pixel_change"] < 8, rows[codec]
        assert 0 <= rows[codec]["contact_states_changed"] < 0.5
        assert 0 <= rows[codec]["t_iou"] <= 1 and 0 <= rows[codec]["w_f1"] <= 1
    assert "h264_crf23" in res.stdout and "contact states changed" in res.stdout


def test_bad_input_is_refused_in_words(tmp_path):
    res = subprocess.run([sys.executable, str(SCRIPT), "--data", str(tmp_path / "nothing")], capture_output=True, text=True, cwd=ROOT)
    assert res.returncode != 0 and "not a Mirror Touch dataset" in res.stderr and "Traceback" not in res.stderr
    res = subprocess.run([sys.executable, str(SCRIPT), "--data", str(tmp_path), "--codec", "png"], capture_output=True, text=True, cwd=ROOT)
    assert res.returncode == 2 and "invalid choice" in res.stderr
