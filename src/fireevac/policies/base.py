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

from collections.abc import Callable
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


class DecentralizedTeam:
    """Decentralized execution (``comms.execution = "decentralized"``, spec section 9): one copy of
    the team policy per rescuer, each acting on that rescuer's own view (``Sim.rescuer_view``: its
    own data fresh, its teammates' as last received, with their age) and contributing only its own
    rescuer's part of the joint action.  Each copy keeps its own memory (a scripted belief, a
    recurrent state), as a policy running on that rescuer would.  The ``obs`` handed to :meth:`act`
    (the controller's view) is not read.  Under perfect links every view is the shared observation,
    so a deterministic policy acts as it does centralized."""

    def __init__(self, sim: Sim, members: list[TeamPolicy]):
        if len(members) != sim.M:
            raise ValueError(f"decentralized execution needs one policy per rescuer ({sim.M}), got {len(members)}")
        self.sim, self.members = sim, list(members)
        self.name = getattr(self.members[0], "name", "team")
        self._slices = sim.layout.action_slices

    def act(self, obs: dict[str, np.ndarray], first: np.ndarray) -> np.ndarray:
        """Every rescuer's part, from its own copy of the policy on its own view."""
        out = None
        for m, team in enumerate(self.members):
            a = np.asarray(team.act(self.sim.rescuer_view(m), first))
            if out is None:
                out = np.array(a, copy=True)
            out[:, self._slices[m]] = a[:, self._slices[m]]
        return out

    def replay_extras(self, b: int) -> dict:
        """The extras of the controller node's copy (the replay's belief is that rescuer's)."""
        extras_of = getattr(self.members[self.sim.controller], "replay_extras", None)
        return extras_of(b) if callable(extras_of) else {}

    def __getattr__(self, name: str):
        if name == "members":  # not set yet (a copy being built): no recursion
            raise AttributeError(name)
        return getattr(self.members[0], name)


def for_execution(sim: Sim, build: Callable[[], TeamPolicy]) -> TeamPolicy:
    """The team ``build()`` makes, run as ``sim.config.comms.execution`` says: one policy acting on
    the controller node's view (centralized), or a :class:`DecentralizedTeam` of ``sim.M`` copies."""
    if sim.config.comms.execution == "decentralized" and sim.M > 1:
        return DecentralizedTeam(sim, [build() for _ in range(sim.M)])
    return build()
