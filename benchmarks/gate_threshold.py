"""How the activity gate's cell threshold decides whether cost follows the events.

For each threshold (``neurofeat.models.gating.MIN_FRACTION``: a cell is active where more than
this share of its pixels saw an event in the last 100 ms), the gated paper D=32 SNN (the shipped
weights, calibrated on 2 surfaces of each file) is profiled on the MCTS at the last event of
each shared recording at 240x320; printed: synops per pixel and the sparsest / densest ratio
(by active-pixel fraction).

    python benchmarks/gate_threshold.py --realdata ../shared/realdata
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
import neurofeat.models.gating as gating  # noqa: E402
from neurofeat.input import load_recording  # noqa: E402
from neurofeat.input.timeline import active_fraction  # noqa: E402
from neurofeat.models import load_model  # noqa: E402

FILES = ("prophesee_gen3_evt2_b.raw", "prophesee_gen3_evt2_disk.raw", "davis346.aedat4",
         "dvs320x240.es", "prophesee_gen41_evt3_street.raw")  # fmt: skip
RES = (240, 320)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--realdata", type=Path, required=True)
    parser.add_argument("--thresholds", type=float, nargs="+", default=[0.0, 0.05, 0.1, 0.2])
    args = parser.parse_args()
    torch.set_num_threads(1)
    for frac in args.thresholds:
        gating.MIN_FRACTION = frac
        rows = []
        for name in FILES:
            rec = load_recording(args.realdata / name)
            s = rec.surface(rec.t_range_us[1], RES)
            snn = load_model("snn", recording=rec, resolution=RES, gated=True,
                             calibration_samples=2).model  # fmt: skip
            synops = energy.profile(snn, torch.from_numpy(s)[None]).totals["synops"]
            rows.append((name, active_fraction(s), synops / (RES[0] * RES[1])))
        sparse, dense = min(rows, key=lambda r: r[1]), max(rows, key=lambda r: r[1])
        cells = ", ".join(f"{n.split('.')[0]} {100 * a:.1f} % {p:,.0f}" for n, a, p in rows)
        print(f"threshold {frac:g}: {cells}; sparsest / densest {sparse[2] / dense[2]:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
