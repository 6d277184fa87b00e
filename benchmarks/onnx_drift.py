"""How far onnxruntime's outputs lie from PyTorch's, per output, for the shipped networks.

The numbers behind ``neurofeat.models.export.DRIFT_TOLERANCE``: for each network and input size,
the largest elementwise difference (``max``), the relative L1 difference of the whole output
(``rel L1``) and the share of elements that differ by more than 1e-4, on the MCTS of the sample
recording at its last event.

    python benchmarks/onnx_drift.py
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

# Run as a script, this folder is sys.path[0]; benchmarks/neurons.py would shadow the package.
_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.curdir) != _HERE]

import torch  # noqa: E402

from neurofeat.input import load_sample  # noqa: E402
from neurofeat.models import load_model, spiking_sites  # noqa: E402
from neurofeat.models.export import (  # noqa: E402
    DRIFT_TOLERANCE,
    drift,
    export_onnx,
    onnx_session,
    run_onnx,
)

CASES = (("ann", (160, 240)), ("snn", (160, 240)), ("snn", (480, 640)))


def main() -> int:
    torch.set_num_threads(1)
    rec = load_sample()
    print(f"{'network':<8}{'size':>9}  {'output':<16}{'max':>10}{'rel L1':>10}{'>1e-4':>8}")
    with tempfile.TemporaryDirectory() as tmp:
        for name, res in CASES:
            model = load_model(name, recording=rec, resolution=res).model
            x = torch.from_numpy(rec.surface(rec.t_range_us[1], res))[None]
            with torch.no_grad():
                want = model(x).to_dict()
            path = Path(tmp) / f"{name}.onnx"
            names = export_onnx(model, x, path)
            got = run_onnx(onnx_session(path), x)
            spiking = bool(len(spiking_sites(model)))
            rows = drift({n: want[n] for n in names}, got, spiking)
            for n, r in rows.items():
                off = float(((want[n] - got[n]).abs() > 1e-4).float().mean())
                print(
                    f"{name:<8}{res[0]:>4}x{res[1]:<4}  {n:<16}{r['max_abs']:>10.3g}"
                    f"{r['rel_l1']:>10.3g}{off:>8.1%}"
                )
    print(f"tolerance: {DRIFT_TOLERANCE}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
