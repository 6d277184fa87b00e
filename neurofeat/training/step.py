"""One training step's loss: the two-view forward, the pair loss and the spike-count term.

:func:`compute_loss` is what :func:`neurofeat.training.trainer.train` minimises (re-exported
there); :class:`SpikeCounts` measures the spike-count regulariser of SNN fine-tuning.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from neurofeat.training.distillation import distillation_loss
from neurofeat.training.distributed import unwrap_model
from neurofeat.training.losses import LossComponents, LossConfig, PairTargets, pair_loss

__all__ = ["SpikeCounts", "compute_loss", "reset_states", "validation_loss"]


def _is_spiking(model: nn.Module) -> bool:
    return getattr(unwrap_model(model), "model_name", None) == "snn"


def reset_states(model: nn.Module) -> None:
    """Clear the neurons' membrane state: every forward is an independent T = 1 step."""
    if _is_spiking(model):
        from spikingjelly.activation_based import functional as sj_functional

        sj_functional.reset_net(unwrap_model(model))


def _views(out: Any, b: int) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
    """The outputs of a two-view forward, split into view A (first ``b``) and view B."""
    keys = ("logits", "desc_raw") + (
        ("semantic_logits",) if out.semantic_logits is not None else ()
    )
    return (
        {k: out[k][:b] for k in keys},
        {k: out[k][b : 2 * b] for k in keys},
    )


class SpikeCounts:
    """Forward hooks collecting ``mean |n|`` of every multi-level neuron of a model, with the
    gradient of its surrogate, for the spike-count regulariser (``TrainConfig.spike_penalty``).

    ``with SpikeCounts(model) as counts: model(x)``; then ``counts.mean()`` is
    ``(1/S) Σ_s mean|output_s / step_s|`` over the S neurons that ran.
    """

    def __init__(self, model: nn.Module) -> None:
        from neurons import MultiLevelNode

        self._nodes = [m for m in unwrap_model(model).modules() if isinstance(m, MultiLevelNode)]
        self._handles: list[Any] = []
        self.values: list[torch.Tensor] = []

    def _hook(self, module: nn.Module, args: Any, out: torch.Tensor) -> None:
        self.values.append(out.abs().mean() / module.step)

    def __enter__(self) -> SpikeCounts:
        self._handles = [m.register_forward_hook(self._hook) for m in self._nodes]
        return self

    def __exit__(self, *exc: object) -> None:
        for h in self._handles:
            h.remove()
        self._handles = []

    def mean(self) -> torch.Tensor:
        if not self.values:
            raise ValueError("no multi-level neuron ran: the spike penalty needs an SNN")
        return torch.stack(self.values).mean()


def _active_cells(model: nn.Module, x: torch.Tensor, hw: Any) -> torch.Tensor | None:
    """``[2B, 1, Hc, Wc]`` 0/1: the cells a gated network computes (its gate at the heads'
    resolution, :mod:`neurofeat.models.gating`), or None for a network that is not gated."""
    if not getattr(unwrap_model(model), "gated", False):
        return None
    from neurofeat.models.gating import ActivityGate, activity_mask

    return ActivityGate(activity_mask(x)).at(*hw)


def compute_loss(
    model: nn.Module,
    batch: dict[str, Any],
    config: LossConfig | None = None,
    spike_penalty: float = 0.0,
    teacher: nn.Module | None = None,
    label_weight: float = 1.0,
    distill_weight: float = 1.0,
) -> LossComponents:
    """Forward both views of a :func:`neurofeat.training.dataset.collate_pairs` batch and return
    :func:`neurofeat.training.losses.pair_loss` of them: the loss the trainer minimises.

    ``det`` and ``sem`` are summed over the two views; ``desc`` uses the batch's
    ``correspondence`` / ``pair_valid``; the semantic term is skipped for models without a
    semantic head (SuperEvent) and masked by ``semantic_valid_*``.

    With a ``teacher`` (the frozen ANN, in eval mode) the total is ``label_weight * labels +
    distill_weight * L_KD`` (:func:`neurofeat.training.distillation.distillation_loss` of the
    two forwards of the same views, with the label loss's ``lambda_desc``); ``distill`` holds
    ``L_KD``.

    A gated network (:mod:`neurofeat.models.gating`) is scored where its gate is open: labels
    and the teacher's outputs at the cells it closes (which it sets to "no keypoint", descriptor
    0) are left out, as they cannot be met there (an ungated teacher is the richer one).
    """
    device = next(unwrap_model(model).parameters()).device
    b = batch["mcts_a"].shape[0]
    x = torch.cat([batch["mcts_a"], batch["mcts_b"]]).to(device)
    reset_states(model)
    with SpikeCounts(model) as counts:
        out = model(x)
    outputs_a, outputs_b = _views(out, b)
    semantic = out.semantic_logits is not None

    def get(key: str) -> torch.Tensor:
        return batch[key].to(device)

    cells = _active_cells(model, x, out.logits.shape[-2:])  # None: not gated
    if cells is None:
        gate_a = gate_b = None
    else:  # a gated network says "nothing" where nothing happened: no label can be met there
        from neurofeat.models.gating import cells_to_pixels

        pixels = cells_to_pixels(cells, x.shape[-1] // cells.shape[-1])[:, 0] > 0
        gate_a, gate_b = pixels[:b], pixels[b:]

    def valid(key: str, gate: torch.Tensor | None) -> torch.Tensor:
        return get(key) if gate is None else get(key).bool() & gate

    targets = PairTargets(
        keypoint_map_a=get("keypoints_a"),
        keypoint_map_b=get("keypoints_b"),
        correspondence=get("correspondence"),
        pair_valid=get("pair_valid"),
        valid_mask_a=valid("valid_a", gate_a),
        valid_mask_b=valid("valid_b", gate_b),
        semantic_a=get("semantic_a") if semantic else None,
        semantic_b=get("semantic_b") if semantic else None,
        semantic_valid_a=valid("semantic_valid_a", gate_a) if semantic else None,
        semantic_valid_b=valid("semantic_valid_b", gate_b) if semantic else None,
    )
    losses = pair_loss(outputs_a, targets, outputs_b, config)
    if teacher is not None:
        with torch.no_grad():
            taught = teacher(x)
        kd = distillation_loss(out, taught, (config or LossConfig()).lambda_desc, cells=cells)
        losses.distill = kd.total
        losses.total = label_weight * losses.total + distill_weight * kd.total
    if counts.values:
        losses.spikes = counts.mean()
        if spike_penalty > 0:
            losses.total = losses.total + spike_penalty * losses.spikes
    return losses


def validation_loss(
    net: nn.Module, pairs: Any, batch_size: int, config: LossConfig, terms: tuple[str, ...],
    spike_penalty: float = 0.0, teacher: nn.Module | None = None,
    label_weight: float | None = None, distill_weight: float | None = None,
) -> dict[str, float]:  # fmt: skip
    """Mean loss terms ``val_<term>`` over the held-out ``pairs`` (a dataset of labelled pairs),
    in eval mode and without gradients; the network is back in train mode afterwards."""
    from torch.utils.data import DataLoader

    from neurofeat.training.dataset import collate_pairs

    values: dict[str, list[float]] = {k: [] for k in terms}
    net.eval()
    try:
        with torch.no_grad():
            for batch in DataLoader(pairs, batch_size=batch_size, collate_fn=collate_pairs):
                losses = compute_loss(
                    net, batch, config, spike_penalty, teacher,
                    1.0 if teacher is None else label_weight,
                    1.0 if teacher is None else distill_weight,
                )  # fmt: skip
                reset_states(net)
                for k in terms:
                    values[k].append(float(getattr(losses, k)))
    finally:
        net.train()
    return {f"val_{k}": sum(v) / len(v) for k, v in values.items() if v}
