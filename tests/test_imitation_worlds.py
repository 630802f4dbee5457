"""The imitation warm start over several worlds (the run's and ``TrainConfig.worlds``), and the
refusal of the evaluation's held-out cities as training maps."""

from __future__ import annotations

import math

import pytest
import torch

from fireevac.cli import main
from fireevac.config import ConfigError, SimConfig
from fireevac.core.sim import Sim
from fireevac.train.config import TrainConfig
from fireevac.train.imitation import ImitationConfig, ImitationWorld, imitation_worlds, warm_start
from fireevac.train.model import ActorCritic, ModelConfig
from fireevac.train.networks import build_actor_critic
from fireevac.world.generate import HELD_OUT_CITIES, held_out_city, random_city

SMALL = {"vector_hidden": 16, "cnn_out": 16, "lstm_hidden": 16, "head_hidden": 16}
TINY_IMITATION = ImitationConfig(frames=128, num_envs=8, epochs=2, batch_frames=64, seed=2, dagger_rounds=0)


def _generalist(seed: int = 0) -> ActorCritic:
    torch.manual_seed(seed)
    sim = Sim(1)
    return build_actor_critic(sim.layout, (sim.H, sim.W), ModelConfig(architecture="generalist", **SMALL))


@pytest.fixture(scope="module")
def city(tmp_path_factory):
    path = tmp_path_factory.mktemp("maps") / "city20.txt"
    path.write_text(random_city(20, 20, seed=5).to_text())
    return str(path)


def _world(city: str, share: float = 1.0) -> ImitationWorld:
    return ImitationWorld(city, SimConfig.from_kwargs(rescuers=("hlr", "llr", "llr"), n_evacuees=2), share)


def test_the_warm_start_learns_from_every_world_with_its_share_of_the_frames(city):
    cfg = ImitationConfig(**{**TINY_IMITATION.__dict__, "dagger_rounds": 1, "dagger_frames": 64})
    model = _generalist()
    metrics = warm_start(model, SimConfig(), cfg, [_world(city, share=0.5)])
    assert metrics["frames"] == 128 + 64 + 64 + 32  # the run's world, then the world at half its share
    assert all(math.isfinite(v) for k, v in metrics.items() if "win_rate" not in k)  # few episodes end in 16 steps
    assert metrics["loss"] < metrics["initial_loss"]
    alone = _generalist()
    warm_start(alone, SimConfig(), cfg)
    changed = [k for k, v in model.state_dict().items() if not torch.equal(v, alone.state_dict()[k])]
    assert changed  # the other world's demonstrations moved the shared weights


def test_the_warm_start_is_deterministic_over_worlds(city):
    a, b = _generalist(), _generalist()
    warm_start(a, SimConfig(), TINY_IMITATION, [_world(city)])
    warm_start(b, SimConfig(), TINY_IMITATION, [_world(city)])
    for (k, x), y in zip(a.state_dict().items(), b.state_dict().values(), strict=True):
        assert torch.equal(x, y), k


def test_a_network_that_fits_one_world_is_refused_over_several(city):
    torch.manual_seed(0)
    sim = Sim(1)
    joint = build_actor_critic(sim.layout, (sim.H, sim.W), ModelConfig(**SMALL))
    with pytest.raises(ConfigError, match="model.architecture=generalist"):
        warm_start(joint, SimConfig(), TINY_IMITATION, [_world(city)])


def test_the_worlds_of_the_imitation_are_the_runs_with_shares_of_their_num_envs(city):
    cfg = TrainConfig().with_overrides(
        ["model.architecture=generalist", "num_envs=8", "frames_per_batch=256",
         f"worlds=[{{map: {city}, num_envs: 4, sim: {{n_evacuees: 3}}}}, {{sim: {{rescuers: [hlr, llr, llr]}}}}]"]
    )  # fmt: skip
    worlds = imitation_worlds(cfg)
    assert [(w.map, w.share, w.sim_config.n_evacuees) for w in worlds] == [(city, 0.5, 3), ("default", 1.0, 1)]
    assert worlds[1].sim_config.rescuers == ("hlr", "llr", "llr")
    assert imitation_worlds(TrainConfig()) == []


TINY_RUN = [
    "frames_per_batch=128", "sub_batch_size=64", "num_envs=4", "num_epochs=1", "progress=false", "eval_episodes=2",
    "eval_interval=0", "checkpoint_interval=0", "torch_threads=1", "sim_threads=1", "total_frames=128",
    "model.architecture=generalist", "model.lstm_hidden=16", "model.cnn_out=16",
]  # fmt: skip


def test_a_training_run_warm_starts_over_its_worlds(city, tmp_path):
    imitation = ["imitation.frames=64", "imitation.num_envs=4", "imitation.epochs=1", "imitation.dagger_rounds=0",
                 "imitation.batch_frames=64"]  # fmt: skip
    worlds = f"worlds=[{{map: {city}, num_envs: 2, sim: {{rescuers: [hlr, llr, llr], n_evacuees: 2}}}}]"
    sets = [f"--set={s}" for s in [*TINY_RUN, *imitation, "warm_start=imitation", worlds]]
    assert main(["train", "--run-dir", str(tmp_path / "run"), *sets]) == 0
    scalars = (tmp_path / "run" / "scalars.csv").read_text()
    assert ",imitation/frames,96\n" in scalars  # 64 of the run's world, 32 of the other


@pytest.mark.parametrize("where", ["map", "worlds"])
def test_training_refuses_a_held_out_evaluation_city(where, tmp_path, capsys):
    path = tmp_path / "looks-new.txt"
    path.write_text(held_out_city(*HELD_OUT_CITIES[1]).to_text())
    run = [*TINY_RUN, "warm_start=none"]
    run += [f"map={path}"] if where == "map" else [f"worlds=[{{map: {path}}}]"]
    assert main(["train", "--run-dir", str(tmp_path / "run"), *[f"--set={s}" for s in run]]) == 2
    err = capsys.readouterr().err
    assert "held out for evaluation" in err and "Traceback" not in err
    assert not (tmp_path / "run").exists()


def test_the_imitation_command_refuses_a_held_out_evaluation_city(tmp_path, capsys):
    from fireevac.train.imitation import main as imitation_main

    path = tmp_path / "city.txt"
    path.write_text(held_out_city(*HELD_OUT_CITIES[0]).to_text())
    assert imitation_main(["--out", str(tmp_path / "x.pt"), "--set", f"train.map={path}"]) == 2
    assert "held out for evaluation" in capsys.readouterr().err
    assert not (tmp_path / "x.pt").exists()
