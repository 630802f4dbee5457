"""TorchRL view of the batched core: one ``EnvBase`` with ``batch_size=[B]`` over one ``Sim(B)``.

The environment is a thin view (style guide, "Gymnax"): every rule stays in
``fireevac.core``; this module only moves arrays between the ``Sim`` buffers
and TensorDicts.  There is no per-environment Python loop: a step is one call
of ``Sim.step`` on the whole batch, a partial reset one call of ``Sim.reset``
on the envs flagged in ``"_reset"``.

Keys (spec section 5, the POMDP seen by the rescuer team):

- ``("observation", "vector")`` float32 ``[B, 4M+5N+1]``;
- ``("observation", "grid")`` uint8 ``[B, 4+M+1, H, W]``: the core's 0/1
  masks as they are (a quarter of the memory of floats in a collected batch;
  the network converts them);
- ``"is_init"`` bool ``[B, 1]``: True on the first observation of an episode
  (the pre-step done flag that resets a recurrent policy);
- ``"action"`` float32 ``[B, D]`` in physical units, bounded by
  ``sim.action_low`` / ``sim.action_high``;
- ``("next", "reward")`` float32 ``[B, 1]``; ``done``, ``terminated``,
  ``truncated`` bool ``[B, 1]``;
- ``("info", ...)``: hidden truth for logging finished episodes, never an
  input of the policy: ``intercepted`` bool ``[B, N]``, ``capture_step``
  int64 ``[B, N]`` (-1 until interception), ``outcome`` int64 ``[B, 1]``
  (codes of ``fireevac.core.outcome.OUTCOME_NAMES``), ``episode_return`` float32
  ``[B, 1]`` and ``episode_length`` int64 ``[B, 1]`` so far.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from fireevac.config import SimConfig
from fireevac.core.outcome import OUTCOME_NAMES
from fireevac.core.sim import Sim
from fireevac.world.maps import CityMap
from fireevac.world.scenario import Scenario


class FireEvacTorchEnv(EnvBase):
    """B fire-evacuation environments stepped together, as a TorchRL ``EnvBase``.

    Parameters: ``num_envs``, ``map``, ``scenario``, ``config`` as for
    :class:`fireevac.core.sim.Sim` (or a ready ``sim``), and ``seed`` for the
    generator that draws one episode seed per reset.
    """

    def __init__(
        self,
        num_envs: int = 16,
        map: str | Path | CityMap = "default",
        scenario: str | Path | Scenario = "default",
        config: SimConfig | None = None,
        *,
        sim: Sim | None = None,
        seed: int | None = None,
        device: str | torch.device = "cpu",
    ):
        sim = sim if sim is not None else Sim(num_envs, map, scenario, config)
        B = sim.num_envs
        super().__init__(device=device, batch_size=torch.Size([B]))
        self.sim = sim
        self._rng = np.random.default_rng(seed)
        self._ep_return = np.zeros(B, dtype=np.float64)
        C, H, W = sim.grid_channels, sim.H, sim.W
        V, D, N = sim.vector_size, sim.action_size, sim.N
        self.observation_spec = Composite(
            observation=Composite(
                vector=Unbounded(shape=(B, V), dtype=torch.float32, device=device),
                grid=Bounded(0, 1, shape=(B, C, H, W), dtype=torch.uint8, device=device),
                shape=(B,),
            ),
            is_init=Categorical(2, shape=(B, 1), dtype=torch.bool, device=device),
            info=Composite(
                intercepted=Categorical(2, shape=(B, N), dtype=torch.bool, device=device),
                capture_step=Unbounded(shape=(B, N), dtype=torch.int64, device=device),
                outcome=Categorical(len(OUTCOME_NAMES), shape=(B, 1), dtype=torch.int64, device=device),
                episode_return=Unbounded(shape=(B, 1), dtype=torch.float32, device=device),
                episode_length=Unbounded(shape=(B, 1), dtype=torch.int64, device=device),
                shape=(B,),
            ),
            shape=(B,),
        )
        low = torch.as_tensor(sim.action_low, device=device).expand(B, D)
        high = torch.as_tensor(sim.action_high, device=device).expand(B, D)
        self.action_spec = Bounded(low, high, shape=(B, D), dtype=torch.float32, device=device)
        self.reward_spec = Unbounded(shape=(B, 1), dtype=torch.float32, device=device)
        self.done_spec = Composite(
            done=Categorical(2, shape=(B, 1), dtype=torch.bool, device=device),
            terminated=Categorical(2, shape=(B, 1), dtype=torch.bool, device=device),
            truncated=Categorical(2, shape=(B, 1), dtype=torch.bool, device=device),
            shape=(B,),
        )

    # ------------------------------------------------------------------
    def observation_tensors(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The current observation ``(vector [B, V] float32, grid [B, C, H, W] uint8)``, copied."""
        return torch.from_numpy(self.sim.obs_vector.copy()), torch.from_numpy(self.sim.obs_grid.copy())

    def info_tensors(self) -> dict[str, torch.Tensor]:
        """The hidden truth of ``("info", ...)`` (see the module docstring), copied."""
        s, B = self.sim.state, self.sim.num_envs
        return {
            "intercepted": torch.from_numpy(s.intercepted.copy()),
            "capture_step": torch.from_numpy(s.capture_step.copy()),
            "outcome": torch.from_numpy(s.outcome.astype(np.int64).reshape(B, 1)),
            "episode_return": torch.from_numpy(self._ep_return.astype(np.float32).reshape(B, 1)),
            "episode_length": torch.from_numpy(s.t.copy().reshape(B, 1)),
        }

    def _observation(self, is_init: np.ndarray) -> TensorDict:
        B = self.sim.num_envs
        vector, grid = self.observation_tensors()
        obs = {
            "observation": TensorDict({"vector": vector, "grid": grid}, batch_size=[B]),
            "is_init": torch.from_numpy(is_init.reshape(B, 1)),
            "info": TensorDict(self.info_tensors(), batch_size=[B]),
        }
        return TensorDict(obs, batch_size=[B], device=self.device)

    def _done_flags(self) -> dict[str, torch.Tensor]:
        """The core's own end flags: truncated where the step limit cut a still-running episode
        (whatever its outcome code: an intercepted evacuee may still be guided then, or another
        evacuee still running), terminated for every other end.  An env stepped again after its end
        (frozen, reward 0) reports terminated: nothing follows it."""
        s, B = self.sim.state, self.sim.num_envs
        done = s.done.copy()
        trunc = done & s.truncated
        return {
            "done": torch.from_numpy(done.reshape(B, 1)),
            "terminated": torch.from_numpy((done & ~trunc).reshape(B, 1)),
            "truncated": torch.from_numpy(trunc.reshape(B, 1)),
        }

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        reward = self.step_tensors(tensordict.get("action"))
        out = self._observation(np.zeros(self.sim.num_envs, dtype=np.bool_))
        out.set("reward", reward.reshape(-1, 1))
        out.update(self._done_flags())
        return out

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        B = self.sim.num_envs
        mask = None if tensordict is None else tensordict.get("_reset", None)
        is_init = self.reset_where(None if mask is None else mask.reshape(B, -1).any(-1).cpu().numpy())
        out = self._observation(is_init)
        out.update(self._done_flags())
        return out

    # -- the lean path of the trainer's collector: the same transitions, without TensorDicts ----------
    def step_tensors(self, action: torch.Tensor) -> torch.Tensor:
        """Step every env with ``action [B, D]`` (physical units); returns the reward ``[B]`` (float32).
        The observation, flags and info are then read with ``observation_tensors``, ``done_tensors`` and
        ``info_tensors``; ``_step`` is this plus those."""
        a = action.detach().to("cpu", torch.float64).numpy()
        res = self.sim.step(a, auto_reset=False)
        self._ep_return += res.reward
        return torch.from_numpy(res.reward.astype(np.float32))

    def done_tensors(self) -> dict[str, torch.Tensor]:
        """``done``, ``terminated``, ``truncated`` as ``[B]`` bool tensors (see ``_done_flags``)."""
        return {k: v.reshape(-1) for k, v in self._done_flags().items()}

    def reset_where(self, mask: np.ndarray | None = None) -> np.ndarray:
        """Reset the envs where ``mask [B]`` is True (all with None), each with a fresh seed drawn from the
        env's generator; returns ``is_init [B]`` (True where reset)."""
        B = self.sim.num_envs
        idx = np.arange(B) if mask is None else np.flatnonzero(mask)
        if len(idx):
            seeds = self._rng.integers(0, 2**63 - 1, size=len(idx), dtype=np.int64).astype(np.uint64)
            self.sim.reset(seeds, idx)
            self._ep_return[idx] = 0.0
        is_init = np.zeros(B, dtype=np.bool_)
        is_init[idx] = True
        return is_init

    def _set_seed(self, seed: int | None) -> None:
        """Seed the generator of episode seeds (each reset draws one per env)."""
        self._rng = np.random.default_rng(seed)
