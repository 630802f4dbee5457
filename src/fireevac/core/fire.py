"""Fire models (spec section 2): a pluggable component of the simulation.

The core calls ``model.spread(burning, active, rng)`` once per step, between
the agents' moves and the casualty check.  ``burning`` is the ``(B, H*W)``
boolean array of burning cells, updated in place from B_t to B_{t+1} for the
environments with ``active[b]``; ``rng`` holds one SplitMix64 state word per
environment: the fire stream, which nothing else draws from, so the fire of
an episode depends on its seed alone (common random numbers in evaluation).

The default, :class:`StochasticFire`, is the paper's equation 1 (with an
optional wind bias).  Another model plugs in by implementing
:class:`FireModel` and passing it as ``Sim(..., fire_model=...)`` or
registering it with :func:`register_fire_model` under a name for
``FireConfig.model``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Protocol, runtime_checkable

import numba
import numpy as np
from numba import njit, prange

from fireevac.config import ConfigError, FireConfig, SimConfig
from fireevac.core.rng import rand_u01
from fireevac.world.grid import DANG, DC, DR
from fireevac.world.maps import CityMap


@njit(cache=True)
def fire_step(burning, new, terrain, H, W, flam, p0, wind, wdir, neighbourhood, rng, b):
    """One step of stochastic spread: each non-burning cell ignites with
    1 - prod over burning neighbours (1 - p), p = p_fire * flammability
    (times the wind factor).  Each burning cell tries to ignite each of its
    non-burning neighbours once (one uniform from the fire stream ``rng[b]``
    per try, none once the neighbour has caught), which is that probability;
    the work is proportional to the fire front, not to the map."""
    nk = 8 if neighbourhood == 8 else 4
    new[:] = burning
    for r in range(H):
        for c in range(W):
            if not burning[r * W + c]:
                continue
            for kk in range(nk):
                k = 2 * kk if nk == 4 else kk  # spread direction from (r, c)
                nr, nc = r + DR[k], c + DC[k]
                if nr < 0 or nr >= H or nc < 0 or nc >= W:
                    continue
                j = nr * W + nc
                if new[j]:  # burning, or caught this step (new holds the old fire too)
                    continue
                p = p0 * flam[terrain[j]]
                if p <= 0.0:
                    continue
                if wind > 0.0:
                    p = min(1.0, p * (1.0 + wind * math.cos(DANG[k] - wdir)))
                if rand_u01(rng, b) < p:
                    new[j] = True


@njit(cache=True, parallel=True)
def fire_spread_batch(burning, active, terrain, H, W, flam, p0, wind, wdir, neighbourhood, rng, nchunks):
    """Equation 1 for every active env: ``burning[b]`` becomes B_{t+1} (the batch split into
    ``nchunks`` chunks across threads)."""
    B = burning.shape[0]
    chunks = min(B, nchunks)
    for ch in prange(chunks):
        new = np.empty(H * W, dtype=np.bool_)  # one buffer per chunk of envs
        for b in range((ch * B) // chunks, ((ch + 1) * B) // chunks):
            if active[b]:
                fire_step(burning[b], new, terrain, H, W, flam, p0, wind, wdir, neighbourhood, rng, b)
                burning[b, :] = new


@runtime_checkable
class FireModel(Protocol):
    """What the core needs from a fire model.

    Contract: draw randomness only from ``rng[b]`` (the fire stream), touch
    only active environments, and never extinguish a cell: the core relies on
    the burning set growing monotonically (the evacuee's path fields are kept
    exact incrementally, spec section 2 "cells burning forever").  Models with
    burn-out are therefore not supported yet."""

    def spread(self, burning: np.ndarray, active: np.ndarray, rng: np.ndarray) -> None:
        """Advance ``burning[b]`` by one step for every ``b`` with ``active[b]``."""
        ...


class StochasticFire:
    """Equation 1: a non-burning cell ignites with 1 - prod_n (1 - 1[n burning] p),
    p = p_fire x flammability[terrain] (x the wind factor 1 + w cos a)."""

    def __init__(self, config: SimConfig, city: CityMap):
        fire = config.fire
        self.p_fire, self.wind, self.wind_direction = fire.p_fire, fire.wind_strength, fire.wind_direction
        self.neighbourhood = fire.neighbourhood
        self.flammability = np.array(fire.flammability, dtype=np.float64)
        self.terrain = np.ascontiguousarray(city.terrain.ravel().astype(np.int64))
        self.H, self.W = city.shape

    def spread(self, burning: np.ndarray, active: np.ndarray, rng: np.ndarray) -> None:
        fire_spread_batch(
            burning, active, self.terrain, self.H, self.W, self.flammability,
            self.p_fire, self.wind, self.wind_direction, self.neighbourhood, rng,
            4 * numba.get_num_threads(),
        )  # fmt: skip


_REGISTRY: dict[str, Callable[[SimConfig, CityMap], FireModel]] = {"stochastic": StochasticFire}


def register_fire_model(name: str, factory: Callable[[SimConfig, CityMap], FireModel]) -> None:
    """Make ``FireConfig(model=name)`` build fire models with ``factory(config, city)``."""
    _REGISTRY[name] = factory


def make_fire_model(config: SimConfig, city: CityMap) -> FireModel:
    """The fire model named by ``config.fire.model``."""
    name = config.fire.model
    if name not in _REGISTRY:
        raise ConfigError(f"unknown fire model {name!r} (registered: {', '.join(sorted(_REGISTRY))})")
    return _REGISTRY[name](config, city)


__all__ = ["FireConfig", "FireModel", "StochasticFire", "fire_spread_batch", "make_fire_model", "register_fire_model"]
