"""Energy per inference along each shared real recording, ANN and SNN: the mean, its 95 %
interval and the correlation of energy with the active-pixel fraction.

Each file is profiled by ``neurofeat energy --windows N`` (in process) at a 240x320 centre crop,
N surfaces evenly spaced from 100 ms after its first event (halfway through a shorter one) to
its last, the SNN calibrated once per file on 4 surfaces before its last event.

    python benchmarks/energy_real.py --realdata ../shared/realdata --windows 8
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import sys
import tempfile
from pathlib import Path

# Run as a script, this folder is sys.path[0]; benchmarks/neurons.py would shadow the package.
_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.curdir) != _HERE]

import torch  # noqa: E402

from neurofeat.app.cli import main as cli  # noqa: E402

FILES = ("prophesee_gen3_evt2_disk.raw", "prophesee_gen3_evt2_b.raw",
         "prophesee_gen41_evt3_street.raw", "davis346.aedat4", "dvs320x240.es")  # fmt: skip


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--realdata", type=Path, required=True)
    parser.add_argument("--windows", type=int, default=8, help="surfaces per file (8)")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--json", type=Path, help="also write the rows here")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    rows = []
    print(f"{'file':<34}{'model':>6}{'mJ mean':>9}{'95 % interval':>20}{'active %':>10}"
          f"{'r(E, act)':>10}{'synops/px':>11}")  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        for name in FILES:
            path = args.realdata / name
            for model in ("ann", "snn"):
                out = Path(tmp) / f"{name}.{model}.json"
                argv = ["energy", "--events", str(path), "--model", model, "--resolution",
                        "240x320", "--windows", str(args.windows), "--format", "json", "--out",
                        str(out), "--no-progress"]  # fmt: skip
                with contextlib.redirect_stderr(io.StringIO()):
                    code = cli(argv)
                if code != 0:
                    print(f"{name}: neurofeat energy exited {code}")
                    return code
                doc = json.loads(out.read_text())
                t = {r["total"]: r for r in doc["totals"]}
                active = sum(r["active_fraction"] for r in doc["rows"]) / len(doc["rows"])
                row = {
                    "file": name, "model": model, "windows": doc["count"],
                    "mj": t["energy_mj"]["mean"], "mj_lo": t["energy_mj"]["ci_lo"],
                    "mj_hi": t["energy_mj"]["ci_hi"], "active": active,
                    "r": doc["correlation_energy_active"],
                    "synops_per_px": t["synops"]["mean"] / (240 * 320),
                }  # fmt: skip
                rows.append(row)
                r = "n/a" if row["r"] is None else f"{row['r']:.3f}"
                print(f"{name:<34}{model:>6}{row['mj']:>9.3f}   [{row['mj_lo']:.3f}, "
                      f"{row['mj_hi']:.3f}]{100 * active:>10.1f}{r:>10}"
                      f"{row['synops_per_px']:>11.0f}")  # fmt: skip
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
