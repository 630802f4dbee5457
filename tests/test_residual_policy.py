"""The residual policy over the scripted team (model.scripted_hint): its penalty (TrainConfig.residual_coef),
a prior centred on the proposal so that PPO's corrections must earn their advantage, and the measure of how
it moves the proposal (diagnostics.residual_moves)."""

from __future__ import annotations

import dataclasses
import shutil

import pytest
import torch

from fireevac.train.config import TrainConfig
from fireevac.train.loss import LossSettings, ppo_loss
from fireevac.train.ppo import Trainer, batch_tensors, total_loss

TINY = [
    "frames_per_batch=128", "sub_batch_size=64", "num_envs=4", "num_epochs=4", "progress=false",
    "eval_episodes=2", "eval_interval=0", "checkpoint_interval=0", "warm_start=none", "torch_threads=1",
    "sim_threads=1", "model.architecture=generalist", "model.scripted_hint=true", "lr=3e-3",
]  # fmt: skip


def _last(run, tag: str) -> float:
    with open(run / "scalars.csv") as f:
        values = [float(line.split(",")[3]) for line in f.read().splitlines()[1:] if line.split(",")[2] == tag]
    return values[-1]


def test_the_penalty_is_the_squared_distance_from_the_proposal_and_pulls_toward_it(tmp_path):
    trainer = Trainer(TrainConfig().with_overrides([*TINY, "residual_coef=2.0"]), tmp_path / "run")
    try:
        b = trainer.model.prepare_inputs(batch_tensors(trainer.collector.collect()[0]))
        sub = {k: b[k][:, :16] for k in ("vector", "grid", "is_init", "prev_action", "action", "log_prob",
                                         "mem_vector", "mem_grid", "scripted_hint") if k in b}  # fmt: skip
        sub["h0"], sub["c0"] = b["h"][:, 0], b["c"][:, 0]
        sub["advantage"], sub["value_target"] = torch.zeros(4, 16, 1), torch.zeros(4, 16, 1)
        out = ppo_loss(trainer.model, sub, LossSettings.from_config(trainer.cfg))
        assert out["residual"] == 0.0 and out["loss_residual"] == 0.0  # the untrained network is the proposal
        head = trainer.model.actor_head
        last = [m for m in head.modules() if isinstance(m, torch.nn.Linear)][-1]
        with torch.no_grad():
            last.bias.add_(0.1)  # every location (and scale) moved away from the proposal
        out = ppo_loss(trainer.model, sub, LossSettings.from_config(trainer.cfg))
        assert out["residual"] > 0 and out["loss_residual"].item() == pytest.approx(2.0 * float(out["residual"]))
        parts = ("loss_objective", "loss_critic", "loss_entropy", "loss_residual")
        assert total_loss(out).item() == pytest.approx(sum(out[k].item() for k in parts))
        last.bias.grad = None
        out["loss_residual"].backward()
        D = trainer.model.action_size
        assert (last.bias.grad[:D] > 0).any()  # descending it moves the locations back toward the proposal
    finally:
        trainer.close()


def test_the_penalty_needs_a_residual_policy():
    from fireevac.settings import ConfigError

    with pytest.raises(ConfigError, match="^residual_coef .*model.scripted_hint=true"):
        TrainConfig().with_overrides([*TINY, "model.scripted_hint=false", "residual_coef=1"])


def test_a_penalised_run_stays_nearer_the_proposal(tmp_path):
    runs = {}
    for name, extra in (("free", []), ("held", ["residual_coef=50"])):
        Trainer(TrainConfig().with_overrides([*TINY, "total_frames=512", *extra]), tmp_path / name).train()
        runs[name] = _last(tmp_path / name, "losses/residual")
    assert runs["free"] > 0 and runs["held"] < 0.5 * runs["free"], runs


def test_residual_moves_are_zero_for_the_proposal_and_a_constant_for_a_biased_head(tmp_path):
    from fireevac.train.checkpoint import load_checkpoint
    from fireevac.train.diagnostics import residual_moves

    trainer = Trainer(TrainConfig().with_overrides(TINY), tmp_path / "run")
    untrained = shutil.copy(trainer.checkpoint(), tmp_path / "untrained.pt")
    name, last = [(n, m) for n, m in trainer.model.named_modules() if isinstance(m, torch.nn.Linear)
                  and n.startswith("actor_head")][-1]  # fmt: skip
    with torch.no_grad():
        last.bias[: trainer.model.action_size] += 0.2  # the same push of every location in every state
    biased = trainer.checkpoint()
    trainer.close()
    assert not torch.equal(
        load_checkpoint(untrained)["model"][f"{name}.bias"], load_checkpoint(biased)["model"][f"{name}.bias"]
    )
    zero = residual_moves(str(untrained), "env-I", episodes=4)
    assert [m["action"] for m in zero] == ["hlr.r", "hlr.theta", "llr.r", "llr.theta", "llr.psi"]
    assert all(m["mean"] == 0.0 and m["mean_abs"] == 0.0 for m in zero)
    moved = residual_moves(str(biased), "crowd4", episodes=4)
    assert len(moved) == 2 + 3 * 2  # one HLR and two LLRs
    llr = [m for m in moved if m["action"].startswith("llr")]  # the LLRs' head's last layer was pushed
    assert len(llr) == 6 and all(m["mean"] > 0 and m["mean"] == pytest.approx(m["mean_abs"]) for m in llr)
    with pytest.raises(ValueError, match="not a residual policy"):
        residual_moves("scripted", "env-I", episodes=2)
    plain = Trainer(TrainConfig().with_overrides([*TINY, "model.scripted_hint=false"]), tmp_path / "plain")
    plain_path = plain.checkpoint()
    plain.close()
    with pytest.raises(ValueError, match="not a residual policy"):
        residual_moves(str(plain_path), "env-I", episodes=2)
    with pytest.raises(ValueError, match="Env-I study row"):
        residual_moves(str(untrained), "env-II", episodes=2)


def test_pinned_numbers_are_the_proposal_and_carry_no_gradient(tmp_path):
    trainer = Trainer(TrainConfig().with_overrides([*TINY, "model.pinned_actions=[llr.psi]"]), tmp_path / "run")
    try:
        model = trainer.model
        psi = model.layout.action_names.index("llr.psi")
        assert model.dist.pinned.tolist() == [name == "llr.psi" for name in model.layout.action_names]
        heads = model.actor_head.heads  # the last layer of each kind's head: [loc | scale] of its components
        hlr, llr = heads["hlr"][-1], heads["llr"][-1]  # llr: r, theta, psi
        with torch.no_grad():
            hlr.bias[:2] += 0.3  # a residual in every number, the pinned one included
            llr.bias[:3] += 0.3
        b = model.prepare_inputs(batch_tensors(trainer.collector.collect()[0]))
        action, hint = b["action"][:, :-1], b["scripted_hint"][:, :-1]  # the tail column holds no action
        assert torch.equal(action[..., psi], hint[..., psi])  # sampled: the proposal itself
        assert not torch.equal(action[..., :psi], hint[..., :psi])  # the free numbers moved
        sub = {k: b[k][:, :16] for k in ("vector", "grid", "is_init", "prev_action", "action", "log_prob",
                                         "mem_vector", "mem_grid", "scripted_hint") if k in b}  # fmt: skip
        sub["h0"], sub["c0"] = b["h"][:, 0], b["c"][:, 0]
        sub["advantage"], sub["value_target"] = torch.randn(4, 16, 1), torch.zeros(4, 16, 1)
        loc, scale, _ = model.evaluate(sub["vector"], sub["grid"], sub["is_init"], sub["h0"], sub["c0"],
                                       sub.get("prev_action"), hint=sub["scripted_hint"])  # fmt: skip
        moved = sub["action"].clone()
        moved[..., psi] += 0.5
        assert torch.equal(model.dist.log_prob(moved, loc, scale), model.dist.log_prob(sub["action"], loc, scale))
        assert torch.equal(model.dist.deterministic(loc, sub["scripted_hint"])[..., psi],
                           sub["scripted_hint"].reshape(loc.shape)[..., psi])  # fmt: skip
        settings = LossSettings.from_config(trainer.cfg)
        out = ppo_loss(model, sub, dataclasses.replace(settings, residual_coef=1.0))
        total_loss(out).backward()
        assert llr.bias.grad[2] == 0 and llr.bias.grad[5] == 0  # neither the camera's location nor its scale
        assert (llr.bias.grad[[0, 1, 3, 4]] != 0).all() and (hlr.bias.grad != 0).all()
    finally:
        trainer.close()


def test_pinned_actions_need_a_residual_policy_and_known_components():
    from fireevac.settings import ConfigError

    with pytest.raises(ConfigError, match="^model.pinned_actions .*model.scripted_hint=true"):
        TrainConfig().with_overrides([*TINY, "model.scripted_hint=false", "model.pinned_actions=[llr.psi]"])
    with pytest.raises(ConfigError, match="'hlr.psi', which is no action component"):
        TrainConfig().with_overrides([*TINY, "model.pinned_actions=[hlr.psi]"])


def test_pinned_actions_are_the_runs_own_over_an_init_checkpoint(tmp_path):
    from fireevac.train.config import with_init_model

    trainer = Trainer(TrainConfig().with_overrides(TINY), tmp_path / "run")
    ckpt = trainer.checkpoint()
    trainer.close()
    cfg = TrainConfig().with_overrides([*TINY, f"init_checkpoint={ckpt}", "model.pinned_actions=[llr.psi]"])
    assert with_init_model(cfg).model.pinned_actions == ("llr.psi",)
