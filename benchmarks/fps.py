"""Forward time of superevent, ann and snn, measured side by side in one run.

Usage::

    python benchmarks/fps.py                       # 160x240 and 480x640, 2 threads
    python benchmarks/fps.py --resolutions 160x240 --repeats 20 --threads 2
    python benchmarks/fps.py --weights trained     # the shipped ANN and its SNN

Every model runs in eval mode under ``torch.no_grad`` on the same sparse MCTS-like input (10 % of
the values non-zero, uniform in [0, 1]). Timings are interleaved (one forward of each model per
round, in rotating order) so that machine noise hits all models alike; the median over rounds is
reported, with the minimum (the least disturbed run). The SNN is E-S2Feat converted with the
module-specific strategy and calibrated on four such inputs at the first resolution. With
``--weights trained`` the ANN and SNN are those of ``neurofeat energy`` (the shipped trained ANN;
the SNN calibrated on the shipped sample recording), SuperEvent keeps random weights, and the
input is the MCTS that ``neurofeat energy`` profiles (the sample at its last event). The last
lines print the ratios SNN/ANN (target <= 1.10) and ANN/SuperEvent per resolution.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time

# Running ``python benchmarks/fps.py`` puts benchmarks/ first on sys.path, where a sibling script
# named like a package (benchmarks/neurons.py) would shadow that package: drop the directory.
_here = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.curdir) != _here]

import torch  # noqa: E402

from neurofeat.models import build_model  # noqa: E402


def mcts_like(h: int, w: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    hit = torch.rand(1, 10, h, w, generator=g) < 0.1
    return torch.rand(1, 10, h, w, generator=g) * hit


def parse_resolution(text: str) -> tuple[int, int]:
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        msg = f"resolution must look like 160x240, got {text!r}"
        raise argparse.ArgumentTypeError(msg) from None
    if h <= 0 or w <= 0 or h % 40 or w % 40:
        raise argparse.ArgumentTypeError(f"resolution {text} must be positive multiples of 40")
    return h, w


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--resolutions", nargs="+", type=parse_resolution, default=[(160, 240), (480, 640)]
    )
    parser.add_argument("--repeats", type=int, default=10, help="timed rounds per resolution")
    parser.add_argument("--warmup", type=int, default=2, help="untimed rounds per resolution")
    parser.add_argument("--threads", type=int, default=2, help="torch.set_num_threads")
    parser.add_argument(
        "--weights",
        choices=["random", "trained"],
        default="random",
        help="seeded random weights, or the shipped trained ANN and its calibrated SNN",
    )
    args = parser.parse_args(argv)
    if args.repeats < 1 or args.warmup < 0 or args.threads < 1:
        parser.error("--repeats and --threads must be >= 1, --warmup >= 0")
    torch.set_num_threads(args.threads)

    h0, w0 = args.resolutions[0]
    models = {"superevent": build_model("superevent"), "ann": build_model("ann")}
    if args.weights == "trained":
        from neurofeat.input.sample import load_sample
        from neurofeat.workflows import prepare_model

        sample = load_sample()
        for name in ("ann", "snn"):
            models[name] = prepare_model(name, recording=sample, resolution=(h0, w0)).model
        t_last = sample.reference_times(1)[0]
    else:
        calib = [mcts_like(h0, w0, seed=100 + i) for i in range(4)]
        models["snn"] = build_model("snn", calibration_batches=calib)

    print(
        f"torch {torch.__version__}, {args.threads} threads, {platform.processor() or 'cpu'}, "
        f"{args.repeats} rounds (median), batch 1, {args.weights} weights"
    )
    print(f"{'model':<11} {'resolution':>10} {'median ms':>10} {'min ms':>8} {'FPS':>8}")
    medians: dict[tuple[str, tuple[int, int]], float] = {}
    minima: dict[tuple[str, tuple[int, int]], float] = {}
    names = list(models)
    with torch.no_grad():
        for h, w in args.resolutions:
            if args.weights == "trained":
                x = torch.from_numpy(sample.surface(t_last, (h, w)))[None]
            else:
                x = mcts_like(h, w, seed=0)
            times: dict[str, list[float]] = {n: [] for n in names}
            for r in range(args.warmup + args.repeats):
                order = names[r % len(names) :] + names[: r % len(names)]
                for name in order:
                    t0 = time.perf_counter()
                    models[name](x)
                    dt = time.perf_counter() - t0
                    if r >= args.warmup:
                        times[name].append(dt)
            for name in names:
                med, low = statistics.median(times[name]), min(times[name])
                medians[(name, (h, w))], minima[(name, (h, w))] = med, low
                res = f"{h}x{w}"
                print(f"{name:<11} {res:>10} {1e3 * med:>10.1f} {1e3 * low:>8.1f} {1 / med:>8.2f}")
    for h, w in args.resolutions:
        res = (h, w)
        for label, table in (("median", medians), ("min", minima)):
            ann = table[("ann", res)]
            line = f"{h}x{w} ({label}): ann/superevent = {ann / table[('superevent', res)]:.3f}"
            if ("snn", res) in table:
                line += f", snn/ann = {table[('snn', res)] / ann:.3f} (target <= 1.10)"
            print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
