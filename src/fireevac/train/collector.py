"""A lean rollout collector for the recurrent policy over :class:`FireEvacTorchEnv`.

TorchRL's ``SyncDataCollector`` works with this environment (given a
``TensorDictPrimer`` for the LSTM state), but its per-step bookkeeping costs
more than a step of 16 simulated cities; this loop does only what recurrent
PPO needs (``benchmarks/bench_train.py`` measures both).  It drives the
environment through its public API (``step_and_maybe_reset``, i.e. the same
partial ``"_reset"`` protocol as TorchRL's collectors), keeps the LSTM state
of every environment across batches, and stores at each step the state the
policy *read* (already zeroed where ``is_init``), so that the PPO update can
restart a sequence from any stored step.

One batch is a TensorDict of shape ``[B, T + 1]``: T transitions followed by
the observation after the last one (its ``"valid"`` flag is False), which
the value recomputation of each epoch needs for bootstrapping.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import InteractionType, set_interaction_type

from fireevac.train.model import OBS_GRID, OBS_VECTOR, STATE_C, STATE_H, ActorCritic
from fireevac.train.torchrl_env import FireEvacTorchEnv

STORED_ROOT = (OBS_VECTOR, OBS_GRID, "is_init", STATE_H, STATE_C, "action", "action_log_prob", "state_value")
"""Root keys kept per step."""
STORED_NEXT = ("reward", "done", "terminated", "truncated")
"""``"next"`` keys kept per step."""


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


class RolloutCollector:
    """Collects ``frames_per_batch`` transitions as ``[B, T + 1]`` batches."""

    def __init__(self, env: FireEvacTorchEnv, model: ActorCritic, frames_per_batch: int):
        B = env.batch_size[0]
        if frames_per_batch % B:
            raise ValueError(f"frames_per_batch ({frames_per_batch}) must be a multiple of num_envs ({B})")
        self.env, self.model = env, model
        self.num_envs, self.steps = B, frames_per_batch // B
        self.frames_per_batch = frames_per_batch
        self._root = env.reset()
        self._h, self._c = model.initial_state(B)

    @torch.no_grad()
    def collect(self) -> tuple[TensorDictBase, EpisodeStats]:
        """Run T steps of every env with the current (sampling) policy."""
        stats = EpisodeStats()
        steps: list[TensorDictBase] = []
        actor, critic = self.model.actor, self.model.critic
        with set_interaction_type(InteractionType.RANDOM):
            for _ in range(self.steps):
                td = self._policy_step(actor, critic)
                td, root = self.env.step_and_maybe_reset(td)
                nxt = td.get("next")
                done = nxt.get("done").squeeze(-1)
                if bool(done.any()):
                    self._record(nxt, done, stats)
                step = td.select(*STORED_ROOT)
                step.set("next", nxt.select(*STORED_NEXT))
                steps.append(step)
                self._root = root.select(OBS_VECTOR, OBS_GRID, "is_init")
            last = self._root.clone(False)
            last.set(STATE_H, self._read_state(last, self._h))
            last.set(STATE_C, self._read_state(last, self._c))
            self.model.trunk(last)
            critic(last)
            last = last.select(OBS_VECTOR, OBS_GRID, "is_init", STATE_H, STATE_C, "state_value")
        batch = torch.stack(steps, 1)
        batch.set("valid", torch.ones(*batch.shape, 1, dtype=torch.bool))
        tail = batch[:, -1:].clone()
        tail.update(last.unsqueeze(1))
        tail.set("valid", torch.zeros(self.num_envs, 1, 1, dtype=torch.bool))
        return torch.cat([batch, tail], 1), stats

    def _read_state(self, td: TensorDictBase, state: torch.Tensor) -> torch.Tensor:
        keep = (~td.get("is_init").squeeze(-1)).to(state.dtype).view(-1, 1, 1)
        return state * keep

    def _policy_step(self, actor, critic) -> TensorDictBase:
        td = self._root.clone(False)
        td.set(STATE_H, self._read_state(td, self._h))
        td.set(STATE_C, self._read_state(td, self._c))
        actor(td)
        critic(td)
        self._h, self._c = td.get(("next", STATE_H)), td.get(("next", STATE_C))
        td.exclude(("next", STATE_H), ("next", STATE_C), inplace=True)
        return td

    @staticmethod
    def _record(nxt: TensorDictBase, done: torch.Tensor, stats: EpisodeStats) -> None:
        idx = done.nonzero().squeeze(-1)
        info = nxt.get("info")[idx]
        intercepted = info.get("intercepted").any(-1)
        cap = info.get("capture_step")
        for j in range(len(idx)):
            stats.returns.append(float(info.get("episode_return")[j, 0]))
            stats.lengths.append(int(info.get("episode_length")[j, 0]))
            stats.intercepted.append(bool(intercepted[j]))
            if bool(intercepted[j]):
                stats.capture_steps.append(int(cap[j][cap[j] >= 0].min()))

    def state_dict(self) -> dict[str, torch.Tensor]:
        """LSTM states of the envs (for inspection; a resumed run starts new episodes)."""
        return {"h": self._h.clone(), "c": self._c.clone()}


def make_batch_view(batch: TensorDictBase) -> TensorDict:
    """Drop the bootstrap column: the ``[B, T]`` transitions of a ``[B, T + 1]`` batch."""
    return batch[:, :-1]
