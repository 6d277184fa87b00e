"""The ``neurofeat export`` subcommand: a network as an ONNX file, checked with onnxruntime.

``register(subparsers, add_model_options)`` adds it (the model options are the other commands',
passed in by :mod:`neurofeat.app.cli`). The network is the one ``neurofeat energy`` builds
(``--model``, ``--weights``, the SNN calibrated on the recording), traced at ``--resolution``;
after writing the file the command runs it once in onnxruntime on the recording's MCTS and
prints the largest output difference from PyTorch.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from typing import Any

from neurofeat.app.inputs import RESOLUTION_HELP, prepare_network, profiled_input
from neurofeat.app.options import UsageError, add_progress_option, check_outputs, network_size

__all__ = ["cmd_export", "register"]


def register(subparsers: Any, add_model_options: Callable[[argparse.ArgumentParser], None]) -> None:
    """Add ``export`` to ``subparsers`` (from ``add_subparsers``)."""
    x = subparsers.add_parser(
        "export",
        help="write a network as an ONNX file (run by onnxruntime)",
        description="Trace a network at one input size and write it as ONNX (opset 26); the "
        "spiking neurons export exactly. Needs the onnx extra: pip install 'neurofeat[onnx]'.",
    )
    add_model_options(x)
    x.add_argument("--format", choices=("onnx",), default="onnx", help="file format")
    x.add_argument("--out", required=True, metavar="FILE.onnx", help="file to write (atomically)")
    x.add_argument("--resolution", type=network_size, metavar="HxW", help=RESOLUTION_HELP)
    add_progress_option(x)
    x.add_argument(
        "--allow-drift",
        action="store_true",
        help="keep the file when onnxruntime differs from PyTorch by more than the tolerance "
        "(max 1e-4 without spiking neurons, relative L1 0.05 per output with them; refused "
        "by default)",
    )
    x.set_defaults(func=cmd_export)


def cmd_export(args: argparse.Namespace) -> None:
    """Handler of ``neurofeat export``."""
    from neurofeat.models import spiking_sites
    from neurofeat.models.export import (
        DRIFT_TOLERANCE,
        ONNX_OPSET,
        drift,
        export_onnx,
        missing_packages,
        onnx_session,
        run_onnx,
    )

    check_outputs(args.out)
    missing = missing_packages()
    if missing:
        raise UsageError(
            f"export needs {' and '.join(missing)}, not installed: pip install 'neurofeat[onnx]'"
        )
    rec, x, source = profiled_input(args)
    prepared = prepare_network(args, args.model, rec, args.resolution)
    import torch

    with torch.no_grad():
        want = prepared.model(x).to_dict()
    from neurofeat._progress import bar

    for step in bar(("trace and write", "onnxruntime"), desc="export", unit="step"):
        if step == "trace and write":
            try:
                names = export_onnx(prepared.model, x, args.out)
            except OSError as err:
                raise UsageError(f"cannot write {args.out}: {err.strerror or err}") from None
        else:
            got = run_onnx(onnx_session(args.out), x)
    spiking = bool(spiking_sites(prepared.model).shape[0])
    rows = drift({n: want[n] for n in names}, got, spiking)
    measure, limit = DRIFT_TOLERANCE["spiking" if spiking else "dense"]
    h, w = args.resolution
    outside = [n for n, r in rows.items() if not r["within"]]  # NaN is never within
    worst = outside[0] if outside else max(rows, key=lambda n: rows[n][measure] / limit)
    print(
        f"{prepared.name} at {h}x{w} -> {args.out} (ONNX opset {ONNX_OPSET}; outputs "
        f"{', '.join(names)}); onnxruntime against PyTorch on the {source}: "
        + "; ".join(
            f"{n} max {r['max_abs']:.3g}, rel L1 {r['rel_l1']:.3g}" for n, r in rows.items()
        )
    )
    if not rows[worst]["within"]:
        what = (
            f"{worst}: {measure} {rows[worst][measure]:.3g} > {limit:g}, the tolerance of a "
            f"{'spiking' if spiking else 'non-spiking'} network (README, 'ONNX')"
        )
        if not args.allow_drift:
            import os

            os.unlink(args.out)
            raise UsageError(f"onnxruntime drifts from PyTorch, {what}; the file is removed "
                             "(--allow-drift keeps it)")  # fmt: skip
        print(
            f"neurofeat export: warning: onnxruntime drifts from PyTorch, {what}", file=sys.stderr
        )
    print(f"wrote {args.out}", file=sys.stderr)
