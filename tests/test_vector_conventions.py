"""``VectorEnv`` and the single environments follow Gymnasium's conventions: the auto-reset
modes, the vector wrappers, episode statistics, and ``info`` holding numbers only."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from gymnasium.wrappers import vector as vw

import fireevac
from fireevac.core.outcome import MODE_NAMES, OUTCOME_NAMES
from fireevac.envs import JointEnv, VectorEnv, parallel_env


def _numbers_only(info: dict) -> None:
    for key, value in info.items():
        if isinstance(value, dict):
            _numbers_only(value)
        elif isinstance(value, np.ndarray) and value.dtype == object:  # final_obs of same-step auto-reset
            assert key == "final_obs"
        else:
            assert isinstance(value, int | float | np.ndarray | np.number), (key, type(value))
            assert np.asarray(value).dtype.kind in "biuf", (key, np.asarray(value).dtype)


def test_next_step_is_the_default_and_restarts_at_the_following_step() -> None:
    env = VectorEnv(3, seed=0, max_steps=5)
    assert env.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    obs, info = env.reset()
    ended = np.zeros(3, dtype=bool)
    for _ in range(12):
        obs, reward, term, trunc, info = env.step(np.zeros((3, 5)))
        assert "final_obs" not in info and "final_info" not in info
        # an env that ended at the previous step starts its new episode now: reward 0, no end
        assert (info["t"][ended] == 0).all() and (reward[ended] == 0).all() and not (term | trunc)[ended].any()
        assert (obs["vector"][ended, -1] == 0).all()
        done = term | trunc
        assert (info["t"][done] >= 1).all()  # the finished episode's last step, not yet the new one
        ended = done
    _numbers_only(info)


def test_autoreset_mode_is_selectable_and_checked() -> None:
    assert VectorEnv(1, autoreset_mode=AutoresetMode.SAME_STEP).metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    assert VectorEnv(1, autoreset_mode="Disabled").metadata["autoreset_mode"] == AutoresetMode.DISABLED
    assert VectorEnv.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP  # the class default is unchanged
    with pytest.raises(ValueError, match="autoreset_mode must be an AutoresetMode or one of 'NextStep'"):
        VectorEnv(1, autoreset_mode="same")


def test_disabled_autoreset_freezes_ended_envs_until_a_masked_reset() -> None:
    env = VectorEnv(2, seed=3, max_steps=3, autoreset_mode="Disabled")
    env.reset()
    for _ in range(3):
        _, reward, term, trunc, info = env.step(np.zeros((2, 5)))
    assert (term | trunc).all()
    _, reward, term, trunc, info = env.step(np.zeros((2, 5)))  # frozen
    assert (reward == 0).all() and not (term | trunc).any() and info["t"].tolist() == [3, 3]
    seeds = info["episode_seed"].copy()
    _, info = env.reset(options={"reset_mask": np.array([False, True])})
    assert info["t"].tolist() == [3, 0] and info["episode_seed"][0] == seeds[0] and info["episode_seed"][1] != seeds[1]
    with pytest.raises(ValueError, match="reset_mask"):
        env.reset(options={"reset_mask": np.array([1, 0])})


def test_gymnasium_vector_observation_wrappers_accept_it() -> None:
    env = vw.FlattenObservation(VectorEnv(2, seed=0))
    obs, _ = env.reset()
    assert obs.ndim == 2 and obs.shape[0] == 2
    env.step(np.zeros((2, 5)))
    norm = vw.NormalizeObservation(vw.FlattenObservation(VectorEnv(2, seed=0)))
    norm.reset()
    norm.step(np.zeros((2, 5)))
    scaled = vw.TransformObservation(
        VectorEnv(2, seed=0), lambda o: {"vector": o["vector"] * 2, "grid": o["grid"]}, VectorEnv(2).observation_space
    )
    o, _ = scaled.reset()
    assert o["vector"].shape[0] == 2


def test_episode_statistics_as_cleanrl_logs_them() -> None:
    env = vw.RecordEpisodeStatistics(VectorEnv(4, seed=0, max_steps=6))
    env.reset(seed=1)
    logged = 0
    for _ in range(14):
        _, _, term, trunc, infos = env.step(env.action_space.sample())
        if "episode" in infos:
            for i in np.flatnonzero(infos["_episode"]):
                assert 1 <= infos["episode"]["l"][i] <= 6
                logged += 1
    assert logged >= 8


def test_episode_seed_fits_int64_and_reruns_the_episode() -> None:
    env = VectorEnv(2, seed=2**64 - 1)  # env 0: the largest seed; env 1: seed 0 (modulo 2**64)
    obs, info = env.reset()
    assert info["episode_seed"].dtype == np.int64 and info["episode_seed"].tolist() == [-1, 0]
    again, info2 = VectorEnv(2).reset(seed=info["episode_seed"])
    np.testing.assert_array_equal(obs["grid"], again["grid"])
    np.testing.assert_array_equal(info["evacuee_pos"], info2["evacuee_pos"])
    j = JointEnv()
    o1, i1 = j.reset(seed=2**63 + 5)
    assert i1["episode_seed"] == 2**63 + 5 - 2**64
    o2, i2 = JointEnv().reset(seed=i1["episode_seed"])
    np.testing.assert_array_equal(o1["vector"], o2["vector"])
    assert i1["evacuee_pos"].tolist() == i2["evacuee_pos"].tolist()


def test_info_holds_numbers_only_and_names_on_request() -> None:
    _, info = JointEnv().reset(seed=1)
    _numbers_only(info)
    env = parallel_env(info_names=True)
    _, infos = env.reset(seed=1)
    info = infos[env.possible_agents[0]]
    assert info["outcome_name"] == OUTCOME_NAMES[info["outcome"]]
    assert info["mode_name"] == tuple(MODE_NAMES[m] for m in info["mode"])
    _, infos = parallel_env().reset(seed=1)
    for info in infos.values():
        _numbers_only(info)
    venv = VectorEnv(2, autoreset_mode="SameStep", max_steps=2)
    venv.reset()
    for _ in range(2):
        *_, info = venv.step(np.zeros((2, 5)))
    assert "final_info" in info
    _numbers_only(info)


def test_sync_vector_env_of_joint_envs_with_seeds_past_2_63() -> None:
    """Gymnasium's ``SyncVectorEnv`` stores info numbers in int64 arrays: every episode seed fits."""
    env = SyncVectorEnv([lambda: JointEnv(max_steps=3) for _ in range(2)])
    _, info = env.reset(seed=[2**64 - 2, 2**63])
    assert info["episode_seed"].tolist() == [-2, -(2**63)]
    for _ in range(9):  # through several automatic resets and their chained seeds
        *_, info = env.step(env.action_space.sample())
    assert info["episode_seed"].dtype == np.int64


def test_unknown_keywords_raise_type_error() -> None:
    for make in (
        lambda: VectorEnv(1, frameskip=1),
        lambda: JointEnv(frameskip=1),
        lambda: parallel_env(frameskip=1),
        lambda: __import__("gymnasium").make(fireevac.envs.GYM_ID, frameskip=1),
    ):
        with pytest.raises(TypeError, match="unexpected keyword argument 'frameskip'") as err:
            make()
        assert isinstance(err.value, fireevac.ConfigError)
