"""The ``neurofeat`` command line: argument parsing and printing over the library.

Networks come from :func:`neurofeat.models.prepare_model` (the one resolver,
:func:`neurofeat.models.load_model`), documents from :mod:`neurofeat.app.reports`.

Commands: ``energy``, ``firing-rates``, ``info``, ``detect``, and ``train`` / ``eval``
(:mod:`neurofeat.app.cli_train`). Bad arguments or files end with exit
code 2 and a one-line message on stderr; ``--help`` works everywhere.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from neurofeat import __version__
from neurofeat.app.inputs import (
    COMPILE_HELP,
    RESOLUTION_HELP,
    add_events_options,
    check_request_memory,
    prepare_network,
    profiled_input,
    recording,
    resolution,
)
from neurofeat.app.options import (
    Parser,
    UsageError,
    add_memory_option,
    add_spiking_options,
    check_outputs,
    check_plot_path,
    finite_seconds,
    network_size,
    non_negative_int,
    positive_int,
    seed,
)
from neurofeat.app.process import join_negative_values, once_on_ctrl_c, own_warnings_only

__all__ = ["main"]

FORMATS = ("table", "json", "csv", "markdown")


#: ``energy.RECIPES`` and ``all`` (spelled out: importing energy here would load torch for --help).
RECIPE_CHOICES = ("operator", "rate", "all-ac", "neurobench", "spikingjelly", "all")
#: ``energy.SPIKE_DETECTION``.
SPIKE_DETECTION_CHOICES = ("provenance", "value")


def _add_model_options(
    p: argparse.ArgumentParser, *, default_model: str = "snn", events: bool = True
) -> None:
    p.add_argument(
        "--model",
        choices=("snn", "ann", "superevent"),
        default=default_model,
        help=f"network (default: {default_model})",
    )
    p.add_argument(
        "--weights",
        metavar="CKPT",
        default="shipped",
        help="shipped (default: the trained E-S2Feat ANN weights that ship with neurofeat; "
        "SuperEvent: seeded random, none ship), random (seeded by --seed), or a checkpoint",
    )
    p.add_argument("--seed", type=seed, default=0, help="seed of --weights random (default 0)")
    if events:
        add_events_options(p)
    p.add_argument(
        "--calibration-samples",
        type=positive_int,
        default=4,
        metavar="N",
        help="MCTS surfaces to calibrate an SNN on (default 4)",
    )
    add_spiking_options(p)
    add_memory_option(p)


def _add_output_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--format", choices=FORMATS, default="table", help="output format")
    p.add_argument("--out", metavar="FILE", help="write the report here (atomically)")
    p.add_argument("--plot", metavar="FILE.png", help="also write a plot")


def _parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="neurofeat",
        description="Spiking event-camera features: energy accounting, firing rates, detection.",
    )
    parser.add_argument("--version", action="version", version=f"neurofeat {__version__}")
    sub = parser.add_subparsers(
        dest="command", metavar="COMMAND", required=True, parser_class=Parser
    )

    e = sub.add_parser(
        "energy",
        help="per-layer MACs, synaptic ops, firing statistics and energy",
        description="Profile one forward pass and bill it with a CMOS cost preset.",
    )
    _add_model_options(e)
    e.add_argument(
        "--resolution",
        type=network_size,
        metavar="HxW",
        help=RESOLUTION_HELP,
    )
    e.add_argument("--preset", default="fp32-45nm", help="cost preset (default fp32-45nm)")
    e.add_argument(
        "--convention",
        choices=("bitplane", "count"),
        default="bitplane",
        help="how a k-level spike is billed (default bitplane)",
    )
    e.add_argument(
        "--memory",
        action="store_true",
        help="also count memory traffic (weights, activations, spikes); billed only with --sram",
    )
    e.add_argument(
        "--sram",
        choices=("8KB", "32KB", "1MB"),
        help="bill memory traffic as 64-bit SRAM reads of this size (Horowitz 2014: 10 / 20 / "
        "100 pJ); implies --memory",
    )
    e.add_argument("--compare", metavar="MODEL", choices=("snn", "ann", "superevent"))
    e.add_argument(
        "--recipe",
        choices=RECIPE_CHOICES,
        default="operator",
        help="how linear operators are billed: operator (exact rules, default), rate "
        "(E_MAC x dense MACs + E_AC x firing rate x FLOPs), all-ac (one AC per MAC after the "
        "encoding layer); neurobench, spikingjelly: what those tools would report for the "
        "same pass; all: one reconciliation row per recipe and reading (see the README)",
    )
    e.add_argument(
        "--spike-detection",
        choices=SPIKE_DETECTION_CHOICES,
        default="provenance",
        help="a result no operator rule kept as spikes, but whose values are spike-like, read "
        "by a linear operator: provenance warns and bills it dense (default); value bills it "
        "as spikes (see the README)",
    )
    e.add_argument(
        "--include",
        metavar="CATEGORIES",
        help="comma-separated categories billed in the energy, of linear, neuron, norm, "
        "softmax, elementwise, memory (default: every category for the operator recipe, "
        "linear for rate and all-ac); e.g. the usual paper recipe: --include linear",
    )
    e.add_argument(
        "--spike-inputs",
        choices=("binary", "integer"),
        help="treat the network input as spikes where every value is 0/1 (binary) or an "
        "integer (integer); the MCTS surfaces are neither, so this is for --events inputs of "
        "that kind; default: the input is dense",
    )
    _add_output_options(e)

    f = sub.add_parser(
        "firing-rates",
        help="layer-wise firing-rate report of the SNN",
        description="Mean count, mean count per level and fraction fired for every neuron layer.",
    )
    _add_model_options(f)
    f.add_argument("--resolution", type=network_size, metavar="HxW", help=RESOLUTION_HELP)
    _add_output_options(f)

    i = sub.add_parser(
        "info",
        help="parameters per part and the spiking sites",
        description="Parameters per part and each spiking site with its levels, step and bound.",
    )
    _add_model_options(i)
    i.add_argument("--resolution", type=network_size, metavar="HxW", help=RESOLUTION_HELP)
    i.add_argument("--format", choices=("table", "json"), default="table")
    i.add_argument("--out", metavar="FILE")

    d = sub.add_parser(
        "detect",
        help="keypoints and matches between two times of a recording",
        description="Detect keypoints at two times of a recording, match them, draw both.",
    )
    add_events_options(d, positional=True)
    d.add_argument("--out", required=True, metavar="FILE.png", help="image to write")
    _add_model_options(d, default_model="ann", events=False)
    d.add_argument("--t0", type=finite_seconds, metavar="S", help="first time, s from the start")
    d.add_argument(
        "--t1", type=finite_seconds, metavar="S", help="second time, s (default: last event)"
    )
    d.add_argument("--resolution", type=network_size, metavar="HxW", help="crop (default: sensor)")
    d.add_argument("--top-k", type=positive_int, metavar="K", help="keypoints per image")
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
    from neurofeat.app import cli_export, cli_train

    cli_train.register(sub)  # train, eval
    cli_export.register(sub, _add_model_options)
    return parser


# ------------------------------------------------------------------------------------ helpers
def _write_atomic(path: str, data: str | bytes) -> None:
    from neurofeat.atomic import atomic_write_bytes

    target = Path(path)  # checked up front by _check_outputs
    try:
        atomic_write_bytes(target, data.encode("utf-8") if isinstance(data, str) else data)
    except OSError as err:
        raise UsageError(f"cannot write {path}: {err.strerror or err}") from None


def _emit(text: str, out: str | None) -> None:
    if out:
        _write_atomic(out, text)
        print(f"wrote {out}", file=sys.stderr)
    else:
        print(text, end="" if text.endswith("\n") else "\n")


def _include(args: argparse.Namespace) -> tuple[str, ...] | None:
    """``--include`` as a tuple of categories (UsageError naming a bad one and the choices)."""
    import energy

    text = getattr(args, "include", None)
    if text is None:
        return None
    chosen = tuple(c.strip() for c in text.split(",") if c.strip())
    bad = [c for c in chosen if c not in energy.CATEGORIES]
    if bad or not chosen:
        raise UsageError(
            f"--include {text!r}: unknown category {', '.join(map(repr, bad)) or '(none given)'}"
            f"; expected a comma-separated list of {', '.join(energy.CATEGORIES)}"
        )
    if "memory" in chosen and not (args.memory or args.sram):
        raise UsageError("--include memory needs --memory (and --sram to bill it)")
    return chosen


def _profile(args: argparse.Namespace, prepared: Any, x: Any, preset: str) -> Any:
    import warnings

    import energy

    costs = energy.get_costs(preset)
    if args.sram:
        costs = energy.with_sram(costs, args.sram)
    recipe = getattr(args, "recipe", "operator")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", energy.EnergyWarning)
        report = energy.profile(
            prepared.model,
            x,
            convention=args.convention,
            costs=costs,
            memory=args.memory or bool(args.sram),
            recipe="operator" if recipe == "all" else recipe,
            readings=True if recipe == "all" else None,
            spike_detection=getattr(args, "spike_detection", "provenance"),
            include=_include(args),
            spike_inputs=getattr(args, "spike_inputs", None),
        )
    for w in caught:  # one line each, as the errors are
        if issubclass(w.category, energy.EnergyWarning):
            print(f"neurofeat {args.command}: warning: {w.message}", file=sys.stderr)
        else:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    return report


def _provenance(prepared: Any, source: str) -> str:
    lines = [f"# model {prepared.name}: {prepared.params:,} parameters, {prepared.weights}"]
    if prepared.calibration:
        lines.append(f"# neuron bounds: {prepared.calibration}")
    lines.append(f"# input: {source}")
    return "\n".join(lines)


def _table(df: Any, columns: Sequence[str]) -> str:
    """The listed columns as fixed-width text; a listed column the frame lacks is an error, never
    silently dropped."""
    return df[list(columns)].to_string(index=False, float_format=lambda v: f"{v:.4g}")


LAYER_COLUMNS = ("name", "macs", "synops", "acs", "neuron_updates", "energy_pj", "share")


# ------------------------------------------------------------------------------------ commands
def _cmd_energy(args: argparse.Namespace) -> None:
    import energy
    from neurofeat.app.reports import compare_document, energy_document

    check_outputs(args.out, args.plot)
    check_plot_path(args.plot)
    _include(args)  # a bad --include is refused before any work
    rec, x, source = profiled_input(args)
    res = args.resolution
    try:
        energy.get_costs(args.preset)
    except (KeyError, ValueError):
        raise UsageError(
            f"--preset {args.preset}: not a cost preset; expected one of "
            f"{', '.join(sorted(energy.PRESETS))}"
        ) from None
    prepared = prepare_network(args, args.model, rec, res)
    report = _profile(args, prepared, x, args.preset)
    doc = energy_document(prepared, report, res, args.preset, source)
    other = None
    if args.compare:
        other_prepared = prepare_network(args, args.compare, rec, res)
        other = (other_prepared, _profile(args, other_prepared, x, args.preset))
        doc["compare"] = compare_document(report, *other)
    if args.recipe == "all":
        table = energy.reconcile(
            report,
            other[1] if other else None,
            labels=(args.model, args.compare or "compare"),
            include=_include(args),
        )
        doc["recipe"] = "all"
        doc["reconciliation"] = table.to_dict("records")
    if args.plot:
        _plot_energy(report, other[1] if other else None, args)
    if args.format == "json":
        _emit(json.dumps(doc, indent=2) + "\n", args.out)
        return
    if args.recipe == "all":
        _emit(_reconciliation_text(args, prepared, source, table, res), args.out)
        return
    layers = report.by_layer()
    if args.format == "csv":
        _emit(layers.to_csv(index=False), args.out)
        return
    if args.format == "markdown":
        text = report.to_markdown()
        if other:
            text += "\n\n" + energy.compare(other[1], report).to_markdown()
        _emit(text, args.out)
        return
    t = report.totals
    parts = [
        _provenance(prepared, source),
        _table(layers, LAYER_COLUMNS),
        "",
        report.summary(),
        f"TOTAL {args.model} @ {res[0]}x{res[1]}: {t['energy_mj']:.4f} mJ  "
        f"(MACs {t['macs']:,}, synops {t['synops']:,}; {args.preset}, {args.convention})",
    ]
    if other:
        ot = other[1].totals
        parts.append(
            f"COMPARE {args.compare}: {ot['energy_mj']:.4f} mJ (MACs {ot['macs']:,}, synops "
            f"{ot['synops']:,}); {args.model}/{args.compare} energy ratio "
            f"{doc['compare']['energy_ratio']:.4f}; {args.compare} weights: "
            f"{doc['compare']['weights']}"
        )
    _emit("\n".join(parts) + "\n", args.out)


def _reconciliation_text(
    args: argparse.Namespace, prepared: Any, source: str, table: Any, res: Any
) -> str:
    """``--recipe all``: one row per recipe, and the ratio to ``--compare``."""
    if args.format == "csv":
        return table.to_csv(index=False)
    if args.format == "markdown":
        import energy

        return energy.markdown_table(table) + "\n"
    shown = table.copy()
    for c in ("linear_mac_ops", "linear_ac_ops"):
        shown[c] = shown[c].map(lambda v: f"{v:,.0f}")
    lines = [
        _provenance(prepared, source),
        f"# {args.model} @ {res[0]}x{res[1]}, {args.preset}, {args.convention}: the same pass "
        "billed by each recipe (ratio = "
        + (f"{args.model}/{args.compare}, saving = {args.compare}/{args.model})" if args.compare
           else "needs --compare)"),
        shown.to_string(index=False, float_format=lambda v: f"{v:.4f}"),
    ]  # fmt: skip
    return "\n".join(lines) + "\n"


def _plot_energy(report: Any, other: Any, args: argparse.Namespace) -> None:
    """Per-layer energy of ``report``, beside ``other`` (the ``--compare`` model) when given."""
    import energy

    if other is not None:
        fig = energy.plot_energy(other, report, labels=(args.compare, args.model))
    else:
        fig = energy.plot_energy(report, labels=(args.model, ""))
    _save_figure(fig, args.plot)


def _save_figure(fig: Any, path: str) -> None:
    import energy

    energy.save_figure(fig, path, dpi=120)  # path checked up front by _check_outputs
    print(f"wrote {path}", file=sys.stderr)


def _cmd_firing_rates(args: argparse.Namespace) -> None:
    import energy
    from neurofeat.app.reports import firing_rate_table

    if args.model != "snn":
        raise UsageError(f"--model {args.model} has no spiking neurons; use --model snn")
    check_outputs(args.out, args.plot)
    check_plot_path(args.plot)
    rec, x, source = profiled_input(args)
    prepared = prepare_network(args, "snn", rec, args.resolution)
    report = energy.profile(prepared.model, x)
    table = firing_rate_table(report)
    if args.plot:
        _save_figure(energy.plot_firing_rates(report), args.plot)
    if args.format == "json":
        records = table.astype(object).where(table.notna(), None).to_dict("records")
        _emit(json.dumps({"model": "snn", "layers": records}, indent=2) + "\n", args.out)
    elif args.format == "csv":
        _emit(table.to_csv(index=False), args.out)
    elif args.format == "markdown":
        _emit(energy.markdown_table(table) + "\n", args.out)
    else:
        _emit(_provenance(prepared, source) + "\n" + _table(table, table.columns), args.out)


def _cmd_info(args: argparse.Namespace) -> None:
    from neurofeat.app.reports import model_info

    check_outputs(args.out)
    # An SNN converted here is calibrated on the recording; an SNN checkpoint brings its bounds.
    rec = recording(args) if args.model == "snn" or args.events else None
    args.resolution = resolution(args, rec)
    check_request_memory(args, args.model, rec, args.resolution)
    prepared = prepare_network(args, args.model, rec, args.resolution)
    info = model_info(prepared)
    if args.format == "json":
        _emit(json.dumps(info, indent=2) + "\n", args.out)
        return
    lines = [f"# model {prepared.name}, {prepared.weights}"]
    if prepared.calibration:
        lines.append(f"# neuron bounds: {prepared.calibration}")
    lines.append("parameters:")
    lines += [f"  {k:<20} {v:>12,}" for k, v in info["params"].items()]
    sites = info["spiking_sites"]
    spiking = f" (--spiking {info['spiking']})" if info["spiking"] else ""
    lines.append(f"spiking sites{spiking}: {len(sites)} {info['spiking_sites_by_type']}")
    for s in sites:
        bound = "uncalibrated" if s["bound_value"] is None else f"{s['bound_value']:.4g}"
        step = "-" if s["step"] is None else f"{s['step']:.4g}"
        lines.append(
            f"  {s['name']:<48} {s['type']:<13} {s['conversion']:<5} "
            f"counts [{s['count_min']}, {s['count_max']}] step {step} {s['bound']} {bound}"
        )
    _emit("\n".join(lines) + "\n", args.out)


def _optimized(model: Any) -> Any:
    from neurofeat.models import optimize

    return optimize(model)


def _cmd_detect(args: argparse.Namespace) -> None:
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
    image = draw_matches(s0, s1, matches)
    ok, encoded = cv2.imencode(suffix, image)
    if not ok:
        raise UsageError(f"OpenCV could not encode {args.out}")
    _write_atomic(args.out, encoded.tobytes())
    print(
        f"{prepared.name} ({prepared.weights}): {len(matches.xy0)} and {len(matches.xy1)} "
        f"keypoints at t={t0} and {t1} us, {len(matches.pairs)} mutual-NN matches; wrote {args.out}"
    )


COMMANDS = {
    "energy": _cmd_energy,
    "firing-rates": _cmd_firing_rates,
    "info": _cmd_info,
    "detect": _cmd_detect,
}


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit code (0, or 2 on bad arguments or files)."""
    restore = once_on_ctrl_c()
    try:
        return _main(argv)
    finally:
        restore()


def _main(argv: Sequence[str] | None) -> int:
    parser = _parser()
    args = parser.parse_args(join_negative_values(sys.argv[1:] if argv is None else argv))
    from neurofeat.data import DatasetFormatError

    handler = COMMANDS.get(args.command) or args.func
    if hasattr(args, "memory_limit"):  # --memory-limit given (None: no check)
        from neurofeat.input.memory import set_memory_limit

        set_memory_limit(args.memory_limit)
    try:
        with own_warnings_only(args.command):
            handler(args)
    except UsageError as err:
        print(f"neurofeat {args.command}: error: {err}", file=sys.stderr)
        return 2
    except (FileNotFoundError, DatasetFormatError, ValueError) as err:
        message = " ".join(str(err).split())
        print(f"neurofeat {args.command}: error: {message}", file=sys.stderr)
        return 2
    except OSError as err:  # e.g. a path that is a directory, a full disk, no permission
        where = f" {err.filename}" if getattr(err, "filename", None) else ""
        print(f"neurofeat {args.command}: error:{where} {err.strerror or err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # Ctrl-C: every file is written atomically, none is left half done
        print(f"neurofeat {args.command}: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
