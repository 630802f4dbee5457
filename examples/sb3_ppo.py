"""Stable-Baselines3 PPO on fireevac's Gymnasium environment, used as SB3's own docs say.

    python examples/sb3_ppo.py --total-steps 20000 --out runs/sb3

The team acts as one agent with the joint action (``fireevac/Joint-v0``), rescaled to
[-1, 1]; ``MultiInputPolicy`` reads the observation's ``vector`` and ``grid`` (flattened: the
grid is a stack of 0/1 masks, not an image).  Writes ``monitor.csv`` (one line per episode),
``model.zip`` and ``summary.json`` (steps, episodes, mean return of the last 20 episodes,
interception rate) to ``--out``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import gymnasium as gym
import numpy as np
from gymnasium.wrappers import RescaleAction
from stable_baselines3 import PPO
from stable_baselines3.common.monitor import Monitor

import fireevac  # noqa: F401  (registers fireevac/Joint-v0)
from fireevac.core.outcome import OUTCOME_NAMES

INTERCEPTED = OUTCOME_NAMES.index("intercepted")


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--total-steps", type=int, default=100_000, help="environment steps to train for")
    parser.add_argument("--out", type=Path, required=True, help="folder for the monitor log, model and summary")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--n-steps", type=int, default=512, help="PPO rollout length")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)

    env = gym.make("fireevac/Joint-v0")
    env = RescaleAction(env, np.float32(-1), np.float32(1))  # float32 bounds: the action box's own dtype
    env = Monitor(env, str(args.out / "monitor"), info_keywords=("outcome",))
    model = PPO("MultiInputPolicy", env, n_steps=args.n_steps, batch_size=64, seed=args.seed, verbose=0)
    model.learn(total_timesteps=args.total_steps)
    model.save(args.out / "model.zip")

    returns = np.array(env.get_episode_rewards(), dtype=float)
    outcomes = [line["outcome"] for line in _monitor_lines(args.out / "monitor.monitor.csv")]
    summary = {
        "library": "stable-baselines3",
        "steps": int(model.num_timesteps),
        "episodes": len(returns),
        "mean_return_last_20": float(returns[-20:].mean()) if len(returns) else None,
        "intercepted_share": float(np.mean([o == INTERCEPTED for o in outcomes])) if outcomes else None,
    }
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps(summary))
    return summary


def _monitor_lines(path: Path) -> list[dict]:
    import csv

    with path.open() as f:
        next(f)  # the JSON header line
        return [{"outcome": int(float(row["outcome"]))} for row in csv.DictReader(f)]


if __name__ == "__main__":
    main()
