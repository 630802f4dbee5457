"""The fire model is a pluggable component (spec section 2)."""

import numpy as np
import pytest

from fireevac.config import ConfigError, SimConfig
from fireevac.core.fire import FireModel, StochasticFire, make_fire_model, register_fire_model
from fireevac.core.sim import Sim


class CrossFire:
    """Deterministic test model: every 4-neighbour of a burning cell ignites."""

    def __init__(self, config, city):
        self.H, self.W = city.shape

    def spread(self, burning, active, rng):
        for b in np.flatnonzero(active):
            g = burning[b].reshape(self.H, self.W)
            new = g.copy()
            new[1:] |= g[:-1]
            new[:-1] |= g[1:]
            new[:, 1:] |= g[:, :-1]
            new[:, :-1] |= g[:, 1:]
            burning[b] = new.ravel()


def _run(sim, steps):
    sim.reset(7)
    fires = [sim.burning_grid(0).copy()]
    for _ in range(steps):
        sim.step(np.zeros((sim.num_envs, sim.action_size)), auto_reset=False)
        fires.append(sim.burning_grid(0).copy())
    return fires


def test_default_model_is_equation_1():
    sim = Sim(1)
    assert isinstance(sim.fire_model, StochasticFire)
    assert isinstance(sim.fire_model, FireModel)


def test_custom_model_plugs_in_by_instance_and_by_name():
    cfg = SimConfig(stop_on_capture=False, evacuee=SimConfig().evacuee)
    sim = Sim(1, config=cfg, fire_model=CrossFire(cfg, Sim(1).city))
    fires = _run(sim, 3)
    # the fire front moves exactly one cell (Manhattan) per step
    r, c = np.argwhere(fires[0])[0]
    for k, f in enumerate(fires):
        rr, cc = np.nonzero(f)
        assert (np.abs(rr - r) + np.abs(cc - c)).max() == k
        assert f.sum() == len(rr)
    register_fire_model("cross", CrossFire)
    sim2 = Sim(1, config=SimConfig.from_kwargs(fire__model="cross", stop_on_capture=False))
    for a, b in zip(fires, _run(sim2, 3), strict=True):
        assert (a == b).all()


def test_unknown_model_and_bad_object_are_refused():
    with pytest.raises(ConfigError, match="unknown fire model 'lava'"):
        make_fire_model(SimConfig.from_kwargs(fire__model="lava"), Sim(1).city)
    with pytest.raises(TypeError, match="spread"):
        Sim(1, fire_model=object())
