"""Tidy per-episode tables and Table I, as CSV and Markdown (spec section 6).

Files are written atomically (a temporary file next to the target, then
``os.replace``), so an interrupted run never leaves a half-written table.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from fireevac.atomic import atomic_write
from fireevac.eval.metrics import RECORD_COLUMNS, TABLE_I, Stat, format_stat, summarize
from fireevac.eval.results import CellResult
from fireevac.eval.scenarios import env_label, radius_value


def write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically (UTF-8)."""
    return write_bytes(path, text.encode("utf-8"))


def write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically."""
    return atomic_write(path, lambda f: f.write(data))


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v)
    return str(v)


def csv_text(rows: Sequence[dict[str, Any]], columns: Sequence[str]) -> str:
    """Rows as CSV text with a header; None is an empty cell, floats keep full precision."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for r in rows:
        w.writerow([_cell(r.get(c)) for c in columns])
    return buf.getvalue()


def write_records(rows: Sequence[dict[str, Any]], path: str | Path) -> Path:
    """The per-episode table (columns :data:`~fireevac.eval.metrics.RECORD_COLUMNS`) as CSV."""
    return write_text(path, csv_text(rows, RECORD_COLUMNS))


def _parse(v: str) -> Any:
    if v == "":
        return None
    for conv in (int, float):
        try:
            return conv(v)
        except ValueError:
            pass
    return v


def read_records(path: str | Path) -> list[dict[str, Any]]:
    """Read a per-episode CSV back: empty cells are None, numbers are int or float."""
    with open(path, newline="", encoding="utf-8") as f:
        return [{k: _parse(v) for k, v in row.items()} for row in csv.DictReader(f)]


# ----------------------------------------------------------------------------
# Table I
# ----------------------------------------------------------------------------
def table1_rows(cells: Sequence[CellResult]) -> list[dict[str, Any]]:
    """One row per cell: label, radii, episodes and mean/se/n of each Table I metric."""
    rows = []
    for c in cells:
        s = c.summary or summarize(c.records)
        row: dict[str, Any] = {
            "env": c.env, "label": env_label(c.env, c.radius), "pair_radius": radius_value(c.pair_radius),
            "fire_radius": radius_value(c.fire_radius), "policy": c.policy, "episodes": s["episodes"],
        }  # fmt: skip
        for key, _, scale in TABLE_I:
            st: Stat = s[key]
            row[f"{key}_mean"] = None if st.mean is None else st.mean * scale
            row[f"{key}_se"] = None if st.se is None else st.se * scale
            row[f"{key}_n"] = st.n
        rows.append(row)
    return rows


TABLE_I_CSV_COLUMNS = ("env", "label", "pair_radius", "fire_radius", "policy", "episodes") + tuple(
    f"{k}_{part}" for k, _, _ in TABLE_I for part in ("mean", "se", "n")
)
"""Columns of ``table1.csv`` (rates and shares in percent, as in the paper)."""


def table1_markdown(cells: Sequence[CellResult]) -> str:
    """Table I as a Markdown table: Env (pair r, fire r), then mean ± se of each metric."""
    head = "| Env | " + " | ".join(h for _, h, _ in TABLE_I) + " |"
    sep = "|---|" + "---:|" * len(TABLE_I)
    lines = [head, sep]
    for c in cells:
        s = c.summary or summarize(c.records)
        vals = [format_stat(s[k], scale) for k, _, scale in TABLE_I]
        lines.append(f"| {env_label(c.env, c.radius)} | " + " | ".join(vals) + " |")
    return "\n".join(lines) + "\n"


def table1_row_text(cell: CellResult) -> str:
    """One Table I row as aligned plain text (``fireevac evaluate``)."""
    s = cell.summary or summarize(cell.records)
    heads = ["Env"] + [h for _, h, _ in TABLE_I]
    vals = [env_label(cell.env, cell.radius)] + [format_stat(s[k], scale) for k, _, scale in TABLE_I]
    widths = [max(len(a), len(b)) for a, b in zip(heads, vals, strict=True)]
    return "\n".join("  ".join(x.ljust(w) for x, w in zip(row, widths, strict=True)) for row in (heads, vals))
