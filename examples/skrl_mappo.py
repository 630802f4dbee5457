"""Multi-agent PPO (MAPPO) with skrl on fireevac's PettingZoo environment, used as skrl's own docs say.

    python examples/skrl_mappo.py --total-steps 50000 --out runs/skrl-mappo

``fireevac.parallel_env()`` wrapped by skrl's ``wrap_env(env, wrapper="pettingzoo")``: one
Gaussian policy per rescuer (``"hlr"``, ``"llr"``) on the observation's ``vector`` (skrl hands
the Dict observation flattened; the policy unflattens it), one value network per rescuer on
the global state (``env.state()``, the centralized critic of MAPPO), skrl's ``MAPPO`` and
``SequentialTrainer``.  Writes ``summary.json`` (steps, episodes, mean return of the last 20
episodes, interception share) to ``--out``; skrl's own TensorBoard logs and checkpoints go to
``--out/skrl``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from pettingzoo.utils import BaseParallelWrapper
from skrl.envs.wrappers.torch import wrap_env
from skrl.memories.torch import RandomMemory
from skrl.models.torch import DeterministicMixin, GaussianMixin, Model
from skrl.multi_agents.torch.mappo import MAPPO, MAPPO_CFG
from skrl.trainers.torch import SequentialTrainer
from skrl.utils import set_seed
from skrl.utils.spaces.torch import unflatten_tensorized_space

import fireevac
from fireevac.core.outcome import OUTCOME_NAMES

INTERCEPTED = OUTCOME_NAMES.index("intercepted")


class Policy(GaussianMixin, Model):
    """A Gaussian over the rescuer's action box, from the observation vector."""

    def __init__(self, observation_space, state_space, action_space, device=None):
        Model.__init__(self, observation_space=observation_space, state_space=state_space,
                       action_space=action_space, device=device)  # fmt: skip
        GaussianMixin.__init__(self, clip_actions=True)
        width = observation_space["vector"].shape[0]
        self.net = torch.nn.Sequential(
            torch.nn.Linear(width, 64), torch.nn.Tanh(), torch.nn.Linear(64, 64), torch.nn.Tanh(),
            torch.nn.Linear(64, self.num_actions),
        )  # fmt: skip
        self.log_std = torch.nn.Parameter(torch.zeros(self.num_actions))
        low, high = action_space.low, action_space.high
        self.register_buffer("action_mid", torch.as_tensor((low + high) / 2, dtype=torch.float32))
        self.register_buffer("action_half", torch.as_tensor((high - low) / 2, dtype=torch.float32))

    def compute(self, inputs, role=""):
        vector = unflatten_tensorized_space(self.observation_space, inputs["observations"])["vector"]
        mean = self.action_mid + self.action_half * torch.tanh(self.net(vector))  # physical units, within the box
        return mean, {"log_std": self.log_std + torch.log(self.action_half)}


class Value(DeterministicMixin, Model):
    """The centralized critic: the team's value from the global state."""

    def __init__(self, observation_space, state_space, action_space, device=None):
        Model.__init__(self, observation_space=observation_space, state_space=state_space,
                       action_space=action_space, device=device)  # fmt: skip
        DeterministicMixin.__init__(self)
        self.net = torch.nn.Sequential(
            torch.nn.Linear(self.num_states, 64), torch.nn.Tanh(), torch.nn.Linear(64, 64), torch.nn.Tanh(),
            torch.nn.Linear(64, 1),
        )  # fmt: skip

    def compute(self, inputs, role=""):
        return self.net(inputs["states"]), {}


class EpisodeLog(BaseParallelWrapper):
    """Records each finished episode's team return and outcome (the environment is unchanged)."""

    def __init__(self, env):
        super().__init__(env)
        self.returns: list[float] = []
        self.outcomes: list[int] = []
        self._return = 0.0

    def reset(self, seed=None, options=None):
        self._return = 0.0
        return self.env.reset(seed=seed, options=options)

    def step(self, actions):
        obs, rewards, terms, truncs, infos = self.env.step(actions)
        first = next(iter(rewards))
        self._return += float(rewards[first])  # the team reward: every rescuer gets the same
        if terms[first] or truncs[first]:
            self.returns.append(self._return)
            self.outcomes.append(int(infos[first]["outcome"]))
        return obs, rewards, terms, truncs, infos


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--total-steps", type=int, default=100_000, help="environment steps to train for")
    p.add_argument("--out", type=Path, required=True, help="folder for summary.json and skrl's logs")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--rollouts", type=int, default=512, help="steps collected between two updates")
    a = p.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    set_seed(a.seed)  # skrl's own seed, which its PettingZoo wrapper also passes to the first reset

    log = EpisodeLog(fireevac.parallel_env())
    env = wrap_env(log, wrapper="pettingzoo")
    device = env.device
    models, memories = {}, {}
    for agent in env.possible_agents:
        spaces = (env.observation_space(agent), env.state_space(agent), env.action_space(agent))
        models[agent] = {"policy": Policy(*spaces, device), "value": Value(*spaces, device)}
        memories[agent] = RandomMemory(memory_size=a.rollouts, num_envs=env.num_envs, device=device)

    cfg = MAPPO_CFG(rollouts=a.rollouts, learning_epochs=4, mini_batches=4, learning_rate=3e-4,
                    entropy_loss_scale=0.0, value_loss_scale=0.5)  # fmt: skip
    # skrl 2.1 reads an empty dict setting as a per-agent one with no agents: name the agents
    for key in ("learning_rate_scheduler", "observation_preprocessor", "state_preprocessor", "value_preprocessor"):
        setattr(cfg, f"{key}_kwargs", {agent: {} for agent in env.possible_agents})
    cfg.experiment.directory = str(a.out / "skrl")
    cfg.experiment.checkpoint_interval = 0
    agent = MAPPO(possible_agents=env.possible_agents, models=models, memories=memories,
                  observation_spaces=env.observation_spaces, state_spaces=env.state_spaces,
                  action_spaces=env.action_spaces, device=device, cfg=cfg)  # fmt: skip
    trainer = SequentialTrainer(env=env, agents=agent, cfg={"timesteps": a.total_steps, "headless": True,
                                                            "disable_progressbar": True})  # fmt: skip
    trainer.train()

    returns = np.array(log.returns)
    summary = {
        "library": "skrl",
        "steps": a.total_steps,
        "episodes": len(returns),
        "mean_return_last_20": float(returns[-20:].mean()) if len(returns) else None,
        "intercepted_share": float(np.mean(np.array(log.outcomes) == INTERCEPTED)) if log.outcomes else None,
    }
    (a.out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main()
