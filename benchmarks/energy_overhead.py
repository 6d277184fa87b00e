"""Overhead of energy.profile versus a plain forward pass, next to SpikingJelly's op_counter.

For each model and input size, one round times, in rotating order, a plain ``torch.no_grad()``
forward, the same forward under a bare ``TorchDispatchMode`` that only calls each operator (the
floor of any dispatch-mode counter), ``energy.profile`` and SpikingJelly 2.x
``op_counter.estimate_simple_energy`` on the same model and input; the ratios reported are
medians over rounds of (time / plain time of the same round), so that the noise of a shared
machine hits both sides alike.

The model is ``neurofeat.models.build_model(name)`` (SuperEvent: MaxViT backbone + PAFPN +
heads, 1.54 M parameters; ``snn`` is E-S2Feat with spiking neurons, calibrated on the input).

Usage::

    python benchmarks/energy_overhead.py [--sizes 160x240 480x640] [--models superevent snn]
        [--rounds 5] [--threads 2] [--device cpu]

Target (issues 3 and 11): energy.profile <= 1.25x the plain forward, and at least 2x faster
than SpikingJelly's estimate_simple_energy. On a shared machine run with
``--threads 1`` as well: with 2 OpenMP threads on 2 busy cores a plain forward sometimes spins
for seconds (OpenMP busy-waits for a descheduled thread), which no median of 3 rounds hides.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from collections.abc import Callable

# Run as a script, this folder is sys.path[0]; benchmarks/neurons.py would then shadow the
# neurons package that neurofeat.models imports.
_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.curdir) != _HERE]

import torch  # noqa: E402
from spikingjelly.activation_based.op_counter import estimate_simple_energy  # noqa: E402
from torch.utils._python_dispatch import TorchDispatchMode  # noqa: E402

import energy  # noqa: E402


def _build(name: str, x: torch.Tensor) -> torch.nn.Module:
    from neurofeat.models import build_model

    if name == "snn":
        return build_model("snn", calibration_batches=[x])
    return build_model(name)


class _Bare(TorchDispatchMode):
    """Calls every operator and does nothing else."""

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        return func(*args, **(kwargs or {}))


def _timed(fn: Callable[[], object], device: torch.device) -> float:
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    start = time.perf_counter()
    fn()
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    return time.perf_counter() - start


def measure(name: str, size: tuple[int, int], rounds: int, device: torch.device) -> dict:
    h, w = size
    torch.manual_seed(0)
    x = torch.rand(1, 10, h, w)
    model = _build(name, x).to(device).eval()
    x = x.to(device)

    def plain() -> None:
        with torch.no_grad():
            model(x)

    def bare() -> None:
        with torch.no_grad(), _Bare():
            model(x)

    def ours() -> None:
        energy.profile(model, x)

    def sj() -> None:
        estimate_simple_energy(model, x)

    runs = {"plain": plain, "bare mode": bare, "energy.profile": ours, "spikingjelly": sj}
    for fn in runs.values():  # warm-up: allocator, lazy inits, caches
        fn()
    times: dict[str, list[float]] = {k: [] for k in runs}
    order = list(runs)
    for r in range(rounds):
        for k in order[r % len(order) :] + order[: r % len(order)]:
            times[k].append(_timed(runs[k], device))
    ratio = {
        k: statistics.median(t / p for t, p in zip(times[k], times["plain"], strict=True))
        for k in runs
    }
    report = energy.profile(model, x)
    lin = report.layers[report.layers["category"] == "linear"]
    return {
        "model": name,
        "size": f"{h}x{w}",
        "plain_s": statistics.median(times["plain"]),
        "ours_s": statistics.median(times["energy.profile"]),
        "sj_s": statistics.median(times["spikingjelly"]),
        "ours_ratio": ratio["energy.profile"],
        "bare_ratio": ratio["bare mode"],
        "sj_ratio": ratio["spikingjelly"],
        "linear_gmac": lin["macs"].sum() / 1e9,
        "linear_gsynops": lin["synops"].sum() / 1e9,
        "energy_mj": report.energy_mj,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", nargs="+", default=["160x240", "480x640"])
    parser.add_argument("--models", nargs="+", default=["superevent", "snn"])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    sizes = []
    for s in args.sizes:
        try:
            h, w = (int(v) for v in s.lower().split("x"))
        except ValueError:
            parser.error(f"--sizes: {s!r} is not HxW")
        sizes.append((h, w))
    print(
        f"torch {torch.__version__}, device {device}, threads {torch.get_num_threads()}, "
        f"rounds {args.rounds}, load average {os.getloadavg()[0]:.2f} (ratios are medians of "
        "side-by-side rounds; rerun if the load is high)"
    )
    header = (
        f"{'model':<11}{'size':>9}{'plain s':>9}{'ours s':>9}{'sj s':>9}{'bare/plain':>12}"
        f"{'ours/plain':>12}{'sj/plain':>10}{'GMAC':>8}{'Gsynop':>8}{'mJ':>8}"
    )
    print(header)
    for name in args.models:
        for size in sizes:
            try:
                m = measure(name, size, args.rounds, device)
            except (ImportError, FileNotFoundError, RuntimeError, ValueError) as e:
                print(f"{name:<11}{size[0]}x{size[1]:<5} not measured: {type(e).__name__}: {e}")
                continue
            print(
                f"{m['model']:<11}{m['size']:>9}{m['plain_s']:>9.3f}{m['ours_s']:>9.3f}"
                f"{m['sj_s']:>9.3f}{m['bare_ratio']:>12.3f}{m['ours_ratio']:>12.3f}"
                f"{m['sj_ratio']:>10.3f}"
                f"{m['linear_gmac']:>8.3f}{m['linear_gsynops']:>8.3f}{m['energy_mj']:>8.3f}",
                flush=True,
            )
    print(f"load average at the end {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
