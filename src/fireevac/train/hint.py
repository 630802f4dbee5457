"""The scripted team's proposal as an input of the network: a belief computed from observations only.

With ``model.scripted_hint`` a :class:`~fireevac.policies.scripted.ScriptedTeam` runs beside the network
on the same observations and ``first`` flags, and each step its joint action, rescaled to [-1, 1] by the
action bounds (as the previous action is), is an input of every rescuer's token and the origin of the
actor's pre-tanh location, which the head only corrects (a residual policy; ``SquashedNormal.params``).
The scripted team reads only the observations, the ``first`` flags, the static map, the configuration
and the action bounds (its docstring): its particle filter is the kind of belief a deployed team
computes, never the hidden state.  Its randomness is hashed from the policy seed, each episode's first
observation and the step, so its proposal depends on the observations alone, whatever the batch.

:class:`ScriptedHint` is the one source of the hint, as :class:`fireevac.train.memory.ObservationMemory`
is of the memory's features: the collector, ``TrainedTeam`` and the imitation collection update one per
batch of environments with every observation, and store what it returns (the ``"scripted_hint"`` key of
a collected batch), which the PPO update and the imitation fit re-read.
"""

from __future__ import annotations

import numpy as np
import torch

from fireevac.core.sim import Sim
from fireevac.policies.scripted import ScriptedConfig, ScriptedTeam


class ScriptedHint:
    """The scripted team's proposal for the ``sim.num_envs`` environments of ``sim`` (see the module
    docstring); ``sim`` gives what the scripted team reads: the map, the configuration, the layout and the
    action bounds, never its state."""

    def __init__(self, sim: Sim, config: ScriptedConfig | None = None):
        self.team = ScriptedTeam(sim, config)
        self.num_envs = sim.num_envs

    def reset(self, batch: int | None = None) -> None:
        """Forget every environment's history (the next update treats every observation as a start only
        where its ``is_init`` says so; ``batch`` must be the scripted team's, the simulation's)."""
        if batch is not None and batch != self.num_envs:
            raise ValueError(f"the scripted hint was built for {self.num_envs} environments, got {batch}")
        self.team.reset()

    def update(
        self,
        vector: torch.Tensor | np.ndarray,
        grid: torch.Tensor | np.ndarray,
        is_init: torch.Tensor | np.ndarray,
        age: np.ndarray | None = None,
    ) -> torch.Tensor:
        """Take this step's observation (``is_init [B]``: the first of an episode; ``age``: the
        observation's ages of teammate data under imperfect links, as ``fireevac.rollout.observation``
        gives them) and return the proposal, physical units, float32 ``[B, D]`` (the network rescales it).
        Call it once per step: the scripted team's belief moves on with every call."""
        obs = {"vector": np.asarray(vector, dtype=np.float32), "grid": np.asarray(grid)}
        if age is not None:
            obs["age"] = np.asarray(age)
        action = self.team.act(obs, np.asarray(is_init, dtype=np.bool_).reshape(-1))
        return torch.from_numpy(np.array(action, dtype=np.float32))  # a copy: the team may reuse its buffer


__all__ = ["ScriptedHint"]
