"""Pair samples: reproducible per epoch, labels warped with the inputs, real ECD files."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from neurofeat.data import LabelStore, write_ecd_sequence
from neurofeat.training.augment import HomographyConfig, sample_homography, warp_image, warp_points
from neurofeat.training.dataset import DatasetConfig, PairDataset, SequenceSource, collate_pairs


def test_items_repeat_within_an_epoch_and_change_across_epochs(tiny_dataset):
    tiny_dataset.set_epoch(0)
    a, b = tiny_dataset[1], tiny_dataset[1]
    tiny_dataset.set_epoch(1)
    c = tiny_dataset[1]
    tiny_dataset.set_epoch(0)
    assert torch.equal(a["mcts_a"], b["mcts_a"]) and torch.equal(a["keypoints_b"], b["keypoints_b"])
    assert not torch.equal(a["mcts_a"], c["mcts_a"])


def test_homography_moves_mcts_keypoints_and_matches_together(tiny_labelled):
    source, store = tiny_labelled
    hcfg = HomographyConfig(max_rotation_deg=20, perspective=0.2)
    plain = PairDataset([source], [store], DatasetConfig.no_augmentation(crop=(80, 120), seed=5))
    warped = PairDataset(
        [source], [store], DatasetConfig(crop=(80, 120), homography=hcfg, event_noise=None, seed=5)
    )
    p, w = plain[2], warped[2]
    # Without event noise or random crops, view a's first draw is its homography.
    hom_a = sample_homography(80, 120, hcfg, np.random.default_rng([5, 0, 2]))
    expected, valid = warp_image(p["mcts_a"], hom_a)
    assert torch.allclose(w["mcts_a"], expected, atol=1e-6)
    assert torch.equal(w["valid_a"], valid)
    rows, cols = torch.nonzero(p["keypoints_a"] > 0, as_tuple=True)
    moved = warp_points(torch.stack([cols, rows], 1).numpy(), hom_a)
    inside = (moved[:, 0] > 1) & (moved[:, 0] < 118) & (moved[:, 1] > 1) & (moved[:, 1] < 78)
    hit = w["keypoints_a"] > 0
    for x, y in np.floor(moved[inside] + 0.5).astype(int)[:50]:
        assert hit[max(y - 1, 0) : y + 2, max(x - 1, 0) : x + 2].any()
    assert len(w["match_xy_a"]) > 0
    assert torch.all(
        w["valid_a"][w["match_xy_a"][:, 1].round().long(), w["match_xy_a"][:, 0].round().long()]
    )


def test_collate_marks_the_cells_of_each_match_as_corresponding(tiny_dataset):
    items = [tiny_dataset[0], tiny_dataset[3]]
    batch = collate_pairs(items)
    assert batch["mcts_a"].shape == (2, 10, 80, 120)
    assert batch["correspondence"].shape == (2, 150, 150)
    for b, item in enumerate(items):
        xa, xb = item["match_xy_a"], item["match_xy_b"]
        ia = (torch.floor(xa[:, 1] + 0.5).long() // 8) * 15 + torch.floor(
            xa[:, 0] + 0.5
        ).long() // 8
        ib = (torch.floor(xb[:, 1] + 0.5).long() // 8) * 15 + torch.floor(
            xb[:, 0] + 0.5
        ).long() // 8
        assert batch["correspondence"][b, ia, ib].all()
        assert batch["pair_valid"][b, ia, ib].all()
        assert int(batch["correspondence"][b].sum()) <= len(xa)


def test_calibration_batches_are_plain_mcts(tiny_dataset):
    batches = tiny_dataset.calibration_batches(3, batch_size=2)
    assert [tuple(b.shape) for b in batches] == [(2, 10, 80, 120), (1, 10, 80, 120)]
    assert all(float(b.min()) >= 0 and float(b.max()) <= 1 for b in batches)


def test_ecd_source_holds_the_same_windows_and_frames_as_the_simulation(tiny_sequence, tmp_path):
    root = write_ecd_sequence(tiny_sequence, tmp_path / "seq")
    sim = SequenceSource.from_simulated(tiny_sequence)
    ecd = SequenceSource.from_ecd(root, width=160, height=120)
    assert np.array_equal(ecd.frame_t_us, sim.frame_t_us)
    assert np.array_equal(ecd.frames, sim.frames)
    assert np.array_equal(ecd.sky_masks, sim.sky_masks)
    for we, ws in zip(ecd.windows, sim.windows, strict=True):
        assert (
            np.array_equal(we.t, ws.t) and np.array_equal(we.x, ws.x) and np.array_equal(we.p, ws.p)
        )
    assert ecd.depths is not None and ecd.frame_poses is not None


def test_store_without_match_labels_is_refused(tiny_labelled, tmp_path):
    source, _ = tiny_labelled
    with pytest.raises(ValueError, match="no match labels"):
        PairDataset([source], [LabelStore(tmp_path / "empty")])


def test_crop_larger_than_the_sensor_is_refused(tiny_labelled):
    source, store = tiny_labelled
    with pytest.raises(ValueError, match="larger than source"):
        PairDataset([source], [store], DatasetConfig(crop=(160, 200)))
