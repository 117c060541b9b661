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


def _name_table(node: ast.expr) -> dict[str, str] | None:
    """{name: module} of a lazy package's table (`_EXPORTS = {"Tube": "tube", **dict.fromkeys(("a", "b"), "io")}`),
    or None where `node` is no such literal."""
    if not isinstance(node, ast.Dict):
        return None
    table = {}
    try:
        for key, value in zip(node.keys, node.values):
            if key is None:  # **dict.fromkeys((names...), "module")
                if not (isinstance(value, ast.Call) and ast.unparse(value.func) == "dict.fromkeys"):
                    return None
                names, module = (ast.literal_eval(arg) for arg in value.args)
                table.update(dict.fromkeys(names, module))
            else:
                table[ast.literal_eval(key)] = ast.literal_eval(value)
    except ValueError:  # not a literal
        return None
    return table if all(isinstance(k, str) and isinstance(v, str) for k, v in table.items()) else None


def import_graph(root: Path, package: str) -> dict[str, set[str]]:
    """{module: the modules it imports} over every module of the package at `root` (dotted names, a package
    by its own name), through top-level and function-level imports alike.

    `from package.pkg import X` is an edge to the module `pkg.X` where X is one, else to the module `pkg`'s
    __init__ takes X from (its own `from package.pkg.mod import X`, or a lazy table of names to modules as
    `loop._EXPORTS`), else to `pkg` itself. Importing `pkg.mod` runs `pkg`'s __init__ first: that is an edge
    into `pkg` too, counted (as every edge into a package's __init__) only from modules outside `pkg`, since
    an __init__ that re-exports its modules is no circle with them.
    """
    paths = {}
    for path in sorted(root.rglob("*.py")):
        parts = (package,) + path.relative_to(root).with_suffix("").parts
        paths[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    trees = {name: ast.parse(path.read_text(), filename=str(path)) for name, path in paths.items()}
    packages = {name for name, path in paths.items() if path.name == "__init__.py"}
    exports: dict[str, dict[str, str]] = {}
    for name in packages:
        table = {}
        for node in ast.walk(trees[name]):
            if isinstance(node, ast.ImportFrom) and node.level == 0 and (node.module or "").startswith(name + "."):
                table.update({alias.asname or alias.name: node.module for alias in node.names})
            elif isinstance(node, ast.Assign) and (lazy := _name_table(node.value)) is not None:
                table.update({k: f"{name}.{v}" for k, v in lazy.items() if f"{name}.{v}" in paths})
        exports[name] = table

    def inside(module: str, pkg: str) -> bool:
        return module == pkg or module.startswith(pkg + ".")

    graph = {}
    for name, tree in trees.items():
        targets = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                targets |= {alias.name for alias in node.names}
            elif isinstance(node, ast.ImportFrom):
                if node.level:  # relative: from the module's own package, up level - 1
                    here = name.split(".") if name in packages else name.split(".")[:-1]
                    base = ".".join(here[:len(here) - node.level + 1] + ([node.module] if node.module else []))
                else:
                    base = node.module or ""
                for alias in node.names:
                    if f"{base}.{alias.name}" in paths:
                        targets.add(f"{base}.{alias.name}")
                    else:
                        targets.add(exports.get(base, {}).get(alias.name, base))
        edges = set()
        for target in targets:
            if not inside(target, package):
                continue
            parts = target.split(".")
            for i in range(2, len(parts) + 1):  # the target and every package above it, the root's __init__ aside
                step = ".".join(parts[:i])
                if step in paths and (step not in packages or not inside(name, step)):
                    edges.add(step)
        graph[name] = edges - {name} if name in packages else edges
    return graph


def import_circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every circle of `graph`, one per strongly connected component (Tarjan's algorithm), each as a path
    a -> ... -> a through its component."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    components = []

    def connect(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        for target in sorted(graph.get(node, ())):
            if target not in index:
                connect(target)
                low[node] = min(low[node], low[target])
            elif target in stack:
                low[node] = min(low[node], index[target])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                component.append(member)
                if member == node:
                    break
            if len(component) > 1 or node in graph.get(node, ()):
                components.append(set(component))

    for node in sorted(graph):
        if node not in index:
            connect(node)
    circles = []
    for component in components:
        start = min(component)
        paths = {start: [start]}  # breadth first, inside the component, back to the start
        queue = [start]
        while queue:
            node = queue.pop(0)
            if start in graph.get(node, ()) and (node != start or len(component) == 1):
                circles.append(paths[node] + [start])
                break
            for target in sorted(graph.get(node, set()) & component):
                if target not in paths:
                    paths[target] = paths[node] + [target]
                    queue.append(target)
    return sorted(circles)


def test_the_circle_finder_finds_every_circle_and_only_circles():
    graph = {"a": {"b"}, "b": {"c", "d"}, "c": {"a"}, "d": set(), "e": {"e"}, "f": {"a", "g"}, "g": {"f"},
             "h": {"d"}}
    assert import_circles(graph) == [["a", "b", "c", "a"], ["e", "e"], ["f", "g", "f"]]
    assert import_circles({"a": {"b", "c"}, "b": {"c"}, "c": set(), "d": {"a"}}) == []


def test_the_import_graph_sees_function_level_imports_and_resolves_re_exports(tmp_path):
    files = {
        "__init__.py": "",
        "low.py": "def f():\n    from pkg.sub import thing\n",
        "sub/__init__.py": "from pkg.sub.mod import thing\n",
        "sub/mod.py": "import pkg.sub.other\nthing = 1\n",
        "sub/other.py": "from pkg.sub import mod\n",
        "lazy/__init__.py": '_EXPORTS = {"a": "one", **dict.fromkeys(("b",), "two")}\n',
        "lazy/one.py": "", "lazy/two.py": "from pkg.lazy import a, b\n",
    }
    for name, text in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    graph = import_graph(tmp_path, "pkg")
    assert graph["pkg.low"] == {"pkg.sub", "pkg.sub.mod"}  # the __init__ it runs, and the module X comes from
    assert graph["pkg.sub"] == {"pkg.sub.mod"}
    assert graph["pkg.sub.mod"] == {"pkg.sub.other"}  # no edge back into its own package's __init__
    assert graph["pkg.lazy.two"] == {"pkg.lazy.one", "pkg.lazy.two"}  # b names this very module
    assert import_circles(graph) == [["pkg.lazy.two", "pkg.lazy.two"], ["pkg.sub.mod", "pkg.sub.other",
                                                                        "pkg.sub.mod"]]


def test_the_package_has_no_import_circle():
    """No module imports, through any chain of top-level or function-level imports, itself."""
    graph = import_graph(PACKAGE, "tubedagger")
    assert "tubedagger.cli" in graph and graph["tubedagger.envs.registry"]  # the whole package, not a part
    circles = import_circles(graph)
    assert not circles, "import circles: " + "; ".join(" -> ".join(c) for c in circles)
