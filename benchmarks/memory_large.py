"""Peak memory of the commands on event files of 1 GB and more, per format and command.

Writes one valid file per format and size into ``--workdir`` (reused when present), built so
that nearly every event lies in the one window the first surface reads (all at t=0: the worst
case for anything that holds a window's events), plus one event at t=1 s (``detect`` needs two
times), then runs each command on it in a fresh process and reads the child's peak RSS
(``ru_maxrss``) and wall time:

- ``txt``: an ECD ``events.txt`` of ``0 0 0 1`` lines; ``evt2``: a Prophesee header and zero
  words (CD_OFF at x=0, y=0, t=0); ``evt3``: ``TIME_HIGH``, ``TIME_LOW``, ``ADDR_Y`` then
  ``ADDR_X`` words; ``dat``: zero records; ``es``: an Event Stream DVS header and zero bytes;
  ``h5``: an EDS-style ``events.h5`` (t, x, y, p at the root, chunked); ``npz``: a neurofeat
  recording (compressed).
- commands: ``energy --model ann``, ``firing-rates`` (the SNN, 4 calibration surfaces),
  ``info``, ``detect --out`` (a picture), each at ``--resolution 160x240`` where it applies.

Target (issue 26): peak RSS at most 1 GB for every format and command, at any size.

Usage::

    python benchmarks/memory_large.py --workdir DIR [--sizes 1G 4G] [--formats txt evt2 ...]
        [--commands energy info ...]
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.curdir) != _HERE]

import numpy as np  # noqa: E402

CODE = "import sys; from neurofeat.app.cli import main; sys.exit(main(sys.argv[1:]))"
HEADER = b"% evt 2.0\n% geometry 640x480\n% end\n"
FORMATS = ("txt", "evt2", "evt3", "dat", "es", "h5", "npz")
COMMANDS = {
    "energy": ["energy", "--model", "ann", "--resolution", "160x240"],
    "firing-rates": ["firing-rates", "--resolution", "160x240"],
    "info": ["info", "--resolution", "160x240"],
    "detect": ["detect", "--resolution", "160x240"],
}
_BLOCK = 1 << 26


def _fill(path: Path, head: bytes, unit: bytes, size: int, tail: bytes = b"") -> None:
    block = unit * (_BLOCK // len(unit))
    with path.open("wb") as f:
        f.write(head)
        left = size - len(head) - len(tail)
        while left > 0:
            f.write(block[: left - left % len(unit)] if left < len(block) else block)
            left -= len(block)
        f.write(tail)


def _u32(*words: int) -> bytes:
    return np.array(words, dtype="<u4").tobytes()


def _u16(*words: int) -> bytes:
    return np.array(words, dtype="<u2").tobytes()


T1 = 1_000_000  # the last event, 1 s after the others


def write_input(fmt: str, size: int, folder: Path) -> Path:
    """One valid file of about ``size`` bytes whose events all share one timestamp."""
    folder.mkdir(parents=True, exist_ok=True)
    name = {"txt": "events.txt", "evt2": "e.raw", "evt3": "e.raw", "dat": "e.dat", "es": "e.es",
            "h5": "events.h5", "npz": "rec.npz"}[fmt]  # fmt: skip
    path = folder / name
    if path.exists():
        return path
    if fmt == "txt":
        _fill(path, b"", b"0 0 0 1\n", size, b"1.0 1 1 1\n")
    elif fmt == "evt2":
        tail = _u32(0x8 << 28 | T1 >> 6, 0x1 << 28 | (T1 & 63) << 22 | 1 << 11 | 1)
        _fill(path, HEADER, b"\0\0\0\0", size, tail)
    elif fmt == "evt3":
        head = HEADER.replace(b"evt 2.0", b"evt 3.0") + _u16(0x8000, 0x6000, 0x0000)
        tail = _u16(0x8000 | T1 >> 12, 0x6000 | (T1 & 4095), 0x0001, 0x2000 | 1 << 11 | 1)
        _fill(path, head, _u16(0x2000), size, tail)  # ADDR_X events at x=0, y=0, t=0
    elif fmt == "dat":
        tail = _u32(T1, 1 | 1 << 14 | 1 << 28)
        _fill(path, b"% Data file\n% Width 640\n% Height 480\n\x0c\x08", b"\0" * 8, size, tail)
    elif fmt == "es":
        head = b"Event Stream" + bytes([2, 0, 0, 1]) + (640).to_bytes(2, "little")
        overflows, rest = divmod(T1, 127)
        tail = b"\xff" * overflows + bytes([rest << 1 | 1, 1, 0, 1, 0])
        _fill(path, head + (480).to_bytes(2, "little"), b"\0" * 5, size, tail)
    elif fmt == "h5":
        import h5py

        n = size // 13
        with h5py.File(path, "w") as f:
            for key, dtype in (("t", "<i8"), ("x", "<u2"), ("y", "<u2"), ("p", "u1")):
                ds = f.create_dataset(key, shape=(n,), dtype=dtype, chunks=(min(n, 1 << 20),))
                for start in range(0, n, 1 << 24):
                    ds[start : start + (1 << 24)] = 0
                ds[n - 1] = T1 if key == "t" else 1
    elif fmt == "npz":
        with zip_writer(path) as add:
            n = size // 13
            for key, dtype in (("t", "<i8"), ("x", "<u2"), ("y", "<u2"), ("p", "u1")):
                values = np.zeros(n, dtype=dtype)
                values[-1] = T1 if key == "t" else 1
                add(key, values)
            add("height", np.int64(480))
            add("width", np.int64(640))
    return path


class zip_writer:  # noqa: N801 - a context manager used like a function
    """Write .npy members into a zip one by one (an .npz), each streamed from its array."""

    def __init__(self, path: Path) -> None:
        import zipfile

        self.zf = zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED, allowZip64=True)

    def __enter__(self):
        def add(name: str, array: np.ndarray) -> None:
            with self.zf.open(f"{name}.npy", "w", force_zip64=True) as f:
                np.lib.format.write_array(f, array)

        return add

    def __exit__(self, *exc: object) -> None:
        self.zf.close()


def peak(argv: list[str]) -> tuple[int, float, int]:
    """(exit code, wall seconds, peak RSS bytes) of one command in a fresh process."""
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:
        os.close(read)
        t0 = time.monotonic()
        code = subprocess.call([sys.executable, "-c", CODE, *argv],
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
        usage = resource.getrusage(resource.RUSAGE_CHILDREN)
        os.write(write, f"{code} {time.monotonic() - t0} {usage.ru_maxrss}".encode())
        os._exit(0)
    os.close(write)
    text = os.read(read, 200).decode()
    os.waitpid(pid, 0)
    code, wall, kib = text.split()
    return int(code), float(wall), int(kib) * 1024


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--workdir", type=Path, required=True)
    parser.add_argument("--sizes", nargs="+", default=["1G", "4G"])
    parser.add_argument("--formats", nargs="+", default=list(FORMATS), choices=FORMATS)
    parser.add_argument("--commands", nargs="+", default=list(COMMANDS), choices=list(COMMANDS))
    args = parser.parse_args(argv)
    units = {"M": 2**20, "G": 2**30}
    print(f"{'format':<7}{'size':>6}{'command':>14}{'exit':>6}{'wall s':>9}{'peak MB':>10}")
    for size_text in args.sizes:
        size = int(float(size_text[:-1]) * units[size_text[-1].upper()])
        for fmt in args.formats:
            path = write_input(fmt, size, args.workdir / f"{fmt}-{size_text}")
            for command in args.commands:
                where = [str(path)] if command == "detect" else ["--events", str(path)]
                argv_ = [*COMMANDS[command], *where, "--memory-limit", "none"]
                if fmt == "txt":
                    argv_ += ["--sensor-size", "480x640"]
                if command == "detect":
                    argv_ += ["--out", str(args.workdir / "detect.png")]
                code, wall, rss = peak(argv_)
                print(f"{fmt:<7}{size_text:>6}{command:>14}{code:>6}{wall:>9.1f}"
                      f"{rss / 2**20:>10.0f}", flush=True)  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
