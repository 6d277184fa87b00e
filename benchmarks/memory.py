"""Peak memory of ``neurofeat energy`` per input pixel: the factor the memory estimates use.

Runs ``neurofeat energy --model M --weights random --resolution R`` in a fresh process per
(model, resolution), reads the child's peak RSS (``ru_maxrss``), and prints the slope between
the two resolutions in bytes per pixel, beside ``neurofeat.input.memory``'s constant.

Usage::

    python benchmarks/memory.py [--models snn ann superevent] [--sizes 160x240 320x480]
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys

_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.curdir) != _HERE]

CODE = "import sys; from neurofeat.app.cli import main; sys.exit(main(sys.argv[1:]))"


def peak_rss(argv: list[str]) -> int:
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:
        os.close(read)
        code = subprocess.call(
            [sys.executable, "-c", CODE, *argv],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        usage = resource.getrusage(resource.RUSAGE_CHILDREN)
        os.write(write, f"{code} {usage.ru_maxrss}".encode())
        os._exit(0)
    os.close(write)
    text = os.read(read, 100).decode()
    os.waitpid(pid, 0)
    code, kib = (int(v) for v in text.split())
    if code != 0:
        raise RuntimeError(f"neurofeat {' '.join(argv)} exited with {code}")
    return kib * 1024


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--models", nargs="+", default=["snn", "ann", "superevent"])
    parser.add_argument("--sizes", nargs=2, default=["160x240", "320x480"])
    args = parser.parse_args(argv)
    from neurofeat.input.memory import ACTIVATION_BYTES_PER_PIXEL

    (h0, w0), (h1, w1) = (tuple(int(v) for v in s.split("x")) for s in args.sizes)
    print(f"{'model':<11}{args.sizes[0]:>12}{args.sizes[1]:>12}{'B/pixel':>10}")
    for model in args.models:
        rss = [
            peak_rss(
                [
                    "energy",
                    "--model",
                    model,
                    "--weights",
                    "random",
                    "--resolution",
                    size,
                    "--memory-limit",
                    "none",
                ]
            )  # fmt: skip
            for size in args.sizes
        ]
        slope = (rss[1] - rss[0]) / (h1 * w1 - h0 * w0)
        print(f"{model:<11}{rss[0] / 2**20:>10.0f}MB{rss[1] / 2**20:>10.0f}MB{slope:>10.0f}")
    print(f"neurofeat.input.memory.ACTIVATION_BYTES_PER_PIXEL = {ACTIVATION_BYTES_PER_PIXEL}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
