"""E-S2Feat ANN: parameter budget, semantic outputs, Eq. (9) modulation and Eq. (10) fusion."""

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from neurofeat.models import ES2Feat, build_model, parameter_breakdown

from .inputs import mcts_like


@pytest.fixture(scope="module")
def ann() -> ES2Feat:
    return build_model("ann")


_COMMON_PARTS = {
    "backbone": 617_856,
    "fpn": 243_328,
    "detector": 312_515,
    "descriptor": 361_984,
    "semantic_attention": 37_571,
    "semantic_fusion": 765_969,
}


def _linear_gmac(model: nn.Module, hw: tuple[int, int]) -> float:
    import energy

    report = energy.profile(model, torch.zeros(1, 10, *hw))
    layers = report.layers
    return float(layers[layers["category"] == "linear"]["macs"].sum()) / 1e9


def test_paper_variant_matches_the_papers_parameters_and_ann_cost(ann):
    # The default: parameters within 0.5 % of the paper's 2.39 M and linear-operator MACs at
    # 160x240 within 3 % of its 12.02 mJ / 4.6 pJ = 2.613 GMAC (derivation in es2feat.py).
    parts = parameter_breakdown(ann)
    assert ann.semantic == "paper" and ann.semantic_head.stride == 2
    assert parts == {**_COMMON_PARTS, "semantic_head": 55_644, "total": 2_394_867}
    assert abs(parts["total"] - 2.39e6) / 2.39e6 < 0.005
    gmac = _linear_gmac(ann, (160, 240))
    assert gmac == pytest.approx(2.634323584, abs=1e-9)
    assert abs(gmac - 12.02 / 4.6) / (12.02 / 4.6) < 0.03


def test_compact_variant_keeps_the_first_versions_architecture():
    compact = build_model("ann", semantic="compact")
    parts = parameter_breakdown(compact)
    assert parts == {**_COMMON_PARTS, "semantic_head": 58_704, "total": 2_397_927}
    assert _linear_gmac(compact, (160, 240)) == pytest.approx(2.136659584, abs=1e-9)
    with pytest.raises(ValueError, match="unknown semantic head variant 'wide'.*paper, compact"):
        ES2Feat(semantic="wide")


def test_ann_outputs_include_full_resolution_semantic_mask(ann):
    with torch.no_grad():
        out = ann(mcts_like(2))
    assert out.keys() == ["logits", "prob", "desc_raw", "desc", "semantic_logits", "semantic_prob"]
    assert out.logits.shape == (2, 65, 10, 15) and out.prob.shape == (2, 80, 120)
    assert out.desc_raw.shape == (2, 256, 10, 15) and out.desc.shape == (2, 256, 80, 120)
    assert out.semantic_logits.shape == (2, 80, 120)
    torch.testing.assert_close(out.semantic_prob, torch.sigmoid(out.semantic_logits))


def test_alpha_is_learnable_and_starts_at_half_beta_is_fixed_half(ann):
    alpha = ann.semantic_attention.alpha
    assert isinstance(alpha, nn.Parameter) and alpha.requires_grad and alpha.item() == 0.5
    assert ann.semantic_fusion.beta == 0.5
    assert "beta" not in dict(ann.named_parameters())


def _parts(model: ES2Feat, x: torch.Tensor):
    f = model.features(x)
    sem_cells = F.pixel_unshuffle(torch.sigmoid(model.semantic_head(f)), 8)
    return f, sem_cells


def test_keypoint_modulation_follows_eq9(ann):
    x = mcts_like()
    with torch.no_grad():
        out = ann(x)
        f, sem_cells = _parts(ann, x)
        w_s = ann.semantic_attention.weights(sem_cells)
        f_det = ann.detector.hidden(f)
        expected = ann.detector.classifier(f_det * (1 + 0.5 * w_s))
    assert w_s.shape == (1, 1, 10, 15) and 0 <= w_s.min() and w_s.max() <= 1
    torch.testing.assert_close(out.logits, expected)


def test_spatial_weights_can_approach_zero_so_modulation_vanishes():
    model = build_model("ann")
    with torch.no_grad():
        model.semantic_attention.map2.bn.bias.fill_(-30.0)
        x = mcts_like()
        out = model(x)
        f = model.features(x)
        unmodulated = model.detector(f)
    torch.testing.assert_close(out.logits, unmodulated)


def test_descriptor_fusion_follows_eq10(ann):
    x = mcts_like(seed=1)
    fusion = ann.semantic_fusion
    with torch.no_grad():
        out = ann(x)
        f, sem_cells = _parts(ann, x)
        d = ann.descriptor(f)
        f_sem = fusion.encode2(fusion.encode1(sem_cells))
        assert f_sem.shape == (1, 48, 10, 15)
        pooled = d.mean(dim=(2, 3))
        w_ch = torch.sigmoid(fusion.se_expand(torch.relu(fusion.se_reduce(pooled))))
        w_sp = torch.sigmoid(fusion.spatial(f_sem))
        d_m = d * w_ch[:, :, None, None] * w_sp
        expected = d + 0.5 * fusion.fuse(torch.cat([d_m, f_sem], 1))
    assert fusion.se_reduce.out_features == 256 // 8
    torch.testing.assert_close(out.desc_raw, expected)


def test_detector_and_descriptor_losses_train_the_semantic_head():
    model = build_model("ann").train()
    out = model(mcts_like(2))
    (out.logits.square().mean() + out.desc_raw.square().mean()).backward()
    grad = model.semantic_head.hidden.conv.weight.grad
    assert grad is not None and grad.abs().sum() > 0
    assert model.semantic_attention.alpha.grad is not None


def test_ann_site_names_put_relus_in_heads_and_semantic_branch(ann):
    relus = sorted(n for n, m in ann.named_modules() if isinstance(m, nn.ReLU))
    assert relus == [
        "descriptor.hidden.act",
        "detector.hidden.act",
        "semantic_attention.map1.act",
        "semantic_fusion.encode1.act",
        "semantic_fusion.encode2.act",
        "semantic_fusion.se_act",
        "semantic_head.hidden.act",
    ]
    assert sum(isinstance(m, nn.GELU) for m in ann.modules()) == 6
    assert sum(isinstance(m, nn.SiLU) for m in ann.modules()) == 32


def test_semantic_cells_are_pixel_unshuffle_laid_out_channels_last() -> None:
    from neurofeat.models.es2feat import cells_channels_last

    for shape in [(2, 1, 40, 80), (1, 3, 16, 24)]:
        x = torch.rand(*shape)
        cells = cells_channels_last(x, 8)
        assert torch.equal(cells, F.pixel_unshuffle(x, 8))
        assert cells.is_contiguous(memory_format=torch.channels_last)
