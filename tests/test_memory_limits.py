"""Requests that cannot fit in memory are refused before allocating (issue 16, item 6)."""

from __future__ import annotations

import io
import zipfile

import numpy as np
import pytest

from neurofeat.app.cli import main
from neurofeat.data import EventChunk
from neurofeat.input.memory import MemoryLimitError, check_memory, parse_size, set_memory_limit
from neurofeat.input.recording import write_npz_recording


@pytest.fixture(autouse=True)
def _default_limit():
    yield
    set_memory_limit("env")  # main() sets it for the process; later tests get the default


def _one_line_exit_2(capsys, argv, *needles):
    try:
        code = main(argv)
    except SystemExit as exc:  # arguments argparse refuses itself
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    for needle in needles:
        assert needle in err, err
    return err


def _npz_claiming(path, n: int) -> None:
    """A real .npz whose t/x/y/p headers claim ``n`` values each (the data is not there)."""
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, dtype in (("t", "<i8"), ("x", "<u2"), ("y", "<u2"), ("p", "|u1")):
            buf = io.BytesIO()
            header = {"descr": dtype, "fortran_order": False, "shape": (n,)}
            np.lib.format.write_array_header_1_0(buf, header)
            zf.writestr(f"{name}.npy", buf.getvalue() + b"\0" * 64)
        for name in ("height", "width"):
            buf = io.BytesIO()
            np.save(buf, np.int64(100))
            zf.writestr(f"{name}.npy", buf.getvalue())


def test_a_tiny_npz_claiming_billions_of_events_is_refused_before_reading(tmp_path, capsys):
    path = tmp_path / "claims.npz"
    _npz_claiming(path, 4_000_000_000)
    assert path.stat().st_size < 2000
    # streamed now (issue 26): the forged claim is refused against the member's stored size
    _one_line_exit_2(
        capsys, ["energy", "--events", str(path), "--memory-limit", "16G"],
        "claims 4,000,000,000 events in 't'", "the member holds", "bytes",
    )  # fmt: skip


def test_a_huge_sensor_at_its_full_resolution_is_refused_before_any_surface(tmp_path, capsys):
    path = tmp_path / "huge.npz"
    events = EventChunk.from_arrays(
        np.array([0, 10, 20], np.int64), np.array([1, 2, 3]), np.array([1, 2, 3]),
        np.array([1, 0, 1]),
    )  # fmt: skip
    write_npz_recording(path, events, 48000, 64000)
    for model in ("ann", "snn"):
        _one_line_exit_2(
            capsys, ["energy", "--model", model, "--weights", "random", "--events", str(path),
                     "--resolution", "48000x64000", "--memory-limit", "16G"],
            "surfaces of a 48000x64000 sensor", "needs about", "GB of memory",
        )  # fmt: skip


def test_too_many_calibration_surfaces_and_too_long_simulations_are_refused(tmp_path, capsys):
    _one_line_exit_2(
        capsys, ["firing-rates", "--calibration-samples", "100000", "--memory-limit", "16G"],
        "100000 calibration surfaces", "needs about",
    )  # fmt: skip
    _one_line_exit_2(
        capsys, ["train", "--out", str(tmp_path / "r"), "--simulate", "1", "--sim-duration",
                 "1e6", "--memory-limit", "16G"],
        "--simulate 1 --sim-duration 1e+06", "needs about",
    )  # fmt: skip
    assert not (tmp_path / "r").exists()


def test_limits_parse_and_the_check_says_estimate_and_limit():
    assert parse_size("64G") == 64 * 2**30 and parse_size("512M") == 512 * 2**20
    assert parse_size("1234") == 1234 and parse_size("none") is None
    with pytest.raises(ValueError, match="expected a size"):
        parse_size("lots")
    set_memory_limit("1G")
    check_memory(2**29, "half a gigabyte")  # fits
    with pytest.raises(MemoryLimitError, match=r"two gigabytes needs about 2\.0 GB .* 1\.0 GB"):
        check_memory(2 * 2**30, "two gigabytes")
    set_memory_limit(None)
    check_memory(2**60, "anything")  # no check


def test_a_bad_memory_limit_is_a_usage_error(capsys):
    _one_line_exit_2(capsys, ["energy", "--memory-limit", "lots"], "expected a size")
