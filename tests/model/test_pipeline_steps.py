"""The pipeline's module docstring lists the steps `reconstruct` runs, in its order (plana3r_core/pipeline):
validate, the `steps` tuple, then render and planes."""

from __future__ import annotations

import ast
import inspect
import re

from plana3r_core import pipeline


def _steps_run() -> list[str]:
    tree = ast.parse(inspect.getsource(pipeline.reconstruct))
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign) and any(getattr(t, "id", "") == "steps" for t in node.targets):
            return [elt.id.lstrip("_") for elt in node.value.elts]
    raise AssertionError("reconstruct has no `steps = (...)` tuple")


def test_docstring_lists_the_steps_the_code_runs() -> None:
    doc = pipeline.__doc__
    listed = re.search(r"\n\n((?:\s+(?:->\s*)?\w+(?:\s*->\s*\w+)*\n)+)", doc).group(1)
    names = [n.strip() for n in listed.replace("\n", " ").split("->")]
    assert names == ["validate", *_steps_run(), "render", "planes"]
    missing = [name for name in names if f"`{name}`" not in doc]
    assert not missing, f"steps not described: {missing}"
    sentences = [s.strip() for s in re.split(r"(?<=\.)\s+", " ".join(doc.split())) if len(s) > 40]
    assert len(sentences) == len(set(sentences)), "a sentence is repeated"
