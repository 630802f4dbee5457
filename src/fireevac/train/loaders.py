"""The trainer's checkpoint format, for the policy registry.

:mod:`fireevac.policies.registry` knows policies by name and checkpoint files
by format, and imports nothing of the trainer.  :data:`CHECKPOINT_FORMAT` is the
trainer's format for ``.pt`` files (training checkpoints, the exported and the
shipped policy, which ``"trained"`` names) and for run folders (their
``policy.pt`` or newest checkpoint); pyproject.toml declares it as an entry
point, which the registry loads when a checkpoint is first asked for.  This
module imports neither torch nor the rest of the trainer until a checkpoint is
loaded.
"""

from __future__ import annotations

from pathlib import Path

from fireevac.core.sim import Sim
from fireevac.policies.base import TeamPolicy
from fireevac.policies.registry import DIRECTORY, CheckpointFormat


def load_trained_policy(path: Path, sim: Sim, seed: int = 0) -> TeamPolicy:
    """A checkpoint file or run folder as a :class:`~fireevac.train.policy.TrainedTeam` acting
    deterministically (the loader registered here; ``seed`` is unused)."""
    from fireevac.train.policy import load_policy

    return load_policy(path, sim, deterministic=True)


def checkpoint_map_shape(path: Path) -> tuple[int, int] | None:
    """(H, W) of the maps a checkpoint file or run folder was made for (its grid observation's), None for
    a generalist's (``model.architecture = "generalist"``), which acts on any map; a file that is not a
    checkpoint raises ``CheckpointError`` (a ``ValueError``)."""
    from fireevac.train.checkpoint import load_checkpoint

    ckpt = load_checkpoint(path)
    if (ckpt["config"].get("model") or {}).get("architecture") == "generalist":
        return None
    grid = ckpt["shapes"]["grid"]
    return int(grid[-2]), int(grid[-1])


CHECKPOINT_FORMAT = CheckpointFormat(
    suffixes=(".pt", DIRECTORY), load=load_trained_policy, map_shape=checkpoint_map_shape
)
"""The trainer's checkpoint format, declared as an entry point of
:data:`fireevac.policies.registry.FORMAT_GROUP` in pyproject.toml."""
