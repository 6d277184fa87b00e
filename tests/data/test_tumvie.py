"""TUM-VIE sequences: Basalt calibration, mocap poses moved to the event camera, events."""

import json
from pathlib import Path

import h5py
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from neurofeat.data import DatasetFormatError, TUMVIESequence, read_mocap_txt

# Left event camera (index 2) of a TUM-VIE Basalt calibration, kb4 model.
LEFT_EVENTS = {"fx": 1049.58, "fy": 1049.42, "cx": 634.72, "cy": 263.47,
               "k1": -0.0115, "k2": -0.0062, "k3": 0.0022, "k4": -0.0024}  # fmt: skip
Q_IMU_LEFT_EVENTS = [-0.7015384510188221, 0.7125976574153885, 0.006516107167940321,
                     0.002433256169906342]  # fmt: skip
P_IMU_LEFT_EVENTS = [-0.034803406191293906, 0.05971773350374604, -0.03694727254557562]


def _calibration() -> dict:
    cams = []
    for i in range(4):
        values = dict(LEFT_EVENTS) if i == 2 else {**LEFT_EVENTS, "fx": 700.0 + i, "fy": 700.0}
        cams.append({"camera_type": "kb4", "intrinsics": values})
    poses = [
        {"px": 0.01 * i, "py": 0.0, "pz": 0.0, "qx": 0.0, "qy": 0.0, "qz": 0.0, "qw": 1.0}
        for i in range(4)
    ]
    poses[2] = dict(zip(("px", "py", "pz"), P_IMU_LEFT_EVENTS, strict=True))
    poses[2].update(zip(("qx", "qy", "qz", "qw"), Q_IMU_LEFT_EVENTS, strict=True))
    return {"value0": {"T_imu_cam": poses, "intrinsics": cams,
                       "resolution": [[1024, 1024], [1024, 1024], [1280, 720], [1280, 720]],
                       "cam_time_offset_ns": 0}}  # fmt: skip


def write_tumvie(parent: Path, name="mocap-desk", calibration=None) -> Path:
    root = parent / name
    root.mkdir(parents=True)
    rng = np.random.default_rng(0)
    t = np.sort(rng.integers(0, 300_000, 5000)).astype(np.int64)
    for side in ("left", "right"):
        with h5py.File(root / f"{name}-events_{side}.h5", "w") as f:
            f["events/x"] = rng.integers(0, 1280, len(t)).astype(np.uint16)
            f["events/y"] = rng.integers(0, 720, len(t)).astype(np.uint16)
            f["events/p"] = rng.integers(0, 2, len(t)).astype(np.int8)
            f["events/t"] = t
            edges = np.arange(int(t[-1]) // 1000 + 1) * 1000
            f["ms_to_idx"] = np.searchsorted(t, edges, side="left").astype(np.uint64)
    rot = Rotation.from_rotvec(np.array([[0.0, 0.01 * k, 0.002 * k] for k in range(30)]))
    lines = ["#timestamp[us] tx ty tz qx qy qz qw\n"]
    for k, q in enumerate(rot.as_quat()):
        lines.append(f"{k * 8333} {0.1 * k} {0.2} {-0.05 * k} " + " ".join(map(str, q)) + "\n")
    (root / "mocap_data.txt").write_text("".join(lines))
    doc = _calibration() if calibration is None else calibration
    (parent / "camera-calibrationA.json").write_text(json.dumps(doc))
    return root


def test_poses_are_the_event_cameras_and_intrinsics_kb4(tmp_path):
    seq = TUMVIESequence(write_tumvie(tmp_path))
    k = seq.calibration
    assert (k.fx, k.cx, k.k, seq.width, seq.height) == (
        1049.58, 634.72, (-0.0115, -0.0062, 0.0022, -0.0024), 1280, 720
    )  # fmt: skip
    imu, cam = seq.imu_groundtruth, seq.groundtruth
    r_ic = Rotation.from_quat(Q_IMU_LEFT_EVENTS).as_matrix()
    for i in (0, 17):
        r_wi = imu.rotation_matrices[i]
        assert np.allclose(cam.rotation_matrices[i], r_wi @ r_ic, atol=1e-9)
        assert np.allclose(cam.position[i], r_wi @ P_IMU_LEFT_EVENTS + imu.position[i])
    assert cam.t_us[1] == 8333


def test_undistortion_inverts_the_kb4_projection(tmp_path):
    k = TUMVIESequence(write_tumvie(tmp_path)).calibration
    pinhole = np.array([[640.0, 360.0], [100.0, 50.0], [1200.0, 700.0]])
    assert np.allclose(k.undistort_points(k.distort_points(pinhole)), pinhole, atol=1e-6)
    assert k.undistort_points(np.zeros((0, 2))).shape == (0, 2)


def test_events_stream_from_the_chosen_side(tmp_path):
    root = write_tumvie(tmp_path)
    seq = TUMVIESequence(root, side="right", chunk_events=2000)
    assert seq.events_path.name == "mocap-desk-events_right.h5"
    assert sum(len(c) for c in seq.iter_events()) == 5000
    assert seq.calibration.fx == 703.0  # index 3


def test_mocap_file_and_calibration_errors_name_the_field(tmp_path):
    bad = _calibration()
    bad["value0"]["intrinsics"][2]["intrinsics"].pop("k3")
    seq = TUMVIESequence(write_tumvie(tmp_path / "a", calibration=bad))
    with pytest.raises(
        DatasetFormatError, match=r"value0\.intrinsics\[2\]\.intrinsics\.k3 is missing"
    ):
        _ = seq.calibration
    bad = _calibration()
    bad["value0"]["intrinsics"][2]["camera_type"] = "ds"
    seq = TUMVIESequence(write_tumvie(tmp_path / "b", calibration=bad))
    with pytest.raises(DatasetFormatError, match="camera_type is 'ds'"):
        _ = seq.calibration
    bad = _calibration()
    del bad["value0"]["resolution"][3]
    seq = TUMVIESequence(write_tumvie(tmp_path / "c", calibration=bad), side="right")
    with pytest.raises(DatasetFormatError, match=r"value0\.resolution must list at least 4"):
        _ = seq.calibration
    mocap = tmp_path / "mocap_data.txt"
    mocap.write_text("#t tx ty tz qx qy qz qw\n0 0 0 0 0 0 0 1\n5 0 0 0 0 0 0\n")
    with pytest.raises(DatasetFormatError, match="line 3: expected 8 finite numbers"):
        read_mocap_txt(mocap)
    mocap.write_text("t tx ty tz qx qy qz qw\n10 0 0 0 0 0 0 1\n10 0 0 0 0 0 0 1\n")
    with pytest.raises(DatasetFormatError, match="pose 2 has timestamp 10 us, not after"):
        read_mocap_txt(mocap)


def test_two_calibrations_in_reach_must_be_chosen(tmp_path):
    root = write_tumvie(tmp_path)
    (tmp_path / "camera-calibrationB.json").write_text(json.dumps(_calibration()))
    with pytest.raises(FileNotFoundError, match="several calibration files"):
        _ = TUMVIESequence(root).calibration
    seq = TUMVIESequence(root, calibration=tmp_path / "camera-calibrationB.json")
    assert seq.calibration.fx == 1049.58


def test_tumvie_folder_runs_through_the_pose_protocol(tmp_path):
    from neurofeat.evaluation.sequences import (
        DEFAULT_RANSAC_THRESHOLD_PX,
        EvalConfig,
        evaluate_sequences,
    )

    cfg = EvalConfig(methods=("orb",), thresholds_deg=(1.0, 2.0), require_all_thresholds=False,
                     max_pairs_per_sequence=2, skip_start_s=0.0)  # fmt: skip
    result = evaluate_sequences([write_tumvie(tmp_path)], cfg)
    assert len(result.pairs) == 2 and result.pairs["gt_angle_deg"].min() >= 1.0
    assert result.per_sequence["ransac_threshold_px"].tolist() == [DEFAULT_RANSAC_THRESHOLD_PX]
    assert np.isfinite(result.pairs["rotation_error_deg"]).all()
