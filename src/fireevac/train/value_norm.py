"""Value normalisation: the critic learns standardised returns, one set of statistics per world.

With ``TrainConfig.value_norm`` each world of a run (the run's own, then every one of ``worlds``) keeps a
:class:`ValueNorm`: running moments of its value targets (the GAE returns, in PPO's ``reward_scale``
units), as MAPPO's ``ValueNorm`` (Yu et al., "The Surprising Effectiveness of PPO in Cooperative
Multi-Agent Games", 2022, where it helped most tasks).  Per batch of a world:

1. the critic's outputs (standardised units) are mapped back to returns, ``value * std + mean``;
2. GAE runs on those (the advantages are in return units, as without normalisation);
3. the moments are updated with the batch's returns (once per batch, before the epochs);
4. the critic's targets are the returns standardised by the updated moments.

Why per world: a crowd of 16 evacuees earns returns of another scale than one evacuee on a 16-cell map,
and one shared critic regressing both in return units spends its capacity and its gradient on the large
ones.  Standardised, every world's targets are about unit-sized.  The moments are exponential moving
averages with weight ``beta`` per batch, debiased as Adam's moments are, so the first batch sets them
and later batches move them slowly.  The critic's outputs are not rescaled when the moments move (no
PopArt: the critic head is shared by worlds of different moments), so a run whose critic learned
returns in their own units (a checkpoint trained without normalisation, or the imitation warm start,
whose critic fits the returns) should start with ``critic_warmup_frames``.
"""

from __future__ import annotations

import math
from typing import Any

import torch

MIN_VAR = 1e-4
"""Floor of the variance the targets are divided by (a world whose returns barely vary, e.g. in its first
batch, is not blown up)."""


class ValueNorm:
    """Running mean and variance of one world's value targets (see the module docstring)."""

    def __init__(self, beta: float, world: str | None = None) -> None:
        self.beta = float(beta)
        self.world = world  # the world's name (fireevac.train.worlds.world_name), which checkpoints record
        self.mean = 0.0
        self.mean_sq = 0.0
        self.debias = 0.0

    @property
    def ready(self) -> bool:
        """Whether a batch has been seen (before it: the identity, mean 0 and std 1)."""
        return self.debias > 0.0

    def stats(self) -> tuple[float, float]:
        """The debiased (mean, std) of the targets seen so far."""
        if not self.ready:
            return 0.0, 1.0
        mean = self.mean / self.debias
        return mean, math.sqrt(max(self.mean_sq / self.debias - mean * mean, MIN_VAR))

    def update(self, targets: torch.Tensor) -> None:
        """Move the moments toward one batch's targets."""
        x = targets.detach().double()
        b = self.beta
        self.mean = b * self.mean + (1.0 - b) * float(x.mean())
        self.mean_sq = b * self.mean_sq + (1.0 - b) * float((x * x).mean())
        self.debias = b * self.debias + (1.0 - b)

    def normalize(self, returns: torch.Tensor) -> torch.Tensor:
        """Returns in the critic's standardised units."""
        mean, std = self.stats()
        return (returns - mean) / std

    def denormalize(self, values: torch.Tensor) -> torch.Tensor:
        """The critic's outputs as returns."""
        mean, std = self.stats()
        return values * std + mean

    def state_dict(self) -> dict[str, Any]:
        """The moments and the world's name, for a checkpoint."""
        return {"beta": self.beta, "mean": self.mean, "mean_sq": self.mean_sq, "debias": self.debias,
                "world": self.world}  # fmt: skip

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore the moments of :meth:`state_dict` (``beta`` stays this run's)."""
        self.mean, self.mean_sq, self.debias = float(state["mean"]), float(state["mean_sq"]), float(state["debias"])


def value_norms(worlds: list[str], beta: float, saved: list[dict[str, Any]] | None = None) -> list[ValueNorm]:
    """One normaliser per world of ``worlds`` (their names, the run's own first), each with the moments
    ``saved`` (a checkpoint's ``value_norm``) holds for it, fresh ones for the others: by position when
    ``saved`` holds the same worlds in the same order (a resumed run, whose worlds may share a name) or
    was written before the moments were named and holds one per world; otherwise by name, for the names
    ``saved`` holds once."""
    norms = [ValueNorm(beta, name) for name in worlds]
    if not saved:
        return norms
    names = [s.get("world") for s in saved]
    if len(saved) == len(norms) and (names == list(worlds) or None in names):
        for n, s in zip(norms, saved, strict=True):
            n.load_state_dict(s)
        return norms
    once = {name: s for name, s in zip(names, saved, strict=True) if name is not None and names.count(name) == 1}
    for n in norms:
        if n.world in once:
            n.load_state_dict(once[n.world])
    return norms


__all__ = ["MIN_VAR", "ValueNorm", "value_norms"]
