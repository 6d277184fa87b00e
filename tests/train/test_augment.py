"""Homographic warps move inputs and labels together; event noises do what they claim."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from neurofeat.data import EventChunk
from neurofeat.training.augment import (
    EventNoiseConfig,
    HomographyConfig,
    apply_event_noise,
    contrast_fluctuation,
    defective_pixels,
    quantize_timestamps,
    sample_homography,
    warp_image,
    warp_points,
)


def _grid_events(height: int, width: int, per_pixel: int = 1) -> EventChunk:
    pix = np.repeat(np.arange(height * width), per_pixel)
    t = np.arange(len(pix), dtype=np.int64)
    return EventChunk.from_arrays(t, pix % width, pix // width, pix % 2)


def test_identity_homography_leaves_image_unchanged_and_valid():
    img = torch.rand(3, 40, 80, dtype=torch.float64)
    out, valid = warp_image(img, np.eye(3))
    assert torch.allclose(out, img, atol=1e-12)  # float32 grids round pixel centres at ~1e-6
    assert valid.all()


def test_warped_delta_lands_where_warp_points_says():
    h, w = 60, 90
    rng = np.random.default_rng(4)
    hom = sample_homography(h, w, HomographyConfig(max_rotation_deg=15, perspective=0.2), rng)
    img = torch.zeros(1, h, w)
    x, y = 40, 25
    img[0, y, x] = 1.0
    out, valid = warp_image(img, hom, mode="bilinear")
    expected = warp_points(np.array([[x, y]]), hom)[0]
    rows, cols = torch.nonzero(out[0] > 0, as_tuple=True)
    weights = out[0, rows, cols]
    centre = np.array(
        [(cols * weights).sum() / weights.sum(), (rows * weights).sum() / weights.sum()]
    )
    assert np.linalg.norm(centre - expected) < 1.0
    assert valid[int(round(expected[1])), int(round(expected[0]))]


def test_pixels_without_source_are_invalid():
    shift = np.array([[1.0, 0, 10], [0, 1.0, 0], [0, 0, 1.0]])  # content moves 10 px right
    out, valid = warp_image(torch.ones(1, 20, 40), shift, mode="nearest")
    assert not valid[:, :10].any() and valid[:, 10:].all()
    assert (out[0, :, :10] == 0).all()


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31), angle=st.floats(0.0, 45.0))
def test_pure_rotation_homography_keeps_centre_and_bounds_angle(seed, angle):
    cfg = HomographyConfig(
        max_rotation_deg=angle, max_scale=0.0, translation_frac=0.0, perspective=0.0
    )
    hom = sample_homography(41, 61, cfg, np.random.default_rng(seed))
    centre = warp_points(np.array([[30.0, 20.0]]), hom)[0]
    assert np.allclose(centre, [30.0, 20.0], atol=1e-9)
    assert math.degrees(abs(math.atan2(hom[1, 0], hom[0, 0]))) <= angle + 1e-9


def test_contrast_fluctuation_rate_matches_mean_inverse_threshold():
    # c ~ U(1-a, 1+a): E[1/c] = ln((1+a)/(1-a)) / (2a); 1 event per pixel on 200x200 pixels.
    a = 0.5
    events = _grid_events(200, 200)
    out = contrast_fluctuation(events, 200, 200, a, np.random.default_rng(0))
    expected = math.log((1 + a) / (1 - a)) / (2 * a) * len(events)
    assert abs(len(out) - expected) < 4 * math.sqrt(len(events))
    assert np.all(np.diff(out.t) >= 0)
    assert contrast_fluctuation(events, 200, 200, 0.0, np.random.default_rng(0)) is events


def test_quantize_timestamps_floors_to_multiples():
    ev = EventChunk.from_arrays(
        np.array([0, 999, 1000, 1999, 2500]), np.zeros(5), np.zeros(5), np.ones(5)
    )
    out = quantize_timestamps(ev, 1000)
    assert out.t.tolist() == [0, 0, 1000, 1000, 2000]


def test_dead_pixels_remove_events_and_hot_pixels_add_poisson_events():
    events = _grid_events(50, 50)
    rng = np.random.default_rng(1)
    none_left = defective_pixels(
        events, 50, 50, rng, dead_fraction=1.0, hot_fraction=0.0, hot_rate_hz=0.0,
        t_start_us=0, t_end_us=100_000,
    )  # fmt: skip
    assert len(none_left) == 0
    hot = defective_pixels(
        EventChunk.empty(), 50, 50, rng, dead_fraction=0.0, hot_fraction=0.04, hot_rate_hz=1000.0,
        t_start_us=0, t_end_us=100_000,
    )  # fmt: skip
    pixels = set((hot.y.astype(int) * 50 + hot.x).tolist())
    assert len(pixels) <= 100  # 4 % of 2500 pixels
    assert abs(len(hot) - 100 * 100) < 5 * 100  # 100 pixels x Poisson(100)
    assert hot.t.min() >= 0 and hot.t.max() <= 100_000 and np.all(np.diff(hot.t) >= 0)


def test_apply_event_noise_is_reproducible_from_the_seed():
    events = _grid_events(30, 40, per_pixel=2)
    cfg = EventNoiseConfig(timestamp_quantum_us=10)
    a = apply_event_noise(events, cfg, 30, 40, np.random.default_rng(7), 0, 5000)
    b = apply_event_noise(events, cfg, 30, 40, np.random.default_rng(7), 0, 5000)
    assert np.array_equal(a.t, b.t) and np.array_equal(a.x, b.x) and np.array_equal(a.p, b.p)
    assert np.all(a.t % 10 == 0)


def test_bad_augmentation_settings_are_refused_by_name():
    with pytest.raises(ValueError, match="max_scale"):
        HomographyConfig(max_scale=1.5)
    with pytest.raises(TypeError, match="timestamp_quantum_us"):
        EventNoiseConfig(timestamp_quantum_us=1.5)
    with pytest.raises(ValueError, match="contrast_fluctuation"):
        EventNoiseConfig(contrast_fluctuation=1.0)
    with pytest.raises(ValueError, match=r"homography must have shape"):
        warp_image(torch.zeros(2, 1, 8, 8), np.zeros((3, 3, 3)))
