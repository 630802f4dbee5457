"""The scripted rescuer team: valid actions, memory reset on ``first``, no access to
hidden state or to the evaluation environment, a sound belief whose particles take the
core's evacuee step (panic-driven freezing included), and a clear win over random actions on the
same seeds."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fireevac.config import EvacueeConfig, SimConfig
from fireevac.core.evacuee import evacuee_params, freeze_probability, panic_update
from fireevac.core.sim import Sim
from fireevac.eval.scenarios import whole_map_radius
from fireevac.policies.base import RandomTeam, TeamPolicy
from fireevac.policies.scripted import ScriptedConfig, ScriptedTeam, greedy_assign, propagate_particles
from fireevac.world.generate import random_city
from fireevac.world.grid import DC, DCOST, DR, descend, distance_field
from fireevac.world.scenario import Scenario

_HIDDEN = ("state", "scenario", "tables", "params", "fire_model", "info", "obs_vector", "obs_grid", "terrain")
"""What a deployed team cannot read from a Sim: its state and everything derived from the
scenario or the evaluation environment (``tables`` holds the pairs, origins and the cells within
the randomisation radii), and the observation buffers (the team gets observations from ``act``)."""
_EVALUATION = ("pair_radius", "fire_radius")
"""The evaluation environment's settings in ``SimConfig``."""


class _BlindConfig:
    """A SimConfig whose evaluation-environment fields raise."""

    def __init__(self, config: SimConfig):
        self._config = config

    def __getattr__(self, name):
        if name in _EVALUATION:
            raise AssertionError(f"the scripted team read sim.config.{name} (the evaluation environment)")
        return getattr(self._config, name)


class _Blind:
    """A view of a Sim without its hidden state or the evaluation environment: reading one of
    ``_HIDDEN`` or the config's ``_EVALUATION`` fields raises."""

    def __init__(self, sim: Sim):
        self._sim = sim
        self.config = _BlindConfig(sim.config)

    def __getattr__(self, name):
        if name in _HIDDEN:
            raise AssertionError(f"the scripted team read sim.{name} (hidden state or the scenario)")
        return getattr(self._sim, name)


def _obs(sim: Sim) -> dict[str, np.ndarray]:
    return {"vector": sim.obs_vector.copy(), "grid": sim.obs_grid.copy()}


def _rollout(sim: Sim, policy, steps: int):
    """Auto-resetting rollout; returns the (obs, first, action) sequence."""
    first = np.ones(sim.num_envs, dtype=bool)
    record = []
    for _ in range(steps):
        obs = _obs(sim)
        a = policy.act(obs, first)
        record.append((obs, first.copy(), a.copy()))
        res = sim.step(a)
        first = np.zeros(sim.num_envs, dtype=bool)
        first[res.final_index] = True
    return record


def _win_rate(policy_factory, seeds: np.ndarray) -> float:
    sim = Sim(len(seeds))
    policy = policy_factory(sim)
    sim.reset(seeds=seeds)
    first = np.ones(len(seeds), dtype=bool)
    outcome = np.zeros(len(seeds), dtype=np.int64)
    while not sim.state.done.all():
        res = sim.step(policy.act(_obs(sim), first), auto_reset=False)
        first[:] = False
        if len(res.final_index):
            outcome[res.final_index] = res.final_info["outcome"]
    return float(np.mean(outcome == 1))  # OUTCOME_NAMES[1] == "intercepted"


def test_protocol_and_unsupported_teams():
    sim = Sim(2)
    team = ScriptedTeam(sim)
    assert isinstance(team, TeamPolicy) and team.name == "scripted"
    with pytest.raises(ValueError, match="rescuers"):
        ScriptedTeam(Sim(1, config=SimConfig(rescuers=())))
    with pytest.raises(ValueError, match="particles"):
        ScriptedTeam(sim, ScriptedConfig(particles=0))
    sim.reset(seeds=0)
    with pytest.raises(ValueError, match="batch"):
        team.act({"vector": sim.obs_vector[:1], "grid": sim.obs_grid[:1]}, np.ones(1, dtype=bool))


def test_actions_finite_and_inside_bounds():
    sim = Sim(16, config=SimConfig(pair_radius=5.0, fire_radius=5.0))
    team = ScriptedTeam(_Blind(sim))
    sim.reset(seeds=100)
    for _, _, a in _rollout(sim, team, 300):
        assert a.shape == (16, sim.action_size) and a.dtype == np.float32
        assert np.isfinite(a).all()
        assert (a >= sim.action_low).all() and (a <= sim.action_high).all()


def test_actions_depend_only_on_observations():
    """Replaying the recorded (obs, first) sequence to a fresh team built from
    a state-less view of the sim reproduces every action."""
    sim = Sim(8)
    sim.reset(seeds=200)
    record = _rollout(sim, ScriptedTeam(sim), 120)
    assert any(f.any() for _, f, _ in record[1:]), "the rollout should cross episode boundaries"
    replay = ScriptedTeam(_Blind(sim))
    for obs, first, a in record:
        np.testing.assert_array_equal(replay.act(obs, first), a)


def test_batch_invariance():
    """An env's actions are the same alone or inside a batch."""
    seeds = np.array([11, 12, 13])
    sim = Sim(3)
    sim.reset(seeds=seeds)
    batch = np.stack([a for _, _, a in _rollout(sim, ScriptedTeam(sim), 40)])
    for i, s in enumerate(seeds):
        one = Sim(1)
        one.reset(seeds=np.array([s]))
        alone = np.stack([a for _, _, a in _rollout(one, ScriptedTeam(one), 40)])
        np.testing.assert_array_equal(alone[:, 0], batch[:, i])


def test_memory_resets_on_first():
    """After ``first``, a team that played another episode acts exactly like a
    fresh one; and its step counter and sightings are cleared."""
    sim = Sim(4)
    sim.reset(seeds=300)
    used = ScriptedTeam(sim)
    _rollout(sim, used, 35)
    assert (used.t > 0).any()
    sim.reset(seeds=400)
    fresh = ScriptedTeam(sim)
    first = np.ones(4, dtype=bool)
    for step in range(30):
        obs = _obs(sim)
        a = used.act(obs, first)
        b = fresh.act(obs, first)
        if step == 0:
            assert (used.t == 0).all()
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(used.possible, fresh.possible)
        np.testing.assert_array_equal(used.p_cell, fresh.p_cell)
        res = sim.step(a)
        first = np.zeros(4, dtype=bool)
        first[res.final_index] = True


def test_blind_view_refuses_hidden_reads():
    """The wrapper the tests build the team on does refuse what it must."""
    blind = _Blind(Sim(1))
    for name in _HIDDEN:
        with pytest.raises(AssertionError, match=name):
            getattr(blind, name)
    for name in _EVALUATION:
        with pytest.raises(AssertionError, match=name):
            getattr(blind.config, name)
    assert blind.config.evacuee == EvacueeConfig() and blind.city is blind._sim.city


def test_actions_ignore_the_evaluation_environment():
    """Spec section 6, v2: for the same observation stream the team acts
    identically whatever randomisation radii (0, 5, 10, the whole map) or scenario (other pairs
    and fire origins) the Sim it is built on is configured with."""
    B = 4
    source = Sim(B, config=SimConfig(pair_radius=5.0, fire_radius=5.0))  # Env-IV, r = 5
    source.reset(seeds=700)
    record = _rollout(source, ScriptedTeam(source), 70)
    assert any(f.any() for _, f, _ in record[1:]), "the rollout should cross episode boundaries"
    H, W = source.H, source.W
    scn = source.scenario
    other = Scenario(scn.fire_origins[:1], scn.pairs[::7].copy(), dict(scn.rescuer_starts))
    whole = whole_map_radius((H, W))  # r = all
    sims = [Sim(B, config=SimConfig(pair_radius=p, fire_radius=f)) for p, f in
            [(0.0, 0.0), (5.0, 0.0), (0.0, 5.0), (10.0, 10.0), (whole, whole)]]  # fmt: skip
    sims.append(Sim(B, scenario=other, config=SimConfig(pair_radius=2.0)))
    teams = [ScriptedTeam(s) for s in sims]
    for step, (obs, first, _) in enumerate(record):
        actions = [team.act(obs, first) for team in teams]
        for i, a in enumerate(actions[1:], start=1):
            np.testing.assert_array_equal(a, actions[0], err_msg=f"team {i}, step {step}")


def test_belief_never_excludes_the_evacuee():
    """In the training distribution (Env-I) the set of cells the evacuee can be
    in (from what the rescuers saw) always holds its true cell, and no particle
    sits on a cell a rescuer looked at without seeing it."""
    sim = Sim(16)
    team = ScriptedTeam(sim)
    sim.reset(seeds=500)
    first = np.ones(16, dtype=bool)
    H, W = sim.H, sim.W
    obs_layout = sim.layout.obs
    looked_at_all = 0
    for _ in range(80):
        obs = _obs(sim)
        a = team.act(obs, first)
        ev = sim.info()["evacuee_pos"][:, 0]
        cell = ev[:, 0] * W + ev[:, 1]
        assert team.possible[np.arange(16), cell].all()
        assert team.possible[np.arange(16)[:, None], team.p_cell].all()
        # cells a rescuer could detect the evacuee in this step hold no particle unless it was seen
        fov = obs["grid"][:, obs_layout.fov_channels].reshape(16, -1, H * W).astype(bool)
        looked = (fov[:, 0] & team.view_hlr) | (fov[:, 1] & team.view_llr)
        unseen = np.flatnonzero(obs["vector"][:, obs_layout.evacuee_index(0, "visible")] == 0)
        assert not looked[unseen[:, None], team.p_cell[unseen]].any()
        looked_at_all += int(looked[unseen].sum())
        res = sim.step(a)
        first = np.zeros(16, dtype=bool)
        first[res.final_index] = True
    assert looked_at_all > 0


def test_beats_random_on_the_same_seeds():
    """64 seeded episodes on the default map: the scripted team intercepts far
    more often than random actions (measured about 0.97 against 0.2)."""
    seeds = np.arange(2000, 2064)
    scripted = _win_rate(lambda s: ScriptedTeam(s), seeds)
    random = _win_rate(lambda s: RandomTeam(s, seed=0), seeds)
    assert scripted >= 0.75, (scripted, random)
    assert scripted - random >= 0.4, (scripted, random)


@pytest.mark.parametrize("city", [None, random_city(19, 23, seed=4)], ids=["default", "random-19x23-s4"])
def test_vopt_table_follows_the_evacuees_descent(city):
    """The particles' v_opt toward every candidate safe zone is the first step of the evacuee's
    own rule, ``grid.descend`` down the zone's distance field (ties to the lowest direction
    index), on every cell; 0 without a path and on the zone itself."""
    sim = Sim(1) if city is None else Sim(1, map=city)
    team = ScriptedTeam(sim)
    H, W, n = team.H, team.W, team.n
    acc = np.ascontiguousarray(team.acc_evac)
    dist = np.zeros(n)
    keys, vals = np.zeros(8 * n + 8), np.zeros(8 * n + 8, dtype=np.int64)
    assert len(team.goals) > 1
    for g, goal in enumerate(team.goals):
        distance_field(acc, H, W, goal // W, goal % W, dist, keys, vals)
        want_x, want_y = np.zeros(n, dtype=np.float32), np.zeros(n, dtype=np.float32)
        for i in np.flatnonzero(np.isfinite(dist)):
            k = descend(acc, H, W, dist, i // W, i % W)
            if i != goal and k >= 0:
                want_x[i], want_y[i] = DC[k] / DCOST[k], -DR[k] / DCOST[k]
        np.testing.assert_array_equal(team.vopt_x[g], want_x, err_msg=f"goal {goal}")
        np.testing.assert_array_equal(team.vopt_y[g], want_y, err_msg=f"goal {goal}")


def _propagate_one_cell(P, panic, u, *, freeze_panic=1.0, freeze_exponent=1.0, freeze_max=1.0):
    """``propagate_particles`` for P particles on the centre of an open 9x9 map whose v_opt and
    herd heading both point east (so a particle steps east unless frozen), with d1 = 0.25,
    d2 = d4 = 0.2 and no fire.  Returns (new cell, new panic) and the centre cell."""
    H = W = 9
    n, c0 = H * W, 4 * W + 4
    ev = EvacueeConfig(herd_turn_std=0.0, d2_mean=0.2, d2_std=0.0, d4_mean=0.2, d4_std=0.0, freeze_speed=0.3,
                       freeze_panic=freeze_panic, freeze_exponent=freeze_exponent, freeze_max=freeze_max,
                       max_turn=math.pi / 2)  # fmt: skip
    z = np.zeros((1, 3 * P))
    cell, goal = np.full((1, P), c0, dtype=np.int64), np.zeros((1, P), dtype=np.int64)
    herd = np.zeros((1, P))
    no_fire = np.zeros((1, n), dtype=np.bool_)
    ox, oy = np.ones((1, n), dtype=np.float32), np.zeros((1, n), dtype=np.float32)
    d1 = np.full((1, n), 0.25, dtype=np.float32)
    out = np.empty_like(cell), np.empty_like(herd), np.empty_like(herd)
    noise = z, np.asarray(u, dtype=np.float64).reshape(1, P)
    propagate_particles(evacuee_params(ev, H, W), cell, goal, herd, np.asarray(panic, dtype=np.float64).reshape(1, P),
                        noise, no_fire, no_fire, np.ones(n, dtype=np.bool_), (ox, oy), d1, H, W, out)  # fmt: skip
    return out[0][0], out[2][0], c0


def test_particles_freeze_with_the_cores_panic_rule():
    """Spec section 3, v2: a particle freezes exactly when its uniform falls below
    ``evacuee.freeze_probability`` of its updated panic, and otherwise steps as before;
    ``freeze_panic = 1`` (freezing off) ignores the uniforms."""
    P = 400
    rng = np.random.default_rng(0)
    panic, u = rng.uniform(0, 1, P), rng.uniform(0, 1, P)
    for fp, fe, fm in [(0.25, 1.0, 1.0), (0.4, 2.0, 1.0), (0.0, 0.5, 0.45)]:
        cell, gamma, c0 = _propagate_one_cell(P, panic, u, freeze_panic=fp, freeze_exponent=fe, freeze_max=fm)
        np.testing.assert_array_equal(gamma, [panic_update(g, 0.25, 0.2, 0.0, 0.2, 0.0) for g in panic])
        frozen = u < np.array([freeze_probability(g, fp, fe, fm) for g in gamma])
        assert 0 < frozen.sum() < P
        np.testing.assert_array_equal(cell, np.where(frozen, c0, c0 + 1))
    cell, _, c0 = _propagate_one_cell(P, panic, u, freeze_panic=1.0)
    np.testing.assert_array_equal(cell, np.full(P, c0 + 1))


def test_team_particles_freeze_as_configured():
    """The team's belief takes its freezing from the evacuee config: with a freezing
    probability of about 1 at any panic almost no particle moves in the one-step prediction;
    with freezing off most do."""
    moved = {}
    for name, kw in {"always": dict(freeze_panic=0.0, freeze_max=1.0, freeze_exponent=1e-9),
                     "off": dict(freeze_panic=1.0)}.items():  # fmt: skip
        sim = Sim(4, config=SimConfig.from_kwargs(**{f"evacuee__{k}": v for k, v in kw.items()}))
        team = ScriptedTeam(sim)
        sim.reset(seeds=800)
        team.act(_obs(sim), np.ones(4, dtype=bool))
        moved[name] = float(np.mean(team.n_cell != team.p_cell))
    assert moved["always"] < 0.01 and moved["off"] > 0.3, moved


# ----------------------------------------------------------------------------
# any team and crowd
# ----------------------------------------------------------------------------
_CROWD = SimConfig(rescuers=("hlr", "llr", "hlr", "llr", "llr"), n_evacuees=5)
"""A mixed team (kinds interleaved) and a crowd."""


def test_any_team_and_crowd_acts_within_bounds_from_observations_only():
    """A mixed team with a crowd: finite actions inside the bounds; replaying the recorded
    observations to a team built on the blind view (no hidden state, no evaluation environment)
    reproduces every action; an env alone acts as inside the batch."""
    sim = Sim(3, config=_CROWD)
    sim.reset(seeds=900)
    record = _rollout(sim, ScriptedTeam(sim), 110)
    assert any(f.any() for _, f, _ in record[1:]), "the rollout should cross episode boundaries"
    for _, _, a in record:
        assert a.shape == (3, sim.action_size) and np.isfinite(a).all()
        assert (a >= sim.action_low).all() and (a <= sim.action_high).all()
    replay = ScriptedTeam(_Blind(sim))
    for obs, first, a in record:
        np.testing.assert_array_equal(replay.act(obs, first), a)
    one = Sim(1, config=_CROWD)
    one.reset(seeds=np.array([901]))
    alone = np.stack([a for _, _, a in _rollout(one, ScriptedTeam(one), 40)])
    np.testing.assert_array_equal(alone[:, 0], np.stack([a for _, _, a in record[:40]])[:, 1])


def test_crowd_beliefs_never_exclude_their_evacuees():
    """One belief per evacuee, from observations only: in Env-I every evacuee's true cell stays
    possible in its own track while it is still out (self-evacuating)."""
    sim = Sim(4, config=SimConfig(rescuers=("hlr", "llr", "llr"), n_evacuees=6))
    team = ScriptedTeam(sim)
    sim.reset(seeds=950)
    first = np.ones(4, dtype=bool)
    W = sim.W
    assert team.possible.shape == (4 * 6, sim.H * W) and team.p_cell.shape == (24, team.cfg.crowd_particles)
    for _ in range(60):
        a = team.act(_obs(sim), first)
        info = sim.info()
        cell = (info["evacuee_pos"][..., 0] * W + info["evacuee_pos"][..., 1]).ravel()
        out = (info["mode"] == 0).ravel()  # SELF
        assert team.possible[np.flatnonzero(out), cell[out]].all()
        res = sim.step(a)
        first = np.zeros(4, dtype=bool)
        first[res.final_index] = True


def test_greedy_assignment_on_path_length():
    """The closest (LLR, evacuee) pair first, each at most once; busy LLRs and closed evacuees
    are skipped; unreachable pairs (inf) are matched last."""
    inf = np.inf
    cost = np.array([[[5.0, 1.0, 9.0], [2.0, 3.0, 4.0], [inf, inf, inf]]])
    out = np.empty((1, 3), dtype=np.int64)
    greedy_assign(cost, np.ones((1, 3), bool), np.ones((1, 3), bool), out)
    assert out.tolist() == [[1, 0, 2]]
    greedy_assign(cost, np.array([[True, False, True]]), np.array([[True, True, False]]), out)
    assert out.tolist() == [[1, -1, 0]]
    greedy_assign(cost, np.ones((1, 3), bool), np.zeros((1, 3), bool), out)
    assert out.tolist() == [[-1, -1, -1]]


def test_llrs_chase_different_evacuees_and_escorts_are_known():
    """With several evacuees in view, free LLRs chase different ones; an evacuee the team saw
    intercepted is counted as rescued, and the LLR believed to escort it is the core's escort."""
    sim = Sim(8, config=SimConfig(rescuers=("hlr", "llr", "llr", "llr"), n_evacuees=8))
    team = ScriptedTeam(sim)
    sim.reset(seeds=1200)
    first = np.ones(8, dtype=bool)
    most, agree, disagree, wrong, counted = 0, 0, 0, 0, 0
    for _ in range(100):
        a = team.act(_obs(sim), first)
        chasing = (team.last_llr_mode == 1) | (team.last_llr_mode == 2)
        most = max(most, int(chasing.sum(1).max()))
        info = sim.info()
        # the evacuees the team counts as rescued were intercepted: the observation says nothing of
        # which LLR escorts whom, so the team infers it (a busy LLR intercepts nobody), and when an
        # escorted evacuee leaves its escort's view for a step the team believes that LLR free
        wrong += int((team.rescued & ~info["intercepted"]).sum())
        counted += int(team.rescued.sum())
        for b, j in zip(*np.nonzero(team.escort >= 0), strict=True):
            core = sim.state.resc_escort[b, team.llr_ids[j]]
            if core >= 0:
                agree += int(core == team.escort[b, j])
                disagree += int(core != team.escort[b, j])
        sim.step(a, auto_reset=False)
        first[:] = False
        if sim.state.done.all():
            break
    assert most >= 2 and agree > 0 and agree >= 3 * disagree, (most, agree, disagree)
    assert counted > 100 and wrong <= 0.05 * counted, (wrong, counted)  # measured: 48 of 1,525


@pytest.mark.slow
def test_more_llrs_rescue_more_of_a_crowd():
    """With 16 evacuees on the same seeds, four LLRs intercept a larger share
    than one (measured in docs/evaluation.md)."""
    from fireevac.eval.metrics import crowd_summary
    from fireevac.eval.runner import condition_config, run_condition

    seeds = np.arange(0, 12)
    share = {}
    for k in (1, 4):
        cfg = condition_config("rescue", SimConfig(rescuers=("hlr",) + ("llr",) * k, n_evacuees=16), 200)
        share[k] = crowd_summary(run_condition("rescue", cfg, "scripted", seeds, batch_size=12), t_max=100)
    assert share[4]["rescued_share"].mean > share[1]["rescued_share"].mean + 0.1, share
