"""Invariants over thousands of batched random-action steps (spec sections 1-5, 7),
on the default map and on random maps, with one and with three evacuees.

Half of the environments act at random; the other half steer the LLR at the true
evacuee (test-only cheating) so that interceptions and guided mode are frequent.
After every step each invariant is checked against the state before the step.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from fireevac.config import SimConfig
from fireevac.core import outcome
from fireevac.core.sim import Sim
from fireevac.world.generate import random_city
from fireevac.world.terrain import EVACUEE, HLR, LLR, TYPE_I, TerrainTable

PRE = ("t", "burning", "seen_fire", "resc_pos", "evac_pos", "mode", "intercepted", "known_fire", "done", "resc_escort")


def actions(sim: Sim, rng: np.random.Generator) -> np.ndarray:
    """Random joint actions; in odd envs the LLR heads for the (hidden) evacuee."""
    B = sim.num_envs
    a = rng.uniform(sim.action_low, sim.action_high, (B, sim.action_size))
    s, m = sim.state, sim.config.rescuers.index("llr")
    j = sum(3 if k == "llr" else 2 for k in sim.config.rescuers[:m])
    target = s.evac_pos[:, 0]
    dr = target[:, 0] - s.resc_pos[:, m, 0]
    dc = target[:, 1] - s.resc_pos[:, m, 1]
    chase = np.arange(B) % 2 == 1
    a[chase, j] = np.minimum(np.hypot(dr, dc), sim.config.llr.action_radius)[chase]
    a[chase, j + 1] = np.arctan2(-dr, dc)[chase]
    a[chase, j + 2] = np.arctan2(-dr, dc)[chase]
    return a


class _StepContext:
    """What the checks of one step share: the sim, the pre-step state, the step's result, the
    terrain tables and the arrays derived from them."""

    def __init__(self, sim: Sim, pre: dict, res, acc: np.ndarray, view: np.ndarray):
        self.sim, self.pre, self.res, self.acc, self.view = sim, pre, res, acc, view
        B, H, W = sim.num_envs, sim.H, sim.W
        self.run = ~pre["done"]
        self.m_llr = [m for m, k in enumerate(sim.config.rescuers) if k == "llr"]
        self.m_hlr = [m for m, k in enumerate(sim.config.rescuers) if k == "hlr"]
        self.burn0 = pre["burning"].reshape(B, H, W)
        self.burn1 = sim.state.burning.reshape(B, H, W)
        self.bidx = np.arange(B)[:, None]
        s = sim.state
        self.er, self.ec = s.evac_pos[..., 0], s.evac_pos[..., 1]
        self.alive = (s.mode == outcome.SELF) | (s.mode == outcome.GUIDED)
        self.new = s.intercepted & ~pre["intercepted"]


def check_step(sim: Sim, pre: dict, res, acc: np.ndarray, view: np.ndarray) -> None:
    """Every invariant of one batched step (time, fire, rescuers, evacuees, interception, sightings)."""
    x = _StepContext(sim, pre, res, acc, view)
    _check_time_and_fire(x)
    _check_rescuers(x)
    _check_evacuees(x)
    _check_interception(x)
    _check_sightings(x)


def _check_time_and_fire(x: _StepContext) -> None:
    s, cfg, pre, res, run = x.sim.state, x.sim.config, x.pre, x.res, x.run
    np.testing.assert_array_equal(s.t[run], pre["t"][run] + 1)
    assert not (res.terminated & res.truncated).any()
    assert (s.t[res.truncated] == cfg.max_steps).all()
    assert np.isfinite(res.reward).all()
    # fire: never shrinks, only real fire is seen or known
    assert (s.burning[run] | ~pre["burning"][run]).all(), "a burning cell stopped burning"
    assert (s.burning[run] | ~pre["seen_fire"][run]).all()
    assert (s.seen_fire | ~pre["seen_fire"]).all(), "seen fire forgotten"
    assert not (s.seen_fire & ~s.burning).any(), "seen fire that does not burn"
    assert not (s.known_fire & ~s.burning[:, None, :]).any(), "the evacuee knows fire that does not burn"


def _check_rescuers(x: _StepContext) -> None:
    s, cfg, pre, run, acc, burn0 = x.sim.state, x.sim.config, x.pre, x.run, x.acc, x.burn0
    B, H, W = x.sim.num_envs, x.sim.H, x.sim.W
    m_llr, m_hlr = x.m_llr, x.m_hlr
    assert (s.resc_pos >= 0).all() and (s.resc_pos[..., 0] < H).all() and (s.resc_pos[..., 1] < W).all()
    for m in m_llr:
        r, c = s.resc_pos[:, m, 0], s.resc_pos[:, m, 1]
        assert acc[LLR][r, c].all(), "LLR on a cell it may not occupy"
        moved = (s.resc_pos[:, m] != pre["resc_pos"][:, m]).any(axis=1) & run
        assert not burn0[np.arange(B), r, c][moved].any(), "LLR moved into a burning cell"
        # the LLR never exceeds its speed, escorting or not (Chebyshev bound on its path)
        assert (np.abs(s.resc_pos[:, m] - pre["resc_pos"][:, m]).max(axis=1)[run] <= cfg.llr.speed).all()
    for m in m_hlr:
        assert (np.abs(s.resc_pos[:, m] - pre["resc_pos"][:, m]).max(axis=1)[run] <= cfg.hlr.speed).all()


def _check_evacuees(x: _StepContext) -> None:
    s, pre, run, acc, burn0, burn1, bidx = x.sim.state, x.pre, x.run, x.acc, x.burn0, x.burn1, x.bidx
    terr, alive = x.sim.city.terrain, x.alive
    er, ec = x.er, x.ec
    assert acc[EVACUEE][er, ec].all() and (terr[er, ec] != TYPE_I).all()
    step = np.abs(s.evac_pos - pre["evac_pos"]).max(axis=2)
    assert (step <= 1).all(), "an evacuee moved more than one cell"
    moved = (step > 0) & run[:, None]
    assert not burn0[bidx, er, ec][moved].any(), "an evacuee stepped into fire"
    assert not burn1[bidx, er, ec][alive].any(), "a living evacuee on a burning cell"
    died = (s.mode == outcome.CASUALTY) & (pre["mode"] != outcome.CASUALTY)
    assert burn1[bidx, er, ec][died].all(), "a casualty whose cell does not burn"
    assert ((pre["mode"] != outcome.CASUALTY) | (s.mode == outcome.CASUALTY)).all()
    assert ((pre["mode"] != outcome.SAFE) | (s.mode == outcome.SAFE)).all()
    safe_now = (s.mode == outcome.SAFE) & (pre["mode"] != outcome.SAFE)
    assert (s.evac_pos == s.goal).all(axis=2)[safe_now].all()
    assert ((s.panic >= 0.0) & (s.panic <= 1.0)).all(), "panic outside [0, 1]"
    assert (s.intercepted | ~pre["intercepted"]).all()
    assert (s.intercepted == (s.capture_step >= 0)).all()


def _check_interception(x: _StepContext) -> None:
    s, cfg, pre, res, run, acc, burn0 = x.sim.state, x.sim.config, x.pre, x.res, x.run, x.acc, x.burn0
    N, m_llr = x.sim.N, x.m_llr
    new = x.new
    for b, e in zip(*np.nonzero(new), strict=True):
        assert pre["mode"][b, e] == outcome.SELF and s.capture_step[b, e] == s.t[b]
        e0, e1 = pre["evac_pos"][b, e], s.evac_pos[b, e]
        ok = False
        for m in m_llr:
            l0, l1 = pre["resc_pos"][b, m], s.resc_pos[b, m]
            on_path = np.abs(e0 - l0).max() <= cfg.llr.speed and (
                (e0 == l0).all() or (acc[LLR][tuple(e0)] and not burn0[b][tuple(e0)])
            )
            stepped_on = (e1 == l1).all()
            ok |= bool(on_path or stepped_on)
        assert ok, f"env {b}: interception with no LLR on or through the evacuee's cell"
        assert res.reward[b] >= cfg.reward.c_capture
    no_capture = ~new.any(axis=1) & run
    for m in m_llr:
        # an LLR free throughout the step intercepts a self-evacuating evacuee on its cell (a busy
        # one intercepts nobody: it escorts one evacuee at a time, docs/model.md section 3.3)
        free = (pre["resc_escort"][:, m] < 0) & (s.resc_escort[:, m] < 0)
        same = (s.evac_pos == s.resc_pos[:, m][:, None, :]).all(axis=2) & (s.mode == outcome.SELF) & free[:, None]
        assert not same.any(), "a self-evacuating evacuee shares a free LLR's cell without interception"
        # every LLR escorts at most one evacuee, and every guided evacuee has its escort
        esc = s.resc_escort[:, m]
        assert (s.mode[np.flatnonzero(esc >= 0), esc[esc >= 0]] == outcome.GUIDED).all()
    guided = s.mode == outcome.GUIDED
    escorted = np.zeros_like(guided)
    for m in m_llr:
        b = np.flatnonzero(s.resc_escort[:, m] >= 0)
        assert not escorted[b, s.resc_escort[b, m]].any(), "two LLRs escort one evacuee"
        escorted[b, s.resc_escort[b, m]] = True
    assert (escorted == guided).all(), "a guided evacuee without its escort"
    # l2 <= how far the LLR and the evacuee can close in one step
    shaped_max = cfg.alpha * N * (cfg.reward.c0 + cfg.reward.c1 + cfg.reward.c2 * (cfg.llr.speed + 1) * math.sqrt(2))
    assert (res.reward[no_capture] <= shaped_max + 1e-9).all()


def _check_sightings(x: _StepContext) -> None:
    s, run, view, alive = x.sim.state, x.run, x.view, x.alive
    B, W, N, kinds, terr = x.sim.num_envs, x.sim.W, x.sim.N, x.sim.config.rescuers, x.sim.city.terrain
    er, ec = x.er, x.ec
    for e in range(N):
        cell = er[:, e] * W + ec[:, e]
        t_here = terr[er[:, e], ec[:, e]]
        by_kind = {"hlr": np.zeros(B, dtype=bool), "llr": np.zeros(B, dtype=bool)}
        for m, k in enumerate(kinds):
            kk = HLR if k == "hlr" else LLR
            by_kind[k] |= s.fov[np.arange(B), m, cell] & view[kk][t_here] & alive[:, e]
        np.testing.assert_array_equal(s.seen_hlr[run, e], by_kind["hlr"][run])
        np.testing.assert_array_equal(s.seen_llr[run, e], by_kind["llr"][run])
        np.testing.assert_array_equal(s.in_view[run, e], (by_kind["hlr"] | by_kind["llr"])[run])


def check_obs(sim: Sim) -> None:
    s, M, N = sim.state, sim.M, sim.N
    vec, grid = sim.obs_vector, sim.obs_grid
    assert np.isfinite(vec).all()
    assert grid.max() <= 1
    for m in range(M):
        v = vec[:, 4 * m : 4 * m + 4]
        assert ((v[:, :2] >= 0) & (v[:, :2] <= 1)).all() and (np.abs(v[:, 2:]) <= 1 + 1e-6).all()
        np.testing.assert_allclose(v[:, 0], s.resc_pos[:, m, 0] / (sim.H - 1), atol=1e-6)
        np.testing.assert_array_equal(grid[:, 4 + m].reshape(sim.num_envs, -1), s.fov[:, m])
    for e in range(N):
        v = vec[:, 4 * M + 5 * e : 4 * M + 5 * e + 5]
        hidden = ~s.in_view[:, e]
        assert not v[hidden].any(), "evacuee in the observation while neither rescuer sees it"
        shown = s.in_view[:, e]
        assert (v[shown, 0] == 1).all()
        np.testing.assert_allclose(v[shown, 1], s.evac_pos[shown, e, 0] / (sim.H - 1), atol=1e-6)
        np.testing.assert_allclose(v[shown, 2], s.evac_pos[shown, e, 1] / (sim.W - 1), atol=1e-6)
    t = vec[:, -1]
    assert ((t >= 0) & (t <= 1)).all()
    np.testing.assert_allclose(t, np.minimum(1, s.t / sim.config.max_steps), atol=1e-6)
    np.testing.assert_array_equal(grid[:, 4 + M].reshape(sim.num_envs, -1), s.seen_fire)
    for ch in range(4):
        assert (grid[:, ch] == (sim.city.terrain == ch + 1)).all()


def run_invariants(sim: Sim, steps: int, seed: int) -> dict[str, int]:
    table = TerrainTable()
    acc = table.access_array()[:, sim.city.terrain]
    view = table.view_array()
    rng = np.random.default_rng(seed)
    sim.reset(seed)
    check_obs(sim)
    stats = {"steps": 0, "captures": 0, "safe": 0, "casualties": 0, "truncated": 0, "guided_steps": 0}
    for _ in range(steps):
        pre = {f: getattr(sim.state, f).copy() for f in PRE}
        res = sim.step(actions(sim, rng), auto_reset=False)
        check_step(sim, pre, res, acc, view)
        check_obs(sim)
        s = sim.state
        stats["steps"] += int((~pre["done"]).sum())
        stats["captures"] += int((s.intercepted & ~pre["intercepted"]).sum())
        stats["safe"] += int(((s.mode == outcome.SAFE) & (pre["mode"] != outcome.SAFE)).sum())
        stats["casualties"] += int(((s.mode == outcome.CASUALTY) & (pre["mode"] != outcome.CASUALTY)).sum())
        stats["truncated"] += int(res.truncated.sum())
        stats["guided_steps"] += int((pre["mode"] == outcome.GUIDED).sum())
        done = np.flatnonzero(s.done)
        if len(done):
            sim.reset(rng.integers(0, 2**63, len(done)), done)
            check_obs(sim)
    return stats


def test_invariants_on_the_default_map() -> None:
    sim = Sim(64, config=SimConfig.from_kwargs(fire__p_fire=0.15, max_steps=60))
    stats = run_invariants(sim, 150, seed=0)
    assert stats["steps"] >= 9000
    assert stats["captures"] > 30 and stats["truncated"] > 0 and stats["casualties"] + stats["safe"] > 0, stats


def test_invariants_with_guided_mode_and_eight_neighbour_fire() -> None:
    cfg = SimConfig.from_kwargs(stop_on_capture=False, fire__neighbourhood=8, fire__p_fire=0.08, max_steps=80)
    sim = Sim(48, config=cfg)
    stats = run_invariants(sim, 120, seed=1)
    assert stats["guided_steps"] > 200 and stats["safe"] > 10, stats


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_invariants_on_random_maps(seed: int) -> None:
    H, W = [(19, 23), (32, 28), (12, 40)][seed]
    cfg = SimConfig.from_kwargs(fire__p_fire=0.2, max_steps=50, pair_radius=3.0, fire_radius=3.0)
    sim = Sim(32, map=random_city(H, W, seed), config=cfg)
    stats = run_invariants(sim, 100, seed=seed)
    assert stats["steps"] >= 3000 and stats["captures"] > 5, stats


def test_invariants_with_three_evacuees() -> None:
    cfg = SimConfig.from_kwargs(n_evacuees=3, fire__p_fire=0.12, max_steps=60, pair_radius=2.0)
    sim = Sim(32, config=cfg)
    stats = run_invariants(sim, 120, seed=3)
    assert stats["steps"] >= 3000 and stats["captures"] > 10, stats


def test_three_evacuees_end_only_when_each_is_intercepted_safe_or_dead() -> None:
    sim = Sim(32, config=SimConfig.from_kwargs(n_evacuees=3, max_steps=80))
    rng = np.random.default_rng(5)
    sim.reset(5)
    for _ in range(80):
        pre_mode = sim.state.mode.copy()
        res = sim.step(actions(sim, rng))
        for j, b in enumerate(res.final_index):
            mode = res.final_info["mode"][j]
            if res.terminated[b]:
                assert ((mode == outcome.GUIDED) | (mode == outcome.SAFE) | (mode == outcome.CASUALTY)).all(), mode
            else:
                assert res.truncated[b] and res.final_info["t"][j] == 80
        running = np.setdiff1d(np.arange(32), res.final_index)
        assert ((sim.state.mode[running] == outcome.SELF).any(axis=1)).all()
        assert ((pre_mode[running] == outcome.SELF).any(axis=1)).all()


def test_observation_vector_layout_is_documented_size() -> None:
    for n in (1, 3):
        sim = Sim(2, config=SimConfig(n_evacuees=n))
        assert sim.obs_vector.shape == (2, 4 * 2 + 5 * n + 1)
        assert sim.obs_grid.shape == (2, 4 + 2 + 1, 25, 25)
        assert math.isclose(sim.config.alpha, 0.5)
