"""One rule for every event format (issue 26, items 2, 3 and 7): a stored sensor size refuses
another, negative timestamps and unread columns are refused everywhere, and an HDF5 file that
declares more events than it holds is refused before anything is read."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from neurofeat.data.camera import CameraFile
from neurofeat.data.events import DatasetFormatError
from neurofeat.input.recording import load_recording


def _npz(path, t, height=48, width=64):
    n = len(t)
    np.savez(path, t=np.asarray(t, dtype=np.int64), x=np.arange(n, dtype=np.uint16) % width,
             y=np.zeros(n, np.uint16), p=np.ones(n, np.uint8), height=np.int64(height),
             width=np.int64(width))  # fmt: skip
    return path


def test_an_npz_refuses_a_sensor_size_that_contradicts_its_own(tmp_path):
    path = _npz(tmp_path / "rec.npz", [10, 20, 30])
    assert load_recording(path, sensor_hw=(48, 64)).height == 48  # the same size is fine
    with pytest.raises(DatasetFormatError, match=r"rec.npz: the file's sensor is 48x64 .*"
                       r"the given sensor size 180x240 contradicts it"):  # fmt: skip
        load_recording(path, sensor_hw=(180, 240))


def test_negative_timestamps_are_refused_in_npz_and_hdf5_as_in_text(tmp_path):
    with pytest.raises(DatasetFormatError, match=r"rec.npz: field 't'\[0\] = -5 us is negative"):
        load_recording(_npz(tmp_path / "rec.npz", [-5, 10, 20]))
    path = tmp_path / "events.h5"
    with h5py.File(path, "w") as f:
        f["t"] = np.array([-5, 10, 20], dtype=np.int64)
        f["x"] = np.array([1, 2, 3], dtype=np.uint16)
        f["y"] = np.array([1, 2, 3], dtype=np.uint16)
        f["p"] = np.array([1, 0, 1], dtype=np.uint8)
    with pytest.raises(DatasetFormatError, match=r"events.h5: dataset 't'\[0\] gives t = -5 us"):
        load_recording(path)
    csv = tmp_path / "e.csv"
    csv.write_text("t,x,y,on\n-5,1,1,1\n")
    with pytest.raises(DatasetFormatError, match=r"line 2: field t = '-5' is not a number >= 0"):
        CameraFile(csv, sensor_hw=(4, 4)).read_events()


@pytest.mark.parametrize(
    ("text", "message"),
    [("t,x,y,on,z\n10,3,4,1,7\n", r"line 1 names the column\(s\) \['z'\] besides t, x, y and on"),
     ("t,x,y,on\n10,3,4,1,7\n20,5,1,0,8\n", "every row must hold the header's 4 fields"),
     ("t,x,y,on\n10,3,4,1\n20,5,1,0,8\n", r"on\): Expected 4 fields in line 3")],
)  # fmt: skip
def test_a_csv_with_a_fifth_column_is_refused_as_events_txt_is(tmp_path, text, message):
    path = tmp_path / "e.csv"
    path.write_text(text)
    with pytest.raises(DatasetFormatError, match=message):
        CameraFile(path, sensor_hw=(10, 10)).read_events()


def test_an_hdf5_file_declaring_a_trillion_events_is_refused_before_reading(tmp_path):
    # it hung for 300 s: the order check read 10^12 timestamps of fill values
    path = tmp_path / "huge.h5"
    with h5py.File(path, "w") as f:
        for name, dtype in (("t", "i8"), ("x", "u2"), ("y", "u2"), ("p", "u1")):
            f.create_dataset(name, shape=(10**12,), dtype=dtype, chunks=(1 << 16,))
    declared = r"huge.h5: its datasets declare 1,000,000,000,000 events \(11.8 TB uncompressed\)"
    with pytest.raises(DatasetFormatError, match=declared + " in a file of"):
        load_recording(path)


def test_hdf5_windows_give_the_whole_files_surfaces_without_holding_events(tmp_path):
    # issue 26, item 4: HDF5 recordings were read whole by the commands
    from neurofeat.input.recording import load_windows, open_windows

    rng = np.random.default_rng(4)
    n = 200_000
    path = tmp_path / "events.h5"
    with h5py.File(path, "w") as f:
        f["t"] = np.sort(rng.integers(0, 5_000_000, n)).astype(np.int64)
        f["x"] = rng.integers(0, 640, n).astype(np.uint16)
        f["y"] = rng.integers(0, 480, n).astype(np.uint16)
        f["p"] = rng.integers(0, 2, n).astype(np.uint8)
    whole = load_recording(path)
    source = open_windows(path)
    source.events.chunk_events = 10_000  # many chunks across each window
    times = whole.reference_times(4)
    windowed = load_windows(source, times)
    assert len(windowed.events) == 0 and windowed.t_range_us == whole.t_range_us
    for t in times:
        np.testing.assert_array_equal(windowed.surface(t), whole.surface(t))


def test_npz_windows_stream_the_arrays_and_give_the_whole_files_surfaces(tmp_path):
    from neurofeat.data.events import EventChunk
    from neurofeat.input.recording import (
        NpzWindows,
        load_windows,
        open_windows,
        write_npz_recording,
    )

    rng = np.random.default_rng(5)
    n = 200_000
    t = np.sort(rng.integers(0, 5_000_000, n)).astype(np.int64)
    chunk = EventChunk.from_arrays(t, rng.integers(0, 64, n), rng.integers(0, 48, n),
                                   rng.integers(0, 2, n))  # fmt: skip
    path = write_npz_recording(tmp_path / "rec.npz", chunk, 48, 64)  # compressed, as we write
    whole = load_recording(path)
    source = open_windows(path)
    assert isinstance(source, NpzWindows) and source.sensor_hw == (48, 64)
    source.chunk_events = 7_000
    times = whole.reference_times(4)
    windowed = load_windows(source, times)
    assert windowed.t_range_us == whole.t_range_us and len(windowed.events) == 0
    for tr in times:
        np.testing.assert_array_equal(windowed.surface(tr), whole.surface(tr))
    with pytest.raises(DatasetFormatError, match="the given sensor size 180x240 contradicts it"):
        open_windows(path, (180, 240))
