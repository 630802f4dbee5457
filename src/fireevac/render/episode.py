"""Run one episode of a rescuer-team policy on a one-env ``Sim`` and record it.

Used by the command line (``fireevac demo`` / ``simulate``) and by anyone who
wants the frames, the replay (:mod:`fireevac.render.replay`) or the final
hidden truth of a single episode.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from tqdm import tqdm

from fireevac.core.outcome import OUTCOME_NAMES
from fireevac.core.sim import Sim
from fireevac.policies.base import TeamPolicy
from fireevac.render.frame import RenderConfig, render_frame
from fireevac.render.replay import RecordingTeam, ReplayConfig, ReplayRecorder
from fireevac.rollout import Step, rollout


@dataclass
class Episode:
    """One finished episode: frames (if recorded), per-step rewards and the final hidden truth."""

    info: dict[str, np.ndarray]
    """``sim.info()`` of the env at the end, batch dimension dropped (per-evacuee arrays have length N)."""
    rewards: np.ndarray
    """Team reward of every step, shape (steps,)."""
    frames: list[np.ndarray] = field(default_factory=list)
    """Rendered frames: the first observation, then one after every step (empty if not recorded)."""
    replay: dict[str, Any] | None = None
    """The episode's replay (:mod:`fireevac.render.replay`), if one was asked for."""

    @property
    def steps(self) -> int:
        """Number of steps the episode lasted."""
        return int(self.info["t"])

    @property
    def outcome(self) -> str:
        """Name of the outcome code (``OUTCOME_NAMES``): intercepted, safe, casualty or truncated."""
        return OUTCOME_NAMES[int(self.info["outcome"])]

    @property
    def total_reward(self) -> float:
        """Undiscounted team return."""
        return float(self.rewards.sum())


def run_episode(
    sim: Sim,
    policy: TeamPolicy,
    seed: int,
    record: bool = True,
    render_config: RenderConfig | None = None,
    progress: bool | None = False,
    replay: bool = False,
    replay_meta: dict[str, Any] | None = None,
    replay_config: ReplayConfig | None = None,
) -> Episode:
    """Reset the one-env ``sim`` with ``seed`` and step ``policy`` until the episode ends.

    Steps with :func:`fireevac.rollout.rollout` (``auto_reset=False``: the
    policy gets copies of the observations and the pre-step ``first`` flag,
    True on the first step only).  ``record`` renders a frame after the
    reset and after every step; ``replay`` records the episode's replay
    (:class:`~fireevac.render.replay.ReplayRecorder`, with ``replay_meta`` in
    its ``episode`` section).  ``progress``: tqdm bar over the steps (None:
    only on a terminal).
    """
    if sim.num_envs != 1:
        raise ValueError(f"run_episode needs a Sim with num_envs=1, got {sim.num_envs}")
    sim.reset(seeds=int(seed))
    frames = [render_frame(sim, 0, config=render_config)] if record else []
    recorder = ReplayRecorder(sim, 0, meta=replay_meta, config=replay_config) if replay else None
    team: TeamPolicy = policy
    if recorder is not None:
        recorder.start()
        team = RecordingTeam(policy, [recorder])
    rewards: list[float] = []
    limit = sim.config.max_steps
    disable = None if progress is None else not progress
    with tqdm(total=limit, desc="episode", unit="step", leave=False, disable=disable) as bar:

        def on_step(step: Step) -> None:
            rewards.append(float(step.result.reward[0]))
            if record:
                frames.append(render_frame(sim, 0, config=render_config))
            if recorder is not None:
                recorder.after_step(step)
            bar.update(1)

        rollout(sim, team, max_steps=limit, on_step=on_step)
    if not sim.state.done[0]:
        raise RuntimeError(f"the episode did not end within max_steps={limit} steps")
    info = {k: v[0] for k, v in sim.info().items()}
    return Episode(
        info=info,
        rewards=np.array(rewards, dtype=np.float64),
        frames=frames,
        replay=recorder.to_dict() if recorder is not None else None,
    )
