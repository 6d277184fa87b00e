"""Pictures of what the networks found: event frames with keypoints and matches (BGR uint8)."""

from __future__ import annotations

import numpy as np
import torch

from neurofeat.features.matching import Matches

__all__ = ["MIN_WIDTH", "draw_matches", "event_frame", "ransac_inliers"]


def event_frame(surface: torch.Tensor | np.ndarray) -> np.ndarray:
    """A BGR uint8 picture of an MCTS surface: positive events red, negative blue (10 ms window)."""
    s = surface.numpy() if isinstance(surface, torch.Tensor) else surface
    k = s.shape[0] // 2
    window = min(2, k - 1)  # the 10 ms channel of the default windows
    neg, pos = s[window], s[k + window]
    img = np.full((*neg.shape, 3), 255, dtype=np.float32)
    img[..., 1] -= 255 * np.maximum(neg, pos)
    img[..., 2] -= 255 * neg  # blue stays where negative events are
    img[..., 0] -= 255 * pos  # red stays where positive events are
    return np.clip(img, 0, 255).astype(np.uint8)


#: Colours (BGR) of the picture's parts, named in its legend.
INLIER, OUTLIER, UNCHECKED, KEYPOINT = (0, 150, 0), (0, 0, 220), (120, 120, 120), (0, 140, 255)
MIN_WIDTH = 1200
"""The picture is scaled up (nearest neighbour, a whole factor) to at least this width."""


def ransac_inliers(matches: Matches, threshold_px: float = 1.0) -> np.ndarray | None:
    """Which matches fit one fundamental matrix (OpenCV's RANSAC, ``threshold_px``), or None
    with fewer than 8 matches (too few to fit one)."""
    import cv2

    if len(matches.pairs) < 8:
        return None
    p0 = matches.xy0[matches.pairs[:, 0]].astype(np.float64)
    p1 = matches.xy1[matches.pairs[:, 1]].astype(np.float64)
    _, mask = cv2.findFundamentalMat(p0, p1, cv2.FM_RANSAC, threshold_px, 0.999, 2000)
    if mask is None:  # degenerate (e.g. all points on a line): no fit
        return np.zeros(len(matches.pairs), dtype=bool)
    return mask.ravel().astype(bool)


def draw_matches(
    surface0: torch.Tensor,
    surface1: torch.Tensor,
    matches: Matches,
    caption: str | None = None,
    threshold_px: float = 1.0,
) -> np.ndarray:
    """The two event frames side by side, scaled up to :data:`MIN_WIDTH`, keypoints as circles,
    matches as lines: RANSAC inliers of one fundamental matrix green, outliers red (grey when
    fewer than 8 matches leave nothing to fit), a legend, and ``caption`` below (BGR uint8)."""
    import cv2

    left, right = event_frame(surface0), event_frame(surface1)
    height, width = left.shape[:2]
    scale = max(1, -(-MIN_WIDTH // (2 * width)))  # a whole factor: pixels stay square
    canvas = np.concatenate([left, right], axis=1)
    canvas = cv2.resize(canvas, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)

    def at(xy: np.ndarray, dx: int) -> tuple[int, int]:  # OpenCV points are (x, y), as ours
        return int(round((xy[0] + 0.5) * scale - 0.5)) + dx * scale, int(
            round((xy[1] + 0.5) * scale - 0.5)
        )

    cv2.line(canvas, (width * scale, 0), (width * scale, height * scale), (0, 0, 0), 1)
    radius = max(2, scale + 1)
    for xy, dx in ((matches.xy0, 0), (matches.xy1, width)):
        for point in xy:
            cv2.circle(canvas, at(point, dx), radius, KEYPOINT, 1, cv2.LINE_AA)
    inliers = ransac_inliers(matches, threshold_px)
    order = np.arange(len(matches.pairs))
    if inliers is not None:
        order = np.concatenate([order[~inliers], order[inliers]])  # inliers drawn on top
    for k in order:
        i0, i1 = matches.pairs[k]
        colour = UNCHECKED if inliers is None else (INLIER if inliers[k] else OUTLIER)
        cv2.line(canvas, at(matches.xy0[i0], 0), at(matches.xy1[i1], width), colour, 1,
                 cv2.LINE_AA)  # fmt: skip
    if inliers is None:
        legend = [(UNCHECKED, f"{len(matches.pairs)} matches (fewer than 8: no RANSAC fit)")]
    else:
        n_in = int(inliers.sum())
        legend = [
            (INLIER, f"{n_in} inliers of one fundamental matrix (RANSAC, {threshold_px:g} px)"),
            (OUTLIER, f"{len(inliers) - n_in} outliers"),
        ]
    legend.append((KEYPOINT, f"keypoints: {len(matches.xy0)} left, {len(matches.xy1)} right"))
    _legend(canvas, legend)
    if caption:
        canvas = _caption(canvas, caption)
    return canvas


def _legend(canvas: np.ndarray, entries: list[tuple[tuple[int, int, int], str]]) -> None:
    """A white box at the top left with one coloured line per entry."""
    import cv2

    font, size, line = cv2.FONT_HERSHEY_SIMPLEX, 0.5, 20
    width = max(cv2.getTextSize(text, font, size, 1)[0][0] for _, text in entries) + 44
    cv2.rectangle(canvas, (4, 4), (4 + width, 10 + line * len(entries)), (255, 255, 255), -1)
    cv2.rectangle(canvas, (4, 4), (4 + width, 10 + line * len(entries)), (0, 0, 0), 1)
    for i, (colour, text) in enumerate(entries):
        y = 20 + line * i
        cv2.line(canvas, (10, y - 4), (34, y - 4), colour, 2, cv2.LINE_AA)
        cv2.putText(canvas, text, (40, y), font, size, (0, 0, 0), 1, cv2.LINE_AA)


def _caption(canvas: np.ndarray, text: str) -> np.ndarray:
    """``canvas`` with a white band below holding ``text`` (wrapped to the width)."""
    import cv2

    font, size = cv2.FONT_HERSHEY_SIMPLEX, 0.5
    lines, current = [], ""
    for word in text.split():
        trial = f"{current} {word}".strip()
        if current and cv2.getTextSize(trial, font, size, 1)[0][0] > canvas.shape[1] - 16:
            lines.append(current)
            current = word
        else:
            current = trial
    lines.append(current)
    band = np.full((12 + 20 * len(lines), canvas.shape[1], 3), 255, dtype=np.uint8)
    for i, line in enumerate(lines):
        cv2.putText(band, line, (8, 22 + 20 * i), font, size, (0, 0, 0), 1, cv2.LINE_AA)
    return np.concatenate([canvas, band], axis=0)
