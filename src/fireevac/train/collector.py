"""Batches of recurrent-policy experience from TorchRL's ``Collector``.

The environment is wrapped with a ``TensorDictPrimer`` for the LSTM state
(``recurrent_state_h/c``) and the previous action (``prev_action``), zeroed on
reset, so the collector carries each environment's state from step to step
(the trunk and ``ActionMemory`` write it to ``("next", ...)``) and stores at
every step the state the policy read.
``is_init`` comes from the environment itself.  Finished environments are
reset through TorchRL's partial ``"_reset"`` protocol.

One batch is returned as a TensorDict of shape ``[B, T + 1]``: the T
transitions, then a tail column holding the observation and LSTM state after
the last transition (``"valid"`` is False there), whose value bootstraps the
advantages and which the per-epoch value recomputation continues into.
(``benchmarks/bench_train.py`` measured this collector at the speed of a
hand-written loop over the same environment, so no lean loop is used.)
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import Unbounded
from torchrl.envs import TensorDictPrimer, TransformedEnv

from fireevac.train.model import OBS_GRID, OBS_VECTOR, PREV_ACTION, STATE_C, STATE_H, ActionMemory, ActorCritic
from fireevac.train.torchrl_env import FireEvacTorchEnv

STORED_ROOT = (
    OBS_VECTOR, OBS_GRID, "is_init", STATE_H, STATE_C, PREV_ACTION, "action", "action_log_prob", "state_value",
)  # fmt: skip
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

    @classmethod
    def from_batch(cls, batch: TensorDictBase) -> EpisodeStats:
        """The episodes that ended in a collected ``[B, T]`` batch."""
        done = batch.get(("next", "done")).squeeze(-1)
        info = batch.get(("next", "info"))[done]
        won = info.get("intercepted").any(-1)
        cap = info.get("capture_step").masked_fill(~info.get("intercepted"), 1 << 30).min(-1).values
        return cls(
            returns=info.get("episode_return").squeeze(-1).tolist(),
            lengths=info.get("episode_length").squeeze(-1).tolist(),
            intercepted=won.tolist(),
            capture_steps=cap[won].tolist(),
        )


def recurrent_primer(env: FireEvacTorchEnv, model: ActorCritic) -> TensorDictPrimer:
    """Primer that adds the zero-initialised LSTM state and previous action to the env's observations."""
    B = env.batch_size[0]
    shape = (B, model.trunk.core.num_layers, model.trunk.core.hidden_size)
    specs = {STATE_H: Unbounded(shape=shape), STATE_C: Unbounded(shape=shape)}
    specs[PREV_ACTION] = Unbounded(shape=(B, model.action_size))
    return TensorDictPrimer(specs, expand_specs=False)


class RolloutCollector:
    """``frames_per_batch`` transitions per call, as ``[B, T + 1]`` batches (see module docstring)."""

    def __init__(self, env: FireEvacTorchEnv, model: ActorCritic, frames_per_batch: int):
        B = env.batch_size[0]
        if frames_per_batch % B:
            raise ValueError(f"frames_per_batch ({frames_per_batch}) must be a multiple of num_envs ({B})")
        self.env, self.model = env, model
        self.num_envs, self.steps = B, frames_per_batch // B
        self.frames_per_batch = frames_per_batch
        policy = TensorDictSequential(model.actor, ActionMemory(), model.critic)
        self._collector = Collector(
            TransformedEnv(env, recurrent_primer(env, model)),
            policy,
            frames_per_batch=frames_per_batch,
            total_frames=-1,
            split_trajs=False,
        )
        self._iter = iter(self._collector)

    @torch.no_grad()
    def collect(self) -> tuple[TensorDictBase, EpisodeStats]:
        """Run T steps of every env with the current (sampling) policy."""
        data = next(self._iter)
        if data.batch_size != (self.num_envs, self.steps):
            raise RuntimeError(f"collector returned a batch of shape {tuple(data.batch_size)}")
        stats = EpisodeStats.from_batch(data)
        batch = data.select(*STORED_ROOT)
        batch.set("next", data.get("next").select(*STORED_NEXT))
        batch.set("valid", torch.ones(*batch.shape, 1, dtype=torch.bool))
        last = data[:, -1].get("next").select(OBS_VECTOR, OBS_GRID, "is_init", STATE_H, STATE_C, PREV_ACTION).clone()
        self.model.trunk(last)
        self.model.critic(last)
        tail = batch[:, -1:].clone()
        tail.update(last.select(*STORED_ROOT, strict=False).unsqueeze(1))
        tail.set("valid", torch.zeros(self.num_envs, 1, 1, dtype=torch.bool))
        return torch.cat([batch, tail], 1), stats

    def shutdown(self) -> None:
        """Release the collector."""
        self._collector.shutdown()
