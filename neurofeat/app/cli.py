"""The ``neurofeat`` command line: argument parsing and printing over the library.

Networks come from :func:`neurofeat.models.load_model` (the one resolver,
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
from typing import Any

from neurofeat import __version__
from neurofeat.app.cli_windows import add_window_options, over_data, over_time
from neurofeat.app.inputs import (
    RESOLUTION_HELP,
    add_events_options,
    check_request_memory,
    prepare_network,
    profiled_input,
    recording,
    resolution,
)
from neurofeat.app.options import (
    WEIGHTS_METAVAR,
    Parser,
    UsageError,
    add_memory_option,
    add_progress_option,
    add_spiking_options,
    check_outputs,
    check_plot_path,
    emit,
    included_categories,
    network_size,
    positive_int,
    seed,
    top_count,
)
from neurofeat.app.process import (
    join_negative_values,
    once_on_ctrl_c,
    own_warnings_only,
    quiet_teardown,
)

__all__ = ["main"]

FORMATS = ("table", "json", "csv", "markdown")


#: ``energy.RECIPES`` and ``all`` (spelled out: importing energy here would load torch for --help).
RECIPE_CHOICES = ("operator", "rate", "all-ac", "neurobench", "spikingjelly", "all")
#: ``energy.PRESETS``.
PRESET_CHOICES = (
    "fp32-45nm",
    "fp32",
    "fp16-45nm",
    "fp16",
    "int32-45nm",
    "int32",
    "int8-45nm",
    "int8",
)
#: ``energy.SPIKE_DETECTION``.
SPIKE_DETECTION_CHOICES = ("provenance", "value")


def _add_model_options(
    p: argparse.ArgumentParser, *, default_model: str = "snn", events: bool = True
) -> None:
    p.add_argument(
        "--model",
        choices=("snn", "ann", "superevent"),
        default=default_model,
        help=f"network (default: {default_model}"
        + (
            "; detect draws what the trained ANN finds, the profiling commands default to snn)"
            if default_model == "ann"
            else ")"
        ),
    )
    p.add_argument(
        "--weights",
        metavar=WEIGHTS_METAVAR,
        default="shipped",
        help="shipped (default: the trained E-S2Feat ANN weights that ship with neurofeat; "
        "SuperEvent: seeded random, none ship), shipped-gated (snn only: the activity-gated "
        "spike-driven SNN that ships, fine-tuned gated), random (seeded by --seed), or a "
        "checkpoint",
    )
    p.add_argument("--seed", type=seed, default=0, help="seed of --weights random (default 0)")
    p.add_argument(
        "--gated",
        action="store_true",
        help="gate E-S2Feat (ann, snn) by its input's event activity: positions without events "
        "in the last 100 ms are zeroed after every norm and bias and masked out of the attention "
        "(neurofeat.models.gating; not fine-tuned; default: ungated)",
    )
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
    p.add_argument(
        "--out", metavar="FILE", help="write the report here, atomically (default: stdout)"
    )
    p.add_argument("--plot", metavar="FILE.png", help="also write a plot (default: none)")
    _add_verbose_option(p)
    add_progress_option(p)


def _add_verbose_option(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--verbose",
        action="store_true",
        help="the full provenance of the weights and neuron bounds in the table's header (the "
        "JSON always carries it)",
    )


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
    e.add_argument(
        "--preset",
        default="fp32-45nm",
        metavar="PRESET",
        help="cost preset: " + ", ".join(PRESET_CHOICES) + " (default: fp32-45nm)",
    )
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
        "100 pJ); implies --memory (default: memory traffic is not billed)",
    )
    e.add_argument(
        "--compare",
        metavar="MODEL",
        choices=("snn", "ann", "superevent"),
        help="also profile snn, ann or superevent on the same input and print the energy ratio "
        "(default: no comparison)",
    )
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
    e.add_argument(
        "--top",
        type=top_count,
        default=20,
        metavar="N",
        help="layers in the table: the N costliest, then one 'others' row; all: every layer "
        "(default: 20; csv and json always hold every layer)",
    )
    _add_output_options(e)
    add_window_options(e)

    f = sub.add_parser(
        "firing-rates",
        help="layer-wise firing-rate report of the SNN",
        description="Mean count, mean count per level and fraction fired for every neuron layer.",
    )
    _add_model_options(f)
    f.add_argument("--resolution", type=network_size, metavar="HxW", help=RESOLUTION_HELP)
    _add_output_options(f)
    add_window_options(f)

    i = sub.add_parser(
        "info",
        help="parameters per part and the spiking sites",
        description="Parameters per part and each spiking site with its levels, step and bound.",
    )
    _add_model_options(i)
    i.add_argument("--resolution", type=network_size, metavar="HxW", help=RESOLUTION_HELP)
    i.add_argument("--format", choices=("table", "json"), default="table", help="output format")
    _add_verbose_option(i)
    add_progress_option(i)
    i.add_argument(
        "--out", metavar="FILE", help="write the report here, atomically (default: stdout)"
    )

    from neurofeat.app import cli_detect, cli_eval, cli_export, cli_train

    cli_detect.register(sub, _add_model_options)

    cli_train.register(sub)
    cli_eval.register(sub)
    cli_export.register(sub, _add_model_options)
    return parser


# ------------------------------------------------------------------------------------ helpers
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
            include=included_categories(args),
            spike_inputs=getattr(args, "spike_inputs", None),
        )
    for w in caught:  # one line each, as the errors are
        if issubclass(w.category, energy.EnergyWarning):
            print(f"neurofeat {args.command}: warning: {w.message}", file=sys.stderr)
        else:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    return report


def _provenance(prepared: Any, source: str, verbose: bool = True) -> str:
    from neurofeat.app.energy_text import provenance_lines

    return "\n".join(provenance_lines(prepared, source, verbose))


def _table(df: Any, columns: Sequence[str]) -> str:
    """The listed columns as fixed-width text; a listed column the frame lacks is an error, never
    silently dropped."""
    return df[list(columns)].to_string(index=False, float_format=lambda v: f"{v:.4g}")


# ------------------------------------------------------------------------------------ commands
def _cmd_energy(args: argparse.Namespace) -> None:
    import energy
    from neurofeat.app.energy_text import energy_text
    from neurofeat.app.reports import compare_document, energy_document

    if args.data:
        included_categories(args)
        return over_data(args, "energy")
    if args.every is not None or args.windows is not None:
        included_categories(args)
        return over_time(args, "energy")
    check_outputs(args.out, args.plot)
    check_plot_path(args.plot)
    included_categories(args)  # a bad --include is refused before any work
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
            include=included_categories(args),
        )
        doc["recipe"] = "all"
        doc["reconciliation"] = table.to_dict("records")
    if args.plot:
        _plot_energy(report, other[1] if other else None, args)
    if args.format == "json":
        emit(json.dumps(doc, indent=2) + "\n", args.out)
        return
    if args.recipe == "all":
        emit(_reconciliation_text(args, prepared, source, table, res), args.out)
        return
    layers = report.by_layer()
    if args.format == "csv":
        emit(layers.to_csv(index=False), args.out)
        return
    if args.format == "markdown":
        text = report.to_markdown()
        if other:
            text += "\n\n" + energy.compare(other[1], report).to_markdown()
        emit(text, args.out)
        return
    emit(
        energy_text(
            report, prepared, source, res, preset=args.preset, top=args.top,
            verbose=args.verbose, compare=other,
        ),
        args.out,
    )  # fmt: skip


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
        _provenance(prepared, source, args.verbose),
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
    from neurofeat.app.reports import document_header, firing_rate_table

    if args.model != "snn":
        raise UsageError(f"--model {args.model} has no spiking neurons; use --model snn")
    if args.data:
        return over_data(args, "firing-rates")
    if args.every is not None or args.windows is not None:
        return over_time(args, "firing-rates")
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
        head = document_header("firing-rates", prepared, args.resolution, source)
        emit(json.dumps({**head, "layers": records}, indent=2) + "\n", args.out)
    elif args.format == "csv":
        emit(table.to_csv(index=False), args.out)
    elif args.format == "markdown":
        emit(energy.markdown_table(table) + "\n", args.out)
    else:
        emit(
            _provenance(prepared, source, args.verbose) + "\n" + _table(table, table.columns),
            args.out,
        )


def _cmd_info(args: argparse.Namespace) -> None:
    from neurofeat.app.reports import model_info

    check_outputs(args.out)
    # An SNN converted here is calibrated on the recording; an SNN checkpoint brings its bounds.
    rec = recording(args) if args.model == "snn" or args.events else None
    args.resolution = resolution(args, rec)
    check_request_memory(args, args.model, rec, args.resolution)
    prepared = prepare_network(args, args.model, rec, args.resolution)
    info = model_info(prepared, args.resolution, rec.source if rec is not None else None)
    if args.format == "json":
        emit(json.dumps(info, indent=2) + "\n", args.out)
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
    emit("\n".join(lines) + "\n", args.out)


COMMANDS = {
    "energy": _cmd_energy,
    "firing-rates": _cmd_firing_rates,
    "info": _cmd_info,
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
    from neurofeat._progress import progress_bars

    try:
        with own_warnings_only(args.command), progress_bars(not args.no_progress):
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
        quiet_teardown()
        print(f"neurofeat {args.command}: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
