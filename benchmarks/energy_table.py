"""Energy of superevent, ann and snn at 160x240 and 480x640, next to the paper's figures.

Each model runs on an MCTS surface of the shipped sample recording (the input of
``neurofeat energy``), the SNN calibrated on four surfaces of it; weights as in ``neurofeat
energy``: the shipped trained ANN for ann and snn, seeded random for superevent (none ship).
Printed per model and size: MACs of the linear operators (conv, linear, attention matmuls),
synaptic operations, all accumulations, the paper's recipe (``include="linear"``: E_MAC·MACs +
E_AC·(synops + other accumulations of linear ops)) and every category, under both spike
conventions, with the counts behind each figure.

Usage::

    python benchmarks/energy_table.py [--sizes 160x240 480x640] [--preset fp32-45nm]
"""

from __future__ import annotations

import argparse
import os
import sys

# Run as a script, this folder is sys.path[0]; benchmarks/neurons.py would shadow the package.
_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.curdir) != _HERE]

import torch  # noqa: E402

import energy  # noqa: E402
from neurofeat.input.recording import parse_resolution  # noqa: E402
from neurofeat.input.sample import load_sample  # noqa: E402
from neurofeat.workflows import load_model  # noqa: E402

PAPER_MJ = {"superevent": 7.50, "ann": 12.02, "snn": 2.52}  # Table "at 480x640" in the paper


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", nargs="+", default=["160x240", "480x640"])
    parser.add_argument("--preset", default="fp32-45nm")
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    rec = load_sample()
    header = (
        f"{'model':<11}{'size':>9}{'GMAC':>9}{'Gsynop':>9}{'G acc':>8}{'linear mJ':>11}"
        f"{'all mJ':>9}{'all mJ count':>14}{'paper mJ':>10}"
    )
    print(
        f"torch {torch.__version__}, {args.preset}, input: {rec.source}, weights: shipped "
        "(ann, snn), seeded random (superevent)"
    )
    print(header)
    for size in args.sizes:
        res = parse_resolution(size)
        x = torch.from_numpy(rec.surface(rec.reference_times(1)[0], res))[None]
        for name in ("superevent", "ann", "snn"):
            prepared = load_model(name, recording=rec, resolution=res)
            bit = energy.profile(prepared.model, x, convention="bitplane", costs=args.preset)
            cnt = energy.profile(prepared.model, x, convention="count", costs=args.preset)
            linear = bit.recost(include="linear")
            t = bit.totals
            lin = bit.layers[bit.layers["category"] == "linear"]
            print(
                f"{name:<11}{size:>9}{lin['macs'].sum() / 1e9:>9.3f}{t['synops'] / 1e9:>9.3f}"
                f"{t['acs'] / 1e9:>8.3f}{linear.energy_mj:>11.3f}{bit.energy_mj:>9.3f}"
                f"{cnt.energy_mj:>14.3f}{PAPER_MJ[name]:>10.2f}"
            )
            by_cat = {k: v * 1e-9 for k, v in t["energy_pj_by_category"].items()}
            print(
                "    mJ by category (bitplane): "
                + ", ".join(f"{k} {v:.3f}" for k, v in by_cat.items())
            )


if __name__ == "__main__":
    main()
