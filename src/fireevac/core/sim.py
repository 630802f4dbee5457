"""The batched simulation core: state as a struct of arrays, one step function.

``Sim`` owns the arrays of B environments and calls the Numba kernels of
``kernels.py``.  Every interface (``VectorEnv``, the PettingZoo and Gymnasium
environments, the evaluation harness, the TorchRL wrapper) is a thin view over
one ``Sim``: none re-implements a rule.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numba
import numpy as np

from fireevac.config import SimConfig
from fireevac.core import kernels as K
from fireevac.core.fire import FireModel, make_fire_model
from fireevac.core.layout import Layout
from fireevac.core.rng import next_episode_seed
from fireevac.core.vision import los_table
from fireevac.world.maps import CityMap
from fireevac.world.scenario import Scenario, access_mask, components, resolve
from fireevac.world.terrain import EVACUEE


# ----------------------------------------------------------------------------
# static geometry tables
# ----------------------------------------------------------------------------
def ring_table(H: int, W: int) -> tuple[np.ndarray, np.ndarray]:
    """All offsets covering an HxW map, nearest first (ties by angle)."""
    R = max(H, W)
    dr, dc = np.meshgrid(np.arange(-R, R + 1), np.arange(-R, R + 1), indexing="ij")
    dr, dc = dr.ravel(), dc.ravel()
    order = np.lexsort((np.arctan2(-dr, dc), dr * dr + dc * dc))
    return dr[order].astype(np.int64), dc[order].astype(np.int64)


def _candidates(centres: np.ndarray, radius: float, allowed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each centre, the allowed cells within Euclidean ``radius`` (CSR).
    Radius 0 gives the centre itself, so Env-I is the r = 0 case."""
    H, W = allowed.shape
    ptr, cells = [0], []
    for r, c in centres:
        if radius <= 0:
            cells.append((r, c))
        else:
            R = int(math.floor(radius))
            for rr in range(max(0, r - R), min(H, r + R + 1)):
                for cc in range(max(0, c - R), min(W, c + R + 1)):
                    if (rr - r) ** 2 + (cc - c) ** 2 <= radius * radius + 1e-9 and allowed[rr, cc]:
                        cells.append((rr, cc))
            if len(cells) == ptr[-1]:
                cells.append((r, c))
        ptr.append(len(cells))
    return np.array(ptr, dtype=np.int64), np.array(cells, dtype=np.int64).reshape(-1, 2)


@dataclass
class Params:
    """Config flattened into the arrays the kernels take."""

    floats: np.ndarray
    ints: np.ndarray
    flam: np.ndarray
    kinds: np.ndarray
    access: np.ndarray
    view: np.ndarray
    static: np.ndarray

    @classmethod
    def build(cls, cfg: SimConfig, city: CityMap) -> Params:
        H, W = city.shape
        f = np.zeros(K.N_FLOATS)
        f[K.F_P_FIRE] = cfg.fire.p_fire
        f[K.F_WIND] = cfg.fire.wind_strength
        f[K.F_WIND_DIR] = cfg.fire.wind_direction
        f[K.F_HAZARD] = cfg.fire.hazard_radius
        ev = cfg.evacuee
        f[K.F_VIEW_R], f[K.F_PANIC0] = ev.view_radius, ev.panic_init
        f[K.F_D2M], f[K.F_D2S], f[K.F_D4M], f[K.F_D4S] = ev.d2_mean, ev.d2_std, ev.d4_mean, ev.d4_std
        f[K.F_HERD_STD], f[K.F_FREEZE], f[K.F_MAX_TURN] = ev.herd_turn_std, ev.freeze_speed, ev.max_turn
        f[K.F_HERD_R], f[K.F_DISCOMFORT] = ev.herd_radius, ev.discomfort_threshold
        f[K.F_HLR_R], f[K.F_LLR_R] = cfg.hlr.action_radius, cfg.llr.action_radius
        f[K.F_LLR_FOV_R], f[K.F_LLR_HALF] = cfg.llr.fov_radius, cfg.llr.fov_half_angle
        f[K.F_CAPTURE] = cfg.llr.capture_radius
        rw = cfg.reward
        f[K.F_C0], f[K.F_C1], f[K.F_C2], f[K.F_C3], f[K.F_CCAP] = rw.c0, rw.c1, rw.c2, rw.c3, rw.c_capture
        f[K.F_ALPHA] = cfg.alpha
        f[K.F_DIAG] = max(math.hypot(H - 1, W - 1), 1.0)
        f[K.F_PAIR_R], f[K.F_FIRE_R] = cfg.pair_radius, cfg.fire_radius
        i = np.zeros(K.N_INTS, dtype=np.int64)
        i[K.I_NEIGH] = cfg.fire.neighbourhood
        i[K.I_PANIC_ON] = int(ev.panic_enabled)
        i[K.I_HLR_SPEED], i[K.I_LLR_SPEED] = cfg.hlr.speed, cfg.llr.speed
        i[K.I_HLR_FOV] = cfg.hlr.fov_radius
        i[K.I_MAX_STEPS] = cfg.max_steps
        i[K.I_STOP_CAPTURE] = int(cfg.stop_on_capture)
        access, view = cfg.terrain.access_array(), cfg.terrain.view_array()
        t = city.terrain.ravel()
        static = np.stack([access[1][t], access[2][t], view[1][t], view[2][t], access[0][t]])
        kinds = np.array([K.KIND_HLR if k == "hlr" else K.KIND_LLR for k in cfg.rescuers], dtype=np.int64)
        return cls(f, i, np.array(cfg.fire.flammability, dtype=np.float64), kinds, access, view, static)


# ----------------------------------------------------------------------------
# state
# ----------------------------------------------------------------------------
@dataclass
class SimState:
    """All per-environment state, as arrays with leading dimension B."""

    episode_seed: np.ndarray
    t: np.ndarray
    burning: np.ndarray
    seen_fire: np.ndarray
    rng_fire: np.ndarray
    rng_evac: np.ndarray
    done: np.ndarray
    outcome: np.ndarray
    reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    resc_pos: np.ndarray
    resc_heading: np.ndarray
    resc_escort: np.ndarray
    fov: np.ndarray
    evac_pos: np.ndarray
    evac_heading: np.ndarray
    evac_vel: np.ndarray
    panic: np.ndarray
    mode: np.ndarray
    goal: np.ndarray
    herd_angle: np.ndarray
    known_fire: np.ndarray
    known_count: np.ndarray
    evac_dist: np.ndarray
    field_mode: np.ndarray
    field_stamp: np.ndarray
    intercepted: np.ndarray
    capture_step: np.ndarray
    safe_step: np.ndarray
    first_seen: np.ndarray
    in_view: np.ndarray
    seen_hlr: np.ndarray
    seen_llr: np.ndarray
    seen_prev: np.ndarray
    prev_dist: np.ndarray
    hazard_time: np.ndarray
    fov_steps: np.ndarray
    origin_cell: np.ndarray
    captured: np.ndarray

    @classmethod
    def allocate(cls, B: int, H: int, W: int, M: int, N: int) -> SimState:
        n = H * W
        z = np.zeros
        return cls(
            episode_seed=z(B, np.uint64), t=z(B, np.int64), burning=z((B, n), np.bool_),
            seen_fire=z((B, n), np.bool_), rng_fire=z(B, np.uint64), rng_evac=z(B, np.uint64),
            done=np.ones(B, np.bool_), outcome=z(B, np.int8), reward=z(B, np.float64),
            terminated=z(B, np.bool_), truncated=z(B, np.bool_),
            resc_pos=z((B, M, 2), np.int64), resc_heading=z((B, M), np.float64), resc_escort=z((B, M), np.int64),
            fov=z((B, M, n), np.bool_), evac_pos=z((B, N, 2), np.int64), evac_heading=z((B, N), np.float64),
            evac_vel=z((B, N, 2), np.float64), panic=z((B, N), np.float64), mode=z((B, N), np.int8),
            goal=z((B, N, 2), np.int64), herd_angle=z((B, N), np.float64), known_fire=z((B, N, n), np.bool_),
            known_count=z((B, N), np.int64), evac_dist=z((B, N, n), np.float64), field_mode=z((B, N), np.int8),
            field_stamp=z((B, N), np.int64), intercepted=z((B, N), np.bool_), capture_step=z((B, N), np.int64),
            safe_step=z((B, N), np.int64), first_seen=z((B, N), np.int64), in_view=z((B, N), np.bool_),
            seen_hlr=z((B, N), np.bool_), seen_llr=z((B, N), np.bool_), seen_prev=z((B, N), np.bool_),
            prev_dist=z((B, N), np.float64), hazard_time=z((B, N), np.int64), fov_steps=z((B, N), np.int64),
            origin_cell=z((B, 2), np.int64), captured=z((B, N), np.bool_),
        )  # fmt: skip


@dataclass
class StepResult:
    """What one batched step returns.  ``final_info`` and ``final_obs`` hold
    the last info and observation of the episodes that ended this step (the
    arrays returned as ``obs``/``info`` already belong to the new episodes
    when ``auto_reset`` is on)."""

    reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    final_index: np.ndarray
    final_info: dict[str, np.ndarray] = field(default_factory=dict)
    final_obs: dict[str, np.ndarray] = field(default_factory=dict)


class Sim:
    """B environments on one map, stepped together.

    Parameters: ``num_envs``; ``map`` and ``scenario`` (names, paths or loaded
    objects); ``config`` (:class:`SimConfig`).  Actions are ``(B, M, 3)``
    physical-unit arrays (r, theta, psi per rescuer; psi unused by an HLR),
    or the joint ``(B, D)`` vector of :meth:`split_joint`.
    """

    def __init__(
        self,
        num_envs: int,
        map: str | Path | CityMap = "default",
        scenario: str | Path | Scenario = "default",
        config: SimConfig | None = None,
        fire_model: FireModel | None = None,
    ):
        if not isinstance(num_envs, int | np.integer) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        self.config = cfg = config or SimConfig()
        self.city, self.scenario = resolve(map, scenario, cfg.terrain)
        self.num_envs = B = int(num_envs)
        self.H, self.W = H, W = self.city.shape
        self.M, self.N = M, N = len(cfg.rescuers), cfg.n_evacuees
        self.terrain = np.ascontiguousarray(self.city.terrain.astype(np.int64))
        self.params = p = Params.build(cfg, self.city)
        self.fire_model = fire_model if fire_model is not None else make_fire_model(cfg, self.city)
        if not isinstance(self.fire_model, FireModel):
            raise TypeError("fire_model must implement spread(burning, active, rng) (see fireevac.core.fire)")
        self.geo = los_table(max(cfg.evacuee.view_radius, cfg.llr.fov_radius))
        self.ring_dr, self.ring_dc = ring_table(H, W)
        acc_evac = access_mask(self.city, cfg.terrain, EVACUEE)
        self.comp = components(acc_evac).ravel().astype(np.int64)
        scn = self.scenario
        self.origins = scn.fire_origins.astype(np.int64)
        self.pairs = scn.pairs.astype(np.int64)
        anywhere = np.ones((H, W), dtype=np.bool_)
        self.origin_ptr, self.origin_cand = _candidates(self.origins, cfg.fire_radius, anywhere)
        self.start_ptr, self.start_cand = _candidates(self.pairs[:, :2], cfg.pair_radius, acc_evac)
        self.goal_ptr, self.goal_cand = _candidates(self.pairs[:, 2:], cfg.pair_radius, acc_evac)
        self.resc_start = np.array([scn.rescuer_starts[k] for k in cfg.rescuers], dtype=np.int64).reshape(M, 2)
        self.state = SimState.allocate(B, H, W, M, N)
        n = H * W
        self._hk = np.zeros(8 * n + 8, dtype=np.float64)
        self._hv = np.zeros(8 * n + 8, dtype=np.int64)
        # observation and joint-action layout: all positions and bounds come from core/layout.py
        self.layout = layout = Layout.from_config(cfg)
        self.vector_size = layout.obs.vector_size
        self.grid_channels = layout.obs.grid_channels
        self.obs_vector = np.zeros((B, self.vector_size), dtype=np.float32)
        self.obs_grid = np.zeros((B, self.grid_channels, H, W), dtype=np.uint8)
        for ch, code in layout.obs.terrain_channel_codes:  # static terrain channels: Types I..IV
            self.obs_grid[:, ch] = self.city.terrain == code
        self.action_low = layout.action_low
        self.action_high = layout.action_high
        self._joint_slots = layout.joint_slots
        # end of layout
        self._nchunks = 4 * numba.get_num_threads()
        self._serial = cfg.parallel_min_batch > B
        self._actions = np.zeros((B, M, 3), dtype=np.float64)
        del p

    # ------------------------------------------------------------------
    @contextlib.contextmanager
    def _threads(self) -> Iterator[None]:
        """Run the parallel kernels on the calling thread for small batches."""
        n = numba.get_num_threads()
        if not self._serial or n == 1:
            yield
            return
        numba.set_num_threads(1)
        try:
            yield
        finally:
            numba.set_num_threads(n)

    @property
    def action_size(self) -> int:
        """Length D of the joint action vector (5 for the default team)."""
        return len(self._joint_slots)

    def split_joint(self, joint: np.ndarray) -> np.ndarray:
        """Joint ``(B, D)`` action vectors to ``(B, M, 3)``; validates and clips."""
        a = np.asarray(joint, dtype=np.float64)
        B, D = self.num_envs, self.action_size
        if a.shape != (B, D):
            raise ValueError(f"actions must have shape ({B}, {D}) (HLR r, theta; LLR r, theta, psi), got {a.shape}")
        if not np.isfinite(a).all():
            bad = np.argwhere(~np.isfinite(a))[0]
            raise ValueError(f"actions contain NaN or infinite values (first at env {bad[0]}, component {bad[1]})")
        a = np.clip(a, self.action_low, self.action_high)
        out = self._actions
        out[:] = 0.0
        for j, (m, q) in enumerate(self._joint_slots):
            out[:, m, q] = a[:, j]
        return out

    def _state_args(self) -> tuple:
        s = self.state
        return (
            s.t, s.burning, s.seen_fire, s.rng_fire, s.rng_evac, s.done, s.outcome, s.reward, s.terminated,
            s.truncated, s.resc_pos, s.resc_heading, s.resc_escort, s.fov, s.evac_pos, s.evac_heading, s.evac_vel,
            s.panic, s.mode, s.goal, s.herd_angle, s.known_fire, s.known_count, s.evac_dist, s.field_mode,
            s.field_stamp, s.intercepted, s.capture_step, s.safe_step, s.first_seen, s.in_view, s.seen_hlr,
            s.seen_llr, s.seen_prev, s.prev_dist, s.hazard_time, s.fov_steps, s.captured,
        )  # fmt: skip

    def reset(self, seeds: np.ndarray | int | None = None, index: np.ndarray | None = None) -> None:
        """Start new episodes.  ``seeds``: one seed per env in ``index`` (all
        envs by default); an int ``s`` gives the j-th env reset the seed ``s + j``."""
        with self._threads():
            self._reset(seeds, index)

    def _reset(self, seeds: np.ndarray | int | None, index: np.ndarray | None) -> None:
        idx = np.arange(self.num_envs) if index is None else np.asarray(index, dtype=np.int64)
        if seeds is None:
            seeds = np.random.SeedSequence().generate_state(len(idx), dtype=np.uint64)
        elif np.isscalar(seeds):
            seeds = np.uint64(int(seeds) % 2**64) + np.arange(len(idx), dtype=np.uint64)
        seeds = np.asarray(seeds).astype(np.uint64)
        if seeds.shape != idx.shape:
            raise ValueError(f"need one seed per environment reset ({len(idx)}), got {seeds.shape}")
        p, s = self.params, self.state
        K.reset_kernel(
            idx, seeds, self.terrain, p.kinds, p.view, p.static, p.floats, p.ints, self.geo,
            self.origins, self.origin_ptr, self.origin_cand, self.pairs, self.start_ptr, self.start_cand,
            self.goal_ptr, self.goal_cand, self.comp, self.resc_start,
            s.episode_seed, s.t, s.burning, s.seen_fire, s.rng_fire, s.rng_evac, s.done, s.outcome,
            s.resc_pos, s.resc_heading, s.resc_escort, s.fov,
            s.evac_pos, s.evac_heading, s.evac_vel, s.panic, s.mode, s.goal, s.herd_angle, s.known_fire,
            s.known_count, s.evac_dist, s.field_mode, s.field_stamp, s.intercepted, s.capture_step, s.safe_step,
            s.first_seen, s.in_view, s.seen_hlr, s.seen_llr, s.seen_prev, s.prev_dist, s.hazard_time, s.fov_steps,
            s.origin_cell, self._hk, self._hv,
        )  # fmt: skip
        s.reward[idx] = 0.0
        s.terminated[idx] = False
        s.truncated[idx] = False
        self._write_obs(idx)

    def _write_obs(self, idx: np.ndarray) -> None:
        s, p = self.state, self.params
        horizon = float(self.config.obs_time_horizon or self.config.max_steps)
        K.write_obs(
            idx, p.kinds, self.terrain, s.t, s.resc_pos, s.resc_heading, s.fov, s.evac_pos, s.evac_heading,
            s.in_view, s.seen_fire, horizon, self.obs_vector, self.obs_grid,
        )  # fmt: skip

    def step(self, actions: np.ndarray, auto_reset: bool = True) -> StepResult:
        """Advance every running env by one step with ``(B, M, 3)`` or joint
        ``(B, D)`` actions.  Envs already done (with ``auto_reset=False``)
        stay frozen.  With ``auto_reset``, finished envs start their next
        episode (seeded from the finished one's seed) before returning."""
        with self._threads():
            return self._step(actions, auto_reset)

    def _step(self, actions: np.ndarray, auto_reset: bool) -> StepResult:
        a = np.asarray(actions)
        a = self.split_joint(a) if a.ndim == 2 else self._check_actions(a)
        p, s = self.params, self.state
        running = ~s.done
        args = (a, self.terrain, p.kinds, p.view, p.static, p.flam, p.floats, p.ints, self.geo,
                self.ring_dr, self.ring_dc, *self._state_args())  # fmt: skip
        K.step_kernel(0, self._nchunks, *args)  # rescuers and evacuees move
        self.fire_model.spread(s.burning, running, s.rng_fire)
        K.step_kernel(1, self._nchunks, *args)  # casualties, observation, reward, termination
        s.reward[~running] = 0.0
        s.terminated[~running] = False
        s.truncated[~running] = False
        self._write_obs(np.flatnonzero(running))
        ended = np.flatnonzero(running & s.done)
        res = StepResult(s.reward.copy(), s.terminated.copy(), s.truncated.copy(), ended)
        res.final_info = self.info(ended)
        res.final_obs = {"vector": self.obs_vector[ended].copy(), "grid": self.obs_grid[ended].copy()}
        if len(ended) and auto_reset:
            self._reset(next_episode_seed(s.episode_seed[ended]), ended)
        return res

    def _check_actions(self, a: np.ndarray) -> np.ndarray:
        B, M = self.num_envs, self.M
        if a.shape != (B, M, 3):
            raise ValueError(f"actions must have shape ({B}, {M}, 3) or ({B}, {self.action_size}), got {a.shape}")
        a = a.astype(np.float64)
        if not np.isfinite(a).all():
            raise ValueError("actions contain NaN or infinite values")
        R = np.array([self.config.hlr.action_radius if k == "hlr" else self.config.llr.action_radius
                      for k in self.config.rescuers])  # fmt: skip
        a[:, :, 0] = np.clip(a[:, :, 0], 0.0, R)
        a[:, :, 1:] = np.clip(a[:, :, 1:], -math.pi, math.pi)
        return a

    # ------------------------------------------------------------------
    def info(self, index: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Hidden truth for evaluation (copies), for envs ``index`` (all by default)."""
        s = self.state
        i = slice(None) if index is None else np.asarray(index)
        return {
            "t": s.t[i].copy(),
            "episode_seed": s.episode_seed[i].copy(),
            "outcome": s.outcome[i].copy(),
            "evacuee_pos": s.evac_pos[i].copy(),
            "evacuee_heading": s.evac_heading[i].copy(),
            "safe_zone": s.goal[i].copy(),
            "panic": s.panic[i].copy(),
            "mode": s.mode[i].copy(),
            "intercepted": s.intercepted[i].copy(),
            "capture_step": s.capture_step[i].copy(),
            "safe_step": s.safe_step[i].copy(),
            "first_seen": s.first_seen[i].copy(),
            "in_view": s.in_view[i].copy(),
            "fov_steps": s.fov_steps[i].copy(),
            "hazard_time": s.hazard_time[i].copy(),
            "fire_origin": s.origin_cell[i].copy(),
            "burning_cells": s.burning[i].sum(axis=-1),
            "rescuer_pos": s.resc_pos[i].copy(),
            "rescuer_heading": s.resc_heading[i].copy(),
        }

    def burning_grid(self, b: int = 0) -> np.ndarray:
        """(H, W) boolean map of the true fire in env ``b``."""
        return self.state.burning[b].reshape(self.H, self.W)

    def fov_grid(self, b: int = 0) -> np.ndarray:
        """(M, H, W) fields of view of the rescuers in env ``b``."""
        return self.state.fov[b].reshape(self.M, self.H, self.W)
