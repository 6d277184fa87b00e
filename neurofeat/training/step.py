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

__all__ = [
    "SPIKE_POSITIONS",
    "SpikeCounts",
    "compute_loss",
    "event_free_loss",
    "reset_states",
    "spatial_layout",
    "validation_loss",
]

#: Where the spike-count regulariser counts spikes (``TrainConfig.spike_penalty_at``): every
#: position; only where the activity gate is open (the gate of the input, as
#: :mod:`neurofeat.models.gating` computes it, whether the network is gated or not); or only
#: where it is closed (the alternative to gating: a loss on spikes where nothing happened).
SPIKE_POSITIONS: tuple[str, ...] = ("all", "active", "inactive")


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


def spatial_layout(
    shape: torch.Size, hw: tuple[int, int], batch: int
) -> tuple[bool, int, int] | None:
    """``(channels_last, h, w)`` of a neuron's output of ``shape`` in a network whose input is
    ``batch`` x ``hw``: a map ``[B, C, h, w]`` or ``[B, h, w, C]`` at an integer stride of the
    input; None for anything else (the token layouts inside attention: window / grid groups,
    heads), whose positions are not the gate's."""
    if len(shape) != 4 or shape[0] != batch:
        return None
    height, width = hw
    for last, (h, w) in ((False, shape[2:]), (True, shape[1:3])):
        if h and w and height % h == 0 and width % w == 0 and height // h == width // w:
            return last, int(h), int(w)
    return None


class SpikeCounts:
    """Forward hooks collecting ``mean |n|`` of every multi-level neuron of a model, with the
    gradient of its surrogate, for the spike-count regulariser (``TrainConfig.spike_penalty``).

    ``with SpikeCounts(model) as counts: model(x)``; then ``counts.mean()`` is
    ``(1/S) Σ_s mean|output_s / step_s|`` over the S neurons that ran.

    With a ``gate`` (:class:`neurofeat.models.gating.ActivityGate` of the input ``x``) and
    ``at="active"`` / ``"inactive"``, each neuron's mean is taken per sample over the positions
    where the gate is open / closed (and then over the samples that have such positions; 0
    where none has), for the neurons whose output is
    a map (:func:`spatial_layout`: 91 % of the spikes of the all-sites SNN on a random input,
    measured). The token-layout neurons inside attention (q, k, v, the attention weights, the
    attention output) keep the plain mean with ``"active"`` and are left out with
    ``"inactive"``; their inputs are maps that are counted.
    """

    def __init__(
        self, model: nn.Module, gate: Any = None, at: str = "all", x: torch.Tensor | None = None
    ) -> None:
        from neurons import MultiLevelNode

        if at not in SPIKE_POSITIONS:
            raise ValueError(f"spike positions must be one of {SPIKE_POSITIONS}, got {at!r}")
        if at != "all" and (gate is None or x is None):
            raise ValueError(f"spike positions {at!r} need the gate and the input")
        self._nodes = [m for m in unwrap_model(model).modules() if isinstance(m, MultiLevelNode)]
        self._handles: list[Any] = []
        self.values: list[torch.Tensor] = []
        self.gate, self.at = gate, at
        self._input = None if x is None else (x.shape[0], tuple(x.shape[-2:]))

    def _hook(self, module: nn.Module, args: Any, out: torch.Tensor) -> None:
        layout = None
        if self.at != "all":
            batch, hw = self._input
            layout = spatial_layout(out.shape, hw, batch)
        if layout is None:
            if self.at != "inactive":
                self.values.append(out.abs().mean() / module.step)
            return
        last, h, w = layout
        keep = self.gate.channels_last(h, w) if last else self.gate.keep(h, w)
        where = keep if self.at == "active" else ~keep
        counts = (out.abs() * where).flatten(1).sum(1) / module.step
        positions = where.flatten(1).sum(1) * out.shape[-1 if last else 1]
        some = positions > 0  # samples without such positions do not pull the mean to 0
        mean = (counts / positions.clamp(min=1))[some].mean() if bool(some.any()) else counts.sum()
        self.values.append(mean)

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


def event_free_loss(logits: torch.Tensor, x: torch.Tensor, patch: int = 5) -> torch.Tensor:
    """The keypoint probability that falls on event-free pixels: per 8x8 cell, the mass of
    :func:`neurofeat.models.heads.keypoint_probability` on pixels whose ``patch`` x ``patch``
    neighbourhood has no event in the MCTS ``x`` (:func:`neurofeat.features.event_support`,
    the rule ``neurofeat detect`` applies), averaged over the cells and the batch (0 to 1).

    What keeps a network's keypoints off event-free patches by itself, rather than by the
    detect rule: ``TrainConfig.event_free_weight`` weighs it."""
    from neurofeat.features import event_support
    from neurofeat.models.heads import keypoint_probability

    prob = keypoint_probability(logits)
    free = ~torch.stack([event_support(s, patch) for s in x.detach()])
    cells = logits.shape[-2] * logits.shape[-1]
    return (prob * free).flatten(1).sum(1).mean() / cells


def compute_loss(
    model: nn.Module,
    batch: dict[str, Any],
    config: LossConfig | None = None,
    spike_penalty: float = 0.0,
    teacher: nn.Module | None = None,
    label_weight: float = 1.0,
    distill_weight: float = 1.0,
    *,
    spike_penalty_at: str = "all",
    event_free_weight: float = 0.0,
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

    ``spike_penalty_at`` says where the spike-count term counts (:data:`SPIKE_POSITIONS`,
    :class:`SpikeCounts`); ``event_free_weight`` adds that weight times
    :func:`event_free_loss` of both views (its value in ``event_free``).
    """
    net = unwrap_model(model)
    device = next(net.parameters()).device
    b = batch["mcts_a"].shape[0]
    x = torch.cat([batch["mcts_a"], batch["mcts_b"]]).to(device)
    gated = bool(getattr(net, "gated", False))
    gate = None
    if gated or spike_penalty_at != "all":  # the gate the network computes (or would)
        from neurofeat.models.gating import ActivityGate, activity_mask

        gate = ActivityGate(activity_mask(x), getattr(net, "gate_threshold", None))
    reset_states(model)
    with SpikeCounts(model, gate, spike_penalty_at, x) as counts:
        out = model(x)
    outputs_a, outputs_b = _views(out, b)
    semantic = out.semantic_logits is not None

    def get(key: str) -> torch.Tensor:
        return batch[key].to(device)

    # the cells a gated network computes: its gate at the heads' resolution (None: not gated)
    cells = gate.at(*out.logits.shape[-2:]) if gated else None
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
    if event_free_weight > 0:
        losses.event_free = event_free_loss(out.logits, x)
        losses.total = losses.total + event_free_weight * losses.event_free
    if counts.values:
        losses.spikes = counts.mean()
        if spike_penalty > 0:
            losses.total = losses.total + spike_penalty * losses.spikes
    return losses


def validation_loss(
    net: nn.Module,
    pairs: Any,
    batch_size: int,
    config: LossConfig,
    terms: tuple[str, ...],
    **loss_settings: Any,
) -> dict[str, float]:
    """Mean loss terms ``val_<term>`` over the held-out ``pairs`` (a dataset of labelled pairs),
    in eval mode and without gradients; the network is back in train mode afterwards.
    ``loss_settings`` are :func:`compute_loss`'s (``spike_penalty``, ``teacher``, ...)."""
    from torch.utils.data import DataLoader

    from neurofeat.training.dataset import collate_pairs

    values: dict[str, list[float]] = {k: [] for k in terms}
    net.eval()
    try:
        with torch.no_grad():
            for batch in DataLoader(pairs, batch_size=batch_size, collate_fn=collate_pairs):
                losses = compute_loss(net, batch, config, **loss_settings)
                reset_states(net)
                for k in terms:
                    values[k].append(float(getattr(losses, k)))
    finally:
        net.train()
    return {f"val_{k}": sum(v) / len(v) for k, v in values.items() if v}
