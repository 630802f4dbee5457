"""The networks ``model.architecture`` names and the one builder of them: ``"joint"``
(:class:`fireevac.train.model.ActorCritic`, the paper's), ``"team"``
(:class:`fireevac.train.team_model.TeamActorCritic`) and ``"generalist"``
(:class:`fireevac.train.generalist_model.GeneralistActorCritic`)."""

from __future__ import annotations

import dataclasses

from fireevac.core.layout import Layout
from fireevac.train.generalist_model import GeneralistActorCritic
from fireevac.train.model import ActorCritic, ModelConfig
from fireevac.train.team_model import TeamActorCritic

ARCHITECTURES = ("auto", "joint", "team", "generalist")
"""Values of ``ModelConfig.architecture``."""
DEFAULT_TEAM = (("hlr", "llr"), 1)
"""The paper's team (rescuer kinds, number of evacuees), for which "auto" is "joint"."""


def resolve_architecture(architecture: str, rescuers: tuple[str, ...] | list[str], n_evacuees: int) -> str:
    """The network a ``model.architecture`` setting builds for a team: "auto" is "joint" for the default
    team (1 HLR + 1 LLR, 1 evacuee) and "team" for any other; "joint", "team" and "generalist" are
    themselves."""
    if architecture not in ARCHITECTURES:
        raise ValueError(f"model.architecture must be one of {', '.join(ARCHITECTURES)}, got {architecture!r}")
    if architecture != "auto":
        return architecture
    return "joint" if (tuple(rescuers), int(n_evacuees)) == DEFAULT_TEAM else "team"


def with_resolved_architecture(cfg, sim):
    """A ``TrainConfig`` with ``model.architecture`` resolved for the team of ``sim`` (its ``SimConfig``,
    ``cfg.sim_config()``): "auto" becomes "joint" or "team", as a run records it in ``config.yaml`` and its
    checkpoints."""
    arch = resolve_architecture(cfg.model.architecture, sim.rescuers, sim.n_evacuees)
    return dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, architecture=arch))


def build_actor_critic(layout: Layout, grid_size: tuple[int, int], cfg: ModelConfig) -> ActorCritic:
    """The network ``cfg.architecture`` names for the team and observation of ``layout`` (the simulator's,
    ``Sim.layout``) on a map of ``grid_size`` (H, W) cells; its ``cfg`` holds the resolved architecture."""
    arch = resolve_architecture(cfg.architecture, layout.rescuers, layout.n_evacuees)
    cfg = dataclasses.replace(cfg, architecture=arch)
    if cfg.scripted_hint and arch != "generalist":
        raise ValueError(f"model.scripted_hint is an input of the generalist network only, not of {arch!r}")
    if cfg.architecture == "joint":
        return ActorCritic(layout, grid_size, cfg)
    if cfg.architecture == "generalist":
        return GeneralistActorCritic(layout, grid_size, cfg)
    return TeamActorCritic(layout, grid_size, cfg)


__all__ = ["ARCHITECTURES", "DEFAULT_TEAM", "build_actor_critic", "resolve_architecture", "with_resolved_architecture"]
