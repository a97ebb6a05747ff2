"""Static checks that catch real mistakes: undefined names, unused imports."""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_ruff_finds_no_pyflakes_errors():
    ruff = shutil.which("ruff") or str(Path(sys.executable).with_name("ruff"))
    if not Path(ruff).exists():
        pytest.fail("ruff is not installed: run scripts/bootstrap.sh (it installs the dev extra)")
    res = subprocess.run([ruff, "check", "--select", "F", "--no-cache", "mtnet", "server", "tests", "benchmarks", "scripts"], cwd=ROOT, capture_output=True, text=True)
    assert res.returncode == 0, res.stdout + res.stderr
