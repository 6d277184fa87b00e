"""Energy along a recording: windows per second, the overhead of profiling over plain forwards,
and the peak memory of ``neurofeat energy --every``.

1. A 10 s recording at 240x320 from the simulator (written once to ``--workdir`` as ``.npz``).
2. In one process, the same streamed surfaces (``neurofeat.input.timeline``) go through the SNN
   three ways, round-robin: surfaces only, plain forwards, and ``energy.profile_many``; the
   overhead is (profile - surfaces) / (forwards - surfaces), the per-window cost the single
   surface profile's 1.33-1.39x is compared with.
3. ``neurofeat energy --events REC --every 50ms --resolution 240x320`` in a child process, under
   ``/usr/bin/time``: wall time and peak RSS (target: at most 1.5 GB).

    python benchmarks/energy_windows.py --workdir /tmp/ew --every 50ms --threads 1
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

# Run as a script, this folder is sys.path[0]; benchmarks/neurons.py would shadow the package.
_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.curdir) != _HERE]

import torch  # noqa: E402

import energy  # noqa: E402

RES = (240, 320)


def _recording(work: Path, seconds: float) -> Path:
    from neurofeat.data import SimulatorConfig, simulate
    from neurofeat.input.recording import write_npz_recording

    path = work / f"sim_{seconds:g}s_{RES[0]}x{RES[1]}.npz"
    if not path.is_file():
        seq = simulate(SimulatorConfig(width=RES[1], height=RES[0], duration_s=seconds, seed=7,
                                       with_depth=False))  # fmt: skip
        write_npz_recording(path, seq.events, RES[0], RES[1])
    return path


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--workdir", type=Path, required=True)
    parser.add_argument("--seconds", type=float, default=10.0, help="recording length (10)")
    parser.add_argument("--every", default="50ms", help="window spacing (50ms)")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--rounds", type=int, default=1, help="round-robin rounds (1)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    args.workdir.mkdir(parents=True, exist_ok=True)
    path = _recording(args.workdir, args.seconds)

    from neurofeat.input import load_recording
    from neurofeat.input.timeline import parse_duration, stream_surfaces, window_times
    from neurofeat.models import load_model

    rec = load_recording(path)
    times = window_times(*rec.t_range_us, every_us=parse_duration(args.every))
    snn = load_model("snn", recording=rec, resolution=RES).model
    print(f"{path.name}: {len(rec.events):,} events, {len(times)} windows every {args.every}")

    def surfaces():
        chunks = (rec.events.slice(i, min(i + (1 << 20), len(rec.events)))
                  for i in range(0, len(rec.events), 1 << 20))  # fmt: skip
        for _, s, _ in stream_surfaces(chunks, times, (rec.height, rec.width), RES):
            yield torch.from_numpy(s)[None]

    def only_surfaces() -> None:
        for _ in surfaces():
            pass

    def forwards() -> None:
        with torch.no_grad():
            for x in surfaces():
                snn(x)

    def profiles() -> None:
        energy.profile_many(snn, surfaces())

    cases = {"surfaces": only_surfaces, "forwards": forwards, "profile_many": profiles}
    spent = {k: 0.0 for k in cases}
    for _ in range(args.rounds):
        for name, run in cases.items():
            t0 = time.perf_counter()
            run()
            spent[name] += time.perf_counter() - t0
    n = len(times) * args.rounds
    s, f, p = spent["surfaces"], spent["forwards"], spent["profile_many"]
    print(f"per window: surfaces {1e3 * s / n:.1f} ms, forward {1e3 * (f - s) / n:.1f} ms, "
          f"profile {1e3 * (p - s) / n:.1f} ms")  # fmt: skip
    print(
        f"profile_many: {n / p:.2f} windows/s; overhead over plain forwards "
        f"(surfaces subtracted) {(p - s) / (f - s):.2f}x, with surfaces {p / f:.2f}x"
    )
    out = args.workdir / "windows.json"
    size = f"{RES[0]}x{RES[1]}"
    cmd = ["/usr/bin/time", "-f", "%e s wall, %M KB peak RSS", sys.executable, "-m", "neurofeat",
           "energy", "--events", str(path), "--every", args.every, "--resolution", size,
           "--format", "json", "--out", str(out), "--no-progress"]  # fmt: skip
    env = {**os.environ, "OMP_NUM_THREADS": str(args.threads)}
    done = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
    print(
        f"neurofeat energy --every {args.every}: exit {done.returncode}, "
        f"{done.stderr.strip().splitlines()[-1]}"
    )
    return done.returncode


if __name__ == "__main__":
    raise SystemExit(main())
