"""The one policy stepping loop: evaluation, rendering and imitation use it.

:func:`rollout` steps a batched ``Sim`` that the caller has just reset with a
:class:`~fireevac.policies.base.TeamPolicy`: each step it hands the policy
copies of the shared observation and the pre-step ``first`` flags (True
where the observation is the first of an episode: everywhere on the first
step, then, with ``auto_reset``, where an episode ended on the step before),
steps the ``Sim`` with the actions and calls ``on_step`` with a :class:`Step`.

- ``auto_reset=False`` (evaluation, rendering): finished envs stay frozen and
  the loop ends when every env is done (or after ``max_steps``, or when
  ``stop`` says so).  The policy still acts for the whole batch, frozen envs
  included, so its per-env randomness does not depend on which envs are done.
- ``auto_reset=True`` (imitation): finished envs start their next episode at
  once and the loop runs exactly ``max_steps`` steps.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from fireevac.core.sim import Sim, StepResult
from fireevac.policies.base import TeamPolicy


@dataclass
class Step:
    """One step of a rollout, as ``on_step`` sees it (after ``sim.step``)."""

    index: int
    """Steps taken so far, this one included (1 on the first step)."""
    obs: dict[str, np.ndarray]
    """The observation the policy acted on (copies, taken before the step)."""
    first: np.ndarray
    """The pre-step flags the policy got: True where ``obs`` was the first of an episode, bool ``(B,)``."""
    running: np.ndarray
    """Envs that were not done before the step (all of them with ``auto_reset``), bool ``(B,)``."""
    actions: np.ndarray
    """What the policy returned."""
    result: StepResult
    """What ``sim.step`` returned (rewards, ends, ``final_info`` of the episodes that ended)."""


def observation(sim: Sim) -> dict[str, np.ndarray]:
    """Copies of the shared observation of every env (what a policy is given): with imperfect
    links, the controller node's view with its ``age`` entry (``Sim.rescuer_view``)."""
    obs = {"vector": sim.obs_vector.copy(), "grid": sim.obs_grid.copy()}
    age = observed_age(sim)
    if age is not None:
        obs["age"] = age
    return obs


def observed_age(sim: Sim) -> np.ndarray | None:
    """The ``age`` entry of :func:`observation` (the ages of teammate data in the controller node's view),
    None in a world whose links give every rescuer the same view."""
    return sim.controller_age() if sim.views_differ else None


def rollout(
    sim: Sim,
    policy: TeamPolicy,
    *,
    auto_reset: bool = False,
    max_steps: int | None = None,
    on_step: Callable[[Step], None] | None = None,
    stop: Callable[[int], bool] | None = None,
) -> int:
    """Step the freshly reset ``sim`` with ``policy`` (see the module docstring); returns the
    number of steps taken.  ``stop(k)``, asked before each step with the steps taken so far,
    ends the loop early when it returns True."""
    if auto_reset and max_steps is None:
        raise ValueError("an auto-resetting rollout needs max_steps")
    B = sim.num_envs
    first = np.ones(B, dtype=np.bool_)
    k = 0
    while max_steps is None or k < max_steps:
        if not auto_reset and sim.state.done.all():
            break
        if stop is not None and stop(k):
            break
        running = ~sim.state.done
        obs = observation(sim)
        actions = policy.act(obs, first)
        result = sim.step(actions, auto_reset=auto_reset)
        k += 1
        if on_step is not None:
            on_step(Step(k, obs, first, running, actions, result))
        first = np.zeros(B, dtype=np.bool_)
        if auto_reset:
            first[result.final_index] = True
    return k
