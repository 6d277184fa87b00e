"""Camera-native event files (neurofeat.data.camera): the shared real recordings, files written
in each format by faery's encoders, and broken files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

faery = pytest.importorskip("faery", reason="the camera extra (faery) is not installed")

from neurofeat.data import DatasetFormatError  # noqa: E402
from neurofeat.data.camera import CameraFile, camera_format  # noqa: E402
from neurofeat.input.recording import load_recording  # noqa: E402

REALDATA = Path(__file__).resolve().parents[2].parent / "shared" / "realdata"

# The table of ../shared/realdata/README.md: events, duration (ms, as printed there), HxW.
REAL_FILES = {
    "prophesee_gen3_evt2_disk.raw": (539_481, 50.0, (480, 640)),
    "prophesee_gen3_evt2_b.raw": (521_252, 95.9, (480, 640)),
    "prophesee_gen41_evt3_street.raw": (219_596, 8.8, (720, 1280)),
    "davis346.aedat4": (117_667, 130, (260, 346)),
    "dvs320x240.es": (473_225, 0.999e3, (240, 320)),
}


def _real(name: str) -> Path:
    path = REALDATA / name
    if not path.exists():
        pytest.skip(f"real recordings not available: {path} is absent (see the project README)")
    return path


@pytest.mark.parametrize("name", sorted(REAL_FILES))
def test_real_recording_matches_the_readme_table(name):
    events, duration_ms, sensor_hw = REAL_FILES[name]
    camera = CameraFile(_real(name))
    scan = camera.scan()
    assert camera.sensor_hw == sensor_hw
    assert scan.events == events
    # the README rounds to the digits it prints
    digits = len(str(duration_ms).split(".")[1]) if "." in str(duration_ms) else 0
    assert round(scan.duration_us / 1e3, digits) == pytest.approx(duration_ms)
    chunk = camera.read_events()
    assert len(chunk) == events
    assert chunk.t.dtype == np.int64 and chunk.x.dtype == np.int32 and chunk.p.dtype == np.int8
    assert set(np.unique(chunk.p).tolist()) == {0, 1}
    assert int(chunk.x.max()) < sensor_hw[1] and int(chunk.y.max()) < sensor_hw[0]
    assert bool((np.diff(chunk.t) >= 0).all())


@pytest.mark.parametrize("name", sorted(REAL_FILES))
def test_windows_give_the_same_events_as_slicing_the_whole_file(name):
    camera = CameraFile(_real(name))
    whole = camera.read_events()
    t0, t1 = int(whole.t[0]), int(whole.t[-1])
    cuts = np.linspace(t0, t1 + 1, 6).astype(np.int64)
    parts = [camera.read_events(int(a), int(b)) for a, b in zip(cuts[:-1], cuts[1:], strict=True)]
    assert sum(len(p) for p in parts) == len(whole)
    for field in ("t", "x", "y", "p"):
        joined = np.concatenate([getattr(p, field) for p in parts])
        assert np.array_equal(joined, getattr(whole, field))
    a, b = int(cuts[2]), int(cuts[3])
    window = camera.read_events(a, b)
    assert np.array_equal(window.t, whole.between(a, b).t)


def test_load_recording_reads_a_real_camera_file_and_builds_its_surface():
    rec = load_recording(_real("davis346.aedat4"))
    assert (rec.height, rec.width) == (260, 346)
    surface = rec.surface(rec.t_range_us[1])
    assert surface.shape == (10, 260, 346)
    assert 0 < surface.max() <= 1


def _events(n: int, width: int, height: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    events = np.zeros(n, dtype=faery.EVENTS_DTYPE)
    events["t"] = np.sort(rng.integers(1_000, 2_000_000, n))
    events["x"] = rng.integers(0, width, n)
    events["y"] = rng.integers(0, height, n)
    events["on"] = rng.random(n) < 0.5
    return events


@pytest.mark.parametrize(
    ("suffix", "version"),
    [(".es", None), (".aedat4", None), (".raw", "evt2"), (".raw", "evt3"), (".dat", "dat2")],
)
def test_files_written_by_faery_read_back_exactly(tmp_path, suffix, version):
    width, height = 173, 91
    events = _events(5_000, width, height)
    path = tmp_path / f"events{suffix}"
    stream = faery.events_stream_from_array(events, dimensions=(width, height))
    stream.to_file(path, version=version, zero_t0=False)
    camera = CameraFile(path)
    assert camera.sensor_hw == (height, width)
    chunk = camera.read_events()
    assert np.array_equal(chunk.t, events["t"].astype(np.int64))  # zero_t0=False: as given
    assert np.array_equal(chunk.x, events["x"].astype(np.int32))
    assert np.array_equal(chunk.y, events["y"].astype(np.int32))
    assert np.array_equal(chunk.p, events["on"].astype(np.int8))


def test_csv_needs_the_sensor_size_and_reads_with_it(tmp_path):
    path = tmp_path / "events.csv"
    path.write_text("t,x,y,on\n10,3,4,1\n20,5,1,0\n35,0,0,1\n")
    with pytest.raises(DatasetFormatError, match="does not store its sensor size"):
        CameraFile(path)
    chunk = CameraFile(path, sensor_hw=(5, 6)).read_events()
    assert chunk.t.tolist() == [10, 20, 35]
    assert chunk.x.tolist() == [3, 5, 0] and chunk.y.tolist() == [4, 1, 0]
    assert chunk.p.tolist() == [1, 0, 1]
    with pytest.raises(DatasetFormatError, match=r"event 1 at \(x=5, y=1\) lies outside the 5x5"):
        CameraFile(path, sensor_hw=(5, 5)).read_events()


def test_raw_without_geometry_of_an_unknown_sensor_needs_the_size(tmp_path):
    real = _real("prophesee_gen3_evt2_disk.raw").read_bytes()
    path = tmp_path / "unknown.raw"
    path.write_bytes(real.replace(b"hal_plugin_gen3_fx3", b"hal_plugin_mystery"))
    with pytest.raises(DatasetFormatError, match="does not store its sensor size"):
        CameraFile(path)
    assert CameraFile(path, sensor_hw=(480, 640)).scan().events == 539_481
    # the decoder's events are checked against the given size: the event, its row, the sensor
    with pytest.raises(DatasetFormatError, match=r"unknown.raw: event \d+ at \(x=\d+, y=438\) "
                       r"lies outside the 400x640"):  # fmt: skip
        CameraFile(path, sensor_hw=(400, 640)).scan()


def test_a_size_contradicting_the_header_is_refused():
    with pytest.raises(DatasetFormatError, match=r"260x346 \(HxW, header\).*480x640 contradicts"):
        CameraFile(_real("davis346.aedat4"), sensor_hw=(480, 640))


def test_broken_files_end_in_one_line_naming_file_and_problem(tmp_path):
    garbage = tmp_path / "garbage.raw"
    garbage.write_bytes(b"this is not an event file\n" * 10)
    with pytest.raises(DatasetFormatError, match="garbage.raw: no Prophesee header"):
        CameraFile(garbage)
    noversion = tmp_path / "noversion.raw"
    noversion.write_bytes(b"% geometry 640x480\n\x00\x00\x00\x00")
    with pytest.raises(DatasetFormatError, match="names no EVT encoding"):
        CameraFile(noversion)
    width, height = 64, 48
    full = tmp_path / "full.aedat4"
    faery.events_stream_from_array(_events(20_000, width, height), (width, height)).to_file(full)
    cut = tmp_path / "cut.aedat4"
    cut.write_bytes(full.read_bytes()[: full.stat().st_size // 2])
    with pytest.raises(DatasetFormatError, match="cut.aedat4: cannot be read as AEDAT 4"):
        CameraFile(cut).scan()
    not_es = tmp_path / "not.es"
    not_es.write_bytes(b"garbage")
    with pytest.raises(DatasetFormatError, match="not.es: cannot be read as Event Stream"):
        CameraFile(not_es).scan()
    bad_csv = tmp_path / "bad.csv"
    bad_csv.write_text("t,x,y,on\n1,2,3,1\nfoo,6,7,0\n")
    with pytest.raises(DatasetFormatError, match=r"bad.csv: line 3: field t = 'foo'"):
        CameraFile(bad_csv, sensor_hw=(10, 10)).read_events()
    backwards = tmp_path / "backwards.csv"
    backwards.write_text("t,x,y,on\n10,2,3,1\n5,6,7,0\n")
    with pytest.raises(DatasetFormatError, match="event 1 goes back in time"):
        CameraFile(backwards, sensor_hw=(10, 10)).read_events()
    with pytest.raises(FileNotFoundError, match="nope.raw: no such file"):
        CameraFile(tmp_path / "nope.raw")


@pytest.mark.parametrize(
    ("suffix", "version", "unit"),
    [(".raw", "evt2", "4-byte EVT2 word"), (".raw", "evt3", "2-byte EVT3 word"),
     (".es", None, "5-byte DVS event"), (".dat", "dat2", "8-byte DAT record")],
)  # fmt: skip
def test_a_file_cut_inside_a_word_or_event_names_the_file_and_the_offset(
    tmp_path, suffix, version, unit
):
    # issue 26, item 1: faery dropped the partial word or event, so a cut file read as a
    # shorter recording and the command ended with exit 0
    width, height = 64, 48
    full = tmp_path / f"full{suffix}"
    faery.events_stream_from_array(_events(3_000, width, height), (width, height)).to_file(
        full, version=version, zero_t0=False
    )
    data = full.read_bytes()
    CameraFile(full).scan()  # the whole file is fine
    refused = 0
    for cut in (len(data) // 3, len(data) // 3 + 1):  # one of them ends inside a word / event
        path = tmp_path / f"cut{suffix}"
        path.write_bytes(data[:cut])
        try:
            CameraFile(path)
        except DatasetFormatError as err:
            refused += 1
            assert str(err).startswith(f"{path}: the file ends inside a")
            assert unit in str(err) and f"(of {cut} bytes): truncated" in str(err)
    assert refused >= 1


@pytest.mark.parametrize(
    ("suffix", "version"), [(".raw", "evt2"), (".raw", "evt3"), (".dat", "dat2"), (".es", None)]
)
def test_raw_dat_and_es_are_decoded_here_in_pieces_to_the_events_written(tmp_path, suffix, version):
    # issue 26, item 4: faery holds a whole RAW / DAT file in memory while it decodes it
    from neurofeat.data import _raw_stream

    width, height = 640, 480
    events = _events(50_000, width, height, seed=5)
    events["t"] *= 30  # 60 s: EVT 3.0's 24-bit time wraps three times
    path = tmp_path / f"e{suffix}"
    faery.events_stream_from_array(events, (width, height)).to_file(
        path, version=version, zero_t0=False
    )
    old = _raw_stream.PIECE_WORDS
    _raw_stream.PIECE_WORDS = 1000  # many pieces, each boundary carrying the decoder's state
    try:
        chunk = CameraFile(path).read_events()
    finally:
        _raw_stream.PIECE_WORDS = old
    assert np.array_equal(chunk.t, events["t"].astype(np.int64))
    assert np.array_equal(chunk.x, events["x"].astype(np.int32))
    assert np.array_equal(chunk.y, events["y"].astype(np.int32))
    assert np.array_equal(chunk.p, events["on"].astype(np.int8))


@pytest.mark.parametrize("name", ["prophesee_gen3_evt2_b.raw", "prophesee_gen41_evt3_street.raw",
                                  "dvs320x240.es"])  # fmt: skip
def test_real_files_decode_here_as_faery_decodes_them(name):
    path = _real(name)
    kind = "es" if name.endswith(".es") else "evt"
    kwargs = {"file_type": kind}
    if kind == "evt":
        kwargs.update(version_fallback="evt3" if "evt3" in name else "evt2",
                      dimensions_fallback=(1280, 720))  # fmt: skip
    theirs = np.concatenate(list(faery.events_stream_from_file(path, **kwargs)))
    chunk = CameraFile(path).read_events()
    assert np.array_equal(chunk.t, theirs["t"].astype(np.int64))  # a TIME_LOW that goes back
    assert np.array_equal(chunk.x, theirs["x"].astype(np.int32))  # is held, as faery holds it
    assert np.array_equal(chunk.y, theirs["y"].astype(np.int32))
    assert np.array_equal(chunk.p, theirs["on"].astype(np.int8))


def test_camera_format_by_suffix():
    assert camera_format("a.RAW") == "evt"
    assert camera_format("a.aedat4") == "aedat"
    assert camera_format("a.es") == "es"
    assert camera_format("a.npz") is None


def test_windows_hold_only_the_events_the_surfaces_need_and_give_the_same_surfaces(tmp_path):
    from neurofeat.input.recording import load_windows

    width, height = 64, 48
    n = 400_000  # 20 s of events: the windows keep ~5 x 100 ms of them
    events = np.zeros(n, dtype=faery.EVENTS_DTYPE)
    rng = np.random.default_rng(3)
    events["t"] = np.sort(rng.integers(0, 20_000_000, n))
    events["x"], events["y"] = rng.integers(0, width, n), rng.integers(0, height, n)
    events["on"] = rng.random(n) < 0.5
    path = tmp_path / "long.es"
    faery.events_stream_from_array(events, (width, height)).to_file(path)
    camera = CameraFile(path)
    whole = load_recording(path)
    times = whole.reference_times(5)
    windowed = load_windows(camera, times)
    assert windowed.t_range_us == whole.t_range_us
    assert len(windowed.events) == 0  # issue 26, item 4: surfaces made while streaming
    for t in times:
        np.testing.assert_array_equal(windowed.surface(t), whole.surface(t))
    with pytest.raises(ValueError, match="only the windows before"):
        windowed.surface(times[1] - 500_000)  # inside the file, between two windows
