"""What the team's observations say about the past: an input encoding computed from observations only.

The shared observation (spec section 5) holds the evacuee only while a rescuer
sees it and the fields of view only of this step; the LSTM must learn to
remember both.  :class:`ObservationMemory` keeps, per environment, two things
every search team keeps, from nothing but the observation stream and the
episode-start flags ("a channel of where the evacuee was last seen or
a belief map computed from observations only"):

- **where each evacuee was last seen** and how many steps ago: a grid channel
  (a Gaussian blob at the last sighting whose width grows by
  ``memory_spread`` cells per step since, the maximum over evacuees; zero before
  the first sighting) and, per evacuee, ``(seen, steps since / horizon, row, col)``
  plus the offsets of that position from every rescuer
  (:class:`fireevac.train.features.RelativeFeatures` applied to the last sighting);
- **how long ago each cell was last in a field of view**: a grid channel
  ``min(1, (t - t_viewed) / memory_horizon)``, 1 for cells never viewed, the
  search's coverage map.

The memory reads the observation vector and the field-of-view channels
(positions from :mod:`fireevac.core.layout`) and counts the steps since the
episode started itself, so it knows nothing a deployed team would not.  The
collector and :class:`fireevac.train.policy.TrainedTeam` update it with every
observation; the PPO update reads the stored features, so a training
sequence needs no scan.
"""

from __future__ import annotations

import torch

from fireevac.core.layout import EVACUEE_FIELDS, ObservationLayout, record_slice
from fireevac.train.features import RelativeFeatures

MEMORY_CHANNELS = 2
"""Grid channels of the memory: the last-sighting blob and the staleness of every cell."""
EVACUEE_MEMORY_FIELDS = ("seen", "since", "row", "col")
"""Per-evacuee entries of the memory vector (then the relative features of the last sightings)."""


def memory_vector_size(n_rescuers: int, n_evacuees: int) -> int:
    """Length of the memory vector for M rescuers and N evacuees."""
    return len(EVACUEE_MEMORY_FIELDS) * n_evacuees + 6 * n_rescuers * n_evacuees


class ObservationMemory:
    """The batched memory of B environments observing ``layout`` on a map of ``grid_size`` (H, W) cells
    (see the module docstring)."""

    def __init__(self, layout: ObservationLayout, grid_size: tuple[int, int], horizon: float, spread: float):
        if not horizon > 0 or not spread >= 0:
            raise ValueError(f"memory_horizon must be > 0 and memory_spread >= 0, got {horizon} and {spread}")
        self.H, self.W = grid_size
        self.layout = layout
        self.M, self.N = layout.n_rescuers, layout.n_evacuees
        self.horizon, self.spread = float(horizon), float(spread)
        self.relative = RelativeFeatures(layout, grid_size)
        self.evacuees = layout.evacuee_block
        self.visible = record_slice(EVACUEE_FIELDS, "visible", "visible")
        self.position = record_slice(EVACUEE_FIELDS, "row", "col")
        self.fov = layout.fov_channels
        self.span = torch.tensor([self.H - 1.0, self.W - 1.0])
        rows = torch.arange(self.H, dtype=torch.float32).view(1, 1, self.H, 1)
        cols = torch.arange(self.W, dtype=torch.float32).view(1, 1, 1, self.W)
        self._rows, self._cols = rows, cols
        self.vector_size = memory_vector_size(self.M, self.N)
        self.batch = 0

    def reset(self, batch: int) -> None:
        """Forget everything for ``batch`` environments."""
        self.batch = batch
        self.age = torch.zeros(batch)
        self.viewed_at = torch.full((batch, self.H, self.W), -torch.inf)
        self.last_pos = torch.zeros(batch, self.N, 2)  # cells (row, col)
        self.last_age = torch.full((batch, self.N), -torch.inf)

    def update(
        self, vector: torch.Tensor, grid: torch.Tensor, is_init: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Take this step's observation (``is_init [B]``: the first of an episode) and return the memory
        features ``(vector [B, K], grid [B, 2, H, W])``."""
        B = vector.shape[0]
        if self.batch != B:
            self.reset(B)
        is_init = is_init.reshape(B)
        fresh = is_init.view(B, 1)
        self.age = torch.where(is_init, torch.zeros_like(self.age), self.age + 1)
        self.viewed_at = torch.where(fresh.view(B, 1, 1), -torch.inf, self.viewed_at)
        self.last_age = torch.where(fresh, -torch.inf, self.last_age)
        age = self.age.view(B, 1)
        in_view = grid[:, self.fov].amax(1) > 0
        self.viewed_at = torch.where(in_view, age.view(B, 1, 1), self.viewed_at)
        evac = vector[:, self.evacuees].reshape(B, self.N, -1)
        vis = evac[..., self.visible].squeeze(-1) > 0.5
        self.last_pos = torch.where(vis.unsqueeze(-1), evac[..., self.position] * self.span, self.last_pos)
        self.last_age = torch.where(vis, age, self.last_age)
        return self.features(vector)

    def features(self, vector: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The memory features of the current state (``vector``: this step's observation vector)."""
        B, N = vector.shape[0], self.N
        seen = torch.isfinite(self.last_age)
        since = torch.where(seen, self.age.view(B, 1) - self.last_age, torch.zeros_like(self.last_age))
        stale = ((self.age.view(B, 1, 1) - self.viewed_at) / self.horizon).clamp(0, 1)  # never viewed: inf -> 1
        sigma = 1.0 + self.spread * since
        d2 = (self._rows - self.last_pos[..., 0].view(B, N, 1, 1)) ** 2 + (
            self._cols - self.last_pos[..., 1].view(B, N, 1, 1)
        ) ** 2
        blob = torch.exp(-d2 / (2 * sigma.view(B, N, 1, 1) ** 2)) * seen.view(B, N, 1, 1)
        grid = torch.stack([blob.amax(1), stale], 1)
        # the relative features of the last sightings: the observation vector with each evacuee's record
        # replaced by (seen, last row, last col, 0, 0)
        evac = vector.new_zeros(B, N, self.layout.evacuee_stride)
        evac[..., self.visible] = seen.unsqueeze(-1).float()
        evac[..., self.position] = self.last_pos / self.span
        proxy = vector.clone()
        proxy[:, self.evacuees] = evac.reshape(B, -1)
        per_evacuee = torch.stack(
            [seen.float(), (since / self.horizon).clamp(max=1.0), *(self.last_pos / self.span).unbind(-1)], -1
        ) * seen.unsqueeze(-1)
        return torch.cat([per_evacuee.reshape(B, -1), self.relative(proxy)], -1), grid
