"""The privileged critic (``model.privileged_critic``) and the critic warm-up (``critic_warmup_frames``).

The critic of the generalist may read a fixed-size summary of the true state; the actor never does, so a
deployed network acts the same with or without it.  The warm-up trains the critic head alone."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from generated_world import city_sim

from fireevac.core.outcome import MODE_NAMES
from fireevac.core.sim import Sim
from fireevac.settings import ConfigError
from fireevac.train.checkpoint import load_checkpoint
from fireevac.train.collector import RolloutCollector
from fireevac.train.config import TrainConfig
from fireevac.train.critic_state import CRITIC_STATE_SIZE, EVACUEE_FEATURES, GLOBAL_FEATURES, critic_state
from fireevac.train.model import CRITIC_STATE, ModelConfig, fit_critic_input
from fireevac.train.networks import build_actor_critic
from fireevac.train.policy import TrainedTeam, model_for_sim
from fireevac.train.ppo import Trainer, batch_tensors, compute_values, make_env

TINY = [
    "frames_per_batch=128", "sub_batch_size=64", "num_envs=4", "num_epochs=1", "progress=false",
    "eval_episodes=2", "eval_interval=0", "checkpoint_interval=0", "warm_start=none", "torch_threads=1",
    "sim_threads=1", "model.architecture=generalist",
]  # fmt: skip


def _sim(size: int, rescuers=("hlr", "llr"), n: int = 1, B: int = 3, steps: int = 6) -> Sim:
    return city_sim(size, rescuers, n, B=B, steps=steps)


def _model(sim: Sim, **model):
    cfg = ModelConfig(architecture="generalist", **model)
    return build_actor_critic(sim.layout, (sim.H, sim.W), cfg)


def _step_inputs(sim: Sim):
    v, g = torch.from_numpy(sim.obs_vector.copy()), torch.from_numpy(sim.obs_grid.copy())
    return v, g, torch.zeros(sim.num_envs, dtype=torch.bool)


def test_the_summary_has_one_size_for_every_map_team_and_crowd():
    assert 3 * len(EVACUEE_FEATURES) + len(GLOBAL_FEATURES) == CRITIC_STATE_SIZE
    for size, team, n in ((16, ("hlr", "llr"), 1), (40, ("hlr", "llr", "llr", "llr"), 9), (25, ("llr",), 3)):
        out = critic_state(_sim(size, team, n))
        assert out.shape == (3, CRITIC_STATE_SIZE) and out.dtype == np.float32 and np.isfinite(out).all()


def test_the_summary_reads_the_true_distances_and_ignores_the_evacuees_order():
    sim = _sim(30, ("hlr", "llr", "llr"), 4, steps=0)
    s = sim.state
    s.mode[:] = MODE_NAMES.index("self")
    s.resc_pos[0] = [[0, 0], [10, 10], [20, 20]]
    s.evac_pos[0] = [[10, 13], [20, 28], [5, 5], [29, 0]]  # nearest LLR at 3, 8, 7.07, 21.47 cells
    out = critic_state(sim, offset_scale=1.0)
    llr = np.array([3.0, 8.0, np.hypot(5, 5), np.hypot(19, 10)])
    nf = len(EVACUEE_FEATURES)
    assert out[0, 0] == pytest.approx(llr.mean(), rel=1e-6)
    assert out[0, nf] == pytest.approx(llr.min(), rel=1e-6) and out[0, 2 * nf] == pytest.approx(llr.max(), rel=1e-6)
    perm = np.array([2, 0, 3, 1])
    for name in ("evac_pos", "panic", "goal", "in_view", "first_seen", "mode"):
        arr = getattr(s, name)
        arr[:] = arr[:, perm]
    np.testing.assert_allclose(critic_state(sim, offset_scale=1.0), out, rtol=1e-6)
    s.mode[0, :3] = MODE_NAMES.index("safe")  # only the evacuee still on its own counts
    alone = critic_state(sim, offset_scale=1.0)
    assert alone[0, 0] == pytest.approx(llr[1], rel=1e-6)  # the one at perm position 3 was evacuee 1
    assert alone[0, -len(GLOBAL_FEATURES) + 2] == pytest.approx(0.25)  # active share


def test_the_privileged_critic_is_the_generalists_only_and_off_by_default():
    assert ModelConfig().privileged_critic is False
    with pytest.raises(ConfigError, match="^model.privileged_critic"):
        TrainConfig().with_overrides(["model.privileged_critic=true"])
    with pytest.raises(ConfigError, match="critic_warmup_frames"):
        TrainConfig().with_overrides(["critic_warmup_frames=-1"])


def test_the_critic_reads_the_truth_and_the_actor_does_not():
    sim = _sim(24, ("hlr", "llr", "llr"), 2)
    torch.manual_seed(0)
    model = _model(sim, scripted_hint=False, privileged_critic=True)
    assert model.reads_critic_state
    sizes = {k: tuple(v.shape) for k, v in model.state_dict().items() if k not in ("action_low", "action_high")}
    wide = _sim(48, ("hlr", "llr", "llr", "llr", "llr"), 12)
    other = {k: tuple(v.shape) for k, v in _model(wide, privileged_critic=True).state_dict().items()
             if k not in ("action_low", "action_high")}  # fmt: skip
    assert other == sizes  # the summary's size does not depend on the world
    v, g, first = _step_inputs(sim)
    h, c = model.initial_state(3)
    truth = torch.from_numpy(critic_state(sim))
    a1, lp1, v1, *_ = model.act(v, g, first, h, c, None, deterministic=True, critic_state=truth)
    a2, lp2, v2, *_ = model.act(v, g, first, h, c, None, deterministic=True, critic_state=truth + 1.0)
    a3, _, v3, *_ = model.act(v, g, first, h, c, None, deterministic=True)
    torch.testing.assert_close(a1, a2)
    torch.testing.assert_close(a1, a3)
    torch.testing.assert_close(lp1, lp2)
    assert not torch.allclose(v1, v2)  # the value reads the summary
    assert torch.isnan(v3).all()  # and has none without it
    seq = model.evaluate(v[:, None], g[:, None], first[:, None], h, c, None, critic_state=truth[:, None])
    torch.testing.assert_close(seq[2][:, 0], v1, atol=1e-5, rtol=1e-5)


def test_a_checkpoint_without_the_privileged_critic_keeps_every_other_weight():
    sim = _sim(20, ("hlr", "llr"), 1)
    torch.manual_seed(1)
    plain = _model(sim, scripted_hint=True)
    torch.manual_seed(2)
    privileged = _model(sim, scripted_hint=True, privileged_critic=True)
    fresh = {k: v.clone() for k, v in privileged.state_dict().items() if k.startswith("critic")}
    privileged.load_state_dict(fit_critic_input(plain.state_dict(), privileged))
    for k, v in privileged.state_dict().items():
        if k.startswith("critic"):
            torch.testing.assert_close(v, fresh[k])
        else:
            torch.testing.assert_close(v, plain.state_dict()[k], msg=k)
    assert fit_critic_input(plain.state_dict(), plain) is not None  # a plain network's state passes as is
    v, g, first = _step_inputs(sim)
    h, c = plain.initial_state(3)
    hint = torch.from_numpy(sim.action_low).expand(3, -1).clone()
    a = plain.act(v, g, first, h, c, None, deterministic=True, hint=hint)[0]
    torch.testing.assert_close(privileged.act(v, g, first, h, c, None, deterministic=True, hint=hint)[0], a)


def test_a_collection_stores_the_summary_the_value_read():
    cfg = TrainConfig().with_overrides([*TINY, "model.privileged_critic=true"])
    sim_config = cfg.sim_config()
    env = make_env(cfg, sim_config, seed=3)
    model = build_actor_critic(env.sim.layout, (env.sim.H, env.sim.W), cfg.model)
    batch, _ = RolloutCollector(env, model, cfg.frames_per_batch).collect()
    truths = batch.get(CRITIC_STATE)
    assert truths.shape == (4, 33, CRITIC_STATE_SIZE)
    value = batch.get("state_value")
    assert torch.isfinite(value).all()
    # the update's values re-read the stored summary: the same numbers as the collection's
    torch.testing.assert_close(compute_values(model, batch_tensors(batch)), value, atol=1e-5, rtol=1e-4)


def test_the_critic_warm_up_moves_the_critic_head_alone(tmp_path):
    over = [*TINY, "model.privileged_critic=true", "model.scripted_hint=true", "total_frames=256"]
    cfg = TrainConfig().with_overrides([*over, "critic_warmup_frames=256"])
    trainer = Trainer(cfg, tmp_path / "warm")
    start = {k: v.clone() for k, v in trainer.model.state_dict().items()}
    trainer.train()
    moved = {k for k, v in trainer.model.state_dict().items() if not torch.equal(v, start[k])}
    assert moved and all(k.startswith(("critic_head.", "critic.")) for k in moved), sorted(moved)
    # without the warm-up the same run moves the trunk and the actor too
    trainer = Trainer(TrainConfig().with_overrides(over), tmp_path / "cold")
    start = {k: v.clone() for k, v in trainer.model.state_dict().items()}
    trainer.train()
    moved = {k for k, v in trainer.model.state_dict().items() if not torch.equal(v, start[k])}
    assert any(k.startswith("trunk.") for k in moved) and any(k.startswith("actor_head.") for k in moved)


def test_a_privileged_run_deploys_without_the_truth(tmp_path):
    cfg = TrainConfig().with_overrides([*TINY, "model.privileged_critic=true", "total_frames=128"])
    Trainer(cfg, tmp_path / "run").train()
    ckpt = load_checkpoint(tmp_path / "run" / "policy.pt")
    assert ckpt["config"]["model"]["privileged_critic"] is True
    sim = _sim(25, ("hlr", "llr", "llr"), 3)
    team = TrainedTeam(model_for_sim(ckpt, sim), sim)
    action = team.act({"vector": sim.obs_vector, "grid": sim.obs_grid}, np.ones(3, dtype=bool))
    assert action.shape == (3, sim.action_size) and np.isfinite(action).all()


def test_a_run_validates_every_world_and_keeps_the_best_mean(tmp_path, capsys):
    from fireevac.cli import main

    with pytest.raises(ConfigError, match="^validate_worlds"):
        TrainConfig().with_overrides([*TINY, "validate_worlds=true"])
    worlds = "worlds=[{num_envs: 4, sim: {rescuers: [hlr, llr, llr], n_evacuees: 3}}, {num_envs: 4}]"
    sets = [*TINY, "total_frames=768", "eval_interval=384", "validate_worlds=true", "world_eval_episodes=3", worlds]
    assert main(["train", "--run-dir", str(tmp_path / "run"), *(f"--set={s}" for s in sets)]) == 0
    assert "mean score over the worlds" in capsys.readouterr().out
    rows = {}
    with open(tmp_path / "run" / "scalars.csv") as f:
        for line in f.read().splitlines()[1:]:
            frames, _, tag, value = line.split(",")
            rows[(int(frames), tag)] = float(value)
    last = max(f for f, _ in rows)
    parts = [
        rows[(last, "eval/win_rate")],
        rows[(last, "eval/world1/rescued_share")],
        rows[(last, "eval/world2/win_rate")],
    ]
    assert rows[(last, "eval/worlds_score")] == pytest.approx(np.mean(parts), abs=1e-5)
    scores = [v for (_, tag), v in rows.items() if tag == "eval/worlds_score"]
    assert len(scores) == 2  # one periodic evaluation and the final one
    best = load_checkpoint(tmp_path / "run" / "policy.pt")["last_eval"]
    assert best["worlds_score"] == pytest.approx(max(scores), abs=1e-5)


def test_a_world_validation_runs_the_rescue_condition_alone_and_scores_the_win_rate(tmp_path):
    """The validation over other worlds reads one share only: it runs no policy-free condition, and with
    one evacuee its rescued share is the full validation's win rate on the same episodes."""
    from fireevac.config import SimConfig
    from fireevac.train.evaluation import Validation

    trainer = Trainer(TrainConfig().with_overrides(TINY), tmp_path / "run")
    try:
        full, alone = Validation(SimConfig(), episodes=6), Validation(SimConfig(), episodes=6, rescue_only=True)
        got, want = alone.evaluate(trainer.model), full.evaluate(trainer.model)
    finally:
        trainer.close()
    assert alone._baselines is None and full._baselines is not None
    assert "win_rate" not in got and "percent_improvement" not in got
    assert got["rescued_share"] == want["win_rate"] == want["rescued_share"]
