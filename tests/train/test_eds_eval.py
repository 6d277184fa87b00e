"""`neurofeat eval` / `neurofeat train` on an EDS-layout folder written from a simulated sequence,
and the refusal of DSEC folders."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import h5py
import numpy as np
import pytest

from neurofeat.app.cli import main
from neurofeat.data import SimulatedSequence, SimulatorConfig, simulate
from neurofeat.training.dataset import SequenceSource

T0_US = 1_645_000_000_000_000  # EDS stores absolute microseconds


def write_eds_sequence(seq: SimulatedSequence, root: Path) -> Path:
    """``seq`` in the EDS layout: events.h5 (t x y p at the root), stamped_groundtruth.txt,
    images/ + images_timestamps.txt, a Kalibr camchain calib.yaml whose RGB camera (cam0) is the
    event camera (cam1), and the simulator's depth/ and sky_masks/ extras."""
    root.mkdir(parents=True)
    ev = seq.events
    with h5py.File(root / "events.h5", "w") as f:
        f["t"] = ev.t + T0_US
        f["x"] = ev.x.astype(np.uint16)
        f["y"] = ev.y.astype(np.uint16)
        f["p"] = ev.p.astype(np.uint8)
    lines = ["# timestamp tx ty tz qx qy qz qw\n"]
    for t, pos, q in zip(seq.poses.t_us, seq.poses.position, seq.poses.quaternion, strict=True):
        s, us = divmod(int(t) + T0_US, 1_000_000)
        lines.append(f"{s}.{us:06d} " + " ".join(f"{v:.9f}" for v in (*pos, *q)) + "\n")
    (root / "stamped_groundtruth.txt").write_text("".join(lines))
    for folder in ("images", "sky_masks", "depth"):
        (root / folder).mkdir()
    for i, frame in enumerate(seq.frames):
        name = f"frame_{i:010d}.png"
        cv2.imwrite(str(root / "images" / name), frame)
        cv2.imwrite(str(root / "sky_masks" / name), seq.sky_masks[i].astype(np.uint8) * 255)
        np.save(root / "depth" / f"frame_{i:010d}.npy", seq.depths[i])
    (root / "images_timestamps.txt").write_text(
        "".join(f"{int(t) + T0_US}\n" for t in seq.frame_t_us)
    )
    k = seq.intrinsics
    camera = (
        "  camera_model: pinhole\n"
        f"  distortion_coeffs: [{', '.join(f'{v!r}' for v in k.distortion[:4])}]\n"
        "  distortion_model: radtan\n"
        f"  intrinsics: [{k.fx!r}, {k.fy!r}, {k.cx!r}, {k.cy!r}]\n"
        f"  resolution: [{k.width}, {k.height}]\n"
    )
    identity = "  T_cn_cnm1:\n" + "".join(
        f"  - [{', '.join('1.0' if i == j else '0.0' for j in range(4))}]\n" for i in range(4)
    )
    (root / "calib.yaml").write_text(
        "cam0: # This is the RGB camera\n" + camera + "cam1: # This is the event camera\n"
        + identity + camera
    )  # fmt: skip
    return root


@pytest.fixture(scope="module")
def simulated():
    return simulate(SimulatorConfig(duration_s=0.6, seed=11))


@pytest.fixture(scope="module")
def eds_dir(simulated, tmp_path_factory):
    return write_eds_sequence(simulated, tmp_path_factory.mktemp("eds") / "sim_eds")


def test_eval_command_scores_an_eds_folder_with_ground_truth_matches(eds_dir, tmp_path, capsys):
    out = tmp_path / "r.json"
    argv = ["eval", eds_dir, "--methods", "oracle,orb", "--thresholds", "1:3",
            "--partial-thresholds", "--max-pairs", "3", "--ransac-threshold", "0.1",
            "--max-depth-ratio", "1e4", "--json", out]  # fmt: skip
    assert main([str(a) for a in argv]) == 0
    table = capsys.readouterr().out.splitlines()
    assert table[0].split()[:4] == ["method", "AUC@5", "AUC@10", "AUC@20"]
    assert [line.split()[0] for line in table[1:3]] == ["oracle", "orb"]
    doc = json.loads(out.read_text())
    assert [r["method"] for r in doc["summary"]] == ["oracle", "orb"]
    assert {r["sequence"] for r in doc["per_sequence"]} == {"sim_eds"}
    oracle = [r for r in doc["pairs"] if r["method"] == "oracle"]
    assert len(oracle) == 3 and len(doc["pairs"]) == 6
    # Perfect correspondences through the EDS reader's poses, calibration and clock: the
    # remaining error is the protocol's floor (see tests/train/test_evaluate.py).
    assert max(r["rotation_error_deg"] for r in oracle) < 1e-3
    assert min(r["gt_angle_deg"] for r in oracle) >= 1.0
    assert all(np.isfinite(r["rotation_error_deg"]) for r in doc["pairs"])


def test_eds_default_ransac_threshold_is_three_pixels(eds_dir, tmp_path, capsys):
    out = tmp_path / "r.json"
    argv = ["eval", eds_dir, "--methods", "oracle", "--thresholds", "1:2",
            "--partial-thresholds", "--max-pairs", "1", "--max-depth-ratio", "1e4",
            "--format", "json", "--out", out]  # fmt: skip
    assert main([str(a) for a in argv]) == 0
    doc = json.loads(out.read_text())
    assert doc["config"]["ransac_threshold_px"] is None
    assert [r["ransac_threshold_px"] for r in doc["per_sequence"]] == [3.0]
    assert doc["summary"][0]["method"] == "oracle"
    captured = capsys.readouterr()
    assert captured.out == "" and f"wrote {out}" in captured.err  # --out: the report goes there


def test_training_source_from_an_eds_folder_matches_the_simulation(eds_dir, simulated):
    source = SequenceSource.from_folder(eds_dir)
    assert source.name == "sim_eds"
    assert (source.width, source.height) == (240, 180)
    assert np.array_equal(source.frame_t_us, simulated.frame_t_us + T0_US)
    assert np.array_equal(source.frames, simulated.frames)  # identity camchain: unchanged
    assert np.array_equal(source.depths, simulated.depths)
    k = len(simulated.frame_t_us) // 2
    t = int(simulated.frame_t_us[k])
    expected = simulated.events.between(t - 100_000, t + 1)
    assert np.array_equal(source.windows[k].t, expected.t + T0_US)
    assert np.array_equal(source.windows[k].x, expected.x)


def test_dsec_folder_is_refused_in_one_line(tmp_path, capsys):
    root = tmp_path / "interlaken_00_c"
    (root / "events" / "left").mkdir(parents=True)
    with h5py.File(root / "events" / "left" / "events.h5", "w") as f:
        for key in ("p", "t", "x", "y"):
            f[f"events/{key}"] = np.zeros(4, np.uint32)
        f["t_offset"] = np.int64(0)
    assert main(["eval", str(root), "--methods", "orb"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert "DSEC has no 6-DoF ground-truth poses" in err[0] and "interlaken_00_c" in err[0]
    assert main(["train", "--out", str(tmp_path / "run"), str(root)]) == 2
    assert "train takes ECD or EDS folders" in capsys.readouterr().err
