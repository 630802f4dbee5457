"""Fixed features of the observation the networks read (a leaf module of the trainer)."""

from __future__ import annotations

import math

import torch
from torch import nn

from fireevac.core.layout import EVACUEE_FIELDS, RESCUER_FIELDS, ObservationLayout, record_slice


class RelativeFeatures(nn.Module):
    """Evacuee offsets from each rescuer, computed from the observation vector of ``layout`` on a map of
    ``grid_size`` (H, W) cells (``fireevac.core.layout``: per rescuer row/(H-1), col/(W-1), cos, sin; per
    evacuee visible, row, col, cos, sin; then t/T_max).

    Per (rescuer, evacuee): ``visible * (d_row, d_col, distance) / max(H, W)``, and ``visible * (cos, sin,
    bearing / pi)`` of the bearing in the spec's angle convention (x = col east, y = -row north), the same
    convention as the polar actions' theta."""

    def __init__(self, layout: ObservationLayout, grid_size: tuple[int, int]):
        super().__init__()
        H, W = grid_size
        self.layout = layout
        self.M, self.N = layout.n_rescuers, layout.n_evacuees
        if self.M < 1 or self.N < 1:
            raise ValueError(f"an observation of {self.M} rescuers and {self.N} evacuees has no offsets to compute")
        self.rescuers, self.evacuees = layout.rescuer_block, layout.evacuee_block
        self.rescuer_pos = record_slice(RESCUER_FIELDS, "row", "col")
        self.evacuee_pos = record_slice(EVACUEE_FIELDS, "row", "col")
        self.visible = record_slice(EVACUEE_FIELDS, "visible", "visible")
        self.register_buffer("span", torch.tensor([H - 1.0, W - 1.0]))
        self.scale = float(max(H, W))
        self.size = 6 * self.M * self.N

    def forward(self, v: torch.Tensor) -> torch.Tensor:
        M, N, layout = self.M, self.N, self.layout
        resc = v[:, self.rescuers].reshape(-1, M, 1, layout.rescuer_stride)[..., self.rescuer_pos] * self.span
        evac = v[:, self.evacuees].reshape(-1, 1, N, layout.evacuee_stride)
        vis = evac[..., self.visible]
        d = (evac[..., self.evacuee_pos] * self.span - resc) * vis
        dist = d.norm(dim=-1, keepdim=True)
        bearing = torch.atan2(-d[..., :1], d[..., 1:2])
        direction = torch.cat([torch.cos(bearing), torch.sin(bearing), bearing / math.pi], -1) * (dist > 0)
        return torch.cat([d / self.scale, dist / self.scale, direction], -1).reshape(v.shape[0], self.size)
