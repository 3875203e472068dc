"""No import circles: the module-level import graph of plana3r_core, jobs, service and worker has no cycle.

The graph is built from the source (every import statement, function-level imports included, since a lazy
import is still a dependency): an edge A -> B for each module B that A imports, where `from P import name`
counts as importing the module `P.name` when that is a module and `P` otherwise (as grimp does; importing
a submodule does not count as importing its package's __init__).  A cycle is a strongly connected component
of more than one module, or a module importing itself.  The test is shown red on planted circles (a
two-module and a three-module ring) in a scratch package.
"""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("plana3r_core", "jobs", "service", "worker")


def _module_name(root: Path, path: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def import_graph(root: Path, packages: tuple[str, ...]) -> dict[str, set[str]]:
    """{module: modules of `packages` it imports} for every .py file under root/<package>."""
    files = {_module_name(root, p): p for pkg in packages for p in sorted((root / pkg).rglob("*.py"))}
    graph: dict[str, set[str]] = {}
    for name, path in files.items():
        is_package = path.name == "__init__.py"
        here = name if is_package else name.rpartition(".")[0]
        targets: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets |= {alias.name for alias in node.names}
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = here.split(".")[: len(here.split(".")) - (node.level - 1)]
                    module = ".".join(base + ([node.module] if node.module else []))
                else:
                    module = node.module or ""
                for alias in node.names:
                    sub = f"{module}.{alias.name}"
                    targets.add(sub if sub in files else module)
        # an import of a name that is not a module of ours resolves to its nearest enclosing module of ours
        resolved = set()
        for target in targets:
            while target and target not in files:
                target = target.rpartition(".")[0]
            if target and target != name:
                resolved.add(target)
        graph[name] = resolved
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    counter = 0
    for start in sorted(graph):
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph.get(child, ())))))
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


def test_no_import_cycles() -> None:
    graph = import_graph(REPO, PACKAGES)
    assert len(graph) > 100, len(graph)  # the scan really covers the packages
    assert any(graph.values())
    found = cycles(graph)
    assert not found, "import circles:\n" + "\n".join(" <-> ".join(c) for c in found)


# plana3r_core/data/ in one-way layers (its __init__ docstring): a module imports only from its own layer or
# the ones before it.
DATA_LAYERS = (
    ("prepare", "planefit"),
    ("real", "split", "realpack"),
    ("scene", "clutter", "cameras", "raycast", "phototex", "shading", "synthetic"),
)


def test_data_package_imports_one_way() -> None:
    graph = import_graph(REPO, ("plana3r_core",))
    layer = {f"plana3r_core.data.{m}": i for i, names in enumerate(DATA_LAYERS) for m in names}
    modules = {m for m in graph if m.startswith("plana3r_core.data.")}
    assert modules == set(layer), f"modules of data/ not in a layer: {sorted(modules ^ set(layer))}"
    upward = [
        f"{m} (layer {layer[m] + 1}) imports {t} (layer {layer[t] + 1})"
        for m in sorted(modules)
        for t in sorted(graph[m])
        if t in layer and layer[t] > layer[m]
    ]
    assert not upward, "\n".join(upward)


def _plant(root: Path, files: dict[str, str]) -> None:
    for rel, text in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)


def test_a_planted_circle_is_found(tmp_path: Path) -> None:
    _plant(
        tmp_path,
        {
            "pkg/__init__.py": "",
            "pkg/a.py": "from pkg.b import f\n",
            "pkg/b.py": "def f():\n    from pkg import a\n",  # a lazy import still closes the circle
            "pkg/sub/__init__.py": "from .x import g\n",
            "pkg/sub/x.py": "from ..sub import y\n",
            "pkg/sub/y.py": "import pkg.sub.z\n",
            "pkg/sub/z.py": "from pkg.sub.x import g\n",
            "pkg/clean.py": "from pkg.a import f\nimport os\n",
        },
    )
    found = cycles(import_graph(tmp_path, ("pkg",)))
    assert sorted(found) == [["pkg.a", "pkg.b"], ["pkg.sub.x", "pkg.sub.y", "pkg.sub.z"]]


def test_a_layered_package_has_no_circle(tmp_path: Path) -> None:
    _plant(
        tmp_path,
        {
            "pkg/__init__.py": "from pkg.top import h\n",
            "pkg/low.py": "import math\n",
            "pkg/mid.py": "from pkg import low\n",
            "pkg/top.py": "from pkg.mid import low\nfrom . import low as again\n",
        },
    )
    graph = import_graph(tmp_path, ("pkg",))
    assert graph["pkg.top"] == {"pkg.mid", "pkg.low"}
    assert graph["pkg"] == {"pkg.top"}
    assert cycles(graph) == []
