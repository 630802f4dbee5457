"""Periodic Env-I evaluation during training.

A minimal loop over one batched ``Sim`` (to be replaced by the evaluation
harness of ``fireevac.eval`` once it is in place): every episode starts from its own seed, the policy acts deterministically,
and the win rate (share of episodes in which the LLR intercepts the
evacuee, spec section 6) and capture time are read from the hidden truth.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from fireevac.config import SimConfig
from fireevac.core.sim import Sim
from fireevac.train.model import ActorCritic
from fireevac.train.policy import TrainedTeam


def evaluate_env1(
    model: ActorCritic,
    map: str,
    scenario: str,
    config: SimConfig,
    episodes: int = 100,
    seed: int = 100_000,
    deterministic: bool = True,
) -> dict[str, float]:
    """Win rate and capture time (mean and standard error) of ``model`` over
    ``episodes`` Env-I episodes seeded ``seed, seed + 1, ...``."""
    cfg = replace(config, pair_radius=0.0, fire_radius=0.0, stop_on_capture=True)
    sim = Sim(episodes, map, scenario, cfg)
    policy = TrainedTeam(model, sim, deterministic=deterministic)
    was_training = model.training
    sim.reset(np.arange(seed, seed + episodes, dtype=np.uint64))
    first = np.ones(episodes, dtype=np.bool_)
    while not sim.state.done.all():
        a = policy.act({"vector": sim.obs_vector, "grid": sim.obs_grid}, first)
        sim.step(a, auto_reset=False)
        first[:] = False
    model.train(was_training)
    info = sim.info()
    won = info["intercepted"].any(-1)
    cap = info["capture_step"][won].max(-1).astype(np.float64)
    out = {
        "win_rate": float(won.mean()),
        "win_rate_se": float(won.std(ddof=1) / np.sqrt(episodes)) if episodes > 1 else 0.0,
        "episodes": float(episodes),
    }
    if len(cap):
        out["capture_time"] = float(cap.mean())
        out["capture_time_se"] = float(cap.std(ddof=1) / np.sqrt(len(cap))) if len(cap) > 1 else 0.0
    return out
