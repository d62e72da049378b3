"""The package's import graph has no cycle: modules depend in one direction.

Every import counts, at the top of a file or inside a function (a deferred import still ties the two
modules together), read from the source with ``ast``; ``from package import name`` counts as an import
of ``package.name`` when that is a module.
"""

from __future__ import annotations

import ast
import graphlib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("auv_env", "baselines", "training")


def _modules(root: Path, packages) -> dict[str, Path]:
    found = {}
    for package in packages:
        for path in (root / package).rglob("*.py"):
            parts = path.relative_to(root).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            found[name] = path
    return found


def _imports(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The package modules ``name`` imports (a package's own ``__init__`` importing its submodules
    is how a package presents them, not a dependency, and is left out)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    targets = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            targets.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            for alias in node.names:
                full = f"{base}.{alias.name}"
                targets.add(full if full in modules else base)
    found = set()
    for target in targets:
        while target and target not in modules:  # a name inside a module: the module
            target = target.rpartition(".")[0]
        if target and target != name and not (path.name == "__init__.py" and target.startswith(name + ".")):
            found.add(target)
    return found


def _cycle(root: Path, packages) -> list[str] | None:
    modules = _modules(root, packages)
    graph = {name: _imports(name, path, modules) for name, path in modules.items()}
    try:
        list(graphlib.TopologicalSorter(graph).static_order())
    except graphlib.CycleError as err:
        return err.args[1]
    return None


def test_the_import_graph_has_no_cycle():
    cycle = _cycle(ROOT, PACKAGES)
    assert cycle is None, f"import cycle: {' -> '.join(cycle)}"


def test_a_deferred_or_relative_import_that_closes_a_loop_is_a_cycle(tmp_path):
    package = tmp_path / "pkg"
    (package / "sub").mkdir(parents=True)
    (package / "__init__.py").write_text("from pkg.sub import b\n")  # presenting a submodule: no edge
    (package / "a.py").write_text("def f():\n    from pkg.sub.b import g\n")
    (package / "sub" / "__init__.py").write_text("")
    (package / "sub" / "b.py").write_text("def g():\n    pass\n")
    assert _cycle(tmp_path, ["pkg"]) is None
    (package / "sub" / "b.py").write_text("from .. import a\n")
    assert _cycle(tmp_path, ["pkg"]) in (["pkg.a", "pkg.sub.b", "pkg.a"], ["pkg.sub.b", "pkg.a", "pkg.sub.b"])
