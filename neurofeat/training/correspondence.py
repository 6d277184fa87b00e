"""Cell correspondences between two views, the ``s`` of SuperPoint's descriptor loss.

``s[b, i, j]`` says that cell ``i`` (raster order over the ``Hc x Wc`` cells of ``cell_size``
pixels) of view A shows the same scene point as cell ``j`` of view B; ``pair_valid`` says which
cell pairs take part in the loss. :func:`correspondence_from_homography` derives them from a known
homography (SuperPoint), :func:`correspondence_from_matches` from matched keypoints (SuperEvent's
pseudo-labels). Pixel coordinates are ``(x, y)`` = (column, row).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import Tensor

from neurofeat.training._checks import _check_tensor

__all__ = ["correspondence_from_homography", "correspondence_from_matches"]


def _cell_centres(hc: int, wc: int, cell_size: int, device: torch.device) -> Tensor:
    """``[N, 2]`` float64 pixel ``(x, y)`` of the cell centres, raster order (row-major)."""
    ys, xs = torch.meshgrid(
        torch.arange(hc, device=device, dtype=torch.float64),
        torch.arange(wc, device=device, dtype=torch.float64),
        indexing="ij",
    )
    # Pixel centres are integers; the centre of cell [c*i, c*i + c - 1] is c*i + (c - 1) / 2.
    off = (cell_size - 1) / 2.0
    return torch.stack([xs.reshape(-1) * cell_size + off, ys.reshape(-1) * cell_size + off], dim=1)


def correspondence_from_homography(
    homography: Tensor,
    image_shape: tuple[int, int],
    cell_size: int = 8,
    threshold_px: float | None = None,
) -> tuple[Tensor, Tensor]:
    """Cell correspondences between two views related by a homography (SuperPoint's ``s``).

    .. math::

        s_{hw,h'w'} = 1 \\iff \\lVert \\widehat{H p_{hw}} - p_{h'w'} \\rVert \\le \\text{threshold}

    with ``p`` the cell centres in pixels and ``\\widehat{\\cdot}`` the dehomogenisation.

    Args:
        homography: ``[B, 3, 3]`` (or ``[3, 3]``) mapping pixel ``(x, y, 1)`` of view A to view B.
        image_shape: ``(H, W)`` of both views in pixels (multiples of ``cell_size``).
        cell_size: cell side in pixels (8).
        threshold_px: distance bound; default ``cell_size - 0.5`` (7.5 px). The SuperPoint paper
            writes ``<= 8``, but with centres 8 px apart that also makes the four neighbours of
            the true cell positives; ``cell_size - 0.5`` (as in common SuperPoint
            re-implementations) keeps at most the nearest cell.

    Returns:
        ``(correspondence, pair_valid)``, both bool ``[B, N, N]`` with ``N = (H/c)*(W/c)`` in raster
        order: ``pair_valid`` keeps the rows of A-cells whose warped centre lands inside view B.
    """
    hom = _check_tensor(homography, "homography")
    if hom.dim() == 2:
        hom = hom[None]
    if hom.dim() != 3 or tuple(hom.shape[1:]) != (3, 3):
        raise ValueError(f"homography must have shape [B, 3, 3] or [3, 3], got {tuple(hom.shape)}")
    if not torch.isfinite(hom).all():
        raise ValueError("homography contains non-finite values")
    if len(image_shape) != 2:
        raise ValueError(f"image_shape must be (H, W), got {image_shape!r}")
    h, w = (int(v) for v in image_shape)
    if h <= 0 or w <= 0 or h % cell_size or w % cell_size:
        raise ValueError(
            f"image_shape must be positive multiples of cell_size={cell_size}, got {(h, w)}"
        )
    thr = float(cell_size - 0.5 if threshold_px is None else threshold_px)
    if not thr > 0:
        raise ValueError(f"threshold_px must be > 0, got {threshold_px!r}")
    hc, wc = h // cell_size, w // cell_size
    centres = _cell_centres(hc, wc, cell_size, hom.device)  # [N, 2]
    homog = torch.cat([centres, torch.ones_like(centres[:, :1])], dim=1)  # [N, 3]
    warped = torch.einsum("bij,nj->bni", hom.detach().to(torch.float64), homog)  # [B, N, 3]
    z = warped[..., 2:]
    in_front = z[..., 0] > 1e-12
    xy = warped[..., :2] / torch.where(in_front[..., None], z, torch.ones_like(z))
    dist = torch.cdist(xy, centres[None].expand(xy.shape[0], -1, -1))  # [B, N, N]
    corr = (dist <= thr) & in_front[..., None]
    inside = (
        in_front
        & (xy[..., 0] >= -0.5)
        & (xy[..., 0] <= w - 0.5)
        & (xy[..., 1] >= -0.5)
        & (xy[..., 1] <= h - 0.5)
    )
    n = hc * wc
    valid = inside[..., None].expand(-1, -1, n).clone()
    return corr, valid


def correspondence_from_matches(
    matches: Sequence[tuple[Tensor | np.ndarray, Tensor | np.ndarray]],
    image_shape: tuple[int, int],
    cell_size: int = 8,
    device: torch.device | str | None = None,
) -> tuple[Tensor, Tensor]:
    """Cell correspondences from matched keypoints of two views (SuperEvent's pseudo-labels).

    Cell ``i`` of A corresponds to cell ``j`` of B when some match has its A point in cell ``i``
    and its B point in cell ``j``. As in SuperEvent, only cells that hold a matched keypoint in both
    views take part: ``pair_valid[b, i, j] = has_match_a[i] and has_match_b[j]``, so matched cells
    are pulled together and pushed away from all other matched cells.

    Args:
        matches: one ``(xy_a, xy_b)`` per batch item, each ``[M, 2]`` pixel ``(x, y)`` of the
            matched points (row ``m`` of ``xy_a`` matches row ``m`` of ``xy_b``).
        image_shape: ``(H, W)`` in pixels (multiples of ``cell_size``).
        cell_size: cell side (8).
        device: device of the returned tensors (default CPU).

    Returns:
        ``(correspondence, pair_valid)``, bool ``[B, N, N]``, ``N = (H/c)*(W/c)``.
    """
    if isinstance(matches, (Tensor, np.ndarray)) or not isinstance(matches, Sequence):
        raise TypeError(
            "matches must be a sequence of (xy_a, xy_b) pairs, one per batch item, got "
            f"{type(matches).__name__}"
        )
    h, w = (int(v) for v in image_shape)
    if h <= 0 or w <= 0 or h % cell_size or w % cell_size:
        raise ValueError(
            f"image_shape must be positive multiples of cell_size={cell_size}, got {(h, w)}"
        )
    hc, wc = h // cell_size, w // cell_size
    n = hc * wc
    b = len(matches)
    corr = torch.zeros(b, n, n, dtype=torch.bool)
    has_a = torch.zeros(b, n, dtype=torch.bool)
    has_b = torch.zeros(b, n, dtype=torch.bool)
    for i, item in enumerate(matches):
        if len(item) != 2:
            raise ValueError(f"matches[{i}] must be a pair (xy_a, xy_b), got {len(item)} items")
        cells = []
        for name, pts in zip(("xy_a", "xy_b"), item, strict=True):
            arr = pts.detach().cpu().numpy() if isinstance(pts, Tensor) else np.asarray(pts)
            arr = arr.astype(np.float64).reshape(-1, 2) if arr.size else np.zeros((0, 2))
            if arr.ndim != 2 or arr.shape[1] != 2:
                raise ValueError(f"matches[{i}].{name} must have shape [M, 2], got {arr.shape}")
            if not np.isfinite(arr).all():
                raise ValueError(f"matches[{i}].{name} contains non-finite coordinates")
            col = np.floor(arr[:, 0] + 0.5).astype(np.int64)
            row = np.floor(arr[:, 1] + 0.5).astype(np.int64)
            if arr.shape[0] and (
                col.min() < 0 or col.max() >= w or row.min() < 0 or row.max() >= h
            ):
                raise ValueError(
                    f"matches[{i}].{name} has points outside the {w}x{h} image "
                    f"(x in [{arr[:, 0].min():.1f}, {arr[:, 0].max():.1f}], "
                    f"y in [{arr[:, 1].min():.1f}, {arr[:, 1].max():.1f}])"
                )
            cells.append(torch.from_numpy((row // cell_size) * wc + col // cell_size))
        ca, cb = cells
        if ca.shape != cb.shape:
            raise ValueError(
                f"matches[{i}]: xy_a has {ca.shape[0]} points but xy_b has {cb.shape[0]}"
            )
        corr[i, ca, cb] = True
        has_a[i, ca] = True
        has_b[i, cb] = True
    valid = has_a[:, :, None] & has_b[:, None, :]
    return corr.to(device or "cpu"), valid.to(device or "cpu")
