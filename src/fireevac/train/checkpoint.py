"""Training checkpoints: atomic writes, safe loads, shape checks (issue 4, point 5).

A checkpoint is a ``torch.save`` file of plain containers and tensors only
(config as a plain dict, shapes as lists), so that it loads with
``torch.load(..., weights_only=True)``: nothing is ever unpickled beyond
tensors and builtin types.  Writes go to a temporary file in the same folder
and are moved into place with ``os.replace``, so a kill mid-write leaves the
previous file intact and never a torn one.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import torch

from fireevac.atomic import atomic_write

FORMAT = "fireevac-ppo-checkpoint"
"""Value of the ``"format"`` entry that marks a fireevac checkpoint."""
FORMAT_VERSION = 1
"""Layout version of the checkpoint dict."""
CKPT_RE = re.compile(r"^ckpt_(\d+)\.pt$")
"""File names of the periodic checkpoints in a run's ``checkpoints/`` folder."""


class CheckpointError(ValueError):
    """A file is not a fireevac checkpoint or does not fit the simulation."""


def atomic_torch_save(obj: Any, path: str | Path) -> Path:
    """``torch.save`` to ``path`` through a temporary file and ``os.replace`` (fsynced)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return atomic_write(path, lambda f: torch.save(obj, f), fsync=True)


POLICY_FILE = "policy.pt"
"""File name of a run's policy in its folder (written by the trainer, see ``Trainer.policy_path``)."""


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Load and validate a checkpoint file (``weights_only=True``).  A run folder stands for its
    policy (``policy.pt``) or, before one is written, its newest checkpoint.

    Raises :class:`CheckpointError` naming the file when it is missing, not a
    torch file, holds anything but tensors and builtin types, or lacks the
    fireevac checkpoint marker and entries.
    """
    path = Path(path)
    if path.is_dir():
        found = path / POLICY_FILE if (path / POLICY_FILE).is_file() else latest_checkpoint(path)
        if found is None:
            raise CheckpointError(
                f"{path} is a folder without a policy or checkpoints (looked for {POLICY_FILE}, checkpoints/ckpt_*.pt)"
            )
        path = found
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - any failure to read means "not a checkpoint"
        first = next((line for line in str(e).splitlines() if line.strip()), type(e).__name__)
        raise CheckpointError(
            f"{path} is not a fireevac checkpoint (torch.load with weights_only=True failed: {first[:300]})"
        ) from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a fireevac checkpoint (no {FORMAT!r} marker)")
    if ckpt.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(
            f"{path} has checkpoint format version {ckpt.get('format_version')}, this fireevac reads {FORMAT_VERSION}"
        )
    missing = [k for k in ("config", "frames", "model", "shapes") if k not in ckpt]
    if missing:
        raise CheckpointError(f"{path} is an incomplete fireevac checkpoint (missing {', '.join(missing)})")
    ckpt["path"] = str(path)
    return ckpt


def shapes_of(vector_size: int, grid_shape: tuple[int, ...], action_size: int) -> dict[str, list[int]]:
    """The observation and action shapes a checkpoint records."""
    return {"vector": [int(vector_size)], "grid": [int(x) for x in grid_shape], "action": [int(action_size)]}


def check_shapes(ckpt: dict[str, Any], expected: dict[str, list[int]]) -> None:
    """Refuse a checkpoint made for another observation or action shape."""
    got = {k: list(v) for k, v in ckpt["shapes"].items()}
    if got != expected:
        raise CheckpointError(
            f"checkpoint {ckpt.get('path', '')} was made for observation vector {got.get('vector')}, "
            f"grid {got.get('grid')} and action {got.get('action')}, but this simulation has vector "
            f"{expected['vector']}, grid {expected['grid']} and action {expected['action']} "
            "(another map size or team?)"
        )


def latest_checkpoint(run_dir: str | Path) -> Path | None:
    """The checkpoint with the most frames in ``run_dir/checkpoints`` (or None)."""
    folder = Path(run_dir) / "checkpoints"
    if not folder.is_dir():
        return None
    found = [(int(m.group(1)), p) for p in folder.iterdir() if (m := CKPT_RE.match(p.name))]
    return max(found)[1] if found else None


def prune_checkpoints(run_dir: str | Path, keep: int) -> None:
    """Delete all but the ``keep`` newest periodic checkpoints; the newest is always kept (it is
    the run's resume point and may be its policy)."""
    folder = Path(run_dir) / "checkpoints"
    found = sorted((int(m.group(1)), p) for p in folder.iterdir() if (m := CKPT_RE.match(p.name)))
    for _, p in found[: max(0, len(found) - max(keep, 1))]:
        p.unlink(missing_ok=True)
