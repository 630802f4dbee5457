"""The protocol every rescuer-team controller implements.

A policy acts for a whole batch at once.  It is built from a ``Sim`` but may
read only what the rescuers know: the static map (``sim.city``), the
configuration (``sim.config``), the action bounds and the observations it is
given; never the hidden state (``sim.state``).  ``first[b]`` is True when
``obs`` is the first observation of a new episode in env ``b`` (the pre-step
done flag): recurrent and stateful policies reset their memory there.

A policy may also have ``replay_extras(b) -> dict``: what it believed or
estimated in env ``b`` at its last ``act`` (the scripted team's belief over the
evacuee and its goals, a learned policy's value estimate), which replays
record (:mod:`fireevac.render.replay`; a ``"belief"`` entry is a flat array of
probabilities over the cells).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from fireevac.core.sim import Sim


@runtime_checkable
class TeamPolicy(Protocol):
    """Maps a batch of shared observations to joint actions ``(B, D)``."""

    name: str

    def act(self, obs: dict[str, np.ndarray], first: np.ndarray) -> np.ndarray:
        """Joint actions in physical units for every env of the batch."""
        ...


class RandomTeam:
    """Uniform random actions within the bounds (a floor to beat)."""

    name = "random"

    def __init__(self, sim: Sim, seed: int = 0):
        self.low, self.high = sim.action_low, sim.action_high
        self.rng = np.random.default_rng(seed)

    def act(self, obs: dict[str, np.ndarray], first: np.ndarray) -> np.ndarray:
        B = obs["vector"].shape[0]
        return self.rng.uniform(self.low, self.high, size=(B, len(self.low))).astype(np.float32)


class NoRescuers:
    """No rescuers at all: use with a config whose ``rescuers`` is empty."""

    name = "none"

    def __init__(self, sim: Sim):
        if sim.M != 0:
            raise ValueError("the 'none' policy needs a simulation built with rescuers=()")

    def act(self, obs: dict[str, np.ndarray], first: np.ndarray) -> np.ndarray:
        return np.zeros((obs["vector"].shape[0], 0), dtype=np.float32)
