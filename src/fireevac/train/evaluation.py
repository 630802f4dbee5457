"""Periodic Env-I evaluation of a training run, through the evaluation harness.

A checkpoint file is evaluated with ``fireevac.eval.evaluate_cell`` (the
same protocol as ``fireevac evaluate``: Env-I, the three conditions on
common random numbers, deterministic actions); the harness loads the file
with the trainer's checkpoint loader (:mod:`fireevac.train.loaders`).

A team with several evacuees is evaluated by :func:`evaluate_team`: the
rescue condition only, on the training config (``T_max``), through the one
stepping loop (:func:`fireevac.rollout.rollout`) and the policy registry;
it reports ``rescued_share`` (the share of the evacuees intercepted, mean
over episodes), ``win_rate`` (the share of episodes with an interception,
as the training batches count it) and ``capture_time`` (steps to each
interception).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from fireevac.config import SimConfig
from fireevac.eval import EvalConfig, evaluate_cell

LOGGED_METRICS = ("win_rate", "capture_time", "first_seen", "fov_time", "percent_improvement")
"""Harness metrics logged under ``eval/`` (as mean and standard error)."""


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
    """Harness metrics of the checkpoint at ``path``: ``{metric: mean, metric_se: se}`` (for several
    evacuees, :func:`evaluate_team`'s)."""
    if base.n_evacuees != 1:
        return evaluate_team(path, base=base, map=map, scenario=scenario, episodes=episodes, seed=seed)
    ec = EvalConfig(episodes=episodes, seed=seed, batch_size=min(episodes, 100))
    cell = evaluate_cell(str(path), env, radius, eval_config=ec, base=base, map=map, scenario=scenario)
    out: dict[str, Any] = {"episodes": episodes}
    for m in LOGGED_METRICS:
        stat = cell.summary.get(m)
        if stat is not None and stat.mean is not None:
            out[m] = float(stat.mean)
            if stat.se is not None:
                out[f"{m}_se"] = float(stat.se)
    return out


TEAM_METRICS = ("rescued_share", "win_rate", "capture_time")
"""What :func:`evaluate_team` reports (each with ``_se``)."""


def evaluate_team(
    path: str | Path,
    *,
    base: SimConfig,
    map: str = "default",
    scenario: str = "default",
    episodes: int = 100,
    seed: int = 1_000_000,
    batch_size: int = 100,
) -> dict[str, Any]:
    """The rescue condition of Env-I (the training distribution, ``base`` as it is) for the checkpoint at
    ``path``, deterministic actions, ``episodes`` episodes from ``seed``: ``{metric: mean, metric_se:
    se}`` of :data:`TEAM_METRICS`."""
    from fireevac.core.sim import Sim
    from fireevac.policies.registry import make_policy
    from fireevac.rollout import rollout
    from fireevac.train.loaders import register

    register()
    share, won, capture = [], [], []
    for lo in range(0, episodes, batch_size):
        B = min(batch_size, episodes - lo)
        sim = Sim(B, map=map, scenario=scenario, config=base)
        sim.reset(np.arange(seed + lo, seed + lo + B, dtype=np.uint64))
        team = make_policy(str(path), sim)
        rollout(sim, team)
        info = sim.info()
        caught = info["intercepted"]
        share += caught.mean(-1).tolist()
        won += caught.any(-1).tolist()
        capture += info["capture_step"][caught].tolist()
    out: dict[str, Any] = {"episodes": episodes}
    for name, values in zip(TEAM_METRICS, (share, won, capture), strict=True):
        if values:
            v = np.asarray(values, dtype=np.float64)
            out[name] = float(v.mean())
            out[f"{name}_se"] = float(v.std(ddof=1) / np.sqrt(len(v))) if len(v) > 1 else 0.0
    return out
