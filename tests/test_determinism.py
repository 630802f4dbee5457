"""Determinism of the interfaces over whole episodes.

PettingZoo's own seed test compares one step only; these compare every
observation, reward, flag and info of whole episodes, across twin
environments, across batch sizes and across the three interfaces, and check
that the fire does not depend on what the rescuers or the evacuee do
(common random numbers for evaluation).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from fireevac.envs import JointEnv, VectorEnv, parallel_env

SEEDS = [0, 1, 7, 12345]


def assert_same(a: Any, b: Any, where: str = "") -> None:
    """Exact, recursive equality of observations, rewards and infos, naming the first difference."""
    assert type(a) is type(b), f"{where}: type {type(a).__name__} != {type(b).__name__}"
    if isinstance(a, dict):
        assert a.keys() == b.keys(), f"{where}: keys {sorted(a)} != {sorted(b)}"
        for k in a:
            assert_same(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, tuple | list):
        assert len(a) == len(b), f"{where}: length {len(a)} != {len(b)}"
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_same(x, y, f"{where}[{i}]")
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype, f"{where}: dtype {a.dtype} != {b.dtype}"
        if a.dtype == object:
            for i, (x, y) in enumerate(zip(a, b, strict=True)):
                assert_same(x, y, f"{where}[{i}]")
        else:
            np.testing.assert_array_equal(a, b, err_msg=where)
    else:
        assert a == b, f"{where}: {a!r} != {b!r}"


def _actions(rng: np.random.Generator, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    return rng.uniform(low, high).astype(np.float32)


# ----------------------------------------------------------------------------
# twin environments, whole episodes
# ----------------------------------------------------------------------------
@pytest.mark.parametrize("seed", SEEDS)
def test_twin_parallel_envs_whole_episodes(seed: int) -> None:
    """Two environments with the same seed and actions agree at every step of
    two consecutive episodes (the second from the unseeded reset's seed chain)."""
    envs = [parallel_env(), parallel_env()]
    rng = np.random.default_rng(seed)
    steps = 0
    for episode in range(2):
        out = [env.reset(seed=seed if episode == 0 else None) for env in envs]
        assert_same(out[0], out[1], f"reset {episode}")
        while envs[0].agents:
            acts = {a: _actions(rng, envs[0].action_space(a).low, envs[0].action_space(a).high) for a in envs[0].agents}
            res = [env.step({k: v.copy() for k, v in acts.items()}) for env in envs]
            assert_same(res[0], res[1], f"episode {episode} step {steps}")
            steps += 1
        assert envs[1].agents == []
    assert steps >= 10


@pytest.mark.parametrize("seed", SEEDS)
def test_twin_joint_envs_whole_episodes(seed: int) -> None:
    envs = [JointEnv(n_evacuees=3), JointEnv(n_evacuees=3)]
    rng = np.random.default_rng(seed)
    out = [env.reset(seed=seed) for env in envs]
    assert_same(out[0], out[1], "reset")
    done, t = False, 0
    while not done:
        a = _actions(rng, envs[0].action_space.low, envs[0].action_space.high)
        res = [env.step(a.copy()) for env in envs]
        assert_same(res[0], res[1], f"step {t}")
        done, t = res[0][2] or res[0][3], t + 1
    assert t <= envs[0].sim.config.max_steps


def test_twin_vector_envs_with_autoresets() -> None:
    envs = [VectorEnv(4, seed=3), VectorEnv(4, seed=3)]
    rng = np.random.default_rng(0)
    assert_same(envs[0].reset(), envs[1].reset(), "reset")
    ends = 0
    for t in range(120):
        a = rng.uniform(envs[0].sim.action_low, envs[0].sim.action_high, size=(4, 5))
        res = [env.step(a.copy()) for env in envs]
        assert_same(res[0], res[1], f"step {t}")
        ends += int((res[0][2] | res[0][3]).sum())
    assert ends >= 4


# ----------------------------------------------------------------------------
# batch size does not matter
# ----------------------------------------------------------------------------
@pytest.mark.parametrize("mode", ["NextStep", "SameStep"])
def test_batch_of_8_equals_8_single_envs(mode: str) -> None:
    """Env i of ``VectorEnv(8, seed=S)`` runs exactly as ``VectorEnv(1)`` reset with
    seed ``S + i``, over 160 steps with many auto-resets, given the same actions."""
    B, S, T = 8, 100, 160
    batch = VectorEnv(B, seed=S, autoreset_mode=mode)
    singles = [VectorEnv(1, autoreset_mode=mode) for _ in range(B)]
    obs, info = batch.reset()
    rngs = [np.random.default_rng(1000 + i) for i in range(B)]
    for i, env in enumerate(singles):
        o, inf = env.reset(seed=[S + i])
        assert_same({k: v[i : i + 1] for k, v in obs.items()}, o, f"reset obs env {i}")
        assert_same({k: v[i : i + 1] for k, v in info.items()}, inf, f"reset info env {i}")
    low, high = batch.sim.action_low, batch.sim.action_high
    ends = np.zeros(B, dtype=int)
    for t in range(T):
        acts = np.stack([r.uniform(low - 1.0, high + 1.0) for r in rngs])  # some out of range: clipped
        obs, rew, term, trunc, info = batch.step(acts)
        ends += term | trunc
        for i, env in enumerate(singles):
            o, r, te, tr, inf = env.step(acts[i : i + 1].copy())
            w = f"step {t} env {i}"
            assert_same({k: v[i : i + 1] for k, v in obs.items()}, o, f"{w} obs")
            assert_same(rew[i : i + 1], r, f"{w} reward")
            assert_same(term[i : i + 1], te, f"{w} terminated")
            assert_same(trunc[i : i + 1], tr, f"{w} truncated")
            if "final_obs" in inf:  # same-step auto-reset, on a step where env i's episode ended
                for k in ("_final_obs", "_final_info", "final_obs"):
                    assert_same(info[k][i : i + 1], inf[k], f"{w} {k}")
                final = {k: v[i : i + 1] for k, v in info["final_info"].items()}
                assert_same(final, inf["final_info"], f"{w} final")
            else:
                assert "final_obs" not in info or not info["_final_obs"][i]
            finals = ("final_obs", "_final_obs", "final_info", "_final_info")
            rest = {k: v[i : i + 1] for k, v in info.items() if k not in finals}
            assert_same(rest, {k: v for k, v in inf.items() if k not in finals}, f"{w} info")
    assert (ends >= 2).all(), f"every env should auto-reset at least twice in {T} steps, got {ends}"


# ----------------------------------------------------------------------------
# the three interfaces are views of the same core
# ----------------------------------------------------------------------------
def test_interfaces_agree_over_several_episodes() -> None:
    """``parallel_env``, ``JointEnv`` and ``VectorEnv(1)`` give the same episodes
    for the same seed and actions, including the unseeded resets that follow
    (JointEnv/parallel_env) and auto-reset (VectorEnv)."""
    seed = 21
    par, joint, vec = parallel_env(), JointEnv(), VectorEnv(1, seed=seed, autoreset_mode="SameStep")
    po, pi = par.reset(seed=seed)
    jo, ji = joint.reset(seed=seed)
    vo, vi = vec.reset()
    rng = np.random.default_rng(5)
    episodes, t = 0, 0
    while episodes < 3:
        assert_same(po["hlr"], jo, f"t {t} obs parallel/joint")
        assert_same(jo, {k: v[0] for k, v in vo.items()}, f"t {t} obs joint/vector")
        assert_same(pi["llr"], ji, f"t {t} info parallel/joint")
        assert vi["panic"][0].tolist() == ji["panic"].tolist() and vi["t"][0] == ji["t"]
        a = _actions(rng, joint.action_space.low, joint.action_space.high)
        po, pr, pte, ptr, pi = par.step({"hlr": a[:2], "llr": a[2:]})
        jo, jr, jte, jtr, ji = joint.step(a)
        vo, vr, vte, vtr, vi = vec.step(a[None, :])
        assert pr["hlr"] == jr == vr[0] and pte["llr"] == jte == vte[0] and ptr["hlr"] == jtr == vtr[0]
        t += 1
        if jte or jtr:
            episodes += 1
            assert_same(jo, vi["final_obs"][0], "final obs")
            assert ji["outcome"] == vi["final_info"]["outcome"][0] and ji["t"] == vi["final_info"]["t"][0]
            po, pi = par.reset()
            jo, ji = joint.reset()
    assert t >= 10


# ----------------------------------------------------------------------------
# common random numbers: the fire ignores the agents
# ----------------------------------------------------------------------------
@pytest.mark.parametrize("seed", [0, 3, 5, 6])
def test_fire_is_identical_whatever_the_agents_do(seed: int) -> None:
    """Same seed, very different rescuer actions (and panic on or off): the
    burning set is identical at every step while the episodes run.  With
    ``stop_on_capture=False`` an interception does not end an episode early."""
    cfg = {"stop_on_capture": False, "max_steps": 150}
    envs = {
        "still": JointEnv(**cfg),
        "random": JointEnv(**cfg),
        "far": JointEnv(**cfg),
        "rational_evacuee": JointEnv(evacuee__panic_enabled=False, **cfg),
    }
    rngs = {name: np.random.default_rng(i) for i, name in enumerate(envs)}
    low, high = envs["still"].action_space.low, envs["still"].action_space.high

    def action(name: str) -> np.ndarray:
        if name == "still":
            return np.zeros(5)
        if name == "far":  # always the longest move, in one direction
            return np.array([high[0], 2.0, high[2], -2.5, 1.0])
        return rngs[name].uniform(low, high)

    for env in envs.values():
        env.reset(seed=seed)
    start = envs["still"].sim.state.burning[0].sum()
    running = set(envs)
    common, moved_differently = 0, False
    while len(running) >= 2:
        stepped = sorted(running)
        for name in stepped:
            _, _, term, trunc, _ = envs[name].step(action(name))
            if term or trunc:
                running.discard(name)
        base = envs[stepped[0]].sim.state
        for name in stepped[1:]:
            state = envs[name].sim.state
            np.testing.assert_array_equal(
                state.burning, base.burning, err_msg=f"{name} vs {stepped[0]}, t={common + 1}"
            )
            moved_differently |= not np.array_equal(state.resc_pos, base.resc_pos)
        common += 1
    assert common >= 10, f"episodes too short to compare the fire ({common} common steps)"
    assert moved_differently, "the action sequences should have moved the rescuers differently"
    assert envs["still"].sim.state.burning[0].sum() > start, "the fire should have spread"
