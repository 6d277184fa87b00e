"""The package layout of issue 12 stays: no import circle, imports point neurofeat -> energy ->
neurons, no module over 600 lines, a handful of top-level neurofeat modules."""

from __future__ import annotations

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _tool():
    spec = importlib.util.spec_from_file_location(
        "import_cycles", ROOT / "tools" / "import_cycles.py"
    )
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_no_import_circle_and_no_import_against_the_layers():
    tool = _tool()
    graph = tool.import_graph(ROOT, runtime=False)
    assert "neurofeat.models.loading" in graph and "neurons.signed" in graph
    assert tool.circles(graph) == []
    layer = {p: i for i, p in enumerate(tool.PACKAGES)}
    against = [(a, b) for a, deps in graph.items() for b in deps
               if layer[b.split(".")[0]] > layer[a.split(".")[0]]]  # fmt: skip
    assert against == []


def test_the_circle_finder_finds_a_circle():
    tool = _tool()
    assert tool.circles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_modules_are_small_and_neurofeat_is_its_stage_folders():
    sizes = {
        str(p.relative_to(ROOT)): len(p.read_text(encoding="utf-8").splitlines())
        for package in ("neurons", "neurofeat")
        for p in (ROOT / package).rglob("*.py")
    }
    assert {p: n for p, n in sizes.items() if n > 600} == {}
    top = sorted(p.name for p in (ROOT / "neurofeat").glob("*.py"))
    assert top == [
        "__init__.py", "__main__.py", "_lazy.py", "_progress.py", "atomic.py", "workflows.py",
    ]  # fmt: skip
