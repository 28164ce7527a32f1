"""Imports inside the package run one way, frontend -> data -> model -> eval (CONTRIBUTING's layout):
a folder may import the folders before it, never one after it. Read from the source with ``ast``,
lazy imports inside functions included, so no module has to be imported to check it."""

from __future__ import annotations

import ast
from pathlib import Path
from typing import Iterator, Tuple

PACKAGE = Path(__file__).resolve().parents[1] / "sparsepose_method"
LAYERS = ("frontend", "data", "model", "eval")
"""The data's path, in order: a layer may import only the layers before it (and top-level modules)."""

KNOWN_UPWARD_IMPORTS = {
    # The given backend reads the posed formats through data/'s readers, which data/ needs for its own
    # parsing too; moving the readers out of data/ is left for a change of its own.
    ("frontend/given_poses.py", "sparsepose_method.data.scene_readers"),
}
"""Upward imports that exist today, each with why; a new one fails the test, and so does a listed one
that is gone (so the list cannot go stale)."""


def imported_modules(source: str, package: str) -> Iterator[str]:
    """Every absolute module name ``source`` (a module of ``package``, e.g. ``sparsepose_method.data``)
    imports, at any depth; ``from a import b`` gives ``a`` and ``a.b``, so ``from sparsepose_method
    import eval`` counts as an import of ``eval``, and relative imports are resolved against ``package``."""
    package_parts = tuple(package.split("."))
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            yield from (alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package_parts[: len(package_parts) - node.level + 1]
                base = ".".join(anchor + ((base,) if base else ()))
            yield base
            yield from (f"{base}.{alias.name}" for alias in node.names)


def layer_of_module(module: str) -> str:
    """The layer a ``sparsepose_method.<layer>...`` module belongs to; "" for anything else."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[0] == "sparsepose_method" and parts[1] in LAYERS else ""


def imported_layer_module(module: str) -> str:
    """``sparsepose_method.<layer>.<module>``, the file an import reaches (names imported from it dropped),
    so that one import statement is one finding."""
    return ".".join(module.split(".")[:3])


def upward_imports() -> Iterator[Tuple[str, str]]:
    """``(file relative to the package, module)`` for each import of a later layer than the file's own;
    ``set(...)`` of it holds each pair once."""
    for layer in LAYERS:
        allowed = set(LAYERS[: LAYERS.index(layer) + 1])
        for source_file in sorted((PACKAGE / layer).rglob("*.py")):
            package = ".".join(source_file.relative_to(PACKAGE.parent).parent.parts)
            for module in set(imported_modules(source_file.read_text(), package)):
                target = layer_of_module(module)
                if target and target not in allowed:
                    yield source_file.relative_to(PACKAGE).as_posix(), imported_layer_module(module)


def test_no_layer_imports_a_later_one():
    found = set(upward_imports())
    new = sorted(found - KNOWN_UPWARD_IMPORTS)
    assert not new, (
        "imports against the direction frontend -> data -> model -> eval (move what both sides need to a "
        f"top-level module such as sparsepose_method/geometry.py): {new}"
    )
    gone = sorted(KNOWN_UPWARD_IMPORTS - found)
    assert not gone, f"KNOWN_UPWARD_IMPORTS lists imports that no longer exist; remove them: {gone}"


def test_data_and_model_import_nothing_from_eval():
    """The rule this module was written for, stated on its own: no exception list applies to it."""
    offending = sorted((f, m) for f, m in upward_imports() if layer_of_module(m) == "eval")
    assert offending == []


def test_the_walk_sees_lazy_and_relative_imports():
    """The checker itself: an import inside a function and relative ones are all found, by their
    absolute names."""
    source = (
        "def f():\n    from sparsepose_method.eval.report import x\n"
        "from ..model import losses\nfrom . import scene_plan\nimport sparsepose_method.eval\n"
    )
    modules = set(imported_modules(source, "sparsepose_method.data"))
    assert {
        "sparsepose_method.eval.report",
        "sparsepose_method.model.losses",
        "sparsepose_method.data.scene_plan",
        "sparsepose_method.eval",
    } <= modules
    assert {layer_of_module(m) for m in modules} >= {"eval", "model", "data"}
