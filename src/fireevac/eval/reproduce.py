"""Regenerate every table and figure of the paper's Section V in one call (issue 3, point 5).

Cells (a policy in one environment at one radius) are run once each: Table I
(Env-I..IV at r = 5) and the Env-IV sweep r = 0..10 share the cells whose
randomisation radii coincide (Env-IV at r = 0 is Env-I; Env-IV at r = 5 is in
both).  Every cell uses the same episode seeds, so environments differ only by
what the radius randomises.
"""

from __future__ import annotations

import json
import os
import platform
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numba

from fireevac import __version__
from fireevac.config import SimConfig
from fireevac.eval import plots
from fireevac.eval.metrics import Stat, json_summary
from fireevac.eval.runner import CONDITIONS, CellResult, EvalConfig, evaluate_cell, relabel
from fireevac.eval.scenarios import ENVIRONMENTS, effective_radii, env_radius
from fireevac.eval.tables import (
    TABLE_I_CSV_COLUMNS,
    csv_text,
    table1_markdown,
    table1_rows,
    write_records,
    write_text,
)
from fireevac.world.scenario import resolve

ARTEFACTS = {
    "q1": "q1_time_to_safety.png",
    "table1_md": "table1.md",
    "table1_csv": "table1.csv",
    "scatter": "scatter_capture_vs_improvement.png",
    "sweep": "sweep_radius.png",
    "episodes": "episodes.csv",
    "summary": "summary.json",
    "report": "report.md",
}
"""File names written into the output directory, by artefact."""

_PAPER_COLUMNS = ("win_rate", "capture_time", "first_seen", "fov_time")
PAPER_TABLE_I = {
    env: dict(zip(_PAPER_COLUMNS, row, strict=True))
    for env, row in {
        "I": ((71.0, 4.54), (13.20, 1.17), (8.48, 0.97), (30.77, 1.66)),
        "II": ((61.0, 4.88), (12.28, 0.59), (7.46, 0.35), (31.60, 1.70)),
        "III": ((68.0, 4.66), (10.91, 0.51), (6.75, 0.30), (33.77, 1.83)),
        "IV": ((66.0, 4.74), (12.83, 1.17), (8.77, 1.14), (32.79, 1.88)),
    }.items()
}
"""The paper's Table I (trained policy, its own map; rates in percent), for comparison only."""

PAPER_CLAIMS = {
    "q1_ratio": "persistent panic nearly doubles the time to reach the safe zone (ratio about 2)",
    "q1_engage": "the rescuers take about 17.5 steps to locate and engage the evacuee",
    "scatter_share": "77 % of episodes intercepted (Env-IV, r = 5)",
    "scatter_above": "in most intercepted episodes the percent improvement exceeds 60 %",
    "sweep_r10": "at r = 10 over 40 % of evacuees are intercepted, mean percent improvement above 70 %",
}
"""The paper's statements each result is compared with (spec section 6)."""


@dataclass
class ReproduceResult:
    """What :func:`reproduce` wrote and measured."""

    out_dir: Path
    files: dict[str, Path]
    table1: list[CellResult]
    sweep: list[CellResult]
    wall_s: float
    cells_run: int
    extra: dict = field(default_factory=dict)


def machine_description() -> str:
    """One line about the machine: OS, CPU, core count, Python, Numba threads."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return (
        f"{platform.system()} {platform.release()}, {cpu}, {os.cpu_count()} logical cores, "
        f"Python {platform.python_version()}, Numba {numba.__version__} with {numba.get_num_threads()} threads"
    )


def _fmt(st: Stat, scale: float = 1.0, digits: int = 1) -> str:
    if st.mean is None:
        return "undefined (n = 0)"
    se = "" if st.se is None else f" ± {st.se * scale:.{digits}f}"
    return f"{st.mean * scale:.{digits}f}{se} (n = {st.n})"


def reproduce(
    policy: str = "scripted",
    out: str | Path = "reproduce",
    eval_config: EvalConfig | None = None,
    *,
    base: SimConfig | None = None,
    map: str = "default",
    scenario: str = "default",
    progress: Callable[[str, int], None] | None = None,
) -> ReproduceResult:
    """Run Table I (Env-I..IV at ``eval_config.radius``) and the Env-IV sweep over
    ``eval_config.sweep_radii``, then write Q1, Table I (md, csv), the scatter, the sweep,
    the per-episode table, a JSON summary and ``report.md`` into ``out``.  ``progress(label,
    n)`` is called as episodes finish."""
    ec = eval_config or EvalConfig()
    base = base or SimConfig()
    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    wanted = [(e, ec.radius) for e in ENVIRONMENTS] + [("IV", r) for r in ec.sweep_radii]
    cache: dict[tuple[float, float], CellResult] = {}

    def cell(env: str, radius: float) -> CellResult:
        key = effective_radii(env, radius)
        if key not in cache:
            label = f"Env-{env} r={env_radius(env, radius):g}"
            cb = (lambda n: progress(label, n)) if progress is not None else None
            cache[key] = evaluate_cell(policy, env, radius, eval_config=ec, base=base, map=map, scenario=scenario,
                                       progress=cb)  # fmt: skip
        c = cache[key]
        return c if (c.env, c.radius) == (env, env_radius(env, radius)) else relabel(c, env, radius)

    cells = {(e, env_radius(e, r)): cell(e, r) for e, r in wanted}
    table1 = [cells[(e, env_radius(e, ec.radius))] for e in ENVIRONMENTS]
    sweep = [cells[("IV", env_radius("IV", r))] for r in ec.sweep_radii]
    run_s = time.perf_counter() - t0

    city, _ = resolve(map, scenario, base.terrain)
    files = {k: out_dir / v for k, v in ARTEFACTS.items()}
    env1 = table1[0]
    iv5 = cells[("IV", env_radius("IV", ec.radius))]
    plots.plot_q1(env1, city, files["q1"])
    write_text(files["table1_md"], table1_markdown(table1))
    write_text(files["table1_csv"], csv_text(table1_rows(table1), TABLE_I_CSV_COLUMNS))
    plots.plot_scatter(iv5, files["scatter"])
    plots.plot_sweep(sweep, files["sweep"])
    write_records([r for c in cells.values() for r in c.records], files["episodes"])
    summary = {
        f"Env-{c.env} r={c.radius:g}": json_summary(
            c.summary, policy=c.policy, env=c.env, radius=c.radius, episodes=len(c.records), seed=ec.seed
        )
        for c in cells.values()
    }
    write_text(files["summary"], json.dumps(summary, indent=2) + "\n")
    wall_s = time.perf_counter() - t0
    res = ReproduceResult(out_dir, files, table1, sweep, wall_s, len(cache), {"run_s": run_s})
    write_text(files["report"], report_markdown(res, policy=policy, eval_config=ec, map_name=city.name))
    res.wall_s = time.perf_counter() - t0
    return res


def report_markdown(res: ReproduceResult, *, policy: str, eval_config: EvalConfig, map_name: str) -> str:
    """``report.md``: each result beside the paper's, plus policy, seeds, episode counts, machine."""
    ec = eval_config
    f = {k: p.name for k, p in res.files.items()}
    env1 = res.table1[0]
    s1 = env1.summary
    iv5 = next(c for c in res.table1 if c.env == "IV")
    s5 = iv5.summary
    seeds = f"{ec.seed}..{ec.seed + ec.episodes - 1}"
    L = [
        "# Reproduction of the paper's Section V",
        "",
        f"- Policy: `{policy}` (rescuer team), policy seed {ec.policy_seed}.",
        f"- Map `{map_name}`; {ec.episodes} episodes per cell, episode seeds {seeds} in every cell "
        f"(the same seeds in every environment and condition: common random numbers).",
        f"- Conditions per episode: {', '.join(CONDITIONS)}; T_max = {env1.t_max} steps for the rescuers' "
        f"mission (win = interception within it), evaluation horizon {ec.horizon} steps for time to safety.",
        f"- Cells run: {res.cells_run} (Table I at r = {ec.radius:g} and the Env-IV sweep over r = "
        f"{', '.join(f'{r:g}' for r in ec.sweep_radii)}; cells with identical radii are shared).",
        f"- Machine: {machine_description()}.",
        f"- Wall time: {res.extra.get('run_s', res.wall_s):.0f} s of simulation, {res.wall_s:.0f} s in all "
        f"(fireevac {__version__}, {sys.platform}).",
        "- Metric definitions: `docs/evaluation.md`. Per-episode records: "
        f"`{f['episodes']}`; every cell's summary: `{f['summary']}`.",
        "",
        "The paper's numbers come from its trained policy on its own map (spec section 6: for comparison only);",
        "its figures are not distributed with the paper source, so each result is set beside the paper's",
        "reported numbers.",
        "",
        "## Q1: time to safety under panic, with and without rescuers",
        "",
        f"![Q1]({f['q1']})",
        "",
        "| | this run (Env-I) | paper |",
        "|---|---|---|",
        f"| median T_panic / T_rational | {_num(s1['panic_ratio_median'], 2)} (n = {s1['panic_ratio_n']}) "
        f"| {PAPER_CLAIMS['q1_ratio']} |",
        f"| steps to interception | {_fmt(s1['capture_time'])} | {PAPER_CLAIMS['q1_engage']} |",
        f"| time to safety, rational | {_fmt(s1['time_to_safety_rational'])} | green curve |",
        f"| time to safety, panic | {_fmt(s1['time_to_safety_panic'])} | black curve |",
        f"| time to safety, rescued | {_fmt(s1['time_to_safety_rescue'])} | blue curve |",
        f"| never safe within {ec.horizon} steps (rational / panic / rescued) | {s1['never_safe_rational']} / "
        f"{s1['never_safe_panic']} / {s1['never_safe_rescue']} of {s1['episodes']} | not reported |",
        "",
        "Times to safety are means over the episodes safe in that condition.  The figure's left panel",
        "shows the episodes intercepted within T_max whose evacuee reaches safety in all three conditions",
        "(the same episodes everywhere); its right panel, the share of all episodes safe by each step.",
        "",
        "## Table I",
        "",
        "This run:",
        "",
        table1_markdown(res.table1).rstrip(),
        "",
        "Paper (its Table I):",
        "",
        "| Env | Win rate (%) | Capture time | First seen | FOV time (%) |",
        "|---|---:|---:|---:|---:|",
    ]
    for env, row in PAPER_TABLE_I.items():
        r = "5" if env in ("II", "IV") else "0"
        fr = "5" if env in ("III", "IV") else "0"
        vals = " | ".join(f"{m:.2f} ± {s:.2f}" for m, s in row.values())
        L.append(f"| {env} ({r}, {fr}) | {vals} |")
    n_int = sum(r["intercepted"] for r in iv5.records)
    pis = [r["percent_improvement"] for r in iv5.records if r["percent_improvement"] is not None]
    above = sum(p > 0.6 for p in pis)
    last = max(res.sweep, key=lambda c: c.radius)
    sl = last.summary
    L += [
        "",
        f"Table I files: `{f['table1_md']}`, `{f['table1_csv']}`.",
        "",
        f"## Capture time against percent improvement (Env-IV, r = {ec.radius:g})",
        "",
        f"![scatter]({f['scatter']})",
        "",
        "| | this run | paper |",
        "|---|---|---|",
        f"| intercepted share | {n_int} of {len(iv5.records)} ({100 * n_int / max(len(iv5.records), 1):.0f} %) "
        f"| {PAPER_CLAIMS['scatter_share']} |",
        f"| intercepted episodes with improvement > 60 % | {above} of {len(pis)} | {PAPER_CLAIMS['scatter_above']} |",
        f"| mean percent improvement | {_fmt(s5['percent_improvement'], 100)} % | not reported |",
        f"| median percent improvement | {_pct(s5['percent_improvement_median'])} | not reported |",
        "",
        "## Radius sweep (Env-IV)",
        "",
        f"![sweep]({f['sweep']})",
        "",
        "| r | intercepted (%) | mean percent improvement (%) | median percent improvement |",
        "|---:|---|---|---:|",
    ]
    for c in res.sweep:
        cs = c.summary
        L.append(
            f"| {c.radius:g} | {_fmt(cs['win_rate'], 100)} | {_fmt(cs['percent_improvement'], 100)} "
            f"| {_pct(cs['percent_improvement_median'])} |"
        )
    L += [
        "",
        f"Paper: {PAPER_CLAIMS['sweep_r10']}. This run at r = {last.radius:g}: intercepted "
        f"{_fmt(sl['win_rate'], 100)} %, mean improvement {_fmt(sl['percent_improvement'], 100)} %.",
        "",
        "Percent improvement is a ratio whose denominator, T_panic - T_rational, is small in the episodes",
        "where panic cost little time; one such episode can move a cell's mean a long way (the median is",
        "robust). See `docs/evaluation.md`.",
        "",
    ]
    return "\n".join(L)


def _pct(v: float | None) -> str:
    return "undefined" if v is None else f"{100 * v:.1f} %"


def _num(v: float | None, digits: int) -> str:
    return "undefined" if v is None else f"{v:.{digits}f}"
