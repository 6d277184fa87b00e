"""Mutual-nearest-neighbour descriptor matching (L2), as in the evaluation protocol.

SuperEvent's evaluation matches with OpenCV's brute-force matcher, L2 norm, ``crossCheck=True``:
descriptor ``i`` of image 0 and ``j`` of image 1 match when ``j`` is the nearest neighbour of
``i`` and ``i`` the nearest neighbour of ``j``. :func:`mutual_nearest_neighbours` does the same in
torch (device from the input) and optionally filters the pairs:

- ``max_distance``: keep pairs with ``||d0_i - d1_j||_2 <= max_distance``;
- ``ratio``: Lowe's ratio test applied in both directions, keep a pair when its distance is
  ``< ratio *`` the second-nearest distance, for ``i`` among image 1 and for ``j`` among image 0.
  A side with a single descriptor has no second neighbour and passes that side's test.

Ties in the nearest neighbour go to the lower index (``torch.argmin``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from neurofeat.features.keypoints import detect_keypoints, event_support, sample_descriptors

__all__ = [
    "DETECT_BORDER",
    "Matches",
    "detect_and_match",
    "mutual_nearest_neighbours",
    "pairwise_l2",
]

#: Pixels at the image edge without keypoints in ``detect`` (SuperPoint / SuperGlue's
#: ``remove_borders``). The pose protocol (REFERENCE §4) removes none: EvalConfig.border = 0.
DETECT_BORDER = 4


def _check_descriptors(name: str, desc: torch.Tensor) -> None:
    if not isinstance(desc, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor [N, C], got {type(desc).__name__}")
    if desc.ndim != 2:
        raise ValueError(f"{name} must have shape [N, C], got {tuple(desc.shape)}")
    if not desc.is_floating_point():
        raise TypeError(f"{name} must be floating point, got dtype {desc.dtype}")
    if not torch.isfinite(desc).all():
        raise ValueError(f"{name} contains NaN or inf")


def pairwise_l2(desc0: torch.Tensor, desc1: torch.Tensor) -> torch.Tensor:
    """``[N0, N1]`` Euclidean distances between the rows of ``desc0`` ``[N0, C]`` and ``desc1``.

    Computed exactly as ``||a - b||`` (no ``||a||^2 + ||b||^2 - 2ab`` shortcut, whose rounding can
    reorder near-equal neighbours).
    """
    return torch.cdist(desc0, desc1, p=2.0, compute_mode="donot_use_mm_for_euclid_dist")


def mutual_nearest_neighbours(
    desc0: torch.Tensor,
    desc1: torch.Tensor,
    *,
    max_distance: float | None = None,
    ratio: float | None = None,
) -> torch.Tensor:
    """Index pairs of mutual nearest neighbours between two descriptor sets.

    Args:
        desc0: ``[N0, C]`` descriptors of image 0.
        desc1: ``[N1, C]`` descriptors of image 1, same ``C``, dtype family and device.
        max_distance: optional upper bound on the L2 distance of a pair (inclusive).
        ratio: optional Lowe ratio in ``(0, 1]``, tested in both directions (strict ``<``).

    Returns:
        ``[M, 2]`` int64 tensor of ``(i, j)`` pairs, sorted by ``i``, on the input device.
    """
    _check_descriptors("desc0", desc0)
    _check_descriptors("desc1", desc1)
    if desc0.shape[1] != desc1.shape[1]:
        raise ValueError(
            f"descriptor sizes differ: desc0 is [{desc0.shape[0]}, {desc0.shape[1]}], "
            f"desc1 is [{desc1.shape[0]}, {desc1.shape[1]}]"
        )
    if desc0.device != desc1.device:
        raise ValueError(f"desc0 is on {desc0.device} but desc1 is on {desc1.device}")
    if max_distance is not None and not (float(max_distance) >= 0):
        raise ValueError(f"max_distance must be >= 0, got {max_distance}")
    if ratio is not None and not (0 < float(ratio) <= 1):
        raise ValueError(f"ratio must be in (0, 1], got {ratio}")
    device = desc0.device
    n0, n1 = desc0.shape[0], desc1.shape[0]
    if n0 == 0 or n1 == 0:
        return torch.empty((0, 2), dtype=torch.int64, device=device)
    if desc0.dtype != desc1.dtype:
        desc1 = desc1.to(desc0.dtype)

    distance = pairwise_l2(desc0, desc1)  # [N0, N1]
    nearest_in_1 = distance.argmin(dim=1)  # [N0]
    nearest_in_0 = distance.argmin(dim=0)  # [N1]
    index0 = torch.arange(n0, device=device)
    keep = nearest_in_0[nearest_in_1] == index0
    pair_distance = distance[index0, nearest_in_1]
    if max_distance is not None:
        keep &= pair_distance <= float(max_distance)
    if ratio is not None:
        r = float(ratio)
        if n1 > 1:
            second_in_1 = distance.topk(2, dim=1, largest=False).values[:, 1]
            keep &= pair_distance < r * second_in_1
        if n0 > 1:
            second_in_0 = distance.topk(2, dim=0, largest=False).values[1]  # [N1]
            keep &= pair_distance < r * second_in_0[nearest_in_1]
    return torch.stack([index0[keep], nearest_in_1[keep]], dim=1)


@dataclass
class Matches:
    """Keypoints of two surfaces and their mutual-nearest-neighbour matches.

    Attributes:
        xy0, xy1: ``[N0, 2]`` / ``[N1, 2]`` keypoints, ``(x, y)`` = (column, row).
        pairs: ``[M, 2]`` indices into ``xy0`` and ``xy1``.
        t_ref_us: the two reference times.
    """

    xy0: np.ndarray
    xy1: np.ndarray
    pairs: np.ndarray
    t_ref_us: tuple[int, int]


def detect_and_match(
    model: nn.Module,
    surface0: torch.Tensor,
    surface1: torch.Tensor,
    *,
    top_k: int | None = None,
    t_ref_us: tuple[int, int] = (0, 0),
    border: int = DETECT_BORDER,
    require_events: bool = True,
) -> Matches:
    """Keypoints (5x5 NMS, top-k) and mutual-NN matches between two MCTS surfaces ``[10, H, W]``.

    ``border`` pixels at the image edge hold no keypoint (SuperPoint's ``remove_borders``, 4);
    with ``require_events`` a keypoint needs an event in its 5x5 patch within the longest MCTS
    window (:func:`event_support`).
    """
    with torch.no_grad():
        out = model(torch.stack([surface0, surface1]))
    kps, descs = [], []
    for i, surface in enumerate((surface0, surface1)):
        support = event_support(surface) if require_events else None
        kp = detect_keypoints(out["prob"][i], top_k=top_k, border=border, support=support)
        kps.append(kp.xy)
        descs.append(sample_descriptors(out["desc"][i], kp.xy))
    pairs = mutual_nearest_neighbours(descs[0], descs[1])
    return Matches(
        kps[0].numpy(),
        kps[1].numpy(),
        pairs.cpu().numpy(),
        t_ref_us,
    )
