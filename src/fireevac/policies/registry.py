"""The one policy registry: rescuer policies chosen by a string.

``make_policy(spec, sim)`` builds a :class:`~fireevac.policies.base.TeamPolicy`
for a batched ``Sim``: ``"trained"`` (the shipped recurrent policy), ``"ppo-scratch"`` (the shipped
from-scratch one),
``"scripted"`` (the belief-driven scripted team), ``"random"`` (uniform
actions), ``"none"`` (no rescuers at all; the Sim must be built with
``rescuers=()``), or a PATH to a checkpoint file or folder.

Checkpoints are built by loaders registered per file suffix with
:func:`register_checkpoint_loader`.  This module imports nothing of the
trainer: the trainer registers its loader (``.pt`` files and run folders,
which ``"trained"`` needs too) when :mod:`fireevac.train.loaders` is
imported, which the evaluation harness and the command line do.  The
command line and the evaluation harness delegate to this module.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from fireevac.core.sim import Sim
from fireevac.policies.base import NoRescuers, RandomTeam, TeamPolicy
from fireevac.policies.scripted import ScriptedConfig, ScriptedTeam

POLICY_NAMES: dict[str, str] = {
    "scripted": "belief-driven scripted team: the HLR sweeps unseen ground, the LLR chases sightings",
    "random": "uniform random actions within the bounds (a floor to beat)",
    "none": "no rescuers at all (the panic-only baseline)",
    "trained": "the shipped recurrent policy (src/fireevac/data/policies/trained.md says how it was made)",
    "ppo-scratch": "the shipped policy of the paper's PPO from random weights, no warm start "
    "(src/fireevac/data/policies/ppo-scratch.md)",
}
"""Policies selectable by name, with a help line each."""

SHIPPED_POLICY = "data/policies/trained.pt"
"""Path, inside the ``fireevac`` package, of the shipped trained policy (what ``"trained"`` loads)."""

SHIPPED_POLICIES: dict[str, str] = {"trained": SHIPPED_POLICY, "ppo-scratch": "data/policies/ppo-scratch.pt"}
"""The policies shipped inside the package, by name: path inside ``fireevac`` (each has a ``.md`` record
beside it)."""

CheckpointLoader = Callable[[Path, Sim, int], TeamPolicy]
"""``loader(path, sim, seed) -> TeamPolicy`` for one checkpoint file format."""

DIRECTORY = "/"
"""Key under which a loader of checkpoint *folders* (e.g. a training run's directory) is registered."""

_LOADERS: dict[str, CheckpointLoader] = {}


class PolicyError(ValueError):
    """A bad policy spec: an unknown name, a missing checkpoint, a format nobody loads, an unreadable file."""


def shipped_policy_path(name: str = "trained") -> Path:
    """Location of the shipped policy file ``name`` (:data:`SHIPPED_POLICIES`; it may not exist in a
    development checkout)."""
    from importlib.resources import files

    return Path(str(files("fireevac") / SHIPPED_POLICIES[name]))


def register_checkpoint_loader(suffix: str, loader: CheckpointLoader) -> None:
    """Make checkpoint files ending in ``suffix`` (e.g. ``".pt"``), or folders for ``suffix="/"``
    (:data:`DIRECTORY`), loadable by :func:`make_policy`; a later registration replaces an earlier one."""
    if suffix != DIRECTORY and not suffix.startswith("."):
        raise ValueError(f"checkpoint suffix must start with '.' (or be {DIRECTORY!r} for folders), got {suffix!r}")
    _LOADERS[suffix.lower()] = loader


def needs_rescuers(spec: str) -> bool:
    """False for ``"none"``: that policy runs on a Sim without rescuers."""
    return spec != "none"


def policy_label(spec: str) -> str:
    """Short name of a policy spec for file names and tables (a checkpoint's file stem)."""
    return spec if spec in POLICY_NAMES else Path(spec).stem


def _checkpoint_path(spec: str) -> Path:
    """The file or folder a spec loads: a shipped policy for its name, else the spec as a path."""
    return shipped_policy_path(spec) if spec in SHIPPED_POLICIES else Path(spec)


def _loader_for(spec: str) -> CheckpointLoader:
    path = _checkpoint_path(spec)
    if not path.exists():
        if spec in SHIPPED_POLICIES:
            what = "trained policy" if spec == "trained" else f"policy {spec!r}"
            raise PolicyError(f"the shipped {what} {path} is missing (train one with `fireevac train`)")
        raise PolicyError(f"policy {spec!r} is not one of {', '.join(POLICY_NAMES)} and, read as a checkpoint path, "
                          "was not found")  # fmt: skip
    key = DIRECTORY if path.is_dir() else path.suffix.lower()
    loader = _LOADERS.get(key)
    if loader is None:
        what = "checkpoint folders" if key == DIRECTORY else repr(path.suffix or "files without a suffix")
        known = ", ".join(sorted(_LOADERS)) or "none"
        raise PolicyError(
            f"cannot load checkpoint {str(path)!r}: no loader for {what} (registered formats: {known}; the "
            "trainer's, for .pt files and run folders, is registered by importing fireevac.train.loaders)"
        )
    return loader


def check_policy(spec: str) -> None:
    """Refuse a bad policy spec before any simulation is run (unknown name, missing file, no loader)."""
    if not isinstance(spec, str) or not spec:
        raise PolicyError(f"policy must be a name ({', '.join(POLICY_NAMES)}) or a checkpoint path, got {spec!r}")
    if spec not in POLICY_NAMES or spec in SHIPPED_POLICIES:
        _loader_for(spec)


def make_policy(spec: str, sim: Sim, seed: int = 0) -> TeamPolicy:
    """Build the policy ``spec`` for ``sim``; ``seed`` seeds a policy's own randomness."""
    check_policy(spec)
    if spec == "none":
        return NoRescuers(sim)
    if sim.M == 0:
        raise PolicyError(f"policy {spec!r} needs rescuers, but the simulation was built with rescuers=()")
    if spec == "scripted":
        return ScriptedTeam(sim, ScriptedConfig(seed=seed))
    if spec == "random":
        return RandomTeam(sim, seed=seed)
    path = _checkpoint_path(spec)
    loader = _loader_for(spec)
    try:
        team = loader(path, sim, seed)
    except PolicyError:
        raise
    except (OSError, ValueError, KeyError, RuntimeError) as exc:  # a file the loader cannot read
        raise PolicyError(f"cannot load checkpoint {str(path)!r}: {exc}") from exc
    return CheckedTeam(team, path)


class CheckedTeam:
    """A policy loaded from a file, with its actions checked: NaN or infinite ones (weights that
    overflow, or were corrupted) raise :class:`PolicyError` naming the file, rather than the core's
    refusal of the actions.  Everything else is the loaded policy's (``reset``, ``model``, ...)."""

    def __init__(self, team: TeamPolicy, path: Path):
        self.team, self.path = team, path
        self.name = getattr(team, "name", policy_label(str(path)))

    def act(self, obs: dict[str, np.ndarray], first: np.ndarray) -> np.ndarray:
        """The loaded policy's joint actions, refused unless every one is a finite number."""
        actions = self.team.act(obs, first)
        values = np.asarray(actions)
        if values.dtype.kind in "fc" and not np.isfinite(values).all():
            raise PolicyError(
                f"policy {self.path} produced invalid actions (NaN or infinite values: its weights overflow or are "
                "corrupt), which the rescuers cannot carry out"
            )
        return actions

    def __getattr__(self, name: str):
        if name == "team":  # not set yet (a copy being built): no recursion
            raise AttributeError(name)
        return getattr(self.team, name)
