"""A scripted rescuer team (no learning): belief-driven search and interception.

Spec sections 4-5.  The team keeps, per environment, a
particle belief over where the evacuee is, built only from what a deployed team
knows (spec section 6, v2): the static map, its terrain
table, the training distribution's geometry (the open perimeter), the evacuee
model and the team's own configuration, and the shared observations (fields of
view, fire seen so far, the masked evacuee sighting, its own positions).  It
never reads the evaluation environment (``pair_radius``, ``fire_radius``), the
scenario's pairs or origins, or any hidden state.

- Belief (a particle filter).  Particles start on the open perimeter cells
  (where the training distribution's evacuees start; ``start_margin`` widens
  that by the team's own choice, 0 by default), each with a safe zone
  elsewhere on the perimeter, and move like the spec's evacuee (section 3,
  v2, with the configured parameters: panic mixing the shortest path to the
  safe zone with a random-walk herd heading, one cell per step, freezing with
  a probability rising with panic), by the core's own compiled evacuee step
  (``core.evacuee.evacuee_step``; v_opt by ``grid.descend``).  Cells a rescuer looked at without
  seeing the evacuee, seen fire and cells it cannot have reached since the
  last sighting remove particles; a sighting collapses them onto the evacuee
  and favours safe zones consistent with its observed heading.  The
  perimeter prior thus decays into the interior over time, and after a
  sighting the belief spreads from the last sighting along the likely path.
  Off the training distribution (Env-II/IV, where the evacuee may start
  inside the map) the prior is wrong, as it would be for a deployed team,
  and until a sighting the belief can miss the evacuee's true region.
- What the belief replaces because the team cannot know it, or leaves out
  (:func:`propagate_particles`): the fire is the fire seen so far; d3 is
  seen fire near the particle, not fire in the evacuee's view; v_opt is the
  static shortest path, not one around the fire the evacuee knows of; the
  random draws are the team's own; and the evacuee's response to the
  rescuers it sees (``rescuer_calm``, ``rescuer_pull``) is ignored.  The
  team knows where its rescuers are, so it could calm a particle that has a
  rescuer in view and pull it toward the LLR it last saw (with the rescuers
  where the team last observed them), but on the same seeds that belief did
  not rescue more evacuees (docs/model.md, "Implementation notes"), so the
  simpler belief stays.
- HLR: flies to the cell whose 9x9 view covers the most belief mass on cells it
  can see (open ground), discounted by the steps needed to get there: a sweep
  of unseen ground where the evacuee is likely to be, tracking it once seen.
- LLR: when the evacuee is in view and within one move it goes for its cell.
  When it is in view or the belief is concentrated (just after a sighting) it
  intercepts: the particles are rolled forward and it heads for the most
  likely evacuee cell k steps ahead, for the smallest k at which it can be
  there first.  Otherwise it searches: the LLR-reachable cell with the most
  belief mass nearby, with extra weight on cells the HLR cannot see (trees,
  alleys), discounted by its path length around seen fire.  It faces its
  direction of travel, or the evacuee when seen; at rest it faces the
  direction where its camera covers the most belief.

Any team and crowd.  With N evacuees the team keeps one such
belief per evacuee (a *track*), each fed only with the observation's record of
that evacuee (its own sightings) and the shared fields of view and fire; the
beliefs of the evacuees still out are summed into the expected number of
evacuees per cell.  The HLRs share the search: one after the other, each picks
its target as above over the belief its predecessors' views at their targets
leave.  The LLRs are matched to the evacuees worth chasing (in view, or with a
belief concentrated just after a sighting) greedily on path length
(:func:`greedy_assign`), afresh every step as sightings change; an LLR
without a match searches as above over the belief of the evacuees nobody
chases, each leaving the mass around its target to the next.  An evacuee seen
within capture range of a free LLR has been intercepted (the core's rule,
:func:`sighted_captures`; a busy LLR intercepts nobody): the team counts it as rescued and the LLR as its
escort (its actions do not count) until that evacuee is out of sight (safe or
dead).  With one HLR, one LLR and one evacuee every step is the one-evacuee
team's, number for number.

Actions are polar (r, theta) from each rescuer's own cell: the HLR aims at its
target (or the point at distance R toward it); the LLR aims at the farthest
cell within R on a shortest path to its target, so the environment's A*
follows that path.  Randomness (particle motion) comes from counter-based
hashes of the policy seed, the episode's first observation and the step, so
actions depend only on the observations and ``first`` flags it is given,
whatever the batch size.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from fireevac.core.evacuee import Perception, evacuee_params, evacuee_step, exit_distance_factor, herd_turn
from fireevac.core.kernels import captures
from fireevac.core.layout import EVACUEE_FIELDS
from fireevac.core.sim import Sim
from fireevac.core.vision import los_fov, los_table
from fireevac.settings import MAX_DISTANCE, MAX_SEED, MAX_WEIGHT, Range, check_numbers, declare_ranges
from fireevac.world.grid import DC, DCOST, DR, INF, descend, distance_field
from fireevac.world.terrain import EVACUEE, HLR, LLR

_U64 = np.uint64
_M1, _M2, _GOLD = _U64(0xBF58476D1CE4E5B9), _U64(0x94D049BB133111EB), _U64(0x9E3779B97F4A7C15)
_N_HEADINGS = 16


def _normal_table(bits: int = 12) -> np.ndarray:
    """Normal quantiles at the midpoints of 2**bits equal-probability bins."""
    m = 2**bits
    p = (np.arange(m) + 0.5) / m
    # Acklam's rational approximation of the inverse normal CDF (|error| < 1.2e-9)
    a = (
        -3.969683028665376e01,
        2.209460984245205e02,
        -2.759285104469687e02,
        1.383577518672690e02,
        -3.066479806614716e01,
        2.506628277459239e00,
    )
    b = (
        -5.447609879822406e01,
        1.615858368580409e02,
        -1.556989798598866e02,
        6.680131188771972e01,
        -1.328068155288572e01,
    )
    c = (
        -7.784894002430293e-03,
        -3.223964580411365e-01,
        -2.400758277161838e00,
        -2.549732539343734e00,
        4.374664141464968e00,
        2.938163982698783e00,
    )
    d = (7.784695709041462e-03, 3.224671290700398e-01, 2.445134137142996e00, 3.754408661907416e00)
    lo = np.minimum(p, 1.0 - p)
    q = np.sqrt(-2.0 * np.log(lo))
    tail = (((((c[0] * q + c[1]) * q + c[2]) * q + c[3]) * q + c[4]) * q + c[5]) / (
        (((d[0] * q + d[1]) * q + d[2]) * q + d[3]) * q + 1.0
    )
    tail = np.where(p < 0.5, tail, -tail)
    r = (p - 0.5) ** 2
    mid = ((((((a[0] * r + a[1]) * r + a[2]) * r + a[3]) * r + a[4]) * r + a[5]) * (p - 0.5)) / (
        ((((b[0] * r + b[1]) * r + b[2]) * r + b[3]) * r + b[4]) * r + 1.0
    )
    return np.where(np.abs(p - 0.5) <= 0.5 - 0.02425, mid, tail)


_NORMAL_TABLE = _normal_table()


@njit(cache=True)
def cone_table(
    cells, headings, radius, half_angle, viewable, H, W, q, off_dr, off_dc, off_d, off_a, los_ptr, los_dr, los_dc, cone
):
    """The LLR's detection masks: ``cone[cell, a, k]`` is whether an LLR on ``cell`` facing
    ``headings[a]`` detects the evacuee on the k-th cell of the ``(2q + 1)^2`` window around it (row-major
    offsets -q..q): the core's line of sight (:func:`fireevac.core.vision.los_fov`) and a viewable cell."""
    n = H * W
    out = np.zeros(n, dtype=np.bool_)
    side = 2 * q + 1
    for cell in cells:
        r, c = cell // W, cell % W
        for a in range(headings.shape[0]):
            los_fov(r, c, headings[a], radius, half_angle, viewable, H, W, off_dr, off_dc, off_d, off_a, los_ptr,
                    los_dr, los_dc, out)  # fmt: skip
            for k in range(side * side):
                rr, cc = r + k // side - q, c + k % side - q
                if 0 <= rr < H and 0 <= cc < W:
                    j = rr * W + cc
                    cone[cell, a, k] = out[j] and viewable[j]
                    out[j] = False


@dataclass(frozen=True)
class ScriptedConfig:
    """Tunable numbers of :class:`ScriptedTeam`."""

    seed: int = 0
    """Seed of the policy's own randomness (particle motion and resampling)."""
    particles: int = 256
    """Particles per environment in the belief over the evacuee's position (one evacuee)."""
    crowd_particles: int = 64
    """Particles per evacuee when there are several (one belief per evacuee; fewer than for one
    evacuee so that a crowd of 64 stays affordable)."""
    max_goals: int = 96
    """At most this many perimeter cells (evenly spaced) serve as candidate
    safe zones of the particles (bounds memory on large maps)."""
    goal_min_distance: float = 0.3
    """A particle's safe zone is a perimeter cell at least this fraction of the
    map diagonal from its start (the safe zone lies further round the
    perimeter, spec section 6; the rescuers never see the pairs)."""
    start_margin: float = 0.0
    """Distance (cells) from the open perimeter within which the prior places
    the evacuee's start.  The training distribution's evacuees start on open
    perimeter cells (spec section 6), hence 0; a design setting of the team,
    never the evaluation's randomisation radius (spec section 6, v2)."""
    rejuvenate: float = 0.05
    """Share of particles redrawn each step uniformly over the cells the
    evacuee could have reached unseen (robustness to model error)."""
    heading_sharpness: float = 2.0
    """On a sighting, particles' safe zones are reweighted by
    exp(sharpness * cos(observed heading - shortest-path direction))."""
    fire_view_radius: int = 6
    """Chebyshev radius within which seen fire counts as "fire in view" (d3)
    for particles' panic."""
    hlr_discount: float = 0.75
    """HLR target score is multiplied by this per step of flight to it."""
    hlr_keep: float = 0.9
    """The HLR keeps its previous target while its score is at least this
    share of the best score (avoids dithering)."""
    llr_discount: float = 0.85
    """LLR target score is multiplied by this per step (speed cells of path)."""
    llr_search_radius: int = 3
    """Chebyshev radius of the belief mass an LLR target cell is scored by."""
    hidden_bonus: float = 2.0
    """Extra weight, for the LLR, of belief on cells the HLR cannot see."""
    llr_keep: float = 0.9
    """The LLR keeps its previous target while its score is at least this
    share of the best score."""
    chase_mass: float = 0.5
    """The LLR chases (intercepts the predicted evacuee) rather than searches
    when a 3x3 square holds at least this share of the one-step belief."""
    lookahead: int = 6
    """Steps ahead the LLR's interception predicts the evacuee's path."""
    lookahead_particles: int = 64
    """Particles (an evenly spaced subset) used for that prediction."""
    strike_slack: float = 1e-6
    """The LLR goes straight for the evacuee's cell when its path there is at
    most speed * sqrt(2) + slack long (reachable this step)."""
    cope: bool | None = None
    """Whether the belief treats reports as evidence, not truth (imperfect sensing or links, spec
    section 9): an empty view lowers the belief there by ``1 - p_detect`` instead of zeroing it, a
    report moves only the share of particles that it is true (``p_detect / (p_detect +
    p_false_alarm)``) to its cell, spread by the position noise, and a report outside every field
    of view whose data is fresh in the view (a teammate's, as old as its data) moves
    ``stale_share`` of that.  None: when the simulation's sensing or
    links are not the perfect world's or drawn per episode (the perfect world keeps the v2 team exactly)."""
    stale_share: float = 0.5
    """With ``cope``, the share of a fresh report's particle move that a stale report gets."""

    def __post_init__(self) -> None:
        check_numbers(self, sep=".")  # the ranges declared below the class


declare_ranges(
    ScriptedConfig,
    {
        "seed": Range(0, MAX_SEED, integer=True),
        "particles": Range(1, 65536, integer=True),
        "crowd_particles": Range(1, 65536, integer=True),
        "max_goals": Range(1, 4096, integer=True),
        "goal_min_distance": Range(0, 1),
        "start_margin": Range(0, MAX_DISTANCE),
        "rejuvenate": Range(0, 1),
        "heading_sharpness": Range(0, 100),
        "fire_view_radius": Range(0, MAX_DISTANCE, integer=True),
        "hlr_discount": Range(0, 1),
        "hlr_keep": Range(0, 1),
        "llr_discount": Range(0, 1),
        "llr_search_radius": Range(0, MAX_DISTANCE, integer=True),
        "hidden_bonus": Range(0, MAX_WEIGHT),
        "llr_keep": Range(0, 1),
        "chase_mass": Range(0, 1),
        "lookahead": Range(0, 1000, integer=True),
        "lookahead_particles": Range(1, 65536, integer=True),
        "strike_slack": Range(0, MAX_DISTANCE),
        "stale_share": Range(0, 1),
    },
)


def _mix(z: np.ndarray) -> np.ndarray:
    """splitmix64 finaliser on uint64 arrays (wrapping arithmetic)."""
    z = (z ^ (z >> _U64(30))) * _M1
    z = (z ^ (z >> _U64(27))) * _M2
    return z ^ (z >> _U64(31))


def _box_sum(x: np.ndarray, k: int) -> np.ndarray:
    """Sum of ``x`` (B, H, W) over the square of Chebyshev radius ``k`` around
    every cell, clipped to the map."""
    B, H, W = x.shape
    cs = np.zeros((B, H + 1, W), dtype=np.float64)
    np.cumsum(x, axis=1, out=cs[:, 1:])
    r = np.arange(H)
    y = cs[:, np.minimum(r + k + 1, H)] - cs[:, np.maximum(r - k, 0)]
    cs = np.zeros((B, H, W + 1), dtype=np.float64)
    np.cumsum(y, axis=2, out=cs[:, :, 1:])
    c = np.arange(W)
    return cs[:, :, np.minimum(c + k + 1, W)] - cs[:, :, np.maximum(c - k, 0)]


def _dilate(x: np.ndarray) -> np.ndarray:
    """8-neighbour dilation of a boolean (B, H, W) array."""
    y = x.copy()
    y[:, 1:] |= x[:, :-1]
    y[:, :-1] |= x[:, 1:]
    z = y.copy()
    z[:, :, 1:] |= y[:, :, :-1]
    z[:, :, :-1] |= y[:, :, 1:]
    return z


@njit(cache=True)
def llr_waypoints(passable, dist, start, target, H, W, speed, radius, way, nxt):
    """Per env b: the shortest path from the LLR's cell ``start[b]`` to ``target[b]``, walked back
    from the target down the LLR's distance field ``dist[b]`` with the core's descent rule
    (``grid.descend`` over ``passable[b]``).  ``way[b]``: the cell of that path farthest along it
    within ``radius`` of the LLR (the polar action aims there); ``nxt[b]``: the cell the LLR reaches
    after ``speed`` moves.  An unreachable target gives way = target, nxt = start."""
    path = np.empty(H * W + 1, dtype=np.int64)
    for b in range(start.shape[0]):
        s, t = start[b], target[b]
        if not dist[b, t] < INF:
            way[b], nxt[b] = t, s
            continue
        length, cur = 0, t  # path[:length] runs from the target back to the cell after s
        while cur != s and length < H * W:
            path[length] = cur
            length += 1
            k = descend(passable[b], H, W, dist[b], cur // W, cur % W)
            if k < 0:
                break
            cur += DR[k] * W + DC[k]
        nxt[b] = path[max(length - speed, 0)] if length > 0 else s
        way[b] = s
        for j in range(length):
            if math.hypot(path[j] // W - s // W, path[j] % W - s % W) <= radius + 1e-9:
                way[b] = path[j]
                break


@njit(cache=True)
def vopt_table(passable, H, W, goals, ox, oy, dist, keys, vals):
    """``ox[g], oy[g]``: the evacuee's v_opt toward safe zone ``goals[g]`` from every cell over the
    static ``passable`` cells, by the core's own rules: the unit vector of the first step
    ``grid.descend`` takes down the goal's ``distance_field`` (ties to the lowest direction index,
    as for the evacuee); 0 where there is no path and on the goal itself (the evacuee is safe)."""
    n = H * W
    for g in range(goals.shape[0]):
        goal = goals[g]
        distance_field(passable, H, W, goal // W, goal % W, dist, keys, vals)
        for i in range(n):
            ox[g, i], oy[g, i] = 0.0, 0.0
            if i == goal or not dist[i] < INF:
                continue
            k = descend(passable, H, W, dist, i // W, i % W)
            if k >= 0:
                ox[g, i], oy[g, i] = DC[k] / DCOST[k], -DR[k] / DCOST[k]


@njit(cache=True)
def exit_distance_table(goals, H, W, diagonal, out):
    """``out[g, i]``: d1 (:func:`~fireevac.core.evacuee.exit_distance_factor`) of a particle on
    cell i heading for safe zone ``goals[g]``."""
    for g in range(goals.shape[0]):
        gr, gc = goals[g] // W, goals[g] % W
        for i in range(H * W):
            out[g, i] = exit_distance_factor(i // W, i % W, gr, gc, diagonal)


@njit(cache=True)
def static_route_velocity(route):
    """A particle's v_opt, ``route = (vopt_x, vopt_y, g, cell)``: the static shortest path's
    first step toward safe zone g from ``cell`` (:func:`vopt_table`)."""
    vopt_x, vopt_y, g, cell = route
    return np.float64(vopt_x[g, cell]), np.float64(vopt_y[g, cell])


@njit(cache=True)
def propagate_particles(prm, cell, goal, herd, panic, noise, fire, fire_near, acc_evac, vopt, d1, H, W, out):
    """One step of the evacuee model for particles ``(k, P)`` (cell, safe-zone index, herd heading,
    panic) by the core's own evacuee step (:func:`~fireevac.core.evacuee.evacuee_step`, numbers
    ``prm``), fed with what the team believes where the core feeds the truth: the fire is the
    fire seen so far (``fire``, rows of (k, n)); a particle is alone (d2 and d4 are the lone
    draws); d3 is seen fire near the cell (``fire_near``) instead of fire in the evacuee's own
    view; v_opt is the static shortest path to the particle's safe zone (``vopt = (vopt_x,
    vopt_y)``, (G, n)), not one around the fire the evacuee knows of; d1 is read from the table
    ``d1`` (G, n) of :func:`exit_distance_table`; no rescuer calms or pulls it (see the module
    docstring).  ``noise = (z, u)``: the normals (k, 3P: herd turns, d2, d4) and the freezing
    uniforms (k, P) of the team's own random stream.  ``out = (new_cell, new_herd, new_panic)``."""
    z, u = noise
    vopt_x, vopt_y = vopt
    new_cell, new_herd, new_panic = out
    k, P = cell.shape
    passable = np.empty(H * W, dtype=np.bool_)
    for b in range(k):
        for i in range(H * W):
            passable[i] = acc_evac[i] and not fire[b, i]
        for p in range(P):
            c, g = cell[b, p], goal[b, p]
            heading = herd_turn(prm, herd[b, p], z[b, p])
            seen = Perception(np.float64(d1[g, c]), fire_near[b, c], False, 0, 0.0, 0.0, 0.0, 0.0, heading, 0.0, 0.0,
                              False)  # fmt: skip
            move, gamma, _ = evacuee_step(prm, panic[b, p], seen, z[b, P + p], z[b, 2 * P + p], u[b, p],
                                          static_route_velocity, (vopt_x, vopt_y, g, c), passable, H, W, c // W,
                                          c % W)  # fmt: skip
            new_cell[b, p] = c if move < 0 else c + DR[move] * W + DC[move]
            new_herd[b, p] = heading
            new_panic[b, p] = gamma


@njit(cache=True)
def sighted_captures(seen, evac_cell, llr_cell, W, radius, out):
    """``out[b, e, j]``: evacuee e of env b is seen this step within the core's capture range
    (:func:`fireevac.core.kernels.captures`) of the team's j-th LLR, so the core has intercepted it
    (an LLR intercepts every self-evacuating evacuee it ends its move in range of, and an evacuee
    stepping into range of an LLR is intercepted): what the team infers from its observation."""
    for b in range(seen.shape[0]):
        for e in range(seen.shape[1]):
            for j in range(llr_cell.shape[1]):
                c, lc = evac_cell[b, e], llr_cell[b, j]
                out[b, e, j] = seen[b, e] and captures(lc // W, lc % W, c // W, c % W, radius)


@njit(cache=True)
def greedy_assign(cost, free_llr, open_track, out):
    """Greedy assignment on path length: per env b, repeatedly the (LLR j, evacuee e) pair of
    least ``cost[b, j, e]`` among free LLRs and open evacuees (unreachable pairs, cost inf, come
    last; ties to the lowest indices) is matched, until either side runs out.  ``out[b, j]``: the
    evacuee LLR j chases, -1 if none."""
    B, L, N = cost.shape
    for b in range(B):
        used_j = np.zeros(L, dtype=np.bool_)
        used_e = np.zeros(N, dtype=np.bool_)
        for j in range(L):
            out[b, j] = -1
        while True:
            best, bj, be = np.inf, -1, -1
            for j in range(L):
                if used_j[j] or not free_llr[b, j]:
                    continue
                for e in range(N):
                    if used_e[e] or not open_track[b, e]:
                        continue
                    if bj < 0 or cost[b, j, e] < best:
                        best, bj, be = cost[b, j, e], j, e
            if bj < 0:
                break
            out[b, bj] = be
            used_j[bj] = True
            used_e[be] = True


class ScriptedTeam:
    """Belief-driven HLR sweep plus LLR interception, for any team and crowd.

    Reads only ``sim.num_envs``, ``sim.city`` (the map), ``sim.config`` (the team, terrain table,
    evacuee model and capture radius; never ``pair_radius`` or ``fire_radius``), the layout and
    action bounds (``sim.layout``), and the observations passed to :meth:`act`; it builds its own
    line-of-sight table (``vision.los_table``).  Never ``sim.state``, ``sim.scenario`` or
    ``sim.tables`` (which hold the pairs, origins and randomised cells).

    Any team of HLRs and LLRs (``sim.config.rescuers``, at least one rescuer) and any number N of
    evacuees: the team keeps one particle filter per evacuee (a *track*; track ``b * N + e`` is
    evacuee e of env b), each fed only with the observation's record of that evacuee and the
    shared fields of view and fire.  Per-track memory, reset where ``first`` is True: ``t`` (steps
    into the episode), ``possible`` (cells the evacuee can be in given everything seen) and the
    particles ``p_cell``, ``p_goal``, ``p_herd``, ``p_panic`` (``(B * N, ...)``; ``(B, ...)`` for
    one evacuee).  Per env: the targets each HLR and LLR keeps while they score well
    (``hlr_target``, ``llr_target``, ``(B, count)``, -1 if none), the evacuees it knows are
    intercepted (``rescued``, ``(B, N)``) and which LLR it believes escorts which (``escort``,
    ``(B, LLRs)``, -1 if free).
    """

    name = "scripted"

    LLR_MODES = ("search", "chase", "strike", "escort")
    """What an LLR did at the last :meth:`act` (``last_llr_mode``): searched, chased the predicted
    evacuee, struck at its cell, or escorts an evacuee it intercepted (its actions are the core's
    to ignore until that evacuee is safe or dead)."""

    def __init__(self, sim: Sim, config: ScriptedConfig | None = None):
        self.cfg = config or ScriptedConfig()
        scfg = sim.config
        self.kinds = tuple(scfg.rescuers)
        if not self.kinds:
            raise ValueError("the scripted team needs at least one rescuer, got rescuers=()")
        self.N = int(scfg.n_evacuees)
        self.P = self.cfg.particles if self.N == 1 else self.cfg.crowd_particles
        self.B = sim.num_envs
        self.T = self.B * self.N
        self.H, self.W = H, W = sim.city.shape
        self.n = n = H * W
        self._read_layout(sim)
        self.low, self.high = sim.action_low.astype(np.float64), sim.action_high.astype(np.float64)
        self.evacuee = evacuee_params(scfg.evacuee, H, W)
        self.hlr_speed, self.llr_speed = scfg.hlr.speed, scfg.llr.speed
        self.hlr_fov = scfg.hlr.fov_radius
        self.R_hlr, self.R_llr = scfg.hlr.action_radius, scfg.llr.action_radius
        self.capture_radius = float(scfg.llr.capture_radius)
        terrain = np.asarray(sim.city.terrain, dtype=np.int64)
        terrain_flat = terrain.ravel()
        access, view = scfg.terrain.access_array(), scfg.terrain.view_array()
        self.view_hlr, self.view_llr = view[HLR][terrain_flat], view[LLR][terrain_flat]
        self.acc_llr, self.acc_evac = access[LLR][terrain_flat], access[EVACUEE][terrain_flat]
        self.rows, self.cols = np.divmod(np.arange(n), W)
        # scratch heap of distance_field (keys and values)
        self._heap_keys = np.zeros(8 * n + 8, dtype=np.float64)
        self._heap_vals = np.zeros(8 * n + 8, dtype=np.int64)
        # the core's line-of-sight table (vision.los_table) for the LLR's camera
        self._sight = los_table(scfg.llr.fov_radius, (H, W))
        sens = scfg.sensing
        degraded = not (sens.perfect and scfg.comms.perfect) or scfg.randomize.active
        self.cope = degraded if self.cfg.cope is None else bool(self.cfg.cope)
        """Whether the belief copes with imperfect sensing and links (``ScriptedConfig.cope``)."""
        self.sensing = sens
        self._build_evacuee_model()
        self._build_llr_tables(sim)
        self._alloc(self.B)

    # ------------------------------------------------------------------
    # static tables
    # ------------------------------------------------------------------
    def _read_layout(self, sim: Sim) -> None:
        """Where the team reads its observations and writes its actions (``sim.layout``)."""
        layout = sim.layout
        obs = layout.obs
        kinds, N = self.kinds, self.N
        self.hlr_ids = [m for m, k in enumerate(kinds) if k == "hlr"]
        self.llr_ids = [m for m, k in enumerate(kinds) if k == "llr"]
        self.fire_channel = obs.fire_channel
        self.fov_channels_hlr = [obs.fov_channel(m) for m in self.hlr_ids]
        self.fov_channels_llr = [obs.fov_channel(m) for m in self.llr_ids]
        self.fov_channel = [obs.fov_channel(m) for m in range(len(kinds))]
        self.rescuer_rows = [obs.rescuer_index(m, "row") for m in range(len(kinds))]
        self.rescuer_cols = [obs.rescuer_index(m, "col") for m in range(len(kinds))]
        self.evacuee_field = {f: np.array([obs.evacuee_index(e, f) for e in range(N)]) for f in EVACUEE_FIELDS}
        self.action_size = layout.action_size
        self.act_r = [layout.action_index(m, "r") for m in range(len(kinds))]
        self.act_theta = [layout.action_index(m, "theta") for m in range(len(kinds))]
        self.act_psi = [layout.action_index(m, "psi") for m in self.llr_ids]

    def _tracks(self, envs: np.ndarray) -> np.ndarray:
        """The track indices (``b * N + e``) of envs ``envs``, env-major."""
        return (np.asarray(envs, dtype=np.int64)[:, None] * self.N + np.arange(self.N)[None, :]).ravel()

    def _per_track(self, x: np.ndarray) -> np.ndarray:
        """A per-env array repeated for each of the env's N tracks (itself for one evacuee)."""
        return x if self.N == 1 else np.repeat(x, self.N, axis=0)

    def _sighting(self, vec: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(B * N,) is the evacuee of each track in view, and its cell (meaningless where not)."""
        H, W, ev = self.H, self.W, self.evacuee_field
        seen = (vec[:, ev["visible"]] > 0.5).reshape(-1)
        cell = (np.rint(vec[:, ev["row"]] * (H - 1)) * W + np.rint(vec[:, ev["col"]] * (W - 1))).astype(np.int64)
        return seen, cell.reshape(-1)

    def _build_evacuee_model(self) -> None:
        """Candidate safe zones with their shortest-path directions (the core's
        Dijkstra and descent, :func:`vopt_table`), and the start prior: the open
        perimeter, where the training distribution's evacuees start (spec
        section 6), widened by the team's own ``start_margin``.  Nothing here
        depends on the evaluation environment (its radii, pairs or origins)."""
        H, W, n = self.H, self.W, self.n
        acc = np.ascontiguousarray(self.acc_evac)
        perim = (self.rows == 0) | (self.rows == H - 1) | (self.cols == 0) | (self.cols == W - 1)
        goals = np.flatnonzero(perim & self.view_hlr & acc)
        if len(goals) == 0:
            goals = np.flatnonzero(perim & acc)
        if len(goals) == 0:
            goals = np.flatnonzero(acc)
        if len(goals) > self.cfg.max_goals:
            goals = goals[np.linspace(0, len(goals) - 1, self.cfg.max_goals).round().astype(np.int64)]
        self.goals = goals
        G = len(goals)
        ox = np.zeros((G, n), dtype=np.float32)
        oy = np.zeros((G, n), dtype=np.float32)
        vopt_table(acc, H, W, goals.astype(np.int64), ox, oy, np.zeros(n), self._heap_keys, self._heap_vals)
        self.vopt_x, self.vopt_y = ox, oy
        gr, gc = goals // W, goals % W
        d = np.hypot(self.rows[:, None] - gr[None, :], self.cols[:, None] - gc[None, :])  # (n, G)
        self.d1 = np.zeros((G, n), dtype=np.float32)
        exit_distance_table(goals.astype(np.int64), H, W, self.evacuee.diagonal, self.d1)
        far = d >= self.cfg.goal_min_distance * self.evacuee.diagonal
        w = np.where(far, 1.0, 0.0)
        none = w.sum(1) == 0
        w[none] = d[none] / np.maximum(d[none].sum(1, keepdims=True), 1e-9)
        w = np.where(w.sum(1, keepdims=True) > 0, w, 1.0)
        self.goal_cdf = np.cumsum(w / w.sum(1, keepdims=True), axis=1)  # (n, G)
        open_perim = np.flatnonzero(perim & acc)
        dp = np.full(n, np.inf)
        # a cell farther from the map's edge than start_margin is farther than that from every
        # perimeter cell: only the band along the edge needs its distances
        edge = np.minimum(np.minimum(self.rows, H - 1 - self.rows), np.minimum(self.cols, W - 1 - self.cols))
        band = np.flatnonzero(edge <= self.cfg.start_margin + 1e-9)
        for cell in open_perim:
            dp[band] = np.minimum(dp[band], np.hypot(self.rows[band] - cell // W, self.cols[band] - cell % W))
        start = acc & (dp <= self.cfg.start_margin + 1e-9)
        self.start_prior = start if start.any() else acc.copy()

    def _build_llr_tables(self, sim: Sim) -> None:
        """The LLR's detection mask for each accessible cell and each of 16
        headings (the core's line of sight)."""
        H, W, n = self.H, self.W, self.n
        sight = self._sight
        scfg = sim.config
        self.headings = np.linspace(-math.pi, math.pi, _N_HEADINGS, endpoint=False)
        # detection masks over the (2q+1)^2 window around each cell
        # the LLR sees no farther than the map's diagonal, whatever its radius
        q = self._cone_q = int(math.ceil(min(scfg.llr.fov_radius, math.hypot(H - 1, W - 1))))
        wr, wc = np.divmod(np.arange((2 * q + 1) ** 2), 2 * q + 1)
        self._win_dr, self._win_dc = wr - q, wc - q
        cone = np.zeros((n, _N_HEADINGS, (2 * q + 1) ** 2), dtype=np.bool_)
        viewable = np.ascontiguousarray(self.view_llr)
        cone_table(np.flatnonzero(self.acc_llr).astype(np.int64), self.headings, float(scfg.llr.fov_radius),
                   float(scfg.llr.fov_half_angle), viewable, H, W, q, *sight, cone)  # fmt: skip
        self.cone = cone

    # ------------------------------------------------------------------
    # per-environment memory
    # ------------------------------------------------------------------
    def _alloc(self, B: int) -> None:
        P, n, T, N = self.P, self.n, self.T, self.N
        self.key = np.zeros(T, dtype=np.uint64)
        self.t = np.zeros(T, dtype=np.int64)
        self.p_cell = np.zeros((T, P), dtype=np.int64)
        self.p_goal = np.zeros((T, P), dtype=np.int64)
        self.p_herd = np.zeros((T, P), dtype=np.float64)
        self.p_panic = np.zeros((T, P), dtype=np.float64)
        self.n_cell, self.n_herd, self.n_panic = self.p_cell.copy(), self.p_herd.copy(), self.p_panic.copy()
        self.possible = np.zeros((T, n), dtype=np.bool_)
        self.hlr_target = np.full((B, len(self.hlr_ids)), -1, dtype=np.int64)
        self.llr_target = np.full((B, len(self.llr_ids)), -1, dtype=np.int64)
        self.rescued = np.zeros((B, N), dtype=np.bool_)
        self.escort = np.full((B, len(self.llr_ids)), -1, dtype=np.int64)
        self.last_goals = np.zeros((B, len(self.kinds)), dtype=np.int64)
        self.last_llr_mode = np.zeros((B, len(self.llr_ids)), dtype=np.int8)

    def reset(self, index: np.ndarray | None = None) -> None:
        """Forget everything for envs ``index`` (all by default); the next
        :meth:`act` treats their observation as an episode start."""
        i = slice(None) if index is None else np.asarray(index)
        tr = slice(None) if index is None else self._tracks(np.atleast_1d(np.asarray(index)))
        self.t[tr] = 0
        self.possible[tr] = False
        self.hlr_target[i] = -1
        self.llr_target[i] = -1
        self.rescued[i] = False
        self.escort[i] = -1

    # ------------------------------------------------------------------
    # randomness: counter-based, per env and step
    # ------------------------------------------------------------------
    def _hashes(self, idx: np.ndarray, stream: int, size: int) -> np.ndarray:
        """(len(idx), size) 64-bit hashes of (key, step, stream, counter 1..size)."""
        base = _mix(self.key[idx] ^ _mix(self.t[idx].astype(np.uint64) * _GOLD + _U64(stream)))
        ctr = np.arange(1, size + 1, dtype=np.uint64) * _GOLD
        return _mix(base[:, None] + ctr[None, :])

    @staticmethod
    def _to_uniform(z: np.ndarray) -> np.ndarray:
        """Uniforms in [0, 1) from the top 53 bits of hashes."""
        return (z >> _U64(11)).astype(np.float64) * (1.0 / 9007199254740992.0)

    @staticmethod
    def _to_normal(z: np.ndarray) -> np.ndarray:
        """Standard normals by inverse-CDF lookup of the top 12 bits of hashes."""
        return _NORMAL_TABLE[(z >> _U64(52)).astype(np.intp)]

    def _uniform(self, idx: np.ndarray, stream: int, size: int) -> np.ndarray:
        """(len(idx), size) uniforms in [0, 1) from (key, step, stream, counter)."""
        return self._to_uniform(self._hashes(idx, stream, size))

    def _episode_key(self, vec: np.ndarray, grid: np.ndarray) -> np.ndarray:
        """Hash of the seed and an episode's first observation."""
        v = np.ascontiguousarray(vec, dtype=np.float32).view(np.uint32).astype(np.uint64)
        f = np.packbits(grid[:, self.fire_channel].reshape(len(vec), -1), axis=1).astype(np.uint64)
        x = np.concatenate([v, f], axis=1)
        w = _mix(np.arange(1, x.shape[1] + 1, dtype=np.uint64) * _GOLD)
        return _mix((x * w[None, :]).sum(1, dtype=np.uint64) + _mix(np.full(len(vec), self.cfg.seed, np.uint64)))

    # ------------------------------------------------------------------
    # belief
    # ------------------------------------------------------------------
    def _sample_cells(self, weights: np.ndarray, u0: np.ndarray, m: int) -> np.ndarray:
        """Systematic sampling: ``m`` indices per row of ``weights`` (k, n),
        offset by one uniform ``u0`` (k,) per row (sorted, low variance).
        Each row's CDF is quantised to integers so that the draws of one env
        never depend on the other rows of the batch."""
        k, n = weights.shape
        cdf = np.cumsum(weights, axis=1)
        tot = np.maximum(cdf[:, -1:], 1e-300)
        scale = float(2**40)
        ci = np.floor(cdf / tot * scale).astype(np.int64)
        ui = np.floor((np.arange(m)[None, :] + u0[:, None]) / m * scale).astype(np.int64)
        off = (np.arange(k, dtype=np.int64) * 2**41)[:, None]
        j = np.searchsorted((ci + off).ravel(), (ui + off).ravel(), side="right").reshape(k, m)
        lo = (np.arange(k) * n)[:, None]
        return np.clip(j, lo, lo + n - 1) - lo

    def _sample_goals(self, cells: np.ndarray, u: np.ndarray) -> np.ndarray:
        cdf = self.goal_cdf[cells]
        return np.minimum((u[..., None] > cdf).sum(-1), len(self.goals) - 1)

    def _init_particles(self, idx: np.ndarray, weights: np.ndarray) -> None:
        """Fresh particles for tracks ``idx`` drawn over ``weights`` (k, n)."""
        P = self.P
        u = self._uniform(idx, 11, 2 * P + 1)
        cells = self._sample_cells(weights, u[:, 2 * P], P)
        self.p_cell[idx] = cells
        self.p_goal[idx] = self._sample_goals(cells, u[:, :P])
        self.p_herd[idx] = (u[:, P : 2 * P] * 2.0 - 1.0) * math.pi
        self.p_panic[idx] = self.evacuee.panic_init

    def _propagate(self, cell, goal, herd, panic, fire, fire_near, idx, stream):
        """One step of the spec's evacuee model (section 3) for particles, by the core's own
        evacuee step (:func:`propagate_particles`).  Each particle draws three normals and one
        uniform (freezing) per step from the team's stream."""
        P = cell.shape[1]
        h = self._hashes(idx, stream, 4 * P)
        z, u = self._to_normal(h[:, : 3 * P]), self._to_uniform(h[:, 3 * P :])
        out = np.empty_like(cell), np.empty_like(herd), np.empty_like(panic)
        c = np.ascontiguousarray
        propagate_particles(self.evacuee, c(cell), c(goal), c(herd), c(panic), (z, u), c(fire), c(fire_near),
                            self.acc_evac, (self.vopt_x, self.vopt_y), self.d1, self.H, self.W, out)  # fmt: skip
        return out

    def _looked(self, grid: np.ndarray) -> np.ndarray:
        """(B, n) cells some rescuer could detect an evacuee in this step: its field of view on
        cells its kind can see into."""
        B, n = grid.shape[0], self.n
        looked = np.zeros((B, n), dtype=np.bool_)
        for ch in self.fov_channels_hlr:
            looked |= grid[:, ch].reshape(B, n).astype(np.bool_) & self.view_hlr
        for ch in self.fov_channels_llr:
            looked |= grid[:, ch].reshape(B, n).astype(np.bool_) & self.view_llr
        return looked

    def _update_belief(
        self, vec: np.ndarray, grid: np.ndarray, first: np.ndarray, age: np.ndarray | None = None
    ) -> None:
        B, n, P, H, W = self.B, self.n, self.P, self.H, self.W
        T = self.T
        allb = np.arange(T)
        fire_env = grid[:, self.fire_channel].reshape(B, n).astype(np.bool_)
        near_env = _box_sum(fire_env.reshape(B, H, W).astype(np.float64), self.cfg.fire_view_radius).reshape(B, n) > 0
        self._fire_env = fire_env
        fire, fire_near = self._per_track(fire_env), self._per_track(near_env)
        self._fire, self._fire_near = fire, fire_near
        first = self._per_track(first)
        # predict: particles move one step (tracks continuing an episode)
        cont = np.flatnonzero(~first)
        if len(cont):
            # the prediction made at the previous step
            self.p_cell[cont], self.p_herd[cont], self.p_panic[cont] = (
                self.n_cell[cont], self.n_herd[cont], self.n_panic[cont]
            )  # fmt: skip
            self.possible[cont] = _dilate(self.possible[cont].reshape(-1, H, W)).reshape(-1, n)
        new = np.flatnonzero(first)
        if len(new):
            self.possible[new] = self.start_prior[None, :]
            self._init_particles(new, np.broadcast_to(self.start_prior, (len(new), n)).astype(np.float64))
        # correct: what the rescuers saw this step
        looked = self._per_track(self._looked(grid))
        seen, evac_cell = self._sighting(vec)
        if self.cope:
            stale = self._stale_reports(grid, age, seen, evac_cell)
            w = self._weigh_reports(vec, looked, fire, fire_env, seen, evac_cell, stale)
        else:
            w = self._weigh_sightings(vec, looked, fire, seen, evac_cell)
        # resample (systematic), with a few particles redrawn over the possible set
        tot = w.sum(1)
        lost = tot <= 0
        u = self._uniform(allb, 21, 2)
        ok = np.flatnonzero(~lost)
        if len(ok):
            src = self._sample_cells(w[ok], u[ok, 0], P)
            for arr in (self.p_cell, self.p_goal, self.p_herd, self.p_panic):
                arr[ok] = np.take_along_axis(arr[ok], src, axis=1)
        refill = np.flatnonzero(lost & self.possible.any(1))
        if len(refill):
            self._init_particles(refill, self.possible[refill].astype(np.float64))
        nre = int(round(self.cfg.rejuvenate * P))
        rj = np.flatnonzero(~lost & ~seen & self.possible.any(1))
        if nre > 0 and len(rj):
            # slots spread evenly over the (sorted) particles, random offset
            ur = self._uniform(rj, 31, 2 * nre + 2)
            slots = (np.floor(ur[:, -1:] * P).astype(np.int64) + np.arange(nre)[None, :] * (P // nre)) % P
            cells = self._sample_cells(self.possible[rj].astype(np.float64), ur[:, -2], nre)
            rows = rj[:, None]
            self.p_cell[rows, slots] = cells
            self.p_goal[rows, slots] = self._sample_goals(cells, ur[:, :nre])
            self.p_herd[rows, slots] = (ur[:, nre : 2 * nre] * 2.0 - 1.0) * math.pi
            self.p_panic[rows, slots] = self.p_panic[rj].mean(1, keepdims=True)

    def _weigh_sightings(self, vec, looked, fire, seen, evac_cell) -> np.ndarray:
        """The perfect world's correction: the evacuee is nowhere in view unless seen, and exactly
        where it is seen.  Returns each particle's weight ``(T, P)``."""
        allb = np.arange(self.T)
        self.possible &= self.acc_evac[None, :] & ~fire & ~looked
        s = np.flatnonzero(seen)
        if len(s):
            self.possible[s] = False
            self.possible[s, evac_cell[s]] = True
        w = self.possible[allb[:, None], self.p_cell].astype(np.float64)
        if len(s):
            # a sighting: everyone to the evacuee's cell, safe zones weighted by heading
            self.p_cell[s] = evac_cell[s, None]
            ev = self.evacuee_field
            head = np.arctan2(vec[:, ev["sin"]].reshape(-1)[s], vec[:, ev["cos"]].reshape(-1)[s])
            ang = np.arctan2(
                self.vopt_y[self.p_goal[s], evac_cell[s, None]], self.vopt_x[self.p_goal[s], evac_cell[s, None]]
            )
            moving = (
                self.vopt_x[self.p_goal[s], evac_cell[s, None]] ** 2
                + self.vopt_y[self.p_goal[s], evac_cell[s, None]] ** 2
            ) > 0
            w[s] = np.where(moving, np.exp(self.cfg.heading_sharpness * (np.cos(head[:, None] - ang) - 1.0)), 1.0)
        return w

    def _heading_weights(self, vec, s, cells) -> np.ndarray:
        """Goal weights of the particles of tracks ``s`` at ``cells`` from the reported heading."""
        ev = self.evacuee_field
        head = np.arctan2(vec[:, ev["sin"]].reshape(-1)[s], vec[:, ev["cos"]].reshape(-1)[s])
        vx, vy = self.vopt_x[self.p_goal[s], cells], self.vopt_y[self.p_goal[s], cells]
        moving = vx**2 + vy**2 > 0
        return np.where(
            moving, np.exp(self.cfg.heading_sharpness * (np.cos(head[:, None] - np.arctan2(vy, vx)) - 1.0)), 1.0
        )

    def _stale_reports(self, grid, age, seen, evac_cell) -> np.ndarray:
        """(T,) whether each track's report lies outside every field of view whose data is fresh
        (age 0) in this view: a teammate's report, as old as its data; none without ``age``."""
        if age is None:
            return np.zeros_like(seen)
        B, n = grid.shape[0], self.n
        fresh = np.zeros((B, n), dtype=np.bool_)
        for m, kind in enumerate(self.kinds):
            see = self.view_hlr if kind == "hlr" else self.view_llr
            own = grid[:, self.fov_channel[m]].reshape(B, n).astype(np.bool_) & see
            fresh |= own & (age[:, m] <= 0)[:, None]
        fresh = self._per_track(fresh)
        return seen & ~fresh[np.arange(len(seen)), np.where(seen, evac_cell, 0)]

    def _weigh_reports(self, vec, looked, fire, fire_env, seen, evac_cell, stale) -> np.ndarray:
        """The correction under imperfect sensing and links (``ScriptedConfig.cope``): a view
        without a report lowers the belief there by the miss probability, a report moves the share
        of particles that it is true to its cell (spread by the position noise), less for a
        ``stale`` one.  Returns each particle's weight ``(T, P)``."""
        T, P, H, W = self.T, self.P, self.H, self.W
        sc, allb = self.sensing, np.arange(T)
        self.possible &= self.acc_evac[None, :] & ~fire
        p_cell = np.full((T, self.n), sc.p_detect, dtype=np.float64)
        if sc.smoke_factor != 1.0:
            k = int(math.ceil(sc.smoke_radius))
            smoky = _box_sum(fire_env.reshape(-1, H, W).astype(np.float64), k).reshape(-1, self.n) > 0
            p_cell = np.where(self._per_track(smoky), p_cell * sc.smoke_factor, p_cell)
        miss = np.where(looked, 1.0 - p_cell, 1.0)
        w = self.possible[allb[:, None], self.p_cell] * np.take_along_axis(miss, self.p_cell, axis=1)
        s = np.flatnonzero(seen)
        if len(s) == 0:
            return w
        q = sc.p_detect / (sc.p_detect + sc.p_false_alarm) if sc.p_detect + sc.p_false_alarm > 0 else 1.0
        q = np.where(stale[s], q * self.cfg.stale_share, q)
        u = self._uniform(s, 41, 3 * P)
        jump = u[:, :P] < q[:, None]
        cells = np.broadcast_to(evac_cell[s, None], (len(s), P))
        if sc.position_noise > 0:
            z = np.sqrt(-2.0 * np.log(1.0 - u[:, P : 2 * P])) * sc.position_noise
            ang = 2.0 * math.pi * u[:, 2 * P :]
            r = np.clip(np.rint(self.rows[cells] + z * np.cos(ang)), 0, H - 1).astype(np.int64)
            c = np.clip(np.rint(self.cols[cells] + z * np.sin(ang)), 0, W - 1).astype(np.int64)
            cand = r * W + c
            cells = np.where(self.acc_evac[cand], cand, cells)
        self.p_cell[s] = np.where(jump, cells, self.p_cell[s])
        self.possible[s[:, None], cells] = True
        hw = self._heading_weights(vec, s, self.p_cell[s])
        ws = w[s]
        # the jumped share keeps its mass q, the rest 1 - q: each part normalised to its mean
        mj = np.where(jump, hw, 0.0)
        mo = np.where(jump, 0.0, ws)
        nj, no = mj.sum(1, keepdims=True), mo.sum(1, keepdims=True)
        w[s] = np.where(nj > 0, mj / np.maximum(nj, 1e-300), 0.0) * jump.sum(1, keepdims=True) + np.where(
            no > 0, mo / np.maximum(no, 1e-300), 0.0
        ) * (~jump).sum(1, keepdims=True)
        return w

    def _belief(self, cells: np.ndarray) -> np.ndarray:
        """(k, n) share of particles per cell, for k rows of particles."""
        B, n = cells.shape[0], self.n
        flat = (np.arange(B)[:, None] * n + cells).ravel()
        return np.bincount(flat, minlength=B * n).reshape(B, n) / cells.shape[1]

    # ------------------------------------------------------------------
    # acting
    # ------------------------------------------------------------------
    def act(self, obs: dict[str, np.ndarray], first: np.ndarray) -> np.ndarray:
        """Joint (B, D) actions (per rescuer in ``sim.layout`` order: HLR r, theta; LLR r, theta,
        psi), physical units."""
        vec = np.asarray(obs["vector"], dtype=np.float32)
        grid = np.asarray(obs["grid"])
        first = np.asarray(first, dtype=np.bool_).reshape(-1)
        B, H, W, n, N = self.B, self.H, self.W, self.n, self.N
        if vec.shape[0] != B or grid.shape[0] != B or first.shape[0] != B:
            raise ValueError(f"scripted team was built for {B} envs, got a batch of {vec.shape[0]}")
        f = np.flatnonzero(first)
        if len(f):
            self.reset(f)
            self.key[self._tracks(f)] = self._track_keys(self._episode_key(vec[f], grid[f]))
        self.t[~self._per_track(first)] += 1
        age = obs.get("age") if self.cope else None
        self._update_belief(vec, grid, first, None if age is None else np.asarray(age))
        allb = np.arange(B)
        resc_rows, resc_cols = vec[:, self.rescuer_rows], vec[:, self.rescuer_cols]
        pos = (np.rint(resc_rows * (H - 1)) * W + np.rint(resc_cols * (W - 1))).astype(np.int64)  # (B, M)
        # one-step-ahead belief (the rescuers move, then the evacuees do)
        self.n_cell, self.n_herd, self.n_panic = self._propagate(
            self.p_cell, self.p_goal, self.p_herd, self.p_panic, self._fire, self._fire_near, np.arange(self.T), 1
        )
        pred_t = self._belief(self.n_cell)  # (B * N, n)
        seen_t, cell_t = self._sighting(vec)
        seen, evac_cell = seen_t.reshape(B, N), cell_t.reshape(B, N)
        active, free = self._account(seen, evac_cell, pos)
        pred = (pred_t.reshape(B, N, n) * active[:, :, None]).sum(1)  # expected evacuees per cell
        out = np.zeros((B, self.action_size), dtype=np.float64)
        goals = np.zeros((B, len(self.kinds)), dtype=np.int64)

        # ---------------- HLRs: cover the most belief they can see, one after the other ----------------
        rem = pred
        for j, m in enumerate(self.hlr_ids):
            hlr_cell = pos[:, m]
            vis = (rem * self.view_hlr).reshape(B, H, W)
            S = _box_sum(vis, self.hlr_fov).reshape(B, n)
            cheb = np.maximum(
                np.abs(self.rows[None, :] - (hlr_cell // W)[:, None]),
                np.abs(self.cols[None, :] - (hlr_cell % W)[:, None]),
            )
            score = S * self.cfg.hlr_discount ** np.ceil(cheb / max(self.hlr_speed, 1))
            best = np.where(score.max(1) > 0, score.argmax(1), hlr_cell)  # no belief left: hover
            prev = self.hlr_target[:, j]
            keep = (prev >= 0) & (score[allb, np.maximum(prev, 0)] >= self.cfg.hlr_keep * score[allb, best])
            hlr_goal = np.where(keep, prev, best)
            self.hlr_target[:, j] = hlr_goal
            goals[:, m] = hlr_goal
            out[:, self.act_r[m]], out[:, self.act_theta[m]] = self._polar(hlr_cell, hlr_goal, self.R_hlr)
            if j + 1 < len(self.hlr_ids):
                # the next HLR searches what this one's view at its target leaves
                rem = rem * (self._cheb(hlr_goal) > self.hlr_fov)
        if self.llr_ids:
            self._act_llrs(pos, pred, pred_t, seen, evac_cell, active, free, goals, out)
        self.last_goals = goals
        return np.clip(out, self.low, self.high).astype(np.float32)

    def _cheb(self, cells: np.ndarray) -> np.ndarray:
        """(k, n) Chebyshev distance of every cell from ``cells`` (k,)."""
        W = self.W
        return np.maximum(
            np.abs(self.rows[None, :] - (cells // W)[:, None]), np.abs(self.cols[None, :] - (cells % W)[:, None])
        )

    def _track_keys(self, env_keys: np.ndarray) -> np.ndarray:
        """Each track's random key from its env's: evacuee 0 keeps the env's key (the one-evacuee
        team's), evacuee e > 0 a hash of it and e."""
        keys = np.repeat(env_keys, self.N)
        if self.N > 1:
            e = np.tile(np.arange(self.N, dtype=np.uint64), len(env_keys))
            keys = np.where(e == 0, keys, _mix(keys ^ _mix(e * _GOLD)))
        return keys

    def _account(self, seen: np.ndarray, evac_cell: np.ndarray, pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Which evacuees the team still has to find and which LLRs are free, from what it saw.
        An evacuee seen within capture range of an LLR that escorts nobody has been intercepted
        (``rescued``; a busy LLR intercepts nobody) and that LLR escorts it, until that evacuee is out
        of sight (safe or dead: a guided evacuee walks with its escort, in its view).  Returns
        ``active`` (B, N), the evacuees still to find, and ``free`` (B, LLRs), the LLRs whose
        actions count; where every evacuee is accounted for, all of them count as active and
        every LLR as free (the team keeps to its beliefs: with one evacuee, what it always did)."""
        B, N, L = self.B, self.N, len(self.llr_ids)
        if L:
            llr_cell = np.ascontiguousarray(pos[:, self.llr_ids])
            near = np.zeros((B, N, L), dtype=np.bool_)
            sighted_captures(seen, evac_cell, llr_cell, self.W, self.capture_radius, near)
            escorted = self.escort >= 0
            gone = escorted & ~seen[np.arange(B)[:, None], np.maximum(self.escort, 0)]
            self.escort[gone] = -1  # its evacuee is safe or dead
            # a busy LLR intercepts nobody (the core's escort rule): an evacuee counts as rescued only
            # when a free LLR, which then escorts it, is in range
            new = near.any(2) & ~self.rescued
            for b, e in zip(*np.nonzero(new), strict=True):
                for j in np.flatnonzero(near[b, e] & (self.escort[b] < 0)):
                    self.escort[b, j] = e
                    self.rescued[b, e] = True
                    break
        active = ~self.rescued
        none = ~active.any(1)
        active[none] = True
        free = self.escort < 0
        free[none] = True
        return active, free

    def _act_llrs(self, pos, pred, pred_t, seen, evac_cell, active, free, goals, out) -> None:
        """The LLRs' actions into ``out`` and their goals into ``goals``: free LLRs are matched to
        the evacuees worth chasing (:func:`greedy_assign` on path length to the sighting or the
        belief's mode: seen now, or the belief concentrated just after a sighting), reassigned
        every step; each strikes at its evacuee's cell within one move or intercepts it
        (:meth:`_chase`); the others search, one after the other, each leaving the belief
        around its target to the next (:meth:`_search`); an escorting LLR holds."""
        B, n, N = self.B, self.n, self.N
        allb = np.arange(B)
        llr_cell = pos[:, self.llr_ids]  # (B, L)
        passable, llr_dist = self._llr_fields(llr_cell)
        # chase: an evacuee in view, or its belief concentrated (a sighting just before)
        conc = _box_sum(pred_t.reshape(-1, self.H, self.W), 1).reshape(B, N, n).max(2)
        open_track = (seen | (conc >= self.cfg.chase_mass)) & active
        aim = np.where(seen, evac_cell, pred_t.reshape(B, N, n).argmax(2))  # (B, N)
        cost = llr_dist[allb[:, None, None], np.arange(len(self.llr_ids))[None, :, None], aim[:, None, :]]  # (B, L, N)
        chase_of = np.empty(llr_cell.shape, dtype=np.int64)
        greedy_assign(np.ascontiguousarray(cost), np.ascontiguousarray(free), np.ascontiguousarray(open_track),
                      chase_of)  # fmt: skip
        llr_goal, mode = self._chase(chase_of, llr_cell, llr_dist, seen, evac_cell)
        # search: the belief of the evacuees nobody chases
        chased = np.zeros((B, N), dtype=np.bool_)
        cb, cj = np.nonzero(chase_of >= 0)
        chased[cb, chase_of[cb, cj]] = True
        mass = pred if not chased.any() else (pred_t.reshape(B, N, n) * (active & ~chased)[:, :, None]).sum(1)
        self._search(mass, free & (chase_of < 0), llr_cell, llr_dist, llr_goal)
        escorting = ~free
        self.llr_target[escorting] = -1
        mode[escorting] = 3
        self.last_llr_mode = mode
        for j, m in enumerate(self.llr_ids):
            goals[:, m] = llr_goal[:, j]
            e = chase_of[:, j]
            face = (e >= 0) & seen[allb, np.maximum(e, 0)]
            target = np.where(face, evac_cell[allb, np.maximum(e, 0)], -1)
            self._llr_action(j, llr_cell[:, j], llr_goal[:, j], llr_dist[:, j], passable[:, j], pred, target, out)

    def _llr_fields(self, llr_cell: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Each LLR's cells (its accessible cells without the seen fire, its own cell always)
        ``(B, L, n)`` and its distance field from its cell over them ``(B, L, n)``."""
        B, H, W, n = self.B, self.H, self.W, self.n
        L = llr_cell.shape[1]
        allb = np.arange(B)
        base = self.acc_llr[None, :] & ~self._fire_env
        passable = np.repeat(base[:, None, :], L, axis=1)  # (B, L, n)
        llr_dist = np.empty((B, L, n))
        for j in range(L):
            passable[allb, j, llr_cell[:, j]] = True  # its own cell, even if it caught fire
            for b in range(B):
                distance_field(passable[b, j], H, W, llr_cell[b, j] // W, llr_cell[b, j] % W, llr_dist[b, j],
                               self._heap_keys, self._heap_vals)  # fmt: skip
        return passable, llr_dist

    def _chase(self, chase_of, llr_cell, llr_dist, seen, evac_cell) -> tuple[np.ndarray, np.ndarray]:
        """Goals ``(B, L)`` of the LLRs chasing an evacuee (``chase_of >= 0``; the others keep their
        cell): its predicted cell (:meth:`_intercept`), or its cell when it is seen and within one
        move; and every LLR's mode (0 search, 1 chase, 2 strike)."""
        N = self.N
        llr_goal = llr_cell.copy()
        mode = np.zeros(llr_cell.shape, dtype=np.int8)
        cb, cj = np.nonzero(chase_of >= 0)
        if len(cb):
            ce = chase_of[cb, cj]
            llr_goal[cb, cj] = self._intercept(cb * N + ce, llr_dist[cb, cj], llr_cell[cb, cj])
            self.llr_target[cb, cj] = -1
            mode[cb, cj] = 1
            strike = seen[cb, ce] & (
                llr_dist[cb, cj, evac_cell[cb, ce]] <= self.llr_speed * math.sqrt(2.0) + self.cfg.strike_slack
            )
            llr_goal[cb[strike], cj[strike]] = evac_cell[cb[strike], ce[strike]]
            mode[cb[strike], cj[strike]] = 2
        return llr_goal, mode

    def _search(self, mass, searching, llr_cell, llr_dist, llr_goal) -> None:
        """Goals of the searching LLRs (``searching``, (B, L)) into ``llr_goal``, one after the other:
        the reachable cell with the most belief ``mass`` nearby, extra weight on cells the HLR cannot
        see, discounted by path length; an LLR keeps its target while it scores well, and leaves
        the mass around its target to the next."""
        B, H, W, n = self.B, self.H, self.W, self.n
        allb = np.arange(B)
        L = llr_cell.shape[1]
        wgt = mass * (1.0 + self.cfg.hidden_bonus * ~self.view_hlr)
        for j in range(L):
            search = searching[:, j]
            if not search.any():
                continue
            V = _box_sum(wgt.reshape(B, H, W), self.cfg.llr_search_radius).reshape(B, n)
            reach = np.isfinite(llr_dist[:, j])
            lscore = np.where(reach, V * self.cfg.llr_discount ** (llr_dist[:, j] / self.llr_speed), -1.0)
            lbest = np.where(lscore.max(1) > 0, lscore.argmax(1), llr_cell[:, j])
            lprev = self.llr_target[:, j]
            lkeep = (lprev >= 0) & (lscore[allb, np.maximum(lprev, 0)] >= self.cfg.llr_keep * lscore[allb, lbest])
            g = np.where(lkeep, lprev, lbest)
            llr_goal[search, j] = g[search]
            self.llr_target[search, j] = g[search]
            if j + 1 < L:
                # the next LLR searches what this one's target leaves
                wgt = np.where(search[:, None] & (self._cheb(g) <= self.cfg.llr_search_radius), 0.0, wgt)

    def _llr_action(self, j, cell, goal, dist, passable, pred, target, out) -> None:
        """The j-th LLR's polar action toward ``goal`` and its camera heading into ``out``: it faces
        its direction of travel, at rest the direction where its camera covers the most belief
        ``pred``, and the evacuee it chases where it sees it (``target``, -1 where not)."""
        H, W = self.H, self.W
        m = self.llr_ids[j]
        c = np.ascontiguousarray
        way, nxt = self._llr_waypoints(c(cell), c(goal), c(dist), c(passable))
        out[:, self.act_r[m]], out[:, self.act_theta[m]] = self._polar(cell, way, self.R_llr)
        psi = self._angle(nxt, goal)
        travel = nxt != cell
        psi = np.where(travel, self._angle(cell, nxt), psi)
        rest = goal == nxt
        if rest.any():
            r = np.flatnonzero(rest)
            q = self._cone_q
            padded = np.pad(pred[r].reshape(-1, H, W), ((0, 0), (q, q), (q, q)))
            win = padded[
                np.arange(len(r))[:, None],
                (nxt[r] // W)[:, None] + q + self._win_dr,
                (nxt[r] % W)[:, None] + q + self._win_dc,
            ]  # (k, window)
            cone_mass = (self.cone[nxt[r]] * win[:, None, :]).sum(-1)
            psi[r] = self.headings[cone_mass.argmax(1)]
        face = target >= 0
        psi = np.where(face & (target != nxt), self._angle(nxt, np.maximum(target, 0)), psi)
        out[:, self.act_psi[j]] = psi

    def replay_extras(self, b: int) -> dict:
        """What the team believed and intended in env ``b`` at its last :meth:`act` (for replays,
        :mod:`fireevac.render.replay`): ``belief``, the share of its particles on each cell (flat,
        after this step's observation; with N evacuees, the mean of their beliefs); ``particles``
        (per evacuee); the cells the first HLR and the first LLR headed for (``hlr_goal``,
        ``llr_goal``, flat, -1 for a team without one) and that LLR's mode (:data:`LLR_MODES`).
        A team other than the default one HLR, one LLR and one evacuee adds ``goals`` (every
        rescuer's, team order) and ``llr_modes`` (every LLR's)."""
        tr = self._tracks(np.array([b]))
        belief = np.bincount(self.p_cell[tr].ravel(), minlength=self.n) / (self.P * self.N)
        h, ll = self.hlr_ids, self.llr_ids
        extras = {
            "belief": belief,
            "particles": int(self.P),
            "hlr_goal": int(self.last_goals[b, h[0]]) if h else -1,
            "llr_goal": int(self.last_goals[b, ll[0]]) if ll else -1,
            "llr_mode": self.LLR_MODES[int(self.last_llr_mode[b, 0])] if ll else "none",
        }
        if self.kinds != ("hlr", "llr") or self.N != 1:
            extras["goals"] = [int(g) for g in self.last_goals[b]]
            extras["llr_modes"] = [self.LLR_MODES[int(k)] for k in self.last_llr_mode[b]]
        return extras

    def _intercept(self, idx: np.ndarray, llr_dist: np.ndarray, llr_cell: np.ndarray) -> np.ndarray:
        """LLR targets for tracks ``idx`` (each with its LLR's distance field and cell): the most
        likely evacuee cell k steps ahead, for the smallest k at which the LLR can be there first."""
        H, W, n = self.H, self.W, self.n
        sub = slice(None, None, max(1, self.P // self.cfg.lookahead_particles))
        c, h, p = self.n_cell[idx, sub], self.n_herd[idx, sub], self.n_panic[idx, sub]
        g = self.p_goal[idx, sub]
        fire, near = self._fire[idx], self._fire_near[idx]
        reach = np.isfinite(llr_dist)
        rows = np.arange(len(idx))
        target = np.full(len(idx), -1, dtype=np.int64)
        last = target.copy()
        for k in range(1, self.cfg.lookahead + 1):
            if k > 1:
                c, h, p = self._propagate(c, g, h, p, fire, near, idx, 100 + k)
            bk = self._belief(c)
            score = np.where(reach, bk, 0.0)
            mode = score.argmax(1)
            valid = score[rows, mode] > 0
            if not valid.all():
                # the evacuee is likely where the LLR cannot go: the reachable
                # cell with the most belief around it
                v = np.flatnonzero(~valid)
                sm = np.where(reach[v], _box_sum(bk[v].reshape(-1, H, W), 1).reshape(-1, n), 0.0)
                mode[v] = sm.argmax(1)
                valid[v] = sm[np.arange(len(v)), mode[v]] > 0
            last = np.where(valid, mode, last)
            ok = valid & (target < 0) & (llr_dist[rows, mode] <= k * self.llr_speed + 1e-6)
            target = np.where(ok, mode, target)
            if (target >= 0).all():
                break
        target = np.where(target < 0, last, target)
        # nothing reachable near the belief: stay put
        return np.where(target < 0, llr_cell, target)

    def _llr_waypoints(self, llr_cell, llr_goal, llr_dist, passable):
        """Farthest cell within R on a shortest LLR path to the target, and
        the cell the LLR reaches this step (:func:`llr_waypoints`)."""
        way, nxt = np.empty_like(llr_cell), np.empty_like(llr_cell)
        llr_waypoints(passable, llr_dist, llr_cell, llr_goal, self.H, self.W, self.llr_speed, self.R_llr, way, nxt)
        return way, nxt

    def _angle(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Direction from cell a to cell b (x = col east, y = -row north)."""
        W = self.W
        return np.arctan2(-(b // W - a // W), (b % W - a % W)).astype(np.float64)

    def _polar(self, a: np.ndarray, b: np.ndarray, R: float) -> tuple[np.ndarray, np.ndarray]:
        """(r, theta) aiming from cell a at cell b, or at distance R toward it."""
        W = self.W
        dx = (b % W - a % W).astype(np.float64)
        dy = -(b // W - a // W).astype(np.float64)
        return np.minimum(np.hypot(dx, dy), R), np.arctan2(dy, dx)
