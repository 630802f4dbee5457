"""The shipped trained policy (src/fireevac/data/policies/trained.md): made by ``fireevac train`` with the default
config, and as good as its record says."""

from __future__ import annotations

import pytest

from fireevac.config import SimConfig
from fireevac.eval import EvalConfig, evaluate_cell
from fireevac.train.checkpoint import load_checkpoint
from fireevac.train.policy import shipped_policy_path
from fireevac.train.ppo import TrainConfig

RUN_LOCAL = {"name", "runs_dir", "progress"}
"""Settings that name or display a run without changing what it learns."""


@pytest.fixture(scope="module")
def shipped() -> dict:
    return load_checkpoint(shipped_policy_path())


def test_shipped_policy_comes_from_the_default_config(shipped):
    made = TrainConfig.from_dict(shipped["config"]).to_dict()
    default = TrainConfig().to_dict()
    differ = {k: (made[k], default[k]) for k in default if k not in RUN_LOCAL and made[k] != default[k]}
    assert not differ, f"the shipped policy was trained with non-default settings: {differ}"
    assert "optimizer" not in shipped  # exported: the policy only
    assert shipped["imitation"]["frames"] > 0  # the default recipe's warm start ran


def test_shipped_policy_wins_env_i_as_the_paper_target(shipped):
    """At least the paper's 71 % over 200 deterministic Env-I episodes (Table I protocol, r = 5)."""
    ec = EvalConfig(episodes=200, seed=0, batch_size=100)
    cell = evaluate_cell("trained", "I", 5.0, eval_config=ec, base=SimConfig())
    win = cell.summary["win_rate"].mean
    assert win >= 0.71, f"shipped policy wins {win:.3f} of 200 Env-I episodes"


PAPER = ("frames_per_batch", "sub_batch_size", "num_epochs", "gamma", "gae_lambda", "clip_epsilon", "critic_coef",
         "loss_critic_type", "entropy_coef", "lr", "lr_schedule", "adam_eps", "weight_decay", "sim", "map",
         "scenario")  # fmt: skip
"""The settings that make a run the paper's PPO on the paper's task (TrainConfig's defaults are the paper's)."""


@pytest.fixture(scope="module")
def scratch() -> dict:
    return load_checkpoint(shipped_policy_path("ppo-scratch"))


def test_ppo_scratch_is_the_papers_ppo_from_random_weights(scratch):
    """``--policy ppo-scratch``: no warm start of any kind, the paper's hyperparameters,
    at most 5 M frames, and a record beside it."""
    made = TrainConfig.from_dict(scratch["config"])
    assert made.warm_start == "none" and made.init_checkpoint is None, "ppo-scratch was trained with a warm start"
    assert not scratch["imitation"], "ppo-scratch's checkpoint holds imitation metrics"
    paper = TrainConfig()
    differ = {k: (getattr(made, k), getattr(paper, k)) for k in PAPER if getattr(made, k) != getattr(paper, k)}
    assert not differ, f"ppo-scratch was trained with other than the paper's settings: {differ}"
    assert 0 < scratch["frames"] <= 5_000_000 and "optimizer" not in scratch
    record = shipped_policy_path("ppo-scratch").with_suffix(".md").read_text()
    assert "warm_start=none" in record and "Table I" in record


@pytest.mark.parametrize("name, floor", [("ppo-scratch", 0.71), ("ppo-fast", 0.75)])
def test_a_from_scratch_policy_wins_its_share_of_env_i(name, floor):
    """Over the 200 deterministic Env-I test episodes (seeds 0..199): ``ppo-scratch`` at least the
    paper's 71 %, ``ppo-fast`` at least 75 %."""
    ec = EvalConfig(episodes=200, seed=0, batch_size=100)
    cell = evaluate_cell(name, "I", 5.0, eval_config=ec, base=SimConfig())
    win = cell.summary["win_rate"].mean
    assert win >= floor, f"{name} wins {win:.3f} of 200 Env-I episodes"


FAST_BUDGET_S = 600.0
"""The fast recipe's wall-clock budget: the shipped fast policy may not have trained longer."""


@pytest.fixture(scope="module")
def fast() -> dict:
    return load_checkpoint(shipped_policy_path("ppo-fast"))


def test_ppo_fast_is_the_fast_recipe_from_random_weights_within_its_budget(fast):
    """``--policy ppo-fast``: the fast recipe from random weights (no warm start, no imitation metrics),
    a budget of at most 600 s and at most 600 s of training up to this checkpoint, and a record beside it."""
    made = TrainConfig.from_dict(fast["config"])
    assert made.recipe == "fast" and made.warm_start == "none" and made.init_checkpoint is None
    assert not fast["imitation"], "ppo-fast's checkpoint holds imitation metrics"
    assert made.time_budget_s is not None and made.time_budget_s <= FAST_BUDGET_S
    assert 0 < fast["elapsed_s"] <= FAST_BUDGET_S, f"ppo-fast trained for {fast['elapsed_s']:.0f} s"
    assert fast["frames"] > 0 and "optimizer" not in fast
    record = shipped_policy_path("ppo-fast").with_suffix(".md").read_text()
    assert "--recipe fast" in record and "Table I" in record


def test_ppo_fast_record_states_every_setting_in_which_its_run_left_the_fast_recipe():
    """The command in ``ppo-fast.md`` reproduces the run: each setting of the run's committed config that
    differs from the fast recipe's (``recipe_differences``) appears in it as ``--set key=value``."""
    import re
    from pathlib import Path

    import yaml

    from fireevac.train.config import recipe_differences

    record = shipped_policy_path("ppo-fast").with_suffix(".md").read_text()
    run = re.search(r"record `(records/runs/[^`]+)`", record)
    assert run, "ppo-fast.md names no run record"
    config_path = Path(__file__).resolve().parents[1] / run.group(1) / "config.yaml"
    if not config_path.exists():
        pytest.skip(f"{run.group(1)} is not in this checkout (an installed package, not a clone)")
    config = yaml.safe_load(config_path.read_text())
    command = next(line for line in record.splitlines() if line.startswith("fireevac train --recipe fast"))
    stated = {k: yaml.safe_load(v) for k, v in re.findall(r"--set (\S+?)=(\S+)", command)}
    for key, (ran, _) in recipe_differences(config, "fast").items():
        assert key in stated and stated[key] == ran, f"the command lacks --set {key}={ran}: {command}"
