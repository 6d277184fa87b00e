"""The ``neurofeat detect`` subcommand: keypoints and matches between two times of a recording,
drawn side by side.

``register(subparsers, add_model_options)`` adds it (the model options are the other commands',
passed in by :mod:`neurofeat.app.cli`).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from neurofeat.app.inputs import (
    COMPILE_HELP,
    add_events_options,
    check_request_memory,
    prepare_network,
    recording,
)
from neurofeat.app.options import (
    UsageError,
    add_progress_option,
    check_outputs,
    finite_seconds,
    network_size,
    non_negative_int,
    positive_int,
    since_start,
    write_atomic,
)

__all__ = ["cmd_detect", "register"]


def register(subparsers: Any, add_model_options: Callable[..., None]) -> None:
    """Add ``detect`` to ``subparsers`` (from ``add_subparsers``)."""
    d = subparsers.add_parser(
        "detect",
        help="keypoints and matches between two times of a recording",
        description="Detect keypoints at two times of a recording, match them, draw both.",
    )
    add_events_options(d, positional=True)
    d.add_argument("--out", required=True, metavar="FILE.png", help="image to write")
    add_model_options(d, default_model="ann", events=False)
    d.add_argument(
        "--t0",
        type=finite_seconds,
        metavar="S",
        help="first time, s from the start (default: 100 ms after the first event, the "
        "longest MCTS window)",
    )
    d.add_argument(
        "--t1", type=finite_seconds, metavar="S", help="second time, s (default: last event)"
    )
    d.add_argument(
        "--resolution",
        type=network_size,
        metavar="HxW",
        help="centred crop the network sees (default: the largest that fits the sensor, as in "
        "the pose protocol, so that the picture shows the whole frame; energy and the other "
        "profiling commands default to 480x640)",
    )
    d.add_argument(
        "--top-k",
        type=positive_int,
        metavar="K",
        help="keypoints per image (default: max(H, W) / 2)",
    )
    d.add_argument(
        "--border",
        type=non_negative_int,
        default=4,
        metavar="PX",
        help="pixels at the image edge without keypoints (default 4, SuperPoint's; the pose "
        "protocol of eval uses 0)",
    )
    d.add_argument(
        "--allow-event-free",
        action="store_true",
        help="keep keypoints on 5x5 patches with no event in the last 100 ms (dropped by "
        "default: they carry no information)",
    )

    d.add_argument("--compile", action="store_true", help=COMPILE_HELP)
    add_progress_option(d)
    d.set_defaults(func=cmd_detect)


def _optimized(model: Any) -> Any:
    from neurofeat.models import optimize

    return optimize(model)


def cmd_detect(args: argparse.Namespace) -> None:
    import cv2

    from neurofeat.features import detect_and_match, draw_matches
    from neurofeat.input.crop import valid_crop_size

    check_outputs(args.out)
    suffix = Path(args.out).suffix.lower()
    if suffix not in (".png", ".jpg", ".jpeg"):
        raise UsageError(f"--out {args.out}: expected a .png, .jpg or .jpeg file name")
    rec = recording(args, args.events)
    res = args.resolution or valid_crop_size(rec.height, rec.width)
    if args.resolution is None and res != (rec.height, rec.width):
        print(
            f"# resolution {res[0]}x{res[1]}: the largest centred crop in multiples of 40 of the "
            f"{rec.height}x{rec.width} sensor (--resolution to choose)",
            file=sys.stderr,
        )
    t_start, t_end = rec.t_range_us

    def at(seconds: float | None, default: int) -> int:
        if seconds is None:
            return default
        t = t_start + int(round(seconds * 1e6))
        if not t_start <= t <= t_end:
            raise UsageError(
                f"time {seconds} s is outside the recording (0 to {(t_end - t_start) / 1e6:.3f} s)"
            )
        return t

    t0 = at(args.t0, rec.reference_times(2)[0])
    t1 = at(args.t1, t_end)
    if t0 == t1:
        raise UsageError(
            f"both times are t={t0} us, so detect would match a surface against itself; "
            + (
                "the recording spans one timestamp"
                if t_start == t_end
                else "give --t0 and --t1 that differ"
            )
        )
    import torch

    check_request_memory(args, args.model, rec, res)
    s0 = torch.from_numpy(rec.surface(t0, res))
    s1 = torch.from_numpy(rec.surface(t1, res))
    prepared = prepare_network(args, args.model, rec, res)
    matches = detect_and_match(
        _optimized(prepared.model) if args.compile else prepared.model,
        s0,
        s1,
        top_k=args.top_k,
        t_ref_us=(t0, t1),
        border=args.border,
        require_events=not args.allow_event_free,
    )
    from neurofeat.app.energy_text import provenance_lines
    from neurofeat.features.drawing import ransac_inliers

    weights = provenance_lines(prepared, "", False)[0].lstrip("# ").split(" (--verbose")[0]
    at0, at1 = since_start(t0, t_start), since_start(t1, t_start)
    inliers = ransac_inliers(matches)
    fit = "" if inliers is None else f", {int(inliers.sum())} RANSAC inliers"
    summary = (
        f"{len(matches.xy0)} and {len(matches.xy1)} keypoints at {at0} and {at1} from the "
        f"first event, {len(matches.pairs)} mutual-NN matches{fit}"
    )
    caption = f"{weights}; {rec.source}, {res[0]}x{res[1]}; {summary}"
    image = draw_matches(s0, s1, matches, caption=caption)
    ok, encoded = cv2.imencode(suffix, image)
    if not ok:
        raise UsageError(f"OpenCV could not encode {args.out}")
    write_atomic(args.out, encoded.tobytes())
    print(f"{prepared.name}: {summary}")
    print(f"wrote {args.out}", file=sys.stderr)
