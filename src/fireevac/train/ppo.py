"""Centralized recurrent PPO for the rescuer team (spec section 8, paper Appendix A, Algorithm 1).

The configuration (``TrainConfig``, every hyperparameter with the paper's
value as default) lives in :mod:`fireevac.train.config`.  Read this module
top to bottom: the builders, then ``train`` whose loop has one banner per
phase: collect, advantages, update, log, evaluate, checkpoint.  The PPO pieces
are TorchRL's numbers on a lean path: the loss is ``ClipPPOLoss``'s (clipped
surrogate, smooth-L1 critic loss, entropy bonus), written on plain tensors in
:mod:`fireevac.train.loss` and tested equal to it; the advantages are TorchRL's
functional ``generalized_advantage_estimate``.  Sub-batches are whole time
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
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.objectives.value.functional import generalized_advantage_estimate

from fireevac._version import __version__
from fireevac.atomic import atomic_write
from fireevac.config import SimConfig
from fireevac.envs.torchrl_env import FireEvacTorchEnv
from fireevac.eval.metrics import share_metric
from fireevac.train.checkpoint import (
    FORMAT,
    FORMAT_VERSION,
    POLICY_FILE,
    atomic_torch_save,
    check_shapes,
    load_checkpoint,
    prepare_resume,
    prune_checkpoints,
    shapes_of,
)
from fireevac.train.collector import EpisodeStats, RolloutCollector, collector_plugin
from fireevac.train.config import TrainConfig, configure_threads, make_optimizer, usable_threads, with_init_model
from fireevac.train.diagnostics import rescuer_motion
from fireevac.train.evaluation import Validation
from fireevac.train.loss import LossSettings, memory_of, ppo_loss
from fireevac.train.model import (
    CRITIC_STATE,
    HINT,
    MEMORY_GRID,
    MEMORY_VECTOR,
    OBS_AGE,
    OBS_GRID,
    OBS_VECTOR,
    PREV_ACTION,
    STATE_C,
    STATE_H,
    ActorCritic,
    fit_age_input,
    fit_critic_input,
)
from fireevac.train.networks import with_resolved_architecture
from fireevac.train.run_folder import EventLog, RunLock, lock_run_folder
from fireevac.train.value_norm import value_norms
from fireevac.train.worlds import World, make_worlds, merge_stats, refuse_held_out_maps, world_name, world_settings


# ----------------------------------------------------------------------------
# builders
# ----------------------------------------------------------------------------
def make_env(cfg: TrainConfig, sim_config: SimConfig, seed: int | None = None) -> FireEvacTorchEnv:
    """The batched TorchRL environment of the training distribution (Env-I); ``sim_config`` is
    ``cfg.sim_config()``, built once per run."""
    return FireEvacTorchEnv(cfg.num_envs, cfg.map, cfg.scenario, sim_config, seed=seed)


def make_model(cfg: TrainConfig, env: FireEvacTorchEnv) -> ActorCritic:
    """The actor-critic sized for ``env``'s observations and actions (``model.architecture``'s network for
    the env's team, ``fireevac.train.networks.build_actor_critic``)."""
    from fireevac.train.networks import build_actor_critic

    return build_actor_critic(env.sim.layout, (env.sim.H, env.sim.W), cfg.model)


def batch_tensors(batch: TensorDictBase) -> dict[str, torch.Tensor]:
    """The ``[B, T + 1]`` tensors of a collected batch under the names of :data:`fireevac.train.loss.SUB_BATCH_KEYS`
    (the per-step LSTM states ``h``, ``c``; the rewards, flags and collection values beside them; the
    observation memory's ``mem_vector``, ``mem_grid``, the scripted proposal ``scripted_hint`` and the
    teammates' data ``age`` when the network reads them, and the privileged critic's ``critic_state``)."""
    memory = {}
    if MEMORY_VECTOR in batch:
        memory = {"mem_vector": batch.get(MEMORY_VECTOR), "mem_grid": batch.get(MEMORY_GRID)}
    if HINT in batch:
        memory[HINT] = batch.get(HINT)
    if CRITIC_STATE in batch:
        memory[CRITIC_STATE] = batch.get(CRITIC_STATE)
    if OBS_AGE in batch.keys(include_nested=True):
        memory["age"] = batch.get(OBS_AGE)
    return memory | {
        "vector": batch.get(OBS_VECTOR), "grid": batch.get(OBS_GRID), "is_init": batch.get("is_init").squeeze(-1),
        "h": batch.get(STATE_H), "c": batch.get(STATE_C), "prev_action": batch.get(PREV_ACTION),
        "action": batch.get("action"), "log_prob": batch.get("action_log_prob"),
        "value": batch.get("state_value"), "reward": batch.get(("next", "reward")),
        "done": batch.get(("next", "done")), "terminated": batch.get(("next", "terminated")),
    }  # fmt: skip


@torch.no_grad()
def compute_values(model: ActorCritic, b: dict[str, torch.Tensor]) -> torch.Tensor:
    """The current critic's values ``[B, T + 1, 1]`` of a batch (one sequence pass from the stored first states)."""
    return model.evaluate(
        b["vector"],
        b["grid"],
        b["is_init"],
        b["h"][:, 0],
        b["c"][:, 0],
        b.get("prev_action"),
        value_only=True,
        memory=memory_of(b),
        hint=b.get(HINT),
        critic_state=b.get(CRITIC_STATE),
    )[2]


def advantages(cfg: TrainConfig, b: dict[str, torch.Tensor], value: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """GAE advantages and value targets ``[B, T, 1]`` of a batch with values ``[B, T + 1, 1]``; the value
    after an episode's end is zero (the cut at ``T_max`` is observed through ``t / T_max``)."""
    done = b["done"][:, :-1]
    next_value = torch.where(done, torch.zeros_like(value[:, 1:]), value[:, 1:])
    return generalized_advantage_estimate(
        cfg.gamma, cfg.gae_lambda, value[:, :-1], next_value, b["reward"][:, :-1] * cfg.reward_scale, done,
        b["terminated"][:, :-1],
    )  # fmt: skip


class Trainer:
    """One training run: environment, model, PPO blocks, logs, checkpoints."""

    clock = staticmethod(time.perf_counter)
    """The clock of the time budget and of its estimates (seconds)."""

    def __init__(
        self, cfg: TrainConfig, run_dir: str | Path, resume: dict[str, Any] | None = None, lock: RunLock | None = None
    ):
        refuse_held_out_maps(cfg)  # evaluation's held-out cities are no training maps
        self.cfg, self.run_dir = cfg, Path(run_dir)
        self.clock_start = self.clock()  # the time budget counts from here (plus a resumed run's past)
        self.elapsed_before = float(resume.get("elapsed_s", 0.0)) if resume else 0.0
        self.longest = {"iteration": 0.0, "evaluation": 0.0}  # seconds, the budget's estimates
        self.lock = lock or lock_run_folder(self.run_dir)  # one run at a time in a folder, until close()
        configure_threads(cfg.torch_threads, cfg.sim_threads)
        self.frames = int(resume["frames"]) if resume else 0
        self.iteration = int(resume.get("iteration", 0)) if resume else 0
        run_seed = cfg.seed + 7919 * self.iteration
        torch.manual_seed(run_seed)
        init = None
        if cfg.init_checkpoint and not resume:
            init = load_checkpoint(cfg.init_checkpoint)
            cfg = self.cfg = with_init_model(cfg, init)
        self.sim_config = sim_config = cfg.sim_config()  # the run's simulation, built once
        cfg = self.cfg = with_resolved_architecture(cfg, sim_config)
        self.env = make_env(cfg, sim_config, seed=run_seed)
        self.model = make_model(cfg, self.env)
        if init is not None:
            if cfg.model.architecture != "generalist":  # the generalist's weights fit every map, team and crowd
                check_shapes(init, shapes_of(self.model.vector_size, self.model.grid_shape, self.model.action_size))
            self.model.load_state_dict(fit_critic_input(fit_age_input(init["model"], self.model), self.model))
        self.shapes = shapes_of(self.model.vector_size, self.model.grid_shape, self.model.action_size)
        self.loss_settings = LossSettings.from_config(cfg)
        self.params = [p for p in self.model.parameters() if p.requires_grad]
        critic = {id(p) for p in self.model.critic_head.parameters()}
        self.frozen_in_warmup = [p for p in self.params if id(p) not in critic]  # TrainConfig.critic_warmup_frames
        self.optim = make_optimizer(cfg, self.model)
        if resume:
            check_shapes(resume, self.shapes)
            self.model.load_state_dict(resume["model"])
            self.optim.load_state_dict(resume["optimizer"])
            if "torch_rng" in resume:
                torch.set_rng_state(resume["torch_rng"])
        if cfg.collector != "local":  # a collector plug-in (Ray actors) collects, this process learns
            self.collector = collector_plugin(cfg.collector)(cfg, sim_config, self.model, seed=run_seed)
        else:
            self.collector = RolloutCollector(self.env, self.model, cfg.frames_per_batch)
        # more worlds of the training distribution (TrainConfig.worlds), each collected on its own
        self.worlds = make_worlds(cfg, self.model, run_seed) if cfg.worlds else []
        self.batch_frames = cfg.frames_per_batch + sum(w.frames_per_batch for w in self.worlds)
        # TrainConfig.value_norm: one normaliser per world, the run's own first (a resumed run's moments, or
        # those an init_checkpoint holds for worlds of the same names)
        saved = (resume or init or {}).get("value_norm")
        names = [world_name(cfg.map, self.env), *(w.name for w in self.worlds)]
        self.value_norms = value_norms(names, cfg.value_norm_beta, saved) if cfg.value_norm else []
        L = cfg.seq_len or cfg.rollout_len
        self.seq_len = L
        self.rows = cfg.frames_per_batch // L
        self.sub_rows = cfg.sub_batch_size // L
        self.run_dir.mkdir(parents=True, exist_ok=True)
        atomic_write(self.run_dir / "config.yaml", lambda f: f.write(cfg.to_yaml().encode()))
        # on resume, TensorBoard hides the events logged past the checkpoint (they are logged again)
        self.writer = EventLog(self.run_dir, purge_step=self.frames + 1 if resume else None)
        self._csv_path = self.run_dir / "scalars.csv"
        new_csv = not self._csv_path.exists()
        self._csv = open(self._csv_path, "a", newline="")  # noqa: SIM115 - closed in close()
        self._csv_writer = csv.writer(self._csv)
        if new_csv:
            self._csv_writer.writerow(["frames", "wall_time", "tag", "value"])
        self.validation = Validation(sim_config, cfg.map, cfg.scenario, cfg.eval_episodes, cfg.eval_seed)
        self.world_validations = []  # TrainConfig.validate_worlds: one Validation per other world
        if cfg.validate_worlds:
            for w, entry in zip(self.worlds, cfg.worlds, strict=True):
                map_, _, world_config = world_settings(cfg, entry)
                val = Validation(world_config, map_, cfg.scenario, cfg.world_eval_episodes, cfg.eval_seed,
                                 rescue_only=True)  # fmt: skip
                self.world_validations.append((w, val))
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
            "package_version": __version__,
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
            "elapsed_s": self.elapsed(),
        }
        if self.value_norms:
            ckpt["value_norm"] = [n.state_dict() for n in self.value_norms]
        path = atomic_torch_save(ckpt, self.run_dir / "checkpoints" / f"ckpt_{self.frames:010d}.pt")
        prune_checkpoints(self.run_dir, self.cfg.keep_checkpoints)
        return path

    # -- evaluation ---------------------------------------------------------
    def evaluate(self, path: Path | None = None, strict: bool = True) -> dict[str, float]:
        """Env-I metrics of the network as it is now, through the evaluation harness
        (:class:`~fireevac.train.evaluation.Validation`), and with ``validate_worlds`` every world's score and
        their mean; ``path`` is its checkpoint (written now if None), exported as the run's policy when it is
        the best so far.  With ``strict=False`` a failing
        evaluation is reported on stderr and training goes on."""
        if path is None:
            path = self.checkpoint()
        start = self.clock()
        try:
            res = self.validation.evaluate(self.model)
            if self.world_validations:
                res = {**res, **self._evaluate_worlds(res)}
        except Exception as e:
            if strict:
                raise
            print(f"fireevac train: warning: evaluation at {self.frames} frames failed: {e!r}", file=sys.stderr)
            return {}
        self.longest["evaluation"] = max(self.longest["evaluation"], self.clock() - start)
        for k, v in res.items():
            if k != "episodes":
                self.log(f"eval/{k}", v)
        self.last_eval = res
        metric = self.selection_metric
        score = res.get(metric)
        if self.cfg.select_best and score is not None and score > self.best.get(metric, -1.0):
            self.best = {metric: float(score), "frames": float(self.frames)}
            self.export(path)
        return res

    def _evaluate_worlds(self, res: dict[str, Any]) -> dict[str, float]:
        """``validate_worlds``: each other world's score (``world<k>/<metric>``, k from 1 in the order of
        ``worlds``) and ``worlds_score``, the mean of those and of the run's own world's score in ``res``."""
        scores = [res[share_metric(self.sim_config.n_evacuees)]]
        out = {}
        for k, (w, val) in enumerate(self.world_validations, start=1):
            metric = share_metric(w.env.sim.config.n_evacuees)
            score = float(val.evaluate(w.model)["rescued_share"])  # the win rate with one evacuee
            out[f"world{k}/{metric}"] = score
            scores.append(score)
        out["worlds_score"] = float(np.mean(scores))
        return out

    @property
    def selection_metric(self) -> str:
        """The evaluation metric ``select_best`` maximises: the win rate, or with several evacuees the
        rescued share (the harness's crowd metric, ``fireevac.train.evaluation.Validation``); with
        ``validate_worlds`` the mean of those over the worlds, ``worlds_score``."""
        if self.world_validations:
            return "worlds_score"
        return share_metric(self.sim_config.n_evacuees)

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
        """Fit the network to the scripted team (``fireevac.train.imitation.warm_start``) on the run's world and
        each of ``worlds``, and log its metrics under ``imitation/``."""
        from fireevac.train.imitation import imitation_worlds, warm_start

        if self.cfg.progress:
            print("fireevac train: imitation warm start (behaviour cloning + DAgger from the scripted team)",
                  file=sys.stderr, flush=True)  # fmt: skip
        metrics = warm_start(self.model, self.sim_config, self.cfg.imitation_config(), imitation_worlds(self.cfg))
        self.model.train()
        self.warm_start_metrics = {k: float(v) for k, v in metrics.items()}
        for k, v in self.warm_start_metrics.items():
            self.log(f"imitation/{k}", v)
        self.needs_warm_start = False
        return self.warm_start_metrics

    # -- the time budget -------------------------------------------------------
    def elapsed(self) -> float:
        """Wall-clock seconds of the run so far (a resumed run's earlier sessions included)."""
        return self.elapsed_before + self.clock() - self.clock_start

    def budget_spent(self) -> bool:
        """Whether the time budget leaves too little time for one more batch and the final evaluation,
        each estimated by the longest one so far (``TrainConfig.time_budget_s``; False without one)."""
        budget = self.cfg.time_budget_s
        if budget is None:
            return False
        return self.elapsed() + self.longest["iteration"] + self.longest["evaluation"] > budget

    # -- one PPO iteration --------------------------------------------------
    def _lr(self) -> float:
        if self.cfg.lr_schedule == "linear":
            return self.cfg.ppo_lr * max(0.0, 1.0 - schedule_progress(self.cfg, self.frames, self.elapsed()))
        return self.cfg.ppo_lr

    def iterate(self) -> tuple[EpisodeStats, dict[str, float]]:
        """Collect one batch and run the PPO epochs on it."""
        cfg, model = self.cfg, self.model
        if torch.get_num_threads() != usable_threads(cfg.torch_threads):
            torch.set_num_threads(usable_threads(cfg.torch_threads))
        cap = noise_cap(cfg, self.frames, self.elapsed())
        if cap is not None:  # the same cap for the collection and the update of this batch; checkpoints record it
            model.set_scale_max(cap)
            for w in self.worlds:
                w.model.set_scale_max(cap)
            self.cfg = cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, scale_max=cap))
        critic_only = self.frames < cfg.critic_warmup_frames  # the critic warm-up: the policy keeps its weights
        # ---- collect --------------------------------------------------------
        batch, stats = self.collector.collect()
        b = batch_tensors(batch)
        observed = b["vector"]
        b = model.prepare_inputs(b)  # the encoder's inputs, built once, not in each of the update's passes
        extra = [self._collect_world(w) for w in self.worlds]
        if extra:
            stats = merge_stats([stats, *(e["stats"] for e in extra)])
        self.frames += self.batch_frames
        for g in self.optim.param_groups:
            g["lr"] = self._lr()
        T, L, R = cfg.rollout_len, self.seq_len, self.rows

        def as_rows(x: torch.Tensor) -> torch.Tensor:  # [B, T, ...] -> [B * T / L, L, ...]
            return x[:, :T].reshape(R, L, *x.shape[2:])

        # the time slices of the batch, made once; each row starts from the state stored at its first step
        keys = ("vector", "grid", "is_init", "prev_action", "action", "log_prob", "mem_vector", "mem_grid", HINT,
                CRITIC_STATE)  # fmt: skip
        rows = {k: as_rows(b[k]) for k in keys if k in b}
        rows["h0"], rows["c0"] = as_rows(b["h"])[:, 0], as_rows(b["c"])[:, 0]
        sums: dict[str, torch.Tensor] = {}
        n = 0
        value = b["value"]
        stopped = False
        for epoch in range(cfg.num_epochs):
            # ---- advantages (GAE over the time dimension of [B, T]) -------------
            if cfg.recompute_advantage and epoch > 0:
                value = compute_values(model, b)
            adv, target = self._targets(0, b, value, epoch == 0)
            rows["advantage"], rows["value_target"] = as_rows(adv), as_rows(target)
            for k, (w, e) in enumerate(zip(self.worlds, extra, strict=True), start=1):
                self._world_advantages(k, w, e, recompute=cfg.recompute_advantage and epoch > 0, first=epoch == 0)
            # ---- update ---------------------------------------------------------
            order = torch.randperm(R)
            chunks = R // self.sub_rows
            for e in extra:
                e["order"] = torch.randperm(e["R"])
            for i in range(chunks):
                idx = order[i * self.sub_rows : (i + 1) * self.sub_rows]
                out = ppo_loss(model, {k: v[idx] for k, v in rows.items()}, self.loss_settings)
                loss = total_loss(out, critic_only)
                if extra:  # every world's share of this step, weighted by its time slices
                    loss, kl = self._world_losses(extra, i, chunks, loss, out["kl"], critic_only)
                    out = {**out, "kl": kl}
                self.optim.zero_grad(set_to_none=True)
                loss.backward()
                if critic_only:  # only the critic head moves (Adam skips a parameter without a gradient)
                    for p in self.frozen_in_warmup:
                        p.grad = None
                if cfg.max_grad_norm is not None:
                    out["grad_norm"] = torch.nn.utils.clip_grad_norm_(self.params, cfg.max_grad_norm, foreach=True)
                self.optim.step()
                for k in LOSS_LOGS:
                    if k in out:
                        sums[k] = sums.get(k, 0.0) + out[k].detach()
                n += 1
                if cfg.target_kl is not None and float(out["kl"]) > 1.5 * cfg.target_kl:
                    stopped = True
                    break
            if stopped:
                break
        self.iteration += 1
        losses = {k: float(v) / max(n, 1) for k, v in sums.items() if v.numel() == 1}
        names = self.env.sim.layout.action_names
        for name, v in zip(names, sums.get("action_scale", torch.zeros(0)).tolist(), strict=False):
            losses[f"action_scale/{name}"] = v / max(n, 1)
        moved = rescuer_motion(observed, b["is_init"], self.env.sim.layout.obs, self.model.grid_size)
        for name, v in zip(self.env.sim.layout.rescuer_names, moved.tolist(), strict=True):
            losses[f"moved/{name}"] = v
        losses["updates"] = float(n)
        losses["critic_only"] = float(critic_only)
        for k, norm in enumerate(self.value_norms):  # the moments the critic's targets are standardised by
            tag = "" if k == 0 else f"_world{k}"
            losses[f"return_mean{tag}"], losses[f"return_std{tag}"] = norm.stats()
        if cap is not None:
            losses["scale_max"] = cap
        return stats, losses

    # -- the other worlds of the distribution ----------------------------------
    def _collect_world(self, w: World) -> dict[str, Any]:
        """One batch of world ``w``: its tensors, time slices (as ``iterate``'s), values and episodes."""
        batch, stats = w.collector.collect()
        b = w.model.prepare_inputs(batch_tensors(batch))
        L = self.seq_len
        R = w.frames_per_batch // L

        def as_rows(x: torch.Tensor) -> torch.Tensor:
            return x[:, : self.cfg.rollout_len].reshape(R, L, *x.shape[2:])

        keys = ("vector", "grid", "is_init", "prev_action", "action", "log_prob", "mem_vector", "mem_grid", HINT,
                CRITIC_STATE)  # fmt: skip
        rows = {k: as_rows(b[k]) for k in keys if k in b}
        rows["h0"], rows["c0"] = as_rows(b["h"])[:, 0], as_rows(b["c"])[:, 0]
        return {"b": b, "rows": rows, "R": R, "value": b["value"], "stats": stats, "as_rows": as_rows}

    def _world_advantages(self, k: int, w: World, e: dict[str, Any], recompute: bool, first: bool) -> None:
        if recompute:
            e["value"] = compute_values(w.model, e["b"])
        adv, target = self._targets(k, e["b"], e["value"], first)
        e["rows"]["advantage"], e["rows"]["value_target"] = e["as_rows"](adv), e["as_rows"](target)

    def _targets(
        self, k: int, b: dict[str, torch.Tensor], value: torch.Tensor, first: bool
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """GAE advantages and the critic's targets of world ``k``'s batch (0: the run's own) from its critic
        outputs ``value``; with ``value_norm`` the outputs are mapped back to returns first, the world's
        moments take this batch's returns once (``first``: the batch's first epoch), and the targets are
        the returns standardised (:mod:`fireevac.train.value_norm`)."""
        if not self.value_norms:
            return advantages(self.cfg, b, value)
        norm = self.value_norms[k]
        adv, returns = advantages(self.cfg, b, norm.denormalize(value))
        if first:
            norm.update(returns)
        return adv, norm.normalize(returns)

    def _world_losses(
        self,
        extra: list[dict[str, Any]],
        i: int,
        chunks: int,
        loss: torch.Tensor,
        kl: torch.Tensor,
        critic_only: bool = False,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The step's loss over the run's world (``loss``, of ``sub_rows`` time slices) and step ``i`` of
        ``chunks`` of every other world, each the mean over its slices, weighted by their counts (the critic's
        alone with ``critic_only``); and the largest KL of them (the early stop's)."""
        total, rows = loss * self.sub_rows, self.sub_rows
        for w, e in zip(self.worlds, extra, strict=True):
            n = max(1, e["R"] // chunks)
            idx = e["order"][(i * n) % e["R"] :][:n]
            out = ppo_loss(w.model, {k: v[idx] for k, v in e["rows"].items()}, self.loss_settings)
            part = total_loss(out, critic_only)
            total, rows = total + part * len(idx), rows + len(idx)
            kl = torch.maximum(kl, out["kl"].detach())
        return total / rows, kl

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

            if cfg.time_budget_s is None:
                bar = tqdm(total=cfg.total_frames, initial=self.frames, unit="frames", dynamic_ncols=True)
            else:  # the budget ends the run: the bar counts its seconds
                bar = tqdm(total=round(cfg.time_budget_s), unit="s", dynamic_ncols=True, bar_format=BUDGET_BAR)
        next_eval = _next_multiple(self.frames, cfg.eval_interval)
        next_ckpt = _next_multiple(self.frames, cfg.checkpoint_interval)
        t0, f0 = time.perf_counter(), self.frames
        try:
            while self.frames < cfg.total_frames and not self.budget_spent():
                iter_start = self.clock()
                stats, losses = self.iterate()
                dt = self.clock() - iter_start
                self.longest["iteration"] = max(self.longest["iteration"], dt)
                # ---- log ------------------------------------------------------------
                summ = stats.summary()
                for k, v in summ.items():
                    self.log(f"charts/{k}", v)
                for k, v in losses.items():
                    self.log(f"losses/{k}", v)
                self.log("charts/SPS", self.batch_frames / dt)
                self.log("charts/learning_rate", self.optim.param_groups[0]["lr"])
                self.log("charts/elapsed_s", self.elapsed())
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
                    post = {"frames": self.frames, "SPS": f"{sps:.0f}"} if cfg.time_budget_s else {"SPS": f"{sps:.0f}"}
                    if self.recent_win:
                        post["win"] = f"{np.mean(self.recent_win):.2f}"
                    if "win_rate" in self.last_eval:
                        post["eval_win"] = f"{self.last_eval['win_rate']:.2f}"
                    bar.set_postfix(post, refresh=False)
                    bar.update(self.batch_frames if cfg.time_budget_s is None else
                               min(round(self.elapsed()), bar.total) - bar.n)  # fmt: skip
            if self.frames < cfg.total_frames and cfg.progress:
                print(f"\nfireevac train: the time budget of {cfg.time_budget_s:g} s ends training after "
                      f"{self.frames} frames ({self.elapsed():.0f} s)", file=sys.stderr, flush=True)  # fmt: skip
            path = self.checkpoint()
            final = self.evaluate(path)
            path = self.checkpoint()  # records the final evaluation
            if not cfg.select_best or not self.policy_path.exists():
                self.export(path)
                metric = self.selection_metric
                self.best = {metric: float(final.get(metric, float("nan"))), "frames": float(self.frames)}
            final = {**final, **{f"policy_{k}": v for k, v in self.best.items()}}
            final["frames"], final["elapsed_s"] = float(self.frames), self.elapsed()
        finally:
            if bar is not None:
                bar.close()
            self.close()
        return final

    def close(self) -> None:
        """Flush and close the logs, release the collector and the run folder."""
        try:
            self.collector.shutdown()
            self.writer.flush()
            self.writer.close()
            if not self._csv.closed:
                self._csv.close()
        finally:
            self.lock.release()


def total_loss(out: dict[str, torch.Tensor], critic_only: bool = False) -> torch.Tensor:
    """The loss PPO minimises from ``ppo_loss``'s terms: objective, critic, entropy and the residual penalty
    (the critic's alone with ``critic_only``, the critic warm-up)."""
    if critic_only:
        return out["loss_critic"]
    loss = out["loss_objective"] + out["loss_critic"]
    for extra in ("loss_entropy", "loss_residual"):
        if extra in out:
            loss = loss + out[extra]
    return loss


LOSS_LOGS = (
    "loss_objective",
    "loss_critic",
    "loss_entropy",
    "loss_residual",
    "residual",
    "entropy",
    "kl_approx",
    "kl",
    "clip_fraction",
    "explained_variance",
    "grad_norm",
    "action_scale",
)
"""Outputs of ``ppo_loss`` (and the gradient norm before clipping) averaged over an iteration and logged as
``losses/<name>``."""


BUDGET_BAR = "{l_bar}{bar}| {n_fmt}/{total_fmt} s [{elapsed}<{remaining}{postfix}]"
"""The progress bar of a run with a time budget (its seconds, not its frames)."""


def schedule_progress(cfg: TrainConfig, frames: int, elapsed_s: float = 0.0) -> float:
    """How far the run is, in [0, 1], for its schedules: the frame fraction, or with a time budget the
    larger of it and the time fraction ``elapsed_s / time_budget_s``."""
    p = frames / cfg.total_frames
    if cfg.time_budget_s is not None:
        p = max(p, elapsed_s / cfg.time_budget_s)
    return min(1.0, p)


def noise_cap(cfg: TrainConfig, frames: int, elapsed_s: float = 0.0) -> float | None:
    """The noise anneal's cap on the pre-tanh action scale for the batch that starts at ``frames``,
    ``elapsed_s`` into the run (``TrainConfig.noise_anneal_start``): None before the anneal (or without
    one), then geometric from ``noise_anneal_from`` to ``noise_anneal_to`` at the end of the run
    (``total_frames``, or the time budget's end if that comes first: :func:`schedule_progress`)."""
    if cfg.noise_anneal_start is None:
        return None
    s = cfg.noise_anneal_start
    if cfg.time_budget_s is None:  # by frames alone
        start = s * cfg.total_frames
        if frames < start:
            return None
        p = min(1.0, (frames - start) / max(cfg.total_frames - start, 1.0))
    else:
        done = schedule_progress(cfg, frames, elapsed_s)
        if done < s:
            return None
        p = min(1.0, (done - s) / max(1.0 - s, 1e-9))
    return cfg.noise_anneal_from * (cfg.noise_anneal_to / cfg.noise_anneal_from) ** p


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
    lock = lock_run_folder(run_dir, create=False)  # before a file of the folder changes
    ckpt = prepare_resume(run_dir)  # the newest intact checkpoint; litter and later scalar rows removed
    cfg = TrainConfig.from_checkpoint_config(ckpt["config"])
    if total_frames is not None:
        cfg = dataclasses.replace(cfg, total_frames=int(total_frames))
    trainer = Trainer(cfg, run_dir, resume=ckpt, lock=lock)
    return run_dir, trainer.train()


__all__ = ["TrainConfig", "Trainer", "resume", "train"]
