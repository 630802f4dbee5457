"""Imperfect sensing and communication (spec section 9, v3): per-rescuer views of the team's data.

The kernels write the perfect world's shared observation (``Sim.obs_vector``, ``Sim.obs_grid``).
When ``config.sensing`` or the link settings of ``config.comms`` are not the perfect world's,
:class:`TeamChannel` turns it, for every env of a batch at once, into one view per rescuer:

1. **Sensing** (:meth:`TeamChannel._sense`): each rescuer reports an evacuee that is in its field
   of view on a cell it can see into with probability ``p_detect`` (times ``smoke_factor`` within
   ``smoke_radius`` of a burning cell), at its cell plus Gaussian ``position_noise`` (rounded,
   clamped to the map and moved to the nearest cell an evacuee may occupy); with probability
   ``p_false_alarm`` it also reports one evacuee that is not there, at a uniformly drawn cell of
   its view that it can see into and that holds no evacuee, with a uniform heading.  A false
   report takes the first evacuee record the rescuer did not fill itself (none free: it is
   dropped); it looks exactly like a true one.
2. **Messages**: each rescuer's message of a step holds its record (position, heading), its field
   of view, every fire cell it has seen so far itself and its evacuee reports.  Each directed link
   is a Gilbert-Elliott channel (good/bad state, per-state loss); a delivered message arrives
   ``delay`` steps late.  The episode starts with every rescuer holding the whole team's first
   data (the team is briefed together at its start cells); the first state of each link is drawn
   from the channel's stationary distribution.
3. **Views** (:meth:`TeamChannel._compose`): rescuer ``v``'s view holds its own data fresh and
   each teammate's as last received, and ``age[v, u]``, the steps since teammate ``u``'s data was
   produced (0 for its own).  An evacuee record is the freshest report of it (own first, then the
   teammates' by age, ties in team order); the fire map is the union of the own and the received
   fire maps.  The joint observation (``Sim.obs_vector``/``obs_grid``) becomes the controller's
   view.  With links that lose nothing, on time, every view is the shared observation.
4. **Commands** (:meth:`TeamChannel.commands`, centralized execution): the controller applies
   its own part at once; every other rescuer receives its part over the controller's link to it
   (the same channel state as the messages, its own loss draw), ``delay`` steps late, and repeats
   its last command when none arrives (at the start: stay and keep its heading).

Random numbers: two streams of their own per env (``STREAM_SENSING``, ``STREAM_COMMS`` of
:mod:`fireevac.core.rng`), seeded from the episode seed, each drawing a fixed count per step that
depends only on the team and crowd sizes (sensing: ``M * (3N + 3)``; the links: ``3 M^2`` per
step and ``2 M^2`` at the start), whatever the settings.  So the fire, the evacuees and the
scenario are those of the perfect run of the same seed, and two degraded runs share their
sensing and link draws (common random numbers across degradation levels).  The perfect world
does not build a ``TeamChannel`` and draws nothing.

Settings drawn per episode (``config.randomize``, :class:`fireevac.config.RandomizeConfig`): the
channel holds every setting of sensing and links per env (arrays of shape ``(B,)``); at each reset
an env whose settings are randomised draws its episode's values from a third stream of its own
(``STREAM_RANDOMIZE``, seeded from the episode seed; ``len(RANDOMIZED_SENSING) +
len(RANDOMIZED_COMMS) + 1`` uniforms per reset, whatever the ranges).  The rings of delayed
messages and commands hold ``max delay + 1`` steps and each env reads its own ``delay`` back.
"""

from __future__ import annotations

import math

import numpy as np

from fireevac.config import RANDOMIZED_COMMS, RANDOMIZED_SENSING, SimConfig
from fireevac.core.layout import EVACUEE_FIELDS, RESCUER_FIELDS, ObservationLayout
from fireevac.core.outcome import GUIDED, SELF
from fireevac.core.rng import STREAM_COMMS, STREAM_RANDOMIZE, STREAM_SENSING, derive_seeds, uniform_block
from fireevac.core.state import State, Tables

_NEVER = np.int64(2**62)
"""An age larger than any: sorts a missing report after every real one."""


def channels_active(cfg: SimConfig) -> bool:
    """Whether ``cfg`` degrades sensing or the links (or draws their settings per episode), so that
    the core builds per-rescuer views."""
    return not (cfg.sensing.perfect and cfg.comms.perfect) or cfg.randomize.active


def links_differ(cfg: SimConfig) -> bool:
    """Whether ``cfg``'s links may give the rescuers different views: link settings other than the
    perfect world's, or drawn per episode."""
    return not cfg.comms.perfect or cfg.randomize.comms


def controller_index(cfg: SimConfig) -> int:
    """Team index of the node that runs the centralized policy: ``comms.controller``, else the
    team's first HLR, else rescuer 0."""
    if cfg.comms.controller is not None:
        return int(cfg.comms.controller)
    return cfg.rescuers.index("hlr") if "hlr" in cfg.rescuers else 0


def nearest_cells(allowed: np.ndarray, ring_dr: np.ndarray, ring_dc: np.ndarray) -> np.ndarray:
    """For each cell of an H x W map (flat index), the flat index of the nearest ``allowed`` cell
    (offsets tried nearest first, ties by angle: ``ring_dr``/``ring_dc`` of the tables); the cell
    itself when nothing is allowed."""
    H, W = allowed.shape
    rows, cols = np.divmod(np.arange(H * W), W)
    out = np.full(H * W, -1, dtype=np.int64)
    flat = allowed.ravel()
    for dr, dc in zip(ring_dr, ring_dc, strict=True):
        todo = out < 0
        if not todo.any():
            break
        r, c = rows + dr, cols + dc
        inside = (r >= 0) & (r < H) & (c >= 0) & (c < W)
        cand = np.where(inside, r * W + c, 0)
        hit = todo & inside & flat[cand]
        out[hit] = cand[hit]
    return np.where(out < 0, np.arange(H * W), out)


class TeamChannel:
    """The sensing and the links of a batch of B envs (module docstring); built by ``Sim`` when
    :func:`channels_active`.  ``view_vector`` ``(B, M, V)``, ``view_grid`` ``(B, M, C, H, W)`` and
    ``view_age`` ``(B, M, M)`` (steps) hold the views the last reset or step produced."""

    def __init__(self, cfg: SimConfig, tables: Tables, layout: ObservationLayout, B: int, H: int, W: int):
        self.cfg, self.tables, self.layout = cfg, tables, layout
        self.sensing, self.comms = cfg.sensing, cfg.comms
        self.B, self.H, self.W = B, H, W
        self.M, self.N = M, N = layout.n_rescuers, layout.n_evacuees
        self.controller = controller_index(cfg)
        self.centralized = cfg.comms.execution == "centralized"
        cells = H * W
        rnd = cfg.randomize
        # every setting of sensing and links, per env (drawn at each reset when ``cfg.randomize`` says so)
        self.settings: dict[str, np.ndarray] = {}
        for name in RANDOMIZED_SENSING:
            self.settings[name] = np.full(B, float(getattr(cfg.sensing, name)), dtype=np.float64)
        for name in RANDOMIZED_COMMS:
            dtype = np.int64 if name == "delay" else np.float64
            self.settings[name] = np.full(B, getattr(cfg.comms, name), dtype=dtype)
        self.delay = self.settings["delay"]
        self.D = D = int(max(cfg.comms.delay, *(rnd.delay or (0,))))
        """The longest delay of any episode: the rings hold ``D + 1`` steps."""
        self.R = R = D + 1
        self.row_scale, self.col_scale = 1.0 / max(H - 1, 1), 1.0 / max(W - 1, 1)
        self.rng_sense = np.zeros(B, dtype=np.uint64)
        self.rng_comms = np.zeros(B, dtype=np.uint64)
        self.t = np.zeros(B, dtype=np.int64)
        self.own_fire = np.zeros((B, M, cells), dtype=np.bool_)
        self.link_bad = np.zeros((B, M, M), dtype=np.bool_)
        self.ring_rec = np.zeros((B, R, M, len(RESCUER_FIELDS)), dtype=np.float32)
        self.ring_fov = np.zeros((B, R, M, cells), dtype=np.bool_)
        self.ring_fire = np.zeros((B, R, M, cells), dtype=np.bool_)
        self.ring_det = np.zeros((B, R, M, N, len(EVACUEE_FIELDS)), dtype=np.float32)
        self.ring_ok = np.zeros((B, R, M, M), dtype=np.bool_)  # [sender, receiver]: delivered
        self.recv_rec = np.zeros((B, M, M, len(RESCUER_FIELDS)), dtype=np.float32)  # [receiver, sender]
        self.recv_fov = np.zeros((B, M, M, cells), dtype=np.bool_)
        self.recv_fire = np.zeros((B, M, M, cells), dtype=np.bool_)
        self.recv_det = np.zeros((B, M, M, N, len(EVACUEE_FIELDS)), dtype=np.float32)
        self.recv_step = np.zeros((B, M, M), dtype=np.int64)
        self.cmd_ring = np.zeros((B, R, M, 3), dtype=np.float64)
        self.cmd_ok_ring = np.zeros((B, R, M), dtype=np.bool_)
        self.cmd_ok_next = np.ones((B, M), dtype=np.bool_)
        self.last_cmd = np.zeros((B, M, 3), dtype=np.float64)
        self.view_vector = np.zeros((B, M, layout.vector_size), dtype=np.float32)
        self.view_grid = np.zeros((B, M, layout.grid_channels, H, W), dtype=np.uint8)
        self.view_age = np.zeros((B, M, M), dtype=np.int64)
        # the episode's counts for the evaluation (docs/model.md, section 10): messages between teammates
        # sent and delivered, the ages of teammate data summed over steps, commands sent and lost
        self.sent = np.zeros(B, dtype=np.int64)
        self.delivered = np.zeros(B, dtype=np.int64)
        self.age_sum = np.zeros(B, dtype=np.float64)
        self.age_count = np.zeros(B, dtype=np.int64)
        self.commands_sent = np.zeros(B, dtype=np.int64)
        self.commands_lost = np.zeros(B, dtype=np.int64)
        self.false_reports = np.zeros(B, dtype=np.int64)
        # the last step's losses, for replays: delivered[b, sender, receiver] of the messages sent
        self.last_ok = np.ones((B, M, M), dtype=np.bool_)
        self.last_cmd_ok = np.ones((B, M), dtype=np.bool_)
        self._nearest = None
        kinds, terrain = tables.kinds, tables.terrain.ravel()
        self._sees = tables.sees_into[kinds][:, terrain] if M else np.zeros((0, cells), dtype=np.bool_)  # (M, cells)

    # ------------------------------------------------------------------
    def stationary_bad(self, idx: np.ndarray) -> np.ndarray:
        """Share of the time a link of each env ``idx`` spends in the bad state, ``(n,)``."""
        gb, bg = self.settings["p_good_bad"][idx], self.settings["p_bad_good"][idx]
        switch = gb + bg
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(switch > 0, gb / np.where(switch > 0, switch, 1.0), 0.0)

    def _draw_settings(self, seeds: np.ndarray, idx: np.ndarray) -> None:
        """The sensing and link settings of the new episodes of envs ``idx`` (module docstring)."""
        rnd = self.cfg.randomize
        if not rnd.active:
            return
        names = (*RANDOMIZED_SENSING, *RANDOMIZED_COMMS)
        rng = derive_seeds(seeds, STREAM_RANDOMIZE)
        u = np.empty((len(idx), len(names) + 1), dtype=np.float64)
        uniform_block(rng, np.arange(len(idx)), u)
        keep = u[:, -1] < rnd.perfect_share
        for j, name in enumerate(names):
            span = getattr(rnd, name)
            if not span:
                continue
            lo, hi = span
            if name == "delay":
                value = np.minimum(lo + (u[:, j] * (hi - lo + 1)).astype(np.int64), hi)
                fixed = self.cfg.comms.delay
            else:
                value = lo + u[:, j] * (hi - lo)
                fixed = getattr(self.cfg.sensing if name in RANDOMIZED_SENSING else self.cfg.comms, name)
            self.settings[name][idx] = np.where(keep, fixed, value)

    def reset(self, S: State, seeds: np.ndarray, idx: np.ndarray, obs_vector: np.ndarray, obs_grid: np.ndarray) -> None:
        """New episodes in envs ``idx`` with episode ``seeds``: seed the streams, draw the links'
        first states, brief the team (every view holds everyone's first data) and write the views."""
        if len(idx) == 0:
            return
        seeds = np.ascontiguousarray(seeds, dtype=np.uint64)
        self._draw_settings(seeds, idx)
        self.rng_sense[idx] = derive_seeds(seeds, STREAM_SENSING)
        self.rng_comms[idx] = derive_seeds(seeds, STREAM_COMMS)
        M = self.M
        u = np.empty((len(idx), 2 * M * M), dtype=np.float64)
        uniform_block(self.rng_comms, idx, u)
        u = u.reshape(len(idx), 2, M, M)
        bad = u[:, 0] < self.stationary_bad(idx)[:, None, None]
        self.link_bad[idx] = bad
        self.cmd_ok_next[idx] = self._command_delivered(idx, bad, u[:, 1])
        self.t[idx] = 0
        self.own_fire[idx] = False
        self.last_cmd[idx] = 0.0
        self.last_cmd[idx, :, 2] = S.resc_heading[idx]
        self.cmd_ok_ring[idx] = False
        for name in ("sent", "delivered", "age_sum", "age_count", "commands_sent", "commands_lost", "false_reports"):
            getattr(self, name)[idx] = 0
        self.last_ok[idx] = True
        self.last_cmd_ok[idx] = True
        rec, fov, det = self._produce(S, idx, obs_vector, count=False)
        self.recv_rec[idx] = rec[:, None]
        self.recv_fov[idx] = fov[:, None]
        self.recv_fire[idx] = self.own_fire[idx][:, None]
        self.recv_det[idx] = det[:, None]
        self.recv_step[idx] = 0
        self._compose(idx, rec, fov, det, obs_vector, obs_grid)

    def observe(self, S: State, idx: np.ndarray, obs_vector: np.ndarray, obs_grid: np.ndarray) -> None:
        """After a step of envs ``idx``: sense, send this step's messages over the links, deliver
        those due now and write the views (the controller's into ``obs_vector``/``obs_grid``)."""
        if len(idx) == 0:
            return
        n, M, R = len(idx), self.M, self.R
        D = self.delay[idx]
        t = S.t[idx].astype(np.int64)
        self.t[idx] = t
        rec, fov, det = self._produce(S, idx, obs_vector, count=True)
        # the links: switch state, then lose (or not) this step's message and the next command
        u = np.empty((n, 3 * M * M), dtype=np.float64)
        uniform_block(self.rng_comms, idx, u)
        u = u.reshape(n, 3, M, M)
        c = {k: v[idx][:, None, None] for k, v in self.settings.items()}
        was_bad = self.link_bad[idx]
        bad = np.where(was_bad, u[:, 0] >= c["p_bad_good"], u[:, 0] < c["p_good_bad"])
        self.link_bad[idx] = bad
        ok = u[:, 1] >= np.where(bad, c["loss_bad"], c["loss_good"])
        eye = np.eye(M, dtype=np.bool_)
        ok |= eye
        self.last_ok[idx] = ok
        self.cmd_ok_next[idx] = self._command_delivered(idx, bad, u[:, 2])
        off = ~eye
        self.sent[idx] += M * (M - 1)
        self.delivered[idx] += (ok & off).sum(axis=(1, 2))
        # this step's messages wait in the ring; those produced D steps ago arrive now
        slot = t % R
        self.ring_rec[idx, slot] = rec
        self.ring_fov[idx, slot] = fov
        self.ring_fire[idx, slot] = self.own_fire[idx]
        self.ring_det[idx, slot] = det
        self.ring_ok[idx, slot] = ok
        produced = t - D
        due = (t - D) % R
        arrive = self.ring_ok[idx, due].transpose(0, 2, 1) & (produced >= 1)[:, None, None]  # [receiver, sender]
        sel = (slice(None), None)  # broadcast the senders' data over the receivers
        self.recv_rec[idx] = np.where(arrive[..., None], self.ring_rec[idx, due][sel], self.recv_rec[idx])
        self.recv_fov[idx] = np.where(arrive[..., None], self.ring_fov[idx, due][sel], self.recv_fov[idx])
        self.recv_fire[idx] = np.where(arrive[..., None], self.ring_fire[idx, due][sel], self.recv_fire[idx])
        self.recv_det[idx] = np.where(arrive[..., None, None], self.ring_det[idx, due][sel], self.recv_det[idx])
        self.recv_step[idx] = np.where(arrive, produced[:, None, None], self.recv_step[idx])
        self._compose(idx, rec, fov, det, obs_vector, obs_grid)
        age = self.view_age[idx]
        self.age_sum[idx] += (age * off).sum(axis=(1, 2))
        self.age_count[idx] += M * (M - 1)

    def _command_delivered(self, idx: np.ndarray, bad: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Whether the controller's next command reaches each rescuer of envs ``idx``, ``(n, M)``: its
        link to it in state ``bad`` and the loss uniforms ``u`` ``(n, M, M)``; the controller's own
        always does."""
        k = self.controller
        loss_bad, loss_good = self.settings["loss_bad"][idx][:, None], self.settings["loss_good"][idx][:, None]
        ok = u[:, k] >= np.where(bad[:, k], loss_bad, loss_good)
        ok[:, k] = True
        return ok

    def commands(self, S: State, actions: np.ndarray) -> np.ndarray:
        """The actions the rescuers carry out this step, ``(B, M, 3)``, from the controller's joint
        ``actions`` (centralized execution; module docstring).  Envs that are done keep their state."""
        if not self.centralized:
            return actions
        running = np.flatnonzero(~S.done)
        if len(running) == 0:
            return actions
        R, k = self.R, self.controller
        D = self.delay[running]
        t = S.t[running]
        slot = t % R
        self.cmd_ring[running, slot] = actions[running]
        self.cmd_ok_ring[running, slot] = self.cmd_ok_next[running]
        due = (t - D) % R
        arrived = self.cmd_ok_ring[running, due] & (t >= D)[:, None]
        out = actions.copy()
        applied = np.where(arrived[..., None], self.cmd_ring[running, due], self.last_cmd[running])
        applied[:, k] = actions[running, k]
        out[running] = applied
        self.last_cmd[running] = applied
        self.last_cmd_ok[running] = arrived
        self.last_cmd_ok[running, k] = True
        self.commands_sent[running] += self.M - 1
        self.commands_lost[running] += self.M - 1 - (np.delete(arrived, k, axis=1)).sum(axis=1)
        return out

    # ------------------------------------------------------------------
    def _produce(
        self, S: State, idx: np.ndarray, obs_vector: np.ndarray, count: bool
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Each rescuer's own data of this step: its record ``(n, M, 4)``, field of view
        ``(n, M, cells)`` and evacuee reports ``(n, M, N, 5)``; adds what it sees burning to its
        own fire map."""
        L, M = self.layout, self.M
        n = len(idx)
        rec = obs_vector[idx, L.rescuer_block].reshape(n, M, len(RESCUER_FIELDS))
        fov = S.fov[idx]
        self.own_fire[idx] |= fov & S.burning[idx][:, None, :]
        det = self._sense(S, idx, obs_vector, fov, count)
        return rec, fov, det

    def _sense(self, S: State, idx: np.ndarray, obs_vector: np.ndarray, fov: np.ndarray, count: bool) -> np.ndarray:
        """The evacuee reports of every rescuer, ``(n, M, N, 5)`` float32 records as the observation
        holds them (module docstring, step 1)."""
        L, M, N, H, W = self.layout, self.M, self.N, self.H, self.W
        sc = {k: self.settings[k][idx] for k in RANDOMIZED_SENSING}
        n = len(idx)
        u = np.empty((n, M * (3 * N + 3)), dtype=np.float64)
        uniform_block(self.rng_sense, idx, u)
        u = u.reshape(n, M, 3 * N + 3)
        truth = obs_vector[idx, L.evacuee_block].reshape(n, N, len(EVACUEE_FIELDS))
        pos = S.evac_pos[idx]  # (n, N, 2)
        cell = pos[..., 0] * W + pos[..., 1]  # (n, N)
        alive = (S.mode[idx] == SELF) | (S.mode[idx] == GUIDED)
        in_fov = np.take_along_axis(fov, np.broadcast_to(cell[:, None, :], (n, M, N)), axis=2)
        sees = self._sees[:, cell].transpose(1, 0, 2)  # (n, M, N)
        visible = in_fov & sees & alive[:, None, :]
        p = np.broadcast_to(sc["p_detect"][:, None], (n, N))
        if (sc["smoke_factor"] != 1.0).any():
            p = np.where(self._smoky(S.burning[idx], pos), p * sc["smoke_factor"][:, None], p)
        detected = visible & (u[..., :N] < p[:, None, :])
        det = np.where(detected[..., None], truth[:, None], np.float32(0.0)).astype(np.float32)
        noise = sc["position_noise"]
        if (noise > 0).any():
            sd = noise[:, None, None]
            rad = np.sqrt(-2.0 * np.log(1.0 - u[..., N : 2 * N]))
            ang = 2.0 * math.pi * u[..., 2 * N : 3 * N]
            r = np.clip(np.rint(pos[:, None, :, 0] + sd * rad * np.cos(ang)), 0, H - 1).astype(np.int64)
            c = np.clip(np.rint(pos[:, None, :, 1] + sd * rad * np.sin(ang)), 0, W - 1).astype(np.int64)
            near = self._nearest_evacuee_cells()[r * W + c]
            rr, cc = np.divmod(near, W)
            moved = detected & (sd > 0)  # an episode without noise keeps the true records
            det[..., 1] = np.where(moved, (rr * self.row_scale).astype(np.float32), det[..., 1])
            det[..., 2] = np.where(moved, (cc * self.col_scale).astype(np.float32), det[..., 2])
        if (sc["p_false_alarm"] > 0).any():
            self._false_alarms(S, idx, fov, detected, det, u[..., 3 * N :], count)
        return det

    def _smoky(self, burning: np.ndarray, pos: np.ndarray) -> np.ndarray:
        """Whether a burning cell lies within ``smoke_radius`` (Euclidean) of each evacuee, ``(n, N)``."""
        rows, cols = np.divmod(np.arange(self.H * self.W), self.W)
        r2 = float(self.sensing.smoke_radius) ** 2 + 1e-9
        out = np.zeros(pos.shape[:2], dtype=np.bool_)
        for j in range(pos.shape[1]):  # one evacuee at a time: (n, cells) distances
            d2 = (rows - pos[:, j, :1]) ** 2 + (cols - pos[:, j, 1:]) ** 2
            out[:, j] = (burning & (d2 <= r2)).any(axis=1)
        return out

    def _nearest_evacuee_cells(self) -> np.ndarray:
        if self._nearest is None:
            T = self.tables
            self._nearest = nearest_cells(T.acc_evac.reshape(self.H, self.W), T.ring_dr, T.ring_dc)
        return self._nearest

    def _false_alarms(
        self, S: State, idx: np.ndarray, fov: np.ndarray, detected: np.ndarray, det: np.ndarray, u: np.ndarray,
        count: bool,
    ) -> None:  # fmt: skip
        """Add each rescuer's false report (module docstring, step 1) to ``det`` in place."""
        n, W = len(idx), self.W
        occupied = np.zeros((n, self.H * W), dtype=np.bool_)
        pos = S.evac_pos[idx]
        np.put_along_axis(occupied, pos[..., 0] * W + pos[..., 1], True, axis=1)
        cand = fov & self._sees[None] & ~occupied[:, None, :]  # (n, M, cells)
        n_cand = cand.sum(axis=2)
        k = np.minimum((u[..., 1] * n_cand).astype(np.int64), np.maximum(n_cand - 1, 0))
        cell = np.argmax(np.cumsum(cand, axis=2) > k[..., None], axis=2)
        free = ~detected
        alarm = (u[..., 0] < self.settings["p_false_alarm"][idx][:, None]) & (n_cand > 0) & free.any(axis=2)
        slot = np.argmax(free, axis=2)
        heading = (2.0 * u[..., 2] - 1.0) * math.pi
        rr, cc = np.divmod(cell, W)
        record = np.stack(
            [np.ones_like(heading), rr * self.row_scale, cc * self.col_scale, np.cos(heading), np.sin(heading)], axis=-1
        ).astype(np.float32)
        b, m = np.nonzero(alarm)
        det[b, m, slot[b, m]] = record[b, m]
        if count:
            np.add.at(self.false_reports, idx[b], 1)

    def _compose(
        self, idx: np.ndarray, rec: np.ndarray, fov: np.ndarray, det: np.ndarray, obs_vector: np.ndarray,
        obs_grid: np.ndarray,
    ) -> None:  # fmt: skip
        """Write the views of envs ``idx`` (module docstring, step 3) and the controller's into the
        joint observation."""
        L, M, N = self.layout, self.M, self.N
        n, H, W = len(idx), self.H, self.W
        eye = np.eye(M, dtype=np.bool_)
        age = np.where(eye, 0, self.t[idx][:, None, None] - self.recv_step[idx])  # [viewer, teammate]
        self.view_age[idx] = age
        view_rec = np.where(eye[None, :, :, None], rec[:, None], self.recv_rec[idx])  # (n, V, U, 4)
        vec = obs_vector[idx][:, None, :].repeat(M, axis=1)
        vec[:, :, L.rescuer_block] = view_rec.reshape(n, M, -1)
        src = np.where(eye[None, :, :, None, None], det[:, None], self.recv_det[idx])  # (n, V, U, N, 5)
        valid = src[..., 0] > 0
        key = np.where(valid, age[..., None], _NEVER)  # (n, V, U, N)
        best = np.argmin(key, axis=2)  # the freshest report; ties: the first in team order
        chosen = np.take_along_axis(src, best[:, :, None, :, None], axis=2)[:, :, 0]  # (n, V, N, 5)
        chosen = np.where(valid.any(axis=2)[..., None], chosen, np.float32(0.0))
        vec[:, :, L.evacuee_block] = chosen.reshape(n, M, N * len(EVACUEE_FIELDS))
        self.view_vector[idx] = vec
        grid = obs_grid[idx][:, None].repeat(M, axis=1)  # terrain and time-free channels as the core wrote them
        view_fov = np.where(eye[None, :, :, None], fov[:, None], self.recv_fov[idx])  # (n, V, U, cells)
        grid[:, :, L.fov_channels] = view_fov.reshape(n, M, M, H, W)
        fire = self.own_fire[idx] | (self.recv_fire[idx] & ~eye[None, :, :, None]).any(axis=2)
        grid[:, :, L.fire_channel] = fire.reshape(n, M, H, W)
        self.view_grid[idx] = grid
        k = self.controller
        obs_vector[idx] = vec[:, k]
        obs_grid[idx] = grid[:, k]

    # ------------------------------------------------------------------
    def episode_stats(self, index: np.ndarray | slice = slice(None)) -> dict[str, np.ndarray]:
        """Per env (of ``index``), the current episode's link and sensing counts: ``delivery_rate``
        (teammate messages delivered / sent, NaN before any), ``mean_teammate_age`` (steps, the
        mean over steps and teammate pairs of the age of teammate data in the views, NaN before
        any), ``commands_lost`` and ``false_reports``."""
        with np.errstate(invalid="ignore", divide="ignore"):
            rate = np.where(self.sent[index] > 0, self.delivered[index] / np.maximum(self.sent[index], 1), np.nan)
            count = self.age_count[index]
            age = np.where(count > 0, self.age_sum[index] / np.maximum(count, 1), np.nan)
        return {
            "delivery_rate": rate,
            "mean_teammate_age": age,
            "messages_sent": self.sent[index].copy(),
            "messages_delivered": self.delivered[index].copy(),
            "commands_lost": self.commands_lost[index].copy(),
            "false_reports": self.false_reports[index].copy(),
        }
