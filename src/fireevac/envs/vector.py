"""``VectorEnv``: the batched environment for trainers, a thin view over one ``Sim`` (spec section 5).

B environments step together in the Numba core.  Observations, rewards,
flags and infos are arrays with leading dimension ``num_envs``; finished
environments start their next episode within the same step (Gymnasium's
``AutoresetMode.SAME_STEP``).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode
from gymnasium.vector import VectorEnv as GymVectorEnv
from gymnasium.vector.utils import batch_space

from fireevac.core.outcome import OUTCOME_NAMES
from fireevac.core.sim import Sim
from fireevac.envs import _common as C
from fireevac.envs.spaces import joint_action_space, observation_space, state_space
from fireevac.world.maps import CityMap
from fireevac.world.scenario import Scenario


class VectorEnv(GymVectorEnv):
    """Batched fire-evacuation environments for trainers (spec section 5).

    Parameters: ``num_envs``; ``map`` and ``scenario`` (names, paths or loaded
    objects, as for ``Sim``); ``seed``: env ``i`` starts its first episode
    with seed ``seed + i`` (the convention of ``Sim.reset`` and Gymnasium), so
    ``VectorEnv(8, seed=S)`` runs env ``i`` exactly as ``VectorEnv(1, seed=S + i)``
    does; ``**config``: configuration overrides for ``SimConfig.from_kwargs``
    (``max_steps=50``, ``fire__p_fire=0.2``; unknown keys raise ``ConfigError``).

    Observation: ``{"vector": float32 (num_envs, V), "grid": uint8 (num_envs, C, H, W)}``,
    the same for every rescuer (see ``fireevac.envs.spaces``); always copies.

    Action: float array ``(num_envs, D)``, the joint action in physical units, every
    rescuer's action in team order, 2 numbers per HLR and 3 per LLR (default team
    D = 5: HLR r, theta; LLR r, theta, psi); ``sim.layout.action_names`` names them.  Out-of-range values
    are clipped; NaN, infinite values and wrong shapes raise ``ValueError``.

    Reward: the team reward of spec section 5; terminated: interception,
    safety or casualty; truncated: T_max reached.

    Auto-reset (same step): an environment that terminates or truncates starts
    its next episode (seeded from the finished one's seed) before ``step``
    returns, so the returned ``obs`` and ``info`` already belong to the new
    episode.  The finished episodes are reported in ``info``:

    - ``info["_final_obs"]`` / ``info["_final_info"]``: bool ``(num_envs,)``,
      True where an episode ended this step (the same mask, under Gymnasium's names);
    - ``info["final_obs"]``: object array ``(num_envs,)``, holding for those
      envs the last observation ``{"vector", "grid"}`` and None elsewhere;
    - ``info["final_info"]``: dict of arrays ``(num_envs, ...)`` with the last
      hidden truth of the finished episodes (zeros where the mask is False).

    ``info`` itself always carries the hidden truth of every env (``Sim.info``:
    ``evacuee_pos``, ``panic``, ``mode``, ``intercepted``, ``first_seen``,
    ``in_view``, ``hazard_time``, ``outcome`` code: names in ``OUTCOME_NAMES``...).
    """

    metadata: dict[str, Any] = {
        "autoreset_mode": AutoresetMode.SAME_STEP,
        "render_modes": C.RENDER_MODES,
        "render_fps": C.RENDER_FPS,
    }
    outcome_names = OUTCOME_NAMES
    """Names of the codes in ``info["outcome"]``."""

    def __init__(
        self,
        num_envs: int,
        map: str | Path | CityMap = "default",
        scenario: str | Path | Scenario = "default",
        seed: int = 0,
        **config: Any,
    ):
        self.base_seed = C.check_seed(seed)
        """Seed of env 0's first episode (env i: ``base_seed + i``)."""
        self.sim: Sim = C.make_sim(num_envs, map, scenario, config)
        self.num_envs = self.sim.num_envs
        self.render_mode = "rgb_array"
        self.single_observation_space = observation_space(self.sim)
        self.single_action_space = joint_action_space(self.sim)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.single_state_space = state_space(self.sim)
        """Space of one env's global state (:meth:`state`; see ``FireEvacParallelEnv.state``)."""
        self._started = False

    # ------------------------------------------------------------------
    def reset(
        self,
        *,
        seed: int | Sequence[int] | np.ndarray | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Start a new episode in every env.

        ``seed``: an int ``s`` seeds env ``i`` with ``s + i``; a sequence gives
        one seed per env; None uses the constructor's seed at the first reset
        and afterwards continues each env's chain of episode seeds (the rule
        of auto-reset), so a run is reproducible from the constructor's seed.
        ``options`` is accepted for API compatibility; no option is defined.
        """
        B = self.num_envs
        if isinstance(seed, np.ndarray) and seed.ndim == 0:
            seed = seed.item()
        if seed is None:
            seeds = self._int_seeds(self.base_seed) if not self._started else C.next_seeds(self.sim)
        elif isinstance(seed, Sequence | np.ndarray) and not isinstance(seed, str | bytes):
            seq = list(np.asarray(seed).ravel()) if isinstance(seed, np.ndarray) else list(seed)
            if len(seq) != B or (isinstance(seed, np.ndarray) and seed.ndim != 1):
                raise ValueError(f"reset(seed=...) needs an int or one seed per env ({B}), got {len(seq)} seeds")
            seeds = np.array([C.check_seed(s, f"seed[{i}]") for i, s in enumerate(seq)], dtype=np.uint64)
        else:  # an int, or anything else, refused with the message of a bad seed
            seeds = self._int_seeds(C.check_seed(seed))
        self.sim.reset(seeds)
        self._started = True
        return self._obs(), self.sim.info()

    def _int_seeds(self, s: int) -> np.ndarray:
        return np.array([(s + i) % 2**64 for i in range(self.num_envs)], dtype=np.uint64)

    def step(
        self, actions: np.ndarray
    ) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Advance every env by one step with joint actions ``(num_envs, D)``;
        finished envs reset themselves (see the class docstring for ``info``)."""
        if not self._started:
            raise RuntimeError("call reset() before step()")
        res = self.sim.step(actions, auto_reset=True)
        info = self.sim.info()
        ended = res.final_index
        mask = np.zeros(self.num_envs, dtype=np.bool_)
        mask[ended] = True
        final_obs = np.full(self.num_envs, None, dtype=object)
        for j, b in enumerate(ended):
            final_obs[b] = {"vector": res.final_obs["vector"][j], "grid": res.final_obs["grid"][j]}
        final_info = {}
        for key, value in (res.final_info or self.sim.info(ended)).items():
            full = np.zeros((self.num_envs, *value.shape[1:]), dtype=value.dtype)
            full[ended] = value
            final_info[key] = full
        info.update({"final_obs": final_obs, "_final_obs": mask, "final_info": final_info, "_final_info": mask.copy()})
        return self._obs(), res.reward, res.terminated, res.truncated, info

    def _obs(self) -> dict[str, np.ndarray]:
        return {"vector": self.sim.obs_vector.copy(), "grid": self.sim.obs_grid.copy()}

    def state(self) -> np.ndarray:
        """The global state of every env, ``(num_envs, S)`` float32, for a centralized critic: the
        hidden truth of ``fireevac.core.layout.StateLayout`` (see ``FireEvacParallelEnv.state``)."""
        if not self._started:
            raise RuntimeError("call reset() before state()")
        return self.sim.global_state()

    def render(self) -> np.ndarray:
        """RGB frame ``(H', W', 3)`` uint8 of env 0 (``fireevac.render.frame.render_frame``)."""
        if not self._started:
            raise RuntimeError("call reset() before render()")
        return C.render(self.sim, self.render_mode, 0)

    def close_extras(self, **kwargs: Any) -> None:
        """Nothing to release: the core holds only arrays."""
