"""MAPPO with BenchMARL on ``fireevac.TorchMultiAgentEnv``, used as BenchMARL's docs say for a new task.

BenchMARL 1.5 needs TorchRL 0.10 or 0.11 while fireevac's ``[train]`` extra pins TorchRL 0.15,
so BenchMARL goes in a venv of its own beside fireevac's base install (which has no torch):

    python -m venv .venv-benchmarl && . .venv-benchmarl/bin/activate
    pip install fireevac benchmarl        # from a checkout: pip install . benchmarl
    python examples/benchmarl_mappo.py --total-steps 60000 --out runs/benchmarl

The task is a BenchMARL ``TaskClass`` whose environment is fireevac's multi-agent TorchRL
environment: one group per rescuer kind (``"hlr"``, ``"llr"``), each agent's MLP reads the
observation vector, the centralized critic (MAPPO) reads the global state (``"state"``).
Settings of the environment are passed as keywords (``FireEvacTask(config={"max_steps": 60})``).
Writes BenchMARL's CSV logs under ``--out`` and ``summary.json`` (steps, episodes, mean
return and interception share of the episodes that ended during collection).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from benchmarl.algorithms import MappoConfig
from benchmarl.environments.common import TaskClass
from benchmarl.experiment import Experiment, ExperimentConfig
from benchmarl.models.mlp import MlpConfig
from torchrl.data import Composite

import fireevac
from fireevac.core.outcome import OUTCOME_NAMES

INTERCEPTED = OUTCOME_NAMES.index("intercepted")
EPISODES: list[tuple[float, int]] = []
"""(return, outcome) of every episode that ended in a collected batch."""


class FireEvacTask(TaskClass):
    """fireevac's default city as a BenchMARL task (``config``: fireevac settings as keywords)."""

    def __init__(self, name: str = "default", config: dict | None = None):
        super().__init__(name, config or {})

    def get_env_fun(self, num_envs, continuous_actions, seed, device):
        return lambda: fireevac.TorchMultiAgentEnv(num_envs, map=self.name, seed=seed, device=device, **self.config)

    def supports_continuous_actions(self) -> bool:
        return True

    def supports_discrete_actions(self) -> bool:
        return False

    def has_render(self, env) -> bool:
        return False

    def max_steps(self, env) -> int:
        return env.sim.config.max_steps

    def group_map(self, env):
        return env.group_map

    def observation_spec(self, env):
        spec = env.full_observation_spec_unbatched.clone()  # BenchMARL's specs are one env's
        for key in list(spec.keys()):
            if key not in env.group_map:
                del spec[key]  # the state, is_init and info are not a policy's inputs
        for group in env.group_map:
            del spec[group, "observation", "grid"]  # the MLP reads the vector
        return spec

    def state_spec(self, env):
        return Composite(state=env.full_observation_spec_unbatched["state"].clone())

    def action_spec(self, env):
        return env.full_action_spec_unbatched

    def action_mask_spec(self, env):
        return None

    def info_spec(self, env):
        return None

    @staticmethod
    def env_name() -> str:
        return "fireevac"

    @staticmethod
    def log_info(batch) -> dict[str, float]:
        done = batch["next", "done"].squeeze(-1)
        returns = batch["next", "info", "episode_return"].squeeze(-1)[done]
        outcomes = batch["next", "info", "outcome"].squeeze(-1)[done]
        EPISODES.extend(zip(returns.tolist(), outcomes.tolist(), strict=True))
        if not done.any():
            return {}
        return {"fireevac/intercepted_share": float((outcomes == INTERCEPTED).float().mean())}


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--total-steps", type=int, default=300_000, help="environment steps (all envs together)")
    p.add_argument("--out", type=Path, required=True, help="folder for BenchMARL's logs and summary.json")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--num-envs", type=int, default=16)
    p.add_argument("--frames-per-batch", type=int, default=2048)
    a = p.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)

    config = ExperimentConfig.get_from_yaml()
    config.max_n_frames = a.total_steps
    config.on_policy_collected_frames_per_batch = a.frames_per_batch
    config.on_policy_n_envs_per_worker = a.num_envs
    config.on_policy_minibatch_size = min(400, a.frames_per_batch)
    config.on_policy_n_minibatch_iters = 10
    config.lr = 3e-4
    config.evaluation = False
    config.render = False
    config.loggers = ["csv"]
    config.save_folder = str(a.out)
    experiment = Experiment(
        task=FireEvacTask(),
        algorithm_config=MappoConfig.get_from_yaml(),
        model_config=MlpConfig.get_from_yaml(),
        critic_model_config=MlpConfig.get_from_yaml(),
        seed=a.seed,
        config=config,
    )
    experiment.run()

    returns = [r for r, _ in EPISODES]
    summary = {
        "library": "benchmarl",
        "steps": int(experiment.total_frames),
        "episodes": len(EPISODES),
        "mean_return_last_20": sum(returns[-20:]) / len(returns[-20:]) if returns else None,
        "intercepted_share": sum(o == INTERCEPTED for _, o in EPISODES) / len(EPISODES) if EPISODES else None,
    }
    (a.out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main()
