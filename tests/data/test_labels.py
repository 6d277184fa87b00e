import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from neurofeat.data import (
    ClassicalLabeller,
    DatasetFormatError,
    ECDSequence,
    KeypointLabels,
    LabellerConfig,
    LabelStore,
    MatchLabels,
    simulate,
    write_ecd_sequence,
)
from neurofeat.data.labeller import detect_corners, match_by_ransac, project_with_depth
from neurofeat.data.simulator import SimulatorConfig


@pytest.fixture(scope="module")
def sim():
    return simulate(SimulatorConfig(duration_s=0.2, seed=7))


def _relative_rotation_deg(seq, a, b, r_est):
    rot = seq.frame_poses.rotation_matrices
    r_gt = rot[b].T @ rot[a]  # camera a -> camera b
    return np.degrees(np.linalg.norm(Rotation.from_matrix(r_est @ r_gt.T).as_rotvec()))


def _recover_rotation(matches, intrinsics):
    k = intrinsics.matrix
    e, _ = cv2.findEssentialMat(matches.xy0, matches.xy1, k, method=cv2.RANSAC, threshold=1.0)
    _, r, _, _ = cv2.recoverPose(e[:3], matches.xy0, matches.xy1, k)
    return r


def test_store_round_trips_labels(tmp_path):
    store = LabelStore(tmp_path, image_hw=(180, 240))
    kp = KeypointLabels(np.array([[1.5, 2.0], [239.0, 179.0]]), np.array([0.3, 0.9]))
    store.save_keypoints(4, kp)
    store.save_matches(MatchLabels(4, 6, kp.xy, kp.xy[::-1]))
    store.save_semantic(4, np.eye(180, 240, dtype=bool))
    loaded = store.load_keypoints(4)
    np.testing.assert_array_equal(loaded.xy, kp.xy)
    np.testing.assert_array_equal(loaded.score, kp.score)
    matches = store.load_matches(4, 6)
    assert (matches.frame0, matches.frame1, matches.score) == (4, 6, None)
    np.testing.assert_array_equal(matches.xy1, kp.xy[::-1])
    np.testing.assert_array_equal(store.load_semantic(4), np.eye(180, 240, dtype=bool))
    assert store.keypoint_frames() == [4] and store.match_pairs() == [(4, 6)]
    assert store.semantic_frames() == [4]


def test_labels_made_elsewhere_are_validated(tmp_path):
    store = LabelStore(tmp_path, image_hw=(180, 240))
    (tmp_path / "keypoints").mkdir()
    np.savez(tmp_path / "keypoints" / "00000000.npz", points=np.zeros((3, 2)))
    with pytest.raises(DatasetFormatError, match=r"00000000\.npz: missing field\(s\) \['xy'\]"):
        store.load_keypoints(0)
    np.savez(tmp_path / "keypoints" / "00000001.npz", xy=np.zeros((3, 3)))
    with pytest.raises(DatasetFormatError, match=r"00000001\.npz: .*shape \[N, 2\]"):
        store.load_keypoints(1)
    np.savez(tmp_path / "keypoints" / "00000002.npz", xy=np.array([[10.0, 200.0]]))
    with pytest.raises(DatasetFormatError, match=r"field 'xy' row 0 .* outside the 240x180"):
        store.load_keypoints(2)
    np.savez(tmp_path / "keypoints" / "00000003.npz", xy=np.array([["a", "b"]]))
    with pytest.raises(DatasetFormatError, match="must be numeric"):
        store.load_keypoints(3)
    np.savez(tmp_path / "keypoints" / "00000004.npz", xy=np.array([{"a": 1}], dtype=object))
    with pytest.raises(DatasetFormatError, match="00000004.npz: invalid array data"):
        store.load_keypoints(4)
    (tmp_path / "keypoints" / "00000005.npz").write_bytes(b"PK\x03\x04truncated")
    with pytest.raises(DatasetFormatError, match="not a readable .npz file"):
        store.load_keypoints(5)
    (tmp_path / "matches").mkdir()
    np.savez(
        tmp_path / "matches" / "00000000_00000001.npz", xy0=np.zeros((3, 2)), xy1=np.zeros((2, 2))
    )
    with pytest.raises(DatasetFormatError, match="xy0 has 3 points but xy1 has 2"):
        store.load_matches(0, 1)
    (tmp_path / "semantic").mkdir()
    np.savez(tmp_path / "semantic" / "00000000.npz", mask=np.full((180, 240), 3, np.uint8))
    with pytest.raises(DatasetFormatError, match="field 'mask' must be a binary"):
        store.load_semantic(0)
    np.savez(tmp_path / "semantic" / "00000001.npz", mask=np.zeros((90, 120), np.uint8))
    with pytest.raises(DatasetFormatError, match=r"expected \(180, 240\)"):
        store.load_semantic(1)
    with pytest.raises(FileNotFoundError, match="label file not found"):
        store.load_keypoints(9)


def test_corners_are_found_on_a_checkerboard():
    board = np.kron((np.indices((6, 8)).sum(0) % 2), np.ones((20, 20))).astype(np.uint8) * 255
    image = np.full((160, 200), 128, np.uint8)
    image[20:140, 20:180] = board
    kp = detect_corners(image, LabellerConfig(max_corners=100, min_distance_px=8))
    inner = np.array([(20 + 20 * c, 20 + 20 * r) for r in range(1, 6) for c in range(1, 8)])
    dist = np.linalg.norm(kp.xy[:, None, :] - inner[None], axis=2).min(axis=0)
    assert np.all(dist < 1.5)  # every inner corner is detected
    exclude = np.zeros_like(image, dtype=bool)
    exclude[:80] = True
    masked = detect_corners(image, LabellerConfig(max_corners=100, min_distance_px=8), exclude)
    assert len(masked) and np.all(masked.xy[:, 1] > 80)


def test_geometric_matches_recover_the_ground_truth_rotation(sim, tmp_path):
    store = LabelStore(tmp_path, image_hw=(180, 240))
    counts = ClassicalLabeller().label_simulated(sim, store, pairs=[(0, 4)])
    assert counts["semantic"] == len(sim.frames)
    np.testing.assert_array_equal(store.load_semantic(2), sim.sky_masks[2])
    kp = store.load_keypoints(0)
    assert len(kp) > 50
    sky = sim.sky_masks[0][np.rint(kp.xy[:, 1]).astype(int), np.rint(kp.xy[:, 0]).astype(int)]
    assert not sky.any()  # no keypoints in the sky
    matches = store.load_matches(0, 4)
    assert len(matches) > 30
    error = _relative_rotation_deg(sim, 0, 4, _recover_rotation(matches, sim.intrinsics))
    rot = sim.frame_poses.rotation_matrices
    gt_angle = np.degrees(np.linalg.norm(Rotation.from_matrix(rot[4].T @ rot[0]).as_rotvec()))
    assert gt_angle > 1.0
    assert error < 0.25 * gt_angle


def test_ransac_matches_without_geometry_agree_with_the_ground_truth(sim):
    cfg = LabellerConfig()
    kp0 = detect_corners(sim.frames[0], cfg)
    kp1 = detect_corners(sim.frames[3], cfg)
    matches = match_by_ransac(0, 3, sim.frames[0], sim.frames[3], kp0, kp1, sim.intrinsics)
    assert len(matches) > 50
    rot, pos = sim.frame_poses.rotation_matrices, sim.frame_poses.position
    xy1, _ = project_with_depth(
        matches.xy0, sim.depths[0], (rot[0], pos[0]), (rot[3], pos[3]), sim.intrinsics
    )
    error = np.linalg.norm(xy1 - matches.xy1, axis=1)
    assert np.mean(error < 2.0) > 0.75  # repetitive textures (brick) cause the rest


def test_labeller_on_a_written_ecd_sequence_uses_its_depth_and_sky(sim, tmp_path):
    root = write_ecd_sequence(sim, tmp_path / "seq")
    store = LabelStore(tmp_path / "labels", image_hw=(180, 240))
    counts = ClassicalLabeller(LabellerConfig(pair_gaps=(1,))).label_ecd(ECDSequence(root), store)
    assert counts["pairs"] == len(sim.frames) - 1 and counts["matches"] > 100
    assert store.match_pairs() == [(i, i + 1) for i in range(len(sim.frames) - 1)]
    np.testing.assert_array_equal(store.load_semantic(0), sim.sky_masks[0])


def test_bad_arguments_are_rejected():
    with pytest.raises(ValueError, match="KeypointLabels.xy must have shape"):
        KeypointLabels(np.zeros(4))
    with pytest.raises(ValueError, match="MatchLabels.frame0 must be a non-negative integer"):
        MatchLabels(-1, 0, np.zeros((0, 2)), np.zeros((0, 2)))
    with pytest.raises(ValueError, match="LabellerConfig.quality_level"):
        LabellerConfig(quality_level=2.0)
    with pytest.raises(ValueError, match="frame must be a .*uint8"):
        detect_corners(np.zeros((10, 10)), LabellerConfig())
