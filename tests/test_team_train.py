"""The learned team of any size (spec section 7): ``model.architecture``, the team network's
permutation equivariance and recurrent modes, its checkpoints, and a smoke run of a 3-rescuer,
4-evacuee team trained and evaluated."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from fireevac.config import ConfigError, SimConfig
from fireevac.core.sim import Sim
from fireevac.train.checkpoint import CheckpointError, latest_checkpoint, load_checkpoint
from fireevac.train.config import TrainConfig
from fireevac.train.model import ActorCritic, ModelConfig
from fireevac.train.networks import build_actor_critic, resolve_architecture
from fireevac.train.team_model import TeamActorCritic

TEAM = ("hlr", "llr", "llr")
N_EVAC = 4


def _team_sim(B: int = 6, rescuers=TEAM, n=N_EVAC, steps: int = 0) -> Sim:
    sim = Sim(B, config=SimConfig.from_kwargs(rescuers=rescuers, n_evacuees=n))
    sim.reset(np.arange(B, dtype=np.uint64) + 17)
    rng = np.random.default_rng(0)
    for _ in range(steps):  # move a little so that the rescuers differ and some evacuees are in view
        a = rng.uniform(sim.action_low, sim.action_high, (B, sim.action_size))
        sim.step(a, auto_reset=True)
    return sim


def _build(sim: Sim, **model) -> ActorCritic:
    return build_actor_critic(sim.layout, (sim.H, sim.W), ModelConfig(**model))


def test_architecture_option():
    assert resolve_architecture("auto", ("hlr", "llr"), 1) == "joint"
    assert resolve_architecture("auto", TEAM, 1) == "team"
    assert resolve_architecture("auto", ("hlr", "llr"), 4) == "team"
    assert resolve_architecture("joint", TEAM, 4) == "joint"
    with pytest.raises(ValueError, match="model.architecture"):
        resolve_architecture("set", TEAM, 4)
    with pytest.raises(ConfigError, match="model.architecture"):
        TrainConfig().with_overrides(["model.architecture=sets"])
    # the default team keeps the paper's network; any other gets the team network
    default = Sim(1)
    torch.manual_seed(0)
    joint = _build(default)
    torch.manual_seed(0)
    plain = ActorCritic(default.layout, (default.H, default.W), ModelConfig())  # fmt: skip
    assert type(joint) is ActorCritic and joint.cfg.architecture == "joint"
    for (k, v), (k2, v2) in zip(joint.state_dict().items(), plain.state_dict().items(), strict=True):
        assert k == k2 and torch.equal(v, v2), k  # the same weights from the same seed: bit-exact
    team = _build(_team_sim(1))
    assert isinstance(team, TeamActorCritic) and team.cfg.architecture == "team" and team.action_size == 8
    assert isinstance(_build(default, architecture="team"), TeamActorCritic)  # any team may use it


def test_team_keys_of_set(tmp_path):
    cfg = TrainConfig().with_overrides(["rescuers=hlr,llr,llr", "n_evacuees=4"])
    assert cfg.sim_config().rescuers == TEAM and cfg.sim_config().n_evacuees == 4
    assert TrainConfig().with_overrides(["sim.rescuers=[hlr, llr, llr]"]).sim_config().rescuers == TEAM
    (tmp_path / "c.yaml").write_text(cfg.to_yaml())  # the YAML of such a config loads back
    assert TrainConfig.from_yaml(tmp_path / "c.yaml") == cfg == TrainConfig.from_dict(cfg.to_dict())
    with pytest.raises(ConfigError, match="rescuers"):
        TrainConfig().with_overrides(["rescuers=hlr,drone"])


def _swap_llrs(vector, grid, prev, sim):
    """The same observation with the two LLRs (rescuers 1 and 2) exchanged."""
    lay = sim.layout
    v, g, p = vector.clone(), grid.clone(), prev.clone()
    a, b = lay.obs.rescuer_offset(1), lay.obs.rescuer_offset(2)
    s = lay.obs.rescuer_stride
    v[:, a : a + s], v[:, b : b + s] = vector[:, b : b + s], vector[:, a : a + s]
    fa, fb = lay.obs.fov_channel(1), lay.obs.fov_channel(2)
    g[:, fa], g[:, fb] = grid[:, fb], grid[:, fa]
    sa, sb = lay.action_slices[1], lay.action_slices[2]
    p[:, sa], p[:, sb] = prev[:, sb], prev[:, sa]
    return v, g, p, sa, sb


def test_team_network_is_permutation_equivariant():
    sim = _team_sim(8, steps=12)
    torch.manual_seed(1)
    model = _build(sim).eval()
    v, g = torch.from_numpy(sim.obs_vector.copy()), torch.from_numpy(sim.obs_grid.copy())
    assert bool((v[:, sim.layout.obs.evacuee_block] != 0).any())  # some evacuee in view
    prev = torch.from_numpy(np.random.default_rng(2).uniform(sim.action_low, sim.action_high, (8, 8))).float()
    first = torch.zeros(8, dtype=torch.bool)
    h, c = (torch.randn(8, 1, 64) * 0.5 for _ in range(2))
    out = model.evaluate(v[:, None], g[:, None], first[:, None], h, c, prev[:, None])
    v2, g2, p2, sa, sb = _swap_llrs(v, g, prev, sim)
    swapped = model.evaluate(v2[:, None], g2[:, None], first[:, None], h, c, p2[:, None])
    (loc, scale, value), (loc2, scale2, value2) = out, swapped
    torch.testing.assert_close(value2, value, atol=1e-6, rtol=1e-5)  # the critic is invariant
    for a, b in ((loc, loc2), (scale, scale2)):  # the LLRs' actions are exchanged, the HLR's kept
        torch.testing.assert_close(b[..., sa], a[..., sb], atol=1e-6, rtol=1e-5)
        torch.testing.assert_close(b[..., sb], a[..., sa], atol=1e-6, rtol=1e-5)
        torch.testing.assert_close(b[..., :2], a[..., :2], atol=1e-6, rtol=1e-5)
    assert not torch.allclose(loc[..., sa], loc[..., sb])  # and the two LLRs do act differently


def test_team_network_steps_match_sequences():
    """``act`` step by step (collection) and ``evaluate`` over the sequence (the PPO update) agree,
    resets inside the sequence included."""
    sim = _team_sim(4)
    torch.manual_seed(3)
    model = _build(sim)
    T, rng = 6, np.random.default_rng(4)
    vs, gs, inits, prevs, locs, values = [], [], [], [], [], []
    h, c = model.initial_state(4)
    prev = torch.zeros(4, 8)
    first = torch.ones(4, dtype=torch.bool)
    for t in range(T):
        v, g = torch.from_numpy(sim.obs_vector.copy()), torch.from_numpy(sim.obs_grid.copy())
        embed, h1, c1 = model.trunk.embed_step(v, g, first, h, c, prev)
        loc, _ = model.dist.params(model.actor_head(embed))
        vs.append(v), gs.append(g), inits.append(first.clone()), prevs.append(prev), locs.append(loc)
        values.append(model.critic_head(embed))
        a = torch.from_numpy(rng.uniform(sim.action_low, sim.action_high, (4, 8))).float()
        sim.step(a.double().numpy(), auto_reset=True)
        h, c, prev = h1, c1, a
        first = torch.zeros(4, dtype=torch.bool)
        if t == 2:
            first[1] = True  # a reset in mid-sequence
    h0, c0 = model.initial_state(4)
    st = lambda xs: torch.stack(xs, 1)  # noqa: E731
    loc_seq, _, value_seq = model.evaluate(st(vs), st(gs), st(inits), h0, c0, st(prevs))
    torch.testing.assert_close(loc_seq, st(locs), atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(value_seq, st(values), atol=1e-5, rtol=1e-4)


def test_team_smoke_train_and_evaluate(tmp_path):
    """A 3-rescuer (hlr, llr, llr), 4-evacuee team trained from scratch for a few thousand frames through
    the trainer, its checkpoint loaded back, and evaluated (the periodic evaluation and ``TrainedTeam``)."""
    import argparse

    from fireevac.cli.train import add_train_arguments, run_train
    from fireevac.train.evaluation import Validation
    from fireevac.train.policy import TrainedTeam, load_policy, model_from_checkpoint

    parser = argparse.ArgumentParser()
    add_train_arguments(parser)
    sets = ["rescuers=hlr,llr,llr", "n_evacuees=4", "warm_start=none", "total_frames=3072", "num_envs=16",
            "frames_per_batch=512", "sub_batch_size=256", "num_epochs=2", "eval_episodes=16",
            "eval_interval=2048", "checkpoint_interval=1024", "progress=false", "torch_threads=1",
            "sim_threads=1", f"runs_dir={tmp_path}", "name=team"]  # fmt: skip
    assert run_train(parser.parse_args([a for s in sets for a in ("--set", s)])) == 0
    (run,) = list(tmp_path.glob("team__1__*"))
    ckpt = load_checkpoint(run / "policy.pt")
    assert ckpt["config"]["model"]["architecture"] == "team"  # the checkpoint records the resolved network
    assert ckpt["config"]["sim"]["rescuers"] == list(TEAM) and ckpt["shapes"]["action"] == [8]
    assert "architecture: team" in (run / "config.yaml").read_text()
    best = load_checkpoint(latest_checkpoint(run))["best"]  # select_best keeps the best rescued share
    assert best["rescued_share"] == pytest.approx(ckpt["last_eval"]["rescued_share"])
    assert 0 <= best["rescued_share"] <= 1
    base = TrainConfig.from_dict(ckpt["config"]).sim_config()
    res = Validation(base, episodes=8, seed=0).evaluate(model_from_checkpoint(ckpt))
    assert set(res) >= {"rescued_share", "rescued_share_se", "win_rate", "episodes"}
    assert 0.0 <= res["rescued_share"] <= 1.0 and 0.0 <= res["win_rate"] <= 1.0
    # TrainedTeam acts for the team: finite actions within the bounds, whole episodes
    sim = _team_sim(5)
    team = load_policy(run, sim)
    assert isinstance(team.model, TeamActorCritic)
    first = np.ones(5, dtype=bool)
    for _ in range(5):
        a = team.act({"vector": sim.obs_vector, "grid": sim.obs_grid}, first)
        assert a.shape == (5, 8) and np.isfinite(a).all()
        assert (a >= sim.action_low).all() and (a <= sim.action_high).all()
        sim.step(a, auto_reset=True)
        first[:] = False
    assert "value" in team.replay_extras(0)
    # and refuses another team or crowd
    with pytest.raises(CheckpointError):
        load_policy(run, Sim(2))
    with pytest.raises(CheckpointError, match="trained for the rescuers hlr,llr,llr"):
        TrainedTeam(team.model, _team_sim(2, rescuers=("llr", "llr", "hlr")))
