"""Print the Markdown table of every configuration key, its default, its allowed values and its docstring.

The table in ``docs/model.md`` is this script's output; rerun it after changing
``src/fireevac/config.py`` or ``src/fireevac/world/terrain.py``::

    python docs/gen_config_table.py          # print the table
    python docs/gen_config_table.py --check  # exit 1 if docs/model.md holds another table

Field docstrings are read from the source with ``ast`` (Python keeps no
attribute docstrings at run time); defaults come from the dataclasses
themselves, so the table cannot drift from what the code uses.  Every field of
``SimConfig`` is listed, and every field of a section (a field whose default is
a dataclass); a field without a docstring is an error, not an empty cell.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import math
import re
import sys
from fractions import Fraction
from pathlib import Path
from typing import Any

from fireevac import config as config_module
from fireevac.config import SimConfig, allowed_range
from fireevac.world import terrain as terrain_module

MODEL_MD = Path(__file__).with_name("model.md")
"""The page that holds the table (checked by ``--check``)."""
SPEC_OVERRIDES = {
    "stop_on_capture": "5",
    "obs_time_horizon": "5",
    "rescuers": "7",
    "evacuee.discomfort_threshold": "7",
    "llr.capture_radius": "3",
}
"""Spec section of keys whose docstrings name none (or only their section's)."""


def field_docs(module: Any) -> dict[str, dict[str, str]]:
    """``{class name: {field name: docstring}}`` for the dataclasses of ``module``."""
    tree = ast.parse(inspect.getsource(module))
    out: dict[str, dict[str, str]] = {}
    for node in tree.body:
        if not isinstance(node, ast.ClassDef):
            continue
        docs: dict[str, str] = {}
        body = node.body
        for i, stmt in enumerate(body[:-1]):
            nxt = body[i + 1]
            if (
                isinstance(stmt, ast.AnnAssign)
                and isinstance(stmt.target, ast.Name)
                and isinstance(nxt, ast.Expr)
                and isinstance(nxt.value, ast.Constant)
                and isinstance(nxt.value.value, str)
            ):
                docs[stmt.target.id] = " ".join(nxt.value.value.split())
        out[node.name] = docs
    return out


def spec_section(*texts: str | None) -> str:
    """The first 'section N' named in ``texts`` (field docstring first, then class docstring)."""
    for text in texts:
        m = re.search(r"section (\d+)", text or "")
        if m:
            return m.group(1)
    return ""


def show(value: Any) -> str:
    """A default as a reader wants to see it (pi fractions spelled out)."""
    if isinstance(value, float) and value != 0.0 and math.isfinite(value):
        frac = Fraction(value / math.pi).limit_denominator(16)
        if frac.numerator and abs(float(frac) * math.pi - value) < 1e-12:
            num = "" if frac.numerator == 1 else str(frac.numerator)
            return f"`{num}pi`" if frac.denominator == 1 else f"`{num}pi/{frac.denominator}`"
    if isinstance(value, tuple) and value and isinstance(value[0], tuple):
        return "see the terrain table"
    return f"`{value!r}`"


def allowed(obj: Any, name: str) -> str:
    """The allowed values of a field, as ``check_numbers`` states them (empty for a non-number)."""
    declared = allowed_range(obj, name)
    if declared is None:
        return ""
    text = declared.describe().replace("a finite number in ", "").replace("an integer ", "integer ")
    return f"{text} (each)" if isinstance(getattr(obj, name), tuple) else text


def rows() -> list[tuple[str, str, str, str, str]]:
    """(key, default, allowed values, spec section, meaning) for every configuration key."""
    docs = field_docs(config_module)
    docs.update(field_docs(terrain_module))
    default = SimConfig()
    out = []
    missing = []
    for f in dataclasses.fields(SimConfig):
        doc = docs["SimConfig"].get(f.name, "")
        if not dataclasses.is_dataclass(getattr(default, f.name)):
            if not doc:
                missing.append(f.name)
            sec = SPEC_OVERRIDES.get(f.name) or spec_section(doc)
            out.append((f"`{f.name}`", show(getattr(default, f.name)), allowed(default, f.name), sec, doc))
            continue
        section = getattr(default, f.name)
        cls = type(section)
        cls_doc = inspect.getdoc(cls)
        for sub in dataclasses.fields(cls):
            sub_doc = docs[cls.__name__].get(sub.name, "")
            key = f"{f.name}.{sub.name}"
            if not sub_doc:
                missing.append(key)
            sec = SPEC_OVERRIDES.get(key) or spec_section(sub_doc, cls_doc)
            out.append((f"`{key}`", show(getattr(section, sub.name)), allowed(section, sub.name), sec, sub_doc))
    if missing:
        raise SystemExit(f"configuration fields without a docstring: {', '.join(missing)}")
    return out


def table() -> str:
    """The Markdown table."""
    lines = ["| key | default | allowed | spec | meaning |", "|---|---|---|---|---|"]
    for key, value, values, sec, doc in rows():
        cells = [key, value, values, "§" + sec if sec else "", doc.replace("|", chr(92) + "|")]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def page_table() -> str:
    """The table now in ``docs/model.md``: the block of ``|`` lines starting at its header row."""
    lines = MODEL_MD.read_text(encoding="utf-8").splitlines()
    header = table().splitlines()[0]
    if header not in lines:
        return ""
    block = []
    for line in lines[lines.index(header) :]:
        if not line.startswith("|"):
            break
        block.append(line)
    return "\n".join(block)


def check() -> int:
    """0 if ``docs/model.md`` holds exactly the current table, else 1 (with a message)."""
    if page_table() == table():
        return 0
    sys.stderr.write(f"{MODEL_MD} holds an outdated configuration table: run python docs/gen_config_table.py\n")
    return 1


if __name__ == "__main__":
    if sys.argv[1:] == ["--check"]:
        sys.exit(check())
    if sys.argv[1:]:
        sys.exit("usage: python docs/gen_config_table.py [--check]")
    sys.stdout.write(table() + "\n")
