"""No import cycles in ``src/fireevac``, function-level imports included.

The import graph is built from the source with :mod:`ast`, without importing anything: every
``import`` and ``from ... import`` statement anywhere in a module (at the top, inside functions,
classes or ``if`` blocks) is an edge.  Relative imports are resolved against the importing
module's package.  Importing a package counts as importing its ``__init__``: ``import a.b.c``
and ``from a.b import c`` depend on ``a.b.c`` (a module, or a package's ``__init__``), and, as
Python runs them first, on the ``__init__`` of every package above it that the importer is not
itself inside; ``from a.b import name`` (a name, not a submodule) depends on ``a.b``'s
``__init__``.  Imports by name count too: ``importlib.import_module("a.b")`` with a literal name,
and ``"a.b:function"`` strings (the command line's subcommands and other lazily imported targets
are named this way; a module naming itself, as a Gymnasium entry point does, is not an import).
Only modules of the package count; the standard library and third-party imports are ignored.
Any strongly connected component of more than one module, or a module importing itself, fails
the test with the cycle spelled out.
"""

from __future__ import annotations

import ast
import re
from collections.abc import Iterable, Mapping
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src"
PACKAGE = "fireevac"


def module_files(src: Path = SRC, package: str = PACKAGE) -> dict[str, Path]:
    """Dotted name -> file of every module of ``package`` under ``src`` (a package is its ``__init__``)."""
    out: dict[str, Path] = {}
    for path in sorted((src / package).rglob("*.py")):
        parts = list(path.relative_to(src).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


def _ancestors(name: str) -> list[str]:
    """``"a.b.c"`` -> ``["a", "a.b"]``."""
    parts = name.split(".")
    return [".".join(parts[:i]) for i in range(1, len(parts))]


def _inside(module: str, package: str) -> bool:
    return module == package or module.startswith(package + ".")


def imported_modules(name: str, source: str, modules: Iterable[str], is_package: bool = False) -> set[str]:
    """The modules of ``modules`` that module ``name`` (whose text is ``source``) imports."""
    known = set(modules)
    here = name if is_package else name.rpartition(".")[0]
    targets: set[str] = set()
    by_name = re.compile(rf"^({re.escape(name.split('.')[0])}(?:\.\w+)*):\w+$")
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and by_name.match(node.value):
            target = node.value.partition(":")[0]  # a "module:function" target, imported on use
            if target != name:  # naming itself (e.g. a Gymnasium entry point) imports nothing
                targets.add(target)
        elif (
            isinstance(node, ast.Call)
            and getattr(node.func, "attr", getattr(node.func, "id", None)) in ("import_module", "__import__")
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
        ):
            targets.add(node.args[0].value)
        elif isinstance(node, ast.Import):
            targets.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = here.split(".") if here else []
                if node.level - 1 >= len(parts):
                    raise ValueError(f"{name}: relative import beyond the top-level package")
                parts = parts[: len(parts) - (node.level - 1)]
                base = ".".join(parts + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            submodules = {f"{base}.{alias.name}" for alias in node.names} & known
            targets.update(submodules)
            if len(submodules) < len(node.names):  # some names are attributes of ``base`` itself
                targets.add(base)
            # else ``base`` is only the package above the submodules: an edge by the rule below
    edges: set[str] = set()
    for target in targets:
        if target in known:
            edges.add(target)
        edges.update(p for p in _ancestors(target) if p in known and not _inside(name, p))
    return edges


def import_graph(src: Path = SRC, package: str = PACKAGE) -> dict[str, set[str]]:
    """``{module: modules it imports}`` for every module of ``package`` under ``src``."""
    files = module_files(src, package)
    return {
        name: imported_modules(name, path.read_text(encoding="utf-8"), files, path.name == "__init__.py")
        for name, path in files.items()
    }


def strongly_connected(graph: Mapping[str, Iterable[str]]) -> list[list[str]]:
    """Tarjan's strongly connected components of ``graph`` (iterative), each sorted, in sorted order."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    comps: list[list[str]] = []
    nodes = sorted(set(graph) | {w for ws in graph.values() for w in ws})
    succ = {v: sorted(graph.get(v, ())) for v in nodes}
    for root in nodes:
        if root in index:
            continue
        work = [(root, 0)]
        while work:
            v, i = work.pop()
            if i == 0:
                index[v] = low[v] = len(index)
                stack.append(v)
                on_stack.add(v)
            if i < len(succ[v]):
                work.append((v, i + 1))
                w = succ[v][i]
                if w not in index:
                    work.append((w, 0))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            if work:  # v is finished: pass its low link up to its parent
                parent = work[-1][0]
                low[parent] = min(low[parent], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                comps.append(sorted(comp))
    return sorted(comps)


def find_cycles(graph: Mapping[str, Iterable[str]]) -> list[list[str]]:
    """One cycle ``[a, b, ..., a]`` per strongly connected component of more than one module, and
    ``[a, a]`` per module that imports itself."""
    cycles = []
    for comp in strongly_connected(graph):
        if len(comp) == 1:
            if comp[0] in graph.get(comp[0], ()):
                cycles.append([comp[0], comp[0]])
            continue
        members = set(comp)
        start = comp[0]
        # breadth-first search inside the component for the shortest way back to ``start``
        prev: dict[str, str] = {}
        frontier = [start]
        end = None
        while frontier and end is None:
            nxt = []
            for v in frontier:
                for w in sorted(graph.get(v, ())):
                    if w == start:
                        end = v
                        break
                    if w in members and w not in prev:
                        prev[w] = v
                        nxt.append(w)
                if end is not None:
                    break
            frontier = nxt
        path = [end]
        while path[-1] != start:
            path.append(prev[path[-1]])
        cycles.append([*reversed(path), start])
    return cycles


def test_the_package_has_no_import_cycle() -> None:
    graph = import_graph()
    assert len(graph) > 30 and "fireevac.core.sim" in graph  # the source was found
    cycles = find_cycles(graph)
    tangles = [c for c in strongly_connected(graph) if len(c) > 1]
    assert not cycles, (
        "import cycles in src/fireevac:\n"
        + "\n".join(" -> ".join(c) for c in cycles)
        + "".join(f"\nmodules importing one another: {', '.join(c)}" for c in tangles if len(c) > 2)
    )


def test_function_level_and_relative_imports_are_edges() -> None:
    mods = ["p", "p.a", "p.b", "p.sub", "p.sub.c", "p.sub.d"]
    src = "import os\n\ndef f():\n    from . import b\n    from .sub import c, helper\n    import p.sub.d as d\n"
    assert imported_modules("p.a", src, mods) == {"p.b", "p.sub", "p.sub.c", "p.sub.d"}
    # inside the package, its own __init__ is not an edge unless named; ``from .. import x`` is
    assert imported_modules("p.sub.c", "from .d import x\n", mods) == {"p.sub.d"}
    assert imported_modules("p.sub.c", "from .. import a\n", mods) == {"p.a"}
    assert imported_modules("p.sub.c", "from .. import name\n", mods) == {"p"}
    assert imported_modules("p.sub", "from . import c\n", mods, is_package=True) == {"p.sub.c"}
    assert imported_modules("p.a", "if x:\n    class K:\n        import p.b\n", mods) == {"p.b"}
    # imports by name: importlib with a literal, and "module:function" targets
    names = "X = ('p.sub.c:run', 'not p.b:x', 'os.path:join', 'p.a:me')\n"
    lazy = "import importlib\n" + names + "importlib.import_module('p.b')\n"
    assert imported_modules("p.a", lazy, mods) == {"p.b", "p.sub", "p.sub.c"}


def test_cycle_finder_reports_cycles() -> None:
    acyclic = {"a": {"b", "c"}, "b": {"c"}, "c": set(), "d": {"a"}}
    assert find_cycles(acyclic) == []
    assert find_cycles({"a": {"a"}, "b": set()}) == [["a", "a"]]
    two = {"a": {"b"}, "b": {"a", "c"}, "c": set()}
    assert find_cycles(two) == [["a", "b", "a"]]
    three = {"x": {"y"}, "y": {"z"}, "z": {"x", "w"}, "w": {"v"}, "v": {"w"}}
    assert find_cycles(three) == [["v", "w", "v"], ["x", "y", "z", "x"]]
    assert strongly_connected(three) == [["v", "w"], ["x", "y", "z"]]


def test_a_cycle_in_source_fails(tmp_path: Path) -> None:
    pkg = tmp_path / "demo"
    (pkg / "inner").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "inner" / "__init__.py").write_text("from demo.inner.low import value\n")
    (pkg / "inner" / "low.py").write_text("value = 1\n")
    (pkg / "top.py").write_text("def load():\n    from demo.inner import low\n    return low\n")
    assert find_cycles(import_graph(tmp_path, "demo")) == []
    # a function-level import back up closes a cycle through the package's __init__
    (pkg / "inner" / "low.py").write_text("value = 1\n\ndef up():\n    from ..top import load\n    return load\n")
    cycles = find_cycles(import_graph(tmp_path, "demo"))
    assert cycles == [["demo.inner", "demo.inner.low", "demo.top", "demo.inner"]]


def _reachable(graph: Mapping[str, Iterable[str]], start: str) -> set[str]:
    seen, todo = set(), [start]
    while todo:
        for w in graph.get(todo.pop(), ()):
            if w not in seen:
                seen.add(w)
                todo.append(w)
    return seen


def test_the_policy_registry_does_not_depend_on_the_trainer() -> None:
    """The trainer registers its checkpoint loader with the registry, never the other way round."""
    graph = import_graph()
    below = _reachable(graph, "fireevac.policies.registry")
    assert "fireevac.policies.base" in below
    above = sorted(m for m in below if m.split(".")[1] in ("train", "eval", "cli", "cliutil", "render"))
    assert not above, f"fireevac.policies.registry depends on {above}"
