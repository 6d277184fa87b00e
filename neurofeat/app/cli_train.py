"""The ``neurofeat train`` subcommand (a thin layer over the library).

``register(subparsers)`` adds it to an ``argparse`` subparsers object; the parser sets ``func``
to its handler, called as ``args.func(args)``. The handler raises ``ValueError`` /
``FileNotFoundError`` with a one-line message for bad arguments or files (the main entry point
turns them into exit code 2).

``train`` runs the trainer (:func:`neurofeat.training.train`) on ECD or EDS folders (layout
detected) and/or freshly simulated sequences, labelled by the weight-free labeller unless labels
already exist in the label store; or on SuperEvent's prepared data (any folder at or under a
SEQUENCE with ``time_surfaces/`` and ``sg_matches/``; of a data root, its ``train/`` split),
SuperGlue's matches as the labels (:class:`neurofeat.training.PreparedPairDataset`). ``eval``
lives in :mod:`neurofeat.app.cli_eval`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from neurofeat.app.options import (
    WEIGHTS_METAVAR,
    add_memory_option,
    add_progress_option,
    add_renamed,
    add_spiking_options,
    network_size,
    non_negative_int,
    positive_int,
    positive_seconds,
    seed,
    size_hw,
    train_config,
)
from neurofeat.models.names import (
    DEFAULT_WEIGHTS,
    RANDOM_WEIGHTS,
    SHIPPED_GATED_WEIGHTS,
    SHIPPED_WEIGHTS,
)

__all__ = ["cmd_train", "holds_prepared", "register", "sort_sequences"]


def register(subparsers: Any) -> None:
    """Add the ``train`` subcommand to ``subparsers`` (from ``add_subparsers``)."""
    t = subparsers.add_parser(
        "train",
        help="train the ANN, fine-tune or convert the SNN",
        description="Train on ECD or EDS sequences and/or simulated ones (Adam, "
        "L_det + 10 L_desc + L_sem), a checkpoint each epoch, --resume continues exactly.",
    )
    t.add_argument(
        "sequences", nargs="*", metavar="SEQUENCE",
        help="sequence folders, ECD or EDS layout (detected from their files), or SuperEvent "
        "prepared data (folders with time_surfaces/ and sg_matches/, at or under SEQUENCE; a "
        "data root trains on its train/ split)",
    )  # fmt: skip
    t.add_argument("--out", required=True, metavar="DIR", help="checkpoint, logs and plot go here")
    t.add_argument(
        "--simulate", type=non_negative_int, default=0, metavar="N",
        help="also train on N simulated sequences (seeds --sim-seed, --sim-seed+1, ...)",
    )  # fmt: skip
    t.add_argument("--sim-seed", type=int, default=100, help="first simulator seed")
    t.add_argument(
        "--sim-scenes", choices=("dense", "sparse", "mixed"), default="dense",
        help="simulated scenes: dense (textures everywhere), sparse (plain facades and floor, "
        "one or two photo boards: 5-27 %% of the pixels fire, as on real recordings), or mixed "
        "(every second sequence sparse)",
    )  # fmt: skip
    t.add_argument("--sim-duration", type=positive_seconds, default=1.0, help="simulated seconds")
    t.add_argument(
        "--labels", metavar="DIR",
        help="label stores, one subfolder per sequence name (default OUT/labels); missing "
        "labels are made with the built-in labeller",
    )  # fmt: skip
    t.add_argument(
        "--sensor-size", dest="sensor_hw", type=size_hw, default=(180, 240), metavar="HxW",
        help="sensor of the ECD-layout folders, height x width; EDS folders take "
        "theirs from the calibration",
    )  # fmt: skip
    add_renamed(
        t, "--camera-calibration", "--calibration", metavar="FILE",
        help="EDS Kalibr camchain for every EDS folder (default: calib.yaml / camchain*.yaml "
        "in the folder or its parent)",
    )  # fmt: skip
    t.add_argument(
        "--model", choices=("ann", "superevent", "snn"), default="ann",
        help="network to train (default: ann; the other commands default to snn, which train "
        "reaches by fine-tuning an ANN: --finetune snn)",
    )  # fmt: skip
    t.add_argument(
        "--finetune", choices=("snn",), metavar="snn",
        help="fine-tune the SNN through its surrogate gradients (the same as --model snn; "
        "default: train --model as it is)",
    )  # fmt: skip
    add_spiking_options(t, inherit=True)
    t.add_argument(
        "--gated", action="store_true", default=None,
        help="train the activity-gated network (positions without recent events send nothing; "
        "recorded in the checkpoint, which then loads gated; default: as the starting "
        "checkpoint, else off)",
    )  # fmt: skip
    t.add_argument(
        "--gate-threshold", type=float, default=None, metavar="F",
        help="with --gated: a cell below the input's resolution is active where more than this "
        "share of its pixels is (at 1/2 resolution 0.2 means any pixel of its 2x2, 0.3 two; "
        "default: the starting checkpoint's, else 0.2)",
    )  # fmt: skip
    t.add_argument(
        "--spike-penalty", type=float, default=None, metavar="LAMBDA",
        help="SNN fine-tuning: add LAMBDA x the mean absolute spike count per neuron to the "
        "loss, so that fewer spikes fire (default: the starting checkpoint's, else 0: off)",
    )  # fmt: skip
    t.add_argument(
        "--spike-penalty-at", choices=("all", "active", "inactive"), default=None,
        help="SNN fine-tuning: where --spike-penalty counts spikes: at all positions, only where "
        "the input's activity gate is open (the fair count of a --gated network) or only where it "
        "is closed (a loss on spikes where nothing happened, the alternative to gating; "
        "default: the starting checkpoint's, else all)",
    )  # fmt: skip
    t.add_argument(
        "--event-free-weight", type=float, default=None, metavar="W",
        help="SNN fine-tuning: add W x the keypoint probability on event-free pixels (no event "
        "in the 5x5 patch, the rule of neurofeat detect) to the loss, so that the network "
        "itself keeps keypoints off them (default: the starting checkpoint's, else 0: off)",
    )  # fmt: skip
    t.add_argument(
        "--teacher", metavar="shipped|PATH", default=None,
        help="SNN fine-tuning: distil from this frozen ANN, shipped or an ANN checkpoint of the "
        "student's architecture (detector KL, descriptor cosine, semantic KL; default: none, "
        "labels only)",
    )  # fmt: skip
    t.add_argument(
        "--distill-weight", type=float, default=None, metavar="W",
        help="with --teacher: weight of the distillation loss (default: the starting "
        "checkpoint's, else 1)",
    )  # fmt: skip
    t.add_argument(
        "--label-weight", type=float, default=None, metavar="W",
        help="with --teacher: weight of the label loss, 0 = distillation only (default: the "
        "starting checkpoint's, else 1)",
    )  # fmt: skip
    t.add_argument(
        "--bound-method", choices=("max", "percentile", "mse"), default=None,
        help="how the converted SNN's neuron bounds are set on the training views: max, "
        "percentile (99.99th), mse (each MSF bound that brings its output closest to the "
        "ANN's); default: the starting checkpoint's, else max",
    )  # fmt: skip
    t.add_argument(
        "--desc-similarity", choices=("cosine", "superevent"), default=None,
        help="descriptor hinge on cosines (SuperPoint) or on SuperEvent's: clamped at 0, "
        "L2-normalised over rows, then columns (default: what the starting checkpoint was "
        "trained with, else cosine; the shipped weights: superevent)",
    )  # fmt: skip
    t.add_argument(
        "--init", metavar=WEIGHTS_METAVAR, default=DEFAULT_WEIGHTS,
        help="weights to start from: shipped (default: the trained E-S2Feat ANN that ships with "
        "neurofeat; SuperEvent: seeded random), shipped-gated (snn: the gated SNN that ships), "
        "random (seeded by --seed), or a checkpoint (snn: an SNN, or the ANN to convert)",
    )  # fmt: skip
    t.add_argument("--epochs", type=non_negative_int, default=10, help="0 with --model snn: "
                   "convert + calibrate only")  # fmt: skip
    t.add_argument("--batch-size", type=positive_int, default=4, help="pairs per step (4)")
    t.add_argument("--lr", type=float, default=1e-3, help="Adam learning rate (1e-3)")
    t.add_argument("--seed", type=seed, default=0, help="seed of weights, crops and batches")
    t.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
    add_memory_option(t)
    t.add_argument(
        "--overwrite",
        action="store_true",
        help="start afresh in an --out that already holds a run (refused otherwise)",
    )
    add_renamed(
        t, "--resolution", "--crop", type=network_size, metavar="HxW",
        help="training crop, multiples of 40 (default: the starting checkpoint's, else the "
        "largest that fits; the shipped weights: 80x120)",
    )  # fmt: skip
    t.add_argument(
        "--random-crop", action=argparse.BooleanOptionalAction, default=None,
        help="random instead of centred crops (default: the starting checkpoint's, else "
        "centred; the shipped weights: random)",
    )  # fmt: skip
    t.add_argument("--no-augment", action="store_true", help="no homography, no event noise")
    t.add_argument(
        "--max-steps-per-epoch", type=positive_int, metavar="N",
        help="end each epoch after N steps (default: one pass over the pairs)",
    )  # fmt: skip
    t.add_argument(
        "--time-budget",
        type=float,
        metavar="MIN",
        help="stop after MIN minutes (default: no limit)",
    )
    t.add_argument("--workers", type=non_negative_int, default=0, help="DataLoader workers")
    t.add_argument("--device", default="cpu", help="cpu, cuda, cuda:N or auto")
    add_progress_option(t)
    t.add_argument(
        "--val-pairs", type=non_negative_int, default=0, metavar="N",
        help="hold the last N pairs out of training and log their loss after every epoch "
        "(log.json, loss.png, TensorBoard; 0: none)",
    )  # fmt: skip
    t.add_argument(
        "--tensorboard", action="store_true",
        help="also log every step and epoch to OUT/tensorboard (TensorBoard's SummaryWriter; "
        "pip install 'neurofeat[tensorboard]'); OUT/steps.csv has every step either way "
        "(default: steps.csv only)",
    )  # fmt: skip
    t.set_defaults(func=cmd_train)


# --------------------------------------------------------------------------- handlers


def cmd_train(args: argparse.Namespace) -> None:
    """Handler of ``neurofeat train``."""
    from neurofeat.data import UnsupportedSequenceError, detect_layout
    from neurofeat.training.runlock import check_run_folder, run_lock
    from neurofeat.training.trainer import TrainConfig

    if not args.sequences and args.simulate == 0:
        raise ValueError("nothing to train on: give SEQUENCE folders and/or --simulate N")
    if args.simulate:
        from neurofeat.data import SimulatorConfig
        from neurofeat.input.memory import check_memory, simulation_bytes

        sim = SimulatorConfig()
        check_memory(
            args.simulate * simulation_bytes(sim.height, sim.width, args.sim_duration),
            f"--simulate {args.simulate} --sim-duration {args.sim_duration:g} "
            f"({sim.height}x{sim.width} sensor)",
        )
    if args.time_budget is not None and not args.time_budget > 0:
        raise ValueError(f"--time-budget must be > 0 minutes, got {args.time_budget}")
    prepared, folders = sort_sequences(args.sequences, "train")
    if prepared and (folders or args.simulate):
        raise ValueError(
            "train takes SuperEvent prepared data, or ECD/EDS folders and --simulate, not both "
            f"in one run (prepared: {prepared[0].folder}; other: "
            f"{folders[0] if folders else '--simulate'})"
        )
    for seq in folders:
        layout = detect_layout(seq)
        if layout not in ("ecd", "eds"):
            raise UnsupportedSequenceError(
                f"{seq} is a {'TUM-VIE' if layout == 'tumvie' else 'DSEC'} sequence: its frames "
                "come from separate cameras, so frame labels do not fit its events; train takes "
                "ECD or EDS folders"
            )
    if args.calibration and not Path(args.calibration).is_file():
        raise FileNotFoundError(f"--camera-calibration file not found: {args.calibration}")
    if args.init == SHIPPED_GATED_WEIGHTS:  # the shipped gated SNN is a checkpoint in the package
        from neurofeat.models.loading import shipped_gated_snn_path

        args.init = str(shipped_gated_snn_path())
    if args.init not in (SHIPPED_WEIGHTS, RANDOM_WEIGHTS) and not Path(args.init).is_file():
        raise FileNotFoundError(f"--init checkpoint not found: {args.init}")
    if args.init not in (SHIPPED_WEIGHTS, RANDOM_WEIGHTS):
        from neurofeat.models.checkpoint import load_checkpoint

        load_checkpoint(args.init)  # a corrupt file is refused before labelling, not after
    if args.finetune and args.model not in ("ann", "snn"):
        raise ValueError(f"--finetune snn and --model {args.model} contradict each other")
    snn = bool(args.finetune) or args.model == "snn"
    if args.teacher is not None and not snn:
        raise ValueError(
            f"--teacher {args.teacher} distils an SNN; --model {args.model} is not one (add "
            "--finetune snn)"
        )
    for flag, value in (("--distill-weight", args.distill_weight),
                        ("--label-weight", args.label_weight)):  # fmt: skip
        if value is not None and args.teacher is None:
            raise ValueError(f"{flag} {value:g} weighs labels against a teacher: add --teacher")
    if args.teacher not in (None, SHIPPED_WEIGHTS) and not Path(args.teacher).is_file():
        raise FileNotFoundError(f"--teacher checkpoint not found: {args.teacher}")
    from neurofeat.training.recipe import resolve_config

    config = train_config(
        TrainConfig,
        out_dir=args.out,
        model="snn" if args.finetune else args.model,
        init_checkpoint=args.init,
        epochs=args.epochs,
        batch_size=args.batch_size,
        lr=args.lr,
        seed=args.seed,
        resume=args.resume,
        max_steps_per_epoch=args.max_steps_per_epoch,
        time_budget_s=None if args.time_budget is None else 60.0 * args.time_budget,
        num_workers=args.workers,
        progress=not args.no_progress,
        tensorboard=args.tensorboard,
        val_pairs=args.val_pairs,
        device=args.device,
        D=args.levels,
        sites=args.spiking,
        spike_penalty=args.spike_penalty,
        spike_penalty_at=args.spike_penalty_at,
        event_free_weight=args.event_free_weight,
        desc_similarity=args.desc_similarity,
        overwrite=args.overwrite,
        teacher=args.teacher,
        label_weight=args.label_weight,
        distill_weight=args.distill_weight,
        calibration_method=args.bound_method,
        gated=args.gated,
        gate_threshold=args.gate_threshold,
    )
    check_run_folder(config.checkpoint_path, resume=args.resume, overwrite=args.overwrite)
    # The crop is the dataset's: resolved here (from the checkpoint's recipe where not given),
    # the rest again, with the notes said, when training starts.
    recipe = resolve_config(config, args.crop, args.random_crop)[1].recipe
    args.crop, args.random_crop = recipe.crop, bool(recipe.random_crop)
    with run_lock(args.out):  # labelling and training: one run per folder at a time
        _label_and_train(args, config, prepared, folders)


def _label_and_train(args: argparse.Namespace, config: Any, prepared: list, folders: list) -> None:
    from neurofeat.data import LabelStore, SimulatorConfig, simulate
    from neurofeat.training.dataset import DatasetConfig, PairDataset, SequenceSource, label_source
    from neurofeat.training.prepared import PreparedPairDataset

    dcfg = (
        DatasetConfig.no_augmentation(crop=args.crop, seed=args.seed)
        if args.no_augment
        else DatasetConfig(crop=args.crop, random_crop=args.random_crop, seed=args.seed)
    )
    if prepared:
        if args.labels:
            raise ValueError("--labels: prepared data brings its labels (sg_matches/)")
        dataset: PairDataset | PreparedPairDataset = PreparedPairDataset(prepared, dcfg)
        print(
            f"SuperEvent prepared data: {len(prepared)} sequence(s), {len(dataset)} SuperGlue "
            f"pairs, crop {dataset.crop[0]}x{dataset.crop[1]}; labels: SuperGlue's keypoints "
            "and matches",
            file=sys.stderr,
        )
        _train_and_report(config, dataset)
        return
    label_root = Path(args.labels) if args.labels else Path(args.out) / "labels"
    sources = [
        SequenceSource.from_folder(s, ecd_sensor_hw=args.sensor_hw, calibration=args.calibration)
        for s in folders
    ]
    for k in range(args.simulate):
        seed = args.sim_seed + k
        sparse = args.sim_scenes == "sparse" or (args.sim_scenes == "mixed" and k % 2 == 1)
        seq = simulate(SimulatorConfig(duration_s=args.sim_duration, seed=seed, sparse=sparse))
        name = f"sim_sparse_{seed}" if sparse else f"sim_{seed}"
        sources.append(SequenceSource.from_simulated(seq, name=name))
    names = [s.name for s in sources]
    if len(set(names)) != len(names):
        raise ValueError(f"sequence names must be unique (they name the label folders): {names}")
    stores = []
    for src in sources:
        store = LabelStore(label_root / src.name, image_hw=(src.height, src.width))
        counts = label_source(src, store)
        if counts:
            print(f"labelled {src.name}: {counts} -> {store.root}", file=sys.stderr)
        elif store.read_manifest() is None:
            print(f"{src.name}: using the labels in {store.root} as they are (made elsewhere: "
                  "no manifest.json)", file=sys.stderr)  # fmt: skip
        stores.append(store)
    _train_and_report(config, PairDataset(sources, stores, dcfg))


def _train_and_report(config: Any, dataset: Any) -> None:
    from neurofeat.training.trainer import train

    result = train(config, dataset)
    if result.checkpoint is not None:
        last = result.history["epochs"][-1] if result.history["epochs"] else None
        loss = f", last epoch loss {last['total']:.4f}" if last else ""
        print(
            f"{config.model}: {result.epochs_done} epochs on {len(dataset)} pairs{loss}; "
            f"started from {result.init_weights}; checkpoint {result.checkpoint}"
            + (" (stopped by the time budget)" if result.stopped_by_budget else "")
        )


def sort_sequences(paths: list[str], split: str) -> tuple[list[Any], list[str]]:
    """``(prepared sequences, other folders)`` of the SEQUENCE arguments: a folder that no
    dataset layout recognises but that holds SuperEvent prepared data (at or under it; of a
    data root, only ``split``) gives its prepared sequences."""
    from neurofeat.data import DatasetFormatError, detect_layout
    from neurofeat.data.prepared import PreparedSequence, find_prepared_sequences

    prepared: list[PreparedSequence] = []
    folders: list[str] = []
    for path in paths:
        if not Path(path).is_dir():
            raise FileNotFoundError(f"sequence folder not found: {path}")
        if not holds_prepared(path):
            folders.append(path)
            continue
        try:
            detect_layout(path)
        except DatasetFormatError:
            found = list(find_prepared_sequences(path, split))
            if not found:
                raise DatasetFormatError(
                    f"{path}: no SuperEvent prepared sequence (time_surfaces/ and sg_matches/) "
                    f"at or under it" + (f" in its {split}/ split" if (Path(path) / split).is_dir()
                                         else "")
                ) from None  # fmt: skip
            prepared.extend(found)
        else:
            folders.append(path)
    return prepared, folders


def holds_prepared(path: str | Path) -> bool:
    """Whether SuperEvent prepared data lies at or under ``path``."""
    from neurofeat.data.prepared import is_prepared_sequence

    root = Path(path)
    return is_prepared_sequence(root) or any(p.is_dir() for p in root.rglob("sg_matches"))
