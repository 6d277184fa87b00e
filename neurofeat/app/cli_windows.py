"""``neurofeat energy`` / ``firing-rates`` along a recording: ``--every 50ms`` or ``--windows N``.

The surfaces are streamed in time order (:func:`neurofeat.input.timeline.stream_surfaces`), the
network is built and its SNN calibrated once, and :func:`energy.profile_many` profiles each
surface; the report gives the mean, standard deviation and 95 % interval of every total and of
every layer's energy, synaptic operations, MACs and firing rate, and one row per window (time
from the first event, the active-pixel fraction, the totals). Under ``torchrun`` each rank
profiles its share of the windows (``energy.profile_many``) and rank 0 writes the report.
"""

from __future__ import annotations

import argparse
import json
import sys
from types import SimpleNamespace
from typing import Any

from neurofeat.app.options import UsageError, emit

__all__ = ["add_window_options", "over_data", "over_time"]


def add_window_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "data", nargs="*", metavar="DATA",
        help="data set folders, as eval takes them (ECD, EDS, TUM-VIE sequences; SuperEvent "
        "prepared data, every time surface): profile their surfaces instead of --events "
        "(default: none, --events or the sample)",
    )  # fmt: skip
    group = p.add_mutually_exclusive_group()
    group.add_argument(
        "--every",
        metavar="DURATION",
        help="profile the surface every DURATION along the recording (50ms, 0.1s, 500us), from "
        "100 ms after its first event to its last; report mean, std and 95 %% interval "
        "(default: one surface, at the last event)",
    )
    group.add_argument(
        "--windows",
        type=int,
        metavar="N",
        help="profile N surfaces evenly spaced along the recording (default: one, at the last "
        "event)",
    )


def _times(args: argparse.Namespace, t_first: int, t_last: int) -> list[int]:
    from neurofeat.input.timeline import parse_duration, window_times

    try:
        if args.every is not None:
            return window_times(t_first, t_last, every_us=parse_duration(args.every))
        if args.windows < 1:
            raise ValueError(f"--windows {args.windows}: expected a positive count")
        return window_times(t_first, t_last, count=args.windows)
    except ValueError as err:
        raise UsageError(str(err)) from None


def over_time(args: argparse.Namespace, command: str) -> None:
    """The windowed ``energy`` (``command="energy"``) or ``firing-rates`` report."""
    import torch

    from neurofeat.app.inputs import (
        check_request_memory,
        event_stream,
        open_events,
        prepare_network,
        recording,
        resolution,
    )
    from neurofeat.app.options import check_outputs, check_plot_path, since_start
    from neurofeat.app.reports import document_header
    from neurofeat.input.timeline import stream_surfaces

    check_outputs(args.out, args.plot)
    check_plot_path(args.plot)
    opened = open_events(args)  # one source: its scan serves the stream and the calibration
    chunks, sensor_hw, t_first, t_last, source = event_stream(args, opened)
    times = _times(args, t_first, t_last)
    sensor = SimpleNamespace(height=sensor_hw[0], width=sensor_hw[1])
    args.resolution = res = resolution(args, sensor)
    model_name = "snn" if command == "firing-rates" else args.model
    rec = recording(args, source=opened) if model_name == "snn" else None  # calibration
    check_request_memory(args, model_name, rec, res)
    prepared = prepare_network(args, model_name, rec, res)
    stream = stream_surfaces(chunks(max(times[0] - 100_000, t_first), times[-1] + 1),
                             times, sensor_hw, res)  # fmt: skip
    items = (
        (torch.from_numpy(s)[None], {"time_s": (t - t_first) / 1e6, "active_fraction": a})
        for t, s, a in stream
    )
    options = _profile_options(args) if command == "energy" else {}
    many = _profile_ranks(prepared.model, items, options, f"{command} windows", len(times))
    if many is None:  # a rank other than 0: rank 0 writes the report
        return
    every = args.every if args.every is not None else f"{args.windows} windows"
    span = f"{since_start(times[0], t_first)} to {since_start(times[-1], t_first)}"
    head = document_header(command, prepared, res, f"MCTS of {source}, {len(times)} surfaces "
                           f"({every}) from {span} after its first event")  # fmt: skip
    doc = {**head, "windows": {"every": args.every, "count": len(times)}, **many.to_dict(),
           "correlation_energy_active": many.correlation("active_fraction")}  # fmt: skip
    if args.plot:
        _plot(many, args, prepared.name)
    if args.format == "json":
        emit(json.dumps(doc, indent=1, default=float) + "\n", args.out)
    elif args.format == "csv":
        emit(many.rows.to_csv(index=False), args.out)
    else:
        emit(_text(many, doc, command, args), args.out)


def _profile_ranks(model: Any, items: Any, options: dict, desc: str, total: int | None) -> Any:
    """:func:`energy.profile_many` of ``items``, in a gloo process group under ``torchrun`` (the
    profile runs on the CPU, whatever the node has); the report on rank 0, None elsewhere. A
    rank's failure is every rank's one-line error."""
    import energy
    from neurofeat._progress import bar
    from neurofeat.training.distributed import cleanup_distributed, init_distributed

    ctx = init_distributed("gloo")
    try:
        shown = bar(items, desc=desc, total=total, unit="surface") if ctx.is_main else items
        try:
            many = energy.profile_many(model, shown, **options)
        except RuntimeError as err:
            raise UsageError(str(err)) from None
    finally:
        cleanup_distributed(ctx)
    return many if ctx.is_main else None


def _profile_options(args: argparse.Namespace) -> dict[str, Any]:
    import energy
    from neurofeat.app.options import included_categories

    costs = energy.get_costs(args.preset)
    if args.sram:
        costs = energy.with_sram(costs, args.sram)
    recipe = args.recipe
    if recipe == "all":
        raise UsageError("--recipe all compares recipes on one surface; not with --every/--windows")
    return {
        "convention": args.convention, "costs": costs, "memory": args.memory or bool(args.sram),
        "recipe": recipe, "spike_detection": args.spike_detection,
        "include": included_categories(args), "spike_inputs": args.spike_inputs,
    }  # fmt: skip


def _text(many: Any, doc: dict[str, Any], command: str, args: argparse.Namespace) -> str:
    totals = many.totals().set_index("total")
    lines = [
        f"# {doc['model']}, {doc['weights']['note'].split(' (')[0]}",
        f"# input: {doc['input']}",
    ]
    t = totals.loc["energy_mj"]
    lines.append(
        f"MEAN {doc['model']} @ {args.resolution[0]}x{args.resolution[1]} over {many.count} "
        f"windows: {t['mean']:.4f} mJ (std {t['std']:.4f}, 95 % interval of the mean "
        f"[{t['ci_lo']:.4f}, {t['ci_hi']:.4f}], min {t['min']:.4f}, max {t['max']:.4f}); "
        f"correlation of energy with the active-pixel fraction "
        f"{doc['correlation_energy_active']:.3f}"
    )
    lines.append("\ntotals per window (mean, std, 95 % interval of the mean):")
    shown = totals.drop(index="energy_pj")[["mean", "std", "ci_lo", "ci_hi", "min", "max"]]
    lines.append(shown.to_string(float_format=lambda v: f"{v:.5g}"))
    layers = many.layers()
    if command == "energy":
        top = layers.nlargest(args.top or len(layers), "energy_pj_mean")
        cols = ["name", "energy_pj_mean", "energy_pj_std", "energy_pj_ci_lo", "energy_pj_ci_hi",
                "synops_mean", "macs_mean", "fired_mean"]  # fmt: skip
        lines.append(f"\nlayers: the {len(top)} costliest by mean energy [pJ] of {len(layers)}")
    else:
        top = layers[layers["fired_mean"].notna()]
        cols = ["name", "fired_mean", "fired_std", "fired_ci_lo", "fired_ci_hi"]
        lines.append(f"\nneuron layers: fraction fired over {many.count} windows")
    lines.append(top[cols].to_string(index=False, na_rep="", float_format=lambda v: f"{v:.4g}"))
    lines.append("\n(--format csv: one row per window; json: all of it)")
    return "\n".join(lines) + "\n"


def _plot(many: Any, args: argparse.Namespace, name: str) -> None:
    from matplotlib.figure import Figure

    import energy

    rows = many.rows
    fig = Figure(figsize=(11, 3.6), dpi=110)
    ax1, ax3 = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    ax1.plot(rows["time_s"], rows["energy_mj"], color="tab:blue", marker=".", label="energy")
    ax1.set_xlabel("time from the first event (s)")
    ax1.set_ylabel("energy per inference (mJ)", color="tab:blue")
    ax2 = ax1.twinx()
    ax2.plot(rows["time_s"], 100 * rows["active_fraction"], color="tab:orange", marker=".")
    ax2.set_ylabel("active pixels, last 100 ms (%)", color="tab:orange")
    ax1.set_title(f"{name} along the recording ({many.count} windows)")
    ax3.scatter(100 * rows["active_fraction"], rows["energy_mj"], s=12)
    ax3.set_xlabel("active pixels, last 100 ms (%)")
    ax3.set_ylabel("energy per inference (mJ)")
    ax3.set_title(f"energy against activity (r = {many.correlation('active_fraction'):.3f})")
    fig.tight_layout()
    energy.save_figure(fig, args.plot, dpi=110)
    print(f"wrote {args.plot}", file=sys.stderr)


def _data_sources(args: argparse.Namespace) -> list[tuple[str, Any]]:
    """``(name, reader)`` of each DATA folder: SuperEvent prepared sequences (at or under it)
    or an ECD / EDS / TUM-VIE sequence (layout detected, as ``eval`` does)."""
    from pathlib import Path

    from neurofeat.app.cli_train import holds_prepared
    from neurofeat.data import open_sequence
    from neurofeat.data.prepared import find_prepared_sequences

    found: list[tuple[str, Any]] = []
    for path in args.data:
        if not Path(path).is_dir():
            raise FileNotFoundError(f"data folder not found: {path}")
        if holds_prepared(path):
            found += [(s.name, s) for s in find_prepared_sequences(path, None)]
        else:
            seq = open_sequence(
                path, calibration=getattr(args, "calibration", None), purpose="energy"
            )
            found.append((seq.root.name or str(seq.root), seq))
    return found


def over_data(args: argparse.Namespace, command: str) -> None:
    """``neurofeat energy DATA...``: every surface of SuperEvent prepared data (its labelled
    frames), and of event sequences the surfaces ``--every`` (default 50 ms) or ``--windows``
    along each; the report of :func:`over_time` with a ``sequence`` column and per-sequence
    rows."""
    import numpy as np
    import torch

    from neurofeat.app.options import check_outputs
    from neurofeat.app.reports import document_header
    from neurofeat.data.prepared import PreparedSequence
    from neurofeat.input.crop import center_crop, valid_crop_size
    from neurofeat.input.timeline import active_fraction, stream_surfaces
    from neurofeat.models import load_model

    check_outputs(args.out, args.plot)
    if args.plot:
        raise UsageError("--plot draws a recording's time course; not with DATA folders")
    sources = _data_sources(args)
    if (
        args.every is None
        and args.windows is None
        and not all(isinstance(seq, PreparedSequence) for _, seq in sources)
    ):
        args.every = "50ms"

    from neurofeat.data.camera import scan_chunks

    scans: dict[int, Any] = {}  # one pass over a sequence's events for its time span

    def sequence_items(name: str, seq: Any):
        if isinstance(seq, PreparedSequence):
            for image_id in sorted({i for pair in seq.pairs for i in pair}):
                s = seq.surface(image_id)
                yield name, image_id, s
            return
        if id(seq) not in scans:
            scans[id(seq)] = scan_chunks(seq.iter_events(), seq.root)
        scan = scans[id(seq)]
        for t, s, _ in stream_surfaces(seq.iter_events(), _times(args, scan.t_first_us,
                                       scan.t_last_us), (seq.height, seq.width)):  # fmt: skip
            yield name, (t - scan.t_first_us) / 1e6, s

    # The first sequence's first surfaces: its size, and the SNN's calibration views.
    views = _take(sequence_items(*sources[0]), args.calibration_samples)
    if not views:
        raise UsageError(f"{args.data[0]}: no surface to profile")
    h, w = views[0][2].shape[-2:]
    res = args.resolution or valid_crop_size(h, w)
    args.resolution = res
    for name, seq in sources[1:]:  # every sequence must hold the crop, before any work
        size = next(sequence_items(name, seq))[2].shape[-2:] if isinstance(
            seq, PreparedSequence) else (seq.height, seq.width)  # fmt: skip
        if size[0] < res[0] or size[1] < res[1]:
            raise UsageError(
                f"{name}: its {size[0]}x{size[1]} frames cannot hold the {res[0]}x{res[1]} "
                f"crop of {sources[0][0]}; pass --resolution at most {size[0]}x{size[1]}"
            )
    model_name = "snn" if command == "firing-rates" else args.model
    calibration = [torch.from_numpy(np.ascontiguousarray(center_crop(s, res)))[None]
                   for _, _, s in views]  # fmt: skip
    prepared = load_model(model_name, args.weights, seed=args.seed, calibrate_on=calibration,
                          D=args.levels, sites=args.spiking, gated=args.gated,
                          calibration_note=f"max over {len(calibration)} surfaces of "
                          f"{sources[0][0]} at {res[0]}x{res[1]}")  # fmt: skip

    def items():
        for name, seq in sources:
            for seq_name, when, s in sequence_items(name, seq):
                cropped = np.ascontiguousarray(center_crop(s, res))
                yield torch.from_numpy(cropped)[None], {
                    "sequence": seq_name, "frame": str(when), "active_fraction":
                    active_fraction(cropped)}  # fmt: skip

    options = _profile_options(args) if command == "energy" else {}
    many = _profile_ranks(prepared.model, items(), options, f"{command} data set", None)
    if many is None:
        return
    names = ", ".join(n for n, _ in sources)
    head = document_header(command, prepared, res, f"{many.count} surfaces of {len(sources)} "
                           f"sequence(s): {names}")  # fmt: skip
    per_sequence = many.rows.groupby("sequence", sort=False)["energy_mj"].agg(
        ["count", "mean", "std", "min", "max"]).reset_index()  # fmt: skip
    doc = {**head, "windows": {"every": args.every, "count": many.count}, **many.to_dict(),
           "per_sequence": per_sequence.to_dict("records"),
           "correlation_energy_active": many.correlation("active_fraction")}  # fmt: skip
    if args.format == "json":
        emit(json.dumps(doc, indent=1, default=float) + "\n", args.out)
    elif args.format == "csv":
        emit(many.rows.to_csv(index=False), args.out)
    else:
        text = _text(many, doc, command, args)
        text += "\nper sequence (energy per inference, mJ):\n" + per_sequence.to_string(
            index=False, float_format=lambda v: f"{v:.4f}") + "\n"  # fmt: skip
        emit(text, args.out)


def _take(iterable: Any, n: int) -> list[Any]:
    out = []
    for item in iterable:
        out.append(item)
        if len(out) == n:
            break
    return out
