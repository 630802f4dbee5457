"""The scripted hint (``model.scripted_hint``): a generalist residual over the scripted team's proposal.

Off by default and then nothing changes; on, the weights still fit every map, team and crowd, the
untrained deterministic policy is the scripted team, collections are reproducible and store the proposal
that the update re-reads, and a trained policy runs on other maps and teams through ``--policy``."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from fireevac.cli import main
from fireevac.config import SimConfig
from fireevac.core.layout import Layout
from fireevac.core.sim import Sim
from fireevac.eval.runner import EvalConfig, condition_config, run_condition
from fireevac.policies.scripted import ScriptedTeam
from fireevac.rollout import observation
from fireevac.settings import ConfigError
from fireevac.train.checkpoint import load_checkpoint
from fireevac.train.collector import RolloutCollector
from fireevac.train.config import TrainConfig
from fireevac.train.model import HINT, ModelConfig
from fireevac.train.networks import build_actor_critic
from fireevac.train.policy import TrainedTeam
from fireevac.train.ppo import batch_tensors, make_env
from fireevac.world.generate import random_city
from fireevac.world.maps import CityMap

TINY = [
    "frames_per_batch=128", "sub_batch_size=64", "num_envs=4", "num_epochs=1", "progress=false",
    "eval_episodes=2", "eval_interval=0", "checkpoint_interval=0", "warm_start=none", "torch_threads=1",
    "sim_threads=1", "model.architecture=generalist", "model.scripted_hint=true",
]  # fmt: skip


def _hinted(sim: Sim, **model) -> torch.nn.Module:
    cfg = ModelConfig(architecture="generalist", scripted_hint=True, **model)
    return build_actor_critic(sim.layout, (sim.H, sim.W), cfg)


def _city(size: int, seed: int) -> CityMap:
    return CityMap(random_city(size, size, seed=seed).terrain, f"city{size}")


def test_the_hint_is_off_by_default_and_only_the_generalists():
    assert ModelConfig().scripted_hint is False
    sim = Sim(2)
    plain = build_actor_critic(sim.layout, (sim.H, sim.W), ModelConfig(architecture="generalist"))
    assert plain.make_hint(sim) is None and not plain.reads_hint
    with pytest.raises(ValueError, match="generalist network only"):
        build_actor_critic(sim.layout, (sim.H, sim.W), ModelConfig(architecture="joint", scripted_hint=True))
    with pytest.raises(ConfigError, match="^model.scripted_hint"):
        TrainConfig().with_overrides(["model.scripted_hint=true"])
    with pytest.raises(ConfigError, match="hint_eps"):
        TrainConfig().with_overrides(["model.architecture=generalist", "model.hint_eps=0"])


def test_the_weights_with_the_hint_fit_every_map_team_and_crowd():
    def shapes(size, team, n):
        layout = Layout.from_config(SimConfig.from_kwargs(rescuers=team, n_evacuees=n))
        net = build_actor_critic(layout, (size, size), ModelConfig(architecture="generalist", scripted_hint=True))
        return {k: tuple(v.shape) for k, v in net.state_dict().items() if k not in ("action_low", "action_high")}

    worlds = [(16, ("hlr", "llr"), 1), (40, ("hlr", "llr", "llr", "llr"), 6), (64, ("hlr", "hlr", "llr"), 16)]
    first = shapes(*worlds[0])
    assert all(shapes(*w) == first for w in worlds[1:])
    layout = Layout.from_config(SimConfig())
    plain = build_actor_critic(layout, (25, 25), ModelConfig(architecture="generalist"))
    assert sum(v.numel() for v in plain.parameters()) < sum(
        v.numel() for v in build_actor_critic(layout, (25, 25), ModelConfig(architecture="generalist",
                                                                            scripted_hint=True)).parameters()
    )  # fmt: skip  # the tokens read the proposal


@pytest.mark.parametrize("team, n, size", [(("hlr", "llr"), 1, 25), (("hlr", "llr", "llr"), 3, 20)])
def test_the_untrained_hint_network_acts_as_the_scripted_team(team, n, size):
    """Driven by the scripted team, the network's deterministic action on every observation is the
    scripted team's, to the last bit (the residual starts at zero); and its sampled actions, with a small
    scale, stay close to it."""
    B = 4
    config = SimConfig.from_kwargs(rescuers=team, n_evacuees=n)
    city = None if size == 25 else _city(size, 4)
    sim = Sim(B, config=config) if city is None else Sim(B, map=city, config=config)
    sim.reset(np.arange(B, dtype=np.uint64) + 31)
    torch.manual_seed(0)
    model = _hinted(sim, memory=True, init_scale=0.05)
    deterministic, sampled = TrainedTeam(model, sim), TrainedTeam(model, sim, deterministic=False, seed=1)
    scripted = ScriptedTeam(sim)
    first = np.ones(B, dtype=bool)
    for _ in range(40):
        obs = observation(sim)
        b = scripted.act(obs, first)
        np.testing.assert_array_equal(deterministic.act(obs, first), b)
        a = sampled.act(obs, first)
        half = (sim.action_high - sim.action_low) / 2
        assert np.all(np.abs(a - b) <= 0.5 * half + 1e-6)
        res = sim.step(b, auto_reset=True)
        first = res.terminated | res.truncated


def test_the_untrained_hint_network_wins_as_often_as_the_scripted_team():
    """20 Env-I episodes: the same outcomes, episode for episode, as the scripted team's."""
    config = condition_config("rescue", SimConfig(), EvalConfig().horizon)
    seeds = np.arange(20) + 500

    def hinted(sim):
        torch.manual_seed(3)
        return TrainedTeam(_hinted(sim, memory=True), sim)

    scripted = run_condition("rescue", config, "scripted", seeds, batch_size=10)
    learned = run_condition("rescue", config, hinted, seeds, batch_size=10)
    np.testing.assert_array_equal(learned.capture_step, scripted.capture_step)
    np.testing.assert_array_equal(learned.outcome, scripted.outcome)
    assert (scripted.capture_step >= 0).sum() >= 10  # the scripted team wins most of them


def _collect(seed: int):
    cfg = TrainConfig().with_overrides([*TINY, "model.memory=true"])
    torch.manual_seed(seed)
    env = make_env(cfg, cfg.sim_config(), seed=seed)
    model = build_actor_critic(env.sim.layout, (env.sim.H, env.sim.W), cfg.model)
    collector = RolloutCollector(env, model, cfg.frames_per_batch)
    return model, [collector.collect()[0] for _ in range(2)]


def test_a_collection_with_the_hint_is_reproducible_and_stores_the_proposal():
    model, first = _collect(9)
    _, again = _collect(9)
    for a, b in zip(first, again, strict=True):
        for key in a.keys(include_nested=True, leaves_only=True):
            torch.testing.assert_close(a.get(key), b.get(key), rtol=0, atol=0, msg=str(key))
    batch = first[1]
    hint = batch.get(HINT)
    assert hint.shape == (4, 33, model.action_size)
    assert torch.all(hint >= model.action_low) and torch.all(hint <= model.action_high)
    # the stored proposal is what the update re-reads: the sequence pass gives the collection's values
    b = batch_tensors(batch)
    from fireevac.train.ppo import compute_values

    values = compute_values(model, b)
    torch.testing.assert_close(values, b["value"], atol=1e-5, rtol=1e-5)
    with pytest.raises(ValueError, match="scripted_hint"):
        model.evaluate(b["vector"], b["grid"], b["is_init"], b["h"][:, 0], b["c"][:, 0], b["prev_action"],
                       memory=(b["mem_vector"], b["mem_grid"]))  # fmt: skip


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A hint generalist trained for 2 x 256 frames over worlds of two maps (the default map and a 20 x 20
    city with 1 HLR + 2 LLRs and 2 evacuees)."""
    root = tmp_path_factory.mktemp("hinted")
    city = root / "city20.txt"
    city.write_text(random_city(20, 20, seed=5).to_text())
    worlds = f"worlds=[{{map: {city}, num_envs: 4, sim: {{rescuers: [hlr, llr, llr], n_evacuees: 2}}}}]"
    sets = [f"--set={s}" for s in [*TINY, "total_frames=512", "model.init_scale=0.2", "lr=1e-4", worlds]]
    assert main(["train", "--run-dir", str(root / "run"), *sets]) == 0
    return root / "run" / "policy.pt"


def test_a_trained_hint_policy_loads_and_runs_on_another_map_and_team(trained, tmp_path, capsys):
    ckpt = load_checkpoint(trained)
    assert ckpt["config"]["model"]["scripted_hint"] is True and ckpt["frames"] == 512
    city = tmp_path / "city30.txt"
    city.write_text(random_city(30, 30, seed=6).to_text())
    capsys.readouterr()
    argv = ["evaluate", "--policy", str(trained), "--map", str(city), "--episodes", "2", "--no-progress", "--set",
            "rescuers=hlr,llr,llr", "n_evacuees=3"]  # fmt: skip
    assert main(argv) == 0
    assert "Win rate" in capsys.readouterr().out
    assert main(["evaluate", "--policy", str(trained), "--episodes", "2", "--no-progress"]) == 0


def test_the_imitation_warm_start_records_the_proposal_and_fits_a_hint_network():
    """The warm start's demonstrations carry the proposal (the label itself), which the fit's TorchRL
    actor reads: the untrained residual network already imitates the scripted team, to within hint_eps
    of each range (the TorchRL actor's deterministic point, the squashed location)."""
    from fireevac.train.imitation import ImitationConfig, collect, warm_start

    traj = collect(SimConfig(), 64, 4, 7, hint=True)
    np.testing.assert_array_equal(traj.hint, traj.action)
    assert collect(SimConfig(), 64, 4, 7).hint is None
    torch.manual_seed(0)
    model = _hinted(Sim(1), init_scale=0.1)
    cfg = ImitationConfig(frames=128, num_envs=4, epochs=1, batch_frames=64, seed=2, dagger_rounds=1,
                          dagger_frames=64)  # fmt: skip
    metrics = warm_start(model, SimConfig(), cfg)
    assert metrics["initial_mse"] < 1e-4 * model.action_size
    assert np.isfinite(metrics["loss"]) and metrics["frames"] == 128 + 64
