"""Periodic Env-I evaluation of a training run, through the evaluation harness.

A checkpoint file is evaluated with ``fireevac.eval.evaluate_cell`` (the
same protocol as ``fireevac evaluate``: Env-I, the three conditions on
common random numbers, deterministic actions); the harness loads the file
with the trainer's checkpoint loader (:mod:`fireevac.train.loaders`).

With several evacuees the same harness reports the crowd metrics
(``rescued_share``, ``safe_share``, ``casualty_share``: shares of the
evacuees, mean over episodes); ``select_best`` then keeps the checkpoint with
the highest rescued share.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from fireevac.config import SimConfig
from fireevac.eval import EvalConfig, evaluate_cell

LOGGED_METRICS = ("win_rate", "capture_time", "first_seen", "fov_time", "percent_improvement")
"""Harness metrics logged under ``eval/`` (as mean and standard error)."""


CROWD_METRICS = ("rescued_share", "safe_share", "casualty_share")
"""The harness's crowd metrics (``fireevac.eval.metrics.crowd_summary``) logged under ``eval/`` as well."""


def evaluate_checkpoint(
    path: str | Path,
    *,
    base: SimConfig,
    map: str = "default",
    scenario: str = "default",
    episodes: int = 100,
    seed: int = 1_000_000,
    env: str = "I",
    radius: float = 0.0,
) -> dict[str, Any]:
    """Harness metrics of the checkpoint at ``path``: ``{metric: mean, metric_se: se}`` of
    :data:`LOGGED_METRICS` and :data:`CROWD_METRICS` (with several evacuees the one-evacuee metrics
    count each evacuee as a trial; ``rescued_share`` is the per-episode share)."""
    ec = EvalConfig(episodes=episodes, seed=seed, batch_size=min(episodes, 100))
    cell = evaluate_cell(str(path), env, radius, eval_config=ec, base=base, map=map, scenario=scenario)
    out: dict[str, Any] = {"episodes": episodes}
    stats = [(m, cell.summary.get(m)) for m in LOGGED_METRICS] + [(m, cell.crowd.get(m)) for m in CROWD_METRICS]
    for m, stat in stats:
        if stat is not None and stat.mean is not None:
            out[m] = float(stat.mean)
            if stat.se is not None:
                out[f"{m}_se"] = float(stat.se)
    return out
