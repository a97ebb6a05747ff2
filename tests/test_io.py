"""Atomic writes: the file ends with the mode a plain write would give it."""

import os
import stat

from mtnet.io import _UMASK, atomic_write_text


def test_a_new_file_gets_the_umask_mode_not_the_temp_files(tmp_path):
    path = tmp_path / "metrics.json"
    atomic_write_text(path, "{}")
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~_UMASK
    mask = os.umask(0o022)
    os.umask(mask)
    assert _UMASK == mask  # the import-time read is the process's umask
    assert path.read_text() == "{}" and not list(tmp_path.glob(".*tmp"))


def test_replacing_a_file_keeps_its_mode(tmp_path):
    path = tmp_path / "dataset.json"
    path.write_text("old")
    os.chmod(path, 0o640)
    atomic_write_text(path, "new")
    assert stat.S_IMODE(path.stat().st_mode) == 0o640 and path.read_text() == "new"


def test_an_explicit_mode_wins(tmp_path):
    path = tmp_path / "token"
    path.write_text("old")
    os.chmod(path, 0o644)
    atomic_write_text(path, "secret", mode=0o600)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
