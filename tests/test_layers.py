"""The package's folders are layers: each part imports only the parts below it.

A *part* is a top-level folder or module of ``fireevac`` (``core``, ``train``, ``settings``, ...).
An import counts wherever it is written (module level or inside a function), and so does a
``"fireevac.part.module:function"`` string (a lazy import by name). ``LAYERS`` is the order,
lowest first; README.md ("Layout") explains it.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import fireevac

PACKAGE = Path(fireevac.__file__).parent

LAYERS = [
    "_version",
    "atomic",
    "reading",
    "settings",
    "cliutil",
    "world",
    "config",
    "core",
    "policies",
    "rollout",
    "render",
    "envs",
    "eval",
    "verify",
    "train",
    "distributed",
    "cli",
    "__main__",
    "__init__",
]
"""The parts of the package, lowest first: a part may import only the parts before it.  ``__init__``
is the package's public facade (``import fireevac``), above everything it re-exports."""

_NAME = re.compile(r"fireevac(\.\w+)+(:\w+)?")


def _part_of(module: str) -> str | None:
    names = module.split(".")
    if names == ["fireevac"]:
        return "__init__"
    return names[1] if names[0] == "fireevac" else None


def _module_name(path: Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    names = list(rel.parts)
    if names[-1] == "__init__":
        names.pop()
    return ".".join(names)


def _imported(path: Path) -> set[str]:
    """Every fireevac module ``path`` imports or names as ``"module:function"``."""
    module = _module_name(path)
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            found.add(target)
            found.update(f"{target}.{alias.name}" for alias in node.names)
        elif isinstance(node, ast.Constant) and isinstance(node.value, str) and _NAME.fullmatch(node.value):
            found.add(node.value.split(":")[0])
    return found


def part_edges() -> dict[tuple[str, str], list[str]]:
    """(importing part, imported part) -> the files of the importing part that import it."""
    parts = {p.stem for p in PACKAGE.iterdir() if p.suffix == ".py" or (p / "__init__.py").exists()}
    edges: dict[tuple[str, str], list[str]] = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        src = _part_of(_module_name(path))
        for target in _imported(path):
            dst = _part_of(target)
            if dst and dst != src and dst in parts:
                edges.setdefault((src, dst), []).append(str(path.relative_to(PACKAGE)))
    return edges


def test_every_part_has_a_layer():
    parts = {p.stem for p in PACKAGE.iterdir() if p.suffix == ".py" or (p / "__init__.py").exists()}
    parts.discard("__init__")
    assert sorted(parts - set(LAYERS)) == [], "add the new part to LAYERS (and README.md, Layout)"


def test_parts_import_only_the_layers_below_them():
    rank = {name: i for i, name in enumerate(LAYERS)}
    upward = [
        f"{src} -> {dst} ({', '.join(sorted(set(files)))})"
        for (src, dst), files in sorted(part_edges().items())
        if rank.get(dst, -1) >= rank.get(src, len(LAYERS))
    ]
    assert upward == []


def test_the_layer_check_sees_function_level_imports_and_names(tmp_path, monkeypatch):
    (tmp_path / "m.py").write_text(
        "def f():\n    from fireevac.train import ppo\n\nTARGET = 'fireevac.eval.runner:evaluate_cell'\n"
    )
    monkeypatch.setattr(f"{__name__}.PACKAGE", tmp_path)
    assert {"fireevac.train", "fireevac.train.ppo", "fireevac.eval.runner"} <= _imported(tmp_path / "m.py")
