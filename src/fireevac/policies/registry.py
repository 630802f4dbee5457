"""The one policy registry: rescuer policies chosen by a string.

``make_policy(spec, sim)`` builds a :class:`~fireevac.policies.base.TeamPolicy`
for a batched ``Sim``: ``"trained"`` (the shipped recurrent policy), ``"ppo-scratch"`` and ``"ppo-fast"``
(the shipped from-scratch ones of the paper's and the fast recipe), ``"generalist"`` (the shipped network of
any map, team and crowd), ``"scripted"`` (the belief-driven
scripted team), ``"random"`` (uniform actions), ``"none"`` (no rescuers at all; the Sim must be built
with ``rescuers=()``), or a PATH to a checkpoint file or folder.

Checkpoints are read by *checkpoint formats* (:class:`CheckpointFormat`), one per file suffix (or
:data:`DIRECTORY` for folders).  This module imports nothing of the trainer: a package declares its
formats as entry points of the group :data:`FORMAT_GROUP` (the trainer's, for ``.pt`` files and run
folders, is declared in fireevac's own ``pyproject.toml``), and the registry loads them the first
time a checkpoint is asked for, so nothing registers anything at import time.
:func:`register_checkpoint_loader` adds a loader from code (it wins over an entry point).
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass
from importlib.metadata import entry_points
from pathlib import Path

import numpy as np

from fireevac.core.sim import Sim
from fireevac.policies.base import NoRescuers, RandomTeam, TeamPolicy, for_execution
from fireevac.policies.scripted import ScriptedConfig, ScriptedTeam

POLICY_NAMES: dict[str, str] = {
    "scripted": "belief-driven scripted team: the HLR sweeps unseen ground, the LLR chases sightings",
    "random": "uniform random actions within the bounds (a floor to beat)",
    "none": "no rescuers at all (the panic-only baseline)",
    "trained": "the shipped recurrent policy (src/fireevac/data/policies/trained.md says how it was made)",
    "ppo-scratch": "the shipped policy of the paper's PPO from random weights, no warm start "
    "(src/fireevac/data/policies/ppo-scratch.md)",
    "ppo-fast": "the shipped policy of the fast recipe: PPO from random weights in a 600 s budget "
    "(src/fireevac/data/policies/ppo-fast.md)",
    "generalist": "the shipped generalist, one network for any map, team and crowd: a residual policy over "
    "the scripted team's proposal (src/fireevac/data/policies/generalist.md)",
}
"""Policies selectable by name, with a help line each."""

SHIPPED_POLICY = "data/policies/trained.pt"
"""Path, inside the ``fireevac`` package, of the shipped trained policy (what ``"trained"`` loads)."""

SHIPPED_POLICIES: dict[str, str] = {
    "trained": SHIPPED_POLICY,
    "ppo-scratch": "data/policies/ppo-scratch.pt",
    "ppo-fast": "data/policies/ppo-fast.pt",
    "generalist": "data/policies/generalist.pt",
}
"""The policies shipped inside the package, by name: path inside ``fireevac`` (each has a ``.md`` record
beside it)."""

CheckpointLoader = Callable[[Path, Sim, int], TeamPolicy]
"""``loader(path, sim, seed) -> TeamPolicy`` for one checkpoint file format."""

DIRECTORY = "/"
"""Key under which a loader of checkpoint *folders* (e.g. a training run's directory) is registered."""

FORMAT_GROUP = "fireevac.checkpoint_formats"
"""Entry-point group of checkpoint formats: each entry point names a :class:`CheckpointFormat`."""


class DefaultPolicy(str):
    """The value ``--policy`` takes when it is not given: equal to the name it holds, and marked so that a
    command can tell it from the same name given explicitly (:func:`resolve_policy`)."""


DEFAULT_POLICY = DefaultPolicy("trained")
"""The team ``demo``, ``simulate``, ``evaluate`` and ``reproduce`` run unless ``--policy`` says otherwise
(on a map the shipped trained policy does not fit, :data:`FALLBACK_POLICY`)."""
FALLBACK_POLICY = "scripted"
"""The team those commands run by default on a map of another size than the trained policy's."""


@dataclass(frozen=True)
class CheckpointFormat:
    """A checkpoint format: the suffixes it reads (``".pt"``, or :data:`DIRECTORY` for folders), how it
    builds a policy from a file, and, if it can tell, the (H, W) of the maps a file was made for (None: a
    policy that acts on maps of any size)."""

    suffixes: tuple[str, ...]
    load: CheckpointLoader
    map_shape: Callable[[Path], tuple[int, int] | None] | None = None


_LOADERS: dict[str, CheckpointLoader] = {}
"""Loaders registered from code, by suffix (they win over the entry points' formats)."""
_FORMATS: dict[str, CheckpointFormat] | None = None
"""The entry points' formats by suffix, once loaded (:func:`_entry_point_formats`)."""


class PolicyError(ValueError):
    """A bad policy spec: an unknown name, a missing checkpoint, a format nobody loads, an unreadable file."""


def shipped_policy_path(name: str = "trained") -> Path:
    """Location of the shipped policy file ``name`` (:data:`SHIPPED_POLICIES`; it may not exist in a
    development checkout)."""
    from importlib.resources import files

    return Path(str(files("fireevac") / SHIPPED_POLICIES[name]))


def _entry_point_formats() -> dict[str, CheckpointFormat]:
    """The checkpoint formats that installed packages declare (:data:`FORMAT_GROUP`), by suffix,
    loaded on first use."""
    global _FORMATS
    if _FORMATS is None:
        found: dict[str, CheckpointFormat] = {}
        for point in sorted(entry_points(group=FORMAT_GROUP), key=lambda p: p.name):
            fmt = point.load()
            for suffix in fmt.suffixes:
                found.setdefault(suffix.lower(), fmt)
        _FORMATS = found
    return _FORMATS


def _format_loader(suffix: str) -> CheckpointLoader | None:
    if suffix in _LOADERS:
        return _LOADERS[suffix]
    fmt = _entry_point_formats().get(suffix)
    return fmt.load if fmt is not None else None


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
    loader = _format_loader(key)
    if loader is None:
        what = "checkpoint folders" if key == DIRECTORY else repr(path.suffix or "files without a suffix")
        known = ", ".join(sorted(set(_LOADERS) | set(_entry_point_formats()))) or "none"
        raise PolicyError(
            f"cannot load checkpoint {str(path)!r}: no loader for {what} (registered formats: {known}; the "
            f"trainer's, for .pt files and run folders, is the entry point of {FORMAT_GROUP!r} that installing "
            "fireevac declares: reinstall it with pip install -e .)"
        )
    return loader


def check_policy(spec: str) -> None:
    """Refuse a bad policy spec before any simulation is run (unknown name, missing file, no loader)."""
    if not isinstance(spec, str) or not spec:
        raise PolicyError(f"policy must be a name ({', '.join(POLICY_NAMES)}) or a checkpoint path, got {spec!r}")
    if spec not in POLICY_NAMES or spec in SHIPPED_POLICIES:
        _loader_for(spec)


def make_policy(spec: str, sim: Sim, seed: int = 0) -> TeamPolicy:
    """Build the policy ``spec`` for ``sim``; ``seed`` seeds a policy's own randomness.  With
    ``comms.execution = "decentralized"`` it is one copy per rescuer, each on its own view
    (:func:`~fireevac.policies.base.for_execution`)."""
    check_policy(spec)
    return for_execution(sim, lambda: _build_policy(spec, sim, seed))


def _build_policy(spec: str, sim: Sim, seed: int) -> TeamPolicy:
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


def resolve_policy(spec: str, map: object) -> tuple[str, str | None]:
    """The policy a command runs, and a note to print if it is not the one asked for.

    The shipped trained policy's network reads the grid of the map it was trained on (25x25), so it
    cannot act on a map of another size.  When ``--policy`` was not given (``spec`` is the
    :data:`DEFAULT_POLICY` object) and ``map`` (a name, a path or a ``CityMap``) has another size, the
    scripted team runs instead, with a note saying why; an explicit ``--policy trained`` is kept (and
    refused with the checkpoint's own message)."""
    if not isinstance(spec, DefaultPolicy):
        return spec, None
    from fireevac.world.maps import CityMap, load_map

    path = shipped_policy_path()
    fmt = _entry_point_formats().get(path.suffix.lower())
    if not path.is_file() or fmt is None or fmt.map_shape is None:
        return str(spec), None  # the registry's own message says what is missing
    try:
        trained = fmt.map_shape(path)
    except (ValueError, OSError):
        return str(spec), None  # the registry's own message says what is wrong with it
    city = map if isinstance(map, CityMap) else load_map(map)  # type: ignore[arg-type]
    if trained is None or trained == city.shape:  # None: the policy acts on maps of any size
        return str(spec), None
    note = (f"the shipped trained policy acts on {trained[0]}x{trained[1]} maps (the map it was trained on), not "
            f"on the {city.shape[0]}x{city.shape[1]} map {city.name}: running the {FALLBACK_POLICY} team instead "
            "(choose one with --policy)")  # fmt: skip
    return FALLBACK_POLICY, note


def add_policy_argument(p: argparse.ArgumentParser, default: str | None = None) -> None:
    """``--policy NAME|PATH`` over this registry (:data:`POLICY_NAMES`)."""
    choices = "; ".join(f"{k}: {h}" for k, h in POLICY_NAMES.items())
    p.add_argument(
        "--policy",
        default=DefaultPolicy(default) if default else DEFAULT_POLICY,
        metavar="{" + ",".join(POLICY_NAMES) + ",PATH}",
        help=f"rescuer-team controller. {choices}; or PATH, a training checkpoint or run folder (default: %(default)s; "
        f"{FALLBACK_POLICY} on a map of another size than the one the trained policy was trained on)",
    )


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
