"""Batches of recurrent-policy experience from the TorchRL environment, collected on a lean path.

The collector steps ``FireEvacTorchEnv`` through its tensor methods
(``step_tensors``, ``done_tensors``, ``observation_tensors``, ``reset_where``:
the same transitions as its ``_step``/``_reset``, which are built on them) and
the policy through ``ActorCritic.act`` (one ``lstm_cell`` step, no TensorDict
per step), the step :class:`~fireevac.train.policy.TrainedTeam` deploys.  Why
not TorchRL's ``Collector`` over the same environment: docs/training.md,
"Throughput".

Each environment carries its LSTM state and previous action from step to
step; ``is_init`` (True on the first observation of an episode) makes the
policy restart from zeros, and finished environments are reset at once with
a fresh seed.  Stored at every step: the observation, ``is_init``, the state
and previous action the policy read (and the observation memory's features and
the scripted team's proposal when the network reads them, and the privileged critic's summary of the true
state when its critic does), the action, its log-probability and the
critic's value, the reward and the end flags.

One batch is returned as a TensorDict of shape ``[B, T + 1]``: the T
transitions, then a tail column holding the observation and LSTM state after
the last transition (``"valid"`` is False there), whose value bootstraps the
advantages and which the per-epoch value recomputation continues into.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from importlib.metadata import entry_points

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase

from fireevac.envs.torchrl_env import FireEvacTorchEnv
from fireevac.rollout import observed_age
from fireevac.train.critic_state import critic_state
from fireevac.train.model import (
    CRITIC_STATE,
    HINT,
    MEMORY_GRID,
    MEMORY_VECTOR,
    OBS_AGE,
    OBS_GRID,
    OBS_VECTOR,
    PREV_ACTION,
    STATE_C,
    STATE_H,
    ActorCritic,
)


@dataclass
class EpisodeStats:
    """Results of the episodes that finished during one batch (hidden truth, for logging)."""

    returns: list[float] = field(default_factory=list)
    lengths: list[int] = field(default_factory=list)
    intercepted: list[bool] = field(default_factory=list)
    capture_steps: list[int] = field(default_factory=list)

    @property
    def count(self) -> int:
        """Number of finished episodes."""
        return len(self.returns)

    def summary(self) -> dict[str, float]:
        """Mean return, win rate, capture time (over intercepted episodes) and episode length."""
        if not self.returns:
            return {}
        out = {
            "episodic_return": float(np.mean(self.returns)),
            "win_rate": float(np.mean(self.intercepted)),
            "episodic_length": float(np.mean(self.lengths)),
        }
        if self.capture_steps:
            out["capture_time"] = float(np.mean(self.capture_steps))
        return out

    def add(self, info: dict[str, torch.Tensor], idx: np.ndarray) -> None:
        """Record the episodes of the envs ``idx`` that just ended (``info``: ``info_tensors()``)."""
        won = info["intercepted"][idx].any(-1)
        cap = info["capture_step"][idx].masked_fill(~info["intercepted"][idx], 1 << 30).min(-1).values
        self.returns += info["episode_return"][idx].reshape(-1).tolist()
        self.lengths += info["episode_length"][idx].reshape(-1).tolist()
        self.intercepted += won.tolist()
        self.capture_steps += cap[won].tolist()


class RolloutCollector:
    """``frames_per_batch`` transitions per call, as ``[B, T + 1]`` batches (see module docstring)."""

    def __init__(self, env: FireEvacTorchEnv, model: ActorCritic, frames_per_batch: int):
        B = env.batch_size[0]
        if frames_per_batch % B:
            raise ValueError(f"frames_per_batch ({frames_per_batch}) must be a multiple of num_envs ({B})")
        self.env, self.model = env, model
        self.num_envs, self.steps = B, frames_per_batch // B
        self.frames_per_batch = frames_per_batch
        self._is_init = torch.from_numpy(env.reset_where(None))
        self._vector, self._grid = env.observation_tensors()
        self._h, self._c = model.initial_state(B)
        self._prev = torch.zeros(B, model.action_size)
        self._memory = model.make_memory()
        self._mem = self._memory.update(self._vector, self._grid, self._is_init) if self._memory is not None else None
        self._age = env.age_tensor() if model.uses_age else None
        self._hinter = model.make_hint(env.sim)  # the scripted team's proposal, with model.scripted_hint
        self._hint = self._propose() if self._hinter is not None else None
        self._truth = self._summarise() if model.reads_critic_state else None

    def _summarise(self) -> torch.Tensor:
        """The privileged critic's summary of the true state now (``fireevac.train.critic_state``)."""
        return torch.from_numpy(critic_state(self.env.sim, self.model.cfg.offset_scale))

    def _propose(self) -> torch.Tensor:
        """The scripted proposal for the current observation (once per observation: its belief moves on)."""
        return self._hinter.update(self._vector, self._grid, self._is_init, observed_age(self.env.sim))

    @torch.no_grad()
    def collect(self) -> tuple[TensorDictBase, EpisodeStats]:
        """Run T steps of every env with the current (sampling) policy."""
        env, model, B, T = self.env, self.model, self.num_envs, self.steps
        vector = torch.empty(B, T + 1, *self._vector.shape[1:])
        grid = torch.empty(B, T + 1, *self._grid.shape[1:], dtype=self._grid.dtype)
        is_init = torch.zeros(B, T + 1, 1, dtype=torch.bool)
        h = torch.empty(B, T + 1, *self._h.shape[1:])
        c = torch.empty(B, T + 1, *self._c.shape[1:])
        prev = torch.empty(B, T + 1, model.action_size)
        action = torch.zeros(B, T + 1, model.action_size)
        log_prob = torch.zeros(B, T + 1)
        value = torch.empty(B, T + 1, 1)
        flags = {k: torch.zeros(B, T + 1, 1, dtype=torch.bool) for k in ("done", "terminated", "truncated")}
        reward = torch.zeros(B, T + 1, 1)
        mem = self._mem
        age = torch.empty(B, T + 1, *self._age.shape[1:]) if self._age is not None else None
        if mem is not None:
            mem_vector = torch.empty(B, T + 1, *mem[0].shape[1:])
            mem_grid = torch.empty(B, T + 1, *mem[1].shape[1:])
        hint = self._hint
        if hint is not None:
            hints = torch.empty(B, T + 1, model.action_size)
        truth = self._truth
        if truth is not None:
            truths = torch.empty(B, T + 1, truth.shape[-1])
        stats = EpisodeStats()
        for t in range(T + 1):
            vector[:, t], grid[:, t], is_init[:, t, 0] = self._vector, self._grid, self._is_init
            h[:, t], c[:, t], prev[:, t] = self._h, self._c, self._prev
            if mem is not None:
                mem_vector[:, t], mem_grid[:, t] = mem
            if hint is not None:
                hints[:, t] = hint
            if age is not None:
                age[:, t] = self._age
            if truth is not None:
                truths[:, t] = truth
            a, lp, v, h1, c1 = model.act(
                self._vector,
                self._grid,
                self._is_init,
                self._h,
                self._c,
                self._prev,
                memory=mem,
                hint=hint,
                age=self._age,
                critic_state=truth,
            )
            value[:, t] = v
            if t == T:
                break  # the tail column: only the value of the state after the last transition
            action[:, t], log_prob[:, t] = a, lp
            reward[:, t, 0] = env.step_tensors(a)
            done = env.done_tensors()
            for k, f in flags.items():
                f[:, t, 0] = done[k]
            ended = done["done"].numpy()
            if ended.any():
                idx = np.flatnonzero(ended)
                stats.add(env.info_tensors(), idx)
                self._is_init = torch.from_numpy(env.reset_where(ended))
            else:
                self._is_init = torch.zeros(B, dtype=torch.bool)
            self._vector, self._grid = env.observation_tensors()
            if age is not None:
                self._age = env.age_tensor()
            self._h, self._c, self._prev = h1, c1, a
            if self._memory is not None:
                mem = self._mem = self._memory.update(self._vector, self._grid, self._is_init)
            if hint is not None:
                hint = self._hint = self._propose()
            if truth is not None:
                truth = self._truth = self._summarise()
        valid = torch.ones(B, T + 1, 1, dtype=torch.bool)
        valid[:, T] = False
        batch = TensorDict(
            {
                OBS_VECTOR: vector, OBS_GRID: grid, "is_init": is_init, STATE_H: h, STATE_C: c, PREV_ACTION: prev,
                "action": action, "action_log_prob": log_prob, "state_value": value, "valid": valid,
                "next": TensorDict({"reward": reward, **flags}, batch_size=[B, T + 1]),
            },
            batch_size=[B, T + 1],
        )  # fmt: skip
        if mem is not None:
            batch.set(MEMORY_VECTOR, mem_vector)
            batch.set(MEMORY_GRID, mem_grid)
        if hint is not None:
            batch.set(HINT, hints)
        if age is not None:
            batch.set(OBS_AGE, age)
        if truth is not None:
            batch.set(CRITIC_STATE, truths)
        return batch, stats

    def shutdown(self) -> None:
        """Nothing to release (kept for the trainer's life cycle)."""


COLLECTOR_GROUP = "fireevac.collectors"
"""Entry-point group of collector plug-ins for ``TrainConfig.collector`` values other than ``"local"``
(fireevac's own pyproject.toml declares ``ray``: :class:`fireevac.distributed.ray_collect.RayRolloutCollector`).
A plug-in is called as ``plugin(train_config, sim_config, model, seed=...)`` and returns an object with the
:class:`RolloutCollector` interface."""


def collector_plugin(name: str):
    """The collector plug-in ``name``, loaded from its entry point (:data:`COLLECTOR_GROUP`)."""
    for point in entry_points(group=COLLECTOR_GROUP, name=name):
        return point.load()
    raise ValueError(
        f"no collector {name!r} is installed (entry points of {COLLECTOR_GROUP!r}; reinstall fireevac with "
        "pip install -e . to declare its own)"
    )
