"""Behaviour cloning of the scripted team: a warm start for recurrent PPO (spec section 8).

PPO from scratch learns slowly on this task, while the scripted team
(:class:`fireevac.policies.scripted.ScriptedTeam`) wins most Env-I episodes.
This module fits the :class:`~fireevac.train.model.ActorCritic` to it:

1. **Collect.** A batched ``Sim(B)`` of the training distribution runs with
   ``auto_reset=True``; per step the shared observation, the pre-step done
   flag ``is_init``, the scripted team's action (physical units), the reward
   and the done flag are recorded as ``[B, T]`` arrays (env-major, so each row
   is one env's history and ``is_init`` marks the episode starts inside it).
   With DAgger rounds (``dagger_rounds > 0``) the current network drives the
   environments instead (the scripted team still labels every step: it reads
   only the observations and ``first`` flags, so it can follow any driver).
   For a network with ``model.scripted_hint`` the label is also its input, the
   scripted proposal (``fireevac.train.hint``): one scripted team labels the
   steps and its label is recorded as the hint.
2. **Cut into episodes.** Each row is split at its episode starts, so every
   training sequence starts at an ``is_init`` step and the LSTM starts it from
   zeros, exactly as in acting; minibatches are episodes of similar length
   padded to the longest (padding comes after the episode, so it never
   changes the outputs on real steps, and it is masked out of the losses).
3. **Fit.** The actor maximises the Tanh-Normal log-probability of the
   scripted action (clamped ``action_margin`` inside the bounds; angles are
   unwrapped to the representative nearest the current prediction, because
   ``theta = pi`` and ``-pi`` are the same heading but the far ends of the
   Tanh-Normal), plus an optional squared error of the deterministic action;
   the critic fits the discounted return (in PPO's ``reward_scale`` units) of
   the scripted episodes with the smooth-L1 loss of PPO, so fine-tuning starts
   with a sensible value function (not the privileged critic,
   ``model.privileged_critic``: the demonstrations hold no true state, so it
   starts learning in PPO, ``TrainConfig.critic_warmup_frames``).

The result is written in the trainer's checkpoint format
(:mod:`fireevac.train.checkpoint`), so ``load_policy(path, sim)``,
``fireevac evaluate --policy PATH`` and ``export_policy`` accept it.

It is the first stage of ``fireevac train`` (``TrainConfig.warm_start``);
``python -m fireevac.train.imitation --out PATH [--set key=value ...]`` runs
it alone: collects, fits, writes the checkpoint and evaluates it on Env-I
(``--set train.init_checkpoint=PATH`` starts the fit from that checkpoint's
weights and model sizes instead of random ones).
What it costs and how well the warm-started network does: docs/training.md,
"Imitation warm start" and "The shipped policy".
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict

from fireevac._version import __version__
from fireevac.config import ConfigError, SimConfig
from fireevac.core.layout import TERRAIN_CHANNELS
from fireevac.core.sim import Sim
from fireevac.policies.scripted import ScriptedTeam
from fireevac.rollout import Step, rollout
from fireevac.settings import parse_assignments
from fireevac.train.checkpoint import FORMAT, FORMAT_VERSION, atomic_torch_save, shapes_of
from fireevac.train.config import ImitationConfig, TrainConfig, configure_threads, make_optimizer, usable_threads
from fireevac.train.distribution import angle_difference, angle_dims
from fireevac.train.model import HINT, OBS_GRID, OBS_VECTOR, PREV_ACTION, ActorCritic
from fireevac.train.policy import TrainedTeam
from fireevac.world.maps import MapError, load_map


# ----------------------------------------------------------------------------
# collection
# ----------------------------------------------------------------------------
@dataclass
class Trajectories:
    """``[B, T]`` per-step records of B environments (env-major: row b is env b's history).

    ``grid`` holds only the dynamic channels (fields of view, fire seen); the static terrain
    channels, identical at every step of a map, are kept once in ``terrain``."""

    vector: np.ndarray
    """Observation vectors, float32 ``[B, T, V]``."""
    grid: np.ndarray
    """Dynamic grid channels, uint8 ``[B, T, C - 4, H, W]``."""
    terrain: np.ndarray
    """The static terrain channels, uint8 ``[4, H, W]``."""
    is_init: np.ndarray
    """True on the first observation of an episode (the pre-step done flag), bool ``[B, T]``."""
    action: np.ndarray
    """The scripted team's action for that observation, physical units, float32 ``[B, T, D]``."""
    prev_action: np.ndarray
    """The action the driver took at the step before (zero at an episode start): the network's
    ``prev_action`` input (spec section 8, v2), float32 ``[B, T, D]``."""
    reward: np.ndarray
    """Team reward of the step, float32 ``[B, T]``."""
    done: np.ndarray
    """The episode ended with this step, bool ``[B, T]``."""
    won: list[bool]
    """Per finished episode: the evacuee was intercepted (hidden truth, for logging only)."""
    hinted: bool = False
    """Recorded for a network with ``model.scripted_hint``: its input, the scripted proposal, is the label."""

    @property
    def frames(self) -> int:
        """Number of recorded steps."""
        return int(self.is_init.size)

    @property
    def hint(self) -> np.ndarray | None:
        """The scripted proposal the network reads (physical units, float32 ``[B, T, D]``; None unless
        ``hinted``): the label itself, since the proposal's scripted team labels the steps."""
        return self.action if self.hinted else None


def collect(
    sim_config: SimConfig,
    frames: int,
    num_envs: int,
    seed: int,
    *,
    map: str = "default",
    scenario: str = "default",
    driver: ActorCritic | None = None,
    beta: float = 1.0,
    deterministic: bool = False,
    hint: bool = False,
) -> Trajectories:
    """Run ``frames // num_envs`` auto-resetting steps of ``num_envs`` envs and record the scripted labels.

    The scripted team acts on every observation; the environments are driven by its actions, or
    (``driver`` given) by the network's (deterministic or sampled), except where a per-step draw
    below ``beta`` keeps the scripted action.  Episode seeds are ``seed, seed + 1, ...`` for the
    first episodes, then the core's successors of each finished one.  ``hint``: also record the
    scripted proposal a network with ``model.scripted_hint`` reads, which is the label itself (the
    proposal's scripted team labels the steps: one scripted team, one act per step)."""
    B, T = num_envs, max(1, frames // num_envs)
    sim = Sim(B, map=map, scenario=scenario, config=sim_config)
    team = ScriptedTeam(sim)
    learner = TrainedTeam(driver, sim, deterministic=deterministic, seed=seed) if driver is not None else None
    labelled = LabelledDriver(team, learner, beta, np.random.default_rng(seed))
    sim.reset(int(seed))
    C, H, W = sim.grid_channels, sim.H, sim.W
    out = Trajectories(
        vector=np.zeros((B, T, sim.vector_size), np.float32),
        grid=np.zeros((B, T, C - TERRAIN_CHANNELS, H, W), np.uint8),
        terrain=sim.obs_grid[0, :TERRAIN_CHANNELS].copy(),
        is_init=np.zeros((B, T), np.bool_),
        action=np.zeros((B, T, sim.action_size), np.float32),
        prev_action=np.zeros((B, T, sim.action_size), np.float32),
        reward=np.zeros((B, T), np.float32),
        done=np.zeros((B, T), np.bool_),
        won=[],
        hinted=hint,
    )

    def record(step: Step) -> None:
        t = step.index - 1
        out.vector[:, t] = step.obs["vector"]
        out.grid[:, t] = step.obs["grid"][:, TERRAIN_CHANNELS:]
        out.is_init[:, t] = step.first
        out.action[:, t] = labelled.label
        if t + 1 < T:
            ended = step.result.terminated | step.result.truncated
            out.prev_action[:, t + 1] = np.where(ended[:, None], 0.0, step.actions)
        out.reward[:, t] = step.result.reward
        out.done[step.result.final_index, t] = True
        out.won.extend(np.asarray(step.result.final_info["intercepted"]).any(-1).tolist())

    try:
        rollout(sim, labelled, auto_reset=True, max_steps=T, on_step=record)
    finally:
        if learner is not None:
            driver.train()
    return out


class LabelledDriver:
    """The collection's driver (a ``TeamPolicy``): the scripted team's action, or (with a learner)
    the network's except where a per-step draw below ``beta`` keeps the scripted one; the scripted
    action of the last step, the label, is kept in ``label``."""

    name = "labelled"

    def __init__(self, expert: ScriptedTeam, learner: TrainedTeam | None, beta: float, rng: np.random.Generator):
        self.expert, self.learner, self.beta, self.rng = expert, learner, beta, rng
        self.label = np.zeros(0, np.float32)

    def act(self, obs: dict[str, np.ndarray], first: np.ndarray) -> np.ndarray:
        self.label = np.asarray(self.expert.act(obs, first), np.float32)
        if self.learner is None:
            return self.label.copy()  # the Sim's to read; the label stays as recorded
        mine = self.learner.act(obs, first)
        keep = self.rng.random(len(first)) < self.beta
        return np.where(keep[:, None], self.label, mine).astype(np.float32)


# ----------------------------------------------------------------------------
# episodes
# ----------------------------------------------------------------------------
@dataclass
class Demonstrations:
    """Recorded steps cut into episodes: flat per-step arrays plus each episode's start and length.

    Every episode begins at an ``is_init`` step; one that was still running when its row ended is
    kept for the actor (it starts at an episode start) but masked out of the critic, whose return
    target would be unknown."""

    vector: torch.Tensor
    """Observation vectors, float32 ``[F, V]``."""
    grid: torch.Tensor
    """Dynamic grid channels, uint8 ``[F, C - 4, H, W]``."""
    terrain: torch.Tensor
    """Static terrain channels, uint8 ``[4, H, W]``."""
    action: torch.Tensor
    """Scripted actions, float32 ``[F, D]``."""
    prev_action: torch.Tensor
    """The driver's previous actions (zero at episode starts), float32 ``[F, D]``."""
    ret: torch.Tensor
    """Discounted return from each step (``reward_scale`` units), float32 ``[F]``."""
    start: torch.Tensor
    """Flat index of each episode's first step, int64 ``[E]``."""
    length: torch.Tensor
    """Steps of each episode, int64 ``[E]``."""
    complete: torch.Tensor
    """The episode ended inside the data (its returns are exact), bool ``[E]``."""
    hinted: bool = False
    """The network reads the scripted proposal, which is the label (``Trajectories.hinted``)."""

    @property
    def frames(self) -> int:
        """Number of steps."""
        return int(self.vector.shape[0])

    @property
    def hint(self) -> torch.Tensor | None:
        """The scripted proposals the network reads, float32 ``[F, D]`` (the labels); None unless ``hinted``."""
        return self.action if self.hinted else None

    @classmethod
    def from_trajectories(cls, traj: Trajectories, gamma: float, reward_scale: float) -> Demonstrations:
        """Cut each row of ``traj`` at its episode starts and compute the discounted returns."""
        B, T = traj.is_init.shape
        starts = traj.is_init.copy()
        starts[:, 0] = True
        flat_start = np.flatnonzero(starts.reshape(-1))
        ends = np.append(flat_start[1:], B * T)
        length = ends - flat_start
        done = traj.done.reshape(-1)
        complete = done[ends - 1]
        F = B * T
        r = traj.reward.reshape(-1).astype(np.float64) * reward_scale
        # the return restarts after each episode's last step (done, or the end of its row)
        last = done | np.append(starts.reshape(-1)[1:], True)
        ret = np.zeros(F, np.float64)
        acc = 0.0
        for i in range(F - 1, -1, -1):
            acc = r[i] + (0.0 if last[i] else gamma * acc)
            ret[i] = acc
        return cls(
            vector=torch.from_numpy(traj.vector.reshape(F, -1).copy()),
            grid=torch.from_numpy(traj.grid.reshape(F, *traj.grid.shape[2:]).copy()),
            terrain=torch.from_numpy(traj.terrain.copy()),
            action=torch.from_numpy(traj.action.reshape(F, -1).copy()),
            prev_action=torch.from_numpy(traj.prev_action.reshape(F, -1).copy()),
            ret=torch.from_numpy(ret.astype(np.float32)),
            start=torch.from_numpy(flat_start.astype(np.int64)),
            length=torch.from_numpy(length.astype(np.int64)),
            complete=torch.from_numpy(complete.astype(np.bool_)),
            hinted=traj.hinted,
        )

    def concat(self, other: Demonstrations) -> Demonstrations:
        """Both sets of episodes in one (the DAgger aggregate)."""
        if not torch.equal(self.terrain, other.terrain):
            raise ValueError("demonstrations of different maps cannot be joined")
        if self.hinted != other.hinted:
            raise ValueError("demonstrations with and without the scripted proposal cannot be joined")
        return Demonstrations(
            vector=torch.cat([self.vector, other.vector]),
            grid=torch.cat([self.grid, other.grid]),
            terrain=self.terrain,
            action=torch.cat([self.action, other.action]),
            prev_action=torch.cat([self.prev_action, other.prev_action]),
            ret=torch.cat([self.ret, other.ret]),
            start=torch.cat([self.start, other.start + self.frames]),
            length=torch.cat([self.length, other.length]),
            complete=torch.cat([self.complete, other.complete]),
            hinted=self.hinted,
        )

    def batches(self, batch_frames: int, gen: torch.Generator) -> list[torch.Tensor]:
        """Episode indices per minibatch: episodes sorted by length (random tie order), cut into groups
        of about ``batch_frames`` steps, in random order (little padding, varied composition)."""
        E = self.length.numel()
        noise = torch.rand(E, generator=gen)
        order = torch.argsort(self.length.double() + noise)
        groups: list[torch.Tensor] = []
        cur: list[int] = []
        n = 0
        for e in order.tolist():
            cur.append(e)
            n += int(self.length[e])
            if n >= batch_frames:
                groups.append(torch.tensor(cur))
                cur, n = [], 0
        if cur:
            groups.append(torch.tensor(cur))
        perm = torch.randperm(len(groups), generator=gen).tolist()
        return [groups[i] for i in perm]

    def padded(self, episodes: torch.Tensor) -> TensorDict:
        """``[n, L]`` TensorDict of the given episodes padded to the longest, with ``"mask"`` (real
        steps) and ``"critic_mask"`` (steps of complete episodes)."""
        start, length = self.start[episodes], self.length[episodes]
        n, L = episodes.numel(), int(length.max())
        offs = torch.arange(L)
        mask = offs[None, :] < length[:, None]
        idx = torch.where(mask, start[:, None] + offs[None, :], start[:, None])
        g = self.grid[idx]
        terrain = self.terrain.expand(n, L, *self.terrain.shape)
        grid = torch.cat([terrain, g], 2)
        is_init = torch.zeros(n, L, 1, dtype=torch.bool)
        is_init[:, 0] = True
        extra = {} if self.hint is None else {HINT: self.hint[idx]}
        return TensorDict(
            {
                **extra,
                OBS_VECTOR: self.vector[idx],
                OBS_GRID: grid,
                "is_init": is_init,
                PREV_ACTION: self.prev_action[idx],
                "target": self.action[idx],
                "ret": self.ret[idx],
                "mask": mask,
                "critic_mask": mask & self.complete[episodes][:, None],
            },
            batch_size=[n, L],
        )


# ----------------------------------------------------------------------------
# the losses
# ----------------------------------------------------------------------------
def _angle_dims(model: ActorCritic) -> torch.Tensor:
    """Action numbers that are angles (bounds -pi..pi): their ends are the same heading."""
    return angle_dims(model.action_low, model.action_high).to(model.action_low.dtype)


def logprob_targets(
    target: torch.Tensor,
    pred: torch.Tensor,
    angle: torch.Tensor,
    low: torch.Tensor,
    high: torch.Tensor,
    margin: float,
) -> torch.Tensor:
    """Scripted actions as log-probability targets: each angle (``angle`` True) moved by a multiple of
    2 pi to the representative nearest the prediction ``pred``, then every number clamped ``margin``
    of its range inside the bounds (where the Tanh-Normal's log-density is finite)."""
    target = torch.where(angle, pred + angle_difference(target, pred), target)
    m = margin * (high - low)
    return torch.minimum(torch.maximum(target, low + m), high - m)


def imitation_losses(model: ActorCritic, batch: TensorDict, cfg: ImitationConfig) -> dict[str, torch.Tensor]:
    """Masked actor and critic losses of one padded ``[n, L]`` minibatch (see module docstring)."""
    hint = [HINT] if batch.get(HINT, None) is not None else []  # the scripted proposal (model.scripted_hint)
    td = batch.select(OBS_VECTOR, OBS_GRID, "is_init", PREV_ACTION, *hint)
    dist = model.actor.get_dist(td)
    low, high = model.action_low, model.action_high
    span = high - low
    ang = _angle_dims(model)
    pred = dist.deterministic_sample
    target = logprob_targets(batch.get("target"), pred.detach(), ang.bool(), low, high, cfg.action_margin)
    mask = batch.get("mask").to(pred.dtype)
    n_steps = mask.sum().clamp_min(1.0)
    logp = dist.log_prob(target)
    nll = -(logp * mask).sum() / n_steps
    err = (pred - batch.get("target")) / (span / 2)
    wrapped = angle_difference(pred, batch.get("target")) / math.pi
    err = torch.where(ang.bool(), wrapped, err)
    mse = ((err**2).sum(-1) * mask).sum() / n_steps
    if model.reads_critic_state:  # the demonstrations hold no true state: the privileged critic learns in PPO
        critic = mse.new_zeros(())
    else:
        value = model.critic_head(td.get("embed")).squeeze(-1)
        cmask = batch.get("critic_mask").to(value.dtype)
        critic = (torch.nn.functional.smooth_l1_loss(value, batch.get("ret"), reduction="none") * cmask).sum()
        critic = critic / cmask.sum().clamp_min(1.0)
    loss = cfg.logprob_coef * nll + cfg.mse_coef * mse + cfg.critic_coef * critic
    scale = (dist.scale * mask.unsqueeze(-1)).sum() / (n_steps * pred.shape[-1])
    return {"loss": loss, "nll": nll, "mse": mse, "critic": critic, "scale": scale.detach()}


@torch.no_grad()
def evaluate_losses(model: ActorCritic, demos: Demonstrations, cfg: ImitationConfig) -> dict[str, float]:
    """Mean losses over all of ``demos`` (frame-weighted), without updating the model."""
    gen = torch.Generator().manual_seed(0)
    sums: dict[str, float] = {}
    total = 0
    for eps in demos.batches(cfg.batch_frames, gen):
        out = imitation_losses(model, demos.padded(eps), cfg)
        w = int(demos.length[eps].sum())
        total += w
        for k, v in out.items():
            sums[k] = sums.get(k, 0.0) + float(v) * w
    return {k: v / max(total, 1) for k, v in sums.items()}


def fit(
    model: ActorCritic,
    demos: Demonstrations,
    cfg: ImitationConfig,
    epochs: int,
    gen: torch.Generator,
    worlds: Sequence[tuple[ActorCritic, Demonstrations]] = (),
) -> dict[str, float]:
    """Adam on the imitation losses for ``epochs`` passes over ``demos``; returns the last epoch's means.

    ``worlds``: further (network, demonstrations) pairs of other maps, teams or crowds, whose networks
    share ``model``'s weights (:func:`fireevac.train.worlds.tie_weights`).  Their observations do not
    stack, so every gradient step sums the losses of one minibatch of each world (each world cut into as
    many minibatches as the run's, so an epoch is a pass over every world), weighted by its real steps."""
    model.train()
    optim = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    sets = [(model, demos, cfg.batch_frames)]
    for view, d in worlds:  # the same number of minibatches in every world
        sets.append((view, d, max(1, round(cfg.batch_frames * d.frames / max(demos.frames, 1)))))
    for view, _, _ in sets:
        view.train()
    n_batches = max(len(d.batches(bf, torch.Generator().manual_seed(0))) for _, d, bf in sets)
    total_steps = max(1, epochs * n_batches)
    step = 0
    last: dict[str, float] = {}
    for epoch in range(epochs):
        sums: dict[str, float] = {}
        count = 0
        groups = [d.batches(bf, gen) for _, d, bf in sets]
        for i in range(max(len(g) for g in groups)):
            frac = step / total_steps
            lr = cfg.lr_final + 0.5 * (cfg.lr - cfg.lr_final) * (1 + math.cos(math.pi * frac))
            for g in optim.param_groups:
                g["lr"] = lr
            if not worlds:
                out = imitation_losses(model, demos.padded(groups[0][i]), cfg)
            else:
                out = _world_losses(sets, groups, i, cfg)
            optim.zero_grad(set_to_none=True)
            out["loss"].backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.max_grad_norm)
            optim.step()
            step += 1
            count += 1
            for k, v in out.items():
                sums[k] = sums.get(k, 0.0) + float(v.detach())
            if cfg.log_every and step % cfg.log_every == 0:
                print(f"imitation: step {step}/{total_steps} " + _fmt(out), file=sys.stderr, flush=True)
        last = {k: v / max(count, 1) for k, v in sums.items()}
        if cfg.verbose:
            print(f"imitation: epoch {epoch + 1}/{epochs} " + _fmt(last), file=sys.stderr, flush=True)
    return last


def _world_losses(
    sets: list[tuple[ActorCritic, Demonstrations, int]], groups: list[list[torch.Tensor]], i: int, cfg: ImitationConfig
) -> dict[str, torch.Tensor]:
    """The losses of minibatch ``i`` of every world that has one, weighted by their real steps."""
    parts = [(view, d, g[i]) for (view, d, _), g in zip(sets, groups, strict=True) if i < len(g)]
    weights = [float(d.length[eps].sum()) for _, d, eps in parts]
    total = sum(weights)
    out: dict[str, torch.Tensor] = {}
    for (view, d, eps), w in zip(parts, weights, strict=True):
        for k, v in imitation_losses(view, d.padded(eps), cfg).items():
            out[k] = out[k] + v * (w / total) if k in out else v * (w / total)
    return out


def _fmt(d: dict[str, Any]) -> str:
    return " ".join(f"{k}={float(v):.4f}" for k, v in d.items())


# ----------------------------------------------------------------------------
# the warm start
# ----------------------------------------------------------------------------
@dataclass(frozen=True)
class ImitationWorld:
    """One more world of the warm start (an entry of ``TrainConfig.worlds``): its map, simulation and
    share of the frames."""

    map: str
    """Map name or path."""
    sim_config: SimConfig
    """Its simulation (team, crowd, ...)."""
    share: float
    """Its frames (and environments) per frame of the run's world: its ``num_envs`` over the run's, as in PPO."""
    scenario: str = "default"
    """Scenario name or path."""


WORLD_SEED_STRIDE = 104_729_000
"""World k's demonstration episodes are seeded from the run's collection seeds plus ``k`` times this:
a stream of their own, far from the run's world's seeds and from the evaluation's."""


def imitation_worlds(tcfg: TrainConfig) -> list[ImitationWorld]:
    """The warm start's further worlds: ``tcfg.worlds`` (the same as PPO's), each with its share of the
    frames, its ``num_envs`` over the run's (equal unless its ``num_envs`` says otherwise)."""
    from fireevac.train.worlds import world_settings

    out = []
    for entry in tcfg.worlds:
        map_, num_envs, sim_config = world_settings(tcfg, entry)
        out.append(ImitationWorld(map_, sim_config, num_envs / tcfg.num_envs, tcfg.scenario))
    return out


def _world_views(model: ActorCritic, worlds: Sequence[ImitationWorld]) -> list[ActorCritic]:
    """A network per world, built for its team and map, sharing every weight of ``model``; refuses a
    network whose weights do not fit every world (only the generalist's do)."""
    from fireevac.train.generalist_model import GeneralistActorCritic
    from fireevac.train.networks import build_actor_critic
    from fireevac.train.worlds import tie_weights

    if worlds and not isinstance(model, GeneralistActorCritic):
        raise ConfigError(
            "the imitation warm start over several worlds (worlds) needs model.architecture=generalist, the network "
            "whose weights fit every map, team and crowd",
            "model.architecture",
        )
    views = []
    for w in worlds:
        sim = Sim(1, map=w.map, scenario=w.scenario, config=w.sim_config)
        view = build_actor_critic(sim.layout, (sim.H, sim.W), dataclasses.replace(model.cfg))
        views.append(tie_weights(view, model))
    return views


def _scaled(frames: int, num_envs: int, share: float) -> tuple[int, int]:
    """A world's (frames, environments): the run's times its share, at least one step of one environment."""
    envs = max(1, round(num_envs * share))
    return max(envs, round(frames * share)), envs


def warm_start(
    model: ActorCritic,
    sim_config: SimConfig,
    cfg: ImitationConfig | None = None,
    worlds: Sequence[ImitationWorld] = (),
) -> dict[str, float]:
    """Fit ``model`` (in place) to the scripted team on ``sim_config``'s distribution; returns metrics.

    Collects ``cfg.frames`` scripted frames, fits ``cfg.epochs`` epochs, then runs
    ``cfg.dagger_rounds`` DAgger rounds.  Metrics: ``frames`` (all collected), ``episodes``,
    ``scripted_win_rate`` (of the scripted-driven episodes), ``dagger_win_rate`` (network-driven
    episodes of the last round, when any), the losses on all the data before (``initial_*``) and
    after the fit (``loss``, ``nll``, ``mse``, ``critic``, ``scale``: the mean Normal scale), the
    last epoch's running means (``train_*``), ``collect_time`` and ``wall_time`` (seconds).

    ``worlds`` (:func:`imitation_worlds`): more maps, teams and crowds, each collecting its share of
    the frames and of the environments of every collection (first fit and DAgger rounds) with its own
    seeds (:data:`WORLD_SEED_STRIDE`), driven in the DAgger rounds by a network built for it that shares
    ``model``'s weights; every gradient step sums a minibatch of each world (:func:`fit`).  Only the
    generalist fits every world (others: :class:`~fireevac.config.ConfigError`).  The win rates and
    episodes then pool the worlds.  No worlds: the warm start of one map, as it always was."""
    cfg = cfg or ImitationConfig()
    views = _world_views(model, worlds)
    t0 = time.perf_counter()
    threads = torch.get_num_threads()
    torch.set_num_threads(usable_threads(cfg.torch_threads))
    try:
        gen = torch.Generator().manual_seed(cfg.seed)
        base = cfg.seed_offset + cfg.seed * cfg.num_envs * 1000
        kw = {"map": cfg.map, "scenario": cfg.scenario, "hint": model.reads_hint}

        def collect_worlds(frames: int, seed: int, **driving: Any) -> list[Trajectories]:
            out = []
            for k, (w, view) in enumerate(zip(worlds, views, strict=True), start=1):
                f, n = _scaled(frames, cfg.num_envs, w.share)
                if driving:
                    driving["driver"] = view
                out.append(collect(w.sim_config, f, n, seed + k * WORLD_SEED_STRIDE, map=w.map, scenario=w.scenario,
                                   hint=model.reads_hint, **driving))  # fmt: skip
            return out

        if cfg.verbose:
            print(f"imitation: recording {cfg.frames} frames of the scripted team", file=sys.stderr, flush=True)
        traj = collect(sim_config, cfg.frames, cfg.num_envs, base, **kw)
        more = collect_worlds(cfg.frames, base)
        won = traj.won + [v for t in more for v in t.won]
        metrics: dict[str, float] = {"scripted_win_rate": float(np.mean(won)) if won else float("nan")}
        demos = Demonstrations.from_trajectories(traj, cfg.gamma, cfg.reward_scale)
        extra = [Demonstrations.from_trajectories(t, cfg.gamma, cfg.reward_scale) for t in more]
        frames = traj.frames + sum(t.frames for t in more)
        del traj, more
        metrics["collect_time"] = time.perf_counter() - t0
        before = _losses(model, demos, views, extra, cfg)
        metrics.update({f"initial_{k}": v for k, v in before.items()})
        last = fit(model, demos, cfg, cfg.epochs, gen, list(zip(views, extra, strict=True)))
        for r in range(cfg.dagger_rounds):
            seed = base + (r + 1) * cfg.num_envs * 100
            driving = {"beta": cfg.dagger_beta, "deterministic": cfg.dagger_deterministic}
            traj = collect(sim_config, cfg.dagger_frames, cfg.num_envs, seed, **kw, driver=model, **driving)
            more = collect_worlds(cfg.dagger_frames, seed, driver=None, **driving)
            won = traj.won + [v for t in more for v in t.won]
            metrics["dagger_win_rate"] = float(np.mean(won)) if won else float("nan")
            if cfg.verbose:
                print(f"imitation: dagger round {r + 1}/{cfg.dagger_rounds}: network-driven win rate "
                      f"{metrics['dagger_win_rate']:.3f}", file=sys.stderr, flush=True)  # fmt: skip
            frames += traj.frames + sum(t.frames for t in more)
            demos = demos.concat(Demonstrations.from_trajectories(traj, cfg.gamma, cfg.reward_scale))
            extra = [e.concat(Demonstrations.from_trajectories(t, cfg.gamma, cfg.reward_scale))
                     for e, t in zip(extra, more, strict=True)]  # fmt: skip
            del traj, more
            last = fit(model, demos, cfg, cfg.dagger_epochs, gen, list(zip(views, extra, strict=True)))
        metrics.update({f"train_{k}": v for k, v in last.items()})
        metrics.update(_losses(model, demos, views, extra, cfg))
        model.eval()
        episodes = demos.length.numel() + sum(e.length.numel() for e in extra)
        metrics.update(frames=float(frames), episodes=float(episodes))
        metrics["wall_time"] = time.perf_counter() - t0
        return metrics
    finally:
        torch.set_num_threads(threads)


def _losses(
    model: ActorCritic,
    demos: Demonstrations,
    views: Sequence[ActorCritic],
    extra: Sequence[Demonstrations],
    cfg: ImitationConfig,
) -> dict[str, float]:
    """:func:`evaluate_losses` over the run's world and every further one, frame-weighted."""
    out = evaluate_losses(model, demos, cfg)
    if not extra:
        return out
    parts = [(out, demos.frames)] + [(evaluate_losses(v, e, cfg), e.frames) for v, e in zip(views, extra, strict=True)]
    total = sum(n for _, n in parts)
    return {k: sum(p[k] * n for p, n in parts) / total for k in out}


def save_checkpoint(
    model: ActorCritic, train_config: Any, path: str | Path, metrics: dict[str, float] | None = None
) -> Path:
    """Write ``model`` as a checkpoint of the trainer's format (:class:`fireevac.train.ppo.Trainer`),
    with 0 PPO frames and a fresh optimizer state, plus the warm start's metrics under
    ``"imitation"``; ``train_config`` is the :class:`~fireevac.train.config.TrainConfig` whose
    ``model`` section built ``model``."""
    if dataclasses.asdict(train_config.model) != dataclasses.asdict(model.cfg):
        raise ConfigError("the training config's model section does not match the model being saved")
    ckpt = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "package_version": __version__,
        "torch_version": str(torch.__version__),
        "config": train_config.to_dict(),
        "frames": 0,
        "iteration": 0,
        "shapes": shapes_of(model.vector_size, model.grid_shape, model.action_size),
        "model": model.state_dict(),
        "optimizer": make_optimizer(train_config, model).state_dict(),
        "torch_rng": torch.get_rng_state(),
        "last_eval": {},
        "imitation": {k: float(v) for k, v in (metrics or {}).items()},
    }
    return atomic_torch_save(ckpt, path)


# ----------------------------------------------------------------------------
# command line: python -m fireevac.train.imitation --out PATH [--set key=value ...]
# ----------------------------------------------------------------------------
TRAIN_PREFIXES = ("model.", "sim.")
"""``--set`` keys with these prefixes go to the ``TrainConfig`` (``train.x`` as ``x``)."""


def parse_sets(items: list[str]) -> tuple[dict[str, Any], dict[str, Any]]:
    """``KEY=VALUE`` overrides (:func:`fireevac.settings.parse_assignments`) split into imitation settings
    and ``TrainConfig`` settings (``train.<key>``, ``model.<key>``, ``sim.<key>``)."""
    mine: dict[str, Any] = {}
    train: dict[str, Any] = {}
    for key, value in parse_assignments(items).items():
        if key.startswith("train."):
            train[key.removeprefix("train.")] = value
        elif key.startswith(TRAIN_PREFIXES):
            train[key] = value
        else:
            mine[key] = value
    return mine, train


def main(argv: list[str] | None = None) -> int:
    """Collect, fit, write the checkpoint, evaluate it on Env-I; prints a JSON summary."""
    from fireevac.train.worlds import refuse_held_out_maps

    p = argparse.ArgumentParser(prog="python -m fireevac.train.imitation", description=__doc__.split("\n")[0])
    p.add_argument("--out", required=True, help="checkpoint file to write")
    p.add_argument("--config", help="YAML training config (model sizes, sim overrides, map, scenario)")
    p.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE",
        help="ImitationConfig field, or train.<key> / model.<key> / sim.<key> of the training config",
    )  # fmt: skip
    p.add_argument("--eval-episodes", type=int, default=200, help="Env-I evaluation episodes (0: none)")
    p.add_argument("--eval-seed", type=int, default=0, help="first evaluation episode seed")
    args = p.parse_args(argv)
    try:
        mine, train_sets = parse_sets(args.set)
        tcfg = TrainConfig.from_yaml(args.config) if args.config else TrainConfig()
        tcfg = tcfg.with_overrides(train_sets)
        defaults = ImitationConfig(
            gamma=tcfg.gamma, reward_scale=tcfg.reward_scale, map=tcfg.map, scenario=tcfg.scenario,
            torch_threads=tcfg.torch_threads, verbose=True,
        )  # fmt: skip
        cfg = defaults.with_overrides(mine)
        load_map(cfg.map)  # a missing or broken map file: refused before any work
        refuse_held_out_maps(tcfg)
    except (ConfigError, MapError) as e:
        print(f"python -m fireevac.train.imitation: error: {e}", file=sys.stderr)
        return 2
    configure_threads(cfg.torch_threads, tcfg.sim_threads)
    torch.manual_seed(tcfg.seed)
    from fireevac.train.checkpoint import CheckpointError, load_checkpoint
    from fireevac.train.config import with_init_model
    from fireevac.train.networks import build_actor_critic, with_resolved_architecture

    init = None
    if tcfg.init_checkpoint:  # continue the fit from trained weights (DAgger on new worlds, say)
        try:
            init = load_checkpoint(tcfg.init_checkpoint)
        except CheckpointError as e:
            print(f"python -m fireevac.train.imitation: error: {e}", file=sys.stderr)
            return 2
        tcfg = with_init_model(tcfg, init)

    sim_config = tcfg.sim_config()  # the job's simulation, built once
    tcfg = with_resolved_architecture(tcfg, sim_config)  # the checkpoint records the network it holds
    sim = Sim(1, tcfg.map, tcfg.scenario, sim_config)
    model = build_actor_critic(sim.layout, (sim.H, sim.W), tcfg.model)
    if init is not None:
        model.load_state_dict(init["model"])
    metrics = warm_start(model, sim_config, cfg, imitation_worlds(tcfg))
    path = save_checkpoint(model, tcfg, args.out, metrics)
    summary: dict[str, Any] = {"checkpoint": str(path), "imitation": dataclasses.asdict(cfg), **metrics}
    if args.eval_episodes > 0:
        from fireevac.train.evaluation import Validation

        t0 = time.perf_counter()
        validation = Validation(sim_config, tcfg.map, tcfg.scenario, args.eval_episodes, args.eval_seed)
        summary["eval"] = validation.evaluate(model)
        summary["eval_time"] = time.perf_counter() - t0
    print(json.dumps(summary, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
