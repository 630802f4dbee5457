"""Tianshou 2 PPO (its procedural API, as its MuJoCo PPO example) on ``fireevac/Joint-v0``.

    pip install tianshou      # 2.x; not part of fireevac's extras (docs/interfaces.md, "Tianshou")
    python examples/tianshou_ppo.py --total-steps 50000 --out runs/tianshou

Tianshou's networks read a flat observation, so each env is ``FlattenObservation`` of the
Gymnasium env (vector and grid in one float32 vector); Tianshou's ``DummyVectorEnv`` batches
them, its ``Collector`` fills a ``VectorReplayBuffer`` and ``PPO.run_training`` trains an MLP
actor (a Gaussian, actions scaled to the box and clipped) and critic.  The training episodes'
outcomes are counted by a wrapper around each env; ``summary.json`` in ``--out`` holds the
steps, episodes, their interception share and Tianshou's final test return.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from tianshou.algorithm import PPO
from tianshou.algorithm.modelfree.reinforce import ProbabilisticActorPolicy
from tianshou.algorithm.optim import AdamOptimizerFactory
from tianshou.data import Collector, CollectStats, VectorReplayBuffer
from tianshou.env import DummyVectorEnv
from tianshou.trainer import OnPolicyTrainerParams
from tianshou.utils.net.common import Net
from tianshou.utils.net.continuous import ContinuousActorProbabilistic, ContinuousCritic
from torch.distributions import Independent, Normal

import fireevac  # noqa: F401  (registers fireevac/Joint-v0)

INTERCEPTED = 1  # info["outcome"] of an interception (fireevac.core.outcome.OUTCOME_NAMES)


class CountOutcomes(gym.Wrapper):
    """Appends ``info["outcome"]`` of every finished episode to ``outcomes``."""

    def __init__(self, env: gym.Env, outcomes: list[int]):
        super().__init__(env)
        self.outcomes = outcomes

    def step(self, action):
        obs, reward, term, trunc, info = self.env.step(action)
        if term or trunc:
            self.outcomes.append(int(info["outcome"]))
        return obs, reward, term, trunc, info


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--total-steps", type=int, default=50_000, help="environment steps (all envs together)")
    p.add_argument("--out", type=Path, required=True, help="folder for summary.json")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--num-envs", type=int, default=8)
    p.add_argument("--steps-per-collect", type=int, default=1024, help="environment steps per update")
    a = p.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1)
    torch.manual_seed(a.seed)
    outcomes: list[int] = []

    def make_env() -> gym.Env:
        return gym.wrappers.FlattenObservation(gym.make("fireevac/Joint-v0"))

    train_envs = DummyVectorEnv([lambda: CountOutcomes(make_env(), outcomes)] * a.num_envs)
    test_envs = DummyVectorEnv([make_env] * 2)
    train_envs.seed(a.seed)
    test_envs.seed(a.seed + 10_000)
    env = make_env()
    obs_shape, act_space = env.observation_space.shape, env.action_space

    def mlp() -> Net:
        return Net(state_shape=obs_shape, hidden_sizes=[64, 64], activation=torch.nn.Tanh)

    actor = ContinuousActorProbabilistic(preprocess_net=mlp(), action_shape=act_space.shape, unbounded=True)
    critic = ContinuousCritic(preprocess_net=mlp())

    def dist(loc_scale: tuple[torch.Tensor, torch.Tensor]) -> Independent:
        loc, scale = loc_scale
        return Independent(Normal(loc, scale), 1)

    policy = ProbabilisticActorPolicy(
        actor=actor, dist_fn=dist, action_space=act_space, action_scaling=True, action_bound_method="clip"
    )
    algorithm = PPO(policy=policy, critic=critic, optim=AdamOptimizerFactory(lr=3e-4), gamma=0.99, gae_lambda=0.95)
    buffer = VectorReplayBuffer(a.steps_per_collect, len(train_envs))
    train_collector = Collector[CollectStats](algorithm, train_envs, buffer, exploration_noise=True)
    test_collector = Collector[CollectStats](algorithm, test_envs)
    start = time.monotonic()
    result = algorithm.run_training(
        OnPolicyTrainerParams(
            training_collector=train_collector,
            test_collector=test_collector,
            max_epochs=1,
            epoch_num_steps=a.total_steps,
            collection_step_num_env_steps=a.steps_per_collect,
            update_step_num_repetitions=4,
            batch_size=256,
            test_step_num_episodes=2,
            show_progress=False,
        )
    )
    summary = {
        "library": "tianshou",
        "steps": int(result.train_step),
        "seconds": round(time.monotonic() - start, 1),
        "episodes": len(outcomes),
        "intercepted_share": float(np.mean([o == INTERCEPTED for o in outcomes])) if outcomes else None,
        "best_test_return": float(result.best_reward),
    }
    (a.out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main()
