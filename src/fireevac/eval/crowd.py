"""The crowd study: the scripted team, and a trained one if given, over crowd
sizes and LLR counts.

For every crowd size N of :attr:`CrowdStudyConfig.crowds` and every LLR count L of
:attr:`CrowdStudyConfig.llr_counts` (with :attr:`CrowdStudyConfig.hlrs` HLRs), the rescue
condition of the evaluation protocol (:mod:`fireevac.eval.runner`: panic on, the team acting, an
intercepted evacuee guided until it is safe, to the 200-step horizon) runs on the same episode
seeds, and :func:`fireevac.eval.metrics.crowd_summary` gives the rescued, safe and casualty
shares (mean ± se over episodes).  The panic condition without rescuers runs once per N on the
same seeds as the baseline (team size 0).  ``fireevac crowd-study --out DIR`` writes into DIR:

- ``crowd_study.csv``: one row per (policy, N, team), the shares with their standard errors;
- ``crowd_study.md``: the same as a Markdown table;
- ``crowd_study.png``: rescued share and casualty share against team size, one line per N,
  standard errors as error bars (the no-rescuer casualty share dotted).

The folder is replaced whole or not at all (:func:`fireevac.atomic.staged_folder`).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fireevac.atomic import prepare_out_folder, staged_folder
from fireevac.config import Range, SimConfig, check_numbers, declare_ranges
from fireevac.eval.study import STUDY_RANGES, StudyResult, add_study_run_arguments

CROWD_ARTEFACTS = {"csv": "crowd_study.csv", "markdown": "crowd_study.md", "figure": "crowd_study.png"}
"""File names written into the output folder, by artefact."""

CSV_COLUMNS = (
    "policy", "evacuees", "hlrs", "llrs", "team_size", "episodes",
    "rescued_share", "rescued_share_se", "safe_share", "safe_share_se", "casualty_share", "casualty_share_se",
)  # fmt: skip
"""Columns of ``crowd_study.csv``; shares are fractions, ``*_se`` their standard errors over episodes."""


@dataclass(frozen=True)
class CrowdStudyConfig:
    """Numbers of ``fireevac crowd-study``.  The defaults must run within 10 minutes on 2 cores, even
    beside training runs; fewer episodes per row would leave standard errors too wide to compare the
    rows (the measurements are in docs/evaluation.md)."""

    crowds: tuple[int, ...] = (1, 4, 16, 32)
    """Crowd sizes N (evacuees per episode); one line of the figure each."""
    llr_counts: tuple[int, ...] = (1, 2, 4)
    """LLR counts of the teams; a team is ``hlrs`` HLRs then this many LLRs."""
    hlrs: int = 1
    """HLRs in every team."""
    episodes: int = 48
    """Episodes per (policy, N, team), the same seeds in every one (common random numbers)."""
    seed: int = 0
    """First episode seed: the episodes use seeds ``seed .. seed + episodes - 1``."""
    batch_size: int = 48
    """Episodes simulated at once."""
    horizon: int = 200
    """Evaluation horizon, steps (the protocol's: time to safety is measured up to it)."""
    policy_seed: int = 0
    """Seed of the policies' own randomness."""
    env: str = "I"
    """Evaluation environment (Env-I..IV, :mod:`fireevac.eval.scenarios`)."""
    radius: float = 5.0
    """Its randomisation radius (ignored by Env-I)."""
    dpi: int = 120
    """Resolution of the figure."""

    def __post_init__(self) -> None:
        check_numbers(self, sep=".")  # the ranges declared below the class
        if not self.crowds or not self.llr_counts:
            raise ValueError("the crowd study needs at least one crowd size and one LLR count")
        if any(self.hlrs + k > 16 for k in self.llr_counts):
            raise ValueError(f"a team holds at most 16 rescuers: {self.hlrs} HLRs and {max(self.llr_counts)} LLRs")


declare_ranges(
    CrowdStudyConfig,
    {
        **STUDY_RANGES,
        "crowds": Range(1, 64, integer=True),
        "llr_counts": Range(1, 16, integer=True),
        "hlrs": Range(0, 16, integer=True),
        "radius": Range(0, 1000),
    },
)


CrowdStudyResult = StudyResult
"""What the study measured and wrote (:class:`fireevac.eval.study.StudyResult`)."""


def team(config: CrowdStudyConfig, llrs: int) -> tuple[str, ...]:
    """The rescuers of a team with ``llrs`` LLRs: ``config.hlrs`` HLRs, then the LLRs."""
    return ("hlr",) * config.hlrs + ("llr",) * llrs


def _row(policy: str, n: int, rescuers: tuple[str, ...], crowd: dict[str, Any]) -> dict[str, Any]:
    row: dict[str, Any] = {"policy": policy, "evacuees": n, "hlrs": rescuers.count("hlr"),
                           "llrs": rescuers.count("llr"), "team_size": len(rescuers),
                           "episodes": crowd["rescued_share"].n}  # fmt: skip
    for k in ("rescued_share", "safe_share", "casualty_share"):
        row[k], row[f"{k}_se"] = crowd[k].mean, crowd[k].se
    return row


def run_study(
    config: CrowdStudyConfig,
    policies: tuple[str, ...] = ("scripted",),
    *,
    base: SimConfig | None = None,
    map: str = "default",
    scenario: str = "default",
    progress: Callable[[int], None] | None = None,
) -> list[dict[str, Any]]:
    """The table's rows (see :data:`CSV_COLUMNS`): per N, the no-rescuer baseline (policy
    ``none``), then every policy with every team.  A trained policy is run with the teams its
    checkpoint can act for; the others are left out (its rows say which ran)."""
    from fireevac.core.sim import Sim
    from fireevac.eval.metrics import crowd_summary
    from fireevac.eval.runner import condition_config, run_condition
    from fireevac.eval.scenarios import scenario_config
    from fireevac.policies.registry import PolicyError, make_policy, policy_label

    base = base or SimConfig()
    seeds = np.arange(config.seed, config.seed + config.episodes, dtype=np.uint64)
    rows = []
    for n in config.crowds:
        cfg = scenario_config(config.env, config.radius, SimConfig.from_kwargs(base, n_evacuees=n))
        common = {"map": map, "scenario": scenario, "batch_size": config.batch_size, "progress": progress}
        panic = run_condition("panic", condition_config("panic", cfg, config.horizon), "none", seeds, **common)
        rows.append(_row("none", n, (), crowd_summary(panic, t_max=cfg.max_steps)))
        for policy in policies:
            for k in config.llr_counts:
                rescuers = team(config, k)
                rcfg = condition_config("rescue", SimConfig.from_kwargs(cfg, rescuers=rescuers), config.horizon)
                if policy != "scripted":
                    try:  # a checkpoint acts for the team it was trained for
                        make_policy(policy, Sim(1, map=map, scenario=scenario, config=rcfg))
                    except (PolicyError, ValueError):
                        if progress is not None:
                            progress(config.episodes)
                        continue
                res = run_condition("rescue", rcfg, policy, seeds, policy_seed=config.policy_seed, **common)
                rows.append(_row(policy_label(policy), n, rescuers, crowd_summary(res, t_max=cfg.max_steps)))
    return rows


def _pct(mean: float | None, se: float | None) -> str:
    if mean is None:
        return "-"
    return f"{100 * mean:.1f} ± {100 * se:.1f}" if se is not None else f"{100 * mean:.1f}"


def markdown_table(rows: list[dict[str, Any]], config: CrowdStudyConfig) -> str:
    """The rows as a Markdown table (shares in percent, mean ± se over episodes)."""
    lines = [
        f"Crowd study: Env-{config.env}, {config.episodes} episodes per row (seeds {config.seed}.."
        f"{config.seed + config.episodes - 1}), horizon {config.horizon} steps; shares of the evacuees, "
        "mean ± se over episodes (%). Team none: no rescuers (the panic condition), the baseline.",
        "",
        "| policy | N | team | rescued (%) | safe (%) | casualties (%) |",
        "|---|---:|---|---:|---:|---:|",
    ]
    for r in rows:
        members = f"{r['hlrs']} HLR + {r['llrs']} LLR" if r["team_size"] else "none"
        lines.append(
            f"| {r['policy']} | {r['evacuees']} | {members} | {_pct(r['rescued_share'], r['rescued_share_se'])} | "
            f"{_pct(r['safe_share'], r['safe_share_se'])} | {_pct(r['casualty_share'], r['casualty_share_se'])} |"
        )
    return "\n".join(lines) + "\n"


def plot_study(rows: list[dict[str, Any]], path: Path, config: CrowdStudyConfig) -> Path:
    """Rescued share (left) and casualty share (right) against team size, one line per N and
    policy, standard errors as error bars; each N's no-rescuer casualty share dotted."""
    import io

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from fireevac.eval.tables import write_bytes

    fig = Figure(figsize=(10.0, 4.2))
    ax_r, ax_c = fig.subplots(1, 2)
    colors = ["tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:gray"]
    policies = list(dict.fromkeys(r["policy"] for r in rows if r["team_size"]))
    for i, n in enumerate(config.crowds):
        color = colors[i % len(colors)]
        for j, policy in enumerate(policies):
            sel = [r for r in rows if r["evacuees"] == n and r["policy"] == policy]
            sel.sort(key=lambda r: r["team_size"])
            if not sel:
                continue
            x = [r["team_size"] for r in sel]
            style = {"color": color, "marker": "o", "capsize": 3, "linestyle": "-" if j == 0 else "--",
                     "label": f"N = {n}" + ("" if len(policies) == 1 else f", {policy}")}  # fmt: skip
            for ax, key in ((ax_r, "rescued_share"), (ax_c, "casualty_share")):
                y = [100 * (r[key] or 0.0) for r in sel]
                e = [100 * (r[f"{key}_se"] or 0.0) for r in sel]
                ax.errorbar(x, y, yerr=e, **style)
        for r in rows:
            if r["evacuees"] == n and r["team_size"] == 0 and r["casualty_share"] is not None:
                ax_c.axhline(100 * r["casualty_share"], color=color, linestyle=":", linewidth=1)
    sizes = sorted({r["team_size"] for r in rows if r["team_size"]})
    for ax, title in ((ax_r, "rescued (intercepted) share"), (ax_c, "casualty share (dotted: no rescuers)")):
        ax.set_xlabel(f"team size ({config.hlrs} HLR + LLRs)")
        ax.set_ylabel("% of evacuees")
        ax.set_title(title)
        ax.set_xticks(sizes)
        ax.grid(alpha=0.3)
    ax_r.legend(fontsize=8)
    fig.suptitle(f"Crowd study, Env-{config.env}, {config.episodes} episodes per point (mean ± se)")
    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=config.dpi, bbox_inches="tight")
    return write_bytes(path, buf.getvalue())


def crowd_study(
    out: str | Path,
    config: CrowdStudyConfig | None = None,
    policies: tuple[str, ...] = ("scripted",),
    *,
    map: str = "default",
    scenario: str = "default",
    progress: Callable[[int], None] | None = None,
) -> CrowdStudyResult:
    """Run the study (:func:`run_study`) and write its table and figure into a fresh folder that
    replaces ``out`` whole (a failed write raises :class:`~fireevac.eval.scenarios.EvalError`
    naming the file and leaves an earlier ``out`` as it was)."""
    from fireevac.eval.scenarios import EvalError
    from fireevac.eval.tables import csv_text, write_text

    config = config or CrowdStudyConfig()
    names = tuple(CROWD_ARTEFACTS.values())
    prepare_out_folder(out, names, command="crowd-study", error=EvalError)  # before any simulation
    t0 = time.perf_counter()
    rows = run_study(config, policies, map=map, scenario=scenario, progress=progress)
    files = {k: Path(out) / v for k, v in CROWD_ARTEFACTS.items()}
    with staged_folder(out, names, command="crowd-study", error=EvalError) as stage:
        stage.put(CROWD_ARTEFACTS["csv"], lambda p: write_text(p, csv_text(rows, CSV_COLUMNS)))
        stage.put(CROWD_ARTEFACTS["markdown"], lambda p: write_text(p, markdown_table(rows, config)))
        stage.put(CROWD_ARTEFACTS["figure"], lambda p: plot_study(rows, p, config))
    return CrowdStudyResult(rows, files, time.perf_counter() - t0)


# ----------------------------------------------------------------------------
# command line
# ----------------------------------------------------------------------------
_DEFAULTS = CrowdStudyConfig()


def _int_list(text: str) -> tuple[int, ...]:
    """argparse type: comma-separated positive integers."""
    try:
        values = tuple(int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None
    if not values or min(values) < 1:
        raise argparse.ArgumentTypeError(f"expected positive integers, got {text!r}")
    return values


def add_crowd_study_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``fireevac crowd-study``."""
    from fireevac.cliutil import add_world_arguments

    d = _DEFAULTS
    parser.add_argument(
        "--out",
        default="crowd_study",
        metavar="DIR",
        help="directory for crowd_study.csv, crowd_study.md and crowd_study.png, replaced whole at the end; it must "
        "be missing, empty or an earlier crowd study's output (default: %(default)s)",
    )
    parser.add_argument(
        "--trained",
        default=None,
        metavar="PATH",
        help="also run this trained policy (a training checkpoint or run folder) with every team it can act for "
        "(default: the scripted team only)",
    )
    parser.add_argument("--crowds", type=_int_list, default=d.crowds, metavar="N[,N...]",
                        help="crowd sizes, evacuees per episode, 1..64 (default: "
                        f"{','.join(map(str, d.crowds))})")  # fmt: skip
    parser.add_argument("--llrs", type=_int_list, default=d.llr_counts, metavar="L[,L...]",
                        help="LLR counts of the teams, each with one HLR (default: "
                        f"{','.join(map(str, d.llr_counts))})")  # fmt: skip
    add_world_arguments(parser)
    add_study_run_arguments(parser, d, "crowd size and team")


def run_crowd_study(args: argparse.Namespace) -> int:
    """``fireevac crowd-study``: the table and the figure, then where they went."""
    from fireevac.cliutil import UsageError
    from fireevac.config import ConfigError
    from fireevac.eval.study import run_study_command
    from fireevac.policies.registry import PolicyError, check_policy
    from fireevac.world.scenario import resolve

    try:
        config = CrowdStudyConfig(episodes=args.episodes, seed=args.seed, batch_size=args.batch_size,
                                  crowds=tuple(args.crowds), llr_counts=tuple(args.llrs))  # fmt: skip
    except (ConfigError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    policies: tuple[str, ...] = ("scripted",)
    if args.trained is not None:
        try:
            check_policy(args.trained)
        except PolicyError as exc:
            raise UsageError(str(exc)) from None
        policies += (args.trained,)
    resolve(args.map, args.scenario)  # a bad map or scenario fails here, before any simulation
    total = len(config.crowds) * config.episodes * (1 + len(policies) * len(config.llr_counts))
    return run_study_command(
        "crowd study", total, args.no_progress,
        lambda progress: crowd_study(args.out, config, policies, map=args.map, scenario=args.scenario,
                                     progress=progress),
        lambda rows: markdown_table(rows, config),
    )  # fmt: skip
