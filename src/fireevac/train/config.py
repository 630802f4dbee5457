"""Configuration of the trainer: ``TrainConfig`` (PPO, every hyperparameter with the paper's value
as default), ``ImitationConfig`` (its imitation warm start), their (de)serialisation, and the thread
and optimizer settings both stages apply.

Its own module so that PPO (:mod:`fireevac.train.ppo`), the warm start
(:mod:`fireevac.train.imitation`) and the loading of checkpoints
(:mod:`fireevac.train.policy`) all read the configuration without importing
one another.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
import yaml

from fireevac.config import SimConfig, build_config
from fireevac.core.layout import ACTION_COMPONENTS, RESCUER_KINDS
from fireevac.reading import ReadError, read_text
from fireevac.settings import (
    MAX_SEED,
    MAX_STEPS,
    MAX_WEIGHT,
    ConfigError,
    Range,
    apply,
    check_numbers,
    checked_items,
    declare_ranges,
    flatten,
    keyword_key,
    parse_assignments,
    read_yaml,
)
from fireevac.train.model import ActorCritic, ModelConfig
from fireevac.train.networks import ARCHITECTURES
from fireevac.train.recipes import RECIPES, recipe_settings

WARM_STARTS = ("imitation", "none")
"""Values of ``TrainConfig.warm_start``."""
COLLECTORS = ("local", "ray")
"""Values of ``TrainConfig.collector``."""
ENTROPY_ESTIMATES = ("sample", "normal")
"""Values of ``TrainConfig.entropy_estimate``."""
LEGACY_MODEL_SETTINGS: dict[str, Any] = {"previous_action": False, "architecture": "joint"}
"""Model settings added after checkpoints were first written, with the value that describes a checkpoint
written before them: no previous-action input (spec v2), the joint network (before ``model.architecture = "team"``)."""
TEAM_KEYS = ("rescuers", "n_evacuees")
"""Simulation settings that ``--set`` also takes without the ``sim.`` prefix (``--set rescuers=hlr,llr,llr
--set n_evacuees=4``, as in every command)."""
IMITATION_SHARED = ("seed", "gamma", "reward_scale", "map", "scenario", "torch_threads", "verbose")
"""Fields of the imitation section taken from the training config (see ``TrainConfig.imitation_config``)."""
_SHARED_AS = {"verbose": "progress"}
"""The training setting a shared imitation setting follows where the names differ."""


@dataclass
class ImitationConfig:
    """Everything a behaviour-cloning warm start depends on (``TrainConfig.imitation``, the first stage
    of ``fireevac train``).  With the default model sizes, 3 DAgger rounds gave a 78.5 % deterministic
    Env-I win rate (see :mod:`fireevac.train.imitation`); each round helped, hence 4 by default."""

    frames: int = 100_000
    """Scripted-team frames (env steps) collected for the first fit."""
    num_envs: int = 64
    """Environments simulated together while collecting (one batched ``Sim``)."""
    seed: int = 0
    """Seed of the episode draws, the network's minibatch order and the DAgger mixing."""
    seed_offset: int = 10_000_000
    """Collection episode seeds start at ``seed_offset + seed * num_envs * 1000``, far from the
    evaluation seeds (0.., 1_000_000..), so no evaluation episode is in the training data."""
    epochs: int = 15
    """Passes over the demonstrations of the first fit."""
    batch_frames: int = 1024
    """Real (unpadded) steps per gradient step; a minibatch is episodes of similar length."""
    lr: float = 1e-3
    """Adam learning rate of the fit."""
    lr_final: float = 1e-4
    """Learning rate at the end of each fit (cosine decay from ``lr``)."""
    max_grad_norm: float = 1.0
    """Clip the gradient norm to this."""
    action_margin: float = 1e-3
    """Scripted actions are clamped this fraction of the range inside the bounds before the
    log-probability (the Tanh-Normal's density is infinite at the bounds)."""
    logprob_coef: float = 0.2
    """Weight of the negative log-probability of the scripted action (per step, summed over the
    action numbers)."""
    mse_coef: float = 1.0
    """Weight of the squared error of the deterministic action, per action number in units of half
    its range (angles by their wrapped difference)."""
    critic_coef: float = 0.5
    """Weight of the critic's smooth-L1 loss on the discounted return."""
    gamma: float = 0.99
    """Discount of the critic's return targets (PPO's ``gamma``)."""
    reward_scale: float = 0.1
    """Multiplier of the rewards in the return targets (PPO's ``reward_scale``: the critic then
    predicts the values PPO sees)."""
    dagger_rounds: int = 8
    """DAgger rounds after the first fit: the network drives, the scripted team labels, the data is
    aggregated and the fit continues.  The network-driven win rate was still rising after 4 rounds
    with the v2 evacuee, so 8 (docs/training.md, "The shipped policy", has the series)."""
    dagger_frames: int = 50_000
    """Frames collected per DAgger round."""
    dagger_epochs: int = 5
    """Passes over the aggregated data after each DAgger round."""
    dagger_beta: float = 0.0
    """Probability that the scripted action, not the network's, drives an env in a DAgger step."""
    dagger_deterministic: bool = False
    """The network drives with its deterministic action in DAgger rounds (else it samples)."""
    map: str = "default"
    """Map name or path of the demonstrations (the training map)."""
    scenario: str = "default"
    """Scenario name or path of the demonstrations (training uses Env-I)."""
    torch_threads: int = 1
    """Threads PyTorch may use (the machine is shared)."""
    log_every: int = 0
    """Print the losses every this many gradient steps to stderr (0: once per epoch only if verbose)."""
    verbose: bool = False
    """Print one line per epoch to stderr."""

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Refuse non-finite and out-of-range numbers (the ranges declared below) and inconsistent
        values, with a message naming the key."""
        check_numbers(self, sep=".")
        _need(self.frames >= self.num_envs, "frames", f"frames ({self.frames}) must be >= num_envs ({self.num_envs})")
        _need(self.lr_final <= self.lr, "lr_final", f"lr_final ({self.lr_final}) must be <= lr ({self.lr})")
        _need(self.logprob_coef + self.mse_coef > 0, "logprob_coef", "logprob_coef or mse_coef must be > 0")
        _need(
            self.dagger_frames >= self.num_envs,
            "dagger_frames",
            f"dagger_frames ({self.dagger_frames}) must be >= num_envs ({self.num_envs})",
        )

    def with_overrides(self, items: Mapping[str, Any]) -> ImitationConfig:
        """A copy with the settings ``{key: value}`` applied (:func:`fireevac.settings.apply`)."""
        return apply(self, items, what="imitation setting")


@dataclass
class TrainConfig:
    """Everything a training run depends on.  Defaults are the paper's
    hyperparameters (Appendix A, Table "Hyperparameters (PPO)") where it
    gives one."""

    name: str = "fireevac_ppo"
    """Experiment name, first part of the run folder ``<name>__<seed>__<time>``."""
    seed: int = 1
    """Seed of the network initialisation, the sampling and the episode draws."""
    total_frames: int = 500_000
    """PPO environment steps to train for (one frame = one step of one environment; the imitation
    warm start's frames come on top)."""
    time_budget_s: float | None = None
    """Wall-clock seconds the run may take, from building its trainer to its final evaluation, the
    warm start and the periodic validations included: training stops before a batch that would leave
    too little time for that batch and the final evaluation (each estimated from the longest one so
    far), and the run's policy is its best validation checkpoint as always.  The schedules (the noise
    anneal, a linear learning rate) then run on the larger of the frame and the time fraction.  None:
    no budget, train for ``total_frames`` (which also ends a run with a budget)."""
    recipe: str | None = None
    """The shipped recipe the run started from (``fireevac train --recipe NAME``,
    :data:`fireevac.train.recipes.RECIPES`), recorded for its readers; None: none.  Setting it changes
    nothing else: ``--recipe`` applies the recipe's settings."""
    num_envs: int = 64
    """Environments simulated together (one batched ``Sim``); must divide frames_per_batch.  With 64, a
    batch is 16 steps of each env: TorchRL's per-step overhead is shared by twice as many frames as
    with 32 (collection 0.15 against 0.24 s per batch, docs/training.md)."""
    map: str = "default"
    """Map name or path (spec section 1)."""
    scenario: str = "default"
    """Scenario name or path: fire origins and start/safe pairs (spec section 6; training uses Env-I)."""
    sim: dict[str, Any] = field(default_factory=dict)
    """Overrides of the simulation config, as for ``SimConfig.from_kwargs`` (e.g. ``{"max_steps": 100}``)."""
    worlds: list[dict[str, Any]] = field(default_factory=list)
    """More worlds to train on, mixed into every batch (``fireevac.train.worlds``; of other maps, teams
    or crowds than the run's only with ``model.architecture = "generalist"``, whose weights fit every
    world; the other networks take worlds that differ in other settings, e.g. ``sensing`` and ``comms``):
    each a mapping of ``map`` (a
    name or path; default the run's), ``num_envs`` (default the run's) and ``sim`` (overrides on top of
    the run's ``sim``, e.g. ``{"rescuers": ["hlr", "llr", "llr"], "n_evacuees": 4}``).  A world collects
    its ``num_envs`` times the run's rollout length (``frames_per_batch / num_envs`` steps) frames per
    batch, and every gradient step takes the same share of each world's time slices.  The run's own
    ``map`` and ``sim`` are the first world, the only one evaluated.  Empty: one world."""
    frames_per_batch: int = 1024
    """Frames collected per PPO iteration (paper: 1024)."""
    sub_batch_size: int = 256
    """Frames per gradient step (paper: 256); made of sub_batch_size / seq_len time slices."""
    seq_len: int = 16
    """Length of the time slices of a sub-batch (the LSTM's training sequences); 0 means the whole
    per-env rollout (frames_per_batch / num_envs)."""
    num_epochs: int = 10
    """Passes over each batch (paper: 10)."""
    gamma: float = 0.99
    """Discount factor (paper: 0.99)."""
    gae_lambda: float = 0.95
    """GAE lambda (paper: 0.95)."""
    clip_epsilon: float = 0.2
    """PPO clip range (paper: 0.2)."""
    critic_coef: float = 0.5
    """Weight of the critic loss (paper: 0.5)."""
    loss_critic_type: str = "smooth_l1"
    """Critic loss: "smooth_l1" (paper), "l2" or "l1"."""
    entropy_coef: float = 0.005
    """Weight of the entropy bonus (paper: 0.005)."""
    residual_coef: float = 0.0
    """Weight of a penalty on the residual policy's moves away from the scripted team's proposal
    (``model.scripted_hint``): ``residual_coef * mean(sum of (loc - origin(proposal))^2)`` over the
    action numbers' pre-tanh locations, a Gaussian prior centred on the proposal (as a KL penalty
    toward a reference policy), so that a correction must earn its advantage.  0: none."""
    entropy_estimate: str = "sample"
    """The entropy the bonus rewards: "sample" (the paper's PPO, TorchRL's ``ClipPPOLoss``: the one-draw
    estimate of the squashed distribution's entropy, whose tanh Jacobian pulls every action's location
    toward the middle of its bounds) or "normal" (the pre-tanh Normal's entropy, a function of the scale
    alone: exploration without that pull, for a residual policy whose origin is the scripted team's
    proposal, ``model.scripted_hint``)."""
    lr: float = 3e-4
    """Adam learning rate (paper: 3e-4)."""
    lr_schedule: str = "constant"
    """"constant" (paper) or "linear" decay to zero over total_frames."""
    adam_betas: tuple[float, float] = (0.9, 0.99)
    """Adam betas (paper: (0.9, 0.99))."""
    adam_eps: float = 1e-8
    """Adam epsilon (paper: 1e-8)."""
    weight_decay: float = 0.0
    """Adam weight decay (paper: 0)."""
    max_grad_norm: float | None = 1.0
    """Clip the gradient norm to this (TorchRL's PPO recipe; the paper does not say); None disables."""
    normalize_advantage: bool = True
    """Standardise the advantages of each sub-batch (the paper does not say).  Without it the policy's
    entropy collapsed within 150k frames and the gradient norm grew past 100 (docs/training.md)."""
    target_kl: float | None = None
    """Stop a batch's epochs early once a sub-batch's KL divergence from the collecting policy (the k3
    estimator) exceeds 1.5 x this (SB3's ``target_kl``; the paper does not say; None: always ``num_epochs``).
    From scratch the per-update KL grew from 0.03 to 0.17 within 1 M frames (docs/training.md, "From
    scratch")."""
    noise_anneal_start: float | None = None
    """Beyond the paper: from this fraction of ``total_frames`` on, cap the pre-tanh scale of every action
    (``model.scale_max``) at a value that falls geometrically, batch by batch, from ``noise_anneal_from``
    to ``noise_anneal_to`` at ``total_frames``, so that the end of training tunes the policy with little
    action noise (its deterministic form, the median, is what the evaluation runs).  None: no cap, the
    paper's policy.  From scratch the sampled policy won 76 % of Env-I and its median 53 %
    (docs/training.md, "From scratch")."""
    noise_anneal_from: float = 1.0
    """The cap on the action scale when the noise anneal starts (1.0: the untrained network's scale)."""
    noise_anneal_to: float = 0.1
    """The cap on the action scale at ``total_frames`` (the noise anneal's end)."""
    recompute_advantage: bool = True
    """Recompute values and advantages with the current critic at each epoch (Algorithm 1)."""
    reward_scale: float = 0.1
    """Multiplier of the team reward seen by PPO (logged returns stay in the reward's own units): brings
    returns of about -25 to a few units, where the smooth-L1 critic loss is quadratic."""
    value_norm: bool = False
    """Value normalisation (beyond the paper; :mod:`fireevac.train.value_norm`): the critic learns each
    world's returns standardised by that world's running mean and std, and its outputs are mapped back
    before GAE.  Off: the critic regresses the returns themselves (the paper's PPO)."""
    value_norm_beta: float = 0.995
    """With ``value_norm``, the weight per batch of the running moments (debiased: the first batch sets
    them; about 1 / (1 - beta) batches are averaged)."""
    model: ModelConfig = field(default_factory=ModelConfig)
    """Network sizes."""
    warm_start: str = "imitation"
    """How a new run's network starts: "imitation" (beyond the paper: clone the scripted team by
    behaviour cloning and DAgger, ``fireevac.train.imitation``, settings in ``imitation``, then PPO)
    or "none" (random weights, the paper's PPO from scratch).  Ignored with ``init_checkpoint``."""
    imitation: ImitationConfig = field(default_factory=ImitationConfig)
    """Settings of the imitation warm start (``imitation.<field>``); its seed, gamma, reward_scale, map,
    scenario, torch_threads and verbose are taken from this config."""
    warm_start_lr: float | None = 5e-5
    """Adam learning rate of PPO after a warm start (imitation or ``init_checkpoint``); None uses
    ``lr``.  With the paper's 3e-4, PPO undid the warm start (Env-I 0.77 at the start, 0.68 after 150k
    frames; 0.80 at 5e-5, docs/training.md)."""
    critic_warmup_frames: int = 0
    """Frames, from the run's start, during which PPO trains the critic head alone: the loss is the critic's,
    and the trunk and the actor head keep their weights, so that a policy that is already good (a warm start,
    ``init_checkpoint``, the scripted hint) is not moved by the advantages of a critic still at random
    weights.  0: none (the paper's PPO)."""
    init_checkpoint: str | None = None
    """Start from the network weights of this checkpoint (e.g. one written by
    ``python -m fireevac.train.imitation``) with a fresh optimizer and frame count; its model sizes are
    used."""
    eval_interval: int = 50_000
    """Frames between two Env-I evaluations (0 disables; a final one always runs, and one after a warm
    start)."""
    eval_episodes: int = 500
    """Episodes per periodic evaluation (deterministic actions; about 4 s for 500 on 2 cores)."""
    eval_seed: int = 1_000_000
    """First episode seed of the evaluations: validation seeds, disjoint from the training draws in
    practice and from the seeds 0.. of ``fireevac evaluate`` and Table I."""
    select_best: bool = True
    """The run's policy (``policy.pt``) is its best-evaluated checkpoint (highest Env-I win rate on the
    validation seeds, kept up to date during the run) rather than the last one."""
    validate_worlds: bool = False
    """Every evaluation also runs each world of ``worlds`` (``world_eval_episodes`` Env-I episodes from
    ``eval_seed`` on its map, team and crowd), and ``select_best`` keeps the checkpoint with the highest
    ``worlds_score``: the mean, over the run's world and every other, of each one's win rate (rescued
    share with a crowd).  Off: only the run's own world is evaluated, as a run of one world."""
    world_eval_episodes: int = 50
    """Episodes per world of an evaluation with ``validate_worlds`` (the rescue condition alone: the other
    worlds need no policy-free reference runs)."""
    checkpoint_interval: int = 50_000
    """Frames between two checkpoints (0: none but the final one, which is always written)."""
    keep_checkpoints: int = 3
    """Periodic checkpoints kept in the run folder (older ones are deleted), at least 1."""
    torch_threads: int = 2
    """Threads PyTorch may use, at most the available cores (2 on the 2-core machine: docs/training.md,
    "Throughput")."""
    sim_threads: int = 2
    """Threads the Numba kernels of the simulation may use, at most the available cores (collection and
    updates alternate, so both phases can use every core)."""
    collector: str = "local"
    """Where experience is collected: "local" (in this process) or "ray" (``num_collectors`` Ray actors on
    this machine or a cluster feed this learner, ``fireevac.distributed.ray_collect``; needs the ray extra)."""
    num_collectors: int = 2
    """Ray actors collecting with collector=ray, one CPU each, each simulating num_envs / num_collectors of
    the environments (it must divide num_envs)."""
    ray_address: str | None = None
    """Ray cluster of the collectors with collector=ray: "auto" (the one started on this machine with ray
    start), HOST:PORT, or None: $RAY_ADDRESS if set, else a new local Ray on this machine's cores."""
    runs_dir: str = "runs"
    """Folder under which run folders are created."""
    progress: bool = True
    """Show a progress bar."""

    # -- validation and (de)serialisation ---------------------------------
    def __post_init__(self) -> None:
        for section, cls in (("model", ModelConfig), ("imitation", ImitationConfig)):
            if isinstance(getattr(self, section), Mapping):
                setattr(self, section, _section(cls, getattr(self, section), section))
        if isinstance(self.sim, Mapping):
            self.sim = _sim_settings(self.sim)
        if isinstance(self.adam_betas, list | tuple):
            self.adam_betas = tuple(float(b) if isinstance(b, int) and not isinstance(b, bool) else b
                                    for b in self.adam_betas)  # fmt: skip
        self.validate()

    def validate(self) -> None:
        """Refuse non-finite and out-of-range numbers (the ranges declared below, the model's and the imitation
        section's included), inconsistent values and a bad ``sim`` section, with a message naming the key."""
        _need(
            isinstance(self.adam_betas, tuple) and len(self.adam_betas) == 2,
            "adam_betas",
            f"adam_betas needs two values, got {self.adam_betas!r}",
        )
        for section, cls in (("model", ModelConfig), ("imitation", ImitationConfig)):
            given = getattr(self, section)
            _need(isinstance(given, cls), section, f"{section} must be a mapping of {cls.__name__} fields, got {given}")
        check_numbers(self, sep=".")
        T = self.frames_per_batch // self.num_envs
        L = self.seq_len or T
        _need(
            self.frames_per_batch % self.num_envs == 0,
            "frames_per_batch",
            f"frames_per_batch ({self.frames_per_batch}) must be a multiple of num_envs ({self.num_envs})",
        )
        _need(T % L == 0, "seq_len", f"seq_len ({self.seq_len}) must divide frames_per_batch / num_envs ({T})")
        _need(
            self.sub_batch_size % L == 0 and self.frames_per_batch % self.sub_batch_size == 0,
            "sub_batch_size",
            f"sub_batch_size ({self.sub_batch_size}) must be a multiple of seq_len ({L}) and divide "
            f"frames_per_batch ({self.frames_per_batch})",
        )
        for key, value, choices in (
            ("model.architecture", self.model.architecture, ARCHITECTURES),
            ("loss_critic_type", self.loss_critic_type, ("smooth_l1", "l2", "l1")),
            ("entropy_estimate", self.entropy_estimate, ENTROPY_ESTIMATES),
            ("lr_schedule", self.lr_schedule, ("constant", "linear")),
            ("warm_start", self.warm_start, WARM_STARTS),
            ("collector", self.collector, COLLECTORS),
        ):
            _need(value in choices, key, f"{key} must be one of {', '.join(choices)}, got {value!r}")
        _need(
            self.recipe is None or self.recipe in RECIPES,
            "recipe",
            f"recipe must be one of {', '.join(RECIPES)} or null, got {self.recipe!r}",
        )
        _need(
            self.noise_anneal_to <= self.noise_anneal_from,
            "noise_anneal_to",
            f"noise_anneal_to ({self.noise_anneal_to}) must be <= noise_anneal_from ({self.noise_anneal_from})",
        )
        _need(
            self.noise_anneal_to > self.model.scale_min,
            "noise_anneal_to",
            f"noise_anneal_to ({self.noise_anneal_to}) must be > model.scale_min ({self.model.scale_min})",
        )
        _need(
            self.noise_anneal_start is None or self.collector == "local",
            "noise_anneal_start",
            "noise_anneal_start needs collector=local (the Ray collectors receive the weights only, not the cap)",
        )
        if self.collector == "ray":
            _need(
                self.num_envs % self.num_collectors == 0,
                "num_collectors",
                f"num_collectors ({self.num_collectors}) must divide num_envs ({self.num_envs}): each Ray collector "
                "simulates the same number of environments",
            )
        self._check_sections()

    def _check_sections(self) -> None:
        """The part of :meth:`validate` that concerns the sections: the memory input and its team, the scripted
        hint and its network, the imitation section's shared keys and the ``sim`` section."""
        if self.model.memory and self.model.architecture not in ("joint", "generalist"):
            from fireevac.train.networks import resolve_architecture

            sim = self.sim_config()
            _need(
                resolve_architecture(self.model.architecture, sim.rescuers, sim.n_evacuees) == "joint",
                "model.memory",
                "model.memory is an input of the joint and the generalist network only (the joint one serves the "
                "default team: 1 HLR, 1 LLR, 1 evacuee); set model.memory=false or model.architecture=generalist "
                "for this team",
            )
        _need(
            not self.model.scripted_hint or self.model.architecture == "generalist",
            "model.scripted_hint",
            "model.scripted_hint (the scripted team's proposal as an input and the origin of a residual policy) is "
            "an input of the generalist network only; set model.architecture=generalist",
        )
        _need(
            not self.validate_worlds or bool(self.worlds),
            "validate_worlds",
            "validate_worlds evaluates each world of worlds, and this run has none: set worlds or "
            "validate_worlds=false",
        )
        _need(
            not self.model.pinned_actions or self.model.scripted_hint,
            "model.pinned_actions",
            "model.pinned_actions holds action numbers at the scripted team's proposal, and this network reads "
            "none: set model.scripted_hint=true (with model.architecture=generalist) or model.pinned_actions=[]",
        )
        known = [f"{kind}.{c}" for kind in RESCUER_KINDS for c in ACTION_COMPONENTS[kind]]
        unknown = [p for p in self.model.pinned_actions if p not in known]
        _need(
            not unknown,
            "model.pinned_actions",
            f"model.pinned_actions names {', '.join(map(repr, unknown))}, which is no action component; "
            f"the components are {', '.join(known)}",
        )
        _need(
            self.residual_coef == 0 or self.model.scripted_hint,
            "residual_coef",
            "residual_coef penalises a residual over the scripted team's proposal, and this network has none: "
            "set model.scripted_hint=true (with model.architecture=generalist) or residual_coef=0",
        )
        _need(
            not self.model.privileged_critic or self.model.architecture == "generalist",
            "model.privileged_critic",
            "model.privileged_critic (a critic that also reads a summary of the true state) is part of the "
            "generalist network only; set model.architecture=generalist",
        )
        if self.model.teammate_age:
            from fireevac.train.networks import resolve_architecture

            sim = self.sim_config()
            _need(
                resolve_architecture(self.model.architecture, sim.rescuers, sim.n_evacuees) == "joint"
                and self.collector == "local",
                "model.teammate_age",
                "model.teammate_age is an input of the joint network only (the default team: 1 HLR, 1 LLR, "
                "1 evacuee), collected by collector=local; set model.teammate_age=false",
            )
        if self.worlds:
            _need(
                isinstance(self.worlds, list) and self.collector == "local",
                "worlds",
                "worlds (a training distribution of several worlds) needs a list and collector=local",
            )
            from fireevac.train.worlds import world_settings

            run_team = (self.map, *_team(build_config(self.sim)))
            for entry in self.worlds:
                try:
                    map_, _, world_sim = world_settings(self, entry)
                except ValueError as e:
                    raise ConfigError(f"worlds: {e}", "worlds") from None
                _need(
                    self.model.architecture == "generalist" or (map_, *_team(world_sim)) == run_team,
                    "worlds",
                    f"worlds: a world of another map, team or crowd than the run's ({entry!r}) needs "
                    "model.architecture=generalist, the network whose weights fit every world; the others fit one "
                    "map and team (their worlds may differ in other settings, e.g. sensing and comms)",
                )
        _need(
            not (self.model.memory and self.warm_start == "imitation"),
            "model.memory",
            "model.memory is not supported by the imitation warm start; use it with warm_start=none",
        )
        plain = ImitationConfig()
        for name in IMITATION_SHARED:
            _need(
                getattr(self.imitation, name) == getattr(plain, name),
                f"imitation.{name}",
                f"imitation.{name} follows the training config's {_SHARED_AS.get(name, name)}; set that instead",
            )
        _need(isinstance(self.sim, dict), "sim", f"sim must be a mapping of simulation settings, got {self.sim!r}")
        try:
            self.sim_config()
        except ConfigError as e:
            raise e.within("sim.") from None

    @property
    def warm_started(self) -> bool:
        """Whether PPO starts from trained weights (an ``init_checkpoint`` or the imitation warm start)."""
        return bool(self.init_checkpoint) or self.warm_start == "imitation"

    @property
    def ppo_lr(self) -> float:
        """PPO's learning rate before any schedule: ``warm_start_lr`` after a warm start, else ``lr``."""
        if self.warm_started and self.warm_start_lr is not None:
            return self.warm_start_lr
        return self.lr

    def imitation_config(self) -> ImitationConfig:
        """The warm start's settings, with the shared ones (``IMITATION_SHARED``) taken from this config;
        ``verbose`` follows ``progress``."""
        shared = {name: getattr(self, _SHARED_AS.get(name, name)) for name in IMITATION_SHARED}
        return dataclasses.replace(self.imitation, **shared)

    @property
    def rollout_len(self) -> int:
        """Steps of each env per batch, T = frames_per_batch / num_envs."""
        return self.frames_per_batch // self.num_envs

    def sim_config(self) -> SimConfig:
        """The simulation config of the training environments."""
        return build_config(self.sim)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (YAML- and ``weights_only``-safe)."""
        d = dataclasses.asdict(self)
        d["adam_betas"] = list(self.adam_betas)
        d["model"] = {k: list(v) if isinstance(v, tuple) else v for k, v in d["model"].items()}
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> TrainConfig:
        """Inverse of :meth:`to_dict`, and the reader of a YAML file's (possibly partial) settings:
        :meth:`with_overrides` on the defaults."""
        if not isinstance(d, Mapping):
            raise ConfigError(f"expected a mapping of training settings, got {d!r}")
        return cls().with_overrides(d)

    @classmethod
    def from_checkpoint_config(cls, d: dict[str, Any]) -> TrainConfig:
        """The config a checkpoint (or run) was written with, from its stored ``config``: :meth:`from_dict`,
        and for each model setting it predates, the value of :data:`LEGACY_MODEL_SETTINGS` (the network it
        holds), not today's default."""
        sim = d.get("sim")  # checkpoints written before the dotted spelling hold fire__p_fire
        cfg = cls.from_dict({**d, "sim": {keyword_key(k): v for k, v in sim.items()}} if isinstance(sim, dict) else d)
        stored = d.get("model", {})
        legacy = {k: v for k, v in LEGACY_MODEL_SETTINGS.items() if k not in stored}
        return dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, **legacy)) if legacy else cfg

    @classmethod
    def from_yaml(cls, path: str | Path, base: TrainConfig | None = None) -> TrainConfig:
        """Load a YAML file of (possibly partial) settings, applied to ``base`` (a recipe's config; the
        defaults if None)."""
        path = Path(path)
        try:
            text = read_text(path, "training config")  # size and UTF-8 checked, errors naming the file
        except ReadError as e:
            raise ConfigError(str(e)) from None
        except OSError as e:
            raise ConfigError(f"cannot read training config {path}: {e.strerror or e}") from None
        data = read_yaml(text, f"training config {path}") or {}
        if not isinstance(data, dict):
            raise ConfigError(f"training config {path} must hold a mapping of settings, got {type(data).__name__}")
        return (base if base is not None else cls()).with_overrides(data)

    def to_yaml(self) -> str:
        """The resolved config as YAML."""
        return yaml.safe_dump(self.to_dict(), sort_keys=False)

    def with_overrides(self, items: Sequence[str] | Mapping[str, Any]) -> TrainConfig:
        """A copy with settings applied: ``KEY=VALUE`` items (``--set``, read by
        :func:`fireevac.settings.parse_assignments`) or a (nested) mapping of them.  Dotted keys reach
        the sections (``model.lstm_hidden``, ``imitation.epochs``, ``sim.llr.speed``); ``rescuers`` and
        ``n_evacuees`` (:data:`TEAM_KEYS`) stand for ``sim.rescuers`` and ``sim.n_evacuees``."""
        settings = dict(items) if isinstance(items, Mapping) else parse_assignments(items)
        settings = {f"sim.{k}" if k in TEAM_KEYS else k: v for k, v in settings.items()}
        return apply(self, settings, what="training setting")


def _section(cls: type, items: Mapping[str, Any], name: str) -> Any:
    """The section ``name`` of a training config given as a mapping."""
    try:
        return apply(cls(), items, what="training setting", prefix=f"{name}.")
    except ConfigError as e:
        raise e.within(f"{name}.") from None


def _sim_settings(items: Mapping[str, Any]) -> dict[str, Any]:
    """The ``sim`` section as dotted keys with checked values (tuples as lists, for YAML)."""
    try:
        checked = flatten(checked_items(SimConfig, flatten(items), what="simulation setting", prefix="sim."))
    except ConfigError as e:
        raise e.within("sim.") from None
    return {k: _plain(v) for k, v in checked.items()}


def _plain(value: Any) -> Any:
    return [_plain(v) for v in value] if isinstance(value, tuple | list) else value


def _need(cond: bool, key: str, message: str) -> None:
    """Refuse with ``message``, which starts with the setting ``key`` (so a section can prefix it)."""
    if not cond:
        raise ConfigError(message, key)


# ----------------------------------------------------------------------------
# the allowed values of every number (the walker: fireevac.settings.check_numbers)
# ----------------------------------------------------------------------------
MAX_FRAMES = 10**12
"""Largest frame count a setting may hold (``total_frames``, intervals): 30 years at 1,000 frames/s."""
MAX_BATCH = 2**24
"""Largest batch a setting may hold (frames per batch or per gradient step, sequence length)."""
MAX_ENVS = 65536
"""Largest number of environments simulated together."""
MAX_WIDTH = 65536
"""Largest width of a network layer."""
MAX_EPOCHS = 10**6
"""Largest number of passes over a batch or a data set."""
MAX_THREADS = 1024
"""Largest thread count (``usable_threads`` cuts a count to the cores anyway)."""

declare_ranges(
    TrainConfig,
    {
        "seed": Range(0, MAX_SEED, integer=True),
        "total_frames": Range(1, MAX_FRAMES, integer=True),
        "num_envs": Range(1, MAX_ENVS, integer=True),
        "frames_per_batch": Range(1, MAX_BATCH, integer=True),
        "sub_batch_size": Range(1, MAX_BATCH, integer=True),
        "seq_len": Range(0, MAX_BATCH, integer=True),
        "num_epochs": Range(1, MAX_EPOCHS, integer=True),
        "gamma": Range(0, 1, lo_open=True),
        "gae_lambda": Range(0, 1),
        "clip_epsilon": Range(0, 1, lo_open=True),
        "critic_coef": Range(0, MAX_WEIGHT),
        "entropy_coef": Range(0, MAX_WEIGHT),
        "residual_coef": Range(0, MAX_WEIGHT),
        "lr": Range(0, 1, lo_open=True),
        "adam_betas": Range(0, 1, hi_open=True),
        "adam_eps": Range(0, 1, lo_open=True),
        "weight_decay": Range(0, 1),
        "max_grad_norm": Range(0, MAX_WEIGHT, lo_open=True, optional=True),
        "reward_scale": Range(0, MAX_WEIGHT, lo_open=True),
        "value_norm_beta": Range(0, 1, hi_open=True),
        "target_kl": Range(0, MAX_WEIGHT, lo_open=True, optional=True),
        "noise_anneal_start": Range(0, 1, optional=True),
        "noise_anneal_from": Range(0, 100, lo_open=True),
        "noise_anneal_to": Range(0, 100, lo_open=True),
        "warm_start_lr": Range(0, 1, lo_open=True, optional=True),
        "critic_warmup_frames": Range(0, MAX_FRAMES, integer=True),
        "time_budget_s": Range(0, MAX_FRAMES, lo_open=True, optional=True),
        "eval_interval": Range(0, MAX_FRAMES, integer=True),
        "eval_episodes": Range(1, MAX_STEPS, integer=True),
        "world_eval_episodes": Range(1, MAX_STEPS, integer=True),
        "eval_seed": Range(0, MAX_SEED, integer=True),
        "checkpoint_interval": Range(0, MAX_FRAMES, integer=True),
        "keep_checkpoints": Range(1, 10**6, integer=True),
        "torch_threads": Range(1, MAX_THREADS, integer=True),
        "sim_threads": Range(1, MAX_THREADS, integer=True),
        "num_collectors": Range(1, MAX_ENVS, integer=True),
    },
)
declare_ranges(
    ModelConfig,
    {
        "cnn_channels": Range(1, 4096, integer=True),
        "cnn_kernels": Range(1, 512, integer=True),
        "cnn_strides": Range(1, 512, integer=True),
        "cnn_out": Range(1, MAX_WIDTH, integer=True),
        "vector_hidden": Range(1, MAX_WIDTH, integer=True),
        "lstm_hidden": Range(1, MAX_WIDTH, integer=True),
        "lstm_layers": Range(1, 64, integer=True),
        "head_hidden": Range(1, MAX_WIDTH, integer=True),
        "loc_bound": Range(0, 100, lo_open=True),
        "scale_min": Range(0, 1, lo_open=True),
        "scale_max": Range(0, 100, lo_open=True, optional=True),
        "init_scale": Range(0.01, 100, lo_open=True),
        "memory_horizon": Range(0, MAX_FRAMES, lo_open=True),
        "memory_spread": Range(0, 100),
        "crop_size": Range(1, 1025, integer=True),
        "global_pool": Range(1, 256, integer=True),
        "offset_scale": Range(0, 10**6, lo_open=True),
        "attention_heads": Range(1, MAX_WIDTH, integer=True),
        "hint_eps": Range(0, 0.5, lo_open=True, hi_open=True),
    },
)
declare_ranges(
    ImitationConfig,
    {
        "frames": Range(1, MAX_FRAMES, integer=True),
        "num_envs": Range(1, MAX_ENVS, integer=True),
        "seed": Range(0, MAX_SEED, integer=True),
        "seed_offset": Range(0, 2**62, integer=True),
        "epochs": Range(1, MAX_EPOCHS, integer=True),
        "batch_frames": Range(1, MAX_BATCH, integer=True),
        "lr": Range(0, 1, lo_open=True),
        "lr_final": Range(0, 1),
        "max_grad_norm": Range(0, MAX_WEIGHT, lo_open=True),
        "action_margin": Range(0, 0.5, lo_open=True, hi_open=True),
        "logprob_coef": Range(0, MAX_WEIGHT),
        "mse_coef": Range(0, MAX_WEIGHT),
        "critic_coef": Range(0, MAX_WEIGHT),
        "gamma": Range(0, 1, lo_open=True),
        "reward_scale": Range(0, MAX_WEIGHT, lo_open=True),
        "dagger_rounds": Range(0, 10**4, integer=True),
        "dagger_frames": Range(1, MAX_FRAMES, integer=True),
        "dagger_epochs": Range(1, MAX_EPOCHS, integer=True),
        "dagger_beta": Range(0, 1),
        "torch_threads": Range(1, MAX_THREADS, integer=True),
        "log_every": Range(0, MAX_STEPS, integer=True),
    },
)


# ----------------------------------------------------------------------------
# threads and optimizer
# ----------------------------------------------------------------------------
def usable_threads(n: int) -> int:
    """``n`` threads, but no more than the cores this process may run on (more only oversubscribes)."""
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cores = os.cpu_count() or 1
    return max(1, min(int(n), cores))


def configure_threads(torch_threads: int, sim_threads: int) -> None:
    """Thread counts of PyTorch and of the simulation's Numba kernels.

    Numba's default OpenMP layer and PyTorch's OpenMP pool interfere (after a
    parallel kernel, PyTorch ops ran on 2 threads again and up to 10x slower
    on the shared 2-core machine), so the workqueue layer is chosen when no
    parallel kernel has run yet, and PyTorch's count is re-applied before
    every iteration (see ``Trainer.iterate``).
    """
    import numba
    from numba.np.ufunc import parallel

    if not getattr(parallel, "_is_initialized", True):
        numba.config.THREADING_LAYER = "workqueue"
    numba.set_num_threads(max(1, min(usable_threads(sim_threads), numba.config.NUMBA_NUM_THREADS)))
    torch.set_num_threads(usable_threads(torch_threads))


def make_optimizer(cfg: TrainConfig, model: ActorCritic) -> torch.optim.Adam:
    """Adam with the paper's settings."""
    return torch.optim.Adam(
        model.parameters(),
        lr=cfg.ppo_lr,
        betas=cfg.adam_betas,
        eps=cfg.adam_eps,
        weight_decay=cfg.weight_decay,
        fused=True,
    )


RUN_LOCAL = ("name", "seed", "runs_dir", "progress", "recipe")
"""Settings that name, seed or display a run without making it another recipe's (``recipe`` included: runs
made before the recipes existed were given the same settings by ``--set``)."""


def recipe_differences(config: Mapping[str, Any], name: str) -> dict[str, tuple[Any, Any]]:
    """The dotted settings in which a run's ``config`` (its ``config.yaml`` as a dict) differs from recipe
    ``name``'s resolved config (the defaults and the recipe), as ``{key: (run's, recipe's)}``, but for
    :data:`RUN_LOCAL`; empty for a run of exactly the recipe.  A recipe's own setting that the config lacks
    differs (its value ``None``); other settings a config lacks (written before they existed) and settings
    the recipe leaves at "auto" (a run records what it resolved to) are not compared."""
    own = recipe_settings(name)
    want = _flat(TrainConfig().with_overrides(own).to_dict())
    got = _flat(config)
    out = {k: (None, want.get(k, v)) for k, v in own.items() if k not in RUN_LOCAL and k not in got}
    for k in want:
        if k in got and k.split(".")[0] not in RUN_LOCAL and want[k] != "auto" and got[k] != want[k]:
            out[k] = (got[k], want[k])
    return out


def _flat(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, Mapping) and v and k != "sim":
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = list(v) if isinstance(v, tuple) else v
    return out


def _team(sim: SimConfig) -> tuple[tuple[str, ...], int]:
    """The rescuer kinds and the number of evacuees of ``sim``: what sizes a network's weights."""
    return tuple(sim.rescuers), int(sim.n_evacuees)


def with_init_model(cfg: TrainConfig, init: dict[str, Any] | None = None) -> TrainConfig:
    """``cfg`` with the model sizes of its ``init_checkpoint`` (loaded unless given); ``model.teammate_age``
    set in ``cfg`` stays on over a checkpoint without it (its weights start at zero:
    :func:`fireevac.train.model.fit_age_input`), and so does ``model.privileged_critic`` (its critic head
    starts fresh: :func:`fireevac.train.model.fit_critic_input`); ``model.pinned_actions`` is ``cfg``'s."""
    if not cfg.init_checkpoint:
        return cfg
    from fireevac.train.checkpoint import load_checkpoint

    init = init if init is not None else load_checkpoint(cfg.init_checkpoint)
    model = TrainConfig.from_checkpoint_config(init["config"]).model
    if cfg.model.teammate_age and not model.teammate_age:
        model = dataclasses.replace(model, teammate_age=True)
    if cfg.model.privileged_critic and not model.privileged_critic:
        model = dataclasses.replace(model, privileged_critic=True)  # a fresh critic head (fit_critic_input)
    # not a weight: the run's own choice of the numbers PPO may move
    model = dataclasses.replace(model, pinned_actions=tuple(cfg.model.pinned_actions))
    return dataclasses.replace(cfg, model=model)
