"""The ``neurofeat eval`` subcommand (a thin layer over the library).

* ``--protocol pose`` (default): :func:`neurofeat.evaluation.evaluate_sequences` on ECD, EDS or
  TUM-VIE folders (layout detected; DSEC, without 6-DoF poses, is refused): the AUC table, with
  ``--bootstrap`` its intervals, and the recall-curve plot.
* ``--protocol matches``: :func:`neurofeat.evaluation.evaluate_prepared` on SuperEvent's prepared
  data (of a data root, its ``test/`` split): epipolar and SuperGlue-agreement shares and match
  counts.

``register(subparsers)`` adds it; bad arguments or files raise ``ValueError`` /
``FileNotFoundError`` with a one-line message (exit code 2 in :mod:`neurofeat.app.cli`).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from neurofeat.app.cli_train import holds_prepared
from neurofeat.app.inputs import COMPILE_HELP
from neurofeat.app.options import (
    WEIGHTS_METAVAR,
    add_progress_option,
    add_renamed,
    add_spiking_options,
    check_outputs,
    emit,
    network_size,
    positive_int,
    seed,
    size_hw,
    thresholds,
)

__all__ = ["cmd_eval", "register"]


def register(subparsers: Any) -> None:
    """Add the ``eval`` subcommand to ``subparsers`` (from ``add_subparsers``)."""
    e = subparsers.add_parser(
        "eval",
        help="relative-pose AUC of superevent / ann / snn / ORB on sequences, or match quality "
        "on SuperEvent prepared data",
        description="SuperEvent/E-S2Feat pose protocol: pairs by ground-truth rotation, NMS + "
        "top-k, mutual NN, recoverPose RANSAC, AUC@5/10/20. --protocol matches, on SuperEvent "
        "prepared data: the same keypoints and matches, scored against SuperGlue's (Sampson "
        "distance under its RANSAC F, agreement within 3 px, match counts).",
    )
    e.add_argument(
        "sequences", nargs="+", metavar="SEQUENCE",
        help="sequence folders, ECD, EDS or TUM-VIE layout (detected from their files); with "
        "--protocol matches, SuperEvent prepared data (a data root: its test/ split)",
    )  # fmt: skip
    e.add_argument(
        "--protocol", choices=("pose", "matches"), default="pose",
        help="pose: relative-pose AUC on sequences with ground-truth poses (default); matches: "
        "match quality against SuperGlue's pseudo ground truth on SuperEvent prepared data",
    )  # fmt: skip
    e.add_argument(
        "--methods", default=None,
        help="comma list of superevent, ann, snn, orb, sift, oracle (default: pose "
        "superevent,ann,snn,orb; matches ann,snn,orb)",
    )  # fmt: skip
    for name in ("superevent", "ann", "snn"):
        e.add_argument(
            f"--{name}-weights", metavar=WEIGHTS_METAVAR,
            help=f"weights of {name}: shipped (default; SuperEvent: seeded random), random, or a "
            "checkpoint" + (" (an SNN, or an ANN to convert; default: --ann-weights converted)"
                            if name == "snn" else ""),
        )  # fmt: skip
    e.add_argument(
        "--sensor-size", dest="sensor_hw", type=size_hw, default=(180, 240), metavar="HxW",
        help="sensor of the ECD-layout folders, height x width; EDS and TUM-VIE "
        "folders take theirs from the calibration",
    )  # fmt: skip
    add_renamed(
        e, "--camera-calibration", "--calibration", metavar="FILE",
        help="camera calibration for every EDS (Kalibr camchain) or TUM-VIE (Basalt JSON) folder "
        "(default: searched in the folder, then its parent)",
    )  # fmt: skip
    e.add_argument("--tumvie-side", choices=("left", "right"), default="left",
                   help="event camera of TUM-VIE folders")  # fmt: skip
    add_renamed(
        e, "--resolution", "--crop", type=network_size, metavar="HxW",
        help="network input, a centred crop (default: the largest that fits the sensor, as in "
        "SuperEvent's protocol; the other commands default to 480x640)",
    )  # fmt: skip
    e.add_argument(
        "--ransac-threshold", type=float, default=None, metavar="PX",
        help="RANSAC threshold in pixels (default: the dataset's, ECD 1.0, EDS 3.0; TUM-VIE 1.0)",
    )  # fmt: skip
    e.add_argument("--max-depth-ratio", type=float, default=50.0, help="recoverPose distanceThresh")
    e.add_argument(
        "--thresholds",
        type=thresholds,
        default=None,
        help="pair rotations in degrees, FIRST:LAST or a comma list (default: 1:45)",
    )
    e.add_argument("--partial-thresholds", action="store_true",
                   help="keep references that reach only some thresholds")  # fmt: skip
    e.add_argument(
        "--max-pairs", type=positive_int, metavar="N", help="pairs per sequence (default: all)"
    )
    e.add_argument("--top-k", type=positive_int, metavar="K", help="default max(H, W) / 2")
    e.add_argument(
        "--calibration-samples", type=positive_int, default=4, metavar="N",
        help="MCTS surfaces the SNN's neuron bounds are calibrated on",
    )  # fmt: skip
    add_spiking_options(e)
    e.add_argument(
        "--seed",
        type=seed,
        default=0,
        help="seed of random weights, of the RANSAC draws after the first and of the bootstrap",
    )
    e.add_argument(
        "--ransac-draws", type=positive_int, default=1, metavar="K",
        help="pose: RANSAC runs per pair (draw 0 as SuperEvent, the others on the matches in "
        "seeded orders); the AUC is their mean. One draw moves a pair's error by degrees when "
        "its matches change at all; use 8 to compare two networks",
    )  # fmt: skip
    e.add_argument(
        "--epipolar-threshold", type=float, default=2.0, metavar="PX",
        help="matches: Sampson distance below which a match fits the SuperGlue F",
    )  # fmt: skip
    e.add_argument(
        "--agreement-threshold", type=float, default=3.0, metavar="PX",
        help="matches: distance of both ends to a SuperGlue match's",
    )  # fmt: skip
    e.add_argument(
        "--bootstrap", type=positive_int, metavar="N",
        help="pose: 95 %% intervals of every AUC and of each method's paired difference to "
        "--reference, from N bootstrap draws over pairs (e.g. 2000; default: no intervals)",
    )  # fmt: skip
    e.add_argument(
        "--reference", metavar="METHOD",
        help="with --bootstrap: the method differences are taken to (default: ann if scored)",
    )  # fmt: skip
    e.add_argument(
        "--format", choices=("table", "json"), default="table",
        help="table: the summary table; json: the whole result (config, summary, per sequence, "
        "per pair, intervals)",
    )  # fmt: skip
    e.add_argument(
        "--out", metavar="FILE", help="write the report here, atomically (default: stdout)"
    )
    e.add_argument("--json", metavar="FILE", help=argparse.SUPPRESS)  # 0.1 spelling of --out
    e.add_argument(
        "--plot", metavar="FILE.png", help="write the recall curves here (default: none)"
    )
    e.add_argument("--compile", action="store_true", help=COMPILE_HELP)
    e.add_argument(
        "--gated", action="store_true",
        help="score the E-S2Feat networks (ann, snn) activity-gated (neurofeat.models.gating; "
        "default: ungated; superevent always ungated)",
    )  # fmt: skip
    add_progress_option(e)
    e.set_defaults(func=cmd_eval)


def cmd_eval(args: argparse.Namespace) -> None:
    """Handler of ``neurofeat eval``."""
    from neurofeat.data import DatasetFormatError, open_sequence
    from neurofeat.evaluation.sequences import (
        METHODS,
        EvalConfig,
        calibration_surfaces,
        evaluate_sequences,
    )

    default = "superevent,ann,snn,orb" if args.protocol == "pose" else "ann,snn,orb"
    methods = tuple(m.strip() for m in (args.methods or default).split(",") if m.strip())
    bad = [m for m in methods if m not in METHODS]
    if bad:
        raise ValueError(f"--methods: unknown {bad}; choose from {', '.join(METHODS)}")
    if args.reference is not None and args.reference not in methods:
        raise ValueError(f"--reference {args.reference}: not one of the methods {methods}")
    if args.protocol == "matches" and (args.bootstrap or args.reference):
        raise ValueError("--bootstrap and --reference are for --protocol pose")
    if args.protocol == "matches" and args.ransac_draws != 1:
        raise ValueError("--ransac-draws is for --protocol pose")
    if args.protocol == "matches":
        _eval_matches(args, methods)
        return
    if args.calibration and not Path(args.calibration).is_file():
        raise FileNotFoundError(f"--camera-calibration file not found: {args.calibration}")
    sequences = []
    for path in args.sequences:
        try:
            sequences.append(open_sequence(
                path, calibration=args.calibration, ecd_sensor_hw=args.sensor_hw,
                tumvie_side=args.tumvie_side, purpose="evaluation",
            ))  # fmt: skip
        except DatasetFormatError:
            if holds_prepared(path):
                raise ValueError(
                    f"{path} holds SuperEvent prepared data, which has no poses: evaluate it "
                    "with --protocol matches"
                ) from None
            raise
    check_outputs(args.out, args.json, args.plot)  # before the evaluation, not after it
    if args.plot and Path(args.plot).suffix.lower() not in (".png", ".pdf", ".svg"):
        raise ValueError(f"--plot must end in .png, .pdf or .svg, got {args.plot}")
    options: dict[str, Any] = {}
    if args.thresholds is not None:
        options["thresholds_deg"] = args.thresholds
    config = EvalConfig(
        methods=methods,
        crop=args.crop,
        ransac_threshold_px=args.ransac_threshold,
        max_depth_ratio=args.max_depth_ratio,
        top_k=args.top_k,
        require_all_thresholds=not args.partial_thresholds,
        max_pairs_per_sequence=args.max_pairs,
        seed=args.seed,
        ransac_draws=args.ransac_draws,
        **options,
    )
    loaded = _load(args, methods, lambda: calibration_surfaces(
        sequences[0], args.calibration_samples, args.crop))  # fmt: skip
    result = evaluate_sequences(sequences, config, _models(loaded, args.compile))
    if args.bootstrap:
        result.with_bootstrap(args.bootstrap, seed=args.seed, reference=args.reference)
    if args.plot:
        result.plot(args.plot)
    _write_result(args, result, loaded)
    for name, m in loaded.items():  # which weights each network scored with
        print(f"{name} weights: {m.weights}" + (f"; neuron bounds: {m.calibration}"
              if m.calibration else ""), file=sys.stderr)  # fmt: skip


def _load(args: argparse.Namespace, methods: tuple[str, ...], calibrate_on: Any) -> dict:
    """The networks of the learned ``methods``, with ``--{name}-weights``, the SNN converted
    and calibrated on ``calibrate_on()`` (:func:`~neurofeat.evaluation.load_eval_models`)."""
    from neurofeat.evaluation.sequences import load_eval_models

    weights = {
        name: getattr(args, f"{name}_weights")
        for name in ("superevent", "ann", "snn")
        if getattr(args, f"{name}_weights")
    }
    return load_eval_models(
        methods, weights, calibrate_on, seed=args.seed, D=args.levels, sites=args.spiking,
        gated=args.gated,
    )  # fmt: skip


def _write_result(args: argparse.Namespace, result: Any, loaded: dict[str, Any]) -> None:
    """The report in ``--format`` to ``--out`` or stdout; ``--json FILE`` (the 0.1 spelling)
    also writes the whole result there, beside the table on stdout."""
    if args.json:
        result.write_json(args.json)
        print(f"wrote {args.json} (--json is --format json --out FILE now)", file=sys.stderr)
    if args.format == "json":
        from neurofeat.app.reports import document_header

        head = document_header("eval", None, args.crop, ", ".join(map(str, args.sequences)))
        head["models"] = {name: m.header() for name, m in loaded.items()}
        from neurofeat.evaluation.results import json_default

        doc = {**head, **result.to_dict()}
        text = json.dumps(doc, indent=1, default=json_default) + "\n"
    else:
        text = result.format_table()
    emit(text, args.out)


def _models(loaded: dict[str, Any], compile: bool) -> dict[str, Any]:
    """The networks by name, compiled (:func:`neurofeat.models.optimize`) with ``--compile``."""
    from torch import nn

    from neurofeat.models import optimize

    models = {name: m.model for name, m in loaded.items()}
    if compile:
        models = {n: optimize(m) if isinstance(m, nn.Module) else m for n, m in models.items()}
    return models


def _eval_matches(args: argparse.Namespace, methods: tuple[str, ...]) -> None:
    """``neurofeat eval --protocol matches``: SuperGlue pseudo ground truth on prepared data."""
    from neurofeat.data.prepared import PreparedSequence, find_prepared_sequences
    from neurofeat.evaluation.config import MatchesConfig
    from neurofeat.evaluation.matches import evaluate_prepared, prepared_calibration_surfaces

    pose_only = {
        "--plot": args.plot, "--thresholds": args.thresholds,
        "--partial-thresholds": args.partial_thresholds,
        "--ransac-threshold": args.ransac_threshold, "--camera-calibration": args.calibration,
    }  # fmt: skip
    given = [flag for flag, value in pose_only.items() if value]
    if given:
        raise ValueError(f"{', '.join(given)}: pose protocol only (not with --protocol matches)")
    if "oracle" in methods:
        raise ValueError("--methods: oracle needs ground-truth depth, which prepared data lacks")
    check_outputs(args.out, args.json)
    sequences: list[PreparedSequence] = []
    for path in args.sequences:
        if not Path(path).is_dir():
            raise FileNotFoundError(f"sequence folder not found: {path}")
        found = list(find_prepared_sequences(path, "test"))
        if not found:
            raise ValueError(
                f"{path}: no SuperEvent prepared sequence (time_surfaces/ and sg_matches/) at "
                "or under it; --protocol matches evaluates that layout"
            )
        sequences.extend(found)
    config = MatchesConfig(
        methods=methods, crop=args.crop, top_k=args.top_k, seed=args.seed,
        max_pairs_per_sequence=args.max_pairs, sampson_threshold_px=args.epipolar_threshold,
        agreement_px=args.agreement_threshold,
    )  # fmt: skip
    loaded = _load(args, methods, lambda: prepared_calibration_surfaces(
        sequences[0], args.calibration_samples, args.crop))  # fmt: skip
    result = evaluate_prepared(sequences, config, _models(loaded, args.compile))
    _write_result(args, result, loaded)
    print(f"{len(sequences)} prepared sequence(s), {result.summary['num_pairs'].iloc[0]} "
          "SuperGlue pairs each method", file=sys.stderr)  # fmt: skip
    for name, m in loaded.items():
        print(f"{name} weights: {m.weights}" + (f"; neuron bounds: {m.calibration}"
              if m.calibration else ""), file=sys.stderr)  # fmt: skip
