"""``VectorEnv``: the batched environment for trainers, a thin view over one ``Sim`` (spec section 5).

B environments step together in the Numba core.  Observations, rewards,
flags and infos are arrays with leading dimension ``num_envs``.  Finished
environments start their next episode at the following ``step`` (Gymnasium's
default, ``AutoresetMode.NEXT_STEP``), within the same step (``SAME_STEP``) or
only when reset (``DISABLED``), as the ``autoreset_mode`` keyword selects.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode
from gymnasium.vector import VectorEnv as GymVectorEnv
from gymnasium.vector.utils import batch_space

from fireevac.core.outcome import MODE_NAMES, OUTCOME_NAMES
from fireevac.core.sim import Sim
from fireevac.envs import _common as C
from fireevac.envs.spaces import joint_action_space, observation_space, state_space
from fireevac.world.maps import CityMap
from fireevac.world.scenario import Scenario


class VectorEnv(GymVectorEnv):
    """Batched fire-evacuation environments for trainers (spec section 5), following Gymnasium's
    vector conventions (its vector wrappers and ``RecordEpisodeStatistics`` accept it).

    Parameters: ``num_envs``; ``map`` and ``scenario`` (names, paths or loaded
    objects, as for ``Sim``); ``seed``: env ``i`` starts its first episode
    with seed ``seed + i`` (the convention of ``Sim.reset`` and Gymnasium), so
    ``VectorEnv(8, seed=S)`` runs env ``i`` exactly as ``VectorEnv(1, seed=S + i)``
    does; ``autoreset_mode``: an ``AutoresetMode`` or its value (``"NextStep"``,
    the default, ``"SameStep"``, ``"Disabled"``), also in ``metadata["autoreset_mode"]``;
    ``**config``: configuration overrides for ``SimConfig.from_kwargs``
    (``max_steps=50``, ``fire__p_fire=0.2``; unknown keys raise ``ConfigError``, also a ``TypeError``).

    Observation: ``{"vector": float32 (num_envs, V), "grid": uint8 (num_envs, C, H, W)}``,
    the same for every rescuer (see ``fireevac.envs.spaces``); always copies.

    Action: float array ``(num_envs, D)``, the joint action in physical units, every
    rescuer's action in team order, 2 numbers per HLR and 3 per LLR (default team
    D = 5: HLR r, theta; LLR r, theta, psi); ``sim.layout.action_names`` names them.  Out-of-range values
    are clipped; NaN, infinite values and wrong shapes raise ``ValueError``.

    Reward: float64 ``(num_envs,)``, the team reward of spec section 5; terminated: interception,
    safety or casualty; truncated: T_max reached.

    Auto-reset, as in Gymnasium:

    - ``NEXT_STEP``: the step that ends an episode returns its last observation and info; the
      next ``step`` starts the env's next episode (seeded from the finished one's seed), ignores
      that env's action and returns the new episode's first observation with reward 0 and both
      flags False.
    - ``SAME_STEP``: the env starts its next episode before ``step`` returns, so ``obs`` and
      ``info`` already belong to the new episode.  On a step where an episode ended, ``info``
      also holds ``final_obs`` (object array ``(num_envs,)``: the last observation
      ``{"vector", "grid"}`` where an episode ended, None elsewhere), ``final_info`` (the last
      hidden truth, arrays ``(num_envs, ...)``, zeros where no episode ended, with a ``_<key>``
      mask per key) and the masks ``_final_obs`` and ``_final_info`` (bool ``(num_envs,)``);
      on other steps these keys are absent.
    - ``DISABLED``: a finished env stays frozen (reward 0, flags False) until
      ``reset(options={"reset_mask": mask})`` restarts the envs where ``mask`` is True.

    ``info`` always carries the hidden truth of every env (``Sim.info``, numbers only: ``t``,
    ``episode_seed`` (int64), ``outcome`` (codes: ``OUTCOME_NAMES``), ``evacuee_pos``, ``panic``,
    ``mode`` (codes: ``MODE_NAMES``), ``intercepted``, ``first_seen``, ``in_view``,
    ``hazard_time``, ...; see docs/interfaces.md).  Every key is present for every env, so
    the top-level keys carry no ``_<key>`` masks.
    """

    metadata: dict[str, Any] = {
        "autoreset_mode": AutoresetMode.NEXT_STEP,
        "render_modes": C.RENDER_MODES,
        "render_fps": C.RENDER_FPS,
    }
    outcome_names = OUTCOME_NAMES
    """Names of the codes in ``info["outcome"]``."""
    mode_names = MODE_NAMES
    """Names of the codes in ``info["mode"]``."""

    def __init__(
        self,
        num_envs: int,
        map: str | Path | CityMap = "default",
        scenario: str | Path | Scenario = "default",
        seed: int = 0,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        **config: Any,
    ):
        self.base_seed = C.check_seed(seed)
        """Seed of env 0's first episode (env i: ``base_seed + i``)."""
        self.autoreset_mode = _autoreset_mode(autoreset_mode)
        self.metadata = {**type(self).metadata, "autoreset_mode": self.autoreset_mode}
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
        self._autoreset = np.zeros(self.num_envs, dtype=np.bool_)  # NEXT_STEP: envs to restart at the next step

    # ------------------------------------------------------------------
    def reset(
        self,
        *,
        seed: int | Sequence[int] | np.ndarray | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Start a new episode in every env (or, with ``options={"reset_mask": mask}``, a bool
        ``(num_envs,)`` array, in the envs where ``mask`` is True).

        ``seed``: an int ``s`` seeds env ``i`` with ``s + i``; a sequence gives
        one seed per env; None uses the constructor's seed at the first reset
        and afterwards continues each env's chain of episode seeds (the rule
        of auto-reset), so a run is reproducible from the constructor's seed.
        Seeds are integers in ``[-2**63, 2**64)``; a negative one is the int64 reading of
        a seed at or above ``2**63``, as ``info["episode_seed"]`` shows it, so
        ``reset(seed=info["episode_seed"])`` runs the same episodes again.  With a mask, the
        seeds of the envs outside it are ignored.  No other option is defined.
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
        idx = np.arange(B)
        mask = (options or {}).get("reset_mask")
        if mask is not None:
            mask = np.asarray(mask)
            if mask.shape != (B,) or mask.dtype != np.bool_:
                raise ValueError(
                    f"options['reset_mask'] must be a bool array of shape ({B},), got {mask.dtype} {mask.shape}"
                )
            if not self._started:
                raise RuntimeError("the first reset() resets every env: call it without a reset_mask")
            idx = np.flatnonzero(mask)
        self.sim.reset(seeds[idx], idx)
        self._autoreset[idx] = False
        self._started = True
        return self._obs(), self.sim.info()

    def _int_seeds(self, s: int) -> np.ndarray:
        return np.array([(s + i) % 2**64 for i in range(self.num_envs)], dtype=np.uint64)

    def step(
        self, actions: np.ndarray
    ) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Advance every env by one step with joint actions ``(num_envs, D)``;
        finished envs restart as ``autoreset_mode`` says (class docstring)."""
        if not self._started:
            raise RuntimeError("call reset() before step()")
        if self.autoreset_mode == AutoresetMode.SAME_STEP:
            return self._step_same(actions)
        # the envs that ended at the previous step are frozen in this one (reward 0, flags False)
        res = self.sim.step(actions, auto_reset=False)
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            restart = np.flatnonzero(self._autoreset)
            if len(restart):
                self.sim.reset(C.next_seeds(self.sim, restart), restart)
            self._autoreset = res.terminated | res.truncated
        return self._obs(), res.reward, res.terminated, res.truncated, self.sim.info()

    def _step_same(
        self, actions: np.ndarray
    ) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        res = self.sim.step(actions, auto_reset=True)
        info = self.sim.info()
        ended = res.final_index
        if len(ended):
            mask = np.zeros(self.num_envs, dtype=np.bool_)
            mask[ended] = True
            final_obs = np.full(self.num_envs, None, dtype=object)
            for j, b in enumerate(ended):
                final_obs[b] = {"vector": res.final_obs["vector"][j], "grid": res.final_obs["grid"][j]}
            final_info: dict[str, np.ndarray] = {}
            for key, value in res.final_info.items():
                full = np.zeros((self.num_envs, *value.shape[1:]), dtype=value.dtype)
                full[ended] = value
                final_info[key] = full
                final_info[f"_{key}"] = mask.copy()
            info.update({"final_obs": final_obs, "_final_obs": mask, "final_info": final_info})
            info["_final_info"] = mask.copy()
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


def _autoreset_mode(mode: AutoresetMode | str) -> AutoresetMode:
    """``mode`` as an ``AutoresetMode`` (from the enum or its value, ``"NextStep"``)."""
    try:
        return AutoresetMode(mode)
    except ValueError:
        allowed = ", ".join(repr(m.value) for m in AutoresetMode)
        raise ValueError(f"autoreset_mode must be an AutoresetMode or one of {allowed}, got {mode!r}") from None
