"""Gymnasium spaces of the rescuer team's POMDP, built from a ``Sim`` (spec sections 4 and 5).

The layout (entry order, bounds, channels, joint action components) is the
one of ``fireevac.core.layout`` that the core follows (``sim.layout``); these
functions only turn it into spaces.

Observation (one environment), shared by every rescuer:

- ``vector`` float32 ``(4M + 5N + 1,)``: per rescuer (row, col) scaled to
  [0, 1] and (cos, sin) of its heading in [-1, 1]; per evacuee the visible
  flag (0/1), (row, col) in [0, 1] and (cos, sin) of its heading in [-1, 1],
  all zero unless a rescuer sees it this step; then t / T_max in [0, 1].
- ``grid`` uint8 0/1 ``(4 + M + 1, H, W)``: terrain Types I..IV, one field of
  view per rescuer, the fire seen so far.

Global state (``state_space``; PettingZoo's ``state()``, for a centralized
critic): float32 ``(5M + 12N + 1 + 2 H W,)``, the true rescuers, evacuees and
fire (``fireevac.core.layout.StateLayout``).

Actions, in physical units (spec section 4): HLR ``(r, theta)``, LLR
``(r, theta, psi)``; ``r`` in [0, R], angles in [-pi, pi].  The joint action
concatenates them in the order of ``config.rescuers``.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from fireevac.core.layout import ACTION_COMPONENTS, agent_names
from fireevac.core.sim import Sim

__all__ = [
    "ACTION_COMPONENTS",
    "action_component_names",
    "action_slices",
    "agent_names",
    "joint_action_space",
    "observation_space",
    "rescuer_action_space",
    "state_space",
    "vector_bounds",
]


def action_slices(sim: Sim) -> list[slice]:
    """For each rescuer, the slice of the joint action vector that holds its action."""
    return sim.layout.action_slices


def action_component_names(sim: Sim) -> list[str]:
    """Name of each component of the joint action, e.g. ``["hlr.r", "hlr.theta", "llr.r", ...]``."""
    return sim.layout.action_names


def vector_bounds(sim: Sim) -> tuple[np.ndarray, np.ndarray]:
    """Per-component bounds of the observation vector (float32 arrays)."""
    return sim.layout.obs.vector_low, sim.layout.obs.vector_high


def observation_space(sim: Sim) -> spaces.Dict:
    """Observation space of one environment: ``Dict(vector=Box, grid=Box)`` (spec section 5)."""
    low, high = vector_bounds(sim)
    return spaces.Dict(
        {
            "vector": spaces.Box(low=low, high=high, dtype=np.float32),
            "grid": spaces.Box(low=0, high=1, shape=(sim.grid_channels, sim.H, sim.W), dtype=np.uint8),
        }
    )


def joint_action_space(sim: Sim) -> spaces.Box:
    """Joint action space of one environment: every rescuer's action concatenated (spec section 4)."""
    return spaces.Box(low=sim.action_low.copy(), high=sim.action_high.copy(), dtype=np.float32)


def rescuer_action_space(sim: Sim, m: int) -> spaces.Box:
    """Action space of rescuer ``m``: HLR ``(r, theta)``, LLR ``(r, theta, psi)`` (spec section 4)."""
    part = sim.layout.action_slices[m]
    return spaces.Box(low=sim.action_low[part].copy(), high=sim.action_high[part].copy(), dtype=np.float32)


def state_space(sim: Sim) -> spaces.Box:
    """Space of the global state of one environment (``sim.global_state``): a float32 ``Box`` with the
    bounds of :class:`fireevac.core.layout.StateLayout`."""
    L = sim.state_layout
    return spaces.Box(low=L.low, high=L.high, dtype=np.float32)
