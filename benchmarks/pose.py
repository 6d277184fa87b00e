"""Relative-pose AUC of a CPU-trained E-S2Feat ANN, its SNN conversion and the ORB baseline.

Everything runs here, on simulated data (``neurofeat.data.simulate``, 180x240, ECD-like):

1. simulate ``--train`` sequences (seeds 100, 101, ...) and ``--test`` held-out sequences
   (seeds 900, 901, ..., other scenes and trajectories), label the training ones with the
   weight-free labeller (corners + matches verified by the simulator's depth and poses, sky mask
   as the semantic label) and write the held-out ones in the ECD layout;
2. train the ANN (Adam, lr 1e-3, L_det + 10 L_desc + L_sem, homographic + event-noise
   augmentation, random 80x120 crops) for the training share of ``--minutes``;
3. convert it to the SNN (MSF D=32, spiking GELU/SiLU gamma=0.1) and calibrate on training views;
4. evaluate ``ann``, ``snn``, ``orb`` (and the ground-truth ``oracle``, the protocol's floor) on
   the held-out sequences at 160x240 with ``neurofeat.evaluation.sequences`` and print one table.

Protocol deviations for simulated data (printed with the table): rotation thresholds 1..N deg
with partial references (the simulated motions are gentle; 45 deg in 2 s never happens), and
``max_depth_ratio`` 1e4 (depth / baseline of simulated pairs often exceeds OpenCV's default 50,
which would fail every method on those pairs alike).

The SNN's AUC on a few dozen pairs is chaotic: weights scaled by ``1 + 1e-6 N(0, 1)`` (ulp-level
noise) flip spike counts at rounding boundaries, and the change cascades through 45 spiking
layers. ``--perturbations`` re-evaluates both networks under such draws and prints the min / max,
so an ANN-SNN gap can be told apart from floating-point chance; ``--bootstrap`` (2000 draws by
default) gives the 95 % interval of every AUC and of the paired SNN - ANN difference. Use
``--test 12 --max-pairs 20`` for a held-out set of 200+ pairs (seeds 900..911).

Usage::

    python benchmarks/pose.py --minutes 30 [--workdir DIR] [--json results.json]
    python benchmarks/pose.py --workdir DIR --ann-checkpoint DIR/ann/last.pt   # re-evaluate
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

# Run as a script, this folder is sys.path[0]; benchmarks/neurons.py would shadow the package.
_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.curdir) != _HERE]

import torch  # noqa: E402


def _train(train, TrainConfig, work: Path, args: argparse.Namespace, dataset, train_s: float):
    return train(
        TrainConfig(
            out_dir=str(work / "ann"),
            model="ann",
            epochs=args.epochs or 10_000,
            batch_size=args.batch_size,
            seed=args.seed,
            max_steps_per_epoch=10,
            desc_similarity=args.desc_similarity,
            overwrite=True,  # --workdir reruns retrain; --ann-checkpoint re-evaluates instead
            time_budget_s=None if args.epochs else train_s,
            progress=False,
        ),
        dataset,
    )


def _perturbed(model: torch.nn.Module, draw: int, rel: float = 1e-6) -> torch.nn.Module:
    from neurofeat.evaluation.bootstrap import perturbed_weights

    return perturbed_weights(model, draw, rel)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--minutes", type=float, default=30.0, help="total budget (default 30)")
    parser.add_argument(
        "--export-weights",
        metavar="FILE",
        help="also write the trained ANN's weights alone (no optimiser state) to FILE",
    )
    parser.add_argument(
        "--epochs",
        type=int,
        default=0,
        help="train exactly this many epochs instead of the time budget (reproducible anywhere)",
    )
    parser.add_argument("--train", type=int, default=6, help="training sequences (default 6)")
    parser.add_argument("--test", type=int, default=2, help="held-out sequences (default 2)")
    parser.add_argument("--duration", type=float, default=1.0, help="seconds per sequence")
    parser.add_argument("--batch-size", type=int, default=4)
    parser.add_argument("--train-crop", default="80x120", help="training crop HxW (default 80x120)")
    parser.add_argument("--max-pairs", type=int, default=20, help="eval pairs per sequence")
    parser.add_argument("--max-threshold", type=int, default=8, help="pair thresholds 1..N deg")
    parser.add_argument("--workdir", help="keep data and checkpoints here (default: temp dir)")
    parser.add_argument("--json", help="write the results here")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--desc-similarity", choices=("cosine", "superevent"), default=None,
        help="descriptor hinge on cosines (SuperPoint) or on SuperEvent's renormalised ones "
        "(default: the trainer's recipe rule, neurofeat.training.recipe: cosine from random "
        "weights)",
    )  # fmt: skip
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0 = default)")
    parser.add_argument(
        "--ann-checkpoint",
        help="skip training: evaluate this trained ANN (e.g. WORKDIR/ann/last.pt)",
    )
    parser.add_argument(
        "--perturbations", type=int, default=3,
        help="re-evaluate ANN and SNN with weights scaled by 1 + 1e-6 * N(0, 1), this many "
        "draws, to show how much of a gap is floating-point chance (default 3)",
    )  # fmt: skip
    parser.add_argument(
        "--bootstrap", type=int, default=2000, metavar="N",
        help="95 %% intervals of every AUC and of the paired SNN - ANN difference from N "
        "bootstrap draws over pairs (default 2000; 0: none)",
    )  # fmt: skip
    parser.add_argument(
        "--ransac-draws", type=int, default=1, metavar="K",
        help="RANSAC runs per pair, the AUC their mean (EvalConfig.ransac_draws; default 1, "
        "SuperEvent's protocol; 8 averages out RANSAC's chance when two networks are compared)",
    )  # fmt: skip
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)

    from neurofeat.data import LabelStore, SimulatorConfig, simulate, write_ecd_sequence
    from neurofeat.evaluation import EvalConfig, evaluate_sequences, load_eval_models
    from neurofeat.models import convert_to_snn
    from neurofeat.models.checkpoint import save_checkpoint
    from neurofeat.training.dataset import DatasetConfig, PairDataset, SequenceSource, label_source
    from neurofeat.training.trainer import TrainConfig, train

    budget_s = args.minutes * 60.0
    t0 = time.monotonic()
    work = Path(args.workdir) if args.workdir else Path(tempfile.mkdtemp(prefix="pose_bench_"))
    work.mkdir(parents=True, exist_ok=True)

    def stamp(msg: str) -> None:
        print(f"[{time.monotonic() - t0:7.1f} s] {msg}", flush=True)

    sources, stores, test_dirs = [], [], []
    for k in range(args.train):
        seed = 100 + k
        seq = simulate(SimulatorConfig(duration_s=args.duration, seed=seed))
        src = SequenceSource.from_simulated(seq, name=f"train_{seed}")
        store = LabelStore(work / "labels" / f"train_{seed}")
        counts = label_source(src, store)
        sources.append(src)
        stores.append(store)
        stamp(f"train sequence {seed}: {len(seq.events)} events, labels {counts}")
    for k in range(args.test):
        seed = 900 + k
        root = work / "test" / f"test_{seed}"
        if not (root / "events.txt").is_file():
            write_ecd_sequence(simulate(SimulatorConfig(duration_s=args.duration, seed=seed)), root)
        test_dirs.append(root)
        stamp(f"test sequence {seed} written to {root}")

    crop = tuple(int(v) for v in args.train_crop.lower().split("x"))
    dataset = PairDataset(
        sources, stores, DatasetConfig(crop=crop, random_crop=True, seed=args.seed)
    )
    calib_set = PairDataset(sources, stores, DatasetConfig.no_augmentation(crop=(160, 240)))
    eval_reserve_s = 0.30 * budget_s
    train_s = max(60.0, budget_s - (time.monotonic() - t0) - eval_reserve_s)
    if args.ann_checkpoint:
        from neurofeat.models.checkpoint import load_checkpoint
        from neurofeat.training.trainer import TrainResult

        loaded = load_checkpoint(args.ann_checkpoint)
        extra = loaded.extra or {}
        history = extra.get("history", {"epochs": [], "steps": []})
        epochs = int(extra.get("epoch", -1)) + 1
        result = TrainResult(loaded.model, Path(args.ann_checkpoint), epochs, history)
        stamp(f"skipped training: loaded {args.ann_checkpoint}")
    else:
        budget = f"{args.epochs} epochs" if args.epochs else f"up to {train_s:.0f} s"
        stamp(f"{len(dataset)} training pairs; training the ANN for {budget}")
        result = _train(train, TrainConfig, work, args, dataset, train_s)
    hist = result.history["epochs"]
    if hist:
        stamp(
            f"trained {result.epochs_done} epochs x <=10 steps; loss {hist[0]['total']:.3f} -> "
            f"{hist[-1]['total']:.3f} (det {hist[-1]['det']:.3f}, desc {hist[-1]['desc']:.3f}, "
            f"sem {hist[-1]['sem']:.3f})"
        )
    ann = result.model
    if args.export_weights:
        from neurofeat.models.checkpoint import read_checkpoint_info

        extra = {"epochs": result.epochs_done, "command": " ".join(sys.argv)}
        recipe = read_checkpoint_info(result.checkpoint)[1]  # what the trainer resolved
        path = save_checkpoint(
            args.export_weights, ann, model_name="ann", extra=extra, recipe=recipe
        )
        stamp(f"wrote the trained ANN's weights to {path}")
    snn = convert_to_snn(ann, calib_set.calibration_batches(8, batch_size=2))
    save_checkpoint(work / "snn.pt", snn, model_name="snn")
    stamp("converted to SNN and calibrated on 8 training views")

    cfg = EvalConfig(
        methods=("ann", "snn", "orb", "oracle"),
        crop=(160, 240),
        thresholds_deg=tuple(float(t) for t in range(1, args.max_threshold + 1)),
        require_all_thresholds=False,
        max_pairs_per_sequence=args.max_pairs,
        max_depth_ratio=1e4,
        ransac_draws=args.ransac_draws,
    )
    loaded = load_eval_models(("ann",), {"ann": str(result.checkpoint)})
    models = {"ann": loaded["ann"].model, "snn": snn}
    res = evaluate_sequences(test_dirs, cfg, models)
    if args.bootstrap:
        res.with_bootstrap(args.bootstrap, seed=args.seed, reference="ann")
    stamp("evaluated held-out sequences")
    print()
    print(res.format_table())
    s = res.summary.set_index("method")
    print()
    for tau in ("auc@5", "auc@10", "auc@20"):
        gap = 100 * (s.loc["ann", tau] - s.loc["snn", tau])
        above = all(s.loc[m, tau] > s.loc["orb", tau] for m in ("ann", "snn"))
        ci = ""
        if res.bootstrap is not None:  # the paired interval of SNN - ANN
            b = res.bootstrap.set_index("method").loc["snn"]
            t = tau[4:]
            lo, hi = 100 * b[f"diff@{t}_lo"], 100 * b[f"diff@{t}_hi"]
            ci = f", SNN - ANN 95 % interval [{lo:+.2f}, {hi:+.2f}]"
        print(
            f"{tau}: ANN-SNN gap {gap:+.2f} points{ci}; ANN and SNN above ORB: "
            f"{'yes' if above else 'no'}"
        )
    if args.perturbations:
        pcfg = EvalConfig(**{**cfg.__dict__, "methods": ("ann", "snn")})
        spread: dict[str, list] = {"ann": [], "snn": []}
        for draw in range(args.perturbations):
            pert = {m: _perturbed(models[m], draw) for m in ("ann", "snn")}
            summary = evaluate_sequences(test_dirs, pcfg, pert).summary.set_index("method")
            for m in ("ann", "snn"):
                spread[m].append(summary.loc[m])
        print(
            f"\nAUC [%] min / max over the run above + {args.perturbations} weight draws "
            "x(1 + 1e-6 N(0, 1)):"
        )
        for m in ("ann", "snn"):
            cells = []
            for tau in ("auc@5", "auc@10", "auc@20"):
                vals = [100 * row[tau] for row in spread[m]] + [100 * s.loc[m, tau]]
                cells.append(f"{tau} {min(vals):.2f} / {max(vals):.2f}")
            print(f"  {m}: " + ", ".join(cells))
    print(
        f"\n{len(dataset)} training pairs from {args.train} sequences, "
        f"{result.epochs_done} epochs, "
        f"held-out {args.test} sequences; thresholds 1..{args.max_threshold} deg (partial), "
        f"max_depth_ratio 1e4, RANSAC 1.0 px, crop 160x240; wall {time.monotonic() - t0:.0f} s"
    )
    if args.json:
        doc = res.to_dict()
        doc["training"] = {"epochs": result.epochs_done, "history": result.history["epochs"]}
        Path(args.json).write_text(json.dumps(doc, indent=1, default=float) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
