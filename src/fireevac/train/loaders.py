"""The trainer's checkpoint format, for the policy registry.

:mod:`fireevac.policies.registry` knows policies by name and checkpoint files
by loader, and imports nothing of the trainer.  :func:`register` registers the
trainer's loader there for ``.pt`` files (training checkpoints, the exported
and the shipped policy, which ``"trained"`` names) and for run folders (their
``policy.pt`` or newest checkpoint).  This module imports neither torch nor the
rest of the trainer until a checkpoint is loaded, so the evaluation harness
(:mod:`fireevac.eval.runner`, on import) and the command line call
:func:`register` at no cost: ``--policy trained``, ``--policy PATH`` and
``fireevac.eval.evaluate_cell("trained", ...)`` work there.  :func:`resolve_policy` picks the team the
command line runs when ``--policy`` is not given (the trained one only on maps of its size).
"""

from __future__ import annotations

from pathlib import Path

from fireevac.cliutil import FALLBACK_POLICY, DefaultPolicy
from fireevac.core.sim import Sim
from fireevac.policies.base import TeamPolicy
from fireevac.policies.registry import DIRECTORY, register_checkpoint_loader, shipped_policy_path


def load_trained_policy(path: Path, sim: Sim, seed: int = 0) -> TeamPolicy:
    """A checkpoint file or run folder as a :class:`~fireevac.train.policy.TrainedTeam` acting
    deterministically (the loader registered here; ``seed`` is unused)."""
    from fireevac.train.policy import load_policy

    return load_policy(path, sim, deterministic=True)


def checkpoint_map_shape(path: Path) -> tuple[int, int]:
    """(H, W) of the maps a checkpoint file or run folder was made for (its grid observation's);
    a file that is not a checkpoint raises ``CheckpointError`` (a ``ValueError``)."""
    from fireevac.train.checkpoint import load_checkpoint

    grid = load_checkpoint(path)["shapes"]["grid"]
    return int(grid[-2]), int(grid[-1])


def register() -> None:
    """Register :func:`load_trained_policy` for ``.pt`` files and run folders (again: no change)."""
    register_checkpoint_loader(".pt", load_trained_policy)
    register_checkpoint_loader(DIRECTORY, load_trained_policy)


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
    if not path.is_file():
        return str(spec), None  # the registry's own message says it is missing
    try:
        trained = checkpoint_map_shape(path)
    except (ValueError, OSError):
        return str(spec), None  # the registry's own message says what is wrong with it
    city = map if isinstance(map, CityMap) else load_map(map)  # type: ignore[arg-type]
    if trained == city.shape:
        return str(spec), None
    note = (f"the shipped trained policy acts on {trained[0]}x{trained[1]} maps (the map it was trained on), not "
            f"on the {city.shape[0]}x{city.shape[1]} map {city.name}: running the {FALLBACK_POLICY} team instead "
            "(choose one with --policy)")  # fmt: skip
    return FALLBACK_POLICY, note
