"""Evaluation environments Env-I..IV by name and radius (spec section 6, paper Section V).

Env-I is the training distribution.  Env-II draws the evacuee's start and safe
zone uniformly among evacuee-accessible cells within Euclidean radius ``r`` of
an Env-I pair, Env-III draws the fire origin among all cells within ``r`` of
an Env-I origin, Env-IV does both.  The draws themselves are made by the core
(``SimConfig.pair_radius`` / ``fire_radius``, see ``sim._candidates`` and the
reset kernel); this module only maps a name and a radius to those settings, so
``r = 0`` reproduces Env-I exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from fireevac.config import SimConfig


class EvalError(ValueError):
    """A bad evaluation request (unknown environment or policy, bad radius, missing checkpoint)."""


@dataclass(frozen=True)
class EnvSpec:
    """One evaluation environment: which parts of the scenario the radius randomises."""

    name: str
    """Roman numeral, as in the paper's Table I."""
    randomise_pairs: bool
    """Start and safe zone drawn within the radius of an Env-I pair."""
    randomise_fire: bool
    """Fire origin drawn within the radius of an Env-I origin."""
    description: str
    """One line for help texts and reports."""


ENVIRONMENTS: dict[str, EnvSpec] = {
    "I": EnvSpec("I", False, False, "the training distribution"),
    "II": EnvSpec("II", True, False, "start and safe zone within r of an Env-I pair"),
    "III": EnvSpec("III", False, True, "fire origin within r of an Env-I origin"),
    "IV": EnvSpec("IV", True, True, "start, safe zone and fire origin within r"),
}
"""The four evaluation environments of the paper, by name."""

_ALIASES = {"1": "I", "2": "II", "3": "III", "4": "IV"}


def parse_env(name: str) -> str:
    """Canonical name ("I".."IV") of ``name``; accepts "iv", "Env-IV", "env_iv" and "4"."""
    if not isinstance(name, str):
        raise EvalError(f"environment must be a string such as 'I' or 'IV', got {name!r}")
    key = name.strip().upper()
    for prefix in ("ENV-", "ENV_", "ENV"):
        if key.startswith(prefix):
            key = key[len(prefix) :]
            break
    key = _ALIASES.get(key, key)
    if key not in ENVIRONMENTS:
        raise EvalError(f"unknown environment {name!r}: choose one of {', '.join(ENVIRONMENTS)} (Env-I..Env-IV)")
    return key


def check_radius(radius: float) -> float:
    """``radius`` as a float, refusing negative, NaN and infinite values."""
    try:
        r = float(radius)
    except (TypeError, ValueError):
        raise EvalError(f"position randomisation radius must be a number, got {radius!r}") from None
    if not math.isfinite(r) or r < 0:
        raise EvalError(f"position randomisation radius must be a finite number >= 0, got {radius!r}")
    return r


def effective_radii(env: str, radius: float) -> tuple[float, float]:
    """(pair radius, fire radius) of environment ``env`` at radius ``radius``."""
    spec = ENVIRONMENTS[parse_env(env)]
    r = check_radius(radius)
    return (r if spec.randomise_pairs else 0.0, r if spec.randomise_fire else 0.0)


def scenario_overrides(env: str, radius: float) -> dict[str, float]:
    """The ``SimConfig`` overrides of ``env`` at ``radius``: ``pair_radius`` and ``fire_radius``."""
    pair_r, fire_r = effective_radii(env, radius)
    return {"pair_radius": pair_r, "fire_radius": fire_r}


def scenario_config(env: str, radius: float, base: SimConfig | None = None) -> SimConfig:
    """``base`` (default ``SimConfig()``) with the randomisation radii of ``env`` at ``radius``."""
    return SimConfig.from_kwargs(base, **scenario_overrides(env, radius))


def env_radius(env: str, radius: float) -> float:
    """The radius an environment actually uses: 0 for Env-I (it has none), else ``radius``."""
    pair_r, fire_r = effective_radii(env, radius)
    return max(pair_r, fire_r)


def env_label(env: str, radius: float) -> str:
    """Row label of Table I: ``"II (5, 0)"``, i.e. name (pair radius, fire radius)."""
    pair_r, fire_r = effective_radii(env, radius)
    return f"{parse_env(env)} ({pair_r:g}, {fire_r:g})"
