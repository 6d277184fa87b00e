"""The rule table (issue 23): operators that keep spikes as spikes, each counted exactly against
an autograd fan-out reference, the extension point, and the safety net for undeclared ops."""

from __future__ import annotations

import warnings
from collections.abc import Callable

import pytest
import torch
import torch.nn.functional as F
from spikingjelly.activation_based import neuron
from torch import nn
from torch.utils._python_dispatch import TorchDispatchMode

import energy
from energy.rules import rule_for

from .test_counting import SignedCountNode, Then, linear_rows
from .test_coverage import FAMILIES


def fanout_synops(linear_ones: Callable[[torch.Tensor], torch.Tensor], seen: torch.Tensor,
                  step: float = 1.0) -> int:  # fmt: skip
    """The exact synops of a linear map reading ``seen`` (values ``step · counts``):
    ``Σ |counts_i| · fanout_i``, the fan-out of each input element being what autograd gives
    for the sum of the same map with all-ones weights (each use of the element counts once)."""
    v = seen.detach().double().requires_grad_()
    linear_ones(v).sum().backward()
    counts = (seen.detach().double() / step).round()
    assert torch.equal(counts * step, seen.detach().double())  # the reference's own premise
    return int((counts.abs() * v.grad).sum().item())


def ones_conv(conv: nn.Conv2d) -> Callable[[torch.Tensor], torch.Tensor]:
    w = torch.ones_like(conv.weight, dtype=torch.float64)

    def run(v):
        if conv.padding_mode != "zeros":
            ph, pw = conv.padding
            v = F.pad(v, (pw, pw, ph, ph), mode=conv.padding_mode)
            return F.conv2d(v, w, None, conv.stride, 0, conv.dilation, conv.groups)
        return F.conv2d(v, w, None, conv.stride, conv.padding, conv.dilation, conv.groups)

    return run


def profiled(model: nn.Module, *x: torch.Tensor, **kwargs) -> energy.EnergyReport:
    with warnings.catch_warnings():
        warnings.simplefilter("error", energy.EnergyWarning)  # no warning: every op declared
        return energy.profile(model, *x, convention="count", **kwargs)


def spikes_in(shape: tuple[int, ...], seed: int) -> torch.Tensor:
    """An input that makes a fresh IFNode fire about a third of the time."""
    g = torch.Generator().manual_seed(seed)
    return torch.rand(shape, generator=g) * 1.5


def recorded(body: Callable) -> Callable:
    """``body`` that also keeps what reaches the conv in ``m.seen``."""

    def run(m, s, *rest):
        m.seen = body(m, s, *rest)
        return m.conv(m.seen)

    return run


def two_sources(body: Callable) -> nn.Module:
    class Two(nn.Module):
        def __init__(self):
            super().__init__()
            self.a, self.b = neuron.IFNode(), neuron.IFNode()
            self.conv = nn.Conv2d(3, 4, 3, padding=1)

        def forward(self, x, y):
            self.seen = body(self.a(x), self.b(y))
            return self.conv(self.seen)

    return Two()


CONV = {"padding": 1}
SINGLE = {
    "add-roll (SEW ADD)": lambda m, s: s + torch.roll(s, 1, -1),
    "sum over time": None,  # multi-step: its own case below
    "train-mode dropout": lambda m, s: m.drop(s),
}
TWO = {
    "sub (signed ternary)": lambda a, b: a - b,
    "maximum": torch.maximum,
    "minimum": torch.minimum,
    "sign of signed": lambda a, b: (a - b).sign(),
    "abs of signed": lambda a, b: (a - b).abs(),
    "add of two sources": lambda a, b: a + b,
}


@pytest.mark.parametrize("name", sorted(TWO))
def test_value_arithmetic_of_spikes_stays_spikes(name):
    model = two_sources(TWO[name])
    x, y = spikes_in((2, 3, 8, 8), 0), spikes_in((2, 3, 8, 8), 1)
    r = profiled(model, x, y)
    lin = linear_rows(r)
    assert lin["macs"].sum() == 0
    assert lin["synops"].sum() == fanout_synops(ones_conv(model.conv), model.seen) > 0


def test_sew_add_connection_is_a_zero_to_two_spike_tensor():
    conv = nn.Conv2d(3, 4, 3, **CONV)
    model = Then(neuron.IFNode(), recorded(SINGLE["add-roll (SEW ADD)"]), conv=conv)
    r = profiled(model, spikes_in((2, 3, 8, 8), 2))
    lin = linear_rows(r)
    assert set(model.seen.unique().tolist()) == {0.0, 1.0, 2.0}
    assert lin["macs"].sum() == 0
    assert lin["synops"].sum() == fanout_synops(ones_conv(conv), model.seen)


def test_spike_counts_summed_over_time_are_integer_spikes():
    class OverTime(nn.Module):
        def __init__(self):
            super().__init__()
            self.node = neuron.IFNode(step_mode="m")
            self.conv = nn.Conv2d(3, 4, 3, padding=1)

        def forward(self, x):
            self.seen = self.node(x).sum(0)
            return self.conv(self.seen)

    model = OverTime()
    r = profiled(model, spikes_in((4, 2, 3, 8, 8), 3))
    lin = linear_rows(r)
    assert model.seen.max() >= 2
    assert lin["macs"].sum() == 0
    assert lin["synops"].sum() == fanout_synops(ones_conv(model.conv), model.seen)


@pytest.mark.parametrize("op", ["sign", "abs"])
def test_sign_and_abs_of_signed_integer_spikes(op):
    conv = nn.Conv2d(3, 4, 3, **CONV)
    model = Then(SignedCountNode(-3, 3, step=1.0), recorded(lambda m, s: getattr(s, op)()),
                 conv=conv)  # fmt: skip
    x = torch.randn(2, 3, 8, 8) * 3
    r = profiled(model, x)
    lin = linear_rows(r)
    assert lin["macs"].sum() == 0
    assert lin["synops"].sum() == fanout_synops(ones_conv(conv), model.seen) > 0


def test_circular_padding_conv_on_spikes_counts_the_wrapped_fanout():
    conv = nn.Conv2d(3, 4, 3, padding=1, padding_mode="circular")
    model = Then(neuron.IFNode(), recorded(lambda m, s: s), conv=conv)
    r = profiled(model, spikes_in((2, 3, 8, 8), 4))
    lin = linear_rows(r)
    assert lin["macs"].sum() == 0
    ref = fanout_synops(ones_conv(conv), model.seen)
    assert lin["synops"].sum() == ref
    # wrapping is real fan-out: the zero-padded count is smaller
    assert ref > fanout_synops(ones_conv(nn.Conv2d(3, 4, 3, padding=1)), model.seen)


def test_train_mode_dropout_on_spikes_is_spikes_of_step_two():
    conv = nn.Conv2d(3, 4, 3, **CONV)
    model = Then(neuron.IFNode(), recorded(SINGLE["train-mode dropout"]), conv=conv,
                 drop=nn.Dropout(0.5))  # fmt: skip
    torch.manual_seed(0)
    r = profiled(model, spikes_in((2, 3, 8, 8), 5), eval_mode=False)
    lin = linear_rows(r)
    assert set(model.seen.unique().tolist()) == {0.0, 2.0}
    assert lin["macs"].sum() == 0
    assert lin["synops"].sum() == fanout_synops(ones_conv(conv), model.seen, step=2.0) > 0


def test_unfold_and_matmul_on_spikes_is_counted_as_the_conv_it_is():
    w = torch.randn(4, 3 * 9)

    def body(m, s):
        m.seen = s
        return w @ F.unfold(s, 3, padding=1)

    model = Then(neuron.IFNode(), body)
    r = profiled(model, spikes_in((2, 3, 8, 8), 6))
    assert r.unknown_ops == []
    lin = linear_rows(r)
    ones = torch.ones_like(w, dtype=torch.float64)
    assert lin["macs"].sum() == 0
    assert lin["synops"].sum() == fanout_synops(lambda v: ones @ F.unfold(v, 3, padding=1),
                                                model.seen)  # fmt: skip
    # the same unfold on a dense input: dense MACs, B · out · in · L
    dense = energy.profile(Then(nn.Identity(), lambda m, s: w @ F.unfold(s, 3, padding=1)),
                           torch.randn(2, 3, 8, 8))  # fmt: skip
    assert dense.unknown_ops == []
    assert linear_rows(dense)["macs"].sum() == 2 * 4 * 27 * 64


def test_bilinear_on_two_spike_tensors_bills_the_outer_product():
    class Bi(nn.Module):
        def __init__(self):
            super().__init__()
            self.a, self.b = neuron.IFNode(), neuron.IFNode()
            self.bil = nn.Bilinear(6, 5, 3)

        def forward(self, x, y):
            self.sa, self.sb = self.a(x), self.b(y)
            return self.bil(self.sa, self.sb)

    model = Bi()
    r = profiled(model, spikes_in((4, 6), 7), spikes_in((4, 5), 8))
    lin = linear_rows(r)
    assert r.unknown_ops == []
    assert lin["macs"].sum() == 0
    # y_k = x1ᵀ W_k x2: the outer product x1 ⊗ x2 read by an all-ones (3, 30) weight
    outer = torch.einsum("bi,bj->bij", model.sa, model.sb).reshape(4, 30)
    ones = torch.ones(3, 30, dtype=torch.float64)
    assert lin["synops"].sum() == fanout_synops(lambda v: v @ ones.T, outer) > 0
    assert r.layers.loc[r.layers["op"] == "add", "adds"].sum() == 4 * 3  # the bias, after
    dense = energy.profile(nn.Bilinear(6, 5, 3), torch.randn(4, 6), torch.randn(4, 5))
    assert linear_rows(dense)["macs"].sum() == 4 * 3 * 6 * 5


# --------------------------------------------------------------------- the extension point
def test_register_rule_refuses_what_is_not_an_aten_operator():
    with pytest.raises(ValueError, match="'sort'.*aten"):
        energy.register_rule("sort", spikes="moves")
    with pytest.raises(ValueError, match="sort.*is not an aten operator"):
        energy.register_rule(torch.sort, spikes="moves")


def test_register_rule_refuses_an_unknown_spikes_choice_and_names_the_choices():
    with pytest.raises(ValueError, match="'spiky'.*moves"):
        energy.register_rule(torch.ops.aten.sort, spikes="spiky")
    with pytest.raises(ValueError, match="inplace="):
        energy.register_rule(torch.ops.aten.sort, spikes="moves", inplace="sometimes")


class Sorted(nn.Module):
    """Spikes sorted along the width (an op with no rule), then a conv."""

    def __init__(self):
        super().__init__()
        self.node = neuron.IFNode()
        self.conv = nn.Conv2d(3, 4, 3, padding=1)

    def forward(self, x):
        self.seen = torch.sort(self.node(x), dim=-1).values
        return self.conv(self.seen)


@pytest.mark.filterwarnings("ignore:.*have no counting rule")  # sort is listed: tested elsewhere
def test_an_undeclared_op_on_spikes_is_never_dense_in_silence():
    model, x = Sorted(), spikes_in((2, 3, 8, 8), 9)
    with pytest.warns(
        energy.EnergyWarning, match=r"sort in \(root\).*read by conv.*spike_detection='value'"
    ):
        r = energy.profile(model, x, convention="count")
    assert [(v["op"], v["billed"]) for v in r.value_spikes] == [("sort", "dense")]
    assert linear_rows(r)["synops"].sum() == 0  # provenance: dense, and said so
    with pytest.warns(energy.EnergyWarning, match="detected as spikes by value"):
        v = energy.profile(model, x, convention="count", spike_detection="value")
    lin = linear_rows(v)
    assert lin["macs"].sum() == 0
    assert lin["synops"].sum() == fanout_synops(ones_conv(model.conv), model.seen)


def test_a_registered_rule_makes_the_op_a_move_for_later_profiles():
    model, x = Sorted(), spikes_in((2, 3, 8, 8), 10)
    sort = torch.ops.aten.sort
    saved = rule_for(sort)
    energy.register_rule(sort, spikes="moves")
    try:
        r = profiled(model, x)
    finally:
        energy.unregister_rule(sort)
        if saved is not None:
            energy.register_rule(sort, cost=saved.cost, spikes=saved.spikes)
    assert "sort" in energy.declared_ops() or saved is None
    assert r.value_spikes == []
    assert linear_rows(r)["synops"].sum() == fanout_synops(ones_conv(model.conv), model.seen)


# --------------------------------------------------------------------- coverage
class OpsSeen(TorchDispatchMode):
    def __init__(self):
        super().__init__()
        self.ops: set = set()

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        self.ops.add(func._overloadpacket)
        return func(*args, **(kwargs or {}))


CASES = {name: (build, (torch.randn(shape),)) for name, (build, shape) in FAMILIES.items()}
CASES["spike-table"] = (
    lambda: two_sources(lambda a, b: (a - b).sign() + torch.maximum(a, b).abs()),
    (spikes_in((2, 3, 8, 8), 0), spikes_in((2, 3, 8, 8), 1)),
)
CASES["unfold-bilinear"] = (
    lambda: Then(neuron.IFNode(), lambda m, s: m.bil(F.unfold(s, 2).transpose(1, 2),
                                                      F.unfold(s, 2).transpose(1, 2)),
                 bil=nn.Bilinear(12, 12, 2)),
    (spikes_in((1, 3, 4, 4), 2),),
)  # fmt: skip
CASES["circular"] = (
    lambda: Then(neuron.IFNode(), lambda m, s: m.conv(s), conv=nn.Conv2d(3, 2, 3, padding=1,
                                                                       padding_mode="circular")),
    (spikes_in((1, 3, 6, 6), 3),),
)  # fmt: skip


@pytest.mark.parametrize("case", sorted(CASES))
def test_every_emitted_op_has_a_rule_or_is_listed(case):
    build, inputs = CASES[case]
    torch.manual_seed(0)
    model = build().eval()
    seen = OpsSeen()
    fast = torch.backends.mha.get_fastpath_enabled()
    torch.backends.mha.set_fastpath_enabled(False)  # as profile runs it: op by op
    try:
        with torch.no_grad(), seen:
            model(*inputs)
    finally:
        torch.backends.mha.set_fastpath_enabled(fast)
    r = energy.profile(model, *inputs)
    unknown = {u["op"] for u in r.unknown_ops}
    missing = sorted(
        p.__name__ for p in seen.ops if rule_for(p) is None and p.__name__ not in unknown
    )
    assert missing == []
    assert r.value_spikes == []  # no spike billed dense without a rule saying so
