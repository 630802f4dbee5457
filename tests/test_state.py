"""The structured arguments of the core: state fields listed once, parameters by name."""

from __future__ import annotations

import numpy as np

from fireevac.config import SimConfig
from fireevac.core.sim import Sim
from fireevac.core.state import STATE_FIELDS, State, allocate_state, build_params, build_tables


def test_state_is_allocated_from_its_field_list() -> None:
    s = allocate_state(3, 5, 7, 2, 4)
    assert isinstance(s, State) and s._fields == tuple(STATE_FIELDS)
    sizes = {"B": 3, "M": 2, "N": 4, "cells": 35}
    for name, (dims, dtype) in STATE_FIELDS.items():
        a = getattr(s, name)
        assert a.shape == tuple(sizes.get(d, d) for d in dims), name
        assert a.dtype == np.dtype(dtype), name
    assert s.done.all() and not s.burning.any()  # envs are done until reset


def test_params_carry_the_config_by_name() -> None:
    cfg = SimConfig.from_kwargs(max_steps=37, llr__speed=4, reward__c_capture=3.5, stop_on_capture=False)
    p = build_params(cfg, 25, 25)
    assert (p.max_steps, p.llr_speed, p.c_capture, p.stop_on_capture) == (37, 4, 3.5, False)
    assert p.alpha == cfg.alpha == 0.25
    assert p.evacuee.diagonal == np.hypot(24, 24)
    assert p.evacuee.d2_mean == cfg.evacuee.d2_mean and p.evacuee.rescuer_memory == cfg.evacuee.rescuer_memory


def test_sim_holds_structured_state_params_and_tables() -> None:
    sim = Sim(2, config=SimConfig.from_kwargs(rescuers=("hlr", "llr", "llr")))
    assert isinstance(sim.state, State)
    tables = build_tables(sim.config, sim.city, sim.scenario)
    assert tables._fields == sim.tables._fields
    assert list(sim.tables.kinds) == [0, 1, 1]
    assert sim.tables.resc_start.shape == (3, 2)
    sim.reset(5)
    before = sim.state.t.copy()
    sim.step(np.zeros((2, sim.action_size), dtype=np.float32))
    assert (sim.state.t == before + 1).all()


def test_a_pickled_sim_continues_exactly() -> None:
    """The kernels' struct views are rebuilt on unpickling (and by copy.deepcopy): the copies
    share no array with the original and step exactly like it."""
    import copy
    import pickle

    sim = Sim(3, config=SimConfig.from_kwargs(n_evacuees=2))
    sim.reset(11)
    rng = np.random.default_rng(0)
    actions = rng.uniform(sim.action_low, sim.action_high, size=(12, 3, sim.action_size))
    sim.step(actions[0])
    twins = [pickle.loads(pickle.dumps(sim)), copy.deepcopy(sim)]
    assert all(twin.state.burning is not sim.state.burning for twin in twins)
    for a in actions[1:]:
        results = [s.step(a) for s in (sim, *twins)]
        for twin, res in zip(twins, results[1:], strict=True):
            np.testing.assert_array_equal(res.reward, results[0].reward)
            np.testing.assert_array_equal(twin.obs_vector, sim.obs_vector)
            for name in sim.state._fields:
                np.testing.assert_array_equal(getattr(twin.state, name), getattr(sim.state, name), err_msg=name)


def test_sight_tables_stop_at_the_map_diagonal() -> None:
    """A view radius beyond the map's diagonal sees the same cells as the
    diagonal, so the line-of-sight table (and the scripted team's cone windows) stop there:
    a radius of 1000 on the 25 x 25 map builds in moments and behaves exactly like 40."""
    from fireevac.policies.scripted import ScriptedTeam

    far = Sim(4, config=SimConfig.from_kwargs(llr__fov_radius=1e3, evacuee__view_radius=500.0))
    near = Sim(4, config=SimConfig.from_kwargs(llr__fov_radius=40.0, evacuee__view_radius=40.0))
    assert len(far.tables.sight_dr) == len(near.tables.sight_dr) <= 51 * 51
    assert len(far.tables.sight_line_dr) == len(near.tables.sight_line_dr)
    assert ScriptedTeam(far).cone.shape == ScriptedTeam(near).cone.shape
    far.reset(3)
    near.reset(3)
    rng = np.random.default_rng(1)
    for _ in range(30):
        a = rng.uniform(far.action_low, far.action_high, size=(4, far.action_size))
        far.step(a)
        near.step(a)
        np.testing.assert_array_equal(far.obs_grid, near.obs_grid)
        np.testing.assert_array_equal(far.obs_vector, near.obs_vector)
