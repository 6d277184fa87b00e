"""The conventions every ``neurofeat`` subcommand shares: sizes, counts, errors.

* Sizes are ``HxW`` (height x width, the (H, W) of the whole input boundary): :func:`size_hw`
  for a sensor, :func:`network_size` for a network input or crop (multiples of 40).
* Counts are integers with a lower bound (:func:`int_at_least`).
* Errors: an argument argparse refuses ends as one line (:class:`Parser`); a bad argument or file
  found later raises :class:`UsageError`, ``ValueError`` or ``FileNotFoundError``, which
  ``neurofeat.app.cli.main`` prints as one line with exit code 2.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = [
    "train_config",
    "PLOT_SUFFIXES",
    "Parser",
    "add_memory_option",
    "add_spiking_options",
    "memory_size",
    "check_outputs",
    "check_plot_path",
    "finite_seconds",
    "UsageError",
    "int_at_least",
    "network_size",
    "non_negative_int",
    "positive_int",
    "positive_seconds",
    "seed",
    "size_hw",
    "thresholds",
]


class UsageError(Exception):
    """A bad argument or input file: printed as one line, exit code 2."""


WEIGHTS_METAVAR = "shipped|random|PATH"
"""The placeholder of every option that takes weights (``--weights``, ``--init``, ...)."""


def add_progress_option(p: argparse.ArgumentParser) -> None:
    """``--no-progress``: no progress bars on stderr (they are on by default)."""
    p.add_argument(
        "--no-progress", action="store_true", help="no progress bars on stderr (shown by default)"
    )


def add_renamed(p: argparse.ArgumentParser, name: str, old: str, **kwargs: Any) -> None:
    """Add option ``name`` and, hidden from ``--help``, its 0.1 spelling ``old`` (same ``dest``:
    the old name's), so that scripts written for 0.1 keep working."""
    dest = kwargs.pop("dest", old.lstrip("-").replace("-", "_"))
    p.add_argument(name, dest=dest, **kwargs)
    hidden = {k: v for k, v in kwargs.items() if k in ("type", "metavar")}
    p.add_argument(old, dest=dest, help=argparse.SUPPRESS, **hidden)


class HelpFormatter(argparse.HelpFormatter):
    """Every option's help states its default: an option whose help does not say it gets
    ``(default: VALUE)``; options without a value (``None``) say in words what happens."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if (
            "default" in text
            or not action.option_strings
            or action.required
            or action.nargs == 0
            or action.default in (None, argparse.SUPPRESS)
        ):
            return text
        value = action.default
        if isinstance(value, tuple) and len(value) == 2 and all(isinstance(v, int) for v in value):
            value = f"{value[0]}x{value[1]}"  # a (height, width) pair, as it is typed
        return f"{text} (default: {str(value).replace('%', '%%')})"


class Parser(argparse.ArgumentParser):
    """argparse with a one-line error (no usage dump): ``neurofeat energy: error: ...``, and
    help that states every default (:class:`HelpFormatter`)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def size_hw(text: str) -> tuple[int, int]:
    """``"HxW"`` -> ``(H, W)``, both positive."""
    parts = text.lower().split("x")
    try:
        h, w = (int(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected HEIGHTxWIDTH such as 160x240, got {text!r}"
        ) from None
    if h <= 0 or w <= 0:
        raise argparse.ArgumentTypeError(f"sizes must be positive, got {text!r}")
    return h, w


def since_start(t_us: int, t_first_us: int) -> str:
    """``t_us`` of a recording as ``"0.200 s"`` from its first event ``t_first_us``."""
    return f"{(int(t_us) - int(t_first_us)) / 1e6:.3f} s"


def top_count(text: str) -> int | None:
    """``--top``: a positive count, or ``all`` (None)."""
    if text.strip().lower() == "all":
        return None
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive count or all, got {text!r}")
    return value


def existing_path(text: str) -> str:
    """A file or folder that exists (checked before any network or dataset module loads)."""
    if not Path(text).exists():
        raise argparse.ArgumentTypeError(f"{text}: no such file or folder")
    return text


def network_size(text: str) -> tuple[int, int]:
    """``"HxW"`` -> ``(H, W)`` of a network input: both multiples of 40."""
    from neurofeat.input.sizes import parse_resolution

    try:
        return parse_resolution(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def thresholds(text: str) -> tuple[float, ...]:
    """``"1:45"`` (integers first..last) or ``"1,2,5,10"``."""
    try:
        if ":" in text:
            lo, hi = (int(v) for v in text.split(":"))
            values = tuple(float(v) for v in range(lo, hi + 1))
        else:
            values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected FIRST:LAST or a comma list of degrees, got {text!r}"
        ) from None
    if not values:
        raise argparse.ArgumentTypeError(f"no thresholds in {text!r}")
    return values


def int_at_least(minimum: int, expected: str) -> Callable[[str], int]:
    """An argparse type: an integer >= ``minimum``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"expected {expected}, got {value}")
        return value

    return parse


positive_int = int_at_least(1, "a positive integer")
non_negative_int = int_at_least(0, "an integer >= 0")


def finite_seconds(text: str) -> float:
    """An argparse type: a finite number of seconds (not inf or NaN)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds, got {text!r}") from None
    if value != value or value in (float("inf"), float("-inf")):
        raise argparse.ArgumentTypeError(f"expected a finite number of seconds, got {text!r}")
    return value


def positive_seconds(text: str) -> float:
    """An argparse type: a finite number of seconds > 0."""
    value = finite_seconds(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"expected a number of seconds > 0, got {text!r}")
    return value


def seed(text: str) -> int:
    """An argparse type: a seed torch and numpy accept, 0 <= seed < 2**63."""
    value = int_at_least(0, "a seed >= 0")(text)
    if value >= 2**63:
        raise argparse.ArgumentTypeError(f"expected a seed below 2**63, got {value}")
    return value


#: Picture formats ``--plot`` writes (matplotlib's Agg canvas).
PLOT_SUFFIXES = (".png", ".pdf", ".svg", ".jpg", ".jpeg", ".eps", ".ps", ".tif", ".tiff", ".webp")


def check_plot_path(path: str | None) -> None:
    """Refuse a ``--plot`` file whose suffix names no picture format, before any computation."""
    if path is None:
        return
    suffix = "." + path.rsplit(".", 1)[-1].lower() if "." in path else ""
    if suffix not in PLOT_SUFFIXES:
        raise UsageError(
            f"--plot {path}: unknown picture format {suffix or '(no suffix)'!r}; expected one of "
            + ", ".join(PLOT_SUFFIXES)
        )


def check_outputs(*paths: str | None) -> None:
    """Refuse output paths that cannot be written, before any computation."""
    for path in paths:
        if not path:
            continue
        target = Path(path)
        if target.is_dir():
            raise UsageError(f"cannot write {path}: it is a directory; give a file name")
        if target.exists() and not target.is_file():
            raise UsageError(
                f"cannot write {path}: it is not a regular file (a device or FIFO cannot be "
                "replaced by a written file); give a file name"
            )
        if not target.parent.is_dir():
            raise UsageError(f"cannot write {path}: directory {target.parent} does not exist")
        if not os.access(target.parent, os.W_OK):
            raise UsageError(f"cannot write {path}: directory {target.parent} is not writable")


def memory_size(text: str) -> int | None:
    """An argparse type: a memory size (``64G``, ``512M``, bytes) or ``none``."""
    from neurofeat.input.memory import parse_size

    try:
        return parse_size(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def add_memory_option(p: argparse.ArgumentParser) -> None:
    """``--memory-limit SIZE``: refuse requests estimated to need more (neurofeat.input.memory)."""
    p.add_argument(
        "--memory-limit",
        type=memory_size,
        default=argparse.SUPPRESS,
        metavar="SIZE",
        help="refuse requests estimated to need more memory than SIZE (64G, 512M, bytes, or "
        "none; default: what this machine has available, or $NEUROFEAT_MEMORY_LIMIT)",
    )


def add_spiking_options(p: argparse.ArgumentParser, inherit: bool = False) -> None:
    """``--spiking {paper,all}`` and ``--levels D``: how an SNN is converted from its ANN.
    ``inherit``: unset by default (None), for ``train``, which takes them from the checkpoint's
    recipe (:mod:`neurofeat.training.recipe`) before the library defaults."""
    default = "the starting checkpoint's, else " if inherit else ""
    p.add_argument(
        "--spiking",
        choices=("paper", "all"),
        default=None if inherit else "paper",
        help="SNN conversion: paper (the activations only, paper Sec. III-B) or all (also a "
        "multi-level neuron in front of every linear operator that reads dense values under "
        f"paper: every operator then reads spikes); default: {default}paper",
    )
    p.add_argument(
        "--levels",
        dest="levels",
        type=positive_int,
        default=None if inherit else 32,
        metavar="D",
        help="levels D of every MSF and signed-MSF neuron of the SNN (default: "
        f"{default}32, the paper's)",
    )


#: TrainConfig fields whose command-line option is not the field's name in dashes.
_OPTION_OF = {"D": "--levels", "sites": "--spiking", "calibration_method": "--bound-method",
              "init_checkpoint": "--init", "out_dir": "--out"}  # fmt: skip


def train_config(cls: Any, **fields: Any) -> Any:
    """``TrainConfig(**fields)``, its refusals naming the option the user typed
    (``--spike-penalty -1``, not ``TrainConfig.spike_penalty``)."""
    import re

    try:
        return cls(**fields)
    except ValueError as err:

        def option(m: re.Match) -> str:
            return _OPTION_OF.get(m.group(1), "--" + m.group(1).replace("_", "-"))

        raise ValueError(re.sub(r"TrainConfig\.(\w+)", option, str(err))) from None


def write_atomic(path: str, data: str | bytes) -> None:
    """Write ``data`` to ``path`` atomically (a failure is a one-line :class:`UsageError`)."""
    from neurofeat.atomic import atomic_write_bytes

    target = Path(path)  # checked up front by _check_outputs
    try:
        atomic_write_bytes(target, data.encode("utf-8") if isinstance(data, str) else data)
    except OSError as err:
        raise UsageError(f"cannot write {path}: {err.strerror or err}") from None


def emit(text: str, out: str | None) -> None:
    """``text`` to ``out`` (atomically; "wrote FILE" on stderr), or to stdout."""
    if out:
        write_atomic(out, text)
        print(f"wrote {out}", file=sys.stderr)
    else:
        print(text, end="" if text.endswith("\n") else "\n")


def included_categories(args: argparse.Namespace) -> tuple[str, ...] | None:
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
