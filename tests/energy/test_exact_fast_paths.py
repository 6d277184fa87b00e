"""The fast paths of energy.profile (histograms, integer costs, neurons off the dispatch mode)
give exactly the counts of a straightforward per-element reference."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F
from hypothesis import given, settings
from hypothesis import strategies as st
from spikingjelly.activation_based import neuron, surrogate
from torch import nn
from torch.utils._python_dispatch import TorchDispatchMode

import energy
import neurons
from energy.spikes import count_histogram, element_costs, level_tables


# --------------------------------------------------------------------- the reference
def ref_costs(counts: torch.Tensor, convention: str) -> torch.Tensor:
    """Per-element cost, computed bit by bit on int64: |n| or popcount(|n|)."""
    m = counts.round().long().abs()
    if convention == "count":
        return m
    pop = torch.zeros_like(m)
    for b in range(max(int(m.max()), 1).bit_length()):
        pop += (m >> b) & 1
    return pop


def ref_planes(counts: torch.Tensor) -> int:
    """P_+ + P_-: bit planes of the largest positive and negative count present."""
    pos = int(counts.clamp(min=0).max()) if counts.numel() else 0
    neg = int((-counts).clamp(min=0).max()) if counts.numel() else 0
    return pos.bit_length() + neg.bit_length()


def ref_conv(conv: nn.Conv2d, counts: torch.Tensor, convention: str) -> tuple[int, int]:
    """(synops, shift_adds) of ``conv`` on spike counts, by an all-ones conv of the costs."""
    ones = torch.ones_like(conv.weight, dtype=torch.float64)
    cost = ref_costs(counts, convention).double()
    out = F.conv2d(cost, ones, None, conv.stride, conv.padding, conv.dilation, conv.groups)
    planes = ref_planes(counts) if convention == "bitplane" else 1
    return int(out.sum()), max(planes - 1, 0) * out.numel()


def ref_linear(fc: nn.Linear, counts: torch.Tensor, convention: str) -> tuple[int, int]:
    synops = int(ref_costs(counts, convention).sum()) * fc.out_features
    outputs = counts.numel() // fc.in_features * fc.out_features
    planes = ref_planes(counts) if convention == "bitplane" else 1
    return synops, max(planes - 1, 0) * outputs


class SmallNet(nn.Module):
    """Every way a spike tensor reaches a linear op: whole, moved, repeated, padded, subset."""

    def __init__(self):
        super().__init__()
        self.conv1 = nn.Conv2d(2, 6, 3, padding=1)
        self.relu = nn.ReLU()  # MSF
        self.conv2 = nn.Conv2d(12, 8, 3, stride=2, padding=1)  # cat + flip of MSF spikes
        self.silu = nn.SiLU()  # signed spiking SiLU
        self.conv3 = nn.Conv2d(8, 4, 1)  # nearest x2: histogram x4, constant fan-out
        self.conv4 = nn.Conv2d(8, 4, 3, padding=1)  # max pool + slice: a subset
        self.conv5 = nn.Conv2d(8, 4, 3, padding=2, dilation=2, groups=4)  # negative scale
        self.conv6 = nn.Conv2d(6, 3, 3)  # zero padding: zeros added
        self.conv7 = nn.Conv2d(6, 2, 1)  # repeat: histogram x2
        self.conv8 = nn.Conv2d(8, 2, 1)  # nearest to a non-multiple size: not uniform
        self.conv9 = nn.Conv2d(6, 3, 3, padding=1)  # stride 1: fan-out split at the borders
        self.conv10 = nn.Conv2d(8, 4, (3, 5), padding=(1, 2))  # the same, rectangular
        self.fc1 = nn.Linear(4, 16)
        self.gelu = nn.GELU()  # signed spiking GELU
        self.fc2 = nn.Linear(16, 3)  # whole tensor
        self.fc3 = nn.Linear(16, 2)  # strided token slice

    def forward(self, x):
        a = self.relu(self.conv1(x))
        s = self.silu(self.conv2(torch.cat([a, a.flip(-1)], dim=1)))
        s2 = F.interpolate(s, scale_factor=2, mode="nearest")
        u = self.conv3(s2) + self.conv10(s2)
        p = self.conv4(F.max_pool2d(s, 2)[..., 1:, :])
        q = self.conv5(s * -0.5)
        r = self.conv6(F.pad(a, (1, 1, 1, 1)))
        e = self.conv7(a.repeat(1, 1, 2, 1))
        n = self.conv8(F.interpolate(s, size=(7, 9), mode="nearest"))
        g = self.gelu(self.fc1(u.flatten(2).transpose(1, 2)))
        return self.fc2(g), self.fc3(g[:, ::2]), p, q, r, e, n, self.conv9(a)


def consumer_counts(snn: nn.Module) -> dict[str, torch.Tensor]:
    """The counts entering each spike consumer, rebuilt from the neurons' own last_counts."""
    c_a, c_s, c_g = snn.relu.last_counts, snn.silu.last_counts, snn.gelu.last_counts
    return {
        "conv2": torch.cat([c_a, c_a.flip(-1)], dim=1),
        "conv3": F.interpolate(c_s, scale_factor=2, mode="nearest"),
        "conv4": F.max_pool2d(c_s, 2)[..., 1:, :],
        "conv5": -c_s,
        "conv6": F.pad(c_a, (1, 1, 1, 1)),
        "conv7": c_a.repeat(1, 1, 2, 1),
        "conv8": F.interpolate(c_s, size=(7, 9), mode="nearest"),
        "conv9": c_a,
        "conv10": F.interpolate(c_s, scale_factor=2, mode="nearest"),
        "fc2": c_g,
        "fc3": c_g[:, ::2],
    }


@pytest.fixture(scope="module")
def small_snn():
    torch.manual_seed(0)
    ann = SmallNet().eval()
    snn = neurons.convert(ann)
    neurons.calibrate(snn, [torch.randn(2, 2, 10, 12) * 2 for _ in range(2)])
    return snn, torch.randn(2, 2, 10, 12) * 2


@pytest.mark.parametrize("convention", ["bitplane", "count"])
def test_profile_of_small_snn_equals_per_element_reference(small_snn, convention):
    snn, x = small_snn
    r = energy.profile(snn, x, convention=convention)
    counts = consumer_counts(snn)
    assert bool((snn.silu.last_counts < 0).any()) and bool((snn.gelu.last_counts < 0).any())
    lin = r.layers[r.layers["category"] == "linear"].set_index("name")
    expected_synops = expected_shifts = 0
    for name, c in counts.items():
        layer = getattr(snn, name)
        ref = ref_conv if isinstance(layer, nn.Conv2d) else ref_linear
        synops, shifts = ref(layer, c, convention)
        row = lin.loc[name]
        assert row["input_kind"].startswith("spike["), name
        assert (row["synops"], row["shift_adds"], row["macs"]) == (synops, shifts, 0), name
        expected_synops += synops
        expected_shifts += shifts
    # The dense consumers: MACs as FlopCounterMode counts them.
    assert lin.loc["conv1", "macs"] == 2 * 6 * 10 * 12 * 2 * 9
    assert lin.loc["fc1", "macs"] == 2 * 120 * 4 * 16
    t = r.totals
    assert t["synops"] == expected_synops
    assert t["shift_adds"] == expected_shifts
    assert t["macs"] == 2 * 6 * 10 * 12 * 2 * 9 + 2 * 120 * 4 * 16
    fire = r.firing.set_index("name")
    for name in ("relu", "silu", "gelu"):
        node = getattr(snn, name)
        c = node.last_counts.long().reshape(-1) - node.count_min
        hist = torch.bincount(c, minlength=node.count_max - node.count_min + 1).tolist()
        assert fire.loc[name, "histogram"] == hist, name
        assert fire.loc[name, "fired_fraction"] == pytest.approx(
            float((node.last_counts != 0).double().mean())
        )


def test_shift_adds_of_a_slice_follow_the_slice_not_its_source():
    # The source emits counts up to 4 (3 planes); the slice keeps counts <= 1 (1 plane): a
    # histogram carried past the slice would bill 2 plane additions per output.
    class Body(nn.Module):
        def __init__(self):
            super().__init__()
            self.src = neuron.ILIFNode(
                v_threshold=1.0, surrogate_function=surrogate.MultiLevelSpikeCount(4)
            )
            self.fc = nn.Linear(3, 2)

        def forward(self, x):
            return self.fc(self.src(x)[:, :3])

    body = Body()
    x = torch.tensor([[1.0, 0.0, 1.0, 4.0, 3.0]])
    row = energy.profile(body, x).layers.set_index("name").loc["fc"]
    assert row["synops"] == 2 * 2
    assert row["shift_adds"] == 0


class PassThrough(TorchDispatchMode):
    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        return func(*args, **(kwargs or {}))


class InnerMode(nn.Module):
    """Runs its body under another dispatch mode, entered inside the counter's."""

    def __init__(self, body: nn.Module):
        super().__init__()
        self.body = body

    def forward(self, x):
        with PassThrough():
            return self.body(x)


def test_counts_are_the_same_when_another_mode_sits_above_the_counter(small_snn):
    snn, x = small_snn
    direct = energy.profile(snn, x).totals
    wrapped = energy.profile(InnerMode(snn), x).totals
    for key in ("macs", "synops", "shift_adds", "bias_adds", "adds", "muls", "neuron_updates"):
        assert wrapped[key] == direct[key], key


def test_a_neuron_that_raises_leaves_the_dispatch_stack_clean():
    model = nn.Sequential(nn.Linear(4, 4), neurons.MSFNode(D=8), nn.Linear(4, 2))
    depth = torch._C._len_torch_dispatch_stack()
    with pytest.raises(neurons.NotCalibratedError):
        energy.profile(model, torch.randn(3, 4))
    assert torch._C._len_torch_dispatch_stack() == depth
    model[1].set_bound(1.0)
    r = energy.profile(model, torch.randn(3, 4))
    assert r.layers.set_index("name").loc["2", "input_kind"] == "spike[0..8] x dense"


class LyingNode(neuron.BaseNode):
    """Declares counts 0..count_max but emits its rounded input."""

    def __init__(self, count_max: int):
        super().__init__(v_threshold=1.0, v_reset=None)
        self.count_min, self.count_max = 0, count_max
        self.last_counts = None

    def single_step_forward(self, x):
        self.last_counts = torch.round(x)
        return self.last_counts


# count_max 2 takes the int8 histogram path, 200 the int32 one.
@pytest.mark.parametrize(("count_max", "value"), [(2, 5.0), (2, -1.0), (200, 300.0), (200, -7.0)])
def test_counts_outside_the_declared_range_raise_a_clear_error(count_max, value):
    pattern = rf"1 counts outside its range count_min\.\.count_max = 0\.\.{count_max}"
    with pytest.raises(ValueError, match=pattern):
        energy.profile(LyingNode(count_max), torch.tensor([0.0, 1.0, value]))


# --------------------------------------------------------------------- the pure functions
@settings(max_examples=40, deadline=None)
@given(
    lo=st.integers(-300, 0),
    span=st.integers(0, 400),
    n=st.integers(0, 200),
    seed=st.integers(0, 2**16),
)
def test_count_histogram_equals_brute_force(lo, span, n, seed):
    hi = lo + span
    g = torch.Generator().manual_seed(seed)
    counts = torch.randint(lo, hi + 1, (n,), generator=g).float()
    hist, outside = count_histogram(counts, lo, hi)
    expected = [int((counts == v).sum()) for v in range(lo, hi + 1)]
    assert hist.tolist() == expected
    assert int(outside) == 0


@settings(max_examples=40, deadline=None)
@given(
    lo=st.integers(-40, 0),
    hi=st.integers(0, 70),
    values=st.lists(st.integers(-40, 70), min_size=1, max_size=60),
)
def test_element_costs_and_level_tables_agree_with_bit_counting(lo, hi, values):
    counts = torch.tensor(values, dtype=torch.float32).clamp(lo, hi)
    level_max = max(-lo, hi, 1)
    for convention in ("count", "bitplane"):
        per = element_costs(counts, level_max, convention)
        assert per.tolist() == ref_costs(counts, convention).tolist()
        cost, planes_pos, planes_neg = level_tables(lo, hi, convention, torch.device("cpu"))
        hist, _ = count_histogram(counts, lo, hi)
        assert int((hist * cost).sum()) == int(ref_costs(counts, convention).sum())
        present = hist > 0
        planes = int((planes_pos * present).max() + (planes_neg * present).max())
        assert planes == ref_planes(counts)
