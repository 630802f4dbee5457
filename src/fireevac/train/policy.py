"""A trained checkpoint as a rescuer-team controller (the ``TeamPolicy`` protocol).

``TrainedTeam`` keeps one LSTM state per environment of the batch and resets
it where ``first`` is True (the pre-step done flag, style guide "Recurrent
PPO").  Deterministic mode, the default for evaluation and the demo, takes
the Tanh-Normal's deterministic point: ``tanh`` of the Normal's mean,
rescaled to the action bounds (for a residual network over the scripted
team, ``model.scripted_hint``, the proposal moved by the residual).  Each step
is ``ActorCritic.act``, the step the training collector takes, on the
observation memory and the scripted proposal the network reads, computed here
as in the collector.  It reads only the observations, the action
bounds and the shapes of the simulation (and, for the scripted proposal, the
map and configuration the scripted team reads), never ``sim.state``.

The policy registry loads checkpoints with this module through
:mod:`fireevac.train.loaders` (``make_policy("trained" | PATH, sim)``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from fireevac.core.layout import Layout
from fireevac.core.sim import Sim
from fireevac.policies.registry import SHIPPED_POLICY, shipped_policy_path
from fireevac.train.checkpoint import CheckpointError, atomic_torch_save, check_shapes, load_checkpoint, shapes_of
from fireevac.train.config import TrainConfig
from fireevac.train.model import ActorCritic, ModelConfig
from fireevac.train.networks import build_actor_critic


def model_from_checkpoint(ckpt: dict) -> ActorCritic:
    """Rebuild the network of a loaded checkpoint (see :func:`load_checkpoint`): the layout of the
    simulation its recorded config describes, on maps of its recorded grid size."""
    cfg = TrainConfig.from_checkpoint_config(ckpt["config"])
    try:
        layout = Layout.from_config(cfg.sim_config())
        grid_size = tuple(ckpt["shapes"]["grid"][1:])
        own = shapes_of(layout.obs.vector_size, (layout.obs.grid_channels, *grid_size), layout.action_size)
        if {k: list(v) for k, v in ckpt["shapes"].items()} != own:
            raise ValueError(f"its shapes are {ckpt['shapes']}, its config's simulation has {own}")
        model = build_actor_critic(layout, grid_size, cfg.model)
    except ValueError as e:
        raise CheckpointError(f"checkpoint {ckpt.get('path', '')} does not fit its own config: {e}") from None
    try:
        model.load_state_dict(ckpt["model"])
    except RuntimeError as e:
        raise CheckpointError(f"checkpoint {ckpt.get('path', '')} does not fit its own model config: {e}") from None
    return model


def model_for_sim(ckpt: dict, sim: Sim) -> ActorCritic:
    """The network of a loaded checkpoint for ``sim``.  A generalist's (``model.architecture =
    "generalist"``) is built for ``sim``'s team, crowd and map and given the checkpoint's weights, which fit
    any: ``sim`` may differ from the training's simulation, but for its rescuer kinds, each of which the
    policy must have been trained with, at the same action radius.  Any other network is the checkpoint's
    own (:func:`model_from_checkpoint`), which ``TrainedTeam`` checks against ``sim``."""
    cfg = TrainConfig.from_checkpoint_config(ckpt["config"])
    if cfg.model.architecture != "generalist":
        check_shapes(ckpt, shapes_of(sim.vector_size, (sim.grid_channels, sim.H, sim.W), sim.action_size))
        return model_from_checkpoint(ckpt)
    where = ckpt.get("path", "")
    try:
        trained = Layout.from_config(cfg.sim_config())
    except ValueError as e:
        raise CheckpointError(f"checkpoint {where} does not fit its own config: {e}") from None
    radius = {k: trained.action_radius(m) for m, k in enumerate(trained.rescuers)}
    for m, k in enumerate(sim.layout.rescuers):
        if k not in radius:
            raise CheckpointError(
                f"policy {where} was trained with no {k.upper()} ({','.join(trained.rescuers)}), but this "
                f"simulation has {','.join(sim.layout.rescuers)}"
            )
        if not np.isclose(radius[k], sim.layout.action_radius(m)):
            raise CheckpointError(
                f"policy {where} was trained with the {k.upper()} action radius {radius[k]}, this simulation "
                f"has {sim.layout.action_radius(m)}"
            )
    try:
        model = build_actor_critic(sim.layout, (sim.H, sim.W), cfg.model)
        model.load_state_dict(ckpt["model"])
    except (ValueError, RuntimeError) as e:
        raise CheckpointError(f"checkpoint {where} does not fit its own model config: {e}") from None
    return model


class TrainedTeam:
    """The learned centralized policy acting for a batch of environments."""

    name = "trained"

    def __init__(self, model: ActorCritic, sim: Sim, deterministic: bool = True, seed: int | None = 0):
        check_shapes(
            {"shapes": shapes_of(model.vector_size, model.grid_shape, model.action_size)},
            shapes_of(sim.vector_size, (sim.grid_channels, sim.H, sim.W), sim.action_size),
        )
        kinds = getattr(model, "rescuers", None)  # a team network knows its rescuers' kinds
        if kinds is not None and tuple(kinds) != tuple(sim.layout.rescuers):
            raise CheckpointError(
                f"policy was trained for the rescuers {','.join(kinds)}, but this simulation has "
                f"{','.join(sim.layout.rescuers)} (set rescuers to the policy's team)"
            )
        low, high = np.asarray(sim.action_low), np.asarray(sim.action_high)
        if not (np.allclose(model.action_low.numpy(), low) and np.allclose(model.action_high.numpy(), high)):
            raise CheckpointError(
                f"policy action bounds {model.action_low.tolist()}..{model.action_high.tolist()} differ from the "
                f"simulation's {low.tolist()}..{high.tolist()}"
            )
        self.model = model.eval()
        self.deterministic = deterministic
        self.num_envs = sim.num_envs
        self._h, self._c = model.initial_state(sim.num_envs)
        self._prev = torch.zeros(sim.num_envs, model.action_size)
        self._memory = model.make_memory()
        self._hint = model.make_hint(sim)  # the scripted team's proposal (model.scripted_hint), else None
        self._value: torch.Tensor | None = None
        self.last_hint: torch.Tensor | None = None
        """The scripted team's proposal ``(B, D)`` (physical units) at the last :meth:`act`, with
        ``model.scripted_hint``; None otherwise."""
        self._gen = torch.Generator().manual_seed(seed) if seed is not None else None

    @classmethod
    def from_checkpoint(cls, path: str | Path, sim: Sim, deterministic: bool = True) -> TrainedTeam:
        """Load a checkpoint file (or a run folder's newest checkpoint) for ``sim`` (:func:`model_for_sim`)."""
        return cls(model_for_sim(load_checkpoint(path), sim), sim, deterministic=deterministic)

    def reset(self) -> None:
        """Forget every env's history."""
        self._h.zero_()
        self._c.zero_()
        self._prev.zero_()
        if self._memory is not None:
            self._memory.reset(self.num_envs)
        if self._hint is not None:
            self._hint.reset(self.num_envs)

    @torch.no_grad()
    def act(self, obs: dict[str, np.ndarray], first: np.ndarray) -> np.ndarray:
        """Joint actions ``(B, D)`` in physical units; ``first[b]`` resets env b's memory.  The step is
        ``ActorCritic.act``, the collector's: deployment and training act through the same code."""
        vector = torch.as_tensor(np.asarray(obs["vector"], dtype=np.float32))
        grid = torch.as_tensor(np.asarray(obs["grid"]))  # uint8 masks; the encoder converts what it reads
        B = vector.shape[0]
        if self._h.shape[0] != B:
            raise ValueError(f"this policy was built for {self._h.shape[0]} environments, got observations for {B}")
        first_t = torch.as_tensor(np.asarray(first, dtype=np.bool_).reshape(B))
        memory = self._memory.update(vector, grid, first_t) if self._memory is not None else None
        hint = None
        if self._hint is not None:
            hint = self._hint.update(obs["vector"], obs["grid"], first_t.numpy(), obs.get("age"))
        self.last_hint = hint
        age = None
        if self.model.uses_age and "age" in obs:  # no age entry: every teammate's data is fresh
            age = torch.as_tensor(np.asarray(obs["age"], dtype=np.float32)).reshape(B, -1)
        if self.deterministic or self._gen is None:
            action, _, self._value, self._h, self._c = self._step(vector, grid, first_t, memory, hint, age)
        else:
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(int(torch.randint(0, 2**62, (1,), generator=self._gen)))
                action, _, self._value, self._h, self._c = self._step(vector, grid, first_t, memory, hint, age)
        self._prev = action
        return np.clip(action.numpy().astype(np.float32), self.model.action_low.numpy(), self.model.action_high.numpy())

    def _step(
        self,
        vector: torch.Tensor,
        grid: torch.Tensor,
        first: torch.Tensor,
        memory: tuple[torch.Tensor, torch.Tensor] | None,
        hint: torch.Tensor | None = None,
        age: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """One step of the network from the carried state: ``ActorCritic.act``'s outputs."""
        return self.model.act(vector, grid, first, self._h, self._c, self._prev, self.deterministic, memory, hint, age)

    def replay_extras(self, b: int) -> dict:
        """The critic's estimate of the state value of env ``b`` at the last :meth:`act` (for
        replays, :mod:`fireevac.render.replay`), in the units PPO trained it in: discounted
        returns of the rewards times the training's ``reward_scale`` (with ``value_norm``, those
        standardised by the training world's moments, :mod:`fireevac.train.value_norm`)."""
        if self._value is None:
            return {}
        return {"value": float(self._value[b, 0])}


def load_policy(path: str | Path, sim: Sim, deterministic: bool = True) -> TrainedTeam:
    """A :class:`TrainedTeam` from a checkpoint file or run folder, checked against ``sim``."""
    return TrainedTeam.from_checkpoint(path, sim, deterministic=deterministic)


def export_policy(src: str | Path, dst: str | Path, last_eval: dict[str, float] | None = None) -> Path:
    """Write the policy part of a checkpoint (config, shapes, model, frames, evaluation; no optimizer
    state) to ``dst``: the small file that is shipped.  ``src`` may be a run folder (see
    ``load_checkpoint``); ``last_eval`` replaces the recorded evaluation."""
    ckpt = load_checkpoint(src)
    keep = {k: v for k, v in ckpt.items() if k not in ("optimizer", "torch_rng", "path")}
    if last_eval is not None:
        keep["last_eval"] = dict(last_eval)
    return atomic_torch_save(keep, dst)


__all__ = [
    "SHIPPED_POLICY",
    "ModelConfig",
    "TrainedTeam",
    "export_policy",
    "shipped_policy_path",
    "load_policy",
    "model_for_sim",
    "model_from_checkpoint",
]
