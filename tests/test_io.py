"""Atomic writes: the file ends with the mode a plain write would give it."""

import os
import stat

import pytest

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


def test_a_place_that_cannot_be_written_is_refused_before_the_work(tmp_path, monkeypatch):
    """As a read-only mount answers: the nearest existing directory is judged by
    os.access (root passes permission bits, not a read-only mount's EROFS)."""
    import pytest

    from mtnet.io import writable_dir, writable_path

    ro = tmp_path / "ro"
    ro.mkdir()
    real_access = os.access
    monkeypatch.setattr(os, "access", lambda p, mode: False if os.path.samefile(p, ro) else real_access(p, mode))
    with pytest.raises(ValueError, match=r"ro/sub/e.json: .*ro is not writable here"):
        writable_path(ro / "sub" / "e.json")
    with pytest.raises(ValueError, match="not writable here"):
        writable_dir(ro / "figures")
    with pytest.raises(ValueError, match="not writable here"):
        writable_dir(ro)
    assert writable_path(tmp_path / "ok" / "e.json") == tmp_path / "ok" / "e.json"
    (tmp_path / "f").write_text("x")
    with pytest.raises(ValueError, match="is a file, not a directory"):
        writable_dir(tmp_path / "f" / "figures")


def test_the_cli_words_a_system_error_in_one_line():
    import click
    from click.testing import CliRunner

    from mtnet.cli import friendly_errors

    @click.command()
    @friendly_errors
    def cmd():
        raise OSError(30, "Read-only file system", "/mnt/ro/x.npz")

    res = CliRunner().invoke(cmd)
    assert res.exit_code == 1 and res.output.strip() == "Error: /mnt/ro/x.npz: Read-only file system"


def test_a_write_that_fails_names_the_file(tmp_path):
    """A full disk's error from the writer names no file: the message names it,
    and the temporary file is gone."""
    import errno

    import pytest

    from mtnet.io import atomic_path

    path = tmp_path / "vt" / "ep_00007.npz"
    with pytest.raises(OSError, match=r"No space left on device: '.*vt/ep_00007.npz'") as info:
        with atomic_path(path):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))  # what a write to a full disk raises
    assert info.value.errno == errno.ENOSPC and info.value.filename == str(path)
    assert info.value.strerror == os.strerror(errno.ENOSPC)  # the reason alone, for who must not show the path
    assert not path.exists() and not list(path.parent.iterdir())


@pytest.mark.parametrize("hard_links", [True, False])
def test_an_exclusive_write_never_replaces_a_file(tmp_path, monkeypatch, hard_links):
    """``exclusive``: a name that exists when the file is published (made meanwhile by another
    process, say) stays as it was; the new one is dropped, and no temporary file is left. Where a
    hard link is refused (EPERM, as on some FUSE and FAT mounts), the name is claimed by an
    exclusive create and the file renamed over it: still written once, still never over another."""
    import errno

    from mtnet.io import atomic_path

    def no_links(src, dst, **kw):
        raise PermissionError(errno.EPERM, os.strerror(errno.EPERM), str(src))

    if not hard_links:
        monkeypatch.setattr(os, "link", no_links)
    path = tmp_path / "token"
    with atomic_path(path, mode=0o600, exclusive=True) as tmp:
        tmp.write_text("first")
    assert path.read_text() == "first" and path.stat().st_mode & 0o777 == 0o600
    with pytest.raises(FileExistsError):
        with atomic_path(path, exclusive=True) as tmp:
            tmp.write_text("second")
    assert path.read_text() == "first" and [p.name for p in tmp_path.iterdir()] == ["token"]
    with pytest.raises(FileExistsError):
        with atomic_path(path, exclusive=True) as tmp:
            path.unlink()
            path.write_text("made meanwhile")  # by another process while this one wrote
            tmp.write_text("third")
    assert path.read_text() == "made meanwhile" and [p.name for p in tmp_path.iterdir()] == ["token"]
    with atomic_path(path) as tmp:  # not exclusive: replaced, as before
        tmp.write_text("fourth")
    assert path.read_text() == "fourth"


def test_a_link_is_written_through_and_a_named_pipe_is_not_replaced(tmp_path):
    """A rename over the path put a regular file in place of a symbolic link, a named pipe,
    or a device (``mtnet eval --markdown /dev/full`` replaced that device, as root): a link
    now has the file it names replaced, and a pipe or a device is written to directly."""
    import threading

    from mtnet.io import atomic_path, atomic_write_text

    target = tmp_path / "results" / "eval.json"
    target.parent.mkdir()
    target.write_text("old")
    link = tmp_path / "latest.json"
    link.symlink_to(target)
    atomic_write_text(link, "new")
    assert link.is_symlink() and target.read_text() == "new"
    assert sorted(p.name for p in target.parent.iterdir()) == ["eval.json"]  # no temporary file left
    dangling = tmp_path / "next.json"
    dangling.symlink_to(tmp_path / "results" / "next_eval.json")
    atomic_write_text(dangling, "made")
    assert dangling.is_symlink() and (tmp_path / "results" / "next_eval.json").read_text() == "made"

    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    got = []
    reader = threading.Thread(target=lambda: got.append(fifo.read_text()))
    reader.start()
    atomic_write_text(fifo, "streamed")
    reader.join(10)
    assert got == ["streamed"] and stat.S_ISFIFO(os.lstat(fifo).st_mode)
    with pytest.raises(FileExistsError):
        with atomic_path(fifo, exclusive=True):
            pass
    assert sorted(p.name for p in tmp_path.iterdir()) == ["latest.json", "next.json", "pipe", "results"]
