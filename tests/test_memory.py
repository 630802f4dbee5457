"""The observation memory (``fireevac.train.memory``): an input encoding computed from observations only."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from fireevac.config import ConfigError
from fireevac.core.layout import ObservationLayout
from fireevac.core.sim import Sim
from fireevac.envs.torchrl_env import FireEvacTorchEnv
from fireevac.train.collector import RolloutCollector
from fireevac.train.config import TrainConfig
from fireevac.train.memory import ObservationMemory
from fireevac.train.model import MEMORY_GRID, MEMORY_VECTOR, ActorCritic, ModelConfig
from fireevac.train.policy import TrainedTeam

H = W = 12
M, N = 2, 1
LAYOUT = ObservationLayout(tuple(f"rescuer_{m}" for m in range(M)), N)


def _obs(evacuee: tuple[int, int] | None = None, fov: list[tuple[int, int]] = ()) -> tuple[torch.Tensor, torch.Tensor]:
    """One environment's observation: rescuers at (0, 0) and (H-1, W-1), the evacuee visible at ``evacuee``,
    the HLR viewing the cells ``fov``."""
    v = torch.zeros(1, LAYOUT.vector_size)
    v[0, LAYOUT.rescuer_block][[0, 1]] = 0.0
    block = v[0, LAYOUT.rescuer_block].clone()
    block[4:6] = 1.0
    v[0, LAYOUT.rescuer_block] = block
    if evacuee is not None:
        e = torch.tensor([1.0, evacuee[0] / (H - 1), evacuee[1] / (W - 1), 1.0, 0.0])
        v[0, LAYOUT.evacuee_block] = e
    g = torch.zeros(1, LAYOUT.grid_channels, H, W, dtype=torch.uint8)
    for r, c in fov:
        g[0, LAYOUT.fov_channel(0), r, c] = 1
    return v, g


def test_last_sighting_and_staleness_follow_the_observations():
    mem = ObservationMemory(LAYOUT, (H, W), horizon=10.0, spread=0.5)
    yes, no = torch.tensor([True]), torch.tensor([False])
    vec, grid = mem.update(*_obs(None, [(5, 5)]), yes)
    assert float(grid[0, 0].max()) == 0.0 and float(vec[0, 0]) == 0.0  # nothing seen yet
    assert float(grid[0, 1, 5, 5]) == 0.0 and float(grid[0, 1, 0, 0]) == 1.0  # viewed now / never viewed
    vec, grid = mem.update(*_obs((3, 4), []), no)
    assert float(grid[0, 0, 3, 4]) == pytest.approx(1.0) and int(grid[0, 0].argmax()) == 3 * W + 4
    assert vec[0, :4].tolist() == pytest.approx([1.0, 0.0, 3 / (H - 1), 4 / (W - 1)])
    assert float(grid[0, 1, 5, 5]) == pytest.approx(0.1)  # one step since it was viewed, horizon 10
    for k in range(1, 4):  # out of view: the blob stays at the sighting and widens
        vec, grid = mem.update(*_obs(None, []), no)
        sigma = 1.0 + 0.5 * k
        assert float(grid[0, 0, 3, 6]) == pytest.approx(np.exp(-4 / (2 * sigma**2)), rel=1e-5)
        assert float(vec[0, 1]) == pytest.approx(k / 10.0)
    assert float(grid[0, 1, 5, 5]) == pytest.approx(0.4)
    # the relative features of the last sighting: from the rescuer at (0, 0), offset (3, 4) cells
    rel = vec[0, 4:]
    assert rel[:3].tolist() == pytest.approx([3 / 12, 4 / 12, 5 / 12], rel=1e-5)
    vec, grid = mem.update(*_obs(None, []), yes)  # a new episode forgets everything
    assert float(grid[0, 0].max()) == 0.0 and float(vec.abs().max()) == 0.0
    assert float(grid[0, 1].min()) == 1.0


def _memory_model(sim: Sim) -> ActorCritic:
    torch.manual_seed(0)
    m = ActorCritic(sim.layout, (sim.H, sim.W), ModelConfig(memory=True))  # fmt: skip
    with torch.no_grad():
        for p in m.parameters():
            p.normal_(0.0, 0.2)
    return m


def test_collector_and_trained_team_see_the_same_memory():
    """The features the PPO update reads are the ones a deployed team computes from the same observations,
    and the network's actions depend on them."""
    env = FireEvacTorchEnv(3, seed=4)
    model = _memory_model(env.sim)
    batch, _ = RolloutCollector(env, model, frames_per_batch=3 * 40).collect()
    assert batch["is_init"][:, 1:].any(), "expected an episode to end inside the rollout"
    mem = model.make_memory()
    for t in range(batch.shape[1]):
        obs = batch[:, t]
        v, g = mem.update(obs["observation", "vector"], obs["observation", "grid"], obs["is_init"].squeeze(-1))
        assert torch.equal(v, obs[MEMORY_VECTOR]) and torch.equal(g, obs[MEMORY_GRID])
    seen = batch[MEMORY_VECTOR][..., 0] > 0
    assert seen.any(), "expected a sighting in the rollout"
    # the same actions from TrainedTeam (deterministic) as from the lean path on the same observation stream
    sim = Sim(1)
    sim.reset(4)
    team = TrainedTeam(model, sim, deterministic=True)
    first = np.ones(1, bool)
    lean_mem = model.make_memory()
    h, c = model.initial_state(1)
    prev = torch.zeros(1, model.action_size)
    for _ in range(30):
        obs = {"vector": sim.obs_vector.copy(), "grid": sim.obs_grid.copy()}
        a = team.act(obs, first)
        v, g = torch.as_tensor(obs["vector"]), torch.as_tensor(obs["grid"])
        init = torch.as_tensor(first)
        mv, mg = lean_mem.update(v, g, init)
        b, _, _, h, c = model.act(v, g, init, h, c, prev, deterministic=True, memory=(mv, mg))
        np.testing.assert_allclose(a, b.numpy(), atol=1e-5)
        blind, *_ = model.act(v, g, init, h, c, prev, deterministic=True, memory=(mv * 0, mg * 0))
        prev = b
        res = sim.step(a, auto_reset=True)
        first = np.zeros(1, bool)
        first[res.final_index] = True
    assert not torch.allclose(blind, b, atol=1e-3), "the actions should depend on the memory"


def test_memory_needs_its_features_and_refuses_the_imitation_warm_start():
    sim = Sim(1)
    model = _memory_model(sim)
    v, g = torch.as_tensor(sim.obs_vector), torch.as_tensor(sim.obs_grid)
    h, c = model.initial_state(1)
    with pytest.raises(ValueError, match="observation memory"):
        model.act(v, g, torch.ones(1, dtype=torch.bool), h, c, None)
    with pytest.raises(ConfigError, match="model.memory"):
        TrainConfig().with_overrides(["model.memory=true"])
    TrainConfig().with_overrides(["model.memory=true", "warm_start=none"])
