"""SuperEvent's prepared data (neurofeat.data.prepared): files written in its exact layout
(scipy CSR matrices as object arrays, np.savez_compressed), and pickles that must not run."""

from __future__ import annotations

import os
import pickle
import zipfile

import cv2
import numpy as np
import pytest
from scipy.sparse import csr_matrix

from neurofeat.data import DatasetFormatError
from neurofeat.data.prepared import (
    PreparedSequence,
    find_prepared_sequences,
    load_npz,
    read_sg_matches,
    read_time_surface,
)


def save_time_surface(path, surface_hwc: np.ndarray) -> None:
    """What SuperEvent's data_preparation/util/data_io.py save_ts_sparse writes."""
    csrs = [csr_matrix(surface_hwc[:, :, i]) for i in range(surface_hwc.shape[2])]
    np.savez_compressed(
        path,
        data=np.array([c.data for c in csrs], dtype=object),
        indices=np.array([c.indices for c in csrs], dtype=object),
        indptr=np.array([c.indptr for c in csrs], dtype=object),
        shapes=np.array([c.shape for c in csrs], dtype=object),
    )


def _surface(h: int, w: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    s = rng.random((h, w, 10))
    s[rng.random((h, w, 10)) < 0.8] = 0  # sparse, as an MCTS of a real scene
    return s


def _write_sequence(folder, h=24, w=32, ids=("00000010", "00000011", "00000012")):
    for sub in ("time_surfaces", "frames", "sg_matches"):
        (folder / sub).mkdir(parents=True)
    surfaces = {}
    for k, i in enumerate(ids):
        surfaces[i] = _surface(h, w, k)
        save_time_surface(folder / "time_surfaces" / f"{i}.npz", surfaces[i])
        cv2.imwrite(
            str(folder / "frames" / f"{i}.png"), (surfaces[i][:, :, 4] * 255).astype(np.uint8)
        )
    rng = np.random.default_rng(7)
    for a, b in zip(ids[:-1], ids[1:], strict=True):
        n0, n1 = 9, 7
        m0 = np.full(n0, -1)
        m1 = np.full(n1, -1)
        for i0, i1 in ((0, 3), (2, 1), (5, 6), (8, 0)):
            m0[i0], m1[i1] = i1, i0
        np.savez(
            folder / "sg_matches" / f"{a}_{b}.npz",
            keypoints0=rng.random((n0, 2)) * [w, h],
            keypoints1=rng.random((n1, 2)) * [w, h],
            matches0=m0,
            matches1=m1,
            scores0=rng.random(n0),
            scores1=rng.random(n1),
            matching_scores0=np.where(m0 >= 0, 0.9, 0.0),
            matching_scores1=np.where(m1 >= 0, 0.9, 0.0),
            descriptors0=rng.random((256, n0)),
            descriptors1=rng.random((256, n1)),
            image_id0=np.array(a),
            image_id1=np.array(b),
        )
    return surfaces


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
