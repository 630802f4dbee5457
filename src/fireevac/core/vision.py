"""Line of sight and fields of view (spec sections 4-5).

``los_table`` builds, once per map, the offsets within a radius sorted by
distance with the cells their Bresenham line crosses; ``los_fov`` marks the
cells an agent sees through viewable cells, ``square_fov`` the HLR's downward
camera.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from fireevac.world.grid import angle_diff


def bresenham(r1: int, c1: int) -> list[tuple[int, int]]:
    """Cells strictly between (0, 0) and (r1, c1) on Bresenham's line."""
    cells = []
    r, c = 0, 0
    dr, dc = abs(r1), abs(c1)
    sr, sc = (1 if r1 > 0 else -1), (1 if c1 > 0 else -1)
    err = dc - dr
    while (r, c) != (r1, c1):
        e2 = 2 * err
        if e2 > -dr:
            err -= dr
            c += sc
        if e2 < dc:
            err += dc
            r += sr
        if (r, c) != (r1, c1):
            cells.append((r, c))
    return cells


def los_table(radius: float, shape: tuple[int, int] | None = None) -> tuple[np.ndarray, ...]:
    """Offsets within ``radius`` sorted by distance, with their angle and the
    cells their line of sight crosses (CSR arrays), for ``kernels.los_fov``.
    With a map ``shape`` (H, W), only the offsets that can land inside such a
    map (|dr| < H, |dc| < W): the others are never looked at, so the table
    stops growing with the radius beyond the map's diagonal."""
    if shape is None:
        R_rows = R_cols = int(math.ceil(radius))
    else:
        R_rows = int(math.ceil(min(radius, shape[0] - 1)))
        R_cols = int(math.ceil(min(radius, shape[1] - 1)))
    offs = [(dr, dc) for dr in range(-R_rows, R_rows + 1) for dc in range(-R_cols, R_cols + 1) if (dr, dc) != (0, 0)]
    offs = [o for o in offs if math.hypot(*o) <= radius + 1e-9]
    offs.sort(key=lambda o: (math.hypot(*o), math.atan2(-o[0], o[1])))
    ptr, lr, lc = [0], [], []
    for dr, dc in offs:
        for r, c in bresenham(dr, dc):
            lr.append(r)
            lc.append(c)
        ptr.append(len(lr))
    a = np.array(offs, dtype=np.int64).reshape(-1, 2)
    return (
        a[:, 0].copy(),
        a[:, 1].copy(),
        np.hypot(a[:, 0], a[:, 1]).astype(np.float64),
        np.arctan2(-a[:, 0], a[:, 1]).astype(np.float64),
        np.array(ptr, dtype=np.int64),
        np.array(lr, dtype=np.int64),
        np.array(lc, dtype=np.int64),
    )


@njit(cache=True)
def los_fov(
    r, c, heading, radius, half_angle, viewable, H, W, off_dr, off_dc, off_d, off_a, los_ptr, los_dr, los_dc, out
):
    """Mark in ``out`` the cells within ``radius`` and ``half_angle`` of
    ``heading`` whose Bresenham line from (r, c) crosses only viewable cells
    (the end cell itself may be opaque: it is seen, not seen through).
    ``half_angle >= pi`` gives an all-around view (the evacuee).  Cells are
    only ever set, never cleared."""
    out[r * W + c] = True
    cone = half_angle < math.pi
    limit = half_angle + 1e-9
    for j in range(off_dr.shape[0]):
        if off_d[j] > radius:
            break  # offsets are sorted by distance
        nr, nc = r + off_dr[j], c + off_dc[j]
        if nr < 0 or nr >= H or nc < 0 or nc >= W:
            continue
        if cone and angle_diff(off_a[j], heading) > limit:
            continue
        # the whole line without an early exit: lines are short (at most the
        # radius) and a branch per cell costs more than the reads it saves
        clear = True
        for q in range(los_ptr[j], los_ptr[j + 1]):
            clear &= viewable[(r + los_dr[q]) * W + (c + los_dc[q])]
        i = nr * W + nc
        out[i] = out[i] | clear


@njit(cache=True)
def square_fov(r, c, radius, H, W, out):
    """The HLR's downward camera: the square of Chebyshev ``radius``."""
    for rr in range(max(0, r - radius), min(H, r + radius + 1)):
        for cc in range(max(0, c - radius), min(W, c + radius + 1)):
            out[rr * W + cc] = True
