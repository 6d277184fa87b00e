"""Mutual-nearest-neighbour matching on constructed descriptors, and against OpenCV."""

from __future__ import annotations

import re

import cv2
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from neurofeat.features.matching import mutual_nearest_neighbours, pairwise_l2


def _col(*values: float) -> torch.Tensor:
    return torch.tensor(values, dtype=torch.float32)[:, None]  # [N, 1] descriptors


def test_mnn_recovers_a_permutation_of_noisy_copies():
    gen = torch.Generator().manual_seed(0)
    desc0 = torch.nn.functional.normalize(torch.randn(50, 64, generator=gen), dim=1)
    perm = torch.randperm(50, generator=gen)
    desc1 = desc0[perm] + 0.01 * torch.randn(50, 64, generator=gen)
    pairs = mutual_nearest_neighbours(desc0, desc1)
    assert pairs.dtype == torch.int64 and pairs.shape == (50, 2)
    # desc1[j] is a copy of desc0[perm[j]]: the match of i is j with perm[j] == i
    assert torch.equal(perm[pairs[:, 1]], pairs[:, 0])
    assert torch.equal(pairs[:, 0], torch.arange(50))


def test_mnn_drops_one_sided_nearest_neighbours():
    # 0.0 -> 0.6, but 0.6's nearest is 1.0; 3.0 -> 1.0, but 1.0's nearest is 0.6
    pairs = mutual_nearest_neighbours(_col(0.0, 1.0), _col(0.6, 3.0))
    assert pairs.tolist() == [[1, 0]]


def test_mnn_max_distance_is_inclusive():
    desc0, desc1 = _col(0.0, 10.0), _col(0.5, 12.0)
    assert mutual_nearest_neighbours(desc0, desc1).tolist() == [[0, 0], [1, 1]]
    assert mutual_nearest_neighbours(desc0, desc1, max_distance=1.0).tolist() == [[0, 0]]
    assert mutual_nearest_neighbours(desc0, desc1, max_distance=2.0).tolist() == [[0, 0], [1, 1]]


def test_ratio_test_is_applied_from_both_sides():
    # i=0: nearest 0.1 (d 0.1), second 10 -> 0.01 passes. j=0: nearest 0.0 (d 0.1), second 0.5
    # (d 0.4) -> 0.25: passes ratio 0.3, fails ratio 0.2.
    desc0, desc1 = _col(0.0, 0.5), _col(0.1, 10.0)
    assert [0, 0] in mutual_nearest_neighbours(desc0, desc1, ratio=0.3).tolist()
    assert [0, 0] not in mutual_nearest_neighbours(desc0, desc1, ratio=0.2).tolist()
    # a single descriptor on one side has no second neighbour there: only the other side tests
    assert mutual_nearest_neighbours(_col(0.0), _col(0.1, 10.0), ratio=0.2).tolist() == [[0, 0]]


def test_mnn_equals_opencv_bruteforce_cross_check():
    rng = np.random.default_rng(1)
    desc0 = rng.standard_normal((120, 32)).astype(np.float32)
    desc1 = rng.standard_normal((90, 32)).astype(np.float32)
    matcher = cv2.BFMatcher(cv2.NORM_L2, crossCheck=True)
    expected = sorted((m.queryIdx, m.trainIdx) for m in matcher.match(desc0, desc1))
    pairs = mutual_nearest_neighbours(torch.from_numpy(desc0), torch.from_numpy(desc1))
    assert [tuple(p) for p in pairs.tolist()] == expected
    assert len(expected) > 10


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 12), st.integers(1, 12), st.integers(1, 6), st.integers(0, 2**31 - 1))
def test_every_returned_pair_is_a_mutual_nearest_neighbour(n0, n1, dim, seed):
    rng = np.random.default_rng(seed)
    desc0 = rng.standard_normal((n0, dim))
    desc1 = rng.standard_normal((n1, dim))
    distance = np.linalg.norm(desc0[:, None] - desc1[None], axis=2)
    expected = [
        (i, int(distance[i].argmin()))
        for i in range(n0)
        if distance[:, distance[i].argmin()].argmin() == i
    ]
    pairs = mutual_nearest_neighbours(torch.from_numpy(desc0), torch.from_numpy(desc1))
    assert [tuple(p) for p in pairs.tolist()] == expected
    torch.testing.assert_close(
        pairwise_l2(torch.from_numpy(desc0), torch.from_numpy(desc1)), torch.from_numpy(distance)
    )


def test_mnn_with_an_empty_side_returns_no_pairs():
    out = mutual_nearest_neighbours(torch.zeros(0, 8), torch.randn(5, 8))
    assert out.shape == (0, 2) and out.dtype == torch.int64
    assert mutual_nearest_neighbours(torch.randn(5, 8), torch.zeros(0, 8)).shape == (0, 2)


@pytest.mark.parametrize(
    ("desc0", "desc1", "kwargs", "error", "message"),
    [
        (torch.randn(3, 8), torch.randn(3, 4), {}, ValueError, "descriptor sizes differ"),
        (torch.randn(8), torch.randn(3, 8), {}, ValueError, "desc0 must have shape [N, C]"),
        (torch.ones(3, 8, dtype=torch.int64), torch.randn(3, 8), {}, TypeError, "floating"),
        (torch.full((3, 8), float("nan")), torch.randn(3, 8), {}, ValueError, "NaN or inf"),
        (np.zeros((3, 8)), torch.randn(3, 8), {}, TypeError, "desc0 must be a torch.Tensor"),
        (torch.randn(3, 8), torch.randn(3, 8), {"ratio": 0.0}, ValueError, "ratio must be in"),
        (torch.randn(3, 8), torch.randn(3, 8), {"ratio": 1.5}, ValueError, "ratio must be in"),
        (
            torch.randn(3, 8),
            torch.randn(3, 8),
            {"max_distance": -1.0},
            ValueError,
            "max_distance must be >= 0",
        ),
    ],
)
def test_mnn_refuses_bad_input(desc0, desc1, kwargs, error, message):
    with pytest.raises(error, match=re.escape(message)):
        mutual_nearest_neighbours(desc0, desc1, **kwargs)
