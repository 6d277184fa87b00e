"""Writers of SuperEvent's prepared-data layout for the tests (what its data_preparation
writes: scipy CSR time surfaces as object arrays, SuperGlue match files, PNG frames), and a
two-view scene of known epipolar geometry."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from scipy.sparse import csr_matrix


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


def random_surface(h: int, w: int, seed: int) -> np.ndarray:
    """``[h, w, 10]`` sparse values in [0, 1), as an MCTS of a real scene."""
    rng = np.random.default_rng(seed)
    s = rng.random((h, w, 10))
    s[rng.random((h, w, 10)) < 0.8] = 0
    return s


def save_sg_matches(
    path, keypoints0, keypoints1, matches0, id0: str, id1: str, rng=None, scores=True
) -> None:
    """An ``sg_matches`` file with every field SuperGlue's output has (matches1 derived)."""
    rng = rng or np.random.default_rng(0)
    n0, n1 = len(keypoints0), len(keypoints1)
    m0 = np.asarray(matches0, np.int64)
    m1 = np.full(n1, -1)
    m1[m0[m0 >= 0]] = np.flatnonzero(m0 >= 0)
    fields = dict(
        keypoints0=np.asarray(keypoints0, np.float32),
        keypoints1=np.asarray(keypoints1, np.float32),
        matches0=m0,
        matches1=m1,
        matching_scores0=np.where(m0 >= 0, 0.9, 0.0),
        matching_scores1=np.where(m1 >= 0, 0.9, 0.0),
        descriptors0=rng.random((256, n0)),
        descriptors1=rng.random((256, n1)),
        image_id0=np.array(id0),
        image_id1=np.array(id1),
    )
    if scores:
        fields.update(scores0=rng.random(n0), scores1=rng.random(n1))
    np.savez(path, **fields)


def write_sequence(folder, h=24, w=32, ids=("00000010", "00000011", "00000012")):
    """A sequence with random surfaces and 9 / 7 random keypoints per pair, 4 of them matched
    ((0, 3), (2, 1), (5, 6), (8, 0)). Returns the surfaces ``[h, w, 10]`` by id."""
    folder = Path(folder)
    for sub in ("time_surfaces", "frames", "sg_matches"):
        (folder / sub).mkdir(parents=True)
    surfaces = {}
    for k, i in enumerate(ids):
        surfaces[i] = random_surface(h, w, k)
        save_time_surface(folder / "time_surfaces" / f"{i}.npz", surfaces[i])
        cv2.imwrite(
            str(folder / "frames" / f"{i}.png"), (surfaces[i][:, :, 4] * 255).astype(np.uint8)
        )
    rng = np.random.default_rng(7)
    for a, b in zip(ids[:-1], ids[1:], strict=True):
        m0 = np.full(9, -1)
        for i0, i1 in ((0, 3), (2, 1), (5, 6), (8, 0)):
            m0[i0] = i1
        kp0, kp1 = rng.random((9, 2)) * [w, h], rng.random((7, 2)) * [w, h]
        save_sg_matches(folder / "sg_matches" / f"{a}_{b}.npz", kp0, kp1, m0, a, b, rng)
    return surfaces


def lateral_scene(n: int, h: int, w: int, seed: int = 0, baseline: float = 0.2):
    """``n`` points of a 3-D scene (depth 2-6, not planar) seen by two pinhole cameras
    (f = 100 px, centred) that differ by a sideways translation ``baseline``: ``(xy0, xy1)``
    ``[n, 2]`` float64, both inside ``w x h`` with a 4 px margin and the points of view 0 at
    least 8 px apart. Epipolar lines are the image rows (``y1 = y0``), so ``F`` is known up to
    scale."""
    rng = np.random.default_rng(seed)
    f = 100.0  # x1 = x0 - f * baseline / z: the principal point cancels
    out0, out1 = [], []
    for _ in range(100 * n):
        if len(out0) == n:
            break
        z = rng.uniform(2.0, 6.0)
        x0 = np.array([rng.uniform(4, w - 5), rng.uniform(4, h - 5)])
        x1 = x0 - [f * baseline / z, 0.0]
        far = all(np.hypot(*(x0 - p)) >= 8 for p in out0)
        if far and 4 <= x1[0] <= w - 5:
            out0.append(x0)
            out1.append(x1)
    if len(out0) < n:
        raise ValueError(f"{n} points 8 px apart do not fit {w}x{h}")
    return np.array(out0), np.array(out1)
