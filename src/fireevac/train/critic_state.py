"""The privileged critic's input: a fixed-size summary of the true state, whatever the world's size.

A centralized critic may read the global state (spec section 8; ``Sim.global_state``, the
``"state"`` entry of the TorchRL environments), but that vector's length depends on the map, the
team and the crowd.  The generalist's critic (``model.privileged_critic``) reads instead the
:data:`CRITIC_STATE_SIZE` numbers of :func:`critic_state`, computed from the same truth: where the
evacuees really are, how far each is from the nearest low- and high-level rescuer, its panic, its
distance to its goal and the fire around it, aggregated over the evacuees still on their own (mean,
minimum and maximum, so the numbers do not depend on the evacuees' order or count), plus the crowd's
shares per mode, the time and the share of the map on fire.

Only the critic reads it, and only in training: the actor (the deployed policy) reads the
observations, and a network acting without it (``TrainedTeam``) gives no value.  With the hidden
evacuee position in its input the critic's value no longer has to average over where the evacuee
might be, so the advantages PPO reads carry less of that noise.
"""

from __future__ import annotations

import numpy as np

from fireevac.core.outcome import MODE_NAMES

EVACUEE_FEATURES = (
    "llr_distance", "hlr_distance", "in_view", "panic", "goal_distance", "fire_near", "seen",
)  # fmt: skip
"""Per evacuee still on its own (mode ``self``): the distance to the nearest LLR and to the nearest HLR
and to its goal (cells / ``offset_scale``, 0 without such a rescuer), whether a rescuer sees it now, its
panic, the share of burning cells within ``FIRE_RADIUS`` of it, and whether the team has seen it."""

FIRE_RADIUS = 3
"""Half-width (cells) of the square around an evacuee whose burning share is ``fire_near``."""

GLOBAL_FEATURES = ("time", "burning_share", "active_share", *(f"{m}_share" for m in MODE_NAMES))
"""Per environment: the time (t / horizon, as the observation's), the share of the map on fire, the
share of the crowd still on its own and the share per mode (``fireevac.core.outcome.MODE_NAMES``)."""

CRITIC_STATE_SIZE = 3 * len(EVACUEE_FEATURES) + len(GLOBAL_FEATURES)
"""Length of :func:`critic_state`'s rows: mean, minimum and maximum of each evacuee feature over the
evacuees on their own (zeros when none is), then the global features."""


def _nearest(resc: np.ndarray, evac: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """``(B, N)`` Euclidean distance (cells) from each evacuee to the nearest rescuer of ``mask``; 0 when
    the team has none."""
    if not mask.any():
        return np.zeros(evac.shape[:2])
    d = evac[:, :, None, :] - resc[:, None, mask, :]  # (B, N, m, 2)
    return np.sqrt((d.astype(np.float64) ** 2).sum(-1)).min(-1)


def critic_state(sim, offset_scale: float = 16.0) -> np.ndarray:
    """``(B, CRITIC_STATE_SIZE)`` float32: the privileged summary of every environment of ``sim`` (a
    ``fireevac.core.sim.Sim``) as its state is now (see the module docstring)."""
    s, B, N, H, W = sim.state, sim.num_envs, sim.N, sim.H, sim.W
    kinds = np.asarray(sim.config.rescuers)
    resc, evac = s.resc_pos, s.evac_pos
    feats = np.empty((B, N, len(EVACUEE_FEATURES)))
    feats[..., 0] = _nearest(resc, evac, kinds == "llr") / offset_scale
    feats[..., 1] = _nearest(resc, evac, kinds == "hlr") / offset_scale
    feats[..., 2] = s.in_view
    feats[..., 3] = s.panic
    feats[..., 4] = np.sqrt(((evac - s.goal).astype(np.float64) ** 2).sum(-1)) / offset_scale
    burning = s.burning.reshape(B, H, W)
    # the burning share of the square around each evacuee, from the summed-area table of the fire
    table = np.zeros((B, H + 1, W + 1))
    table[:, 1:, 1:] = burning.cumsum(1).cumsum(2)
    r0, c0 = np.clip(evac[..., 0] - FIRE_RADIUS, 0, H), np.clip(evac[..., 1] - FIRE_RADIUS, 0, W)
    r1, c1 = np.clip(evac[..., 0] + FIRE_RADIUS + 1, 0, H), np.clip(evac[..., 1] + FIRE_RADIUS + 1, 0, W)
    b = np.arange(B)[:, None]
    count = table[b, r1, c1] - table[b, r0, c1] - table[b, r1, c0] + table[b, r0, c0]
    feats[..., 5] = count / np.maximum((r1 - r0) * (c1 - c0), 1)
    feats[..., 6] = s.first_seen >= 0
    active = s.mode == MODE_NAMES.index("self")  # (B, N)
    n_active = active.sum(1)
    w = active[..., None]
    mean = (feats * w).sum(1) / np.maximum(n_active, 1)[:, None]
    low = np.where(w, feats, np.inf).min(1)
    high = np.where(w, feats, -np.inf).max(1)
    none = n_active == 0
    low[none], high[none] = 0.0, 0.0
    horizon = float(sim.config.obs_time_horizon or sim.config.max_steps)
    glob = [np.minimum(1.0, s.t / horizon), burning.reshape(B, -1).mean(1), n_active / N]
    glob += [(s.mode == k).mean(1) for k in range(len(MODE_NAMES))]
    return np.concatenate([mean, low, high, np.stack(glob, 1)], 1).astype(np.float32)


__all__ = ["CRITIC_STATE_SIZE", "EVACUEE_FEATURES", "GLOBAL_FEATURES", "critic_state"]
