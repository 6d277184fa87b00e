"""How the activity gate's cell threshold decides whether cost follows the events.

For each threshold (``gate_threshold``, default ``neurofeat.models.gating.MIN_FRACTION``: a cell
is active where more than this share of its pixels saw an event in the last 100 ms), the gated
paper D=32 SNN (the shipped weights, calibrated on 2 surfaces of each file), or with ``--snn`` a
gated SNN checkpoint (its own bounds), is profiled on the MCTS at the last event of each shared
recording at 240x320; printed: synops per pixel, the share of cells the gate leaves open at 1/2
and 1/8 of the resolution, and the sparsest / densest ratio (by active-pixel fraction).

    python benchmarks/gate_threshold.py --realdata ../shared/realdata [--snn CKPT --spiking all]
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

# Run as a script, this folder is sys.path[0]; benchmarks/neurons.py would shadow the package.
_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.curdir) != _HERE]

import torch  # noqa: E402

import energy  # noqa: E402
from neurofeat.input import load_recording  # noqa: E402
from neurofeat.input.timeline import active_fraction  # noqa: E402
from neurofeat.models import load_model  # noqa: E402
from neurofeat.models.gating import ActivityGate, activity_mask  # noqa: E402

FILES = ("prophesee_gen3_evt2_b.raw", "prophesee_gen3_evt2_disk.raw", "davis346.aedat4",
         "dvs320x240.es", "prophesee_gen41_evt3_street.raw")  # fmt: skip
RES = (240, 320)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--realdata", type=Path, required=True)
    parser.add_argument("--thresholds", type=float, nargs="+", default=[0.0, 0.05, 0.1, 0.2])
    parser.add_argument("--snn", type=Path, help="a gated SNN checkpoint instead of the conversion")
    parser.add_argument("--spiking", default="paper", help="the --snn checkpoint's sites")
    args = parser.parse_args()
    torch.set_num_threads(1)
    for frac in args.thresholds:
        rows = []
        for name in FILES:
            rec = load_recording(args.realdata / name)
            s = rec.surface(rec.t_range_us[1], RES)
            if args.snn is None:
                snn = load_model("snn", recording=rec, resolution=RES, gated=True,
                                 gate_threshold=frac, calibration_samples=2).model  # fmt: skip
            else:
                snn = load_model("snn", args.snn, sites=args.spiking, gated=True,
                                 gate_threshold=frac).model  # fmt: skip
            x = torch.from_numpy(s)[None]
            synops = energy.profile(snn, x).totals["synops"]
            gate = ActivityGate(activity_mask(x), frac)
            open_at = [float(gate.at(RES[0] // k, RES[1] // k).mean()) for k in (2, 8)]
            rows.append((name, active_fraction(s), synops / (RES[0] * RES[1]), open_at))
        sparse, dense = min(rows, key=lambda r: r[1]), max(rows, key=lambda r: r[1])
        cells = ", ".join(
            f"{n.split('.')[0]} {100 * a:.1f} % {p:,.0f} "
            f"(open {100 * o[0]:.0f} / {100 * o[1]:.0f} %)"
            for n, a, p, o in rows
        )
        print(f"threshold {frac:g}: {cells}; sparsest / densest {sparse[2] / dense[2]:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
