"""Would offset-coded spikes make the spike-driven SNN's work follow the events? (issue 14)

Usage::

    python benchmarks/spike_offsets.py [--realdata ../shared/realdata] [--levels 16]

A neuron could emit ``n - k_c`` instead of its count ``n`` (``k_c`` an integer per channel) and
its consumer add the constant ``W (k_c step)`` back: the network's function is unchanged, only
the spikes differ. This script measures what that would save before anyone builds it. For the
``--spiking all`` SNN at D = ``--levels`` (shipped weights, calibrated on four surfaces of each
recording as ``neurofeat energy`` does), it sums over every neuron output the bit-plane weight
``popcount(|n|)`` (what a k-level spike costs per fan-out under the ``bitplane`` convention;
not weighted by fan-out) for three codings:

* ``plain``: the counts as they are;
* ``median``: ``k_c`` the per-channel median count over the calibration surfaces;
* ``rest``: ``k_c`` the per-channel median count on an empty MCTS (no events): the response a
  region without events would give if features were local.

On the sample at 160x240, and with ``--realdata`` on the sparsest and densest Prophesee
recordings there (240x320 centre crop, the MCTS at the last event), whose ratio says whether
the work falls with the events (issue 14's target: sparsest / densest <= 0.5).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

_here = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.curdir) != _here]

import torch  # noqa: E402

import neurons  # noqa: E402
from neurofeat.models import load_model  # noqa: E402

GROUPS = ("backbone.stages.0", "backbone.stages.1", "backbone.stages.2", "fpn", "detector",
          "descriptor", "semantic", "")  # fmt: skip
SPARSE, DENSE = "prophesee_gen3_evt2_b.raw", "prophesee_gen3_evt2_disk.raw"


def _popcount(counts: torch.Tensor) -> torch.Tensor:
    c = counts.abs().to(torch.int64)
    total = torch.zeros_like(c)
    while bool(c.any()):
        total += c & 1
        c >>= 1
    return total


def _channels_last(counts: torch.Tensor) -> torch.Tensor:
    """Counts with the channel dimension last (dim 1 of a map, the last of tokens)."""
    return counts.movedim(1, -1) if counts.ndim == 4 else counts


def _medians(model, nodes, inputs) -> dict[str, torch.Tensor]:
    rows: dict[str, list[torch.Tensor]] = {n: [] for n in nodes}
    with torch.no_grad():
        for x in inputs:
            model(x)
            for n, node in nodes.items():
                c = _channels_last(node.last_counts.float())
                rows[n].append(c.reshape(-1, c.shape[-1]))
    return {n: torch.cat(v).median(dim=0).values for n, v in rows.items()}


def measure(rec, resolution, levels) -> dict[str, dict[str, float]]:
    """{coding: {neuron: sum of popcounts}} on the MCTS of ``rec`` at its last event."""
    loaded = load_model("snn", recording=rec, resolution=resolution, D=levels, sites="all")
    model = loaded.model
    nodes = {n: m for n, m in model.named_modules() if isinstance(m, neurons.MultiLevelNode)}
    cal = [s[None] for s in rec.calibration_surfaces(4, resolution)]
    offsets = {
        "median": _medians(model, nodes, cal),
        "rest": _medians(model, nodes, [torch.zeros(1, 10, *resolution)]),
    }
    x = torch.from_numpy(rec.surface(rec.t_range_us[1], resolution))[None]
    with torch.no_grad():
        model(x)
    out: dict[str, dict[str, float]] = {"plain": {}, "median": {}, "rest": {}}
    for n, node in nodes.items():
        c = _channels_last(node.last_counts.float())
        out["plain"][n] = float(_popcount(c).sum())
        for coding, k in offsets.items():
            out[coding][n] = float(_popcount(c - k[n]).sum())
    return out


def _group(values: dict[str, float], prefix: str) -> float:
    return sum(v for n, v in values.items() if n.startswith(prefix))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--realdata", type=Path)
    parser.add_argument("--levels", type=int, default=16)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    from neurofeat.input.recording import load_recording
    from neurofeat.input.sample import load_sample

    sample = measure(load_sample(), (160, 240), args.levels)
    print(f"sample 160x240, all D={args.levels}: bit-plane spikes, offset coding / plain")
    print("| group | plain (M) | median / plain | rest / plain |\n|---|---|---|---|")
    for g in GROUPS:
        p = _group(sample["plain"], g)
        m, r = _group(sample["median"], g) / p, _group(sample["rest"], g) / p
        print(f"| {g or 'all'} | {p / 1e6:.3f} | {m:.3f} | {r:.3f} |")
    if args.realdata is None:
        return 0
    real = {f: measure(load_recording(args.realdata / f), (240, 320), args.levels)
            for f in (SPARSE, DENSE)}  # fmt: skip
    print(f"\nreal 240x320: sparsest ({SPARSE}) / densest ({DENSE}) bit-plane spikes")
    print("| group | plain | median | rest |\n|---|---|---|---|")
    for g in GROUPS:
        ratios = [_group(real[SPARSE][c], g) / _group(real[DENSE][c], g)
                  for c in ("plain", "median", "rest")]  # fmt: skip
        print(f"| {g or 'all'} | " + " | ".join(f"{r:.3f}" for r in ratios) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
