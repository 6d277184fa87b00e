import cv2
import numpy as np
import pytest
import skimage.data
from scipy.spatial.transform import Rotation

from neurofeat.data.simulator import SimulatorConfig, simulate
from neurofeat.evaluation.classical import (
    ClassicalConfig,
    ClassicalFeatures,
    classical_pair,
    detect_and_describe,
    event_frame_to_uint8,
    match_features,
)
from neurofeat.evaluation.pose import PairMatches, evaluate_pairs


def _photo_and_warp():
    """scikit-image's camera photo and a view of it rotated 8 deg, scaled 0.9, shifted."""
    img = skimage.data.camera()[::2, ::2]  # 256 x 256, keeps the test fast
    h, w = img.shape
    hom = cv2.getRotationMatrix2D((w / 2, h / 2), 8.0, 0.9)
    hom = np.vstack([hom, [0, 0, 1]])
    hom[:2, 2] += [6.0, -4.0]
    return img, cv2.warpPerspective(img, hom, (w, h)), hom


def _fraction_consistent(pair: PairMatches, hom: np.ndarray, tol_px: float = 3.0) -> float:
    a, b = pair.matched_points()
    proj = cv2.perspectiveTransform(a.reshape(-1, 1, 2), hom).reshape(-1, 2)
    return float((np.linalg.norm(proj - b, axis=1) < tol_px).mean())


@pytest.mark.parametrize("method", ["orb", "sift"])
def test_baseline_matches_a_warped_photo(method):
    img, warped, hom = _photo_and_warp()
    pair = classical_pair(img, warped, config=ClassicalConfig(method=method))
    assert pair.keypoints_a.dtype == np.float32 and pair.keypoints_a.shape[1] == 2
    assert len(pair.keypoints_a) <= 256 // 2  # the learned pipeline's top-k, max(H, W) / 2
    assert pair.matches.dtype == np.int64 and pair.matches.shape[1] == 2
    assert len(pair.matches) >= 30
    # plain cross-check matching (no ratio test) keeps some wrong matches; chance level is ~0
    assert _fraction_consistent(pair, hom) > 0.6


def test_baseline_on_an_event_like_float_frame_with_hot_pixels():
    img, warped, hom = _photo_and_warp()

    def event_frame(gray):
        # events fire on brightness edges: gradient magnitude of log intensity, float64
        log = np.log1p(gray.astype(np.float64))
        gy, gx = np.gradient(log)
        return np.hypot(gx, gy) * 20.0

    fa, fb = event_frame(img), event_frame(warped)
    rng = np.random.default_rng(0)
    for f in (fa, fb):  # defective pixels with huge counts
        f[rng.integers(0, 256, 20), rng.integers(0, 256, 20)] = 1e5
    pair = classical_pair(fa, fb, config=ClassicalConfig(method="sift", blur_sigma_px=1.0))
    assert len(pair.matches) >= 20
    assert _fraction_consistent(pair, hom) > 0.6


def test_uint8_scaling_clips_hot_pixels_by_percentile():
    frame = np.tile(np.arange(1.0, 11.0), (20, 1))  # one hot pixel is < 1 % of the pixels
    frame[0, 0] = 1e6
    out = event_frame_to_uint8(frame, percentile=99.0)
    assert out.dtype == np.uint8 and out[0, 0] == 255
    # ordinary values keep their spread instead of collapsing to 0 under the hot pixel
    assert out[5, 9] == 255 and 20 < out[5, 4] < 150
    plain = event_frame_to_uint8(frame, percentile=100.0)
    assert plain[5, 4] == 0
    assert not event_frame_to_uint8(np.full((9, 9), 3.0)).any()
    u8 = np.arange(100, dtype=np.uint8).reshape(10, 10)
    assert event_frame_to_uint8(u8) is u8


def test_cross_check_matching_is_mutual():
    img, warped, _ = _photo_and_warp()
    cfg = ClassicalConfig(method="orb")
    fa, fb = detect_and_describe(img, cfg), detect_and_describe(warped, cfg)
    matches = match_features(fa, fb)
    da = fa.descriptors[matches[:, 0]]
    dist_ab = np.unpackbits(da[:, None, :] ^ fb.descriptors[None], axis=2).sum(2)  # [M, Nb]
    dist_all = np.unpackbits(fa.descriptors[:, None, :] ^ fb.descriptors[None], axis=2).sum(2)
    for row, (i, j) in enumerate(matches):
        assert dist_ab[row, j] == dist_ab[row].min()
        assert dist_all[i, j] == dist_all[:, j].min()
    assert np.all(np.diff(matches[:, 0]) >= 0)
    assert np.all(np.diff(fa.scores) <= 0)


def test_classical_output_feeds_evaluate_pairs():
    """A plane seen by two cameras: the warp is the plane homography K (R + t n^T / d) K^-1."""
    img = skimage.data.camera()[::2, ::2]
    h, w = img.shape
    k = np.array([[200.0, 0, w / 2], [0, 200.0, h / 2], [0, 0, 1]])
    r_ba = Rotation.from_rotvec(np.radians([2, 6, 1])).as_matrix()
    t_ba = np.array([-0.3, 0.05, 0.02])
    hom = k @ (r_ba + np.outer(t_ba, [0, 0, 1.0]) / 2.0) @ np.linalg.inv(k)
    warped = cv2.warpPerspective(img, hom, (w, h))
    pose_a = np.array([0, 0, 0, 0, 0, 0, 0, 1.0])
    pose_b = np.concatenate([[0.1], -r_ba.T @ t_ba, Rotation.from_matrix(r_ba.T).as_quat()])
    pair = classical_pair(img, warped, 0, 1, ClassicalConfig(method="sift"))
    table, summary = evaluate_pairs([pair], np.stack([pose_a, pose_b]), k, ransac_threshold_px=1.0)
    assert table.loc[0, "num_matches"] == len(pair.matches)
    assert table.loc[0, "num_keypoints_a"] == len(pair.keypoints_a)
    assert table.loc[0, "gt_angle_deg"] == pytest.approx(41**0.5, rel=1e-6)  # |(2, 6, 1)| deg
    assert 0 < table.loc[0, "num_inliers"] <= len(pair.matches)
    assert set(summary) >= {"auc@5", "auc@10", "auc@20", "mean_inlier_ratio"}


def test_empty_frame_gives_no_keypoints_and_no_matches():
    blank = np.zeros((64, 64))
    feats = detect_and_describe(blank, ClassicalConfig(method="orb"))
    assert isinstance(feats, ClassicalFeatures) and len(feats) == 0
    assert feats.descriptors.shape == (0, 32)
    assert match_features(feats, feats).shape == (0, 2)


def test_bad_frames_and_config_are_rejected():
    with pytest.raises(ValueError, match=r"frame_a must be a 2-D event frame"):
        classical_pair(np.zeros((2, 16, 16)), np.zeros((16, 16)))
    with pytest.raises(ValueError, match="NaN"):
        detect_and_describe(np.full((16, 16), np.nan))
    with pytest.raises(ValueError, match="method"):
        ClassicalConfig(method="surf")
    with pytest.raises(ValueError, match="percentile"):
        ClassicalConfig(percentile=0.0)
    orb = detect_and_describe(skimage.data.camera()[::4, ::4], ClassicalConfig(method="orb"))
    sift = detect_and_describe(skimage.data.camera()[::4, ::4], ClassicalConfig(method="sift"))
    with pytest.raises(ValueError, match="cannot match orb"):
        match_features(orb, sift)


def test_sift_on_simulated_frames_recovers_the_simulator_poses():
    """Cross-module check of the pose convention: simulator frames + its camera-to-world poses."""
    seq = simulate(
        SimulatorConfig(duration_s=0.5, render_rate_hz=100.0, frame_rate_hz=20.0, with_depth=False)
    )
    cam = seq.intrinsics
    k = np.array([[cam.fx, 0, cam.cx], [0, cam.fy, cam.cy], [0, 0, 1]])
    cfg = ClassicalConfig(method="sift")
    pairs = [classical_pair(seq.frames[0], seq.frames[j], 0, j, cfg) for j in range(1, 11)]
    table, summary = evaluate_pairs(pairs, seq.frame_poses, k, max_depth_ratio=1e3)
    assert table["success"].all()
    # a wrong convention (inverse or transposed relative rotation) gives errors near 2x the angle
    assert summary["improved_ratio"] == 1.0
    assert (table["rotation_error_deg"] < 0.6 * table["gt_angle_deg"]).all()
    assert table["rotation_error_deg"].median() < 1.5
