"""Training pairs from SuperEvent's prepared data, with SuperGlue's matches as the labels.

SuperEvent trains on folders that its data preparation wrote (:mod:`neurofeat.data.prepared`):
per pair ``<id0>_<id1>``, the two time surfaces and SuperGlue's output on the two grayscale
frames. :class:`PreparedPairDataset` turns them into the same items as
:class:`~neurofeat.training.dataset.PairDataset`, so the same trainer and the same loss
(:func:`~neurofeat.training.losses.pair_loss`) apply. SuperEvent's recipe
(``data/dataset.py`` of ethz-mrl/SuperEvent):

* detector targets: **every** SuperGlue keypoint of a frame, matched or not
  (``keypoints0`` on surface ``id0``, ``keypoints1`` on ``id1``), at its nearest pixel; the
  map holds SuperPoint's score (``scores0/1``) where the file has it, else 1, which the
  detector loss uses to break ties between keypoints of one 8x8 cell;
* descriptor positives: the matched pairs (``matches0 >= 0``), turned into cell
  correspondences by :func:`~neurofeat.training.losses.correspondence_from_matches`;
* crop: each view is cropped to ``DatasetConfig.crop`` (default: the largest multiple of 40
  that fits), centred, or placed at random per view with ``random_crop=True`` as SuperEvent
  does; keypoints and matches that fall outside are dropped;
* ``DatasetConfig.homography`` warps each view with its labels as on the other sources;
  ``DatasetConfig.event_noise`` does not apply (the surfaces are given, not the events);
* no semantic labels: ``semantic_valid`` is False, so the semantic term is 0.

Item ``k``'s randomness is ``numpy.random.default_rng([seed, epoch, k])``, as in ``PairDataset``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from neurofeat.data.events import DatasetFormatError
from neurofeat.data.prepared import PreparedSequence
from neurofeat.input.crop import valid_crop_size
from neurofeat.training.dataset import (
    DatasetConfig,
    pair_item,
    plain_view_batches,
    sample_view,
)

__all__ = ["PreparedPairDataset"]


class PreparedPairDataset(Dataset):
    """Every SuperGlue pair of some prepared sequences as a training sample (see module doc).

    Args:
        sequences: the sequence folders, read (:class:`~neurofeat.data.prepared.PreparedSequence`).
        config: crop and augmentation (``event_noise`` is ignored: there are no events).

    Raises:
        ValueError: no sequences, or a crop larger than a sequence's surfaces.
        DatasetFormatError: an unreadable file (the message names it), or a surface smaller
            than the crop.
    """

    def __init__(
        self, sequences: Sequence[PreparedSequence], config: DatasetConfig | None = None
    ) -> None:
        if len(sequences) == 0:
            raise ValueError("sequences is empty: give at least one prepared sequence")
        self.config = config or DatasetConfig()
        self.sequences = list(sequences)
        sizes = {}
        for s in self.sequences:
            if not isinstance(s, PreparedSequence):
                raise TypeError(f"sequences must be PreparedSequence, got {type(s).__name__}")
            sizes[s.folder] = s.surface(s.pairs[0][0]).shape[-2:]
        if self.config.crop is None:
            crops = [valid_crop_size(h, w) for h, w in sizes.values()]
            self.crop = (min(c[0] for c in crops), min(c[1] for c in crops))
        else:
            self.crop = (int(self.config.crop[0]), int(self.config.crop[1]))
        for folder, (h, w) in sizes.items():
            if self.crop[0] > h or self.crop[1] > w:
                raise ValueError(
                    f"crop {self.crop[0]}x{self.crop[1]} is larger than the {h}x{w} time "
                    f"surfaces of {folder}"
                )
        self.items: list[tuple[int, str, str]] = [
            (k, id0, id1) for k, s in enumerate(self.sequences) for id0, id1 in s.pairs
        ]
        self.epoch = 0

    def __len__(self) -> int:
        return len(self.items)

    def set_epoch(self, epoch: int) -> None:
        """Select the augmentation draws of ``epoch`` (call before each epoch)."""
        self.epoch = int(epoch)

    def _surface(self, seq: PreparedSequence, image_id: str) -> np.ndarray:
        surface = seq.surface(image_id)
        h, w = surface.shape[-2:]
        if self.crop[0] > h or self.crop[1] > w:
            raise DatasetFormatError(
                f"{seq.surface_path(image_id)}: a {h}x{w} surface is smaller than the "
                f"{self.crop[0]}x{self.crop[1]} crop"
            )
        return surface

    def __getitem__(self, index: int) -> dict[str, Any]:
        if not 0 <= index < len(self.items):
            raise IndexError(f"index {index} out of range for {len(self.items)} pairs")
        k, id0, id1 = self.items[index]
        seq = self.sequences[k]
        sg = seq.matches(id0, id1)
        rng = np.random.default_rng([int(self.config.seed), self.epoch, int(index)])
        views = []
        for image_id, xy, score in ((id0, sg.keypoints0, sg.scores0),
                                    (id1, sg.keypoints1, sg.scores1)):  # fmt: skip
            score = np.ones(len(xy), np.float32) if score is None else np.maximum(score, 1e-6)
            surface = self._surface(seq, image_id)
            views.append(sample_view(surface, self.crop, self.config, rng, (xy, score)))
        (view_a, hom_a, valid_a), (view_b, hom_b, valid_b) = views
        pairs = sg.pairs()
        xy_a, xy_b = sg.keypoints0[pairs[:, 0]], sg.keypoints1[pairs[:, 1]]
        return pair_item(view_a, view_b, xy_a, xy_b, (hom_a, hom_b), (valid_a, valid_b), index)

    def calibration_batches(self, count: int, batch_size: int = 2) -> list[torch.Tensor]:
        """MCTS batches ``[B, 10, h, w]`` of the first ``count`` views, centre-cropped without
        augmentation (for :func:`neurofeat.models.convert_to_snn`)."""
        return plain_view_batches(self, count, batch_size)

    def __repr__(self) -> str:
        return (
            f"PreparedPairDataset(sequences={len(self.sequences)}, pairs={len(self)}, "
            f"crop={self.crop[0]}x{self.crop[1]})"
        )
