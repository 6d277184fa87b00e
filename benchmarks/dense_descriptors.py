"""The dense-descriptor tail of the heads, three ways, side by side in one run.

Usage::

    python benchmarks/dense_descriptors.py [--threads 1 2] [--rounds 15] [--networks]

For the raw descriptors of a 160x240 and a 480x640 input (``[1, 256, H/8, W/8]``, random) it
times, interleaved round by round after a parallel torch op (as inside a forward):

* ``eager``: ``heads._dense_descriptors``, the eager networks' torch ops (what the energy
  counter bills);
* ``ops``: the compiled networks' operator on its torch path (``NEUROFEAT_KERNELS=torch``):
  ``vector_norm`` and an in-place division;
* ``fused``: the same operator on :mod:`neurofeat.models.descriptor_kernel`'s one pass.

With ``--networks`` it also times the compiled SuperEvent and ANN (``optimize``, the shipped
weights, the sample's MCTS at its last event) with the fused pass and without it
(``NEUROFEAT_KERNELS=torch``, read at every call, switches it off; these networks have no
neurons, so nothing else changes), interleaved in the same process: the forward-level gain.
Inductor fixes its thread count when it compiles, so run it once per ``--threads`` value.

The process keeps freed memory (:func:`neurofeat.models.keep_freed_memory`, as ``optimize``
does), so no time goes to page faults. Prints medians in ms, the ratios ``ops / fused`` and
``eager / fused``, and the largest difference of ``fused`` from ``eager``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

_here = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.curdir) != _here]

import torch  # noqa: E402

from neurofeat.models.heads import _dense_descriptors, _dense_descriptors_op  # noqa: E402
from neurofeat.models.inference import keep_freed_memory  # noqa: E402


def _ops_path(raw: torch.Tensor) -> torch.Tensor:
    os.environ["NEUROFEAT_KERNELS"] = "torch"
    try:
        return _dense_descriptors_op(raw, 8, 1e-6)
    finally:
        del os.environ["NEUROFEAT_KERNELS"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--rounds", type=int, default=15)
    parser.add_argument("--networks", action="store_true")
    args = parser.parse_args(argv)
    keep_freed_memory()
    if args.networks:
        return _networks(args)
    busy = torch.rand(512, 512)
    print("| threads | size | eager ms | ops ms | fused ms | ops / fused | eager / fused | diff |")
    print("|---|---|---|---|---|---|---|---|")
    for threads in args.threads:
        torch.set_num_threads(threads)
        for h, w in [(160, 240), (480, 640)]:
            raw = torch.randn(1, 256, h // 8, w // 8).contiguous(memory_format=torch.channels_last)
            ways = {
                "eager": lambda raw=raw: _dense_descriptors(raw, 8, 1e-6),
                "ops": lambda raw=raw: _ops_path(raw),
                "fused": lambda raw=raw: _dense_descriptors_op(raw, 8, 1e-6),
            }
            diff = (ways["fused"]() - ways["eager"]()).abs().max().item()
            ms = _interleaved(ways, args.rounds, before=lambda: busy @ busy)
            print(
                f"| {threads} | {h}x{w} | {ms['eager']:.1f} | {ms['ops']:.1f} | {ms['fused']:.1f} "
                f"| {ms['ops'] / ms['fused']:.2f} | {ms['eager'] / ms['fused']:.2f} | {diff:.1e} |",
                flush=True,
            )
    return 0


def _interleaved(ways: dict, rounds: int, before=None) -> dict[str, float]:
    """Median ms of each way, one call of every way per round in rotating order (``before``
    runs untimed before each call)."""
    times: dict[str, list[float]] = {k: [] for k in ways}
    names = list(ways)
    for r in range(rounds):
        for name in names[r % len(names) :] + names[: r % len(names)]:
            if before is not None:
                before()
            t = time.perf_counter()
            ways[name]()
            times[name].append(time.perf_counter() - t)
    return {k: statistics.median(v) * 1e3 for k, v in times.items()}


def _networks(args: argparse.Namespace) -> int:
    from neurofeat.input.sample import load_sample
    from neurofeat.models import load_model, optimize

    if len(args.threads) != 1:
        raise SystemExit("--networks times one --threads value per run (inductor fixes it)")
    torch.set_num_threads(args.threads[0])
    rec = load_sample()
    print(f"compiled forward, {args.threads[0]} thread(s), median of {args.rounds} rounds")
    print("| model | size | without ms | fused ms | without / fused |\n|---|---|---|---|---|")
    for h, w in [(160, 240), (480, 640)]:
        x = torch.from_numpy(rec.surface(rec.t_range_us[1], (h, w)))[None]
        for name in ("superevent", "ann"):
            model = optimize(load_model(name, recording=rec, resolution=(h, w)).model)
            with torch.no_grad():
                model(x)  # compile
                ways = {
                    "without": lambda m=model, x=x: _without_kernel(m, x),
                    "fused": lambda m=model, x=x: m(x),
                }
                ms = _interleaved(ways, args.rounds)
            print(
                f"| {name} | {h}x{w} | {ms['without']:.1f} | {ms['fused']:.1f} "
                f"| {ms['without'] / ms['fused']:.3f} |",
                flush=True,
            )
    return 0


def _without_kernel(model: torch.nn.Module, x: torch.Tensor) -> object:
    os.environ["NEUROFEAT_KERNELS"] = "torch"
    try:
        return model(x)
    finally:
        del os.environ["NEUROFEAT_KERNELS"]


if __name__ == "__main__":
    raise SystemExit(main())
