"""Training checkpoints: atomic writes, safe loads, shape checks, and the repairs of a run folder
before a resume.

A checkpoint is a ``torch.save`` file of plain containers and tensors only
(config as a plain dict, shapes as lists), so that it loads with
``torch.load(..., weights_only=True)``: nothing is ever unpickled beyond
tensors and builtin types.  Loading also refuses entries of the wrong kind and
NaN or infinite weights.  Writes go to a temporary file in the same folder
and are moved into place with ``os.replace``, so a kill mid-write leaves the
previous file intact and never a torn one.  :func:`prepare_resume` picks the
newest checkpoint that loads, removes the temporary files of killed writes
and cuts ``scalars.csv`` back to that checkpoint.
"""

from __future__ import annotations

import csv
import io
import math
import pickle
import re
import sys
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
TEMP_RE = re.compile(r"^\..+\.tmp$")
"""Names of the temporary files of :func:`fireevac.atomic.atomic_write` (``.<name>.<random>.tmp``);
one left in a run folder is the remains of a write that was killed."""
CORRUPT_SUFFIX = ".corrupt"
"""Added to the name of a checkpoint that resume found unreadable and moved aside."""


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
    except pickle.UnpicklingError:  # weights_only refused a global: code or a foreign object
        raise CheckpointError(
            f"{path} is not a fireevac checkpoint (it holds Python objects other than tensors and plain "
            "containers, and fireevac never loads those: loading them could run code from the file)"
        ) from None
    except Exception:  # noqa: BLE001 - any other failure to read means "not a checkpoint"
        raise CheckpointError(
            f"{path} is not a fireevac checkpoint (not a readable torch file: truncated, corrupt or another format)"
        ) from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a fireevac checkpoint (no {FORMAT!r} marker)")
    if ckpt.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(
            f"{path} has checkpoint format version {_short(ckpt.get('format_version'))}, "
            f"this fireevac reads {FORMAT_VERSION}"
        )
    missing = [k for k in ("config", "frames", "model", "shapes") if k not in ckpt]
    if missing:
        raise CheckpointError(f"{path} is an incomplete fireevac checkpoint (missing {', '.join(missing)})")
    _check_entries(ckpt, path)
    ckpt["path"] = str(path)
    return ckpt


def _short(value: Any, limit: int = 80) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _check_entries(ckpt: dict[str, Any], path: Path) -> None:
    """Refuse entries of the wrong kind (each would fail later with a traceback) and non-finite weights."""

    def bad(entry: str, want: str) -> CheckpointError:
        return CheckpointError(
            f"{path} is a malformed fireevac checkpoint: {entry!r} must be {want}, got {_short(ckpt[entry])}"
        )

    if not isinstance(ckpt["config"], dict):
        raise bad("config", "a mapping of training settings")
    frames = ckpt["frames"]
    if not isinstance(frames, int) or isinstance(frames, bool) or frames < 0:
        raise bad("frames", "a non-negative integer")
    shapes = ckpt["shapes"]
    if (
        not isinstance(shapes, dict)
        or set(shapes) != {"vector", "grid", "action"}
        or not all(isinstance(v, list | tuple) and v for v in shapes.values())
        or not all(isinstance(x, int) and not isinstance(x, bool) and x > 0 for v in shapes.values() for x in v)
    ):
        raise bad("shapes", "a mapping of vector, grid and action to lists of positive integers")
    model = ckpt["model"]
    if not isinstance(model, dict) or not all(isinstance(k, str) and torch.is_tensor(v) for k, v in model.items()):
        raise bad("model", "a mapping of parameter names to tensors")
    if not {"action_low", "action_high"} <= set(model):
        raise bad("model", "a state dict with the action bounds (action_low, action_high)")
    for name, tensor in model.items():
        if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
            raise CheckpointError(
                f"{path} holds NaN or infinite weights (first in {name}): the run that wrote it diverged"
            )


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
    the run's resume point and may be its policy).  Temporary files of killed checkpoint writes go
    too (the run writes one checkpoint at a time, and this one is complete)."""
    folder = Path(run_dir) / "checkpoints"
    found = sorted((int(m.group(1)), p) for p in folder.iterdir() if (m := CKPT_RE.match(p.name)))
    for _, p in found[: max(0, len(found) - max(keep, 1))]:
        p.unlink(missing_ok=True)
    remove_temporaries(folder)


# ----------------------------------------------------------------------------
# resume
# ----------------------------------------------------------------------------
def remove_temporaries(folder: str | Path) -> list[Path]:
    """Delete the temporary files of interrupted atomic writes in ``folder`` (not below it)."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    gone = [p for p in folder.iterdir() if TEMP_RE.match(p.name) and p.is_file()]
    for p in gone:
        p.unlink(missing_ok=True)
    return gone


def newest_intact_checkpoint(run_dir: str | Path) -> tuple[dict[str, Any], list[tuple[Path, str]]]:
    """The newest checkpoint of ``run_dir`` that loads, and the newer ones that did not (path,
    reason).  Raises :class:`CheckpointError` when there is none, giving each one's reason."""
    run_dir = Path(run_dir)
    folder = run_dir / "checkpoints"
    names = folder.iterdir() if folder.is_dir() else ()
    found = sorted(((int(m.group(1)), p) for p in names if (m := CKPT_RE.match(p.name))), reverse=True)
    if not found:
        raise CheckpointError(f"{run_dir} holds no checkpoint to resume from (looked in {folder})")
    skipped: list[tuple[Path, str]] = []
    for _, path in found:
        try:
            return load_checkpoint(path), skipped
        except CheckpointError as exc:
            skipped.append((path, str(exc)))
    reasons = "; ".join(reason for _, reason in skipped)
    raise CheckpointError(f"{run_dir} holds no intact checkpoint to resume from: {reasons}")


def truncate_scalars(path: str | Path, frames: int) -> int:
    """Rewrite the run's ``scalars.csv`` without the rows logged past ``frames`` (and any row a kill
    left half-written), so that a resumed run logs each (frames, tag) once; returns the rows dropped."""
    path = Path(path)
    if not path.is_file():
        return 0
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        return 0
    header, body = rows[0], rows[1:]

    def keep(row: list[str]) -> bool:
        if len(row) != len(header):
            return False
        try:
            return int(row[0]) <= frames and math.isfinite(float(row[-1]))
        except ValueError:
            return False

    kept = [row for row in body if keep(row)]
    if len(kept) < len(body):
        text = io.StringIO(newline="")
        csv.writer(text).writerows([header, *kept])
        atomic_write(path, lambda f: f.write(text.getvalue().encode()))
    return len(body) - len(kept)


def prepare_resume(run_dir: str | Path) -> dict[str, Any]:
    """Get ``run_dir`` ready to continue and return the checkpoint it continues from: the newest
    intact one (newer unreadable ones are moved aside, with a note on stderr saying which and why),
    without the temporary files of killed writes, and with ``scalars.csv`` cut back to that
    checkpoint's frame count (the trainer's TensorBoard writer purges the event files likewise)."""
    run_dir = Path(run_dir)
    ckpt, skipped = newest_intact_checkpoint(run_dir)
    for path, reason in skipped:
        aside = path.with_name(path.name + CORRUPT_SUFFIX)
        path.replace(aside)
        print(f"fireevac train: skipping {reason}; moved it to {aside.name}", file=sys.stderr)
    if skipped:
        print(
            f"fireevac train: resuming from {Path(ckpt['path']).name} ({ckpt['frames']} frames), the newest intact "
            "checkpoint",
            file=sys.stderr,
        )
    remove_temporaries(run_dir)
    remove_temporaries(run_dir / "checkpoints")
    truncate_scalars(run_dir / "scalars.csv", int(ckpt["frames"]))
    return ckpt
