"""Training losses of SuperEvent / E-S2Feat (paper Sec. III-D, "Loss Functions").

Three terms, summed as in the paper's total-loss equation

.. math::

    L_{total} = L_{det} + \\lambda_{desc} L_{desc} + L_{sem}, \\qquad \\lambda_{desc} = 10.

* :func:`detector_loss` -- cross-entropy over 8x8 cells with a 65th "no keypoint" dustbin class
  (SuperPoint's detector loss, used unchanged by SuperEvent).
* :func:`descriptor_loss` -- SuperPoint's hinge loss on the coarse (1/8) descriptors,

  .. math::

      l_d(d, d', s) = \\lambda_d\\, s \\max(0, m_p - d^T d') + (1 - s) \\max(0, d^T d' - m_n)

  with positive margin :math:`m_p = 1`, negative margin :math:`m_n = 0.2` and
  :math:`\\lambda_d = 0.5` (SuperEvent's values). The correspondence ``s`` between the cells of
  two views is an explicit boolean tensor ``[B, N, N]`` (``N = Hc * Wc``); build it with
  :func:`correspondence_from_homography` or :func:`correspondence_from_matches`
  (:mod:`neurofeat.training.correspondence`, re-exported here).
* :func:`semantic_loss` -- the paper's pixel-wise binary cross-entropy (its semantic-loss equation),
  computed from logits for numerical stability.

Cell layout: a cell label ``k`` in ``0..63`` is the pixel ``(dy, dx) = (k // 8, k % 8)`` inside the
8x8 cell, the channel order of ``torch.nn.functional.pixel_shuffle`` / ``pixel_unshuffle``, i.e. the
order in which the detector head's 64 non-dustbin logits are shuffled back to full resolution.
Pixel coordinates in public APIs are ``(x, y)`` = (column, row).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from neurofeat.training._checks import _check_tensor
from neurofeat.training.correspondence import (
    correspondence_from_homography,
    correspondence_from_matches,
)
from neurofeat.training.detector_loss import (
    TieBreak,
    detector_loss,
    detector_loss_from_labels,
    keypoint_map_to_cell_labels,
)

__all__ = [
    "LOSS_TERMS",
    "LossConfig",
    "LossComponents",
    "PairTargets",
    "keypoint_map_to_cell_labels",
    "detector_loss",
    "detector_loss_from_labels",
    "correspondence_from_homography",
    "correspondence_from_matches",
    "descriptor_loss",
    "semantic_loss",
    "total_loss",
    "pair_loss",
    "ES2FeatLoss",
]

# A dict of tensors or neurofeat.models.FeatureOutputs (not a Mapping subclass, but it has
# keys() and [key]); checked at run time by _output.
ModelOutputs = Any
DescNormalization = Literal["rows", "pairs"]
DescSimilarity = Literal["cosine", "superevent"]
DESC_SIMILARITIES: tuple[str, ...] = ("cosine", "superevent")


# --------------------------------------------------------------------------- configuration


@dataclass(frozen=True)
class LossConfig:
    """Weights and margins of the total loss (defaults: SuperEvent / paper values).

    Attributes:
        lambda_desc: weight of the descriptor term in the total loss (paper: 10).
        lambda_d: weight of the positive hinge term inside the descriptor loss (SuperEvent: 0.5).
        positive_margin: ``m_p``, positives are pushed to ``d^T d' >= m_p`` (1.0).
        negative_margin: ``m_n``, negatives are pushed to ``d^T d' <= m_n`` (0.2).
        cell_size: side of a detector / descriptor cell in pixels (8).
        tie_break: how one keypoint is chosen when a cell holds several, see
            :func:`keypoint_map_to_cell_labels`.
        desc_normalization: ``"rows"`` (SuperEvent: sum over pairs / number of valid cells of
            view A) or ``"pairs"`` (SuperPoint: mean over valid cell pairs).
        semantic_weight: weight of the semantic term (paper: 1).
        desc_similarity: what the descriptor hinge compares: ``"cosine"`` (SuperPoint's
            ``d^T d'`` of L2-normalised descriptors) or ``"superevent"`` (SuperEvent's code:
            the cosines clamped at 0, then the similarity matrix L2-normalised over each row,
            then over each column), see :func:`descriptor_loss`.
    """

    lambda_desc: float = 10.0
    lambda_d: float = 0.5
    positive_margin: float = 1.0
    negative_margin: float = 0.2
    cell_size: int = 8
    tie_break: TieBreak = "score"
    desc_normalization: DescNormalization = "rows"
    semantic_weight: float = 1.0
    desc_similarity: DescSimilarity = "cosine"

    def __post_init__(self) -> None:
        for name in ("lambda_desc", "lambda_d", "semantic_weight"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"LossConfig.{name} must be a finite number >= 0, got {value!r}")
        if not (np.isfinite(self.positive_margin) and np.isfinite(self.negative_margin)):
            raise ValueError(
                "LossConfig margins must be finite, got positive_margin="
                f"{self.positive_margin!r}, negative_margin={self.negative_margin!r}"
            )
        if self.negative_margin >= self.positive_margin:
            raise ValueError(
                "LossConfig.negative_margin must be below positive_margin, got "
                f"negative_margin={self.negative_margin!r} >= "
                f"positive_margin={self.positive_margin!r}"
            )
        if not isinstance(self.cell_size, int) or self.cell_size < 1:
            raise ValueError(f"LossConfig.cell_size must be a positive int, got {self.cell_size!r}")
        if self.tie_break not in ("score", "random"):
            raise ValueError(
                f"LossConfig.tie_break must be 'score' or 'random', got {self.tie_break!r}"
            )
        if self.desc_similarity not in DESC_SIMILARITIES:
            raise ValueError(
                f"LossConfig.desc_similarity must be one of {', '.join(DESC_SIMILARITIES)}, got "
                f"{self.desc_similarity!r}"
            )
        if self.desc_normalization not in ("rows", "pairs"):
            raise ValueError(
                "LossConfig.desc_normalization must be 'rows' or 'pairs', got "
                f"{self.desc_normalization!r}"
            )


#: The terms of :class:`LossComponents`, in the order the trainer logs them (``steps.csv``).
LOSS_TERMS: tuple[str, ...] = ("total", "det", "desc", "sem", "spikes", "distill", "event_free")
_OPTIONAL_TERMS = ("spikes", "distill", "event_free")  # zero where not set


@dataclass
class LossComponents:
    """The loss terms of one step; ``total`` is what the optimiser differentiates.

    ``det`` is the detector loss summed over the views given, ``desc`` the *unweighted* descriptor
    loss, ``sem`` the semantic loss summed over the views (zero tensors where a term is absent), and
    ``total = det + lambda_desc * desc + semantic_weight * sem``. ``spikes`` is the mean absolute
    spike count per neuron of an SNN's forward (0 for an ANN), set by the trainer, which adds
    ``spike_penalty * spikes`` to ``total`` when asked to; ``distill`` the distillation loss
    from a teacher (0 without one, :mod:`neurofeat.training.distillation`); ``event_free`` the
    keypoint probability on event-free pixels (:func:`neurofeat.training.step.event_free_loss`,
    0 unless weighed in).
    """

    total: Tensor
    det: Tensor
    desc: Tensor
    sem: Tensor
    spikes: Tensor | None = None
    distill: Tensor | None = None
    event_free: Tensor | None = None

    def __post_init__(self) -> None:
        for name in _OPTIONAL_TERMS:
            if getattr(self, name) is None:
                zero = torch.zeros((), dtype=self.total.dtype, device=self.total.device)
                setattr(self, name, zero)

    def as_floats(self) -> dict[str, float]:
        """Detached Python floats, for logs (``{"total": ..., "det": ..., ...}``)."""
        return {k: float(getattr(self, k).detach()) for k in LOSS_TERMS}


@dataclass
class PairTargets:
    """Labels of a training pair (views A and B), as the trainer hands them to :func:`pair_loss`.

    Attributes:
        keypoint_map_a, keypoint_map_b: ``[B, H, W]`` keypoint maps (> 0 marks a keypoint; the value
            is its score when ``tie_break="score"``).
        correspondence: ``[B, N, N]`` bool, cell ``i`` of A corresponds to cell ``j`` of B
            (``N = (H / 8) * (W / 8)``), or None to skip the descriptor loss.
        pair_valid: ``[B, N, N]`` bool, cell pairs that take part in the descriptor loss, or None
            (all).
        valid_mask_a, valid_mask_b: ``[B, H, W]`` bool pixel masks for the detector loss, or None.
        semantic_a, semantic_b: ``[B, H, W]`` or ``[B, 1, H, W]`` targets in ``[0, 1]``
            (1 = geometrically unreliable), or None to skip the semantic term.
        semantic_valid_a, semantic_valid_b: ``[B, H, W]`` bool masks of the semantic term (False
            where a frame has no semantic label), or None (all pixels).
    """

    keypoint_map_a: Tensor
    keypoint_map_b: Tensor | None = None
    correspondence: Tensor | None = None
    pair_valid: Tensor | None = None
    valid_mask_a: Tensor | None = None
    valid_mask_b: Tensor | None = None
    semantic_a: Tensor | None = None
    semantic_b: Tensor | None = None
    semantic_valid_a: Tensor | None = None
    semantic_valid_b: Tensor | None = None


# --------------------------------------------------------------------------- descriptor


def descriptor_loss(
    desc_a: Tensor,
    desc_b: Tensor,
    correspondence: Tensor,
    pair_valid: Tensor | None = None,
    lambda_d: float = 0.5,
    positive_margin: float = 1.0,
    negative_margin: float = 0.2,
    normalization: DescNormalization = "rows",
    eps: float = 1e-6,
    similarity: DescSimilarity = "cosine",
) -> Tensor:
    """SuperPoint's descriptor hinge loss on the coarse descriptors of two views.

    .. math::

        l_d = \\lambda_d\\, s \\max(0, m_p - d^T d') + (1 - s) \\max(0, d^T d' - m_n),

    summed over valid cell pairs, divided by the number of valid A-cells (``"rows"``, SuperEvent) or
    by the number of valid pairs (``"pairs"``, SuperPoint's :math:`1/(H_c W_c)^2`). Descriptors are
    L2-normalised over channels first (``d / max(||d||, eps)``), so ``d^T d'`` is a cosine in
    ``[-1, 1]`` and the margins 1 / 0.2 have their meaning.

    ``similarity="superevent"`` is what SuperEvent's code compares instead of the cosines ``c``:
    ``c⁺ = max(c, 0)``, then ``c⁺`` divided by the L2 norm of its row (over the B cells), then
    by the L2 norm of its column (over the A cells), each norm floored at ``eps``. The values then
    lie in [0, 1] and a cell's similarities compete with the other cells' (a row or column of
    several equal high values gets pushed down), which is not SuperPoint's formula.

    Args:
        desc_a, desc_b: ``[B, C, Hc, Wc]`` raw 1/8 descriptors (``desc_raw`` of the model).
        correspondence: bool ``[B, N, N]`` (``N = Hc*Wc``, raster order), ``s`` above.
        pair_valid: optional bool ``[B, N, N]``; pairs outside it are ignored.
        lambda_d, positive_margin, negative_margin: see :class:`LossConfig`.
        normalization: ``"rows"`` or ``"pairs"`` as above.
        eps: floor of the descriptor norm (and of the row / column norms).
        similarity: ``"cosine"`` or ``"superevent"`` as above.

    Returns:
        Scalar tensor (0, connected to the graph, when no pair is valid).
    """
    desc_a = _check_tensor(desc_a, "desc_a")
    desc_b = _check_tensor(desc_b, "desc_b")
    corr = _check_tensor(correspondence, "correspondence")
    if desc_a.dim() != 4:
        raise ValueError(f"desc_a must have shape [B, C, Hc, Wc], got {tuple(desc_a.shape)}")
    if desc_a.shape != desc_b.shape:
        raise ValueError(
            f"desc_a {tuple(desc_a.shape)} and desc_b {tuple(desc_b.shape)} must have equal shapes"
        )
    b, _, hc, wc = desc_a.shape
    n = hc * wc
    if tuple(corr.shape) != (b, n, n):
        raise ValueError(
            f"correspondence must have shape [B, Hc*Wc, Hc*Wc] = {(b, n, n)} for descriptors "
            f"{tuple(desc_a.shape)}, got {tuple(corr.shape)}"
        )
    if normalization not in ("rows", "pairs"):
        raise ValueError(f"normalization must be 'rows' or 'pairs', got {normalization!r}")
    da = F.normalize(desc_a.flatten(2), dim=1, eps=eps)  # [B, C, N]
    db = F.normalize(desc_b.flatten(2), dim=1, eps=eps)
    dot = torch.einsum("bcn,bcm->bnm", da, db)  # [B, N, N]
    if similarity == "superevent":
        dot = F.normalize(F.normalize(dot.clamp(min=0), dim=2, eps=eps), dim=1, eps=eps)
    elif similarity != "cosine":
        raise ValueError(
            f"similarity must be one of {', '.join(DESC_SIMILARITIES)}, got {similarity!r}"
        )
    s = corr.to(dot.dtype)
    per_pair = lambda_d * s * (positive_margin - dot).clamp(min=0) + (1 - s) * (
        dot - negative_margin
    ).clamp(min=0)
    if pair_valid is None:
        valid = torch.ones_like(s)
    else:
        pv = _check_tensor(pair_valid, "pair_valid")
        if tuple(pv.shape) != (b, n, n):
            raise ValueError(f"pair_valid must have shape {(b, n, n)}, got {tuple(pv.shape)}")
        valid = pv.to(dot.dtype)
    total = (per_pair * valid).sum()
    if normalization == "pairs":
        count = valid.sum()
    else:
        count = (valid.sum(dim=2) > 0).to(dot.dtype).sum()
    return total / count.clamp(min=1.0)


# --------------------------------------------------------------------------- semantic


def semantic_loss(
    semantic_logits: Tensor, target: Tensor, valid_mask: Tensor | None = None
) -> Tensor:
    """The paper's pixel-wise binary cross-entropy of the semantic (unreliable-region) head.

    .. math::

        L_{sem} = -\\frac{1}{|\\Omega|} \\sum_{(i,j) \\in \\Omega}
            \\bigl[ y_{ij} \\log p_{ij} + (1 - y_{ij}) \\log (1 - p_{ij}) \\bigr],
        \\qquad p = \\sigma(\\text{logit}),

    evaluated from logits (``binary_cross_entropy_with_logits``), over the valid pixels ``Ω``.

    Args:
        semantic_logits: ``[B, H, W]`` (the models' output) or ``[B, 1, H, W]`` logits.
        target: ``[B, H, W]`` or ``[B, 1, H, W]``, values in ``[0, 1]`` (1 = unreliable, e.g. sky).
        valid_mask: optional bool ``[B, H, W]`` or ``[B, 1, H, W]``.

    Returns:
        Scalar tensor.
    """
    logits = _check_tensor(semantic_logits, "semantic_logits")
    target = _check_tensor(target, "target")
    if logits.dim() == 3:
        logits = logits[:, None]
    if logits.dim() != 4 or logits.shape[1] != 1:
        raise ValueError(
            f"semantic_logits must have shape [B, H, W] or [B, 1, H, W], got {tuple(logits.shape)}"
        )
    if target.dim() == 3:
        target = target[:, None]
    if target.shape != logits.shape:
        raise ValueError(
            f"target shape must be [B, H, W] or [B, 1, H, W] matching semantic_logits "
            f"{tuple(logits.shape)}, got {tuple(target.shape)}"
        )
    target = target.to(logits.dtype)
    if target.numel() and (float(target.min()) < 0 or float(target.max()) > 1):
        raise ValueError(
            "target values must lie in [0, 1], got range "
            f"{float(target.min())}..{float(target.max())}"
        )
    per_pixel = F.binary_cross_entropy_with_logits(logits, target, reduction="none")
    if valid_mask is None:
        return per_pixel.mean()
    vm = _check_tensor(valid_mask, "valid_mask")
    if vm.dim() == 3:
        vm = vm[:, None]
    if vm.shape != logits.shape:
        raise ValueError(
            f"valid_mask shape must match semantic_logits {tuple(logits.shape)}, "
            f"got {tuple(vm.shape)}"
        )
    weight = vm.to(per_pixel.dtype)
    return (per_pixel * weight).sum() / weight.sum().clamp(min=1.0)


# --------------------------------------------------------------------------- total


def _zero_like(ref: Tensor) -> Tensor:
    return ref.new_zeros(())


def total_loss(
    det: Tensor,
    desc: Tensor | None = None,
    sem: Tensor | None = None,
    lambda_desc: float = 10.0,
    semantic_weight: float = 1.0,
) -> LossComponents:
    """Combine the terms: ``L_total = L_det + lambda_desc * L_desc + semantic_weight * L_sem``.

    Missing terms (None) count as zero.
    """
    det = _check_tensor(det, "det")
    desc_t = _zero_like(det) if desc is None else _check_tensor(desc, "desc")
    sem_t = _zero_like(det) if sem is None else _check_tensor(sem, "sem")
    for name, t in (("det", det), ("desc", desc_t), ("sem", sem_t)):
        if t.dim() != 0:
            raise ValueError(f"{name} must be a scalar tensor, got shape {tuple(t.shape)}")
    total = det + lambda_desc * desc_t + semantic_weight * sem_t
    return LossComponents(total=total, det=det, desc=desc_t, sem=sem_t)


def _output(outputs: ModelOutputs, key: str, view: str) -> Tensor:
    """``outputs[key]`` of a dict or of the models' ``FeatureOutputs`` (which has ``keys()``)."""
    if not (hasattr(outputs, "keys") and hasattr(outputs, "__getitem__")):
        raise TypeError(
            f"outputs_{view} must be a mapping of model outputs (dict or FeatureOutputs), "
            f"got {type(outputs).__name__}"
        )
    present = list(outputs.keys())
    if key not in present:
        raise KeyError(
            f"outputs_{view} has no {key!r} entry (keys: {sorted(present)}); "
            "the model must return it"
        )
    return outputs[key]


def pair_loss(
    outputs_a: ModelOutputs,
    targets: PairTargets,
    outputs_b: ModelOutputs | None = None,
    config: LossConfig | None = None,
    generator: torch.Generator | None = None,
) -> LossComponents:
    """Total loss of one training step from the model outputs of one or two views.

    Uses ``outputs["logits"]`` ``[B, 65, H/8, W/8]``, ``outputs["desc_raw"]`` ``[B, 256, H/8, W/8]``
    and, where the model has a semantic head and a target is given, ``outputs["semantic_logits"]``
    ``[B, H, W]``. ``outputs`` is a dict or the models' ``FeatureOutputs``. The detector and
    semantic terms are summed over the views present (SuperEvent sums ``det_loss0 + det_loss1``);
    the descriptor term needs both views and ``targets.correspondence``.
    """
    cfg = config or LossConfig()
    if not isinstance(targets, PairTargets):
        raise TypeError(f"targets must be a PairTargets, got {type(targets).__name__}")
    det = detector_loss(
        _output(outputs_a, "logits", "a"),
        targets.keypoint_map_a,
        targets.valid_mask_a,
        cfg.cell_size,
        cfg.tie_break,
        generator,
    )
    sem = None
    if targets.semantic_a is not None:
        sem = semantic_loss(
            _output(outputs_a, "semantic_logits", "a"),
            targets.semantic_a,
            targets.semantic_valid_a,
        )
    desc = None
    if outputs_b is not None:
        if targets.keypoint_map_b is not None:
            det = det + detector_loss(
                _output(outputs_b, "logits", "b"),
                targets.keypoint_map_b,
                targets.valid_mask_b,
                cfg.cell_size,
                cfg.tie_break,
                generator,
            )
        if targets.semantic_b is not None:
            sem_b = semantic_loss(
                _output(outputs_b, "semantic_logits", "b"),
                targets.semantic_b,
                targets.semantic_valid_b,
            )
            sem = sem_b if sem is None else sem + sem_b
        if targets.correspondence is not None:
            desc = descriptor_loss(
                _output(outputs_a, "desc_raw", "a"),
                _output(outputs_b, "desc_raw", "b"),
                targets.correspondence,
                targets.pair_valid,
                cfg.lambda_d,
                cfg.positive_margin,
                cfg.negative_margin,
                cfg.desc_normalization,
                similarity=cfg.desc_similarity,
            )
    elif targets.correspondence is not None:
        raise ValueError("targets.correspondence is given but outputs_b is None: need both views")
    return total_loss(det, desc, sem, cfg.lambda_desc, cfg.semantic_weight)


class ES2FeatLoss(nn.Module):
    """Module wrapper of :func:`pair_loss` holding a :class:`LossConfig` (no parameters)."""

    def __init__(self, config: LossConfig | None = None) -> None:
        super().__init__()
        self.config = config or LossConfig()

    def forward(
        self,
        outputs_a: ModelOutputs,
        targets: PairTargets,
        outputs_b: ModelOutputs | None = None,
        generator: torch.Generator | None = None,
    ) -> LossComponents:
        return pair_loss(outputs_a, targets, outputs_b, self.config, generator)

    def extra_repr(self) -> str:
        c = self.config
        return (
            f"lambda_desc={c.lambda_desc}, lambda_d={c.lambda_d}, m_p={c.positive_margin}, "
            f"m_n={c.negative_margin}, cell_size={c.cell_size}, tie_break={c.tie_break!r}, "
            f"desc_normalization={c.desc_normalization!r}, semantic_weight={c.semantic_weight}"
        )
