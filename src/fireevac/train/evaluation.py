"""Env-I evaluation of the network being trained, through the evaluation harness.

The network in memory acts as a :class:`~fireevac.train.policy.TrainedTeam`
(deterministic actions) in ``fireevac.eval.evaluate_cell``: the same protocol
as ``fireevac evaluate`` (Env-I, the three conditions on common random
numbers), without writing and loading a checkpoint.  The two conditions without
rescuers (rational and panic) depend only on the simulation config and the
seeds, so :class:`Validation` runs them once and reuses them at every
evaluation of a run.

With several evacuees the same harness reports the crowd metrics
(``rescued_share``, ``safe_share``, ``casualty_share``: shares of the
evacuees, mean over episodes); ``select_best`` then keeps the checkpoint with
the highest rescued share.
"""

from __future__ import annotations

from typing import Any

import torch

from fireevac.config import SimConfig
from fireevac.eval import metrics
from fireevac.eval.results import CellResult, ConditionResult
from fireevac.eval.runner import EvalConfig, evaluate_cell, policy_free_conditions
from fireevac.train.model import ActorCritic
from fireevac.train.policy import TrainedTeam

LOGGED_METRICS = ("win_rate", "capture_time", "first_seen", "fov_time", "percent_improvement")
"""Harness metrics logged under ``eval/`` (as mean and standard error)."""


CROWD_METRICS = metrics.CROWD_METRICS
"""The harness's crowd metrics (``fireevac.eval.metrics.crowd_summary``) logged under ``eval/`` as well."""


class Validation:
    """The evaluation cell of a run (``episodes`` Env-I episodes from ``seed``, on ``map`` and ``scenario``
    with the simulation config ``base``) and its policy-free conditions, run at the first :meth:`evaluate`.
    With ``rescue_only`` it runs the rescue condition alone: its metrics are then the crowd ones (with one
    evacuee ``rescued_share`` is the win rate), as a run's validation over its other worlds needs."""

    def __init__(
        self,
        base: SimConfig,
        map: str = "default",
        scenario: str = "default",
        episodes: int = 100,
        seed: int = 1_000_000,
        env: str = "I",
        radius: float = 0.0,
        rescue_only: bool = False,
    ):
        self.base, self.map, self.scenario, self.env, self.radius = base, map, scenario, env, radius
        self.rescue_only = rescue_only
        self.eval_config = EvalConfig(episodes=episodes, seed=seed, batch_size=min(episodes, 100))
        self._baselines: dict[str, ConditionResult] | None = None

    def evaluate(self, model: ActorCritic) -> dict[str, Any]:
        """Harness metrics of ``model`` acting deterministically: ``{metric: mean, metric_se: se}`` of
        :data:`LOGGED_METRICS` and :data:`CROWD_METRICS` (with several evacuees the one-evacuee metrics
        count each evacuee as a trial; ``rescued_share`` is the per-episode share).  The network's
        training mode is restored afterwards."""
        where = {"eval_config": self.eval_config, "base": self.base, "map": self.map, "scenario": self.scenario}
        if self.rescue_only:
            where["conditions"] = ("rescue",)
        elif self._baselines is None:
            self._baselines = policy_free_conditions(self.env, self.radius, **where)
        training = model.training
        try:
            with torch.no_grad():
                cell = evaluate_cell(lambda sim: TrainedTeam(model, sim), self.env, self.radius,
                                     baselines=self._baselines, **where)  # fmt: skip
        finally:
            model.train(training)
        return cell_metrics(cell)


def cell_metrics(cell: CellResult) -> dict[str, Any]:
    """``{"episodes": N, metric: mean, metric_se: se}`` of :data:`LOGGED_METRICS` and :data:`CROWD_METRICS`
    of an evaluated cell (metrics without a value are left out)."""
    out: dict[str, Any] = {"episodes": len(cell.results["rescue"])}
    stats = [(m, cell.summary.get(m)) for m in LOGGED_METRICS] + [(m, cell.crowd.get(m)) for m in CROWD_METRICS]
    for m, stat in stats:
        if stat is not None and stat.mean is not None:
            out[m] = float(stat.mean)
            if stat.se is not None:
                out[f"{m}_se"] = float(stat.se)
    return out
