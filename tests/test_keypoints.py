"""Keypoint selection (NMS, threshold, top-k, border), descriptor sampling, and centre crop."""

from __future__ import annotations

import re

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from neurofeat.features.keypoints import (
    default_top_k,
    detect_keypoints,
    detect_keypoints_batch,
    nms_mask,
    sample_descriptors,
    sample_descriptors_bilinear,
)
from neurofeat.input.crop import (
    center_crop,
    check_size,
    crop_offset,
    keypoints_to_crop,
    keypoints_to_full,
    valid_crop_size,
)


def _hand_map() -> torch.Tensor:
    prob = torch.zeros(8, 9)
    prob[2, 2] = 0.9  # strongest
    prob[2, 4] = 0.5  # 2 columns from 0.9: inside its 5x5 window -> suppressed
    prob[1, 7] = 0.7  # 3 columns from 0.5, 5 from 0.9: survives (x=7, y=1)
    prob[6, 6] = 0.3  # far from all: survives
    prob[7, 0] = 0.2  # corner: survives unless border removal
    return prob


def test_nms_keeps_only_window_maxima_on_a_hand_made_map():
    keep = nms_mask(_hand_map()) & (_hand_map() > 0)
    assert sorted(map(tuple, torch.nonzero(keep).tolist())) == [(1, 7), (2, 2), (6, 6), (7, 0)]


def test_detect_keypoints_returns_xy_as_column_row_sorted_by_score():
    kp = detect_keypoints(_hand_map())
    assert kp.xy.dtype == torch.float32
    assert kp.xy.tolist() == [[2.0, 2.0], [7.0, 1.0], [6.0, 6.0], [0.0, 7.0]]
    torch.testing.assert_close(kp.scores, torch.tensor([0.9, 0.7, 0.3, 0.2]))
    assert len(kp) == 4


def test_detect_keypoints_threshold_border_and_top_k():
    prob = _hand_map()
    assert detect_keypoints(prob, threshold=0.3).xy.tolist() == [[2.0, 2.0], [7.0, 1.0]]
    # 8x9 map. border=1 drops row 7 / column 0, i.e. (x=0, y=7); border=2 also drops row 1 and
    # row 6 (the last two rows are 6 and 7), i.e. (7, 1) and (6, 6).
    assert detect_keypoints(prob, border=1).xy.tolist() == [[2.0, 2.0], [7.0, 1.0], [6.0, 6.0]]
    assert detect_keypoints(prob, border=2).xy.tolist() == [[2.0, 2.0]]
    assert detect_keypoints(prob, top_k=2).scores.tolist() == pytest.approx([0.9, 0.7])


def test_nms_suppresses_a_neighbour_at_distance_two_but_not_three():
    prob = torch.zeros(5, 9)
    prob[2, 2], prob[2, 4], prob[2, 7] = 0.9, 0.8, 0.6
    assert detect_keypoints(prob).xy.tolist() == [[2.0, 2.0], [7.0, 2.0]]
    prob = torch.zeros(5, 9)
    prob[2, 2], prob[2, 4] = 0.9, 0.8
    assert detect_keypoints(prob, nms_size=3).xy.tolist() == [[2.0, 2.0], [4.0, 2.0]]


def test_top_k_takes_the_highest_nms_maxima_in_descending_order():
    prob = torch.rand(40, 48, generator=torch.Generator().manual_seed(1))
    all_maxima = detect_keypoints(prob, top_k=prob.numel())
    top = detect_keypoints(prob, top_k=5)
    assert torch.all(all_maxima.scores[1:] <= all_maxima.scores[:-1])
    torch.testing.assert_close(top.scores, all_maxima.scores[:5])
    torch.testing.assert_close(top.xy, all_maxima.xy[:5])
    for (x, y), score in zip(top.xy.long().tolist(), top.scores.tolist(), strict=True):
        assert prob[y, x].item() == score


def test_equal_scores_keep_raster_order():
    prob = torch.zeros(10, 10)
    prob[7, 1] = prob[1, 8] = prob[1, 2] = 0.5
    assert detect_keypoints(prob).xy.tolist() == [[2.0, 1.0], [8.0, 1.0], [1.0, 7.0]]


def test_default_top_k_is_half_the_longer_side():
    assert default_top_k(480, 640) == 320
    assert default_top_k(160, 240) == 120
    prob = torch.zeros(40, 48)
    prob[::3, ::3] = torch.arange(1, 14 * 16 + 1, dtype=torch.float32).reshape(14, 16) / 1000
    kp = detect_keypoints(prob)  # 224 isolated peaks, 24 kept
    assert len(kp) == 24
    assert kp.scores[0].item() == pytest.approx(0.224)


def test_batch_detection_equals_per_image_detection():
    prob = torch.rand(3, 1, 16, 24, generator=torch.Generator().manual_seed(2))
    batch = detect_keypoints_batch(prob, top_k=7)
    assert len(batch) == 3
    for b in range(3):
        single = detect_keypoints(prob[b, 0], top_k=7)
        torch.testing.assert_close(batch[b].xy, single.xy)
        torch.testing.assert_close(batch[b].scores, single.scores)
    assert detect_keypoints(prob[:1]).xy.shape[1] == 2  # [1, 1, H, W] is one map


@pytest.mark.parametrize(
    ("call", "error", "message"),
    [
        (lambda: detect_keypoints(torch.full((4, 4), float("nan"))), ValueError, "contains NaN"),
        (lambda: detect_keypoints(torch.rand(4, 4), nms_size=4), ValueError, "must be odd"),
        (lambda: detect_keypoints(torch.rand(4, 4), top_k=0), ValueError, "top_k must be"),
        (lambda: detect_keypoints(torch.rand(4, 4), border=-1), ValueError, "border must be"),
        (lambda: detect_keypoints(torch.ones(4, 4, dtype=torch.int64)), TypeError, "floating"),
        (lambda: detect_keypoints(torch.rand(2, 4, 4)), ValueError, "detect_keypoints_batch"),
        (lambda: detect_keypoints(np.zeros((4, 4))), TypeError, "must be a torch.Tensor"),
        (lambda: detect_keypoints_batch(torch.rand(4, 4)), ValueError, "[B, H, W]"),
    ],
)
def test_keypoint_detection_refuses_bad_input(call, error, message):
    with pytest.raises(error, match=re.escape(message)):
        call()


# --- descriptor sampling ------------------------------------------------------------------------


def test_sample_descriptors_reads_the_pixel_at_x_column_y_row():
    height, width = 6, 9
    rows, cols = torch.meshgrid(torch.arange(height), torch.arange(width), indexing="ij")
    desc = torch.stack([cols, rows, cols * 100 + rows]).float()  # [3, H, W] encodes (x, y)
    xy = torch.tensor([[0.0, 0.0], [8.0, 5.0], [3.0, 1.0], [2.4, 4.6]])
    out = sample_descriptors(desc, xy)
    assert out.shape == (4, 3)
    assert out[:, 0].tolist() == [0.0, 8.0, 3.0, 2.0]  # 2.4 -> nearest pixel 2
    assert out[:, 1].tolist() == [0.0, 5.0, 1.0, 5.0]
    with pytest.raises(ValueError, match=re.escape("keypoint 0 at (x, y) = (9.0, 0.0) is outside")):
        sample_descriptors(desc, torch.tensor([[9.0, 0.0]]))


def test_bilinear_sampling_of_the_coarse_map_equals_the_heads_upsampling():
    raw = torch.randn(16, 3, 4, generator=torch.Generator().manual_seed(3))
    up = F.interpolate(raw[None], scale_factor=8, mode="bilinear", align_corners=False)[0]
    up = up / (up.norm(dim=0, keepdim=True) + 1e-6)
    rows, cols = torch.meshgrid(torch.arange(24), torch.arange(32), indexing="ij")
    xy = torch.stack([cols.flatten(), rows.flatten()], dim=1).float()  # every pixel, borders too
    torch.testing.assert_close(
        sample_descriptors_bilinear(raw, xy), sample_descriptors(up, xy), atol=1e-6, rtol=0
    )


def test_bilinear_sampling_interpolates_between_pixels():
    raw = torch.randn(8, 3, 4, generator=torch.Generator().manual_seed(4))
    xy = torch.tensor([[10.0, 9.0], [11.0, 9.0], [10.5, 9.0]])
    d = sample_descriptors_bilinear(raw, xy, normalize=False)
    torch.testing.assert_close(d[2], (d[0] + d[1]) / 2)
    unit = sample_descriptors_bilinear(raw, xy)
    torch.testing.assert_close(unit.norm(dim=1), torch.ones(3), atol=1e-5, rtol=0)
    with pytest.raises(ValueError, match="outside the 24x32 image"):
        sample_descriptors_bilinear(raw, torch.tensor([[31.5, 0.0]]))


# --- centre crop --------------------------------------------------------------------------------


def test_valid_crop_size_takes_the_largest_multiple_of_40():
    assert valid_crop_size(180, 240) == (160, 240)
    assert valid_crop_size(480, 640) == (480, 640)
    assert valid_crop_size(181, 279) == (160, 240)
    with pytest.raises(ValueError, match="too small"):
        valid_crop_size(30, 640)


def test_center_crop_of_ecd_frames_keeps_the_middle_rows():
    full = np.arange(180 * 240).reshape(180, 240)
    crop = center_crop(full, (160, 240))
    np.testing.assert_array_equal(crop, full[10:170])
    batch = torch.arange(2 * 10 * 180 * 240, dtype=torch.float32).reshape(2, 10, 180, 240)
    torch.testing.assert_close(center_crop(batch), batch[..., 10:170, :])
    assert center_crop(batch).shape == (2, 10, 160, 240)


def test_crop_offset_puts_the_odd_pixel_at_the_top_left_like_superevent():
    assert crop_offset((181, 243), (160, 240)) == (2, 11)
    assert crop_offset((480, 640), (480, 640)) == (0, 0)


def test_center_crop_refuses_sizes_that_are_not_multiples_of_40():
    full = np.zeros((180, 240))
    message = (
        "crop size 180x240: height 180 is not a multiple of 40 (nearest valid: 160 or 200); "
        "centre-crop 180x240 to 160x240"
    )
    with pytest.raises(ValueError, match=re.escape(message)):
        center_crop(full, (180, 240))
    with pytest.raises(ValueError, match=re.escape("larger than the input 180x240; the largest")):
        center_crop(full, (200, 240))
    with pytest.raises(ValueError, match=re.escape("width 250 is not a multiple of 40")):
        check_size(160, 250, what="model input")
    check_size(480, 640)  # valid: no error


def test_keypoint_shift_round_trips_and_addresses_the_same_pixel():
    rng = np.random.default_rng(5)
    full = rng.random((181, 243))
    crop = center_crop(full, (160, 240))
    xy_crop = np.stack([rng.integers(0, 240, 50), rng.integers(0, 160, 50)], 1).astype(np.float32)
    xy_full = keypoints_to_full(xy_crop, full.shape, crop.shape)
    xs, ys = xy_crop[:, 0].astype(int), xy_crop[:, 1].astype(int)
    xf, yf = xy_full[:, 0].astype(int), xy_full[:, 1].astype(int)
    np.testing.assert_array_equal(crop[ys, xs], full[yf, xf])
    np.testing.assert_array_equal(keypoints_to_crop(xy_full, full.shape, crop.shape), xy_crop)
    xy_t = torch.from_numpy(xy_crop)
    shifted = keypoints_to_full(xy_t, (181, 243), (160, 240))
    assert shifted.dtype == torch.float32
    torch.testing.assert_close(shifted, torch.from_numpy(xy_full))
    with pytest.raises(ValueError, match=re.escape("shape [N, 2] as (x, y)")):
        keypoints_to_full(xy_crop[:, :1], full.shape, crop.shape)
