"""Plain-Python reference rules shared by the tests (independent of the Numba core)."""

from __future__ import annotations

import numpy as np

DR = (0, -1, -1, -1, 0, 1, 1, 1)
DC = (1, 1, 0, -1, -1, -1, 0, 1)
"""The 8 moves, counter-clockwise from east (the core's direction order)."""


def can_step(p: np.ndarray, r: int, c: int, k: int) -> bool:
    """May an agent step from (r, c) in direction k over the (H, W) mask ``p``?  Diagonals
    need both orthogonal neighbours passable (no corner cutting)."""
    H, W = p.shape
    nr, nc = r + DR[k], c + DC[k]
    if not (0 <= nr < H and 0 <= nc < W) or not p[nr, nc]:
        return False
    return not (DR[k] and DC[k] and (not p[nr, c] or not p[r, nc]))
