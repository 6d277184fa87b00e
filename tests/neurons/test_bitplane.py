import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from torch import nn

from neurons import bitplane_linear, merge_planes, num_planes, popcount, split_planes


@pytest.mark.parametrize(
    "count_min, count_max, planes",
    [(0, 32, 6), (0, 31, 5), (0, 4, 3), (0, 1, 1), (-2, 40, 6), (-3, 2, 2)],
)
def test_num_planes_covers_the_count_range(count_min, count_max, planes):
    assert num_planes(count_min, count_max) == planes


def test_num_planes_rejects_inverted_range():
    with pytest.raises(ValueError, match="count_min"):
        num_planes(3, 1)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.integers(-1000, 1000), min_size=1, max_size=50))
def test_split_then_merge_is_exact_round_trip(values):
    counts = torch.tensor(values, dtype=torch.float32)
    sign, planes = split_planes(counts)
    assert set(planes.unique().tolist()) <= {0.0, 1.0}
    assert torch.equal(merge_planes(sign, planes), counts)


def test_split_planes_of_msf_range_uses_six_planes_and_known_bits():
    sign, planes = split_planes(torch.tensor([0.0, 5.0, -32.0]), planes=6)
    assert planes.shape == (6, 3)
    assert planes[:, 1].tolist() == [1, 0, 1, 0, 0, 0]
    assert planes[:, 2].tolist() == [0, 0, 0, 0, 0, 1] and sign[2] == -1


def test_split_planes_rejects_non_integer_counts():
    with pytest.raises(ValueError, match="integer"):
        split_planes(torch.tensor([0.5]))


def test_popcount_counts_set_bits():
    assert popcount(torch.tensor([0.0, 1.0, 7.0, -8.0, 31.0])).tolist() == [0, 1, 3, 1, 5]


def test_bitplane_linear_equals_dense_linear_for_signed_counts():
    layer = nn.Linear(20, 7).double()
    counts = torch.randint(-3, 41, (5, 20)).double()
    out = bitplane_linear(counts, 0.1, layer)
    assert torch.allclose(out, layer(0.1 * counts), atol=1e-10)


@pytest.mark.parametrize("groups, stride, padding", [(1, 1, 1), (2, 2, 0), (4, 1, 2)])
def test_bitplane_conv2d_equals_dense_conv(groups, stride, padding):
    layer = nn.Conv2d(8, 12, 3, stride=stride, padding=padding, groups=groups).double()
    counts = torch.randint(0, 33, (2, 8, 9, 11)).double()
    out = bitplane_linear(counts, 0.05, layer)
    assert torch.allclose(out, layer(0.05 * counts), atol=1e-10)


def test_bitplane_float32_matches_dense_to_float_tolerance():
    layer = nn.Conv2d(4, 6, 3, padding=1, bias=False)
    counts = torch.randint(0, 33, (1, 4, 8, 8)).float()
    assert torch.allclose(bitplane_linear(counts, 0.1, layer), layer(0.1 * counts), atol=1e-4)


def test_bitplane_linear_rejects_unsupported_layer():
    with pytest.raises(TypeError, match="nn.Linear"):
        bitplane_linear(torch.ones(1, 3), 0.1, nn.BatchNorm1d(3))
