"""The files of a training run beside its checkpoint: the loss logs and plot, the random
number generators' state, and the check that a resumed run reads the data it began with."""

from __future__ import annotations

import json
import random
from dataclasses import fields
from pathlib import Path
from typing import Any

import numpy as np
import torch

from neurofeat.atomic import atomic_save_figure, atomic_write_text
from neurofeat.training.losses import LOSS_TERMS

__all__ = [
    "LOG_FIELDS",
    "StepLog",
    "check_resumable",
    "check_same_dataset",
    "rng_state",
    "set_rng_state",
    "write_logs",
]

LOG_FIELDS = ("epoch", "step", *LOSS_TERMS, "lr")


def _csv_row(row: dict[str, float]) -> str:
    return ",".join(
        str(int(row[k])) if k in ("epoch", "step") else repr(float(row.get(k, 0.0)))
        for k in LOG_FIELDS
    )


class StepLog:
    """The live log of a run: ``steps.csv``, one line per step, flushed as it goes (``tail -f``
    it), and with ``tensorboard`` the same scalars in ``OUT/tensorboard`` (TensorBoard's
    ``SummaryWriter``; ``pip install 'neurofeat[tensorboard]'``). ``log.csv`` stays the record
    written atomically at each epoch's end; on resume ``steps.csv`` is rewritten from the
    checkpoint's history, so steps of an interrupted epoch, which the resumed run redoes,
    appear once."""

    def __init__(self, out_dir: Path, history_steps: list[dict[str, float]], tensorboard: bool):
        self.path = Path(out_dir) / "steps.csv"
        self.file = open(self.path, "w", buffering=1, encoding="utf-8")  # noqa: SIM115
        self.file.write(",".join(LOG_FIELDS) + "\n")
        for row in history_steps:
            self.file.write(_csv_row(row) + "\n")
        self.file.flush()
        self.writer = None
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError as err:
                self.file.close()
                raise ImportError(
                    "--tensorboard needs the tensorboard package: pip install "
                    "'neurofeat[tensorboard]'"
                ) from err
            self.writer = SummaryWriter(log_dir=str(Path(out_dir) / "tensorboard"))

    def step(self, row: dict[str, float]) -> None:
        self.file.write(_csv_row(row) + "\n")
        self.file.flush()
        if self.writer is not None:
            for key in LOG_FIELDS[2:]:
                if key in row:
                    self.writer.add_scalar(f"step/{key}", float(row[key]), int(row["step"]))

    def epoch(self, summary: dict[str, float], step: int) -> None:
        if self.writer is not None:
            for key, value in summary.items():
                if key not in ("epoch", "steps", "seconds"):
                    self.writer.add_scalar(f"epoch/{key}", float(value), step)
            self.writer.flush()

    def close(self) -> None:
        self.file.close()
        if self.writer is not None:
            self.writer.close()


def write_logs(out_dir: Path, history: dict[str, list[dict[str, float]]], config: dict) -> None:
    """``log.csv``, ``log.json`` (with ``config``) and ``loss.png`` of a run, each atomically."""
    rows = history["steps"]
    lines = [",".join(LOG_FIELDS)]
    # r.get: rows of runs begun before the spikes column existed lack it (resumed runs).
    lines += [",".join(repr(float(r.get(k, 0.0))) if k not in ("epoch", "step")
                       else str(int(r[k])) for k in LOG_FIELDS) for r in rows]  # fmt: skip
    atomic_write_text(out_dir / "log.csv", "\n".join(lines) + "\n")
    doc = {"config": config, "steps": rows, "epochs": history["epochs"]}
    atomic_write_text(out_dir / "log.json", json.dumps(doc, indent=1) + "\n")
    if rows:
        plot_losses(out_dir / "loss.png", rows, history["epochs"])


def plot_losses(
    path: Path, rows: list[dict[str, float]], epochs: list[dict[str, float]] | None = None
) -> None:
    """The loss terms per step; with held-out pairs (``val_total`` in the epoch rows), their
    total loss after each epoch as points."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.0, 3.5), dpi=110)
    ax = fig.add_subplot()
    steps = [r["step"] for r in rows]
    for key, label in (("total", "total"), ("det", "L_det"), ("desc", "L_desc"), ("sem", "L_sem")):
        ax.plot(steps, [r[key] for r in rows], label=label, linewidth=1.0)
    val = [(e, e["val_total"]) for e in epochs or [] if "val_total" in e]
    if val:
        ends = {int(r["epoch"]): int(r["step"]) for r in rows}  # last step of each epoch
        ax.plot([ends.get(int(e["epoch"]), 0) for e, _ in val], [v for _, v in val], "ko",
                markersize=4, label="held-out total")  # fmt: skip
    ax.set_xlabel("step")
    ax.set_ylabel("loss")
    ax.set_yscale("log")
    ax.legend(fontsize="small")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    atomic_save_figure(fig, path)


def rng_state() -> dict[str, Any]:
    np_state = np.random.get_state()  # noqa: NPY002 (user code may draw from it)
    py_state = random.getstate()
    return {
        "torch": torch.get_rng_state(),
        "numpy": {
            "keys": torch.from_numpy(np.asarray(np_state[1], dtype=np.int64)),
            "pos": int(np_state[2]),
            "has_gauss": int(np_state[3]),
            "cached_gaussian": float(np_state[4]),
        },
        "python": {"version": int(py_state[0]), "state": [int(v) for v in py_state[1]]},
    }


def set_rng_state(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    np.random.set_state(  # noqa: NPY002
        ("MT19937", n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"],
         n["cached_gaussian"])
    )  # fmt: skip
    random.setstate((state["python"]["version"], tuple(state["python"]["state"]), None))


def check_same_dataset(extra: dict, now: dict | None, path: Path) -> None:
    """Refuse to resume on other data than the run began with (``now``: its
    :func:`dataset_identity`; checkpoints written before the dataset was recorded carry none and
    are not checked)."""
    stored = extra.get("dataset")
    if not isinstance(stored, dict) or now is None:
        return
    diff = [
        f"{k}: checkpoint {stored.get(k)!r}, now {now.get(k)!r}"
        for k in sorted(set(stored) | set(now))
        if stored.get(k) != now.get(k)
    ]
    if diff:
        raise ValueError(
            f"cannot resume from {path}: the dataset differs ({'; '.join(diff)}); resume on the "
            "same sequences and labels, or start a new run (--overwrite)"
        )


def check_resumable(extra: Any, cfg: Any, path: Path, compared: tuple[str, ...]) -> None:
    """ValueError unless the checkpoint at ``path`` (its ``extra``) was written by the trainer
    with the same ``compared`` settings as ``cfg`` (a dataclass, the ``TrainConfig``; a field
    added after the checkpoint was written had its default then)."""
    if not isinstance(extra, dict) or extra.get("trainer") != "neurofeat.train":
        raise ValueError(
            f"{path} was not written by neurofeat.training.trainer; cannot resume from it"
        )
    stored = extra.get("config", {})
    defaults = {f.name: f.default for f in fields(cfg)}
    diff = [
        f"{k}: checkpoint {stored.get(k, defaults[k])!r}, now {getattr(cfg, k)!r}"
        for k in compared
        if stored.get(k, defaults[k]) != getattr(cfg, k)
    ]
    if diff:
        raise ValueError(f"cannot resume from {path}: the settings differ ({'; '.join(diff)})")
