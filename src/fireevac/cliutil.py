"""What the command line's modules share: the user-error type, argparse types, common options and
the ``--set KEY=VALUE`` parser (:func:`parse_overrides`, :func:`build_config`).

:mod:`fireevac.cli` (the entry point and ``demo``/``simulate``) and the
subcommands it imports on use (:mod:`fireevac.cli.evaluate`, ...) both
import this module, so no subcommand imports the entry point back.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml

from fireevac.config import ConfigError, SimConfig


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


def parse_number(text: str) -> int | float | str:
    """``text`` as the int or float it spells (``"12"``, ``"1e3"``, ``"-2.5"``), else unchanged."""
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


def described_range(key: str) -> str | None:
    """The allowed values of the simulation setting ``key`` (``llr__speed``), as a message gives
    them (``an integer >= 1 and <= 1024``), or None for a key without a declared range."""
    from fireevac.config import SimConfig, allowed_range

    try:
        allowed = allowed_range(SimConfig(), tuple(key.split("__", 1)))
    except AttributeError:
        return None
    return allowed.describe() if allowed is not None else None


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
    "override a simulation setting; KEY is a SimConfig field or section__field (section.field also works), "
    "e.g. fire__p_fire=0.2, evacuee__panic_enabled=false, llr__speed=3, max_steps=150; a crowd and a team: "
    "n_evacuees=12, rescuers=hlr,llr,llr (or [hlr, llr, llr]), crowd__start=clustered, crowd__centre=[12,0], "
    "crowd__radius=3, crowd__safe_zones=[[0,24],[24,24]] (docs/model.md, 'Episode start'); VALUE is read as "
    "YAML; repeatable"
)
"""Help of ``--set`` on every subcommand that builds a simulation (keys and values: docs/model.md)."""


def add_set_argument(p: argparse.ArgumentParser, extra_help: str = "") -> None:
    """``--set KEY=VALUE`` (repeatable, into ``args.overrides``): simulation settings as
    ``fireevac simulate`` and ``fireevac train --set sim.KEY=VALUE`` take them; the command turns them
    into a ``SimConfig`` with :func:`build_config` (after :func:`parse_overrides`)."""
    p.add_argument(
        "--set",
        dest="overrides",
        action="extend",
        nargs="+",
        default=[],
        metavar="KEY=VALUE",
        help=SET_HELP + extra_help,
    )


# ----------------------------------------------------------------------------
# --set KEY=VALUE: the simulation settings of every command that builds a simulation
# ----------------------------------------------------------------------------
def parse_overrides(items: Sequence[str] | None) -> dict[str, Any]:
    """``["fire__p_fire=0.2", "rescuers=[hlr, llr]"]`` to a dict; values are parsed as YAML
    scalars or lists (``0.2``, ``true``, ``null``, ``[1, 2]``).  ``section.field`` is accepted
    as a spelling of ``section__field``."""
    out: dict[str, Any] = {}
    for item in items or ():
        key, sep, raw = item.partition("=")
        key = key.strip().replace(".", "__")
        if not sep or not key:
            raise UsageError(f"--set expects key=value, got {item!r}")
        try:
            value = yaml.safe_load(raw) if raw.strip() else None
        except yaml.YAMLError as exc:
            problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
            raise UsageError(f"--set {key}: cannot read {raw!r} as a YAML value ({problem})") from None
        if isinstance(value, dict):
            raise UsageError(f"--set {key}: give one field at a time (section__field=value), got a mapping")
        out[key] = tuple(value) if isinstance(value, list) else value
    return out


def _current_value(cfg: SimConfig, key: str) -> Any:
    """The value ``key`` (``field`` or ``section__field``) has in ``cfg``; ``_MISSING`` if none."""
    obj: Any = cfg
    for part in key.split("__", 1):
        if not dataclasses.is_dataclass(obj) or part not in {f.name for f in dataclasses.fields(obj)}:
            return _MISSING
        obj = getattr(obj, part)
    return obj


_MISSING = object()


def _coerce(key: str, value: Any, current: Any) -> Any:
    """Check a ``--set`` value against the type of the setting it replaces (ints are accepted for floats)."""

    def bad(kind: str) -> UsageError:
        return UsageError(f"--set {key}={value!r}: expected {described_range(key) or kind}")

    if current is _MISSING or current is None or value is None and current is None:
        return value
    if isinstance(value, str) and isinstance(current, int | float) and not isinstance(current, bool):
        value = parse_number(value)  # YAML 1.1 reads 1e3 as a string
    if isinstance(current, int) and isinstance(value, float) and value.is_integer():
        value = int(value)  # 2e2 for an integer setting; the range check sees its true size
    if isinstance(current, bool):
        if not isinstance(value, bool):
            raise bad("true or false")
        return value
    if isinstance(current, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise bad("an integer")
        return value
    if isinstance(current, float):
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise bad("a number")
        return float(value)
    if isinstance(current, str):
        if not isinstance(value, str):
            raise bad("a string")
        return value
    if isinstance(current, tuple):
        if isinstance(value, str) and "," in value:  # rescuers=hlr,llr,llr, crowd__centre=12,0
            value = [parse_number(v.strip()) for v in value.split(",") if v.strip()]
        elif isinstance(value, str) and key == "rescuers":  # rescuers=llr: a team of one
            value = [value.strip()]
        if not isinstance(value, tuple | list):
            raise bad("a list, e.g. [a, b]")
        if current and all(isinstance(c, float) for c in current):
            return tuple(_coerce(f"{key}[{i}]", v, 0.0) for i, v in enumerate(value))
        return tuple(value)
    return value


def build_config(overrides: dict[str, Any], base: SimConfig | None = None) -> SimConfig:
    """``SimConfig.from_kwargs`` after checking each value's type against the setting it replaces,
    so that ``--set fire__p_fire=abc`` is a clear user error (unknown keys: :class:`ConfigError`)."""
    cfg = base if base is not None else SimConfig()
    checked = {k: _coerce(k, v, _current_value(cfg, k)) for k, v in overrides.items()}
    try:
        return SimConfig.from_kwargs(cfg, **checked)
    except ConfigError:
        raise
    except (TypeError, ValueError) as exc:
        keys = ", ".join(f"{k}={v!r}" for k, v in overrides.items())
        raise UsageError(f"invalid configuration value ({keys}): {exc}") from None
