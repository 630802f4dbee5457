"""Regenerate every table and figure of the paper's Section V in one call.

Cells (a policy in one environment at one radius) are run once each: Table I
(Env-I..IV at r = 5) and the Env-IV sweep r = 0..10, all share the cells whose
randomisation radii coincide (Env-IV at r = 0 is Env-I; Env-IV at r = 5 is in
both).  Every cell uses the same episode seeds, so environments differ only by
what the radius randomises.

The output folder is written whole or not at all (:func:`fireevac.atomic.staged_folder`):
a failed write (a full disk) leaves an earlier run's folder as it was, a kill never
leaves a folder mixing two runs, and a folder holding files this module did not
write is refused, never replaced.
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

from fireevac._version import __version__
from fireevac.atomic import prepare_out_folder, staged_folder
from fireevac.config import SimConfig
from fireevac.eval import plots
from fireevac.eval.metrics import Stat, format_share, json_summary
from fireevac.eval.runner import CONDITIONS, CellResult, EvalConfig, evaluate_cell, relabel
from fireevac.eval.scenarios import ENVIRONMENTS, RADIUS_ALL, EvalError, effective_radii, env_radius, format_radius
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
"""File names written into the output folder, by artefact."""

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


def _fmt(st: Stat, scale: float = 1.0, digits: int = 1, unit: str = "") -> str:
    if st.mean is None:
        return "undefined (n = 0)"
    se = "" if st.se is None else f" ± {st.se * scale:.{digits}f}"
    return f"{st.mean * scale:.{digits}f}{se}{unit} (n = {st.n})"


def prepare_out_dir(out: str | Path) -> Path:
    """Check, before any work, that a reproduction can replace ``out`` whole: it is missing, empty or
    an earlier run's output, in a parent that can be written (:func:`fireevac.atomic.prepare_out_folder`).
    Returns the real path the run goes to; raises :class:`EvalError` naming ``out``."""
    return prepare_out_folder(out, ARTEFACTS.values(), command="reproduce", error=EvalError)


CellJob = tuple[str, float]
"""One cell to run: environment name and radius."""
CellRunner = Callable[..., list[CellResult]]
"""``run(policy, jobs, *, eval_config, base, map, scenario, progress) -> results``, one
:class:`CellResult` per job in the order given (see :func:`run_cells_serially`)."""


def cell_label(env: str, radius: float) -> str:
    """``"Env-IV r=5"``: how progress, errors and ``summary.json`` name a cell."""
    return f"Env-{env} r={format_radius(env_radius(env, radius))}"


def reproduce_cells(eval_config: EvalConfig | None = None) -> list[CellJob]:
    """The distinct cells of a reproduction, in order: Table I (Env-I..IV at ``radius``), then the
    Env-IV sweep radii whose randomisation radii no earlier cell has (Env-IV at r = 0 is Env-I)."""
    ec = eval_config or EvalConfig()
    wanted = [(e, ec.radius) for e in ENVIRONMENTS] + [("IV", r) for r in ec.sweep_radii]
    jobs: dict[tuple[float, float], CellJob] = {}
    for env, radius in wanted:
        jobs.setdefault(effective_radii(env, radius), (env, radius))
    return list(jobs.values())


def run_cells_serially(
    policy: str,
    jobs: list[CellJob],
    *,
    eval_config: EvalConfig,
    base: SimConfig,
    map: str = "default",
    scenario: str = "default",
    progress: Callable[[str, int], None] | None = None,
) -> list[CellResult]:
    """Evaluate the cells ``jobs`` one after the other in this process (the :data:`CellRunner` of
    a plain ``fireevac reproduce``)."""
    out = []
    for env, radius in jobs:
        label = cell_label(env, radius)
        cb = (lambda n, label=label: progress(label, n)) if progress is not None else None
        out.append(evaluate_cell(policy, env, radius, eval_config=eval_config, base=base, map=map, scenario=scenario,
                                 progress=cb))  # fmt: skip
    return out


def reproduce(
    policy: str = "scripted",
    out: str | Path = "reproduce",
    eval_config: EvalConfig | None = None,
    *,
    base: SimConfig | None = None,
    map: str = "default",
    scenario: str = "default",
    progress: Callable[[str, int], None] | None = None,
    run_cells: CellRunner | None = None,
) -> ReproduceResult:
    """Run Table I (Env-I..IV at ``eval_config.radius``) and the Env-IV sweep over
    ``eval_config.sweep_radii``, then write Q1, Table I (md, csv), the scatter, the sweep,
    the per-episode table, a JSON summary and ``report.md`` into a fresh folder that replaces
    ``out`` whole (see the module docstring; a failed write raises :class:`EvalError` naming the
    file).  ``progress(label, n)`` is called as episodes finish.  ``run_cells`` runs the distinct
    cells (:func:`reproduce_cells`): :func:`run_cells_serially` by default, or on Ray
    (:func:`fireevac.distributed.cluster.ray_cell_runner`); the results do not depend on which."""
    ec = eval_config or EvalConfig()
    base = base or SimConfig()
    prepare_out_dir(out)  # before any simulation; the staged folder checks again
    t0 = time.perf_counter()
    wanted = [(e, ec.radius) for e in ENVIRONMENTS] + [("IV", r) for r in ec.sweep_radii]
    jobs = reproduce_cells(ec)
    runner = run_cells or run_cells_serially
    results = runner(policy, jobs, eval_config=ec, base=base, map=map, scenario=scenario, progress=progress)
    cache = {effective_radii(e, r): c for (e, r), c in zip(jobs, results, strict=True)}

    def cell(env: str, radius: float) -> CellResult:
        c = cache[effective_radii(env, radius)]
        return c if (c.env, c.radius) == (env, env_radius(env, radius)) else relabel(c, env, radius)

    cells = {(e, env_radius(e, r)): cell(e, r) for e, r in wanted}
    table1 = [cells[(e, env_radius(e, ec.radius))] for e in ENVIRONMENTS]
    sweep = [cells[("IV", env_radius("IV", r))] for r in ec.sweep_radii]
    run_s = time.perf_counter() - t0

    city, _ = resolve(map, scenario, base.terrain)
    env1 = table1[0]
    iv5 = cells[("IV", env_radius("IV", ec.radius))]
    summary = {
        f"Env-{c.env} r={format_radius(c.radius)}": json_summary(
            c.summary, policy=c.policy, env=c.env, radius=c.radius, episodes=len(c.records), seed=ec.seed
        )
        for c in cells.values()
    }
    files = {k: Path(out) / v for k, v in ARTEFACTS.items()}
    with staged_folder(out, ARTEFACTS.values(), command="reproduce", error=EvalError) as stage:
        stage.put(ARTEFACTS["q1"], lambda p: plots.plot_q1(env1, city, p))
        stage.put(ARTEFACTS["table1_md"], lambda p: write_text(p, table1_markdown(table1)))
        stage.put(ARTEFACTS["table1_csv"], lambda p: write_text(p, csv_text(table1_rows(table1), TABLE_I_CSV_COLUMNS)))
        stage.put(ARTEFACTS["scatter"], lambda p: plots.plot_scatter(iv5, p))
        stage.put(ARTEFACTS["sweep"], lambda p: plots.plot_sweep(sweep, p))
        stage.put(ARTEFACTS["episodes"], lambda p: write_records([r for c in cells.values() for r in c.records], p))
        stage.put(ARTEFACTS["summary"], lambda p: write_text(p, json.dumps(summary, indent=2, allow_nan=False) + "\n"))
        res = ReproduceResult(Path(out), files, table1, sweep, time.perf_counter() - t0, len(cache), {"run_s": run_s})
        report = report_markdown(res, policy=policy, eval_config=ec, map_name=city.name)
        stage.put(ARTEFACTS["report"], lambda p: write_text(p, report))
    res.wall_s = time.perf_counter() - t0
    return res


def _ratio(st: Stat) -> str:
    if st.mean is None:
        return "undefined (n = 0)"
    se = "" if st.se is None else f" ± {st.se:.2f}"
    return f"{st.mean:.2f}{se} (n = {st.n})"


def report_markdown(res: ReproduceResult, *, policy: str, eval_config: EvalConfig, map_name: str) -> str:
    """``report.md``: each result beside the paper's, plus policy, seeds, episode counts, machine."""
    names = {k: p.name for k, p in res.files.items()}
    iv5 = next(c for c in res.table1 if c.env == "IV")
    lines = [
        *_report_header(res, names, policy=policy, eval_config=eval_config, map_name=map_name),
        *_report_q1(res.table1[0].summary, names, eval_config),
        *_report_table1(res.table1),
        "",
        f"Table I files: `{names['table1_md']}`, `{names['table1_csv']}`.",
        "",
        *_report_scatter(iv5, names, eval_config),
        *_report_sweep(res.sweep, names),
    ]
    return "\n".join(lines)


def _report_header(
    res: ReproduceResult, names: dict[str, str], *, policy: str, eval_config: EvalConfig, map_name: str
) -> list[str]:
    """The report's title and how the run was made: policy, map, seeds, conditions, cells, machine."""
    ec = eval_config
    env1 = res.table1[0]
    seeds = f"{ec.seed}..{ec.seed + ec.episodes - 1}"
    return [
        "# Reproduction of the paper's Section V",
        "",
        f"- Policy: `{policy}` (rescuer team), policy seed {ec.policy_seed}.",
        f"- Map `{map_name}`; {ec.episodes} episodes per cell, episode seeds {seeds} in every cell "
        f"(the same seeds in every environment and condition: common random numbers).",
        f"- Conditions per episode: {', '.join(CONDITIONS)}; T_max = {env1.t_max} steps for the rescuers' "
        f"mission (win = interception within it), evaluation horizon {ec.horizon} steps for time to safety.",
        f"- Cells run: {res.cells_run} (Table I at r = {format_radius(ec.radius)} and the Env-IV sweep over r = "
        f"{', '.join(format_radius(r) for r in ec.sweep_radii)}; cells with identical radii are shared; "
        "r = all draws over the whole map).",
        f"- Machine: {machine_description()}.",
        f"- Wall time: {res.extra.get('run_s', res.wall_s):.0f} s of simulation, {res.wall_s:.0f} s in all "
        f"(fireevac {__version__}, {sys.platform}).",
        "- Metric definitions: `docs/evaluation.md`. Per-episode records: "
        f"`{names['episodes']}`; every cell's summary: `{names['summary']}`.",
        "",
        "The paper's numbers come from its trained policy on its own map (spec section 6: for comparison only);",
        "its figures are not distributed with the paper source, so each result is set beside the paper's",
        "reported numbers.",
        "",
    ]


def _report_q1(s1: dict, names: dict[str, str], ec: EvalConfig) -> list[str]:
    """Q1 (Env-I's summary ``s1``): time to safety under panic, with and without rescuers."""
    return [
        "## Q1: time to safety under panic, with and without rescuers",
        "",
        f"![Q1]({names['q1']})",
        "",
        "| | this run (Env-I) | paper |",
        "|---|---|---|",
        f"| panic ratio mean(T_panic) / mean(T_rational), episodes safe in both | {_ratio(s1['panic_ratio'])} "
        f"| {PAPER_CLAIMS['q1_ratio']} |",
        f"| median of the per-episode ratios T_panic / T_rational (same episodes) | "
        f"{_num(s1['panic_ratio_median'], 2)} | not reported |",
        f"| panicking evacuee never safe within {ec.horizon} steps | {format_share(s1['panic_never_safe'])} "
        "| not reported |",
        f"| casualties, rational | {format_share(s1['rational_casualty'])} | not reported |",
        f"| casualties, panic without rescuers | {format_share(s1['panic_casualty'])} | not reported |",
        f"| casualties, panic with rescuers | {format_share(s1['rescue_casualty'])} | not reported |",
        f"| steps to interception | {_fmt(s1['capture_time'])} | {PAPER_CLAIMS['q1_engage']} |",
        f"| time to safety, rational | {_fmt(s1['time_to_safety_rational'])} | green curve |",
        f"| time to safety, panic | {_fmt(s1['time_to_safety_panic'])} | black curve |",
        f"| time to safety, rescued | {_fmt(s1['time_to_safety_rescue'])} | blue curve |",
        f"| never safe within {ec.horizon} steps (rational / panic / rescued) | {s1['never_safe_rational']} / "
        f"{s1['never_safe_panic']} / {s1['never_safe_rescue']} of {s1['episodes']} | not reported |",
        "",
        "The panic ratio is the ratio of the mean times over the episodes in which both the rational and the",
        "panicking evacuee reach safety (± its delta-method standard error); the times to safety below it are",
        "means over the episodes safe in each condition.  Casualty shares are over all episodes; the rescued",
        "evacuee's shows the lives the rescuers save.  The figure's left panel shows the episodes intercepted",
        "within T_max whose evacuee reaches safety in all three conditions (the same episodes everywhere); its",
        "right panel, the share of all episodes safe by each step.",
        "",
    ]


def _report_table1(table1: list[CellResult]) -> list[str]:
    """Table I of this run, then the paper's."""
    L = [
        "## Table I",
        "",
        "This run:",
        "",
        table1_markdown(table1).rstrip(),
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
    return L


def _report_scatter(iv5: CellResult, names: dict[str, str], ec: EvalConfig) -> list[str]:
    """Capture time against percent improvement in Env-IV at the table's radius (``iv5``)."""
    s5 = iv5.summary
    n_int = s5["intercepted"]
    pis = [r["percent_improvement"] for r in iv5.records if r["percent_improvement"] is not None]
    above = sum(p > 0.6 for p in pis)
    return [
        f"## Capture time against percent improvement (Env-IV, r = {format_radius(ec.radius)})",
        "",
        f"![scatter]({names['scatter']})",
        "",
        "| | this run | paper |",
        "|---|---|---|",
        f"| intercepted share | {n_int} of {len(iv5.records)} ({100 * n_int / max(len(iv5.records), 1):.0f} %) "
        f"| {PAPER_CLAIMS['scatter_share']} |",
        f"| intercepted episodes with improvement > 60 % | {above} of {len(pis)} | {PAPER_CLAIMS['scatter_above']} |",
        f"| mean percent improvement | {_fmt(s5['percent_improvement'], 100, unit=' %')} | not reported |",
        f"| median percent improvement | {_pct(s5['percent_improvement_median'])} | not reported |",
        f"| intercepted evacuees never safe while guided | {format_share(s5['guided_never_safe'])} | not reported |",
        f"| intercepted evacuees dead while guided | {format_share(s5['guided_casualty'])} | not reported |",
        f"| of them, alive unaided (panic condition, same seed) | {format_share(s5['guided_harm'])} | not reported |",
        "",
        "Percent improvement is defined on the intercepted episodes whose evacuee reaches safety in all three",
        "conditions (and whose panic cost time); the guided shares are over all intercepted episodes.  An",
        "evacuee that dies guided but not unaided is harm the guide did; guidance should not fail.",
        "",
    ]


def _report_sweep(sweep: list[CellResult], names: dict[str, str]) -> list[str]:
    """The Env-IV radius sweep, and its largest radii beside the paper's claim."""
    L = [
        "## Radius sweep (Env-IV)",
        "",
        f"![sweep]({names['sweep']})",
        "",
        "| r | intercepted (%) | mean percent improvement (%) | median percent improvement | never safe while guided |",
        "|---:|---|---|---:|---|",
    ]
    for c in sweep:
        cs = c.summary
        L.append(
            f"| {format_radius(c.radius)} | {_fmt(cs['win_rate'], 100)} | {_fmt(cs['percent_improvement'], 100)} "
            f"| {_pct(cs['percent_improvement_median'])} | {format_share(cs['guided_never_safe'])} |"
        )
    finite = [c for c in sweep if c.radius != RADIUS_ALL]
    compared = ([max(finite, key=lambda c: c.radius)] if finite else []) + [c for c in sweep if c.radius == RADIUS_ALL]
    this_run = "; ".join(
        f"r = {format_radius(c.radius)}: intercepted {_fmt(c.summary['win_rate'], 100, unit=' %')}, mean "
        f"improvement {_fmt(c.summary['percent_improvement'], 100, unit=' %')}"
        for c in compared
    )
    L += [
        "",
        f'Paper: {PAPER_CLAIMS["sweep_r10"]}; it reads r = 10 as "any grid point to any other", which on this',
        "map is r = all. This run: " + this_run + ".",
        "",
        "Percent improvement is a ratio whose denominator, T_panic - T_rational, is small in the episodes",
        "where panic cost little time; one such episode can move a cell's mean a long way (the median is",
        "robust). See `docs/evaluation.md`.",
        "",
    ]
    return L


def _pct(v: float | None) -> str:
    return "undefined" if v is None else f"{100 * v:.1f} %"


def _num(v: float | None, digits: int) -> str:
    return "undefined" if v is None else f"{v:.{digits}f}"
