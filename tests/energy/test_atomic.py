"""The atomic writer: no temporary file outlives a killed writer, links and modes are kept."""

from __future__ import annotations

import os
import stat
import subprocess
import sys
import textwrap

import pytest

from energy.atomic import atomic_write_text
from neurofeat.app.cli import main


def _killed_writer(path) -> None:
    """A real process killed (SIGKILL) in the middle of an atomic write of ``path``."""
    code = textwrap.dedent(
        f"""
        import time
        from energy.atomic import atomic_write
        def write(handle):
            handle.write(b"half of a checkpoint" * 1000)
            handle.flush()
            print("writing", flush=True)
            time.sleep(600)
        atomic_write({str(path)!r}, write)
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "writing"
    proc.kill()
    proc.wait()


def _temporaries(folder):
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".tmp"))


def test_a_killed_writer_leaves_the_old_file_and_its_temporary_is_removed_next_time(tmp_path):
    target = tmp_path / "report.json"
    target.write_text("old")
    _killed_writer(target)
    assert target.read_text() == "old"  # the old file, whole
    left = _temporaries(tmp_path)
    assert len(left) == 1 and left[0].startswith(".report.json.nf")
    atomic_write_text(tmp_path / "other.json", "x")  # another name's write leaves it alone
    assert _temporaries(tmp_path) == left
    atomic_write_text(target, "new")
    assert target.read_text() == "new" and _temporaries(tmp_path) == []


def test_a_replaced_file_keeps_its_mode_and_a_new_one_gets_the_umask_mode(tmp_path):
    private = tmp_path / "private.csv"
    private.write_text("secret")
    private.chmod(0o600)
    atomic_write_text(private, "still secret")
    assert stat.S_IMODE(private.stat().st_mode) == 0o600
    mask = os.umask(0)
    os.umask(mask)
    fresh = atomic_write_text(tmp_path / "fresh.csv", "x")
    assert stat.S_IMODE(fresh.stat().st_mode) == 0o666 & ~mask


def test_a_symbolic_link_is_written_through_and_non_files_are_refused(tmp_path):
    real = tmp_path / "real.md"
    real.write_text("old")
    link = tmp_path / "link.md"
    link.symlink_to(real)
    atomic_write_text(link, "new")
    assert link.is_symlink() and real.read_text() == "new"
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    with pytest.raises(ValueError, match="pipe: not a regular file"):
        atomic_write_text(fifo, "x")
    with pytest.raises(ValueError, match="a folder"):
        atomic_write_text(tmp_path, "x")
    assert stat.S_ISFIFO(fifo.lstat().st_mode)


def test_cli_refuses_a_device_or_fifo_as_out_before_computing(tmp_path, capsys):
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    code = main(["info", "--model", "ann", "--out", str(fifo)])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "not a regular file" in err
