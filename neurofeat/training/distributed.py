"""Data-parallel training helpers around ``torch.distributed`` (DDP), torchrun-compatible.

``torchrun --nproc-per-node N -m neurofeat.app.cli train ...`` (or any launcher) sets ``RANK``,
``WORLD_SIZE``, ``LOCAL_RANK``, ``MASTER_ADDR`` and ``MASTER_PORT``; :func:`init_distributed`
reads them and starts the process group (``nccl`` with CUDA, ``gloo`` on the CPU). Without those
variables everything runs as a single process and the helpers are no-ops.

Batch-norm running statistics are buffers that each rank updates with its own data; DDP
broadcasts rank 0's buffers at the start of every forward, so after the last step they differ.
:func:`broadcast_buffers` copies rank 0's buffers to all ranks before a checkpoint is written, so
every rank ends an epoch with identical parameters *and* buffers.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist
from torch import nn

__all__ = [
    "DistributedContext",
    "all_reduce_mean",
    "broadcast_buffers",
    "cleanup_distributed",
    "device_for",
    "init_distributed",
    "rank0_decides",
    "unwrap_model",
    "wrap_model",
]


@dataclass(frozen=True)
class DistributedContext:
    """Where this process stands.

    Attributes:
        rank: global rank (0 = the process that writes files).
        world_size: number of processes.
        local_rank: rank on this node (selects the GPU).
        backend: ``"gloo"`` / ``"nccl"``, or None when not distributed.
        owns_group: True when :func:`init_distributed` created the process group (and
            :func:`cleanup_distributed` should destroy it).
    """

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    backend: str | None = None
    owns_group: bool = False

    @property
    def distributed(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def _env_int(name: str, default: int) -> int:
    text = os.environ.get(name)
    if text is None or text == "":
        return default
    try:
        value = int(text)
    except ValueError:
        raise ValueError(f"environment variable {name}={text!r} is not an integer") from None
    if value < 0:
        raise ValueError(f"environment variable {name}={value} must be >= 0")
    return value


def init_distributed(backend: str | None = None) -> DistributedContext:
    """Read ``RANK`` / ``WORLD_SIZE`` / ``LOCAL_RANK`` and join the process group if needed.

    Args:
        backend: ``"gloo"`` or ``"nccl"``; default ``nccl`` when CUDA is available, else
            ``gloo``.

    Raises:
        ValueError: malformed variables (non-integer, ``RANK >= WORLD_SIZE``), or
            ``WORLD_SIZE > 1`` without ``MASTER_ADDR`` / ``MASTER_PORT``.
    """
    world = _env_int("WORLD_SIZE", 1)
    rank = _env_int("RANK", 0)
    local = _env_int("LOCAL_RANK", rank)
    if world < 1:
        raise ValueError(f"environment variable WORLD_SIZE={world} must be >= 1")
    if rank >= world:
        raise ValueError(f"RANK={rank} must be below WORLD_SIZE={world}")
    if world == 1:
        return DistributedContext()
    if backend is None:
        backend = "nccl" if torch.cuda.is_available() else "gloo"
    if backend not in ("gloo", "nccl"):
        raise ValueError(f"backend must be 'gloo' or 'nccl', got {backend!r}")
    if dist.is_initialized():
        return DistributedContext(rank, world, local, dist.get_backend(), owns_group=False)
    missing = [k for k in ("MASTER_ADDR", "MASTER_PORT") if not os.environ.get(k)]
    if missing:
        raise ValueError(
            f"WORLD_SIZE={world} but {', '.join(missing)} is not set; launch with torchrun or set "
            "MASTER_ADDR and MASTER_PORT"
        )
    dist.init_process_group(backend=backend, rank=rank, world_size=world)
    return DistributedContext(rank, world, local, backend, owns_group=True)


def cleanup_distributed(ctx: DistributedContext) -> None:
    """Destroy the process group if :func:`init_distributed` created it."""
    if ctx.owns_group and dist.is_initialized():
        dist.destroy_process_group()


def wrap_model(model: nn.Module, ctx: DistributedContext) -> nn.Module:
    """``DistributedDataParallel(model)`` when distributed, else ``model`` itself.

    The model must already be on its device (``device_ids`` is set for CUDA models).
    """
    if not ctx.distributed:
        return model
    from torch.nn.parallel import DistributedDataParallel

    param = next(model.parameters(), None)
    if param is not None and param.is_cuda:
        return DistributedDataParallel(model, device_ids=[param.device.index])
    return DistributedDataParallel(model)


def unwrap_model(model: nn.Module) -> nn.Module:
    """The module inside a DDP wrapper (or ``model`` itself)."""
    return (
        model.module if hasattr(model, "module") and isinstance(model.module, nn.Module) else model
    )


def broadcast_buffers(model: nn.Module, ctx: DistributedContext, src: int = 0) -> None:
    """Copy rank ``src``'s buffers (batch-norm statistics) into every rank's model."""
    if not ctx.distributed:
        return
    for buf in unwrap_model(model).buffers():
        dist.broadcast(buf.data, src=src)


def all_reduce_mean(value: torch.Tensor, ctx: DistributedContext) -> torch.Tensor:
    """Mean of a tensor over ranks (for logging losses); ``value`` itself when not distributed."""
    if not ctx.distributed:
        return value
    out = value.detach().clone()
    dist.all_reduce(out, op=dist.ReduceOp.SUM)
    return out / ctx.world_size


def device_for(setting: str, ctx: DistributedContext) -> torch.device:
    """The device of ``TrainConfig.device`` (``"cpu"``, ``"cuda"``, ``"cuda:N"``, ``"auto"``) on
    this rank: with DDP, ``"cuda"`` and ``"auto"`` take ``cuda:LOCAL_RANK``."""
    if setting == "auto":
        return torch.device(f"cuda:{ctx.local_rank}" if torch.cuda.is_available() else "cpu")
    if setting == "cuda" and ctx.distributed:
        return torch.device(f"cuda:{ctx.local_rank}")
    if setting.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"TrainConfig.device={setting!r} but CUDA is not available")
    return torch.device(setting)


def rank0_decides(flag: bool, ctx: DistributedContext) -> bool:
    """Rank 0's decision, on every rank (time budgets must not diverge across ranks)."""
    if not ctx.distributed:
        return flag
    t = torch.tensor([1 if flag else 0])
    dist.broadcast(t, src=0)
    return bool(t.item())
