"""Helpers shared by the environment interfaces: building the core, seeds,
observation and info copies, action checks and rendering.  No rule of the
model lives here; everything is read from the one ``Sim``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import logger, spaces

from fireevac.config import SimConfig
from fireevac.core.outcome import MODE_NAMES, OUTCOME_NAMES
from fireevac.core.rng import next_episode_seed
from fireevac.core.sim import Sim, non_real_kind
from fireevac.core.sim import check_seed as check_seed  # the interfaces' seed rule is the core's
from fireevac.world.maps import CityMap
from fireevac.world.scenario import Scenario

RENDER_MODES = ["rgb_array"]
"""Render modes every interface supports: an (H, W, 3) uint8 frame from ``fireevac.render.frame``."""
RENDER_FPS = 4
"""Frames per second suggested to video recorders (one frame per simulation step)."""


def make_sim(
    num_envs: int,
    map: str | Path | CityMap,
    scenario: str | Path | Scenario,
    config: dict[str, Any],
) -> Sim:
    """The core for an interface; ``config`` keys go through ``SimConfig.from_kwargs``
    (unknown keys raise ``ConfigError``, also a ``TypeError`` as for any unexpected keyword)."""
    return Sim(num_envs, map=map, scenario=scenario, config=SimConfig.from_kwargs(**config))


def next_seeds(sim: Sim, index: np.ndarray | None = None) -> np.ndarray:
    """Seeds that continue the chain of episodes of envs ``index`` (all by default; the core's
    auto-reset rule)."""
    seeds = sim.state.episode_seed
    return next_episode_seed(seeds.copy() if index is None else seeds[index])


def check_render_mode(render_mode: str | None) -> str | None:
    """Refuse render modes the interfaces do not provide."""
    if render_mode is not None and render_mode not in RENDER_MODES:
        raise ValueError(f"render_mode must be None or one of {RENDER_MODES}, got {render_mode!r}")
    return render_mode


def render(sim: Sim, render_mode: str | None, b: int = 0) -> np.ndarray | None:
    """Frame of env ``b`` for ``render_mode="rgb_array"``; None (with a warning) without a render mode."""
    if render_mode is None:
        logger.warn("render() called without a render mode; create the environment with render_mode='rgb_array'")
        return None
    from fireevac.render.frame import render_frame

    return render_frame(sim, b)


def single_obs(sim: Sim) -> dict[str, np.ndarray]:
    """Copy of the joint observation of env 0 (the core overwrites its buffers every step): the
    controller node's view (spec section 9), with its ``age`` entry when the links degrade."""
    obs = {"vector": sim.obs_vector[0].copy(), "grid": sim.obs_grid[0].copy()}
    if sim.views_differ:
        obs["age"] = sim.age_feature(sim.channel.view_age[0, sim.controller])
    return obs


def rescuer_obs(sim: Sim, m: int) -> dict[str, np.ndarray]:
    """Copy of rescuer ``m``'s own view in env 0 (``Sim.rescuer_view``): the joint observation in
    the perfect world."""
    return {k: v[0] for k, v in sim.rescuer_view(m, np.array([0])).items()}


def view_space(sim: Sim) -> spaces.Dict:
    """Observation space of one view: ``Dict(vector, grid)`` of ``fireevac.envs.spaces``, with an
    ``age`` ``Box(0, 1, (M,))`` entry when the links degrade (``Sim.views_differ``): the age of each
    rescuer's data in the view, ``min(1, steps / horizon)``.  The vector and grid are laid out the
    same in every configuration, so a policy trained in the perfect world reads a degraded view."""
    from fireevac.envs.spaces import observation_space

    space = observation_space(sim)
    if sim.views_differ:
        space = spaces.Dict({**space.spaces, "age": spaces.Box(0.0, 1.0, shape=(sim.M,), dtype=np.float32)})
    return space


def single_info(sim: Sim, names: bool = False) -> dict[str, Any]:
    """Hidden truth of env 0 for evaluation: ``Sim.info`` without the batch axis, per-environment
    scalars as Python numbers (``episode_seed`` an int64 value); with ``names``, also
    ``outcome_name`` (str) and ``mode_name`` (tuple of str), the names of the codes."""
    raw = sim.info(np.array([0]))
    info: dict[str, Any] = {}
    for key, value in raw.items():
        v = value[0]
        info[key] = v.item() if np.ndim(v) == 0 else v
    if names:
        info["outcome_name"] = OUTCOME_NAMES[info["outcome"]]
        info["mode_name"] = tuple(MODE_NAMES[int(m)] for m in info["mode"])
    return info


def copy_info(info: dict[str, Any]) -> dict[str, Any]:
    """A copy of an info dict that shares no array with it."""
    return {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in info.items()}


def check_action(action: Any, shape: tuple[int, ...], names: list[str], who: str) -> np.ndarray:
    """One action as a float64 array of ``shape``, refusing other shapes and NaN or
    infinite values with a message naming ``who`` and the component."""
    what = f"action for {who} must be a float array of shape {shape} ({', '.join(names)})"
    try:
        a = np.asarray(action)
    except (TypeError, ValueError) as e:  # ragged nested lists
        raise ValueError(f"{what}: {e}") from e
    problem = non_real_kind(a)
    if problem == "complex values":
        raise ValueError(f"action for {who} must be real numbers ({', '.join(names)}), got complex values")
    if problem is not None:
        raise ValueError(f"{what}, got {problem}")
    a = a.astype(np.float64, copy=False)
    if a.shape != shape:
        raise ValueError(f"action for {who} must have shape {shape} ({', '.join(names)}), got shape {a.shape}")
    bad = np.flatnonzero(~np.isfinite(a))
    if len(bad):
        raise ValueError(f"action for {who} contains NaN or infinite values: {names[bad[0]]} = {a.flat[bad[0]]}")
    return a
