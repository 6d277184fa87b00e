"""SuperEvent baseline: exact structure, output semantics and input validation."""

import pytest
import torch
from torch import nn

from neurofeat.models import (
    PAFPN,
    FeatureOutputs,
    MaxViTBackbone,
    SuperEvent,
    build_model,
    check_input,
    count_parameters,
    dense_descriptors,
    keypoint_probability,
    nearest_valid_sizes,
    parameter_breakdown,
)

from .inputs import mcts_like


@pytest.fixture(scope="module")
def superevent() -> SuperEvent:
    return build_model("superevent")


def test_superevent_parameter_counts_match_public_code(superevent):
    parts = parameter_breakdown(superevent)
    assert parts == {
        "backbone": 617_856,
        "fpn": 243_328,
        "detector": 312_515,
        "descriptor": 361_984,
        "total": 1_535_683,
    }
    assert count_parameters(MaxViTBackbone()) == 617_856
    assert count_parameters(PAFPN()) == 243_328


def test_superevent_outputs_have_documented_shapes_at_80x120(superevent):
    with torch.no_grad():
        out = superevent(mcts_like(2))
    assert isinstance(out, FeatureOutputs)
    assert out.keys() == ["logits", "prob", "desc_raw", "desc"]
    assert out["logits"].shape == (2, 65, 10, 15)
    assert out["prob"].shape == (2, 80, 120)
    assert out["desc_raw"].shape == (2, 256, 10, 15)
    assert out["desc"].shape == (2, 256, 80, 120)
    assert out.semantic_logits is None and out.semantic_prob is None
    with pytest.raises(KeyError, match="semantic_prob"):
        out["semantic_prob"]


def test_keypoint_probability_is_cell_softmax_without_dustbin_shuffled_into_pixels():
    logits = torch.randn(2, 65, 3, 4)
    prob = keypoint_probability(logits)
    soft = logits.softmax(dim=1)
    assert prob.shape == (2, 24, 32)
    # pixel (row 8i + r, col 8j + c) holds class r·8 + c of cell (i, j)
    for i, j, r, c in [(0, 0, 0, 0), (1, 2, 3, 5), (2, 3, 7, 7), (0, 1, 6, 1)]:
        assert prob[1, 8 * i + r, 8 * j + c] == soft[1, r * 8 + c, i, j]
    cell_sums = prob.reshape(2, 3, 8, 4, 8).sum(dim=(2, 4))
    torch.testing.assert_close(cell_sums + soft[:, 64], torch.ones(2, 3, 4))


def test_keypoint_probability_rejects_wrong_channel_count():
    with pytest.raises(ValueError, match=r"\[B, 65, Hc, Wc\]"):
        keypoint_probability(torch.randn(1, 64, 2, 2))


def test_dense_descriptors_are_bilinear_x8_and_unit_norm():
    raw = torch.randn(1, 16, 3, 5)
    desc = dense_descriptors(raw)
    assert desc.shape == (1, 16, 24, 40)
    torch.testing.assert_close(desc.norm(dim=1), torch.ones(1, 24, 40), atol=1e-5, rtol=0)
    # the centre pixels of a cell (bilinear, align_corners=False) sit between the cell and its
    # neighbour; a constant field stays constant
    const = dense_descriptors(torch.ones(1, 4, 2, 2) * 3.0)
    torch.testing.assert_close(const, torch.full((1, 4, 16, 16), 0.5), atol=1e-6, rtol=0)


@pytest.mark.parametrize("threads", [1, 2, 3])  # 3: a thread's rows start inside an image
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_fused_dense_descriptors_equal_the_torch_ops(threads, dtype, monkeypatch):
    from neurofeat.models import descriptor_kernel
    from neurofeat.models.heads import _dense_descriptors, _dense_descriptors_op

    # Small maps split over threads too, so that the row split is exercised.
    monkeypatch.setattr(descriptor_kernel, "_VALUES_PER_THREAD", 1)
    monkeypatch.setattr(torch, "get_num_threads", lambda: threads)
    torch.manual_seed(0)
    raw = torch.randn(2, 24, 6, 4, dtype=dtype).permute(0, 1, 3, 2)  # a non-contiguous view
    raw[0, :, 1, 2] = 0.0  # a zero vector: eps keeps it 0
    raw[1, 3, 0, 0] = float("nan")  # NaN spreads to the pixels it blends into
    assert descriptor_kernel.serves_dense_descriptors(raw)
    fused = _dense_descriptors_op(raw, 8, 1e-6)
    want = _dense_descriptors(raw, 8, 1e-6)
    assert fused.shape == want.shape == (2, 24, 32, 48) and fused.dtype == dtype
    assert fused.stride() == want.stride()  # channels-last, as the fake implementation says
    assert torch.equal(fused.isnan(), want.isnan()) and fused.isnan().any()
    ok = ~want.isnan()
    tol = 2e-7 if dtype == torch.float32 else 1e-15
    torch.testing.assert_close(fused[ok], want[ok], atol=tol, rtol=0)


def test_dense_descriptors_op_takes_the_torch_ops_when_kernels_are_off(monkeypatch):
    from neurofeat.models import descriptor_kernel
    from neurofeat.models.heads import _dense_descriptors_op, _upsampled

    raw = torch.randn(1, 8, 2, 3)
    up = _upsampled(raw, 8)
    torch_ops = up / (torch.linalg.vector_norm(up, dim=1, keepdim=True) + 1e-6)
    monkeypatch.setenv("NEUROFEAT_KERNELS", "torch")
    assert not descriptor_kernel.serves_dense_descriptors(raw)
    assert torch.equal(_dense_descriptors_op(raw, 8, 1e-6), torch_ops)
    monkeypatch.delenv("NEUROFEAT_KERNELS")
    assert descriptor_kernel.serves_dense_descriptors(raw)
    assert not torch.equal(_dense_descriptors_op(raw, 8, 1e-6), torch_ops)  # the fused pass
    assert not descriptor_kernel.serves_dense_descriptors(raw.half())
    assert not descriptor_kernel.serves_dense_descriptors(raw[0])


def test_every_activation_site_is_its_own_module_and_runs_once(superevent):
    acts = [
        (n, m) for n, m in superevent.named_modules() if isinstance(m, (nn.ReLU, nn.GELU, nn.SiLU))
    ]
    counts = {t: sum(isinstance(m, t) for _, m in acts) for t in (nn.GELU, nn.SiLU, nn.ReLU)}
    assert counts == {nn.GELU: 6, nn.SiLU: 32, nn.ReLU: 2}
    assert len({id(m) for _, m in acts}) == len(acts)
    calls = {n: 0 for n, _ in acts}
    hooks = [
        m.register_forward_hook(lambda *_, n=n: calls.__setitem__(n, calls[n] + 1)) for n, m in acts
    ]
    try:
        with torch.no_grad():
            superevent(mcts_like())
    finally:
        for h in hooks:
            h.remove()
    assert set(calls.values()) == {1}
    assert all(n.startswith("backbone.") for n, m in acts if isinstance(m, nn.GELU))
    assert all(n.startswith("fpn.") for n, m in acts if isinstance(m, nn.SiLU))
    assert sorted(n for n, m in acts if isinstance(m, nn.ReLU)) == [
        "descriptor.hidden.act",
        "detector.hidden.act",
    ]


@pytest.mark.parametrize(
    ("h", "w", "message"),
    [
        (100, 120, r"height 100 .* nearest valid heights: 80 or 120"),
        (80, 130, r"width 130 .* nearest valid widths: 120 or 160"),
        (20, 120, r"height 20 .* nearest valid heights: 40"),
    ],
)
def test_invalid_input_size_names_size_and_nearest_valid_sizes(superevent, h, w, message):
    with pytest.raises(ValueError, match=message):
        superevent(torch.zeros(1, 10, h, w))


def test_invalid_input_type_rank_and_channels_are_refused():
    with pytest.raises(TypeError, match="floating-point"):
        check_input(torch.zeros(1, 10, 40, 40, dtype=torch.int64))
    with pytest.raises(TypeError, match="torch.Tensor"):
        check_input([[0.0]])
    with pytest.raises(ValueError, match=r"\[B, 10, H, W\].*\(10, 40, 40\)"):
        check_input(torch.zeros(10, 40, 40))
    with pytest.raises(ValueError, match=r"\(1, 9, 40, 40\)"):
        check_input(torch.zeros(1, 9, 40, 40))
    assert nearest_valid_sizes(180) == (160, 200)
    assert nearest_valid_sizes(480) == (480,)
    assert nearest_valid_sizes(0) == (40,)


def test_build_model_is_seeded_and_leaves_global_rng_alone():
    state = torch.random.get_rng_state()
    a, b = build_model("superevent", seed=3), build_model("superevent", seed=3)
    assert torch.equal(torch.random.get_rng_state(), state)
    c = build_model("superevent", seed=4)
    wa, wb, wc = (m.detector.hidden.conv.weight for m in (a, b, c))
    assert torch.equal(wa, wb) and not torch.equal(wa, wc)
    assert not a.training


def test_build_model_rejects_unknown_name_and_ann_calibration():
    with pytest.raises(ValueError, match=r"'resnet'.*superevent, ann, snn"):
        build_model("resnet")
    with pytest.raises(ValueError, match="calibration_batches only apply to 'snn'"):
        build_model("ann", calibration_batches=[mcts_like()])
