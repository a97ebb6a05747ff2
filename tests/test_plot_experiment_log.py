"""scripts/plot_experiment_log.py: the experiment log's figure drawn from the committed JSONs, run as a user runs it."""

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "plot_experiment_log.py"


def test_it_draws_every_fully_scored_run_with_the_pooled_figures(tmp_path):
    out_png = tmp_path / "log.png"
    out = subprocess.run([sys.executable, str(SCRIPT), "--out", str(out_png)], check=False, capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert out_png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = dict(re.findall(r"^run (\d+): (.*)$", out.stdout, re.MULTILINE))
    # the shipped model's pool as docs/model.md and scripts/pool_evals.py give it
    assert rows["37"] == "T-IoU 0.419  W-F1 0.450  S-CCC 0.360", out.stdout
    # run 13's sets are spread over two folders; runs 14, 15 and 17 were scored on fewer than the six sets
    assert rows["13"] == "T-IoU 0.393  W-F1 0.424  S-CCC 0.354", out.stdout
    assert not {"14", "15", "17"} & set(rows), out.stdout
