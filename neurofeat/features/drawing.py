"""Pictures of what the networks found: event frames with keypoints and matches (BGR uint8)."""

from __future__ import annotations

import numpy as np
import torch

from neurofeat.features.matching import Matches

__all__ = ["draw_matches", "event_frame"]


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


def draw_matches(surface0: torch.Tensor, surface1: torch.Tensor, matches: Matches) -> np.ndarray:
    """The two event frames side by side, keypoints as circles, matches as lines (BGR uint8)."""
    import cv2

    left, right = event_frame(surface0), event_frame(surface1)
    width = left.shape[1]
    canvas = np.concatenate([left, right], axis=1)
    for xy, dx in ((matches.xy0, 0), (matches.xy1, width)):
        for x, y in xy:
            # OpenCV points are (x, y) = (column, row), as ours.
            cv2.circle(canvas, (int(round(x)) + dx, int(round(y))), 2, (0, 160, 0), 1)
    rng = np.random.default_rng(0)
    for i0, i1 in matches.pairs:
        colour = tuple(int(c) for c in rng.integers(0, 200, size=3))
        p0 = matches.xy0[i0]
        p1 = matches.xy1[i1]
        cv2.line(
            canvas,
            (int(round(p0[0])), int(round(p0[1]))),
            (int(round(p1[0])) + width, int(round(p1[1]))),
            colour,
            1,
            cv2.LINE_AA,
        )
    return canvas
