"""Import circles and layer violations of ``neurons/``, ``energy/``, ``neurofeat/``, from the ast.

Every import statement counts, those inside functions and under ``if TYPE_CHECKING:`` included
(``--runtime`` leaves the latter out). An import of ``pkg.name`` is an edge to the submodule when
``name`` is one, else to the package. The script prints the imports that point against
``neurofeat -> energy -> neurons`` and the strongly connected components with more than one
module (Tarjan), and exits 1 if there is either::

    python tools/import_cycles.py [ROOT] [--runtime]
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

PACKAGES = ("neurons", "energy", "neurofeat")


def modules(root: Path) -> dict[str, tuple[Path, bool]]:
    """``{dotted name: (file, is_package)}`` of every module of :data:`PACKAGES`."""
    found = {}
    for package in PACKAGES:
        for path in (root / package).rglob("*.py"):
            parts = list(path.relative_to(root).with_suffix("").parts)
            is_package = parts[-1] == "__init__"
            found[".".join(parts[:-1] if is_package else parts)] = (path, is_package)
    return found


class _Imports(ast.NodeVisitor):
    def __init__(self, runtime: bool) -> None:
        self.runtime = runtime
        self.nodes: list[ast.Import | ast.ImportFrom] = []

    def visit_If(self, node: ast.If) -> None:
        test = node.test
        name = test.id if isinstance(test, ast.Name) else getattr(test, "attr", None)
        if self.runtime and name == "TYPE_CHECKING":
            for child in node.orelse:
                self.visit(child)
            return
        self.generic_visit(node)

    def visit_Import(self, node: ast.Import) -> None:
        self.nodes.append(node)

    def visit_ImportFrom(self, node: ast.ImportFrom) -> None:
        self.nodes.append(node)


def targets(name: str, is_package: bool, node: ast.Import | ast.ImportFrom, known) -> list[str]:
    if isinstance(node, ast.Import):
        return [alias.name for alias in node.names]
    base = name if is_package else name.rsplit(".", 1)[0]
    if node.level:
        for _ in range(node.level - 1):
            base = base.rsplit(".", 1)[0]
        target = base + (f".{node.module}" if node.module else "")
    else:
        target = node.module or ""
    return [
        f"{target}.{alias.name}" if f"{target}.{alias.name}" in known else target
        for alias in node.names
    ]


def import_graph(root: Path, runtime: bool) -> dict[str, set[str]]:
    known = modules(root)
    graph: dict[str, set[str]] = {}
    for name, (path, is_package) in known.items():
        visitor = _Imports(runtime)
        visitor.visit(ast.parse(path.read_text(encoding="utf-8")))
        deps = set()
        for node in visitor.nodes:
            for target in targets(name, is_package, node, known):
                while target not in known and "." in target:
                    target = target.rsplit(".", 1)[0]
                if target in known and target != name:
                    deps.add(target)
        graph[name] = deps
    return graph


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    for start in graph:
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1:
                    found.append(sorted(component))
    return found


def main(argv: list[str]) -> int:
    runtime = "--runtime" in argv
    paths = [a for a in argv if not a.startswith("--")]
    graph = import_graph(Path(paths[0] if paths else "."), runtime)
    layer = {p: i for i, p in enumerate(PACKAGES)}
    against = sorted(
        (a, b) for a, deps in graph.items() for b in deps
        if layer[b.split(".")[0]] > layer[a.split(".")[0]]
    )  # fmt: skip
    found = circles(graph)
    kind = "runtime imports" if runtime else "all imports, TYPE_CHECKING included"
    print(f"{len(graph)} modules, {sum(map(len, graph.values()))} import edges ({kind})")
    print("imports against neurofeat -> energy -> neurons:", against or "none")
    print("import circles:", found or "none")
    return 1 if against or found else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
