"""The environment interfaces: conformance with PettingZoo
and Gymnasium, spaces, auto-reset, configuration pass-through, rendering and bad input."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import parallel_api_test, parallel_seed_test

import fireevac
from fireevac.core.outcome import MODE_NAMES, OUTCOME_NAMES
from fireevac.envs import GYM_ID, JointEnv, VectorEnv, parallel_env
from fireevac.envs.spaces import agent_names

NORMALISED_ACTION_HINT = "symmetric and normalized space"
"""Gymnasium's advice to normalise Box actions: the spec (section 4) fixes physical units."""

INFO_KEYS = {
    "evacuee_pos", "panic", "mode", "intercepted", "first_seen", "in_view",
    "hazard_time", "outcome", "t", "episode_seed", "safe_zone", "rescuer_pos",
}  # fmt: skip


def _messages(record: list[warnings.WarningMessage]) -> list[str]:
    return [str(w.message) for w in record]


def _random_joint(rng: np.random.Generator, low: np.ndarray, high: np.ndarray, size: tuple[int, ...]) -> np.ndarray:
    """Uniform actions that also reach 50 % outside the bounds (exercising clipping)."""
    span = high - low
    return rng.uniform(low - 0.5 * span, high + 0.5 * span, size=size)


# ----------------------------------------------------------------------------
# conformance
# ----------------------------------------------------------------------------
@pytest.mark.parametrize(
    "config",
    [{}, {"rescuers": ("hlr", "llr", "llr"), "n_evacuees": 3}, {"max_steps": 7}],
    ids=["default", "three_rescuers_three_evacuees", "short"],
)
def test_parallel_api(config: dict) -> None:
    env = parallel_env(**config)
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        parallel_api_test(env, num_cycles=150)
    assert _messages(record) == []


def test_parallel_seed_test() -> None:
    parallel_seed_test(parallel_env, num_cycles=100)


@pytest.mark.filterwarnings("ignore:We recommend agents to be named")  # the spec's names (docs/interfaces.md)
@pytest.mark.filterwarnings("ignore:Agents have different action space sizes")  # HLR 2 numbers, LLR 3
def test_the_aec_form_passes_pettingzoo_api_test() -> None:
    from pettingzoo.test import api_test
    from pettingzoo.utils.conversions import parallel_to_aec

    api_test(parallel_to_aec(parallel_env(max_steps=30)), num_cycles=60)


def test_check_env_through_registry() -> None:
    """``check_env`` on the registered env (so it also renders every declared
    mode); the only warning allowed is the advice to normalise actions."""
    env = gym.make(GYM_ID)
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    others = [m for m in _messages(record) if NORMALISED_ACTION_HINT not in m]
    assert others == []
    env.close()


def test_gym_make_passive_checker_is_quiet() -> None:
    """``gymnasium.make`` wraps the env in its passive checker: a whole episode raises no warning."""
    env = gym.make(GYM_ID, max_steps=20)
    env.action_space.seed(0)
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        env.reset(seed=0)
        done = False
        while not done:
            _, _, term, trunc, _ = env.step(env.action_space.sample())
            done = term or trunc
    assert _messages(record) == []


@pytest.mark.filterwarnings("ignore:.*precision lowered by casting to float32")  # RescaleAction's own bounds
def test_rescaled_joint_env_passes_check_env() -> None:
    """The documented route to a normalised action space for SB3/CleanRL."""
    env = gym.wrappers.RescaleAction(JointEnv(), -1.0, 1.0)
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        check_env(env, skip_render_check=True)
    others = [m for m in _messages(record) if "different from the unwrapped" not in m]
    assert others == []


# ----------------------------------------------------------------------------
# agents and spaces
# ----------------------------------------------------------------------------
def test_agent_names() -> None:
    assert agent_names(("hlr", "llr")) == ["hlr", "llr"]
    assert agent_names(("hlr", "llr", "hlr", "llr", "llr")) == ["hlr_0", "llr_0", "hlr_1", "llr_1", "llr_2"]


def test_parallel_spaces_and_shared_observation() -> None:
    env = parallel_env(rescuers=("hlr", "llr", "llr"))
    assert env.possible_agents == ["hlr_0", "llr_0", "llr_1"]
    R = math.pi
    for agent, n in [("hlr_0", 2), ("llr_0", 3), ("llr_1", 3)]:
        assert env.observation_space(agent) is env.observation_space(agent)
        assert env.action_space(agent) is env.action_space(agent)
        box = env.action_space(agent)
        assert box.shape == (n,) and box.dtype == np.float32
        np.testing.assert_allclose(box.low, [0.0] + [-R] * (n - 1), rtol=1e-6)
        np.testing.assert_allclose(box.high, [6.0] + [R] * (n - 1), rtol=1e-6)
    assert env.observation_space("hlr_0") is not env.observation_space("llr_0")
    obs, infos = env.reset(seed=5)
    for agent in env.possible_agents:
        np.testing.assert_array_equal(obs[agent]["vector"], env.sim.obs_vector[0])
        np.testing.assert_array_equal(obs[agent]["grid"], env.sim.obs_grid[0])
        assert obs[agent] in env.observation_space(agent)
        assert set(infos[agent]) >= INFO_KEYS
    with pytest.raises(KeyError, match="unknown agent 'drone'"):
        env.observation_space("drone")


def test_observation_space_layout() -> None:
    """Vector bounds follow the layout of spec section 5: positions, flags and
    time in [0, 1], headings' cos/sin in [-1, 1]; grid 0/1 with 4 + M + 1 channels."""
    env = JointEnv(n_evacuees=2)
    space = env.observation_space
    V = 4 * 2 + 5 * 2 + 1
    assert space["vector"].shape == (V,) and space["vector"].dtype == np.float32
    low = space["vector"].low
    np.testing.assert_array_equal(low[:8], [0, 0, -1, -1] * 2)
    np.testing.assert_array_equal(low[8:18], [0, 0, 0, -1, -1] * 2)
    assert low[18] == 0 and np.all(space["vector"].high == 1)
    assert space["grid"].shape == (4 + 2 + 1, 25, 25) and space["grid"].dtype == np.uint8
    assert env.action_space.shape == (5,)
    np.testing.assert_array_equal(env.action_space.low, env.sim.action_low)
    np.testing.assert_array_equal(env.action_space.high, env.sim.action_high)


def test_observations_inside_spaces_over_many_random_steps() -> None:
    env = VectorEnv(16, seed=11)
    rng = np.random.default_rng(0)
    obs, _ = env.reset()
    assert obs in env.observation_space
    n_final = 0
    for _ in range(200):
        obs, reward, term, trunc, info = env.step(_random_joint(rng, env.sim.action_low, env.sim.action_high, (16, 5)))
        assert obs in env.observation_space
        assert np.isfinite(obs["vector"]).all() and np.isfinite(reward).all()
        n_final += int((term | trunc).sum())  # next-step auto-reset: obs holds the final observations
    assert n_final >= 16


def test_single_env_observations_inside_spaces() -> None:
    env = parallel_env(n_evacuees=2)
    rng = np.random.default_rng(1)
    obs, _ = env.reset(seed=0)
    for _ in range(300):
        if not env.agents:
            obs, _ = env.reset()
        acts = {a: _random_joint(rng, env.action_space(a).low, env.action_space(a).high, env.action_space(a).shape)
                for a in env.agents}  # fmt: skip
        obs, rew, _, _, _ = env.step(acts)
        for a, o in obs.items():
            assert o in env.observation_space(a)
            assert np.isfinite(o["vector"]).all() and math.isfinite(rew[a])


# ----------------------------------------------------------------------------
# copies
# ----------------------------------------------------------------------------
def test_vector_obs_are_copies() -> None:
    env = VectorEnv(3, seed=2)
    obs0, info0 = env.reset()
    assert not np.shares_memory(obs0["vector"], env.sim.obs_vector)
    assert not np.shares_memory(obs0["grid"], env.sim.obs_grid)
    keep = {k: v.copy() for k, v in obs0.items()}
    obs1, *_ = env.step(np.zeros((3, 5)))
    np.testing.assert_array_equal(obs0["vector"], keep["vector"])  # the step did not overwrite them
    obs1["vector"][:] = 7.0
    obs1["grid"][:] = 9
    info0["panic"][:] = -1.0
    obs2, *_ = env.step(np.zeros((3, 5)))
    assert obs2 in env.observation_space
    assert env.sim.obs_grid.max() <= 1 and (env.sim.state.panic >= 0).all()


def test_single_env_obs_and_infos_are_copies() -> None:
    env = parallel_env()
    obs, infos = env.reset(seed=3)
    assert not np.shares_memory(obs["hlr"]["vector"], obs["llr"]["vector"])
    assert not np.shares_memory(obs["hlr"]["grid"], env.sim.obs_grid)
    assert not np.shares_memory(infos["hlr"]["evacuee_pos"], infos["llr"]["evacuee_pos"])
    obs["hlr"]["vector"][:] = 5.0
    obs["hlr"]["grid"][:] = 200
    infos["hlr"]["evacuee_pos"][:] = -3
    np.testing.assert_array_equal(obs["llr"]["vector"], env.sim.obs_vector[0])
    assert env.sim.obs_grid.max() <= 1 and (env.sim.state.evac_pos >= 0).all()

    jenv = JointEnv()
    o1, i1 = jenv.reset(seed=3)
    o2, *_ = jenv.step(np.zeros(5))
    assert not np.shares_memory(o1["grid"], o2["grid"]) and not np.shares_memory(o1["vector"], jenv.sim.obs_vector)


# ----------------------------------------------------------------------------
# behaviour of the views
# ----------------------------------------------------------------------------
def test_vector_same_step_autoreset_and_final_info() -> None:
    env = VectorEnv(4, seed=0, max_steps=9, autoreset_mode="SameStep")
    obs, info = env.reset()
    assert info["t"].tolist() == [0, 0, 0, 0]
    ends = 0
    for _ in range(29):
        obs, _, term, trunc, info = env.step(np.zeros((4, 5)))
        if not (term | trunc).any():  # the final entries only on steps where an episode ended
            assert not {"final_obs", "_final_obs", "final_info", "_final_info"} & set(info)
            continue
        mask = info["_final_obs"]
        np.testing.assert_array_equal(mask, term | trunc)
        np.testing.assert_array_equal(info["_final_info"], mask)
        np.testing.assert_array_equal(info["final_info"]["_outcome"], mask)
        for b in range(4):
            if mask[b]:
                ends += 1
                fin = info["final_info"]
                assert 1 <= fin["t"][b] <= 9
                assert fin["outcome"][b] != OUTCOME_NAMES.index("running")
                assert (fin["outcome"][b] == OUTCOME_NAMES.index("truncated")) == trunc[b]
                assert info["t"][b] == 0 and obs["vector"][b, -1] == 0.0  # already the new episode
                assert info["final_obs"][b]["vector"][-1] == pytest.approx(fin["t"][b] / 9)
                assert info["episode_seed"][b] != fin["episode_seed"][b]
            else:
                assert info["final_obs"][b] is None
                assert info["t"][b] >= 1
    assert ends >= 4 * 3  # at least three episodes per env in 29 steps with T_max = 9


def test_vector_reset_seeds() -> None:
    env = VectorEnv(3, seed=40)
    _, info = env.reset()
    assert info["episode_seed"].tolist() == [40, 41, 42]
    _, info = env.reset(seed=7)
    assert info["episode_seed"].tolist() == [7, 8, 9]
    _, info = env.reset(seed=[5, 123, 2**63])
    assert info["episode_seed"].dtype == np.int64  # seeds at or above 2**63 read as int64
    assert info["episode_seed"].tolist() == [5, 123, -(2**63)]
    _, again = env.reset()  # continues each env's chain of episodes
    assert again["episode_seed"].tolist() != [5, 123, -(2**63)]
    _, twin = VectorEnv(3).reset(seed=np.array([5, 123, 2**63], dtype=np.uint64))
    assert twin["episode_seed"].tolist() == [5, 123, -(2**63)]


def test_config_passes_through() -> None:
    env = parallel_env(max_steps=7, fire={"p_fire": 0.0})
    env.reset(seed=1)
    steps, first = 0, env.sim.state.burning[0].sum()
    while env.agents:
        _, _, term, trunc, infos = env.step({"hlr": np.zeros(2), "llr": np.zeros(3)})
        assert infos["hlr"]["burning_cells"] == first  # p_fire = 0: the fire never spreads
        steps += 1
    assert steps <= 7
    if trunc["hlr"]:
        assert steps == 7 and infos["llr"]["outcome"] == OUTCOME_NAMES.index("truncated")
    j = JointEnv(fire__p_fire=0.5, llr={"speed": 1})
    assert j.sim.config.fire.p_fire == 0.5 and j.sim.config.llr.speed == 1
    v = VectorEnv(2, evacuee__panic_enabled=False)
    assert v.sim.config.evacuee.panic_enabled is False


def test_parallel_episode_end_and_infos() -> None:
    env = parallel_env(info_names=True)
    rng = np.random.default_rng(4)
    for seed in range(3):
        env.reset(seed=seed)
        while env.agents:
            acts = {a: rng.uniform(env.action_space(a).low, env.action_space(a).high) for a in env.agents}
            _, rew, term, trunc, infos = env.step(acts)
            assert len(set(rew.values())) == 1  # shared team reward
            for info in infos.values():
                assert info["outcome_name"] == OUTCOME_NAMES[info["outcome"]]
                assert info["mode_name"] == tuple(MODE_NAMES[m] for m in info["mode"])
                assert info["panic"].shape == (1,) and info["evacuee_pos"].shape == (1, 2)
        info = infos["hlr"]
        if term["hlr"]:
            assert info["outcome_name"] in ("intercepted", "safe", "casualty")
            assert (info["outcome_name"] == "intercepted") == (rew["hlr"] == env.sim.config.reward.c_capture)
        else:
            assert trunc["hlr"] and info["outcome_name"] == "truncated"
        assert env.agents == []
        with pytest.raises(RuntimeError, match="call reset"):
            env.step({})


def test_out_of_range_actions_are_clipped() -> None:
    a, b = JointEnv(), JointEnv()
    a.reset(seed=9)
    b.reset(seed=9)
    low, high = a.sim.action_low.astype(np.float64), a.sim.action_high.astype(np.float64)
    rng = np.random.default_rng(0)
    for _ in range(20):
        wild = rng.uniform(-20, 20, size=5)
        oa, ra, ta, tra, _ = a.step(wild)
        ob, rb, tb, trb, _ = b.step(np.clip(wild, low, high))
        np.testing.assert_array_equal(oa["vector"], ob["vector"])
        assert ra == rb
        if ta or tra:
            break


# ----------------------------------------------------------------------------
# rendering
# ----------------------------------------------------------------------------
def test_render_rgb_array_all_interfaces() -> None:
    frames = []
    p = parallel_env(render_mode="rgb_array")
    p.reset(seed=0)
    frames.append(p.render())
    j = JointEnv(render_mode="rgb_array")
    j.reset(seed=0)
    frames.append(j.render())
    v = VectorEnv(2, seed=0)
    v.reset()
    frames.append(v.render())
    for f in frames:
        assert isinstance(f, np.ndarray) and f.dtype == np.uint8 and f.ndim == 3 and f.shape[2] == 3
    # the same episode (seed 0) gives the same picture through every interface
    np.testing.assert_array_equal(frames[0], frames[1])
    np.testing.assert_array_equal(frames[0], frames[2])


def test_render_without_mode_and_bad_mode() -> None:
    env = JointEnv()
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="without a render mode"):
        assert env.render() is None
    with pytest.raises(ValueError, match="render_mode must be None or one of"):
        parallel_env(render_mode="human")
    with pytest.raises(ValueError, match="render_mode must be None or one of"):
        JointEnv(render_mode="ansi")


# ----------------------------------------------------------------------------
# bad input
# ----------------------------------------------------------------------------
def test_nan_and_inf_actions_are_refused() -> None:
    p = parallel_env()
    p.reset(seed=0)
    with pytest.raises(ValueError, match=r"action for 'llr' contains NaN or infinite values: theta = nan"):
        p.step({"hlr": np.zeros(2), "llr": np.array([1.0, np.nan, 0.0])})
    with pytest.raises(ValueError, match=r"action for 'hlr' contains NaN or infinite values: r = inf"):
        p.step({"hlr": np.array([np.inf, 0.0]), "llr": np.zeros(3)})
    j = JointEnv()
    j.reset(seed=0)
    with pytest.raises(ValueError, match=r"contains NaN or infinite values: llr\.psi = nan"):
        j.step(np.array([0, 0, 0, 0, np.nan]))
    v = VectorEnv(2)
    v.reset()
    bad = np.zeros((2, 5))
    bad[1, 3] = -np.inf
    with pytest.raises(ValueError, match=r"NaN or infinite values \(first at env 1, component 3\)"):
        v.step(bad)
    # a refused step changes nothing
    assert p.sim.state.t[0] == 0 and j.sim.state.t[0] == 0 and (v.sim.state.t == 0).all()


def test_complex_actions_are_refused() -> None:
    """Complex actions are not silently cut to their real part (NumPy would only warn): every
    interface refuses them like NaN, and the refused step changes nothing."""
    import warnings

    p = parallel_env()
    p.reset(seed=0)
    j = JointEnv()
    j.reset(seed=0)
    v = VectorEnv(2)
    v.reset()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no ComplexWarning on the way to the refusal
        with pytest.raises(ValueError, match=r"action for 'llr' must be real numbers"):
            p.step({"hlr": np.zeros(2), "llr": np.array([1.0, 0.5j, 0.0])})
        with pytest.raises(ValueError, match=r"must be real numbers"):
            j.step(np.zeros(5, dtype=complex))
        with pytest.raises(ValueError, match=r"actions must be real numbers"):
            v.step(np.zeros((2, 5), dtype=np.complex64))
        with pytest.raises(ValueError, match=r"actions must be real numbers"):
            v.sim.step(np.zeros((2, 2, 3), dtype=complex))
    assert p.sim.state.t[0] == 0 and j.sim.state.t[0] == 0 and (v.sim.state.t == 0).all()


def test_wrong_action_shapes_are_refused() -> None:
    p = parallel_env()
    p.reset(seed=0)
    with pytest.raises(ValueError, match=r"action for 'hlr' must have shape \(2,\) \(r, theta\), got shape \(3,\)"):
        p.step({"hlr": np.zeros(3), "llr": np.zeros(3)})
    with pytest.raises(ValueError, match=r"action for 'llr' must be a float array of shape \(3,\)"):
        p.step({"hlr": np.zeros(2), "llr": "forward"})
    j = JointEnv()
    j.reset(seed=0)
    with pytest.raises(ValueError, match=r"must have shape \(5,\) \(hlr\.r, hlr\.theta, llr\.r"):
        j.step(np.zeros((1, 5)))
    v = VectorEnv(4)
    v.reset()
    with pytest.raises(ValueError, match=r"actions must have shape \(4, 5\)"):
        v.step(np.zeros((3, 5)))
    with pytest.raises(ValueError, match=r"actions must have shape \(4, 2, 3\) or \(4, 5\)"):
        v.step(np.zeros(5))


def test_missing_and_unknown_agents_are_refused() -> None:
    p = parallel_env()
    p.reset(seed=0)
    with pytest.raises(ValueError, match=r"missing actions for agents \['llr'\]"):
        p.step({"hlr": np.zeros(2)})
    with pytest.raises(ValueError, match=r"unknown agents \['uav'\]"):
        p.step({"hlr": np.zeros(2), "llr": np.zeros(3), "uav": np.zeros(2)})
    with pytest.raises(ValueError, match="actions must be a dict keyed by agent name"):
        p.step(np.zeros(5))


def test_unknown_configuration_keys_are_refused() -> None:
    with pytest.raises(fireevac.ConfigError, match=r"unknown configuration key 'max_step'; did you mean max_steps"):
        parallel_env(max_step=50)
    with pytest.raises(fireevac.ConfigError, match=r"unknown configuration key 'fire.p_fir'; did you mean fire.p_fire"):
        VectorEnv(2, fire__p_fir=0.2)
    with pytest.raises(fireevac.ConfigError, match=r"unknown configuration key 'llr.sped'"):
        JointEnv(llr={"sped": 3})
    with pytest.raises(fireevac.ConfigError, match="max_steps must be an integer >= 1"):
        JointEnv(max_steps=0)
    with pytest.raises(fireevac.ConfigError, match="needs at least one rescuer"):
        parallel_env(rescuers=())


def test_bad_seeds_and_call_order_are_refused() -> None:
    with pytest.raises(ValueError, match="seed must be an integer, got 1.5"):
        VectorEnv(2, seed=1.5)
    v = VectorEnv(2)
    with pytest.raises(RuntimeError, match=r"call reset\(\) before step\(\)"):
        v.step(np.zeros((2, 5)))
    with pytest.raises(ValueError, match=r"one seed per env \(2\), got 3 seeds"):
        v.reset(seed=[1, 2, 3])
    with pytest.raises(ValueError, match=r"seed\[1\] must lie in \[-2\*\*63, 2\*\*64\), got -9223372036854775809"):
        v.reset(seed=[1, -(2**63) - 1])
    with pytest.raises(ValueError, match="seed must lie in"):
        parallel_env().reset(seed=2**64)
    j = JointEnv()
    with pytest.raises(RuntimeError, match=r"call reset\(\) before step\(\)"):
        j.step(np.zeros(5))
    with pytest.raises(RuntimeError, match=r"call reset\(\) before step\(\)"):
        parallel_env().step({"hlr": np.zeros(2), "llr": np.zeros(3)})


def test_close_is_idempotent() -> None:
    for env in (parallel_env(), JointEnv(), VectorEnv(2)):
        env.close()
        env.close()
    v = VectorEnv(2)
    v.close()
    assert v.closed


def test_bad_map_is_refused() -> None:
    with pytest.raises(fireevac.MapError):
        parallel_env(map="no/such/map.txt")


def test_non_integer_seeds_are_refused_with_the_seed_message() -> None:
    """``VectorEnv.reset(seed=1.5)`` raised ``TypeError: 'float' object is not iterable``."""
    v = VectorEnv(2)
    for seed, shown in ((1.5, "1.5"), ("7", "'7'"), (True, "True"), (np.float64(2.0), r"2.0 \(float64\)")):
        with pytest.raises(ValueError, match=f"seed must be an integer, got {shown}"):
            v.reset(seed=seed)
    with pytest.raises(ValueError, match=r"seed\[0\] must be an integer, got 1.5"):
        v.reset(seed=np.array([1.5, 2.0]))
    v.reset(seed=np.array(3))  # a 0-d integer array is an int seed
    assert list(v.sim.state.episode_seed) == [3, 4]
    for env in (JointEnv(), parallel_env()):
        with pytest.raises(ValueError, match="seed must be an integer, got 1.5"):
            env.reset(seed=1.5)


@pytest.mark.parametrize("dtype", ["datetime64[s]", "timedelta64[ms]", "U4", "O", "bool"], ids=str)
def test_actions_that_are_not_real_numbers_are_refused_by_every_interface(dtype: str) -> None:
    """``VectorEnv.step`` took datetimes as numbers, strings such as ``"1.5"`` were parsed."""
    v = VectorEnv(2)
    v.reset()
    with pytest.raises(ValueError, match=r"actions must be real numbers, got "):
        v.step(np.zeros((2, 5)).astype(dtype))
    j = JointEnv()
    j.reset(seed=0)
    with pytest.raises(ValueError, match=r"action for the team \(joint action\) must be a float array of shape \(5,\)"):
        j.step(np.ones(5).astype(dtype))
    p = parallel_env()
    p.reset(seed=0)
    with pytest.raises(ValueError, match=r"action for 'hlr' must be a float array of shape \(2,\) \(r, theta\), got "):
        p.step({"hlr": np.ones(2).astype(dtype), "llr": np.zeros(3)})
    assert p.sim.state.t[0] == 0 and j.sim.state.t[0] == 0 and (v.sim.state.t == 0).all()
