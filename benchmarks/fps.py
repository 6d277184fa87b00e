"""Forward time of superevent, ann and snn: eager, compiled and onnxruntime, side by side.

Usage::

    python benchmarks/fps.py                        # 160x240 and 480x640, 1 thread, all three
    python benchmarks/fps.py --threads 2 --repeats 5 --backends eager compiled onnx
    python benchmarks/fps.py --weights random       # seeded random weights, synthetic input

Every model runs in eval mode under ``torch.no_grad`` on one input per resolution. With the
default ``--weights trained`` the ANN and SNN are those of ``neurofeat energy`` (the shipped
trained ANN; the SNN calibrated on the shipped sample recording at the first resolution),
SuperEvent has seeded random weights (none ship), and the input is the MCTS of the sample at its
last event; ``--weights random`` takes seeded random weights and a sparse MCTS-like input (10 %
of the values non-zero). Backends:

* ``eager``: the model as built.
* ``compiled``: :func:`neurofeat.models.optimize` (``torch.compile``, inductor, ``exact=True``:
  the eager model's spike counts, its values within 2e-7). ``compiled_fast``: ``optimize(...,
  exact=False)``, inductor's own norms and layouts. Their first call
  (the compile, or the load from inductor's on-disk cache in a second run) is the ``warm-up``
  column. Inductor bakes the thread count into its loops, so one run times one ``--threads``.
* ``onnx``: :func:`neurofeat.models.export.export_onnx`, run by onnxruntime with as many
  intra-op threads (the export time is the ``warm-up`` column).

The run has two phases. First ``eager_default``: the eager models as a fresh process runs them
today. Then the process keeps freed memory (:func:`neurofeat.models.keep_freed_memory`,
which ``optimize`` calls: large activations are no longer page-faulted in at every forward) and
``eager``, ``compiled`` and ``onnx`` run side by side. Rounds are interleaved within a phase
(one forward of every model and backend per round, in rotating order) so that machine noise
hits all alike; the median over rounds is reported. Before timing, every
compiled and onnxruntime output is compared with eager (largest difference; for the SNN,
compiled, also the number of neuron spike counts that differ). The compute limit is the model's
FLOPs (``2 x MACs`` of its convolutions, matmuls and attention, by ``FlopCounterMode``) divided
by the sgemm rate measured in the same run (1024^3 ``torch.mm``, median of 9). The last lines
print the ratios the targets of issue 15 name.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import platform
import statistics
import sys
import tempfile
import time

# Running ``python benchmarks/fps.py`` puts benchmarks/ first on sys.path, where a sibling script
# named like a package (benchmarks/neurons.py) would shadow that package: drop the directory.
_here = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.curdir) != _here]

import torch  # noqa: E402
from torch.utils.flop_counter import FlopCounterMode  # noqa: E402

import neurons  # noqa: E402
from neurofeat.models import build_model, optimize  # noqa: E402
from neurofeat.models.inference import keep_freed_memory  # noqa: E402

BACKENDS = ("eager", "compiled", "compiled_fast", "onnx")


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


def sgemm_gflops(n: int = 1024, rounds: int = 9) -> float:
    """The ``torch.mm`` rate at the current thread count, GFLOP/s (median of ``rounds``)."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    torch.mm(a, b)
    times = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        torch.mm(a, b)
        times.append(time.perf_counter() - t0)
    return 2 * n**3 / statistics.median(times) / 1e9


def model_flops(model: torch.nn.Module, x: torch.Tensor) -> int:
    counter = FlopCounterMode(display=False)
    with counter, torch.no_grad():
        model(x)
    return int(counter.get_total_flops())


def outputs(out: object) -> dict[str, torch.Tensor]:
    return out.to_dict() if hasattr(out, "to_dict") else dict(out)


def spike_counts(model: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {
        n: m.last_counts.clone()
        for n, m in model.named_modules()
        if isinstance(m, neurons.MultiLevelNode) and m.last_counts is not None
    }


def time_rounds(runners: dict, warmup: int, repeats: int) -> dict:
    """Median ms of each runner over ``repeats`` interleaved rounds (rotating order), after
    ``warmup`` untimed rounds."""
    keys = list(runners)
    times: dict = {k: [] for k in keys}
    for r in range(warmup + repeats):
        order = keys[r % len(keys) :] + keys[: r % len(keys)]
        for key in order:
            t0 = time.perf_counter()
            runners[key]()
            dt = time.perf_counter() - t0
            if r >= warmup:
                times[key].append(dt)
    return {k: 1e3 * statistics.median(v) for k, v in times.items()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--resolutions", nargs="+", type=parse_resolution, default=[(160, 240), (480, 640)]
    )
    parser.add_argument("--repeats", type=int, default=5, help="timed rounds per resolution")
    parser.add_argument("--warmup", type=int, default=1, help="untimed rounds after warm-up")
    parser.add_argument("--threads", type=int, default=1, help="torch.set_num_threads")
    parser.add_argument("--models", nargs="+", choices=("superevent", "ann", "snn"),
                        default=["superevent", "ann", "snn"])  # fmt: skip
    parser.add_argument("--backends", nargs="+", choices=BACKENDS, default=list(BACKENDS))
    parser.add_argument("--weights", choices=["random", "trained"], default="trained")
    parser.add_argument("--json", metavar="FILE", help="also write the results here")
    args = parser.parse_args(argv)
    if args.repeats < 1 or args.warmup < 0 or args.threads < 1:
        parser.error("--repeats and --threads must be >= 1, --warmup >= 0")
    if "onnx" in args.backends:
        from neurofeat.models.export import export_onnx, onnx_session, run_onnx
    torch.set_num_threads(args.threads)

    h0, w0 = args.resolutions[0]
    models: dict[str, torch.nn.Module] = {}
    sample = None
    if args.weights == "trained":
        from neurofeat.input.sample import load_sample
        from neurofeat.workflows import load_model

        sample = load_sample()
        t_last = sample.reference_times(1)[0]
        for name in args.models:
            models[name] = load_model(name, recording=sample, resolution=(h0, w0)).model
    else:
        calib = [mcts_like(h0, w0, seed=100 + i) for i in range(4)]
        for name in args.models:
            models[name] = build_model(name, calibration_batches=calib if name == "snn" else None)

    rate = sgemm_gflops()
    print(
        f"torch {torch.__version__}, {args.threads} thread(s), {platform.processor() or 'cpu'}, "
        f"sgemm {rate:.1f} GFLOP/s, {args.repeats} rounds (median), batch 1, {args.weights} "
        f"weights, load average {os.getloadavg()[0]:.2f}",
        flush=True,
    )
    inputs = {}
    for h, w in args.resolutions:
        inputs[(h, w)] = (
            torch.from_numpy(sample.surface(t_last, (h, w)))[None]
            if sample is not None
            else mcts_like(h, w, seed=0)
        )
    rows: dict[tuple[str, tuple[int, int]], dict] = {}
    with torch.no_grad():
        # Phase 1: today's eager forward, with the allocator as a process starts.
        for (h, w), x in inputs.items():
            runners = {
                (name, "eager_default"): (lambda m=m, x=x: m(x)) for name, m in models.items()
            }
            for (name, key), ms in time_rounds(runners, args.warmup, args.repeats).items():
                rows[(name, (h, w))] = {"model": name, "resolution": f"{h}x{w}",
                                        "threads": args.threads, f"{key}_ms": ms}  # fmt: skip
        # Phase 2: the process keeps freed memory (as optimize() does), then eager, compiled and
        # onnxruntime side by side.
        keep_freed_memory()
        tmp = tempfile.TemporaryDirectory()
        for (h, w), x in inputs.items():
            runners = {}
            for name, model in models.items():
                row = rows[(name, (h, w))]
                flops = model_flops(model, x)
                want = outputs(model(x))
                want_counts = spike_counts(model)
                row.update(gflop=flops / 1e9, limit_ms=1e3 * flops / (rate * 1e9))
                runners[(name, "eager")] = lambda m=model, x=x: m(x)
                for backend, exact in (("compiled", True), ("compiled_fast", False)):
                    if backend not in args.backends:
                        continue
                    # its own copy, so that its neurons hold its own counts
                    target = model if exact else copy.deepcopy(model)
                    compiled = optimize(target, exact=exact)
                    t0 = time.perf_counter()
                    got = outputs(compiled(x))
                    row[f"{backend}_warmup_s"] = time.perf_counter() - t0
                    row[f"{backend}_max_diff"] = max(
                        (want[k] - got[k]).abs().max().item() for k in want
                    )
                    counts = spike_counts(target)
                    if want_counts:
                        row[f"{backend}_counts_differ"] = sum(
                            int((want_counts[n] != counts[n]).sum()) for n in want_counts
                        )
                        row["counts"] = sum(c.numel() for c in want_counts.values())
                    runners[(name, backend)] = lambda c=compiled, x=x: c(x)
                if "onnx" in args.backends:
                    path = os.path.join(tmp.name, f"{name}_{h}x{w}.onnx")
                    t0 = time.perf_counter()
                    export_onnx(model, x, path)
                    row["onnx_export_s"] = time.perf_counter() - t0
                    session = onnx_session(path, threads=args.threads)
                    got = run_onnx(session, x)
                    row["onnx_max_diff"] = max((want[k] - got[k]).abs().max().item() for k in want)
                    runners[(name, "onnx")] = lambda s=session, x=x: run_onnx(s, x)
                print(f"# {name} {h}x{w}: ready " + json.dumps(row), flush=True)
            for (name, key), ms in time_rounds(runners, args.warmup, args.repeats).items():
                rows[(name, (h, w))][f"{key}_ms"] = ms
        tmp.cleanup()
    results = list(rows.values())

    backends = ["eager_default"] + [b for b in BACKENDS if b in args.backends]
    head = f"{'model':<11} {'size':>8} {'limit ms':>9}"
    head += "".join(f" {b + ' ms':>17}" for b in backends)
    head += "".join(f" {b + '/limit':>15}" for b in backends[2:])
    head += "".join(f" {'eager_default/' + b:>25}" for b in backends[1:])
    print(head)
    for row in results:
        line = f"{row['model']:<11} {row['resolution']:>8} {row['limit_ms']:>9.1f}"
        line += "".join(f" {row[b + '_ms']:>17.1f}" for b in backends)
        line += "".join(f" {row[b + '_ms'] / row['limit_ms']:>15.2f}" for b in backends[2:])
        line += "".join(f" {row['eager_default_ms'] / row[b + '_ms']:>25.2f}" for b in backends[1:])
        print(line)
    by = {(r["model"], r["resolution"]): r for r in results}
    for h, w in args.resolutions:
        res = f"{h}x{w}"
        if ("snn", res) in by and ("ann", res) in by:
            ratios = ", ".join(
                f"{b} {by[('snn', res)][b + '_ms'] / by[('ann', res)][b + '_ms']:.3f}"
                for b in backends
            )
            print(f"{res}: snn/ann {ratios} (target for the optimised path <= 1.05)")
    for row in results:
        extra = [
            f"{k} {row[k]:.3g}" for k in row if k.endswith(("_warmup_s", "_export_s", "_diff"))
        ]
        for key in row:
            if key.endswith("_counts_differ"):
                backend = key.removesuffix("_counts_differ")
                extra.append(f"{backend} spike counts differing {row[key]} of {row['counts']}")
        print(f"# {row['model']} {row['resolution']}: " + ", ".join(extra))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(
                {"sgemm_gflops": rate, "threads": args.threads, "results": results}, f, indent=1
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
