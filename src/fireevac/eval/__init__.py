"""Evaluation harness and the paper's experiments (spec section 6, paper Section V).

- :mod:`~fireevac.eval.scenarios`: Env-I..IV by name and radius;
- :mod:`~fireevac.eval.policies`: ``make_policy("scripted" | "random" | "none" | PATH, sim)``;
- :mod:`~fireevac.eval.runner`: batched runs on explicit seeds, three conditions on common random numbers;
- :mod:`~fireevac.eval.metrics`: per-episode records and mean +- standard error summaries;
- :mod:`~fireevac.eval.tables`, :mod:`~fireevac.eval.plots`, :mod:`~fireevac.eval.reproduce`: Table I,
  figures and ``report.md``;
- :mod:`~fireevac.eval.commands`: ``fireevac evaluate`` and ``fireevac reproduce``.
"""

from fireevac.eval.metrics import Stat, episode_records, mean_se, summarize
from fireevac.eval.policies import make_policy, register_checkpoint_loader
from fireevac.eval.runner import CONDITIONS, CellResult, ConditionResult, EvalConfig, evaluate_cell, run_condition
from fireevac.eval.scenarios import ENVIRONMENTS, EvalError, parse_env, scenario_config, scenario_overrides

__all__ = [
    "CONDITIONS",
    "ENVIRONMENTS",
    "CellResult",
    "ConditionResult",
    "EvalConfig",
    "EvalError",
    "Stat",
    "episode_records",
    "evaluate_cell",
    "make_policy",
    "mean_se",
    "parse_env",
    "register_checkpoint_loader",
    "run_condition",
    "scenario_config",
    "scenario_overrides",
    "summarize",
]
