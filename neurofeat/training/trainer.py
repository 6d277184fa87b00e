"""Training of SuperEvent / E-S2Feat (ANN) and spiking fine-tuning (SNN), resumable bit for bit.

One step (paper Sec. III-D, SuperEvent's recipe): both views of a batch of labelled pairs go
through the network together, and the loss is

.. math::

    L = \\underbrace{L_{det}(A) + L_{det}(B)}_{\\text{cross-entropy, 65 classes}}
        + \\lambda_{desc}\\, L_{desc}(A, B) + L_{sem}(A) + L_{sem}(B),
    \\qquad \\lambda_{desc} = 10,

(:mod:`neurofeat.training.losses`), minimised with Adam (lr 1e-3). ``model="snn"`` converts the ANN
(``init_checkpoint``) with :func:`neurofeat.models.convert_to_snn`, calibrates it on the first
training views, and then fine-tunes it through the neurons' surrogate gradients; ``epochs=0``
stops after conversion + calibration (plain conversion).

Files in ``out_dir`` (rank 0 only, each written atomically):

* ``last.pt`` -- a :mod:`~neurofeat.models.checkpoint` file after every epoch; its ``extra`` holds
  the optimizer state, the torch / NumPy / Python RNG states, epoch, step, the config and the log
  history, so ``resume=True`` continues exactly where it stopped;
* ``log.csv`` / ``log.json`` -- one row per step (``epoch, step, total, det, desc, sem, lr``),
  and per-epoch means in the JSON;
* ``loss.png`` -- the loss curves (matplotlib, no pyplot state);
* ``steps.csv`` -- the live log: one line per step, flushed as it goes (``tail -f``), and with
  ``tensorboard=True`` the same scalars under ``tensorboard/``.

Determinism: the batch order comes from ``DistributedSampler(seed=seed)`` with ``set_epoch``; the
augmentation of item ``k`` in epoch ``e`` from ``default_rng([seed, e, k])``
(:mod:`~neurofeat.training.dataset`); the global RNGs are seeded once and saved in the checkpoint.
With the same thread count, training 2 epochs straight and 1 epoch + resume + 1 epoch give identical
weights (tested).
"""

from __future__ import annotations

import math
import random
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader, DistributedSampler, Subset

from neurofeat.models import (
    MODEL_NAMES,
)
from neurofeat.models.checkpoint import load_checkpoint, save_checkpoint
from neurofeat.models.gating import check_threshold
from neurofeat.training.dataset import PairDataset, collate_pairs
from neurofeat.training.distillation import load_teacher
from neurofeat.training.distributed import (
    DistributedContext,
    all_reduce_mean,
    broadcast_buffers,
    device_for,
    init_distributed,
    rank0_decides,
    unwrap_model,
    wrap_model,
)
from neurofeat.training.initial import build_training_model
from neurofeat.training.losses import LOSS_TERMS, LossConfig
from neurofeat.training.prepared import PreparedPairDataset
from neurofeat.training.recipe import CONFIG_FIELDS, LOSS_FIELDS, Recipe, resolve_config
from neurofeat.training.run_files import (
    StepLog,
    check_resumable,
    check_same_dataset,
    rng_state,
    set_rng_state,
    write_logs,
)
from neurofeat.training.runlock import check_run_folder, dataset_identity, run_lock
from neurofeat.training.step import (
    SPIKE_POSITIONS,
    SpikeCounts,
    compute_loss,
    reset_states,
    validation_loss,
)

__all__ = [
    "CHECKPOINT_NAME",
    "TrainConfig",
    "TrainResult",
    "build_training_model",
    "SpikeCounts",
    "compute_loss",
    "train",
]

CHECKPOINT_NAME = "last.pt"
#: What ``TrainConfig.calibration_method`` takes (``neurons.calibrate``'s methods).
CALIBRATION_METHODS = ("max", "percentile", "mse")
_TERMS = LOSS_TERMS
# Config fields that must agree between a run and its resumption (the recipe's fields are
# checked by resolve_config, which refuses a resumption with another objective).
_RESUME_FIELDS = ("model", "batch_size", "lr", "seed", "max_steps_per_epoch", "val_pairs")


@dataclass(frozen=True)
class TrainConfig:
    """Settings of :func:`train`.

    Attributes:
        out_dir: folder for the checkpoint, logs and plot (created if missing).
        model: ``"ann"`` (E-S2Feat), ``"superevent"`` or ``"snn"`` (spiking fine-tuning).
        init_checkpoint: weights to start from, as :func:`neurofeat.models.load_model` takes
            them: ``"shipped"``, ``"random"`` or a checkpoint (for ``"snn"``: an SNN, or the ANN
            to convert); None = ``"random"`` (seeded by ``seed``).
        epochs: total epochs (a resumed run continues up to this number). 0 is allowed for
            ``"snn"``: convert + calibrate + save, no fine-tuning.
        batch_size: pairs per step per process (each pair = 2 views).
        lr: Adam learning rate (paper: 1e-3).
        seed: seeds the weights, the batch order and the augmentation.
        resume: continue from ``out_dir/last.pt``.
        overwrite: start afresh in an ``out_dir`` that already holds a run (refused otherwise,
            :func:`neurofeat.training.runlock.check_run_folder`).
        max_steps_per_epoch: cut epochs short (small budgets); None = the whole dataset.
        time_budget_s: stop after the first epoch that ends past this many seconds of training
            (or earlier if the next epoch is predicted to end past it); None = no limit.
        num_workers: DataLoader worker processes.
        gated: train the activity-gated network (:mod:`neurofeat.models.gating`; recorded in
            the recipe, so the checkpoint loads gated); ``gate_threshold``: its cell threshold,
            the share of a cell's pixels that must be active (default 0.2).
        D, gamma: SNN conversion (MSF levels, spiking GELU/SiLU step).
        sites: SNN conversion sites, ``"paper"`` or ``"all"``
            (:func:`neurofeat.models.convert_to_snn`).
        spike_penalty: λ of the spike-count regulariser of ``"snn"`` fine-tuning (0 = off):
            the loss gains ``λ · (1/S) Σ_s mean|n_s|``, the mean absolute spike count of each of
            the S multi-level neurons, averaged over neurons, so that λ weighs the average
            neuron the same whatever D and the number of sites. Its gradient flows through the
            neurons' surrogate gradients (``n_s = output_s / step_s``, straight-through).
        spike_penalty_at: where the regulariser counts spikes: ``"all"``, ``"active"`` or
            ``"inactive"`` positions of the input's activity gate (per sample;
            :data:`neurofeat.training.step.SPIKE_POSITIONS`).
        event_free_weight: weight of the keypoint probability on event-free pixels
            (:func:`neurofeat.training.step.event_free_loss`; 0 = off).
        calibration_samples: views used to calibrate the SNN's bounds.
        calibration_method: ``"max"``, ``"percentile"`` or ``"mse"`` (``neurons.calibrate``;
            ``"mse"`` picks each MSF bound that brings its output closest to the ANN's).
        teacher: ``"snn"`` only: the ANN to distil from (``"shipped"`` or an ANN checkpoint of
            the student's architecture), frozen, or None (labels only); see
            :mod:`neurofeat.training.distillation`.
        label_weight, distill_weight: with a teacher, the loss is ``label_weight * labels +
            distill_weight * L_KD`` (both >= 0, not both 0).
        lambda_desc: weight of the descriptor loss (paper: 10).
        desc_similarity: ``"cosine"`` (SuperPoint) or ``"superevent"`` (SuperEvent's code), see
            :class:`neurofeat.training.losses.LossConfig`.
        lambda_d, positive_margin, negative_margin, semantic_weight, desc_normalization: the
            other settings of :class:`~neurofeat.training.losses.LossConfig`.

    **The recipe.** The fields from ``D`` to ``desc_normalization`` (but ``calibration_samples``)
    define the objective. Left None they are resolved by :func:`resolve_config` (which
    :func:`train` calls): from what ``init_checkpoint`` (or, resuming, ``out_dir/last.pt``)
    records, else from :data:`neurofeat.training.recipe.DEFAULTS` (D 32, gamma 0.1, sites
    ``paper``, bounds ``max``, no spike penalty, no teacher, weights 1, lambda_desc 10,
    ``cosine``, SuperEvent's margins). A value set here is honoured, and a note says where
    it differs from the checkpoint's (resuming, it is refused).
        progress: show a tqdm progress bar (rank 0).
        tensorboard: also log every step and epoch to ``out_dir/tensorboard`` (rank 0;
            ``steps.csv`` has every step either way).
        val_pairs: hold the last ``val_pairs`` pairs of the dataset out of training and log
            their mean loss (eval mode, no gradient) after every epoch as ``val_total``,
            ``val_det``, ... in the epoch rows, ``loss.png`` and TensorBoard (0: none).
        device: ``"cpu"``, ``"cuda"``, ``"cuda:N"`` or ``"auto"`` (CUDA if available; with
            DDP each rank takes ``cuda:LOCAL_RANK``).
    """

    out_dir: str
    model: str = "ann"
    init_checkpoint: str | None = None
    epochs: int = 10
    batch_size: int = 4
    lr: float = 1e-3
    seed: int = 0
    resume: bool = False
    overwrite: bool = False
    max_steps_per_epoch: int | None = None
    time_budget_s: float | None = None
    num_workers: int = 0
    gated: bool | None = None
    gate_threshold: float | None = None
    D: int | None = None
    gamma: float | None = None
    sites: str | None = None
    spike_penalty: float | None = None
    spike_penalty_at: str | None = None
    event_free_weight: float | None = None
    calibration_samples: int = 4
    calibration_method: str | None = None
    teacher: str | None = None
    label_weight: float | None = None
    distill_weight: float | None = None
    lambda_desc: float | None = None
    desc_similarity: str | None = None
    lambda_d: float | None = None
    positive_margin: float | None = None
    negative_margin: float | None = None
    semantic_weight: float | None = None
    desc_normalization: str | None = None
    progress: bool = True
    device: str = "cpu"
    tensorboard: bool = False
    val_pairs: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "out_dir", str(self.out_dir))
        if self.init_checkpoint is not None:
            object.__setattr__(self, "init_checkpoint", str(self.init_checkpoint))
        if self.model not in MODEL_NAMES:
            raise ValueError(
                f"TrainConfig.model must be one of {', '.join(MODEL_NAMES)}, got {self.model!r}"
            )
        for name, low in (
            ("epochs", 0), ("batch_size", 1), ("num_workers", 0), ("D", 1), ("val_pairs", 0)
        ):  # fmt: skip
            value = getattr(self, name)
            if value is None and name == "D":
                continue
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"TrainConfig.{name} must be an int >= {low}, got {value!r}")
        if self.epochs == 0 and self.model != "snn":
            raise ValueError("TrainConfig.epochs=0 only makes sense for model='snn' (convert only)")
        if self.calibration_samples < 1:
            raise ValueError(
                f"TrainConfig.calibration_samples must be >= 1, got {self.calibration_samples!r}"
            )
        if self.max_steps_per_epoch is not None and self.max_steps_per_epoch < 1:
            raise ValueError(
                "TrainConfig.max_steps_per_epoch must be >= 1 or None, got "
                f"{self.max_steps_per_epoch!r}"
            )
        for name in ("lr", "gamma"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value > 0):
                raise ValueError(f"TrainConfig.{name} must be > 0, got {value!r}")
        try:  # refuses an unknown similarity, a bad weight or margins, by name
            LossConfig(**{k: v for k, v in self.loss_settings().items() if v is not None})
        except ValueError as exc:
            raise ValueError(str(exc).replace("LossConfig.", "TrainConfig.")) from None
        if self.sites not in (None, "paper", "all"):
            raise ValueError(f"TrainConfig.sites must be 'paper' or 'all', got {self.sites!r}")
        for name in ("spike_penalty", "event_free_weight"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value >= 0):
                raise ValueError(f"TrainConfig.{name} must be a finite number >= 0, got {value!r}")
            if (value or 0) > 0 and self.model != "snn":
                raise ValueError(
                    f"TrainConfig.{name} applies to SNN fine-tuning (model='snn'), not to "
                    f"{self.model!r}"
                )
        if self.gate_threshold is not None:
            check_threshold(self.gate_threshold, "TrainConfig.gate_threshold")
        if self.spike_penalty_at not in (None, "all") and self.model != "snn":
            raise ValueError(
                "TrainConfig.spike_penalty_at applies to SNN fine-tuning (model='snn'), not to "
                f"{self.model!r}"
            )
        if self.spike_penalty_at not in (None, *SPIKE_POSITIONS):
            raise ValueError(
                f"TrainConfig.spike_penalty_at must be one of {', '.join(SPIKE_POSITIONS)}, "
                f"got {self.spike_penalty_at!r}"
            )
        if self.time_budget_s is not None and not self.time_budget_s > 0:
            raise ValueError(f"TrainConfig.time_budget_s must be > 0, got {self.time_budget_s!r}")
        if self.calibration_method not in (None, *CALIBRATION_METHODS):
            raise ValueError(
                f"TrainConfig.calibration_method must be one of {', '.join(CALIBRATION_METHODS)},"
                f" got {self.calibration_method!r}"
            )
        if self.teacher is not None:
            object.__setattr__(self, "teacher", str(self.teacher))
            if self.model != "snn":
                raise ValueError(
                    f"TrainConfig.teacher distils an SNN from its ANN; model={self.model!r} "
                    "is not an SNN (use model='snn')"
                )
        for name in ("label_weight", "distill_weight"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value >= 0):
                raise ValueError(f"TrainConfig.{name} must be a finite number >= 0, got {value!r}")
        if self.teacher is None and (
            self.label_weight not in (None, 1.0) or self.distill_weight not in (None, 1.0)
        ):
            raise ValueError(
                "TrainConfig.label_weight / distill_weight weigh labels against a teacher; "
                f"without a teacher they must stay 1 (got label_weight={self.label_weight!r}, "
                f"distill_weight={self.distill_weight!r})"
            )
        if self.teacher is not None and self.label_weight == 0 and self.distill_weight == 0:
            raise ValueError("TrainConfig.label_weight and distill_weight are both 0: no loss")
        if not (self.device in ("cpu", "cuda", "auto") or self.device.startswith("cuda:")):
            raise ValueError(
                f"TrainConfig.device must be 'cpu', 'cuda', 'cuda:N' or 'auto', got {self.device!r}"
            )

    @property
    def checkpoint_path(self) -> Path:
        return Path(self.out_dir) / CHECKPOINT_NAME

    def loss_settings(self) -> dict[str, Any]:
        """The :class:`~neurofeat.training.losses.LossConfig` fields this config sets."""
        return {name: getattr(self, name) for name in LOSS_FIELDS}

    def loss_config(self) -> LossConfig:
        """The loss of a resolved config (every loss field set)."""
        return LossConfig(**self.loss_settings())

    def recipe(self, crop: tuple[int, int] | None = None, random_crop: bool | None = None):
        """This config's recipe fields as a :class:`~neurofeat.training.recipe.Recipe` (None
        where unset), with the dataset's ``crop`` / ``random_crop``."""
        values = {name: getattr(self, name) for name in CONFIG_FIELDS}
        return Recipe(**values, crop=crop, random_crop=random_crop)

    @property
    def resolved(self) -> bool:
        """Whether every recipe field this run uses is set (see :func:`resolve_config`)."""
        needed = CONFIG_FIELDS if self.model == "snn" else (*LOSS_FIELDS, "gated", "gate_threshold")
        return all(getattr(self, n) is not None for n in needed if n != "teacher")


@dataclass
class TrainResult:
    """What :func:`train` returns.

    Attributes:
        model: the trained network (unwrapped from DDP), in eval mode.
        checkpoint: path of the last checkpoint (None on ranks other than 0).
        epochs_done: epochs completed in total (including resumed ones).
        history: ``{"steps": [...], "epochs": [...]}`` log rows.
        stopped_by_budget: True when ``time_budget_s`` ended training early.
        init_weights: where the starting weights came from, in words (:func:`load_model`).
    """

    model: nn.Module
    checkpoint: Path | None
    epochs_done: int
    history: dict[str, list[dict[str, float]]] = field(default_factory=dict)
    stopped_by_budget: bool = False
    init_weights: str = ""


# --------------------------------------------------------------------------- model


def _save(
    model: nn.Module,
    cfg: TrainConfig,
    optimizer,
    epoch: int,
    step: int,
    history,
    identity,
    recipe: Recipe,
) -> Path:
    extra = {
        "dataset": identity,  # dataset_identity of the run's dataset
        "trainer": "neurofeat.train",
        "epoch": int(epoch),
        "global_step": int(step),
        "optimizer": optimizer.state_dict() if optimizer is not None else None,
        "rng": rng_state(),
        "config": asdict(cfg),
        "history": history,
    }
    name = getattr(model, "model_name", cfg.model)
    return save_checkpoint(
        cfg.checkpoint_path, model, model_name=name, extra=extra, recipe=recipe.to_dict()
    )


# --------------------------------------------------------------------------- loop


def _loss_settings(config: TrainConfig, teacher: Any) -> dict[str, Any]:
    """:func:`compute_loss`'s settings of a resolved ``config`` (training and validation)."""
    distil = teacher is not None
    return {
        "spike_penalty": config.spike_penalty or 0.0, "teacher": teacher,
        "label_weight": config.label_weight if distil else 1.0,
        "distill_weight": config.distill_weight if distil else 1.0,
        "spike_penalty_at": config.spike_penalty_at or "all",
        "event_free_weight": config.event_free_weight or 0.0,
    }  # fmt: skip


def train(
    config: TrainConfig,
    dataset: PairDataset | PreparedPairDataset,
    ctx: DistributedContext | None = None,
) -> TrainResult:
    """Train (or fine-tune) a network on ``dataset``; see the module docstring.

    Args:
        config: the settings.
        dataset: labelled pairs (:class:`neurofeat.training.dataset.PairDataset`, or
            :class:`neurofeat.training.prepared.PreparedPairDataset` on SuperEvent's data).
        ctx: distributed context; default :func:`neurofeat.training.distributed.init_distributed`
            (reads ``RANK`` / ``WORLD_SIZE`` / ``LOCAL_RANK``; single process without them).

    Raises:
        FileNotFoundError: ``resume`` without ``out_dir/last.pt``, or a missing
            ``init_checkpoint``.
        FileExistsError: ``out_dir`` holds a run and neither ``resume`` nor ``overwrite``.
        RunLockedError: another live training run holds ``out_dir``.
        ValueError: a checkpoint written with other settings, an empty dataset.
    """
    if not isinstance(config, TrainConfig):
        raise TypeError(f"config must be a TrainConfig, got {type(config).__name__}")
    if len(dataset) == 0:
        raise ValueError("dataset is empty: no labelled pairs to train on")
    ctx = init_distributed() if ctx is None else ctx
    crop = getattr(dataset, "crop", None)
    dataset_config = getattr(dataset, "config", None)
    random_crop = getattr(dataset_config, "random_crop", None)
    config, resolved = resolve_config(config, None if crop is None else tuple(crop), random_crop)
    if ctx.is_main:
        for note in resolved.notes:
            print(note, file=sys.stderr)
    if not ctx.is_main:
        return _train(config, dataset, ctx, resolved.recipe)
    check_run_folder(config.checkpoint_path, resume=config.resume, overwrite=config.overwrite)
    with run_lock(config.out_dir):
        return _train(config, dataset, ctx, resolved.recipe)


def _train(config: TrainConfig, dataset: Any, ctx: Any, recipe: Recipe) -> TrainResult:
    out_dir = Path(config.out_dir)
    device = device_for(config.device, ctx)
    torch.manual_seed(config.seed)
    np.random.seed(config.seed % 2**32)  # noqa: NPY002 (legacy global RNG, saved too)
    random.seed(config.seed)

    history: dict[str, list[dict[str, float]]] = {"steps": [], "epochs": []}
    identity = dataset_identity(dataset)  # recorded in every checkpoint, checked on resume
    start_epoch, global_step = 0, 0
    if config.resume:
        path = config.checkpoint_path
        if not path.is_file():
            raise FileNotFoundError(f"cannot resume: no checkpoint at {path}")
        built = build_training_model(config, dataset, for_resume=True)
        model = built.model
        loaded = load_checkpoint(path, model)
        check_resumable(loaded.extra, config, path, _RESUME_FIELDS)
        check_same_dataset(loaded.extra, identity, path)
        extra = loaded.extra
        start_epoch, global_step = int(extra["epoch"]) + 1, int(extra["global_step"])
        history = {"steps": list(extra["history"]["steps"]),
                   "epochs": list(extra["history"]["epochs"])}  # fmt: skip
    else:
        built = build_training_model(config, dataset)
        model = built.model
        extra = None
    model.to(device)
    if config.epochs == 0:
        path = _save(model, config, None, -1, 0, history, identity, recipe) if ctx.is_main else None
        model.eval()
        return TrainResult(model, path, 0, history, init_weights=built.weights)

    teacher = load_teacher(config.teacher, model, seed=config.seed)
    if teacher is not None:
        teacher.to(device)
    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr)
    if extra is not None:
        if extra.get("optimizer") is None:
            raise ValueError(f"{config.checkpoint_path} holds no optimizer state to resume from")
        optimizer.load_state_dict(extra["optimizer"])
        set_rng_state(extra["rng"])
    net = wrap_model(model, ctx)
    if config.val_pairs >= len(dataset):
        raise ValueError(
            f"TrainConfig.val_pairs={config.val_pairs} leaves no pair to train on (the dataset "
            f"has {len(dataset)})"
        )
    cut = len(dataset) - config.val_pairs
    train_set = Subset(dataset, range(cut)) if config.val_pairs else dataset
    val_set = Subset(dataset, range(cut, len(dataset))) if config.val_pairs else None
    sampler = DistributedSampler(
        train_set, num_replicas=ctx.world_size, rank=ctx.rank, shuffle=True, seed=config.seed
    )
    loader = DataLoader(
        train_set,
        batch_size=config.batch_size,
        sampler=sampler,
        num_workers=config.num_workers,
        collate_fn=collate_pairs,
    )
    loss_cfg = config.loss_config()
    t_start = time.monotonic()
    stopped = False
    epoch = start_epoch - 1
    live = StepLog(out_dir, history["steps"], config.tensorboard) if ctx.is_main else None
    try:
        epoch, stopped = _epochs(
            config, net, loader, sampler, dataset, optimizer, teacher, loss_cfg, ctx, history,
            identity, recipe, live, start_epoch, global_step, t_start, val_set,
        )  # fmt: skip
    finally:
        if live is not None:
            live.close()
    model = unwrap_model(net)
    model.eval()
    return TrainResult(
        model,
        config.checkpoint_path if ctx.is_main else None,
        epoch + 1,
        history,
        stopped,
        built.weights,
    )


def _epochs(
    config: TrainConfig, net: Any, loader: Any, sampler: Any, dataset: Any, optimizer: Any,
    teacher: Any, loss_cfg: LossConfig, ctx: Any, history: dict, identity: Any, recipe: Recipe,
    live: StepLog | None, start_epoch: int, global_step: int, t_start: float,
    val_set: Any = None,
) -> tuple[int, bool]:  # fmt: skip
    """The epochs of :func:`_train`; returns the last epoch run and whether the time budget
    stopped them."""
    from tqdm.auto import tqdm

    out_dir = Path(config.out_dir)
    stopped = False
    epoch = start_epoch - 1
    for epoch in range(start_epoch, config.epochs):
        t_epoch = time.monotonic()
        sampler.set_epoch(epoch)
        dataset.set_epoch(epoch)
        net.train()
        steps = (
            len(loader)
            if config.max_steps_per_epoch is None
            else min(len(loader), config.max_steps_per_epoch)
        )
        bar = tqdm(total=steps, desc=f"epoch {epoch + 1}/{config.epochs}",
                   disable=not (config.progress and ctx.is_main), leave=False)  # fmt: skip
        rows = []
        for i, batch in enumerate(loader):
            if i >= steps:
                break
            losses = compute_loss(net, batch, loss_cfg, **_loss_settings(config, teacher))
            if not torch.isfinite(losses.total):
                raise FloatingPointError(
                    f"loss became {float(losses.total)} at epoch {epoch}, step {global_step}; "
                    "lower the learning rate"
                )
            optimizer.zero_grad(set_to_none=True)
            losses.total.backward()
            optimizer.step()
            reset_states(net)
            global_step += 1
            values = torch.stack([getattr(losses, k) for k in _TERMS]).detach()
            values = all_reduce_mean(values.cpu(), ctx)
            row = {"epoch": epoch, "step": global_step, "lr": optimizer.param_groups[0]["lr"]}
            row.update(zip(_TERMS, map(float, values), strict=True))
            rows.append(row)
            if live is not None:
                live.step(row)
            bar.set_postfix(loss=f"{row['total']:.3f}")
            bar.update(1)
        bar.close()
        broadcast_buffers(net, ctx)
        history["steps"].extend(rows)
        summary = {"epoch": epoch, "steps": len(rows), "seconds": time.monotonic() - t_epoch}
        summary.update({k: float(np.mean([r[k] for r in rows])) for k in _TERMS})
        if val_set is not None:
            summary.update(validation_loss(
                net, val_set, config.batch_size, loss_cfg, _TERMS, **_loss_settings(config, teacher)
            ))  # fmt: skip
        history["epochs"].append(summary)
        if ctx.is_main:
            _save(
                unwrap_model(net), config, optimizer, epoch, global_step, history, identity,
                recipe,
            )  # fmt: skip
            write_logs(out_dir, history, asdict(config))
            if live is not None:
                live.epoch(summary, global_step)
        if config.time_budget_s is not None:
            elapsed = time.monotonic() - t_start
            epoch_s = time.monotonic() - t_epoch
            over = elapsed + epoch_s > config.time_budget_s and epoch + 1 < config.epochs
            if rank0_decides(over, ctx):
                stopped = True
                break
    return epoch, stopped
