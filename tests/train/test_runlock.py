"""One training run per folder: a finished run is not overwritten, a live one is not joined."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest

from neurofeat.app.cli import main
from neurofeat.models.checkpoint import load_checkpoint
from neurofeat.training.runlock import RUN_LOCK, RunLockedError, run_lock
from neurofeat.training.trainer import TrainConfig, train

TINY = dict(model="ann", batch_size=1, max_steps_per_epoch=1, progress=False, seed=2)


def test_a_second_run_into_a_finished_run_is_refused_unless_resumed_or_overwritten(
    tiny_dataset, tmp_path
):
    train(TrainConfig(out_dir=str(tmp_path), epochs=1, **TINY), tiny_dataset)
    before = (tmp_path / "last.pt").read_bytes()
    with pytest.raises(
        FileExistsError, match="already holds a training run.*--resume.*--overwrite"
    ):
        train(TrainConfig(out_dir=str(tmp_path), epochs=1, **{**TINY, "seed": 3}), tiny_dataset)
    assert (tmp_path / "last.pt").read_bytes() == before  # untouched
    train(TrainConfig(out_dir=str(tmp_path), epochs=1, overwrite=True, **{**TINY, "seed": 3}),
          tiny_dataset)  # fmt: skip
    assert load_checkpoint(tmp_path / "last.pt").extra["config"]["seed"] == 3
    assert not (tmp_path / RUN_LOCK).exists()  # released at the end


def test_cli_refuses_an_existing_run_and_contradictory_flags(tmp_path, capsys):
    (tmp_path / "last.pt").write_bytes(b"a run that was here first")
    code = main(["train", "--out", str(tmp_path), "--simulate", "1", "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1
    assert "already holds a training run" in err and "--overwrite" in err
    code = main(["train", "--out", str(tmp_path), "--simulate", "1", "--resume", "--overwrite"])
    assert code == 2 and "contradict" in capsys.readouterr().err
    assert (tmp_path / "last.pt").read_bytes() == b"a run that was here first"


def _holder(folder) -> subprocess.Popen:
    code = textwrap.dedent(
        f"""
        import sys, time
        from neurofeat.training.runlock import run_lock
        with run_lock({str(folder)!r}):
            print("held", flush=True)
            sys.stdin.read()
        """
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    assert proc.stdout.readline().strip() == "held"
    return proc


def test_a_run_into_a_folder_another_live_run_holds_ends_with_exit_2_naming_its_pid(
    tmp_path, capsys
):
    proc = _holder(tmp_path)
    try:
        code = main(["train", "--out", str(tmp_path), "--simulate", "1", "--no-progress"])
        err = capsys.readouterr().err
        assert code == 2 and err.count("\n") == 1
        assert f"PID {proc.pid}" in err and RUN_LOCK in err
        with pytest.raises(RunLockedError, match=f"PID {proc.pid}"), run_lock(tmp_path):
            pass
        assert not (tmp_path / "labels").exists()  # refused before labelling anything
    finally:
        proc.communicate("")
    assert proc.returncode == 0 and not (tmp_path / RUN_LOCK).exists()


def test_a_lock_left_by_a_killed_process_is_taken_over_and_the_lock_is_reentrant(tmp_path):
    proc = _holder(tmp_path)
    proc.kill()  # kill -9: the lock file stays behind
    proc.wait()
    assert (tmp_path / RUN_LOCK).read_text().split()[0] == str(proc.pid)
    with run_lock(tmp_path) as path:
        assert path.read_text().split()[0] == str(os.getpid())
        with run_lock(tmp_path):  # the CLI takes it before labelling, the trainer again
            pass
        assert path.exists()  # only the outer call releases it
    assert not path.exists()


def _training_child(out) -> subprocess.Popen:
    """A ``neurofeat train`` child that labels one simulated sequence, then trains for long."""
    argv = ["train", "--out", str(out), "--simulate", "1", "--sim-duration", "0.3", "--epochs",
            "1000", "--batch-size", "1", "--resolution", "80x120", "--no-progress"]  # fmt: skip
    return subprocess.Popen(
        [sys.executable, "-c", "import sys; from neurofeat.app.cli import main; "
         "sys.exit(main(sys.argv[1:]))", *argv],
        stderr=subprocess.PIPE, text=True,
    )  # fmt: skip


def test_ctrl_c_during_training_ends_with_one_line_exit_130_and_nothing_half_written(tmp_path):
    import signal

    out = tmp_path / "run"
    proc = _training_child(out)
    line = proc.stderr.readline()
    assert line.startswith("labelled sim_100"), line
    proc.send_signal(signal.SIGINT)
    rest = proc.stderr.read()
    proc.wait(timeout=120)
    assert proc.returncode == 130 and rest.strip().splitlines() == ["neurofeat train: interrupted"]
    left = [p.name for p in out.rglob("*") if p.name.endswith(".tmp") or p.name == RUN_LOCK]
    assert left == []


def test_a_truncated_init_checkpoint_is_refused_before_labelling(tmp_path, capsys):
    from neurofeat.models import shipped_weights_path

    bad = tmp_path / "truncated.pt"
    bad.write_bytes(shipped_weights_path().read_bytes()[:5000])
    out = tmp_path / "run"
    code = main(["train", "--out", str(out), "--simulate", "1", "--model", "snn", "--init",
                 str(bad), "--no-progress"])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "truncated" in err
    assert not out.exists()  # nothing simulated or labelled first


@pytest.mark.parametrize("gap_s", [0.0, 0.3])
def test_a_second_ctrl_c_still_ends_with_one_line_and_exit_130(tmp_path, gap_s):
    # issue 26, item 6: the second one interrupted torch's atexit callback, a 14-line traceback
    import signal
    import time

    out = tmp_path / "run"
    proc = _training_child(out)
    assert proc.stderr.readline().startswith("labelled sim_100")
    proc.send_signal(signal.SIGINT)
    time.sleep(gap_s)
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    rest = proc.stderr.read()
    proc.wait(timeout=120)
    assert proc.returncode == 130 and rest.strip().splitlines() == ["neurofeat train: interrupted"]


_HALF_BUILT = """
import sys, zipfile
from neurofeat.app import cli

class CutZip(zipfile.ZipFile):  # Ctrl-C inside ZipFile.__init__, before _writing is set
    def __init__(self, *args, **kwargs):
        self.fp = open(sys.executable, "rb")
        raise KeyboardInterrupt

def handler(args):
    CutZip("any.npz")

cli.COMMANDS["info"] = handler
sys.exit(cli.main(["info"]))
"""


def test_an_object_the_ctrl_c_left_half_built_prints_nothing_at_teardown():
    # CI, 2026-12-24: np.load's ZipFile, cut in __init__, printed a 9-line "Exception ignored"
    proc = subprocess.run([sys.executable, "-c", _HALF_BUILT], capture_output=True, text=True)
    assert proc.returncode == 130
    assert proc.stderr.strip().splitlines() == ["neurofeat info: interrupted"]


def test_a_disk_that_fills_before_the_first_checkpoint_leaves_no_run_folder(tmp_path):
    # issue 26, item 8: it left an empty run folder (a later run then needed --overwrite)
    import resource
    import signal

    def full_disk() -> None:  # writes past 1 MB fail with EFBIG, as on a full disk
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (1 << 20, 1 << 20))

    out = tmp_path / "run"
    argv = ["train", "--out", str(out), "--simulate", "1", "--sim-duration", "0.3", "--epochs",
            "1", "--max-steps-per-epoch", "1", "--batch-size", "1", "--resolution", "80x120",
            "--no-progress"]  # fmt: skip
    proc = subprocess.run(
        [sys.executable, "-m", "neurofeat", *argv], capture_output=True, text=True,
        preexec_fn=full_disk, timeout=600,
    )  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("neurofeat train: error:") and "File too large" in last, proc.stderr
    assert not out.exists()
