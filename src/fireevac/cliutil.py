"""What the command line's modules share: the user-error type, argparse types and common options
(``--set KEY=VALUE``, read by :func:`fireevac.settings.parse_assignments` into the settings of
:func:`fireevac.config.build_config`).

:mod:`fireevac.cli` (the entry point and ``demo``/``simulate``) and the
subcommands it imports on use (:mod:`fireevac.cli.evaluate`, ...) both
import this module, so no subcommand imports the entry point back.
"""

from __future__ import annotations

import argparse
import importlib
import os
from pathlib import Path


class UsageError(Exception):
    """A mistake in the user's input: printed as ``fireevac: error: <message>``, exit code 2."""


def check_output_path(path: str | Path, suffix: str | None = None) -> Path:
    """Refuse, before any work is done, an output path that cannot be written."""
    p = Path(path)
    if suffix is not None and p.suffix.lower() != suffix:
        raise UsageError(f"output file {str(p)!r} must end in {suffix}")
    if p.is_dir():
        raise UsageError(f"output path {str(p)!r} is a directory")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise UsageError(f"cannot write {str(p)!r}: directory {str(parent)!r} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK) or (p.exists() and not os.access(p, os.W_OK)):
        raise UsageError(f"cannot write {str(p)!r}: permission denied")
    return p


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {v}")
    return v


def non_negative_int(text: str) -> int:
    """argparse type: an integer >= 0."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {v}")
    return v


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}") from None
    if not v > 0 or v == float("inf"):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text}")
    return v


def add_world_arguments(p: argparse.ArgumentParser) -> None:
    """``--map`` and ``--scenario``, shared by every subcommand that builds a simulation."""
    p.add_argument(
        "--map",
        default="default",
        metavar="PATH",
        help="map file in the text format of the spec (one row per line; . # T A I), or the name of a "
        "shipped map (default: %(default)s)",
    )
    p.add_argument(
        "--scenario",
        default="default",
        metavar="PATH",
        help="scenario file (JSON: fire origins, start/safe-zone pairs); 'default' uses the file next to "
        "the map or derives one from the map, 'derived' always derives one (default: %(default)s)",
    )


SET_HELP = (
    "override a simulation setting; KEY is a SimConfig field or section.field, "
    "e.g. fire.p_fire=0.2, evacuee.panic_enabled=false, llr.speed=3, max_steps=150; a crowd and a team: "
    "n_evacuees=12, rescuers=hlr,llr,llr (or [hlr, llr, llr]), crowd.start=clustered, crowd.centre=[12,0], "
    "crowd.radius=3, crowd.safe_zones=[[0,24],[24,24]] (docs/model.md, 'Episode start'); VALUE is read as "
    "YAML; repeatable"
)
"""Help of ``--set`` on every subcommand that builds a simulation (keys and values: docs/model.md)."""


def add_set_argument(p: argparse.ArgumentParser, extra_help: str = "") -> None:
    """``--set KEY=VALUE`` (repeatable, into ``args.overrides``): simulation settings as
    ``fireevac simulate`` and ``fireevac train --set sim.KEY=VALUE`` take them; the command turns them
    into a ``SimConfig`` with :func:`fireevac.config.build_config` (after
    :func:`fireevac.settings.parse_assignments`)."""
    p.add_argument(
        "--set",
        dest="overrides",
        action="extend",
        nargs="+",
        default=[],
        metavar="KEY=VALUE",
        help=SET_HELP + extra_help,
    )


TRAIN_EXTRA = ("torch", "torchrl", "tensordict", "tensorboard")
"""The packages of the ``[train]`` extra: the trainer and the learned policies need them; the environments,
the scripted team, ``simulate``, ``evaluate`` and ``demo`` run without them."""
TRAIN_EXTRA_INSTALL = "pip install 'fireevac[train]'"
"""How to install the ``[train]`` extra."""


def train_extra_missing() -> str | None:
    """The first package of :data:`TRAIN_EXTRA` that the trainer imports and cannot be imported, or None."""
    for name in TRAIN_EXTRA[:3]:  # TensorBoard is imported only by a training run's writer
        try:
            importlib.import_module(name)
        except ImportError:
            return name
    return None


def train_extra_note(missing: str) -> str:
    """What to say when :data:`TRAIN_EXTRA`'s package ``missing`` is not installed."""
    return (f"{missing} is not installed: training and the learned policies need the training extra "
            f"(torch, TorchRL, TensorDict, TensorBoard): {TRAIN_EXTRA_INSTALL}")  # fmt: skip
