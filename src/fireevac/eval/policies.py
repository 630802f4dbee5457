"""Rescuer policies for evaluation, chosen by a string (issue 3, point 2).

``make_policy(spec, sim)`` builds a :class:`~fireevac.policies.base.TeamPolicy`
for a batched ``Sim``: ``"scripted"`` (the belief-driven scripted team),
``"random"`` (uniform actions), ``"none"`` (no rescuers at all; the Sim must be
built with ``rescuers=()``), or a PATH to a trained checkpoint.  Checkpoints
are loaded by loaders registered per file suffix with
:func:`register_checkpoint_loader` (training lands in a later issue, so none is
registered yet and a checkpoint path gives a clear error).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from fireevac.core.sim import Sim
from fireevac.eval.scenarios import EvalError
from fireevac.policies.base import NoRescuers, RandomTeam, TeamPolicy

POLICY_NAMES: dict[str, str] = {
    "scripted": "belief-driven scripted team: the HLR sweeps unseen ground, the LLR chases sightings",
    "random": "uniform random actions within the bounds (a floor to beat)",
    "none": "no rescuers at all (the panic-only baseline)",
}
"""Policies selectable by name, with a help line each."""

CheckpointLoader = Callable[[Path, Sim, int], TeamPolicy]
"""``loader(path, sim, seed) -> TeamPolicy`` for one checkpoint file format."""

_LOADERS: dict[str, CheckpointLoader] = {}


def register_checkpoint_loader(suffix: str, loader: CheckpointLoader) -> None:
    """Make checkpoint files ending in ``suffix`` (e.g. ``".pt"``) loadable by :func:`make_policy`."""
    if not suffix.startswith("."):
        raise ValueError(f"checkpoint suffix must start with '.', got {suffix!r}")
    _LOADERS[suffix.lower()] = loader


def needs_rescuers(spec: str) -> bool:
    """False for ``"none"``: that policy runs on a Sim without rescuers."""
    return spec != "none"


def policy_label(spec: str) -> str:
    """Short name of a policy spec for file names and tables (a checkpoint's file stem)."""
    return spec if spec in POLICY_NAMES else Path(spec).stem


def _loader_for(spec: str) -> CheckpointLoader:
    path = Path(spec)
    if not path.is_file():
        what = "is a directory, not a checkpoint file" if path.is_dir() else "was not found"
        raise EvalError(
            f"policy {spec!r} is not one of {', '.join(POLICY_NAMES)} and, read as a checkpoint path, {what}"
        )
    loader = _LOADERS.get(path.suffix.lower())
    if loader is None:
        known = ", ".join(sorted(_LOADERS)) or "none yet: loading trained checkpoints is not supported yet"
        raise EvalError(f"cannot load checkpoint {spec!r}: no loader for {path.suffix or 'files without a suffix'!r} "
                        f"(registered formats: {known})")  # fmt: skip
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
    return _loader_for(spec)(Path(spec), sim, seed)
