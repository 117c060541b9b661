"""The layering of ARCHITECTURE.md, checked on every import statement of the package (function-level ones too)."""

import ast
from pathlib import Path

import pytest

import tubedagger

PACKAGE = Path(tubedagger.__file__).parent
UTILITIES = {"io_utils", "plotting", "progress", "programs", "warning_filters", "provenance"}
"""Modules of no layer: any layer may import them."""

# layer -> the layers (top-level subpackages of tubedagger) it may import, besides itself and the utilities.
ALLOWED = {
    "envs": set(),
    "experts": {"envs"},
    "tube": {"envs"},
    "loop": {"envs", "experts", "tube"},
    "experiments": {"envs", "experts", "tube", "loop"},
    "host": {"envs", "experts", "tube", "loop", "experiments"},
}
CLI = {"cli", "cli_tube", "cli_host", "cli_common"}


def _layer(path: Path) -> str:
    parts = path.relative_to(PACKAGE).with_suffix("").parts
    return parts[0]


def _imports(path: Path):
    """(line, imported tubedagger top-level module) of every import in a file."""
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            # `from tubedagger import x` imports the module tubedagger.x; `from tubedagger.x import y` imports x.
            names = ([f"tubedagger.{alias.name}" for alias in node.names] if node.module == "tubedagger"
                     else [node.module])
        else:
            continue
        for name in names:
            parts = name.split(".")
            if parts[0] == "tubedagger" and len(parts) > 1:
                yield node.lineno, parts[1]


MODULES = sorted(p for p in PACKAGE.rglob("*.py") if "shipped" not in p.parts)


def test_the_package_has_every_layer():
    assert {_layer(p) for p in MODULES} >= set(ALLOWED) | CLI


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_imports_follow_the_layers(path):
    layer = _layer(path)
    bad = []
    for line, target in _imports(path):
        if target in UTILITIES or target == layer or target.startswith("__"):  # __version__: the package root
            continue
        if layer in CLI or layer in UTILITIES or layer == "__init__":
            if target in CLI and layer not in CLI:
                bad.append((line, target))
            continue
        if target in CLI or target not in ALLOWED.get(layer, set()):
            bad.append((line, target))
    assert not bad, f"{path.relative_to(PACKAGE)} imports " + ", ".join(f"tubedagger.{t} (line {n})" for n, t in bad)


def test_the_package_has_no_import_circle():
    """No module imports, through any chain of top-level or function-level imports, itself."""
    graph = {}
    for path in MODULES:
        name = ".".join(path.relative_to(PACKAGE).with_suffix("").parts).removesuffix(".__init__")
        graph[name] = set()
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0 and \
                    node.module.startswith("tubedagger."):
                graph[name].add(node.module.removeprefix("tubedagger."))
            elif isinstance(node, ast.Import):
                graph[name] |= {a.name.removeprefix("tubedagger.") for a in node.names
                                if a.name.startswith("tubedagger.")}
    # Only the CLI modules: the layers above already forbid circles between subpackages; inside a subpackage
    # its package __init__ re-exports its modules by design.
    cli = {m for m in graph if m in CLI}
    seen_path = []

    def visit(module):
        if module in seen_path:
            raise AssertionError(" -> ".join(seen_path[seen_path.index(module):] + [module]))
        seen_path.append(module)
        for target in sorted(graph.get(module, ()) & cli):
            visit(target)
        seen_path.pop()

    for module in sorted(cli):
        visit(module)
