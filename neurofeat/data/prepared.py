"""SuperEvent's prepared training and test data, read without unpickling arbitrary objects.

SuperEvent's data preparation (``data_preparation/`` of ethz-mrl/SuperEvent) writes, per
sequence folder::

    time_surfaces/<id>.npz    one scipy.sparse CSR matrix per MCTS channel, saved as
                              object arrays data, indices, indptr, shapes (savez_compressed);
                              stacked they give [H, W, 10], channel p*5 + k as in our MCTS
    frames/<id>.png           the grayscale frame of that time
    sg_matches/<id0>_<id1>.npz  SuperGlue on the two frames: keypoints0/1 (x, y), matches0/1
                              (index into the other image's keypoints, -1 unmatched), scores0/1,
                              matching_scores0/1, descriptors0/1, image_id0/1

and the sequences sit under ``<root>/<split>/<dataset>/<sequence>/``.

Object arrays can only be stored as pickles, and ``np.load(..., allow_pickle=True)`` runs
whatever a pickle names. :func:`load_npz` reads them through an unpickler that rebuilds numpy
arrays, dtypes and numpy scalars and nothing else (plain Python numbers, strings, tuples and
lists need no class): a file that names any other callable fails with one line naming the file
and the callable, before anything runs.
"""

from __future__ import annotations

import pickle
import re
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.lib import format as npy_format

from .events import DatasetFormatError

__all__ = [
    "PreparedSequence",
    "SuperGlueMatches",
    "find_prepared_sequences",
    "is_prepared_sequence",
    "load_npz",
    "read_sg_matches",
    "read_time_surface",
]

MCTS_CHANNELS = 10


def _numpy_callables() -> dict[tuple[str, str], object]:
    """The only callables a numpy array's pickle needs, under the module names that numpy 1.x
    (``numpy.core``) and 2.x (``numpy._core``) write."""
    try:
        from numpy._core import multiarray
    except ImportError:  # numpy < 2
        from numpy.core import multiarray  # type: ignore[no-redef]
    allowed: dict[tuple[str, str], object] = {
        ("numpy", "ndarray"): np.ndarray,
        ("numpy", "dtype"): np.dtype,
    }
    for module in ("numpy.core.multiarray", "numpy._core.multiarray"):
        allowed[(module, "_reconstruct")] = multiarray._reconstruct
        allowed[(module, "scalar")] = multiarray.scalar
    return allowed


_ALLOWED = _numpy_callables()


class _NumpyOnlyUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str) -> object:
        found = _ALLOWED.get((module, name))
        if found is None:
            raise pickle.UnpicklingError(f"refusing to load {module}.{name}")
        return found


def _npy_header(f) -> tuple[tuple[int, ...], bool, np.dtype]:
    """(shape, fortran_order, dtype) of an ``.npy`` stream, by numpy's public readers."""
    version = npy_format.read_magic(f)
    if version == (1, 0):
        return npy_format.read_array_header_1_0(f)
    if version == (2, 0):
        return npy_format.read_array_header_2_0(f)
    raise ValueError(f".npy format version {version} (numpy writes 1.0 and 2.0)")


def load_npz(path: str | Path) -> dict[str, np.ndarray]:
    """Every array of an ``.npz``, object arrays rebuilt by the numpy-only unpickler.

    Raises:
        DatasetFormatError: not a zip of ``.npy`` files, or a pickle that names anything but
            numpy arrays, dtypes and scalars (the message names the file, the array and the
            refused callable).
    """
    path = Path(path)
    arrays: dict[str, np.ndarray] = {}
    try:
        archive = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError) as exc:
        raise DatasetFormatError(f"{path}: not an .npz archive ({exc})") from exc
    with archive:
        for member in archive.namelist():
            if not member.endswith(".npy"):
                continue
            key = member[: -len(".npy")]
            try:
                with archive.open(member) as f:
                    shape, fortran, dtype = _npy_header(f)
                    if dtype.hasobject:
                        array = _NumpyOnlyUnpickler(f).load()
                        if not isinstance(array, np.ndarray):
                            raise pickle.UnpicklingError(f"holds a {type(array).__name__}")
                    else:
                        count = int(np.prod(shape, dtype=np.int64))
                        data = f.read(count * dtype.itemsize)
                        if len(data) != count * dtype.itemsize:
                            raise ValueError("the array's data is truncated")
                        order = "F" if fortran else "C"
                        array = np.frombuffer(data, dtype=dtype).reshape(shape, order=order)
            except (pickle.UnpicklingError, ValueError, EOFError, zipfile.BadZipFile) as exc:
                raise DatasetFormatError(f"{path}: array {key!r}: {exc}") from exc
            arrays[key] = array
    return arrays


def _field(path: Path, arrays: dict[str, np.ndarray], name: str) -> np.ndarray:
    if name not in arrays:
        raise DatasetFormatError(f"{path}: no array {name!r} (holds {sorted(arrays)})")
    return arrays[name]


def _per_channel(path: Path, value: np.ndarray, name: str) -> list:
    """The 10 entries of one of the CSR object arrays (np.array of equal-length lists
    becomes a 2-D array, of unequal ones a 1-D object array: both are accepted)."""
    if len(value) != MCTS_CHANNELS:
        raise DatasetFormatError(
            f"{path}: {name!r} has {len(value)} entries; expected one per MCTS channel "
            f"({MCTS_CHANNELS})"
        )
    return [np.asarray(v) for v in value]


def read_time_surface(path: str | Path) -> np.ndarray:
    """A SuperEvent time surface as neurofeat's MCTS layout: ``[10, H, W]`` float32.

    Raises:
        DatasetFormatError: missing arrays, a channel count other than 10, inconsistent CSR
            parts or shapes, values outside [0, 1] (names the file and the channel).
    """
    path = Path(path)
    arrays = load_npz(path)
    data = _per_channel(path, _field(path, arrays, "data"), "data")
    indices = _per_channel(path, _field(path, arrays, "indices"), "indices")
    indptr = _per_channel(path, _field(path, arrays, "indptr"), "indptr")
    shapes = [tuple(int(v) for v in s) for s in _per_channel(path, arrays["shapes"], "shapes")]
    if len(set(shapes)) != 1 or len(shapes[0]) != 2 or min(shapes[0]) <= 0:
        raise DatasetFormatError(f"{path}: channel shapes {shapes}; expected one (H, W)")
    height, width = shapes[0]
    out = np.zeros((MCTS_CHANNELS, height, width), np.float32)
    for c in range(MCTS_CHANNELS):
        try:  # equal-length channels come back as rows of a 2-D object array
            ptr, idx = indptr[c].astype(np.int64), indices[c].astype(np.int64)
            val = data[c].astype(np.float64)
        except (TypeError, ValueError) as exc:
            raise DatasetFormatError(f"{path}: channel {c}: not numeric CSR parts ({exc})") from exc
        problem = None
        if ptr.shape != (height + 1,) or ptr[0] != 0 or bool((np.diff(ptr) < 0).any()):
            problem = f"indptr must be {height + 1} non-decreasing offsets from 0"
        elif ptr[-1] != len(idx) or len(idx) != len(val):
            problem = f"indptr ends at {ptr[-1]} for {len(idx)} indices and {len(val)} values"
        elif len(idx) and (idx.min() < 0 or idx.max() >= width):
            problem = f"column indices outside [0, {width})"
        elif len(val) and not (np.isfinite(val).all() and val.min() >= 0 and val.max() <= 1):
            problem = "values outside [0, 1] (an MCTS decays from 1 to 0)"
        if problem:
            raise DatasetFormatError(f"{path}: channel {c}: {problem}")
        rows = np.repeat(np.arange(height), np.diff(ptr))
        out[c, rows, idx] = val
    return out


@dataclass(frozen=True)
class SuperGlueMatches:
    """One ``sg_matches`` file: SuperGlue's correspondences between two frames.

    Attributes:
        keypoints0, keypoints1: ``[N0, 2]``, ``[N1, 2]`` float32 (x, y) pixels.
        matches0: ``[N0]`` int64, the matched index in ``keypoints1`` or -1.
        matches1: ``[N1]`` int64, the matched index in ``keypoints0`` or -1.
        matching_scores0: ``[N0]`` float32 (0 where unmatched).
        image_id0, image_id1: the ids of the two frames / time surfaces.
        scores0, scores1: ``[N0]``, ``[N1]`` float32 detection scores of the keypoints
            (SuperPoint's), or None where the file has none.
    """

    keypoints0: np.ndarray
    keypoints1: np.ndarray
    matches0: np.ndarray
    matches1: np.ndarray
    matching_scores0: np.ndarray
    image_id0: str
    image_id1: str
    scores0: np.ndarray | None = None
    scores1: np.ndarray | None = None

    def pairs(self) -> np.ndarray:
        """``[M, 2]`` int64 index pairs (i0, i1) of the matched keypoints."""
        i0 = np.flatnonzero(self.matches0 >= 0)
        return np.stack([i0, self.matches0[i0]], axis=1)


def _image_id(path: Path, value: np.ndarray, name: str) -> str:
    if value.shape != () and value.size != 1:
        raise DatasetFormatError(f"{path}: {name} must be one id, got shape {value.shape}")
    return str(value.reshape(()).item())


def read_sg_matches(path: str | Path) -> SuperGlueMatches:
    """Read one ``sg_matches/<id0>_<id1>.npz`` (checked: shapes, indices in range, mutual
    consistency of ``matches0`` and ``matches1``).

    Raises:
        DatasetFormatError: names the file and the field.
    """
    path = Path(path)
    arrays = load_npz(path)
    kp = []
    for name in ("keypoints0", "keypoints1"):
        k = np.asarray(_field(path, arrays, name), dtype=np.float64)
        if k.ndim != 2 or k.shape[1] != 2 or not np.isfinite(k).all():
            raise DatasetFormatError(f"{path}: {name} must be finite [N, 2] (x, y); got {k.shape}")
        kp.append(k.astype(np.float32))
    m0 = np.asarray(_field(path, arrays, "matches0")).astype(np.int64)
    m1 = np.asarray(arrays.get("matches1", np.full(len(kp[1]), -1))).astype(np.int64)
    for name, m, own, other in (("matches0", m0, kp[0], kp[1]), ("matches1", m1, kp[1], kp[0])):
        if m.shape != (len(own),):
            raise DatasetFormatError(f"{path}: {name} has shape {m.shape}; expected ({len(own)},)")
        if len(m) and (m.min() < -1 or m.max() >= len(other)):
            raise DatasetFormatError(
                f"{path}: {name} holds indices outside [-1, {len(other)}) (the other image's "
                "keypoints)"
            )
    matched = np.flatnonzero(m0 >= 0)
    if "matches1" in arrays and bool((m1[m0[matched]] != matched).any()):
        raise DatasetFormatError(f"{path}: matches0 and matches1 are not each other's inverse")
    scores = np.asarray(arrays.get("matching_scores0", (m0 >= 0).astype(np.float32)))
    if scores.shape != m0.shape:
        raise DatasetFormatError(f"{path}: matching_scores0 has shape {scores.shape}")
    detection = []
    for name, own in (("scores0", kp[0]), ("scores1", kp[1])):
        value = arrays.get(name)
        if value is not None:
            value = np.asarray(value, dtype=np.float64)
            if value.shape != (len(own),) or not np.isfinite(value).all():
                raise DatasetFormatError(
                    f"{path}: {name} must be {len(own)} finite scores, got shape {value.shape}"
                )
            value = value.astype(np.float32)
        detection.append(value)
    ids = path.stem.split("_")
    id0 = _image_id(path, arrays["image_id0"], "image_id0") if "image_id0" in arrays else ids[0]
    id1 = _image_id(path, arrays["image_id1"], "image_id1") if "image_id1" in arrays else ids[-1]
    return SuperGlueMatches(
        kp[0], kp[1], m0, m1, scores.astype(np.float32), id0, id1, detection[0], detection[1]
    )


_PAIR = re.compile(r"^(?P<id0>[^_]+)_(?P<id1>[^_]+)\.npz$")


def is_prepared_sequence(folder: str | Path) -> bool:
    """Whether ``folder`` holds ``time_surfaces/`` and ``sg_matches/`` (SuperEvent's layout)."""
    folder = Path(folder)
    return (folder / "time_surfaces").is_dir() and (folder / "sg_matches").is_dir()


class PreparedSequence:
    """One sequence folder of SuperEvent's prepared data (see the module docstring).

    Args:
        folder: the sequence folder (``.../<split>/<dataset>/<sequence>``).

    Raises:
        DatasetFormatError: not this layout, no pair, or a pair whose time surfaces are missing.
    """

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)
        if not is_prepared_sequence(self.folder):
            raise DatasetFormatError(
                f"{self.folder}: not a SuperEvent prepared sequence (needs time_surfaces/ and "
                "sg_matches/)"
            )
        pairs: list[tuple[str, str]] = []
        for f in sorted((self.folder / "sg_matches").glob("*.npz")):
            m = _PAIR.match(f.name)
            if m is None:
                raise DatasetFormatError(f"{f}: a match file is named <id0>_<id1>.npz")
            pairs.append((m["id0"], m["id1"]))
        if not pairs:
            raise DatasetFormatError(f"{self.folder}/sg_matches: no <id0>_<id1>.npz file")
        for id0, id1 in pairs:
            for i in (id0, id1):
                if not self.surface_path(i).is_file():
                    raise DatasetFormatError(
                        f"{self.folder}: pair {id0}_{id1} needs {self.surface_path(i)}"
                    )
        self.pairs = pairs

    @property
    def name(self) -> str:
        return self.folder.name

    def surface_path(self, image_id: str) -> Path:
        return self.folder / "time_surfaces" / f"{image_id}.npz"

    def surface(self, image_id: str) -> np.ndarray:
        """The time surface ``[10, H, W]`` float32 of ``image_id``."""
        return read_time_surface(self.surface_path(image_id))

    def matches(self, id0: str, id1: str) -> SuperGlueMatches:
        return read_sg_matches(self.folder / "sg_matches" / f"{id0}_{id1}.npz")

    def frame(self, image_id: str) -> np.ndarray | None:
        """The grayscale frame (uint8 ``[H, W]``), or None where ``frames/`` lacks it."""
        import cv2

        path = self.folder / "frames" / f"{image_id}.png"
        if not path.is_file():
            return None
        image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if image is None:
            raise DatasetFormatError(f"{path}: not a readable PNG")
        return image

    def __len__(self) -> int:
        return len(self.pairs)

    def __repr__(self) -> str:
        return f"PreparedSequence({str(self.folder)!r}, pairs={len(self.pairs)})"


def find_prepared_sequences(
    root: str | Path, split: str | None = None
) -> Iterator[PreparedSequence]:
    """Every prepared sequence folder at or under ``root`` (sorted by path).

    Args:
        root: a sequence folder, or any folder above some.
        split: ``"train"``, ``"val"`` or ``"test"``: where ``root`` holds a folder of that name
            (a SuperEvent data root, ``<root>/<split>/<dataset>/<sequence>``), only that folder
            is searched, so training never sees the test split and evaluation never sees the
            training one. None searches everything.
    """
    root = Path(root)
    if split is not None and (root / split).is_dir():
        root = root / split
    if is_prepared_sequence(root):
        yield PreparedSequence(root)
        return
    for folder in sorted(p.parent for p in root.rglob("sg_matches") if p.is_dir()):
        if is_prepared_sequence(folder):
            yield PreparedSequence(folder)
