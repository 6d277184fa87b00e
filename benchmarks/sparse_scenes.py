"""How many pixels fire in the simulator's dense and sparse scenes (issue 29).

For simulator seeds 900.. (1 s each, 240x180), the share of pixels with an event in the 100 ms
before 0.4, 0.7 and 1.0 s, as percentiles over seeds and times, for ``sparse=False`` and
``sparse=True`` (:func:`neurofeat.data.scene.make_scene`).

Usage::

    python benchmarks/sparse_scenes.py [--seeds 6]
"""

from __future__ import annotations

import argparse
import os
import sys

_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.curdir) != _HERE]

import numpy as np  # noqa: E402

from neurofeat.data.simulator import SimulatorConfig, simulate  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=6)
    args = parser.parse_args()
    print("scene   active pixels [%] min / 25 / 50 / 75 / max")
    for sparse in (False, True):
        shares = []
        for seed in range(900, 900 + args.seeds):
            config = SimulatorConfig(duration_s=1.0, seed=seed, sparse=sparse, with_depth=False)
            seq = simulate(config)
            ev = seq.events
            t = ev.t - ev.t[0]
            for t_end in (0.4e6, 0.7e6, 1.0e6):
                last = (t > t_end - 1e5) & (t <= t_end)
                active = np.zeros((config.height, config.width), bool)
                active[ev.y[last], ev.x[last]] = True
                shares.append(100 * active.mean())
        q = np.percentile(shares, [0, 25, 50, 75, 100])
        print(f"{'sparse' if sparse else 'dense':<8}" + " / ".join(f"{v:.1f}" for v in q))


if __name__ == "__main__":
    main()
