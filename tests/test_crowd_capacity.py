"""Cell capacity (``crowd.cell_capacity``): a full cell is not entered, so a door bounds the flow;
0 (the default) is the paper's model, where evacuees never block one another."""

from __future__ import annotations

import numpy as np
import pytest

from fireevac.config import SimConfig
from fireevac.core.outcome import MODE_NAMES
from fireevac.verify.cases import door_flow
from fireevac.verify.episodes import run_trace, shipped

IN_WORLD = (MODE_NAMES.index("safe"), MODE_NAMES.index("casualty"))
CROWD = {"crowd__start": "clustered", "fire__p_fire": 0.0}


def occupancy(tr) -> np.ndarray:
    """``(E, T + 1, H * W)``: evacuees neither safe nor dead on each cell."""
    E, T1, N = tr.mode.shape
    cells = tr.pos[..., 0] * tr.W + tr.pos[..., 1]
    here = ~np.isin(tr.mode, IN_WORLD)
    out = np.zeros((E, T1, tr.H * tr.W), np.int64)
    for e in range(E):
        for t in range(T1):
            np.add.at(out[e, t], cells[e, t][here[e, t]], 1)
    return out


@pytest.mark.parametrize("condition", ["rational", "panic"])
def test_a_full_cell_gains_no_evacuee(condition):
    city, scn = shipped("bottleneck")
    tr = run_trace(condition, city, scn, range(6), n_evacuees=24, crowd__cell_capacity=1, **CROWD)
    occ = occupancy(tr)
    # a cell holds at most one evacuee, or no more than it held before (several may start on one cell)
    assert (occ[:, 1:] <= np.maximum(1, occ[:, :-1])).all()
    distinct = np.array([len({tuple(p) for p in tr.pos[e, 0]}) == tr.pos.shape[2] for e in range(len(tr.seeds))])
    assert (occ[distinct] <= 1).all()
    assert tr.safe.any()


def test_without_capacity_evacuees_share_cells():
    city, scn = shipped("bottleneck")
    tr = run_trace("rational", city, scn, range(6), n_evacuees=24, **CROWD)
    assert occupancy(tr)[:, 1:].max() > 1


@pytest.mark.parametrize("capacity", [1, 2])
def test_the_flow_through_a_door_one_cell_wide_is_at_most_the_capacity(capacity):
    city, scn = shipped("bottleneck")
    tr = run_trace("rational", city, scn, range(6), n_evacuees=24, crowd__cell_capacity=capacity, **CROWD)
    flow = door_flow(tr, [(5, 10)])
    assert flow.max() == capacity
    assert tr.safe.all()


def test_without_capacity_the_door_passes_more_than_two_per_step():
    city, scn = shipped("bottleneck")
    tr = run_trace("rational", city, scn, range(6), n_evacuees=24, **CROWD)
    assert door_flow(tr, [(5, 10)]).max() > 2


def test_a_capacity_that_is_never_reached_changes_nothing():
    city, scn = shipped("bottleneck")
    for condition in ("rational", "panic"):
        off = run_trace(condition, city, scn, range(4), n_evacuees=8, **CROWD)
        roomy = run_trace(condition, city, scn, range(4), n_evacuees=8, crowd__cell_capacity=8, **CROWD)
        for name in ("pos", "mode", "panic", "vel", "safe_step"):
            assert np.array_equal(getattr(off, name), getattr(roomy, name)), name


def test_capacity_makes_the_crowd_wait_at_the_door():
    city, scn = shipped("bottleneck")
    off = run_trace("rational", city, scn, range(6), n_evacuees=24, **CROWD)
    on = run_trace("rational", city, scn, range(6), n_evacuees=24, crowd__cell_capacity=1, **CROWD)
    # one evacuee a step through the door: the last of 24 is safe no earlier than step 24
    assert (on.safe_step.max(axis=1) >= 24).all()
    assert (on.safe_step.max(axis=1) > off.safe_step.max(axis=1)).all()


def test_the_default_capacity_is_off_and_a_negative_one_is_refused():
    assert SimConfig().crowd.cell_capacity == 0
    with pytest.raises(ValueError, match="cell_capacity"):
        SimConfig.from_kwargs(crowd__cell_capacity=-1)


def test_evacuees_take_a_contested_cell_in_index_order():
    city, scn = shipped("bottleneck")
    tr = run_trace("rational", city, scn, range(2), n_evacuees=3, crowd__cell_capacity=1, crowd__centre=(5, 5),
                   crowd__radius=0.0, **CROWD)  # fmt: skip
    # all three start on one cell: evacuee 0 moves first, each later one a step after the one before it
    assert (tr.pos[:, 0] == (5, 5)).all()
    left = (tr.pos[:, :, :, 1] != 5).argmax(axis=1)
    assert (left == [1, 2, 3]).all()
    first = tr.safe_step[:, 0]
    assert (tr.safe_step == first[:, None] + np.arange(3)).all()
