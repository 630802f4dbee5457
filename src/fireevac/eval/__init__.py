"""Evaluation harness and the paper's experiments (spec section 6, paper Section V).

- :mod:`~fireevac.eval.scenarios`: Env-I..IV by name and radius (a number, or ``"all"``:
  :data:`~fireevac.eval.scenarios.RADIUS_ALL`, the whole map);
- :mod:`~fireevac.eval.runner`: batched runs on explicit seeds, three conditions on common random numbers;
  policies are built by the registry :mod:`fireevac.policies.registry`
  (``make_policy("trained" | "scripted" | "random" | "none" | PATH, sim)``, re-exported here), with the
  trainer's checkpoint loader registered;
- :mod:`~fireevac.eval.results`: what a run returns (``ConditionResult``, ``CellResult``);
- :mod:`~fireevac.eval.metrics`: per-episode records and mean +- standard error summaries, the Q1
  panic ratio of mean times (``ratio_of_means``); ``measure_panic_ratio`` (runner) for calibration;
- :mod:`~fireevac.eval.tables`, :mod:`~fireevac.eval.plots`, :mod:`~fireevac.eval.reproduce`: Table I,
  figures and ``report.md``;
- :mod:`~fireevac.cli.evaluate`: ``fireevac evaluate`` and ``fireevac reproduce``.
"""

from fireevac.eval.metrics import Stat, episode_records, mean_se, ratio_of_means, summarize
from fireevac.eval.results import CellResult, ConditionResult
from fireevac.eval.runner import CONDITIONS, EvalConfig, PanicRatio, evaluate_cell, measure_panic_ratio, run_condition
from fireevac.eval.scenarios import (
    ENVIRONMENTS,
    RADIUS_ALL,
    EvalError,
    parse_env,
    scenario_config,
    scenario_overrides,
)
from fireevac.policies.registry import PolicyError, make_policy, register_checkpoint_loader

__all__ = [
    "CONDITIONS",
    "ENVIRONMENTS",
    "CellResult",
    "ConditionResult",
    "EvalConfig",
    "EvalError",
    "PanicRatio",
    "PolicyError",
    "RADIUS_ALL",
    "Stat",
    "episode_records",
    "evaluate_cell",
    "make_policy",
    "mean_se",
    "measure_panic_ratio",
    "parse_env",
    "ratio_of_means",
    "register_checkpoint_loader",
    "run_condition",
    "scenario_config",
    "scenario_overrides",
    "summarize",
]
