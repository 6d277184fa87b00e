"""Energy against pose AUC of the SNN conversions: ``--spiking paper`` / ``all`` x D, one run.

For a trained E-S2Feat ANN (``--ann``; default the shipped weights) and optional fine-tuned SNN
checkpoints (``--snn LABEL=CKPT``, e.g. from ``neurofeat train --finetune snn --spike-penalty``):

1. **Energy** as ``neurofeat energy --model snn --spiking MODE --levels D --resolution 160x240``
   prints it: strict ``operator`` counting, every category, bitplane, fp32-45nm, on the MCTS of
   the shipped sample at its last event, the SNN calibrated on four earlier surfaces of it (an
   SNN checkpoint keeps its own bounds). The ratio is to the ANN's energy on the same input.
2. **Pose AUC** on the held-out simulated protocol of ``benchmarks/pose.py`` (simulator seeds
   900.., 160x240, rotation thresholds 1..8 deg with partial references, RANSAC 1.0 px,
   ``max_depth_ratio`` 1e4), each SNN converted here calibrated on 8 training views (seeds
   100..105), as pose.py does.
   With ``--bootstrap N``: 95 % intervals of every AUC and of its paired difference to the
   ANN (``neurofeat.evaluation.bootstrap``); ``--perturb LABEL ...``: those variants again under
   3 draws of weights x (1 + 1e-6 N(0, 1)), with the share of spike counts that flip.
   ``--ransac-draws K``: every pair's pose by K seeded RANSAC runs (the AUC their mean; each
   draw's own AUC is kept too, as ``draws@T``), to tell RANSAC's chance from the network's.
3. With ``--realdata DIR``: synaptic operations per pixel of ``--real-variants`` and of every
   ``--snn`` checkpoint on every camera file there (240x320 centre crop, the MCTS at the last
   event; conversions calibrated on the file, checkpoints with their own bounds), beside the
   share of pixels with an event in the last 100 ms: does the work follow the events?

Usage::

    python benchmarks/spiking.py --workdir W [--ann CKPT] [--levels 4 8 16 32] \
        [--modes paper all] [--snn all-4-l0.1=CKPT ...] [--realdata ../shared/realdata] \
        [--json OUT.json] [--threads 2]

``--workdir`` holds the simulated test sequences and training labels (those of a pose.py run are
reused; missing ones are made).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

# Run as a script, this folder is sys.path[0]; benchmarks/neurons.py would shadow the package.
_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.curdir) != _HERE]

import torch  # noqa: E402

import energy  # noqa: E402

RES = (160, 240)
REAL_RES = (240, 320)


def _energy(model: torch.nn.Module, x: torch.Tensor) -> dict[str, float]:
    report = energy.profile(model, x)
    t = report.totals
    linear = report.layers[report.layers["category"] == "linear"]
    return {
        "mj": t["energy_pj"] / 1e9,
        "gsynops": t["synops"] / 1e9,
        "gmac_linear": float(linear["macs"].sum()) / 1e9,
    }


def _data(work: Path, n_train: int, n_test: int):
    from neurofeat.data import LabelStore, SimulatorConfig, simulate, write_ecd_sequence
    from neurofeat.training.dataset import DatasetConfig, PairDataset, SequenceSource, label_source

    sources, stores, tests = [], [], []
    for k in range(n_train):
        seed = 100 + k
        src = SequenceSource.from_simulated(
            simulate(SimulatorConfig(duration_s=1.0, seed=seed)), name=f"train_{seed}"
        )
        store = LabelStore(work / "labels" / f"train_{seed}")
        label_source(src, store)
        sources.append(src)
        stores.append(store)
    seed = 900
    while len(tests) < n_test:  # seeds 900.. whose motion gives pose pairs (some stay too still)
        root = work / "test" / f"test_{seed}"
        if not (root / "events.txt").is_file():
            write_ecd_sequence(simulate(SimulatorConfig(duration_s=1.0, seed=seed)), root)
        if _has_pairs(root):
            tests.append(root)
        seed += 1
    calib = PairDataset(sources, stores, DatasetConfig.no_augmentation(crop=RES))
    return calib.calibration_batches(8, batch_size=2), tests


def _has_pairs(root: Path) -> bool:
    """Whether a held-out sequence gives pairs under the protocol below (1..8 deg, partial)."""
    import numpy as np

    from neurofeat.evaluation import select_pairs

    poses = np.loadtxt(root / "groundtruth.txt", ndmin=2)
    pairs = select_pairs(poses, [float(t) for t in range(1, 9)], require_all_thresholds=False)
    return not pairs.empty and bool((poses[pairs["ref"].to_numpy(), 0] >= poses[0, 0] + 0.1).any())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--workdir", type=Path, required=True)
    parser.add_argument("--ann", default="shipped", help="ANN checkpoint (default: shipped)")
    parser.add_argument("--levels", type=int, nargs="+", default=[4, 8, 16, 32])
    parser.add_argument("--modes", nargs="+", default=["paper", "all"], choices=("paper", "all"))
    parser.add_argument("--snn", action="append", default=[], metavar="LABEL=CKPT")
    parser.add_argument("--train", type=int, default=6)
    parser.add_argument("--test", type=int, default=6)
    parser.add_argument("--max-pairs", type=int, default=20)
    parser.add_argument("--realdata", type=Path)
    parser.add_argument(
        "--real-variants",
        nargs="+",
        default=["paper-32", "all-4", "all-32"],
        metavar="LABEL",
        help="conversions measured on --realdata (default paper-32 all-4 all-32; every --snn "
        "checkpoint is measured too)",
    )
    parser.add_argument("--no-auc", action="store_true", help="energy (and real data) only")
    parser.add_argument(
        "--bootstrap", type=int, default=0, metavar="N",
        help="95 %% intervals of every AUC and of its paired difference to the ANN, N draws",
    )  # fmt: skip
    parser.add_argument(
        "--vs", default=None, metavar="LABEL",
        help="with --bootstrap: also the paired differences to this variant (e.g. paper-32, "
        "the conversion a fine-tune starts from), stored as vs@T, vs@T_lo, vs@T_hi",
    )  # fmt: skip
    parser.add_argument(
        "--perturb", nargs="+", default=[], metavar="LABEL",
        help="variants re-evaluated under 3 draws of weights x (1 + 1e-6 N(0, 1)): AUC spread "
        "and the share of spike counts that flip on the sample",
    )  # fmt: skip
    parser.add_argument(
        "--gated", action="store_true",
        help="the conversions run activity-gated (neurofeat.models.gating), labelled MODE-D-gated",
    )  # fmt: skip
    parser.add_argument(
        "--ransac-draws", type=int, default=1, metavar="K",
        help="RANSAC runs per pair, seeded 0..K-1; the AUC is their mean (default 1)",
    )  # fmt: skip
    parser.add_argument(
        "--no-conversion-auc", action="store_true",
        help="the pose AUC of the ANN and the --snn checkpoints only (the conversions' energy "
        "and real-data rows stay)",
    )  # fmt: skip
    parser.add_argument(
        "--ann-pairs", type=Path, metavar="CSV",
        help="the ANN's per-pair table: read from CSV if it exists (same test set, pairs and "
        "RANSAC draws, checked), else evaluated and written there, so that later runs against "
        "the same ANN skip its evaluation",
    )  # fmt: skip
    parser.add_argument("--json", type=Path)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)

    from neurofeat.evaluation import EvalConfig, evaluate_sequences, mean_pose_auc, pose_auc
    from neurofeat.input.sample import load_sample
    from neurofeat.models import convert_to_snn, load_model

    t0 = time.monotonic()
    args.workdir.mkdir(parents=True, exist_ok=True)
    rec = load_sample()
    x = torch.from_numpy(rec.surface(rec.t_range_us[1], RES))[None]
    ann = load_model("ann", args.ann).model
    calib, tests = (None, []) if args.no_auc else _data(args.workdir, args.train, args.test)
    cfg = EvalConfig(
        methods=("ann",),
        crop=RES,
        thresholds_deg=tuple(float(t) for t in range(1, 9)),
        require_all_thresholds=False,
        max_pairs_per_sequence=args.max_pairs,
        max_depth_ratio=1e4,
        ransac_draws=args.ransac_draws,
    )

    pair_tables = []

    def auc(name: str, model: torch.nn.Module, label: str | None = None) -> dict[str, float]:
        if args.no_auc:
            return {}
        stored = args.ann_pairs if label == "ann" else None
        if stored is not None and stored.is_file():
            pairs = _stored_pairs(stored, tests, args.ransac_draws)
        else:
            c = EvalConfig(**{**cfg.__dict__, "methods": (name,)})
            pairs = evaluate_sequences(tests, c, {name: model}).pairs
            if stored is not None:
                pairs.to_csv(stored, index=False)
        if label is not None:
            pair_tables.append(pairs.assign(method=label))
        aucs = mean_pose_auc(pairs)
        out = {f"auc@{t:g}": 100 * v for t, v in aucs.items()}
        if args.ransac_draws > 1:  # each RANSAC draw's own AUC
            for t in (5.0, 10.0, 20.0):
                out[f"draws@{t:g}"] = [
                    100 * pose_auc(g["rotation_error_deg"].to_numpy(), [t])[t]
                    for _, g in pairs.groupby("ransac_draw")
                ]
        return out

    rows = [{"label": "ann", "mode": "-", "D": None, **_energy(ann, x), **auc("ann", ann, "ann")}]
    ann_mj = rows[0]["mj"]
    print(f"[{time.monotonic() - t0:6.0f} s] ann: {rows[0]}", flush=True)
    variants: list[tuple[str, str, int | None, object]] = []
    suffix = "-gated" if args.gated else ""
    for mode in args.modes:
        for D in args.levels:
            variants.append((f"{mode}-{D}{suffix}", mode, D, None))
    for spec in args.snn:
        label, _, path = spec.partition("=")
        variants.append((label, "checkpoint", None, path))
    for label, mode, D, path in variants:
        if path is None:
            prof = load_model(
                "snn", recording=rec, resolution=RES, weights=args.ann, D=D, sites=mode,
                gated=args.gated,
            ).model  # fmt: skip
            ev = None
            if not (args.no_auc or args.no_conversion_auc):
                ev = load_model("snn", args.ann, calibrate_on=calib, D=D, sites=mode,
                                gated=args.gated).model if args.gated else convert_to_snn(
                    ann, calib, D=D, sites=mode)  # fmt: skip
        else:
            recipe = _recipe_of(path)
            stored = load_model("snn", path, sites=recipe.sites).model
            prof = ev = stored
            mode, D = recipe.sites, recipe.D
        row = {"label": label, "mode": mode, "D": D, **_energy(prof, x)}
        if path is not None:
            row["recipe"] = {k: getattr(recipe, k) for k in (
                "desc_similarity", "teacher", "distill_weight", "spike_penalty",
                "calibration_method")}  # fmt: skip
        row["ratio"] = row["mj"] / ann_mj
        if ev is not None:
            row.update(auc("snn", ev, label))
            if label in args.perturb:
                row.update(_robustness(ev, x, lambda m: auc("snn", m)))
        rows.append(row)
        print(f"[{time.monotonic() - t0:6.0f} s] {label}: {row}", flush=True)

    if args.bootstrap and pair_tables:
        import pandas as pd

        from neurofeat.evaluation.bootstrap import bootstrap_auc, format_bootstrap

        boot = bootstrap_auc(pd.concat(pair_tables), args.bootstrap, reference="ann")
        print(format_bootstrap(boot))
        by_label = boot.set_index("method")
        for r in rows:
            if r["label"] not in by_label.index:  # --no-conversion-auc
                continue
            for k, v in by_label.loc[r["label"]].items():
                if str(k).endswith(("_lo", "_hi")) or str(k).startswith("diff@"):
                    r[k] = 100 * float(v)
            r["pairs"] = int(by_label.loc[r["label"], "pairs"])
        if args.vs:
            vs = bootstrap_auc(pd.concat(pair_tables), args.bootstrap, reference=args.vs)
            print(format_bootstrap(vs))
            by_vs = vs.set_index("method")
            for r in [r for r in rows if r["label"] in by_vs.index]:
                for k, v in by_vs.loc[r["label"]].items():
                    if str(k).startswith("diff@"):
                        r["vs" + str(k)[4:]] = 100 * float(v)
                r["vs"] = args.vs
    real = []
    if args.realdata:
        real = _real(args.realdata, args, variants)
    print()
    print(f"ANN {ann_mj:.3f} mJ at {RES[0]}x{RES[1]} (sample, operator recipe, all categories)")
    head = f"{'variant':<18}{'mode':>7}{'D':>4}{'mJ':>8}{'SNN/ANN':>9}{'Gsynop':>8}{'GMAC':>7}"
    head += "" if args.no_auc else f"{'AUC@5':>8}{'AUC@10':>8}{'AUC@20':>8}{'dAUC20':>8}"
    print(head)
    for r in rows:
        line = (
            f"{r['label']:<18}{r['mode']:>7}{r['D'] or '-':>4}{r['mj']:>8.3f}"
            f"{r.get('ratio', 1.0):>9.3f}{r['gsynops']:>8.3f}{r['gmac_linear']:>7.3f}"
        )
        if "auc@20" in r:
            d20 = r["auc@20"] - rows[0]["auc@20"]
            line += f"{r['auc@5']:>8.2f}{r['auc@10']:>8.2f}{r['auc@20']:>8.2f}{d20:>+8.2f}"
        print(line)
    if real:
        print(f"\nreal recordings, {REAL_RES[0]}x{REAL_RES[1]} crop: synops per pixel")
        for r in real:
            print(f"  {r}")
    print(f"\nwall {time.monotonic() - t0:.0f} s")
    if args.json:
        args.json.write_text(json.dumps({"rows": rows, "real": real}, indent=1) + "\n")
    return 0


def _stored_pairs(path: Path, tests: list, draws: int):
    """The ANN's per-pair table from ``--ann-pairs``, refused unless it was scored on these
    test sequences with this many RANSAC draws."""
    import pandas as pd

    pairs = pd.read_csv(path)
    names = sorted({Path(t).name for t in tests})
    if sorted(pairs["sequence"].unique()) != names:
        sys.exit(f"{path}: scored on other sequences than the {len(names)} test sequences here")
    if pairs["ransac_draw"].nunique() != draws:
        sys.exit(f"{path}: {pairs['ransac_draw'].nunique()} RANSAC draws, not {draws}")
    return pairs


def _perturbed(model: torch.nn.Module, draw: int, rel: float = 1e-6) -> torch.nn.Module:
    from neurofeat.evaluation.bootstrap import perturbed_weights

    return perturbed_weights(model, draw, rel)


def _spike_outputs(model: torch.nn.Module, x: torch.Tensor) -> list[torch.Tensor]:
    """Every spiking neuron's output on ``x`` (SpikingJelly memory modules)."""
    from spikingjelly.activation_based import base, functional

    outs: list[torch.Tensor] = []
    hooks = [m.register_forward_hook(lambda _m, _i, o: outs.append(o.detach().clone()))
             for m in model.modules() if isinstance(m, base.MemoryModule)]  # fmt: skip
    try:
        functional.reset_net(model)
        with torch.no_grad():
            model.eval()(x)
    finally:
        for h in hooks:
            h.remove()
    return outs


def _robustness(model: torch.nn.Module, x: torch.Tensor, auc, draws: int = 3) -> dict:
    """AUC under ``draws`` weight perturbations of 1e-6, and the share of neuron outputs (on the
    sample) whose spike count differs from the unperturbed model's."""
    base = _spike_outputs(model, x)
    total = sum(o.numel() for o in base)
    out: dict = {"perturbed": []}
    for d in range(draws):
        pert = _perturbed(model, d)
        flips = sum(int((a != b).sum()) for a, b in zip(base, _spike_outputs(pert, x),
                                                          strict=True))  # fmt: skip
        out["perturbed"].append({"draw": d, **auc(pert), "flipped": flips / total})
    return out


def _recipe_of(path: str):
    """The fine-tuned checkpoint's recipe by the trainer's one rule (neurofeat.training.recipe):
    what it records, else the defaults (an old checkpoint without a recipe)."""
    from neurofeat.training.recipe import Recipe, resolve_recipe, stored_recipe

    stored, source = stored_recipe(path)
    return resolve_recipe(Recipe(), stored, source=source, snn=True).recipe


def _sites_of(path: str) -> str:
    return _recipe_of(path).sites


def _real(folder: Path, args: argparse.Namespace, variants) -> list[dict[str, object]]:
    from neurofeat.data.camera import CAMERA_FORMATS
    from neurofeat.input.recording import load_recording
    from neurofeat.models import load_model

    out = []
    files = sorted(p for p in folder.glob("*") if p.suffix.lower() in CAMERA_FORMATS)
    for path in files:
        rec = load_recording(path)
        surface = torch.from_numpy(rec.surface(rec.t_range_us[1], REAL_RES))[None]
        row: dict[str, object] = {
            "file": path.name,
            "event_pixels": float((surface[0] > 0).any(0).float().mean()),
        }
        for label, mode, D, ckpt in variants:
            if ckpt is None and label not in args.real_variants:
                continue
            if ckpt is None:
                model = load_model(
                    "snn", recording=rec, resolution=REAL_RES, weights=args.ann, D=D, sites=mode,
                    gated=args.gated,
                ).model  # fmt: skip
            else:  # fine-tuned: its own bounds, as trained
                model = load_model("snn", ckpt, sites=_sites_of(ckpt)).model
            synops = energy.profile(model, surface).totals["synops"]
            row[label] = synops / (REAL_RES[0] * REAL_RES[1])
        out.append(row)
        print(f"  {row}", flush=True)
    return out


if __name__ == "__main__":
    sys.exit(main())
