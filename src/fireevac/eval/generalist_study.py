"""The generalist study: learned policies beside the scripted team and random actions on every kind
of world (spec section 8, v3).

Every row of :data:`STUDY_ROWS` is one world: the default map in Env-I..IV at r = 5, the held-out
generated cities (:data:`fireevac.world.generate.HELD_OUT_CITIES`, never a training map), the
Helsinki district, and crowds of 4 evacuees with 1 HLR + 2 LLRs and of 16 with 1 HLR + 4 LLRs.
Each policy runs the rescue condition of the evaluation protocol (:func:`fireevac.eval.runner.evaluate_cell`:
panic on, the team acting, to the 200-step horizon) on the same episode seeds in every row (the
evaluation's test seeds ``seed .. seed + episodes - 1``, from 0, apart from every training seed).  The
metric is :func:`fireevac.eval.metrics.crowd_summary`'s rescued share, the share of the evacuees
intercepted within the mission: with one evacuee it is the win rate.  ``fireevac generalist-study
--out DIR`` writes into DIR:

- ``generalist_study.csv``: one row per (study row, policy): the world, the seeds, mean and se, a learned
  policy's paired difference from the scripted team, and where the evacuees not rescued went
  (never seen, died, reached safety first);
- ``generalist_study.md``: per row the policies' mean ± se and each learned policy minus the scripted team,
  then the table of where each policy's evacuees were lost;
- ``generalist_study.png``: bars per row, one per policy, standard errors as error bars.

A policy that cannot act in a row's world (a checkpoint of one map size on another) is reported there
as not run.  The folder is replaced whole or not at all (:func:`fireevac.atomic.staged_folder`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fireevac.atomic import prepare_out_folder, staged_folder
from fireevac.config import SimConfig, check_numbers, declare_ranges
from fireevac.eval.metrics import LOSS_METRICS
from fireevac.eval.study import STUDY_RANGES, StudyResult
from fireevac.world.generate import HELD_OUT_CITIES

STUDY_ARTEFACTS = {"csv": "generalist_study.csv", "markdown": "generalist_study.md", "figure": "generalist_study.png"}
"""File names written into the output folder, by artefact."""

BASELINES = ("scripted", "random")
"""The policies every study runs beside the learned ones."""

LOSS_COLUMNS = tuple(m.removesuffix("_share") for m in LOSS_METRICS)
"""The study's columns of :data:`fireevac.eval.metrics.LOSS_METRICS` (their names less ``_share``)."""

CSV_COLUMNS = (
    "row", "map", "map_seed", "height", "width", "env", "radius", "rescuers", "evacuees", "metric",
    "policy", "episodes", "seeds", "mean", "se", "minus_scripted", "minus_scripted_se",
    *LOSS_COLUMNS,
)  # fmt: skip
"""Columns of ``generalist_study.csv``: the world of the row (``map_seed``: the generator seed of a
held-out city, empty otherwise), the metric (``win_rate`` with one evacuee, ``rescued_share`` with a
crowd; both the share intercepted within the mission), the episode seeds (``first..last``), the mean and
its standard error as fractions (``episodes`` 0 and empty mean: the policy cannot act in this world),
and for a learned policy its difference from the scripted team, episode by episode on the common seeds,
with the paired standard error of that mean (the se of the per-seed differences; empty for the
baselines); then where the evacuees not rescued went, as fractions of all evacuees over the episodes
(:func:`fireevac.eval.metrics.loss_shares`): ``lost`` (not intercepted within the mission), and of
those ``lost_unseen`` (never seen by the team within the mission), ``lost_died`` and ``lost_safe``
(reached safety first)."""


@dataclass(frozen=True)
class StudyRow:
    """One world of the study."""

    name: str
    """The row's name (what ``--rows`` picks)."""
    map: str = "default"
    """A shipped map's name, or ``"city"`` for the held-out generated city of ``city``."""
    env: str = "I"
    """Evaluation environment (Env-I..IV)."""
    radius: float = 5.0
    """Its randomisation radius (ignored by Env-I)."""
    rescuers: tuple[str, ...] = ("hlr", "llr")
    """The team."""
    evacuees: int = 1
    """The crowd's size N."""
    city: tuple[int, int, int] | None = None
    """``(height, width, seed)`` of the held-out generated city (:data:`HELD_OUT_CITIES`)."""

    @property
    def metric(self) -> str:
        """``win_rate`` with one evacuee, ``rescued_share`` with a crowd (the same share)."""
        from fireevac.eval.metrics import share_metric

        return share_metric(self.evacuees)

    def world(self) -> Any:
        """The map to simulate: the shipped map's name, or the generated held-out city."""
        if self.city is None:
            return self.map
        from fireevac.world.generate import held_out_city

        return held_out_city(*self.city)


STUDY_ROWS: tuple[StudyRow, ...] = (
    *(StudyRow(f"env-{e}", env=e) for e in ("I", "II", "III", "IV")),
    *(StudyRow(f"city{h}" if h == w else f"city{h}x{w}", map="city", city=(h, w, s)) for h, w, s in HELD_OUT_CITIES),
    StudyRow("helsinki", map="helsinki"),
    StudyRow("crowd4", rescuers=("hlr", "llr", "llr"), evacuees=4),
    StudyRow("crowd16", rescuers=("hlr", "llr", "llr", "llr", "llr"), evacuees=16),
)
"""The rows of the study, in table order: the default map in Env-I..IV at r = 5; each held-out city
(Env-I of its derived scenario); the Helsinki district (Env-I of its shipped scenario); the crowds on the
default map (Env-I).  One HLR and one LLR unless the row says otherwise."""

ROW_NAMES = tuple(r.name for r in STUDY_ROWS)
"""The names ``--rows`` accepts."""


@dataclass(frozen=True)
class GeneralistStudyConfig:
    """Numbers of ``fireevac generalist-study``."""

    episodes: int = 200
    """Episodes per (row, policy), the same seeds in every one (common random numbers)."""
    seed: int = 0
    """First episode seed: the episodes use the evaluation's test seeds ``seed .. seed + episodes - 1``."""
    batch_size: int = 100
    """Episodes simulated at once."""
    horizon: int = 200
    """Evaluation horizon, steps (the protocol's)."""
    policy_seed: int = 0
    """Seed of the policies' own randomness."""
    dpi: int = 120
    """Resolution of the figure."""

    def __post_init__(self) -> None:
        check_numbers(self, sep=".")  # the ranges declared below the class


declare_ranges(GeneralistStudyConfig, STUDY_RANGES)


GeneralistStudyResult = StudyResult
"""What the study measured and wrote (:class:`fireevac.eval.study.StudyResult`)."""


def select_rows(names: Sequence[str] | None) -> tuple[StudyRow, ...]:
    """The study rows of ``names`` in table order (all for None); refuses an unknown name (ValueError)."""
    if names is None:
        return STUDY_ROWS
    unknown = [n for n in names if n not in ROW_NAMES]
    if unknown or not names:
        raise ValueError(f"unknown study row {unknown[0]!r}" if unknown else "no study row chosen")
    return tuple(r for r in STUDY_ROWS if r.name in set(names))


def _seeds_text(config: GeneralistStudyConfig) -> str:
    return f"{config.seed}..{config.seed + config.episodes - 1}"


def _base_row(row: StudyRow, world: Any, config: GeneralistStudyConfig) -> dict[str, Any]:
    from fireevac.world.maps import CityMap, load_map

    city = world if isinstance(world, CityMap) else load_map(world)
    return {"row": row.name, "map": city.name if row.city else row.map,
            "map_seed": row.city[2] if row.city else "", "height": city.shape[0], "width": city.shape[1],
            "env": row.env, "radius": 0.0 if row.env == "I" else row.radius, "rescuers": "+".join(row.rescuers),
            "evacuees": row.evacuees, "metric": row.metric, "seeds": _seeds_text(config)}  # fmt: skip


def can_act(policy: str, row: StudyRow, world: Any, config: GeneralistStudyConfig) -> bool:
    """Whether ``policy`` can act in ``row``'s world (a checkpoint acts only where its network fits)."""
    from fireevac.core.sim import Sim
    from fireevac.eval.runner import condition_config
    from fireevac.policies.registry import PolicyError, make_policy

    if policy in BASELINES:
        return True
    sim_config = condition_config("rescue", sim_config_of(row), config.horizon)
    try:
        make_policy(policy, Sim(1, map=world, config=sim_config))
    except (PolicyError, ValueError):
        return False
    return True


def sim_config_of(row: StudyRow, base: SimConfig | None = None) -> SimConfig:
    """The simulation settings of ``row`` (its team and crowd on top of ``base``)."""
    return SimConfig.from_kwargs(base or SimConfig(), rescuers=row.rescuers, n_evacuees=row.evacuees)


def run_study(
    config: GeneralistStudyConfig,
    policies: Sequence[str],
    rows: Sequence[StudyRow] = STUDY_ROWS,
    *,
    progress: Callable[[int], None] | None = None,
) -> list[dict[str, Any]]:
    """The table's rows (:data:`CSV_COLUMNS`): every study row with every policy of ``policies``, then
    the :data:`BASELINES` (each once), through the evaluation runner."""
    from fireevac.eval.runner import EvalConfig, evaluate_cell
    from fireevac.policies.registry import policy_label

    ec = EvalConfig(episodes=config.episodes, seed=config.seed, batch_size=config.batch_size,
                    horizon=config.horizon, policy_seed=config.policy_seed)  # fmt: skip
    from fireevac.eval.metrics import crowd_shares, loss_shares, mean_se

    every = list(dict.fromkeys([*policies, *BASELINES]))
    out = []
    for row in rows:
        world = row.world()
        base = _base_row(row, world, config)
        done: list[tuple[str, dict[str, Any], Any]] = []  # (policy, table row, per-episode shares)
        for policy in every:
            if not can_act(policy, row, world, config):
                none = {**base, "policy": policy_label(policy), "episodes": 0, "mean": None, "se": None,
                        **dict.fromkeys(LOSS_COLUMNS)}  # fmt: skip
                done.append((policy, none, None))
                if progress is not None:
                    progress(config.episodes)
                continue
            cell = evaluate_cell(policy, row.env, row.radius, eval_config=ec, base=sim_config_of(row), map=world,
                                 conditions=("rescue",), progress=progress)  # fmt: skip
            stat = cell.crowd["rescued_share"]
            per_episode = crowd_shares(cell.results["rescue"], t_max=cell.t_max)["rescued_share"]
            entry = {**base, "policy": policy_label(policy), "episodes": stat.n, "mean": stat.mean, "se": stat.se}
            losses = loss_shares(cell.results["rescue"], t_max=cell.t_max)
            entry.update({c: float(losses[f"{c}_share"].mean()) for c in LOSS_COLUMNS})
            done.append((policy, entry, per_episode))
        scripted = next(x for p, _, x in done if p == "scripted")
        for policy, entry, x in done:
            paired = mean_se((x - scripted).tolist()) if policy not in BASELINES and x is not None else None
            entry["minus_scripted"] = paired.mean if paired else None
            entry["minus_scripted_se"] = paired.se if paired else None
            out.append(entry)
    return out


def _pct(mean: float | None, se: float | None) -> str:
    if mean is None:
        return "not run"
    return f"{100 * mean:.1f} ± {100 * se:.1f}" if se is not None else f"{100 * mean:.1f}"


def difference(a: dict[str, Any], b: dict[str, Any]) -> tuple[float | None, float | None]:
    """``a - b`` of two rows' means and its standard error: the paired one of ``a``'s
    ``minus_scripted`` columns when ``b`` is the scripted team's row and ``a`` has them, else
    ``sqrt(se_a^2 + se_b^2)`` (which ignores the correlation the common seeds bring)."""
    if a["mean"] is None or b["mean"] is None:
        return None, None
    if b["policy"] == "scripted" and a.get("minus_scripted") not in (None, ""):
        se = a.get("minus_scripted_se")
        return float(a["minus_scripted"]), None if se in (None, "") else float(se)
    se = math.hypot(a["se"] or 0.0, b["se"] or 0.0) if a["se"] is not None or b["se"] is not None else None
    return a["mean"] - b["mean"], se


def markdown_table(rows: list[dict[str, Any]], config: GeneralistStudyConfig) -> str:
    """Per study row: each policy's mean ± se (%), and each learned policy minus the scripted team."""
    policies = list(dict.fromkeys(r["policy"] for r in rows))
    learned = [p for p in policies if p not in BASELINES]
    names = list(dict.fromkeys(r["row"] for r in rows))
    by = {(r["row"], r["policy"]): r for r in rows}
    held = ", ".join(f"{h}x{w} seed {s}" for h, w, s in HELD_OUT_CITIES)
    lines = [
        f"Generalist study: {config.episodes} episodes per row and policy (evaluation seeds {_seeds_text(config)}, "
        f"the same in every row), horizon {config.horizon} steps, the rescue condition. Win rate with one evacuee, "
        "rescued share (intercepted within the mission) with a crowd; mean ± se over episodes (%). Held-out "
        f"generated cities (random_city, never training maps): {held}. The difference from the scripted team is "
        "paired: mean ± se of the per-seed differences.",
        "",
        "| row | map | team | N | metric | " + " | ".join(policies) + "".join(f" | {p} − scripted" for p in learned)
        + " |",
        "|---|---|---|---:|---|" + "---:|" * (len(policies) + len(learned)),
    ]  # fmt: skip
    for name in names:
        first = next(r for r in rows if r["row"] == name)
        members = first["rescuers"].split("+")
        team = f"{members.count('hlr')} HLR + {members.count('llr')} LLR"
        where = f"{first['map']} ({first['height']}x{first['width']})"
        if first["map"] == "default":
            where = f"default, Env-{first['env']}" + (f" r={first['radius']:g}" if first["env"] != "I" else "")
        cells = [_pct(by[(name, p)]["mean"], by[(name, p)]["se"]) if (name, p) in by else "-" for p in policies]
        for p in learned:
            d, se = difference(by[(name, p)], by[(name, "scripted")]) if (name, "scripted") in by else (None, None)
            cells.append("-" if d is None else f"{100 * d:+.1f} ± {100 * (se or 0.0):.1f}")
        lines.append(f"| {name} | {where} | {team} | {first['evacuees']} | {first['metric']} | " + " | ".join(cells)
                     + " |")  # fmt: skip
    return "\n".join(lines) + "\n" + loss_table(rows)


def loss_table(rows: list[dict[str, Any]]) -> str:
    """Where the evacuees not rescued went, per study row and policy (% of the row's evacuees); empty
    for rows without the loss columns (a study written before they existed)."""
    had = [r for r in rows if r.get("lost") not in (None, "")]
    if not had:
        return ""
    lines = [
        "",
        "Where the evacuees not rescued went (% of all evacuees of the row's episodes): lost, not intercepted "
        "within the mission; of those, never seen by the team within the mission (a search failure), died, and "
        "reached safety before an interception.",
        "",
        "| row | policy | lost | never seen | died | reached safety first |",
        "|---|---|---:|---:|---:|---:|",
    ]
    lines += [f"| {r['row']} | {r['policy']} | " + " | ".join(f"{100 * float(r[c]):.1f}" for c in LOSS_COLUMNS) + " |"
              for r in had]  # fmt: skip
    return "\n".join(lines) + "\n"


def plot_study(rows: list[dict[str, Any]], path: Path, config: GeneralistStudyConfig) -> Path:
    """Bars per study row, one per policy, standard errors as error bars (a policy not run: no bar)."""
    import io

    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from fireevac.eval.tables import write_bytes

    policies = list(dict.fromkeys(r["policy"] for r in rows))
    names = list(dict.fromkeys(r["row"] for r in rows))
    by = {(r["row"], r["policy"]): r for r in rows}
    fig = Figure(figsize=(max(6.0, 0.9 * len(names) + 2.0), 4.2))
    ax = fig.subplots()
    width = 0.8 / max(len(policies), 1)
    x = np.arange(len(names))
    for j, policy in enumerate(policies):
        sel = [by.get((n, policy)) for n in names]
        y = [100 * r["mean"] if r and r["mean"] is not None else np.nan for r in sel]
        e = [100 * (r["se"] or 0.0) if r and r["mean"] is not None else 0.0 for r in sel]
        ax.bar(x + (j - (len(policies) - 1) / 2) * width, y, width, yerr=e, capsize=2, label=policy)
    ax.set_xticks(x, names, rotation=30, ha="right")
    ax.set_ylabel("% won (rescued share for crowds)")
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=8)
    ax.set_title(f"Generalist study, {config.episodes} episodes per bar (seeds {_seeds_text(config)}), mean ± se")
    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=config.dpi, bbox_inches="tight")
    return write_bytes(path, buf.getvalue())


def generalist_study(
    out: str | Path,
    config: GeneralistStudyConfig | None = None,
    policies: Sequence[str] = ("generalist",),
    rows: Sequence[StudyRow] = STUDY_ROWS,
    *,
    progress: Callable[[int], None] | None = None,
) -> GeneralistStudyResult:
    """Run the study (:func:`run_study`) and write its table and figure into a fresh folder that replaces
    ``out`` whole (a failed write raises :class:`~fireevac.eval.scenarios.EvalError` naming the file and
    leaves an earlier ``out`` as it was)."""
    from fireevac.eval.scenarios import EvalError
    from fireevac.eval.tables import csv_text, write_text

    config = config or GeneralistStudyConfig()
    names = tuple(STUDY_ARTEFACTS.values())
    prepare_out_folder(out, names, command="generalist-study", error=EvalError)  # before any simulation
    t0 = time.perf_counter()
    table = run_study(config, policies, rows, progress=progress)
    files = {k: Path(out) / v for k, v in STUDY_ARTEFACTS.items()}
    with staged_folder(out, names, command="generalist-study", error=EvalError) as stage:
        stage.put(STUDY_ARTEFACTS["csv"], lambda p: write_text(p, csv_text(table, CSV_COLUMNS)))
        stage.put(STUDY_ARTEFACTS["markdown"], lambda p: write_text(p, markdown_table(table, config)))
        stage.put(STUDY_ARTEFACTS["figure"], lambda p: plot_study(table, p, config))
    return GeneralistStudyResult(table, files, time.perf_counter() - t0)


__all__ = [
    "BASELINES",
    "CSV_COLUMNS",
    "ROW_NAMES",
    "STUDY_ARTEFACTS",
    "STUDY_ROWS",
    "GeneralistStudyConfig",
    "GeneralistStudyResult",
    "StudyRow",
    "generalist_study",
    "loss_table",
    "markdown_table",
    "run_study",
    "select_rows",
]
