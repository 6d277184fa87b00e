"""Training samples from event sequences: MCTS pairs at frame times with their labels.

A :class:`SequenceSource` holds what training needs from one sequence -- simulated
(:func:`SequenceSource.from_simulated`) or a folder on disk (:func:`SequenceSource.from_folder`:
ECD or EDS layout, detected; EDS frames resampled into the event camera): the frame times, the
grayscale frames (for labelling), the events of the MCTS window before every frame, and, where
known, poses, depth and sky masks.

Labels come from a :class:`neurofeat.data.LabelStore` folder: either made elsewhere and stored in
that layout (the paper's SuperPoint/SuperGlue/ODISE labels), or made here by
:func:`label_source` with the weight-free :class:`neurofeat.data.ClassicalLabeller`
(geometrically verified matches where depth and poses exist, RANSAC otherwise; the sky mask as the
semantic label).

:class:`PairDataset` item ``k`` is the ``k``-th labelled frame pair ``(a, b)``:

* ``mcts_a``, ``mcts_b``: ``[10, h, w]`` float32 MCTS at the two frame times (event noise
  applied to the events first), centre-cropped to ``h x w`` (multiples of 40);
* ``keypoints_a/b``: ``[h, w]`` float32 keypoint maps (> 0 at a label keypoint, value = score);
* ``valid_a/b``: ``[h, w]`` bool, pixels with a source inside the frame after the homography;
* ``semantic_a/b``: ``[h, w]`` float32 semantic targets (1 = geometrically unreliable) and
  ``semantic_valid_a/b``, False where a frame has no semantic label;
* ``match_xy_a``, ``match_xy_b``: ``[M, 2]`` float32 matched points (x, y) in the two views.

Each view gets its own random homography (inputs and labels warped together). The randomness of
item ``k`` in epoch ``e`` is ``numpy.random.default_rng([seed, e, k])``, so an item is the same
whatever process, worker or resume produced it. :func:`collate_pairs` stacks items and builds the
descriptor-loss correspondences of :func:`neurofeat.training.losses.correspondence_from_matches`.
"""

from __future__ import annotations

import copy
import hashlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from neurofeat.data import (
    CameraIntrinsics,
    ClassicalLabeller,
    ECDSequence,
    EDSSequence,
    EventChunk,
    LabelStore,
    SimulatedSequence,
    UnsupportedSequenceError,
    concatenate_events,
    open_sequence,
)
from neurofeat.data.labeller import LABELLER_VERSION
from neurofeat.input.crop import check_size, crop_offset, valid_crop_size
from neurofeat.input.mcts import DEFAULT_WINDOWS_MS, window_surface
from neurofeat.training.augment import (
    EventNoiseConfig,
    HomographyConfig,
    apply_event_noise,
    sample_homography,
    warp_image,
    warp_points,
)
from neurofeat.training.losses import correspondence_from_matches
from neurofeat.training.runlock import run_lock

__all__ = [
    "DatasetConfig",
    "PairDataset",
    "SequenceSource",
    "collate_pairs",
    "label_identity",
    "label_source",
]

MCTS_CHANNELS = 2 * len(DEFAULT_WINDOWS_MS)
#: Events older than the longest MCTS window (100 ms) contribute 0 to the surface.
WINDOW_US = int(max(DEFAULT_WINDOWS_MS) * 1000)


@dataclass
class SequenceSource:
    """One sequence's training material.

    Attributes:
        name: label used in messages and logs.
        intrinsics: the camera (sensor size included).
        frame_t_us: ``[F]`` int64 frame times.
        frames: ``[F, H, W]`` uint8 grayscale frames (labelling input).
        windows: per frame, the events in ``[t - 100 ms, t]`` (all that its MCTS depends on).
        frame_poses: camera-to-world ``(R_wc [3, 3], t_wc [3])`` per frame, or None.
        depths: ``[F, H, W]`` float32 z-depth, or None.
        sky_masks: ``[F, H, W]`` bool (True = sky / unreliable), or None.
    """

    name: str
    intrinsics: CameraIntrinsics
    frame_t_us: np.ndarray
    frames: np.ndarray
    windows: list[EventChunk] = field(repr=False)
    frame_poses: list[tuple[np.ndarray, np.ndarray]] | None = field(default=None, repr=False)
    depths: np.ndarray | None = field(default=None, repr=False)
    sky_masks: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        n = len(self.frame_t_us)
        h, w = self.intrinsics.height, self.intrinsics.width
        if self.frames.shape != (n, h, w) or self.frames.dtype != np.uint8:
            raise ValueError(
                f"source {self.name!r}: frames must be uint8 [{n}, {h}, {w}], got "
                f"{self.frames.dtype} {self.frames.shape}"
            )
        if len(self.windows) != n:
            raise ValueError(f"source {self.name!r}: {len(self.windows)} event windows, {n} frames")
        for label, arr in (("depths", self.depths), ("sky_masks", self.sky_masks)):
            if arr is not None and arr.shape != (n, h, w):
                raise ValueError(
                    f"source {self.name!r}: {label} must be [{n}, {h}, {w}], got {arr.shape}"
                )
        if self.frame_poses is not None and len(self.frame_poses) != n:
            raise ValueError(f"source {self.name!r}: {len(self.frame_poses)} poses, {n} frames")

    @property
    def height(self) -> int:
        return self.intrinsics.height

    @property
    def width(self) -> int:
        return self.intrinsics.width

    @property
    def num_frames(self) -> int:
        return len(self.frame_t_us)

    @classmethod
    def from_simulated(cls, sequence: SimulatedSequence, name: str = "simulated") -> SequenceSource:
        """A source from :func:`neurofeat.data.simulate` output (depth, poses and sky included)."""
        if not isinstance(sequence, SimulatedSequence):
            raise TypeError(f"sequence must be a SimulatedSequence, got {type(sequence).__name__}")
        ev = sequence.events
        windows = [ev.between(int(t) - WINDOW_US, int(t) + 1) for t in sequence.frame_t_us]
        rot = sequence.frame_poses.rotation_matrices
        poses = [(rot[i], sequence.frame_poses.position[i]) for i in range(len(rot))]
        return cls(
            name, sequence.intrinsics, sequence.frame_t_us.astype(np.int64), sequence.frames,
            windows, poses, sequence.depths, sequence.sky_masks,
        )  # fmt: skip

    @classmethod
    def from_ecd(cls, root: str | Path, *, width: int = 240, height: int = 180) -> SequenceSource:
        """A source from an ECD-layout folder (events streamed once; depth/sky if present)."""
        return cls.from_sequence(ECDSequence(root, width=width, height=height))

    @classmethod
    def from_folder(
        cls,
        root: str | Path,
        *,
        ecd_sensor_hw: tuple[int, int] = (180, 240),
        calibration: str | Path | None = None,
    ) -> SequenceSource:
        """A source from an ECD or EDS folder (layout detected by
        :func:`neurofeat.data.open_sequence`; ``ecd_sensor_hw`` is ``(height, width)``).

        Raises:
            UnsupportedSequenceError: TUM-VIE or DSEC, whose frames come from separate cameras
                that cannot be resampled into the event camera without depth.
        """
        seq = open_sequence(
            root, calibration=calibration, ecd_sensor_hw=ecd_sensor_hw, purpose="training"
        )
        if not isinstance(seq, (ECDSequence, EDSSequence)):
            raise UnsupportedSequenceError(
                f"{seq.root} is a TUM-VIE sequence: its frames come from separate cameras with a "
                "baseline, so frame labels cannot be moved to its events without depth "
                "(training takes ECD or EDS folders)"
            )
        return cls.from_sequence(seq)

    @classmethod
    def from_sequence(cls, seq: ECDSequence | EDSSequence) -> SequenceSource:
        """A source from a reader with frames in the event camera's grid (events streamed once;
        depth/sky if present). Its name is the folder's."""
        if not seq.has_frames:
            raise FileNotFoundError(
                f"{seq.root}: no frames (EDS: images/ and images_timestamps.txt); training labels "
                "are made from them"
            )
        t_frames = seq.frame_t_us.astype(np.int64)
        if len(t_frames) == 0:
            raise ValueError(f"{seq.root}: no frames listed")
        parts: list[list[EventChunk]] = [[] for _ in t_frames]
        lo_all, hi_all = t_frames - WINDOW_US, t_frames + 1
        for chunk in seq.iter_events():
            if len(chunk) == 0:
                continue
            t0, t1 = int(chunk.t[0]), int(chunk.t[-1])
            for k in np.flatnonzero((hi_all > t0) & (lo_all <= t1)):
                parts[k].append(chunk.between(int(lo_all[k]), int(hi_all[k])))
        windows = [concatenate_events(p) for p in parts]
        frames = np.stack([seq.frame(i) for i in range(seq.num_frames)])
        poses = depths = None
        if seq.has_depth:
            gt = seq.groundtruth.interpolate(t_frames)
            rot = gt.rotation_matrices
            poses = [(rot[i], gt.position[i]) for i in range(len(rot))]
            depths = np.stack([seq.depth(i) for i in range(seq.num_frames)])
        sky = None
        if seq.has_sky_masks:
            sky = np.stack([seq.sky_mask(i) for i in range(seq.num_frames)])
        return cls(seq.root.name, seq.calibration, t_frames, frames, windows, poses, depths, sky)


LABEL_LOCK_WAIT_S = 1800.0
"""How long a labelling run waits for another process labelling the same folder."""


def label_identity(source: SequenceSource, labeller: ClassicalLabeller) -> dict[str, Any]:
    """What labels are made from: the labeller (version, settings) and a SHA-256 of the source's
    frames, frame times, camera, poses, depths and sky masks (not its name: a sequence keeps its
    labels under another name, and two runs' settings that change the frames never share them)."""
    digest = hashlib.sha256(repr(source.intrinsics).encode())
    for arr in (source.frame_t_us, source.frames, source.depths, source.sky_masks):
        digest.update(b"-" if arr is None else np.ascontiguousarray(arr).tobytes())
    for rotation, translation in source.frame_poses or ():
        digest.update(np.asarray(rotation, np.float64).tobytes())
        digest.update(np.asarray(translation, np.float64).tobytes())
    return {"writer": "neurofeat", "labeller": type(labeller).__name__,
            "labeller_version": LABELLER_VERSION, "labeller_config": repr(labeller.config),
            "source_sha256": digest.hexdigest(), "frames": len(source.frame_t_us)}  # fmt: skip


def label_source(
    source: SequenceSource,
    store: LabelStore,
    labeller: ClassicalLabeller | None = None,
    *,
    overwrite: bool = False,
) -> dict[str, int]:
    """Write the built-in labels of ``source`` into ``store``, unless it holds them already.

    Geometric matches (:func:`neurofeat.data.match_by_geometry`) when the source has depth and
    poses, RANSAC matches otherwise; the sky masks become the semantic labels.

    The store's manifest (:data:`neurofeat.data.labels.MANIFEST`) decides: labels whose
    complete manifest records this :func:`label_identity` and exactly the files present are
    kept; an incomplete manifest (a labelling that was killed), another identity (other
    simulator settings, another labeller version) or missing / extra files mean the store is
    cleared and relabelled. A store with label files and no manifest holds labels made
    elsewhere (the file interface of :class:`~neurofeat.data.LabelStore`): they are used as
    they are. ``overwrite`` relabels in every case. The store is locked while this runs, so
    concurrent runs never label one folder at once: the second waits for the first (up to
    ``LABEL_LOCK_WAIT_S``, then :class:`~neurofeat.training.runlock.RunLockedError`) and then
    finds its labels.

    Returns:
        The labeller's counts, or ``{}`` when existing labels were kept.
    """
    labeller = labeller or ClassicalLabeller()
    identity = label_identity(source, labeller)
    with run_lock(store.root, what="labelling run", wait_s=LABEL_LOCK_WAIT_S):
        manifest = store.read_manifest()
        present = _label_files(store)
        if not overwrite:
            if manifest is None and present["keypoint_frames"] and present["match_pairs"]:
                return {}  # labels made elsewhere
            if manifest == {**identity, "complete": True, **present}:
                return {}
        store.clear()
        store.write_manifest({**identity, "complete": False})
        geometric = source.frame_poses is not None and source.depths is not None
        counts = labeller.label(
            store,
            list(source.frames),
            intrinsics=source.intrinsics,
            poses=source.frame_poses if geometric else None,
            depths=list(source.depths) if geometric else None,
            semantic_masks=None if source.sky_masks is None else list(source.sky_masks),
        )
        store.write_manifest({**identity, "complete": True, **_label_files(store)})
    return counts


def _label_files(store: LabelStore) -> dict[str, list]:
    """The label files a store holds, as its manifest records them (JSON lists)."""
    return {
        "keypoint_frames": store.keypoint_frames(),
        "match_pairs": [list(p) for p in store.match_pairs()],
        "semantic_frames": store.semantic_frames(),
    }


@dataclass(frozen=True)
class DatasetConfig:
    """How :class:`PairDataset` turns sources into samples.

    Attributes:
        crop: ``(h, w)`` network input size (multiples of 40), centre-cropped from the sensor
            frame; None = the largest valid crop (ECD 180x240 -> 160x240).
        homography: random homography ranges, or None for no homographic augmentation.
        event_noise: event-level noise, or None for none.
        random_crop: place each view's crop uniformly at random inside the frame instead of
            centring it (training on small crops of a larger sensor: more variety, cheaper
            steps; the network is fully convolutional, so it runs at any multiple of 40 later).
        seed: base seed of the per-item randomness.
    """

    crop: tuple[int, int] | None = None
    homography: HomographyConfig | None = field(default_factory=HomographyConfig)
    event_noise: EventNoiseConfig | None = field(default_factory=EventNoiseConfig)
    random_crop: bool = False
    seed: int = 0

    def __post_init__(self) -> None:
        if self.crop is not None:
            if len(self.crop) != 2:
                raise ValueError(f"DatasetConfig.crop must be (height, width), got {self.crop!r}")
            check_size(int(self.crop[0]), int(self.crop[1]), what="DatasetConfig.crop")
        if self.homography is not None and not isinstance(self.homography, HomographyConfig):
            raise TypeError("DatasetConfig.homography must be a HomographyConfig or None")
        if self.event_noise is not None and not isinstance(self.event_noise, EventNoiseConfig):
            raise TypeError("DatasetConfig.event_noise must be an EventNoiseConfig or None")

    @classmethod
    def no_augmentation(cls, crop: tuple[int, int] | None = None, seed: int = 0) -> DatasetConfig:
        """Plain samples: no homography, no event noise."""
        return cls(crop=crop, homography=None, event_noise=None, seed=seed)


@dataclass
class _Labels:
    keypoints: dict[int, tuple[np.ndarray, np.ndarray]]
    semantic: dict[int, np.ndarray]
    matches: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]]


def _read_labels(store: LabelStore, source: SequenceSource) -> _Labels:
    keypoints = {}
    for f in store.keypoint_frames():
        kp = store.load_keypoints(f)
        score = np.ones(len(kp), np.float32) if kp.score is None else kp.score
        keypoints[f] = (kp.xy, np.maximum(score, 1e-6).astype(np.float32))
    semantic = {f: store.load_semantic(f) for f in store.semantic_frames()}
    matches = {}
    for a, b in store.match_pairs():
        m = store.load_matches(a, b)
        matches[(a, b)] = (m.xy0, m.xy1)
    for f in list(keypoints) + list(semantic) + [i for pair in matches for i in pair]:
        if f >= source.num_frames:
            raise ValueError(
                f"labels in {store.root} refer to frame {f}, but source {source.name!r} has "
                f"{source.num_frames} frames"
            )
    for f, mask in semantic.items():
        if mask.shape != (source.height, source.width):
            raise ValueError(
                f"{store.semantic_path(f)}: mask is {mask.shape}, the sensor is "
                f"{source.height}x{source.width}"
            )
    return _Labels(keypoints, semantic, matches)


class PairDataset(Dataset):
    """Labelled frame pairs of one or more sequences as training samples (see module doc).

    Args:
        sources: the sequences.
        stores: one label store per source (same order), already filled
            (see :func:`label_source`).
        config: crop and augmentation.

    Raises:
        ValueError: a store without match labels, labels that do not fit their source, or a
            crop larger than a sensor.
    """

    def __init__(
        self,
        sources: Sequence[SequenceSource],
        stores: Sequence[LabelStore],
        config: DatasetConfig | None = None,
    ) -> None:
        if len(sources) == 0:
            raise ValueError("sources is empty: give at least one sequence")
        if len(sources) != len(stores):
            raise ValueError(f"{len(sources)} sources but {len(stores)} label stores")
        self.config = config or DatasetConfig()
        self.sources = list(sources)
        self.labels = []
        self.items: list[tuple[int, int, int]] = []
        sizes = {(s.height, s.width) for s in self.sources}
        if self.config.crop is None:
            crops = {valid_crop_size(h, w) for h, w in sizes}
            self.crop = (min(c[0] for c in crops), min(c[1] for c in crops))
        else:
            self.crop = (int(self.config.crop[0]), int(self.config.crop[1]))
        for s_idx, (source, store) in enumerate(zip(self.sources, stores, strict=True)):
            if not isinstance(source, SequenceSource):
                raise TypeError(f"sources[{s_idx}] must be a SequenceSource")
            if self.crop[0] > source.height or self.crop[1] > source.width:
                raise ValueError(
                    f"crop {self.crop[0]}x{self.crop[1]} is larger than source {source.name!r} "
                    f"({source.height}x{source.width})"
                )
            labels = _read_labels(store, source)
            if not labels.matches:
                raise ValueError(
                    f"label store {store.root} has no match labels (matches/*.npz); label the "
                    "sequence first (neurofeat.training.dataset.label_source)"
                )
            self.labels.append(labels)
            self.items.extend((s_idx, a, b) for a, b in sorted(labels.matches))
        self.epoch = 0

    def __len__(self) -> int:
        return len(self.items)

    def set_epoch(self, epoch: int) -> None:
        """Select the augmentation draws of ``epoch`` (call before each epoch)."""
        self.epoch = int(epoch)

    def _view(
        self, s_idx: int, frame: int, rng: np.random.Generator
    ) -> tuple[dict[str, torch.Tensor], np.ndarray, np.ndarray]:
        """One view: tensors, the full-frame -> sample homography, its validity map."""
        source, labels, cfg = self.sources[s_idx], self.labels[s_idx], self.config
        h_full, w_full = source.height, source.width
        t_ref = int(source.frame_t_us[frame])
        events = source.windows[frame]
        if cfg.event_noise is not None:
            events = apply_event_noise(
                events, cfg.event_noise, h_full, w_full, rng, t_ref - WINDOW_US, t_ref
            )
        surface = window_surface(events, t_ref, h_full, w_full)
        return sample_view(
            surface, self.crop, cfg, rng, labels.keypoints.get(frame), labels.semantic.get(frame)
        )

    def __getitem__(self, index: int) -> dict[str, Any]:
        if not 0 <= index < len(self.items):
            raise IndexError(f"index {index} out of range for {len(self.items)} pairs")
        s_idx, a, b = self.items[index]
        rng = np.random.default_rng([int(self.config.seed), self.epoch, int(index)])
        view_a, hom_a, valid_a = self._view(s_idx, a, rng)
        view_b, hom_b, valid_b = self._view(s_idx, b, rng)
        xy0, xy1 = self.labels[s_idx].matches[(a, b)]
        return pair_item(view_a, view_b, xy0, xy1, (hom_a, hom_b), (valid_a, valid_b), index)

    def calibration_batches(self, count: int, batch_size: int = 2) -> list[torch.Tensor]:
        """MCTS batches ``[B, 10, h, w]`` of the first ``count`` views, without augmentation
        (for :func:`neurofeat.models.convert_to_snn`)."""
        return plain_view_batches(self, count, batch_size)


def sample_view(
    surface: np.ndarray,
    crop: tuple[int, int],
    config: DatasetConfig,
    rng: np.random.Generator,
    keypoints: tuple[np.ndarray, np.ndarray] | None = None,
    semantic: np.ndarray | None = None,
) -> tuple[dict[str, torch.Tensor], np.ndarray, np.ndarray]:
    """One training view from a full-frame MCTS and its labels: crop (centred, or placed at
    random with ``config.random_crop``), then ``config.homography``; labels move with it.

    Args:
        surface: ``[10, H, W]`` float32 MCTS of the whole sensor frame.
        crop: ``(h, w)`` of the sample (fits inside ``H x W``).
        config: crop placement and homography (``event_noise`` acts on events, before this).
        rng: the item's generator (drawn from: crop offsets, then the homography).
        keypoints: full-frame ``(xy [N, 2], score [N])`` of the keypoint label, or None.
        semantic: full-frame ``[H, W]`` semantic mask, or None (``semantic_valid`` all False).

    Returns:
        ``(view, full_to_sample, valid)``: the tensors ``mcts``, ``keypoints`` (``[h, w]``, the
        score at each label keypoint that lands inside, 0 elsewhere), ``valid``, ``semantic``,
        ``semantic_valid``; the ``[3, 3]`` full-frame -> sample homography; ``valid`` as numpy.
    """
    h_full, w_full = surface.shape[-2:]
    h, w = crop
    if config.random_crop:
        x_off = int(rng.integers(0, w_full - w + 1))
        y_off = int(rng.integers(0, h_full - h + 1))
    else:
        x_off, y_off = crop_offset((h_full, w_full), (h, w))
    shift = np.array([[1.0, 0, -x_off], [0, 1.0, -y_off], [0, 0, 1.0]])
    hom = (
        np.eye(3) if config.homography is None else sample_homography(h, w, config.homography, rng)
    )
    full_to_sample = hom @ shift
    x = torch.from_numpy(np.ascontiguousarray(surface[:, y_off : y_off + h, x_off : x_off + w]))
    sem = torch.zeros(1, h, w)
    has_sem = semantic is not None
    if semantic is not None:
        mask = semantic[y_off : y_off + h, x_off : x_off + w]
        sem = torch.from_numpy(mask.astype(np.float32))[None]
    if config.homography is not None:
        x, valid = warp_image(x, hom, "bilinear")
        sem, _ = warp_image(sem, hom, "nearest")
    else:
        valid = torch.ones(h, w, dtype=torch.bool)
    kp_map = np.zeros((h, w), np.float32)
    if keypoints is not None:
        xy, score = keypoints
        pts = warp_points(xy, full_to_sample)
        cols, rows, ok = _pixels(pts, h, w)
        np.maximum.at(kp_map, (rows[ok], cols[ok]), score[ok])
    kp = torch.from_numpy(kp_map) * valid
    view = {
        "mcts": x.float(),
        "keypoints": kp,
        "valid": valid,
        "semantic": sem[0],
        "semantic_valid": valid & has_sem,
    }
    return view, full_to_sample, valid.numpy()


def pair_item(
    view_a: dict[str, torch.Tensor],
    view_b: dict[str, torch.Tensor],
    xy_a: np.ndarray,
    xy_b: np.ndarray,
    full_to_sample: tuple[np.ndarray, np.ndarray],
    valid: tuple[np.ndarray, np.ndarray],
    index: int,
) -> dict[str, Any]:
    """A dataset item from two :func:`sample_view` views and the full-frame matches
    ``xy_a[m] <-> xy_b[m]``: matches are moved into both samples, and kept only where both ends
    land inside and on valid pixels."""
    h, w = view_a["mcts"].shape[-2:]
    pa, pb = warp_points(xy_a, full_to_sample[0]), warp_points(xy_b, full_to_sample[1])
    ca, ra, ok_a = _pixels(pa, h, w)
    cb, rb, ok_b = _pixels(pb, h, w)
    ok = ok_a & ok_b
    ok[ok] &= valid[0][ra[ok], ca[ok]] & valid[1][rb[ok], cb[ok]]
    item: dict[str, Any] = {f"{k}_a": v for k, v in view_a.items()}
    item.update({f"{k}_b": v for k, v in view_b.items()})
    item["match_xy_a"] = torch.from_numpy(pa[ok].astype(np.float32))
    item["match_xy_b"] = torch.from_numpy(pb[ok].astype(np.float32))
    item["index"] = int(index)
    return item


def plain_view_batches(dataset: Any, count: int, batch_size: int = 2) -> list[torch.Tensor]:
    """MCTS batches ``[B, 10, h, w]`` of the first ``count`` views of a pair dataset (anything
    with ``config``, ``crop`` and ``__getitem__``), without augmentation."""
    if count < 1:
        raise ValueError(f"count must be >= 1, got {count}")
    plain = copy.copy(dataset)
    plain.config = DatasetConfig.no_augmentation(dataset.crop, dataset.config.seed)
    plain.epoch = 0
    views = []
    for k in range(min(len(dataset), (count + 1) // 2)):
        item = plain[k]
        views.extend([item["mcts_a"], item["mcts_b"]])
    views = views[:count]
    return [torch.stack(views[i : i + batch_size]) for i in range(0, len(views), batch_size)]


def _pixels(pts: np.ndarray, h: int, w: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest pixel ``(col, row)`` of points and whether it lies inside ``h x w``."""
    finite = np.isfinite(pts).all(axis=1) if len(pts) else np.zeros(0, bool)
    safe = np.where(finite[:, None], pts, -1.0) if len(pts) else np.zeros((0, 2))
    cols = np.floor(safe[:, 0] + 0.5).astype(np.int64)
    rows = np.floor(safe[:, 1] + 0.5).astype(np.int64)
    ok = finite & (cols >= 0) & (cols < w) & (rows >= 0) & (rows < h)
    return np.clip(cols, 0, w - 1), np.clip(rows, 0, h - 1), ok


def collate_pairs(items: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Stack :class:`PairDataset` items; adds ``correspondence`` and ``pair_valid``
    (bool ``[B, N, N]``, ``N = (h/8)(w/8)``) for the descriptor loss."""
    if not items:
        raise ValueError("collate_pairs needs at least one item")
    out: dict[str, Any] = {}
    for key in items[0]:
        if key in ("match_xy_a", "match_xy_b"):
            out[key] = [it[key] for it in items]
        elif key == "index":
            out[key] = torch.tensor([it[key] for it in items])
        else:
            out[key] = torch.stack([it[key] for it in items])
    h, w = out["mcts_a"].shape[-2:]
    corr, valid = correspondence_from_matches(
        [(a, b) for a, b in zip(out["match_xy_a"], out["match_xy_b"], strict=True)], (h, w)
    )
    out["correspondence"] = corr
    out["pair_valid"] = valid
    return out
