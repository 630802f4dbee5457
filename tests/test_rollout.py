"""The one policy stepping loop, ``fireevac.rollout``: observations and ``first`` flags handed to the policy,
frozen or auto-reset environments, and where the loop stops."""

from __future__ import annotations

import numpy as np
import pytest

from fireevac.config import SimConfig
from fireevac.core.sim import Sim
from fireevac.policies.base import RandomTeam
from fireevac.rollout import Step, rollout


class Recorder(RandomTeam):
    """Random actions; remembers what it was given."""

    def __init__(self, sim: Sim, seed: int = 0):
        super().__init__(sim, seed)
        self.firsts: list[np.ndarray] = []
        self.vectors: list[np.ndarray] = []

    def act(self, obs, first):
        self.firsts.append(first.copy())
        self.vectors.append(obs["vector"])
        return super().act(obs, first)


def test_without_auto_reset_it_steps_until_every_env_is_done() -> None:
    sim = Sim(4, config=SimConfig.from_kwargs(max_steps=30))
    sim.reset(np.arange(4, dtype=np.uint64))
    team, steps = Recorder(sim), []
    k = rollout(sim, team, on_step=steps.append)
    assert sim.state.done.all() and k == len(steps) == len(team.firsts) == int(sim.state.t.max())
    assert team.firsts[0].all() and not np.any(team.firsts[1:])  # first only before the first step
    assert [s.index for s in steps] == list(range(1, k + 1))
    ended = np.zeros(4, np.bool_)
    for s in steps:
        assert isinstance(s, Step) and s.obs["vector"] is team.vectors[s.index - 1]
        assert np.array_equal(s.running, ~ended)  # frozen envs are still acted for, flagged not running
        ended[s.result.final_index] = True
    assert ended.all()
    assert rollout(sim, team) == 0  # nothing left to step


def test_with_auto_reset_first_marks_the_next_episodes() -> None:
    sim = Sim(3, config=SimConfig.from_kwargs(max_steps=5))
    sim.reset(0)
    team, steps = Recorder(sim), []
    assert rollout(sim, team, auto_reset=True, max_steps=12, on_step=steps.append) == 12
    assert team.firsts[0].all()
    for step, next_first in zip(steps[:-1], team.firsts[1:], strict=True):
        expect = np.zeros(3, np.bool_)
        expect[step.result.final_index] = True
        assert np.array_equal(next_first, expect) and step.running.all()
    assert any(len(s.result.final_index) for s in steps)  # episodes of 5 steps did end within 12
    with pytest.raises(ValueError, match="max_steps"):
        rollout(sim, team, auto_reset=True)


def test_max_steps_and_stop_end_it_early() -> None:
    sim = Sim(2)
    sim.reset(1)
    assert rollout(sim, RandomTeam(sim), max_steps=3) == 3 and int(sim.state.t.max()) == 3
    asked: list[int] = []

    def stop(k: int) -> bool:
        asked.append(k)
        return k >= 2

    assert rollout(sim, RandomTeam(sim), stop=stop) == 2 and asked == [0, 1, 2]
