"""A short schemathesis run against the server's own OpenAPI: no response may be a 5xx."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from server_helpers import Server, make_checkpoint

TOKEN = "schema-token"


@pytest.mark.timeout(600)
def test_schemathesis_finds_no_server_error(robot_hand, tmp_path):
    st = shutil.which("schemathesis") or str(Path(sys.executable).with_name("schemathesis"))
    if not Path(st).exists():
        pytest.fail("schemathesis is not installed: pip install -e '.[dev]'")
    ckpt = make_checkpoint(tmp_path / "run", robot_hand)
    s = Server(tmp_path / "data", ckpt, token=TOKEN).start()
    try:
        res = subprocess.run(
            [st, "run", s.url + "/openapi.json", "--checks", "not_a_server_error", "--phases", "examples,fuzzing",
             "--max-examples", "10", "--seed", "1", "--generation-database", "none", "--request-timeout", "120",
             "-H", f"Authorization: Bearer {TOKEN}"],
            cwd=tmp_path, capture_output=True, text=True, timeout=540, check=False,
        )  # fmt: skip
    finally:
        s.stop()
    log = s.log.read_text()
    assert res.returncode == 0, res.stdout[-6000:] + res.stderr[-2000:]
    assert "Traceback" not in log, log[-4000:]
    assert "passed" in res.stdout
