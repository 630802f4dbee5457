"""Evaluation environments Env-I..IV by name and radius (spec section 6, paper Section V).

Env-I is the training distribution.  Env-II draws the evacuee's start and safe
zone uniformly among evacuee-accessible cells within Euclidean radius ``r`` of
an Env-I pair, Env-III draws the fire origin among all cells within ``r`` of
an Env-I origin, Env-IV does both.  The draws themselves are made by the core
(``SimConfig.pair_radius`` / ``fire_radius``, see ``sim._candidates`` and the
reset kernel); this module only maps a name and a radius to those settings, so
``r = 0`` reproduces Env-I exactly.

``r = all`` (spec section 6, v2; :data:`RADIUS_ALL`, written ``"all"`` on the
command line and in every table) draws the randomised quantities over the
whole map: it is given to the core as :func:`whole_map_radius` of the map
actually used, a radius no two cells of that map are farther apart than, so
every evacuee-accessible cell is a start and safe-zone candidate of every pair
and every cell a fire-origin candidate of every origin.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fireevac.config import SimConfig
from fireevac.world.maps import CityMap, load_map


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


RADIUS_ALL = math.inf
"""The radius ``r = all`` (spec section 6, v2): draws over the whole map.  Spelt ``"all"`` on the
command line and in tables, records and JSON; :func:`whole_map_radius` turns it into the core's
setting for a given map."""


def check_radius(radius: float | str) -> float:
    """``radius`` as a float: a number >= 0, or ``"all"`` (any case; also :data:`RADIUS_ALL`
    itself), the whole map.  Refuses negative and NaN values and other text."""
    if isinstance(radius, str) and radius.strip().lower() == "all":
        return RADIUS_ALL
    try:
        r = float(radius)
    except (TypeError, ValueError):
        raise EvalError(f"position randomisation radius must be a number >= 0 or 'all', got {radius!r}") from None
    if math.isnan(r) or r < 0:
        raise EvalError(f"position randomisation radius must be a number >= 0 or 'all', got {radius!r}")
    return r


def format_radius(radius: float) -> str:
    """``"5"``, ``"2.5"`` or ``"all"``: how tables, file names and reports write a radius."""
    return "all" if radius == RADIUS_ALL else f"{radius:g}"


def radius_value(radius: float) -> float | str:
    """A radius for JSON and CSV: the number, or ``"all"`` (JSON has no infinity)."""
    return "all" if radius == RADIUS_ALL else radius


def whole_map_radius(shape: tuple[int, int]) -> float:
    """A radius covering an ``H x W`` map from any of its cells: ``ceil(hypot(H, W))``, more than
    the largest distance between two cell centres, ``hypot(H - 1, W - 1)`` (the core's candidate
    cells are those within the radius, clipped to the map)."""
    H, W = shape
    return float(math.ceil(math.hypot(H, W)))


def effective_radii(env: str, radius: float | str) -> tuple[float, float]:
    """(pair radius, fire radius) of environment ``env`` at radius ``radius`` (:data:`RADIUS_ALL`
    stays itself; :func:`scenario_overrides` resolves it against a map)."""
    spec = ENVIRONMENTS[parse_env(env)]
    r = check_radius(radius)
    return (r if spec.randomise_pairs else 0.0, r if spec.randomise_fire else 0.0)


def scenario_overrides(env: str, radius: float | str, shape: tuple[int, int] | None = None) -> dict[str, float]:
    """The ``SimConfig`` overrides of ``env`` at ``radius``: ``pair_radius`` and ``fire_radius``.
    ``r = all`` needs the ``shape`` of the map it is drawn over (:func:`whole_map_radius`)."""
    radii = []
    for r in effective_radii(env, radius):
        if r == RADIUS_ALL:
            if shape is None:
                raise EvalError("radius 'all' needs the map it covers (pass its shape)")
            r = whole_map_radius(shape)
        radii.append(r)
    return {"pair_radius": radii[0], "fire_radius": radii[1]}


def scenario_config(
    env: str, radius: float | str, base: SimConfig | None = None, shape: tuple[int, int] | None = None
) -> SimConfig:
    """``base`` (default ``SimConfig()``) with the randomisation radii of ``env`` at ``radius``
    (``shape``: the map's, needed for ``r = all``)."""
    return SimConfig.from_kwargs(base, **scenario_overrides(env, radius, shape))


def expand_all_radii(overrides: Mapping[str, Any], map: str | Path | CityMap = "default") -> dict[str, Any]:
    """``--set`` overrides with ``pair_radius=all`` / ``fire_radius=all`` (any case) replaced by
    :func:`whole_map_radius` of ``map`` (loaded only when one is ``all``); others unchanged."""
    out = dict(overrides)
    keys = [
        k for k in ("pair_radius", "fire_radius") if isinstance(out.get(k), str) and out[k].strip().lower() == "all"
    ]
    if keys:
        city = map if isinstance(map, CityMap) else load_map(map)
        for k in keys:
            out[k] = whole_map_radius(city.shape)
    return out


def env_radius(env: str, radius: float | str) -> float:
    """The radius an environment actually uses: 0 for Env-I (it has none), else ``radius``."""
    pair_r, fire_r = effective_radii(env, radius)
    return max(pair_r, fire_r)


def env_label(env: str, radius: float | str) -> str:
    """Row label of Table I: ``"II (5, 0)"``, i.e. name (pair radius, fire radius); ``"IV (all, all)"``."""
    pair_r, fire_r = effective_radii(env, radius)
    return f"{parse_env(env)} ({format_radius(pair_r)}, {format_radius(fire_r)})"
