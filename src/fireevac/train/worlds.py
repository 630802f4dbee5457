"""A training distribution of worlds: several maps, teams and crowds mixed within one run
(``TrainConfig.worlds``, spec section 8, v3).

A batch of the trainer holds tensors of one shape, and observations of a 20 x 20 map with 3 rescuers
and one of a 64 x 64 map with 5 do not stack.  So each world is collected on its own (its environments,
its collector, its ``[B, T + 1]`` batch) by a network that shares every weight with the run's (built for
the world's team and map: :func:`tie_weights`; only the generalist's weights fit every world), and
every gradient step of the PPO update sums the losses of a time-slice sub-batch of each world, weighted
by its frames: per-world sub-batches, one optimizer step.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any

from fireevac.config import SimConfig, build_config
from fireevac.envs.torchrl_env import FireEvacTorchEnv
from fireevac.train.collector import EpisodeStats, RolloutCollector
from fireevac.train.model import ActorCritic

WORLD_KEYS = ("map", "num_envs", "sim")
"""The keys of one entry of ``TrainConfig.worlds``."""
WORLD_SEED_STRIDE = 104_729
"""World k's environments are seeded ``run seed + k * WORLD_SEED_STRIDE`` (a stream of their own)."""


def world_settings(cfg: Any, entry: dict[str, Any]) -> tuple[str, int, SimConfig]:
    """``(map, num_envs, SimConfig)`` of one entry of ``cfg.worlds`` (a ``TrainConfig``): the run's
    values where the entry gives none, its ``sim`` on top of the run's."""
    if not isinstance(entry, dict) or set(entry) - set(WORLD_KEYS):
        raise ValueError(f"a world is a mapping of {', '.join(WORLD_KEYS)}, got {entry!r}")
    sim = entry.get("sim") or {}
    if not isinstance(sim, dict):
        raise ValueError(f"a world's sim must be a mapping of simulation settings, got {sim!r}")
    num_envs = entry.get("num_envs", cfg.num_envs)
    if not isinstance(num_envs, int) or isinstance(num_envs, bool) or num_envs < 1:
        raise ValueError(f"a world's num_envs must be a positive integer, got {num_envs!r}")
    return str(entry.get("map", cfg.map)), num_envs, build_config({**cfg.sim, **sim})


def refuse_held_out_maps(cfg: Any) -> None:
    """Raise :class:`~fireevac.config.ConfigError` if the run's map or a world's (``cfg``, a
    ``TrainConfig``) is one of the generated cities evaluation keeps for itself
    (:data:`fireevac.world.generate.HELD_OUT_CITIES`): training on them would void the generalist study."""
    from fireevac.config import ConfigError
    from fireevac.world.generate import HELD_OUT_CITIES, is_held_out
    from fireevac.world.maps import load_map

    for key, map_ in [("map", cfg.map), *(("worlds", world_settings(cfg, e)[0]) for e in cfg.worlds)]:
        if is_held_out(load_map(map_)):
            raise ConfigError(
                f"{key}: the map {map_} is one of the generated cities held out for evaluation (random_city with the "
                f"sizes and seeds {HELD_OUT_CITIES}, fireevac.world.generate.HELD_OUT_CITIES): train on other maps",
                key,
            )


def tie_weights(view: ActorCritic, model: ActorCritic) -> ActorCritic:
    """Make every parameter of ``view`` the very tensor of ``model`` at the same name (the two networks
    must have the same ``state_dict`` entries, as two generalists do), so that a gradient through either
    trains both; returns ``view``."""
    for name, module in view.named_modules():
        source = model.get_submodule(name)
        for key, param in list(module._parameters.items()):
            if param is not None:
                module._parameters[key] = source._parameters[key]
        if hasattr(module, "_init_flat_weights"):  # nn.LSTM keeps its own list of its weights
            module._init_flat_weights()
    return view


@dataclass
class World:
    """One world of the distribution: its environments, its network (the run's weights) and collector."""

    name: str
    env: FireEvacTorchEnv
    model: ActorCritic
    collector: RolloutCollector

    @property
    def frames_per_batch(self) -> int:
        return self.collector.frames_per_batch


def world_name(map_: str, env: FireEvacTorchEnv) -> str:
    """A world's name: its map, the map's size, its team and its crowd (``"default:25x25:hlr,llr:1"``)."""
    sim = env.sim
    return f"{map_}:{sim.H}x{sim.W}:{','.join(sim.layout.rescuers)}:{sim.layout.n_evacuees}"


def make_worlds(cfg: Any, model: ActorCritic, run_seed: int) -> list[World]:
    """The worlds of ``cfg.worlds`` (a ``TrainConfig``) beyond the run's own, each with a network that
    shares ``model``'s weights and a collector of ``cfg.rollout_len`` steps of its environments."""
    from fireevac.train.networks import build_actor_critic

    worlds = []
    for k, entry in enumerate(cfg.worlds, start=1):
        map_, num_envs, sim_config = world_settings(cfg, entry)
        env = FireEvacTorchEnv(num_envs, map_, cfg.scenario, sim_config, seed=run_seed + k * WORLD_SEED_STRIDE)
        view = build_actor_critic(env.sim.layout, (env.sim.H, env.sim.W), copy.deepcopy(model.cfg))
        tie_weights(view, model)
        view.train(model.training)
        worlds.append(World(world_name(map_, env), env, view, RolloutCollector(env, view, num_envs * cfg.rollout_len)))
    return worlds


def merge_stats(stats: list[EpisodeStats]) -> EpisodeStats:
    """The episodes of several collections as one record."""
    out = EpisodeStats()
    for s in stats:
        out.returns += s.returns
        out.lengths += s.lengths
        out.intercepted += s.intercepted
        out.capture_steps += s.capture_steps
    return out


__all__ = [
    "WORLD_KEYS", "World", "make_worlds", "merge_stats", "refuse_held_out_maps", "tie_weights", "world_name",
    "world_settings",
]  # fmt: skip
