import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from neurofeat.evaluation.plots import plot_recall_curves
from neurofeat.evaluation.pose import (
    FAILURE_ERROR_DEG,
    PairMatches,
    estimate_relative_pose,
    evaluate_pairs,
    mean_pose_auc,
    pose_auc,
    recall_curve,
    relative_pose,
    rotation_error_deg,
    select_pairs,
    validate_poses,
)

# wide field of view (100 deg horizontally) so that 45-degree pairs still overlap
K = np.array([[200.0, 0.0, 240.0], [0.0, 200.0, 180.0], [0.0, 0.0, 1.0]])
W, H = 480, 360


def _pose(t, position, rotvec_deg):
    q = Rotation.from_rotvec(np.radians(rotvec_deg)).as_quat()  # x y z w
    return np.concatenate([[t], position, q])


def _trajectory(rate_deg_s, duration_s=4.0, hz=100.0, speed_m_s=0.3):
    """Yaw at a constant rate while translating sideways and wobbling in pitch."""
    ts = np.arange(0.0, duration_s, 1.0 / hz)
    return np.stack(
        [
            _pose(t, [speed_m_s * t, 0.05 * np.sin(t), 0.0], [2 * np.sin(3 * t), rate_deg_s * t, 0])
            for t in ts
        ]
    )


def _project(points_w, pose, dist=None):
    """Pixel (x, y) of world points seen by a camera-to-world pose, and a visibility mask."""
    r_wc = Rotation.from_quat(pose[4:8]).as_matrix()
    x_c = (points_w - pose[1:4]) @ r_wc  # R_wc^T (X_w - p)
    z = x_c[:, 2]
    safe = np.where(z > 1e-6, z, 1.0)
    if dist is None:
        uv = (x_c @ K.T)[:, :2] / safe[:, None]
    else:
        uv, _ = cv2.projectPoints(x_c, np.zeros(3), np.zeros(3), K, dist)
        uv = uv.reshape(-1, 2)
    visible = (z > 0.5) & (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
    return uv, visible


def _scene(rng, n=3000):
    """Points on a cylinder of radius 4-8 m around the start, so they stay visible while yawing."""
    ang = rng.uniform(-np.pi, np.pi, n)
    rad = rng.uniform(4.0, 8.0, n)
    return np.stack([rad * np.sin(ang), rng.uniform(-3, 3, n), rad * np.cos(ang)], axis=1)


# --------------------------------------------------------------------------- AUC


def test_auc_hand_computed():
    # recall curve (0,0) -> (1, .5) -> (3, 1), flat afterwards
    auc = pose_auc([3.0, 1.0], thresholds_deg=(2.0, 5.0))
    assert auc[2.0] == pytest.approx((0.5 * 1 * 0.5 + 0.5 * 1) / 2)  # 0.375
    assert auc[5.0] == pytest.approx((0.25 + 1.5 + 2.0) / 5)  # 0.75
    assert pose_auc([0.0, 0.0])[5.0] == pytest.approx(1.0)
    assert pose_auc([FAILURE_ERROR_DEG] * 3) == {5.0: 0.0, 10.0: 0.0, 20.0: 0.0}
    # one perfect pair of four, the rest failed: the curve jumps to 1/4 at 0
    assert pose_auc([0.0, 180.0, 180.0, 180.0])[10.0] == pytest.approx(0.25)
    x, y = recall_curve([3.0, 1.0])
    np.testing.assert_allclose(x, [0, 1, 3])
    np.testing.assert_allclose(y, [0, 0.5, 1])


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(0.0, 60.0), min_size=1, max_size=40))
def test_auc_bounded_monotone_and_hurt_by_failures(errors):
    auc = pose_auc(errors, thresholds_deg=(5.0, 10.0, 20.0))
    values = [auc[5.0], auc[10.0], auc[20.0]]
    assert all(0.0 <= v <= 1.0 for v in values)
    assert values[0] <= values[1] + 1e-12 <= values[2] + 2e-12
    with_failure = pose_auc(errors + [FAILURE_ERROR_DEG])
    assert all(with_failure[k] <= auc[k] + 1e-12 for k in auc)


def test_auc_rejects_empty_and_non_finite():
    with pytest.raises(ValueError, match="empty"):
        pose_auc([])
    with pytest.raises(ValueError, match="finite"):
        pose_auc([1.0, np.nan])


# --------------------------------------------------------------------------- pairs


def test_pair_selection_first_crossings_on_constant_yaw():
    poses = _trajectory(rate_deg_s=40.0, duration_s=3.0)
    pairs = select_pairs(poses)
    assert not pairs.empty
    refs = sorted(pairs["ref"].unique())
    assert refs[0] == 0
    for ref in refs:
        sub = pairs[pairs["ref"] == ref]
        assert len(sub) == 45 and sub["threshold_deg"].tolist() == list(range(1, 46))
        for row in sub.itertuples():
            r_ab, _ = relative_pose(poses[row.ref], poses[row.query])
            angle = np.degrees(Rotation.from_matrix(r_ab).magnitude())
            assert angle == pytest.approx(row.angle_deg)
            assert angle >= row.threshold_deg and row.dt_s <= 2.0
            r_prev, _ = relative_pose(poses[row.ref], poses[row.query - 1])
            prev = np.degrees(Rotation.from_matrix(r_prev).magnitude())
            assert prev < row.threshold_deg or row.query - 1 == row.ref
    # non-overlapping: the second reference starts right after the first one's 45-degree pose
    last_first = pairs[pairs["ref"] == refs[0]]["query"].max()
    assert refs[1] == last_first + 1


def test_pair_selection_needs_45_degrees_within_2_s_unless_relaxed():
    slow = _trajectory(rate_deg_s=10.0, duration_s=3.0)  # 20 degrees in 2 s
    assert select_pairs(slow).empty
    relaxed = select_pairs(slow, require_all_thresholds=False)
    assert relaxed["threshold_deg"].max() == 20.0
    assert relaxed["dt_s"].max() <= 2.0


def test_pair_selection_jump_gives_one_pair_for_several_thresholds():
    poses = np.stack([_pose(0.1 * i, [0, 0, 0], [0, a, 0]) for i, a in enumerate([0, 0.5, 3.2, 4])])
    pairs = select_pairs(poses, thresholds_deg=[1, 2, 3, 4])
    assert pairs[["query", "threshold_deg"]].values.tolist() == [[2, 1.0], [3, 4.0]]


def test_bad_poses_are_rejected_with_the_row():
    good = _trajectory(10.0, duration_s=0.05)
    with pytest.raises(ValueError, match=r"shape \[N, 8\]"):
        validate_poses(good[:, :7])
    bad = good.copy()
    bad[2, 0] = -1.0
    with pytest.raises(ValueError, match="row 2"):
        validate_poses(bad)
    bad = good.copy()
    bad[1, 4:8] = 0
    with pytest.raises(ValueError, match="row 1 has a zero quaternion"):
        validate_poses(bad)


# --------------------------------------------------------------------------- estimation


def test_relative_pose_convention_maps_camera_a_to_camera_b():
    rng = np.random.default_rng(1)
    pa = _pose(0, [0.3, -0.2, 0.1], [5, -20, 3])
    pb = _pose(1, [1.0, 0.1, -0.4], [-4, 15, 10])
    r_ba, t_ba = relative_pose(pa, pb)
    x_w = rng.normal(size=(10, 3))
    to_cam = lambda p: (x_w - p[1:4]) @ Rotation.from_quat(p[4:8]).as_matrix()  # noqa: E731
    np.testing.assert_allclose(to_cam(pa) @ r_ba.T + t_ba, to_cam(pb), atol=1e-12)


@pytest.mark.parametrize("outlier_fraction", [0.0, 0.3])
def test_recover_pose_on_synthetic_projections(outlier_fraction):
    rng = np.random.default_rng(2)
    pa = _pose(0, [0, 0, 0], [0, 0, 0])
    pb = _pose(1, [0.5, 0.05, 0.1], [2, 12, -3])
    pts = _scene(rng)
    ua, va = _project(pts, pa)
    ub, vb = _project(pts, pb)
    keep = va & vb
    ua, ub = ua[keep][:300], ub[keep][:300]
    n_out = int(outlier_fraction * len(ua))
    ub = ub.copy()
    ub[:n_out] = rng.uniform([0, 0], [W, H], (n_out, 2))
    est = estimate_relative_pose(ua, ub, K, ransac_threshold_px=1.0)
    r_gt, t_gt = relative_pose(pa, pb)
    assert est.success
    # Exact inliers only: exact. With outliers, OpenCV's RANSAC keeps a minimal-sample model (no
    # refit on all inliers), so any model within the threshold can win: bound = threshold / focal.
    tol_deg = 1e-6 if n_out == 0 else np.degrees(1.0 / K[0, 0])
    assert rotation_error_deg(est.rotation, r_gt) < tol_deg
    assert np.dot(est.translation, t_gt / np.linalg.norm(t_gt)) > 0.999
    if n_out:
        # the outliers are rejected (a random match can fall near its epipolar line by chance)
        assert est.inlier_mask[:n_out].mean() < 0.1
        assert est.inlier_mask[n_out:].mean() > 0.95


def test_recover_pose_undistorts_points_when_distortion_given():
    rng = np.random.default_rng(3)
    dist = np.array([-0.2, 0.05, 0.001, -0.001, 0.0])
    pa = _pose(0, [0, 0, 0], [0, 0, 0])
    pb = _pose(1, [0.4, 0.0, 0.1], [0, 10, 2])
    pts = _scene(rng)
    ua, va = _project(pts, pa, dist)
    ub, vb = _project(pts, pb, dist)
    keep = va & vb
    r_gt, _ = relative_pose(pa, pb)
    with_dist = estimate_relative_pose(ua[keep], ub[keep], K, dist, ransac_threshold_px=1.0)
    ignored = estimate_relative_pose(ua[keep], ub[keep], K, None, ransac_threshold_px=1.0)
    assert rotation_error_deg(with_dist.rotation, r_gt) < 0.05
    assert with_dist.num_inliers > ignored.num_inliers


def test_near_pure_rotation_fails_cheirality_unless_depth_ratio_raised():
    rng = np.random.default_rng(5)
    pa = _pose(0, [0, 0, 0], [0, 0, 0])
    pb = _pose(1, [0.02, 0.0, 0.0], [0, 5, 0])  # 2 cm of travel, points 4-8 m away
    pts = _scene(rng)
    ua, va = _project(pts, pa)
    ub, vb = _project(pts, pb)
    keep = va & vb
    r_gt, _ = relative_pose(pa, pb)
    default = estimate_relative_pose(ua[keep], ub[keep], K)
    assert not default.success  # OpenCV's distanceThresh=50 rejects every point
    raised = estimate_relative_pose(ua[keep], ub[keep], K, max_depth_ratio=1e4)
    assert raised.success and rotation_error_deg(raised.rotation, r_gt) < 1e-3


def test_too_few_matches_is_a_failure_scored_180():
    est = estimate_relative_pose(np.zeros((4, 2)), np.zeros((4, 2)), K)
    assert not est.success and est.num_inliers == 0
    assert rotation_error_deg(None, np.eye(3)) == FAILURE_ERROR_DEG
    rot = Rotation.from_rotvec([0, np.radians(7.0), 0]).as_matrix()
    assert rotation_error_deg(rot, np.eye(3)) == pytest.approx(7.0)


def test_estimation_input_errors_name_the_argument():
    with pytest.raises(ValueError, match="keypoints_a has 3 points but keypoints_b has 2"):
        estimate_relative_pose(np.zeros((3, 2)), np.zeros((2, 2)), K)
    with pytest.raises(ValueError, match="camera_matrix"):
        estimate_relative_pose(np.zeros((5, 2)), np.zeros((5, 2)), np.eye(2))
    with pytest.raises(ValueError, match="dist_coeffs"):
        estimate_relative_pose(np.zeros((5, 2)), np.zeros((5, 2)), K, np.zeros(3))
    with pytest.raises(ValueError, match="ransac_threshold_px"):
        estimate_relative_pose(np.zeros((5, 2)), np.zeros((5, 2)), K, ransac_threshold_px=0)


# --------------------------------------------------------------------------- pipeline


def test_evaluate_pairs_on_simulated_sequence_with_ground_truth_keypoints():
    rng = np.random.default_rng(4)
    poses = _trajectory(rate_deg_s=40.0, duration_s=2.0, hz=50.0, speed_m_s=2.0)
    pairs = select_pairs(poses)
    assert len(pairs) >= 40
    pts = _scene(rng)
    items = []
    for row in pairs.itertuples():
        ua, va = _project(pts, poses[row.ref])
        ub, vb = _project(pts, poses[row.query])
        keep = np.flatnonzero(va & vb)[:200]
        # keypoints: all visible points; matches: the true correspondences plus 20 % outliers
        kpa, kpb = ua[va], ub[vb]
        ia = np.searchsorted(np.flatnonzero(va), keep)
        ib = np.searchsorted(np.flatnonzero(vb), keep)
        n_out = len(keep) // 5
        ib[:n_out] = rng.integers(0, len(kpb), n_out)
        items.append(PairMatches(row.ref, row.query, kpa, kpb, np.stack([ia, ib], 1)))
    # one pair without enough matches: a failure
    items.append(PairMatches(0, 1, np.zeros((3, 2)), np.zeros((3, 2)), np.array([[0, 0], [1, 1]])))
    # the 1-degree pairs have ~5 cm of baseline at 4-8 m: raise recoverPose's depth bound
    table, summary = evaluate_pairs(items, poses, K, ransac_threshold_px=1.0, max_depth_ratio=1e3)
    assert len(table) == len(items) and summary["num_pairs"] == len(items)
    good = table.iloc[:-1]
    assert good["success"].all()
    # RANSAC keeps a minimal-sample model: exact when it samples only inliers and ends there, else
    # any model within the 1 px threshold; small-baseline pairs leave rotation least constrained.
    assert good["rotation_error_deg"].median() < 1e-3
    assert good["rotation_error_deg"].max() < 1.0
    assert good["inlier_ratio"].between(0.7, 0.85).all()
    assert not table.iloc[-1]["success"]
    assert table.iloc[-1]["rotation_error_deg"] == FAILURE_ERROR_DEG
    n = len(items)
    assert summary["auc@5"] > (n - 1) / n * 0.9
    assert summary["auc@5"] <= summary["auc@10"] <= summary["auc@20"] <= (n - 1) / n + 1e-9
    assert summary["failure_ratio"] == pytest.approx(1 / n)
    np.testing.assert_allclose(
        table["gt_angle_deg"].iloc[:-1].to_numpy(), pairs["angle_deg"].to_numpy(), atol=1e-9
    )


def _noisy_pairs(rng, outliers=0.4, n_pairs=6):
    """Pairs of true correspondences with many outliers, where RANSAC's samples matter."""
    poses = _trajectory(rate_deg_s=40.0, duration_s=2.0, hz=50.0, speed_m_s=2.0)
    pts = _scene(rng)
    items = []
    for row in select_pairs(poses).iloc[:n_pairs].itertuples():
        ua, va = _project(pts, poses[row.ref])
        ub, vb = _project(pts, poses[row.query])
        keep = np.flatnonzero(va & vb)[:120]
        ia = np.searchsorted(np.flatnonzero(va), keep)
        ib = np.searchsorted(np.flatnonzero(vb), keep)
        n_out = int(len(keep) * outliers)
        ib[:n_out] = rng.integers(0, int(vb.sum()), n_out)
        noisy_b = ub[vb] + rng.normal(0, 0.7, ub[vb].shape)
        items.append(PairMatches(row.ref, row.query, ua[va], noisy_b, np.stack([ia, ib], 1)))
    return poses, items


def test_ransac_draws_redraw_opencvs_samples_and_the_auc_is_their_mean():
    poses, items = _noisy_pairs(np.random.default_rng(11))
    one, s1 = evaluate_pairs(items, poses, K, max_depth_ratio=1e3)
    # cv2.setRNGSeed does not reach findEssentialMat's RANSAC: another seed, the same answer
    other_seed, _ = evaluate_pairs(items, poses, K, max_depth_ratio=1e3, seed=5)
    np.testing.assert_array_equal(one["rotation_error_deg"], other_seed["rotation_error_deg"])
    table, summary = evaluate_pairs(items, poses, K, max_depth_ratio=1e3, ransac_draws=4)
    assert len(table) == 4 * len(items) and summary["num_pairs"] == len(items)
    assert table.groupby(["ref", "query"]).size().eq(4).all()
    first = table[table["ransac_draw"] == 0].reset_index(drop=True)
    np.testing.assert_array_equal(first["rotation_error_deg"], one["rotation_error_deg"])
    by_draw = table.pivot_table(index=["ref", "query"], columns="ransac_draw",
                                values="rotation_error_deg")  # fmt: skip
    assert (by_draw.max(axis=1) - by_draw.min(axis=1) > 1e-6).any()  # the draws differ
    per_draw = [pose_auc(g["rotation_error_deg"].to_numpy())
                for _, g in table.groupby("ransac_draw")]  # fmt: skip
    for t in (5.0, 10.0, 20.0):
        assert summary[f"auc@{t:g}"] == pytest.approx(np.mean([a[t] for a in per_draw]))
    assert mean_pose_auc(one) == pose_auc(one["rotation_error_deg"].to_numpy())
    with pytest.raises(ValueError, match="ransac_draws"):
        evaluate_pairs(items, poses, K, ransac_draws=0)


def test_torch_keypoints_and_matches_evaluate_like_numpy():
    import torch

    rng = np.random.default_rng(6)
    poses = np.stack([_pose(0, [0, 0, 0], [0, 0, 0]), _pose(1, [0.5, 0, 0.1], [1, 8, 0])])
    pts = _scene(rng)
    ua, va = _project(pts, poses[0])
    ub, vb = _project(pts, poses[1])
    keep = np.flatnonzero(va & vb)[:100]
    idx = np.stack([np.arange(len(keep))] * 2, 1)
    as_np = PairMatches(0, 1, ua[keep], ub[keep], idx)
    as_torch = PairMatches(
        0,
        1,
        torch.from_numpy(ua[keep]).float(),
        torch.from_numpy(ub[keep]).float(),
        torch.from_numpy(idx),
    )
    t_np, _ = evaluate_pairs([as_np], poses, K)
    t_torch, _ = evaluate_pairs([as_torch], poses, K)
    assert t_torch.loc[0, "num_matches"] == t_np.loc[0, "num_matches"] == len(keep)
    assert t_torch.loc[0, "rotation_error_deg"] < 0.05


def test_evaluate_pairs_rejects_bad_match_indices():
    poses = _trajectory(10.0, duration_s=0.05)
    bad = PairMatches(0, 1, np.zeros((5, 2)), np.zeros((5, 2)), np.array([[0, 7]]))
    with pytest.raises(ValueError, match="match indices out of range"):
        evaluate_pairs([bad], poses, K)
    with pytest.raises(ValueError, match="query index 99"):
        evaluate_pairs([PairMatches(0, 99, np.zeros((0, 2)), np.zeros((0, 2)), [])], poses, K)


def test_recall_plot_is_written_atomically(tmp_path):
    out = plot_recall_curves({"ann": [0.5, 2.0, 180.0], "orb": [3.0, 30.0]}, tmp_path / "r.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in tmp_path.iterdir()] == ["r.png"]  # no temporary file left behind
    with pytest.raises(ValueError, match="path must end in"):
        plot_recall_curves({"ann": [1.0]}, tmp_path / "r.txt")
    with pytest.raises(FileNotFoundError, match="folder"):
        plot_recall_curves({"ann": [1.0]}, tmp_path / "missing" / "r.png")
