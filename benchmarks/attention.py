"""The partition attention on the CPU: SDPA's flash kernel against two matmuls around a softmax.

Usage::

    python benchmarks/attention.py [--threads 1] [--rounds 11] [--compiled]

MaxViT's partition attention runs many tiny problems: groups of 25 tokens, heads of size 8
(5,376 problems per 160x240 forward of SuperEvent or E-S2Feat). It times, interleaved round by
round in one process:

1. the op alone at the three stages' shapes ([384, 4], [96, 8], [24, 16] groups x heads at
   160x240, the q / k / v views of the qkv linear's output): ``F.scaled_dot_product_attention``
   against ``neurofeat.models.maxvit._attention`` (``softmax(q kᵀ · d^-1/2) v``);
2. the eager SuperEvent and ANN forward (shipped weights, the sample at its last event, at
   160x240 and 480x640) with either attention: the model and a copy of it whose
   ``PartitionSelfAttention`` modules have ``kernel = "sdpa"``;
3. with ``--compiled``, the same for ``optimize``'d networks (the explicit attention as the
   opaque ``neurofeat::partition_attention``, SDPA as inductor lowers it; inductor fixes the
   thread count when it compiles: one ``--threads`` per run).

The process keeps freed memory (``keep_freed_memory``, as ``optimize`` does).
"""

from __future__ import annotations

import argparse
import copy
import os
import statistics
import sys
import time

_here = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.curdir) != _here]

import torch  # noqa: E402
import torch.nn.functional as F  # noqa: E402

from neurofeat.models import load_model, maxvit, optimize  # noqa: E402
from neurofeat.models.inference import keep_freed_memory  # noqa: E402

EXPLICIT = maxvit._attention


def _sdpa(q, k, v, scale):
    return F.scaled_dot_product_attention(q, k, v, scale=scale)


def _interleaved(ways: dict, rounds: int) -> dict[str, float]:
    times: dict[str, list[float]] = {k: [] for k in ways}
    names = list(ways)
    for r in range(rounds):
        for name in names[r % len(names) :] + names[: r % len(names)]:
            t = time.perf_counter()
            ways[name]()
            times[name].append(time.perf_counter() - t)
    return {k: statistics.median(v) * 1e3 for k, v in times.items()}


def _sdpa_copy(model: torch.nn.Module) -> torch.nn.Module:
    twin = copy.deepcopy(model)
    for module in twin.modules():
        if isinstance(module, maxvit.PartitionSelfAttention):
            module.kernel = "sdpa"
    return twin


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--rounds", type=int, default=11)
    parser.add_argument("--compiled", action="store_true")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    keep_freed_memory()
    print(f"{args.threads} thread(s), median of {args.rounds} interleaved rounds")
    print("| what | sdpa ms | explicit ms | sdpa / explicit | max diff |\n|---|---|---|---|---|")
    for groups, heads in [(384, 4), (96, 8), (24, 16)]:
        qkv = torch.rand(groups, 25, heads, 3 * 8).transpose(1, 2)
        q, k, v = qkv.chunk(3, dim=-1)
        diff = (_sdpa(q, k, v, 8**-0.5) - EXPLICIT(q, k, v, 8**-0.5)).abs().max().item()
        ms = _interleaved(
            {"sdpa": lambda q=q, k=k, v=v: _sdpa(q, k, v, 8**-0.5),
             "explicit": lambda q=q, k=k, v=v: EXPLICIT(q, k, v, 8**-0.5)},
            args.rounds * 3,
        )  # fmt: skip
        print(f"| op [{groups}, {heads}, 25, 8] | {ms['sdpa']:.2f} | {ms['explicit']:.2f} | "
              f"{ms['sdpa'] / ms['explicit']:.2f} | {diff:.1e} |")  # fmt: skip
    from neurofeat.input.sample import load_sample

    rec = load_sample()
    for h, w in [(160, 240), (480, 640)]:
        x = torch.from_numpy(rec.surface(rec.t_range_us[1], (h, w)))[None]
        for name in ("superevent", "ann"):
            model = load_model(name, recording=rec, resolution=(h, w)).model.eval()
            twin = _sdpa_copy(model)
            runs = {"eager": (twin, model)}
            if args.compiled:
                runs["compiled"] = (optimize(twin), optimize(model))
            for label, (sdpa, explicit) in runs.items():
                with torch.no_grad():
                    a, b = sdpa(x).to_dict(), explicit(x).to_dict()  # compile / warm up
                    diff = max((a[key] - b[key]).abs().max().item() for key in a)
                    ms = _interleaved(
                        {
                            "sdpa": lambda n=sdpa, x=x: n(x),
                            "explicit": lambda n=explicit, x=x: n(x),
                        },
                        args.rounds,
                    )
                print(f"| {label} {name} {h}x{w} | {ms['sdpa']:.1f} | {ms['explicit']:.1f} | "
                      f"{ms['sdpa'] / ms['explicit']:.3f} | {diff:.1e} |", flush=True)  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
