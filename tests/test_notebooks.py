"""The notebooks under ``notebooks/`` run top to bottom, are committed with their outputs, and are
exactly what ``notebooks/build_notebooks.py`` generates (so an edit of the generator without a
rebuild, or a hand-edited notebook, fails here).

Executing a notebook starts a ``python3`` Jupyter kernel (ipykernel, installed with the ``dev``
extra) and runs the real library on the shipped sample recording: about 10-25 s per notebook on
the 2-core CI machine.
"""

from __future__ import annotations

import copy
import importlib.util
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient
from nbclient.exceptions import CellExecutionError

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOK_DIR = ROOT / "notebooks"
NAMES = (
    "quantisation_error_vs_D",
    "spiking_activations",
    "energy_ann_vs_snn",
    "spiking_energy_vs_auc",
)
CELL_TIMEOUT_S = 240


def _generator():
    spec = importlib.util.spec_from_file_location(
        "build_notebooks", NOTEBOOK_DIR / "build_notebooks.py"
    )
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _read(name: str) -> nbformat.NotebookNode:
    path = NOTEBOOK_DIR / f"{name}.ipynb"
    assert path.is_file(), f"{path} is missing; run python notebooks/build_notebooks.py {name}"
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    return nb


def _code_cells(nb: nbformat.NotebookNode) -> list[nbformat.NotebookNode]:
    return [c for c in nb.cells if c.cell_type == "code"]


def _output_kinds(cell: nbformat.NotebookNode) -> set[str]:
    kinds = set()
    for out in cell.get("outputs", []):
        if out.output_type == "stream":
            kinds.add(f"stream:{out.name}")
        elif out.output_type in ("display_data", "execute_result"):
            kinds.update(out.data.keys())
        elif out.output_type == "error":
            kinds.add("error")
    return kinds


def _check_outputs(nb: nbformat.NotebookNode, name: str) -> None:
    """Cells that print, plot or render prose hold that output; no cell holds an error."""
    checked = 0
    for i, cell in enumerate(_code_cells(nb)):
        kinds = _output_kinds(cell)
        where = f"{name}: code cell {i} ({cell.source.splitlines()[0]!r})"
        assert "error" not in kinds, f"{where} holds an error output"
        if "def show(" in cell.source:  # the setup cell defines the renderer, calls nothing
            continue
        if "print(" in cell.source:
            assert "stream:stdout" in kinds, f"{where} prints but holds no printed output"
            checked += 1
        if "show(" in cell.source:
            assert "image/png" in kinds, f"{where} plots but holds no PNG"
            checked += 1
        if "Markdown(" in cell.source:
            assert "text/markdown" in kinds, f"{where} renders no Markdown"
            checked += 1
    assert checked >= 5, f"{name}: only {checked} outputs checked; the notebook lost its cells?"


@pytest.mark.parametrize("name", NAMES)
def test_committed_notebook_matches_its_generator(name):
    committed = _read(name)
    built = _generator().build_notebook(name)
    assert [(c.cell_type, c.source) for c in committed.cells] == [
        (c.cell_type, c.source) for c in built.cells
    ], f"{name}.ipynb is stale: rebuild it with python notebooks/build_notebooks.py {name}"


@pytest.mark.parametrize("name", NAMES)
def test_committed_notebook_holds_the_outputs_of_a_full_run(name):
    nb = _read(name)
    cells = _code_cells(nb)
    counts = [c.get("execution_count") for c in cells]
    assert counts == list(range(1, len(cells) + 1)), (
        f"{name}: execution counts {counts} are not one top-to-bottom run"
    )
    _check_outputs(nb, name)


@pytest.mark.parametrize("name", NAMES)
def test_notebook_runs_top_to_bottom(name):
    nb = copy.deepcopy(_read(name))
    for cell in _code_cells(nb):
        cell.outputs = []
        cell.execution_count = None
    client = NotebookClient(
        nb,
        timeout=CELL_TIMEOUT_S,
        kernel_name="python3",
        resources={"metadata": {"path": str(NOTEBOOK_DIR)}},
    )
    try:
        client.execute()
    except CellExecutionError as err:  # the message holds the cell source and the traceback
        pytest.fail(f"{name}.ipynb failed:\n{err}")
    _check_outputs(nb, name)
