"""Plain-Python reference rules shared by the tests (independent of the Numba core)."""

from __future__ import annotations

import functools
import math
from fractions import Fraction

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


@functools.cache
def line_cells(r1: int, c1: int) -> tuple[tuple[int, int], ...]:
    """Cells strictly between (0, 0) and (r1, c1) on their digital straight line (Bresenham's
    line, by its definition rather than the incremental algorithm): one cell per step along the
    longer axis, the n - 1 points ``(i / n) (r1, c1)``, ``n = max(|r1|, |c1|)``, with each
    coordinate rounded to the nearest integer, a half toward the start (exact rationals)."""
    n = max(abs(r1), abs(c1))

    def nearest(x: Fraction) -> int:
        return int(math.copysign(math.ceil(abs(x) - Fraction(1, 2)), x)) if x else 0

    return tuple((nearest(Fraction(i * r1, n)), nearest(Fraction(i * c1, n))) for i in range(1, n))


def los_view(
    viewable: np.ndarray, r: int, c: int, radius: float, heading: float = 0.0, half: float = math.pi
) -> np.ndarray:
    """(H, W) cells seen from (r, c): within ``radius`` and ``half`` of ``heading`` (all around at
    ``half = pi``), with the line (:func:`line_cells`) crossing only viewable cells (the end cell may be opaque)."""
    H, W = viewable.shape
    out = np.zeros((H, W), dtype=bool)
    out[r, c] = True
    R = int(math.ceil(radius))
    for dr in range(-R, R + 1):
        for dc in range(-R, R + 1):
            if (dr, dc) == (0, 0) or math.hypot(dr, dc) > radius or not (0 <= r + dr < H and 0 <= c + dc < W):
                continue
            d = (float(np.arctan2(-dr, dc)) - heading) % (2 * math.pi)
            if half < math.pi and (2 * math.pi - d if d > math.pi else d) > half + 1e-9:
                continue
            if all(viewable[r + a, c + b] for a, b in line_cells(dr, dc)):
                out[r + dr, c + dc] = True
    return out
