"""Behaviour cloning of the scripted team, the warm start of PPO (spec section 8): collection,
episodes, fit, checkpoint."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from fireevac.config import ConfigError, SimConfig
from fireevac.core.sim import Sim
from fireevac.policies.scripted import ScriptedTeam
from fireevac.train.checkpoint import load_checkpoint
from fireevac.train.imitation import (
    Demonstrations,
    ImitationConfig,
    collect,
    evaluate_losses,
    logprob_targets,
    main,
    parse_sets,
    save_checkpoint,
    warm_start,
)
from fireevac.train.model import ActorCritic, ModelConfig
from fireevac.train.policy import TrainedTeam, load_policy
from fireevac.train.ppo import TrainConfig

SEED = 4242
SMALL_MODEL = ModelConfig(vector_hidden=32, cnn_out=32, lstm_hidden=32, head_hidden=32)


@pytest.fixture(scope="module")
def traj():
    return collect(SimConfig(), 16 * 40, 16, SEED)


def _model(cfg: ModelConfig = SMALL_MODEL, seed: int = 0) -> ActorCritic:
    torch.manual_seed(seed)
    sim = Sim(1)
    return ActorCritic(sim.layout, (sim.H, sim.W), cfg)


def test_is_init_exactly_at_episode_starts(traj):
    assert traj.is_init.shape == (16, 40)
    assert traj.done.any(), "some episodes must end within 40 steps"
    assert traj.is_init[:, 0].all()
    np.testing.assert_array_equal(traj.is_init[:, 1:], traj.done[:, :-1])
    # the core's own clock: the observed time t / T_max is 0 exactly on the first observation
    np.testing.assert_array_equal(traj.vector[..., -1] == 0.0, traj.is_init)


def test_recorded_actions_are_the_scripted_teams(traj):
    """Replaying the recorded actions from the same seeds gives the recorded observations, and a fresh
    scripted team fed those observations gives the recorded actions."""
    B, T = traj.is_init.shape
    sim = Sim(B)
    sim.reset(SEED)
    team = ScriptedTeam(sim)
    for t in range(T):
        np.testing.assert_array_equal(sim.obs_vector, traj.vector[:, t])
        np.testing.assert_array_equal(sim.obs_grid[:, 4:], traj.grid[:, t])
        np.testing.assert_array_equal(sim.obs_grid[0, :4], traj.terrain)
        obs = {"vector": sim.obs_vector.copy(), "grid": sim.obs_grid.copy()}
        np.testing.assert_array_equal(team.act(obs, traj.is_init[:, t]), traj.action[:, t])
        res = sim.step(traj.action[:, t], auto_reset=True)
        np.testing.assert_array_equal(res.reward.astype(np.float32), traj.reward[:, t])


def test_episodes_start_at_is_init_with_discounted_returns(traj):
    d = Demonstrations.from_trajectories(traj, gamma=0.9, reward_scale=0.5)
    assert int(d.length.sum()) == d.frames == traj.frames
    flat_init = torch.from_numpy(traj.is_init.reshape(-1))
    assert flat_init[d.start].all() and int(flat_init.sum()) == d.start.numel()
    flat_r = traj.reward.reshape(-1)
    for e in torch.nonzero(d.complete).squeeze(-1)[:5].tolist():
        s, n = int(d.start[e]), int(d.length[e])
        expected = sum(0.5 * flat_r[s + k] * 0.9**k for k in range(n))
        assert float(d.ret[s]) == pytest.approx(expected, rel=1e-5, abs=1e-6)
        assert float(d.ret[s + n - 1]) == pytest.approx(0.5 * flat_r[s + n - 1], rel=1e-5, abs=1e-6)
    # the still-running episode at the end of each row is kept but marked incomplete
    assert int((~d.complete).sum()) == int((~traj.done[:, -1]).sum())
    batch = d.padded(torch.arange(min(8, d.start.numel())))
    assert batch.get("is_init")[:, 0].all() and not batch.get("is_init")[:, 1:].any()
    np.testing.assert_array_equal(batch.get("mask").sum(1).numpy(), d.length[:8].numpy())


def test_angle_targets_unwrap_towards_the_prediction():
    low = torch.tensor([0.0, -math.pi])
    high = torch.tensor([6.0, math.pi])
    angle = torch.tensor([False, True])
    target = torch.tensor([[6.0, math.pi - 0.01], [0.0, 0.5]])
    pred = torch.tensor([[3.0, -3.0], [3.0, 0.4]])
    out = logprob_targets(target, pred, angle, low, high, margin=1e-3)
    eps = 1e-3 * 2 * math.pi
    # pi - 0.01 is 0.01 beyond -pi seen from a prediction near -pi: the low end, inside the margin
    assert out[0, 1] == pytest.approx(-math.pi + eps)
    assert out[0, 0] == pytest.approx(6.0 - 6e-3) and out[1, 0] == pytest.approx(6e-3)
    assert out[1, 1] == pytest.approx(0.5)


def test_tiny_warm_start_reduces_the_loss_and_writes_a_loadable_checkpoint(tmp_path):
    model = _model()
    cfg = ImitationConfig(frames=512, num_envs=16, epochs=6, batch_frames=128, lr=3e-3, seed=1, dagger_rounds=0)
    metrics = warm_start(model, SimConfig(), cfg)
    assert metrics["frames"] == 512
    assert all(math.isfinite(v) for v in metrics.values())
    assert metrics["loss"] < metrics["initial_loss"]
    assert metrics["mse"] < metrics["initial_mse"] and metrics["critic"] < metrics["initial_critic"]
    tcfg = TrainConfig(model=SMALL_MODEL)
    path = save_checkpoint(model, tcfg, tmp_path / "bc.pt", metrics)
    ckpt = load_checkpoint(path)
    assert ckpt["frames"] == 0 and ckpt["imitation"]["frames"] == 512
    sim = Sim(3)
    sim.reset(7)
    team = load_policy(path, sim)
    assert isinstance(team, TrainedTeam)
    obs = {"vector": sim.obs_vector.copy(), "grid": sim.obs_grid.copy()}
    a = team.act(obs, np.ones(3, bool))
    ref = TrainedTeam(model, sim).act(obs, np.ones(3, bool))
    np.testing.assert_allclose(a, ref, atol=1e-6)
    with pytest.raises(ConfigError, match="model section"):
        save_checkpoint(model, TrainConfig(), tmp_path / "bad.pt")


def test_fit_is_deterministic_given_the_seed():
    cfg = ImitationConfig(frames=256, num_envs=16, epochs=2, batch_frames=128, seed=3, dagger_rounds=0)
    a, b = _model(), _model()
    warm_start(a, SimConfig(), cfg)
    warm_start(b, SimConfig(), cfg)
    for (k, x), y in zip(a.state_dict().items(), b.state_dict().values(), strict=True):
        assert torch.equal(x, y), k


def test_dagger_round_aggregates_network_driven_data():
    model = _model()
    cfg = ImitationConfig(frames=256, num_envs=16, epochs=1, batch_frames=256, dagger_rounds=1, dagger_frames=256)
    metrics = warm_start(model, SimConfig(), cfg)
    assert metrics["frames"] == 512 and "dagger_win_rate" in metrics
    d = Demonstrations.from_trajectories(collect(SimConfig(), 256, 16, 9, driver=model), 0.99, 0.1)
    assert math.isfinite(evaluate_losses(model, d, cfg)["loss"])


def test_command_line_writes_a_checkpoint(tmp_path, capsys):
    out = tmp_path / "cli.pt"
    rc = main(
        ["--out", str(out), "--eval-episodes", "2", "--set", "frames=256", "--set", "num_envs=16",
         "--set", "epochs=1", "--set", "dagger_rounds=0", "--set", "verbose=false", "--set", "model.lstm_hidden=16",
         "--set", "train.reward_scale=0.2"]
    )  # fmt: skip
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["frames"] == 256 and summary["imitation"]["reward_scale"] == 0.2
    assert 0.0 <= summary["eval"]["win_rate"] <= 1.0
    ckpt = load_checkpoint(out)
    assert ckpt["config"]["model"]["lstm_hidden"] == 16


def test_command_line_continues_from_an_init_checkpoint(tmp_path, capsys):
    first, second = tmp_path / "first.pt", tmp_path / "second.pt"
    common = ["--eval-episodes", "0", "--set", "frames=256", "--set", "num_envs=16", "--set", "dagger_rounds=0",
              "--set", "epochs=1", "--set", "verbose=false"]  # fmt: skip
    assert main(["--out", str(first), *common, "--set", "model.lstm_hidden=16"]) == 0
    fitted = json.loads(capsys.readouterr().out)
    assert main(["--out", str(second), *common, "--set", f"train.init_checkpoint={first}"]) == 0
    continued = json.loads(capsys.readouterr().out)
    # the same seeds record the same demonstrations: the continued fit starts where the first ended
    assert continued["initial_loss"] == pytest.approx(fitted["loss"], rel=1e-5)
    assert continued["initial_loss"] < fitted["initial_loss"]
    assert load_checkpoint(second)["config"]["model"]["lstm_hidden"] == 16
    assert main(["--out", str(second), *common, "--set", f"train.init_checkpoint={tmp_path / 'none.pt'}"]) == 2
    assert "none.pt" in capsys.readouterr().err


def test_bad_settings_are_refused():
    with pytest.raises(ConfigError, match="unknown imitation setting"):
        ImitationConfig().with_overrides({"epoch": 3})
    with pytest.raises(ConfigError, match="action_margin"):
        ImitationConfig(action_margin=0.0)
    assert parse_sets(["lr=0.01", "model.lstm_hidden=8", "train.seed=3"]) == (
        {"lr": 0.01},
        {"model.lstm_hidden": 8, "seed": 3},
    )
    assert main(["--out", "x.pt", "--set", "nope=1"]) == 2
    assert main(["--out", "x.pt", "--set", "map=no-such-map.txt"]) == 2
