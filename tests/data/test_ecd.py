from pathlib import Path

import cv2
import numpy as np
import pytest

from neurofeat.data import DatasetFormatError, ECDSequence, concatenate_events

EVENTS = [
    (0.000000, 10, 20, 1),
    (0.000011, 239, 0, 0),
    (0.000011, 0, 179, 1),
    (0.001500, 5, 6, 0),
    (0.002000, 7, 8, 1),
    (1.234567, 100, 90, 1),
]


def _write_sequence(root: Path, event_lines=None) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    lines = event_lines
    if lines is None:
        lines = [f"{t:.9f} {x} {y} {p}\n" for t, x, y, p in EVENTS]
    (root / "events.txt").write_text("".join(lines))
    (root / "images").mkdir(exist_ok=True)
    rng = np.random.default_rng(0)
    frames = []
    for i in range(3):
        frame = rng.integers(0, 256, size=(180, 240), dtype=np.uint8)
        cv2.imwrite(str(root / "images" / f"frame_{i:08d}.png"), frame)
        frames.append(frame)
    (root / "images.txt").write_text(
        "".join(f"{0.05 * i:.9f} images/frame_{i:08d}.png\n" for i in range(3))
    )
    (root / "groundtruth.txt").write_text(
        "# timestamp px py pz qx qy qz qw\n"
        "0.000000000 0.1 0.2 0.3 0 0 0 1\n"
        "0.005000000 0.2 0.2 0.3 0 0 0 2\n"
        "0.010000000 0.3 0.2 0.3 0 0 0.7071067811865476 0.7071067811865476\n"
    )
    (root / "calib.txt").write_text("199.092 198.82 132.192 110.712 -0.368 0.150 -0.0003 -0.0002\n")
    return root


@pytest.fixture()
def ecd_root(tmp_path):
    return _write_sequence(tmp_path / "shapes")


@pytest.mark.parametrize("chunk_events", [1, 4, 1000])
def test_events_stream_in_chunks_and_convert_to_microseconds(ecd_root, chunk_events):
    seq = ECDSequence(ecd_root, chunk_events=chunk_events)
    chunks = list(seq.iter_events())
    assert all(len(c) <= chunk_events for c in chunks)
    events = concatenate_events(chunks)
    assert events.t.tolist() == [0, 11, 11, 1500, 2000, 1234567]
    assert events.x.tolist() == [e[1] for e in EVENTS]
    assert events.y.tolist() == [e[2] for e in EVENTS]
    assert events.p.tolist() == [e[3] for e in EVENTS]
    assert events.t.dtype == np.int64 and events.p.dtype == np.int8


def test_read_events_selects_a_time_range(ecd_root):
    seq = ECDSequence(ecd_root, chunk_events=2)
    assert seq.read_events(11, 2000).t.tolist() == [11, 11, 1500]


def test_windows_cover_all_events(ecd_root):
    seq = ECDSequence(ecd_root, chunk_events=2)
    windows = list(seq.iter_windows(1000, t_end_us=3000))
    assert [(w0, p.t.tolist()) for w0, p in windows] == [
        (0, [0, 11, 11]),
        (1000, [1500]),
        (2000, [2000]),
    ]


def test_small_files_are_parsed(ecd_root):
    seq = ECDSequence(ecd_root)
    calib = seq.calibration
    assert (calib.fx, calib.fy, calib.cx, calib.cy) == (199.092, 198.82, 132.192, 110.712)
    assert calib.distortion == (-0.368, 0.150, -0.0003, -0.0002, 0.0)
    assert calib.matrix[0, 2] == 132.192
    gt = seq.groundtruth
    assert gt.t_us.tolist() == [0, 5000, 10000]
    np.testing.assert_allclose(gt.quaternion[1], [0, 0, 0, 1])  # normalised from (0, 0, 0, 2)
    mid = gt.interpolate(7500)
    np.testing.assert_allclose(mid.position[0], [0.25, 0.2, 0.3])
    angle = 2 * np.degrees(np.arccos(mid.quaternion[0, 3]))
    assert angle == pytest.approx(45.0, abs=1e-6)
    assert seq.frame_t_us.tolist() == [0, 50000, 100000]
    first = seq.frame(0)
    assert first.shape == (180, 240) and first.dtype == np.uint8
    assert len(list(seq.iter_frames())) == 3
    assert not seq.has_sky_masks and not seq.has_depth


@pytest.mark.parametrize(
    ("lines", "message"),
    [
        (["0.1 1 2 1\n", "0.2 3 4\n", "0.3 5 6 1\n"], r"events\.txt, line 2: expected 4 columns"),
        (["0.1 1 2 1\n", "0.2 3 a 0\n"], r"events\.txt, line 2: column 3 \(y\) is not a number"),
        (["0.1 1 2 1\n", "0.2 3 4 0 7\n"], r"events\.txt, line 2: expected 4 columns"),
        (["0.1 1 2 1\n", "0.2 3 4 1\n", "0.25 3"], r"events\.txt, line 3: expected 4 columns"),
        (
            ["0.1 1 2 1\n", "0.2 240 4 1\n"],
            r"events\.txt, line 2: x must be an integer in \[0, 240\)",
        ),
        (["0.1 1 2 1\n", "0.2 3 4.5 1\n"], r"events\.txt, line 2: y must be an integer"),
        (["0.1 1 2 1\n", "0.2 3 4 2\n"], r"events\.txt, line 2: p must be 0 or 1"),
        (
            ["0.2 1 2 1\n", "\n", "0.1 3 4 1\n"],
            r"events\.txt, line 3: timestamps must be non-decreasing",
        ),
    ],
)
def test_malformed_events_name_file_and_line(tmp_path, lines, message):
    seq = ECDSequence(_write_sequence(tmp_path / "bad", lines), chunk_events=1)
    with pytest.raises(DatasetFormatError, match=message):
        list(seq.iter_events())


def test_non_decreasing_check_spans_chunk_boundaries(tmp_path):
    lines = ["0.1 1 2 1\n", "0.3 1 2 1\n", "0.2 1 2 1\n"]
    seq = ECDSequence(_write_sequence(tmp_path / "bad", lines), chunk_events=2)
    with pytest.raises(DatasetFormatError, match="line 3: timestamps must be non-decreasing"):
        list(seq.iter_events())


def test_malformed_small_files_name_file_and_line(ecd_root):
    (ecd_root / "groundtruth.txt").write_text("0.0 0 0 0 0 0 0 1\n0.1 0 0 0 0 0 1\n")
    with pytest.raises(DatasetFormatError, match=r"groundtruth\.txt, line 2: expected 8 columns"):
        _ = ECDSequence(ecd_root).groundtruth
    (ecd_root / "groundtruth.txt").write_text("0.0 0 0 0 0 0 0 1\n0.0 0 0 0 0 0 0 1\n")
    with pytest.raises(DatasetFormatError, match="strictly increasing"):
        _ = ECDSequence(ecd_root).groundtruth
    (ecd_root / "calib.txt").write_text("199 198 nope 110 0 0 0 0\n")
    with pytest.raises(DatasetFormatError, match=r"calib\.txt, line 1: column 3 \(cx\)"):
        _ = ECDSequence(ecd_root).calibration
    (ecd_root / "images.txt").write_text("0.0 images/frame_00000000.png\nx images/missing.png\n")
    with pytest.raises(DatasetFormatError, match=r"images\.txt, line 2: column 1 \(t\)"):
        _ = ECDSequence(ecd_root).frame_t_us


def test_missing_or_wrong_size_image_is_reported(ecd_root):
    (ecd_root / "images.txt").write_text("0.0 images/frame_00000000.png\n0.1 images/gone.png\n")
    seq = ECDSequence(ecd_root)
    with pytest.raises(DatasetFormatError, match=r"images\.txt, line 2: image .*gone\.png"):
        seq.frame(1)
    with pytest.raises(IndexError, match="out of range"):
        seq.frame(2)
    cv2.imwrite(str(ecd_root / "images" / "frame_00000000.png"), np.zeros((10, 10), np.uint8))
    with pytest.raises(DatasetFormatError, match="expected 240x180"):
        seq.frame(0)


def test_missing_folder_and_files_raise_file_not_found(tmp_path, ecd_root):
    with pytest.raises(FileNotFoundError, match="ECD sequence folder not found"):
        ECDSequence(tmp_path / "nowhere")
    (ecd_root / "events.txt").unlink()
    with pytest.raises(FileNotFoundError, match="events file not found"):
        list(ECDSequence(ecd_root).iter_events())


@pytest.mark.parametrize(
    ("lines", "message"),
    [
        # issue 16, item 8: each of these was accepted silently
        (["0.1 1 2 1 0\n", "0.2 3 4 0 1\n"], r"events\.txt, line 1: expected 4 columns"),
        (["-0.1 1 2 1\n", "0.2 3 4 0\n"], r"events\.txt, line 1: t must be >= 0"),
        (["0.1 1 2 0\n", "0.2 3 4 1\n", "0.3 3 4 -1\n"], r"line 3: p mixes encodings: .* 0/1"),
        (["0.1 1 2 -1\n", "0.2 3 4 1\n", "0.3 3 4 0\n"], r"line 3: p mixes encodings: .* -1/1"),
        # issue 16, item 7: "could not locate the line", and an int64 overflow
        (["0.1 1 2 1\n", "nan 3 4 0\n"], r"events\.txt, line 2: every value must be a finite"),
        (["0.1 1 2 1\n", "0.2 inf 4 0\n"], r"events\.txt, line 2: every value must be a finite"),
        (["0.1 1 2 1\n", "1e20 3 4 0\n"], r"events\.txt, line 2: t must be at most 9e\+12 s"),
    ],
)
@pytest.mark.parametrize("chunk_events", [1, 1000])
def test_extra_columns_negative_times_and_mixed_polarities_are_refused(
    tmp_path, lines, message, chunk_events
):
    seq = ECDSequence(_write_sequence(tmp_path / "bad", lines), chunk_events=chunk_events)
    with pytest.raises(DatasetFormatError, match=message):
        list(seq.iter_events())


@pytest.mark.parametrize(
    ("content", "message"),
    [(b"\0" * (1 << 22), r"byte offset 0 holds a NUL byte; events.txt is text"),
     (b"0.1 1 2 1\n" + b"9" * 20_000 + b"\n", r"a line near byte offset 0 is longer than 4096")],
)  # fmt: skip
def test_a_sparse_or_binary_events_txt_is_refused_at_its_first_block(tmp_path, content, message):
    # issue 26, item 4: a 1 GB file without a newline reached pandas whole (10.6 GB, 128 s)
    folder = tmp_path / "seq"
    folder.mkdir()
    (folder / "events.txt").write_bytes(content)
    with pytest.raises(DatasetFormatError, match=message):
        ECDSequence(folder, height=180, width=240).scan()
