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

from collections.abc import Callable
from typing import Protocol, runtime_checkable

import numpy as np

from fireevac.config import ConfigError, FireConfig, SimConfig
from fireevac.world.maps import CityMap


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
        from fireevac.core.sim import Params

        self.params = Params.build(config, city)
        self.terrain = np.ascontiguousarray(city.terrain.ravel().astype(np.int64))
        self.H, self.W = city.shape

    def spread(self, burning: np.ndarray, active: np.ndarray, rng: np.ndarray) -> None:
        from fireevac.core.kernels import fire_spread_batch

        p = self.params
        fire_spread_batch(burning, active, self.terrain, self.H, self.W, p.flam, p.floats, p.ints, rng)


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


__all__ = ["FireConfig", "FireModel", "StochasticFire", "make_fire_model", "register_fire_model"]
