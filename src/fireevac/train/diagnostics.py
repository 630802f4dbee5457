"""What a training batch says about the team's behaviour, for the logs (issue 10, "Know why").

- :func:`rescuer_motion`: the share of steps in which each rescuer's cell changed (from the
  observation vectors of consecutive steps of one episode).  A policy whose sampled targets
  are unreachable, or whose ``r`` is near 0, does not move at all, and nothing it does is
  rewarded;
- the action distribution's mean pre-tanh scale per action number comes from the loss
  (``ppo_loss``'s ``action_scale``).

Both read only what the team observes.
"""

from __future__ import annotations

import torch

from fireevac.core.layout import RESCUER_FIELDS, ObservationLayout, record_slice


def rescuer_motion(vector: torch.Tensor, is_init: torch.Tensor, grid_shape: tuple[int, int, int]) -> torch.Tensor:
    """Share of transitions ``t -> t + 1`` inside an episode in which rescuer m's cell changed, per rescuer
    (``[M]``), from observation vectors ``[B, T + 1, V]`` and ``is_init [B, T + 1]``."""
    channels, H, W = grid_shape
    layout = ObservationLayout.from_shapes(vector.shape[-1], channels)
    M, stride = layout.n_rescuers, layout.rescuer_stride
    pos = record_slice(RESCUER_FIELDS, "row", "col")
    span = torch.tensor([H - 1.0, W - 1.0])
    cells = (vector[..., : M * stride].reshape(*vector.shape[:-1], M, stride)[..., pos] * span).round()
    moved = (cells[:, 1:] != cells[:, :-1]).any(-1)  # [B, T, M]
    inside = ~is_init[:, 1:]
    return (moved & inside.unsqueeze(-1)).sum((0, 1)) / inside.sum().clamp_min(1)
