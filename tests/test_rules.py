"""The rules of the core against small hand-worked maps (spec sections 2-5, 7).

Each test builds a tiny map with ``parse_map`` and a ``Scenario`` placing the
agents, optionally sets state arrays by hand after ``reset``, calls
``sim.step`` and compares with values worked out by hand (or by an
independent pure-Python reference of the rule).  ``STILL`` freezes the
evacuee (``freeze_speed`` above any possible |v|) and stops the fire spreading,
so that one rule can be looked at alone.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from reference import DC, DR, can_step, los_view

from fireevac.config import SimConfig
from fireevac.core import outcome
from fireevac.core import rng as streams
from fireevac.core.sim import Sim
from fireevac.world import grid
from fireevac.world.generate import random_city
from fireevac.world.maps import parse_map
from fireevac.world.scenario import Scenario
from fireevac.world.terrain import TerrainTable

STILL = {"evacuee__freeze_speed": 2.0, "fire__p_fire": 0.0}
"""The evacuee never moves (|v| <= 1 < 2) and the fire never spreads."""
FIXED_D = {"evacuee__panic_init": 0.5, "evacuee__d2_mean": 0.2, "evacuee__d2_std": 0.0, "evacuee__d4_mean": 0.2,
           "evacuee__d4_std": 0.0}  # fmt: skip
"""gamma(0) = 0.5 and d2 = d4 = 0.2 exactly (the spec's means, no noise)."""
SELF, GUIDED, SAFE, CASUALTY = outcome.SELF, outcome.GUIDED, outcome.SAFE, outcome.CASUALTY
HLR, LLR = 0, 1  # rescuer slots of the default team
TABLE = TerrainTable()
DCOST = tuple(math.hypot(a, b) for a, b in zip(DR, DC, strict=True))
DANG = tuple(math.atan2(-a, b) for a, b in zip(DR, DC, strict=True))


def build(text: str, origin, pairs, hlr=(0, 0), llr=(0, 0), B: int = 1, **cfg) -> Sim:
    """A Sim on map ``text`` with one fire origin, the given (sr, sc, gr, gc) pairs and rescuer starts."""
    scn = Scenario(
        np.array([origin], dtype=np.int64),
        np.array(pairs, dtype=np.int64).reshape(-1, 4),
        {"hlr": tuple(hlr), "llr": tuple(llr)},
    )
    return Sim(B, map=parse_map(text), scenario=scn, config=SimConfig.from_kwargs(**cfg))


def open_map(H: int, W: int, cells: dict | None = None) -> str:
    rows = [["."] * W for _ in range(H)]
    for (r, c), ch in (cells or {}).items():
        rows[r][c] = ch
    return "\n".join("".join(row) for row in rows) + "\n"


def act(sim: Sim, hlr=(0.0, 0.0), llr=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Joint action (HLR r, theta; LLR r, theta, psi) for every env."""
    a = np.zeros((sim.num_envs, 5))
    a[:, :2] = hlr
    a[:, 2:] = llr
    return a


def set_fire(sim: Sim, cells, b=slice(None)) -> None:
    grid = np.zeros((sim.H, sim.W), dtype=np.bool_)
    for r, c in cells:
        grid[r, c] = True
    sim.state.burning[b] = grid.ravel()


def field(passable: np.ndarray, goal) -> np.ndarray:
    """Shortest 8-connected path lengths (no corner cutting) to ``goal`` over ``passable``."""
    H, W = passable.shape
    d = np.empty(H * W)
    grid.distance_field(
        np.ascontiguousarray(passable.ravel()), H, W, int(goal[0]), int(goal[1]), d, np.empty(8 * H * W + 8),
        np.empty(8 * H * W + 8, dtype=np.int64),
    )  # fmt: skip
    return d.reshape(H, W)


def access(sim: Sim, kind: int) -> np.ndarray:
    return TABLE.access_array()[kind][sim.city.terrain]


# ----------------------------------------------------------------------------
# fire: equation 1
# ----------------------------------------------------------------------------
FIRE_MAP = open_map(11, 11)
IGNITION_TARGETS = {  # target cell: its burning neighbours
    (2, 2): [(1, 2)],
    (2, 8): [(1, 8), (3, 8)],
    (8, 2): [(7, 2), (9, 2), (8, 1)],
    (8, 8): [(7, 8), (9, 8), (8, 7), (8, 9)],
    (5, 8): [(4, 9), (6, 7)],  # diagonal neighbours only
}


@pytest.mark.parametrize("neighbourhood", [4, 8])
@pytest.mark.parametrize("p", [0.1, 0.35])
def test_ignition_probability_of_equation_1(p: float, neighbourhood: int) -> None:
    """A cell with k burning neighbours ignites with 1 - (1 - p)^k, independently per env.
    Tolerance: 4 binomial standard errors over B = 3000 envs (false alarm ~1e-4 per check)."""
    B = 3000
    sim = build(FIRE_MAP, (10, 0), [(0, 0, 0, 10)], B=B, fire__p_fire=p, fire__neighbourhood=neighbourhood,
                evacuee__freeze_speed=2.0)  # fmt: skip
    sim.reset(np.arange(B) + 7919 * neighbourhood)
    burning = [n for ns in IGNITION_TARGETS.values() for n in ns]
    set_fire(sim, burning)
    before = sim.state.burning.copy()
    sim.step(act(sim), auto_reset=False)
    after = sim.state.burning.reshape(B, 11, 11)
    assert (sim.state.burning | ~before).all(), "a burning cell stopped burning"
    for cell, ns in IGNITION_TARGETS.items():
        diagonal = all(abs(r - cell[0]) == 1 and abs(c - cell[1]) == 1 for r, c in ns)
        k = 0 if diagonal and neighbourhood == 4 else len(ns)
        expected = 1.0 - (1.0 - p) ** k
        rate = after[:, cell[0], cell[1]].mean()
        tol = 4.0 * math.sqrt(max(expected * (1 - expected), 1e-12) / B)
        assert abs(rate - expected) <= tol, f"{cell}: k={k} rate {rate:.4f}, expected {expected:.4f} +- {tol:.4f}"
    # a cell with no burning neighbour never ignites
    assert not after[:, 5, 5].any()


def test_flammability_table_and_cells_burn_forever() -> None:
    text = open_map(7, 7, {(3, 4): "#", (2, 3): "T", (4, 3): "A", (3, 2): "I"})
    sim = build(text, (3, 3), [(0, 0, 6, 6)], fire__p_fire=1.0, fire__flammability=(1.0, 0.0, 1.0, 1.0, 1.0),
                evacuee__freeze_speed=2.0)  # fmt: skip
    sim.reset(0)
    sim.step(act(sim), auto_reset=False)
    fire = sim.burning_grid(0)
    assert fire[2, 3] and fire[4, 3] and fire[3, 2], "Types II, III, IV are flammable"
    assert not fire[3, 4], "flammability 0 (Type I here) never ignites"
    total = [int(fire.sum())]
    for _ in range(6):
        sim.step(act(sim), auto_reset=False)
        assert (sim.burning_grid(0) | ~fire).all()
        fire = sim.burning_grid(0).copy()
        total.append(int(fire.sum()))
    assert not fire[3, 4]
    assert total == sorted(total)


# ----------------------------------------------------------------------------
# fields of view and line of sight, per terrain and agent kind
# ----------------------------------------------------------------------------
# 7 x 13 open map; one cell (3, 6) of terrain X between (3, 3) and (3, 9).
def blocker_map(ch: str, where=(3, 6)) -> str:
    return open_map(7, 13, {where: ch})


@pytest.mark.parametrize(("ch", "seen"), [(".", True), ("#", False), ("T", True), ("A", True), ("I", False)])
def test_llr_line_of_sight_through_each_terrain(ch: str, seen: bool) -> None:
    """LLR at (3, 3) facing east, evacuee 6 cells east at (3, 9), terrain X at (3, 6) in between:
    Types I and IV block the LLR's view, Types II and III do not."""
    sim = build(blocker_map(ch), (6, 12), [(3, 9, 0, 12)], hlr=(6, 0), llr=(3, 3), **STILL)
    sim.reset(0)  # rescuers start facing east (heading 0)
    s = sim.state
    assert bool(s.seen_llr[0, 0]) is seen and bool(s.in_view[0, 0]) is seen
    assert not s.seen_hlr[0, 0]
    fov = sim.fov_grid(0)[LLR]
    assert fov[3, 3], "the LLR's own cell is in its field of view"
    assert fov[3, 6], "the blocking cell itself is seen (not seen through)"
    assert bool(fov[3, 8]) is seen
    # the observation shows the evacuee exactly when it is seen
    vec = sim.obs_vector[0]
    ev = vec[4 * sim.M : 4 * sim.M + 5]
    if seen:
        np.testing.assert_allclose(ev, [1.0, 3 / 6, 9 / 12, math.cos(s.evac_heading[0, 0]),
                                        math.sin(s.evac_heading[0, 0])], atol=1e-6)  # fmt: skip
    else:
        assert not ev.any()


@pytest.mark.parametrize(("ch", "seen"), [("T", True), ("A", True), ("I", False)])
def test_llr_detects_evacuee_on_viewable_terrain_only(ch: str, seen: bool) -> None:
    sim = build(blocker_map(ch, (3, 5)), (6, 12), [(3, 5, 0, 12)], hlr=(6, 0), llr=(3, 3), **STILL)
    sim.reset(0)
    assert bool(sim.state.seen_llr[0, 0]) is seen


def test_llr_cone_radius_and_heading() -> None:
    """90 degree cone (45 each side of psi), radius 6, plus its own cell."""
    sim = build(open_map(15, 15), (14, 14), [(0, 14, 14, 0)], hlr=(14, 0), llr=(7, 7), **STILL)
    sim.reset(0)
    psi = 0.0
    fov = sim.fov_grid(0)[LLR]
    for dr in range(-7, 8):
        for dc in range(-7, 8):
            d = math.hypot(dr, dc)
            ang = math.atan2(-dr, dc)
            inside = (dr, dc) == (0, 0) or (d <= 6 + 1e-9 and abs(ang - psi) <= math.pi / 4 + 1e-9)
            assert bool(fov[7 + dr, 7 + dc]) is inside, (dr, dc)
    # psi turns the cone: facing north, (7, 1) (west) is out and (1, 7) (north) in
    sim.step(act(sim, llr=(0.0, 0.0, math.pi / 2)), auto_reset=False)
    fov = sim.fov_grid(0)[LLR]
    assert fov[1, 7] and fov[3, 5] and fov[3, 9] and not fov[7, 13] and not fov[7, 1]
    assert fov[7, 7] and sim.state.resc_heading[0, LLR] == pytest.approx(math.pi / 2)


@pytest.mark.parametrize(("ch", "seen"), [(".", True), ("T", False), ("A", False), ("I", False)])
def test_hlr_square_view_detects_only_on_open_ground(ch: str, seen: bool) -> None:
    """HLR at (3, 6): 9x9 square clipped to the map; detection needs an HLR-viewable (open) cell."""
    sim = build(blocker_map(ch, (3, 9)), (6, 12), [(3, 9, 0, 12)], hlr=(3, 6), llr=(0, 0), **STILL)
    sim.reset(0)
    assert bool(sim.state.seen_hlr[0, 0]) is seen and not sim.state.seen_llr[0, 0]
    fov = sim.fov_grid(0)[HLR]
    expected = np.zeros((7, 13), dtype=bool)
    expected[0:7, 2:11] = True
    np.testing.assert_array_equal(fov, expected)


def test_hlr_view_ignores_line_of_sight_and_ends_at_chebyshev_4() -> None:
    text = open_map(9, 15, {(4, 8): "#", (4, 9): "I", (3, 9): "#", (5, 9): "#"})
    sim = build(text, (8, 0), [(4, 10, 0, 14)], hlr=(4, 6), llr=(0, 0), **STILL)
    sim.reset(0)
    assert sim.state.seen_hlr[0, 0], "Chebyshev distance 4, behind walls: seen from above"
    sim.state.evac_pos[0, 0] = (4, 11)
    sim.step(act(sim), auto_reset=False)
    assert not sim.state.seen_hlr[0, 0], "Chebyshev distance 5: outside the 9x9 square"


@pytest.mark.parametrize(("ch", "known"), [(".", True), ("#", False), ("T", True), ("A", True), ("I", True)])
def test_evacuee_sees_fire_through_all_but_type_i(ch: str, known: bool) -> None:
    """Evacuee at (3, 3), radius 6 all around, line of sight blocked by Type I only."""
    sim = build(blocker_map(ch), (0, 12), [(3, 3, 6, 0)], hlr=(6, 12), llr=(6, 12), **FIXED_D, **STILL)
    sim.reset(0)
    set_fire(sim, [(3, 9), (3, 10), (3, 0), (0, 12)])
    g0 = sim.state.panic[0, 0]
    sim.step(act(sim), auto_reset=False)
    k = sim.state.known_fire[0, 0].reshape(7, 13)
    assert bool(k[3, 9]) is known, "6 cells east, behind X"
    assert not k[3, 10], "7 cells away: beyond the radius"
    assert k[3, 0], "behind it: the view is all around"
    assert not k[0, 12]
    # d3 = 1 (fire in view) in every case: (3, 0) is seen
    d1 = math.hypot(3, 3) / math.hypot(6, 12)
    assert sim.state.panic[0, 0] == pytest.approx((g0 + (d1 + 0.2 + 1.0 + 0.2) / 4) / 2, abs=1e-12)


def test_rescuers_see_fire_in_their_fields_of_view() -> None:
    text = open_map(9, 15, {(2, 6): "#", (4, 11): "I"})
    sim = build(text, (8, 14), [(0, 14, 8, 0)], hlr=(2, 2), llr=(4, 8), **STILL)
    sim.reset(0)
    set_fire(sim, [(2, 6), (4, 12), (4, 14), (8, 14)])
    sim.step(act(sim), auto_reset=False)
    seen = sim.state.seen_fire[0].reshape(9, 15)
    assert seen[2, 6], "HLR: fire on a Type I roof inside its square"
    assert not seen[4, 12], "LLR: behind Type IV"
    assert not seen[8, 14]
    np.testing.assert_array_equal(sim.obs_grid[0, 4 + sim.M], seen)


# ----------------------------------------------------------------------------
# panic (section 3)
# ----------------------------------------------------------------------------
def test_panic_recursion_exact_values() -> None:
    """gamma(t) = (gamma(t-1) + (d1 + d2 + d3 + d4) / 4) / 2 with d2 = d4 = 0.2 (std 0)."""
    H, W = 9, 15
    sim = build(open_map(H, W), (8, 14), [(4, 0, 4, 14)], hlr=(0, 14), llr=(0, 14), **FIXED_D, **STILL)
    sim.reset(0)
    D = math.hypot(H - 1, W - 1)
    g = 0.5
    assert sim.state.panic[0, 0] == g
    d1 = 14 / D
    for _ in range(3):
        sim.step(act(sim), auto_reset=False)
        g = (g + (d1 + 0.2 + 0.0 + 0.2) / 4) / 2
        assert sim.state.panic[0, 0] == pytest.approx(g, abs=1e-12)
    set_fire(sim, [(8, 14), (4, 5)])  # (4, 5) is in view: d3 = 1
    for _ in range(3):
        sim.step(act(sim), auto_reset=False)
        g = (g + (d1 + 0.2 + 1.0 + 0.2) / 4) / 2
        assert sim.state.panic[0, 0] == pytest.approx(g, abs=1e-12)
    # a walking evacuee: d1 uses its position before the move
    sim2 = build(open_map(H, W), (8, 14), [(4, 0, 4, 14)], hlr=(0, 14), llr=(0, 14), fire__p_fire=0.0,
                 **{**FIXED_D, "evacuee__d2_mean": 0.7, "evacuee__d4_mean": 0.0})  # fmt: skip
    sim2.reset(3)
    g = 0.5
    for _ in range(6):
        r, c = sim2.state.evac_pos[0, 0]
        sim2.step(act(sim2), auto_reset=False)
        d1 = min(1.0, math.hypot(r - 4, c - 14) / D)
        g = (g + (d1 + 0.7 + 0.0 + 0.0) / 4) / 2
        assert sim2.state.panic[0, 0] == pytest.approx(g, abs=1e-12)


def test_panic_d2_d4_distributions_and_rational_baseline() -> None:
    """d2 + d4 ~ N(0.4, 2 * 0.1^2) for one evacuee; panic_enabled=False holds gamma at 0."""
    B = 2000
    noisy = {**FIXED_D, "evacuee__d2_std": 0.1, "evacuee__d4_std": 0.1}
    sim = build(open_map(9, 15), (8, 14), [(4, 0, 4, 14)], hlr=(0, 14), llr=(0, 14), B=B, **noisy, **STILL)
    sim.reset(np.arange(B))
    sim.step(act(sim), auto_reset=False)
    D = math.hypot(8, 14)
    d24 = 4 * (2 * sim.state.panic[:, 0] - 0.5) - 14 / D
    se = math.sqrt(0.02 / B)
    assert abs(d24.mean() - 0.4) < 4 * se
    assert abs(d24.std() - math.sqrt(0.02)) < 0.1 * math.sqrt(0.02)
    assert ((sim.state.panic >= 0) & (sim.state.panic <= 1)).all()
    rational = build(open_map(9, 15), (8, 14), [(4, 0, 4, 14)], hlr=(0, 14), llr=(0, 14), evacuee__panic_enabled=False)
    rational.reset(0)
    for _ in range(5):
        rational.step(act(rational), auto_reset=False)
        assert rational.state.panic[0, 0] == 0.0


def test_herd_heading_is_a_persistent_random_walk() -> None:
    """Initial angle uniform in [-pi, pi); each step turns by N(0, herd_turn_std^2) (spec: pi/4)."""
    B = 2000
    sim = build(open_map(9, 15), (8, 14), [(4, 0, 4, 14)], hlr=(0, 14), llr=(0, 14), B=B,
                evacuee__herd_turn_std=math.pi / 4, **STILL)  # fmt: skip
    sim.reset(np.arange(B) + 11)
    a0 = sim.state.herd_angle[:, 0].copy()
    assert a0.min() >= -math.pi and a0.max() < math.pi
    counts = np.histogram(a0, bins=4, range=(-math.pi, math.pi))[0] / B
    assert np.all(np.abs(counts - 0.25) < 4 * math.sqrt(0.25 * 0.75 / B))
    sim.step(act(sim), auto_reset=False)
    turn = sim.state.herd_angle[:, 0] - a0
    assert abs(turn.mean()) < 4 * (math.pi / 4) / math.sqrt(B)
    assert turn.std() == pytest.approx(math.pi / 4, rel=0.08)


def test_evacuee_freezes_when_panic_cancels_the_optimal_heading() -> None:
    """|v| < freeze_speed (spec: 0.3) freezes it: v_opt east, herd west, gamma near 0.4 gives |v| ~ 0.2."""
    sim = build(open_map(9, 15), (8, 14), [(4, 0, 4, 14)], hlr=(0, 14), llr=(0, 14), evacuee__herd_turn_std=0.0,
                evacuee__freeze_speed=0.3, fire__p_fire=0.0, **FIXED_D)  # fmt: skip
    sim.reset(0)
    sim.state.herd_angle[0, 0] = math.pi
    sim.step(act(sim), auto_reset=False)
    g = sim.state.panic[0, 0]
    assert abs(1 - 2 * g) < 0.3
    assert tuple(sim.state.evac_pos[0, 0]) == (4, 0)
    sim.state.herd_angle[0, 0] = 0.0  # herd along v_opt: walks east
    sim.step(act(sim), auto_reset=False)
    assert tuple(sim.state.evac_pos[0, 0]) == (4, 1)
    sim.state.herd_angle[0, 0] = math.pi / 2  # v between east and north: steps north-east
    sim.step(act(sim), auto_reset=False)
    assert tuple(sim.state.evac_pos[0, 0]) == (3, 2)


RING = """\
.......
.#####.
.#####.
.#####.
.#####.
.......
"""


def test_evacuee_replans_from_any_cell_once_it_has_seen_fire() -> None:
    """v_opt avoids every burning cell it has seen, from whatever cell it is in.  The
    evacuee at (1, 6) sees fire at (5, 6), which cuts the southern way round the block
    but not its own northern one; pushed to (3, 6) (as a panicking evacuee may be), it
    must go back north, not south into the fire it knows about."""
    sim = build(RING, (5, 6), [(1, 6, 3, 0)], hlr=(0, 0), llr=(0, 0), evacuee__panic_enabled=False,
                fire__p_fire=0.0)  # fmt: skip
    sim.reset(0)
    sim.step(act(sim), auto_reset=False)
    s = sim.state
    assert tuple(s.evac_pos[0, 0]) == (0, 6) and s.known_fire[0, 0].reshape(6, 7)[5, 6]
    s.evac_pos[0, 0] = (3, 6)
    sim.step(act(sim), auto_reset=False)
    assert tuple(s.evac_pos[0, 0]) == (2, 6)


# ----------------------------------------------------------------------------
# the evacuee's step against an independent reference (section 3 and 7)
# ----------------------------------------------------------------------------
def _adiff(a: float, b: float) -> float:
    d = (a - b) % (2 * math.pi)
    return 2 * math.pi - d if d > math.pi else d


def _ref_neighbours(sim: Sim, pre: dict, b: int, e: int, fov: np.ndarray):
    """Neighbours in view within the herd radius: (count, d2, d4, herd heading); alone, d2 and d4
    are None when they are random draws (the kernel's drawn panic is then taken)."""
    cfg, s = sim.config.evacuee, sim.state
    r, c = (int(v) for v in pre["evac_pos"][b, e])
    nh, hx, hy, nd, mv = 0, 0.0, 0.0, 0, np.zeros(2)
    for o in range(sim.N):
        if o == e or pre["mode"][b, o] in (SAFE, CASUALTY):
            continue
        orr, occ = pre["evac_pos"][b, o]
        if fov[orr, occ] and math.hypot(orr - r, occ - c) <= cfg.herd_radius:
            nh += 1
            hx += math.cos(pre["evac_heading"][b, o])
            hy += math.sin(pre["evac_heading"][b, o])
            nd += pre["panic"][b, o] > cfg.discomfort_threshold
            mv += pre["evac_vel"][b, o]
    if nh:
        d2 = min(1.0, float(np.linalg.norm(mv / nh - pre["evac_vel"][b, e])) / 2)
        norm = math.hypot(hx, hy)
        return nh, d2, nd / nh, ((hx / norm, hy / norm) if norm > 1e-9 else (0.0, 0.0))
    d2 = min(1.0, max(0.0, cfg.d2_mean)) if cfg.d2_std == 0 else None
    d4 = min(1.0, max(0.0, cfg.d4_mean)) if cfg.d4_std == 0 else None
    return 0, d2, d4, (math.cos(s.herd_angle[b, e]), math.sin(s.herd_angle[b, e]))


def _ref_rescuers(sim: Sim, pre: dict, b: int, e: int, fov: np.ndarray, herd: tuple[float, float]):
    """v2: the rescuers it sees (at their cells after their move) calm it; the LLR it saw last
    pulls its herd heading while the memory is young.  Checks the kernel's memory of them and
    returns (herd heading, a rescuer in view)."""
    cfg, s = sim.config.evacuee, sim.state
    r, c = (int(v) for v in pre["evac_pos"][b, e])
    t = int(pre["t"][b])
    mem_pos, mem_step = pre["resc_memory_pos"][b, e].copy(), pre["resc_memory_step"][b, e].copy()
    in_view = False
    for m in range(sim.M):
        rr, rc = (int(v) for v in s.resc_pos[b, m])
        if fov[rr, rc]:
            in_view = True
            mem_pos[m], mem_step[m] = (rr, rc), t
    np.testing.assert_array_equal(s.resc_memory_pos[b, e], mem_pos)
    np.testing.assert_array_equal(s.resc_memory_step[b, e], mem_step)
    llrs = [m for m in range(sim.M) if sim.config.rescuers[m] == "llr" and mem_step[m] >= 0]
    llrs = [m for m in llrs if t - mem_step[m] < cfg.rescuer_memory]
    if cfg.rescuer_pull > 0 and llrs:
        m = max(llrs, key=lambda m: (mem_step[m], -m))
        tx, ty = mem_pos[m][1] - c, -(mem_pos[m][0] - r)
        if math.hypot(tx, ty) > 0:
            tx, ty = tx / math.hypot(tx, ty), ty / math.hypot(tx, ty)
            px, py = (
                (1 - cfg.rescuer_pull) * herd[0] + cfg.rescuer_pull * tx,
                (1 - cfg.rescuer_pull) * herd[1] + cfg.rescuer_pull * ty,
            )
            norm = math.hypot(px, py)
            herd = (px / norm, py / norm) if norm > 1e-9 else (0.0, 0.0)
    return herd, in_view


def _ref_frozen(cfg, pre: dict, b: int, e: int, g: float) -> bool:
    """v2: freezing with probability p_max * clip((g - g_f) / (1 - g_f), 0, 1) ** k, drawn after the
    evacuee's three normals (each evacuee draws 3 normals and 1 uniform a step)."""
    if cfg.freeze_panic >= 1:
        return False
    words = pre["rng_evac"][b : b + 1].copy()
    for _ in range(7 * e + 6):
        streams.rand_u01(words, 0)
    u = streams.rand_u01(words, 0)
    x = min(1.0, (g - cfg.freeze_panic) / (1 - cfg.freeze_panic)) if g > cfg.freeze_panic else 0.0
    return g > cfg.freeze_panic and u < cfg.freeze_max * x**cfg.freeze_exponent


def _ref_move(cfg, acc, known, burning, r: int, c: int, goal, g: float, herd, frozen: bool) -> int:
    """The direction of the step: v_opt down the shortest path around the known fire, mixed with
    the herd heading by the panic, to the free neighbour closest in angle (-1: stay)."""
    pk = acc & ~known
    dist = field(pk, goal)
    best, bk = math.inf, -1
    for k in range(8):
        if can_step(pk, r, c, k) and DCOST[k] + dist[r + DR[k], c + DC[k]] < best - 1e-9:
            best, bk = DCOST[k] + dist[r + DR[k], c + DC[k]], k
    ox, oy = (DC[bk] / DCOST[bk], -DR[bk] / DCOST[bk]) if bk >= 0 and dist[r, c] < math.inf else (0.0, 0.0)
    vx, vy = (1 - g) * ox + g * herd[0], (1 - g) * oy + g * herd[1]
    mk = -1
    if not frozen and math.hypot(vx, vy) >= cfg.freeze_speed:
        va, bd = math.atan2(vy, vx), math.inf
        free = acc & ~burning
        for k in range(8):
            ad = _adiff(DANG[k], va)
            if ad <= cfg.max_turn + 1e-9 and ad < bd - 1e-12 and can_step(free, r, c, k):
                bd, mk = ad, k
    return mk


def ref_evacuee_step(sim: Sim, pre: dict, b: int, e: int) -> tuple[tuple[int, int], float, np.ndarray, int]:
    """Position, panic, known fire and number of visible neighbours of self-evacuating evacuee
    e of env b after one step, from the pre-step state ``pre`` and the post-step herd angle
    (the only random draw it uses)."""
    cfg, s = sim.config.evacuee, sim.state
    H, W = sim.H, sim.W
    acc = access(sim, 2)
    view = TABLE.view_array()[2][sim.city.terrain]
    burning = pre["burning"][b].reshape(H, W)
    r, c = (int(v) for v in pre["evac_pos"][b, e])
    fov = los_view(view, r, c, cfg.view_radius)
    known = pre["known_fire"][b, e].reshape(H, W) | (fov & burning)
    d3 = 1.0 if (fov & burning).any() else 0.0
    nh, d2, d4, herd = _ref_neighbours(sim, pre, b, e, fov)
    gr, gc = (int(v) for v in s.goal[b, e])
    d1 = min(1.0, math.hypot(r - gr, c - gc) / math.hypot(H - 1, W - 1))
    herd, in_view = _ref_rescuers(sim, pre, b, e, fov, herd)
    calm = cfg.rescuer_calm if in_view else 0.0
    if not cfg.panic_enabled:
        g = 0.0
    elif d2 is None or d4 is None:
        g = float(s.panic[b, e])  # random d2/d4: take the drawn gamma
    else:
        g = (pre["panic"][b, e] + max(0.0, (d1 + d2 + d3 + d4) / 4 - calm)) / 2
    frozen = _ref_frozen(cfg, pre, b, e, g)
    mk = _ref_move(cfg, acc, known, burning, r, c, (gr, gc), g, herd, frozen)
    pos = (r + DR[mk], c + DC[mk]) if mk >= 0 else (r, c)
    return pos, g, known, nh


PRE_FIELDS = ("evac_pos", "evac_vel", "evac_heading", "panic", "mode", "known_fire", "burning", "intercepted", "t",
              "rng_evac", "resc_memory_pos", "resc_memory_step")  # fmt: skip


def run_against_reference(sim: Sim, steps: int, seed: int) -> tuple[int, int]:
    """Random rescuer actions; every self-evacuating evacuee's move, panic and fire knowledge
    must match the reference.  Returns the evacuee-steps checked, and those with neighbours."""
    rng = np.random.default_rng(seed)
    sim.reset(seed)
    s, checked, herded = sim.state, 0, 0
    exact_panic = sim.config.evacuee.d2_std == 0 and sim.config.evacuee.d4_std == 0
    for _ in range(steps):
        pre = {f: getattr(s, f).copy() for f in PRE_FIELDS}
        a = rng.uniform(sim.action_low, sim.action_high, (sim.num_envs, sim.action_size))
        sim.step(a, auto_reset=False)
        for b in range(sim.num_envs):
            if pre["mode"][b].min() > SELF or (s.intercepted[b] & ~pre["intercepted"][b]).any():
                continue  # nothing to check, or a capture this step (guided moves are tested elsewhere)
            if (pre["mode"][b] == GUIDED).any():
                continue  # an escort moves after the evacuees saw it: the reference reads rescuers after the step
            for e in range(sim.N):
                if pre["mode"][b, e] != SELF:
                    continue
                pos, g, known, nh = ref_evacuee_step(sim, pre, b, e)
                assert tuple(s.evac_pos[b, e]) == pos, f"env {b} evacuee {e}: moved to {s.evac_pos[b, e]}, not {pos}"
                np.testing.assert_array_equal(s.known_fire[b, e].reshape(sim.H, sim.W), known)
                if exact_panic or sim.N == 1:
                    assert s.panic[b, e] == pytest.approx(g, abs=1e-12)
                checked += 1
                herded += nh > 0
        done = np.flatnonzero(s.done)
        if len(done):
            sim.reset(rng.integers(0, 2**32, len(done)), done)
    return checked, herded


def test_evacuee_steps_match_reference_on_default_map() -> None:
    sim = Sim(24, config=SimConfig.from_kwargs(fire__p_fire=0.25))
    assert run_against_reference(sim, 60, seed=1)[0] > 1000


def test_evacuee_steps_match_reference_on_random_maps() -> None:
    for seed in range(3):
        sim = Sim(8, map=random_city(20, 24, seed), config=SimConfig.from_kwargs(fire__p_fire=0.3, pair_radius=4.0))
        assert run_against_reference(sim, 40, seed=seed)[0] > 200


def test_three_evacuees_match_reference_with_herd_from_neighbours() -> None:
    """N = 3 (section 7): v_herd, d2 and d4 from visible neighbours, all evacuees updated
    from the same pre-step state.  Deterministic d2/d4 so that panic is checked exactly."""
    city = random_city(15, 15, 4)  # ring road: row 0 and row 14 are open
    scn = Scenario(np.array([[7, 0]]), np.array([[0, 6, 14, 3], [0, 7, 14, 7], [0, 8, 14, 11]]), {})
    cfg = SimConfig.from_kwargs(n_evacuees=3, pair_radius=2.0, evacuee__d2_std=0.0, evacuee__d4_std=0.0)
    sim = Sim(16, map=city, scenario=scn, config=cfg)
    checked, herded = run_against_reference(sim, 50, seed=2)
    assert checked > 800 and herded > 200


def test_three_evacuees_d2_d4_herd_by_hand() -> None:
    """Three frozen evacuees in a row, all in view of each other within 4 cells: d4 is the
    share of the *other* evacuees with panic above 0.5 at t-1, d2 = |mean neighbour velocity -
    own velocity| / 2, both read from the state before anyone updates."""
    H, W = 9, 15
    sim = build(open_map(H, W), (8, 14), [(4, 0, 4, 14)], hlr=(0, 14), llr=(0, 14), n_evacuees=3, **FIXED_D, **STILL)
    sim.reset(0)
    s = sim.state
    s.burning[0] = False
    s.evac_pos[0] = [(4, 5), (4, 6), (4, 8)]
    s.goal[0] = [(4, 14), (4, 14), (4, 14)]
    panic0 = np.array([0.55, 0.3, 0.5])  # 0.5 exactly is not "above 0.5"
    vel0 = np.array([(1.0, 0.0), (0.0, 1.0), (-1.0, 0.0)])
    s.panic[0] = panic0
    s.evac_vel[0] = vel0
    sim.step(act(sim), auto_reset=False)
    D = math.hypot(H - 1, W - 1)
    for e, d4 in enumerate([0.0, 0.5, 0.5]):
        others = [o for o in range(3) if o != e]
        d2 = min(1.0, float(np.linalg.norm(vel0[others].mean(axis=0) - vel0[e])) / 2)
        d1 = (14 - s.evac_pos[0, e, 1]) / D
        expected = (panic0[e] + (d1 + d2 + 0.0 + d4) / 4) / 2
        assert s.panic[0, e] == pytest.approx(expected, abs=1e-12), f"evacuee {e}"
    # with nobody in view (a wall between them) d2 and d4 are the exogenous draws again
    text = open_map(H, W, {(r, 7): "#" for r in range(H - 1)})
    walled = build(text, (0, 13), [(8, 0, 8, 14)], hlr=(0, 14), llr=(0, 14), n_evacuees=2, evacuee__d2_std=0.0,
                   evacuee__d4_std=0.0, evacuee__d2_mean=0.3, evacuee__d4_mean=0.1, evacuee__rescuer_calm=0.0,
                   **STILL)  # fmt: skip
    walled.reset(0)
    ws = walled.state
    ws.burning[0] = False
    ws.evac_pos[0] = [(2, 5), (2, 9)]
    ws.panic[0] = [0.9, 0.9]
    walled.step(act(walled), auto_reset=False)
    for e in range(2):
        d1 = math.hypot(2 - ws.goal[0, e, 0], [5, 9][e] - ws.goal[0, e, 1]) / D
        assert ws.panic[0, e] == pytest.approx((0.9 + (d1 + 0.3 + 0.0 + 0.1) / 4) / 2, abs=1e-12)


# ----------------------------------------------------------------------------
# rescuer moves: polar action -> target cell -> A* -> truncation by speed (section 4)
# ----------------------------------------------------------------------------
def test_hlr_polar_action_speed_and_clamping() -> None:
    sim = build(open_map(15, 15, {(7, 9): "#", (7, 10): "I"}), (14, 14), [(0, 0, 14, 0)], hlr=(7, 7), llr=(0, 14),
                **STILL)  # fmt: skip
    sim.reset(0)
    s = sim.state
    cases = [
        ((6.0, 0.0), (7, 10)),  # east, 3 cells of 6, over a building
        ((6.0, math.pi / 2), (4, 7)),  # north
        ((6.0, math.pi / 4), (4, 10)),  # target (2.76, 11.24) -> (3, 11): 4 diagonal steps, 3 taken
        ((2.0, math.pi), (7, 5)),  # west, 2 cells: within speed
        ((0.4, 1.0), (7, 7)),  # rounds to its own cell
    ]
    for (r, th), expect in cases:
        s.resc_pos[0, HLR] = (7, 7)
        sim.step(act(sim, hlr=(r, th)), auto_reset=False)
        assert tuple(s.resc_pos[0, HLR]) == expect, (r, th)
    s.resc_pos[0, HLR] = (1, 7)
    sim.step(act(sim, hlr=(6.0, math.pi / 2)), auto_reset=False)  # target row -5: clamped to row 0
    assert tuple(s.resc_pos[0, HLR]) == (0, 7)
    sim.step(act(sim, hlr=(6.0, 3 * math.pi / 4)), auto_reset=False)  # clamped to (0, 3)
    assert tuple(s.resc_pos[0, HLR]) == (0, 4)
    assert s.resc_heading[0, HLR] == pytest.approx(math.pi)
    # out-of-range r is clipped to R = 6
    s.resc_pos[0, HLR] = (7, 0)
    sim.step(act(sim, hlr=(1e6, 0.0)), auto_reset=False)
    assert tuple(s.resc_pos[0, HLR]) == (7, 3)


def test_hlr_random_moves_are_truncated_shortest_paths() -> None:
    """HLR over any cell: it moves min(3, Chebyshev distance to the target) cells toward it."""
    sim = Sim(64, config=SimConfig.from_kwargs(**STILL))
    sim.reset(0)
    rng = np.random.default_rng(0)
    s = sim.state
    for _ in range(20):
        start = s.resc_pos[:, HLR].copy()
        a = rng.uniform(sim.action_low, sim.action_high, (64, 5))
        sim.step(a, auto_reset=False)
        tr = np.clip(np.floor(start[:, 0] - a[:, 0] * np.sin(a[:, 1]) + 0.5), 0, sim.H - 1)
        tc = np.clip(np.floor(start[:, 1] + a[:, 0] * np.cos(a[:, 1]) + 0.5), 0, sim.W - 1)
        to_target = np.maximum(abs(tr - start[:, 0]), abs(tc - start[:, 1]))
        moved = np.abs(s.resc_pos[:, HLR] - start).max(axis=1)
        left = np.maximum(abs(tr - s.resc_pos[:, HLR, 0]), abs(tc - s.resc_pos[:, HLR, 1]))
        np.testing.assert_array_equal(moved, np.minimum(3, to_target))
        np.testing.assert_array_equal(left, to_target - moved)


DETOUR = """\
..#..
..#..
..#..
..#..
.....
"""


def test_llr_moves_two_cells_along_a_shortest_path_around_walls() -> None:
    sim = build(DETOUR, (1, 2), [(4, 0, 0, 1)], hlr=(0, 0), llr=(0, 0), **STILL)
    sim.reset(0)
    s = sim.state
    passable = access(sim, 1)
    to_target = field(passable, (0, 4))
    path = [(0, 0)]
    for _ in range(8):
        r0, c0 = (int(v) for v in s.resc_pos[0, LLR])
        th = math.atan2(-(0 - r0), 4 - c0)
        rr = math.hypot(0 - r0, 4 - c0)
        sim.step(act(sim, llr=(min(rr, 6.0), th, 0.0)), auto_reset=False)
        path.append(tuple(int(v) for v in s.resc_pos[0, LLR]))
        if path[-1] == (0, 4):
            break
    assert path[-1] == (0, 4)
    for a, b in zip(path, path[1:], strict=False):
        assert passable[b], f"LLR on {b}"
        # b lies on a shortest path from a to the target, at most 2 moves away, 2 unless it arrived
        leg = field(passable, b)[a]
        assert leg + to_target[b] == pytest.approx(to_target[a])
        assert max(abs(a[0] - b[0]), abs(a[1] - b[1])) <= 2
        assert leg >= 2.0 - 1e-9 or b == (0, 4)
    assert len(path) - 1 == 5  # 10 moves (cost 8 + 2 sqrt 2) at 2 per step
    # the HLR flies over the wall: the same action takes it straight east
    s.resc_pos[0, HLR] = (0, 0)
    sim.step(act(sim, hlr=(4.0, 0.0)), auto_reset=False)
    assert tuple(s.resc_pos[0, HLR]) == (0, 3)


BLOCK = """\
.......
...###.
...#A#.
...###.
.......
"""


def test_llr_inaccessible_target_is_replaced_by_the_nearest_accessible_cell() -> None:
    sim = build(BLOCK, (4, 6), [(0, 6, 4, 0)], hlr=(0, 0), llr=(2, 0), llr__speed=20, **STILL)
    sim.reset(0)
    s = sim.state
    sim.step(act(sim, llr=(3.0, 0.0, 0.0)), auto_reset=False)  # target (2, 3), Type I
    assert tuple(s.resc_pos[0, LLR]) == (2, 2), "unique nearest accessible cell"
    s.resc_pos[0, LLR] = (2, 0)
    sim.step(act(sim, llr=(4.0, 0.0, 0.0)), auto_reset=False)  # target (2, 4), Type III: cells at distance 2
    assert tuple(s.resc_pos[0, LLR]) in {(0, 4), (4, 4), (2, 2), (2, 6)}
    # a burning target is replaced too
    s.resc_pos[0, LLR] = (0, 0)
    set_fire(sim, [(0, 2)])
    sim.step(act(sim, llr=(2.0, 0.0, 0.0)), auto_reset=False)
    assert tuple(s.resc_pos[0, LLR]) in {(0, 1), (0, 3), (1, 2)}
    # the HLR may end on any cell, roofs and alleys included
    s.resc_pos[0, HLR] = (2, 2)
    sim.step(act(sim, hlr=(2.0, 0.0)), auto_reset=False)
    assert tuple(s.resc_pos[0, HLR]) == (2, 4)


def test_llr_never_enters_fire_and_stops_at_the_closest_reachable_cell() -> None:
    sim = build(open_map(5, 9), (0, 8), [(0, 0, 4, 0)], hlr=(2, 0), llr=(2, 0), llr__speed=20, **STILL)
    sim.reset(0)
    s = sim.state
    set_fire(sim, [(r, 4) for r in range(5)])
    sim.step(act(sim, hlr=(6.0, 0.0), llr=(6.0, 0.0, 0.0)), auto_reset=False)
    assert tuple(s.resc_pos[0, LLR]) == (2, 3), "closest reachable cell to the target (2, 6)"
    assert tuple(s.resc_pos[0, HLR]) == (2, 3)
    sim.step(act(sim, hlr=(6.0, 0.0)), auto_reset=False)
    assert tuple(s.resc_pos[0, HLR]) == (2, 6), "the HLR flies over fire"
    # a burning diagonal corner blocks the LLR's diagonal step too
    sim2 = build(open_map(5, 5), (4, 4), [(0, 4, 4, 0)], hlr=(0, 0), llr=(0, 0), llr__speed=1, **STILL)
    sim2.reset(0)
    set_fire(sim2, [(0, 1), (4, 4)])
    sim2.step(act(sim2, llr=(math.sqrt(2), -math.pi / 4, 0.0)), auto_reset=False)
    assert tuple(sim2.state.resc_pos[0, LLR]) == (1, 0)


@pytest.mark.parametrize(("ch", "llr_cuts", "evacuee_cuts"), [("#", False, False), ("A", False, True),
                                                                ("T", True, True), ("I", False, True)])  # fmt: skip
def test_corner_cutting_refused(ch: str, llr_cuts: bool, evacuee_cuts: bool) -> None:
    """A diagonal step needs both orthogonal neighbours passable for that agent."""
    text = open_map(5, 5, {(0, 1): ch})
    sim = build(text, (4, 4), [(0, 4, 4, 0)], hlr=(0, 0), llr=(0, 0), llr__speed=1, **STILL)
    sim.reset(0)
    sim.step(act(sim, llr=(math.sqrt(2), -math.pi / 4, 0.0)), auto_reset=False)  # to (1, 1)
    assert tuple(sim.state.resc_pos[0, LLR]) == ((1, 1) if llr_cuts else (1, 0))
    # the rational evacuee from (0, 0) to its safe zone (1, 1)
    ev = build(text, (4, 4), [(0, 0, 1, 1)], hlr=(4, 0), llr=(4, 0), evacuee__panic_enabled=False,
               fire__p_fire=0.0)  # fmt: skip
    ev.reset(0)
    ev.step(act(ev), auto_reset=False)
    assert tuple(ev.state.evac_pos[0, 0]) == ((1, 1) if evacuee_cuts else (1, 0))


# ----------------------------------------------------------------------------
# interception and guidance (section 3)
# ----------------------------------------------------------------------------
CORRIDOR = open_map(5, 9)


@pytest.mark.parametrize(
    ("llr", "evacuee", "caught"),
    [
        ((2, 2), (2, 3), True),  # passes through: the evacuee is the first of the LLR's 2 cells
        ((2, 1), (2, 3), True),  # ends on it
        ((2, 0), (2, 3), False),  # stops one short
        ((2, 2), (1, 3), False),  # passes next to it
        ((2, 2), (3, 4), False),  # next to its end cell
    ],
)
def test_interception_on_or_through_the_evacuee_cell(llr, evacuee, caught: bool) -> None:
    sim = build(CORRIDOR, (4, 8), [(*evacuee, 0, 8)], hlr=(0, 0), llr=llr, **STILL)
    sim.reset(0)
    res = sim.step(act(sim, llr=(2.0, 0.0, 0.0)))
    assert bool(res.terminated[0]) is caught
    if caught:
        assert res.reward[0] == 10.0
        assert res.final_info["intercepted"][0, 0] and res.final_info["capture_step"][0, 0] == 1
        assert res.final_info["outcome"][0] == outcome.INTERCEPTED
    else:
        assert not sim.state.intercepted[0, 0] and res.reward[0] != 10.0


def test_interception_when_the_evacuee_steps_onto_the_llr() -> None:
    sim = build(CORRIDOR, (4, 8), [(2, 1, 2, 8)], hlr=(0, 0), llr=(2, 4), evacuee__panic_enabled=False,
                fire__p_fire=0.0)  # fmt: skip
    sim.reset(0)
    r1 = sim.step(act(sim), auto_reset=False)
    assert not r1.terminated[0] and tuple(sim.state.evac_pos[0, 0]) == (2, 2)
    sim.step(act(sim), auto_reset=False)
    r3 = sim.step(act(sim), auto_reset=False)
    assert r3.terminated[0] and r3.reward[0] == 10.0 and sim.state.capture_step[0, 0] == 3


def test_capture_radius_applies_to_a_resting_llr_too() -> None:
    sim = build(CORRIDOR, (4, 8), [(2, 3, 0, 8)], hlr=(0, 0), llr=(2, 2), llr__capture_radius=1.5, **STILL)
    sim.reset(0)
    res = sim.step(act(sim))
    assert res.terminated[0] and res.reward[0] == 10.0, "adjacent (distance 1 < 1.5) without moving"


GUIDE_MAP = """\
...........
.###.TT.##.
.#I#....##.
...........
.AA.TT.###.
...........
"""


def test_guided_mode_walks_the_joint_shortest_path_to_safety() -> None:
    sim = build(GUIDE_MAP, (5, 0), [(3, 4, 0, 10)], hlr=(0, 0), llr=(3, 2), stop_on_capture=False, **STILL)
    sim.reset(0)
    s = sim.state
    res = sim.step(act(sim, llr=(2.0, 0.0, 0.0)), auto_reset=False)
    assert s.intercepted[0, 0] and s.mode[0, 0] == GUIDED and not res.terminated[0]
    assert res.reward[0] == 10.0
    joint = access(sim, 1) & access(sim, 2)
    dist = field(joint, (0, 10))
    # the interception takes the step: the evacuee waits on its cell, under the LLR
    trail = [tuple(s.evac_pos[0, 0])]
    assert trail == [(3, 4)] and tuple(s.resc_pos[0, LLR]) == (3, 4)
    for _ in range(30):
        if s.done[0]:
            break
        res = sim.step(act(sim, llr=(6.0, math.pi, 0.0)), auto_reset=False)  # rescuer actions are ignored
        trail.append(tuple(s.evac_pos[0, 0]))
        if s.mode[0, 0] == GUIDED:
            assert tuple(s.resc_pos[0, LLR]) == trail[-1]
    assert s.mode[0, 0] == SAFE and res.terminated[0] and s.outcome[0] == outcome.INTERCEPTED
    cost = sum(math.hypot(a[0] - b[0], a[1] - b[1]) for a, b in zip(trail, trail[1:], strict=False))
    assert cost == pytest.approx(dist[3, 4])
    assert all(max(abs(a[0] - b[0]), abs(a[1] - b[1])) == 1 for a, b in zip(trail, trail[1:], strict=False))
    assert s.safe_step[0, 0] == len(trail)
    assert res.reward[0] == pytest.approx(0.5 * (0 - 0.05 * (len(trail) - 1)))


# ----------------------------------------------------------------------------
# team reward (section 5)
# ----------------------------------------------------------------------------
def test_reward_terms_by_hand() -> None:
    """alpha = 1/2; R = alpha (l0 + l1 + l2 - 0.05 t) with l2 the decrease of the LLR-evacuee
    distance when the evacuee was seen last step and this step; c_capture = 10."""
    sim = build(open_map(9, 15), (8, 0), [(4, 12, 0, 14)], hlr=(4, 12), llr=(4, 2), **STILL)
    sim.reset(0)
    steps = [
        ((2.0, 0.0, 0.0), 0.5 * (1 + 0 + 2 - 0.0)),  # LLR (4, 4): 8 away, out of its range
        ((2.0, 0.0, 0.0), 0.5 * (1 + 1 + 2 - 0.05)),  # (4, 6): 6 away, seen by both
        ((2.0, 0.0, 0.0), 0.5 * (1 + 1 + 2 - 0.10)),  # (4, 8)
        ((0.0, 0.0, math.pi), 0.5 * (1 + 0 + 0 - 0.15)),  # turns away, does not move
        ((2.0, math.pi, 0.0), 0.5 * (1 + 1 - 2 - 0.20)),  # back to (4, 6) facing it: l2 = 4 - 6
        ((2.0, 0.0, 0.0), 0.5 * (1 + 1 + 2 - 0.25)),  # (4, 8)
        ((2.0, 0.0, 0.0), 0.5 * (1 + 1 + 2 - 0.30)),  # (4, 10)
    ]
    for i, (llr, expected) in enumerate(steps):
        res = sim.step(act(sim, llr=llr), auto_reset=False)
        assert res.reward[0] == pytest.approx(expected, abs=1e-12), f"step {i + 1}"
    res = sim.step(act(sim, llr=(2.0, 0.0, 0.0)), auto_reset=False)  # (4, 12): intercepts
    assert res.reward[0] == 10.0 and res.terminated[0]


def test_reward_l2_needs_a_sighting_on_the_previous_step_and_weights_apply() -> None:
    sim = build(open_map(9, 15), (8, 0), [(4, 12, 0, 14)], hlr=(0, 0), llr=(4, 2), reward__c1=2.0,
                reward__c2=3.0, reward__c3=0.5, reward__alpha=1.0, **STILL)  # fmt: skip
    sim.reset(0)
    r = sim.step(act(sim, llr=(2.0, 0.0, math.pi)), auto_reset=False)  # (4, 4), facing away
    assert r.reward[0] == pytest.approx(0.0)
    r = sim.step(act(sim, llr=(2.0, 0.0, 0.0)), auto_reset=False)  # (4, 6): first sighting, l2 = 0
    assert r.reward[0] == pytest.approx(2.0 * 1 - 0.5 * 1)
    r = sim.step(act(sim, llr=(2.0, 0.0, 0.0)), auto_reset=False)  # (4, 8): l2 = 2
    assert r.reward[0] == pytest.approx(2.0 + 3.0 * 2 - 0.5 * 2)
    r = sim.step(act(sim, llr=(0.0, 0.0, math.pi)), auto_reset=False)  # unseen
    assert r.reward[0] == pytest.approx(-0.5 * 3)


# ----------------------------------------------------------------------------
# casualty, hazard zone, truncation, rational baseline (sections 2, 3, 5)
# ----------------------------------------------------------------------------
def test_casualty_when_the_evacuees_cell_ignites() -> None:
    sim = build(open_map(5, 5), (2, 0), [(2, 2, 0, 4)], hlr=(4, 4), llr=(4, 4), evacuee__freeze_speed=2.0,
                fire__p_fire=1.0)  # fmt: skip
    sim.reset(0)
    r = sim.step(act(sim))
    assert not r.terminated[0] and sim.burning_grid(0)[2, 1]
    r = sim.step(act(sim))
    assert r.terminated[0] and not r.truncated[0]
    assert r.final_info["mode"][0, 0] == CASUALTY and r.final_info["outcome"][0] == outcome.DIED


def test_hazard_zone_time_within_distance_2_of_fire() -> None:
    sim = build(open_map(5, 7), (2, 0), [(2, 2, 0, 6)], hlr=(4, 6), llr=(4, 6), **STILL)
    sim.reset(0)
    assert sim.state.hazard_time[0, 0] == 0
    for t in range(1, 4):
        sim.step(act(sim), auto_reset=False)
        assert sim.state.hazard_time[0, 0] == t
    set_fire(sim, [(0, 1)])  # distance sqrt(5) > 2
    for _ in range(3):
        sim.step(act(sim), auto_reset=False)
    assert sim.state.hazard_time[0, 0] == 3


def test_truncation_at_t_max() -> None:
    sim = build(open_map(5, 7), (4, 6), [(2, 2, 0, 6)], hlr=(4, 0), llr=(4, 0), max_steps=4, **STILL)
    sim.reset(0)
    for _ in range(3):
        r = sim.step(act(sim))
        assert not r.truncated[0] and not r.terminated[0]
    r = sim.step(act(sim))
    assert r.truncated[0] and not r.terminated[0]
    assert r.final_info["outcome"][0] == outcome.TRUNCATED and r.final_info["t"][0] == 4
    assert sim.state.t[0] == 0, "auto-reset started the next episode"


def test_rational_evacuee_follows_a_shortest_path() -> None:
    """panic_enabled=False on the default map with no fire in the way and no rescuers: the
    time to safety is the length of a shortest path."""
    cfg = SimConfig.from_kwargs(evacuee__panic_enabled=False, fire__p_fire=0.0, rescuers=(), max_steps=200)
    base = Sim(1)
    scn = Scenario(np.array([[1, 1]]), base.scenario.pairs, {})  # origin on a roof, far from every path
    B = 40
    sim = Sim(B, scenario=scn, config=cfg)
    sim.reset(np.arange(B))
    s = sim.state
    starts = s.evac_pos[:, 0].copy()
    trails = [[tuple(p)] for p in starts]
    acc = access(sim, 2)
    for _ in range(200):
        if s.done.all():
            break
        sim.step(np.zeros((B, 0)), auto_reset=False)
        for b in range(B):
            if tuple(s.evac_pos[b, 0]) != trails[b][-1]:
                trails[b].append(tuple(s.evac_pos[b, 0]))
    assert (s.mode[:, 0] == SAFE).all()
    for b in range(B):
        d = field(acc, s.goal[b, 0])
        trail = trails[b]
        cost = sum(math.hypot(p[0] - q[0], p[1] - q[1]) for p, q in zip(trail, trail[1:], strict=False))
        assert cost == pytest.approx(d[tuple(starts[b])])
        assert s.safe_step[b, 0] == len(trail) - 1, "one move every step, no pause"
