"""Training: TorchRL env specs, the recurrent model's resets, PPO smoke run, checkpoints."""

from __future__ import annotations

import argparse
import csv
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import InteractionType, set_interaction_type
from torchrl.envs.utils import check_env_specs

from fireevac.cli.train import add_train_arguments, run_train
from fireevac.config import ConfigError, SimConfig
from fireevac.core.sim import Sim
from fireevac.envs.torchrl_env import FireEvacTorchEnv
from fireevac.train.checkpoint import (
    CheckpointError,
    atomic_torch_save,
    latest_checkpoint,
    load_checkpoint,
    shapes_of,
)
from fireevac.train.collector import RolloutCollector
from fireevac.train.model import PREV_ACTION, STATE_C, STATE_H, ActorCritic, ModelConfig, RecurrentCore
from fireevac.train.policy import TrainedTeam, load_policy, model_from_checkpoint
from fireevac.train.ppo import TrainConfig, resume

SMALL = [
    "frames_per_batch=256",
    "sub_batch_size=128",
    "num_envs=8",
    "num_epochs=2",
    "eval_episodes=4",
    "eval_interval=0",
    "checkpoint_interval=512",
    "progress=false",
    "imitation.frames=256",
    "imitation.num_envs=8",
    "imitation.epochs=1",
    "imitation.batch_frames=256",
    "imitation.dagger_rounds=1",
    "imitation.dagger_frames=64",
    "imitation.dagger_epochs=1",
]
"""A training run in seconds: tiny batches and a tiny imitation warm start."""


def _model(sim: Sim, scale: float = 0.3, seed: int = 0) -> ActorCritic:
    """A randomly initialised model whose actions clearly depend on its memory."""
    torch.manual_seed(seed)
    m = ActorCritic(sim.layout, (sim.H, sim.W))
    with torch.no_grad():
        for p in m.parameters():
            p.normal_(0.0, scale)
    return m


# ----------------------------------------------------------------------------
# environment
# ----------------------------------------------------------------------------
def test_check_env_specs():
    env = FireEvacTorchEnv(4, seed=0)
    check_env_specs(env)
    td = env.reset()
    assert td["observation", "grid"].dtype == torch.uint8
    assert td["observation", "vector"].shape == (4, env.sim.vector_size)
    assert bool(td["is_init"].all())


def test_partial_reset_touches_only_flagged_envs():
    env = FireEvacTorchEnv(6, seed=1)
    td = env.reset()
    rng = np.random.default_rng(0)
    done = torch.zeros(6, 1, dtype=torch.bool)
    for _ in range(200):
        a = rng.uniform(env.sim.action_low, env.sim.action_high, (6, 5)).astype(np.float32)
        td.set("action", torch.from_numpy(a))
        td = env.step(td)["next"]
        done = td["done"]
        if done.any() and not done.all():
            break
    assert done.any() and not done.all()
    t_before = env.sim.state.t.copy()
    vec_before = td["observation", "vector"].clone()
    inp = td.clone()
    inp.set("_reset", done)
    out = env.reset(inp)
    d = done.squeeze(-1).numpy()
    assert (env.sim.state.t[d] == 0).all() and (env.sim.state.t[~d] == t_before[~d]).all()
    assert torch.equal(out["is_init"].squeeze(-1), done.squeeze(-1))
    assert not out["done"].any()
    assert torch.equal(out["observation", "vector"][~done.squeeze(-1)], vec_before[~done.squeeze(-1)])


def test_frozen_env_stays_done_until_reset():
    env = FireEvacTorchEnv(2, seed=3)
    td = env.reset()
    a = torch.tensor(env.sim.action_high).expand(2, 5).clone()
    for _ in range(150):
        td.set("action", a)
        td = env.step(td)["next"]
        if td["done"].any():
            break
    b = int(td["done"].squeeze(-1).nonzero()[0])
    td.set("action", a)
    again = env.step(td)["next"]
    assert bool(again["done"][b]) and float(again["reward"][b]) == 0.0


def test_end_flags_are_the_cores_whatever_the_outcome():
    """Guided evacuees cut at T_max (``stop_on_capture=False``) are truncated episodes although their
    outcome code is "intercepted": the flags come from the core, not from ranking the outcome."""
    from fireevac.core.outcome import INTERCEPTED
    from fireevac.policies.scripted import ScriptedTeam

    env = FireEvacTorchEnv(8, config=SimConfig.from_kwargs(stop_on_capture=False, max_steps=25), seed=0)
    team = ScriptedTeam(env.sim)
    td = env.reset()
    for _ in range(25):
        obs = {"vector": td["observation", "vector"].numpy(), "grid": td["observation", "grid"].numpy()}
        td.set("action", torch.from_numpy(np.asarray(team.act(obs, td["is_init"].squeeze(-1).numpy()), np.float32)))
        td = env.step(td)["next"]
    done, trunc, term = (td[k].squeeze(-1).numpy() for k in ("done", "truncated", "terminated"))
    assert done.all() and np.array_equal(trunc, env.sim.state.truncated) and np.array_equal(term, ~trunc)
    guided = trunc & (td["info", "outcome"].squeeze(-1).numpy() == INTERCEPTED)
    assert guided.any(), "no intercepted evacuee still guided at T_max: pick another seed"


# ----------------------------------------------------------------------------
# model: action bounds and recurrent resets
# ----------------------------------------------------------------------------
@pytest.mark.parametrize("bias", [-50.0, 0.0, 50.0])
def test_actions_stay_inside_bounds(bias):
    sim = Sim(8)
    sim.reset(0)
    m = _model(sim, scale=0.05)
    with torch.no_grad():
        m.actor_head[-1].bias[:5] = bias  # the Normal's mean, far outside [-1, 1] before the tanh
    low, high = torch.tensor(sim.action_low), torch.tensor(sim.action_high)
    td = TensorDict(
        {
            ("observation", "vector"): torch.from_numpy(sim.obs_vector.copy()),
            ("observation", "grid"): torch.from_numpy(sim.obs_grid.astype(np.float32)),
            "is_init": torch.ones(8, 1, dtype=torch.bool),
        },
        [8],
    )
    for mode in (InteractionType.RANDOM, InteractionType.DETERMINISTIC):
        with torch.no_grad(), set_interaction_type(mode):
            out = m.actor(td.clone())
        a = out["action"]
        assert bool(((a >= low) & (a <= high)).all()), a
        assert bool(torch.isfinite(out["action_log_prob"]).all())
    team = TrainedTeam(m, sim)
    acts = team.act({"vector": sim.obs_vector, "grid": sim.obs_grid}, np.ones(8, bool))
    assert ((acts >= sim.action_low) & (acts <= sim.action_high)).all()
    sim.step(acts)  # accepted by the core


def test_sequence_mode_matches_step_mode():
    torch.manual_seed(0)
    core = RecurrentCore(6, 5, num_layers=2)
    N, T = 3, 11
    x = torch.randn(N, T, 6)
    is_init = torch.rand(N, T) < 0.25
    is_init[1] = False
    is_init[2, 0] = True
    h0, c0 = torch.randn(N, 2, 5), torch.randn(N, 2, 5)
    with torch.no_grad():
        seq = core.sequence(x, is_init, h0, c0)
        h, c, ref = h0, c0, []
        for t in range(T):
            y, h, c = core.step(x[:, t], is_init[:, t], h, c)
            ref.append(y)
    assert torch.allclose(seq, torch.stack(ref, 1), atol=1e-6)


def test_training_sequences_reproduce_collection_log_probs():
    """The PPO update sees the policy of the collection: the same log-probs from the stored states,
    and clearly different ones if the resets inside a sequence or the stored states were ignored."""
    env = FireEvacTorchEnv(4, seed=5)
    m = _model(env.sim, scale=0.1)
    col = RolloutCollector(env, m, frames_per_batch=4 * 60)
    batch, _ = col.collect()
    data = batch[:, :-1]
    assert data["is_init"][:, 1:].any(), "expected episodes to end inside the rollout"

    def max_err(rows, **replace):
        inp = rows.select("observation", "is_init", STATE_H, STATE_C, PREV_ACTION).clone()
        for k, v in replace.items():
            inp.set(k, v(inp.get(k)))
        with torch.no_grad():
            lp = m.actor.get_dist(inp).log_prob(rows["action"])
        return float((lp - rows["action_log_prob"]).abs().max())

    for L in (60, 15):
        rows = data.reshape(4, 60 // L, L).reshape(-1, L)
        assert max_err(rows) < 0.02
        assert max_err(rows, is_init=torch.zeros_like) > 0.05
        if L == 15:
            assert max_err(rows, recurrent_state_h=torch.zeros_like, recurrent_state_c=torch.zeros_like) > 0.05
        assert max_err(rows, prev_action=torch.zeros_like) > 0.05  # the previous action is an input (spec v2)


def _run_batched(sim_b: Sim, team: TrainedTeam, steps: int, reset_memory: bool = True):
    """Step ``sim_b`` with auto-reset; return each env's episodes as (seed, actions)."""
    B = sim_b.num_envs
    first = np.ones(B, bool)
    episodes: list[list[tuple[int, list[np.ndarray]]]] = [[] for _ in range(B)]
    for b in range(B):
        episodes[b].append((int(sim_b.state.episode_seed[b]), []))
    for _ in range(steps):
        a = team.act({"vector": sim_b.obs_vector, "grid": sim_b.obs_grid}, first if reset_memory else first & False)
        for b in range(B):
            episodes[b][-1][1].append(a[b].copy())
        res = sim_b.step(a, auto_reset=True)
        first[:] = False
        for b in res.final_index:
            first[b] = True
            episodes[b].append((int(sim_b.state.episode_seed[b]), []))
    return episodes


def test_recurrent_reset_batch_equals_one_at_a_time():
    """Episodes of different lengths in one batch get the actions they get when run alone."""
    B = 4
    sim_b = Sim(B)
    sim_b.reset(np.array([11, 22, 33, 44], dtype=np.uint64))
    m = _model(sim_b, scale=0.3)
    episodes = _run_batched(sim_b, TrainedTeam(m, sim_b), steps=120)
    lengths = [len(a) for eps in episodes for _, a in eps[:-1]]
    assert len(lengths) >= 3 and len(set(lengths)) >= 2, lengths
    sim_1 = Sim(1)
    checked = 0
    for eps in episodes:
        for seed, actions in eps:
            if not actions:
                continue
            sim_1.reset(np.array([seed], dtype=np.uint64))
            alone = TrainedTeam(m, sim_1)
            first = np.ones(1, bool)
            for a_batch in actions:
                a = alone.act({"vector": sim_1.obs_vector, "grid": sim_1.obs_grid}, first)
                first[:] = False
                np.testing.assert_allclose(a[0], a_batch, atol=1e-3)
                sim_1.step(a, auto_reset=False)
            checked += 1
    assert checked >= B + 2
    # the test has teeth: without resetting the memory at episode starts, later episodes differ
    sim_b.reset(np.array([11, 22, 33, 44], dtype=np.uint64))
    leaky = _run_batched(sim_b, TrainedTeam(m, sim_b), steps=120, reset_memory=False)
    second = [(eps[1][1], leak[1][1]) for eps, leak in zip(episodes, leaky, strict=True) if len(eps) > 2]
    assert any(not np.allclose(np.array(a), np.array(b)[: len(a)], atol=1e-4) for a, b in second)


# ----------------------------------------------------------------------------
# configuration
# ----------------------------------------------------------------------------
def test_config_overrides_yaml_and_errors(tmp_path):
    sets = ["total_frames=20480", "num_envs=8", "seed=3", "model.lstm_hidden=32", "lr=5e-5"]
    cfg = TrainConfig().with_overrides(sets)
    assert cfg.lr == 5e-5  # YAML reads 5e-5 as a string; the field's type wins
    assert (cfg.total_frames, cfg.num_envs, cfg.seed, cfg.model.lstm_hidden) == (20480, 8, 3, 32)
    p = tmp_path / "c.yaml"
    p.write_text(cfg.to_yaml())
    assert TrainConfig.from_yaml(p) == cfg
    assert TrainConfig().gamma == 0.99 and TrainConfig().adam_betas == (0.9, 0.99)
    with pytest.raises(ConfigError, match="total_frames"):
        TrainConfig().with_overrides(["total_frame=5"])
    with pytest.raises(ConfigError, match="model.lstm_hidden"):
        TrainConfig().with_overrides(["model.lstm_hiden=5"])
    with pytest.raises(ConfigError, match="multiple of num_envs"):
        TrainConfig(num_envs=7)
    with pytest.raises(ConfigError):
        TrainConfig().with_overrides(["sim.no_such_key=1"])
    # the imitation section: its own keys, the shared ones refused
    cfg = TrainConfig().with_overrides(["imitation.dagger_rounds=4", "warm_start=none"])
    assert cfg.imitation.dagger_rounds == 4 and not cfg.warm_started and cfg.ppo_lr == cfg.lr
    assert TrainConfig().warm_started and TrainConfig().ppo_lr == TrainConfig().warm_start_lr
    assert TrainConfig(gamma=0.9).imitation_config().gamma == 0.9
    with pytest.raises(ConfigError, match="imitation.gamma follows"):
        TrainConfig().with_overrides(["imitation.gamma=0.9"])
    with pytest.raises(ConfigError, match="imitation.verbose follows the training config's progress"):
        TrainConfig().with_overrides(["imitation.verbose=true"])  # a setting that exists, named so
    assert TrainConfig(progress=True).imitation_config().verbose
    with pytest.raises(ConfigError, match="imitation.dagger_round"):
        TrainConfig().with_overrides(["imitation.dagger_round=4"])
    with pytest.raises(ConfigError, match="warm_start must be"):
        TrainConfig(warm_start="bc")
    p.write_text("- just\n- a list\n")
    with pytest.raises(ConfigError, match="mapping"):
        TrainConfig.from_yaml(p)


# ----------------------------------------------------------------------------
# checkpoints
# ----------------------------------------------------------------------------
def test_loading_refuses_non_checkpoints(tmp_path):
    sim = Sim(2)
    text = tmp_path / "notes.pt"
    text.write_text("not a checkpoint")
    with pytest.raises(CheckpointError, match="not a fireevac checkpoint"):
        load_policy(text, sim)
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(3)}, other)
    with pytest.raises(CheckpointError, match="not a fireevac checkpoint"):
        load_checkpoint(other)
    evil = tmp_path / "evil.pt"
    torch.save({"format": "fireevac-ppo-checkpoint", "obj": argparse.Namespace(a=1)}, evil)
    with pytest.raises(CheckpointError, match="Python objects other than tensors"):
        load_checkpoint(evil)
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "missing.pt")
    with pytest.raises(CheckpointError, match="without a policy or checkpoints"):
        load_checkpoint(tmp_path)


def test_atomic_save_never_leaves_a_torn_file(tmp_path, monkeypatch):
    path = tmp_path / "ckpt.pt"
    atomic_torch_save({"x": torch.ones(2)}, path)

    def torn(obj, f):
        f.write(b"partial")
        raise KeyboardInterrupt

    monkeypatch.setattr(torch, "save", torn)
    with pytest.raises(KeyboardInterrupt):
        atomic_torch_save({"x": torch.zeros(2)}, path)
    monkeypatch.undo()
    assert torch.equal(torch.load(path, weights_only=True)["x"], torch.ones(2))
    assert [p.name for p in tmp_path.iterdir()] == ["ckpt.pt"]


# ----------------------------------------------------------------------------
# training smoke run, resume, CLI
# ----------------------------------------------------------------------------
def _train_args(tmp_path: Path, *extra: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_train_arguments(parser)
    sets = [a for s in [*SMALL, f"runs_dir={tmp_path}", *extra] for a in ("--set", s)]
    return parser.parse_args(sets)


def _scalars(run: Path) -> dict[str, list[tuple[int, float]]]:
    out: dict[str, list[tuple[int, float]]] = {}
    with open(run / "scalars.csv") as f:
        for row in csv.DictReader(f):
            out.setdefault(row["tag"], []).append((int(row["frames"]), float(row["value"])))
    return out


def test_train_smoke_resume_and_load(tmp_path):
    assert run_train(_train_args(tmp_path, "total_frames=1024", "name=smoke")) == 0
    (run,) = list(tmp_path.glob("smoke__1__*"))
    assert (run / "config.yaml").is_file() and list(run.glob("events.out.tfevents.*"))
    tags = _scalars(run)
    for tag in ("charts/episodic_return", "charts/win_rate", "charts/SPS", "losses/loss_objective",
                "losses/loss_critic", "losses/loss_entropy", "eval/win_rate"):  # fmt: skip
        assert tag in tags, tag
    assert all(math.isfinite(v) for tag, vals in tags.items() if tag.startswith("losses/") for _, v in vals)
    ckpt = load_checkpoint(latest_checkpoint(run))
    assert ckpt["frames"] == 1024 and ckpt["package_version"]
    # the default recipe: an imitation warm start (logged, checkpointed and evaluated at 0 PPO frames),
    # then PPO at warm_start_lr; policy.pt is the best-evaluated checkpoint
    assert ckpt["imitation"]["frames"] == 256 + 64
    assert tags["imitation/frames"] == [(0, 320.0)]
    assert tags["eval/win_rate"][0][0] == 0 and tags["eval/win_rate"][-1][0] == 1024
    assert tags["charts/learning_rate"][0][1] == pytest.approx(TrainConfig().warm_start_lr)
    best = max(v for _, v in tags["eval/win_rate"])
    policy = load_checkpoint(run / "policy.pt")
    assert "optimizer" not in policy and policy["last_eval"]["win_rate"] == pytest.approx(best)
    assert ckpt["best"]["win_rate"] == pytest.approx(best)
    assert Path(load_checkpoint(run)["path"]).name == "policy.pt"  # a run folder stands for its policy
    from fireevac import cli

    argv = ["evaluate", "--policy", str(run), "--episodes", "2", "--no-progress", "--records", str(tmp_path / "r.csv")]
    assert cli.main(argv) == 0  # ... for the evaluation harness too
    steps = ckpt["optimizer"]["state"][0]["step"].item()
    assert steps == 4 * 2 * 2  # batches x epochs x sub-batches

    # resume continues the frame count and the optimizer state to the new total
    resume(run, total_frames=1536)
    ckpt2 = load_checkpoint(latest_checkpoint(run))
    assert ckpt2["frames"] == 1536 and ckpt2["imitation"].keys() == ckpt["imitation"].keys()
    assert ckpt2["imitation"]["frames"] == ckpt["imitation"]["frames"]
    assert ckpt2["optimizer"]["state"][0]["step"].item() == steps + 2 * 2 * 2
    frames = [f for f, _ in _scalars(run)["losses/loss_objective"]]
    assert frames == sorted(frames) and frames[-1] == 1536 and len(set(frames)) == len(frames)

    # the checkpoint is a policy for the evaluation harness and the demo
    sim = Sim(3)
    sim.reset(7)
    team = load_policy(run, sim)
    a = team.act({"vector": sim.obs_vector, "grid": sim.obs_grid}, np.ones(3, bool))
    assert a.shape == (3, 5) and np.isfinite(a).all()

    # a checkpoint for another observation shape is refused with a clear message
    small = tmp_path / "small.txt"
    small.write_text("\n".join(["." * 10] * 10) + "\n")
    with pytest.raises(CheckpointError, match="grid"):
        load_policy(run, Sim(2, map=small, scenario="derived"))

    # --init starts a new run from the weights (and model sizes) of a checkpoint, with a fresh optimizer
    from fireevac.train.ppo import Trainer

    cfg = TrainConfig().with_overrides([*SMALL, "model.lstm_hidden=32", f"init_checkpoint={latest_checkpoint(run)}"])
    tr = Trainer(cfg, tmp_path / "init")
    try:
        assert tr.cfg.model.lstm_hidden == ckpt2["config"]["model"]["lstm_hidden"] and tr.frames == 0
        for k, v in tr.model.state_dict().items():
            assert torch.equal(v, ckpt2["model"][k]), k
        assert not tr.optim.state
    finally:
        tr.close()

    # resume refuses --config and other --set keys
    parser = argparse.ArgumentParser()
    add_train_arguments(parser)
    assert run_train(parser.parse_args(["--resume", str(run), "--set", "seed=2"])) == 2


def test_paper_recipe_without_warm_start(tmp_path):
    """warm_start=none is the paper's PPO from scratch: no imitation, the paper's learning rate, and
    with select_best=false the run's policy is its last checkpoint."""
    args = _train_args(tmp_path, "total_frames=256", "name=paper", "warm_start=none", "select_best=false")
    assert run_train(args) == 0
    (run,) = list(tmp_path.glob("paper__1__*"))
    tags = _scalars(run)
    assert not any(t.startswith("imitation/") for t in tags)
    assert [f for f, _ in tags["eval/win_rate"]] == [256]
    assert tags["charts/learning_rate"][0][1] == pytest.approx(3e-4)
    ckpt = load_checkpoint(latest_checkpoint(run))
    assert not ckpt["imitation"] and ckpt["frames"] == 256
    policy = load_checkpoint(run / "policy.pt")
    for k, v in ckpt["model"].items():
        assert torch.equal(v, policy["model"][k]), k


def test_target_kl_stops_the_epochs_of_a_batch(tmp_path):
    """With a tiny target_kl a batch stops after its first gradient step; without one it runs every epoch;
    the diagnostics of the batch are logged."""
    from fireevac.train.ppo import Trainer

    base = TrainConfig(frames_per_batch=256, sub_batch_size=128, num_envs=8, num_epochs=3, progress=False,
                       eval_interval=0, checkpoint_interval=0, warm_start="none")  # fmt: skip
    full = Trainer(base, tmp_path / "full")
    _, losses = full.iterate()
    full.close()
    assert losses["updates"] == 3 * 2
    assert 0 <= losses["moved/llr"] <= 1 and losses["action_scale/llr.r"] > 0
    early = Trainer(TrainConfig(**{**base.__dict__, "target_kl": 1e-9}), tmp_path / "early")
    _, losses = early.iterate()
    early.close()
    assert losses["updates"] <= 2  # the first step starts from the collecting policy itself (KL ~0)


def test_relative_features_match_hand_computed_offsets():
    from fireevac.train.model import RelativeFeatures

    sim = Sim(1)
    f = RelativeFeatures(sim.layout.obs, (sim.H, sim.W))
    v = torch.zeros(1, sim.vector_size)
    span = torch.tensor([sim.H - 1.0, sim.W - 1.0])
    v[0, 0:2] = torch.tensor([7.0, 15.0]) / span  # HLR
    v[0, 4:6] = torch.tensor([17.0, 5.0]) / span  # LLR
    v[0, 8:11] = torch.tensor([1.0, 10.0 / 24, 12.0 / 24])  # evacuee visible at (10, 12)
    out = f(v).view(2, 6)
    s = math.sqrt(0.5)
    S = float(max(sim.H, sim.W))
    assert torch.allclose(out[0], torch.tensor([3 / S, -3 / S, math.hypot(3, 3) / S, -s, -s, -0.75]), atol=1e-5)
    assert torch.allclose(out[1], torch.tensor([-7 / S, 7 / S, math.hypot(7, 7) / S, s, s, 0.25]), atol=1e-5)
    v[0, 8] = 0.0
    v[0, 9:11] = 0.0  # unseen: all zero
    assert not f(v).any()


def test_model_sizes_are_configuration():
    sim = Sim(1)
    cfg = ModelConfig(cnn_channels=(4, 8), cnn_kernels=(3, 3), cnn_strides=(2, 2), lstm_hidden=16, lstm_layers=2)
    m = ActorCritic(sim.layout, (sim.H, sim.W), cfg)
    assert m.trunk.core.lstm.hidden_size == 16 and m.trunk.core.lstm.num_layers == 2
    with pytest.raises(ValueError, match="equal length"):
        ActorCritic(sim.layout, (25, 25), ModelConfig(cnn_kernels=(3, 3)))


def test_every_setting_has_a_docstring_in_help():
    import dataclasses

    from fireevac.cli.train import field_docs, settings_help
    from fireevac.train.imitation import ImitationConfig

    for cls in (TrainConfig, ModelConfig, ImitationConfig):
        docs = field_docs(cls)
        missing = [f.name for f in dataclasses.fields(cls) if not docs.get(f.name)]
        assert not missing, f"{cls.__name__} fields without a docstring: {missing}"
    text = settings_help()
    assert "total_frames = 3000000" in text or "total_frames = " in text
    assert "model.lstm_hidden" in text


def test_interrupted_run_says_how_to_resume(tmp_path, monkeypatch, capsys):
    from fireevac.train.ppo import Trainer

    real = Trainer.iterate
    calls = {"n": 0}

    def iterate(self):
        calls["n"] += 1
        if calls["n"] == 3:  # after the checkpoint at 512 frames
            raise KeyboardInterrupt
        return real(self)

    monkeypatch.setattr(Trainer, "iterate", iterate)
    args = _train_args(tmp_path, "total_frames=2048", "name=stop", "warm_start=none")
    assert run_train(args) == 130
    (run,) = list(tmp_path.glob("stop__1__*"))
    err = capsys.readouterr().err
    assert f"fireevac train --resume {run}" in err and "ckpt_0000000512.pt" in err
    monkeypatch.setattr(Trainer, "iterate", real)
    resume(run)
    assert load_checkpoint(latest_checkpoint(run))["frames"] == 2048


def test_thread_counts_never_exceed_the_cores():
    import os

    from fireevac.train.ppo import usable_threads

    cores = len(os.sched_getaffinity(0))
    assert usable_threads(cores + 7) == cores and usable_threads(1) == 1 and usable_threads(0) == 1


def test_keep_checkpoints_below_one_is_refused_and_the_newest_is_never_pruned(tmp_path):
    """keep_checkpoints=0 trained to the end, pruned every checkpoint and left
    no policy.  Values below 1 are refused up front, and pruning always keeps the newest."""
    from fireevac.train.checkpoint import prune_checkpoints

    with pytest.raises(ConfigError, match="keep_checkpoints must be an integer >= 1"):
        TrainConfig(keep_checkpoints=0)
    folder = tmp_path / "checkpoints"
    folder.mkdir()
    for frames in (1024, 2048, 4096):
        (folder / f"ckpt_{frames:010d}.pt").write_bytes(b"x")
    prune_checkpoints(tmp_path, 0)
    assert sorted(p.name for p in folder.iterdir()) == ["ckpt_0000004096.pt"]
    prune_checkpoints(tmp_path, 3)
    assert sorted(p.name for p in folder.iterdir()) == ["ckpt_0000004096.pt"]


def test_checkpoints_from_before_the_previous_action_still_load():
    """A checkpoint whose model config predates ``previous_action`` holds a network without that
    input: it loads as such and acts; a current one has the input and its actions depend on it."""
    sim = Sim(2)
    old = ActorCritic(sim.layout, (sim.H, sim.W), ModelConfig(previous_action=False))  # fmt: skip
    config = TrainConfig().to_dict()
    del config["model"]["previous_action"]
    shapes = shapes_of(sim.vector_size, (sim.grid_channels, sim.H, sim.W), sim.action_size)
    loaded = model_from_checkpoint({"config": config, "shapes": shapes, "model": old.state_dict()})
    assert not loaded.cfg.previous_action and loaded.trunk.encoder.action_size == 0
    sim.reset(np.array([1, 2], dtype=np.uint64))
    obs = {"vector": sim.obs_vector, "grid": sim.obs_grid}
    assert TrainedTeam(loaded, sim).act(obs, np.ones(2, bool)).shape == (2, sim.action_size)
    new = _model(sim)
    assert new.cfg.previous_action and new.trunk.encoder.action_size == sim.action_size
    team = TrainedTeam(new, sim)
    a0 = team.act(obs, np.ones(2, bool))
    team._prev = torch.as_tensor(sim.action_high, dtype=torch.float32).expand(2, -1).clone()
    h, c = team._h.clone(), team._c.clone()
    a_high = team.act(obs, np.zeros(2, bool))
    team._prev.zero_()
    team._h, team._c = h, c
    a_zero = team.act(obs, np.zeros(2, bool))
    assert not np.allclose(a_high, a_zero)
    team._prev = torch.ones(2, sim.action_size) * 3.0
    team._h, team._c = h * 0, c * 0
    assert np.allclose(team.act(obs, np.ones(2, bool)), a0)  # zero at an episode start, whatever was before


def test_noise_anneal_caps_the_action_scale_and_checkpoints_record_it(tmp_path):
    """noise_anneal_start: no cap before it, then a cap falling geometrically from noise_anneal_from to
    noise_anneal_to; each batch's cap is logged, bounds its sampled actions' scale and is what a checkpoint
    (and so a loaded policy) carries."""
    from fireevac.train.ppo import Trainer, noise_cap

    cfg = TrainConfig(total_frames=1000, noise_anneal_start=0.5, noise_anneal_from=1.0, noise_anneal_to=0.01)
    assert noise_cap(cfg, 0) is None and noise_cap(cfg, 499) is None
    assert noise_cap(cfg, 500) == pytest.approx(1.0) and noise_cap(cfg, 1000) == pytest.approx(0.01)
    assert noise_cap(cfg, 750) == pytest.approx(0.1)
    assert noise_cap(TrainConfig(), 10**9) is None
    base = dict(frames_per_batch=256, sub_batch_size=128, num_envs=8, num_epochs=1, progress=False,
                eval_interval=0, checkpoint_interval=0, warm_start="none")  # fmt: skip
    given = TrainConfig(**base, total_frames=512, noise_anneal_start=0.0, noise_anneal_to=0.05)
    t = Trainer(given, tmp_path / "a")
    _, first = t.iterate()
    _, second = t.iterate()
    assert first["scale_max"] == pytest.approx(1.0) and second["scale_max"] == pytest.approx(0.05**0.5)
    assert max(second[k] for k in second if k.startswith("action_scale/")) <= second["scale_max"] + 1e-6
    ckpt = load_checkpoint(t.checkpoint())
    t.close()
    assert ckpt["config"]["model"]["scale_max"] == pytest.approx(0.05**0.5)
    assert model_from_checkpoint(ckpt).dist.scale_max == pytest.approx(0.05**0.5)
    assert given.model.scale_max is None  # the caller's config is left as it was
    with pytest.raises(ConfigError, match="noise_anneal_to"):
        TrainConfig(noise_anneal_from=0.2, noise_anneal_to=0.5)
    with pytest.raises(ConfigError, match="noise_anneal_to .* must be > model.scale_min"):
        TrainConfig(noise_anneal_to=1e-4)
    with pytest.raises(ConfigError, match="collector=local"):
        TrainConfig(noise_anneal_start=0.5, collector="ray")


def test_validation_of_the_network_in_memory_equals_its_checkpoint_and_runs_the_panic_conditions_once(
    tmp_path, monkeypatch
):
    """The trainer's evaluation takes the network as it is: the same numbers as its checkpoint file
    evaluated through the registry, the conditions without rescuers run at the first evaluation only,
    and the network's training mode kept."""
    import fireevac.eval.runner as runner
    from fireevac.eval import EvalConfig, evaluate_cell
    from fireevac.eval.scenarios import EvalError
    from fireevac.train.evaluation import Validation, cell_metrics
    from fireevac.train.imitation import save_checkpoint

    sim = Sim(1)
    model = _model(sim).train()
    path = save_checkpoint(model, TrainConfig(), tmp_path / "net.pt")
    ec = EvalConfig(episodes=6, seed=40, batch_size=6)
    from_file = cell_metrics(evaluate_cell(str(path), "I", 0.0, eval_config=ec, base=SimConfig()))
    ran: list[str] = []
    run_condition = runner.run_condition
    monkeypatch.setattr(runner, "run_condition", lambda cond, *a, **k: ran.append(cond) or run_condition(cond, *a, **k))
    validation = Validation(SimConfig(), episodes=6, seed=40)
    assert validation.evaluate(model) == from_file
    assert validation.evaluate(model) == from_file
    assert sorted(ran) == ["panic", "rational", "rescue", "rescue"]
    assert model.training
    with pytest.raises(EvalError, match="other seeds"):
        evaluate_cell(lambda s: TrainedTeam(model, s), "I", 0.0, eval_config=EvalConfig(episodes=6, seed=41),
                      baselines=validation._baselines)  # fmt: skip
