"""Counts on models that did not come from this project: each case was silently wrong once
(issue 11) and is checked here against a hand count, an all-ones convolution of the counts or
FlopCounterMode."""

from __future__ import annotations

import warnings

import pytest
import torch
import torch.nn.functional as F
from spikingjelly.activation_based import neuron, surrogate
from torch import nn

import energy
import neurons

from .test_counting import Then, integer_source, linear_rows, ones_conv_synops


def counted(report: energy.EnergyReport) -> tuple[int, int]:
    lin = linear_rows(report)
    return int(lin["macs"].sum()), int(lin["synops"].sum())


# ------------------------------------------------------------ 1. MultiheadAttention fast path
def test_multihead_attention_fast_path_is_counted_op_by_op():
    mha = nn.MultiheadAttention(8, 2, batch_first=True)
    x = torch.randn(2, 5, 8)

    class SelfAttention(nn.Module):
        def __init__(self):
            super().__init__()
            self.mha = mha

        def forward(self, x):
            return self.mha(x, x, x)[0]

    fast = torch.backends.mha.get_fastpath_enabled()
    r = energy.profile(SelfAttention(), x)
    # in-proj 2·5·8·24 = 1920, QK^T and AV 2·2·5·5·(4 + 4) = 800, out-proj 2·5·8·8 = 640
    assert counted(r) == (3360, 0)
    assert torch.backends.mha.get_fastpath_enabled() == fast  # restored
    assert r.unknown_ops == []


def test_transformer_encoder_layer_counts_attention_and_feed_forward():
    layer = nn.TransformerEncoderLayer(8, 2, dim_feedforward=16, batch_first=True)
    r = energy.profile(layer, torch.randn(2, 5, 8))
    # attention 3360 + linear1 2·5·8·16 = 1280 + linear2 1280
    assert counted(r) == (5920, 0)
    assert r.unknown_ops == []


# ------------------------------------------------------------ 2. analog output of a node
@pytest.mark.parametrize(
    "node",
    [
        lambda: neuron.IFNode(surrogate_function=surrogate.Sigmoid(spiking=False)),
        lambda: neuron.LIAFNode(act=nn.ReLU(), threshold_related=False),
    ],
    ids=["IFNode-analog-surrogate", "LIAFNode"],
)
def test_a_node_with_analog_output_feeds_a_dense_conv(node):
    model = nn.Sequential(node(), nn.Conv2d(3, 4, 3, padding=1, bias=False))
    torch.manual_seed(0)
    with pytest.warns(energy.EnergyWarning, match="not integer multiples"):
        r = energy.profile(model, torch.rand(1, 3, 6, 6) * 2)
    assert counted(r) == (1 * 4 * 36 * 3 * 9, 0)  # 3888 dense MACs
    assert [a["name"] for a in r.analog_sources] == ["0"]
    assert r.layers[r.layers["category"] == "neuron"]["neuron_updates"].sum() == 108


def test_a_binary_node_is_still_a_spike_source():
    model = nn.Sequential(neuron.IFNode(), nn.Conv2d(3, 4, 3, padding=1, bias=False))
    x = torch.rand(1, 3, 6, 6) * 2
    with warnings.catch_warnings():
        warnings.simplefilter("error", energy.EnergyWarning)
        r = energy.profile(model, x)
    with torch.no_grad():
        s = neuron.IFNode()(x)
    assert counted(r) == (0, ones_conv_synops(model[1], s))
    assert r.analog_sources == []


# ------------------------------------------------------------ 3. spikes edited in place
@pytest.mark.parametrize(
    "conv", [nn.Conv2d(4, 3, 1), nn.Conv2d(4, 3, 3, padding=1)], ids=["1x1", "3x3-padded"]
)
def test_spikes_masked_in_place_are_billed_after_the_masking(conv):
    def body(m, s):
        s[:, :2] = 0
        return m.conv(s)

    model = Then(integer_source(3), body, conv=conv)
    counts = torch.randint(0, 4, (1, 4, 5, 5)).float()
    r = energy.profile(model, counts, convention="count")
    masked = counts.clone()
    masked[:, :2] = 0
    assert counted(r) == (0, ones_conv_synops(conv, masked))
    assert ones_conv_synops(conv, masked) < ones_conv_synops(conv, counts)


def test_neurons_output_masked_in_place_is_billed_after_the_masking():
    node = neurons.MSFNode(D=8, x_max=2.0)

    def body(m, s):
        s[:, :, :2] = 0
        return m.conv(s)

    conv = nn.Conv2d(2, 3, 3, padding=1)
    x = torch.rand(1, 2, 6, 6) * 2
    r = energy.profile(Then(node, body, conv=conv), x, convention="count")
    counts = neurons.functional.msf_counts(x, 0.25, 8).float()
    counts[:, :, :2] = 0
    assert counted(r) == (0, ones_conv_synops(conv, counts))


def test_in_place_scaling_folds_into_the_step_and_an_off_grid_add_makes_dense():
    def scaled(m, s):
        s.mul_(-0.5)
        return m.conv(s)

    def shifted(m, s):
        s.add_(0.25)
        return m.conv(s)

    conv = nn.Conv2d(4, 2, 1)
    counts = torch.randint(0, 4, (1, 4, 3, 3)).float()
    r = energy.profile(Then(integer_source(3), scaled, conv=conv), counts, convention="count")
    assert counted(r) == (0, int(counts.sum()) * 2)
    assert linear_rows(r).iloc[0]["input_kind"] == "spike[-3..0]"
    r = energy.profile(Then(integer_source(3), shifted, conv=conv), counts, convention="count")
    assert counted(r) == (4 * 9 * 2, 0)


# ------------------------------------------------------------ 4. ops that keep spikes
IDX = torch.tensor([0, 2, 5])
GATHER = torch.tensor([[[[0, 5], [1, 1], [2, 0], [3, 4], [5, 5], [4, 2]]]]).expand(1, 4, 6, 2)
OTHER = (torch.arange(144).reshape(1, 4, 6, 6) % 3).float()  # a fixed second count pattern

SPIKE_OPS = {
    "neg": lambda t: -t,
    "adaptive_max_pool2d": lambda t: F.adaptive_max_pool2d(t, 4),
    "adaptive_max_pool1d": lambda t: F.adaptive_max_pool1d(t.flatten(2), 7).reshape(1, 4, 7, 1),
    "index_select": lambda t: t.index_select(3, IDX),
    "advanced_indexing": lambda t: t[:, :, IDX],
    "gather": lambda t: t.gather(3, GATHER),
    "reflect_pad": lambda t: F.pad(t, (1, 2, 2, 1), mode="reflect"),
    "replicate_pad": lambda t: F.pad(t, (1, 2, 2, 1), mode="replicate"),
    "where_scalar": lambda t: torch.where(t > 1, t, 0.0),
    "where_two_spikes": lambda t: torch.where(t > 1, t, t.flip(3)),
    "bool_round_trip": lambda t: t.bool().float(),
    "compare": lambda t: (t > 1).float(),
    "product_of_spikes": lambda t: t * t.flip(2),
    "sew_iand": lambda t: (1.0 - t.clamp(max=1)) * t.flip(3),
    "scalar_shift": lambda t: t - 1,
    "masked_fill": lambda t: t.masked_fill(t > 2, 0.0),
    "mul_scalar_in_place": lambda t: t.clone().mul_(3.0),
    "masked_fill_in_place": lambda t: t.clone().masked_fill_(t > 2, 1.0),
}


def _reference_counts(name: str, counts: torch.Tensor) -> torch.Tensor:
    out = SPIKE_OPS[name](counts)
    if name == "mul_scalar_in_place":  # the factor folds into the step: the counts stay
        out = out / 3.0
    return out


@pytest.mark.parametrize("name", sorted(SPIKE_OPS))
def test_spike_status_survives_the_op(name):
    conv = nn.Conv2d(4, 3, 1, bias=False)
    model = Then(integer_source(3), lambda m, s: m.conv(SPIKE_OPS[name](s)), conv=conv)
    counts = torch.randint(0, 4, (1, 4, 6, 6)).float()
    r = energy.profile(model, counts, convention="count")
    row = linear_rows(r).iloc[0]
    assert row["input_kind"].startswith("spike["), row["input_kind"]
    assert counted(r) == (0, ones_conv_synops(conv, _reference_counts(name, counts)))


def test_product_of_two_spike_sources_is_a_spike_tensor():
    class And(nn.Module):
        def __init__(self):
            super().__init__()
            self.a, self.b = neuron.IFNode(), neuron.IFNode()
            self.conv = nn.Conv2d(2, 3, 3, padding=1)

        def forward(self, x, y):
            return self.conv(self.a(x) * self.b(y))

    x, y = torch.rand(1, 2, 5, 5) * 2, torch.rand(1, 2, 5, 5) * 2
    r = energy.profile(And(), x, y)
    s = (x >= 1).float() * (y >= 1).float()
    assert counted(r) == (0, ones_conv_synops(nn.Conv2d(2, 3, 3, padding=1), s))


# ------------------------------------------------------------ 5. mixed concatenations
def test_concatenation_of_spikes_and_dense_bills_each_channel_by_its_kind():
    conv = nn.Conv2d(7, 5, 3, padding=1)

    def body(m, s, dense):
        return m.conv(torch.cat([s, dense], dim=1))

    model = Then(integer_source(3), body, conv=conv)
    counts = torch.randint(0, 4, (2, 4, 6, 6)).float()
    dense = torch.randn(2, 3, 6, 6)
    r = energy.profile(model, counts, dense, convention="count")
    full_macs = 2 * 5 * 36 * 7 * 9
    spike_part = torch.cat([counts, torch.zeros_like(dense)], dim=1)
    assert counted(r) == (full_macs * 3 // 7, ones_conv_synops(conv, spike_part))
    assert linear_rows(r).iloc[0]["spike_macs"] == full_macs * 4 // 7


def test_token_concatenation_into_a_linear_and_elementwise_where():
    fc = nn.Linear(6, 4)

    def body(m, s, dense):
        tokens = torch.cat([s, dense], dim=-1)  # [3, 6]: 2 spike and 4 dense features
        picked = torch.where(s > 0, s, dense[:, :2])  # spike where it fired, else dense
        return m.fc(tokens), m.fc2(picked)

    fc2 = nn.Linear(2, 5)
    model = Then(integer_source(3), body, fc=fc, fc2=fc2)
    counts = torch.tensor([[0.0, 2.0], [3.0, 0.0], [0.0, 0.0]])
    dense = torch.randn(3, 4)
    r = energy.profile(model, counts, dense, convention="count").layers.set_index("name")
    assert r.loc["fc", "macs"] == 3 * 4 * 4 and r.loc["fc", "synops"] == 5 * 4
    assert r.loc["fc2", "macs"] == 4 * 5 and r.loc["fc2", "synops"] == 5 * 5


# ------------------------------------------------------------ 6. other sources and inputs
class StatefulNeuron(nn.Module):
    """A neuron from elsewhere: returns ``(spikes, membrane)`` like snnTorch or norse."""

    def forward(self, x):
        return (x > 0.5).float(), x * 0.9


def test_a_registered_source_returning_spikes_and_state_is_billed_as_spikes():
    entry = energy.register_spike_source(StatefulNeuron, output=0, count_range=(0, 1))
    try:
        model = Then(StatefulNeuron(), lambda m, out: m.fc(out[0]), fc=nn.Linear(6, 3))
        x = torch.rand(4, 6)
        r = energy.profile(model, x)
        assert counted(r) == (0, int((x > 0.5).sum()) * 3)
        assert entry in energy.registered_spike_sources()
    finally:
        energy.unregister_spike_source(StatefulNeuron)
    r = energy.profile(model, x)
    assert counted(r) == (4 * 6 * 3, 0)


def test_spike_inputs_rule_marks_binary_event_frames():
    conv = nn.Conv2d(2, 4, 3, padding=1)
    frames = (torch.rand(1, 2, 8, 8) > 0.8).float()
    assert counted(energy.profile(conv, frames)) == (1 * 4 * 64 * 2 * 9, 0)
    r = energy.profile(conv, frames, spike_inputs="binary")
    assert counted(r) == (0, ones_conv_synops(conv, frames))
    with pytest.warns(energy.EnergyWarning, match="do not satisfy"):
        r = energy.profile(conv, torch.rand(1, 2, 8, 8), spike_inputs="binary")
    assert counted(r)[1] == 0
    counts = torch.randint(0, 5, (1, 2, 8, 8)).float()
    r = energy.profile(conv, counts, spike_inputs="integer", convention="count")
    assert counted(r) == (0, ones_conv_synops(conv, counts))


def test_unknown_spike_rule_names_the_choices():
    with pytest.raises(ValueError, match=r"spike_inputs='ternary'.*'binary', 'integer'"):
        energy.profile(nn.Linear(2, 2), torch.randn(1, 2), spike_inputs="ternary")


# ------------------------------------------------------------ 7. unknown operators
class Sorter(nn.Module):
    def __init__(self):
        super().__init__()
        self.fc = nn.Linear(4, 4)

    def forward(self, x):
        return torch.sort(self.fc(x), dim=-1).values


def test_an_operator_without_a_rule_is_listed_and_warned_about_once():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        r = energy.profile(Sorter(), torch.randn(3, 4))
    mine = [w for w in caught if issubclass(w.category, energy.EnergyWarning)]
    assert len(mine) == 1 and "sort" in str(mine[0].message)
    assert r.unknown_ops == [{"op": "sort", "module": "(root)", "calls": 1}]
    assert "NOT COUNTED" in r.summary()
    assert r.to_dict()["unknown_ops"] == r.unknown_ops


def test_a_model_with_nothing_to_count_gives_zeros_and_says_why():
    with pytest.warns(energy.EnergyWarning, match="no operator that costs anything"):
        r = energy.profile(nn.Flatten(), torch.randn(2, 3, 4))
    assert r.energy_pj == 0 and r.totals["macs"] == 0


# ------------------------------------------------------------ found by an independent review
def test_bitplane_costs_of_counts_above_255_in_the_fused_conv_path():
    conv = nn.Conv2d(2, 3, 3, padding=1, bias=False)
    model = Then(integer_source(300), lambda m, s: m.conv(s), conv=conv)
    counts = torch.randint(0, 301, (1, 2, 6, 7)).float()
    counts[0, 0, 0, :3] = torch.tensor([256.0, 257.0, 300.0])
    r = energy.profile(model, counts, convention="bitplane")
    popcounts = torch.tensor([bin(int(k)).count("1") for k in counts.flatten()]).reshape(
        counts.shape
    )
    assert counted(r)[1] == ones_conv_synops(conv, popcounts.float())


def test_a_concatenation_keeps_its_counts_when_an_input_is_edited_afterwards():
    def body(m, s, dense):
        y = torch.cat([s[..., 1:], dense], dim=-1)
        s.zero_()  # after the cat: the concatenation holds the old values
        return m.fc(y)

    fc = nn.Linear(5, 4)
    counts = torch.randint(1, 4, (3, 4)).float()
    model = Then(integer_source(3), body, fc=fc)
    r = energy.profile(model, counts, torch.randn(3, 2), convention="count")
    assert counted(r) == (3 * 2 * 4, int(counts[..., 1:].sum()) * 4)


def test_in_place_matmul_and_scatter_accumulation_are_counted():
    class InPlace(nn.Module):
        def forward(self, a, b):
            acc = torch.zeros(4, 6).addmm_(a, b)
            return acc.index_add_(0, torch.tensor([0, 0, 1]), torch.ones(3, 6))

    r = energy.profile(InPlace(), torch.randn(4, 5), torch.randn(5, 6))
    assert counted(r)[0] == 4 * 5 * 6
    ew = r.layers[r.layers["op"] == "index_add"]
    assert ew["adds"].sum() == 3 * 6
    assert r.unknown_ops == []


def test_an_in_place_operator_without_a_rule_is_listed():
    class Gamma(nn.Module):
        def forward(self, x):
            return x.clone().lgamma_()

    with pytest.warns(energy.EnergyWarning, match="lgamma_"):
        r = energy.profile(Gamma(), torch.rand(3) + 1)
    assert [u["op"] for u in r.unknown_ops] == ["lgamma_"]


def test_all_ac_bills_every_time_step_of_the_encoding_layer_as_macs():
    class MultiStep(nn.Module):
        def __init__(self):
            super().__init__()
            self.enc = nn.Conv2d(2, 4, 3, padding=1)
            self.sn = neuron.IFNode()
            self.fc = nn.Conv2d(4, 3, 1)

        def forward(self, x):
            return sum(self.fc(self.sn(self.enc(x[t]))) for t in range(x.shape[0]))

    x = torch.rand(3, 1, 2, 5, 5) * 3
    r = energy.profile(MultiStep(), x, recipe="all-ac")
    enc_macs, fc_macs = 3 * 4 * 25 * 2 * 9, 3 * 3 * 25 * 4
    assert r.energy_pj == pytest.approx(4.6 * enc_macs + 0.9 * fc_macs)


def test_a_view_of_memory_scaled_in_place_keeps_its_spikes():
    def body(m, s):
        v = s.view(2, 8)
        s.mul_(0.5)
        return m.fc(v)

    counts = torch.randint(0, 4, (4, 4)).float()
    r = energy.profile(Then(integer_source(3), body, fc=nn.Linear(8, 3)), counts,
                       convention="count")  # fmt: skip
    assert counted(r) == (0, int(counts.sum()) * 3)


def test_an_indicator_of_spikes_and_a_cat_into_an_out_buffer_stay_spikes():
    def body(m, s):
        indicator = torch.where(s > 1, 1.0, 0.0)
        buf = torch.empty(3, 8)
        torch.cat([s, s], 1, out=buf)
        return m.fc(indicator), m.fc2(buf)

    counts = torch.randint(0, 4, (3, 4)).float()
    model = Then(integer_source(3), body, fc=nn.Linear(4, 2), fc2=nn.Linear(8, 2))
    r = energy.profile(model, counts, convention="count").layers.set_index("name")
    assert (r.loc["fc", "macs"], r.loc["fc", "synops"]) == (0, int((counts > 1).sum()) * 2)
    assert (r.loc["fc2", "macs"], r.loc["fc2", "synops"]) == (0, 2 * int(counts.sum()) * 2)


def test_an_integer_input_beyond_any_count_range_is_refused_not_allocated():
    x = torch.zeros(1, 4)
    x[0, 0] = 1e7
    with pytest.warns(energy.EnergyWarning, match="do not satisfy"):
        r = energy.profile(nn.Linear(4, 2), x, spike_inputs="integer")
    assert counted(r) == (8, 0)
