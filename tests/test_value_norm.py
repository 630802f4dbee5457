"""Value normalisation (TrainConfig.value_norm): the critic learns each world's standardised returns,
the advantages stay those of the returns, and the moments travel with checkpoints."""

from __future__ import annotations

import pytest
import torch

from fireevac.settings import ConfigError
from fireevac.train.checkpoint import load_checkpoint
from fireevac.train.config import TrainConfig
from fireevac.train.ppo import Trainer, advantages, batch_tensors, resume
from fireevac.train.value_norm import MIN_VAR, ValueNorm, value_norms

TINY = [
    "frames_per_batch=128", "sub_batch_size=64", "num_envs=4", "num_epochs=2", "progress=false",
    "eval_episodes=2", "eval_interval=0", "checkpoint_interval=0", "warm_start=none", "torch_threads=1",
    "sim_threads=1", "model.architecture=generalist",
]  # fmt: skip
WORLD = "worlds=[{num_envs: 4, sim: {rescuers: [hlr, llr, llr], n_evacuees: 3}}]"


def test_the_first_batch_sets_the_moments_and_later_ones_move_them_slowly():
    norm = ValueNorm(beta=0.99)
    x = torch.tensor([1.0, 2.0, 3.0, 6.0])
    assert not norm.ready and norm.stats() == (0.0, 1.0)
    assert torch.equal(norm.normalize(x), x)  # the identity before any batch
    norm.update(x)
    mean, std = norm.stats()
    assert mean == pytest.approx(3.0) and std == pytest.approx(x.std(correction=0).item())
    torch.testing.assert_close(norm.denormalize(norm.normalize(x)), x)
    assert norm.normalize(x).mean().item() == pytest.approx(0.0, abs=1e-6)
    norm.update(x + 100.0)  # a second batch far away moves the mean by about (1 - beta) / (1 + beta) of the gap
    assert 3.0 < norm.stats()[0] < 3.0 + 100.0 * 0.51
    flat = ValueNorm(beta=0.9)
    flat.update(torch.full((8,), 2.0))
    assert flat.stats() == (pytest.approx(2.0), pytest.approx(MIN_VAR**0.5))  # no division by zero


def test_saved_moments_are_restored_by_world_name():
    a, b = ValueNorm(0.9, "default:25x25:hlr,llr:1"), ValueNorm(0.9, "helsinki:80x80:hlr,llr:1")
    a.update(torch.tensor([0.0, 4.0]))
    b.update(torch.tensor([-10.0, -2.0]))
    saved = [a.state_dict(), b.state_dict()]
    restored = value_norms(["helsinki:80x80:hlr,llr:1", "other:16x16:hlr,llr:1", "default:25x25:hlr,llr:1"], 0.5, saved)
    assert restored[0].stats() == b.stats() and restored[2].stats() == a.stats()  # the worlds in another order
    assert restored[0].beta == 0.5 and not restored[1].ready  # this run's beta; a new world: fresh moments


def test_worlds_of_one_name_are_restored_by_position_on_resume_and_fresh_otherwise():
    a, b = ValueNorm(0.9, "default:25x25:hlr,llr:1"), ValueNorm(0.9, "default:25x25:hlr,llr:1")
    a.update(torch.tensor([0.0, 4.0]))
    b.update(torch.tensor([-10.0, -2.0]))  # the same map, team and crowd under other settings (a hotter fire)
    saved = [a.state_dict(), b.state_dict()]
    same = value_norms(["default:25x25:hlr,llr:1"] * 2, 0.9, saved)
    assert same[0].stats() == a.stats() and same[1].stats() == b.stats()
    other = value_norms(["default:25x25:hlr,llr:1", "helsinki:80x80:hlr,llr:1", "x:9x9:hlr,llr:1"], 0.9, saved)
    assert not any(n.ready for n in other)  # which of the two is meant is unknown: fresh moments


def test_unnamed_saved_moments_are_restored_only_for_as_many_worlds():
    a = ValueNorm(0.9)
    a.update(torch.tensor([0.0, 4.0]))
    saved = [{k: v for k, v in n.state_dict().items() if k != "world"} for n in (a, ValueNorm(0.9))]
    restored = value_norms(["w0", "w1"], 0.5, saved)
    assert restored[0].stats() == a.stats() and restored[0].beta == 0.5 and not restored[1].ready
    assert all(not n.ready for n in value_norms(["w0", "w1", "w2"], 0.9, saved))  # other worlds: fresh moments


def test_the_advantages_are_the_returns_and_the_targets_are_standardised(tmp_path):
    trainer = Trainer(TrainConfig().with_overrides([*TINY, "value_norm=true"]), tmp_path / "run")
    try:
        b = batch_tensors(trainer.collector.collect()[0])
        norm = trainer.value_norms[0]
        norm.update(torch.tensor([-3.0, 1.0, 5.0]))  # some moments: mean 1, std about 3.27
        plain = torch.randn(b["value"].shape)  # a critic's values in return units
        want_adv, want_returns = advantages(trainer.cfg, b, plain)
        before = norm.stats()
        adv, target = trainer._targets(0, b, norm.normalize(plain), first=False)
        assert norm.stats() == before  # a later epoch leaves the moments alone
        torch.testing.assert_close(adv, want_adv)
        torch.testing.assert_close(norm.denormalize(target), want_returns)
        trainer._targets(0, b, norm.normalize(plain), first=True)  # the batch's first epoch takes its returns
        assert norm.stats() != before
    finally:
        trainer.close()


def test_a_run_keeps_one_set_of_moments_per_world_and_resumes_them(tmp_path):
    run = tmp_path / "run"
    cfg = TrainConfig().with_overrides([*TINY, "value_norm=true", "total_frames=256", WORLD])
    Trainer(cfg, run).train()  # one batch: 128 frames of the run's world and 128 of the crowd's
    saved = load_checkpoint(run / "policy.pt")["value_norm"]
    beta = cfg.value_norm_beta
    assert len(saved) == 2 and all(s["debias"] == pytest.approx(1 - beta) for s in saved)
    assert saved[0]["mean"] != saved[1]["mean"]  # one evacuee and a crowd of three earn different returns
    assert saved[0]["world"].startswith("default:25x25:hlr,llr:1") and saved[1]["world"].endswith(":3")
    with open(run / "scalars.csv") as f:
        tags = {line.split(",")[2] for line in f.read().splitlines()[1:]}
    assert {"losses/return_std", "losses/return_std_world1"} <= tags
    resume(run, total_frames=512)  # a second batch continues the saved moments
    again = max((run / "checkpoints").glob("ckpt_*.pt"))
    assert [s["debias"] for s in load_checkpoint(again)["value_norm"]] == pytest.approx([1 - beta**2] * 2)


def test_off_by_default_and_the_beta_is_checked():
    assert TrainConfig().value_norm is False
    with pytest.raises(ConfigError, match="value_norm_beta"):
        TrainConfig().with_overrides(["value_norm_beta=1.0"])
