"""SuperEvent's prepared data (neurofeat.data.prepared): files written in its exact layout
(scipy CSR matrices as object arrays, np.savez_compressed), and pickles that must not run."""

from __future__ import annotations

import os
import pickle
import zipfile

import numpy as np
import pytest

from neurofeat.data import DatasetFormatError
from neurofeat.data.prepared import (
    PreparedSequence,
    find_prepared_sequences,
    load_npz,
    read_sg_matches,
    read_time_surface,
)

from ..prepared_layout import random_surface as _surface
from ..prepared_layout import save_time_surface
from ..prepared_layout import write_sequence as _write_sequence


def test_time_surface_reads_back_as_mcts_channels_first(tmp_path):
    s = _surface(20, 30, 0)
    save_time_surface(tmp_path / "ts.npz", s)
    out = read_time_surface(tmp_path / "ts.npz")
    assert out.shape == (10, 20, 30) and out.dtype == np.float32
    np.testing.assert_array_equal(out, s.transpose(2, 0, 1).astype(np.float32))


def test_an_all_zero_surface_with_equal_length_parts_reads(tmp_path):
    # equal-length CSR parts make np.array(..., dtype=object) 2-D: still one entry per channel
    save_time_surface(tmp_path / "zero.npz", np.zeros((6, 5, 10)))
    assert not read_time_surface(tmp_path / "zero.npz").any()


def test_sequence_lists_pairs_and_reads_matches_and_frames(tmp_path):
    seq_dir = tmp_path / "test" / "ddd20" / "rec1"
    surfaces = _write_sequence(seq_dir)
    seqs = list(find_prepared_sequences(tmp_path))
    assert [s.folder for s in seqs] == [seq_dir]
    seq = seqs[0]
    assert seq.pairs == [("00000010", "00000011"), ("00000011", "00000012")]
    np.testing.assert_array_equal(
        seq.surface("00000011"), surfaces["00000011"].transpose(2, 0, 1).astype(np.float32)
    )
    m = seq.matches("00000010", "00000011")
    assert (m.image_id0, m.image_id1) == ("00000010", "00000011")
    assert m.pairs().tolist() == [[0, 3], [2, 1], [5, 6], [8, 0]]
    assert m.keypoints0.shape == (9, 2) and m.keypoints0.dtype == np.float32
    assert seq.frame("00000012").shape == (24, 32)


def test_a_pickle_naming_anything_but_numpy_is_refused_before_it_runs(tmp_path):
    marker = tmp_path / "pwned"

    class Evil:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))

    path = tmp_path / "evil.npz"
    header = b"\x93NUMPY\x01\x00"
    dict_text = "{'descr': '|O', 'fortran_order': False, 'shape': (1,), }"
    dict_text += " " * (64 - (len(header) + 2 + len(dict_text) + 1) % 64) + "\n"
    npy = header + len(dict_text).to_bytes(2, "little") + dict_text.encode()
    npy += pickle.dumps(np.array([Evil()], dtype=object), protocol=3)
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("data.npy", npy)
    with pytest.raises(DatasetFormatError, match=r"evil.npz: array 'data': refusing to load"):
        load_npz(path)
    assert not marker.exists()


def test_broken_prepared_files_end_in_one_line(tmp_path):
    (tmp_path / "not.npz").write_bytes(b"hello")
    with pytest.raises(DatasetFormatError, match="not.npz: not an .npz archive"):
        read_time_surface(tmp_path / "not.npz")
    s = _surface(8, 8, 1)
    s[0, 0, 3] = 2.0
    save_time_surface(tmp_path / "big.npz", s)
    with pytest.raises(DatasetFormatError, match="big.npz: channel 3: values outside"):
        read_time_surface(tmp_path / "big.npz")
    np.savez(tmp_path / "nine.npz", data=np.empty(9, object), indices=np.empty(9, object),
             indptr=np.empty(9, object), shapes=np.empty(9, object))  # fmt: skip
    with pytest.raises(DatasetFormatError, match="nine.npz: 'data' has 9 entries"):
        read_time_surface(tmp_path / "nine.npz")
    np.savez(tmp_path / "a_b.npz", keypoints0=np.zeros((2, 2)), keypoints1=np.zeros((1, 2)),
             matches0=np.array([0, 4]))  # fmt: skip
    with pytest.raises(DatasetFormatError, match=r"a_b.npz: matches0 holds indices outside"):
        read_sg_matches(tmp_path / "a_b.npz")
    with pytest.raises(DatasetFormatError, match="not a SuperEvent prepared sequence"):
        PreparedSequence(tmp_path)
    seq_dir = tmp_path / "seq"
    _write_sequence(seq_dir)
    (seq_dir / "time_surfaces" / "00000012.npz").unlink()
    with pytest.raises(DatasetFormatError, match="pair 00000011_00000012 needs"):
        PreparedSequence(seq_dir)


def test_channels_with_equal_numbers_of_values_read(tmp_path):
    # every channel nonzero at the same pixels: np.array(..., dtype=object) of the CSR parts
    # becomes a 2-D object array, whose rows are object arrays, not float ones
    s = np.zeros((6, 5, 10))
    s[2, 3, :] = np.linspace(0.1, 1.0, 10)
    s[4, 0, :] = 0.5
    save_time_surface(tmp_path / "same.npz", s)
    np.testing.assert_array_equal(
        read_time_surface(tmp_path / "same.npz"), s.transpose(2, 0, 1).astype(np.float32)
    )


def test_detection_scores_are_read_where_present(tmp_path):
    _write_sequence(tmp_path / "seq")
    m = PreparedSequence(tmp_path / "seq").matches("00000010", "00000011")
    assert m.scores0.shape == (9,) and m.scores1.shape == (7,) and m.scores0.dtype == np.float32


def test_a_data_root_is_searched_in_its_split_only(tmp_path):
    _write_sequence(tmp_path / "train" / "mvsec" / "a")
    _write_sequence(tmp_path / "test" / "ddd20" / "b")
    assert [s.name for s in find_prepared_sequences(tmp_path, "train")] == ["a"]
    assert [s.name for s in find_prepared_sequences(tmp_path, "test")] == ["b"]
    assert [s.name for s in find_prepared_sequences(tmp_path)] == ["b", "a"]  # sorted by path
    assert [s.name for s in find_prepared_sequences(tmp_path / "test", "train")] == ["b"]
