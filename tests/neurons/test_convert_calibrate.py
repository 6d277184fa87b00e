import pytest
import torch
from spikingjelly.activation_based import functional as sjf
from torch import nn

from neurons import (
    MSFNode,
    MultiLevelNode,
    NotCalibratedError,
    SpikingGELU,
    SpikingSiLU,
    calibrate,
    convert,
)


def small_cnn() -> nn.Module:
    return nn.Sequential(
        nn.Conv2d(3, 8, 3, padding=1),
        nn.ReLU(),
        nn.Conv2d(8, 8, 3, padding=1),
        nn.BatchNorm2d(8),
        nn.SiLU(),
        nn.Conv2d(8, 4, 1),
        nn.ReLU(),
    ).eval()


class Block(nn.Module):
    """Pre-norm transformer block: attention + GELU MLP."""

    def __init__(self, d: int = 16, heads: int = 2) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(d)
        self.attn = nn.MultiheadAttention(d, heads, batch_first=True)
        self.norm2 = nn.LayerNorm(d)
        self.mlp = nn.Sequential(nn.Linear(d, 4 * d), nn.GELU(), nn.Linear(4 * d, d))

    def forward(self, x):
        h = self.norm1(x)
        x = x + self.attn(h, h, h, need_weights=False)[0]
        return x + self.mlp(self.norm2(x))


def test_convert_replaces_activations_module_specifically_and_leaves_original():
    model = small_cnn()
    snn = convert(model, D=16)
    assert isinstance(model[1], nn.ReLU) and isinstance(model[4], nn.SiLU)
    assert isinstance(snn[1], MSFNode) and snn[1].D == 16
    assert isinstance(snn[4], SpikingSiLU) and isinstance(snn[6], MSFNode)
    assert snn[0] is not model[0] and torch.equal(snn[0].weight, model[0].weight)


def test_converted_cnn_output_matches_ann_within_quantisation_error():
    torch.manual_seed(0)
    model = small_cnn()
    batches = [torch.randn(2, 3, 16, 16) for _ in range(3)]
    snn = convert(model, D=32)
    bounds = calibrate(snn, batches)
    assert set(bounds) == {"1", "4", "6"} and all(b > 0 for b in bounds.values())
    x = batches[0]
    with torch.no_grad():
        ann_out, snn_out = model(x), snn(x)
        sjf.reset_net(snn)
        # every site, given its own input, is within its half step (+ fit error) of the ANN
        h = x
        for i, (ann_layer, snn_layer) in enumerate(zip(model, snn, strict=True)):
            out = snn_layer(h)
            if i in (1, 4, 6):
                ref = ann_layer(h).clamp(max=snn_layer.bound)
                tol = snn_layer.step / 2 + (1e-3 if i == 4 else 1e-6)
                assert (out - ref).abs().max() <= tol
            h = out
        assert torch.equal(h, snn_out)
    sjf.reset_net(snn)
    err = (ann_out - snn_out).abs().max().item()
    assert 0 < err < 0.25 * ann_out.abs().max().item()


def test_converted_transformer_block_matches_within_quantisation_error():
    torch.manual_seed(0)
    block = Block().eval()
    batches = [torch.randn(2, 10, 16) for _ in range(2)]
    snn = convert(block)
    assert isinstance(snn.mlp[1], SpikingGELU) and isinstance(block.mlp[1], nn.GELU)
    bounds = calibrate(snn, batches)
    assert list(bounds) == ["mlp.1"]
    x = batches[1]
    with torch.no_grad():
        ann_out, snn_out = block(x), snn(x)
        hidden = block.mlp[0](block.norm2(x + block.attn(*(block.norm1(x),) * 3)[0]))
    w2 = block.mlp[2].weight.abs().sum(1).max().item()
    # per hidden unit |error| <= gamma/2 + fit error; the output error is at most w2 times it
    assert (ann_out - snn_out).abs().max().item() <= (0.05 + 5e-3) * w2
    assert hidden.shape == (2, 10, 64)


def test_convert_mapping_by_name_pattern_and_type_and_none_keeps_ann():
    model = small_cnn()
    snn = convert(
        model,
        {"4": None, nn.ReLU: lambda m: MSFNode(D=4), "6": lambda m: MSFNode(D=8)},
    )
    assert isinstance(snn[4], nn.SiLU)
    assert snn[1].D == 4 and snn[6].D == 8  # names take precedence over types


def test_convert_rejects_shared_activation_instance():
    act = nn.ReLU()
    model = nn.Sequential(nn.Linear(2, 2), act, nn.Linear(2, 2), act)
    with pytest.raises(ValueError, match="same ReLU instance"):
        convert(model)


def test_converted_neurons_are_uncalibrated_until_calibrate():
    snn = convert(small_cnn())
    with pytest.raises(NotCalibratedError):
        snn(torch.randn(1, 3, 8, 8))


def test_calibration_mode_behaves_as_ann_and_records_max():
    model = small_cnn()
    snn = convert(model)
    x = torch.randn(2, 3, 8, 8)
    bounds = calibrate(snn, [x])
    with torch.no_grad():
        expected = torch.relu(model[0](x)).max().item()
    assert bounds["1"] == pytest.approx(expected)
    assert snn[1].x_max == pytest.approx(expected)


def test_calibrate_percentile_is_below_max():
    snn = convert(small_cnn())
    batches = [torch.randn(4, 3, 16, 16) for _ in range(2)]
    b_max = calibrate(snn, batches, method="max")
    b_pct = calibrate(snn, batches, method="percentile", percentile=99.0)
    assert all(b_pct[k] < b_max[k] for k in b_max)


def test_calibrate_with_custom_forward_for_dict_batches():
    snn = convert(small_cnn())
    bounds = calibrate(
        snn, [{"image": torch.randn(1, 3, 8, 8)}], forward=lambda m, b: m(b["image"])
    )
    assert len(bounds) == 3


def test_calibrate_restores_training_mode():
    snn = convert(small_cnn()).train()
    calibrate(snn, [torch.randn(2, 3, 8, 8)])
    assert snn.training and snn[3].training
    assert not any(m.calibrating for m in snn.modules() if isinstance(m, MultiLevelNode))


def test_calibrate_non_finite_data_raises_value_error_naming_site():
    snn = convert(small_cnn())
    x = torch.randn(1, 3, 8, 8)
    x[0, 0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="site '1'.*non-finite"):
        calibrate(snn, [x])


def test_calibrate_rejects_empty_batches_bad_method_and_models_without_neurons():
    snn = convert(small_cnn())
    with pytest.raises(ValueError, match="batches"):
        calibrate(snn, [])
    with pytest.raises(ValueError, match="method"):
        calibrate(snn, [torch.randn(1, 3, 8, 8)], method="mean")
    with pytest.raises(ValueError, match="percentile"):
        calibrate(snn, [torch.randn(1, 3, 8, 8)], method="percentile", percentile=0)
    with pytest.raises(ValueError, match="no MultiLevelNode"):
        calibrate(nn.Linear(2, 2), [torch.randn(1, 2)])


def test_calibrate_dead_site_raises_value_error_naming_it():
    model = nn.Sequential(nn.Linear(3, 3), nn.ReLU())
    with torch.no_grad():
        model[0].weight.zero_()
        model[0].bias.fill_(-1.0)
    with pytest.raises(ValueError, match="site '1'.*never positive"):
        calibrate(convert(model), [torch.randn(4, 3)])


def test_tanh_gelu_is_refused_with_the_site_name():
    import torch.nn as nn

    import neurons

    model = nn.Sequential(nn.Linear(4, 4), nn.GELU(approximate="tanh"))
    with pytest.raises(ValueError, match=r"site '1'.*approximate='tanh'"):
        neurons.convert(model)
    # An explicit mapping still converts it, on the user's word.
    converted = neurons.convert(model, {"1": lambda m: neurons.SpikingGELU()})
    assert isinstance(converted[1], neurons.SpikingGELU)
