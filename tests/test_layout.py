"""The one observation / joint-action layout (``core/layout.py``, spec section 5): its offsets, names and bounds,
and that the core, the spaces, the network features and the scripted team follow it."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from fireevac.config import SimConfig
from fireevac.core.layout import (
    ACTION_COMPONENTS,
    EVACUEE_FIELDS,
    RESCUER_FIELDS,
    TERRAIN_CHANNELS,
    TERRAIN_TYPES,
    Layout,
    agent_names,
    record_slice,
)
from fireevac.core.sim import Sim
from fireevac.envs.spaces import observation_space, rescuer_action_space
from fireevac.world.terrain import TYPE_I, TYPE_II, TYPE_III, TYPE_IV

PI = np.float32(math.pi)


def test_default_team_layout() -> None:
    layout = Layout.from_config(SimConfig())
    obs = layout.obs
    assert layout.rescuers == ("hlr", "llr") and obs.n_rescuers == 2 and obs.n_evacuees == 1
    # vector: 4 per rescuer, 5 per evacuee, time last
    assert obs.vector_size == 14 and obs.time_index == 13
    assert (obs.rescuer_offset(0), obs.rescuer_offset(1), obs.evacuee_offset(0)) == (0, 4, 8)
    assert obs.rescuer_block == slice(0, 8) and obs.evacuee_block == slice(8, 13)
    assert [obs.evacuee_index(0, f) for f in EVACUEE_FIELDS] == [8, 9, 10, 11, 12]
    assert obs.rescuer_index(1, "sin") == 7
    assert obs.vector_names == [
        "hlr.row", "hlr.col", "hlr.cos", "hlr.sin", "llr.row", "llr.col", "llr.cos", "llr.sin",
        "evacuee.visible", "evacuee.row", "evacuee.col", "evacuee.cos", "evacuee.sin", "time",
    ]  # fmt: skip
    assert obs.vector_index("evacuee.row") == 9 and obs.vector_index("time") == 13
    np.testing.assert_array_equal(obs.vector_low, [0, 0, -1, -1] * 2 + [0, 0, 0, -1, -1] + [0])
    np.testing.assert_array_equal(obs.vector_high, np.ones(14))
    assert obs.vector_low.dtype == np.float32 and obs.vector_high.dtype == np.float32
    # grid: terrain I..IV, one FOV per rescuer, seen fire
    assert obs.grid_channels == 7 and obs.terrain_channels == slice(0, 4) and TERRAIN_CHANNELS == 4
    assert obs.terrain_channel_codes == ((0, TYPE_I), (1, TYPE_II), (2, TYPE_III), (3, TYPE_IV))
    assert (obs.fov_channel(0), obs.fov_channel(1), obs.fire_channel) == (4, 5, 6)
    assert obs.grid_names == [
        "terrain.type_i", "terrain.type_ii", "terrain.type_iii", "terrain.type_iv", "fov.hlr", "fov.llr", "seen_fire",
    ]  # fmt: skip
    assert obs.grid_index("fov.llr") == 5
    # joint action: HLR (r, theta), LLR (r, theta, psi)
    assert layout.action_size == 5
    assert layout.action_names == ["hlr.r", "hlr.theta", "llr.r", "llr.theta", "llr.psi"]
    assert layout.action_slices == [slice(0, 2), slice(2, 5)]
    assert layout.joint_slots == [(0, 0), (0, 1), (1, 0), (1, 1), (1, 2)]
    assert layout.action_index(1, "psi") == 4 and layout.action_index(0, "theta") == 1
    np.testing.assert_array_equal(layout.action_low, np.array([0, -PI, 0, -PI, -PI], np.float32))
    np.testing.assert_array_equal(layout.action_high, np.array([6, PI, 6, PI, PI], np.float32))
    with pytest.raises(ValueError, match="no action component 'psi'"):
        layout.action_index(0, "psi")
    with pytest.raises(KeyError, match="no vector entry called 'evacuee_1.row'"):
        obs.vector_index("evacuee_1.row")


def test_three_rescuers_three_evacuees() -> None:
    layout = Layout(("hlr", "llr", "llr"), 3, hlr_action_radius=4.0, llr_action_radius=2.5)
    obs = layout.obs
    assert obs.rescuer_names == ("hlr_0", "llr_0", "llr_1")
    assert obs.evacuee_names == ("evacuee_0", "evacuee_1", "evacuee_2")
    assert obs.vector_size == 4 * 3 + 5 * 3 + 1 == 28 and obs.time_index == 27
    assert [obs.rescuer_offset(m) for m in range(3)] == [0, 4, 8]
    assert [obs.evacuee_offset(e) for e in range(3)] == [12, 17, 22]
    assert obs.evacuee_index(2, "sin") == 26 and obs.rescuer_index(2, "col") == 9
    names = obs.vector_names
    assert len(names) == 28 and len(set(names)) == 28
    assert names[8:12] == ["llr_1.row", "llr_1.col", "llr_1.cos", "llr_1.sin"]
    assert names[17] == "evacuee_1.visible" and names[-1] == "time"
    for i, name in enumerate(names):
        assert obs.vector_index(name) == i
    low = obs.vector_low
    assert low[obs.evacuee_index(1, "cos")] == -1 and low[obs.evacuee_index(1, "visible")] == 0
    assert obs.grid_channels == 4 + 3 + 1 and obs.fov_channels == slice(4, 7)
    assert obs.fov_channel(2) == 6 == obs.grid_index("fov.llr_1") and obs.fire_channel == 7
    assert layout.action_size == 8
    assert layout.action_slices == [slice(0, 2), slice(2, 5), slice(5, 8)]
    assert layout.action_names[5:] == ["llr_1.r", "llr_1.theta", "llr_1.psi"]
    assert layout.action_index(2, "psi") == 7
    assert layout.joint_slots == [(0, 0), (0, 1), (1, 0), (1, 1), (1, 2), (2, 0), (2, 1), (2, 2)]
    np.testing.assert_array_equal(layout.action_low, np.array([0, -PI, 0, -PI, -PI, 0, -PI, -PI], np.float32))
    np.testing.assert_array_equal(layout.action_high, np.array([4, PI, 2.5, PI, PI, 2.5, PI, PI], np.float32))
    assert [layout.action_components(m) for m in range(3)] == [
        ACTION_COMPONENTS["hlr"], ACTION_COMPONENTS["llr"], ACTION_COMPONENTS["llr"],
    ]  # fmt: skip
    with pytest.raises(IndexError):
        obs.evacuee_offset(3)
    with pytest.raises(IndexError):
        layout.action_radius(3)


def test_bad_layouts_are_refused() -> None:
    with pytest.raises(ValueError, match="rescuer kinds"):
        Layout(("hlr", "uav"), 1, 6.0, 6.0)
    with pytest.raises(ValueError, match="llr_action_radius"):
        Layout(("hlr", "llr"), 1, 6.0, 0.0)
    with pytest.raises(ValueError, match="n_evacuees"):
        Layout(("hlr",), -1, 6.0, 6.0)


def test_helpers() -> None:
    assert agent_names(("llr", "hlr", "llr", "llr")) == ["llr_0", "hlr_0", "llr_1", "llr_2"]
    assert agent_names(("llr", "hlr")) == ["llr", "hlr"] and agent_names(("llr",)) == ["llr"]
    assert record_slice(EVACUEE_FIELDS, "row", "col") == slice(1, 3)
    assert record_slice(RESCUER_FIELDS, "row", "sin") == slice(0, 4)
    with pytest.raises(ValueError):
        record_slice(RESCUER_FIELDS, "col", "row")
    assert len(TERRAIN_TYPES) == TERRAIN_CHANNELS


# ----------------------------------------------------------------------------
# the core and its readers follow the layout
# ----------------------------------------------------------------------------
TEAM = SimConfig(rescuers=("hlr", "llr", "llr"), n_evacuees=3, pair_radius=3.0)


def test_sim_and_spaces_take_the_layout() -> None:
    sim = Sim(2, config=TEAM)
    layout = sim.layout
    assert layout == Layout.from_config(TEAM)
    assert sim.vector_size == layout.obs.vector_size and sim.obs_vector.shape == (2, layout.obs.vector_size)
    assert sim.grid_channels == layout.obs.grid_channels and sim.obs_grid.shape[1] == layout.obs.grid_channels
    assert sim.action_size == layout.action_size
    np.testing.assert_array_equal(sim.action_low, layout.action_low)
    np.testing.assert_array_equal(sim.action_high, layout.action_high)
    space = observation_space(sim)
    np.testing.assert_array_equal(space["vector"].low, layout.obs.vector_low)
    np.testing.assert_array_equal(space["vector"].high, layout.obs.vector_high)
    for m, part in enumerate(layout.action_slices):
        np.testing.assert_array_equal(rescuer_action_space(sim, m).high, layout.action_high[part])
    # a joint action lands in the core's (B, M, 3) array where joint_slots say
    joint = np.tile(np.linspace(0.1, 0.8, layout.action_size), (2, 1))
    per_rescuer = sim.split_joint(joint)
    for j, (m, q) in enumerate(layout.joint_slots):
        assert per_rescuer[0, m, q] == joint[0, j]


def test_core_observations_sit_at_the_layout_offsets() -> None:
    """Over seeded random steps of a 3-rescuer, 3-evacuee team, every entry the core writes is the
    hidden truth found at the layout's offsets: rescuer positions and headings, each evacuee's
    position and heading when it is in view (all zero otherwise), t / T_max, and the grid channels."""
    B = 16
    sim = Sim(B, config=TEAM)
    obs = sim.layout.obs
    H, W = sim.H, sim.W
    sim.reset(seeds=700)
    rng = np.random.default_rng(7)
    sightings = 0
    for _ in range(120):
        vec, grid, info = sim.obs_vector, sim.obs_grid, sim.info()
        for m in range(obs.n_rescuers):
            row, col = info["rescuer_pos"][:, m].T
            heading = info["rescuer_heading"][:, m]
            np.testing.assert_allclose(vec[:, obs.rescuer_index(m, "row")], row / (H - 1), rtol=1e-6)
            np.testing.assert_allclose(vec[:, obs.rescuer_index(m, "col")], col / (W - 1), rtol=1e-6)
            np.testing.assert_allclose(vec[:, obs.rescuer_index(m, "cos")], np.cos(heading), atol=1e-6)
            np.testing.assert_allclose(vec[:, obs.rescuer_index(m, "sin")], np.sin(heading), atol=1e-6)
            fov = sim.state.fov[:, m].reshape(B, H, W)
            np.testing.assert_array_equal(grid[:, obs.fov_channel(m)], fov)
        for e in range(obs.n_evacuees):
            seen = info["in_view"][:, e]
            sightings += int(seen.sum())
            record = vec[:, obs.evacuee_offset(e) : obs.evacuee_offset(e) + obs.evacuee_stride]
            assert not record[~seen].any()
            row, col = info["evacuee_pos"][seen, e].T
            heading = info["evacuee_heading"][seen, e]
            np.testing.assert_array_equal(vec[seen, obs.evacuee_index(e, "visible")], 1.0)
            np.testing.assert_allclose(vec[seen, obs.evacuee_index(e, "row")], row / (H - 1), rtol=1e-6)
            np.testing.assert_allclose(vec[seen, obs.evacuee_index(e, "col")], col / (W - 1), rtol=1e-6)
            np.testing.assert_allclose(vec[seen, obs.evacuee_index(e, "cos")], np.cos(heading), atol=1e-6)
            np.testing.assert_allclose(vec[seen, obs.evacuee_index(e, "sin")], np.sin(heading), atol=1e-6)
        np.testing.assert_allclose(vec[:, obs.time_index], np.minimum(1.0, info["t"] / TEAM.max_steps), rtol=1e-6)
        np.testing.assert_array_equal(grid[:, obs.fire_channel], sim.state.seen_fire.reshape(B, H, W))
        for ch, code in obs.terrain_channel_codes:
            np.testing.assert_array_equal(grid[:, ch], np.broadcast_to(sim.city.terrain == code, (B, H, W)))
        low, high = sim.action_low, sim.action_high
        sim.step(rng.uniform(low, high, size=(B, sim.action_size)))
    assert sightings >= 20, sightings


def test_time_entry_uses_the_observation_horizon() -> None:
    """The time entry is min(1, t / h), with h = obs_time_horizon (here 10, so it saturates)."""
    sim = Sim(4, config=SimConfig(obs_time_horizon=10))
    sim.reset(seeds=3)
    index = sim.layout.obs.vector_index("time")
    seen_t = set()
    for _ in range(20):
        t = sim.state.t
        np.testing.assert_array_equal(sim.obs_vector[:, index], np.minimum(1.0, t / 10).astype(np.float32))
        seen_t.update(t.tolist())
        sim.step(np.zeros((4, sim.action_size)))
    assert min(seen_t) == 0 and max(seen_t) > 10


def test_relative_features_follow_the_layout_for_any_team() -> None:
    """The network's evacuee offsets read rescuer and evacuee records at the layout's offsets
    (here rescuer ``llr_1`` and evacuee ``evacuee_2`` of a 3 x 3 team)."""
    from fireevac.train.model import RelativeFeatures

    obs = Layout.from_config(TEAM).obs
    H = W = 25
    f = RelativeFeatures(obs, (H, W))
    assert (f.M, f.N) == (3, 3)
    v = torch.zeros(1, obs.vector_size)
    v[0, obs.rescuer_index(2, "row")], v[0, obs.rescuer_index(2, "col")] = 4.0 / (H - 1), 20.0 / (W - 1)
    v[0, obs.evacuee_index(2, "visible")] = 1.0
    v[0, obs.evacuee_index(2, "row")], v[0, obs.evacuee_index(2, "col")] = 10.0 / (H - 1), 20.0 / (W - 1)
    out = f(v).view(3, 3, 6)  # (rescuer, evacuee, features)
    expected = torch.tensor([6.0 / 25, 0.0, 6.0 / 25, 0.0, -1.0, -0.5])  # due south: bearing -pi/2
    assert torch.allclose(out[2, 2], expected, atol=1e-6)
    assert not out[:, :2].any()  # evacuees 0 and 1 unseen
