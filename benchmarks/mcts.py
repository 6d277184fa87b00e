"""Events per second of the MCTS batch update, and of the alternatives for its reduction.

Usage::

    python benchmarks/mcts.py                # 10 M events at 480x640 (the issue's target)
    python benchmarks/mcts.py --events 1000000 --repeats 3

Prints, measured side by side in one run (best of ``--repeats``):

- ``mcts()`` end to end (validation + reduction + decay), int64 us and float64 s timestamps;
- ``MCTSAccumulator`` fed in 100 chunks, then one ``surface()``;
- the "latest timestamp per pixel" reduction alone, three ways:
  ``np.maximum.at`` (used: semantics guaranteed for repeated indices),
  fancy assignment ``a[idx] = t`` plus a check that every event's pixel ends up >= its own time
  (NumPy does not guarantee which repeated index wins, so it needs that check), and
  ``np.unique`` on the reversed index (guaranteed, but sorts).

Every alternative is checked to give the same latest-timestamp store before its time is printed.
Target: ``mcts()`` >= 10 M events/s on the 2-core CI machine.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from neurofeat.input.mcts import MCTSAccumulator, mcts


def _best(fn, repeats: int) -> tuple[float, object]:
    best = float("inf")
    out = None
    for _ in range(repeats):
        start = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - start)
    return best, out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--events", type=int, default=10_000_000)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    n, height, width = args.events, args.height, args.width

    rng = np.random.default_rng(args.seed)
    # A 1 s recording at 10 Mev/s: sorted int64 us, uint16 coordinates, int8 {0,1} polarity,
    # the dtypes of an EDS/DSEC HDF5 file.
    t_us = np.sort(rng.integers(0, 1_000_000, n, dtype=np.int64))
    x = rng.integers(0, width, n).astype(np.uint16)
    y = rng.integers(0, height, n).astype(np.uint16)
    p = rng.integers(0, 2, n).astype(np.int8)
    t_s = t_us * 1e-6

    print(f"MCTS benchmark: {n:,} events at {height}x{width}, best of {args.repeats}")
    rows: list[tuple[str, float]] = []

    def record(name: str, seconds: float) -> None:
        rows.append((name, seconds))

    sec, surface_us = _best(
        lambda: mcts(t_us, x, y, p, height=height, width=width, time_unit="us"), args.repeats
    )
    record("mcts() int64 us", sec)
    sec, surface_s = _best(
        lambda: mcts(t_s, x, y, p, height=height, width=width, time_unit="s"), args.repeats
    )
    record("mcts() float64 s", sec)

    def streaming() -> np.ndarray:
        acc = MCTSAccumulator(height=height, width=width, time_unit="us")
        for chunk in np.array_split(np.arange(n), 100):
            lo, hi = chunk[0], chunk[-1] + 1
            acc.update(t_us[lo:hi], x[lo:hi], y[lo:hi], p[lo:hi])
        return acc.surface()

    sec, surface_stream = _best(streaming, max(1, args.repeats // 2))
    record("MCTSAccumulator 100 chunks", sec)
    if not np.array_equal(surface_stream, surface_us):
        raise SystemExit("streaming surface differs from batch surface")
    # float64 seconds vs int64 us differ only by the rounding of t * 1e-6.
    print(f"  max |surface(us) - surface(s)| = {np.abs(surface_us - surface_s).max():.2e}")

    index = (p.astype(np.int64) * height + y) * width + x
    never = np.iinfo(np.int64).min

    def with_maximum_at() -> np.ndarray:
        store = np.full(2 * height * width, never, dtype=np.int64)
        np.maximum.at(store, index, t_us)
        return store

    def with_fancy_assignment_checked() -> np.ndarray:
        store = np.full(2 * height * width, never, dtype=np.int64)
        store[index] = t_us
        if not (store[index] >= t_us).all():
            raise SystemExit("fancy assignment did not keep the latest timestamp")
        return store

    def with_unique_reversed() -> np.ndarray:
        store = np.full(2 * height * width, never, dtype=np.int64)
        reversed_index = index[::-1]
        pixels, first = np.unique(reversed_index, return_index=True)
        store[pixels] = t_us[::-1][first]
        return store

    sec, reference = _best(with_maximum_at, args.repeats)
    record("reduction: np.maximum.at", sec)
    sec, store = _best(with_fancy_assignment_checked, args.repeats)
    record("reduction: a[idx]=t + check", sec)
    if not np.array_equal(store, reference):
        raise SystemExit("fancy assignment store differs")
    sec, store = _best(with_unique_reversed, 1)
    record("reduction: np.unique reversed", sec)
    if not np.array_equal(store, reference):
        raise SystemExit("np.unique store differs")

    baseline = rows[0][1]
    print(f"  {'what':32s} {'ms':>9s} {'Mev/s':>8s} {'time / mcts(us)':>16s}")
    for name, seconds in rows:
        print(
            f"  {name:32s} {seconds * 1e3:9.1f} {n / seconds / 1e6:8.1f} {seconds / baseline:16.2f}"
        )
    rate = n / baseline / 1e6
    verdict = "meets" if rate >= 10 else "MISSES"
    print(f"mcts() int64 us: {rate:.1f} M events/s ({verdict} the 10 M events/s target)")


if __name__ == "__main__":
    main()
