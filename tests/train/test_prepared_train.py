"""Training on SuperEvent's prepared data: SuperGlue's keypoints and matches become the detector
targets and the descriptor positives of the same loss, through the same trainer and CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from neurofeat.app.cli import main
from neurofeat.data.prepared import PreparedSequence
from neurofeat.models import build_model
from neurofeat.models.checkpoint import load_checkpoint
from neurofeat.training import DatasetConfig, PreparedPairDataset, collate_pairs, compute_loss

from ..prepared_layout import random_surface, save_sg_matches, save_time_surface

IDS = ("00000010", "00000011")
# (x, y) full-frame keypoints of a 90x130 surface pair; the centred 80x120 crop starts at
# x = y = 5, so (2, 40) and (127, 30) lie outside it.
KP0 = np.array([[10, 10], [50, 20], [2, 40], [100, 60], [60, 70], [33, 44]], np.float32)
KP1 = np.array([[12, 11], [53, 22], [99, 61], [127, 30], [20, 80]], np.float32)
M0 = np.array([0, 1, 3, 2, -1, -1])  # (0,0) (1,1) (2,3: outside in both) (3,2)


def _write(folder, h=90, w=130, scores=True):
    for sub in ("time_surfaces", "sg_matches"):
        (folder / sub).mkdir(parents=True)
    for k, i in enumerate(IDS):
        save_time_surface(folder / "time_surfaces" / f"{i}.npz", random_surface(h, w, k))
    save_sg_matches(folder / "sg_matches" / f"{IDS[0]}_{IDS[1]}.npz", KP0, KP1, M0, *IDS,
                    rng=np.random.default_rng(1), scores=scores)  # fmt: skip
    return folder


def _kept(xy, offset, crop=(80, 120)):
    p = xy - np.asarray(offset, np.float32)
    inside = (p[:, 0] >= 0) & (p[:, 0] < crop[1]) & (p[:, 1] >= 0) & (p[:, 1] < crop[0])
    return p[inside].astype(int), inside


def test_superglue_keypoints_are_the_detector_targets_after_the_crop(tmp_path):
    seq = PreparedSequence(_write(tmp_path / "seq"))
    data = PreparedPairDataset([seq], DatasetConfig.no_augmentation())
    assert data.crop == (80, 120) and len(data) == 1
    from neurofeat.training.runlock import dataset_identity

    identity = dataset_identity(data)  # what train --resume compares
    assert identity["sequences"] == ["seq"] and identity["pairs"] == 1
    assert identity["crop"] == [80, 120] and len(identity["digest"]) == 16
    item = data[0]
    sg = seq.matches(*IDS)
    for view, xy, score in (("a", KP0, sg.scores0), ("b", KP1, sg.scores1)):
        kept, inside = _kept(xy, (5, 5))
        target = item[f"keypoints_{view}"].numpy()
        expected = np.zeros((80, 120), np.float32)
        expected[kept[:, 1], kept[:, 0]] = score[inside]
        np.testing.assert_array_equal(target, expected)  # every SuperGlue keypoint, no other
        surface = seq.surface(IDS[0 if view == "a" else 1])
        np.testing.assert_array_equal(item[f"mcts_{view}"].numpy(), surface[:, 5:85, 5:125])
    # matched pairs whose both ends stay inside: (0, 0), (1, 1), (3, 2); (2, 3) leaves the crop
    np.testing.assert_array_equal(item["match_xy_a"].numpy(), KP0[[0, 1, 3]] - 5)
    np.testing.assert_array_equal(item["match_xy_b"].numpy(), KP1[[0, 1, 2]] - 5)
    assert not item["semantic_valid_a"].any()


def test_without_scores_the_targets_are_ones(tmp_path):
    seq = PreparedSequence(_write(tmp_path / "seq", scores=False))
    item = PreparedPairDataset([seq], DatasetConfig.no_augmentation())[0]
    kept, _ = _kept(KP0, (5, 5))
    target = item["keypoints_a"].numpy()
    assert (target[kept[:, 1], kept[:, 0]] == 1).all() and target.sum() == len(kept)


def test_random_crops_move_each_view_and_its_labels_together(tmp_path):
    seq = PreparedSequence(_write(tmp_path / "seq"))
    cfg = DatasetConfig(random_crop=True, homography=None, event_noise=None, seed=3)
    data = PreparedPairDataset([seq], cfg)
    offsets = set()
    for epoch in range(4):
        data.set_epoch(epoch)
        item = data[0]
        for view, image_id, xy in (("a", IDS[0], KP0), ("b", IDS[1], KP1)):
            surface = seq.surface(image_id)
            x = item[f"mcts_{view}"].numpy()
            found = [(dx, dy) for dy in range(11) for dx in range(11)
                     if np.array_equal(surface[:, dy : dy + 80, dx : dx + 120], x)]  # fmt: skip
            assert len(found) == 1
            offsets.add(found[0])
            kept, _ = _kept(xy, found[0])
            target = item[f"keypoints_{view}"].numpy()
            assert (target[kept[:, 1], kept[:, 0]] > 0).all() and (target > 0).sum() == len(kept)
    assert len(offsets) > 1


def test_the_labels_reach_the_loss(tmp_path):
    seq = PreparedSequence(_write(tmp_path / "seq"))
    item = PreparedPairDataset([seq], DatasetConfig.no_augmentation())[0]
    batch = collate_pairs([item])
    wc = 120 // 8
    cells_a = [(y // 8) * wc + x // 8 for x, y in (KP0[[0, 1, 3]] - 5).astype(int)]
    cells_b = [(y // 8) * wc + x // 8 for x, y in (KP1[[0, 1, 2]] - 5).astype(int)]
    corr = batch["correspondence"][0]
    assert corr.sum() == 3 and all(corr[i, j] for i, j in zip(cells_a, cells_b, strict=True))
    model = build_model("ann", seed=0)
    losses = compute_loss(model, batch)
    assert torch.isfinite(losses.total) and losses.desc > 0 and losses.sem == 0
    no_keypoints = dict(batch, keypoints_a=torch.zeros_like(batch["keypoints_a"]))
    assert not torch.isclose(compute_loss(model, no_keypoints).det, losses.det)


def test_train_command_trains_on_a_prepared_data_root_and_writes_a_checkpoint(tmp_path, capsys):
    root = tmp_path / "superevent_data"
    _write(root / "train" / "ddd20" / "rec1")
    _write(root / "test" / "ddd20" / "rec9", h=40, w=80)  # would refuse the 80x120 crop
    out = tmp_path / "run"
    code = main(["train", str(root), "--out", str(out), "--epochs", "1", "--batch-size", "1",
                 "--max-steps-per-epoch", "2", "--no-progress", "--init", "random"])  # fmt: skip
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "1 sequence(s), 1 SuperGlue pairs, crop 80x120" in captured.err
    assert "1 epochs on 1 pairs" in captured.out
    doc = json.loads((out / "log.json").read_text())
    assert np.isfinite(doc["epochs"][0]["total"]) and doc["epochs"][0]["steps"] == 1
    extra = load_checkpoint(out / "last.pt", build_model("ann")).extra
    assert extra["global_step"] == 1


def test_prepared_training_errors_are_one_line_exit_2(tmp_path, capsys):
    seq = _write(tmp_path / "seq")
    (seq / "time_surfaces" / f"{IDS[1]}.npz").write_bytes(b"broken")
    code = main(["train", str(seq), "--out", str(tmp_path / "o"), "--epochs", "1",
                 "--no-progress", "--init", "random"])  # fmt: skip
    err = capsys.readouterr().err  # surfaces are read when a step needs them: after the info
    errors = [line for line in err.splitlines() if "error" in line or "Traceback" in line]
    assert code == 2 and len(errors) == 1 and errors[0].startswith("neurofeat train: error: ")
    assert f"{IDS[1]}.npz: not an .npz archive" in errors[0]
    code = main(["train", str(_write(tmp_path / "seq2")), "--simulate", "1", "--out",
                 str(tmp_path / "o")])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2 and "not both in one run" in err and err.count("\n") == 1
    empty = tmp_path / "root" / "train" / "x" / "sg_matches"
    empty.mkdir(parents=True)
    (empty.parent / "time_surfaces").mkdir()
    code = main(["train", str(tmp_path / "root"), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2 and "sg_matches: no <id0>_<id1>.npz file" in err


def test_a_crop_larger_than_the_surfaces_is_refused(tmp_path):
    seq = PreparedSequence(_write(tmp_path / "seq", h=40, w=80))
    with pytest.raises(ValueError, match="crop 80x120 is larger than the 40x80 time surfaces"):
        PreparedPairDataset([seq], DatasetConfig(crop=(80, 120)))
