"""Grid routines shared by the core and the policies: moves, a binary heap,
Dijkstra distance fields, A* and the nearest passable cell.

A leaf module (it imports nothing of fireevac).  Grids are flattened: cell
``(r, c)`` is index ``r * W + c``; moves are 8-connected with octile costs and
no corner cutting (spec conventions).  Angles use ``x = col`` (east) and
``y = -row`` (north), counter-clockwise.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

INF = np.inf
SQRT2 = math.sqrt(2.0)
DR = np.array([0, -1, -1, -1, 0, 1, 1, 1], dtype=np.int64)
DC = np.array([1, 1, 0, -1, -1, -1, 0, 1], dtype=np.int64)
"""8-neighbour offsets, counter-clockwise from east."""
DCOST = np.array([1.0, SQRT2, 1.0, SQRT2, 1.0, SQRT2, 1.0, SQRT2])
DANG = np.arctan2(-DR.astype(np.float64), DC.astype(np.float64))


@njit(cache=True, inline="always")
def angle_diff(a, b):
    """Absolute difference of two angles, in [0, pi]."""
    d = (a - b) % (2.0 * math.pi)
    return 2.0 * math.pi - d if d > math.pi else d


@njit(cache=True, inline="always")
def can_step(passable, H, W, r, c, k):
    """May an agent step from (r, c) in direction k?  Diagonals need both
    orthogonal neighbours passable (no corner cutting, spec conventions)."""
    nr, nc = r + DR[k], c + DC[k]
    if nr < 0 or nr >= H or nc < 0 or nc >= W:
        return False
    if not passable[nr * W + nc]:
        return False
    if DR[k] != 0 and DC[k] != 0:
        if not passable[nr * W + c] or not passable[r * W + nc]:
            return False
    return True


# ----------------------------------------------------------------------------
# binary heap on (key, value) arrays; heap[0] holds the size in hsize[0]
# ----------------------------------------------------------------------------
@njit(cache=True, inline="always")
def _heap_push(hk, hv, hsize, key, val):
    i = hsize[0]
    hsize[0] += 1
    while i > 0:
        p = (i - 1) >> 1
        if hk[p] <= key:
            break
        hk[i] = hk[p]
        hv[i] = hv[p]
        i = p
    hk[i] = key
    hv[i] = val


@njit(cache=True, inline="always")
def _heap_pop(hk, hv, hsize):
    key, val = hk[0], hv[0]
    hsize[0] -= 1
    n = hsize[0]
    lk, lv = hk[n], hv[n]
    i = 0
    while True:
        c = 2 * i + 1
        if c >= n:
            break
        if c + 1 < n and hk[c + 1] < hk[c]:
            c += 1
        if hk[c] >= lk:
            break
        hk[i] = hk[c]
        hv[i] = hv[c]
        i = c
    if n > 0:
        hk[i] = lk
        hv[i] = lv
    return key, val


# ----------------------------------------------------------------------------
# shortest paths (8-connected, octile costs, no corner cutting)
# ----------------------------------------------------------------------------
@njit(cache=True)
def distance_field(passable, H, W, gr, gc, dist, hk, hv):
    """Dijkstra distances from every cell to goal (gr, gc) over ``passable``.

    Moves are symmetric, so ``dist[x]`` is the shortest path length from x to
    the goal; unreachable cells (and all cells if the goal is impassable) are
    inf.  The evacuee's v_opt and every time to safety use this field."""
    for i in range(H * W):
        dist[i] = INF
    g = gr * W + gc
    if not passable[g]:
        return
    hsize = np.zeros(1, dtype=np.int64)
    dist[g] = 0.0
    _heap_push(hk, hv, hsize, 0.0, g)
    while hsize[0] > 0:
        d, v = _heap_pop(hk, hv, hsize)
        if d > dist[v]:
            continue
        r, c = v // W, v % W
        for k in range(8):
            if can_step(passable, H, W, r, c, k):
                u = (r + DR[k]) * W + (c + DC[k])
                nd = d + DCOST[k]
                if nd < dist[u] - 1e-9:
                    dist[u] = nd
                    _heap_push(hk, hv, hsize, nd, u)


@njit(cache=True)
def descend(passable, H, W, dist, r, c):
    """Direction index of the next cell on a shortest path down ``dist`` from
    (r, c), or -1 if there is none.  Ties go to the lowest direction index."""
    best, bk = INF, -1
    for k in range(8):
        if can_step(passable, H, W, r, c, k):
            u = (r + DR[k]) * W + (c + DC[k])
            v = DCOST[k] + dist[u]
            if v < best - 1e-9:
                best, bk = v, k
    return bk


@njit(cache=True)
def field_is_exact(passable, H, W, dist, r, c, gr, gc):
    """True if the descent from (r, c) reaches the goal through passable cells
    with every step consistent with ``dist``.  Since cells only ever become
    impassable (fire grows), this proves ``dist[r, c]`` is still exact."""
    if dist[r * W + c] == INF:
        return True  # stays unreachable: distances never decrease
    for _ in range(H * W):
        if r == gr and c == gc:
            return True
        if not passable[r * W + c]:
            return False
        k = descend(passable, H, W, dist, r, c)
        if k < 0:
            return False
        nr, nc = r + DR[k], c + DC[k]
        if abs(dist[r * W + c] - DCOST[k] - dist[nr * W + nc]) > 1e-6:
            return False
        r, c = nr, nc
    return False


@njit(cache=True)
def astar(passable, H, W, sr, sc, tr, tc, g, parent, stamp, closed, gen, hk, hv, path):
    """A* from (sr, sc) to (tr, tc) over ``passable`` (start always allowed).

    Writes the cells after the start into ``path`` and returns their count.
    If the target is unreachable, the path leads to the reachable cell
    closest to it (Euclidean), so an agent still moves toward its target.
    ``stamp``/``closed`` hold generation counters so nothing is cleared."""
    s, t = sr * W + sc, tr * W + tc
    hsize = np.zeros(1, dtype=np.int64)
    stamp[s] = gen
    g[s] = 0.0
    parent[s] = -1
    dx, dy = abs(tc - sc), abs(tr - sr)
    h0 = max(dx, dy) + (SQRT2 - 1.0) * min(dx, dy)
    _heap_push(hk, hv, hsize, h0, s)
    best, best_e, best_g = s, (tr - sr) ** 2 + (tc - sc) ** 2, 0.0
    while hsize[0] > 0:
        _, v = _heap_pop(hk, hv, hsize)
        if closed[v] == gen:
            continue
        closed[v] = gen
        r, c = v // W, v % W
        e = (tr - r) ** 2 + (tc - c) ** 2
        if e < best_e or (e == best_e and g[v] < best_g):
            best, best_e, best_g = v, e, g[v]
        if v == t:
            break
        for k in range(8):
            if can_step(passable, H, W, r, c, k):
                u = (r + DR[k]) * W + (c + DC[k])
                if closed[u] == gen:
                    continue
                ng = g[v] + DCOST[k]
                if stamp[u] != gen or ng < g[u] - 1e-9:
                    stamp[u] = gen
                    g[u] = ng
                    parent[u] = v
                    ur, uc = u // W, u % W
                    ex, ey = abs(tc - uc), abs(tr - ur)
                    _heap_push(hk, hv, hsize, ng + max(ex, ey) + (SQRT2 - 1.0) * min(ex, ey), u)
    n = 0
    v = best
    while v != s:
        n += 1
        v = parent[v]
    v = best
    for i in range(n - 1, -1, -1):
        path[i, 0] = v // W
        path[i, 1] = v % W
        v = parent[v]
    return n


@njit(cache=True)
def nearest_passable(passable, H, W, r, c, ring_dr, ring_dc):
    """The passable cell nearest (r, c), scanning offsets sorted by distance."""
    for j in range(ring_dr.shape[0]):
        nr, nc = r + ring_dr[j], c + ring_dc[j]
        if 0 <= nr < H and 0 <= nc < W and passable[nr * W + nc]:
            return nr, nc
    return -1, -1
