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
from fireevac.core.comms import TeamChannel, channels_active, controller_index, links_differ
from fireevac.core.fire import FireModel, make_fire_model
from fireevac.core.layout import STATE_EVACUEE_FIELDS, Layout, StateLayout
from fireevac.core.outcome import MODE_NAMES
from fireevac.core.rng import next_episode_seed
from fireevac.core.state import State, allocate_state, build_params, build_tables, kernel_view
from fireevac.world.maps import CityMap
from fireevac.world.scenario import Scenario, resolve

SEED_LIMIT = 2**64
"""Episode seeds are the 64-bit words ``[0, SEED_LIMIT)``."""
SEED_MIN = -(2**63)
"""The smallest seed accepted: a seed in ``[SEED_MIN, 0)`` is the int64 reading of the same 64 bits as
``seed + 2**64`` (what ``info["episode_seed"]`` shows for seeds at or above ``2**63``), and names the
same episode."""


def check_seed(seed: object, what: str = "seed") -> int:
    """An episode seed as a Python int in ``[0, 2**64)``, from an integer in ``[-2**63, 2**64)``: a
    negative one is read as int64 (``-1`` is ``2**64 - 1``); anything else is refused."""
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
        shown = seed.item() if isinstance(seed, np.generic) else seed  # 1.5, not np.float64(1.5)
        raise ValueError(f"{what} must be an integer, got {shown!r} ({type(seed).__name__})")
    s = int(seed)
    if not SEED_MIN <= s < SEED_LIMIT:
        raise ValueError(f"{what} must lie in [-2**63, 2**64), got {s}")
    return s % SEED_LIMIT


def non_real_kind(a: np.ndarray) -> str | None:
    """Why the array ``a`` does not hold real numbers (``"complex values"``, ``"dtype <U3"``), or
    None for an integer or float array: what every interface refuses as actions, before any
    conversion (NumPy would drop imaginary parts, parse strings and count datetimes as numbers)."""
    kind = a.dtype.kind
    if kind in "iuf":
        return None
    if kind == "c":
        return "complex values"
    if kind == "b":
        return "booleans (dtype bool)"
    return f"dtype {a.dtype}"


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
        if isinstance(num_envs, bool) or not isinstance(num_envs, int | np.integer) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        if config is not None and not isinstance(config, SimConfig):
            raise TypeError(f"config must be a SimConfig (SimConfig.from_kwargs(...)), got {type(config).__name__}")
        self.config = cfg = config or SimConfig()
        self.city, self.scenario = resolve(map, scenario, cfg.terrain)
        self.num_envs = B = int(num_envs)
        self.H, self.W = H, W = self.city.shape
        self.M, self.N = M, N = len(cfg.rescuers), cfg.n_evacuees
        self.params = build_params(cfg, H, W)
        """The configuration's numbers, by name, as the kernels take them."""
        self.tables = build_tables(cfg, self.city, self.scenario)
        """What is fixed per map, team and scenario (terrain, masks, sight lines, scenario cells)."""
        self.terrain = self.tables.terrain
        self.fire_model = fire_model if fire_model is not None else make_fire_model(cfg, self.city)
        if not isinstance(self.fire_model, FireModel):
            raise TypeError("fire_model must implement spread(burning, active, rng) (see fireevac.core.fire)")
        self.state: State = allocate_state(B, H, W, M, N)
        """All per-environment state (:data:`fireevac.core.state.STATE_FIELDS`)."""
        self._nchunks = 4 * numba.get_num_threads()
        self._build_views()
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
        self._obs_offsets = layout.obs.offsets()
        self.state_layout = StateLayout(M, N, H, W)
        """Where each entry of :meth:`global_state` sits (``core/layout.py``)."""
        # end of layout
        self._serial = cfg.parallel_min_batch > B
        self._actions = np.zeros((B, M, 3), dtype=np.float64)
        self.controller = controller_index(cfg) if M else 0
        """Team index of the node whose view the joint observation is (``comms.controller``)."""
        self.channel: TeamChannel | None = (
            TeamChannel(cfg, self.tables, layout.obs, B, H, W) if M and channels_active(cfg) else None
        )
        """The imperfect sensing and links (``core/comms.py``), None in the perfect world."""

    # ------------------------------------------------------------------
    _VIEWS = ("_chunk_states", "_chunk_params", "_chunk_tables")

    def _build_views(self) -> None:
        """The kernels' views of the state, parameter and table arrays (structs passed by
        reference): one set per chunk of the parallel step, each holding its own reference counts
        so that the threads do not share them; the serial kernels use the first."""
        views = [(kernel_view(self.state), kernel_view(self.params), kernel_view(self.tables))
                 for _ in range(self._nchunks)]  # fmt: skip
        self._chunk_states, self._chunk_params, self._chunk_tables = (tuple(v) for v in zip(*views, strict=True))

    def __getstate__(self) -> dict:
        """Pickling (and ``copy.deepcopy``) keeps the arrays; the kernel views are rebuilt."""
        return {k: v for k, v in self.__dict__.items() if k not in self._VIEWS}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._build_views()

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
        a = self._real_actions(joint)
        B, D = self.num_envs, self.action_size
        if a.shape != (B, D):
            names = ", ".join(self.layout.action_names)
            raise ValueError(f"actions must have shape ({B}, {D}) ({names}), got {a.shape}")
        if not np.isfinite(a).all():
            bad = np.argwhere(~np.isfinite(a))[0]
            raise ValueError(f"actions contain NaN or infinite values (first at env {bad[0]}, component {bad[1]})")
        a = np.clip(a.astype(np.float64, copy=False), self.action_low, self.action_high)
        out = self._actions
        out[:] = 0.0
        for j, (m, q) in enumerate(self._joint_slots):
            out[:, m, q] = a[:, j]
        return out

    def reset(self, seeds: np.ndarray | int | None = None, index: np.ndarray | None = None) -> None:
        """Start new episodes.  ``seeds``: one seed per env in ``index`` (all
        envs by default), integers in [0, 2**64) (or their int64 reading, in [-2**63, 0): see
        :func:`check_seed`); an int ``s`` gives the j-th env
        reset the seed ``s + j`` (modulo 2**64).  ``index``: distinct env indices in
        [0, num_envs).  Bad arguments raise ``ValueError`` before any env changes."""
        idx = self._env_index(index, "index", distinct=True)
        seeds = self._seeds(seeds, len(idx))
        with self._threads():
            self._reset(seeds, idx)

    def _env_index(self, index: object, what: str, distinct: bool = False) -> np.ndarray:
        """``index`` as a 1-D int64 array of env indices in [0, num_envs) (all envs for None);
        with ``distinct``, refuses an env named twice."""
        B = self.num_envs
        if index is None:
            return np.arange(B)
        try:
            idx = np.asarray(index)
        except (TypeError, ValueError) as e:
            raise ValueError(f"{what} must be a 1-D array of env indices: {e}") from None
        if idx.size == 0 and idx.ndim == 1:
            return np.zeros(0, dtype=np.int64)
        if idx.dtype.kind not in "iu":
            hint = " (for a mask use np.flatnonzero(mask))" if idx.dtype.kind == "b" else ""
            raise ValueError(f"{what} must hold integer env indices, got dtype {idx.dtype}{hint}")
        if idx.ndim != 1:
            raise ValueError(f"{what} must be a 1-D array of env indices, got shape {idx.shape}")
        lo, hi = idx.min(), idx.max()
        if lo < 0 or hi >= B:
            raise ValueError(f"{what} holds env {lo if lo < 0 else hi}, outside [0, {B}) (num_envs = {B})")
        idx = np.ascontiguousarray(idx, dtype=np.int64)
        if distinct and len(idx) > 1:
            order = np.sort(idx)
            twice = order[1:][order[1:] == order[:-1]]
            if len(twice):
                raise ValueError(f"{what} names env {twice[0]} more than once")
        return idx

    def _env(self, b: object, what: str = "b") -> int:
        """One env index ``b`` as an int in [0, num_envs)."""
        if isinstance(b, bool) or not isinstance(b, int | np.integer):
            raise ValueError(f"{what} must be an integer env index, got {b!r} ({type(b).__name__})")
        if not 0 <= b < self.num_envs:
            raise IndexError(f"env index {b} out of range for a batch of {self.num_envs}")
        return int(b)

    @staticmethod
    def _seeds(seeds: object, n: int) -> np.ndarray:
        """The uint64 episode seeds of ``n`` env resets (see :meth:`reset`)."""
        if seeds is None:
            return np.random.SeedSequence().generate_state(n, dtype=np.uint64)
        if isinstance(seeds, int | np.integer) and not isinstance(seeds, bool):
            return np.uint64(check_seed(seeds, "seeds")) + np.arange(n, dtype=np.uint64)
        if isinstance(seeds, list | tuple):  # Python ints past 2**63 would become floats in np.asarray
            seeds = np.array([check_seed(v, f"seeds[{j}]") for j, v in enumerate(seeds)], dtype=np.uint64)
        try:
            seeds = np.asarray(seeds)
        except (TypeError, ValueError) as e:
            raise ValueError(f"seeds must be an int or an array of one integer per env reset: {e}") from None
        if seeds.ndim == 0:
            return np.uint64(check_seed(seeds.item(), "seeds")) + np.arange(n, dtype=np.uint64)
        if seeds.shape != (n,):
            raise ValueError(f"need one seed per environment reset ({n}), got {seeds.shape}")
        if n and seeds.dtype.kind not in "iu":
            raise ValueError(f"seeds must be integers, got dtype {seeds.dtype}")
        return seeds.astype(np.uint64)  # a signed seed is read as int64 (check_seed): the same 64 bits

    def _reset(self, seeds: np.ndarray, idx: np.ndarray) -> None:
        s = self.state
        K.reset_kernel(idx, seeds, self._chunk_states[0], self._chunk_params[0], self._chunk_tables[0])
        s.reward[idx] = 0.0
        s.terminated[idx] = False
        s.truncated[idx] = False
        self._write_obs(idx)
        if self.channel is not None:
            self.channel.reset(s, seeds, idx, self.obs_vector, self.obs_grid)

    def _write_obs(self, idx: np.ndarray) -> None:
        horizon = float(self.config.obs_time_horizon or self.config.max_steps)
        K.write_obs(
            idx,
            self._chunk_states[0],
            self._chunk_tables[0],
            self._obs_offsets,
            horizon,
            self.obs_vector,
            self.obs_grid,
        )

    def step(self, actions: np.ndarray, auto_reset: bool = True) -> StepResult:
        """Advance every running env by one step with ``(B, M, 3)`` or joint
        ``(B, D)`` actions.  Envs already done (with ``auto_reset=False``)
        stay frozen.  With ``auto_reset``, finished envs start their next
        episode (seeded from the finished one's seed) before returning."""
        with self._threads():
            return self._step(actions, auto_reset)

    def _step(self, actions: np.ndarray, auto_reset: bool) -> StepResult:
        a = self._real_actions(actions)
        a = self.split_joint(a) if a.ndim == 2 else self._check_actions(a)
        s = self.state
        running = ~s.done
        if self.channel is not None:  # the commands that reach the rescuers (centralized execution)
            a = self.channel.commands(s, a)
        K.step_kernel(0, a, self._chunk_states, self._chunk_params, self._chunk_tables)  # the agents move
        self.fire_model.spread(s.burning, running, s.rng_fire)
        K.step_kernel(1, a, self._chunk_states, self._chunk_params, self._chunk_tables)  # casualties ... the end
        s.reward[~running] = 0.0
        s.terminated[~running] = False
        s.truncated[~running] = False
        self._write_obs(np.flatnonzero(running))
        if self.channel is not None:
            self.channel.observe(s, np.flatnonzero(running), self.obs_vector, self.obs_grid)
        ended = np.flatnonzero(running & s.done)
        res = StepResult(s.reward.copy(), s.terminated.copy(), s.truncated.copy(), ended)
        res.final_info = self._info(ended)
        res.final_obs = {"vector": self.obs_vector[ended].copy(), "grid": self.obs_grid[ended].copy()}
        if len(ended) and auto_reset:
            self._reset(next_episode_seed(s.episode_seed[ended]), ended)
        return res

    @staticmethod
    def _real_actions(actions: object) -> np.ndarray:
        """``actions`` as an array of real numbers (integer or float), else ``ValueError``."""
        try:
            a = np.asarray(actions)
        except (TypeError, ValueError) as e:  # ragged nested lists
            raise ValueError(f"actions must be an array of real numbers: {e}") from None
        problem = non_real_kind(a)
        if problem is not None:
            raise ValueError(f"actions must be real numbers, got {problem}")
        return a

    def _check_actions(self, a: np.ndarray) -> np.ndarray:
        B, M = self.num_envs, self.M
        if a.shape != (B, M, 3):
            raise ValueError(f"actions must have shape ({B}, {M}, 3) or ({B}, {self.action_size}), got {a.shape}")
        a = np.array(a, dtype=np.float64, order="C")  # a copy in the kernels' layout, clipped below
        if not np.isfinite(a).all():
            raise ValueError("actions contain NaN or infinite values")
        R = np.array([self.layout.action_radius(m) for m in range(M)])
        a[:, :, 0] = np.clip(a[:, :, 0], 0.0, R)
        a[:, :, 1:] = np.clip(a[:, :, 1:], -math.pi, math.pi)
        return a

    # ------------------------------------------------------------------
    @property
    def views_differ(self) -> bool:
        """Whether the links may give the rescuers different views (``comms`` not the perfect
        world's, or drawn per episode): the views then carry the age of teammate data
        (:meth:`rescuer_view`)."""
        return self.channel is not None and links_differ(self.config)

    def controller_age(self) -> np.ndarray:
        """The ``age`` entry of the controller node's view in every env, ``(B, M)`` float32
        (:meth:`age_feature`); zeros where the views cannot differ (every teammate's data is fresh)."""
        if not self.views_differ:
            return np.zeros((self.num_envs, self.M), dtype=np.float32)
        return self.age_feature(self.channel.view_age[:, self.controller])

    def rescuer_view(self, m: int, index: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Copies of rescuer ``m``'s view in envs ``index`` (all by default): ``vector`` and
        ``grid`` laid out as the joint observation (its own data fresh, each teammate's as last
        received; spec section 9), and, when :attr:`views_differ`, ``age`` ``(len, M)`` float32,
        ``min(1, age / horizon)`` of each rescuer's data (0 for its own; the horizon of the
        observed time).  In the perfect world every view is the joint observation."""
        if isinstance(m, bool) or not isinstance(m, int | np.integer) or not 0 <= m < self.M:
            raise ValueError(f"rescuer index must be an integer in [0, {self.M}), got {m!r}")
        i = slice(None) if index is None else self._env_index(index, "index")
        ch = self.channel
        if ch is None:
            return {"vector": self.obs_vector[i].copy(), "grid": self.obs_grid[i].copy()}
        out = {"vector": ch.view_vector[i, m].copy(), "grid": ch.view_grid[i, m].copy()}
        if self.views_differ:
            out["age"] = self.age_feature(ch.view_age[i, m])
        return out

    def age_feature(self, age: np.ndarray) -> np.ndarray:
        """Ages in steps as the observation holds them, ``min(1, age / horizon)`` float32."""
        horizon = float(self.config.obs_time_horizon or self.config.max_steps)
        return np.minimum(1.0, age / horizon).astype(np.float32)

    def channel_stats(self, index: np.ndarray | None = None) -> dict[str, np.ndarray] | None:
        """The current episodes' link and sensing counts (``TeamChannel.episode_stats``), None in
        the perfect world."""
        if self.channel is None:
            return None
        return self.channel.episode_stats(slice(None) if index is None else self._env_index(index, "index"))

    def info(self, index: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Hidden truth for evaluation (copies), for envs ``index`` (all by default)."""
        return self._info(slice(None) if index is None else self._env_index(index, "index"))

    def _info(self, i: np.ndarray | slice) -> dict[str, np.ndarray]:
        s = self.state
        return {
            "t": s.t[i].copy(),
            "episode_seed": s.episode_seed[i].view(np.int64).copy(),  # int64 reading (check_seed)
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
            # the evacuee's memory of the rescuers (spec section 3, v2): (N, M, 2) cells, -1 never seen
            "evacuee_rescuer_memory": s.resc_memory_pos[i].copy(),
            "evacuee_rescuer_memory_step": s.resc_memory_step[i].copy(),
        }

    def global_state(self, index: np.ndarray | None = None) -> np.ndarray:
        """The global state of envs ``index`` (all by default), ``(len, S)`` float32: the true
        rescuers, evacuees and fire a centralized critic may see, laid out by
        :class:`fireevac.core.layout.StateLayout` (``self.state_layout``).  A view of the state
        arrays, no rule: it reads what the step wrote."""
        s, L = self.state, self.state_layout
        i = self._env_index(index, "index")
        n, M, N = len(i), self.M, self.N
        out = np.empty((n, L.size), dtype=np.float32)
        rs, cs = 1.0 / max(self.H - 1, 1), 1.0 / max(self.W - 1, 1)
        resc = np.empty((n, M, L.rescuer_stride), dtype=np.float32)
        resc[..., 0] = s.resc_pos[i, :, 0] * rs
        resc[..., 1] = s.resc_pos[i, :, 1] * cs
        resc[..., 2] = np.cos(s.resc_heading[i])
        resc[..., 3] = np.sin(s.resc_heading[i])
        resc[..., 4] = s.resc_escort[i] >= 0
        out[:, : L.evacuee_base] = resc.reshape(n, -1)
        ev = np.empty((n, N, L.evacuee_stride), dtype=np.float32)
        mode = s.mode[i]
        for k, name in enumerate(MODE_NAMES):  # the one-hot of the mode: self, guided, safe, casualty
            ev[..., STATE_EVACUEE_FIELDS.index(name)] = mode == k
        ev[..., 4] = s.evac_pos[i, :, 0] * rs
        ev[..., 5] = s.evac_pos[i, :, 1] * cs
        ev[..., 6] = np.cos(s.evac_heading[i])
        ev[..., 7] = np.sin(s.evac_heading[i])
        ev[..., 8] = s.panic[i]
        ev[..., 9] = s.goal[i, :, 0] * rs
        ev[..., 10] = s.goal[i, :, 1] * cs
        ev[..., 11] = s.in_view[i]
        out[:, L.evacuee_base : L.time_index] = ev.reshape(n, -1)
        horizon = float(self.config.obs_time_horizon or self.config.max_steps)
        out[:, L.time_index] = np.minimum(1.0, s.t[i] / horizon)
        out[:, L.grid_slice("burning")] = s.burning[i]
        out[:, L.grid_slice("seen_fire")] = s.seen_fire[i]
        return out

    def planned_paths(self, actions: np.ndarray, b: int = 0) -> tuple[list[np.ndarray], np.ndarray]:
        """The paths the rescuers of env ``b`` will follow in the next step with ``actions`` (as
        :meth:`step` takes them), computed by the step's own rules (``kernels.plan_paths``) without
        moving anyone: per rescuer its whole A* path, an ``(L, 2)`` array of the cells after its
        own (it moves up to its speed along it), and the ``(M, 2)`` cells they aim at (``-1`` for
        an escort that waits on its evacuee)."""
        b = self._env(b)
        a = self._real_actions(actions)
        a = self.split_joint(a) if a.ndim == 2 else self._check_actions(a)
        M, W = self.M, self.W
        paths = np.zeros((M, self.H * W + 1), dtype=np.int64)
        lengths, targets = np.zeros(M, dtype=np.int64), np.zeros(M, dtype=np.int64)
        K.plan_paths(b, a, self._chunk_states[0], self._chunk_params[0], self._chunk_tables[0], paths, lengths, targets)
        cells = [np.stack([p[:n] // W, p[:n] % W], axis=1) for p, n in zip(paths, lengths, strict=True)]
        aims = np.where(targets[:, None] >= 0, np.stack([targets // W, targets % W], axis=1), -1)
        return cells, aims

    def burning_grid(self, b: int = 0) -> np.ndarray:
        """(H, W) boolean map of the true fire in env ``b``."""
        return self.state.burning[self._env(b)].reshape(self.H, self.W)

    def fov_grid(self, b: int = 0) -> np.ndarray:
        """(M, H, W) fields of view of the rescuers in env ``b``."""
        return self.state.fov[self._env(b)].reshape(self.M, self.H, self.W)
