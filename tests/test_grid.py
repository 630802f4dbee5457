"""The compiled grid and vision routines against plain-Python references.

``distance_field`` (two FIFO queues without extra costs, a binary heap with them), ``moves``,
``descend``, ``astar``, ``field_is_exact``, ``angle_diff`` and ``los_fov`` are fast rewrites whose
results must not change: the distances are compared bit for bit with a
textbook heap Dijkstra, the A* paths cell for cell with a transliteration of
the binary-heap A* the core used before, on random masks of random shapes.
"""

from __future__ import annotations

import heapq
import math

import numpy as np
import pytest
from reference import DC, DR, can_step, line_cells, los_view

from fireevac.core import vision
from fireevac.world import grid

COST = tuple(math.sqrt(2.0) if a and b else 1.0 for a, b in zip(DR, DC, strict=True))


def ref_distance_field(p: np.ndarray, goal: tuple[int, int], extra: np.ndarray | None = None) -> np.ndarray:
    """Textbook Dijkstra with ``heapq`` and the core's update rule (shorter by more than 1e-9);
    entering cell x costs ``extra[x]`` more if given (the guide's fire margin)."""
    extra = np.zeros(p.shape) if extra is None else extra
    dist = np.full(p.shape, np.inf)
    if not p[goal]:
        return dist
    dist[goal] = 0.0
    heap = [(0.0, goal)]
    while heap:
        d, (r, c) = heapq.heappop(heap)
        if d > dist[r, c]:
            continue
        for k in range(8):
            if can_step(p, r, c, k):
                u = (r + DR[k], c + DC[k])
                nd = d + COST[k] + extra[r, c]  # the path from u enters (r, c)
                if nd < dist[u] - 1e-9:
                    dist[u] = nd
                    heapq.heappush(heap, (nd, u))
    return dist


def ref_descend(p: np.ndarray, dist: np.ndarray, r: int, c: int) -> int:
    best, bk = math.inf, -1
    for k in range(8):
        if can_step(p, r, c, k):
            v = COST[k] + dist[r + DR[k], c + DC[k]]
            if v < best - 1e-9:
                best, bk = v, k
    return bk


def _push(heap: list, key: float, val: int) -> None:
    """The core's former binary heap (sift-up), on a list of [key, value]."""
    heap.append(None)
    i = len(heap) - 1
    while i > 0:
        par = (i - 1) >> 1
        if heap[par][0] <= key:
            break
        heap[i] = heap[par]
        i = par
    heap[i] = (key, val)


def _pop(heap: list) -> tuple[float, int]:
    """The core's former binary heap (sift-down of the last entry)."""
    top = heap[0]
    last = heap.pop()
    n = len(heap)
    i = 0
    while True:
        c = 2 * i + 1
        if c >= n:
            break
        if c + 1 < n and heap[c + 1][0] < heap[c][0]:
            c += 1
        if heap[c][0] >= last[0]:
            break
        heap[i] = heap[c]
        i = c
    if n > 0:
        heap[i] = last
    return top


def ref_astar(p: np.ndarray, s: tuple[int, int], t: tuple[int, int]) -> list[tuple[int, int]]:
    """The A* the core used before its rewrite, transliterated (same heap, same push order)."""
    H, W = p.shape
    (sr, sc), (tr, tc) = s, t

    def key(cost: float, r: int, c: int) -> float:  # path cost plus octile distance, summed in the core's order
        ex, ey = abs(tc - c), abs(tr - r)
        return cost + max(ex, ey) + (math.sqrt(2.0) - 1.0) * min(ex, ey)

    g, parent, closed = {s: 0.0}, {s: None}, set()
    heap: list = []
    _push(heap, key(0.0, sr, sc), s)
    best, best_e, best_g = s, (tr - sr) ** 2 + (tc - sc) ** 2, 0.0
    while heap:
        _, v = _pop(heap)
        if v in closed:
            continue
        closed.add(v)
        r, c = v
        e = (tr - r) ** 2 + (tc - c) ** 2
        if e < best_e or (e == best_e and g[v] < best_g):
            best, best_e, best_g = v, e, g[v]
        if v == t:
            break
        for k in range(8):
            if can_step(p, r, c, k):
                u = (r + DR[k], c + DC[k])
                if u in closed:
                    continue
                ng = g[v] + COST[k]
                if u not in g or ng < g[u] - 1e-9:
                    g[u], parent[u] = ng, v
                    _push(heap, key(ng, *u), u)
    path = []
    while best != s:
        path.append(best)
        best = parent[best]
    return path[::-1]


def random_masks(seed: int, count: int, max_side: int = 30):
    """Random passability masks: uniform noise of random density and rectangular blobs, random shapes."""
    rng = np.random.default_rng(seed)
    for i in range(count):
        H, W = int(rng.integers(1, max_side + 1)), int(rng.integers(1, max_side + 1))
        if i % 2:
            p = rng.random((H, W)) >= rng.random() * 0.6
        else:
            p = np.ones((H, W), dtype=bool)
            for _ in range(int(rng.integers(0, 8))):
                r, c = int(rng.integers(0, H)), int(rng.integers(0, W))
                p[r : r + int(rng.integers(1, 6)), c : c + int(rng.integers(1, 6))] = False
        yield rng, p


def fast_field(p: np.ndarray, goal: tuple[int, int]) -> np.ndarray:
    H, W = p.shape
    n = H * W
    d = np.empty(n)
    hk, hv = np.empty(8 * n + 8), np.empty(8 * n + 8, dtype=np.int64)
    grid.distance_field(np.ascontiguousarray(p.ravel()), H, W, goal[0], goal[1], d, hk, hv)
    return d.reshape(H, W)


def test_distance_field_is_bit_identical_to_heap_dijkstra():
    for rng, p in random_masks(1, 250):
        H, W = p.shape
        goal = (int(rng.integers(0, H)), int(rng.integers(0, W)))  # sometimes impassable: all inf
        ref = ref_distance_field(p, goal)
        got = fast_field(p, goal)
        assert np.array_equal(got.view(np.int64), ref.view(np.int64)), (p.shape, goal)


def weighted_field(p: np.ndarray, extra: np.ndarray, goal: tuple[int, int]) -> np.ndarray:
    H, W = p.shape
    n = H * W
    d = np.empty(n)
    hk, hv = np.empty(8 * n + 8), np.empty(8 * n + 8, dtype=np.int64)
    flat = np.ascontiguousarray(p.ravel())
    grid.distance_field(flat, H, W, goal[0], goal[1], d, hk, hv, np.ascontiguousarray(extra.ravel()))
    return d.reshape(H, W)


def test_field_with_zero_extra_costs_is_the_field_without_them():
    for rng, p in random_masks(5, 120):
        H, W = p.shape
        goal = (int(rng.integers(0, H)), int(rng.integers(0, W)))
        got = weighted_field(p, np.zeros((H, W)), goal)
        assert np.array_equal(got.view(np.int64), fast_field(p, goal).view(np.int64)), (p.shape, goal)


def test_field_and_descent_with_extra_costs_match_reference():
    for rng, p in random_masks(6, 120):
        H, W = p.shape
        goal = (int(rng.integers(0, H)), int(rng.integers(0, W)))
        extra = np.where(rng.random((H, W)) < 0.3, rng.uniform(0.5, 4.0), 0.0)
        ref = ref_distance_field(p, goal, extra)
        got = weighted_field(p, extra, goal)
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9)
        flat, ex = np.ascontiguousarray(p.ravel()), np.ascontiguousarray(extra.ravel())
        for r, c in zip(*np.nonzero(p), strict=True):
            k = grid.descend(flat, H, W, got.ravel(), r, c, ex)
            if (r, c) == goal or not np.isfinite(got[r, c]):
                continue
            # the step taken is a cheapest one: step + extra + remaining distance = own distance
            nr, nc = r + DR[k], c + DC[k]
            assert k >= 0 and got[r, c] == pytest.approx(COST[k] + extra[nr, nc] + got[nr, nc], abs=1e-9)


def test_fire_margin_takes_the_detour_when_it_pays():
    """Two routes round a wall from (1, 0) to (1, 6): along row 0 (shorter) or row 3.  An
    extra cost of 3 on a row-0 cell sends the path along row 3, 1 leaves it on row 0."""
    p = np.ones((4, 7), dtype=bool)
    p[1:3, 1:6] = False
    flat = np.ascontiguousarray(p.ravel())

    def first_step(cost: float) -> tuple[int, float]:
        extra = np.zeros(p.shape)
        extra[0, 3] = cost
        d = weighted_field(p, extra, (1, 6))
        k = grid.descend(flat, 4, 7, d.ravel(), 1, 0, np.ascontiguousarray(extra.ravel()))
        return DR[k], d[1, 0]

    (up0, d0), (up1, d1), (down, d3) = first_step(0.0), first_step(1.0), first_step(3.0)
    assert up0 == -1 and up1 == -1 and down == 1
    assert d1 == pytest.approx(d0 + 1.0) and d0 < d3 < d0 + 3.0


def test_distance_field_values_are_octile_path_lengths():
    """On an open grid the distance is the octile distance, a + b sqrt 2 (up to rounding)."""
    H, W = 13, 17
    d = fast_field(np.ones((H, W), dtype=bool), (4, 9))
    r, c = np.mgrid[0:H, 0:W]
    dx, dy = np.abs(c - 9), np.abs(r - 4)
    assert np.allclose(d, np.maximum(dx, dy) + (math.sqrt(2.0) - 1.0) * np.minimum(dx, dy), atol=1e-12, rtol=0)


def test_distance_field_rejects_short_queues():
    p = np.ones(16, dtype=bool)
    with pytest.raises(ValueError, match="8 \\* H \\* W"):
        grid.distance_field(p, 4, 4, 0, 0, np.empty(16), np.empty(64), np.empty(64, dtype=np.int64))


def test_moves_and_descend_agree_with_can_step():
    for rng, p in random_masks(2, 120, max_side=12):
        H, W = p.shape
        flat = np.ascontiguousarray(p.ravel())
        goal = (int(rng.integers(0, H)), int(rng.integers(0, W)))
        dist = ref_distance_field(p, goal)
        for r in range(H):
            for c in range(W):
                m = grid.moves(flat, H, W, r, c)
                for k in range(8):
                    assert bool(m >> k & 1) == can_step(p, r, c, k) == grid.can_step(flat, H, W, r, c, k)
                assert grid.descend(flat, H, W, dist.ravel(), r, c) == ref_descend(p, dist, r, c)


def test_astar_paths_are_those_of_the_former_heap_astar():
    checked = 0
    for rng, p in random_masks(3, 200, max_side=20):
        H, W = p.shape
        n = H * W
        flat = np.ascontiguousarray(p.ravel())
        g, parent = np.zeros(n), np.zeros(n, dtype=np.int64)
        stamp, closed = np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64)
        hk, hv, path = np.zeros(8 * n + 8), np.zeros(8 * n + 8, dtype=np.int64), np.zeros((n + 1, 2), dtype=np.int64)
        for gen in range(1, 6):  # reused work arrays, as in the core
            s = (int(rng.integers(0, H)), int(rng.integers(0, W)))
            t = (int(rng.integers(0, H)), int(rng.integers(0, W)))
            k = grid.astar(flat, H, W, *s, *t, g, parent, stamp, closed, gen, hk, hv, path)
            want = ref_astar(p, s, t)
            assert [tuple(x) for x in path[:k].tolist()] == want, (p.shape, s, t)
            if want and want[-1] == t and p[s]:
                # reached: the path is a shortest one
                length = sum(COST[_dir(a, b)] for a, b in zip([s, *want[:-1]], want, strict=True))
                assert abs(length - ref_distance_field(p, t)[s]) < 1e-9
            checked += 1
    assert checked == 1000


def _dir(a: tuple[int, int], b: tuple[int, int]) -> int:
    return next(k for k in range(8) if (a[0] + DR[k], a[1] + DC[k]) == b)


def test_field_is_exact_proves_distances_after_fire_grows():
    """When it returns True the stale field's value at the cell is the fresh one."""
    proved = refuted = 0
    for rng, p in random_masks(4, 150, max_side=16):
        H, W = p.shape
        goal = (int(rng.integers(0, H)), int(rng.integers(0, W)))
        old = fast_field(p, goal)
        q = p & (rng.random(p.shape) >= 0.1)  # cells only become impassable (the safe zone never burns)
        q[goal] = p[goal]
        fresh = ref_distance_field(q, goal)
        flat = np.ascontiguousarray(q.ravel())
        for _ in range(10):
            r, c = int(rng.integers(0, H)), int(rng.integers(0, W))
            if grid.field_is_exact(flat, H, W, old.ravel(), r, c, *goal):
                proved += 1
                assert old[r, c] == fresh[r, c] or abs(old[r, c] - fresh[r, c]) < 1e-9
            elif old[r, c] != fresh[r, c]:
                refuted += 1
    assert proved > 100 and refuted > 10


def test_field_is_exact_with_extra_costs_proves_distances_after_fire_grows():
    """The same proof for a field with extra costs, as cells close and extra costs grow."""
    proved = refuted = 0
    for rng, p in random_masks(7, 150, max_side=16):
        H, W = p.shape
        goal = (int(rng.integers(0, H)), int(rng.integers(0, W)))
        extra = np.where(rng.random((H, W)) < 0.2, 2.0, 0.0)
        old = weighted_field(p, extra, goal)
        q = p & (rng.random(p.shape) >= 0.1)
        q[goal] = p[goal]
        grown = np.where(rng.random((H, W)) < 0.1, 2.0, extra)
        fresh = ref_distance_field(q, goal, grown)
        flat, ex = np.ascontiguousarray(q.ravel()), np.ascontiguousarray(grown.ravel())
        for _ in range(10):
            r, c = int(rng.integers(0, H)), int(rng.integers(0, W))
            if grid.field_is_exact(flat, H, W, old.ravel(), r, c, *goal, ex):
                proved += 1
                assert old[r, c] == fresh[r, c] or abs(old[r, c] - fresh[r, c]) < 1e-9
            elif old[r, c] != fresh[r, c]:
                refuted += 1
    assert proved > 100 and refuted > 10


def test_angle_diff_matches_the_floor_modulo_formula():
    rng = np.random.default_rng(5)
    special = [0.0, -0.0, math.pi, -math.pi, 2 * math.pi, -2 * math.pi, math.nextafter(2 * math.pi, 0.0), 1e-300,
               -1e-300, 3 * math.pi, -7.5, 40.0, math.inf, -math.inf, math.nan]  # fmt: skip
    pairs = [(a, b) for a in special for b in special]
    pairs += list(zip(rng.uniform(-math.pi, math.pi, 3000), rng.uniform(-math.pi, math.pi, 3000), strict=True))
    pairs += list(zip(rng.uniform(-30, 30, 1000), rng.uniform(-30, 30, 1000), strict=True))
    for a, b in pairs:
        d = (a - b) % (2.0 * math.pi)
        want = 2.0 * math.pi - d if d > math.pi else d
        got = grid.angle_diff(a, b)
        assert (math.isnan(got) and math.isnan(want)) or np.float64(got).tobytes() == np.float64(want).tobytes()


def test_sight_lines_are_the_digital_straight_lines():
    """Every line of the line-of-sight table crosses the cells of the digital straight line to its
    offset (the reference's definition of Bresenham's line), in order from the viewer."""
    dr, dc, _, _, ptr, line_dr, line_dc = vision.los_table(30.0)
    assert len(dr) > 2800
    for j in range(len(dr)):
        got = tuple(zip(line_dr[ptr[j] : ptr[j + 1]].tolist(), line_dc[ptr[j] : ptr[j + 1]].tolist(), strict=True))
        assert got == line_cells(int(dr[j]), int(dc[j])), (dr[j], dc[j])


def test_reference_lines_round_halves_toward_the_viewer():
    """The reference's digital line on hand-checked offsets: straight and diagonal lines, and the
    halves of (2, 1) and (-1, -4) rounded toward the start."""
    assert line_cells(0, 3) == ((0, 1), (0, 2))
    assert line_cells(-3, -3) == ((-1, -1), (-2, -2))
    assert line_cells(2, 1) == ((1, 0),)
    assert line_cells(-1, -4) == ((0, -1), (0, -2), (-1, -3))
    assert line_cells(1, 1) == () and line_cells(0, 1) == ()


@pytest.mark.parametrize("radius, half", [(6.0, math.pi), (6.0, math.pi / 4), (3.5, math.pi / 2), (6.0, 0.3)])
def test_los_fov_matches_reference(radius, half):
    geo = vision.los_table(6.0)
    rng = np.random.default_rng(6)
    for _ in range(60):
        H, W = int(rng.integers(1, 20)), int(rng.integers(1, 20))
        viewable = rng.random((H, W)) >= rng.random() * 0.5
        r, c = int(rng.integers(0, H)), int(rng.integers(0, W))
        heading = float(rng.choice([0.0, math.pi, -math.pi / 2, rng.uniform(-math.pi, math.pi)]))
        out = np.zeros(H * W, dtype=bool)
        vision.los_fov(r, c, heading, radius, half, np.ascontiguousarray(viewable.ravel()), H, W, *geo, out)
        assert np.array_equal(out.reshape(H, W), los_view(viewable, r, c, radius, heading, half))
