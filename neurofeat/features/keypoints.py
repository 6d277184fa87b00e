"""Keypoint selection from a detection probability map, and descriptor sampling at keypoints.

The evaluation protocol of SuperEvent, followed by E-S2Feat (REFERENCE §4):

1. keep the local maxima of the full-resolution probability in a 5x5 window (max-pool NMS:
   ``prob == max_pool2d(prob, 5, stride=1, padding=2)``);
2. keep those with ``prob > threshold`` (SuperEvent uses ``1e-6`` when a top-k is taken, which only
   drops the zero plateaus; the default here);
3. optionally drop points within ``border`` pixels of the image edge, and points whose
   neighbourhood saw no event (``support``, e.g. :func:`event_support` of the MCTS: on sparse real
   scenes a network fires on empty patches, where a keypoint carries no information);
4. keep the ``top_k`` highest (default ``max(H, W) // 2``);
5. read the descriptor at each keypoint pixel from the full-resolution L2-normalised map.

Coordinates are ``(x, y)`` = (column, row) in pixels, float32, like everywhere in neurofeat.
Everything runs on the device of the input tensor.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

__all__ = [
    "DEFAULT_THRESHOLD",
    "Keypoints",
    "default_top_k",
    "detect_keypoints",
    "detect_keypoints_batch",
    "event_support",
    "nms_mask",
    "sample_descriptors",
    "sample_descriptors_bilinear",
]

DEFAULT_THRESHOLD = 1e-6
"""Default detection threshold (strict ``>``): SuperEvent's value when a top-k is taken."""


@dataclass(frozen=True)
class Keypoints:
    """Keypoints of one image, sorted by decreasing score.

    Attributes:
        xy: ``[N, 2]`` float32, ``(x, y)`` = (column, row) in pixels.
        scores: ``[N]`` detection probabilities at those pixels, same dtype as the map.
    """

    xy: torch.Tensor
    scores: torch.Tensor

    def __len__(self) -> int:
        return int(self.xy.shape[0])

    def to(self, device: torch.device | str) -> Keypoints:
        """The same keypoints on ``device``."""
        return Keypoints(self.xy.to(device), self.scores.to(device))


def default_top_k(height: int, width: int) -> int:
    """``max(H, W) // 2`` keypoints, the evaluation protocol's top-k (320 at 480x640)."""
    return max(int(height), int(width)) // 2


def _check_prob(prob: torch.Tensor, name: str = "prob") -> None:
    if not isinstance(prob, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(prob).__name__}")
    if not prob.is_floating_point():
        raise TypeError(f"{name} must be a floating-point tensor, got dtype {prob.dtype}")
    if torch.isnan(prob).any():
        raise ValueError(f"{name} contains NaN; cannot select keypoints from it")


def _check_nms_size(nms_size: int) -> int:
    if isinstance(nms_size, bool) or not isinstance(nms_size, int) or nms_size < 1:
        raise ValueError(f"nms_size must be a positive odd int (pixels), got {nms_size!r}")
    if nms_size % 2 == 0:
        raise ValueError(f"nms_size must be odd so the window is centred, got {nms_size}")
    return nms_size


def nms_mask(prob: torch.Tensor, nms_size: int = 5) -> torch.Tensor:
    """Bool mask of the pixels that are the maximum of their ``nms_size x nms_size`` window.

    Args:
        prob: ``[H, W]``, ``[B, H, W]`` or ``[B, 1, H, W]`` probability map.
        nms_size: odd window side in pixels (5 in the protocol).

    Returns:
        Bool tensor with the shape of ``prob``. Ties inside a window all survive (with float
        probabilities they are rare, except the zero plateaus that the threshold removes).
    """
    _check_prob(prob)
    nms_size = _check_nms_size(nms_size)
    if prob.ndim not in (2, 3, 4) or (prob.ndim == 4 and prob.shape[1] != 1):
        raise ValueError(
            f"prob must be [H, W], [B, H, W] or [B, 1, H, W], got shape {tuple(prob.shape)}"
        )
    maps = prob.reshape(-1, 1, prob.shape[-2], prob.shape[-1])
    pooled = F.max_pool2d(maps, kernel_size=nms_size, stride=1, padding=nms_size // 2)
    return (maps == pooled).reshape(prob.shape)


def _select(prob: torch.Tensor, candidate: torch.Tensor, top_k: int) -> Keypoints:
    """``prob``/``candidate`` ``[H, W]`` -> top-k candidates, score-descending, raster tie order."""
    rows, cols = torch.nonzero(candidate, as_tuple=True)  # raster order
    scores = prob[rows, cols]
    order = torch.sort(scores, descending=True, stable=True).indices[:top_k]
    xy = torch.stack([cols[order], rows[order]], dim=1).to(torch.float32)
    return Keypoints(xy=xy, scores=scores[order])


def _candidates(prob: torch.Tensor, threshold: float, nms_size: int, border: int) -> torch.Tensor:
    if isinstance(border, bool) or not isinstance(border, int) or border < 0:
        raise ValueError(f"border must be a non-negative int (pixels), got {border!r}")
    threshold = float(threshold)
    if threshold != threshold:
        raise ValueError("threshold is NaN; pass a probability such as 1e-6")
    candidate = nms_mask(prob, nms_size) & (prob > threshold)
    if border:
        candidate[..., :border, :] = False
        candidate[..., -border:, :] = False
        candidate[..., :, :border] = False
        candidate[..., :, -border:] = False
    return candidate


def event_support(surface: torch.Tensor, patch: int = 5) -> torch.Tensor:
    """``[H, W]`` bool: pixels whose ``patch x patch`` neighbourhood holds an event within the
    surface's longest window (any MCTS channel > 0), from an MCTS ``[C, H, W]``."""
    if surface.ndim != 3:
        raise ValueError(f"event_support takes an MCTS [C, H, W], got shape {tuple(surface.shape)}")
    _check_nms_size(patch)
    active = (surface > 0).any(dim=0).to(torch.float32)[None, None]
    return F.max_pool2d(active, patch, stride=1, padding=patch // 2)[0, 0] > 0


def _resolve_top_k(top_k: int | None, height: int, width: int) -> int:
    if top_k is None:
        return default_top_k(height, width)
    if isinstance(top_k, bool) or not isinstance(top_k, int) or top_k < 1:
        raise ValueError(f"top_k must be a positive int or None (= max(H, W) // 2), got {top_k!r}")
    return top_k


def detect_keypoints(
    prob: torch.Tensor,
    *,
    threshold: float = DEFAULT_THRESHOLD,
    nms_size: int = 5,
    top_k: int | None = None,
    border: int = 0,
    support: torch.Tensor | None = None,
) -> Keypoints:
    """Keypoints of one full-resolution probability map.

    Args:
        prob: ``[H, W]`` detection probability (``[1, H, W]`` / ``[1, 1, H, W]`` accepted).
        threshold: keep ``prob > threshold``.
        nms_size: odd NMS window side (pixels).
        top_k: keep at most this many, highest first; default ``max(H, W) // 2``.
        border: drop keypoints closer than ``border`` pixels to the image edge (0 keeps all).
        support: ``[H, W]`` bool, keep keypoints only where True (:func:`event_support`).

    Returns:
        :class:`Keypoints`, sorted by decreasing score; equal scores keep raster (row-major)
        order.
    """
    _check_prob(prob)
    if prob.ndim in (3, 4) and prob.shape[0] == 1 and (prob.ndim == 3 or prob.shape[1] == 1):
        prob = prob.reshape(prob.shape[-2], prob.shape[-1])
    if prob.ndim != 2:
        raise ValueError(
            f"detect_keypoints takes one map [H, W], got shape {tuple(prob.shape)}; "
            "use detect_keypoints_batch for [B, H, W] or [B, 1, H, W]"
        )
    height, width = prob.shape
    k = _resolve_top_k(top_k, height, width)
    candidate = _candidates(prob, threshold, nms_size, border)
    if support is not None:
        if support.shape != prob.shape or support.dtype != torch.bool:
            raise ValueError(
                f"support must be a bool map of the probability's shape {tuple(prob.shape)}, "
                f"got {support.dtype} {tuple(support.shape)}"
            )
        candidate &= support.to(candidate.device)
    return _select(prob, candidate, k)


def detect_keypoints_batch(
    prob: torch.Tensor,
    *,
    threshold: float = DEFAULT_THRESHOLD,
    nms_size: int = 5,
    top_k: int | None = None,
    border: int = 0,
) -> list[Keypoints]:
    """:func:`detect_keypoints` for ``[B, H, W]`` or ``[B, 1, H, W]`` maps (NMS batched)."""
    _check_prob(prob)
    if prob.ndim == 4 and prob.shape[1] == 1:
        prob = prob[:, 0]
    if prob.ndim != 3:
        raise ValueError(f"prob must be [B, H, W] or [B, 1, H, W], got shape {tuple(prob.shape)}")
    k = _resolve_top_k(top_k, prob.shape[1], prob.shape[2])
    candidate = _candidates(prob, threshold, nms_size, border)
    return [_select(prob[b], candidate[b], k) for b in range(prob.shape[0])]


def _check_xy(xy: torch.Tensor, descriptors: torch.Tensor) -> None:
    if not isinstance(xy, torch.Tensor):
        raise TypeError(f"xy must be a torch.Tensor [N, 2], got {type(xy).__name__}")
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise ValueError(f"xy must have shape [N, 2] as (x, y), got {tuple(xy.shape)}")
    if xy.device != descriptors.device:
        raise ValueError(f"xy is on {xy.device} but the descriptors are on {descriptors.device}")
    if xy.is_floating_point() and not torch.isfinite(xy).all():
        raise ValueError("xy contains NaN or inf coordinates")


def _check_descriptor_map(descriptors: torch.Tensor, name: str) -> None:
    if not isinstance(descriptors, torch.Tensor):
        raise TypeError(
            f"{name} must be a torch.Tensor [C, H, W], got {type(descriptors).__name__}"
        )
    if descriptors.ndim == 4 and descriptors.shape[0] != 1:
        raise ValueError(
            f"{name} has batch size {descriptors.shape[0]}; pass one image [C, H, W] at a time"
        )
    if descriptors.ndim not in (3, 4):
        raise ValueError(
            f"{name} must be [C, H, W] (or [1, C, H, W]), got {tuple(descriptors.shape)}"
        )
    if not descriptors.is_floating_point():
        raise TypeError(f"{name} must be floating point, got dtype {descriptors.dtype}")


def _check_inside(xy: torch.Tensor, height: int, width: int, what: str) -> None:
    x, y = xy[:, 0], xy[:, 1]
    outside = (x < 0) | (x > width - 1) | (y < 0) | (y > height - 1)
    if outside.any():
        i = int(torch.nonzero(outside)[0])
        raise ValueError(
            f"keypoint {i} at (x, y) = ({float(x[i])}, {float(y[i])}) is outside the "
            f"{height}x{width} {what} (expected 0 <= x <= {width - 1}, 0 <= y <= {height - 1})"
        )


def sample_descriptors(descriptors: torch.Tensor, xy: torch.Tensor) -> torch.Tensor:
    """Read the full-resolution descriptor map at keypoint pixels (the protocol's step 5).

    Args:
        descriptors: ``[C, H, W]`` (or ``[1, C, H, W]``), e.g. the network's L2-normalised map.
        xy: ``[N, 2]`` keypoints ``(x, y)``; non-integer coordinates are rounded to the nearest
            pixel.

    Returns:
        ``[N, C]`` descriptors, same dtype and device as ``descriptors``.
    """
    _check_descriptor_map(descriptors, "descriptors")
    if descriptors.ndim == 4:
        descriptors = descriptors[0]
    _check_xy(xy, descriptors)
    height, width = descriptors.shape[-2:]
    cols = torch.round(xy[:, 0]).long()
    rows = torch.round(xy[:, 1]).long()
    _check_inside(torch.stack([cols, rows], 1), height, width, "descriptor map")
    return descriptors[:, rows, cols].T


def sample_descriptors_bilinear(
    descriptors_raw: torch.Tensor,
    xy: torch.Tensor,
    *,
    cell_size: int = 8,
    normalize: bool = True,
    eps: float = 1e-6,
) -> torch.Tensor:
    r"""Sample the coarse (1/``cell_size``) raw descriptor map bilinearly at full-res keypoints.

    Alignment: the same as the network's upsampling
    ``F.interpolate(raw, scale_factor=cell_size, mode="bilinear", align_corners=False)``
    (half-pixel centres): full-resolution pixel :math:`x` sits at coarse coordinate
    :math:`(x + 0.5)/s - 0.5`, and coordinates beyond the outer coarse centres are clamped
    (``padding_mode="border"``). So at integer keypoints this equals reading the upsampled map,
    without computing the full-resolution map; fractional keypoints interpolate between them.
    With ``normalize`` each descriptor becomes ``d / (||d|| + eps)``, as in the descriptor head.

    Args:
        descriptors_raw: ``[C, Hc, Wc]`` (or ``[1, C, Hc, Wc]``) raw descriptors at 1/``cell_size``.
        xy: ``[N, 2]`` keypoints ``(x, y)`` in full-resolution pixels, inside
            ``[0, Wc * cell_size - 1] x [0, Hc * cell_size - 1]``.
        cell_size: upsampling factor between the coarse map and the image (8 in the network).
        normalize: L2-normalise the sampled descriptors.
        eps: the normalisation's epsilon (``1e-6`` in the descriptor head).

    Returns:
        ``[N, C]`` descriptors.
    """
    _check_descriptor_map(descriptors_raw, "descriptors_raw")
    if descriptors_raw.ndim == 3:
        descriptors_raw = descriptors_raw[None]
    _check_xy(xy, descriptors_raw)
    if isinstance(cell_size, bool) or not isinstance(cell_size, int) or cell_size < 1:
        raise ValueError(f"cell_size must be a positive int, got {cell_size!r}")
    height = descriptors_raw.shape[-2] * cell_size
    width = descriptors_raw.shape[-1] * cell_size
    xy = xy.to(descriptors_raw.dtype)
    _check_inside(xy, height, width, "image")
    # Normalised grid coordinates with align_corners=False: g = (2 * x + 1) / W - 1.
    grid = torch.stack([(2 * xy[:, 0] + 1) / width - 1, (2 * xy[:, 1] + 1) / height - 1], dim=1)
    sampled = F.grid_sample(
        descriptors_raw,
        grid[None, None],
        mode="bilinear",
        padding_mode="border",
        align_corners=False,
    )  # [1, C, 1, N]
    out = sampled[0, :, 0].T
    if normalize:
        out = out / (out.norm(dim=1, keepdim=True) + eps)
    return out
