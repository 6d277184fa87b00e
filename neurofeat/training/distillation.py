"""Distillation of a spiking student from its ANN teacher (SNN fine-tuning, issue 25).

The student (the converted SNN) and the teacher (the ANN it was converted from, frozen) see the
same views; the student is pulled towards the teacher's outputs, which carry far more
information per step than the sparse labels (every cell's keypoint distribution, every cell's
descriptor direction, every pixel's semantic probability):

.. math::

    L_{KD} = \\underbrace{\\mathrm{KL}(p_T \\,\\|\\, p_S)}_{\\text{65-way cell softmax}}
        + \\lambda_{desc}\\,\\underbrace{(1 - \\cos(d_S, d_T))}_{\\text{coarse descriptors}}
        + \\underbrace{\\mathrm{KL}_{bin}(\\sigma(s_T) \\,\\|\\, \\sigma(s_S))}_{\\text{semantic}},

each a mean over cells (pixels for the semantic term) and views. Why these:

* **Detector: KL of the 65-way softmax** (temperature 1). The keypoints are read from that
  distribution (softmax, dustbin dropped, NMS, top-k), so matching it whole, dustbin included,
  matches what the evaluation sees; KL is 0 at a perfect match, so the logged term reads as
  the remaining gap.
* **Descriptor: 1 - cosine** of the raw 1/8 descriptors. Matching compares L2-normalised
  descriptors, so only their direction matters; an L2 loss on the raw vectors would also spend
  its effort on their norm, which the matcher never sees.
* **Semantic: binary KL** (the BCE against the teacher's probability minus the teacher's own
  entropy, 0 at a match), the paper's pixel-wise BCE with soft targets.

``lambda_desc`` is the label loss's (10), so the descriptor term weighs as it does there.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from neurofeat.models.gating import cells_to_pixels

__all__ = ["DistillationTerms", "distillation_loss", "load_teacher"]


@dataclass
class DistillationTerms:
    """The three distillation terms (means over views) and their weighted sum ``total``."""

    total: Tensor
    det: Tensor
    desc: Tensor
    sem: Tensor


def distillation_loss(
    student: Any,
    teacher: Any,
    lambda_desc: float = 10.0,
    eps: float = 1e-6,
    cells: Tensor | None = None,
) -> DistillationTerms:
    """:math:`L_{KD}` of the module docstring between two forwards of the same views.

    Args:
        student, teacher: model outputs (``FeatureOutputs`` or dicts) with ``logits``
            ``[B, 65, Hc, Wc]``, ``desc_raw`` ``[B, C, Hc, Wc]`` and, where both have a semantic
            head, ``semantic_logits`` ``[B, H, W]``; the teacher's are used as constants.
        lambda_desc: weight of the descriptor term.
        eps: floor of the descriptor norms in the cosine.
        cells: optional ``[B, 1, Hc, Wc]`` 0/1 weights: the means run over these cells (and
            their pixels for the semantic term) only; a gated student's closed cells.
    """
    for key in ("logits", "desc_raw"):
        if student[key].shape != teacher[key].shape:
            raise ValueError(
                f"distillation: the student's {key} is {tuple(student[key].shape)}, the "
                f"teacher's {tuple(teacher[key].shape)}; the two networks must share their heads"
            )
    t_logits = teacher["logits"].detach()
    log_p_s = F.log_softmax(student["logits"], dim=1)
    log_p_t = F.log_softmax(t_logits, dim=1)
    w = None if cells is None else cells[:, 0].to(t_logits.dtype)

    def mean(values: Tensor, weights: Tensor | None) -> Tensor:
        return (
            values.mean()
            if weights is None
            else (values * weights).sum() / weights.sum().clamp_min(1)
        )

    det = mean((log_p_t.exp() * (log_p_t - log_p_s)).sum(1), w)
    cos = F.cosine_similarity(student["desc_raw"], teacher["desc_raw"].detach(), dim=1, eps=eps)
    desc = mean(1.0 - cos, w)
    s_sem, t_sem = _optional(student, "semantic_logits"), _optional(teacher, "semantic_logits")
    if s_sem is not None and t_sem is not None:
        q = torch.sigmoid(t_sem.detach())
        pw = None if w is None else cells_to_pixels(w, s_sem.shape[-1] // w.shape[-1])
        bce = F.binary_cross_entropy_with_logits(s_sem, q, reduction="none")
        entropy = F.binary_cross_entropy_with_logits(t_sem.detach(), q, reduction="none")
        sem = mean(bce - entropy, pw)
    else:
        sem = torch.zeros((), dtype=det.dtype, device=det.device)
    return DistillationTerms(det + lambda_desc * desc + sem, det, desc, sem)


def _optional(outputs: Any, key: str) -> Tensor | None:
    return outputs[key] if key in outputs.keys() else None


def load_teacher(teacher: str | None, student: nn.Module, seed: int = 0) -> nn.Module | None:
    """The frozen ANN teacher (``shipped`` or a checkpoint path; eval mode, no gradients),
    checked to be an E-S2Feat ANN of the student's architecture; None without a teacher.

    Raises:
        ValueError: the teacher is not an ANN, or its architecture differs from the student's
            (both named).
    """
    if teacher is None:
        return None
    from neurofeat.models import RANDOM_WEIGHTS, SHIPPED_WEIGHTS, load_model
    from neurofeat.models.checkpoint import CheckpointError, load_checkpoint

    if teacher == RANDOM_WEIGHTS:
        raise ValueError("teacher 'random': distil from trained weights (shipped or a checkpoint)")
    if teacher != SHIPPED_WEIGHTS:
        path = Path(teacher)
        if not path.is_file():
            raise FileNotFoundError(f"teacher checkpoint not found: {path}")
        stored = load_checkpoint(path)
        if stored.model_name != "ann":
            raise ValueError(
                f"teacher {path} holds a {stored.model_name!r} network; the teacher must be an "
                "E-S2Feat ANN ('ann') of the student's architecture"
            )
    try:
        net = load_model("ann", teacher, seed=seed).model
    except CheckpointError as exc:
        raise ValueError(f"teacher {teacher}: {exc}") from None
    mine, theirs = getattr(student, "semantic", None), getattr(net, "semantic", None)
    if mine != theirs:
        raise ValueError(
            f"teacher {teacher} has the {theirs!r} semantic head, the student the "
            f"{mine!r} one; distil from an ANN of the student's architecture"
        )
    net.eval()
    for p in net.parameters():
        p.requires_grad_(False)
    return net
