"""TorchRL views of the batched core: ``EnvBase`` environments with ``batch_size=[B]`` over one ``Sim(B)``.

:class:`TorchEnv` (``fireevac.TorchEnv``) acts for the team with the joint action;
:class:`TorchMultiAgentEnv` (``fireevac.TorchMultiAgentEnv``) has one group per rescuer
kind, as TorchRL's multi-agent environments do (keys at the end of this docstring).

The environment is a thin view (style guide, "Gymnax"): every rule stays in
``fireevac.core``; this module only moves arrays between the ``Sim`` buffers
and TensorDicts.  There is no per-environment Python loop: a step is one call
of ``Sim.step`` on the whole batch, a partial reset one call of ``Sim.reset``
on the envs flagged in ``"_reset"``.

Keys (spec section 5, the POMDP seen by the rescuer team):

- ``("observation", "vector")`` float32 ``[B, 4M+5N+1]`` (with imperfect sensing or links,
  spec section 9, the view of the node that runs the centralized policy, ``comms.controller``);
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

Keys of :class:`TorchMultiAgentEnv`: one group per rescuer kind of the team, ``"hlr"`` and
``"llr"`` (a kind the team lacks has no group), each holding that kind's ``n`` rescuers in
team order:

- ``(group, "observation", "vector")`` float32 ``[B, n, V]`` and ``(group, "observation",
  "grid")`` uint8 ``[B, n, C, H, W]``: the team's shared observation, repeated per agent (with
  imperfect sensing or links, spec section 9, each agent's own view; the TorchRL views carry
  no age entry: the ages are in ``Sim.channel.view_age``);
- ``(group, "action")`` float32 ``[B, n, 2]`` (HLR ``r, theta``) or ``[B, n, 3]`` (LLR
  ``r, theta, psi``), physical units;
- ``("next", group, "reward")`` float32 ``[B, n, 1]``: the team reward, the same for each agent;
- ``(group, "done" / "terminated" / "truncated")`` bool ``[B, n, 1]``, and the same flags
  ``[B, 1]`` at the root (every agent's episode ends with the team's);
- ``"state"`` float32 ``[B, S]``: the global state for a centralized critic
  (``Sim.global_state``); ``"is_init"`` and ``("info", ...)`` as above.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from fireevac.config import SimConfig
from fireevac.core.layout import ACTION_COMPONENTS
from fireevac.core.outcome import OUTCOME_NAMES
from fireevac.core.sim import Sim
from fireevac.world.maps import CityMap
from fireevac.world.scenario import Scenario


def _make_sim(num_envs: int, map: Any, scenario: Any, config: SimConfig | None, settings: dict[str, Any]) -> Sim:
    """The core of a TorchRL view: ``config`` (or the defaults) with the keyword ``settings`` over it
    (``SimConfig.from_kwargs``: ``llr__speed=3``; an unknown key raises ``ConfigError``, a ``TypeError``)."""
    if settings:
        config = SimConfig.from_kwargs(base=config, **settings)
    return Sim(num_envs, map, scenario, config)


class _SimEnvBase(EnvBase):
    """What both TorchRL views share: the core, the generator of episode seeds, partial resets,
    the episode returns and the hidden-truth ``("info", ...)`` entries."""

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
        **settings: Any,
    ):
        if sim is not None and (settings or config is not None):
            raise TypeError("give either a ready sim or the settings of one (config, keyword settings), not both")
        sim = sim if sim is not None else _make_sim(num_envs, map, scenario, config, settings)
        super().__init__(device=device, batch_size=torch.Size([sim.num_envs]))
        self.sim = sim
        self._rng = np.random.default_rng(seed)
        self._ep_return = np.zeros(sim.num_envs, dtype=np.float64)
        self._make_specs()

    def _make_specs(self) -> None:
        """Declare the view's specs (and whatever else it derives from ``self.sim``)."""
        raise NotImplementedError

    def _info_spec(self) -> Composite:
        B, N, device = self.sim.num_envs, self.sim.N, self.device
        return Composite(
            intercepted=Categorical(2, shape=(B, N), dtype=torch.bool, device=device),
            capture_step=Unbounded(shape=(B, N), dtype=torch.int64, device=device),
            outcome=Categorical(len(OUTCOME_NAMES), shape=(B, 1), dtype=torch.int64, device=device),
            episode_return=Unbounded(shape=(B, 1), dtype=torch.float32, device=device),
            episode_length=Unbounded(shape=(B, 1), dtype=torch.int64, device=device),
            shape=(B,),
        )

    def observation_tensors(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The current observation ``(vector [B, V] float32, grid [B, C, H, W] uint8)``, copied."""
        return torch.from_numpy(self.sim.obs_vector.copy()), torch.from_numpy(self.sim.obs_grid.copy())

    def age_tensor(self) -> torch.Tensor:
        """The age of the teammates' data in the controller node's view, float32 ``[B, M]``
        (``Sim.controller_age``; zeros where the views cannot differ)."""
        return torch.from_numpy(self.sim.controller_age())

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


class TorchEnv(_SimEnvBase):
    """B fire-evacuation environments stepped together, as a TorchRL ``EnvBase`` acting for the
    whole team with the joint action (keys: module docstring).  ``fireevac.TorchEnv``.

    Parameters: ``num_envs``, ``map``, ``scenario`` as for :class:`fireevac.core.sim.Sim`;
    ``config``: a ``SimConfig`` (the defaults if None); ``**settings``: keyword settings over it,
    as for the other environments (``TorchEnv(8, llr__speed=3, max_steps=50)``; unknown keys
    raise ``ConfigError``, also a ``TypeError``); or a ready ``sim``; ``seed`` for the generator
    that draws one episode seed per env reset; ``device`` of the tensors.
    """

    def _make_specs(self) -> None:
        sim, device = self.sim, self.device
        B = sim.num_envs
        C, H, W = sim.grid_channels, sim.H, sim.W
        V, D = sim.vector_size, sim.action_size
        self.observation_spec = Composite(
            observation=Composite(
                vector=Unbounded(shape=(B, V), dtype=torch.float32, device=device),
                grid=Bounded(0, 1, shape=(B, C, H, W), dtype=torch.uint8, device=device),
                shape=(B,),
            ),
            is_init=Categorical(2, shape=(B, 1), dtype=torch.bool, device=device),
            info=self._info_spec(),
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

    def _observation(self, is_init: np.ndarray) -> TensorDict:
        B = self.sim.num_envs
        vector, grid = self.observation_tensors()
        obs = {
            "observation": TensorDict({"vector": vector, "grid": grid}, batch_size=[B]),
            "is_init": torch.from_numpy(is_init.reshape(B, 1)),
            "info": TensorDict(self.info_tensors(), batch_size=[B]),
        }
        return TensorDict(obs, batch_size=[B], device=self.device)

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


FireEvacTorchEnv = TorchEnv
"""The name the trainer's modules use for :class:`TorchEnv`."""


class TorchMultiAgentEnv(_SimEnvBase):
    """B fire-evacuation environments as a TorchRL multi-agent ``EnvBase``: one group per rescuer
    kind (``"hlr"``, ``"llr"``), each agent acting for itself, with TorchRL's multi-agent key
    layout (``[B, n_agents, ...]`` per group; module docstring), for ``MultiAgentMLP``,
    ``ClipPPOLoss`` and the other multi-agent tools.  ``fireevac.TorchMultiAgentEnv``.

    Parameters: as for :class:`TorchEnv`.  ``group_map``: ``{group: [agent names]}`` in the
    convention of TorchRL's ``PettingZooWrapper`` (agents named ``<kind>_<i>``, numbered within
    the kind in team order).
    """

    def _make_specs(self) -> None:
        sim, device = self.sim, self.device
        kinds = list(sim.config.rescuers)
        if not kinds:
            raise TypeError("TorchMultiAgentEnv needs at least one rescuer (config rescuers is empty)")
        self._members = {g: [m for m, k in enumerate(kinds) if k == g] for g in dict.fromkeys(kinds)}
        """Team indices of each group's agents, in team order."""
        self.group_map = {g: [f"{g}_{i}" for i in range(len(ms))] for g, ms in self._members.items()}
        """Agent names of each group (``{"hlr": ["hlr_0"], "llr": ["llr_0"]}`` for the default team)."""
        B, C, H, W, V = sim.num_envs, sim.grid_channels, sim.H, sim.W, sim.vector_size
        low, high = torch.as_tensor(sim.action_low), torch.as_tensor(sim.action_high)
        slices = sim.layout.action_slices
        obs, act, rew, done = {}, {}, {}, {}
        for g, ms in self._members.items():
            n, a = len(ms), len(ACTION_COMPONENTS[g])
            obs[g] = Composite(
                observation=Composite(
                    vector=Unbounded(shape=(B, n, V), dtype=torch.float32, device=device),
                    grid=Bounded(0, 1, shape=(B, n, C, H, W), dtype=torch.uint8, device=device),
                    shape=(B, n),
                ),
                shape=(B, n),
            )
            g_low = torch.stack([low[slices[m]] for m in ms]).expand(B, n, a)
            g_high = torch.stack([high[slices[m]] for m in ms]).expand(B, n, a)
            act[g] = Composite(
                action=Bounded(g_low, g_high, shape=(B, n, a), dtype=torch.float32, device=device), shape=(B, n)
            )
            rew[g] = Composite(reward=Unbounded(shape=(B, n, 1), dtype=torch.float32, device=device), shape=(B, n))
            done[g] = Composite(
                {k: Categorical(2, shape=(B, n, 1), dtype=torch.bool, device=device) for k in _DONE_KEYS},
                shape=(B, n),
            )
        S = sim.state_layout.size
        self.observation_spec = Composite(
            **obs,
            state=Unbounded(shape=(B, S), dtype=torch.float32, device=device),
            is_init=Categorical(2, shape=(B, 1), dtype=torch.bool, device=device),
            info=self._info_spec(),
            shape=(B,),
        )
        self.action_spec = Composite(**act, shape=(B,))
        self.reward_spec = Composite(**rew, shape=(B,))
        self.done_spec = Composite(
            **done,
            **{k: Categorical(2, shape=(B, 1), dtype=torch.bool, device=device) for k in _DONE_KEYS},
            shape=(B,),
        )
        self._joint = torch.zeros(B, sim.action_size, dtype=torch.float64)

    def _observation(self, is_init: np.ndarray) -> TensorDict:
        B = self.sim.num_envs
        vector, grid = self.observation_tensors()
        out = {
            "state": torch.from_numpy(self.sim.global_state()),
            "is_init": torch.from_numpy(is_init.reshape(B, 1)),
            "info": TensorDict(self.info_tensors(), batch_size=[B]),
        }
        ch = self.sim.channel
        for g, ms in self._members.items():
            n = len(ms)
            if ch is not None:  # each rescuer's own view (spec section 9)
                per_agent = {
                    "vector": torch.from_numpy(ch.view_vector[:, ms].copy()),
                    "grid": torch.from_numpy(ch.view_grid[:, ms].copy()),
                }
            else:
                per_agent = {
                    "vector": vector.unsqueeze(1).expand(B, n, *vector.shape[1:]).clone(),
                    "grid": grid.unsqueeze(1).expand(B, n, *grid.shape[1:]).clone(),
                }
            out[g] = TensorDict({"observation": TensorDict(per_agent, batch_size=[B, n])}, batch_size=[B, n])
        return TensorDict(out, batch_size=[B], device=self.device)

    def _with_flags(self, out: TensorDict, reward: torch.Tensor | None) -> TensorDict:
        flags = self._done_flags()
        out.update(flags)
        for g, ms in self._members.items():
            n = len(ms)
            group = out.get(g)
            for k, v in flags.items():
                group.set(k, v.unsqueeze(1).expand(-1, n, 1).clone())
            if reward is not None:
                group.set("reward", reward.reshape(-1, 1, 1).expand(-1, n, 1).clone())
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        for g, ms in self._members.items():
            action = tensordict.get((g, "action")).detach().to("cpu", torch.float64)
            for j, m in enumerate(ms):
                self._joint[:, self.sim.layout.action_slices[m]] = action[:, j]
        reward = self.step_tensors(self._joint)
        return self._with_flags(self._observation(np.zeros(self.sim.num_envs, dtype=np.bool_)), reward)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        B = self.sim.num_envs
        mask = None
        if tensordict is not None:  # "_reset" at the root and in the groups: reset an env flagged in any
            flags = [
                tensordict.get(k)
                for k in ["_reset", *((g, "_reset") for g in self._members)]
                if k in tensordict.keys(True)
            ]
            if flags:
                mask = torch.stack([f.reshape(B, -1).any(-1) for f in flags]).any(0).cpu().numpy()
        return self._with_flags(self._observation(self.reset_where(mask)), None)


_DONE_KEYS = ("done", "terminated", "truncated")
