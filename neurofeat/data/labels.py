"""Supervision labels: keypoints per frame, matches between frame pairs, semantic masks.

The paper makes its pseudo-labels with SuperPoint + SuperGlue (keypoints, matches) and ODISE
(semantic masks); those weights are not available here. This module gives

* a **file interface** (:class:`LabelStore`), so labels made elsewhere can be plugged in::

      <root>/keypoints/<frame:08d>.npz          xy [K, 2] float (x = column, y = row),
                                                score [K] float (optional)
      <root>/matches/<f0:08d>_<f1:08d>.npz      xy0 [M, 2], xy1 [M, 2] float, score [M] (optional)
      <root>/semantic/<frame:08d>.npz           mask [H, W] uint8/bool, 1 = geometrically
                                                unreliable (sky), 0 = reliable

  ``frame`` is the index of the frame in the sequence (the line of ECD's ``images.txt``). Files
  are written atomically and read back with ``allow_pickle=False``; every field is validated.
  Labels neurofeat makes also get ``<root>/manifest.json`` (:data:`MANIFEST`), written first
  with ``"complete": false`` and again, last, with what was written and what it was made from
  (:func:`neurofeat.training.dataset.label_source`); a store without one holds labels made
  elsewhere and is used as it is.
* a **built-in labeller without weights** (:mod:`neurofeat.data.labeller`): Shi–Tomasi corners
  (``cv2.goodFeaturesToTrack``) on the frames; matches verified by ground-truth geometry when
  depth and poses are known (the simulator), otherwise by SIFT descriptors + mutual nearest
  neighbours + RANSAC (``cv2.findEssentialMat`` with intrinsics, ``cv2.findFundamentalMat``
  without). The semantic label is the simulator's sky mask or a mask the user supplies.
"""

from __future__ import annotations

import json
import re
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from neurofeat.atomic import atomic_savez, atomic_write_text

from .events import DatasetFormatError

__all__ = ["MANIFEST", "KeypointLabels", "LabelStore", "MatchLabels"]

MANIFEST = "manifest.json"
"""The file in a label folder that records what neurofeat's labeller wrote and from what."""


def _as_xy(name: str, value: np.ndarray) -> np.ndarray:
    arr = np.asarray(value)
    if arr.dtype.kind not in "fiu":
        raise TypeError(f"{name} must be numeric, got dtype {arr.dtype}")
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{name} must have shape [N, 2] (x = column, y = row), got {arr.shape}")
    arr = arr.astype(np.float32)
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains non-finite coordinates")
    return arr


def _as_score(name: str, value: np.ndarray | None, n: int) -> np.ndarray | None:
    if value is None:
        return None
    arr = np.asarray(value)
    if arr.dtype.kind not in "fiu" or arr.shape != (n,):
        raise ValueError(
            f"{name} must be a numeric array of shape [{n}], got {arr.dtype} {arr.shape}"
        )
    return arr.astype(np.float32)


@dataclass(frozen=True)
class KeypointLabels:
    """Keypoints of one frame.

    Attributes:
        xy: ``[K, 2]`` float32 pixel coordinates (x = column, y = row).
        score: ``[K]`` float32 detector scores, or None.
    """

    xy: np.ndarray
    score: np.ndarray | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "xy", _as_xy("KeypointLabels.xy", self.xy))
        object.__setattr__(
            self, "score", _as_score("KeypointLabels.score", self.score, len(self.xy))
        )

    def __len__(self) -> int:
        return len(self.xy)


@dataclass(frozen=True)
class MatchLabels:
    """Correspondences between frames ``frame0`` and ``frame1``.

    Attributes:
        frame0, frame1: frame indices.
        xy0, xy1: ``[M, 2]`` float32 matched pixel coordinates (x = column, y = row).
        score: ``[M]`` float32 match confidences, or None.
    """

    frame0: int
    frame1: int
    xy0: np.ndarray
    xy1: np.ndarray
    score: np.ndarray | None = None

    def __post_init__(self) -> None:
        for name in ("frame0", "frame1"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
                raise ValueError(
                    f"MatchLabels.{name} must be a non-negative integer, got {value!r}"
                )
            object.__setattr__(self, name, int(value))
        xy0, xy1 = _as_xy("MatchLabels.xy0", self.xy0), _as_xy("MatchLabels.xy1", self.xy1)
        if len(xy0) != len(xy1):
            raise ValueError(f"MatchLabels.xy0 has {len(xy0)} points but xy1 has {len(xy1)}")
        object.__setattr__(self, "xy0", xy0)
        object.__setattr__(self, "xy1", xy1)
        object.__setattr__(self, "score", _as_score("MatchLabels.score", self.score, len(xy0)))

    def __len__(self) -> int:
        return len(self.xy0)


# ----- storage ----------------------------------------------------------------------------------
def _check_frame(name: str, value: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
        raise ValueError(f"{name} must be a non-negative integer frame index, got {value!r}")
    return int(value)


class LabelStore:
    """Labels of one sequence, one ``.npz`` file per frame or pair (layout in the module doc).

    Args:
        root: the label folder (created on the first save).
        image_hw: ``(height, width)``; when given, loaded keypoints must lie inside the image
            and masks must have this size.
    """

    def __init__(self, root: str | Path, image_hw: tuple[int, int] | None = None) -> None:
        self.root = Path(root)
        self.image_hw = None if image_hw is None else (int(image_hw[0]), int(image_hw[1]))

    def __repr__(self) -> str:
        return f"LabelStore({str(self.root)!r}, image_hw={self.image_hw})"

    def keypoints_path(self, frame: int) -> Path:
        return self.root / "keypoints" / f"{_check_frame('frame', frame):08d}.npz"

    def matches_path(self, frame0: int, frame1: int) -> Path:
        f0, f1 = _check_frame("frame0", frame0), _check_frame("frame1", frame1)
        return self.root / "matches" / f"{f0:08d}_{f1:08d}.npz"

    def semantic_path(self, frame: int) -> Path:
        return self.root / "semantic" / f"{_check_frame('frame', frame):08d}.npz"

    @property
    def manifest_path(self) -> Path:
        return self.root / MANIFEST

    def read_manifest(self) -> dict | None:
        """The store's manifest, or None when it has none (labels made elsewhere, or none)."""
        path = self.manifest_path
        if not path.is_file():
            return None
        try:
            doc = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
            raise DatasetFormatError(
                f"{path}: not a readable label manifest ({err}); delete the folder to relabel"
            ) from None
        if not isinstance(doc, dict):
            raise DatasetFormatError(f"{path}: a label manifest must be a JSON object")
        return doc

    def write_manifest(self, doc: dict) -> Path:
        return atomic_write_text(self.manifest_path, json.dumps(doc, indent=1) + "\n")

    def clear(self) -> None:
        """Remove the manifest, then every label file (and temporary) of the three folders."""
        self.manifest_path.unlink(missing_ok=True)
        for folder in ("keypoints", "matches", "semantic"):
            base = self.root / folder
            if base.is_dir():
                for path in base.iterdir():
                    if path.suffix in (".npz", ".tmp") and path.is_file():
                        path.unlink()

    # -- writing
    def save_keypoints(self, frame: int, labels: KeypointLabels) -> Path:
        arrays = {"xy": labels.xy}
        if labels.score is not None:
            arrays["score"] = labels.score
        return atomic_savez(self.keypoints_path(frame), **arrays)

    def save_matches(self, labels: MatchLabels) -> Path:
        arrays = {"xy0": labels.xy0, "xy1": labels.xy1}
        if labels.score is not None:
            arrays["score"] = labels.score
        return atomic_savez(self.matches_path(labels.frame0, labels.frame1), **arrays)

    def save_semantic(self, frame: int, mask: np.ndarray) -> Path:
        """Save a binary mask (True/1 = geometrically unreliable, e.g. sky)."""
        mask = np.asarray(mask)
        if mask.ndim != 2 or not np.isin(mask, (0, 1)).all():
            raise ValueError(
                f"semantic mask must be a binary [H, W] array, got {mask.dtype} {mask.shape}"
            )
        return atomic_savez(self.semantic_path(frame), mask=mask.astype(np.uint8))

    # -- reading
    def _load(self, path: Path, required: tuple[str, ...], optional: tuple[str, ...]) -> dict:
        if not path.is_file():
            raise FileNotFoundError(f"{path}: label file not found")
        try:
            with np.load(path, allow_pickle=False) as data:
                keys = set(data.files)
                missing = [k for k in required if k not in keys]
                if missing:
                    raise DatasetFormatError(
                        f"{path}: missing field(s) {missing}; expected {list(required)}"
                        + (f" and optionally {list(optional)}" if optional else "")
                        + f", found {sorted(keys)}"
                    )
                return {k: data[k] for k in (*required, *optional) if k in keys}
        except (zipfile.BadZipFile, OSError, EOFError) as err:
            raise DatasetFormatError(f"{path}: not a readable .npz file ({err})") from None
        except ValueError as err:  # object arrays refused by allow_pickle=False, bad headers
            raise DatasetFormatError(f"{path}: invalid array data ({err})") from None

    def _check_inside(self, path: Path, field: str, xy: np.ndarray) -> None:
        if self.image_hw is None or len(xy) == 0:
            return
        height, width = self.image_hw
        bad = (
            (xy[:, 0] < -0.5)
            | (xy[:, 0] > width - 0.5)
            | (xy[:, 1] < -0.5)
            | (xy[:, 1] > height - 0.5)
        )
        if bad.any():
            i = int(np.argmax(bad))
            raise DatasetFormatError(
                f"{path}: field '{field}' row {i} = {xy[i].tolist()} lies outside the "
                f"{width}x{height} image"
            )

    def _convert(self, path: Path, build, **fields):
        try:
            return build(**fields)
        except (TypeError, ValueError) as err:
            raise DatasetFormatError(f"{path}: {err}") from None

    def load_keypoints(self, frame: int) -> KeypointLabels:
        path = self.keypoints_path(frame)
        data = self._load(path, ("xy",), ("score",))
        labels = self._convert(path, KeypointLabels, xy=data["xy"], score=data.get("score"))
        self._check_inside(path, "xy", labels.xy)
        return labels

    def load_matches(self, frame0: int, frame1: int) -> MatchLabels:
        path = self.matches_path(frame0, frame1)
        data = self._load(path, ("xy0", "xy1"), ("score",))
        labels = self._convert(
            path, MatchLabels, frame0=frame0, frame1=frame1,
            xy0=data["xy0"], xy1=data["xy1"], score=data.get("score"),
        )  # fmt: skip
        self._check_inside(path, "xy0", labels.xy0)
        self._check_inside(path, "xy1", labels.xy1)
        return labels

    def load_semantic(self, frame: int) -> np.ndarray:
        """``[H, W]`` bool mask, True = geometrically unreliable."""
        path = self.semantic_path(frame)
        mask = self._load(path, ("mask",), ())["mask"]
        if mask.ndim != 2 or mask.dtype.kind not in "biu" or not np.isin(mask, (0, 1)).all():
            raise DatasetFormatError(
                f"{path}: field 'mask' must be a binary [H, W] array, got {mask.dtype} {mask.shape}"
            )
        if self.image_hw is not None and mask.shape != self.image_hw:
            raise DatasetFormatError(
                f"{path}: field 'mask' has shape {mask.shape}, expected {self.image_hw}"
            )
        return mask.astype(bool)

    # -- listing
    def _indices(self, folder: str, pattern: str) -> list[tuple[int, ...]]:
        base = self.root / folder
        if not base.is_dir():
            return []
        regex = re.compile(pattern)
        found = []
        for path in base.iterdir():
            match = regex.fullmatch(path.name)
            if match:
                found.append(tuple(int(g) for g in match.groups()))
        return sorted(found)

    def keypoint_frames(self) -> list[int]:
        return [i for (i,) in self._indices("keypoints", r"(\d{8})\.npz")]

    def match_pairs(self) -> list[tuple[int, int]]:
        return [(a, b) for a, b in self._indices("matches", r"(\d{8})_(\d{8})\.npz")]

    def semantic_frames(self) -> list[int]:
        return [i for (i,) in self._indices("semantic", r"(\d{8})\.npz")]
