"""Centralized recurrent PPO for the rescuer team (spec section 8, paper Appendix A, Algorithm 1).

Read top to bottom: the configuration (``TrainConfig``, every hyperparameter
with the paper's value as default), the builders, then ``train`` whose loop
has one banner per phase: collect, advantages, update, log, evaluate,
checkpoint.  The PPO pieces are TorchRL's: ``ClipPPOLoss`` (clipped
surrogate, smooth-L1 critic loss, entropy bonus), ``GAE``, and a
``ReplayBuffer`` that serves the sub-batches.  Sub-batches are whole time
slices ``[rows, seq_len]`` of the collected ``[B, T]`` trajectories, each
row starting from the LSTM state stored at its first step, so the LSTM is
trained on sequences.

As in Algorithm 1, the advantages are recomputed at the start of every
epoch with the current critic (one sequence pass over the batch).  The cut
at ``T_max`` is treated as terminal: the observation holds ``t / T_max``, so
the episode's end at ``T_max`` is part of the (observed) dynamics and its
value is zero.
"""

from __future__ import annotations

import csv
import dataclasses
import difflib
import math
import os
import sys
import time
import typing
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml
from tensordict import TensorDictBase
from torchrl.data import ReplayBuffer, TensorStorage
from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

import fireevac
from fireevac.config import ConfigError, SimConfig
from fireevac.train.checkpoint import (
    FORMAT,
    FORMAT_VERSION,
    POLICY_FILE,
    CheckpointError,
    atomic_torch_save,
    check_shapes,
    latest_checkpoint,
    load_checkpoint,
    prune_checkpoints,
    shapes_of,
)
from fireevac.train.collector import EpisodeStats, RolloutCollector
from fireevac.train.evaluation import evaluate_checkpoint
from fireevac.train.imitation import ImitationConfig
from fireevac.train.model import ActorCritic, ModelConfig
from fireevac.train.torchrl_env import FireEvacTorchEnv

# ----------------------------------------------------------------------------
# configuration
# ----------------------------------------------------------------------------
WARM_STARTS = ("imitation", "none")
"""Values of ``TrainConfig.warm_start``."""
IMITATION_SHARED = ("seed", "gamma", "reward_scale", "map", "scenario", "torch_threads", "verbose")
"""Fields of the imitation section taken from the training config (see ``TrainConfig.imitation_config``)."""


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
    recompute_advantage: bool = True
    """Recompute values and advantages with the current critic at each epoch (Algorithm 1)."""
    reward_scale: float = 0.1
    """Multiplier of the team reward seen by PPO (logged returns stay in the reward's own units): brings
    returns of about -25 to a few units, where the smooth-L1 critic loss is quadratic."""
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
    checkpoint_interval: int = 50_000
    """Frames between two checkpoints (a final one is always written)."""
    keep_checkpoints: int = 3
    """Periodic checkpoints kept in the run folder (older ones are deleted)."""
    torch_threads: int = 2
    """Threads PyTorch may use, at most the available cores (2: 1,217 against 1,012 frames/s with 1 on
    the 2-core development machine)."""
    sim_threads: int = 2
    """Threads the Numba kernels of the simulation may use, at most the available cores (collection and
    updates alternate, so both phases can use every core)."""
    runs_dir: str = "runs"
    """Folder under which run folders are created."""
    progress: bool = True
    """Show a progress bar."""

    # -- validation and (de)serialisation ---------------------------------
    def __post_init__(self) -> None:
        if isinstance(self.model, dict):
            self.model = _dataclass_from_dict(ModelConfig, self.model, "model.")
        if isinstance(self.imitation, dict):
            self.imitation = _dataclass_from_dict(ImitationConfig, self.imitation, "imitation.")
        self.adam_betas = tuple(float(b) for b in self.adam_betas)
        self.validate()

    def validate(self) -> None:
        """Refuse inconsistent values with a message naming the key."""

        def need(cond: bool, msg: str) -> None:
            if not cond:
                raise ConfigError(msg)

        need(self.total_frames >= 1, "total_frames must be >= 1")
        need(self.num_envs >= 1, "num_envs must be >= 1")
        need(self.frames_per_batch % self.num_envs == 0, "frames_per_batch must be a multiple of num_envs")
        T = self.frames_per_batch // self.num_envs
        L = self.seq_len or T
        need(L >= 1 and T % L == 0, f"seq_len ({self.seq_len}) must divide frames_per_batch / num_envs ({T})")
        need(
            self.sub_batch_size % L == 0 and self.frames_per_batch % self.sub_batch_size == 0,
            f"sub_batch_size ({self.sub_batch_size}) must be a multiple of seq_len ({L}) and divide "
            f"frames_per_batch ({self.frames_per_batch})",
        )
        need(self.num_epochs >= 1, "num_epochs must be >= 1")
        need(0 < self.gamma <= 1 and 0 <= self.gae_lambda <= 1, "gamma must lie in (0, 1], gae_lambda in [0, 1]")
        need(self.clip_epsilon > 0, "clip_epsilon must be > 0")
        need(self.loss_critic_type in ("smooth_l1", "l2", "l1"), "loss_critic_type must be smooth_l1, l2 or l1")
        need(self.lr > 0, "lr must be > 0")
        need(self.lr_schedule in ("constant", "linear"), "lr_schedule must be 'constant' or 'linear'")
        need(len(self.adam_betas) == 2, "adam_betas needs two values")
        need(self.reward_scale > 0, "reward_scale must be > 0")
        need(self.eval_episodes >= 1, "eval_episodes must be >= 1")
        need(self.torch_threads >= 1 and self.sim_threads >= 1, "thread counts must be >= 1")
        need(self.max_grad_norm is None or self.max_grad_norm > 0, "max_grad_norm must be > 0 or null")
        need(self.warm_start in WARM_STARTS, f"warm_start must be one of {', '.join(WARM_STARTS)}")
        need(self.warm_start_lr is None or self.warm_start_lr > 0, "warm_start_lr must be > 0 or null")
        plain = ImitationConfig()
        for name in IMITATION_SHARED:
            need(
                getattr(self.imitation, name) == getattr(plain, name),
                f"imitation.{name} follows the training config's {name}; set that instead",
            )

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
        shared = {name: getattr(self, "progress" if name == "verbose" else name) for name in IMITATION_SHARED}
        return dataclasses.replace(self.imitation, **shared)

    @property
    def rollout_len(self) -> int:
        """Steps of each env per batch, T = frames_per_batch / num_envs."""
        return self.frames_per_batch // self.num_envs

    def sim_config(self) -> SimConfig:
        """The simulation config of the training environments."""
        return SimConfig.from_kwargs(**self.sim)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (YAML- and ``weights_only``-safe)."""
        d = dataclasses.asdict(self)
        d["adam_betas"] = list(self.adam_betas)
        d["model"] = {k: list(v) if isinstance(v, tuple) else v for k, v in d["model"].items()}
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        """Inverse of :meth:`to_dict`; unknown keys are refused."""
        return _dataclass_from_dict(cls, d, "")

    @classmethod
    def from_yaml(cls, path: str | Path) -> TrainConfig:
        """Load a YAML file of (possibly partial) settings."""
        path = Path(path)
        try:
            data = yaml.safe_load(path.read_text()) or {}
        except (OSError, yaml.YAMLError) as e:
            raise ConfigError(f"cannot read training config {path}: {e}") from None
        if not isinstance(data, dict):
            raise ConfigError(f"training config {path} must hold a mapping of settings, got {type(data).__name__}")
        return cls.from_dict(data)

    def to_yaml(self) -> str:
        """The resolved config as YAML."""
        return yaml.safe_dump(self.to_dict(), sort_keys=False)

    def with_overrides(self, items: list[str]) -> TrainConfig:
        """Apply ``key=value`` overrides (values parsed as YAML; ``model.x`` and ``sim.x`` reach nested keys)."""
        d = self.to_dict()
        for item in items:
            if "=" not in item:
                raise ConfigError(f"--set expects key=value, got {item!r}")
            key, raw = item.split("=", 1)
            key = key.strip()
            value = yaml.safe_load(raw) if raw.strip() else ""
            parts = key.split(".")
            if len(parts) == 1:
                _check_key(key, d.keys(), "")
                d[key] = value
            elif len(parts) == 2 and parts[0] in ("model", "imitation"):
                _check_key(parts[1], d[parts[0]].keys(), parts[0] + ".")
                d[parts[0]][parts[1]] = value
            elif len(parts) == 2 and parts[0] == "sim":
                SimConfig.from_kwargs(**{parts[1]: value})  # validates the key
                d["sim"][parts[1]] = value
            else:
                raise ConfigError(
                    f"unknown configuration key {key!r} (nested keys: model.<field>, imitation.<field>, sim.<field>)"
                )
        return TrainConfig.from_dict(d)


def _check_key(key: str, valid: typing.Iterable[str], prefix: str) -> None:
    valid = list(valid)
    if key not in valid:
        close = difflib.get_close_matches(key, valid, n=3)
        hint = f"; did you mean {', '.join(prefix + c for c in close)}?" if close else ""
        raise ConfigError(f"unknown training setting {prefix + key!r}{hint}")


def _coerce(key: str, value: Any, hint: Any) -> Any:
    """Numbers given as strings (YAML reads ``5e-5`` as one) become the field's type."""
    text = str(hint)
    if isinstance(value, str) and value not in ("", "null", "None"):
        try:
            if text in ("float", "float | None", "<class 'float'>"):
                return float(value)
            if text in ("int", "<class 'int'>"):
                return int(value)
        except ValueError:
            raise ConfigError(f"setting {key!r} needs a number, got {value!r}") from None
    if text in ("float", "<class 'float'>") and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    return value


def _dataclass_from_dict(cls: type, d: dict[str, Any], prefix: str) -> Any:
    names = {f.name: f for f in fields(cls)}
    for k in d:
        _check_key(k, names, prefix)
    kwargs = {}
    hints = typing.get_type_hints(cls)
    for k, v in d.items():
        if isinstance(v, list) and "tuple" in str(hints[k]):
            v = tuple(v)
        kwargs[k] = _coerce(prefix + k, v, hints[k])
    try:
        return cls(**kwargs)
    except TypeError as e:
        raise ConfigError(f"bad training config: {e}") from None


# ----------------------------------------------------------------------------
# builders
# ----------------------------------------------------------------------------
def make_env(cfg: TrainConfig, seed: int | None = None) -> FireEvacTorchEnv:
    """The batched TorchRL environment of the training distribution (Env-I)."""
    return FireEvacTorchEnv(cfg.num_envs, cfg.map, cfg.scenario, cfg.sim_config(), seed=seed)


def make_model(cfg: TrainConfig, env: FireEvacTorchEnv) -> ActorCritic:
    """The actor-critic sized for ``env``'s observations and actions."""
    sim = env.sim
    return ActorCritic(sim.vector_size, (sim.grid_channels, sim.H, sim.W), sim.action_low, sim.action_high, cfg.model)


def make_loss(cfg: TrainConfig, model: ActorCritic) -> ClipPPOLoss:
    """TorchRL's clipped PPO loss; the critic reuses the trunk output of the actor pass (see ``ActorCritic``)."""
    return ClipPPOLoss(
        model.actor,
        model.critic,
        clip_epsilon=cfg.clip_epsilon,
        entropy_bonus=cfg.entropy_coef > 0,
        entropy_coeff=cfg.entropy_coef,
        critic_coeff=cfg.critic_coef,
        loss_critic_type=cfg.loss_critic_type,
        normalize_advantage=cfg.normalize_advantage,
        functional=False,
    )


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


@torch.no_grad()
def compute_values(model: ActorCritic, batch: TensorDictBase) -> None:
    """Write ``state_value`` and ``("next", "state_value")`` of a ``[B, T + 1]``
    batch with the current critic (one sequence pass; zero after a done)."""
    seq = batch.select("observation", "is_init", "recurrent_state_h", "recurrent_state_c")
    model.trunk(seq)
    v = model.critic_head(seq.get("embed"))
    done = batch.get(("next", "done"))[:, :-1]
    batch.get("state_value")[:] = v
    batch.get(("next", "state_value"))[:, :-1] = torch.where(done, torch.zeros_like(v[:, 1:]), v[:, 1:])


def _iteration_values(batch: TensorDictBase) -> TensorDictBase:
    """Values of the collection pass, shifted into ``("next", "state_value")``."""
    v = batch.get("state_value")
    nv = torch.zeros_like(v)
    done = batch.get(("next", "done"))[:, :-1]
    nv[:, :-1] = torch.where(done, torch.zeros_like(v[:, 1:]), v[:, 1:])
    batch.set(("next", "state_value"), nv)
    return batch


def with_init_model(cfg: TrainConfig, init: dict[str, Any] | None = None) -> TrainConfig:
    """``cfg`` with the model sizes of its ``init_checkpoint`` (loaded unless given)."""
    if not cfg.init_checkpoint:
        return cfg
    init = init if init is not None else load_checkpoint(cfg.init_checkpoint)
    return dataclasses.replace(cfg, model=TrainConfig.from_dict(init["config"]).model)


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


class Trainer:
    """One training run: environment, model, PPO blocks, logs, checkpoints."""

    def __init__(self, cfg: TrainConfig, run_dir: str | Path, resume: dict[str, Any] | None = None):
        self.cfg, self.run_dir = cfg, Path(run_dir)
        configure_threads(cfg.torch_threads, cfg.sim_threads)
        self.frames = int(resume["frames"]) if resume else 0
        self.iteration = int(resume.get("iteration", 0)) if resume else 0
        run_seed = cfg.seed + 7919 * self.iteration
        torch.manual_seed(run_seed)
        init = None
        if cfg.init_checkpoint and not resume:
            init = load_checkpoint(cfg.init_checkpoint)
            cfg = self.cfg = with_init_model(cfg, init)
        self.env = make_env(cfg, seed=run_seed)
        self.model = make_model(cfg, self.env)
        if init is not None:
            check_shapes(init, shapes_of(self.model.vector_size, self.model.grid_shape, self.model.action_size))
            self.model.load_state_dict(init["model"])
        self.shapes = shapes_of(self.model.vector_size, self.model.grid_shape, self.model.action_size)
        self.loss = make_loss(cfg, self.model)
        self.gae = GAE(gamma=cfg.gamma, lmbda=cfg.gae_lambda, value_network=None, average_gae=False)
        self.optim = make_optimizer(cfg, self.model)
        if resume:
            check_shapes(resume, self.shapes)
            self.model.load_state_dict(resume["model"])
            self.optim.load_state_dict(resume["optimizer"])
            if "torch_rng" in resume:
                torch.set_rng_state(resume["torch_rng"])
        self.collector = RolloutCollector(self.env, self.model, cfg.frames_per_batch)
        L = cfg.seq_len or cfg.rollout_len
        self.seq_len = L
        self.rows = cfg.frames_per_batch // L
        self.sub_rows = cfg.sub_batch_size // L
        self.run_dir.mkdir(parents=True, exist_ok=True)
        (self.run_dir / "config.yaml").write_text(cfg.to_yaml())
        from torch.utils.tensorboard import SummaryWriter

        self.writer = SummaryWriter(str(self.run_dir))
        self._csv_path = self.run_dir / "scalars.csv"
        new_csv = not self._csv_path.exists()
        self._csv = open(self._csv_path, "a", newline="")  # noqa: SIM115 - closed in close()
        self._csv_writer = csv.writer(self._csv)
        if new_csv:
            self._csv_writer.writerow(["frames", "wall_time", "tag", "value"])
        self.last_eval: dict[str, float] = {}
        self.best: dict[str, float] = dict(resume.get("best", {})) if resume else {}
        self.recent_win: list[float] = []
        self.needs_warm_start = resume is None and not cfg.init_checkpoint and cfg.warm_start == "imitation"
        self.warm_start_metrics: dict[str, float] = dict(resume.get("imitation", {})) if resume else {}

    # -- logging ------------------------------------------------------------
    def log(self, tag: str, value: float) -> None:
        """One scalar to TensorBoard and to ``scalars.csv``."""
        if value is None or not math.isfinite(value):
            return
        self.writer.add_scalar(tag, value, self.frames)
        self._csv_writer.writerow([self.frames, f"{time.time():.3f}", tag, f"{value:.6g}"])

    # -- checkpoints --------------------------------------------------------
    def checkpoint(self) -> Path:
        """Write ``checkpoints/ckpt_<frames>.pt`` atomically and prune old ones."""
        ckpt = {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "package_version": fireevac.__version__,
            "torch_version": str(torch.__version__),
            "config": self.cfg.to_dict(),
            "frames": self.frames,
            "iteration": self.iteration,
            "shapes": self.shapes,
            "model": self.model.state_dict(),
            "optimizer": self.optim.state_dict(),
            "torch_rng": torch.get_rng_state(),
            "last_eval": dict(self.last_eval),
            "best": dict(self.best),
            "imitation": dict(self.warm_start_metrics),
        }
        path = atomic_torch_save(ckpt, self.run_dir / "checkpoints" / f"ckpt_{self.frames:010d}.pt")
        prune_checkpoints(self.run_dir, self.cfg.keep_checkpoints)
        return path

    # -- evaluation ---------------------------------------------------------
    def evaluate(self, path: Path | None = None, strict: bool = True) -> dict[str, float]:
        """Env-I metrics of the checkpoint ``path`` (written now if None) through the evaluation harness.
        With ``strict=False`` a failing evaluation is reported on stderr and training goes on."""
        if path is None:
            path = self.checkpoint()
        cfg = self.cfg
        try:
            res = evaluate_checkpoint(
                path, base=cfg.sim_config(), map=cfg.map, scenario=cfg.scenario, episodes=cfg.eval_episodes,
                seed=cfg.eval_seed,
            )  # fmt: skip
        except Exception as e:
            if strict:
                raise
            print(f"fireevac train: warning: evaluation at {self.frames} frames failed: {e!r}", file=sys.stderr)
            return {}
        for k, v in res.items():
            if k != "episodes":
                self.log(f"eval/{k}", v)
        self.last_eval = res
        win = res.get("win_rate")
        if self.cfg.select_best and win is not None and win > self.best.get("win_rate", -1.0):
            self.best = {"win_rate": float(win), "frames": float(self.frames)}
            self.export(path)
        return res

    @property
    def policy_path(self) -> Path:
        """``<run>/policy.pt``: the run's policy (the best-evaluated checkpoint with ``select_best``)."""
        return self.run_dir / POLICY_FILE

    def export(self, checkpoint: Path) -> Path:
        """Write ``checkpoint`` as the run's policy file (no optimizer state, see ``export_policy``)."""
        from fireevac.train.policy import export_policy

        return export_policy(checkpoint, self.policy_path, last_eval=self.last_eval)

    # -- the imitation warm start ---------------------------------------------
    def warm_up(self) -> dict[str, float]:
        """Fit the network to the scripted team (``fireevac.train.imitation.warm_start``) and log its
        metrics under ``imitation/``."""
        from fireevac.train.imitation import warm_start

        if self.cfg.progress:
            print("fireevac train: imitation warm start (behaviour cloning + DAgger from the scripted team)",
                  file=sys.stderr, flush=True)  # fmt: skip
        metrics = warm_start(self.model, self.cfg.sim_config(), self.cfg.imitation_config())
        self.model.train()
        self.warm_start_metrics = {k: float(v) for k, v in metrics.items()}
        for k, v in self.warm_start_metrics.items():
            self.log(f"imitation/{k}", v)
        self.needs_warm_start = False
        return self.warm_start_metrics

    # -- one PPO iteration --------------------------------------------------
    def _lr(self) -> float:
        if self.cfg.lr_schedule == "linear":
            return self.cfg.ppo_lr * max(0.0, 1.0 - self.frames / self.cfg.total_frames)
        return self.cfg.ppo_lr

    def iterate(self) -> tuple[EpisodeStats, dict[str, float]]:
        """Collect one batch and run the PPO epochs on it."""
        cfg, model = self.cfg, self.model
        if torch.get_num_threads() != usable_threads(cfg.torch_threads):
            torch.set_num_threads(usable_threads(cfg.torch_threads))
        # ---- collect --------------------------------------------------------
        batch, stats = self.collector.collect()
        batch.get(("next", "reward")).mul_(cfg.reward_scale)
        _iteration_values(batch)
        self.frames += cfg.frames_per_batch
        for g in self.optim.param_groups:
            g["lr"] = self._lr()
        sums: dict[str, float] = {}
        n = 0
        B, T, L = cfg.num_envs, cfg.rollout_len, self.seq_len
        for epoch in range(cfg.num_epochs):
            # ---- advantages (GAE over the time dimension of [B, T]) -------------
            if cfg.recompute_advantage and epoch > 0:
                compute_values(model, batch)
            data = batch[:, :-1]
            self.gae(data)
            if epoch == 0:
                # the time slices of the batch, copied once; a replay buffer over them (no copy)
                rows = data.select(*LOSS_INPUTS).reshape(B, T // L, L).reshape(self.rows, L).contiguous()
                buffer = ReplayBuffer(
                    storage=TensorStorage(rows),
                    sampler=SamplerWithoutReplacement(drop_last=True),
                    batch_size=self.sub_rows,
                )
            else:
                # only the advantages and targets change from one epoch to the next
                for key in ("advantage", "value_target"):
                    rows.get(key).copy_(data.get(key).reshape(self.rows, L, -1))
            # ---- update ---------------------------------------------------------
            for _ in range(self.rows // self.sub_rows):
                sub = buffer.sample()
                out = self.loss(sub)
                loss = out["loss_objective"] + out["loss_critic"]
                if "loss_entropy" in out:
                    loss = loss + out["loss_entropy"]
                self.optim.zero_grad(set_to_none=True)
                loss.backward()
                if cfg.max_grad_norm is not None:
                    gn = torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.max_grad_norm)
                    sums["grad_norm"] = sums.get("grad_norm", 0.0) + float(gn)
                self.optim.step()
                for k in LOSS_LOGS:
                    if k in out:
                        sums[k] = sums.get(k, 0.0) + float(out[k].detach().float().mean())
                n += 1
        self.iteration += 1
        losses = {k: v / max(n, 1) for k, v in sums.items()}
        return stats, losses

    # -- the loop -----------------------------------------------------------
    def train(self) -> dict[str, float]:
        """Warm start (when configured), then PPO until ``total_frames``; writes ``policy.pt`` and
        returns the final evaluation plus ``policy_win_rate`` / ``policy_frames`` of the run's policy."""
        cfg = self.cfg
        bar = None
        if self.needs_warm_start:
            self.warm_up()
        if self.frames == 0 and cfg.warm_started:
            # the starting point is a policy already: checkpoint and evaluate it at 0 PPO frames
            self.evaluate(self.checkpoint(), strict=False)
            if cfg.progress and "win_rate" in self.last_eval:
                print(f"fireevac train: the starting policy wins {self.last_eval['win_rate']:.3f} of the Env-I "
                      "evaluation episodes", file=sys.stderr, flush=True)  # fmt: skip
        if cfg.progress:
            from tqdm import tqdm

            bar = tqdm(total=cfg.total_frames, initial=self.frames, unit="frames", dynamic_ncols=True)
        next_eval = _next_multiple(self.frames, cfg.eval_interval)
        next_ckpt = _next_multiple(self.frames, cfg.checkpoint_interval)
        t0, f0 = time.perf_counter(), self.frames
        try:
            while self.frames < cfg.total_frames:
                tb = time.perf_counter()
                stats, losses = self.iterate()
                dt = time.perf_counter() - tb
                # ---- log ------------------------------------------------------------
                summ = stats.summary()
                for k, v in summ.items():
                    self.log(f"charts/{k}", v)
                for k, v in losses.items():
                    self.log(f"losses/{k}", v)
                self.log("charts/SPS", cfg.frames_per_batch / dt)
                self.log("charts/learning_rate", self.optim.param_groups[0]["lr"])
                if "win_rate" in summ:
                    self.recent_win = (self.recent_win + [summ["win_rate"]])[-20:]
                # ---- checkpoint and evaluate ----------------------------------------
                path = None
                if cfg.checkpoint_interval and self.frames >= next_ckpt and self.frames < cfg.total_frames:
                    path = self.checkpoint()
                    next_ckpt = _next_multiple(self.frames, cfg.checkpoint_interval)
                if cfg.eval_interval and self.frames >= next_eval and self.frames < cfg.total_frames:
                    self.evaluate(path, strict=False)
                    next_eval = _next_multiple(self.frames, cfg.eval_interval)
                self._csv.flush()
                if bar is not None:
                    sps = (self.frames - f0) / max(time.perf_counter() - t0, 1e-9)
                    post = {"SPS": f"{sps:.0f}"}
                    if self.recent_win:
                        post["win"] = f"{np.mean(self.recent_win):.2f}"
                    if "win_rate" in self.last_eval:
                        post["eval_win"] = f"{self.last_eval['win_rate']:.2f}"
                    bar.set_postfix(post, refresh=False)
                    bar.update(cfg.frames_per_batch)
            path = self.checkpoint()
            final = self.evaluate(path)
            path = self.checkpoint()  # records the final evaluation
            if not cfg.select_best or not self.policy_path.exists():
                self.export(path)
                self.best = {"win_rate": float(final.get("win_rate", float("nan"))), "frames": float(self.frames)}
            final = {**final, **{f"policy_{k}": v for k, v in self.best.items()}}
        finally:
            if bar is not None:
                bar.close()
            self.close()
        return final

    def close(self) -> None:
        """Flush and close the logs, release the collector."""
        self.collector.shutdown()
        self.writer.flush()
        self.writer.close()
        if not self._csv.closed:
            self._csv.close()


LOSS_INPUTS = (
    "observation",
    "is_init",
    "recurrent_state_h",
    "recurrent_state_c",
    "action",
    "action_log_prob",
    "advantage",
    "value_target",
)
"""The entries of a sub-batch that ``ClipPPOLoss`` reads (the rest of a batch stays out of the buffer)."""

LOSS_LOGS = (
    "loss_objective",
    "loss_critic",
    "loss_entropy",
    "entropy",
    "kl_approx",
    "clip_fraction",
    "explained_variance",
)
"""Outputs of ``ClipPPOLoss`` averaged over an iteration and logged as ``losses/<name>``."""


def _next_multiple(frames: int, interval: int) -> int:
    if not interval:
        return 1 << 62
    return (frames // interval + 1) * interval


def new_run_dir(cfg: TrainConfig) -> Path:
    """``<runs_dir>/<name>__<seed>__<time>`` (a suffix avoids collisions)."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    base = Path(cfg.runs_dir) / f"{cfg.name}__{cfg.seed}__{stamp}"
    path, k = base, 1
    while path.exists():
        path, k = Path(f"{base}_{k}"), k + 1
    return path


def train(cfg: TrainConfig, run_dir: str | Path | None = None) -> tuple[Path, dict[str, float]]:
    """Train a new run; returns its folder and final Env-I evaluation."""
    run_dir = Path(run_dir) if run_dir is not None else new_run_dir(cfg)
    trainer = Trainer(cfg, run_dir)
    return run_dir, trainer.train()


def resume(run_dir: str | Path, total_frames: int | None = None) -> tuple[Path, dict[str, float]]:
    """Continue ``run_dir`` from its newest checkpoint to the same total (or ``total_frames``)."""
    run_dir = Path(run_dir)
    path = latest_checkpoint(run_dir)
    if path is None:
        raise CheckpointError(f"{run_dir} holds no checkpoint to resume from (looked in {run_dir / 'checkpoints'})")
    ckpt = load_checkpoint(path)
    cfg = TrainConfig.from_dict(ckpt["config"])
    if total_frames is not None:
        cfg = dataclasses.replace(cfg, total_frames=int(total_frames))
    trainer = Trainer(cfg, run_dir, resume=ckpt)
    return run_dir, trainer.train()


__all__ = ["TrainConfig", "Trainer", "resume", "train"]
