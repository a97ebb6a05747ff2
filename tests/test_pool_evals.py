"""scripts/pool_evals.py: episode-weighted pooling of `mtnet eval` JSONs, run as a user runs it."""

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "pool_evals.py"


def _result(path: Path, data: str, split: str, episodes: int, t_iou: float, found: int, segments: int, alarms: int) -> Path:
    path.write_text(json.dumps({"data": data, "split": split, "episodes": episodes, "nrmse": 0.01, "s_cossim": 0.5, "s_ccc": 0.3,
                                "t_iou": t_iou, "w_f1": 0.4, "contact_errors": {"segments": segments, "segments_detected": found, "fp_no_touch": alarms}}))
    return path


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, cwd=ROOT)


def test_sets_are_weighted_by_their_episodes_and_counts_summed(tmp_path):
    a = _result(tmp_path / "a.json", "/x/vt_s777", "test", 300, 0.5, 10, 20, 100)
    b = _result(tmp_path / "b.json", "/x/vt_s4242", "val", 100, 0.1, 5, 10, 50)
    c = _result(tmp_path / "c.json", "/y/vt_s777", "test", 300, 0.2, 1, 20, 7)
    out = _run("--run", "new", str(a), str(b), "--run", "old", str(c))
    assert out.returncode == 0, out.stderr
    rows = {line.split("|")[1].strip(): line for line in out.stdout.splitlines() if line.startswith("| new") or line.startswith("| old")}
    # (300 * 0.5 + 100 * 0.1) / 400 = 0.4: a plain mean of the two sets would say 0.3
    assert "| 400 | 0.0100 | 0.500 | 0.300 | 0.400 | 0.400 | 15 / 30 | 150 |" in rows["new"], out.stdout
    assert "| 300 |" in rows["old"] and "| 1 / 20 | 7 |" in rows["old"], out.stdout
    # matched by the data directory's name and split; the set "old" lacks is shown as missing
    assert "| vt_s777 test | 0.500 / 0.400 / 0.300 | 0.200 / 0.400 / 0.300 |" in out.stdout
    assert "| vt_s4242 val | 0.100 / 0.400 / 0.300 | - |" in out.stdout


def test_a_file_that_is_not_an_eval_json_is_named(tmp_path):
    bad = tmp_path / "losses.json"
    bad.write_text(json.dumps({"step": 3}))
    out = _run("--run", "r", str(bad))
    assert out.returncode != 0
    assert "losses.json" in out.stderr and "mtnet eval --json" in out.stderr
    broken = tmp_path / "cut.json"
    broken.write_text('{"episodes": 3, "t_iou"')
    out = _run("--run", "r", str(broken))
    assert out.returncode != 0 and "cut.json" in out.stderr and "not a readable" in out.stderr


def test_the_same_set_twice_in_one_run_is_refused(tmp_path):
    a = _result(tmp_path / "a.json", "/x/vt_s777", "test", 300, 0.5, 10, 20, 100)
    b = _result(tmp_path / "b.json", "/z/vt_s777", "test", 300, 0.3, 10, 20, 100)
    out = _run("--run", "r", str(a), str(b))
    assert out.returncode != 0 and "vt_s777 test" in out.stderr


def test_the_same_scenes_rendered_otherwise_are_the_same_set(tmp_path):
    small = _result(tmp_path / "small.json", "/x/vt_s777", "test", 300, 0.5, 10, 20, 100)
    large = _result(tmp_path / "large.json", "/x/vt_s777_240x180", "test", 300, 0.6, 10, 20, 100)
    smooth = _result(tmp_path / "smooth.json", "/x/vt_s777_aa", "test", 300, 0.55, 10, 20, 100)
    other = _result(tmp_path / "other.json", "/x/vt_s777x2", "test", 300, 0.7, 10, 20, 100)
    out = _run("--run", "160", str(small), "--run", "240", str(large), "--run", "aa", str(smooth), "--run", "other", str(other))
    assert out.returncode == 0, out.stderr
    assert "| vt_s777 test | 0.500 / 0.400 / 0.300 | 0.600 / 0.400 / 0.300 | 0.550 / 0.400 / 0.300 | - |" in out.stdout, out.stdout
    # only a trailing "_WxH" or "_aa" is another rendering: another name stays its own set
    assert "| vt_s777x2 test | - | - | - | 0.700 / 0.400 / 0.300 |" in out.stdout, out.stdout


def test_contact_timing_pools_the_touches_of_every_set(tmp_path):
    """Each JSON's lag histograms are pooled as one set of touches: the median
    of all of them, not the mean of the sets' medians."""
    from mtnet.metrics import timing_summary

    def with_timing(path, onsets, offsets):
        result = json.loads(path.read_text())
        result["contact_timing"] = timing_summary(onsets, offsets)
        path.write_text(json.dumps(result))
        return path

    a = with_timing(_result(tmp_path / "a.json", "/x/vt_s777", "test", 300, 0.5, 10, 20, 100), [-4, -4, -4], [5, 5, 5])
    b = with_timing(_result(tmp_path / "b.json", "/x/vt_s4242", "val", 100, 0.1, 5, 10, 50), [0, 1], [0, 1])
    old = _result(tmp_path / "c.json", "/y/vt_s777", "test", 300, 0.2, 1, 20, 7)  # from before the timing: no row
    out = _run("--run", "new", str(a), str(b), "--run", "old", str(old))
    assert out.returncode == 0, out.stderr
    assert "Contact timing of the touches found" in out.stdout
    row = next(line for line in out.stdout.splitlines() if line.startswith("| new | 5 |"))
    # onsets -4, -4, -4, 0, 1: median -4, 2 of 5 within 3 frames, 3 earlier; offsets 0, 1, 5, 5, 5: median +5
    assert "| -4.0 (-4.0 to +0.0) | 40 / 60 / 0 % | +5.0 (+1.0 to +5.0) | 40 / 0 / 60 % |" in row, out.stdout
    assert not any(line.startswith("| old | ") and "%" in line for line in out.stdout.splitlines())
