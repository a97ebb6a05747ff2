"""scripts/soak_tracemalloc.py's report: the traced heap over real tracemalloc snapshots, and what grew."""

import importlib.util
import tracemalloc
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _script():
    spec = importlib.util.spec_from_file_location("soak_tracemalloc", ROOT / "scripts" / "soak_tracemalloc.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_report_shows_the_growth_and_the_line_that_made_it(tmp_path):
    mod = _script()
    kept = []
    tracemalloc.start(4)
    try:
        for minute in range(4):
            kept.append(bytearray(2 * 2**20))  # a "leak" of 2 MiB a minute
            tracemalloc.take_snapshot().dump(str(tmp_path / f"{1000 + 60 * minute}.tm"))
    finally:
        tracemalloc.stop()
    report = mod.analyse(tmp_path, ready=1000.0, end=1000.0 + 180)
    slope = float(report.split("slope ")[1].split(" MiB/min")[0])
    assert 1.8 < slope < 2.2, report
    assert "test_soak_tracemalloc.py" in report.split("Largest changes")[1].splitlines()[2], report


def test_too_few_snapshots_says_so(tmp_path):
    assert "fewer than 2 snapshots" in _script().analyse(tmp_path, ready=0.0, end=1.0)
