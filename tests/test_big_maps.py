"""Maps beyond the paper's size, up to 512 x 512 (spec section 1, v2).

Everything runs on a large map: the core (A* moves, fields of view, observations), ``r = all``
scenario draws, the scripted team and the renderer.  The fast test uses a 130 x 140 city (past
the old limit of 128); the slow one the largest map accepted, 512 x 512.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from fireevac.config import SimConfig
from fireevac.core.sim import Sim
from fireevac.core.state import candidates
from fireevac.eval.scenarios import whole_map_radius
from fireevac.policies.registry import make_policy
from fireevac.render.frame import RenderConfig, frame_layout, render_frame
from fireevac.world.generate import random_city
from fireevac.world.maps import MAX_SIZE, parse_map


def _reference_candidates(centres, radius, allowed):
    """The candidate cells as the core computed them before they were vectorised (one cell at a time)."""
    H, W = allowed.shape
    ptr, cells = [0], []
    for r, c in centres:
        if radius <= 0:
            cells.append((r, c))
        else:
            R = int(math.floor(radius))
            for rr in range(max(0, r - R), min(H, r + R + 1)):
                for cc in range(max(0, c - R), min(W, c + R + 1)):
                    if (rr - r) ** 2 + (cc - c) ** 2 <= radius * radius + 1e-9 and allowed[rr, cc]:
                        cells.append((rr, cc))
            if len(cells) == ptr[-1]:
                cells.append((r, c))
        ptr.append(len(cells))
    return np.array(ptr, dtype=np.int64), np.array(cells, dtype=np.int64).reshape(-1, 2)


@pytest.mark.parametrize("radius", [0.0, 1.0, 2.5, 5.0, 13.0, 100.0])
def test_candidate_cells_are_the_same_as_cell_by_cell(radius):
    rng = np.random.default_rng(7)
    allowed = rng.random((23, 31)) < 0.6
    allowed[5, 5] = False  # a centre with nothing allowed within radius 0..1 keeps itself
    allowed[4:7, 4:7] = False
    centres = np.array([[0, 0], [5, 5], [22, 30], [11, 15], [0, 30]])
    got, want = candidates(centres, radius, allowed), _reference_candidates(centres, radius, allowed)
    assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])


def _exercise(H: int, W: int, steps: int) -> None:
    city = random_city(H, W, seed=3)
    assert city.shape == (H, W)
    sim = Sim(2, map=city)
    assert sim.obs_grid.shape == (2, sim.grid_channels, H, W)
    team = make_policy("scripted", sim, 0)
    sim.reset(0)
    first = np.ones(2, dtype=np.bool_)
    for _ in range(steps):
        obs = {"vector": sim.obs_vector.copy(), "grid": sim.obs_grid.copy()}
        res = sim.step(team.act(obs, first))
        first = res.terminated | res.truncated
        assert np.isfinite(sim.obs_vector).all()
        assert sim.fov_grid(0).any()  # the rescuers see something
    moved = np.abs(sim.state.resc_pos[0] - np.asarray(sim.tables.resc_start)).sum()
    assert moved > 0  # the rescuers' A* paths took them somewhere
    cfg = RenderConfig().for_map(H, W)
    frame = render_frame(sim, 0, config=cfg)
    lay = frame_layout(sim, cfg)
    assert frame.shape == (lay.height, lay.width, 3) and max(lay.map_w, lay.map_h) <= cfg.max_map_px
    # r = all: every evacuee cell is a start candidate of every pair
    r_all = whole_map_radius(city.shape)
    wide = Sim(1, map=city, config=SimConfig.from_kwargs(pair_radius=r_all, fire_radius=r_all))
    wide.reset(5)
    n_acc = int(np.asarray(wide.tables.acc_evac).sum())
    ptr = np.asarray(wide.tables.start_ptr)
    assert (np.diff(ptr) == n_acc).all()


def test_a_map_beyond_the_old_limit_runs_everything():
    _exercise(130, 140, steps=3)


@pytest.mark.slow
def test_the_largest_map_runs_everything():
    _exercise(MAX_SIZE, MAX_SIZE, steps=3)


def test_sizes_beyond_the_limit_are_refused():
    from fireevac.world.maps import MapError

    with pytest.raises(MapError, match="512x512"):
        parse_map(("." * 513 + "\n") * 5)
    assert parse_map(("." * 512 + "\n") * 5).shape == (5, 512)
