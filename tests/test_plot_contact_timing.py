"""scripts/plot_contact_timing.py: touches lined up on their first and last frames, run as a user runs it."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "plot_contact_timing.py"
sys.path.insert(0, str(ROOT / "scripts"))


def test_touch_aligned_on_a_hand_made_episode():
    from plot_contact_timing import touch_aligned

    true = np.zeros((12, 2), bool)
    true[4:7, 0] = True  # one touch of sensor 0, frames 4-6
    pred = np.zeros_like(true)
    pred[3:9, 0] = True  # called one frame early and two late
    gap = np.full(true.shape, 20.0)
    gap[3:8, 0] = 0.0  # on the pad from frame 3 to 7
    r = touch_aligned([(pred, pred, true, gap)], window=2)
    assert r["touches"] == 1 and r["frames"] == [-2, -1, 0, 1, 2]
    assert r["onset"]["true"] == [0.0, 0.0, 1.0, 1.0, 1.0] and r["onset"]["pred"] == [0.0, 1.0, 1.0, 1.0, 1.0]
    assert r["offset"]["true"] == [1.0, 1.0, 1.0, 0.0, 0.0] and r["offset"]["pred"] == [1.0, 1.0, 1.0, 1.0, 1.0]
    assert r["offset"]["on_the_pad"] == [1.0, 1.0, 1.0, 1.0, 0.0] and r["onset"]["gap_mm_median"][0] == 20.0
    # frames past the episode's ends are left out, not counted as untouched
    r = touch_aligned([(pred, pred, true, gap)], window=6)
    assert r["onset"]["touches_at_frame"][:2] == [0, 0] and r["onset"]["true"][0] is None


def test_the_script_draws_the_shipped_model_on_a_dataset(small_dataset, tmp_path):
    out, js = tmp_path / "timing.png", tmp_path / "timing.json"
    res = subprocess.run([sys.executable, str(SCRIPT), "--data", str(small_dataset), "--split", "train", "--episodes", "3",
                          "--out", str(out), "--json", str(js)], capture_output=True, text=True, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    result = json.loads(js.read_text())
    zero = result["frames"].index(0)
    # by construction a touch begins at frame 0 and ends at its last frame
    assert result["onset"]["true"][zero] == 1.0 and result["offset"]["true"][zero] == 1.0
    assert result["onset"]["true"][zero - 1] == 0.0 and result["offset"]["true"][zero + 1] == 0.0
    # a touch presses the object into the pad
    assert result["onset"]["on_the_pad"][zero] == 1.0 and result["onset"]["gap_mm_median"][zero] == 0.0
    assert "touches" in res.stdout and str(out) in res.stdout


def test_a_path_that_is_not_a_dataset_is_named(tmp_path):
    res = subprocess.run([sys.executable, str(SCRIPT), "--data", str(tmp_path / "nothing"), "--out", str(tmp_path / "t.png")],
                         capture_output=True, text=True, cwd=ROOT)
    assert res.returncode != 0 and "error:" in res.stderr and "not a Mirror Touch dataset" in res.stderr
    assert "Traceback" not in res.stderr and not (tmp_path / "t.png").exists()
