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


TWO_PI = 2.0 * math.pi


@njit(cache=True, inline="always")
def angle_diff(a, b):
    """Absolute difference of two angles, in [0, pi].

    ``(a - b) % 2 pi`` folded to [0, pi], with the floor modulo done by hand
    when ``|a - b| < 2 pi`` (always, for angles in [-pi, pi]): there the
    library's ``fmod`` returns its argument unchanged and the floor modulo
    adds 2 pi to a negative remainder, so the result is the same float
    without the costly call."""
    d = a - b
    if -TWO_PI < d < TWO_PI:
        if d < 0.0:
            d += TWO_PI
        else:
            d = abs(d)  # -0.0 % 2 pi is +0.0
    else:
        d = d % TWO_PI
    return TWO_PI - d if d > math.pi else d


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


@njit(cache=True, inline="always")
def moves(passable, H, W, r, c):
    """The directions in which an agent may step from (r, c), as an 8-bit mask:
    bit k is set exactly when ``can_step(passable, H, W, r, c, k)``.

    Eight cell reads instead of ``can_step``'s sixteen: the four orthogonal
    neighbours are read once and reused for the corner-cutting rule."""
    v = r * W + c
    east = c + 1 < W and passable[v + 1]
    north = r > 0 and passable[v - W]
    west = c > 0 and passable[v - 1]
    south = r + 1 < H and passable[v + W]
    m = 0
    if east:
        m |= 1
        if north and passable[v - W + 1]:
            m |= 2
        if south and passable[v + W + 1]:
            m |= 128
    if north:
        m |= 4
    if west:
        m |= 16
        if north and passable[v - W - 1]:
            m |= 8
        if south and passable[v + W - 1]:
            m |= 32
    if south:
        m |= 64
    return m


# ----------------------------------------------------------------------------
# binary min-heap on (key, value) arrays holding ``size`` entries
# ----------------------------------------------------------------------------
@njit(cache=True, inline="always")
def _heap_push(keys, vals, size, key, val):
    """Insert (key, val) into the heap of ``size`` entries; returns the new size."""
    i = size
    while i > 0:
        p = (i - 1) >> 1
        if keys[p] <= key:
            break
        keys[i] = keys[p]
        vals[i] = vals[p]
        i = p
    keys[i] = key
    vals[i] = val
    return size + 1


@njit(cache=True, inline="always")
def _heap_pop(keys, vals, size):
    """Remove the entry with the smallest key from the heap of ``size > 0``
    entries; returns (key, value, new size)."""
    key, val = keys[0], vals[0]
    n = size - 1
    last_key, last_val = keys[n], vals[n]
    i = 0
    while True:
        c = 2 * i + 1
        if c >= n:
            break
        if c + 1 < n and keys[c + 1] < keys[c]:
            c += 1
        if keys[c] >= last_key:
            break
        keys[i] = keys[c]
        vals[i] = vals[c]
        i = c
    if n > 0:
        keys[i] = last_key
        vals[i] = last_val
    return key, val, n


# ----------------------------------------------------------------------------
# shortest paths (8-connected, octile costs, no corner cutting)
# ----------------------------------------------------------------------------
@njit(cache=True, inline="always")
def _relax(dist, keys, vals, tail, u, nd):
    """Lower ``dist[u]`` to ``nd`` if that is shorter (by more than 1e-9) and
    append (nd, u) to the queue ending at ``tail``; returns the new tail."""
    if nd < dist[u] - 1e-9:
        dist[u] = nd
        keys[tail] = nd
        vals[tail] = u
        return tail + 1
    return tail


@njit(cache=True)
def distance_field(passable, H, W, gr, gc, dist, keys, vals, extra=None):
    """Dijkstra distances from every cell to goal (gr, gc) over ``passable``.

    Moves are symmetric, so ``dist[x]`` is the shortest path length from x to
    the goal; unreachable cells (and all cells if the goal is impassable) are
    inf.  The evacuee's v_opt and every time to safety use this field.  With
    ``extra`` (an array of the cells, >= 0), entering cell x costs its step
    length plus ``extra[x]``: the guided path's fire margin (spec section 3,
    v2); the field is then no longer symmetric, and ``dist[x]`` is the length
    of the path from x that enters the goal last.

    ``keys``/``vals`` hold the queue's keys and cells, at least ``8 * H * W + 2``
    long.  Without ``extra`` there are only two edge costs, and the priority
    queue is two FIFO queues (:func:`_two_queue_dijkstra`); with it, a binary
    heap (:func:`_heap_dijkstra`).  Both pop in key order and settle a cell by
    the same update rule, so without extra costs they give the same floats, bit
    for bit (``tests/test_grid.py`` compares them on random masks)."""
    n = H * W
    for i in range(n):
        dist[i] = INF
    g = gr * W + gc
    if not passable[g]:
        return
    if extra is None:
        _two_queue_dijkstra(passable, H, W, g, dist, keys, vals)
    else:
        _heap_dijkstra(passable, extra, H, W, g, dist, keys, vals)


@njit(cache=True)
def _two_queue_dijkstra(passable, H, W, g, dist, keys, vals):
    """The distances of :func:`distance_field` without extra costs, from goal cell ``g``.

    With only two edge costs the priority queue is two FIFO queues, one per
    cost (the straight queue in the first half of ``keys``/``vals``, the
    diagonal one in the second).  Cells leave in non-decreasing key order, so
    each queue receives its keys in sorted order and the smaller of the two
    heads is always the minimum: Dijkstra's order without a heap, O(1) per
    queue operation.  A cell's value is fixed by the first pop of an optimal
    neighbour (later ones only tie, and a tie never replaces it); this scheme
    and a binary heap both pop in key order, so that first neighbour has the
    same key either way (equal keys give equal sums) and the distances are the
    same floats, bit for bit.  The argument holds while distinct path lengths
    a + b sqrt 2 lie further apart than 1e-9 and the rounding error: for paths
    of fewer than about 10^5 cells."""
    n = H * W
    half = keys.shape[0] // 2  # each queue takes at most 4 pushes per settled cell, plus the goal
    if half < 4 * n + 1 or vals.shape[0] < 2 * half:
        raise ValueError("distance_field: keys and vals need at least 8 * H * W + 2 entries")
    head1, tail1, head2, tail2 = 0, 1, half, half  # straight queue [head1, tail1), diagonal [head2, tail2)
    dist[g] = 0.0
    keys[0] = 0.0
    vals[0] = g
    while head1 < tail1 or head2 < tail2:
        if head2 == tail2 or (head1 < tail1 and keys[head1] <= keys[head2]):
            d, v = keys[head1], vals[head1]
            head1 += 1
        else:
            d, v = keys[head2], vals[head2]
            head2 += 1
        if d > dist[v]:
            continue  # superseded by a shorter path pushed later
        # the eight moves of ``moves``, written out (the hottest loop of the core)
        r = v // W
        c = v - r * W
        east = c + 1 < W and passable[v + 1]
        north = r > 0 and passable[v - W]
        west = c > 0 and passable[v - 1]
        south = r + 1 < H and passable[v + W]
        straight, diagonal = d + 1.0, d + SQRT2
        if east:
            tail1 = _relax(dist, keys, vals, tail1, v + 1, straight)
            if north and passable[v - W + 1]:
                tail2 = _relax(dist, keys, vals, tail2, v - W + 1, diagonal)
            if south and passable[v + W + 1]:
                tail2 = _relax(dist, keys, vals, tail2, v + W + 1, diagonal)
        if west:
            tail1 = _relax(dist, keys, vals, tail1, v - 1, straight)
            if north and passable[v - W - 1]:
                tail2 = _relax(dist, keys, vals, tail2, v - W - 1, diagonal)
            if south and passable[v + W - 1]:
                tail2 = _relax(dist, keys, vals, tail2, v + W - 1, diagonal)
        if north:
            tail1 = _relax(dist, keys, vals, tail1, v - W, straight)
        if south:
            tail1 = _relax(dist, keys, vals, tail1, v + W, straight)


@njit(cache=True)
def _heap_dijkstra(passable, extra, H, W, g, dist, keys, vals):
    """The distances of :func:`distance_field` with the extra costs ``extra``, from goal cell
    ``g``: a binary-heap Dijkstra (the two-queue scheme needs only two edge costs)."""
    dist[g] = 0.0
    size = _heap_push(keys, vals, 0, 0.0, g)
    while size > 0:
        d, v, size = _heap_pop(keys, vals, size)
        if d > dist[v]:
            continue
        r = v // W
        c = v - r * W
        m = moves(passable, H, W, r, c)
        for k in range(8):
            if m >> k & 1:
                u = v + DR[k] * W + DC[k]
                nd = d + DCOST[k] + extra[v]  # the path from u enters v
                if nd < dist[u] - 1e-9:  # the update rule of _relax
                    dist[u] = nd
                    size = _heap_push(keys, vals, size, nd, u)


@njit(cache=True)
def descend(passable, H, W, dist, r, c, extra=None):
    """Direction index of the next cell on a shortest path down ``dist`` from
    (r, c), or -1 if there is none: the neighbour minimising its step length (plus
    its ``extra`` cost, for a field with extra costs) plus its distance.  Ties go
    to the lowest direction index."""
    best, bk = INF, -1
    v = r * W + c
    m = moves(passable, H, W, r, c)
    for k in range(8):
        if m >> k & 1:
            u = v + DR[k] * W + DC[k]
            step = DCOST[k] if extra is None else DCOST[k] + extra[u]
            x = step + dist[u]
            if x < best - 1e-9:
                best, bk = x, k
    return bk


@njit(cache=True)
def field_is_exact(passable, H, W, dist, r, c, gr, gc, extra=None):
    """True if the descent from (r, c) (:func:`descend`, with the extra costs ``extra`` if
    given) reaches the goal through passable cells with every step consistent with ``dist``.
    Since cells only ever become impassable and extra costs only grow (fire grows), this
    proves ``dist[r, c]`` and that descent still exact."""
    if dist[r * W + c] == INF:
        return True  # stays unreachable: distances never decrease
    for _ in range(H * W):
        if r == gr and c == gc:
            return True
        if not passable[r * W + c]:
            return False
        k = descend(passable, H, W, dist, r, c, extra)
        if k < 0:
            return False
        nr, nc = r + DR[k], c + DC[k]
        u = nr * W + nc
        rest = dist[r * W + c] - DCOST[k]
        if extra is not None:
            rest -= extra[u]
        if abs(rest - dist[u]) > 1e-6:
            return False
        r, c = nr, nc
    return False


@njit(cache=True)
def astar(passable, H, W, sr, sc, tr, tc, g, parent, stamp, closed, gen, keys, vals, path):
    """A* from (sr, sc) to (tr, tc) over ``passable`` (start always allowed).

    Writes the cells after the start into ``path`` and returns their count.
    If the target is unreachable, the path leads to the reachable cell
    closest to it (Euclidean), so an agent still moves toward its target.
    ``stamp``/``closed`` hold generation counters so nothing is cleared."""
    s, t = sr * W + sc, tr * W + tc
    stamp[s] = gen
    g[s] = 0.0
    parent[s] = -1
    dx, dy = abs(tc - sc), abs(tr - sr)
    h0 = max(dx, dy) + (SQRT2 - 1.0) * min(dx, dy)
    size = _heap_push(keys, vals, 0, h0, s)
    best, best_e, best_g = s, (tr - sr) ** 2 + (tc - sc) ** 2, 0.0
    while size > 0:
        _, v, size = _heap_pop(keys, vals, size)
        if closed[v] == gen:
            continue
        closed[v] = gen
        r = v // W
        c = v - r * W
        e = (tr - r) ** 2 + (tc - c) ** 2
        if e < best_e or (e == best_e and g[v] < best_g):
            best, best_e, best_g = v, e, g[v]
        if v == t:
            break
        m = moves(passable, H, W, r, c)
        for k in range(8):
            if m >> k & 1:
                u = v + DR[k] * W + DC[k]
                if closed[u] == gen:
                    continue
                ng = g[v] + DCOST[k]
                if stamp[u] != gen or ng < g[u] - 1e-9:
                    stamp[u] = gen
                    g[u] = ng
                    parent[u] = v
                    ex, ey = abs(tc - c - DC[k]), abs(tr - r - DR[k])
                    size = _heap_push(keys, vals, size, ng + max(ex, ey) + (SQRT2 - 1.0) * min(ex, ey), u)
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
