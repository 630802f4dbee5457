"""The one policy registry: rescuer policies chosen by a string (issue 3, point 2).

``make_policy(spec, sim)`` builds a :class:`~fireevac.policies.base.TeamPolicy`
for a batched ``Sim``: ``"trained"`` (the shipped recurrent policy),
``"scripted"`` (the belief-driven scripted team), ``"random"`` (uniform
actions), ``"none"`` (no rescuers at all; the Sim must be built with
``rescuers=()``), or a PATH to a training checkpoint or run folder.
Checkpoints are loaded by loaders registered per file suffix with
:func:`register_checkpoint_loader`; the training package registers its own
lazily (:data:`CHECKPOINT_PLUGINS`), so nothing here imports torch until a
checkpoint is used.  The command line delegates to this module.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from pathlib import Path

from fireevac.core.sim import Sim
from fireevac.eval.scenarios import EvalError
from fireevac.policies.base import NoRescuers, RandomTeam, TeamPolicy

POLICY_NAMES: dict[str, str] = {
    "scripted": "belief-driven scripted team: the HLR sweeps unseen ground, the LLR chases sightings",
    "random": "uniform random actions within the bounds (a floor to beat)",
    "none": "no rescuers at all (the panic-only baseline)",
    "trained": "the shipped recurrent policy (src/fireevac/data/policies/trained.md says how it was made)",
}
"""Policies selectable by name, with a help line each."""

CheckpointLoader = Callable[[Path, Sim, int], TeamPolicy]
"""``loader(path, sim, seed) -> TeamPolicy`` for one checkpoint file format."""

DIRECTORY = "/"
"""Key under which a loader of checkpoint *folders* (e.g. a training run's directory) is registered."""

CHECKPOINT_PLUGINS: tuple[str, ...] = ("fireevac.train.policy:register_checkpoint_loader",)
"""``"module:function"`` registrars called (once, lazily) the first time a path has no loader:
the training package registers its ``.pt`` loader this way without the harness importing torch."""

_LOADERS: dict[str, CheckpointLoader] = {}
_plugins_loaded = False


def register_checkpoint_loader(suffix: str, loader: CheckpointLoader) -> None:
    """Make checkpoint files ending in ``suffix`` (e.g. ``".pt"``), or folders for ``suffix="/"``
    (:data:`DIRECTORY`), loadable by :func:`make_policy`."""
    if suffix != DIRECTORY and not suffix.startswith("."):
        raise ValueError(f"checkpoint suffix must start with '.' (or be {DIRECTORY!r} for folders), got {suffix!r}")
    _LOADERS[suffix.lower()] = loader


def _load_plugins() -> list[str]:
    """Call the registrars of :data:`CHECKPOINT_PLUGINS`; returns why any could not be used."""
    global _plugins_loaded
    problems: list[str] = []
    if _plugins_loaded:
        return problems
    _plugins_loaded = True
    for target in CHECKPOINT_PLUGINS:
        module, _, attr = target.partition(":")
        try:
            getattr(importlib.import_module(module), attr)()
        except ImportError as exc:
            problems.append(f"{module} could not be imported ({exc})")
    return problems


def needs_rescuers(spec: str) -> bool:
    """False for ``"none"``: that policy runs on a Sim without rescuers."""
    return spec != "none"


def policy_label(spec: str) -> str:
    """Short name of a policy spec for file names and tables (a checkpoint's file stem)."""
    return spec if spec in POLICY_NAMES else Path(spec).stem


def _loader_for(spec: str) -> CheckpointLoader:
    path = Path(spec)
    if not path.exists():
        raise EvalError(f"policy {spec!r} is not one of {', '.join(POLICY_NAMES)} and, read as a checkpoint path, "
                        "was not found")  # fmt: skip
    key = DIRECTORY if path.is_dir() else path.suffix.lower()
    problems = _load_plugins() if key not in _LOADERS else []
    loader = _LOADERS.get(key)
    if loader is None:
        what = "checkpoint folders" if key == DIRECTORY else repr(path.suffix or "files without a suffix")
        known = ", ".join(sorted(_LOADERS)) or "none yet: loading trained checkpoints is not supported yet"
        why = f"; {'; '.join(problems)}" if problems else ""
        raise EvalError(f"cannot load checkpoint {spec!r}: no loader for {what} (registered formats: {known}){why}")
    return loader


def check_policy(spec: str) -> None:
    """Refuse a bad policy spec before any simulation is run (unknown name, missing file, no loader)."""
    if not isinstance(spec, str) or not spec:
        raise EvalError(f"policy must be a name ({', '.join(POLICY_NAMES)}) or a checkpoint path, got {spec!r}")
    if spec not in POLICY_NAMES:
        _loader_for(spec)


def make_policy(spec: str, sim: Sim, seed: int = 0) -> TeamPolicy:
    """Build the policy ``spec`` for ``sim``; ``seed`` seeds a policy's own randomness."""
    check_policy(spec)
    if spec == "none":
        return NoRescuers(sim)
    if sim.M == 0:
        raise EvalError(f"policy {spec!r} needs rescuers, but the simulation was built with rescuers=()")
    if spec == "scripted":
        from fireevac.policies.scripted import ScriptedConfig, ScriptedTeam

        return ScriptedTeam(sim, ScriptedConfig(seed=seed))
    if spec == "random":
        return RandomTeam(sim, seed=seed)
    if spec == "trained":
        from fireevac.train.policy import shipped_policy_path

        spec = str(shipped_policy_path())
    loader = _loader_for(spec)
    try:
        return loader(Path(spec), sim, seed)
    except EvalError:
        raise
    except (OSError, ValueError, KeyError, RuntimeError) as exc:  # a file the loader cannot read
        raise EvalError(f"cannot load checkpoint {spec!r}: {exc}") from exc
