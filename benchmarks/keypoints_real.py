"""Where the networks put keypoints on the shared real recordings, and what short recordings do.

For every camera file in ``../shared/realdata/`` (see its README): the MCTS at the last event, at
the largest centred crop in multiples of 40 that fits the sensor (at most 480x640), through the
shipped ANN and the SNN converted from it (calibrated on the recording as ``neurofeat energy``
does); keypoints as ``neurofeat detect`` takes them, once with the old rule (no border, any patch)
and once with the default (4 px border, a keypoint needs an event in its 5x5 patch within the
last 100 ms). Reported per file: keypoints, the share within 4 px of the edge, the share on
event-free 5x5 patches, and for short recordings whether the calibration surfaces differ from
the profiled one.

Usage::

    python benchmarks/keypoints_real.py [--realdata ../shared/realdata] [--threads 2] [--gated] \
        [--snn LABEL=CKPT ...]
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.curdir) != _HERE]

import numpy as np  # noqa: E402
import torch  # noqa: E402

from neurofeat.data.camera import CAMERA_FORMATS  # noqa: E402
from neurofeat.features import DETECT_BORDER, detect_keypoints, event_support  # noqa: E402
from neurofeat.input.crop import valid_crop_size  # noqa: E402
from neurofeat.input.recording import load_recording  # noqa: E402
from neurofeat.models import load_model  # noqa: E402
from neurofeat.models.checkpoint import load_checkpoint  # noqa: E402

EDGE = 4  # the share "on the border" counts keypoints within this many pixels of the edge


def shares(xy: np.ndarray, support: np.ndarray) -> tuple[float, float]:
    h, w = support.shape
    x, y = xy[:, 0].astype(int), xy[:, 1].astype(int)
    edge = (x < EDGE) | (y < EDGE) | (x >= w - EDGE) | (y >= h - EDGE)
    return 100 * float(edge.mean()), 100 * float((~support[y, x]).mean())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    default = Path(__file__).resolve().parents[1].parent / "shared" / "realdata"
    parser.add_argument("--realdata", type=Path, default=default)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument(
        "--gated", action="store_true",
        help="also the activity-gated networks (neurofeat.models.gating), labelled ann-g / snn-g",
    )  # fmt: skip
    parser.add_argument(
        "--snn", action="append", default=[], metavar="LABEL=CKPT",
        help="also these SNN checkpoints (their own bounds; a gated recipe runs gated)",
    )  # fmt: skip
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    files = sorted(p for p in args.realdata.glob("*") if p.suffix.lower() in CAMERA_FORMATS)
    if not files:
        sys.exit(f"no camera files in {args.realdata}")
    print(
        f"{'file':<32}{'model':>6}{'crop':>9}{'rule':>9}{'kp':>6}{'edge %':>8}"
        f"{'event-free %':>14}{'active px %':>13}"
    )
    for path in files:
        rec = load_recording(path)
        h, w = valid_crop_size(rec.height, rec.width)
        res = (min(h, 480), min(w, 640))
        t_last = rec.t_range_us[1]
        surface = torch.from_numpy(rec.surface(t_last, res))
        support = event_support(surface)
        active = 100 * float((surface > 0).any(0).float().mean())
        variants = [(n, False, n) for n in ("ann", "snn")]
        variants += [(n, True, f"{n}-g") for n in ("ann", "snn")] if args.gated else []
        variants += [(spec.partition("=")[2], None, spec.partition("=")[0]) for spec in args.snn]
        for name, gated, label in variants:
            if gated is None:  # a checkpoint: its recipe's sites and gate
                prepared = load_checkpoint(name)
            else:
                prepared = load_model(name, recording=rec, resolution=res, gated=gated)
            with torch.no_grad():
                prob = prepared.model(surface[None])["prob"][0]
            for rule, kwargs in (
                ("old", {}),
                ("default", {"border": DETECT_BORDER, "support": support}),
            ):
                kp = detect_keypoints(prob, **kwargs)
                edge, free = shares(kp.xy.numpy(), support.numpy())
                print(
                    f"{path.name:<32}{label:>6}{res[0]:>4}x{res[1]:<4}{rule:>9}{len(kp):>6}"
                    f"{edge:>8.1f}{free:>14.1f}{active:>13.1f}",
                    flush=True,
                )
        times = rec.calibration_times(4)
        t0 = rec.t_range_us[0]
        print(
            f"  {path.name}: {(t_last - t0) / 1e3:.1f} ms; calibration surfaces at "
            f"{', '.join(f'{(t - t0) / 1e3:.1f}' for t in times)} ms, profiled at "
            f"{(t_last - t0) / 1e3:.1f} ms: {'distinct' if t_last not in times else 'COINCIDE'}"
        )


if __name__ == "__main__":
    main()
