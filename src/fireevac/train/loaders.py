"""The trainer's checkpoint format, for the policy registry.

:mod:`fireevac.policies.registry` knows policies by name and checkpoint files
by loader, and imports nothing of the trainer.  :func:`register` registers the
trainer's loader there for ``.pt`` files (training checkpoints, the exported
and the shipped policy, which ``"trained"`` names) and for run folders (their
``policy.pt`` or newest checkpoint).  This module imports neither torch nor the
rest of the trainer until a checkpoint is loaded, so the evaluation harness
(:mod:`fireevac.eval.runner`, on import) and the command line call
:func:`register` at no cost: ``--policy trained``, ``--policy PATH`` and
``fireevac.eval.evaluate_cell("trained", ...)`` work there.
"""

from __future__ import annotations

from pathlib import Path

from fireevac.core.sim import Sim
from fireevac.policies.base import TeamPolicy
from fireevac.policies.registry import DIRECTORY, register_checkpoint_loader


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
