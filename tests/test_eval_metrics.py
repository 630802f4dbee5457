"""Evaluation harness (issue 3): metrics on hand-computed episodes, common random numbers,
Env-I..IV draws, policies by name, and the calibration of the panic model."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fireevac.config import SimConfig
from fireevac.core import outcome
from fireevac.core.sim import Sim
from fireevac.eval.metrics import STAT_METRICS, episode_records, json_summary, mean_se, summarize
from fireevac.eval.results import ConditionResult
from fireevac.eval.runner import (
    EvalConfig,
    condition_config,
    evaluate_cell,
    measure_panic_ratio,
    run_condition,
)
from fireevac.eval.scenarios import (
    EvalError,
    effective_radii,
    env_label,
    parse_env,
    scenario_config,
    scenario_overrides,
)
from fireevac.policies import registry
from fireevac.policies.base import NoRescuers, RandomTeam
from fireevac.policies.registry import PolicyError, make_policy, register_checkpoint_loader
from fireevac.world.scenario import access_mask, resolve
from fireevac.world.terrain import EVACUEE

T_MAX, HORIZON = 100, 200


# ----------------------------------------------------------------------------
# mean +- standard error
# ----------------------------------------------------------------------------
def test_mean_se_by_hand() -> None:
    st = mean_se([1, 2, 3, None])
    assert st.n == 3 and st.mean == pytest.approx(2.0)
    assert st.se == pytest.approx(1.0 / math.sqrt(3))  # sample std 1, over sqrt(3)
    assert mean_se([]).to_dict() == {"mean": None, "se": None, "n": 0}
    assert mean_se([None, None]).n == 0
    one = mean_se([4.0])
    assert (one.mean, one.se, one.n) == (4.0, None, 1)
    rate = mean_se([True, False, True, True])
    assert rate.mean == 0.75 and rate.se == pytest.approx(math.sqrt(0.25 / 4))


# ----------------------------------------------------------------------------
# hand-computed episodes
# ----------------------------------------------------------------------------
def _cond(name, steps, mode, capture, safe, first, hazard, views) -> ConditionResult:
    E = len(steps)
    in_view = np.zeros((E, HORIZON + 1), dtype=bool)
    for e, ts in enumerate(views):
        in_view[e, list(ts)] = True
    return ConditionResult(
        condition=name, seeds=np.arange(E, dtype=np.uint64), steps=np.array(steps), outcome=np.zeros(E, np.int8),
        mode=np.array(mode, np.int8), capture_step=np.array(capture), safe_step=np.array(safe),
        first_seen=np.array(first), hazard_time=np.array(hazard), in_view=in_view,
    )  # fmt: skip


S, G, C = outcome.SAFE, outcome.GUIDED, outcome.CASUALTY
Z = outcome.SELF


def _hand_episodes() -> tuple[ConditionResult, ConditionResult, ConditionResult]:
    """Six episodes, each a case of the definitions:
    0 intercepted at 10, safe at 30 (panic 60, rational 25);
    1 not intercepted, safe alone at 40 (panic 40 too: common random numbers), rational 20;
    2 intercepted only at 101 (after T_max: no win), panic casualty at 80, rational 30, never seen in time;
    3 intercepted at 12 then a casualty while guided; panic never safe within the horizon; rational 20;
    4 intercepted at 5, safe at 15; panic 30; the rational evacuee dies (no reference path);
    5 intercepted at 8, safe at 20; panic and rational both 22 (panic cost nothing)."""
    rational = _cond("rational", [25, 20, 30, 20, 44, 22], [S, S, S, S, C, S], [-1] * 6,
                     [25, 20, 30, 20, -1, 22], [-1] * 6, [0, 0, 1, 0, 9, 0], [()] * 6)  # fmt: skip
    panic = _cond("panic", [60, 40, 80, 200, 30, 22], [S, S, C, Z, S, S], [-1] * 6,
                  [60, 40, -1, -1, 30, 22], [-1] * 6, [3, 0, 7, 4, 2, 0], [()] * 6)  # fmt: skip
    rescue = _cond(
        "rescue", [30, 40, 101, 50, 15, 20], [S, S, G, C, S, S], [10, -1, 101, 12, 5, 8],
        [30, 40, -1, -1, 15, 20], [5, 0, 101, 3, 1, 8], [1, 0, 5, 6, 0, 0],
        [range(5, 11), (0, 3), (101,), range(3, 13), range(1, 6), (8,)],
    )  # fmt: skip
    return rational, panic, rescue


def test_episode_records_by_hand() -> None:
    rows = episode_records(*_hand_episodes(), t_max=T_MAX, horizon=HORIZON, meta={"policy": "p", "env": "I"})
    r0, r1, r2, r3, r4, r5 = rows
    assert [r["intercepted"] for r in rows] == [1, 0, 0, 1, 1, 1]
    assert [r["outcome"] for r in rows] == ["intercepted", "safe", "truncated", "intercepted", "intercepted",
                                            "intercepted"]  # fmt: skip
    assert [r["capture_time"] for r in rows] == [10, None, None, 12, 5, 8]
    # first seen and FOV time over the training episode, steps 1..T_end
    assert [r["episode_steps"] for r in rows] == [10, 40, 100, 12, 5, 8]
    assert [r["first_seen"] for r in rows] == [5, 0, None, 3, 1, 8]
    assert r0["fov_time"] == pytest.approx(6 / 10)
    assert r1["fov_time"] == pytest.approx(1 / 40)  # the t = 0 sighting is not a step
    assert r2["fov_time"] is None and r2["seen"] == 0  # seen only after T_max
    assert r3["fov_time"] == pytest.approx(10 / 12)
    assert r4["fov_time"] == pytest.approx(5 / 5)
    assert r5["fov_time"] == pytest.approx(1 / 8)
    # time to safety, fates; not intercepted within T_max -> the panic run's values
    assert [r["t_rational"] for r in rows] == [25, 20, 30, 20, None, 22]
    assert [r["t_panic"] for r in rows] == [60, 40, None, None, 30, 22]
    assert [r["t_rescue"] for r in rows] == [30, 40, None, None, 15, 20]
    assert [r["fate_rescue"] for r in rows] == ["safe", "safe", "casualty", "casualty", "safe", "safe"]
    assert r3["fate_panic"] == "not_safe" and r2["fate_panic"] == "casualty" and r4["fate_rational"] == "casualty"
    assert [r["casualty_rescue"] for r in rows] == [0, 0, 1, 1, 0, 0]
    assert [r["hazard_rescue"] for r in rows] == [1, 0, 7, 6, 0, 0]  # episode 2 from the panic run
    # ratio: never-safe panic counted at the horizon; undefined without a rational time
    assert r0["panic_ratio"] == pytest.approx(60 / 25)
    assert r2["panic_ratio"] == pytest.approx(200 / 30)
    assert r3["panic_ratio"] == pytest.approx(200 / 20)
    assert r4["panic_ratio"] is None
    assert r5["panic_ratio"] == pytest.approx(1.0)
    # percent improvement: intercepted, rational defined, panic slower than rational
    assert r0["percent_improvement"] == pytest.approx((60 - 30) / (60 - 25))
    assert r1["percent_improvement"] is None  # not intercepted
    assert r2["percent_improvement"] is None  # intercepted after T_max only
    assert r3["percent_improvement"] == pytest.approx(0.0)  # (200 - 200) / (200 - 20)
    assert r4["percent_improvement"] is None  # rational never safe
    assert r5["percent_improvement"] is None  # T_panic == T_rational


def test_summary_by_hand() -> None:
    rows = episode_records(*_hand_episodes(), t_max=T_MAX, horizon=HORIZON)
    s = summarize(rows)
    assert s["win_rate"].mean == pytest.approx(4 / 6) and s["win_rate"].n == 6
    assert s["capture_time"].mean == pytest.approx((10 + 12 + 5 + 8) / 4) and s["capture_time"].n == 4
    assert s["first_seen"].mean == pytest.approx((5 + 0 + 3 + 1 + 8) / 5) and s["first_seen"].n == 5
    assert s["fov_time"].n == 5
    assert s["fov_time"].mean == pytest.approx((0.6 + 1 / 40 + 10 / 12 + 1.0 + 1 / 8) / 5)
    assert s["time_to_safety_rational"].mean == pytest.approx((25 + 20 + 30 + 20 + 22) / 5)
    assert s["time_to_safety_panic"].mean == pytest.approx((60 + 40 + 30 + 22) / 4)
    assert s["time_to_safety_rescue"].mean == pytest.approx((30 + 40 + 15 + 20) / 4)
    assert s["time_to_safety_rescue"].n == 4
    pi = [30 / 35, 0.0]
    assert s["percent_improvement"].mean == pytest.approx(np.mean(pi)) and s["percent_improvement"].n == 2
    assert s["percent_improvement"].se == pytest.approx(np.std(pi, ddof=1) / math.sqrt(2))
    assert s["casualty_rate"].mean == pytest.approx(2 / 6)
    assert s["hazard_time"].mean == pytest.approx((1 + 0 + 7 + 6 + 0 + 0) / 6)
    assert s["panic_ratio_median"] == pytest.approx(np.median([60 / 25, 2.0, 200 / 30, 10.0, 1.0]))
    assert (s["never_safe_rational"], s["never_safe_panic"], s["never_safe_rescue"]) == (1, 2, 2)
    obj = json_summary(s, policy="p", env="I", radius=0.0, episodes=6, seed=0)
    assert list(obj) == ["policy", "env", "radius", "episodes", "seed", *STAT_METRICS, "panic_ratio_median"]
    assert all(set(obj[m]) == {"mean", "se", "n"} for m in STAT_METRICS)


def test_undefined_metrics_are_null() -> None:
    """No interception, nobody seen, nobody safe: every conditional metric has n = 0 and mean None."""
    never = _cond("x", [200], [C], [-1], [-1], [-1], [0], [()])
    rows = episode_records(never, never, never, t_max=T_MAX, horizon=HORIZON)
    s = summarize(rows)
    for m in ("capture_time", "first_seen", "fov_time", "time_to_safety_rational", "percent_improvement"):
        assert s[m].to_dict() == {"mean": None, "se": None, "n": 0}
    assert s["win_rate"].mean == 0.0 and s["panic_ratio_median"] is None


def test_records_refuse_conditions_on_different_seeds() -> None:
    a, b, c = _hand_episodes()
    b.seeds = b.seeds + 1
    with pytest.raises(EvalError, match="same seeds"):
        episode_records(a, b, c, t_max=T_MAX, horizon=HORIZON)


# ----------------------------------------------------------------------------
# common random numbers
# ----------------------------------------------------------------------------
def test_same_seed_same_fire_across_the_three_conditions() -> None:
    seeds = np.arange(100, 116, dtype=np.uint64)
    conds = ("rational", "panic", "rescue")
    sims = {c: Sim(len(seeds), config=condition_config(c, SimConfig(), HORIZON)) for c in conds}
    pols = {c: (RandomTeam(s, seed=3) if s.M else NoRescuers(s)) for c, s in sims.items()}
    for s in sims.values():
        s.reset(seeds)
    ref = sims["rational"]
    for c in ("panic", "rescue"):
        assert np.array_equal(sims[c].state.burning, ref.state.burning)
        assert np.array_equal(sims[c].state.evac_pos, ref.state.evac_pos)
        assert np.array_equal(sims[c].state.goal, ref.state.goal)
    compared = 0
    first = np.ones(len(seeds), dtype=bool)
    for _ in range(60):
        alive = ~(sims["rational"].state.done | sims["panic"].state.done | sims["rescue"].state.done)
        for c, s in sims.items():
            s.step(pols[c].act({"vector": s.obs_vector, "grid": s.obs_grid}, first), auto_reset=False)
        first[:] = False
        for c in ("panic", "rescue"):
            assert np.array_equal(sims[c].state.burning[alive], ref.state.burning[alive]), c
        compared += int(alive.sum())
    assert compared > 200


def test_panic_and_rescue_evacuees_coincide_until_interception() -> None:
    # with the v2 rescuer effects off the rescuers cannot touch the evacuee before they intercept
    # it (with them on, until it first sees one: tests/test_evacuee_v2.py)
    cfg = scenario_config("IV", 5, SimConfig.from_kwargs(evacuee__rescuer_calm=0.0, evacuee__rescuer_pull=0.0))
    seeds = np.arange(40, dtype=np.uint64)
    panic = run_condition("panic", condition_config("panic", cfg, HORIZON), "none", seeds, t_max=T_MAX)
    rescue = run_condition("rescue", condition_config("rescue", cfg, HORIZON), "random", seeds, t_max=T_MAX)
    n_cap = n_alone = 0
    for e in range(len(seeds)):
        cap = int(rescue.capture_step[e])
        upto = cap if cap > 0 else min(int(rescue.steps[e]), T_MAX) + 1
        assert np.array_equal(panic.evac_pos[e, :upto], rescue.evac_pos[e, :upto])
        if cap < 0 and rescue.steps[e] <= T_MAX:
            assert rescue.safe_step[e] == panic.safe_step[e] and rescue.mode[e] == panic.mode[e]
            n_alone += 1
        n_cap += cap > 0
    assert n_cap > 0 and n_alone > 0


# ----------------------------------------------------------------------------
# Env-I..IV
# ----------------------------------------------------------------------------
def test_env_names_and_errors() -> None:
    assert [parse_env(x) for x in ("i", "Env-II", "env_iii", "4", " IV ")] == ["I", "II", "III", "IV", "IV"]
    assert scenario_overrides("I", 5) == {"pair_radius": 0.0, "fire_radius": 0.0}
    assert scenario_overrides("II", 5) == {"pair_radius": 5.0, "fire_radius": 0.0}
    assert scenario_overrides("III", 2.5) == {"pair_radius": 0.0, "fire_radius": 2.5}
    assert effective_radii("IV", 3) == (3.0, 3.0) and env_label("II", 5) == "II (5, 0)"
    with pytest.raises(EvalError, match="unknown environment 'V'.*I, II, III, IV"):
        parse_env("V")
    for bad in (-1, float("nan"), float("inf"), "x"):
        with pytest.raises(EvalError, match="radius"):
            scenario_overrides("II", bad)


@pytest.mark.parametrize("env", ["II", "III", "IV"])
def test_draws_lie_within_r_on_allowed_cells(env: str) -> None:
    r = 3.0
    city, scn = resolve("default", "default")
    acc = access_mask(city, SimConfig().terrain, EVACUEE)
    sim = Sim(400, config=scenario_config(env, r))
    sim.reset(np.arange(400) + 7)
    info = sim.info()
    start, goal, fire = info["evacuee_pos"][:, 0], info["safe_zone"][:, 0], info["fire_origin"]
    pairs, origins = scn.pairs, scn.fire_origins
    pair_r, fire_r = effective_radii(env, r)

    def near(cells, centres, rad):
        d = np.hypot(cells[:, None, 0] - centres[None, :, 0], cells[:, None, 1] - centres[None, :, 1])
        return d <= rad + 1e-9

    ok_pair = near(start, pairs[:, :2], pair_r) & near(goal, pairs[:, 2:], pair_r)
    assert ok_pair.any(axis=1).all(), "start and safe zone within r of one Env-I pair"
    assert near(fire, origins, fire_r).any(axis=1).all()
    assert acc[start[:, 0], start[:, 1]].all() and acc[goal[:, 0], goal[:, 1]].all()
    moved_pairs = ~(near(start, pairs[:, :2], 0) & near(goal, pairs[:, 2:], 0)).any(axis=1)
    moved_fire = ~near(fire, origins, 0).any(axis=1)
    for moved, rad in ((moved_pairs, pair_r), (moved_fire, fire_r)):
        assert moved.mean() > 0.5 if rad > 0 else not moved.any()


def test_radius_zero_is_env_i() -> None:
    ec = EvalConfig(episodes=8, seed=3)
    ref = evaluate_cell("random", "I", 0, eval_config=ec)
    for env in ("II", "IV"):
        cell = evaluate_cell("random", env, 0, eval_config=ec)
        strip = [{k: v for k, v in r.items() if k != "env"} for r in cell.records]
        assert strip == [{k: v for k, v in r.items() if k != "env"} for r in ref.records]
        for c in ("rational", "panic", "rescue"):
            assert np.array_equal(cell.results[c].evac_pos, ref.results[c].evac_pos)


# ----------------------------------------------------------------------------
# policies by name
# ----------------------------------------------------------------------------
def test_make_policy_names_paths_and_loaders(tmp_path, monkeypatch) -> None:
    team = Sim(2)
    alone = Sim(2, config=SimConfig.from_kwargs(rescuers=()))
    assert make_policy("random", team).name == "random"
    assert make_policy("scripted", team).name == "scripted"
    assert make_policy("none", alone).name == "none"
    with pytest.raises(ValueError, match="rescuers=\\(\\)"):
        make_policy("none", team)
    with pytest.raises(PolicyError, match="needs rescuers"):
        make_policy("random", alone)
    with pytest.raises(PolicyError, match="not one of scripted, random, none.*was not found"):
        make_policy(str(tmp_path / "missing.pt"), team)
    ckpt = tmp_path / "policy.ckpt"
    ckpt.write_bytes(b"\0")
    monkeypatch.setattr(registry, "_LOADERS", {})
    with pytest.raises(PolicyError, match="no loader for '.ckpt'.*registered formats: none"):
        make_policy(str(ckpt), team)
    with pytest.raises(PolicyError, match="no loader for checkpoint folders"):
        make_policy(str(tmp_path), team)
    with pytest.raises(PolicyError, match="no loader for '.pt'.*fireevac.train.loaders"):
        make_policy("trained", team)  # the shipped policy needs the trainer's loader
    register_checkpoint_loader(".ckpt", lambda path, sim, seed: RandomTeam(sim, seed=seed))
    assert make_policy(str(ckpt), team).name == "random"
    monkeypatch.setattr(registry, "shipped_policy_path", lambda: tmp_path / "gone.pt")
    with pytest.raises(PolicyError, match="shipped trained policy .*gone.pt is missing"):
        make_policy("trained", team)
    with pytest.raises(ValueError, match="must start with"):
        register_checkpoint_loader("pt", lambda path, sim, seed: None)


# ----------------------------------------------------------------------------
# calibration of the human model (issue 3, point 6)
# ----------------------------------------------------------------------------
def test_panic_nearly_doubles_time_to_safety() -> None:
    pr = measure_panic_ratio("I", eval_config=EvalConfig(episodes=1000, batch_size=500, seed=10_000))
    assert 1.5 <= pr.median <= 2.5, pr
    assert pr.never_safe_panic < pr.episodes / 2, "the median must not be a censored value"
