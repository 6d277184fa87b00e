"""Training of SuperEvent / E-S2Feat (ANN) and spiking fine-tuning (SNN), resumable bit for bit.

One step (paper Sec. III-D, SuperEvent's recipe): both views of a batch of labelled pairs go
through the network together, and the loss is

.. math::

    L = \\underbrace{L_{det}(A) + L_{det}(B)}_{\\text{cross-entropy, 65 classes}}
        + \\lambda_{desc}\\, L_{desc}(A, B) + L_{sem}(A) + L_{sem}(B),
    \\qquad \\lambda_{desc} = 10,

(:mod:`neurofeat.losses`), minimised with Adam (lr 1e-3). ``model="snn"`` converts the ANN
(``init_checkpoint``) with :func:`neurofeat.models.convert_to_snn`, calibrates it on the first
training views, and then fine-tunes it through the neurons' surrogate gradients; ``epochs=0``
stops after conversion + calibration (plain conversion).

Files in ``out_dir`` (rank 0 only, each written atomically):

* ``last.pt`` -- a :mod:`neurofeat.checkpoint` file after every epoch; its ``extra`` holds the
  optimizer state, the torch / NumPy / Python RNG states, epoch, step, the config and the log
  history, so ``resume=True`` continues exactly where it stopped;
* ``log.csv`` / ``log.json`` -- one row per step (``epoch, step, total, det, desc, sem, lr``),
  and per-epoch means in the JSON;
* ``loss.png`` -- the loss curves (matplotlib, no pyplot state).

Determinism: the batch order comes from ``DistributedSampler(seed=seed)`` with ``set_epoch``; the
augmentation of item ``k`` in epoch ``e`` from ``default_rng([seed, e, k])``
(:mod:`neurofeat.dataset`); the global RNGs are seeded once and saved in the checkpoint. With the
same thread count, training 2 epochs straight and 1 epoch + resume + 1 epoch give identical
weights (tested).
"""

from __future__ import annotations

import json
import math
import random
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader, DistributedSampler

from neurofeat.atomic import atomic_save_figure, atomic_write_text
from neurofeat.checkpoint import load_checkpoint, save_checkpoint
from neurofeat.dataset import PairDataset, collate_pairs
from neurofeat.distributed import (
    DistributedContext,
    all_reduce_mean,
    broadcast_buffers,
    init_distributed,
    unwrap_model,
    wrap_model,
)
from neurofeat.losses import (
    LossComponents,
    LossConfig,
    descriptor_loss,
    detector_loss,
    semantic_loss,
    total_loss,
)
from neurofeat.models import MODEL_NAMES, build_model, convert_to_snn

__all__ = [
    "CHECKPOINT_NAME",
    "TrainConfig",
    "TrainResult",
    "build_training_model",
    "compute_loss",
    "train",
]

CHECKPOINT_NAME = "last.pt"
_LOG_FIELDS = ("epoch", "step", "total", "det", "desc", "sem", "lr")
# Config fields that must agree between a run and its resumption.
_RESUME_FIELDS = ("model", "batch_size", "lr", "seed", "max_steps_per_epoch", "lambda_desc")


@dataclass(frozen=True)
class TrainConfig:
    """Settings of :func:`train`.

    Attributes:
        out_dir: folder for the checkpoint, logs and plot (created if missing).
        model: ``"ann"`` (E-S2Feat), ``"superevent"`` or ``"snn"`` (spiking fine-tuning).
        init_checkpoint: weights to start from (for ``"snn"``: the trained ANN, or an SNN
            checkpoint); None = seeded random weights.
        epochs: total epochs (a resumed run continues up to this number). 0 is allowed for
            ``"snn"``: convert + calibrate + save, no fine-tuning.
        batch_size: pairs per step per process (each pair = 2 views).
        lr: Adam learning rate (paper: 1e-3).
        seed: seeds the weights, the batch order and the augmentation.
        resume: continue from ``out_dir/last.pt``.
        max_steps_per_epoch: cut epochs short (small budgets); None = the whole dataset.
        time_budget_s: stop after the first epoch that ends past this many seconds of training
            (or earlier if the next epoch is predicted to end past it); None = no limit.
        num_workers: DataLoader worker processes.
        D, gamma: SNN conversion (MSF levels, spiking GELU/SiLU step).
        calibration_samples: views used to calibrate the SNN's bounds.
        calibration_method: ``"max"`` or ``"percentile"`` (``neurons.calibrate``).
        lambda_desc: weight of the descriptor loss (paper: 10).
        progress: show a tqdm progress bar (rank 0).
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
    max_steps_per_epoch: int | None = None
    time_budget_s: float | None = None
    num_workers: int = 0
    D: int = 32
    gamma: float = 0.1
    calibration_samples: int = 4
    calibration_method: str = "max"
    lambda_desc: float = 10.0
    progress: bool = True
    device: str = "cpu"

    def __post_init__(self) -> None:
        object.__setattr__(self, "out_dir", str(self.out_dir))
        if self.init_checkpoint is not None:
            object.__setattr__(self, "init_checkpoint", str(self.init_checkpoint))
        if self.model not in MODEL_NAMES:
            raise ValueError(
                f"TrainConfig.model must be one of {', '.join(MODEL_NAMES)}, got {self.model!r}"
            )
        for name, low in (("epochs", 0), ("batch_size", 1), ("num_workers", 0), ("D", 1)):
            value = getattr(self, name)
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
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ValueError(f"TrainConfig.{name} must be > 0, got {getattr(self, name)!r}")
        if not (math.isfinite(self.lambda_desc) and self.lambda_desc >= 0):
            raise ValueError(f"TrainConfig.lambda_desc must be >= 0, got {self.lambda_desc!r}")
        if self.time_budget_s is not None and not self.time_budget_s > 0:
            raise ValueError(f"TrainConfig.time_budget_s must be > 0, got {self.time_budget_s!r}")
        if self.calibration_method not in ("max", "percentile"):
            raise ValueError(
                "TrainConfig.calibration_method must be 'max' or 'percentile', got "
                f"{self.calibration_method!r}"
            )
        if not (self.device in ("cpu", "cuda", "auto") or self.device.startswith("cuda:")):
            raise ValueError(
                f"TrainConfig.device must be 'cpu', 'cuda', 'cuda:N' or 'auto', got {self.device!r}"
            )

    @property
    def checkpoint_path(self) -> Path:
        return Path(self.out_dir) / CHECKPOINT_NAME


@dataclass
class TrainResult:
    """What :func:`train` returns.

    Attributes:
        model: the trained network (unwrapped from DDP), in eval mode.
        checkpoint: path of the last checkpoint (None on ranks other than 0).
        epochs_done: epochs completed in total (including resumed ones).
        history: ``{"steps": [...], "epochs": [...]}`` log rows.
        stopped_by_budget: True when ``time_budget_s`` ended training early.
    """

    model: nn.Module
    checkpoint: Path | None
    epochs_done: int
    history: dict[str, list[dict[str, float]]] = field(default_factory=dict)
    stopped_by_budget: bool = False


# --------------------------------------------------------------------------- model


def _is_spiking(model: nn.Module) -> bool:
    return getattr(unwrap_model(model), "model_name", None) == "snn"


def _reset_states(model: nn.Module) -> None:
    """Clear the neurons' membrane state: every forward is an independent T = 1 step."""
    if _is_spiking(model):
        from spikingjelly.activation_based import functional as sj_functional

        sj_functional.reset_net(unwrap_model(model))


def build_training_model(
    config: TrainConfig, dataset: PairDataset | None = None, *, for_resume: bool = False
) -> nn.Module:
    """The network to train, from seeded random weights or ``config.init_checkpoint``.

    For ``"snn"``: the ANN (random or from ``init_checkpoint``) is converted and calibrated on
    ``config.calibration_samples`` views of ``dataset``; an SNN ``init_checkpoint`` is loaded
    as is. ``for_resume`` builds an uncalibrated SNN whose bounds the checkpoint will set.
    """
    init = config.init_checkpoint
    if init is not None and not Path(init).is_file():
        raise FileNotFoundError(f"init_checkpoint not found: {init}")
    if config.model != "snn":
        model = build_model(config.model, seed=config.seed)
        if init is not None and not for_resume:
            load_checkpoint(init, model)
        return model
    ann = build_model("ann", seed=config.seed)
    if for_resume:
        return convert_to_snn(ann, None, D=config.D, gamma=config.gamma)
    if init is not None:
        stored = torch.load(init, map_location="cpu", weights_only=True).get("model_name")
        if stored == "snn":
            return load_checkpoint(init).model
        load_checkpoint(init, ann)
    if dataset is None:
        raise ValueError("converting to an SNN needs a dataset to calibrate on")
    batches = dataset.calibration_batches(config.calibration_samples)
    return convert_to_snn(
        ann, batches, D=config.D, gamma=config.gamma, method=config.calibration_method
    )


# --------------------------------------------------------------------------- loss


def compute_loss(
    model: nn.Module, batch: dict[str, Any], config: LossConfig | None = None
) -> LossComponents:
    """Forward both views of a :func:`neurofeat.dataset.collate_pairs` batch and return the loss.

    ``det`` and ``sem`` are summed over the two views; ``desc`` uses the batch's
    ``correspondence`` / ``pair_valid``; the semantic term is skipped for models without a
    semantic head (SuperEvent) and masked by ``semantic_valid_*``.
    """
    cfg = config or LossConfig()
    device = next(unwrap_model(model).parameters()).device
    b = batch["mcts_a"].shape[0]
    x = torch.cat([batch["mcts_a"], batch["mcts_b"]]).to(device)
    _reset_states(model)
    out = model(x)
    det = 0
    for view, sl in (("a", slice(0, b)), ("b", slice(b, 2 * b))):
        det = det + detector_loss(
            out.logits[sl],
            batch[f"keypoints_{view}"].to(device),
            batch[f"valid_{view}"].to(device),
            cfg.cell_size,
            cfg.tie_break,
        )
    desc = descriptor_loss(
        out.desc_raw[:b],
        out.desc_raw[b:],
        batch["correspondence"].to(device),
        batch["pair_valid"].to(device),
        cfg.lambda_d,
        cfg.positive_margin,
        cfg.negative_margin,
        cfg.desc_normalization,
    )
    sem = None
    if out.semantic_logits is not None:
        sem = 0
        for view, sl in (("a", slice(0, b)), ("b", slice(b, 2 * b))):
            sem = sem + semantic_loss(
                out.semantic_logits[sl],
                batch[f"semantic_{view}"].to(device),
                batch[f"semantic_valid_{view}"].to(device),
            )
    return total_loss(det, desc, sem, cfg.lambda_desc, cfg.semantic_weight)


# --------------------------------------------------------------------------- files


def _write_logs(
    out_dir: Path, history: dict[str, list[dict[str, float]]], cfg: TrainConfig
) -> None:
    rows = history["steps"]
    lines = [",".join(_LOG_FIELDS)]
    lines += [",".join(repr(float(r[k])) if k not in ("epoch", "step") else str(int(r[k]))
                       for k in _LOG_FIELDS) for r in rows]  # fmt: skip
    atomic_write_text(out_dir / "log.csv", "\n".join(lines) + "\n")
    doc = {"config": asdict(cfg), "steps": rows, "epochs": history["epochs"]}
    atomic_write_text(out_dir / "log.json", json.dumps(doc, indent=1) + "\n")
    if rows:
        _plot_losses(out_dir / "loss.png", rows)


def _plot_losses(path: Path, rows: list[dict[str, float]]) -> None:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.0, 3.5), dpi=110)
    ax = fig.add_subplot()
    steps = [r["step"] for r in rows]
    for key, label in (("total", "total"), ("det", "L_det"), ("desc", "L_desc"), ("sem", "L_sem")):
        ax.plot(steps, [r[key] for r in rows], label=label, linewidth=1.0)
    ax.set_xlabel("step")
    ax.set_ylabel("loss")
    ax.set_yscale("log")
    ax.legend(fontsize="small")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    atomic_save_figure(fig, path)


def _rng_state() -> dict[str, Any]:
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


def _set_rng_state(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    np.random.set_state(  # noqa: NPY002
        ("MT19937", n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"],
         n["cached_gaussian"])
    )  # fmt: skip
    random.setstate((state["python"]["version"], tuple(state["python"]["state"]), None))


def _save(model: nn.Module, cfg: TrainConfig, optimizer, epoch: int, step: int, history) -> Path:
    extra = {
        "trainer": "neurofeat.train",
        "epoch": int(epoch),
        "global_step": int(step),
        "optimizer": optimizer.state_dict() if optimizer is not None else None,
        "rng": _rng_state(),
        "config": asdict(cfg),
        "history": history,
    }
    name = getattr(model, "model_name", cfg.model)
    return save_checkpoint(cfg.checkpoint_path, model, model_name=name, extra=extra)


def _check_resumable(extra: Any, cfg: TrainConfig, path: Path) -> None:
    if not isinstance(extra, dict) or extra.get("trainer") != "neurofeat.train":
        raise ValueError(f"{path} was not written by neurofeat.train; cannot resume from it")
    stored = extra.get("config", {})
    diff = [
        f"{k}: checkpoint {stored.get(k)!r}, now {getattr(cfg, k)!r}"
        for k in _RESUME_FIELDS
        if stored.get(k) != getattr(cfg, k)
    ]
    if diff:
        raise ValueError(f"cannot resume from {path}: the settings differ ({'; '.join(diff)})")


# --------------------------------------------------------------------------- loop


def _device(cfg: TrainConfig, ctx: DistributedContext) -> torch.device:
    if cfg.device == "auto":
        return torch.device(f"cuda:{ctx.local_rank}" if torch.cuda.is_available() else "cpu")
    if cfg.device == "cuda" and ctx.distributed:
        return torch.device(f"cuda:{ctx.local_rank}")
    if cfg.device.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"TrainConfig.device={cfg.device!r} but CUDA is not available")
    return torch.device(cfg.device)


def _agree(flag: bool, ctx: DistributedContext) -> bool:
    """Rank 0's decision, on every rank (time budgets must not diverge across ranks)."""
    if not ctx.distributed:
        return flag
    import torch.distributed as dist

    t = torch.tensor([1 if flag else 0])
    dist.broadcast(t, src=0)
    return bool(t.item())


def train(
    config: TrainConfig, dataset: PairDataset, ctx: DistributedContext | None = None
) -> TrainResult:
    """Train (or fine-tune) a network on ``dataset``; see the module docstring.

    Args:
        config: the settings.
        dataset: labelled pairs (:class:`neurofeat.dataset.PairDataset`).
        ctx: distributed context; default :func:`neurofeat.distributed.init_distributed`
            (reads ``RANK`` / ``WORLD_SIZE`` / ``LOCAL_RANK``; single process without them).

    Raises:
        FileNotFoundError: ``resume`` without ``out_dir/last.pt``, or a missing
            ``init_checkpoint``.
        ValueError: a checkpoint written with other settings, an empty dataset.
    """
    if not isinstance(config, TrainConfig):
        raise TypeError(f"config must be a TrainConfig, got {type(config).__name__}")
    if len(dataset) == 0:
        raise ValueError("dataset is empty: no labelled pairs to train on")
    ctx = init_distributed() if ctx is None else ctx
    out_dir = Path(config.out_dir)
    if ctx.is_main:
        out_dir.mkdir(parents=True, exist_ok=True)
    device = _device(config, ctx)
    torch.manual_seed(config.seed)
    np.random.seed(config.seed % 2**32)  # noqa: NPY002 (legacy global RNG, saved too)
    random.seed(config.seed)

    history: dict[str, list[dict[str, float]]] = {"steps": [], "epochs": []}
    start_epoch, global_step = 0, 0
    if config.resume:
        path = config.checkpoint_path
        if not path.is_file():
            raise FileNotFoundError(f"cannot resume: no checkpoint at {path}")
        model = build_training_model(config, dataset, for_resume=True)
        loaded = load_checkpoint(path, model)
        _check_resumable(loaded.extra, config, path)
        extra = loaded.extra
        start_epoch, global_step = int(extra["epoch"]) + 1, int(extra["global_step"])
        history = {"steps": list(extra["history"]["steps"]),
                   "epochs": list(extra["history"]["epochs"])}  # fmt: skip
    else:
        model = build_training_model(config, dataset)
        extra = None
    model.to(device)
    if config.epochs == 0:
        path = _save(model, config, None, -1, 0, history) if ctx.is_main else None
        model.eval()
        return TrainResult(model, path, 0, history)

    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr)
    if extra is not None:
        if extra.get("optimizer") is None:
            raise ValueError(f"{config.checkpoint_path} holds no optimizer state to resume from")
        optimizer.load_state_dict(extra["optimizer"])
        _set_rng_state(extra["rng"])
    net = wrap_model(model, ctx)
    sampler = DistributedSampler(
        dataset, num_replicas=ctx.world_size, rank=ctx.rank, shuffle=True, seed=config.seed
    )
    loader = DataLoader(
        dataset,
        batch_size=config.batch_size,
        sampler=sampler,
        num_workers=config.num_workers,
        collate_fn=collate_pairs,
    )
    loss_cfg = LossConfig(lambda_desc=config.lambda_desc)
    from tqdm.auto import tqdm

    t_start = time.monotonic()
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
            losses = compute_loss(net, batch, loss_cfg)
            if not torch.isfinite(losses.total):
                raise FloatingPointError(
                    f"loss became {float(losses.total)} at epoch {epoch}, step {global_step}; "
                    "lower the learning rate"
                )
            optimizer.zero_grad(set_to_none=True)
            losses.total.backward()
            optimizer.step()
            _reset_states(net)
            global_step += 1
            values = torch.stack([losses.total, losses.det, losses.desc, losses.sem]).detach()
            values = all_reduce_mean(values.cpu(), ctx)
            row = {"epoch": epoch, "step": global_step, "lr": optimizer.param_groups[0]["lr"]}
            row.update(zip(("total", "det", "desc", "sem"), map(float, values), strict=True))
            rows.append(row)
            bar.set_postfix(loss=f"{row['total']:.3f}")
            bar.update(1)
        bar.close()
        broadcast_buffers(net, ctx)
        history["steps"].extend(rows)
        summary = {"epoch": epoch, "steps": len(rows), "seconds": time.monotonic() - t_epoch}
        summary.update(
            {k: float(np.mean([r[k] for r in rows])) for k in ("total", "det", "desc", "sem")}
        )
        history["epochs"].append(summary)
        if ctx.is_main:
            _save(unwrap_model(net), config, optimizer, epoch, global_step, history)
            _write_logs(out_dir, history, config)
        if config.time_budget_s is not None:
            elapsed = time.monotonic() - t_start
            epoch_s = time.monotonic() - t_epoch
            over = elapsed + epoch_s > config.time_budget_s and epoch + 1 < config.epochs
            if _agree(over, ctx):
                stopped = True
                break
    model = unwrap_model(net)
    model.eval()
    return TrainResult(
        model,
        config.checkpoint_path if ctx.is_main else None,
        epoch + 1,
        history,
        stopped,
    )
