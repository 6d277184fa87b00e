"""Training the activity-gated network (issue 29): the losses are taken where its gate is open,
the recipe records the gate, and the checkpoint loads gated."""

from __future__ import annotations

import pytest
import torch

from neurofeat.models import build_model
from neurofeat.models.checkpoint import load_checkpoint
from neurofeat.training.dataset import collate_pairs
from neurofeat.training.distillation import distillation_loss
from neurofeat.training.trainer import TrainConfig, compute_loss, train


def _half_silent(batch: dict) -> dict:
    """The batch with no event in the left half of either view (80x120 crops)."""
    out = dict(batch)
    for key in ("mcts_a", "mcts_b"):
        x = batch[key].clone()
        x[..., :60] = 0
        out[key] = x
    return out


def test_a_gated_network_is_not_scored_where_its_gate_is_closed(tiny_dataset):
    batch = _half_silent(collate_pairs([tiny_dataset[0]]))
    more = dict(batch)  # keypoint labels in the silent left 32 columns (cells 0-3: closed)
    for key in ("keypoints_a", "keypoints_b"):
        kp = batch[key].clone()
        kp[:, 4::8, 4:32:8] = 1
        more[key] = kp
    gated = build_model("ann", seed=0).set_gated(True)
    plain = build_model("ann", seed=0)
    torch.manual_seed(0)
    g1, g2 = compute_loss(gated, batch), compute_loss(gated, more)
    p1, p2 = compute_loss(plain, batch), compute_loss(plain, more)
    # unmasked, such labels cost hundreds (the closed cells' dustbin logit is +1e4; the first
    # gated fine-tune logged det 321-1421)
    assert float(g1.det.detach()) < 20 and torch.isfinite(g1.total.detach())
    torch.testing.assert_close(g2.det, g1.det)  # labels where the gate is closed: no effect
    assert (
        abs(float(p2.det.detach()) - float(p1.det.detach())) > 1e-3
    )  # the ungated network is scored there


def test_distillation_over_open_cells_is_the_mean_over_those_cells():
    gen = torch.Generator().manual_seed(2)

    def outputs():
        return {
            "logits": torch.randn(2, 65, 4, 6, generator=gen),
            "desc_raw": torch.randn(2, 16, 4, 6, generator=gen),
            "semantic_logits": torch.randn(2, 32, 48, generator=gen),
        }

    student, teacher = outputs(), outputs()
    cells = torch.zeros(2, 1, 4, 6)
    cells[0, 0, 1:3, 2:5] = 1
    cells[1, 0, 0, 0] = 1
    terms = distillation_loss(student, teacher, lambda_desc=10.0, cells=cells)
    on = cells[:, 0] > 0
    log_s = torch.log_softmax(student["logits"], 1)
    log_t = torch.log_softmax(teacher["logits"], 1)
    kl = (log_t.exp() * (log_t - log_s)).sum(1)
    torch.testing.assert_close(terms.det, kl[on].mean())
    cos = torch.nn.functional.cosine_similarity(student["desc_raw"], teacher["desc_raw"], dim=1)
    torch.testing.assert_close(terms.desc, (1 - cos)[on].mean())
    pix = on.repeat_interleave(8, -2).repeat_interleave(8, -1)
    q = torch.sigmoid(teacher["semantic_logits"])
    bce = torch.nn.functional.binary_cross_entropy_with_logits
    sem = bce(student["semantic_logits"], q, reduction="none")
    sem = sem - bce(teacher["semantic_logits"], q, reduction="none")
    torch.testing.assert_close(terms.sem, sem[pix].mean())
    # all cells open: the plain means
    full = distillation_loss(student, teacher, cells=torch.ones(2, 1, 4, 6))
    torch.testing.assert_close(full.total, distillation_loss(student, teacher).total)


def test_a_gated_fine_tune_records_the_gate_and_its_checkpoint_loads_gated(tiny_dataset, tmp_path):
    config = TrainConfig(
        out_dir=str(tmp_path / "run"), model="snn", init_checkpoint="random", epochs=1,
        max_steps_per_epoch=1, D=4, sites="all", gated=True, spike_penalty=1.0,
        spike_penalty_at="active", event_free_weight=5.0,
    )  # fmt: skip
    result = train(config, tiny_dataset)
    assert result.model.gated
    assert result.history["steps"][0]["event_free"] > 0  # logged (and in steps.csv)
    loaded = load_checkpoint(result.checkpoint)
    assert loaded.recipe["gated"] is True and loaded.model.gated
    assert loaded.recipe["spike_penalty_at"] == "active"
    assert loaded.recipe["event_free_weight"] == 5.0
    again = train(TrainConfig(out_dir=str(tmp_path / "run"), model="snn", resume=True,
                              epochs=2, max_steps_per_epoch=1), tiny_dataset)  # fmt: skip
    assert again.model.gated  # resuming keeps the gate (it is in the recipe)
    with pytest.raises(ValueError, match="gated"):
        train(TrainConfig(out_dir=str(tmp_path / "run"), model="snn", resume=True, epochs=3,
                          max_steps_per_epoch=1, gated=False), tiny_dataset)  # fmt: skip
