from pathlib import Path

import h5py
import hdf5plugin
import numpy as np
import pytest

from neurofeat.data import (
    DatasetFormatError,
    DSECEvents,
    EDSSequence,
    TUMVIEEvents,
    concatenate_events,
)


def _events(n=5000, width=640, height=480, seed=0):
    rng = np.random.default_rng(seed)
    t = np.sort(rng.integers(0, 250_000, size=n)).astype(np.int64)
    t[0] = 0
    x = rng.integers(0, width, size=n)
    y = rng.integers(0, height, size=n)
    p = rng.integers(0, 2, size=n)
    return t, x, y, p


def _ms_to_idx(t):
    # ms_to_idx[k] = first index with t >= 1000 k (DSEC's definition)
    return np.searchsorted(t, np.arange(int(t[-1]) // 1000 + 1) * 1000, side="left").astype(
        np.uint64
    )


def write_dsec(path: Path, t, x, y, p, t_offset=1_600_000_000_000_000, overrides=None):
    blosc = hdf5plugin.Blosc(cname="zstd", clevel=1, shuffle=hdf5plugin.Blosc.SHUFFLE)
    with h5py.File(path, "w") as f:
        data = {"p": p.astype(np.uint8), "t": t.astype(np.uint32), "x": x.astype(np.uint16)}
        data["y"] = y.astype(np.uint16)
        data.update(overrides or {})
        for key, values in data.items():
            if values is not None:
                f.create_dataset(
                    f"events/{key}", data=values, chunks=(min(1024, len(values)),), **blosc
                )
        f.create_dataset("ms_to_idx", data=_ms_to_idx(t), **blosc)
        f.create_dataset("t_offset", data=np.int64(t_offset))
    return path


def write_tumvie(path: Path, t, x, y, p):
    with h5py.File(path, "w") as f:
        f.create_dataset("events/x", data=x.astype(np.uint16))
        f.create_dataset("events/y", data=y.astype(np.uint16))
        f.create_dataset("events/p", data=p.astype(np.int8))
        f.create_dataset("events/t", data=t.astype(np.int64))
        f.create_dataset("ms_to_idx", data=_ms_to_idx(t))
    return path


def test_dsec_blosc_file_streams_with_absolute_time(tmp_path):
    t, x, y, p = _events()
    path = write_dsec(tmp_path / "events.h5", t, x, y, p, t_offset=1000)
    with h5py.File(path, "r") as f:  # the data really is Blosc-compressed
        assert str(hdf5plugin.BLOSC_ID) in f["events/t"]._filters
    with DSECEvents(path, chunk_events=777) as events:
        assert len(events) == len(t)
        chunks = list(events.iter_events())
        assert max(len(c) for c in chunks) == 777
        got = concatenate_events(chunks)
        assert np.array_equal(got.t, t + 1000)
        assert np.array_equal(got.x, x) and np.array_equal(got.y, y) and np.array_equal(got.p, p)
    with DSECEvents(path, absolute_time=False) as events:
        assert events.read_slice(0, 3).t.tolist() == t[:3].tolist()


@pytest.mark.parametrize("t_start, t_end", [(0, 1), (1000, 1999), (12_345, 98_765), (-5, 10**7)])
def test_ms_to_idx_lookup_matches_brute_force(tmp_path, t_start, t_end):
    t, x, y, p = _events()
    path = write_dsec(tmp_path / "events.h5", t, x, y, p, t_offset=0)
    with DSECEvents(path) as events:
        got = events.read_events(t_start, t_end)
    inside = (t >= t_start) & (t < t_end)
    assert np.array_equal(got.t, t[inside])
    assert np.array_equal(got.x, x[inside])


def test_tumvie_windows_partition_the_recording(tmp_path):
    t, x, y, p = _events(width=1280, height=720)
    path = write_tumvie(tmp_path / "mocap-desk-events_left.h5", t, x, y, p)
    with TUMVIEEvents(path) as events:
        windows = list(events.iter_windows(10_000))
    assert [w0 for w0, _ in windows] == list(range(0, int(t[-1]) + 1, 10_000))
    for w0, part in windows:
        assert np.all((part.t >= w0) & (part.t < w0 + 10_000))
    assert np.array_equal(concatenate_events(part for _, part in windows).t, t)


@pytest.mark.parametrize("grouped", [False, True])
def test_eds_events_at_root_or_grouped_and_groundtruth(tmp_path, grouped):
    t, x, y, p = _events(n=3000)
    root = tmp_path / "00_peanuts_dark"
    root.mkdir()
    prefix = "events/" if grouped else ""
    with h5py.File(root / "events.h5", "w") as f:
        for key, values in (("t", t), ("x", x.astype(np.uint16)), ("y", y.astype(np.uint16))):
            f.create_dataset(prefix + key, data=values)
        f.create_dataset(prefix + "p", data=p.astype(np.uint8))
    (root / "stamped_groundtruth.txt").write_text(
        "# timestamp tx ty tz qx qy qz qw\n1.000000 0 0 0 0 0 0 1\n1.010000 0.01 0 0 0 0 0 1\n"
    )
    seq = EDSSequence(root, chunk_events=1000)
    with seq.open_events() as events:
        got = events.read_events(50_000, 60_000)  # no ms_to_idx: bisection on t
        inside = (t >= 50_000) & (t < 60_000)
        assert np.array_equal(got.t, t[inside])
        assert len(list(events.iter_events())) == 3
    assert seq.groundtruth.t_us.tolist() == [1_000_000, 1_010_000]


def test_wrong_layouts_name_the_dataset(tmp_path):
    t, x, y, p = _events(n=100)
    missing = write_dsec(tmp_path / "a.h5", t, x, y, p, overrides={"y": None})
    with pytest.raises(DatasetFormatError, match="dataset 'events/y' not found"):
        DSECEvents(missing)
    short = write_dsec(tmp_path / "b.h5", t, x, y, p, overrides={"x": x[:50].astype(np.uint16)})
    with pytest.raises(
        DatasetFormatError, match="'events/x' has 50 entries but 'events/t' has 100"
    ):
        DSECEvents(short)
    floats = write_dsec(tmp_path / "c.h5", t, x, y, p, overrides={"t": t * 1e-6})
    with pytest.raises(DatasetFormatError, match="'events/t' must hold integers"):
        DSECEvents(floats)
    outside = write_dsec(
        tmp_path / "d.h5", t, x, y, p, overrides={"x": np.full(100, 640, np.uint16)}
    )
    with (
        DSECEvents(outside) as events,
        pytest.raises(DatasetFormatError, match=r"'events/x'\[0\] = 640 is outside \[0, 640\)"),
    ):
        list(events.iter_events())
    eds_root = tmp_path / "eds"
    eds_root.mkdir()
    with h5py.File(eds_root / "events.h5", "w") as f:
        f.create_dataset("x", data=x)
        f.create_dataset("events/t", data=t)
    with pytest.raises(DatasetFormatError, match="expected datasets t, x, y, p"):
        EDSSequence(eds_root).open_events()


def test_inconsistent_ms_to_idx_is_rejected(tmp_path):
    t, x, y, p = _events(n=2000)
    path = write_dsec(tmp_path / "events.h5", t, x, y, p)
    with h5py.File(path, "r+") as f:
        index = f["ms_to_idx"][:]
        del f["ms_to_idx"]
        f.create_dataset("ms_to_idx", data=index + 5)
    with pytest.raises(DatasetFormatError, match="'ms_to_idx' is inconsistent with 'events/t'"):
        DSECEvents(path)


def test_unsorted_timestamps_are_rejected(tmp_path):
    t, x, y, p = _events(n=100)
    t_bad = t.copy()
    t_bad[40], t_bad[41] = t[41] + 10, t[40]
    path = write_tumvie(tmp_path / "ev.h5", t, x, y, p)
    with h5py.File(path, "r+") as f:
        f["events/t"][...] = t_bad
        del f["ms_to_idx"]
    with (
        TUMVIEEvents(path, width=640, height=480) as events,
        pytest.raises(DatasetFormatError, match="'events/t' decreases at index 41"),
    ):
        list(events.iter_events())


def test_truncated_file_is_reported(tmp_path):
    t, x, y, p = _events(n=20000)
    path = write_dsec(tmp_path / "events.h5", t, x, y, p)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(DatasetFormatError, match="events.h5: not a readable HDF5 file"):
        DSECEvents(path)


def test_time_reversed_file_is_refused_not_read_as_empty(tmp_path):
    path = tmp_path / "events.h5"
    with h5py.File(path, "w") as f:
        f["t"] = np.arange(5000, 0, -1000, dtype=np.int64)
        for name in ("x", "y"):
            f[name] = np.zeros(5, np.uint16)
        f["p"] = np.ones(5, np.uint8)
    seq = EDSSequence(tmp_path)
    with seq.open_events() as events, pytest.raises(DatasetFormatError, match="not sorted in time"):
        _ = events.t_range_us


def test_a_file_sorted_only_at_its_start_is_refused_before_any_lookup(tmp_path, capsys):
    # issue 16: sorted for 100 events, reversed after; the last event is early, so a bisection
    # found "t=594 us" and read a partial window with exit 0
    from neurofeat.app.cli import main

    n = 5000
    rng = np.random.default_rng(1)
    t = np.concatenate([np.arange(100) * 6, np.arange(n - 100, 0, -1) * 120 + 594])
    with h5py.File(tmp_path / "events.h5", "w") as f:
        f["t"] = t.astype(np.int64)
        f["x"] = rng.integers(0, 640, n).astype(np.uint16)
        f["y"] = rng.integers(0, 480, n).astype(np.uint16)
        f["p"] = rng.integers(0, 2, n).astype(np.uint8)
    seq = EDSSequence(tmp_path)
    with seq.open_events() as events, pytest.raises(DatasetFormatError, match="decreases at index"):
        events.index_at(1000)
    assert main(["energy", "--model", "ann", "--events", str(tmp_path / "events.h5")]) == 2
    err = capsys.readouterr().err
    assert "'t' decreases at index 101 (588594 -> 588474)" in err
    assert len(err.strip().splitlines()) == 1
