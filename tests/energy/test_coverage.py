"""The counter over model families built here (no torchvision) and SpikingJelly's zoo: its MACs
equal FlopCounterMode's wherever FlopCounterMode counts, and no operator goes unlisted."""

from __future__ import annotations

import sys
import types
import warnings

import pytest
import torch
import torch.nn.functional as F
from spikingjelly.activation_based import neuron
from torch import nn
from torch.utils.flop_counter import FlopCounterMode

import energy


class ResBlock(nn.Module):
    def __init__(self, c: int = 8):
        super().__init__()
        self.c1 = nn.Conv2d(c, c, 3, padding=1, bias=False)
        self.b1 = nn.BatchNorm2d(c)
        self.c2 = nn.Conv2d(c, c, 3, padding=1, bias=False)
        self.b2 = nn.BatchNorm2d(c)

    def forward(self, x):
        return F.relu(x + self.b2(self.c2(F.relu(self.b1(self.c1(x))))))


def resnet() -> nn.Module:
    return nn.Sequential(
        nn.Conv2d(3, 8, 3, 2, 1), nn.BatchNorm2d(8), nn.ReLU(inplace=True), nn.MaxPool2d(2),
        ResBlock(), ResBlock(), nn.AdaptiveAvgPool2d(1), nn.Flatten(), nn.Linear(8, 10),
    )  # fmt: skip


def mobilenet() -> nn.Module:
    return nn.Sequential(
        nn.Conv2d(3, 16, 3, 2, 1), nn.BatchNorm2d(16), nn.ReLU6(),
        nn.Conv2d(16, 16, 3, 1, 1, groups=16), nn.BatchNorm2d(16), nn.Hardswish(),
        nn.Conv2d(16, 24, 1), nn.BatchNorm2d(24), nn.SiLU(), nn.AdaptiveAvgPool2d(1),
        nn.Flatten(), nn.Dropout(0.2), nn.Linear(24, 5),
    )  # fmt: skip


class ViTWithMultiheadAttention(nn.Module):
    def __init__(self, d: int = 16):
        super().__init__()
        self.patch = nn.Conv2d(3, d, 4, 4)
        self.cls = nn.Parameter(torch.zeros(1, 1, d))
        self.pos = nn.Parameter(torch.zeros(1, 17, d))
        self.ln1, self.ln2 = nn.LayerNorm(d), nn.LayerNorm(d)
        self.att = nn.MultiheadAttention(d, 2, batch_first=True)
        self.mlp = nn.Sequential(nn.Linear(d, 2 * d), nn.GELU(), nn.Linear(2 * d, d))
        self.head = nn.Linear(d, 10)

    def forward(self, x):
        t = self.patch(x).flatten(2).transpose(1, 2)
        t = torch.cat([self.cls.expand(t.shape[0], -1, -1), t], 1) + self.pos
        h = self.ln1(t)
        t = t + self.att(h, h, h)[0]  # need_weights: softmax and bmm, not SDPA
        t = t + self.mlp(self.ln2(t))
        return self.head(t[:, 0])


class ViTWithSDPA(nn.Module):
    def __init__(self, d: int = 16, heads: int = 2):
        super().__init__()
        self.heads = heads
        self.ln = nn.LayerNorm(d)
        self.qkv, self.proj = nn.Linear(d, 3 * d), nn.Linear(d, d)

    def forward(self, x):
        b, n, c = x.shape
        q, k, v = self.qkv(self.ln(x)).reshape(b, n, 3, self.heads, -1).permute(2, 0, 3, 1, 4)
        y = F.scaled_dot_product_attention(q, k, v)
        return x + self.proj(y.transpose(1, 2).reshape(b, n, c))


class Recurrent(nn.Module):
    def __init__(self):
        super().__init__()
        self.lstm = nn.LSTM(6, 8, batch_first=True, num_layers=2)
        self.gru = nn.GRU(8, 5, batch_first=True)
        self.cell = nn.LSTMCell(5, 4)
        self.gcell = nn.GRUCell(4, 3)

    def forward(self, x):
        y, _ = self.lstm(x)
        y, _ = self.gru(y)
        h, _ = self.cell(y[:, -1])
        return self.gcell(h)


class UNet(nn.Module):
    def __init__(self):
        super().__init__()
        self.d1 = nn.Conv2d(3, 8, 3, padding=1)
        self.d2 = nn.Conv2d(8, 16, 3, stride=2, padding=1)
        self.gn = nn.GroupNorm(4, 16)
        self.up = nn.ConvTranspose2d(16, 8, 2, stride=2)
        self.inorm = nn.InstanceNorm2d(8, affine=True)
        self.out = nn.Conv2d(16, 2, 1)

    def forward(self, x):
        a = F.leaky_relu(self.d1(x))
        u = self.inorm(self.up(F.elu(self.gn(self.d2(a)))))
        return torch.sigmoid(self.out(torch.cat([a, u], 1)))


FAMILIES = {
    "resnet": (resnet, (2, 3, 16, 16)),
    "mobilenet": (mobilenet, (2, 3, 16, 16)),
    "vit-multihead-attention": (ViTWithMultiheadAttention, (2, 3, 16, 16)),
    "vit-sdpa": (ViTWithSDPA, (2, 5, 16)),
    "lstm-gru": (Recurrent, (2, 7, 6)),
    "convtranspose-unet": (UNet, (1, 3, 16, 16)),
}


def flop_counter_macs(model: nn.Module, x: torch.Tensor) -> int:
    """FlopCounterMode's MACs (its FLOPs / 2), with the attention fast path off as in profile."""
    fast = torch.backends.mha.get_fastpath_enabled()
    torch.backends.mha.set_fastpath_enabled(False)
    try:
        with torch.no_grad(), FlopCounterMode(display=False) as counter:
            model(x)
    finally:
        torch.backends.mha.set_fastpath_enabled(fast)
    return counter.get_total_flops() // 2


def profile_strictly(model: nn.Module, x: torch.Tensor) -> energy.EnergyReport:
    with warnings.catch_warnings():
        warnings.simplefilter("error", energy.EnergyWarning)
        return energy.profile(model, x)


@pytest.mark.parametrize("family", sorted(FAMILIES))
def test_family_macs_equal_flop_counter_mode_and_nothing_is_unlisted(family):
    build, shape = FAMILIES[family]
    torch.manual_seed(0)
    model, x = build().eval(), torch.randn(shape)
    report = profile_strictly(model, x)
    assert report.unknown_ops == []
    lin = report.layers[report.layers["category"] == "linear"]
    # FlopCounterMode has no rule for CPU fused attention nor for oneDNN's LSTM layer: those
    # rows are checked by hand below, the rest must agree exactly.
    theirs = ~lin["op"].isin(["sdpa.qk", "sdpa.av", "lstm_layer"])
    assert lin.loc[theirs, "macs"].sum() == flop_counter_macs(model, x)
    assert report.totals["synops"] == 0
    if family == "vit-sdpa":  # B·H·S·S·(D + D_v)
        assert lin.loc[~theirs, "macs"].sum() == 2 * 2 * 5 * 5 * (8 + 8)
    if family == "lstm-gru":  # two layers: T·B·4H·(I + H), I = 6 then 8
        assert lin.loc[~theirs, "macs"].sum() == 7 * 2 * 32 * (6 + 8) + 7 * 2 * 32 * (8 + 8)


# ---------------------------------------------------------------- SpikingJelly's zoo
@pytest.fixture(scope="module")
def zoo():
    """SpikingJelly's model zoo. Its modules import ``load_state_dict_from_url`` from
    torchvision, whose PyPI wheel does not load against the CPU torch; no weights are fetched
    here, so that one import is satisfied by a module that refuses to be called."""
    try:
        from spikingjelly.activation_based.model import sew_resnet, spiking_resnet, spiking_vgg
    except Exception:  # torchvision present but broken, or absent
        for name in [m for m in sys.modules if m.startswith("spikingjelly.activation_based.model")]:
            del sys.modules[name]
        saved = {k: sys.modules.get(k) for k in ("torchvision", "torchvision.models",
                                                 "torchvision.models.utils")}  # fmt: skip
        package, models, utils = (types.ModuleType(n) for n in saved)

        def load_state_dict_from_url(*args, **kwargs):
            raise RuntimeError("no pretrained weights are downloaded in these tests")

        utils.load_state_dict_from_url = load_state_dict_from_url
        package.models, models.utils = models, utils
        sys.modules.update(dict(zip(saved, (package, models, utils), strict=True)))
        try:
            from spikingjelly.activation_based.model import (
                sew_resnet,
                spiking_resnet,
                spiking_vgg,
            )
        finally:
            for k, v in saved.items():
                if v is None:
                    sys.modules.pop(k, None)
                else:
                    sys.modules[k] = v
    return {
        "spiking_resnet18": lambda: spiking_resnet.spiking_resnet18(spiking_neuron=neuron.IFNode),
        "sew_resnet18_ADD": lambda: sew_resnet.sew_resnet18(
            cnf="ADD", spiking_neuron=neuron.IFNode
        ),
        "sew_resnet18_AND": lambda: sew_resnet.sew_resnet18(
            cnf="AND", spiking_neuron=neuron.IFNode
        ),
        "sew_resnet18_IAND": lambda: sew_resnet.sew_resnet18(
            cnf="IAND", spiking_neuron=neuron.IFNode
        ),
        "spiking_vgg11_bn": lambda: spiking_vgg.spiking_vgg11_bn(spiking_neuron=neuron.IFNode),
    }


@pytest.mark.parametrize(
    "name",
    ["spiking_resnet18", "sew_resnet18_ADD", "sew_resnet18_AND", "sew_resnet18_IAND",
     "spiking_vgg11_bn"],
)  # fmt: skip
def test_spikingjelly_zoo_dense_equivalent_macs_equal_flop_counter_mode(zoo, name):
    torch.manual_seed(0)
    model, x = zoo[name]().eval(), torch.rand(1, 3, 32, 32) * 4
    report = profile_strictly(model, x)
    assert report.unknown_ops == []
    lin = report.layers[report.layers["category"] == "linear"]
    # every linear op either read dense values (MACs) or spikes (synops, and their dense
    # equivalent in spike_macs): together exactly FlopCounterMode's count
    assert lin["macs"].sum() + lin["spike_macs"].sum() == flop_counter_macs(model, x)
    if name != "spiking_vgg11_bn":
        # only the stem (on the image) and the classifier (on pooled spike means) are dense
        # (SEW's ADD connection sums spikes into 0..2 spikes, issue 23):
        # 7x7/2 conv 3->64 at 16x16 outputs, and 512 -> 1000
        assert lin["macs"].sum() == 64 * 16 * 16 * 3 * 49 + 512 * 1000
    assert lin["synops"].sum() > 0
