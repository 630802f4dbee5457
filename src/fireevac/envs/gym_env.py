"""``JointEnv``: the rescuer team as one Gymnasium agent acting with the joint vector (spec section 5).

For single-agent libraries (Stable-Baselines3, CleanRL).  A thin view over a
one-environment ``Sim``, like the PettingZoo environment.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from fireevac.core.sim import Sim
from fireevac.envs import _common as C
from fireevac.envs.spaces import action_component_names, joint_action_space
from fireevac.world.maps import CityMap
from fireevac.world.scenario import Scenario

GYM_ID = "fireevac/Joint-v0"
"""Gymnasium registry id of :class:`JointEnv` (``gymnasium.make(GYM_ID, **kwargs)``)."""


class JointEnv(gym.Env):
    """The whole rescuer team as one Gymnasium agent (spec sections 4 and 5).

    Observation: ``Dict({"vector", "grid"})``, the team's shared observation
    (see ``fireevac.envs.spaces``); always a copy.  With imperfect links (``comms__*``, spec
    section 9) it is the view of the node that runs the centralized policy (``comms__controller``,
    default the HLR), with an ``age`` entry: the age of each rescuer's data in that view.

    Action: the joint vector in physical units, every rescuer's action in the
    order of ``config.rescuers`` (default D = 5: HLR r, theta; LLR r, theta, psi).
    Out-of-range values are clipped; NaN or infinite values and wrong shapes
    raise ``ValueError``.  The space is not normalised to [-1, 1] (the paper's
    actions are physical); wrap with ``gymnasium.wrappers.RescaleAction(env, -1.0, 1.0)``
    for libraries that expect that.

    Reward, termination, truncation and ``info`` (the hidden truth, numbers and arrays only;
    with ``info_names=True`` also ``outcome_name`` and ``mode_name``): as for ``parallel_env``.
    Seeding: ``reset(seed=s)`` runs the episode of seed ``s`` (an integer in ``[-2**63, 2**64)``;
    ``info["episode_seed"]`` shows it as int64, and ``reset(seed=info["episode_seed"])`` runs that
    episode again); ``reset()`` afterwards continues the chain of
    episode seeds as ``VectorEnv``'s auto-reset does; a first ``reset()``
    without a seed draws one from ``self.np_random``.
    """

    metadata: dict[str, Any] = {"render_modes": C.RENDER_MODES, "render_fps": C.RENDER_FPS}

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
        self.observation_space = C.view_space(self.sim)
        self.action_space = joint_action_space(self.sim)
        self._names = action_component_names(self.sim)
        self._started = False
        self._done = True

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Start an episode; ``seed`` as described in the class docstring.
        ``options`` is accepted for API compatibility; no option is defined."""
        if seed is not None:
            seed = C.check_seed(seed)
        super().reset(seed=seed)
        if seed is not None:
            seeds = np.array([seed], dtype=np.uint64)
        elif self._started:
            seeds = C.next_seeds(self.sim)
        else:
            seeds = self.np_random.integers(0, 2**63, size=1, dtype=np.int64).astype(np.uint64)
        self.sim.reset(seeds)
        self._started, self._done = True, False
        return C.single_obs(self.sim), C.single_info(self.sim, self.info_names)

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        """Advance the team one step with the joint action ``(D,)``."""
        if self._done:
            raise RuntimeError("the episode is over (or never started): call reset() before step()")
        a = C.check_action(action, self.action_space.shape, self._names, "the team (joint action)")
        res = self.sim.step(a[None, :], auto_reset=False)
        term, trunc = bool(res.terminated[0]), bool(res.truncated[0])
        self._done = term or trunc
        return C.single_obs(self.sim), float(res.reward[0]), term, trunc, C.single_info(self.sim, self.info_names)

    def render(self) -> np.ndarray | None:
        """RGB frame (uint8, H' x W' x 3) for ``render_mode="rgb_array"``, else None."""
        if not self._started:
            raise RuntimeError("call reset() before render()")
        return C.render(self.sim, self.render_mode)


def register() -> None:
    """Register :class:`JointEnv` with Gymnasium as ``GYM_ID`` (idempotent)."""
    if GYM_ID not in gym.registry:
        gym.register(id=GYM_ID, entry_point="fireevac.envs.gym_env:JointEnv")
