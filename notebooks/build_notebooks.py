"""Write the neurofeat notebooks from the cell sources below, run them, and save them with outputs.

Usage (from the repository root, in the project's virtual environment)::

    python notebooks/build_notebooks.py                 # all four notebooks
    python notebooks/build_notebooks.py energy_ann_vs_snn  # one of them

Each notebook's source is a plain, lintable Python file next to this one, ``<name>.py`` in the
percent cell format (``# %%`` starts a code cell, ``# %% [markdown]`` a Markdown cell written as
comments; ruff lints and formats them). It is built with ``nbformat``, executed top to bottom with
``nbclient`` (kernel ``python3``) and written atomically next to this file, so the committed
``.ipynb`` files always hold the outputs of a real run. ``tests/test_notebooks.py`` re-executes
the committed notebooks and checks that their cells are exactly those of the sources (edit the
``.py`` files, then rebuild; do not edit the ``.ipynb`` files by hand).

Every number in a notebook's prose is computed by a cell: the prose that quotes results is
rendered from code with ``IPython.display.Markdown``; the static Markdown cells quote no results.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import nbformat
from nbclient import NotebookClient

from energy.atomic import atomic_write_text

__all__ = [
    "NOTEBOOKS",
    "build_notebook",
    "execute_notebook",
    "main",
    "read_cells",
    "write_notebook",
]

HERE = Path(__file__).resolve().parent
KERNEL_NAME = "python3"
CELL_TIMEOUT_S = 600

CELL_MARKER = "# %%"
MARKDOWN_MARKER = "# %% [markdown]"


def read_cells(path: Path) -> list[tuple[str, str]]:
    """The cells of a percent-format source: ``(kind, source)`` with kind ``"code"`` or
    ``"markdown"``. A ``# %%`` line starts a code cell, ``# %% [markdown]`` a Markdown cell whose
    lines are comments (``# text``, ``#`` for an empty line); cells are stripped of blank lines
    around them."""
    cells: list[tuple[str, list[str]]] = []
    for line in path.read_text(encoding="utf-8").split("\n"):
        if line.strip() == MARKDOWN_MARKER:
            cells.append(("markdown", []))
        elif line.strip() == CELL_MARKER:
            cells.append(("code", []))
        elif cells:
            kind, lines = cells[-1]
            if kind == "markdown" and line.strip():
                if not line.startswith("#"):
                    raise ValueError(f"{path}: a Markdown cell line must be a comment: {line!r}")
                line = line[2:] if line.startswith("# ") else line[1:]
            lines.append(line)
        elif line.strip():
            raise ValueError(f"{path}: text before the first {CELL_MARKER} cell: {line!r}")
    return [(kind, "\n".join(lines).strip("\n")) for kind, lines in cells]


#: The notebooks, each built from ``notebooks/<name>.py``.
NOTEBOOKS: tuple[str, ...] = (
    "quantisation_error_vs_D",
    "spiking_activations",
    "energy_ann_vs_snn",
    "spiking_energy_vs_auc",
)


def build_notebook(name: str) -> nbformat.NotebookNode:
    """The notebook ``name`` (a key of :data:`NOTEBOOKS`), without outputs."""
    if name not in NOTEBOOKS:
        raise ValueError(f"unknown notebook {name!r}; expected one of {', '.join(NOTEBOOKS)}")
    nb = nbformat.v4.new_notebook()
    nb.metadata["kernelspec"] = {
        "name": KERNEL_NAME,
        "display_name": "Python 3",
        "language": "python",
    }
    nb.metadata["language_info"] = {"name": "python"}
    for kind, source in read_cells(HERE / f"{name}.py"):
        if kind == "markdown":
            nb.cells.append(nbformat.v4.new_markdown_cell(source))
        else:
            nb.cells.append(nbformat.v4.new_code_cell(source))
    # Stable cell ids, so a rebuild without source changes gives the same file.
    for i, cell in enumerate(nb.cells):
        cell["id"] = f"{name[:20]}-{i:02d}"
    return nb


def execute_notebook(
    nb: nbformat.NotebookNode, timeout_s: int = CELL_TIMEOUT_S, cwd: Path = HERE
) -> nbformat.NotebookNode:
    """Run every cell of ``nb`` in a fresh ``python3`` kernel (in place); raise on a cell error."""
    client = NotebookClient(
        nb,
        timeout=timeout_s,
        kernel_name=KERNEL_NAME,
        resources={"metadata": {"path": str(cwd)}},
        record_timing=False,  # no per-cell timestamps: a rebuild without changes diffs clean
    )
    client.execute()
    return nb


def write_notebook(nb: nbformat.NotebookNode, path: Path) -> Path:
    """Write ``nb`` to ``path`` with the one atomic writer (:func:`energy.atomic.atomic_write`)."""
    nbformat.validate(nb)
    return atomic_write_text(path, nbformat.writes(nb) + "\n")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "names", nargs="*", help=f"notebooks to build (default all): {list(NOTEBOOKS)}"
    )
    parser.add_argument("--timeout", type=int, default=CELL_TIMEOUT_S, help="per-cell timeout, s")
    args = parser.parse_args(argv)
    names = args.names or list(NOTEBOOKS)
    for name in names:
        if name not in NOTEBOOKS:
            parser.error(f"unknown notebook {name!r}; expected one of {', '.join(NOTEBOOKS)}")
    for name in names:
        start = time.perf_counter()
        nb = execute_notebook(build_notebook(name), args.timeout)
        path = write_notebook(nb, HERE / f"{name}.ipynb")
        print(f"{path}: executed in {time.perf_counter() - start:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
