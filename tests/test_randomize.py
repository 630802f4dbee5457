"""Sensing and link settings drawn per episode (``SimConfig.randomize``) and the network input for the
age of teammate data (``ModelConfig.teammate_age``)."""

from __future__ import annotations

import argparse

import numpy as np
import pytest
import torch
from same_world import assert_same_world
from user_error import assert_user_error

from fireevac.cli import main
from fireevac.cli.train import add_train_arguments, run_train
from fireevac.config import RANDOMIZED_COMMS, RANDOMIZED_SENSING, SimConfig
from fireevac.core.sim import Sim
from fireevac.envs.torchrl_env import FireEvacTorchEnv
from fireevac.policies.registry import make_policy, shipped_policy_path
from fireevac.rollout import observation
from fireevac.train.checkpoint import load_checkpoint
from fireevac.train.collector import RolloutCollector
from fireevac.train.model import OBS_AGE, ActorCritic, ModelConfig
from fireevac.train.policy import TrainedTeam, load_policy, model_from_checkpoint
from fireevac.train.ppo import batch_tensors

RANDOM = {
    "randomize__p_detect": (0.5, 1.0), "randomize__p_false_alarm": (0.0, 0.1),
    "randomize__position_noise": (0.0, 1.0), "randomize__p_good_bad": (0.0, 0.25),
    "randomize__delay": (0, 2), "comms__p_bad_good": 0.25,
}  # fmt: skip
"""The training distribution of the comparison run (docs/evaluation.md): every degradation drawn per episode."""


def _sim(B: int = 16, **kw) -> Sim:
    return Sim(B, config=SimConfig.from_kwargs(**kw))


def _settings(sim: Sim) -> dict[str, np.ndarray]:
    return {k: v.copy() for k, v in sim.channel.settings.items()}


def _run(sim: Sim, steps: int, seeds, index=None) -> list[dict[str, np.ndarray]]:
    """Step ``sim`` with random actions (a fixed generator) from episode ``seeds``; each step's
    observation and truth."""
    rng = np.random.default_rng(0)
    sim.reset(seeds)
    out = []
    for _ in range(steps):
        a = rng.uniform(sim.action_low, sim.action_high, size=(sim.num_envs, len(sim.action_low)))
        sim.step(a, auto_reset=False)
        i = slice(None) if index is None else index
        snap = {"vector": sim.obs_vector[i].copy(), "grid": sim.obs_grid[i].copy(),
                "evac_pos": sim.state.evac_pos[i].copy(), "resc_pos": sim.state.resc_pos[i].copy()}  # fmt: skip
        if sim.channel is not None:
            snap["age"] = sim.channel.view_age[i].copy()
        out.append(snap)
    return out


def _same(a, b, keys=None) -> None:
    for x, y in zip(a, b, strict=True):
        for k in keys or x:
            np.testing.assert_array_equal(x[k], y[k], err_msg=k)


# ----------------------------------------------------------------------------
# the draws
# ----------------------------------------------------------------------------
def test_each_env_draws_its_own_settings_within_the_ranges() -> None:
    sim = _sim(32, **RANDOM)
    sim.reset(0)
    got = _settings(sim)
    for name, (lo, hi) in sim.config.randomize.ranges().items():
        assert ((got[name] >= lo) & (got[name] <= hi)).all(), name
        assert len(np.unique(got[name])) > (2 if name == "delay" else 16), name
    assert set(np.unique(got["delay"])) == {0, 1, 2}
    assert (got["p_bad_good"] == 0.25).all() and (got["loss_bad"] == 1.0).all()  # not randomised: the fixed value


def test_a_new_episode_draws_new_settings() -> None:
    sim = _sim(8, **RANDOM)
    sim.reset(0)
    first = _settings(sim)
    sim.reset(100)
    again = _settings(sim)
    assert not np.array_equal(first["p_detect"], again["p_detect"])
    steps = 0  # auto-reset: the episodes that end draw anew, the others keep theirs
    while steps < 200:
        res = sim.step(np.zeros((8, sim.action_size)))
        steps += 1
        if len(res.final_index):
            break
    now = _settings(sim)
    ended = res.final_index
    assert len(ended)
    assert not np.isin(now["p_detect"][ended], again["p_detect"][ended]).any()
    rest = np.setdiff1d(np.arange(8), ended)
    np.testing.assert_array_equal(now["p_detect"][rest], again["p_detect"][rest])


def test_draws_depend_on_the_episode_seed_alone() -> None:
    """An env's settings are those of its episode seed, whatever the batch and its place in it."""
    seeds = np.array([5, 17, 2**63 + 3, 40], dtype=np.uint64)
    big = _sim(4, **RANDOM)
    big.reset(seeds)
    for j, s in enumerate(seeds):
        one = _sim(1, **RANDOM)
        one.reset(np.array([s], dtype=np.uint64))
        for k, v in _settings(one).items():
            assert v[0] == big.channel.settings[k][j], k
    _same(_run(_sim(4, **RANDOM), 30, seeds), _run(_sim(4, **RANDOM), 30, seeds))


def test_an_episode_with_drawn_settings_runs_as_one_with_those_settings_fixed() -> None:
    """Per-env settings in the batched channel: env j of a randomised batch is the run whose fixed
    settings are env j's draws (same seed), observation, views and ages included."""
    seeds = np.arange(4, dtype=np.uint64) + 21
    sim = _sim(4, **RANDOM)
    sim.reset(seeds)
    drawn = _settings(sim)
    runs = _run(sim, 40, seeds)
    for j in range(4):
        fixed = {f"sensing__{k}": float(drawn[k][j]) for k in RANDOMIZED_SENSING}
        fixed |= {f"comms__{k}": drawn[k][j].item() for k in RANDOMIZED_COMMS}
        one = _sim(4, **fixed)
        alone = _run(one, 40, seeds, index=j)
        _same([{k: v[j] for k, v in r.items()} for r in runs], alone)


def test_randomised_run_shares_fire_evacuees_and_scenario_with_the_perfect_run() -> None:
    """Rescuers that stay put: the world of a randomised run is the perfect run's of the same seed."""
    assert_same_world([{}, RANDOM])


def test_randomisation_is_off_by_default_and_the_perfect_share_keeps_the_fixed_settings() -> None:
    assert not SimConfig().randomize.active and _sim().channel is None
    assert _sim(randomize__perfect_share=0.5).channel is None  # no range: nothing to draw
    # every episode keeping the fixed (perfect) settings: the views are the perfect world's observation
    sim = _sim(8, **RANDOM, randomize__perfect_share=1.0)
    sim.reset(3)
    assert (sim.channel.settings["p_detect"] == 1.0).all() and (sim.channel.settings["delay"] == 0).all()
    want = _run(_sim(8, comms__p_bad_good=0.25), 30, 3)
    _same(_run(sim, 30, 3), want, keys=("vector", "grid", "evac_pos", "resc_pos"))
    # about that share of the episodes keep them
    many = _sim(400, **RANDOM, randomize__perfect_share=0.25)
    many.reset(0)
    kept = (many.channel.settings["p_detect"] == 1.0).mean()
    assert 0.17 < kept < 0.33


def test_randomised_links_give_the_views_an_age_and_the_scripted_team_copes() -> None:
    sim = _sim(4, randomize__delay=(1, 2))
    assert sim.views_differ
    sim.reset(0)
    assert observation(sim)["age"].shape == (4, 2)
    assert make_policy("scripted", sim).cope
    sensing_only = _sim(4, randomize__p_detect=(0.5, 1.0))
    assert not sensing_only.views_differ and sensing_only.controller_age().shape == (4, 2)


@pytest.mark.parametrize(
    ("setting", "needle"),
    [
        ("randomize.p_detect=0.9,0.5", "randomize.p_detect must be empty or a range lo,hi with lo <= hi"),
        ("randomize.p_detect=0.5", "randomize.p_detect must be a list"),
        ("randomize.p_detect=0.5,0.6,0.7", "randomize.p_detect must be empty or a range lo,hi"),
        ("randomize.p_false_alarm=0,1.5", "randomize.p_false_alarm[1] must be a finite number in [0, 1]"),
        ("randomize.delay=-1,2", "randomize.delay[0] must be an integer >= 0"),
        ("randomize.delay=0,1.5", "randomize.delay[1] must be an integer"),
        ("randomize.position_noise=-1,0", "randomize.position_noise[0] must be a finite number"),
        ("randomize.perfect_share=1.5", "randomize.perfect_share must be a finite number in [0, 1]"),
        ("randomize.loss_rate=0,1", "randomize.loss_rate"),
    ],
)
def test_bad_randomisation_values_are_refused_with_exit_2(setting: str, needle: str, capsys) -> None:
    assert main(["evaluate", "--policy", "random", "--set", setting]) == 2
    assert_user_error(2, capsys.readouterr().err, needle)


def test_training_config_refuses_bad_randomisation_with_exit_2(capsys) -> None:
    assert main(["train", "--set", "sim.randomize.delay=3,1", "--print-config"]) == 2
    assert_user_error(2, capsys.readouterr().err, "randomize.delay must be empty or a range")


# ----------------------------------------------------------------------------
# the age input of the joint network
# ----------------------------------------------------------------------------
def _age_model(sim: Sim, on: bool = True, seed: int = 0) -> ActorCritic:
    torch.manual_seed(seed)
    m = ActorCritic(sim.layout, (sim.H, sim.W), ModelConfig(teammate_age=on))
    with torch.no_grad():
        for p in m.parameters():
            p.normal_(0.0, 0.3)
    return m


def test_age_input_adds_one_vector_input_per_rescuer() -> None:
    sim = _sim(2)
    off, on = _age_model(sim, False), _age_model(sim, True)
    assert not off.uses_age and on.uses_age
    assert on.trunk.encoder.vector_in == off.trunk.encoder.vector_in + sim.M
    assert OBS_AGE in on.trunk.in_keys and OBS_AGE not in off.trunk.in_keys


def test_age_input_changes_the_action_and_missing_age_means_fresh() -> None:
    sim = _sim(2)
    sim.reset(np.array([1, 2], dtype=np.uint64))
    obs = {"vector": sim.obs_vector, "grid": sim.obs_grid}
    model = _age_model(sim)
    first = np.ones(2, bool)
    plain = TrainedTeam(model, sim).act(obs, first)
    fresh = TrainedTeam(model, sim).act({**obs, "age": np.zeros((2, 2), np.float32)}, first)
    stale = TrainedTeam(model, sim).act({**obs, "age": np.array([[0, 1], [0, 0.5]], np.float32)}, first)
    np.testing.assert_array_equal(plain, fresh)
    assert not np.allclose(plain, stale)


def test_shipped_checkpoints_load_without_the_age_input_and_ignore_an_age_entry() -> None:
    ckpt = load_checkpoint(shipped_policy_path("trained"))
    assert "teammate_age" not in ckpt["config"]["model"] or not ckpt["config"]["model"]["teammate_age"]
    model = model_from_checkpoint(ckpt)
    assert not model.cfg.teammate_age and not model.uses_age
    sim = _sim(3, comms__delay=2)
    sim.reset(4)
    obs = observation(sim)
    assert "age" in obs
    with_age = load_policy(shipped_policy_path("trained"), sim).act(obs, np.ones(3, bool))
    without = load_policy(shipped_policy_path("trained"), sim).act(
        {"vector": obs["vector"], "grid": obs["grid"]}, np.ones(3, bool)
    )
    np.testing.assert_array_equal(with_age, without)


def test_collector_stores_the_age_the_policy_read() -> None:
    env = FireEvacTorchEnv(num_envs=4, config=SimConfig.from_kwargs(comms__delay=2), seed=0)
    model = _age_model(env.sim)
    batch, _ = RolloutCollector(env, model, 4 * 8).collect()
    age = batch.get(OBS_AGE)
    assert age.shape == (4, 9, 2)
    assert (age[:, 0] == 0).all() and (age[:, 3:, 1] > 0).all()  # the LLR's data is 2 steps old after the start
    b = batch_tensors(batch)
    prepared = model.prepare_inputs(b)
    assert "age" not in prepared and prepared["vector"].shape[-1] == model.trunk.encoder.vector_in
    lp = model.evaluate(prepared["vector"], prepared["grid"], b["is_init"], b["h"][:, 0], b["c"][:, 0], None)
    raw = model.evaluate(b["vector"], b["grid"], b["is_init"], b["h"][:, 0], b["c"][:, 0], b["prev_action"],
                         age=b["age"])  # fmt: skip
    torch.testing.assert_close(lp[2], raw[2])


def test_training_runs_with_randomised_settings_and_the_age_input(tmp_path) -> None:
    parser = argparse.ArgumentParser()
    add_train_arguments(parser)
    sets = [
        "frames_per_batch=256", "sub_batch_size=128", "num_envs=8", "num_epochs=1", "eval_episodes=4",
        "eval_interval=0", "progress=false", "warm_start=none", "select_best=false", "total_frames=256",
        "model.teammate_age=true", "sim.randomize.p_good_bad=0,0.25", "sim.comms.p_bad_good=0.25",
        "sim.randomize.delay=0,2", "sim.randomize.p_detect=0.5,1", f"runs_dir={tmp_path}", "name=cope",
    ]  # fmt: skip
    assert run_train(parser.parse_args([a for s in sets for a in ("--set", s)])) == 0
    (run,) = list(tmp_path.glob("cope__1__*"))
    model = model_from_checkpoint(load_checkpoint(run / "policy.pt"))
    assert model.uses_age
    sim = _sim(2)  # the perfect world: no age entry, the policy reads fresh data
    sim.reset(0)
    assert TrainedTeam(model, sim).act(observation(sim), np.ones(2, bool)).shape == (2, sim.action_size)


def test_age_input_is_refused_for_other_networks_with_exit_2(capsys) -> None:
    rc = main(["train", "--set", "model.teammate_age=true", "--set", "sim.rescuers=hlr,llr,llr", "--print-config"])
    assert_user_error(rc, capsys.readouterr().err, "model.teammate_age is an input of the joint network only")


def test_age_input_added_to_a_checkpoint_without_it_starts_at_zero_weights() -> None:
    """Fine-tuning with the age input from a network without it: the new input's weights are zero,
    so the network acts as the one it starts from, whatever the age; a state that fits is kept as is."""
    from fireevac.train.model import fit_age_input

    sim = _sim(2, comms__delay=2)
    sim.reset(np.array([1, 2], dtype=np.uint64))
    obs = observation(sim)
    old = _age_model(sim, False)
    new = ActorCritic(sim.layout, (sim.H, sim.W), ModelConfig(teammate_age=True))
    new.load_state_dict(fit_age_input(old.state_dict(), new))
    first = np.ones(2, bool)
    stale = {**obs, "age": np.ones((2, 2), np.float32)}
    want, got = TrainedTeam(old, sim).act(obs, first), TrainedTeam(new, sim).act(stale, first)
    np.testing.assert_allclose(got, want, atol=1e-5)  # one more (zero) column in the matrix product: roundoff
    same = old.state_dict()
    assert fit_age_input(same, old) is same
