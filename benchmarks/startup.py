"""Start-up of the command line, and where a cold ``neurofeat energy --model snn`` spends its time.

Every figure is a fresh Python process (what a user pays per command), the median of
``--repeats`` runs, taken round-robin so that the machine's load swings hit every row alike.
Ratios are to a bare ``python -c pass`` and to ``python -c "import torch"`` measured in the same
rounds.

The split of ``energy --model snn --resolution 160x240`` runs the command's steps one by one in
one process: imports (torch, ``energy``, the networks), the shipped ANN converted and calibrated
on 4 MCTS surfaces of the sample, the first forward (the signed neurons' lookup tables are built
there), the profile, and the command itself end to end in its own process.

    python benchmarks/startup.py --repeats 5
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
EXE = Path(sys.executable)
NEUROFEAT = [str(EXE), "-m", "neurofeat"]

COMMANDS = {
    "python -c pass": [str(EXE), "-c", "pass"],
    "python -c 'import torch'": [str(EXE), "-c", "import torch"],
    "neurofeat --help": [*NEUROFEAT, "--help"],
    "neurofeat energy --help": [*NEUROFEAT, "energy", "--help"],
    "neurofeat eval --help": [*NEUROFEAT, "eval", "--help"],
    "energy --resolution 7x7 (usage error)": [*NEUROFEAT, "energy", "--resolution", "7x7"],
    "energy --events missing (usage error)": [*NEUROFEAT, "energy", "--events", "/no/such.raw"],
    "energy --model snn --resolution 160x240": [
        *NEUROFEAT,
        "energy",
        "--model",
        "snn",
        "--resolution",
        "160x240",
    ],  # fmt: skip
}

SPLIT = """
import json, time
t = [time.perf_counter()]
import torch
t.append(time.perf_counter())
import energy
from neurofeat.input import load_sample
from neurofeat.models import load_model
t.append(time.perf_counter())
rec = load_sample()
x = torch.from_numpy(rec.surface(rec.t_range_us[1], (160, 240)))[None]
net = load_model("snn", recording=rec, resolution=(160, 240)).model
t.append(time.perf_counter())
with torch.no_grad():
    net(x)
t.append(time.perf_counter())
energy.profile(net, x)
t.append(time.perf_counter())
names = ["import torch", "import energy + networks", "convert + calibrate (4 surfaces)",
         "first forward", "profile"]
print(json.dumps(dict(zip(names, [b - a for a, b in zip(t, t[1:])]))))
"""


def _run(argv: list[str], threads: int) -> float:
    env = {"OMP_NUM_THREADS": str(threads), "PATH": "/usr/bin:/bin"}
    start = time.perf_counter()
    subprocess.run(argv, cwd=ROOT, env=env, capture_output=True, check=False)
    return time.perf_counter() - start


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=5, help="runs of each (default: 5)")
    parser.add_argument("--threads", type=int, default=1, help="OMP threads (default: 1)")
    args = parser.parse_args()
    times: dict[str, list[float]] = {name: [] for name in COMMANDS}
    splits: list[dict[str, float]] = []
    for _ in range(args.repeats):
        for name, argv in COMMANDS.items():
            times[name].append(_run(argv, args.threads))
        env = {"OMP_NUM_THREADS": str(args.threads), "PATH": "/usr/bin:/bin"}
        done = subprocess.run(
            [str(EXE), "-c", SPLIT], cwd=ROOT, env=env, capture_output=True, text=True, check=True
        )
        splits.append(json.loads(done.stdout.strip().splitlines()[-1]))
    median = {name: statistics.median(v) for name, v in times.items()}
    bare, torch_import = median["python -c pass"], median["python -c 'import torch'"]
    print(f"{args.repeats} rounds, {args.threads} thread(s); median wall seconds of a new process")
    print(f"{'command':<44}{'s':>8}{'/ bare':>9}{'/ torch':>9}")
    for name, value in median.items():
        print(f"{name:<44}{value:>8.3f}{value / bare:>9.1f}{value / torch_import:>9.2f}")
    print("\nsplit of a cold `energy --model snn --resolution 160x240` (one process, median s):")
    total = 0.0
    for step in splits[0]:
        value = statistics.median(s[step] for s in splits)
        total += value
        print(f"  {step:<40}{value:>8.3f}")
    print(f"  {'sum':<40}{total:>8.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
