"""Import layers (docs/architecture.md): ext/ below plana3r_core below the applications below the CLI.

The kernel package (`plana3r_ext`, folder ext/) imports nothing from the library or the applications: the
library imports the kernels, never the other way round (so the kernels can be built, tested and
self-checked alone).  The library (`plana3r_core`) imports no application package, the benchmarks or the
CLI.  Nothing imports the CLI (`plana3r_cli`): it stands above every package.  Checked on the source:
every import statement of every module (function-level imports included), and string literals naming a
module for importlib.
"""

from __future__ import annotations

import ast
from pathlib import Path

import plana3r_ext

import plana3r_core

EXT = Path(plana3r_ext.__file__).resolve().parent
CORE = Path(plana3r_core.__file__).resolve().parent
REPO = CORE.parent
APPS = ("service", "worker", "jobs", "bench", "plana3r_cli")
FORBIDDEN = ("plana3r_core", *APPS)


def _imports(tree: ast.AST, statements_only: bool = False) -> list[tuple[int, str]]:
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.append((node.lineno, node.module))
        elif not statements_only and isinstance(node, ast.Constant) and isinstance(node.value, str):
            # "plana3r_core.render" passed to importlib.import_module / __import__
            head = node.value.split(".")[0]
            if head in FORBIDDEN and node.value.replace(".", "").replace("_", "").isalnum():
                found.append((node.lineno, node.value))
    return found


def _top(module: str) -> str:
    return module.split(".")[0]


def test_scanner_sees_every_kind_of_import() -> None:
    code = "import plana3r_core\nfrom service.app import x\ndef f():\n    import worker.tasks\n"
    code += "importlib.import_module('plana3r_core.render')\nfrom . import common\n"
    names = sorted(m for _, m in _imports(ast.parse(code)))
    assert names == ["plana3r_core", "plana3r_core.render", "service.app", "worker.tasks"]


def _violations(root: Path, forbidden: tuple[str, ...], statements_only: bool = False) -> list[str]:
    files = sorted(root.rglob("*.py"))
    assert len(files) >= 6, files  # the scan really covers the package
    return [
        f"{path.relative_to(root)}:{line}: {module}"
        for path in files
        for line, module in _imports(ast.parse(path.read_text(), str(path)), statements_only)
        if _top(module) in forbidden
    ]


def test_kernel_package_imports_nothing_from_the_library() -> None:
    bad = _violations(EXT, FORBIDDEN)
    assert not bad, "plana3r_ext must not import the library or the applications:\n" + "\n".join(bad)


def test_library_imports_no_application_package() -> None:
    bad = _violations(CORE, APPS)
    assert not bad, "plana3r_core must not import service, worker, jobs, bench or the CLI:\n" + "\n".join(bad)


def test_nothing_imports_the_cli() -> None:
    """The CLI sits above every package.  Only import statements count here: the `plana3r serve`
    supervisor starts its workers as `python -m plana3r_cli worker` processes, which imports nothing."""
    packages = ("plana3r_core", "ext", "jobs", "service", "worker", "bench")
    bad = [
        f"{p}/{v}" for p in packages for v in _violations(REPO / p, ("plana3r_cli",), statements_only=True)
    ]
    assert not bad, "nothing may import plana3r_cli:\n" + "\n".join(bad)


RESEARCH = REPO / "scripts" / "research"
PRODUCT = ("plana3r_core", "plana3r_cli", "jobs", "service", "worker", "bench")


def _research_uses(tree: ast.AST, stems: set[str]) -> list[tuple[int, str]]:
    """Imports of the research probes: `scripts...` or a probe's module name (as after a sys.path insert),
    and calls that load code from scripts/research (runpy.run_path, sys.path.insert/append, importlib)."""
    found = [(line, m) for line, m in _imports(tree, statements_only=True) if _top(m) in {"scripts", *stems}]
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and getattr(node.func, "attr", "") in {
            "run_path",
            "insert",
            "append",
            "spec_from_file_location",
            "import_module",
        }:
            text = ast.unparse(node)
            if "research" in text or any(f"'{s}'" in text or f'"{s}"' in text for s in stems):
                found.append((node.lineno, text))
    return found


def test_scanner_sees_research_imports() -> None:
    stems = {"depth_shape_probe"}
    code = "import scripts.research.x\nfrom depth_shape_probe import f\nimport sys\n"
    code += (
        "sys.path.insert(0, str(REPO / 'scripts' / 'research'))\nrunpy.run_path('scripts/research/x.py')\n"
    )
    code += "import plana3r_core\nsys.path.insert(0, here)\n"
    assert [line for line, _ in _research_uses(ast.parse(code), stems)] == [1, 2, 4, 5]


def test_product_imports_nothing_from_scripts_research() -> None:
    stems = {p.stem for p in RESEARCH.rglob("*.py")}
    assert {"depth_shape_probe", "scale_probe"} <= stems, stems
    bad = [
        f"{path.relative_to(REPO)}:{line}: {what}"
        for package in PRODUCT
        for path in sorted((REPO / package).rglob("*.py"))
        for line, what in _research_uses(ast.parse(path.read_text(), str(path)), stems)
    ]
    assert not bad, "the product must not use scripts/research:\n" + "\n".join(bad)
