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
from neurofeat.app.options import UsageError, check_outputs, network_size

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
    x.set_defaults(func=cmd_export)


def cmd_export(args: argparse.Namespace) -> None:
    """Handler of ``neurofeat export``."""
    from neurofeat.models.export import (
        ONNX_OPSET,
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
    try:
        names = export_onnx(prepared.model, x, args.out)
    except OSError as err:
        raise UsageError(f"cannot write {args.out}: {err.strerror or err}") from None
    got = run_onnx(onnx_session(args.out), x)
    worst = max((want[n] - got[n]).abs().max().item() for n in names)
    h, w = args.resolution
    outputs = ", ".join(names)
    print(
        f"{prepared.name} ({prepared.weights}) at {h}x{w} -> {args.out} (ONNX opset "
        f"{ONNX_OPSET}; outputs {outputs}); onnxruntime on the {source}: largest "
        f"difference from PyTorch {worst:.3g}"
    )
    if worst > 1e-4:
        print(f"warning: onnxruntime differs from PyTorch by {worst:.3g}", file=sys.stderr)
