"""Import layers (docs/architecture.md): ext/ below plana3r_core below the applications.

The kernel package (`plana3r_ext`, folder ext/) imports nothing from the library or the applications: the
library imports the kernels, never the other way round (so the kernels can be built, tested and
self-checked alone).  The library (`plana3r_core`) imports no application package.  Checked on the source:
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
APPS = ("service", "worker", "jobs")
FORBIDDEN = ("plana3r_core", *APPS)
# The command table names the service's and worker's modules for importlib; the CLI entry point is to move
# above all three packages (issue 15), which removes this exception.
CORE_EXCEPTIONS = {"cli.py"}


def _imports(tree: ast.AST) -> list[tuple[int, str]]:
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.append((node.lineno, node.module))
        elif isinstance(node, ast.Constant) and isinstance(node.value, str):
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


def _violations(root: Path, forbidden: tuple[str, ...], exceptions: set[str] = frozenset()) -> list[str]:
    files = sorted(p for p in root.rglob("*.py") if str(p.relative_to(root)) not in exceptions)
    assert len(files) >= 6, files  # the scan really covers the package
    return [
        f"{path.relative_to(root)}:{line}: {module}"
        for path in files
        for line, module in _imports(ast.parse(path.read_text(), str(path)))
        if _top(module) in forbidden
    ]


def test_kernel_package_imports_nothing_from_the_library() -> None:
    bad = _violations(EXT, FORBIDDEN)
    assert not bad, "plana3r_ext must not import the library or the applications:\n" + "\n".join(bad)


def test_library_imports_no_application_package() -> None:
    bad = _violations(CORE, APPS, CORE_EXCEPTIONS)
    assert not bad, "plana3r_core must not import service, worker or jobs:\n" + "\n".join(bad)
