"""A batch of simulations on a generated city, for the tests of the networks that fit any map, team and crowd."""

from __future__ import annotations

import numpy as np

from fireevac.config import SimConfig
from fireevac.core.sim import Sim
from fireevac.world.generate import random_city
from fireevac.world.maps import CityMap


def city_sim(size: int, rescuers=("hlr", "llr"), n: int = 1, B: int = 4, seed: int = 3, steps: int = 0) -> Sim:
    """``B`` environments on a ``size`` x ``size`` generated city (generator seed ``seed``) with the team
    ``rescuers`` and ``n`` evacuees, reset and moved ``steps`` steps by uniform random actions."""
    city = CityMap(random_city(size, size, seed=seed).terrain, f"city{size}")
    sim = Sim(B, map=city, config=SimConfig.from_kwargs(rescuers=tuple(rescuers), n_evacuees=n))
    sim.reset(np.arange(B, dtype=np.uint64) + 11)
    rng = np.random.default_rng(0)
    for _ in range(steps):
        sim.step(rng.uniform(sim.action_low, sim.action_high, (B, sim.action_size)), auto_reset=True)
    return sim
