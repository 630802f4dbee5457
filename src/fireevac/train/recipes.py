"""The shipped training recipes: named sets of training settings (``fireevac train --recipe NAME``).

A recipe is applied to the defaults of :class:`fireevac.train.config.TrainConfig` before a ``--config``
file and the ``--set`` overrides, so either can change any of its keys.  Both recipes learn from random
weights (``warm_start=none``) with the paper's reward terms and coefficients; docs/training.md has the
runs behind each ("From scratch" and "The fast recipe").
"""

from __future__ import annotations

import textwrap
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Recipe:
    """A named set of training settings."""

    name: str
    """What ``--recipe`` takes."""
    summary: str
    """One line for ``fireevac train --help``."""
    settings: Mapping[str, Any]
    """Dotted training settings (``model.memory``, ``num_envs``, ...) applied to the defaults."""


PAPER = Recipe(
    name="paper",
    summary="the paper's PPO hyperparameters from random weights, with the observation memory and the "
    "noise anneal (how --policy ppo-scratch was trained): 3 M frames",
    settings={
        "name": "paper",
        "warm_start": "none",
        "model.memory": True,
        "model.init_scale": 0.3,
        "num_envs": 16,
        "seq_len": 32,
        "target_kl": 0.2,
        "eval_interval": 100_000,
        "noise_anneal_start": 0.6,
        "noise_anneal_from": 1.0,
        "noise_anneal_to": 0.1,
        "total_frames": 3_000_000,
    },
)
FAST = Recipe(
    name="fast",
    summary="from random weights to a working team in a 600 s wall-clock budget: 4096-frame batches of 64 "
    "environments, 4 epochs of 2 sub-batches, the observation memory and the noise anneal",
    settings={
        "name": "fast",
        "warm_start": "none",
        "model.memory": True,
        "model.init_scale": 0.3,
        "num_envs": 64,
        "frames_per_batch": 4096,
        "seq_len": 32,
        "sub_batch_size": 2048,
        "num_epochs": 4,
        "lr": 1e-3,
        "eval_interval": 102_400,
        "eval_episodes": 200,
        "checkpoint_interval": 204_800,
        "noise_anneal_start": 0.5,
        "noise_anneal_from": 1.0,
        "noise_anneal_to": 0.1,
        "time_budget_s": 600.0,
        "total_frames": 10_000_000,
    },
)
RECIPES: dict[str, Recipe] = {r.name: r for r in (PAPER, FAST)}
"""The recipes ``fireevac train --recipe`` takes, by name."""


def recipe_settings(name: str) -> dict[str, Any]:
    """The settings of the recipe ``name`` plus ``recipe: name`` (its record in the run's config); a
    ``KeyError`` naming the recipes for an unknown name."""
    if name not in RECIPES:
        raise KeyError(f"unknown recipe {name!r}; the recipes are {', '.join(RECIPES)}")
    return {**RECIPES[name].settings, "recipe": name}


def recipes_help() -> str:
    """The recipes and what each sets, for ``fireevac train --help``."""
    lines = ["recipes (--recipe NAME; --config and --set override any of their keys):"]
    for r in RECIPES.values():
        lines.append(textwrap.fill(f"{r.name}: {r.summary}", 100, initial_indent="  ", subsequent_indent="      "))
        sets = " ".join(f"{k}={v}" for k, v in r.settings.items())
        lines.append(textwrap.fill(sets, 100, initial_indent="      ", subsequent_indent="      "))
    return "\n".join(lines)
