"""scripts/geometric_oracle.py: contact states from the true gap, scored as `mtnet eval` scores."""

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "geometric_oracle.py"


def test_the_true_gap_scores_well_and_a_coarser_eye_worse(small_dataset, tmp_path):
    out = tmp_path / "oracle.json"
    res = subprocess.run([sys.executable, str(SCRIPT), "--data", str(small_dataset), "--json", str(out), "--quiet"],
                         capture_output=True, text=True, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    result = json.loads(out.read_text())
    by_gap = {r["gap_mm"]: r for r in result["oracles"]}
    assert result["sets"][0]["episodes"] == len(json.loads((small_dataset / "dataset.json").read_text())["episodes"])
    # a touch presses the object into the pad, so "on the pad" finds every touch and
    # misses only the frames of light contact below 0.05 N: far better than chance
    assert by_gap[0.0]["t_iou"] > 0.5 and by_gap[0.0]["w_f1"] > 0.5
    # an eye that cannot tell 10 mm from a touch calls the approaches and retreats touched
    assert by_gap[10.0]["t_iou"] < by_gap[0.0]["t_iou"]
    assert "gap <= 0 mm: T-IoU" in res.stdout


def test_a_dataset_without_object_poses_is_refused(tmp_path):
    res = subprocess.run([sys.executable, str(SCRIPT), "--data", str(tmp_path / "nothing")], capture_output=True, text=True, cwd=ROOT)
    assert res.returncode != 0 and "error:" in res.stderr and "not a Mirror Touch dataset" in res.stderr
    assert "Traceback" not in res.stderr
