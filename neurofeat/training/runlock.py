"""One training run per folder: the run lock and the refusal to overwrite a finished run.

A run folder holds ``last.pt``, the logs and (by default) the labels. Two processes writing into
one folder would interleave checkpoints (the last writer wins) and labels, and a new run into a
folder that already holds one would silently replace its checkpoint. So:

* :func:`check_run_folder` refuses a folder that already holds a checkpoint unless the run
  resumes it (``resume=True``, ``--resume``) or replaces it on purpose (``overwrite=True``,
  ``--overwrite``);
* :func:`run_lock` holds ``RUN_LOCK`` (``run.lock``, created with ``O_EXCL``, holding the PID and
  host) for the run's duration. A second run into a locked folder raises :class:`RunLockedError`
  naming the holder's PID. A lock left by a process that no longer exists on this host (a
  ``kill -9``) is taken over; one from another host is never second-guessed.

A labelling run waits for the holder instead (:func:`~neurofeat.training.dataset.label_source`):
two trainings that share a label folder label it once, the second reusing the first's labels.

The lock is re-entrant within a process (the command line takes it before labelling, the trainer
again before training), and it is released only by the call that created it.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import os
import shutil
import socket
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from energy.atomic import process_alive

#: errno values of a write that found no room (full disk, quota, file size limit).
_DISK_FULL = (errno.ENOSPC, errno.EDQUOT, errno.EFBIG)

__all__ = ["RUN_LOCK", "RunLockedError", "check_run_folder", "run_lock", "dataset_identity"]

RUN_LOCK = "run.lock"
"""Name of the lock file inside a run folder."""


class RunLockedError(FileExistsError):
    """Another live process holds the run folder's lock."""


def check_run_folder(checkpoint: str | Path, *, resume: bool, overwrite: bool) -> None:
    """Refuse to start a new run where a run's ``checkpoint`` already is (FileExistsError naming
    both ways out), or ``resume`` with ``overwrite`` (ValueError)."""
    path = Path(checkpoint)
    if resume and overwrite:
        raise ValueError("--resume and --overwrite contradict each other: pass one of them")
    if not resume and not overwrite and path.exists():
        raise FileExistsError(
            f"{path.parent} already holds a training run ({path}): pass --resume to continue "
            "it, --overwrite to replace it, or choose another --out"
        )


def _holder(path: Path) -> tuple[int | None, str]:
    try:
        fields = path.read_text(encoding="utf-8").split()
    except OSError:
        return None, ""
    try:
        return int(fields[0]), fields[1] if len(fields) > 1 else ""
    except (IndexError, ValueError):
        return None, ""


@contextlib.contextmanager
def run_lock(
    out_dir: str | Path, what: str = "training run", wait_s: float = 0.0
) -> Iterator[Path]:
    """Hold ``out_dir/run.lock`` for the duration of the ``with`` block (see the module doc);
    ``what`` names the kind of run in the message a second one gets, which waits up to
    ``wait_s`` seconds for a live holder to finish before it gives up.

    Raises:
        RunLockedError: a live process (or one on another host) holds the lock.
    """
    out_dir = Path(out_dir)
    made = not out_dir.exists()
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / RUN_LOCK
    me, host = os.getpid(), socket.gethostname()
    created = False
    deadline = time.monotonic() + wait_s
    while True:
        try:
            fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            pid, their_host = _holder(path)
            if pid == me and their_host == host:
                break  # re-entrant: this process holds it already
            if pid is not None and their_host == host and not process_alive(pid):
                with contextlib.suppress(FileNotFoundError):
                    path.unlink()  # stale: its process is gone (killed)
                continue
            if pid is None and time.monotonic() < deadline + 1.0:
                time.sleep(0.05)  # its holder is writing its PID right now
                continue
            if time.monotonic() < deadline:
                time.sleep(0.2)
                continue
            who = f"PID {pid} on {their_host}" if pid is not None else "an unknown process"
            raise RunLockedError(
                errno.EEXIST,
                f"the folder is in use by another {what} ({who}); wait for it to end, "
                f"or delete the lock if that process is gone",
                str(path),
            ) from None
        else:
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                f.write(f"{me} {host}\n")
            created = True
            break
    try:
        yield path
    except OSError as exc:
        if made and exc.errno in _DISK_FULL and not any(out_dir.glob("*.pt")):
            # the disk filled before a checkpoint: nothing here --resume could use
            shutil.rmtree(out_dir, ignore_errors=True)
        raise
    finally:
        if created and _holder(path) == (me, host):
            with contextlib.suppress(FileNotFoundError):
                path.unlink()


def dataset_identity(dataset: object) -> dict[str, object] | None:
    """What ``train --resume`` compares with the run's checkpoint: the sequences by name (with
    their frame counts), the number of pairs, the crop, and a digest of the pair list (and the
    frame times), for a ``PairDataset`` (``sources``) or ``PreparedPairDataset``
    (``sequences``); ``None`` for a dataset of another kind."""
    items = getattr(dataset, "items", None)
    if items is None or not hasattr(dataset, "crop"):
        return None
    digest = hashlib.sha256(repr(items).encode())
    if hasattr(dataset, "sources"):
        for source in dataset.sources:
            digest.update(np.ascontiguousarray(source.frame_t_us, dtype=np.int64).tobytes())
        names = [s.name for s in dataset.sources]
        identity = {"kind": "sequences", "sequences": names,
                    "frames": [len(s.frame_t_us) for s in dataset.sources]}  # fmt: skip
    elif hasattr(dataset, "sequences"):
        names = [Path(s.folder).name for s in dataset.sequences]
        identity = {"kind": "prepared", "sequences": names}
    else:
        return None
    identity.update(pairs=len(items), crop=list(dataset.crop), digest=digest.hexdigest()[:16])
    return identity
