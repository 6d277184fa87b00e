"""Layout detection: each dataset folder gets its reader; DSEC and unknown folders are refused."""

import h5py
import numpy as np
import pytest

from neurofeat.data import (
    DatasetFormatError,
    ECDSequence,
    EDSSequence,
    TUMVIESequence,
    UnsupportedSequenceError,
    detect_layout,
    open_sequence,
)

from .test_eds import write_eds
from .test_tumvie import write_tumvie


def _dsec_events(path):
    path.parent.mkdir(parents=True, exist_ok=True)
    with h5py.File(path, "w") as f:
        for key in ("t", "x", "y", "p"):
            f[f"events/{key}"] = np.zeros(3, np.uint32)
        f["t_offset"] = np.int64(1_000)


def test_each_layout_opens_its_reader(tmp_path):
    ecd = tmp_path / "ecd"
    ecd.mkdir()
    (ecd / "events.txt").write_text("0.0 1 1 1\n")
    seq = open_sequence(ecd, ecd_sensor_hw=(260, 346))
    assert isinstance(seq, ECDSequence) and (seq.width, seq.height) == (346, 260)
    eds = write_eds(tmp_path / "eds")
    assert detect_layout(eds) == "eds" and isinstance(open_sequence(eds), EDSSequence)
    tum = write_tumvie(tmp_path / "tum")
    seq = open_sequence(tum, tumvie_side="right")
    assert isinstance(seq, TUMVIESequence) and seq.side == "right"
    assert (seq.ransac_threshold_px, EDSSequence.ransac_threshold_px) == (None, 3.0)
    assert ECDSequence.ransac_threshold_px == 1.0


@pytest.mark.parametrize("events_file", ["events/left/events.h5", "events.h5"])
def test_dsec_is_refused_with_the_reason(tmp_path, events_file):
    _dsec_events(tmp_path / "zurich_city_00_a" / events_file)
    root = tmp_path / "zurich_city_00_a"
    assert detect_layout(root) == "dsec"
    with pytest.raises(UnsupportedSequenceError, match="DSEC has no 6-DoF ground-truth poses"):
        open_sequence(root)
    with pytest.raises(UnsupportedSequenceError, match="frame labels do not fit"):
        open_sequence(root, purpose="training")


def test_unknown_folders_name_the_folder_and_the_layouts(tmp_path):
    with pytest.raises(FileNotFoundError, match="sequence folder not found"):
        detect_layout(tmp_path / "missing")
    with pytest.raises(DatasetFormatError, match=rf"{tmp_path}: not a recognised .* ECD \(events"):
        detect_layout(tmp_path)
    with h5py.File(tmp_path / "events.h5", "w") as f:
        f["t"] = np.zeros(2, np.int64)
    with pytest.raises(DatasetFormatError, match="has events.h5 but no stamped_groundtruth.txt"):
        open_sequence(tmp_path)
