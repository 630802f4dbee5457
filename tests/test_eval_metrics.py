"""Evaluation harness (spec section 6): metrics on hand-computed episodes, common random numbers,
Env-I..IV draws, policies by name, and the calibration of the panic model."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fireevac.config import ConfigError, SimConfig
from fireevac.core import outcome
from fireevac.core.sim import Sim
from fireevac.eval.metrics import (
    JSON_EXTRAS,
    LOSS_METRICS,
    STAT_METRICS,
    crowd_shares,
    episode_records,
    json_summary,
    loss_shares,
    mean_se,
    ratio_of_means,
    summarize,
)
from fireevac.eval.results import ConditionResult
from fireevac.eval.runner import (
    EvalConfig,
    condition_config,
    evaluate_cell,
    measure_panic_ratio,
    run_condition,
)
from fireevac.eval.scenarios import (
    RADIUS_ALL,
    EvalError,
    check_radius,
    effective_radii,
    env_label,
    expand_all_radii,
    format_radius,
    parse_env,
    scenario_config,
    scenario_overrides,
    whole_map_radius,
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
    """Nine episodes, each a case of the definitions:
    0 intercepted at 10, safe at 30 (panic 60, rational 25);
    1 not intercepted, safe alone at 40 (panic 40 too: common random numbers), rational 20;
    2 intercepted only at 101 (after T_max: no win), panic casualty at 80, rational 30, never seen in time;
    3 intercepted at 12 then a casualty while guided; panic never safe (alive at the horizon); rational 20;
    4 intercepted at 5, safe at 15; panic 30; the rational evacuee dies (no reference path);
    5 intercepted at 8, safe at 20; panic and rational both 22 (panic cost nothing);
    6 intercepted at 9, dies guided at 40; the panicking evacuee dies too (at 70); rational 18;
    7 intercepted at 20, still guided at the horizon (never safe); panic 90, rational 30;
    8 intercepted at 6, safe at 28; panic 40, rational 20."""
    rational = _cond("rational", [25, 20, 30, 20, 44, 22, 18, 30, 20], [S, S, S, S, C, S, S, S, S], [-1] * 9,
                     [25, 20, 30, 20, -1, 22, 18, 30, 20], [-1] * 9, [0, 0, 1, 0, 9, 0, 0, 0, 0],
                     [()] * 9)  # fmt: skip
    panic = _cond("panic", [60, 40, 80, 200, 30, 22, 70, 90, 40], [S, S, C, Z, S, S, C, S, S], [-1] * 9,
                  [60, 40, -1, -1, 30, 22, -1, 90, 40], [-1] * 9, [3, 0, 7, 4, 2, 0, 12, 1, 2],
                  [()] * 9)  # fmt: skip
    rescue = _cond(
        "rescue", [30, 40, 101, 50, 15, 20, 40, 200, 28], [S, S, G, C, S, S, C, G, S],
        [10, -1, 101, 12, 5, 8, 9, 20, 6], [30, 40, -1, -1, 15, 20, -1, -1, 28], [5, 0, 101, 3, 1, 8, 2, 4, 0],
        [1, 0, 5, 6, 0, 0, 10, 3, 0],
        [range(5, 11), (0, 3), (101,), range(3, 13), range(1, 6), (8,), range(2, 10), (4, 20), range(0, 7)],
    )  # fmt: skip
    return rational, panic, rescue


def test_episode_records_by_hand() -> None:
    rows = episode_records(*_hand_episodes(), t_max=T_MAX, meta={"policy": "p", "env": "I"})
    r0, r1, r2, r3, r4, r5, r6, r7, r8 = rows
    assert [r["intercepted"] for r in rows] == [1, 0, 0, 1, 1, 1, 1, 1, 1]
    assert [r["outcome"] for r in rows] == ["safe" if i == 1 else "truncated" if i == 2 else "intercepted"
                                            for i in range(9)]  # fmt: skip
    assert [r["capture_time"] for r in rows] == [10, None, None, 12, 5, 8, 9, 20, 6]
    # first seen and FOV time over the training episode, steps 1..T_end
    assert [r["episode_steps"] for r in rows] == [10, 40, 100, 12, 5, 8, 9, 20, 6]
    assert [r["first_seen"] for r in rows] == [5, 0, None, 3, 1, 8, 2, 4, 0]
    assert r0["fov_time"] == pytest.approx(6 / 10)
    assert r1["fov_time"] == pytest.approx(1 / 40)  # the t = 0 sighting is not a step
    assert r2["fov_time"] is None and r2["seen"] == 0  # seen only after T_max
    assert r3["fov_time"] == pytest.approx(10 / 12)
    assert r4["fov_time"] == pytest.approx(5 / 5)
    assert r5["fov_time"] == pytest.approx(1 / 8)
    assert (r6["fov_time"], r7["fov_time"], r8["fov_time"]) == pytest.approx((8 / 9, 2 / 20, 6 / 6))
    # time to safety, fates: the rescue run's in every episode (episode 2, intercepted after T_max,
    # is still guided at the end of its run: not safe, where the panic run's evacuee died)
    assert [r["t_rational"] for r in rows] == [25, 20, 30, 20, None, 22, 18, 30, 20]
    assert [r["t_panic"] for r in rows] == [60, 40, None, None, 30, 22, None, 90, 40]
    assert [r["t_rescue"] for r in rows] == [30, 40, None, None, 15, 20, None, None, 28]
    assert [r["fate_rescue"] for r in rows] == ["safe", "safe", "not_safe", "casualty", "safe", "safe", "casualty",
                                                "not_safe", "safe"]  # fmt: skip
    assert r3["fate_panic"] == "not_safe" and r2["fate_panic"] == "casualty" and r4["fate_rational"] == "casualty"
    assert [r["casualty_rescue"] for r in rows] == [0, 0, 0, 1, 0, 0, 1, 0, 0]
    assert [r["never_safe_panic"] for r in rows] == [0, 0, 1, 1, 0, 0, 1, 0, 0]
    assert [r["hazard_rescue"] for r in rows] == [1, 0, 5, 6, 0, 0, 10, 3, 0]
    # per-episode ratio: only where both the rational and the panicking evacuee reach safety
    assert [r["panic_ratio"] for r in rows] == pytest.approx([60 / 25, 2.0, None, None, None, 1.0, None, 3.0, 2.0])
    # percent improvement: intercepted, safe in all three conditions, panic slower than rational
    assert r0["percent_improvement"] == pytest.approx((60 - 30) / (60 - 25))
    assert r8["percent_improvement"] == pytest.approx((40 - 28) / (40 - 20))
    assert r1["percent_improvement"] is None  # not intercepted
    assert r2["percent_improvement"] is None  # intercepted after T_max only
    assert r3["percent_improvement"] is None  # panic and guided evacuee never safe (v1 counted 200: 0 %)
    assert r4["percent_improvement"] is None  # rational never safe
    assert r5["percent_improvement"] is None  # T_panic == T_rational
    assert r6["percent_improvement"] is None  # died guided
    assert r7["percent_improvement"] is None  # guided but never safe (v1 counted 200: -183 %)
    # guidance: over intercepted episodes only
    assert [r["guided_never_safe"] for r in rows] == [0, None, None, 1, 0, 0, 1, 1, 0]
    assert [r["guided_casualty"] for r in rows] == [0, None, None, 1, 0, 0, 1, 0, 0]
    assert [r["guided_harm"] for r in rows] == [0, None, None, 1, 0, 0, 0, 0, 0]  # 6 dies unaided too


def test_ratio_of_means_by_hand_and_against_the_covariance_form() -> None:
    st = ratio_of_means([2, 4], [1, 3])
    assert (st.mean, st.se, st.n) == (pytest.approx(1.5), pytest.approx(0.25), 2)  # residuals +-0.5, ybar 2
    rng = np.random.default_rng(5)
    y = rng.uniform(10, 40, 60)
    x = 1.8 * y + rng.normal(0, 6, 60)
    st = ratio_of_means(x, y)
    r = x.mean() / y.mean()
    c = np.cov(x, y, ddof=1)
    assert st.mean == pytest.approx(r) and st.n == 60
    assert st.se == pytest.approx(math.sqrt((c[0, 0] - 2 * r * c[0, 1] + r * r * c[1, 1]) / 60) / y.mean())
    # the delta method against the spread of the ratio over resampled episodes
    idx = rng.integers(0, 60, size=(4000, 60))
    boot = x[idx].mean(axis=1) / y[idx].mean(axis=1)
    assert st.se == pytest.approx(boot.std(), rel=0.1)
    assert ratio_of_means([3.0], [2.0]).to_dict() == {"mean": 1.5, "se": None, "n": 1}
    assert ratio_of_means([], []).to_dict() == {"mean": None, "se": None, "n": 0}
    with pytest.raises(ValueError, match="paired"):
        ratio_of_means([1, 2], [1])


def test_summary_by_hand() -> None:
    rows = episode_records(*_hand_episodes(), t_max=T_MAX)
    s = summarize(rows)
    assert s["win_rate"].mean == pytest.approx(7 / 9) and s["win_rate"].n == 9
    caps = [10, 12, 5, 8, 9, 20, 6]
    assert s["capture_time"].mean == pytest.approx(np.mean(caps)) and s["capture_time"].n == 7
    assert s["first_seen"].mean == pytest.approx(np.mean([5, 0, 3, 1, 8, 2, 4, 0])) and s["first_seen"].n == 8
    assert s["fov_time"].n == 8
    fov = [0.6, 1 / 40, 10 / 12, 1.0, 1 / 8, 8 / 9, 2 / 20, 1.0]
    assert s["fov_time"].mean == pytest.approx(np.mean(fov))
    assert s["time_to_safety_rational"].mean == pytest.approx(np.mean([25, 20, 30, 20, 22, 18, 30, 20]))
    assert s["time_to_safety_panic"].mean == pytest.approx(np.mean([60, 40, 30, 22, 90, 40]))
    assert s["time_to_safety_rescue"].mean == pytest.approx(np.mean([30, 40, 15, 20, 28]))
    assert s["time_to_safety_rescue"].n == 5
    # Q1: ratio of the mean times over the five episodes safe in both (0, 1, 5, 7, 8)
    tp, tr = np.array([60, 40, 22, 90, 40.0]), np.array([25, 20, 22, 30, 20.0])
    ratio = tp.mean() / tr.mean()
    assert s["panic_ratio"].mean == pytest.approx(252 / 117) == ratio and s["panic_ratio"].n == 5
    se = math.sqrt(((tp - ratio * tr) ** 2).sum() / (5 * 4)) / tr.mean()
    assert s["panic_ratio"].se == pytest.approx(se)
    assert s["panic_ratio_median"] == pytest.approx(2.0)  # median of 2.4, 2, 1, 3, 2: beside, not instead
    assert s["panic_never_safe"].mean == pytest.approx(3 / 9) and s["panic_never_safe"].n == 9  # 2, 3, 6
    assert s["panic_never_safe"].se == pytest.approx(np.std([1, 1, 1, 0, 0, 0, 0, 0, 0], ddof=1) / 3)
    assert s["panic_casualty"].mean == pytest.approx(2 / 9)  # 2 and 6; 3 is alive at the horizon
    assert s["panic_stranded"].mean == pytest.approx(1 / 9)
    assert s["rational_casualty"].mean == pytest.approx(1 / 9) and s["rational_casualty"].n == 9
    assert s["rescue_casualty"].mean == pytest.approx(2 / 9)  # 3, 6 (2 is still guided at the end of its run)
    # percent improvement: episodes 0 and 8 only
    pi = [30 / 35, 12 / 20]
    assert s["percent_improvement"].mean == pytest.approx(np.mean(pi)) and s["percent_improvement"].n == 2
    assert s["percent_improvement"].se == pytest.approx(np.std(pi, ddof=1) / math.sqrt(2))
    assert s["percent_improvement_median"] == pytest.approx(np.median(pi))
    # guidance, over the 7 intercepted episodes
    assert (s["guided_never_safe"].mean, s["guided_never_safe"].n) == (pytest.approx(3 / 7), 7)  # 3, 6, 7
    assert (s["guided_casualty"].mean, s["guided_casualty"].n) == (pytest.approx(2 / 7), 7)  # 3, 6
    assert (s["guided_harm"].mean, s["guided_harm"].n) == (pytest.approx(1 / 7), 7)  # 3
    assert s["hazard_time"].mean == pytest.approx(np.mean([1, 0, 5, 6, 0, 0, 10, 3, 0]))
    assert (s["never_safe_rational"], s["never_safe_panic"], s["never_safe_rescue"]) == (1, 3, 4)
    assert (s["intercepted"], s["episodes"]) == (7, 9)
    obj = json_summary(s, policy="p", env="I", radius=0.0, episodes=9, seed=0)
    assert list(obj) == ["policy", "env", "radius", "episodes", "seed", *STAT_METRICS, *JSON_EXTRAS]
    assert {"panic_ratio", "panic_never_safe", "panic_casualty", "rational_casualty", "rescue_casualty",
            "guided_never_safe", "guided_casualty", "guided_harm"} <= set(STAT_METRICS)  # fmt: skip
    assert all(set(obj[m]) == {"mean", "se", "n"} for m in STAT_METRICS)
    assert obj["panic_ratio"] == {"mean": pytest.approx(ratio), "se": pytest.approx(se), "n": 5}
    assert obj["panic_ratio_median"] == pytest.approx(2.0)
    assert json_summary(s, policy="p", env="IV", radius=RADIUS_ALL, episodes=9, seed=0)["radius"] == "all"


def test_the_lost_evacuees_are_split_into_unseen_dead_and_safe_first_by_hand() -> None:
    """The nine hand episodes (1: safe alone, seen at 0; 2: caught and seen only after T_max) and two
    more lost ones: 9 dies never seen, 10 dies after it was seen at 50."""
    *_, rescue = _hand_episodes()
    more = _cond("rescue", [60, 70], [C, C], [-1, -1], [-1, -1], [-1, 50], [3, 4], [(), (50,)])
    both = ConditionResult(**{k: np.concatenate([getattr(rescue, k), getattr(more, k)])
                              for k in ("seeds", "steps", "outcome", "mode", "capture_step", "safe_step",
                                        "first_seen", "hazard_time", "in_view")}, condition="rescue")  # fmt: skip
    got = loss_shares(both, t_max=T_MAX)
    assert list(got) == list(LOSS_METRICS)
    assert got["lost_share"].tolist() == [0, 1, 1, 0, 0, 0, 0, 0, 0, 1, 1]
    assert got["lost_share"].tolist() == (1 - crowd_shares(both, t_max=T_MAX)["rescued_share"]).tolist()
    assert got["lost_unseen_share"].tolist() == [0, 0, 1, 0, 0, 0, 0, 0, 0, 1, 0]
    assert got["lost_died_share"].tolist() == [0, 0, 0, 0, 0, 0, 0, 0, 0, 1, 1]  # 3 and 6 died after a rescue
    assert got["lost_safe_share"].tolist() == [0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0]  # 0, 4, 5, 8: safe but rescued


def test_undefined_metrics_are_null() -> None:
    """No interception, nobody seen, nobody safe: every conditional metric has n = 0 and mean None."""
    never = _cond("x", [200], [C], [-1], [-1], [-1], [0], [()])
    rows = episode_records(never, never, never, t_max=T_MAX)
    s = summarize(rows)
    for m in ("capture_time", "first_seen", "fov_time", "time_to_safety_rational", "percent_improvement",
              "panic_ratio", "guided_never_safe", "guided_casualty", "guided_harm"):  # fmt: skip
        assert s[m].to_dict() == {"mean": None, "se": None, "n": 0}, m
    assert s["win_rate"].mean == 0.0 and s["panic_ratio_median"] is None
    assert s["panic_casualty"].to_dict() == {"mean": 1.0, "se": None, "n": 1}


def test_records_refuse_conditions_on_different_seeds() -> None:
    a, b, c = _hand_episodes()
    b.seeds = b.seeds + 1
    with pytest.raises(EvalError, match="same seeds"):
        episode_records(a, b, c, t_max=T_MAX)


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
    # it (with them on, until it first sees one: tests/test_evacuee.py)
    cfg = scenario_config("IV", 5, SimConfig.from_kwargs(evacuee__rescuer_calm=0.0, evacuee__rescuer_pull=0.0))
    seeds = np.arange(40, dtype=np.uint64)
    panic = run_condition("panic", condition_config("panic", cfg, HORIZON), "none", seeds)
    rescue = run_condition("rescue", condition_config("rescue", cfg, HORIZON), "random", seeds)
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
    for bad in (-1, float("nan"), "x", "al", None):
        with pytest.raises(EvalError, match="radius must be a number >= 0 or 'all'"):
            scenario_overrides("II", bad)


# ----------------------------------------------------------------------------
# r = all (spec section 6, v2)
# ----------------------------------------------------------------------------
def test_radius_all_parses_labels_and_needs_the_map() -> None:
    assert check_radius("all") == check_radius(" ALL ") == check_radius(RADIUS_ALL) == math.inf
    assert check_radius("2.5") == 2.5
    assert (format_radius(RADIUS_ALL), format_radius(5.0), format_radius(2.5)) == ("all", "5", "2.5")
    assert env_label("IV", "all") == "IV (all, all)" and env_label("II", "all") == "II (all, 0)"
    assert effective_radii("III", "all") == (0.0, math.inf) and effective_radii("I", "all") == (0.0, 0.0)
    with pytest.raises(EvalError, match="needs the map"):
        scenario_overrides("II", "all")
    assert scenario_overrides("I", "all") == {"pair_radius": 0.0, "fire_radius": 0.0}  # Env-I has no radius
    assert whole_map_radius((25, 25)) >= math.hypot(24, 24) and whole_map_radius((10, 40)) >= math.hypot(9, 39)
    assert scenario_overrides("IV", "all", (25, 25)) == {"pair_radius": 36.0, "fire_radius": 36.0}
    assert EvalConfig().sweep_radii == (*(float(r) for r in range(11)), RADIUS_ALL)
    assert expand_all_radii({"pair_radius": "all", "fire_radius": "All", "max_steps": 5}) == {
        "pair_radius": 36.0, "fire_radius": 36.0, "max_steps": 5}  # fmt: skip
    assert expand_all_radii({"pair_radius": 3.0}, map="no/such/map.txt") == {"pair_radius": 3.0}  # map not read


def test_radius_all_candidates_are_every_accessible_cell() -> None:
    city, scn = resolve("default", "default")
    acc = access_mask(city, SimConfig().terrain, EVACUEE)
    sim = Sim(1, config=scenario_config("IV", "all", shape=city.shape))
    T = sim.tables
    everywhere = {(int(r), int(c)) for r, c in zip(*np.nonzero(acc), strict=True)}
    all_cells = {(r, c) for r in range(city.shape[0]) for c in range(city.shape[1])}
    for ptr, cells, want in ((T.start_ptr, T.start_cells, everywhere), (T.goal_ptr, T.goal_cells, everywhere),
                             (T.origin_ptr, T.origin_cells, all_cells)):  # fmt: skip
        for k in range(len(ptr) - 1):
            got = [tuple(map(int, x)) for x in cells[ptr[k] : ptr[k + 1]]]
            assert len(got) == len(set(got)) and set(got) == want


def test_radius_all_draws_cover_the_map_far_from_every_pair() -> None:
    city, scn = resolve("default", "default")
    E = 400
    sim = Sim(E, config=scenario_config("IV", "all", shape=city.shape))
    sim.reset(np.arange(E) + 11)
    info = sim.info()
    start, goal, fire = info["evacuee_pos"][:, 0], info["safe_zone"][:, 0], info["fire_origin"]

    def far(cells, centres, rad):
        d = np.hypot(cells[:, None, 0] - centres[None, :, 0], cells[:, None, 1] - centres[None, :, 1])
        return (d > rad).all(axis=1)

    pair_cells = np.concatenate([scn.pairs[:, :2], scn.pairs[:, 2:]])
    # the pairs lie on the perimeter: r = 10 around them leaves the centre of the map out
    assert far(start, pair_cells, 10).sum() > 0 and far(goal, pair_cells, 10).sum() > 0
    # the four origins lie 6 cells in from the corners: any cell is within 8.5 of one, so r = 6 already
    # leaves the corners out
    assert far(fire, scn.fire_origins, 6).sum() > 0
    assert len({tuple(c) for c in start}) > E / 4 and len({tuple(c) for c in fire}) > E / 4
    ten = Sim(E, config=scenario_config("IV", 10))
    ten.reset(np.arange(E) + 11)
    assert not far(ten.info()["evacuee_pos"][:, 0], scn.pairs[:, :2], 10).any()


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
    monkeypatch.setattr(registry, "_FORMATS", {})  # as if no installed package declared a format
    with pytest.raises(PolicyError, match="no loader for '.ckpt'.*registered formats: none"):
        make_policy(str(ckpt), team)
    with pytest.raises(PolicyError, match="no loader for checkpoint folders"):
        make_policy(str(tmp_path), team)
    with pytest.raises(PolicyError, match="no loader for '.pt'.*fireevac.checkpoint_formats"):
        make_policy("trained", team)  # the shipped policy needs the trainer's loader
    register_checkpoint_loader(".ckpt", lambda path, sim, seed: RandomTeam(sim, seed=seed))
    assert make_policy(str(ckpt), team).name == "random"
    monkeypatch.setattr(registry, "shipped_policy_path", lambda name="trained": tmp_path / "gone.pt")
    with pytest.raises(PolicyError, match="shipped trained policy .*gone.pt is missing"):
        make_policy("trained", team)
    with pytest.raises(ValueError, match="must start with"):
        register_checkpoint_loader("pt", lambda path, sim, seed: None)


def test_the_trainer_checkpoint_format_is_found_through_its_entry_point(monkeypatch) -> None:
    from fireevac.train.loaders import CHECKPOINT_FORMAT

    monkeypatch.setattr(registry, "_FORMATS", None)  # not loaded yet
    monkeypatch.setattr(registry, "_LOADERS", {})
    formats = registry._entry_point_formats()
    assert formats[".pt"] is CHECKPOINT_FORMAT and formats[registry.DIRECTORY] is CHECKPOINT_FORMAT
    assert registry._loader_for("trained") is CHECKPOINT_FORMAT.load


# ----------------------------------------------------------------------------
# Q1, the panic ratio, for calibration (spec section 6, v2)
# ----------------------------------------------------------------------------
def test_measure_panic_ratio_matches_a_direct_computation() -> None:
    ec = EvalConfig(episodes=60, batch_size=60, seed=300)
    pr = measure_panic_ratio("I", eval_config=ec)
    cfg = scenario_config("I", 0)
    runs = {c: run_condition(c, condition_config(c, cfg, HORIZON), "none", ec.seeds())
            for c in ("rational", "panic")}  # fmt: skip
    tr, tp = runs["rational"].safe_step, runs["panic"].safe_step
    both = (tr > 0) & (tp > 0)
    dead = runs["panic"].mode == C
    assert pr.episodes == 60 and pr.panic_ratio.n == int(both.sum()) > 10
    assert pr.panic_ratio.mean == pytest.approx(tp[both].mean() / tr[both].mean())
    r = pr.panic_ratio.mean
    se = math.sqrt(((tp[both] - r * tr[both]) ** 2).sum() / (both.sum() * (both.sum() - 1))) / tr[both].mean()
    assert pr.panic_ratio.se == pytest.approx(se)
    assert pr.panic_ratio_median == pytest.approx(np.median(tp[both] / tr[both]))
    assert (pr.t_panic.mean, pr.t_rational.mean) == pytest.approx((tp[both].mean(), tr[both].mean()))
    assert pr.panic_never_safe.mean == pytest.approx(np.mean(tp <= 0)) and pr.panic_never_safe.n == 60
    assert pr.panic_casualty.mean == pytest.approx(np.mean(dead))
    assert pr.panic_stranded.mean == pytest.approx(pr.panic_never_safe.mean - pr.panic_casualty.mean)
    assert pr.rational_casualty.mean == pytest.approx(np.mean(runs["rational"].mode == C))
    assert pr.rational_never_safe.mean == pytest.approx(np.mean(tr <= 0))
    d = pr.to_dict()
    assert d["panic_ratio"]["n"] == pr.panic_ratio.n and d["episodes"] == 60


# ----------------------------------------------------------------------------
# calibration of the human model (spec section 3, v2)
# ----------------------------------------------------------------------------
def test_panic_nearly_doubles_time_to_safety() -> None:
    """The calibration target of spec section 3 (v2) over 1000 Env-I episodes not used to tune:
    the ratio of mean times in [1.7, 2.1], under 5 % of panicking evacuees neither safe nor dead."""
    pr = measure_panic_ratio("I", eval_config=EvalConfig(episodes=1000, batch_size=500, seed=10_000))
    assert 1.7 <= pr.panic_ratio.mean <= 2.1, pr
    assert pr.panic_stranded.mean < 0.05, pr


def test_calibration_sweep_writes_a_row_per_setting(tmp_path) -> None:
    from fireevac.eval import calibrate

    assert calibrate.parse_row("evacuee.freeze_max=0.4, evacuee.freeze_panic=1") == {
        "evacuee.freeze_max": 0.4, "evacuee.freeze_panic": 1,
    }  # fmt: skip
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        calibrate.parse_row("evacuee.freeze_max")
    out = tmp_path / "cal.md"
    rows = ["evacuee.freeze_panic=1", "evacuee.freeze_max=0.9,evacuee.freeze_panic=0"]
    assert calibrate.main([*(a for r in rows for a in ("--row", r)), "--episodes", "30", "--team-episodes", "0",
                           "--out", str(out)]) == 0  # fmt: skip
    lines = out.read_text().splitlines()
    assert len(lines) == 4 and all(f"`{r}`" in line for r, line in zip(rows, lines[2:], strict=True))
    ratios = [float(line.split("|")[2].split("±")[0]) for line in lines[2:]]
    assert ratios[1] > ratios[0]  # freezing nine steps in ten at any panic slows it down
    assert calibrate.main(["--row", "evacuee.no_such_key=1", "--episodes", "5", "--team-episodes", "0"]) == 2
