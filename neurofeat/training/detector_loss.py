"""SuperPoint's detector loss (used unchanged by SuperEvent): cross-entropy over 8x8 cells with a
65th "no keypoint" dustbin class; re-exported by :mod:`neurofeat.training.losses`.

Cell layout: a cell label ``k`` in ``0..63`` is the pixel ``(dy, dx) = (k // 8, k % 8)`` inside the
8x8 cell, the channel order of ``torch.nn.functional.pixel_shuffle`` / ``pixel_unshuffle``.
"""

from __future__ import annotations

from typing import Literal

import torch
import torch.nn.functional as F
from torch import Tensor

from neurofeat.training._checks import _check_map, _check_tensor

__all__ = ["TieBreak", "keypoint_map_to_cell_labels", "detector_loss", "detector_loss_from_labels"]

TieBreak = Literal["score", "random"]


def keypoint_map_to_cell_labels(
    keypoint_map: Tensor,
    cell_size: int = 8,
    tie_break: TieBreak = "score",
    generator: torch.Generator | None = None,
    valid_mask: Tensor | None = None,
) -> tuple[Tensor, Tensor]:
    """Turn a full-resolution keypoint map into per-cell class labels with a dustbin.

    Args:
        keypoint_map: ``[B, H, W]``; a pixel is a keypoint where the value is > 0 (bool, 0/1 or a
            score). ``H`` and ``W`` must be multiples of ``cell_size``.
        cell_size: cell side ``c`` (8); there are ``c*c`` position classes plus the dustbin.
        tie_break: a cell with several keypoints is labelled with one of them:
            ``"score"`` -- the highest value, equal values resolved to the first in raster order;
            ``"random"`` -- uniformly at random among them (SuperPoint / SuperEvent add noise before
            the argmax for this), drawn from ``generator``.
        generator: random source for ``tie_break="random"`` (on the map's device), or None.
        valid_mask: optional ``[B, H, W]`` bool; a cell counts only where *all* its pixels are valid
            (SuperPoint's rule for homographically warped images).

    Returns:
        ``(labels, cell_valid)``: ``labels`` is int64 ``[B, H/c, W/c]`` with values in
        ``0..c*c`` -- ``k < c*c`` is pixel ``(k // c, k % c)`` of the cell, ``c*c`` the dustbin (no
        keypoint); ``cell_valid`` is bool ``[B, H/c, W/c]``.
    """
    kp = _check_map(keypoint_map, "keypoint_map", cell_size)
    if tie_break not in ("score", "random"):
        raise ValueError(f"tie_break must be 'score' or 'random', got {tie_break!r}")
    kp = kp.detach()
    scores = kp.float() if kp.dtype != torch.bool else kp.to(torch.float32)
    cells = F.pixel_unshuffle(scores[:, None], cell_size)  # [B, c*c, Hc, Wc]
    is_kp = cells > 0
    if tie_break == "score":
        ranked = torch.where(is_kp, cells, torch.full_like(cells, -torch.inf))
    else:
        noise = torch.rand(cells.shape, generator=generator, device=cells.device)
        ranked = torch.where(is_kp, noise, torch.full_like(cells, -1.0))
    best = ranked.argmax(dim=1)  # first maximum on ties
    dustbin = cell_size * cell_size
    labels = torch.where(is_kp.any(dim=1), best, torch.full_like(best, dustbin))
    if valid_mask is None:
        cell_valid = torch.ones_like(labels, dtype=torch.bool)
    else:
        vm = _check_map(valid_mask, "valid_mask", cell_size)
        if vm.shape != kp.shape:
            raise ValueError(
                f"valid_mask shape {tuple(vm.shape)} must equal keypoint_map shape "
                f"{tuple(kp.shape)}"
            )
        cell_valid = F.pixel_unshuffle(vm.detach().to(torch.float32)[:, None], cell_size)
        cell_valid = cell_valid.amin(dim=1) > 0
    return labels, cell_valid


def detector_loss_from_labels(
    logits: Tensor, labels: Tensor, cell_valid: Tensor | None = None
) -> Tensor:
    """Cross-entropy of the detector logits against cell labels (mean over valid cells).

    .. math::

        L_{det} = \\frac{1}{|V|} \\sum_{(h, w) \\in V}
            -\\log \\operatorname{softmax}(x_{hw})_{y_{hw}}

    Args:
        logits: ``[B, K+1, Hc, Wc]`` raw detector outputs (``K+1 = 65``: 64 positions + dustbin).
        labels: int ``[B, Hc, Wc]`` in ``0..K`` (see :func:`keypoint_map_to_cell_labels`).
        cell_valid: optional bool ``[B, Hc, Wc]``; cells outside it are ignored.

    Returns:
        Scalar tensor; 0 (connected to the graph) when no cell is valid.
    """
    logits = _check_tensor(logits, "logits")
    labels = _check_tensor(labels, "labels")
    if logits.dim() != 4:
        raise ValueError(f"logits must have shape [B, 65, Hc, Wc], got {tuple(logits.shape)}")
    b, k1, hc, wc = logits.shape
    if tuple(labels.shape) != (b, hc, wc):
        raise ValueError(
            f"labels shape {tuple(labels.shape)} must be (B, Hc, Wc) = {(b, hc, wc)} to match "
            f"logits {tuple(logits.shape)}"
        )
    if labels.dtype.is_floating_point or labels.dtype == torch.bool:
        raise TypeError(f"labels must be an integer tensor, got {labels.dtype}")
    if labels.numel() and (int(labels.min()) < 0 or int(labels.max()) >= k1):
        raise ValueError(
            f"labels must lie in 0..{k1 - 1} (logits have {k1} classes), got range "
            f"{int(labels.min())}..{int(labels.max())}"
        )
    per_cell = F.cross_entropy(logits, labels.long(), reduction="none")  # [B, Hc, Wc]
    if cell_valid is None:
        return per_cell.mean()
    cell_valid = _check_tensor(cell_valid, "cell_valid")
    if tuple(cell_valid.shape) != (b, hc, wc):
        raise ValueError(
            f"cell_valid shape {tuple(cell_valid.shape)} must be (B, Hc, Wc) = {(b, hc, wc)}"
        )
    weight = cell_valid.to(per_cell.dtype)
    return (per_cell * weight).sum() / weight.sum().clamp(min=1.0)


def detector_loss(
    logits: Tensor,
    keypoint_map: Tensor,
    valid_mask: Tensor | None = None,
    cell_size: int = 8,
    tie_break: TieBreak = "score",
    generator: torch.Generator | None = None,
) -> Tensor:
    """Detector loss from a full-resolution keypoint map: cell labels, then cross-entropy.

    Args:
        logits: ``[B, c*c+1, H/c, W/c]`` detector logits (``[B, 65, H/8, W/8]``).
        keypoint_map: ``[B, H, W]`` keypoint map (> 0 = keypoint).
        valid_mask: optional ``[B, H, W]`` bool pixel mask.
        cell_size, tie_break, generator: see :func:`keypoint_map_to_cell_labels`.

    Returns:
        Scalar tensor.
    """
    logits = _check_tensor(logits, "logits")
    kp = _check_map(keypoint_map, "keypoint_map", cell_size)
    if logits.dim() != 4:
        raise ValueError(f"logits must have shape [B, 65, Hc, Wc], got {tuple(logits.shape)}")
    b, h, w = kp.shape
    expected = (b, cell_size * cell_size + 1, h // cell_size, w // cell_size)
    if tuple(logits.shape) != expected:
        raise ValueError(
            f"logits shape {tuple(logits.shape)} does not fit keypoint_map {tuple(kp.shape)}: "
            f"expected {expected} for cell_size={cell_size}"
        )
    labels, cell_valid = keypoint_map_to_cell_labels(
        kp, cell_size, tie_break, generator=generator, valid_mask=valid_mask
    )
    return detector_loss_from_labels(logits, labels, None if valid_mask is None else cell_valid)
