"""The verification suite's run and its report: ``results.json``, ``report.md`` and the figures."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

from fireevac.verify.registry import NOT_APPLICABLE, TESTS, Context, run_test

RESULTS, REPORT = "results.json", "report.md"
"""The files of ``verify --out DIR`` besides the figures."""
FIGURES = ("parameter_study.png",)
"""Every figure a test may draw (a test adds one to :attr:`Context.figures` under one of these names)."""
OUT_FILES = (RESULTS, REPORT, *FIGURES)
"""Every file ``verify --out DIR`` may write: an earlier run's folder holds only these."""


def run_suite(quick: bool = False, progress: Callable[[int], None] | None = None,
              only: tuple[str, ...] = ()) -> tuple[dict, Context]:  # fmt: skip
    """Run every test (or those whose id is in ``only``): ``{"quick", "tests", "not_applicable"}`` and the
    context holding the figures to draw."""
    ctx = Context(quick=quick, progress=progress)
    rows = [run_test(t, ctx) for t in TESTS if not only or t.id in only]
    na = [{"clause": n.clause, "what": n.what, "reason": n.reason} for n in NOT_APPLICABLE]
    return {"quick": quick, "passed": all(r["passed"] for r in rows), "tests": rows, "not_applicable": na}, ctx


def _short(measured: dict, depth: int = 0) -> str:
    """The measured values in one table cell: numbers to 3 significant digits, statistics as mean ± se."""
    parts = []
    for k, v in measured.items():
        if isinstance(v, dict) and set(v) == {"mean", "se", "n"}:
            text = "-" if v["mean"] is None else f"{v['mean']:.3g}" + (f" ± {v['se']:.2g}" if v["se"] else "")
        elif isinstance(v, dict):
            if depth >= 1:
                continue
            text = "{" + _short(v, depth + 1) + "}"
        elif isinstance(v, float):
            text = f"{v:.3g}"
        elif isinstance(v, list):
            text = "[" + ", ".join(f"{x:.3g}" if isinstance(x, float) else str(x) for x in v) + "]"
        else:
            text = str(v)
        parts.append(f"{k}: {text}")
    return "; ".join(parts)


def markdown(results: dict, figures: list[str]) -> str:
    """``report.md``: the table of tests, the items that do not apply with their reasons, the figures."""
    rows = results["tests"]
    n_pass = sum(r["passed"] for r in rows)
    lines = [
        "# Verification report", "",
        f"{'Quick' if results['quick'] else 'Full'} suite: {n_pass} of {len(rows)} tests passed. "
        "Units are cells and steps; every test runs the evacuee without rescuers (the `rational` and `panic` "
        "conditions). The tests, their sources and how to read this: docs/verification.md; every measured value "
        "in full: results.json.", "",
        "| id | standard | test | criterion | measured | result |", "|---|---|---|---|---|---|",
    ]  # fmt: skip
    for r in rows:
        cells = (r["id"], r["standard"], r["title"], r["criterion"], _short(r["measured"]),
                 "pass" if r["passed"] else "**FAIL**")  # fmt: skip
        lines.append("| " + " | ".join(str(c).replace("|", "/") for c in cells) + " |")
    lines += ["", "## What each test runs", ""]
    lines += [f"- **{r['id']}**: {r['checks']}." for r in rows]
    for r in rows:
        test = next((t for t in TESTS if t.id == r["id"]), None)
        if test is not None and test.details is not None:
            lines += ["", f"## {r['id']}: {r['title']}", "", test.details(r["measured"]).rstrip()]
    lines += ["", "## Not applicable", "", "| clause | what | why not |", "|---|---|---|"]
    lines += [f"| {n['clause']} | {n['what']} | {n['reason']} |" for n in results["not_applicable"]]
    if figures:
        lines += ["", "## Figures", ""]
        lines += [f"![{name}]({name})" for name in figures]
    return "\n".join(lines) + "\n"


def write_report(out: str | Path, results: dict, ctx: Context, error=None) -> list[Path]:
    """Write ``results.json``, ``report.md`` and the figures into ``out``, whole or not at all
    (:func:`fireevac.atomic.staged_folder`); returns the files written."""
    from fireevac.atomic import OutFolderError, staged_folder
    from fireevac.eval.tables import write_text

    figures = sorted(ctx.figures)
    unknown = sorted(set(figures) - set(FIGURES))
    if unknown:
        raise ValueError(f"figure {unknown[0]!r} is not one of verify's figures ({', '.join(FIGURES)})")
    with staged_folder(out, OUT_FILES, command="verify", error=error or OutFolderError) as stage:
        stage.put(RESULTS, lambda p: write_text(p, json.dumps(results, indent=1) + "\n"))
        stage.put(REPORT, lambda p: write_text(p, markdown(results, figures)))
        for name in figures:
            stage.put(name, ctx.figures[name])
    return [Path(out) / n for n in (RESULTS, REPORT, *figures)]
