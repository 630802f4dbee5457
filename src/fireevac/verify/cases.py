"""The verification tests themselves: one measure and one judge each, registered in report order.

Every test runs the evacuee without rescuers (the ``rational`` and ``panic`` conditions of the
evaluation) on a map of ``data/verify/`` or the default city.  Units: cells and steps (the model
walks one cell per step at most).
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from fireevac.config import SimConfig
from fireevac.core.outcome import MODE_NAMES
from fireevac.eval.metrics import panic_statistics
from fireevac.eval.runner import condition_config, panic_records, run_condition
from fireevac.verify.episodes import Trace, run_trace, shipped, transformed
from fireevac.verify.registry import Context, VerifyTest, register
from fireevac.world.scenario import access_mask
from fireevac.world.terrain import EVACUEE, TerrainTable

CASUALTY = MODE_NAMES.index("casualty")
SAFE = MODE_NAMES.index("safe")
NO_FIRE = {"fire__p_fire": 0.0}
"""Settings of the tests whose fire must stay on its origin cell (out of sight)."""


def route_steps(passable: np.ndarray, goal: tuple[int, int]) -> np.ndarray:
    """Fewest 8-connected moves from every cell to ``goal`` over ``passable`` without cutting corners
    (a breadth-first search of its own, independent of the simulator's distance fields); -1 unreachable."""
    H, W = passable.shape
    out = np.full((H, W), -1, np.int64)
    out[goal] = 0
    todo = deque([goal])
    while todo:
        r, c = todo.popleft()
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                nr, nc = r + dr, c + dc
                if (dr or dc) and 0 <= nr < H and 0 <= nc < W and passable[nr, nc] and out[nr, nc] < 0:
                    if dr and dc and not (passable[nr, c] and passable[r, nc]):
                        continue
                    out[nr, nc] = out[r, c] + 1
                    todo.append((nr, nc))
    return out


def illegal_moves(tr: Trace, passable: np.ndarray) -> int:
    """Steps of living evacuees onto a cell they may not occupy, of more than one cell, or cutting the
    corner of one (a diagonal move past an inaccessible orthogonal neighbour)."""
    a, b = tr.pos[:, :-1], tr.pos[:, 1:]
    d = b - a
    moved = np.abs(d).max(axis=-1)
    bad = moved > 1
    bad |= ~passable[b[..., 0], b[..., 1]]
    diag = (d[..., 0] != 0) & (d[..., 1] != 0)
    bad |= diag & ~(passable[a[..., 0] + d[..., 0], a[..., 1]] & passable[a[..., 0], a[..., 1] + d[..., 1]])
    return int(bad.sum())


def _stat(x) -> dict:
    x = np.asarray(x, dtype=float)
    se = float(x.std(ddof=1) / math.sqrt(len(x))) if len(x) > 1 else None
    return {"mean": float(x.mean()) if len(x) else None, "se": se, "n": int(len(x))}


def _passable(name: str) -> tuple[np.ndarray, object, object]:
    city, scn = shipped(name)
    return access_mask(city, TerrainTable(), EVACUEE), city, scn


# ----------------------------------------------------------------------------
# basic movement
# ----------------------------------------------------------------------------
def measure_corridor(ctx: Context) -> dict:
    passable, city, scn = _passable("corridor")
    E = ctx.episodes(200, 50)
    sr, sc, gr, gc = (int(v) for v in scn.pairs[0])
    dist = int(route_steps(passable, (gr, gc))[sr, sc])
    out = {"route_cells": dist}
    for cond in ("rational", "panic"):
        tr = run_trace(cond, city, scn, range(E), progress=ctx.tick, **NO_FIRE)
        t = tr.safe_step[:, 0]
        out[cond] = {
            "safe_share": float(tr.safe.mean()), "time": _stat(t[t > 0]),
            "speed_cells_per_step": dist / float(t[t > 0].mean()) if (t > 0).any() else None,
            "max_cells_per_step": int(np.abs(np.diff(tr.pos, axis=1)).max()),
            "illegal_moves": illegal_moves(tr, passable),
        }  # fmt: skip
    return out


def judge_corridor(m: dict) -> bool:
    r, p = m["rational"], m["panic"]
    return (r["safe_share"] == 1.0 and r["time"]["mean"] == m["route_cells"] and r["time"]["se"] in (0.0, None)
            and r["max_cells_per_step"] <= 1 and p["max_cells_per_step"] <= 1 and p["time"]["n"] > 0
            and p["time"]["mean"] >= m["route_cells"] and r["illegal_moves"] == p["illegal_moves"] == 0)  # fmt: skip


def measure_corner(ctx: Context, crowd: bool = False) -> dict:
    passable, city, scn = _passable("corner")
    E = ctx.episodes(200, 50)
    sr, sc, gr, gc = (int(v) for v in scn.pairs[0])
    dist = route_steps(passable, (gr, gc))
    kw = {"n_evacuees": 16, "crowd__start": "clustered"} if crowd else {}
    out = {"route_cells": int(dist[sr, sc])}
    for cond in ("rational", "panic"):
        tr = run_trace(cond, city, scn, range(E), progress=ctx.tick, **NO_FIRE, **kw)
        start = tr.pos[:, 0]
        late = tr.safe_step - dist[start[..., 0], start[..., 1]]
        out[cond] = {"safe_share": float(tr.safe.mean()), "illegal_moves": illegal_moves(tr, passable),
                     "time": _stat(tr.safe_step[tr.safe]),
                     "steps_beyond_route": _stat(late[tr.safe])}  # fmt: skip
    return out


def judge_corner(m: dict) -> bool:
    r, p = m["rational"], m["panic"]
    return (r["illegal_moves"] == 0 and p["illegal_moves"] == 0 and r["safe_share"] == 1.0
            and r["steps_beyond_route"]["mean"] == 0 and p["safe_share"] > 0)  # fmt: skip


register(VerifyTest(
    "RiMEA-1", "RiMEA 4.0 Annex 1 test 1; NIST TN 1822 Verif.2.1; ISO 20414:2020 5.2 (basic tests)",
    "free walking in a corridor",
    "one evacuee walks a corridor 3 cells wide and 38 long (data/verify/corridor.txt), rational and panicking",
    "rational: safe in every episode after exactly the route's length in steps (speed 1 cell per step, the "
    "model's walking speed, no spread); both conditions: never more than 1 cell per step, no illegal move; "
    "panicking: not faster than the rational walk",
    measure_corridor, judge_corridor, (400, 100),
))  # fmt: skip
register(VerifyTest(
    "RiMEA-6", "RiMEA 4.0 Annex 1 test 6; NIST TN 1822 Verif.2.3; ISO 20414:2020 5.2 (basic tests)",
    "movement around a corner",
    "one evacuee walks a corridor 3 cells wide turning 90 degrees left around a block of Type I cells "
    "(data/verify/corner.txt), rational and panicking",
    "no step enters a building cell or cuts its corner (both conditions, every episode); the rational evacuee "
    "is safe after exactly the shortest route's length; the panicking one reaches safety too",
    measure_corner, judge_corner, (400, 100),
))  # fmt: skip
register(VerifyTest(
    "RiMEA-15", "RiMEA 4.0 Annex 1 test 15; ISO 20414:2020 5.2 (basic tests)",
    "a crowd around a corner",
    "16 evacuees start clustered at the corridor's entry of data/verify/corner.txt, rational and panicking",
    "as RiMEA-6 for every evacuee: no building cell entered or cut, every rational evacuee safe after its "
    "shortest route's length",
    lambda ctx: measure_corner(ctx, crowd=True), judge_corner, (400, 100),
))  # fmt: skip


# ----------------------------------------------------------------------------
# route choice
# ----------------------------------------------------------------------------
def measure_exit_allocation(ctx: Context) -> dict:
    passable, city, scn = _passable("two_exits")
    E = ctx.episodes(100, 25)
    zones = [tuple(int(v) for v in z) for z in scn.crowd.safe_zones]
    fields = [route_steps(passable, z) for z in zones]
    out = {}
    for cond in ("rational", "panic"):
        tr = run_trace(cond, city, scn, range(E), progress=ctx.tick, n_evacuees=16, crowd__start="clustered",
                       **NO_FIRE)  # fmt: skip
        start = tr.pos[:, 0]
        d = np.stack([f[start[..., 0], start[..., 1]] for f in fields], axis=-1)
        nearest = np.asarray(zones)[d.argmin(axis=-1)]  # ties: the first, as the rule says
        allocated = (tr.goal == nearest).all(axis=-1)
        goal_idx = np.array([[zones.index(tuple(g)) for g in row] for row in tr.goal])
        late = tr.safe_step - d.min(axis=-1)
        out[cond] = {"nearest_share": float(allocated.mean()), "safe_share": float(tr.safe.mean()),
                     "share_per_exit": [float((goal_idx == k).mean()) for k in range(len(zones))],
                     "steps_beyond_route": _stat(late[tr.safe])}  # fmt: skip
    return out


def judge_exit_allocation(m: dict) -> bool:
    r, p = m["rational"], m["panic"]
    return (r["nearest_share"] == 1.0 and p["nearest_share"] == 1.0 and r["safe_share"] == 1.0
            and r["steps_beyond_route"]["mean"] == 0 and min(r["share_per_exit"]) > 0)  # fmt: skip


register(VerifyTest(
    "RiMEA-10", "RiMEA 4.0 Annex 1 tests 10, 11; NIST TN 1822 Verif.3.1; ISO 20414:2020 5.3 (behavioural)",
    "route choice toward the nearest safe zone, exit allocation of a crowd",
    "16 evacuees start clustered around (2, 18) of a corridor with a safe zone at each end "
    "(data/verify/two_exits.txt), some nearer the west one, some the east one",
    "every evacuee heads for the safe zone nearest by route (an independent breadth-first search; ties: the "
    "first listed), in both conditions; both exits are used; the rational evacuees reach it by the shortest route",
    measure_exit_allocation, judge_exit_allocation, (200, 50),
))  # fmt: skip


# ----------------------------------------------------------------------------
# dynamic exit availability
# ----------------------------------------------------------------------------
def measure_detour(ctx: Context) -> dict:
    passable, city, scn = _passable("detour")
    E = ctx.episodes(200, 50)
    sr, sc, gr, gc = (int(v) for v in scn.pairs[0])
    direct = int(route_steps(passable, (gr, gc))[sr, sc])
    origin = tuple(int(v) for v in scn.fire_origins[0])
    out = {"direct_route_cells": direct}
    for cond in ("rational", "panic"):
        tr = run_trace(cond, city, scn, range(E), progress=ctx.tick, **NO_FIRE)
        p = tr.pos[:, :, 0]
        on_fire = (p[..., 0] == origin[0]) & (p[..., 1] == origin[1])
        took_loop = (p[..., 0] == 1).any(axis=1)
        out[cond] = {"safe_share": float(tr.safe.mean()), "rerouted_share": float(took_loop.mean()),
                     "steps_on_fire": int(on_fire.sum()), "time": _stat(tr.safe_step[tr.safe])}  # fmt: skip
    return out


def judge_detour(m: dict) -> bool:
    r, p = m["rational"], m["panic"]
    return (r["safe_share"] == 1.0 and r["rerouted_share"] == 1.0 and r["steps_on_fire"] == 0
            and p["steps_on_fire"] == 0 and r["time"]["mean"] > m["direct_route_cells"])  # fmt: skip


DEAD_END = {"fire__p_fire": 1.0, "fire__flammability": (0.0, 0.0, 1.0, 0.0, 0.0)}
"""The dead end's fire: the tree cell next to the burning wall ignites at step 1, nothing else."""


def measure_dead_end(ctx: Context) -> dict:
    passable, city, scn = _passable("dead_end")
    E = ctx.episodes(200, 50)
    out = {}
    for cond in ("rational", "panic"):
        tr = run_trace(cond, city, scn, range(E), progress=ctx.tick, **DEAD_END)
        final = tr.mode[:, -1, 0]
        out[cond] = {"safe_share": float(tr.safe.mean()), "casualty_share": float((final == CASUALTY).mean()),
                     "stranded_share": float(((final != CASUALTY) & ~tr.safe[:, 0]).mean()),
                     "furthest_col": int(tr.pos[:, :, 0, 1].max()),
                     "final_col": _stat(tr.pos[:, -1, 0, 1])}  # fmt: skip
    return out


def judge_dead_end(m: dict) -> bool:
    r, p = m["rational"], m["panic"]
    return r["stranded_share"] == 1.0 and p["safe_share"] == 0.0 and max(r["furthest_col"], p["furthest_col"]) < 20


register(VerifyTest(
    "NIST-4.1", "NIST TN 1822 Verif.4.1; ISO 20414:2020 5.4 (fire-people interaction: route change)",
    "dynamic exit availability: a route cut by fire",
    "one evacuee heads down a corridor (data/verify/detour.txt) toward a fire it cannot see from its start; "
    "the long way round stays open",
    "the rational evacuee reroutes (takes the long way) and reaches safety in every episode, later than the "
    "direct route would take; no evacuee ever steps onto the burning cell",
    measure_detour, judge_detour, (400, 100),
))  # fmt: skip
register(VerifyTest(
    "NIST-4.1-lost", "NIST TN 1822 Verif.4.1; ISO 20414:2020 5.4",
    "dynamic exit availability: the only route cut by fire",
    "the only corridor to the safe zone (data/verify/dead_end.txt) is cut at step 1 by a fire that does not "
    "spread further",
    "as the rules say: with no route left v_opt is 0, so the rational evacuee stops (stranded: never safe, "
    "never dead) in every episode; no evacuee, panicking or not, passes the fire",
    measure_dead_end, judge_dead_end, (400, 100),
))  # fmt: skip


# ----------------------------------------------------------------------------
# fire-people interaction on the default city (Env-I)
# ----------------------------------------------------------------------------
_CITY_TRACES: dict[tuple[bool, str], Trace] = {}


def city_trace(ctx: Context, cond: str) -> Trace:
    """The Env-I episodes of ``cond`` on the default city (shared by the fire-people tests)."""
    key = (ctx.quick, cond)
    if key not in _CITY_TRACES:
        city, scn = shipped("default")
        _CITY_TRACES[key] = run_trace(cond, city, scn, range(ctx.episodes(300, 100)), progress=ctx.tick)
    return _CITY_TRACES[key]


def in_hazard_zone(burning: np.ndarray, H: int, W: int, r: int, c: int, radius: float = 2.0) -> bool:
    """Is (r, c) within Euclidean ``radius`` of a cell of ``burning`` (``(H * W,)``)?  The spec's hazard zone."""
    rows, cols = np.divmod(np.flatnonzero(burning), W)
    return bool(((rows - r) ** 2 + (cols - c) ** 2 <= radius * radius + 1e-9).any())


def measure_casualty_zone(ctx: Context) -> dict:
    out = {}
    for cond in ("rational", "panic"):
        tr = city_trace(ctx, cond)
        E, T1, N = tr.mode.shape
        dead = tr.mode == CASUALTY
        cell = tr.pos[..., 0] * tr.W + tr.pos[..., 1]
        burning_here = tr.burning[np.arange(E)[:, None, None], np.arange(T1)[None, :, None], cell]
        first = dead & ~np.concatenate([np.zeros((E, 1, N), bool), dead[:, :-1]], axis=1)
        alive = ~dead & (tr.mode != SAFE)
        events = np.argwhere(first)
        zone_before = [in_hazard_zone(tr.burning[e, k - 1], tr.H, tr.W, *tr.pos[e, k, n]) for e, k, n in events]
        cas = tr.casualty
        out[cond] = {
            "casualties": int(cas.sum()),
            "died_on_burning_cell_share": float(burning_here[first].mean()) if first.any() else None,
            "death_cell_in_hazard_zone_before_share": float(np.mean(zone_before)) if zone_before else None,
            "casualties_with_hazard_time_share": float((tr.hazard_time[cas] > 0).mean()) if cas.any() else None,
            "living_on_burning_cell": int((alive & burning_here).sum()),
        }  # fmt: skip
    return out


def judge_casualty_zone(m: dict) -> bool:
    return all(
        c["casualties"] > 0 and c["died_on_burning_cell_share"] == 1.0
        and c["death_cell_in_hazard_zone_before_share"] == 1.0 and c["living_on_burning_cell"] == 0
        for c in (m["rational"], m["panic"])
    )  # fmt: skip


def measure_avoid_fire(ctx: Context) -> dict:
    out = {}
    for cond in ("rational", "panic"):
        tr = city_trace(ctx, cond)
        E, T1, _ = tr.mode.shape
        cell = tr.pos[..., 0] * tr.W + tr.pos[..., 1]
        # the cell stepped onto at step k + 1 was burning at step k (before the move): a move into known fire
        before = tr.burning[np.arange(E)[:, None, None], np.arange(T1 - 1)[None, :, None], cell[:, 1:]]
        moved = (tr.pos[:, 1:] != tr.pos[:, :-1]).any(axis=-1)
        out[cond] = {"moves": int(moved.sum()), "moves_into_burning": int((before & moved).sum()),
                     "episodes": int(E)}  # fmt: skip
    return out


def judge_avoid_fire(m: dict) -> bool:
    return all(c["moves"] > 0 and c["moves_into_burning"] == 0 for c in (m["rational"], m["panic"]))


register(VerifyTest(
    "ISO-5.4-casualty", "ISO 20414:2020 5.4 (fire-people interaction); NIST TN 1822 Verif.2.6 (in part)",
    "casualties only in the hazard zone",
    "Env-I episodes on the default city (spreading fire), rational and panicking",
    "every casualty died on a burning cell that, the step before, lay in the hazard zone (within 2 cells of "
    "the fire); no living evacuee ever stands on a burning cell; there are casualties to check (the recorded "
    "hazard time is reported beside: it counts the steps a living evacuee ends in the zone, so one that walks "
    "in and dies in the same step has none)",
    measure_casualty_zone, judge_casualty_zone, (600, 200),
))  # fmt: skip
register(VerifyTest(
    "ISO-5.4-avoid", "ISO 20414:2020 5.4 (fire-people interaction); NIST TN 1822 Verif.4.1",
    "rerouting around fire",
    "the same Env-I episodes: every move of every evacuee",
    "no evacuee ever steps into a cell that was burning before its move (the burning cells are impassable "
    "to it and v_opt routes around the fire it has seen)",
    measure_avoid_fire, judge_avoid_fire, (0, 0),
))  # fmt: skip


# ----------------------------------------------------------------------------
# social influence
# ----------------------------------------------------------------------------
def misalignment(tr: Trace, steps: int = 20) -> np.ndarray:
    """Per episode: mean over the first ``steps`` steps of 1 - R, R the mean resultant length of the unit
    desired velocities of the crowd's moving evacuees (0: all aligned)."""
    v = tr.vel[:, 1 : steps + 1]
    n = np.linalg.norm(v, axis=-1)
    moving = n > 0.3
    u = np.where(moving[..., None], v / np.maximum(n, 1e-9)[..., None], 0.0)
    count = moving.sum(axis=2)
    R = np.linalg.norm(u.sum(axis=2), axis=-1) / np.maximum(count, 1)
    R = np.where(count >= 2, R, np.nan)
    return 1.0 - np.nanmean(R, axis=1)


def measure_herding(ctx: Context) -> dict:
    city, scn = shipped("open_room")
    E = ctx.episodes(200, 50)
    out = {}
    for name, radius in (("herding", 4.0), ("no_herding", 0.0)):
        tr = run_trace("panic", city, scn, range(E), progress=ctx.tick, n_evacuees=16, crowd__start="clustered",
                       evacuee__herd_radius=radius, **NO_FIRE)  # fmt: skip
        out[name] = {"misalignment": _stat(misalignment(tr)), "safe_share": float(tr.safe.mean())}
    a, b = out["herding"]["misalignment"], out["no_herding"]["misalignment"]
    out["reduction"] = 1.0 - a["mean"] / b["mean"]
    out["z"] = (b["mean"] - a["mean"]) / math.hypot(a["se"], b["se"])
    return out


def judge_herding(m: dict) -> bool:
    return m["reduction"] >= 0.25 and m["z"] >= 3.0


register(VerifyTest(
    "NIST-3.2", "NIST TN 1822 Verif.3.2; ISO 20414:2020 5.3 (behavioural: social influence)",
    "social influence: herding aligns neighbours",
    "16 panicking evacuees start clustered in an open room (data/verify/open_room.txt) and head for its far "
    "corner; the same episodes with the herd off (herd_radius = 0: each its own random heading)",
    "with the herd the crowd's velocity misalignment 1 - R over the first 20 steps is at least 25 % lower than "
    "without it, by at least 3 standard errors",
    measure_herding, judge_herding, (400, 100),
))  # fmt: skip


# ----------------------------------------------------------------------------
# congestion (a cell capacity on: crowd.cell_capacity, an extension beyond the paper's model)
# ----------------------------------------------------------------------------
def door_flow(tr: Trace, door: list[tuple[int, int]]) -> np.ndarray:
    """``(E, T)``: evacuees that enter one of the ``door`` cells in each step (from a cell outside it)."""
    inside = np.zeros(tr.pos.shape[:-1], bool)
    for r, c in door:
        inside |= (tr.pos[..., 0] == r) & (tr.pos[..., 1] == c)
    return (inside[:, 1:] & ~inside[:, :-1]).sum(axis=-1)


def _congested(tr: Trace, door: list[tuple[int, int]]) -> dict:
    """A congestion run's numbers: the peak door flow of a step, the mean over the steps until the last
    episode ended, the share safe and the step the last evacuee reached safety (episodes where all did)."""
    flow = door_flow(tr, door)
    everyone = tr.safe.all(axis=1)
    busy = flow[:, : max(1, int(tr.steps.max()))]
    return {"peak_flow": int(flow.max()), "mean_flow": float(busy.mean()), "safe_share": float(tr.safe.mean()),
            "evacuation_time": _stat(tr.safe_step.max(axis=1)[everyone])}  # fmt: skip


def _increasing(times: list) -> bool:
    """Every mean time is defined and each is larger than the one before."""
    return all(t is not None for t in times) and all(times[i] < times[i + 1] for i in range(len(times) - 1))


def congestion_table(setting: str):
    """A congestion test's details: a Markdown table of every run (condition, ``setting``) with its peak and
    mean door flow per step, the share safe and the mean evacuation time."""

    def table(m: dict) -> str:
        lines = [f"| condition | {setting} | peak flow / step | mean flow / step | safe share | evacuation time |",
                 "|---|---|---|---|---|---|"]  # fmt: skip
        for cond in ("rational", "panic", "without_capacity"):
            runs = m.get(cond, {})
            if cond == "without_capacity" and "peak_flow" in runs:
                runs = {"-": runs}
            for key, r in runs.items():
                t = r["evacuation_time"]
                time = "-" if t["mean"] is None else f"{t['mean']:.1f} ± {t['se']:.2g} (n = {t['n']})"
                name = "rational, no capacity" if cond == "without_capacity" else cond
                lines.append(f"| {name} | {key} | {r['peak_flow']} | {r['mean_flow']:.2f} | {r['safe_share']:.3g} "
                             f"| {time} |")  # fmt: skip
        return "\n".join(lines) + "\n"

    return table


CROWD = {"crowd__start": "clustered", **NO_FIRE}
"""The congestion tests' crowd: clustered, the fire out of sight."""
BOTTLENECK_SIZES = (8, 16, 32)
"""Crowd sizes of the bottleneck test."""


def measure_bottleneck(ctx: Context) -> dict:
    city, scn = shipped("bottleneck")
    E = ctx.episodes(100, 10)
    door = [(5, 10)]
    out = {}
    for cond in ("rational", "panic"):
        out[cond] = {}
        for n in BOTTLENECK_SIZES:
            tr = run_trace(cond, city, scn, range(E), progress=ctx.tick, n_evacuees=n, crowd__cell_capacity=1,
                           **CROWD)  # fmt: skip
            out[cond][str(n)] = _congested(tr, door)
    n = BOTTLENECK_SIZES[-1]
    tr = run_trace("rational", city, scn, range(E), progress=ctx.tick, n_evacuees=n, **CROWD)
    out["without_capacity"] = {str(n): _congested(tr, door)}
    return out


def judge_bottleneck(m: dict) -> bool:
    r = m["rational"]
    times = [r[str(n)]["evacuation_time"]["mean"] for n in BOTTLENECK_SIZES]
    return (all(m[c][str(n)]["peak_flow"] <= 1 for c in ("rational", "panic") for n in BOTTLENECK_SIZES)
            and all(r[str(n)]["safe_share"] == 1.0 for n in BOTTLENECK_SIZES)
            and _increasing(times))  # fmt: skip


register(VerifyTest(
    "RiMEA-12", "RiMEA 4.0 Annex 1 test 12; NIST TN 1822 Verif.5.1 (congestion); ISO 20414:2020 5.2 (flow)",
    "bottleneck: a door one cell wide, with cell capacity 1",
    f"crowds of {', '.join(map(str, BOTTLENECK_SIZES))} evacuees start clustered in a room 9 x 9 whose only exit is "
    "a door one cell wide (data/verify/bottleneck.txt), with crowd.cell_capacity = 1 (the model's extension; the "
    "paper's model has no capacity: the largest crowd is also run without it, for comparison)",
    "with capacity 1 at most one evacuee enters the door per step, in both conditions; every rational evacuee "
    "reaches safety and the mean evacuation time (the last evacuee safe) grows with the crowd's size",
    measure_bottleneck, judge_bottleneck, (700, 70), congestion_table("evacuees"),
))  # fmt: skip


MAX_FLOW_CAPACITIES = (1, 2)
"""Cell capacities of the maximum-flow test."""
WIDE_DOOR = [(4, 10), (5, 10), (6, 10)]
"""The door cells of ``data/verify/wide_door.txt``."""


def measure_max_flow(ctx: Context) -> dict:
    city, scn = shipped("wide_door")
    E = ctx.episodes(100, 10)
    out = {"door_width": len(WIDE_DOOR)}
    for cond in ("rational", "panic"):
        out[cond] = {}
        for cap in MAX_FLOW_CAPACITIES:
            tr = run_trace(cond, city, scn, range(E), progress=ctx.tick, n_evacuees=48, crowd__cell_capacity=cap,
                           **CROWD)  # fmt: skip
            out[cond][str(cap)] = _congested(tr, WIDE_DOOR)
    tr = run_trace("rational", city, scn, range(E), progress=ctx.tick, n_evacuees=48, **CROWD)
    out["without_capacity"] = _congested(tr, WIDE_DOOR)
    return out


def judge_max_flow(m: dict) -> bool:
    w = m["door_width"]
    return (all(m[c][str(k)]["peak_flow"] <= k * w for c in ("rational", "panic") for k in MAX_FLOW_CAPACITIES)
            and all(m["rational"][str(k)]["peak_flow"] > k for k in MAX_FLOW_CAPACITIES)
            and all(m["rational"][str(k)]["safe_share"] == 1.0 for k in MAX_FLOW_CAPACITIES))  # fmt: skip


register(VerifyTest(
    "NIST-5.2", "NIST TN 1822 Verif.5.2 (maximum flow rates); ISO 20414:2020 5.2 (flow)",
    "maximum flow through a door three cells wide, with cell capacity 1 and 2",
    "48 evacuees start clustered in a room 9 x 9 with a door three cells wide and a safe zone behind each of its "
    f"cells (data/verify/wide_door.txt), with crowd.cell_capacity = {' and '.join(map(str, MAX_FLOW_CAPACITIES))} "
    "(the model's extension); once more without capacity, for comparison",
    "the flow through the door (evacuees entering its cells in a step) is at most capacity x door width in "
    "every step, in both conditions; the rational crowd uses more than one cell's worth of the width (its peak "
    "flow exceeds the capacity) and all of it reaches safety",
    measure_max_flow, judge_max_flow, (500, 50), congestion_table("cell capacity"),
))  # fmt: skip


LARGE_ROOM_EXITS = {"4": (0, 1, 2, 3), "2": (0, 2), "1": (0,)}
"""The large room's open exits (indices of its scenario's safe zones: west, north, east, south)."""


def measure_large_room(ctx: Context) -> dict:
    city, scn = shipped("large_room")
    E = ctx.episodes(100, 10)
    zones = [tuple(int(v) for v in z) for z in scn.crowd.safe_zones]
    doors = [(12, 2), (2, 13), (13, 23), (23, 12)]
    out = {}
    for cond in ("rational", "panic"):
        out[cond] = {}
        for name, open_ in LARGE_ROOM_EXITS.items():
            tr = run_trace(cond, city, scn, range(E), progress=ctx.tick, n_evacuees=64, crowd__cell_capacity=1,
                           crowd__safe_zones=tuple(zones[i] for i in open_), **CROWD)  # fmt: skip
            out[cond][name] = _congested(tr, [doors[i] for i in open_])
    return out


def judge_large_room(m: dict) -> bool:
    def grows(cond: str) -> bool:
        return _increasing([m[cond][name]["evacuation_time"]["mean"] for name in LARGE_ROOM_EXITS])

    return all(m["rational"][n]["safe_share"] == 1.0 for n in LARGE_ROOM_EXITS) and grows("rational") and grows("panic")


register(VerifyTest(
    "RiMEA-9", "RiMEA 4.0 Annex 1 test 9 (large room); NIST TN 1822 Verif.5.1 (congestion)",
    "a large room emptied through 4, 2 and 1 open exits, with cell capacity 1",
    "64 evacuees start clustered in the middle of a room 20 x 20 with a door one cell wide in each wall and a safe "
    "zone behind each (data/verify/large_room.txt); the open exits are the safe zones the crowd is given "
    "(crowd.safe_zones: all four, west and east, west), with crowd.cell_capacity = 1 (the model's extension)",
    "every rational evacuee reaches safety with each set of exits, and the mean evacuation time (the last "
    "evacuee safe, over the episodes where all are) grows as exits close, 4 < 2 < 1, in both conditions",
    measure_large_room, judge_large_room, (600, 60), congestion_table("open exits"),
))  # fmt: skip


# ----------------------------------------------------------------------------
# parameter study
# ----------------------------------------------------------------------------
STUDY: dict[str, tuple[float, float]] = {
    "panic_init": (0.25, 0.75),
    "d2_mean": (0.1, 0.3),
    "d4_mean": (0.1, 0.3),
    "herd_turn_std": (math.pi / 8, math.pi / 2),
    "freeze_panic": (0.025, 0.1),
    "freeze_exponent": (0.05, 0.2),
    "freeze_max": (0.3, 0.6),
    "view_radius": (4.0, 8.0),
    "max_turn": (math.pi / 3, 2 * math.pi / 3),
}
"""Each evacuee parameter's low and high value of the parameter study (the rest at their defaults)."""
RATIONAL_PARAMS = ("view_radius", "max_turn")
"""The studied parameters the rational evacuee depends on (the others act through panic only)."""
STUDY_RUNS = 2 + 2 * (len(STUDY) + len(RATIONAL_PARAMS))
"""Conditions the study runs on its seeds: the baseline's two, each value's panic run and, for
:data:`RATIONAL_PARAMS`, its rational run."""


def measure_parameter_study(ctx: Context) -> dict:
    city, scn = shipped("default")
    seeds = np.arange(ctx.episodes(200, 40), dtype=np.uint64)

    def run(cond: str, **kw):
        cfg = condition_config(cond, SimConfig.from_kwargs(**kw), 200)
        res = run_condition(cond, cfg, "none", seeds, map=city, scenario=scn, batch_size=len(seeds))
        ctx.tick(len(seeds))
        return res

    def stats(**kw) -> dict:
        rational = run("rational", **kw) if any(k.split("__")[1] in RATIONAL_PARAMS for k in kw) else base_rational
        st = panic_statistics(panic_records(rational, run("panic", **kw)))
        return {"panic_ratio": st["panic_ratio"].mean, "panic_casualty": st["panic_casualty"].mean}

    base_rational = run("rational")
    out = {"episodes": int(len(seeds)), "baseline": stats(), "parameters": {}}
    for name, (lo, hi) in STUDY.items():
        out["parameters"][name] = {"low": lo, "high": hi, "at_low": stats(**{f"evacuee__{name}": lo}),
                                   "at_high": stats(**{f"evacuee__{name}": hi})}  # fmt: skip
    ctx.figures["parameter_study.png"] = lambda path: plot_tornado(out, path)
    return out


def judge_parameter_study(m: dict) -> bool:
    rows = [m["baseline"]] + [r[k] for r in m["parameters"].values() for k in ("at_low", "at_high")]
    finite = all(r["panic_ratio"] is not None and math.isfinite(r["panic_ratio"]) for r in rows)
    fm = m["parameters"]["freeze_max"]
    return finite and fm["at_high"]["panic_ratio"] > fm["at_low"]["panic_ratio"]


def plot_tornado(m: dict, path) -> None:
    """The tornado figure of the parameter study: per parameter, the change of the panic ratio and of
    the panicking evacuee's casualty share from the baseline at its low and high value."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(m["parameters"])

    def span(n: str, key: str) -> tuple[float, float]:
        p, base = m["parameters"][n], m["baseline"][key]
        return p["at_low"][key] - base, p["at_high"][key] - base

    # one order for both panels (the largest swing of the panic ratio on top): the rows share their labels
    order = sorted(names, key=lambda n: sum(abs(v) for v in span(n, "panic_ratio")))
    y = np.arange(len(order))
    fig, axes = plt.subplots(1, 2, figsize=(10, 0.45 * len(names) + 1.5), sharey=True)
    for ax, key, label in ((axes[0], "panic_ratio", "panic ratio"), (axes[1], "panic_casualty", "casualty share")):
        ax.barh(y - 0.2, [span(n, key)[0] for n in order], height=0.4, color="tab:blue", label="low value")
        ax.barh(y + 0.2, [span(n, key)[1] for n in order], height=0.4, color="tab:red", label="high value")
        ax.axvline(0, color="k", lw=0.8)
        ax.set_xlabel(f"change of the {label} (baseline {m['baseline'][key]:.3f})")
    axes[0].set_yticks(y, order)
    axes[0].legend(loc="lower right", fontsize=8)
    fig.suptitle(f"Parameter study, Env-I, {m['episodes']} episodes per value")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def study_table(m: dict) -> str:
    """The parameter study as a Markdown table: each parameter's values and the outputs there."""

    def f(x) -> str:
        return "-" if x is None else f"{x:.3f}"

    b = m["baseline"]
    lines = [f"{m['episodes']} Env-I episodes per value on the same seeds; baseline (the defaults): panic ratio "
             f"{f(b['panic_ratio'])}, panicking casualty share {f(b['panic_casualty'])}. Figure: parameter_study.png.",
             "", "| parameter | low | high | panic ratio at low | at high | casualty share at low | at high |",
             "|---|---|---|---|---|---|---|"]  # fmt: skip
    for name, p in m["parameters"].items():
        lo, hi = p["at_low"], p["at_high"]
        lines.append(f"| {name} | {p['low']:.3g} | {p['high']:.3g} | {f(lo['panic_ratio'])} | {f(hi['panic_ratio'])} "
                     f"| {f(lo['panic_casualty'])} | {f(hi['panic_casualty'])} |")  # fmt: skip
    return "\n".join(lines) + "\n"


register(VerifyTest(
    "RiMEA-8", "RiMEA 4.0 Annex 1 test 8 (parameter study); ISO 20414:2020 5.3",
    "parameter study: sensitivity of the panic ratio and the casualty share",
    "Env-I on the default city: each evacuee parameter of STUDY at a low and a high value, the others at their "
    "defaults, on the same seeds (common random numbers); the tornado figure parameter_study.png",
    "every panic ratio is defined (both conditions reach safety in some episode) and more freezing "
    "(freeze_max high) gives a larger panic ratio than less (freeze_max low)",
    measure_parameter_study, judge_parameter_study, (200 * STUDY_RUNS, 40 * STUDY_RUNS), study_table,
))  # fmt: skip


# ----------------------------------------------------------------------------
# determinism and invariance
# ----------------------------------------------------------------------------
def measure_determinism(ctx: Context) -> dict:
    city, scn = shipped("default")
    E = ctx.episodes(100, 40)
    a = run_trace("panic", city, scn, range(E), progress=ctx.tick)
    b = run_trace("panic", city, scn, range(E), batch_size=7, progress=ctx.tick)
    c = run_trace("panic", city, scn, range(E, 2 * E), progress=ctx.tick)
    fields = ("pos", "mode", "panic", "burning", "safe_step")
    same = {f: bool(np.array_equal(getattr(a, f), getattr(b, f))) for f in fields}
    return {"episodes": E, "same_seeds_identical": same,
            "other_seeds_differ": bool(not np.array_equal(a.pos, c.pos))}  # fmt: skip


def judge_determinism(m: dict) -> bool:
    return all(m["same_seeds_identical"].values()) and m["other_seeds_differ"]


register(VerifyTest(
    "DET-1", "ISO 20414:2020 5.2 (repeatability); RiMEA 4.0 (stochastic models: reproducible runs)",
    "determinism",
    "Env-I panicking episodes on the default city run twice on the same seeds, in batches of 100 and of 7",
    "identical positions, modes, panic, fire and times to safety on the same seeds whatever the batch size; "
    "other seeds give other episodes",
    measure_determinism, judge_determinism, (300, 120),
))  # fmt: skip


INVARIANCE = {"fire__flammability": (1.0, 0.0, 1.0, 1.0, 1.0)}
"""The invariance tests' fire: as the default, but the Type I frame around the moved city does not burn
(else fire could run round the frame, which is not the same world moved)."""


def _two_sample_z(a: np.ndarray, b: np.ndarray) -> float:
    se = math.hypot(a.std(ddof=1) / math.sqrt(len(a)), b.std(ddof=1) / math.sqrt(len(b)))
    return 0.0 if se == 0 else float((a.mean() - b.mean()) / se)


def measure_invariance(ctx: Context) -> dict:
    city, scn = shipped("default")
    E = ctx.episodes(400, 150)
    pad = (8, 8)
    worlds = {
        "placed": transformed(city, scn, pad=pad),
        "shifted": transformed(city, scn, pad=pad, shift=(8, 8)),
        "mirrored": transformed(city, scn, pad=pad, shift=(4, 4), mirror=True),
    }
    out = {}
    seen = {}
    for name, (c, s) in worlds.items():
        tr = run_trace("panic", c, s, range(E), progress=ctx.tick, **INVARIANCE)
        t = tr.safe_step[:, 0].astype(float)
        seen[name] = (np.where(t > 0, t, np.nan), tr.casualty[:, 0].astype(float))
        out[name] = {"time": _stat(t[t > 0]), "casualty_share": float(tr.casualty.mean())}
    for name in ("shifted", "mirrored"):
        (ta, ca), (tb, cb) = seen["placed"], seen[name]
        out[name]["z_time"] = _two_sample_z(ta[~np.isnan(ta)], tb[~np.isnan(tb)])
        out[name]["z_casualty"] = _two_sample_z(ca, cb)
    return out


def judge_invariance(m: dict) -> bool:
    return all(abs(m[n][k]) < 3.0 for n in ("shifted", "mirrored") for k in ("z_time", "z_casualty"))


register(VerifyTest(
    "INV-1", "ISO 20414:2020 5.2 (geometry: translation and reflection); RiMEA 4.0 Annex 1 (geometry)",
    "translation and mirror invariance",
    "Env-I panicking episodes on the default city placed in a larger map of Type I cells, the same city shifted "
    "by (8, 8), and mirrored left to right (the scenario moved with it)",
    "the shifted and the mirrored city give the same distribution of outcomes as the placed one: mean time to "
    "safety and casualty share each within 3 standard errors (two-sample z)",
    measure_invariance, judge_invariance, (1200, 450),
))  # fmt: skip
