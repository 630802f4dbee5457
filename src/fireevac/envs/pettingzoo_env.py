"""PettingZoo ``ParallelEnv`` of the rescuer team, a thin view over a one-environment ``Sim`` (spec section 5)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from fireevac.config import ConfigError
from fireevac.core.sim import Sim
from fireevac.envs import _common as C
from fireevac.envs.spaces import (
    ACTION_COMPONENTS,
    action_slices,
    agent_names,
    rescuer_action_space,
    state_space,
)
from fireevac.world.maps import CityMap
from fireevac.world.scenario import Scenario


class FireEvacParallelEnv(ParallelEnv):
    """The rescuer team as PettingZoo agents (spec sections 4 and 5).

    Agents: one per rescuer of ``config.rescuers``, in team order.  The default team (one HLR, one
    LLR) names them ``"hlr"``, ``"llr"``; any team with two rescuers of a kind numbers every rescuer
    within its kind from 0 (``rescuers=("hlr", "llr", "llr")``: ``"hlr_0"``, ``"llr_0"``, ``"llr_1"``).
    The action spaces follow the kinds (2 numbers per HLR, 3 per LLR); the joint action of
    :class:`fireevac.envs.JointEnv` concatenates them in this order.

    Observation: the same ``Dict({"vector", "grid"})`` for every agent (each
    agent gets its own copy); see ``fireevac.envs.spaces``.  With imperfect sensing or links
    (``sensing__*``, ``comms__*``, spec section 9) each agent gets its own view: its own data
    fresh, its teammates' as last received, and, when the links degrade, an ``age`` entry (the
    age of each rescuer's data, ``min(1, steps / horizon)``).

    Action: per agent a ``Box`` in physical units, HLR ``(r, theta)``, LLR
    ``(r, theta, psi)`` with ``r`` in [0, R] and angles in [-pi, pi].
    Out-of-range values are clipped; NaN or infinite values, wrong shapes and
    missing or unknown agents raise ``ValueError``.

    Reward: the team reward, identical for every agent.  The episode ends for
    all agents at once (interception, safety, casualty: terminated; T_max:
    truncated), after which ``agents`` is empty until ``reset``.

    Info (every agent, copies; numbers and arrays only): the hidden truth for evaluation,
    ``Sim.info`` without the batch axis: ``evacuee_pos`` (N, 2), ``evacuee_heading``,
    ``panic``, ``mode`` (codes of ``MODE_NAMES``), ``intercepted``, ``capture_step``,
    ``safe_step``, ``first_seen`` (-1: never), ``in_view``, ``fov_steps``,
    ``hazard_time``, ``safe_zone``, ``fire_origin``, ``burning_cells``,
    ``rescuer_pos``, ``rescuer_heading``, ``t``, ``episode_seed`` (int64) and
    ``outcome`` (code of ``OUTCOME_NAMES``); with ``info_names=True`` also the names
    ``outcome_name`` (str) and ``mode_name`` (tuple of str).

    Global state (``state()``, ``state_space``; PettingZoo's hook for centralized training with
    decentralized execution): a float32 vector of the hidden truth, the same for the whole team:
    per rescuer its position, heading and whether it escorts an evacuee; per evacuee its true mode
    (one-hot), position, heading, panic, safe zone and whether it is in view; the time; the true
    fire and the fire seen so far as flattened H x W grids (layout and bounds:
    ``fireevac.core.layout.StateLayout``, ``self.sim.state_layout``).  A critic may read it;
    the policy must not (spec section 5: the evacuees and the unseen fire are hidden).

    Seeding: ``reset(seed=s)`` runs the episode of seed ``s`` (the same as env
    0 of ``VectorEnv(1)`` reset with ``s``; an integer in ``[-2**63, 2**64)``, so
    ``reset(seed=info["episode_seed"])`` runs an episode again); ``reset()`` afterwards continues
    the chain of episode seeds as ``VectorEnv``'s auto-reset does; the very
    first ``reset()`` without a seed draws a fresh one.
    """

    metadata: dict[str, Any] = {
        "name": "fireevac_v0",
        "render_modes": C.RENDER_MODES,
        "render_fps": C.RENDER_FPS,
        "is_parallelizable": True,
    }

    def __init__(
        self,
        map: str | Path | CityMap = "default",
        scenario: str | Path | Scenario = "default",
        render_mode: str | None = None,
        info_names: bool = False,
        **config: Any,
    ):
        self.render_mode = C.check_render_mode(render_mode)
        self.info_names = bool(info_names)
        """Whether ``info`` also holds ``outcome_name`` and ``mode_name`` (strings)."""
        self.sim: Sim = C.make_sim(1, map, scenario, config)
        if self.sim.M == 0:
            raise ConfigError("parallel_env needs at least one rescuer (config rescuers is empty)")
        kinds = self.sim.config.rescuers
        self.possible_agents: list[str] = agent_names(kinds)
        self.agents: list[str] = []
        self._kinds = dict(zip(self.possible_agents, kinds, strict=True))
        self._slices = dict(zip(self.possible_agents, action_slices(self.sim), strict=True))
        self._obs_spaces = {a: C.view_space(self.sim) for a in self.possible_agents}
        self._act_spaces = {a: rescuer_action_space(self.sim, m) for m, a in enumerate(self.possible_agents)}
        self.observation_spaces = self._obs_spaces
        self.action_spaces = self._act_spaces
        self.state_space: spaces.Box = state_space(self.sim)
        """Space of :meth:`state`."""
        self._joint = np.zeros((1, self.sim.action_size), dtype=np.float64)
        self._started = False

    def observation_space(self, agent: str) -> spaces.Dict:
        """Observation space of ``agent`` (the same object on every call)."""
        return self._obs_spaces[self._known(agent)]

    def action_space(self, agent: str) -> spaces.Box:
        """Action space of ``agent`` in physical units (the same object on every call)."""
        return self._act_spaces[self._known(agent)]

    def _known(self, agent: str) -> str:
        if agent not in self._obs_spaces:
            raise KeyError(f"unknown agent {agent!r}; agents are {self.possible_agents}")
        return agent

    # ------------------------------------------------------------------
    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, dict[str, np.ndarray]], dict[str, dict[str, Any]]]:
        """Start an episode; ``seed`` as described in the class docstring.
        ``options`` is accepted for API compatibility; no option is defined."""
        if seed is not None:
            seeds = np.array([C.check_seed(seed)], dtype=np.uint64)
        elif self._started:
            seeds = C.next_seeds(self.sim)
        else:
            seeds = None
        self.sim.reset(seeds)
        self._started = True
        self.agents = list(self.possible_agents)
        return self._observations(), self._infos()

    def step(
        self, actions: dict[str, Any]
    ) -> tuple[
        dict[str, dict[str, np.ndarray]],
        dict[str, float],
        dict[str, bool],
        dict[str, bool],
        dict[str, dict[str, Any]],
    ]:
        """Advance the team one step with one action per live agent."""
        if not self.agents:
            raise RuntimeError("the episode is over (or never started): call reset() before step()")
        if not isinstance(actions, dict):
            raise ValueError(f"actions must be a dict keyed by agent name {self.agents}, got {type(actions).__name__}")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"missing actions for agents {missing} (every live agent {self.agents} must act)")
        unknown = [a for a in actions if a not in self._kinds]
        if unknown:
            raise ValueError(f"actions given for unknown agents {unknown}; agents are {self.possible_agents}")
        for agent in self.agents:
            comps = list(ACTION_COMPONENTS[self._kinds[agent]])
            shape = self._act_spaces[agent].shape
            self._joint[0, self._slices[agent]] = C.check_action(actions[agent], shape, comps, repr(agent))
        res = self.sim.step(self._joint, auto_reset=False)
        reward = float(res.reward[0])
        term, trunc = bool(res.terminated[0]), bool(res.truncated[0])
        agents = self.agents
        obs, infos = self._observations(), self._infos()
        if term or trunc:
            self.agents = []
        return (
            obs,
            dict.fromkeys(agents, reward),
            dict.fromkeys(agents, term),
            dict.fromkeys(agents, trunc),
            infos,
        )

    def _observations(self) -> dict[str, dict[str, np.ndarray]]:
        return {a: C.rescuer_obs(self.sim, m) for m, a in enumerate(self.possible_agents)}

    def _infos(self) -> dict[str, dict[str, Any]]:
        info = C.single_info(self.sim, self.info_names)
        return {a: C.copy_info(info) for a in self.possible_agents}

    def state(self) -> np.ndarray:
        """The global state (class docstring), a fresh float32 array of ``state_space.shape``."""
        if not self._started:
            raise RuntimeError("call reset() before state()")
        return self.sim.global_state(np.array([0]))[0]

    def render(self) -> np.ndarray | None:
        """RGB frame (uint8, H' x W' x 3) for ``render_mode="rgb_array"``, else None."""
        if not self._started:
            raise RuntimeError("call reset() before render()")
        return C.render(self.sim, self.render_mode)

    def close(self) -> None:
        """Nothing to release: the core holds only arrays."""


def parallel_env(
    map: str | Path | CityMap = "default",
    scenario: str | Path | Scenario = "default",
    render_mode: str | None = None,
    info_names: bool = False,
    **config: Any,
) -> FireEvacParallelEnv:
    """The rescuer team as a PettingZoo ``ParallelEnv`` (spec section 5); ``info_names`` adds the
    names of the codes to ``info``; ``**config`` overrides ``SimConfig`` fields (unknown keys raise
    ``fireevac.ConfigError``, also a ``TypeError``)."""
    return FireEvacParallelEnv(map=map, scenario=scenario, render_mode=render_mode, info_names=info_names, **config)
