"""The commands on real camera files (../shared/realdata/), any sensor size, short recordings, and
where detect puts its keypoints."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("faery", reason="the camera extra (faery) is not installed")

from neurofeat.app.cli import main  # noqa: E402
from neurofeat.data import EventChunk  # noqa: E402
from neurofeat.features import detect_keypoints, event_support  # noqa: E402
from neurofeat.input.recording import load_recording, write_npz_recording  # noqa: E402

REALDATA = Path(__file__).resolve().parents[1].parent / "shared" / "realdata"
CAMERA_FILES = [
    "prophesee_gen3_evt2_disk.raw",
    "prophesee_gen3_evt2_b.raw",
    "prophesee_gen41_evt3_street.raw",
    "davis346.aedat4",
    "dvs320x240.es",
]


def _real(name: str) -> Path:
    path = REALDATA / name
    if not path.exists():
        pytest.skip(f"real recordings not available: {path} is absent (see the project README)")
    return path


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.mark.parametrize("name", CAMERA_FILES)
def test_every_command_runs_on_every_real_file_in_its_native_format(name, tmp_path, capsys):
    path = _real(name)
    code, out, _ = run(
        capsys, "energy", "--model", "ann", "--events", path, "--resolution", "160x240",
        "--format", "json",
    )  # fmt: skip
    assert code == 0
    doc = json.loads(out)
    assert doc["totals"]["macs"] > 0
    image = tmp_path / "d.png"
    code, out, _ = run(capsys, "detect", path, "--out", image, "--resolution", "160x240")
    assert code == 0 and image.stat().st_size > 0
    assert "mutual-NN matches" in out
    code, out, _ = run(
        capsys, "firing-rates", "--events", path, "--resolution", "160x240", "--format", "json",
        "--calibration-samples", "1",
    )  # fmt: skip
    assert code == 0 and json.loads(out)["layers"]
    code, out, _ = run(capsys, "info", "--model", "ann", "--events", path)
    assert code == 0 and "parameters:" in out


def test_firing_rates_and_info_on_a_small_sensor_use_the_largest_crop_and_say_so(capsys):
    path = _real("davis346.aedat4")  # 260x346: the default 480x640 does not fit
    code, out, err = run(capsys, "firing-rates", "--events", path, "--format", "json")
    assert code == 0
    assert err.splitlines()[0].startswith("# resolution 240x320: the default 480x640 does not fit")
    assert json.loads(out)["layers"]
    code, out, err = run(capsys, "info", "--model", "ann", "--events", path)
    assert code == 0 and "# resolution 240x320" in err
    assert "parameters:" in out


def test_a_short_recording_calibrates_on_surfaces_before_the_profiled_one(capsys):
    path = _real("prophesee_gen41_evt3_street.raw")  # 8.8 ms, shorter than the 100 ms window
    rec = load_recording(path)
    times = rec.calibration_times(4)
    t_last = rec.t_range_us[1]
    assert len(set(times)) == 4 and max(times) < t_last
    code, out, _ = run(capsys, "energy", "--events", path, "--resolution", "160x240", "--verbose")
    assert code == 0
    first, *_, last = ((t - rec.t_range_us[0]) / 1e6 for t in [*times, t_last])
    assert f"at {first:.3f}.." in out  # seconds from the first event, not Unix microseconds
    assert f"before the profiled input at its last event ({last:.3f} s)" in out
    # the calibration surfaces really differ from the profiled one
    profiled = rec.surface(t_last, (160, 240))
    for t in times:
        assert not np.array_equal(rec.surface(t, (160, 240)), profiled)


def test_detect_refuses_to_match_a_surface_against_itself(tmp_path, capsys):
    n = 400
    rng = np.random.default_rng(0)
    chunk = EventChunk.from_arrays(
        np.full(n, 5_000), rng.integers(0, 240, n), rng.integers(0, 160, n), rng.integers(0, 2, n)
    )
    path = write_npz_recording(tmp_path / "one_time.npz", chunk, 160, 240)
    code, _, err = run(capsys, "detect", path, "--out", tmp_path / "d.png")
    assert code == 2
    assert "both times are t=5000 us" in err and "spans one timestamp" in err
    code, out, _ = run(capsys, "energy", "--events", path, "--resolution", "160x240")
    assert code == 0  # it profiles, and says the calibration coincides with the profiled input
    assert "the recording spans one timestamp, so they coincide with the profiled input" in out


def test_an_ecd_folder_of_a_davis346_loads_with_its_sensor_size(tmp_path, capsys):
    events = load_recording(_real("davis346.aedat4")).events
    folder = tmp_path / "davis_ecd"
    folder.mkdir()
    t = (events.t - events.t[0]) / 1e6
    lines = [
        f"{a:.6f} {x} {y} {p}" for a, x, y, p in zip(t, events.x, events.y, events.p, strict=True)
    ]
    (folder / "events.txt").write_text("\n".join(lines) + "\n")
    code, _, err = run(capsys, "energy", "--model", "ann", "--events", folder)
    assert code == 2 and "events.txt" in err  # 180x240 assumed: events beyond it are refused
    code, _, err = run(
        capsys, "energy", "--model", "ann", "--events", folder, "--sensor-size", "260x346"
    )
    assert code == 0 and "# resolution 240x320" in err


def test_sensor_size_contradicting_a_header_or_without_events_is_one_line(capsys):
    path = _real("davis346.aedat4")
    code, _, err = run(capsys, "energy", "--events", path, "--sensor-size", "480x640")
    assert code == 2 and "contradicts it" in err and len(err.strip().splitlines()) == 1
    code, _, err = run(capsys, "energy", "--sensor-size", "480x640")
    assert code == 2 and "--sensor-size needs --events" in err


def test_keypoints_need_an_event_in_their_patch_when_support_is_given():
    surface = torch.zeros(10, 40, 40)
    surface[9, 20, 20] = 1.0  # one event, 100 ms channel
    support = event_support(surface)
    assert support.sum() == 25 and bool(support[18:23, 18:23].all())
    prob = torch.rand(40, 40, generator=torch.Generator().manual_seed(0))
    everywhere = detect_keypoints(prob)
    kept = detect_keypoints(prob, support=support)
    assert len(kept) < len(everywhere)
    xy = kept.xy.long()
    assert bool(support[xy[:, 1], xy[:, 0]].all())
    bordered = detect_keypoints(prob, border=4)
    assert bool((bordered.xy >= 4).all() and (bordered.xy < 36).all())
    with pytest.raises(ValueError, match="support must be a bool map"):
        detect_keypoints(prob, support=support.float())


@pytest.mark.parametrize(
    ("name", "content", "message"),
    [
        ("g.raw", b"garbage\n", "g.raw: no Prophesee header"),
        ("g.es", b"garbage", "g.es: cannot be read as Event Stream"),
        ("g.csv", b"t,x,y,on\n1,2,3,1\n", "g.csv: the file does not store its sensor size"),
    ],
)
def test_broken_camera_files_are_one_line_exit_2(name, content, message, tmp_path, capsys):
    path = tmp_path / name
    path.write_bytes(content)
    code, out, err = run(capsys, "energy", "--events", path)
    assert code == 2 and out == ""
    assert message in err and len(err.strip().splitlines()) == 1
