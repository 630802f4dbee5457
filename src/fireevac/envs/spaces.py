"""Gymnasium spaces of the rescuer team's POMDP, built from a ``Sim`` (spec sections 4 and 5).

The layout is the core's (``kernels.write_obs`` and ``Sim.action_low/high``);
these functions only describe it, so a change in the core shows up here
without a second definition.

Observation (one environment), shared by every rescuer:

- ``vector`` float32 ``(4M + 5N + 1,)``: per rescuer (row, col) scaled to
  [0, 1] and (cos, sin) of its heading in [-1, 1]; per evacuee the visible
  flag (0/1), (row, col) in [0, 1] and (cos, sin) of its heading in [-1, 1],
  all zero unless a rescuer sees it this step; then t / T_max in [0, 1].
- ``grid`` uint8 0/1 ``(4 + M + 1, H, W)``: terrain Types I..IV, one field of
  view per rescuer, the fire seen so far.

Actions, in physical units (spec section 4): HLR ``(r, theta)``, LLR
``(r, theta, psi)``; ``r`` in [0, R], angles in [-pi, pi].  The joint action
concatenates them in the order of ``config.rescuers``.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from fireevac.core.sim import Sim

ACTION_COMPONENTS: dict[str, tuple[str, ...]] = {"hlr": ("r", "theta"), "llr": ("r", "theta", "psi")}
"""Components of each rescuer kind's action, in the order of the joint vector (spec section 4)."""


def agent_names(rescuers: tuple[str, ...] | list[str]) -> list[str]:
    """Agent names for the rescuer kinds in order: the first of a kind is
    called by its kind (``"hlr"``, ``"llr"``), later ones ``"hlr_1"``, ``"hlr_2"``..."""
    seen: dict[str, int] = {}
    names = []
    for kind in rescuers:
        k = seen.get(kind, 0)
        names.append(kind if k == 0 else f"{kind}_{k}")
        seen[kind] = k + 1
    return names


def action_slices(sim: Sim) -> list[slice]:
    """For each rescuer, the slice of the joint action vector that holds its action."""
    out, o = [], 0
    for kind in sim.config.rescuers:
        n = len(ACTION_COMPONENTS[kind])
        out.append(slice(o, o + n))
        o += n
    if o != sim.action_size:
        raise RuntimeError(
            f"joint action layout mismatch: spaces expect {o} components, the core uses {sim.action_size}"
        )
    return out


def action_component_names(sim: Sim) -> list[str]:
    """Name of each component of the joint action, e.g. ``["hlr.r", "hlr.theta", "llr.r", ...]``."""
    return [
        f"{name}.{c}" for name, kind in zip(agent_names(sim.config.rescuers), sim.config.rescuers, strict=True)
        for c in ACTION_COMPONENTS[kind]
    ]  # fmt: skip


def vector_bounds(sim: Sim) -> tuple[np.ndarray, np.ndarray]:
    """Per-component bounds of the observation vector (the ranges ``kernels.write_obs`` writes)."""
    unit = [0.0, 0.0, -1.0, -1.0]  # rescuer row, col, cos, sin
    evac = [0.0, 0.0, 0.0, -1.0, -1.0]  # visible, row, col, cos, sin
    low = np.array(unit * sim.M + evac * sim.N + [0.0], dtype=np.float32)
    if low.shape != (sim.vector_size,):
        raise RuntimeError(
            f"observation layout mismatch: spaces expect {low.shape[0]}, the core writes {sim.vector_size}"
        )
    return low, np.ones_like(low)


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
    sl = action_slices(sim)[m]
    return spaces.Box(low=sim.action_low[sl].copy(), high=sim.action_high[sl].copy(), dtype=np.float32)
