"""The robustness study: rescuer teams against imperfect sensing and communication (spec section 9).

Every setting of :data:`SETTINGS` (the perfect world; each degradation alone at the levels of
the study; a combined "field" setting) runs the rescue condition of the evaluation protocol
(:mod:`fireevac.eval.runner`: panic on, the team acting, to the 200-step horizon) for every
policy on the same episode seeds, so the rows differ only by the degradation (the sensing and
link draws have streams of their own: common random numbers).  Per row: the win rate
(interception within T_max), the capture time (on wins), the rescued share of the evacuees, all
mean ± se over episodes, and the delivery rate and mean age of teammate data.

The policies: ``scripted`` (the scripted team, which copes with imperfect sensing and links,
``ScriptedConfig.cope``), ``scripted-v2`` (the same team with ``cope=False``: the team of the
perfect world, taking every report for the truth) and the shipped learned policies.

``fireevac robustness-study --out DIR`` writes into DIR:

- ``robustness_study.csv``: one row per (policy, setting);
- ``robustness_study.md``: the same as a Markdown table;
- ``robustness_study.png``: win rate per setting, one bar per policy, standard errors as error bars.

The folder is replaced whole or not at all (:func:`fireevac.atomic.staged_folder`).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fireevac.atomic import prepare_out_folder, staged_folder
from fireevac.config import Range, SimConfig, check_numbers, declare_ranges
from fireevac.eval.study import STUDY_RANGES, StudyResult, add_study_run_arguments

ROBUSTNESS_ARTEFACTS = {"csv": "robustness_study.csv", "markdown": "robustness_study.md",
                        "figure": "robustness_study.png"}  # fmt: skip
"""File names written into the output folder, by artefact."""

BURST = 0.25
"""``comms.p_bad_good`` of the study's lossy links: bad bursts of 4 steps on average."""


def lossy(mean_loss: float) -> dict[str, float]:
    """Link settings that lose ``mean_loss`` of the messages in bursts (``loss_bad = 1``,
    ``loss_good = 0``, ``p_bad_good = BURST``): ``p_good_bad = BURST * m / (1 - m)``."""
    return {"comms.p_good_bad": BURST * mean_loss / (1.0 - mean_loss), "comms.p_bad_good": BURST}


SETTINGS: tuple[tuple[str, str, dict[str, Any]], ...] = (
    ("perfect", "perfect", {}),
    ("detection", "p_detect 0.9", {"sensing.p_detect": 0.9}),
    ("detection", "p_detect 0.7", {"sensing.p_detect": 0.7}),
    ("detection", "p_detect 0.5", {"sensing.p_detect": 0.5}),
    ("false alarms", "false alarms 0.05", {"sensing.p_false_alarm": 0.05}),
    ("false alarms", "false alarms 0.1", {"sensing.p_false_alarm": 0.1}),
    ("link loss", "loss 10 %", lossy(0.1)),
    ("link loss", "loss 30 %", lossy(0.3)),
    ("link loss", "loss 50 %", lossy(0.5)),
    ("delay", "delay 1", {"comms.delay": 1}),
    ("delay", "delay 2", {"comms.delay": 2}),
    ("position noise", "noise 0.5", {"sensing.position_noise": 0.5}),
    ("position noise", "noise 1", {"sensing.position_noise": 1.0}),
    ("field", "field", {"sensing.p_detect": 0.7, "sensing.p_false_alarm": 0.05, "sensing.position_noise": 0.5,
                        **lossy(0.3), "comms.delay": 1}),
)  # fmt: skip
"""The study's settings: (group, label, ``--set`` style overrides).  "field" combines a moderate
level of every degradation."""

POLICIES = ("scripted", "scripted-v2", "trained", "ppo-scratch", "ppo-fast")
"""The policies of the study by default: the coping scripted team, the perfect world's, the shipped learned ones."""

CSV_COLUMNS = (
    "policy", "setting", "group", "episodes", "win_rate", "win_rate_se", "capture_time", "capture_time_se",
    "rescued_share", "rescued_share_se", "delivery_rate", "mean_teammate_age",
)  # fmt: skip
"""Columns of ``robustness_study.csv``; rates and shares are fractions, ``*_se`` standard errors
over episodes, ``capture_time`` in steps on wins, ``mean_teammate_age`` in steps."""


@dataclass(frozen=True)
class RobustnessStudyConfig:
    """Numbers of ``fireevac robustness-study``."""

    episodes: int = 100
    """Episodes per (policy, setting), the same seeds in every row (common random numbers)."""
    seed: int = 0
    """First episode seed: the episodes use seeds ``seed .. seed + episodes - 1``."""
    batch_size: int = 100
    """Episodes simulated at once."""
    horizon: int = 200
    """Evaluation horizon, steps."""
    policy_seed: int = 0
    """Seed of the policies' own randomness."""
    env: str = "I"
    """Evaluation environment (Env-I..IV, :mod:`fireevac.eval.scenarios`)."""
    radius: float = 5.0
    """Its randomisation radius (ignored by Env-I)."""
    dpi: int = 120
    """Resolution of the figure."""

    def __post_init__(self) -> None:
        check_numbers(self, sep=".")


declare_ranges(
    RobustnessStudyConfig,
    {
        **STUDY_RANGES,
        "radius": Range(0, 1000),
    },
)


RobustnessStudyResult = StudyResult
"""What the study measured and wrote (:class:`fireevac.eval.study.StudyResult`)."""


def _policy(name: str) -> Any:
    """A ``make_policy`` spec, or for ``scripted-v2`` a maker of the scripted team that does not cope."""
    if name != "scripted-v2":
        return name
    from fireevac.policies.scripted import ScriptedConfig, ScriptedTeam

    def make(sim: Any, seed: int = 0) -> Any:
        return ScriptedTeam(sim, ScriptedConfig(seed=seed, cope=False))

    return make


def run_study(
    config: RobustnessStudyConfig,
    policies: tuple[str, ...] = POLICIES,
    *,
    base: SimConfig | None = None,
    map: str = "default",
    scenario: str = "default",
    progress: Callable[[int], None] | None = None,
) -> list[dict[str, Any]]:
    """The table's rows (see :data:`CSV_COLUMNS`): every policy under every setting."""
    from fireevac.eval.runner import EvalConfig, evaluate_cell

    base = base or SimConfig()
    ec = EvalConfig(episodes=config.episodes, seed=config.seed, batch_size=config.batch_size,
                    horizon=config.horizon, policy_seed=config.policy_seed)  # fmt: skip
    t_max = base.max_steps
    rows = []
    for name in policies:
        policy = _policy(name)
        for group, label, overrides in SETTINGS:
            cfg = SimConfig.from_kwargs(base, **{k.replace(".", "__"): v for k, v in overrides.items()})
            cell = evaluate_cell(policy, config.env, config.radius, eval_config=ec, base=cfg, map=map,
                                 scenario=scenario, conditions=("rescue",), progress=progress, label=name)  # fmt: skip
            rows.append(_row(name, group, label, cell, t_max))
    return rows


def _row(policy: str, group: str, label: str, cell: Any, t_max: int) -> dict[str, Any]:
    from fireevac.eval.metrics import mean_se

    res = cell.results["rescue"]
    cap = res.capture_step
    win = (cap >= 1) & (cap <= t_max)
    w, c = mean_se(win.tolist()), mean_se(cap[win].tolist())
    r = cell.crowd["rescued_share"]
    links = cell.links
    row: dict[str, Any] = {"policy": policy, "setting": label, "group": group, "episodes": len(res),
                           "win_rate": w.mean, "win_rate_se": w.se, "capture_time": c.mean, "capture_time_se": c.se,
                           "rescued_share": r.mean, "rescued_share_se": r.se}  # fmt: skip
    row["delivery_rate"] = links["delivery_rate"].mean if links else 1.0
    row["mean_teammate_age"] = links["mean_teammate_age"].mean if links else 0.0
    return row


def _ms(mean: float | None, se: float | None, scale: float = 1.0, digits: int = 1) -> str:
    if mean is None:
        return "-"
    return f"{scale * mean:.{digits}f} ± {scale * se:.{digits}f}" if se is not None else f"{scale * mean:.{digits}f}"


def markdown_table(rows: list[dict[str, Any]], config: RobustnessStudyConfig) -> str:
    """The rows as a Markdown table (mean ± se over episodes)."""
    lines = [
        f"Robustness study: Env-{config.env}, {config.episodes} episodes per row (seeds {config.seed}.."
        f"{config.seed + config.episodes - 1}, the same in every row), the rescue condition; win rate and rescued "
        "share in %, capture time in steps on wins, mean ± se over episodes; delivery rate of teammate messages "
        "and mean age of teammate data (steps).",
        "",
        "| policy | setting | win rate (%) | capture time | rescued (%) | delivered (%) | age (steps) |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['policy']} | {r['setting']} | {_ms(r['win_rate'], r['win_rate_se'], 100)} | "
            f"{_ms(r['capture_time'], r['capture_time_se'])} | {_ms(r['rescued_share'], r['rescued_share_se'], 100)} | "
            f"{100 * r['delivery_rate']:.1f} | {r['mean_teammate_age']:.2f} |"
        )
    return "\n".join(lines) + "\n"


def plot_study(rows: list[dict[str, Any]], path: Path, config: RobustnessStudyConfig) -> Path:
    """Win rate per setting, one bar per policy, standard errors as error bars."""
    import io

    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from fireevac.eval.tables import write_bytes

    settings = list(dict.fromkeys(r["setting"] for r in rows))
    policies = list(dict.fromkeys(r["policy"] for r in rows))
    fig = Figure(figsize=(min(16.0, max(8.0, 0.2 * len(settings) * len(policies) + 2.0)), 4.6))
    ax = fig.subplots()
    width = 0.8 / max(1, len(policies))
    x = np.arange(len(settings))
    for j, policy in enumerate(policies):
        by = {r["setting"]: r for r in rows if r["policy"] == policy}
        y = [100 * (by[s]["win_rate"] or 0.0) if s in by else np.nan for s in settings]
        e = [100 * (by[s]["win_rate_se"] or 0.0) if s in by else 0.0 for s in settings]
        ax.bar(x + (j - (len(policies) - 1) / 2) * width, y, width, yerr=e, capsize=2, label=policy)
    ax.set_xticks(x)
    ax.set_xticklabels(settings, rotation=35, ha="right", fontsize=8)
    ax.set_ylabel("win rate (%)")
    ax.set_ylim(0, 100)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(f"Robustness study, Env-{config.env}, {config.episodes} episodes per bar (mean ± se)")
    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=config.dpi, bbox_inches="tight")
    return write_bytes(path, buf.getvalue())


def robustness_study(
    out: str | Path,
    config: RobustnessStudyConfig | None = None,
    policies: tuple[str, ...] = POLICIES,
    *,
    base: SimConfig | None = None,
    map: str = "default",
    scenario: str = "default",
    progress: Callable[[int], None] | None = None,
) -> RobustnessStudyResult:
    """Run the study (:func:`run_study`) and write its table and figure into a fresh folder that
    replaces ``out`` whole (a failed write raises :class:`~fireevac.eval.scenarios.EvalError`)."""
    from fireevac.eval.scenarios import EvalError
    from fireevac.eval.tables import csv_text, write_text

    config = config or RobustnessStudyConfig()
    names = tuple(ROBUSTNESS_ARTEFACTS.values())
    prepare_out_folder(out, names, command="robustness-study", error=EvalError)  # before any simulation
    t0 = time.perf_counter()
    rows = run_study(config, policies, base=base, map=map, scenario=scenario, progress=progress)
    files = {k: Path(out) / v for k, v in ROBUSTNESS_ARTEFACTS.items()}
    with staged_folder(out, names, command="robustness-study", error=EvalError) as stage:
        stage.put(ROBUSTNESS_ARTEFACTS["csv"], lambda p: write_text(p, csv_text(rows, CSV_COLUMNS)))
        stage.put(ROBUSTNESS_ARTEFACTS["markdown"], lambda p: write_text(p, markdown_table(rows, config)))
        stage.put(ROBUSTNESS_ARTEFACTS["figure"], lambda p: plot_study(rows, p, config))
    return RobustnessStudyResult(rows, files, time.perf_counter() - t0)


# ----------------------------------------------------------------------------
# command line
# ----------------------------------------------------------------------------
_DEFAULTS = RobustnessStudyConfig()


def _policy_list(text: str) -> tuple[str, ...]:
    """argparse type: comma-separated policy names or checkpoint paths."""
    values = tuple(v.strip() for v in text.split(",") if v.strip())
    if not values:
        raise argparse.ArgumentTypeError(f"expected comma-separated policies, got {text!r}")
    return values


def add_robustness_study_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``fireevac robustness-study``."""
    from fireevac.cliutil import add_world_arguments

    d = _DEFAULTS
    parser.add_argument(
        "--out",
        default="robustness_study",
        metavar="DIR",
        help="directory for robustness_study.csv, .md and .png, replaced whole at the end; it must be missing, empty "
        "or an earlier robustness study's output (default: %(default)s)",
    )
    parser.add_argument("--policies", type=_policy_list, default=POLICIES, metavar="P[,P...]",
                        help="policies to run: scripted (copes), scripted-v2 (the perfect world's scripted team), "
                        "trained, ppo-scratch, ppo-fast or checkpoint paths (default: "
                        f"{','.join(POLICIES)})")  # fmt: skip
    parser.add_argument("--env", choices=("I", "II", "III", "IV"), default=d.env,
                        help="evaluation environment (default: %(default)s)")  # fmt: skip
    add_world_arguments(parser)
    add_study_run_arguments(parser, d, "policy and setting")


def run_robustness_study(args: argparse.Namespace) -> int:
    """``fireevac robustness-study``: the table and the figure, then where they went."""
    from fireevac.cliutil import UsageError
    from fireevac.config import ConfigError
    from fireevac.eval.study import run_study_command
    from fireevac.policies.registry import PolicyError, check_policy
    from fireevac.world.scenario import resolve

    try:
        config = RobustnessStudyConfig(episodes=args.episodes, seed=args.seed, batch_size=args.batch_size,
                                       env=args.env)  # fmt: skip
    except (ConfigError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    for p in args.policies:
        if p != "scripted-v2":
            try:
                check_policy(p)
            except PolicyError as exc:
                raise UsageError(str(exc)) from None
    resolve(args.map, args.scenario)  # a bad map or scenario fails here, before any simulation
    total = len(args.policies) * len(SETTINGS) * config.episodes
    return run_study_command(
        "robustness study", total, args.no_progress,
        lambda progress: robustness_study(args.out, config, tuple(args.policies), map=args.map,
                                          scenario=args.scenario, progress=progress),
        lambda rows: markdown_table(rows, config),
    )  # fmt: skip
