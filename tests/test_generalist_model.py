"""The generalist network (spec section 8, v3): its weights do not depend on the map's, the team's or
the crowd's size; it is permutation-equivariant over the rescuers of one kind and invariant over the
evacuees; a policy trained on one map runs on another, of another team and crowd, through ``--policy``."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from generated_world import city_sim

from fireevac.cli import main
from fireevac.config import SimConfig
from fireevac.core.layout import Layout
from fireevac.core.sim import Sim
from fireevac.policies.registry import make_policy
from fireevac.settings import ConfigError
from fireevac.train.checkpoint import CheckpointError, load_checkpoint
from fireevac.train.config import TrainConfig
from fireevac.train.generalist_model import GeneralistActorCritic
from fireevac.train.loaders import checkpoint_map_shape
from fireevac.train.memory import memory_vector_size
from fireevac.train.model import ModelConfig
from fireevac.train.networks import build_actor_critic
from fireevac.train.policy import model_for_sim
from fireevac.train.ppo import Trainer
from fireevac.train.worlds import tie_weights
from fireevac.world.generate import random_city

TINY = [
    "frames_per_batch=256", "sub_batch_size=128", "num_envs=8", "num_epochs=1", "progress=false",
    "eval_episodes=2", "eval_interval=0", "checkpoint_interval=0", "warm_start=none", "torch_threads=1",
    "sim_threads=1",
]  # fmt: skip


def _layout(rescuers, n) -> Layout:
    return Layout.from_config(SimConfig.from_kwargs(rescuers=tuple(rescuers), n_evacuees=n))


def _build(rescuers, n, size, **model) -> GeneralistActorCritic:
    return build_actor_critic(_layout(rescuers, n), (size, size), ModelConfig(architecture="generalist", **model))


def _weights(model) -> dict[str, tuple[int, ...]]:
    """Parameter and buffer shapes of the state dict, less the team's action bounds."""
    return {k: tuple(v.shape) for k, v in model.state_dict().items() if k not in ("action_low", "action_high")}


_sim = city_sim


@pytest.mark.parametrize("memory", [False, True])
def test_the_weights_are_the_same_for_every_map_team_and_crowd(memory):
    worlds = [(size, team, n) for size in (16, 25, 64) for team in (("hlr", "llr"), ("hlr",) + ("llr",) * 5)
              for n in (1, 16)]  # fmt: skip
    shapes = {(size, team, n): _weights(_build(team, n, size, memory=memory)) for size, team, n in worlds}
    first = shapes[worlds[0]]
    assert all(s == first for s in shapes.values())
    counts = {sum(p.numel() for p in _build(team, n, size, memory=memory).parameters()) for size, team, n in worlds}
    assert len(counts) == 1
    # the joint network, for contrast, grows with the map
    paper = _layout(("hlr", "llr"), 1)
    joint = [build_actor_critic(paper, (s, s), ModelConfig(architecture="joint")) for s in (25, 50)]
    assert sum(p.numel() for p in joint[0].parameters()) != sum(p.numel() for p in joint[1].parameters())


def test_one_forward_pass_on_a_256_map_with_a_large_team_and_crowd():
    rescuers, n, B = ("hlr",) + ("llr",) * 7, 64, 2
    model = _build(rescuers, n, 256, memory=True)
    lay = model.layout.obs
    gen = torch.Generator().manual_seed(0)
    vector = torch.rand(B, lay.vector_size, generator=gen)
    grid = (torch.rand(B, lay.grid_channels, 256, 256, generator=gen) < 0.2).to(torch.uint8)
    memory = (torch.rand(B, memory_vector_size(len(rescuers), n), generator=gen), torch.rand(B, 2, 256, 256))
    h, c = model.initial_state(B)
    action, log_prob, value, _, _ = model.act(vector, grid, torch.ones(B, dtype=torch.bool), h, c, None, memory=memory)
    assert action.shape == (B, model.action_size) and value.shape == (B, 1)
    assert bool(torch.isfinite(action).all() and torch.isfinite(value).all() and torch.isfinite(log_prob).all())


def test_a_network_built_for_one_world_loads_into_and_acts_in_another():
    torch.manual_seed(0)
    small = _build(("hlr", "llr"), 1, 16, memory=True)
    other = _sim(40, ("hlr", "llr", "llr", "llr", "llr"), 16)
    big = build_actor_critic(other.layout, (40, 40), small.cfg)
    big.load_state_dict(small.state_dict())
    for (k, a), b in zip(small.state_dict().items(), big.state_dict().values(), strict=True):
        if k not in ("action_low", "action_high"):
            assert torch.equal(a, b), k
    assert torch.equal(big.action_high, torch.as_tensor(other.action_high, dtype=torch.float32))  # its own bounds
    v, g = torch.from_numpy(other.obs_vector.copy()), torch.from_numpy(other.obs_grid.copy())
    first = torch.ones(other.num_envs, dtype=torch.bool)
    mem = big.make_memory().update(v, g, first)
    h, c = big.initial_state(other.num_envs)
    action, _, value, _, _ = big.act(v, g, first, h, c, None, deterministic=True, memory=mem)
    assert action.shape == (other.num_envs, 14) and bool(torch.isfinite(value).all())
    low, high = torch.as_tensor(other.action_low), torch.as_tensor(other.action_high)
    assert bool(((action >= low) & (action <= high)).all())
    # one instance also reads grids of another size (without the memory, which is sized for its map)
    plain = _build(("hlr", "llr"), 1, 25)
    for size in (16, 33):
        sim = _sim(size)
        v, g = torch.from_numpy(sim.obs_vector.copy()), torch.from_numpy(sim.obs_grid.copy())
        h, c = plain.initial_state(sim.num_envs)
        out = plain.act(v, g, torch.ones(sim.num_envs, dtype=torch.bool), h, c, None, deterministic=True)
        assert out[0].shape == (sim.num_envs, 5)


def _visible_crowd(sim: Sim, seed: int = 5) -> torch.Tensor:
    """The observation vector of ``sim`` with every evacuee shown in view at a random place and heading
    (so that the test sees the evacuee tracks at work)."""
    lay = sim.layout.obs
    v = torch.from_numpy(sim.obs_vector.copy())
    rng = np.random.default_rng(seed)
    for e in range(lay.n_evacuees):
        o = lay.evacuee_offset(e)
        angle = rng.uniform(-np.pi, np.pi)
        v[:, o : o + 5] = torch.tensor([1.0, *rng.uniform(0, 1, 2), np.cos(angle), np.sin(angle)]).float()
    return v


@pytest.mark.parametrize("memory", [False, True])
def test_the_generalist_is_equivariant_over_rescuers_of_a_kind_and_invariant_over_evacuees(memory):
    sim = _sim(30, ("hlr", "llr", "llr", "llr"), 5, B=6, steps=8)
    lay = sim.layout
    torch.manual_seed(1)
    model = build_actor_critic(lay, (sim.H, sim.W), ModelConfig(architecture="generalist", memory=memory)).eval()
    v, g = _visible_crowd(sim), torch.from_numpy(sim.obs_grid.copy())
    B, M, N = sim.num_envs, lay.obs.n_rescuers, lay.obs.n_evacuees
    prev = torch.from_numpy(np.random.default_rng(2).uniform(sim.action_low, sim.action_high, (B, sim.action_size)))
    prev = prev.float()
    first = torch.zeros(B, dtype=torch.bool)
    h, c = (torch.randn(B, 1, 64, generator=torch.Generator().manual_seed(3)) * 0.5 for _ in range(2))
    mem = None
    if memory:
        m = model.make_memory()
        m.update(v, g, torch.ones(B, dtype=torch.bool))
        mem = m.update(v, g, first)

    def run(v, g, prev, mem):
        return model.evaluate(v[:, None], g[:, None], first[:, None], h, c, prev[:, None],
                              memory=None if mem is None else (mem[0][:, None], mem[1][:, None]))  # fmt: skip

    loc, scale, value = run(v, g, prev, mem)
    # the LLRs (rescuers 1, 2, 3) in the order 3, 1, 2
    perm = [0, 3, 1, 2]
    v2, g2, p2 = v.clone(), g.clone(), prev.clone()
    s, slices = lay.obs.rescuer_stride, lay.action_slices
    for new, old in enumerate(perm):
        a, b = lay.obs.rescuer_offset(new), lay.obs.rescuer_offset(old)
        v2[:, a : a + s] = v[:, b : b + s]
        g2[:, lay.obs.fov_channel(new)] = g[:, lay.obs.fov_channel(old)]
        p2[:, slices[new]] = prev[:, slices[old]]
    mem2 = None
    if memory:  # the memory's relative features are per (rescuer, evacuee)
        per = 4 * N
        rel = mem[0][:, per:].reshape(B, M, N, 6)[:, perm].reshape(B, -1)
        mem2 = (torch.cat([mem[0][:, :per], rel], -1), mem[1])
    loc2, scale2, value2 = run(v2, g2, p2, mem2)
    torch.testing.assert_close(value2, value, atol=1e-5, rtol=1e-5)
    for x, y in ((loc, loc2), (scale, scale2)):
        for new, old in enumerate(perm):
            torch.testing.assert_close(y[..., slices[new]], x[..., slices[old]], atol=1e-5, rtol=1e-5)
    assert not torch.allclose(loc[..., slices[1]], loc[..., slices[2]], atol=1e-4)  # the LLRs do act differently
    # the evacuees in another order: nothing changes
    order = [4, 2, 0, 3, 1]
    v3 = v.clone()
    e = lay.obs.evacuee_stride
    for new, old in enumerate(order):
        a, b = lay.obs.evacuee_offset(new), lay.obs.evacuee_offset(old)
        v3[:, a : a + e] = v[:, b : b + e]
    mem3 = None
    if memory:
        per = mem[0][:, : 4 * N].reshape(B, N, 4)[:, order].reshape(B, -1)
        rel = mem[0][:, 4 * N :].reshape(B, M, N, 6)[:, :, order].reshape(B, -1)
        mem3 = (torch.cat([per, rel], -1), mem[1])
    loc3, scale3, value3 = run(v3, g, prev, mem3)
    for x, y in ((loc, loc3), (scale, scale3), (value, value3)):
        torch.testing.assert_close(y, x, atol=1e-5, rtol=1e-5)
    # and the crowd is read: hiding it changes the actions
    hidden = v.clone()
    hidden[:, lay.obs.evacuee_block] = 0
    if not memory:
        assert not torch.allclose(run(hidden, g, prev, None)[0], loc, atol=1e-4)


def test_the_generalist_steps_match_its_sequences():
    """``act`` step by step (collection) and ``evaluate`` over the sequence (the PPO update) agree."""
    sim = _sim(20, ("hlr", "llr", "llr"), 3, B=3)
    torch.manual_seed(4)
    model = build_actor_critic(sim.layout, (sim.H, sim.W), ModelConfig(architecture="generalist", memory=True))
    memory = model.make_memory()
    T, rng = 5, np.random.default_rng(6)
    h, c = model.initial_state(3)
    h0, c0 = h.clone(), c.clone()
    prev = torch.zeros(3, sim.action_size)
    first = torch.ones(3, dtype=torch.bool)
    vs, gs, fs, ps, mv, mg, values = [], [], [], [], [], [], []
    for _ in range(T):
        v, g = torch.from_numpy(sim.obs_vector.copy()), torch.from_numpy(sim.obs_grid.copy())
        mem = memory.update(v, g, first)
        a, _, value, h, c = model.act(v, g, first, h, c, prev, memory=mem)
        vs.append(v), gs.append(g), fs.append(first), ps.append(prev), mv.append(mem[0]), mg.append(mem[1])
        values.append(value)
        sim.step(rng.uniform(sim.action_low, sim.action_high, (3, sim.action_size)), auto_reset=True)
        prev, first = a, torch.zeros(3, dtype=torch.bool)

    def stack(xs):
        return torch.stack(xs, 1)

    _, _, seq = model.evaluate(stack(vs), stack(gs), stack(fs), h0, c0, stack(ps), memory=(stack(mv), stack(mg)))
    torch.testing.assert_close(seq, stack(values), atol=1e-5, rtol=1e-4)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A generalist trained for 512 frames on a 20 x 20 generated city (1 HLR + 1 LLR, 1 evacuee)."""
    root = tmp_path_factory.mktemp("generalist")
    city = root / "city20.txt"
    city.write_text(random_city(20, 20, seed=5).to_text())
    sets = [f"--set={s}" for s in [*TINY, "model.architecture=generalist", "model.memory=true", f"map={city}",
                                   "total_frames=512"]]  # fmt: skip
    assert main(["train", "--run-dir", str(root / "run"), *sets]) == 0
    return root / "run" / "policy.pt"


def test_a_generalist_trains_on_a_generated_map_and_acts_on_any_map_team_and_crowd(trained, tmp_path, capsys):
    ckpt = load_checkpoint(trained)
    assert ckpt["config"]["model"]["architecture"] == "generalist" and ckpt["shapes"]["grid"][1:] == [20, 20]
    assert checkpoint_map_shape(trained) is None  # fits any map: the default-policy fallback keeps it
    city = tmp_path / "city40.txt"
    city.write_text(random_city(40, 40, seed=6).to_text())
    capsys.readouterr()
    assert main(["evaluate", "--policy", str(trained), "--map", str(city), "--episodes", "2", "--no-progress"]) == 0
    assert "Win rate" in capsys.readouterr().out
    argv = ["evaluate", "--policy", str(trained), "--episodes", "2", "--no-progress", "--set",
            "rescuers=hlr,llr,llr,llr", "n_evacuees=6"]  # fmt: skip
    assert main(argv) == 0
    for size, team, n in ((40, ("hlr", "llr", "llr"), 4), (16, ("llr",), 1), (25, ("hlr", "llr"), 16)):
        sim = _sim(size, team, n, B=2)
        policy = make_policy(str(trained), sim)
        action = policy.act({"vector": sim.obs_vector, "grid": sim.obs_grid}, np.ones(2, dtype=bool))
        assert action.shape == (2, sim.action_size) and np.isfinite(action).all()


def test_a_generalist_refuses_a_rescuer_it_was_not_trained_with(trained):
    ckpt = load_checkpoint(trained)
    sim = _sim(20, ("hlr", "llr"), 1, B=1)
    ckpt["config"]["sim"] = {**ckpt["config"].get("sim", {}), "rescuers": ["llr"]}
    with pytest.raises(CheckpointError, match="trained with no HLR"):
        model_for_sim(ckpt, sim)
    wide = Sim(1, map=sim.city, config=SimConfig.from_kwargs(llr__action_radius=4.0))
    with pytest.raises(CheckpointError, match="action radius"):
        model_for_sim(load_checkpoint(trained), wide)


def test_a_world_network_shares_the_run_networks_weights():
    torch.manual_seed(7)
    model = _build(("hlr", "llr"), 1, 20, memory=True)
    view = tie_weights(_build(("hlr", "llr", "llr"), 4, 40, memory=True), model)
    for (name, p), q in zip(model.named_parameters(), view.parameters(), strict=True):
        assert p is q, name
    sim = _sim(40, ("hlr", "llr", "llr"), 4, B=2)
    v, g = torch.from_numpy(sim.obs_vector.copy()), torch.from_numpy(sim.obs_grid.copy())
    first = torch.ones(2, dtype=torch.bool)
    mem = view.make_memory().update(v, g, first)
    h, c = view.initial_state(2)
    before = view.act(v, g, first, h, c, None, deterministic=True, memory=mem)[2]
    with torch.no_grad():  # a change of the run's weights is a change of the world's network
        model.critic_head[-1].bias += 1.0
    after = view.act(v, g, first, h, c, None, deterministic=True, memory=mem)[2]
    torch.testing.assert_close(after, before + 1.0)
    # the LSTM's sequence path (nn.LSTM's own list of its weights) reads the shared tensors too
    seq = view.evaluate(v[:, None], g[:, None], first[:, None], h, c, None, memory=(mem[0][:, None], mem[1][:, None]))
    torch.testing.assert_close(seq[2][:, 0], after, atol=1e-5, rtol=1e-5)


def test_worlds_of_other_maps_teams_or_crowds_need_the_generalist_and_well_formed_entries():
    for other in ("{map: helsinki}", "{sim: {n_evacuees: 2}}", "{sim: {rescuers: [hlr, llr, llr]}}"):
        with pytest.raises(ConfigError, match="^worlds: a world of another map, team or crowd .*generalist"):
            TrainConfig().with_overrides([f"worlds=[{other}]"])
    base = ["model.architecture=generalist", "warm_start=none"]
    with pytest.raises(ConfigError, match="^worlds: a world is a mapping"):
        TrainConfig().with_overrides([*base, "worlds=[{maps: default}]"])
    with pytest.raises(ConfigError, match="num_envs"):
        TrainConfig().with_overrides([*base, "worlds=[{num_envs: 0}]"])
    with pytest.raises(ConfigError):
        TrainConfig().with_overrides([*base, "worlds=[{sim: {n_evacuee: 2}}]"])
    cfg = TrainConfig().with_overrides([*base, "worlds=[{map: helsinki, sim: {n_evacuees: 3}}]"])
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg


def test_a_run_mixes_worlds_of_other_maps_teams_and_crowds_in_every_batch(tmp_path):
    city = tmp_path / "city20.txt"
    city.write_text(random_city(20, 20, seed=5).to_text())
    wide = tmp_path / "city33.txt"
    wide.write_text(random_city(33, 33, seed=8).to_text())
    worlds = (
        f"worlds=[{{map: {wide}, num_envs: 4, sim: {{rescuers: [hlr, llr, llr], n_evacuees: 4}}}}, {{num_envs: 2}}]"
    )
    cfg = TrainConfig().with_overrides(
        [*TINY, "model.architecture=generalist", "model.memory=true", f"map={city}", "total_frames=512", "num_epochs=2",
         worlds]
    )  # fmt: skip
    trainer = Trainer(cfg, tmp_path / "run")
    assert [w.env.sim.H for w in trainer.worlds] == [33, 20] and trainer.batch_frames == 256 + 128 + 64
    start = {k: v.clone() for k, v in trainer.model.state_dict().items()}
    final = trainer.train()
    assert final["frames"] == 2 * 448  # two batches of all three worlds
    moved = [k for k, v in trainer.model.state_dict().items() if not torch.equal(v, start[k])]
    assert any(k.startswith("trunk.encoder.crop_cnn") for k in moved)
    assert load_checkpoint(tmp_path / "run" / "policy.pt")["config"]["worlds"] == cfg.worlds


def test_a_joint_run_mixes_worlds_that_differ_only_in_sensing_and_links(tmp_path):
    """The paper's joint network fits one map and team, so its worlds may differ in everything else: here
    one with missed detections and one with delayed links, each collected into every batch."""
    worlds = "worlds=[{num_envs: 4, sim: {sensing.p_detect: 0.5}}, {num_envs: 2, sim: {comms: {delay: 2}}}]"
    cfg = TrainConfig().with_overrides([*TINY, "total_frames=256", worlds])
    trainer = Trainer(cfg, tmp_path / "run")
    assert [w.env.sim.config.sensing.p_detect for w in trainer.worlds] == [0.5, 1.0]
    assert [w.env.sim.config.comms.delay for w in trainer.worlds] == [0, 2]
    assert trainer.batch_frames == 256 + 128 + 64
    assert trainer.train()["frames"] == 448
