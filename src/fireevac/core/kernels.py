"""Numba kernels of the batched simulation core: the rules of one step.

Every rule of the model is written once, here or in the leaf modules it
imports (``grid``: shortest paths; ``vision``: line of sight; ``rng``: random
streams; ``fire``: fire spread; ``outcome``: the outcome rule; ``evacuee``:
the self-evacuating evacuee's decision).  ``sim.py`` owns the arrays and calls
:func:`reset_kernel`, :func:`step_kernel` and :func:`write_obs`.  Kernels take the structured arguments of ``state.py``:
``S`` (:class:`~fireevac.core.state.State`), ``P``
(:class:`~fireevac.core.state.Params`), ``T``
(:class:`~fireevac.core.state.Tables`) and ``w`` (:data:`WORK_TYPE`, the
scratch buffers of one thread), all four Numba structs passed by reference.

A step of env ``b`` is a short sequence of named phases:

1. :func:`move_rescuers`: each rescuer follows its A* path; an LLR that passes
   a self-evacuating evacuee intercepts it (:func:`intercept`);
2. :func:`move_evacuees`: each evacuee perceives, updates its panic and moves
   one cell (:func:`self_evacuation_move` or :func:`guided_move`), an escort
   moves with its evacuee, and an evacuee that steps next to an LLR is
   intercepted;
3. the fire model spreads the fire (outside the kernels, ``fireevac.core.fire``);
4. :func:`casualties`, then :func:`observe` (fields of view, sightings, the
   shared fire map, the hazard clock), :func:`reward` and :func:`terminate`.

The self-evacuating evacuee's decision (panic, freezing, the mix of v_opt and the herd, the
move) is :func:`fireevac.core.evacuee.evacuee_step`, a pure function of its inputs: the kernels
feed it the truth (:func:`self_evacuation_move`), and the scripted team's belief runs the very
same function on what it knows.

Grids are flattened: cell ``(r, c)`` is index ``r * W + c``.  Angles use
``x = col`` (east) and ``y = -row`` (north), counter-clockwise.
"""

from __future__ import annotations

import math
import platform
from types import SimpleNamespace

import numba
import numpy as np
from llvmlite import ir as llvmir
from numba import njit, prange
from numba.core import cgutils
from numba.core import types as nbtypes
from numba.experimental import structref
from numba.extending import intrinsic

from fireevac.core.evacuee import Perception, evacuee_step, exit_distance_factor, herd_turn
from fireevac.core.layout import (
    EVACUEE_COL,
    EVACUEE_COS,
    EVACUEE_ROW,
    EVACUEE_SIN,
    EVACUEE_VISIBLE,
    RESCUER_COL,
    RESCUER_COS,
    RESCUER_ROW,
    RESCUER_SIN,
)
from fireevac.core.outcome import CASUALTY, GUIDED, RUNNING, SAFE, SELF, outcome_code
from fireevac.core.rng import STREAM_EVACUEE, STREAM_FIRE, STREAM_SCENARIO, derive_seed, rand_int, rand_normal, rand_u01
from fireevac.core.state import FIELD_JOINT, FIELD_OWN, FIELD_TRUE, KIND_HLR, KIND_LLR, Struct
from fireevac.core.vision import los_fov, square_fov
from fireevac.world.grid import (
    DANG,
    DC,
    DCOST,
    DR,
    INF,
    astar,
    descend,
    distance_field,
    field_is_exact,
    nearest_passable,
)


@structref.register
class WorkStruct(Struct):
    """Numba type of the scratch buffers of one thread (:func:`make_work`)."""


_BOOLS, _FLOATS, _INTS, _INT8S = nbtypes.boolean[::1], nbtypes.float64[::1], nbtypes.int64[::1], nbtypes.int8[::1]
WORK_TYPE = WorkStruct(
    [
        ("pass_llr", _BOOLS),  # (cells,) the LLR's cells without the fire, this step
        ("pass_known", _BOOLS),  # (cells,) the evacuee's cells without the fire it knows of
        ("pass_true", _BOOLS),  # (cells,) the evacuee's cells without the true fire
        ("joint", _BOOLS),  # (cells,) cells both the evacuee and the LLR may use, without fire
        ("sight", _BOOLS),  # (cells,) the evacuee's field of view (False outside the box sight_box)
        ("sight_box", _INTS),  # (4,) rows r0..r1-1, cols c0..c1-1 of the last field of view (all it may hold)
        ("extra_env", _INTS),  # (1,) the env whose guide's fire margin ``extra`` holds this step (-1: none)
        ("astar_g", _FLOATS),  # A* cost, parent, generation stamps (nothing is cleared between searches)
        ("astar_parent", _INTS),
        ("astar_stamp", _INTS),
        ("astar_closed", _INTS),
        ("astar_gen", _INTS),
        ("heap_keys", _FLOATS),  # binary heap of Dijkstra and A*
        ("heap_vals", _INTS),
        ("path", nbtypes.int64[:, ::1]),  # (cells + 1, 2) cells of an A* path
        ("snap_pos", nbtypes.int64[:, ::1]),  # (N, ...) the evacuees before they move: they update synchronously
        ("snap_vel", nbtypes.float64[:, ::1]),
        ("snap_heading", _FLOATS),
        ("snap_panic", _FLOATS),
        ("snap_mode", _INT8S),
        ("moved", _INTS),  # (M,) cells each rescuer moved this step
        ("extra", _FLOATS),  # (cells,) extra path cost of cells next to fire (the guide's fire margin)
        ("clock", _INTS),  # (1,) cycles spent on the evacuees' path fields (the benchmark's profile)
        ("fresh", _INTS),  # (N,) the field each evacuee computed anew this step (FIELD_*), 0: none (shared_field)
    ]
)
"""Fields of the scratch buffers of one thread."""
# under NUMBA_DISABLE_JIT the kernels run as Python: the buffers are a plain namespace
_new_work = (lambda _type: SimpleNamespace()) if numba.config.DISABLE_JIT else structref.new


@njit(cache=True)
def make_work(n, M, N):
    """Scratch buffers (:data:`WORK_TYPE`) for maps of ``n`` cells, M rescuers and N evacuees."""
    w = _new_work(WORK_TYPE)
    # written before they are read: left uninitialised
    w.pass_llr = np.empty(n, dtype=np.bool_)
    w.pass_known = np.empty(n, dtype=np.bool_)
    w.pass_true = np.empty(n, dtype=np.bool_)
    w.joint = np.empty(n, dtype=np.bool_)
    w.sight = np.zeros(n, dtype=np.bool_)  # cleared once: perceive then clears only the box it used
    w.sight_box = np.zeros(4, dtype=np.int64)
    w.extra_env = np.full(1, -1, dtype=np.int64)
    w.astar_g = np.empty(n, dtype=np.float64)
    w.astar_parent = np.empty(n, dtype=np.int64)
    w.astar_stamp = np.zeros(n, dtype=np.int64)  # generation stamps start below the first generation
    w.astar_closed = np.zeros(n, dtype=np.int64)
    w.astar_gen = np.zeros(1, dtype=np.int64)
    w.heap_keys = np.empty(8 * n + 8, dtype=np.float64)
    w.heap_vals = np.empty(8 * n + 8, dtype=np.int64)
    w.path = np.empty((n + 1, 2), dtype=np.int64)
    w.snap_pos = np.empty((N, 2), dtype=np.int64)
    w.snap_vel = np.empty((N, 2), dtype=np.float64)
    w.snap_heading = np.empty(N, dtype=np.float64)
    w.snap_panic = np.empty(N, dtype=np.float64)
    w.snap_mode = np.empty(N, dtype=np.int8)
    w.moved = np.zeros(M, dtype=np.int64)
    w.extra = np.empty(n, dtype=np.float64)
    w.clock = np.zeros(1, dtype=np.int64)
    w.fresh = np.zeros(N, dtype=np.int64)
    return w


@intrinsic
def _read_cycle_counter(typingctx):
    """LLVM's ``readcyclecounter`` (the time-stamp counter on x86-64)."""

    def codegen(context, builder, signature, args):
        fnty = llvmir.FunctionType(llvmir.IntType(64), [])
        return builder.call(cgutils.get_or_insert_function(builder.module, fnty, "llvm.readcyclecounter"), [])

    return nbtypes.int64(), codegen


@njit(cache=True, inline="always")
def _no_cycle_counter():
    """0: no cycle counter on this platform (or without the JIT)."""
    return 0


cycles = (
    _read_cycle_counter
    if platform.machine() in ("x86_64", "AMD64") and not numba.config.DISABLE_JIT
    else (_no_cycle_counter)
)
"""A cycle counter for profiles (``benchmarks/bench_env.py --scale``): its differences count the
CPU's time-stamp ticks on x86-64, and are 0 elsewhere and without the JIT.  Reading it costs a few
nanoseconds, so the core reads it around the evacuees' path fields (``WORK_TYPE.clock``) always."""


# ----------------------------------------------------------------------------
# small rules
# ----------------------------------------------------------------------------
@njit(cache=True, inline="always")
def captures(r, c, er, ec, radius):
    """Does an LLR in (r, c) intercept an evacuee in (er, ec)?  Same cell, or
    closer than ``r_capture`` (spec section 3)."""
    return (r == er and c == ec) or (r - er) ** 2 + (c - ec) ** 2 < radius * radius


@njit(cache=True, inline="always")
def llr_free(S, b, m):
    """Is rescuer m of env b free to intercept, i.e. escorting nobody?  An LLR escorts one
    evacuee at a time; it is free again once that evacuee is safe or dead (:func:`casualties`)."""
    return S.resc_escort[b, m] < 0


@njit(cache=True)
def intercept(S, b, e, m, step):
    """Evacuee e of env b is intercepted by the free LLR m at ``step``: it is guided
    from now on, and LLR m escorts it (and is busy until it is safe or dead)."""
    S.captured[b, e] = True
    S.mode[b, e] = GUIDED
    S.intercepted[b, e] = True
    S.capture_step[b, e] = step
    S.resc_escort[b, m] = e


@njit(cache=True)
def nearest_llr_distance(S, T, b, e):
    """Euclidean distance from evacuee e to the nearest LLR (inf without one)."""
    best = INF
    for m in range(T.kinds.shape[0]):
        if T.kinds[m] == KIND_LLR:
            dr = S.resc_pos[b, m, 0] - S.evac_pos[b, e, 0]
            dc = S.resc_pos[b, m, 1] - S.evac_pos[b, e, 1]
            best = min(best, math.sqrt(dr**2 + dc**2))
    return best


@njit(cache=True)
def polar_target(r0, c0, radius, theta, max_radius, H, W):
    """The cell a polar action (radius, theta) aims at from (r0, c0), clipped to the map."""
    rad = min(max(radius, 0.0), max_radius)
    tr = int(math.floor(r0 - rad * math.sin(theta) + 0.5))
    tc = int(math.floor(c0 + rad * math.cos(theta) + 0.5))
    return min(max(tr, 0), H - 1), min(max(tc, 0), W - 1)


@njit(cache=True)
def update_field(S, w, b, e, field, passable, H, W, stamp_now):
    """Keep evacuee e's distance field to its safe zone exact for the mask
    ``passable`` (``field`` names the mask; ``stamp_now`` changes whenever the
    mask may have lost cells)."""
    r, c = S.evac_pos[b, e, 0], S.evac_pos[b, e, 1]
    gr, gc = S.goal[b, e, 0], S.goal[b, e, 1]
    dist = S.evac_dist[b, e]
    if S.field_mode[b, e] != field:
        shared_field(S, w, b, e, field, passable, None, H, W)
        S.field_mode[b, e] = field
        S.field_stamp[b, e] = stamp_now
    elif S.field_stamp[b, e] != stamp_now:
        # The check proves dist exact only along the descent from (r, c): keep
        # the old stamp so that the next step, from another cell, checks again.
        if not field_is_exact(passable, H, W, dist, r, c, gr, gc):
            shared_field(S, w, b, e, field, passable, None, H, W)
            S.field_stamp[b, e] = stamp_now


@njit(cache=True)
def shared_field(S, w, b, e, field, passable, extra, H, W):
    """Compute evacuee e's distance field to its safe zone anew over ``passable`` (with the
    guide's ``extra`` costs, unless None), or copy it from an evacuee of the same env that
    computed the same field this step: one with the same safe zone and the same ``field``, and for
    ``FIELD_OWN`` the same known fire (the mask is then the same, so the copy is bit for bit the
    field it would compute).  ``w.fresh`` records who computed what this step."""
    gr, gc = S.goal[b, e, 0], S.goal[b, e, 1]
    dist = S.evac_dist[b, e]
    for o in range(S.evac_pos.shape[1]):
        if o == e or w.fresh[o] != field or S.goal[b, o, 0] != gr or S.goal[b, o, 1] != gc:
            continue
        if field == FIELD_OWN and not same_knowledge(S, b, e, o):
            continue
        dist[:] = S.evac_dist[b, o]
        w.fresh[e] = field
        return
    distance_field(passable, H, W, gr, gc, dist, w.heap_keys, w.heap_vals, extra)
    w.fresh[e] = field


@njit(cache=True)
def same_knowledge(S, b, e, o):
    """Do evacuees e and o of env b know of the same burning cells?"""
    if S.known_count[b, e] != S.known_count[b, o]:
        return False
    a, z = S.known_fire[b, e], S.known_fire[b, o]
    for i in range(a.shape[0]):
        if a[i] != z[i]:
            return False
    return True


# ----------------------------------------------------------------------------
# step part 1: rescuers move (kernel phase 0)
# ----------------------------------------------------------------------------
@njit(cache=True)
def llr_cells(acc_llr, burning, out):
    """``out``: the cells an LLR may enter this step, its accessible cells without the fire."""
    for i in range(acc_llr.shape[0]):
        out[i] = acc_llr[i] > burning[i]  # "and not", without a branch


@njit(cache=True)
def rescuer_target(S, P, T, actions, b, m):
    """The cell rescuer m of env b heads for this step: the polar action's cell, or its
    evacuee's cell for an escort left behind; (-1, -1) for an escort standing on its evacuee
    (it waits to move with it)."""
    H, W = T.terrain.shape
    escorted = S.resc_escort[b, m]
    r0, c0 = S.resc_pos[b, m, 0], S.resc_pos[b, m, 1]
    if escorted >= 0:
        if r0 == S.evac_pos[b, escorted, 0] and c0 == S.evac_pos[b, escorted, 1]:
            return -1, -1
        # left behind (its evacuee crossed cells it cannot use): catch up at its speed
        return S.evac_pos[b, escorted, 0], S.evac_pos[b, escorted, 1]
    if T.kinds[m] == KIND_HLR:
        return polar_target(r0, c0, actions[b, m, 0], actions[b, m, 1], P.hlr_action_radius, H, W)
    return polar_target(r0, c0, actions[b, m, 0], actions[b, m, 1], P.llr_action_radius, H, W)


@njit(cache=True)
def rescuer_path(passable, T, w, r0, c0, tr, tc):
    """The A* path of a rescuer at (r0, c0) over ``passable`` toward (tr, tc), or toward the
    nearest cell it may enter if it may not enter that one: the cells after its own are
    ``w.path[:n]``.  Returns n and the cell it aims at."""
    H, W = T.terrain.shape
    if not passable[tr * W + tc]:
        tr, tc = nearest_passable(passable, H, W, tr, tc, T.ring_dr, T.ring_dc)
        if tr < 0:
            tr, tc = r0, c0
    w.astar_gen[0] += 1
    plen = astar(
        passable, H, W, r0, c0, tr, tc, w.astar_g, w.astar_parent, w.astar_stamp, w.astar_closed,
        w.astar_gen[0], w.heap_keys, w.heap_vals, w.path,
    )  # fmt: skip
    return plen, tr, tc


@njit(cache=True)
def move_rescuers(S, P, T, w, actions, b):
    """Every rescuer of env b moves up to its speed along an A* path to its
    target (:func:`rescuer_target`).  An escort standing on its evacuee waits
    to move with it."""
    N = S.evac_pos.shape[1]
    for e in range(N):
        S.captured[b, e] = False
    llr_cells(T.acc_llr, S.burning[b], w.pass_llr)
    for m in range(T.kinds.shape[0]):
        w.moved[m] = 0
        tr, tc = rescuer_target(S, P, T, actions, b, m)
        if tr < 0:
            continue
        move_rescuer(S, P, T, w, actions, b, m, tr, tc, S.resc_escort[b, m])


@njit(cache=True)
def move_rescuer(S, P, T, w, actions, b, m, tr, tc, escorted):
    """Rescuer m of env b moves toward (tr, tc) along :func:`rescuer_path`.  A free
    LLR intercepts the first self-evacuating evacuee on its way, its start cell
    included (then it escorts it and intercepts nobody else); it turns its camera
    to the action's psi unless it was escorting (``escorted >= 0``) at the start."""
    N = S.evac_pos.shape[1]
    hlr = T.kinds[m] == KIND_HLR
    passable = T.acc_hlr if hlr else w.pass_llr  # the HLR flies over fire
    r0, c0 = S.resc_pos[b, m, 0], S.resc_pos[b, m, 1]
    plen, _, _ = rescuer_path(passable, T, w, r0, c0, tr, tc)
    steps = min(plen, P.hlr_speed if hlr else P.llr_speed)
    w.moved[m] = steps
    r, c = r0, c0
    for s in range(-1, steps):
        # s = -1: the cell it starts from (an LLR sitting on the evacuee)
        if s >= 0:
            r, c = w.path[s, 0], w.path[s, 1]
        if not hlr:
            for e in range(N):
                if not llr_free(S, b, m):
                    break
                if S.mode[b, e] == SELF and captures(r, c, S.evac_pos[b, e, 0], S.evac_pos[b, e, 1], P.capture_radius):
                    intercept(S, b, e, m, S.t[b] + 1)
    if steps > 0 and hlr:
        S.resc_heading[b, m] = math.atan2(-(r - r0), c - c0)
    if not hlr and escorted < 0:
        S.resc_heading[b, m] = actions[b, m, 2]
    S.resc_pos[b, m, 0] = r
    S.resc_pos[b, m, 1] = c


@njit(cache=True)
def plan_paths(b, actions, S, P, T, paths, lengths, targets):
    """The paths the rescuers of env b will follow in the coming step with ``actions``, as
    :func:`move_rescuers` computes them, moving nobody: rescuer m's whole A* path (of which it
    moves up to its speed) is ``paths[m, :lengths[m]]`` (flat cells after its own), the cell it
    aims at ``targets[m]`` (-1 for an escort waiting on its evacuee, with an empty path)."""
    H, W = T.terrain.shape
    w = make_work(H * W, T.kinds.shape[0], S.evac_pos.shape[1])
    llr_cells(T.acc_llr, S.burning[b], w.pass_llr)
    for m in range(T.kinds.shape[0]):
        lengths[m], targets[m] = 0, -1
        tr, tc = rescuer_target(S, P, T, actions, b, m)
        if tr < 0:
            continue
        passable = T.acc_hlr if T.kinds[m] == KIND_HLR else w.pass_llr
        plen, ar, ac = rescuer_path(passable, T, w, S.resc_pos[b, m, 0], S.resc_pos[b, m, 1], tr, tc)
        for j in range(plen):
            paths[m, j] = w.path[j, 0] * W + w.path[j, 1]
        lengths[m], targets[m] = plen, ar * W + ac


# ----------------------------------------------------------------------------
# step part 2: evacuees move (kernel phase 0)
# ----------------------------------------------------------------------------
@njit(cache=True)
def move_evacuees(S, P, T, w, b):
    """Every evacuee of env b moves one cell or stays (spec section 3).  They
    update synchronously: neighbours are read from a snapshot (only a cell
    capacity's occupancy is read live, in index order: :func:`cell_full`).  Each draws
    the same three normals (and, with panic-driven freezing on, one uniform)
    every step whatever its mode, so that the streams stay aligned across
    conditions (common random numbers)."""
    H, W = T.terrain.shape
    N = S.evac_pos.shape[1]
    acc_evac, burning, pass_true = T.acc_evac, S.burning[b], w.pass_true
    for i in range(H * W):
        pass_true[i] = acc_evac[i] > burning[i]
    w.fresh[:] = 0  # no field computed for env b yet (shared_field)
    for e in range(N):
        w.snap_pos[e, 0], w.snap_pos[e, 1] = S.evac_pos[b, e, 0], S.evac_pos[b, e, 1]
        w.snap_vel[e, 0], w.snap_vel[e, 1] = S.evac_vel[b, e, 0], S.evac_vel[b, e, 1]
        w.snap_heading[e], w.snap_panic[e], w.snap_mode[e] = S.evac_heading[b, e], S.panic[b, e], S.mode[b, e]
    for e in range(N):
        z2 = rand_normal(S.rng_evac, b)
        z4 = rand_normal(S.rng_evac, b)
        z_turn = rand_normal(S.rng_evac, b)
        S.herd_angle[b, e] = herd_turn(P.evacuee, S.herd_angle[b, e], z_turn)
        # freeze_panic = 1 (freezing off) draws nothing: the v1 model's streams
        u_freeze = rand_u01(S.rng_evac, b) if P.evacuee.freeze_panic < 1.0 else 1.0
        S.panic_factors[b, e, :] = np.nan  # set by this step's panic update, if there is one
        mode = S.mode[b, e]
        if mode == SAFE or mode == CASUALTY:
            continue
        if S.captured[b, e]:
            # intercepted by a rescuer's move this step: the interception
            # takes the step, guidance starts with the next one
            S.evac_vel[b, e, 0] = 0.0
            S.evac_vel[b, e, 1] = 0.0
            continue
        if mode == SELF:
            k = self_evacuation_move(S, P, T, w, b, e, z2, z4, u_freeze)
        else:
            t0 = cycles()
            k = guided_move(S, P, T, w, b, e)
            w.clock[0] += cycles() - t0
        apply_evacuee_move(S, P, T, w, b, e, k, mode)


@njit(cache=True)
def perceive(S, P, T, w, b, e):
    """Evacuee e's all-around field of view (into ``w.sight``); it learns of the
    fire it sees.  Returns whether fire is in view (d3)."""
    H, W = T.terrain.shape
    sight, burning, known, box = w.sight, S.burning[b], S.known_fire[b, e], w.sight_box
    # A view marks cells within its radius only: clearing and scanning the box around the evacuee
    # instead of the whole map gives the same result, at a cost that does not grow with the map.
    for rr in range(box[0], box[1]):
        sight[rr * W + box[2] : rr * W + box[3]] = False
    r, c = S.evac_pos[b, e, 0], S.evac_pos[b, e, 1]
    R = int(math.ceil(min(P.evacuee.view_radius, max(H, W))))
    box[0], box[1], box[2], box[3] = max(0, r - R), min(H, r + R + 1), max(0, c - R), min(W, c + R + 1)
    los_fov(
        r, c, 0.0, P.evacuee.view_radius, math.pi, T.view_evac, H, W,
        T.sight_dr, T.sight_dc, T.sight_dist, T.sight_angle, T.sight_ptr, T.sight_line_dr, T.sight_line_dc, w.sight,
    )  # fmt: skip
    fire_in_view = False
    new = 0
    for rr in range(box[0], box[1]):
        for i in range(rr * W + box[2], rr * W + box[3]):
            if sight[i] and burning[i]:
                fire_in_view = True
                if not known[i]:
                    known[i] = True
                    new += 1
    S.known_count[b, e] += new
    return fire_in_view


@njit(cache=True)
def remember_rescuers(S, T, w, b, e):
    """Evacuee e remembers where it sees each rescuer (its cell in the evacuee's view,
    ``w.sight``; spec section 3, v2).  Returns whether any rescuer is in view."""
    W = T.terrain.shape[1]
    any_in_view = False
    for m in range(T.kinds.shape[0]):
        r, c = S.resc_pos[b, m, 0], S.resc_pos[b, m, 1]
        if w.sight[r * W + c]:
            any_in_view = True
            S.resc_memory_pos[b, e, m, 0], S.resc_memory_pos[b, e, m, 1] = r, c
            S.resc_memory_step[b, e, m] = S.t[b]
    return any_in_view


@njit(cache=True)
def toward_remembered_llr(S, P, T, b, e):
    """Unit vector (x, y) from evacuee e toward the LLR it saw most recently, if that memory
    is younger than ``rescuer_memory`` steps; else (0, 0, False)."""
    best_m, best_step = -1, -1
    for m in range(T.kinds.shape[0]):
        step = S.resc_memory_step[b, e, m]
        if T.kinds[m] == KIND_LLR and step > best_step and S.t[b] - step < P.evacuee.rescuer_memory:
            best_m, best_step = m, step
    if best_m < 0:
        return 0.0, 0.0, False
    dx = S.resc_memory_pos[b, e, best_m, 1] - S.evac_pos[b, e, 1]
    dy = -(S.resc_memory_pos[b, e, best_m, 0] - S.evac_pos[b, e, 0])
    norm = math.sqrt(dx * dx + dy * dy)
    if norm == 0.0:
        return 0.0, 0.0, False
    return dx / norm, dy / norm, True


@njit(cache=True)
def herd_forces(S, P, w, b, e, W):
    """The neighbours of evacuee e (spec sections 3 and 7): those in view within
    ``herd_radius``.  Returns (count, d2, d4, herd_x, herd_y): with neighbours, d2 is their
    velocity misalignment, d4 the share of them in discomfort and the herd heading their
    mean heading; alone (count 0) the evacuee step takes its own random walk and the noisy
    draws of :func:`~fireevac.core.evacuee.lone_social_factors` instead (zeros here)."""
    N = S.evac_pos.shape[1]
    r, c = S.evac_pos[b, e, 0], S.evac_pos[b, e, 1]
    count, heading_x, heading_y, uneasy, mean_vx, mean_vy = 0, 0.0, 0.0, 0, 0.0, 0.0
    for o in range(N):
        if o == e or w.snap_mode[o] == SAFE or w.snap_mode[o] == CASUALTY:
            continue
        orr, occ = w.snap_pos[o, 0], w.snap_pos[o, 1]
        if w.sight[orr * W + occ] and math.sqrt((orr - r) ** 2 + (occ - c) ** 2) <= P.evacuee.herd_radius:
            count += 1
            heading_x += math.cos(w.snap_heading[o])
            heading_y += math.sin(w.snap_heading[o])
            mean_vx += w.snap_vel[o, 0]
            mean_vy += w.snap_vel[o, 1]
            if w.snap_panic[o] > P.evacuee.discomfort_threshold:
                uneasy += 1
    if count == 0:
        return 0, 0.0, 0.0, 0.0, 0.0
    mean_vx /= count
    mean_vy /= count
    d2 = min(1.0, math.sqrt((mean_vx - w.snap_vel[e, 0]) ** 2 + (mean_vy - w.snap_vel[e, 1]) ** 2) / 2.0)
    d4 = uneasy / count
    norm = math.sqrt(heading_x * heading_x + heading_y * heading_y)
    if norm > 1e-9:
        return count, d2, d4, heading_x / norm, heading_y / norm
    return count, d2, d4, 0.0, 0.0


@njit(cache=True)
def known_route_velocity(route):
    """v_opt of evacuee e of env b, ``route = (S, T, w, b, e)``: the unit step of the shortest
    path to its safe zone around the fire it knows of (its distance field kept exact by
    :func:`update_field`), (0, 0) without one.  The evacuee step asks for it only when the
    evacuee does not freeze: the field is the costly part of the step."""
    S, T, w, b, e = route
    H, W = T.terrain.shape
    r, c = S.evac_pos[b, e, 0], S.evac_pos[b, e, 1]
    t0 = cycles()
    acc_evac, known, passable = T.acc_evac, S.known_fire[b, e], T.acc_evac
    if S.known_count[b, e] > 0:  # else its cells without the fire it knows of are all its cells
        passable = w.pass_known
        for i in range(H * W):
            passable[i] = acc_evac[i] > known[i]
    update_field(S, w, b, e, FIELD_OWN, passable, H, W, S.known_count[b, e])
    k = descend(passable, H, W, S.evac_dist[b, e], r, c)
    w.clock[0] += cycles() - t0
    if k >= 0 and S.evac_dist[b, e, r * W + c] < INF:
        return DC[k] / DCOST[k], -DR[k] / DCOST[k]
    return 0.0, 0.0


@njit(cache=True)
def self_evacuation_move(S, P, T, w, b, e, z2, z4, u_freeze):
    """A self-evacuating evacuee perceives the truth (the fire and the rescuers in its view, its
    neighbours, the LLR it remembers, the shortest path around the fire it knows of) and takes
    its step by the evacuee's rules (:func:`~fireevac.core.evacuee.evacuee_step`, normals z2, z4
    and uniform ``u_freeze``); its panic and the panic update's inputs are recorded.  Returns
    the direction, or -1 to stay."""
    H, W = T.terrain.shape
    ev = P.evacuee
    r, c = S.evac_pos[b, e, 0], S.evac_pos[b, e, 1]
    fire_in_view = perceive(S, P, T, w, b, e)
    rescuer_in_view = remember_rescuers(S, T, w, b, e)
    count, d2, d4, herd_x, herd_y = herd_forces(S, P, w, b, e, W)
    tx, ty, remembered = 0.0, 0.0, False
    if ev.rescuer_pull > 0.0:
        tx, ty, remembered = toward_remembered_llr(S, P, T, b, e)
    d1 = exit_distance_factor(r, c, S.goal[b, e, 0], S.goal[b, e, 1], ev.diagonal)
    herd_angle = S.herd_angle[b, e]
    seen = Perception(d1, fire_in_view, rescuer_in_view, count, d2, d4, herd_x, herd_y, herd_angle, tx, ty, remembered)
    route = (S, T, w, b, e)
    k, panic, factors = evacuee_step(
        ev, S.panic[b, e], seen, z2, z4, u_freeze, known_route_velocity, route, w.pass_true, H, W, r, c
    )
    S.panic[b, e] = panic
    f = S.panic_factors[b, e]
    f[0], f[1], f[2], f[3], f[4] = factors
    return k


@njit(cache=True)
def guided_move(S, P, T, w, b, e):
    """A guided evacuee follows the shortest path with full knowledge of the
    fire over cells its escort may also use, or, if there is none, over its
    own cells (the fallback then stays).  Returns the direction, or -1."""
    H, W = T.terrain.shape
    r, c = S.evac_pos[b, e, 0], S.evac_pos[b, e, 1]
    stamp = -(S.t[b] + 1)  # the fire it knows of is the true fire: stamp by time step
    joint, pass_true, acc_llr = w.joint, w.pass_true, T.acc_llr
    for i in range(H * W):
        joint[i] = pass_true[i] & acc_llr[i]
    if P.guide_fire_margin > 0.0:
        return guided_move_with_margin(S, P, T, w, b, e)
    k = -1
    if S.field_mode[b, e] != FIELD_TRUE:
        update_field(S, w, b, e, FIELD_JOINT, w.joint, H, W, stamp)
        if S.evac_dist[b, e, r * W + c] < INF:
            k = descend(w.joint, H, W, S.evac_dist[b, e], r, c)
    if k < 0:
        update_field(S, w, b, e, FIELD_TRUE, w.pass_true, H, W, stamp)
        if S.evac_dist[b, e, r * W + c] < INF:
            k = descend(w.pass_true, H, W, S.evac_dist[b, e], r, c)
    return k


@njit(cache=True)
def guided_move_with_margin(S, P, T, w, b, e):
    """:func:`guided_move` with the guide's fire margin (spec section 3, v2): a cell next
    to a burning cell costs ``guide_fire_margin`` more, so the guided path keeps away
    from the fire where a detour exists.

    The field with extra costs is kept exact as the fire grows: with this margin every guided
    field has them, so a field of the mode ``S.field_mode`` (joint or true) is last step's, or an
    earlier one, over a smaller fire; it is computed again only when the descent from the evacuee's
    cell no longer proves it exact (:func:`~fireevac.world.grid.field_is_exact` with the extra costs), which
    gives the same moves as computing it every step.  The extra costs are computed once per env
    and step (:func:`fire_margin_costs`)."""
    H, W = T.terrain.shape
    r, c = S.evac_pos[b, e, 0], S.evac_pos[b, e, 1]
    gr, gc = S.goal[b, e, 0], S.goal[b, e, 1]
    extra = w.extra
    if w.extra_env[0] != b:
        fire_margin_costs(S.burning[b], H, W, P.guide_fire_margin, extra)
        w.extra_env[0] = b
    dist = S.evac_dist[b, e]
    k = -1
    if S.field_mode[b, e] != FIELD_TRUE:
        if S.field_mode[b, e] != FIELD_JOINT or not field_is_exact(w.joint, H, W, dist, r, c, gr, gc, extra):
            shared_field(S, w, b, e, FIELD_JOINT, w.joint, extra, H, W)
        S.field_mode[b, e] = FIELD_JOINT
        if dist[r * W + c] < INF:
            k = descend(w.joint, H, W, dist, r, c, extra)
    if k < 0:
        fresh = S.field_mode[b, e] != FIELD_TRUE  # the joint field failed this step: compute the true one
        if fresh or not field_is_exact(w.pass_true, H, W, dist, r, c, gr, gc, extra):
            shared_field(S, w, b, e, FIELD_TRUE, w.pass_true, extra, H, W)
        S.field_mode[b, e] = FIELD_TRUE
        if dist[r * W + c] < INF:
            k = descend(w.pass_true, H, W, dist, r, c, extra)
    return k


@njit(cache=True)
def fire_margin_costs(burning, H, W, margin, extra):
    """``extra``: ``margin`` for every cell within distance 1.5 of a burning cell (its own cell and
    its 8 neighbours: :func:`near_fire` with radius 1.5), else 0; work proportional to the map once
    plus the fire, not to nine times the map."""
    extra[:] = 0.0
    for r in range(H):
        for c in range(W):
            if burning[r * W + c]:
                for rr in range(max(0, r - 1), min(H, r + 2)):
                    for cc in range(max(0, c - 1), min(W, c + 2)):
                        extra[rr * W + cc] = margin


@njit(cache=True)
def apply_evacuee_move(S, P, T, w, b, e, k, mode):
    """Evacuee e steps in direction k (or stays, k = -1); a guided evacuee's
    escort moves with it; it is safe on its safe zone, and a self-evacuating
    evacuee that steps within capture range of a free LLR is intercepted by it
    (the first in team order; a busy LLR intercepts nobody).  With a cell capacity, a step into a
    full cell (:func:`cell_full`) is not taken: the evacuee waits."""
    r, c = S.evac_pos[b, e, 0], S.evac_pos[b, e, 1]
    if k >= 0 and P.cell_capacity > 0 and cell_full(S, b, e, r + DR[k], c + DC[k], P.cell_capacity):
        k = -1
    if k >= 0:
        r, c = r + DR[k], c + DC[k]
        S.evac_pos[b, e, 0] = r
        S.evac_pos[b, e, 1] = c
        S.evac_heading[b, e] = DANG[k]
        S.evac_vel[b, e, 0] = DC[k] / DCOST[k]
        S.evac_vel[b, e, 1] = -DR[k] / DCOST[k]
    else:
        S.evac_vel[b, e, 0] = 0.0
        S.evac_vel[b, e, 1] = 0.0
    if mode == GUIDED:
        escort_follows(S, P, T, w, b, e, r, c)
    if r == S.goal[b, e, 0] and c == S.goal[b, e, 1]:
        S.mode[b, e] = SAFE
        S.safe_step[b, e] = S.t[b] + 1
    elif mode == SELF:
        for m in range(T.kinds.shape[0]):
            if (
                T.kinds[m] == KIND_LLR
                and llr_free(S, b, m)
                and captures(S.resc_pos[b, m, 0], S.resc_pos[b, m, 1], r, c, P.capture_radius)
            ):
                intercept(S, b, e, m, S.t[b] + 1)
                break


@njit(cache=True)
def cell_full(S, b, e, r, c, capacity):
    """Whether cell (r, c) of env b already holds ``capacity`` evacuees other than e that are still
    in the world (neither safe nor dead), at their positions now: the evacuees before e in index
    order have taken this step's move, the later ones have not yet."""
    held = 0
    for o in range(S.evac_pos.shape[1]):
        if o != e and S.evac_pos[b, o, 0] == r and S.evac_pos[b, o, 1] == c:
            mode = S.mode[b, o]
            if mode != SAFE and mode != CASUALTY:
                held += 1
    return held >= capacity


@njit(cache=True)
def escort_follows(S, P, T, w, b, e, r, c):
    """The LLR escorting evacuee e moves with it to (r, c) from the cell they
    shared, if that fits in its speed and it may enter the cell.  It is busy, so
    it intercepts nobody on its way."""
    W = T.terrain.shape[1]
    for m in range(T.kinds.shape[0]):
        with_it = S.resc_pos[b, m, 0] == w.snap_pos[e, 0] and S.resc_pos[b, m, 1] == w.snap_pos[e, 1]
        fits = w.moved[m] + 1 <= P.llr_speed
        if S.resc_escort[b, m] == e and with_it and fits and w.pass_llr[r * W + c]:
            S.resc_pos[b, m, 0] = r
            S.resc_pos[b, m, 1] = c


# ----------------------------------------------------------------------------
# step part 4: casualties, observation, reward, termination (kernel phase 1, after the fire)
# ----------------------------------------------------------------------------
@njit(cache=True)
def casualties(S, T, b):
    """An evacuee whose cell is burning dies; an escort whose evacuee is no
    longer guided (safe or dead) is free again."""
    W = T.terrain.shape[1]
    for e in range(S.evac_pos.shape[1]):
        if S.mode[b, e] == SELF or S.mode[b, e] == GUIDED:
            if S.burning[b, S.evac_pos[b, e, 0] * W + S.evac_pos[b, e, 1]]:
                S.mode[b, e] = CASUALTY
    for m in range(T.kinds.shape[0]):
        escorted = S.resc_escort[b, m]
        if escorted >= 0 and S.mode[b, escorted] != GUIDED:
            S.resc_escort[b, m] = -1


@njit(cache=True)
def rescuer_views(S, P, T, b):
    """Each rescuer's field of view at its cell (the HLR's square, the LLR's
    cone through viewable cells); burning cells in any view join the shared
    fire map (spec sections 4-5)."""
    H, W = T.terrain.shape
    for m in range(T.kinds.shape[0]):
        f = S.fov[b, m]
        f[:] = False
        r, c = S.resc_pos[b, m, 0], S.resc_pos[b, m, 1]
        if T.kinds[m] == KIND_HLR:
            square_fov(r, c, P.hlr_fov_radius, H, W, f)
        else:
            los_fov(
                r, c, S.resc_heading[b, m], P.llr_fov_radius, P.llr_fov_half_angle, T.view_llr, H, W,
                T.sight_dr, T.sight_dc, T.sight_dist, T.sight_angle, T.sight_ptr, T.sight_line_dr,
                T.sight_line_dc, f,
            )  # fmt: skip
        seen, burning = S.seen_fire[b], S.burning[b]
        for i in range(H * W):
            seen[i] |= f[i] & burning[i]


@njit(cache=True)
def observe(S, P, T, b, count_hazard):
    """Fields of view, sightings of the evacuees (a rescuer sees an evacuee in
    its view on a cell its kind can see into), their clocks (first seen, steps
    in view) and, with ``count_hazard``, the steps spent in a hazard zone."""
    H, W = T.terrain.shape
    rescuer_views(S, P, T, b)
    for e in range(S.evac_pos.shape[1]):
        S.seen_hlr[b, e] = False
        S.seen_llr[b, e] = False
        if S.mode[b, e] == SAFE or S.mode[b, e] == CASUALTY:
            S.in_view[b, e] = False
            continue
        r, c = S.evac_pos[b, e, 0], S.evac_pos[b, e, 1]
        for m in range(T.kinds.shape[0]):
            kind = T.kinds[m]
            if S.fov[b, m, r * W + c] and T.sees_into[kind, T.terrain[r, c]]:
                if kind == KIND_HLR:
                    S.seen_hlr[b, e] = True
                else:
                    S.seen_llr[b, e] = True
        S.in_view[b, e] = S.seen_hlr[b, e] or S.seen_llr[b, e]
        if S.in_view[b, e]:
            S.fov_steps[b, e] += 1
            if S.first_seen[b, e] < 0:
                S.first_seen[b, e] = S.t[b]
        if count_hazard and near_fire(S.burning[b], H, W, r, c, P.hazard_radius):
            S.hazard_time[b, e] += 1


@njit(cache=True)
def near_fire(burning, H, W, r, c, radius):
    """Is a burning cell within Euclidean ``radius`` of (r, c)?"""
    rad = int(math.floor(radius))
    hit = False
    for rr in range(max(0, r - rad), min(H, r + rad + 1)):
        for cc in range(max(0, c - rad), min(W, c + rad + 1)):
            if burning[rr * W + cc] and (rr - r) ** 2 + (cc - c) ** 2 <= radius * radius + 1e-9:
                hit = True
    return hit


@njit(cache=True)
def reward(S, P, T, b, t_before):
    """The team reward of the step (spec section 5): c_capture per
    interception; otherwise, per self-evacuating evacuee, c0 if the HLR sees
    it, c1 if the LLR does, c2 times the LLR's approach while it stays in view;
    all minus the time penalty c3 t, times alpha."""
    N = S.evac_pos.shape[1]
    n_captured = 0
    for e in range(N):
        if S.captured[b, e]:
            n_captured += 1
    if n_captured > 0:
        total = P.c_capture * n_captured
    else:
        total = 0.0
        for e in range(N):
            if S.mode[b, e] != SELF:
                continue
            seen_by_hlr = 1.0 if S.seen_hlr[b, e] else 0.0
            seen_by_llr = 1.0 if S.seen_llr[b, e] else 0.0
            dist_now = nearest_llr_distance(S, T, b, e)
            approach = 0.0
            if S.in_view[b, e] and S.seen_prev[b, e] and dist_now < INF and S.prev_dist[b, e] < INF:
                approach = S.prev_dist[b, e] - dist_now
            total += P.c0 * seen_by_hlr + P.c1 * seen_by_llr + P.c2 * approach
        total = P.alpha * (total - P.c3 * t_before)
    S.reward[b] = total
    for e in range(N):
        S.seen_prev[b, e] = S.in_view[b, e]
        S.prev_dist[b, e] = nearest_llr_distance(S, T, b, e)


@njit(cache=True)
def terminate(S, P, b):
    """The episode ends when no evacuee is left to rescue (a guided one counts
    as rescued with ``stop_on_capture``), or is truncated at ``max_steps``."""
    N = S.evac_pos.shape[1]
    finished = True
    any_dead, any_intercepted, all_safe = False, False, True
    for e in range(N):
        mode = S.mode[b, e]
        if mode == SELF or (mode == GUIDED and not P.stop_on_capture):
            finished = False
        any_dead |= mode == CASUALTY
        any_intercepted |= S.intercepted[b, e]
        all_safe &= mode == SAFE
    S.terminated[b] = finished
    S.truncated[b] = (not finished) and S.t[b] >= P.max_steps
    if finished or S.truncated[b]:
        S.done[b] = True
        S.outcome[b] = outcome_code(any_dead, any_intercepted, all_safe, S.truncated[b])


# ----------------------------------------------------------------------------
# the batched step
# ----------------------------------------------------------------------------
@njit(cache=True)
def step_envs(phase, lo, hi, actions, S, P, T):
    """Phase 0 (rescuers, then evacuees move) or phase 1 (casualties,
    observation, reward, termination) of every running env in lo..hi-1."""
    H, W = T.terrain.shape
    if phase == 0:
        w = make_work(H * W, T.kinds.shape[0], S.evac_pos.shape[1])
        for b in range(lo, hi):
            if not S.done[b]:
                move_rescuers(S, P, T, w, actions, b)
                move_evacuees(S, P, T, w, b)
        return
    for b in range(lo, hi):
        if not S.done[b]:
            t_before = S.t[b]
            casualties(S, T, b)
            S.t[b] = t_before + 1
            observe(S, P, T, b, True)
            reward(S, P, T, b, t_before)
            terminate(S, P, b)


@njit(cache=True, parallel=True)
def step_kernel(phase, actions, states, params, tables):
    """Run ``phase`` of the step for every env not done, the batch split into
    one chunk per entry of ``states`` across threads (envs are independent:
    the result does not depend on the thread count).  The fire model runs
    between phase 0 and phase 1.  Chunk ``ch`` works through its own views
    ``states[ch]``, ``params[ch]``, ``tables[ch]`` of the same arrays, so that
    threads do not share the reference counts every field access updates."""
    B = states[0].t.shape[0]
    chunks = min(B, len(states))
    for ch in prange(chunks):
        step_envs(phase, (ch * B) // chunks, ((ch + 1) * B) // chunks, actions, states[ch], params[ch], tables[ch])


# ----------------------------------------------------------------------------
# reset
# ----------------------------------------------------------------------------
@njit(cache=True)
def on_llr_start(T, i):
    """Is cell ``i`` the start cell of an LLR?"""
    W = T.terrain.shape[1]
    for m in range(T.kinds.shape[0]):
        if T.kinds[m] == KIND_LLR and T.resc_start[m, 0] * W + T.resc_start[m, 1] == i:
            return True
    return False


@njit(cache=True)
def reaches_past_origin(T, w, dist, start, goal, origin, blocked, have_field):
    """Can an evacuee at ``start`` reach ``goal`` with the fire's origin cell
    burning?  Leaves in ``dist`` the distance field to ``goal`` without fire
    (already there with ``have_field``: an evacuee with the same safe zone
    computed it).  The field is computed once: if the descent from the start
    avoids the origin it is exact with the origin blocked too, else the
    blocked field decides and the fire-free one is computed again."""
    H, W = T.terrain.shape
    gr, gc = goal[0], goal[1]
    if not have_field:
        distance_field(T.acc_evac, H, W, gr, gc, dist, w.heap_keys, w.heap_vals)
    blocked[origin] = False
    if field_is_exact(blocked, H, W, dist, start[0], start[1], gr, gc):
        reach = dist[start[0] * W + start[1]] < INF
    else:
        distance_field(blocked, H, W, gr, gc, dist, w.heap_keys, w.heap_vals)
        reach = dist[start[0] * W + start[1]] < INF
        distance_field(T.acc_evac, H, W, gr, gc, dist, w.heap_keys, w.heap_vals)
    blocked[origin] = T.acc_evac[origin]
    return reach


@njit(cache=True)
def draw_scenario(S, T, w, b, seed, starts, goals, blocked):
    """The fire origin and each evacuee's start/safe pair of episode ``seed``
    (spec section 6), drawn from the scenario stream; a draw whose start is
    cut off from its safe zone (or whose origin is an LLR's start) is redrawn.
    Writes ``starts``/``goals`` and each evacuee's distance field to its safe
    zone (``S.evac_dist``); returns the origin cell and whether the draw
    succeeded (else the scenario's own cells are used, without fields)."""
    H, W = T.terrain.shape
    N = S.evac_pos.shape[1]
    n_origins, n_pairs = T.origins.shape[0], T.pairs.shape[0]
    scenario_rng = np.zeros(1, dtype=np.uint64)
    scenario_rng[0] = derive_seed(seed, STREAM_SCENARIO)
    computed = np.zeros(N, dtype=np.bool_)  # evacuees whose fire-free field this draw computed
    for _attempt in range(200):
        computed[:] = False
        k = rand_int(scenario_rng, 0, n_origins)
        q = T.origin_ptr[k] + rand_int(scenario_rng, 0, T.origin_ptr[k + 1] - T.origin_ptr[k])
        orr, occ = T.origin_cells[q, 0], T.origin_cells[q, 1]
        ok = True
        for e in range(N):
            p = rand_int(scenario_rng, 0, n_pairs)
            qs = T.start_ptr[p] + rand_int(scenario_rng, 0, T.start_ptr[p + 1] - T.start_ptr[p])
            qg = T.goal_ptr[p] + rand_int(scenario_rng, 0, T.goal_ptr[p + 1] - T.goal_ptr[p])
            starts[e, 0], starts[e, 1] = T.start_cells[qs, 0], T.start_cells[qs, 1]
            goals[e, 0], goals[e, 1] = T.goal_cells[qg, 0], T.goal_cells[qg, 1]
            si = starts[e, 0] * W + starts[e, 1]
            gi = goals[e, 0] * W + goals[e, 1]
            oi = orr * W + occ
            if si == gi or T.component[si] < 0 or T.component[si] != T.component[gi] or si == oi or gi == oi:
                ok = False
            elif on_llr_start(T, oi):
                ok = False  # the LLR would start in the fire
            else:
                # refuse a start cut off from its safe zone by the burning
                # origin at t=0 (spec section 1; matters for randomised draws)
                # evacuees heading for the same safe zone share the fire-free field: computed once
                have = False
                for o in range(e):
                    if computed[o] and goals[o, 0] == goals[e, 0] and goals[o, 1] == goals[e, 1]:
                        S.evac_dist[b, e, :] = S.evac_dist[b, o]
                        have = True
                        break
                if not reaches_past_origin(T, w, S.evac_dist[b, e], starts[e], goals[e], oi, blocked, have):
                    ok = False
                computed[e] = True
        if ok:
            return orr, occ, True
    # unreachable in practice: fall back to the scenario's own cells
    for e in range(N):
        p = e % n_pairs
        starts[e, 0], starts[e, 1] = T.pairs[p, 0], T.pairs[p, 1]
        goals[e, 0], goals[e, 1] = T.pairs[p, 2], T.pairs[p, 3]
    return T.origins[0, 0], T.origins[0, 1], False


@njit(cache=True)
def draw_crowd(S, T, w, b, seed, starts, goals, blocked):
    """A clustered crowd (``crowd__start=clustered``, docs/model.md "Episode start"): the fire origin
    as :func:`draw_scenario` draws it, one start region (``T.crowd_ptr``), each evacuee's start
    uniformly among the region's cells, and for each the safe zone of ``T.crowd_goals`` with the
    shortest route from its start with the origin burning (ties: the first; never its own cell).
    An attempt is redrawn when the origin is an LLR's start or on an evacuee's start, or an
    evacuee reaches no safe zone.  Returns the origin cell and False (the evacuees' distance
    fields are left to :func:`start_episode`)."""
    H, W = T.terrain.shape
    N = S.evac_pos.shape[1]
    n_origins, n_regions, n_zones = T.origins.shape[0], T.crowd_ptr.shape[0] - 1, T.crowd_goals.shape[0]
    scenario_rng = np.zeros(1, dtype=np.uint64)
    scenario_rng[0] = derive_seed(seed, STREAM_SCENARIO)
    dist = np.empty(H * W, dtype=np.float64)
    best = np.empty(N, dtype=np.float64)
    for _attempt in range(200):
        k = rand_int(scenario_rng, 0, n_origins)
        q = T.origin_ptr[k] + rand_int(scenario_rng, 0, T.origin_ptr[k + 1] - T.origin_ptr[k])
        orr, occ = T.origin_cells[q, 0], T.origin_cells[q, 1]
        oi = orr * W + occ
        g = rand_int(scenario_rng, 0, n_regions)
        lo, n_cells = T.crowd_ptr[g], T.crowd_ptr[g + 1] - T.crowd_ptr[g]
        ok = n_cells > 0 and not on_llr_start(T, oi)
        for e in range(N):
            qs = lo + rand_int(scenario_rng, 0, max(n_cells, 1))
            if n_cells > 0:
                starts[e, 0], starts[e, 1] = T.crowd_cells[qs, 0], T.crowd_cells[qs, 1]
                ok = ok and starts[e, 0] * W + starts[e, 1] != oi
            best[e] = INF
        if not ok:
            continue
        blocked[oi] = False
        for z in range(n_zones):
            gr, gc = T.crowd_goals[z, 0], T.crowd_goals[z, 1]
            if gr * W + gc == oi:
                continue
            distance_field(blocked, H, W, gr, gc, dist, w.heap_keys, w.heap_vals)
            for e in range(N):
                d = dist[starts[e, 0] * W + starts[e, 1]]
                if d > 0.0 and d < best[e]:
                    best[e] = d
                    goals[e, 0], goals[e, 1] = gr, gc
        blocked[oi] = T.acc_evac[oi]
        for e in range(N):
            ok = ok and best[e] < INF
        if ok:
            return orr, occ, False
    # unreachable with a sensible region: the first origin, the region's first cell, the first zone
    for e in range(N):
        if T.crowd_ptr[1] > 0:
            starts[e, 0], starts[e, 1] = T.crowd_cells[0, 0], T.crowd_cells[0, 1]
        else:
            starts[e, 0], starts[e, 1] = T.pairs[0, 0], T.pairs[0, 1]
        goals[e, 0], goals[e, 1] = T.crowd_goals[0, 0], T.crowd_goals[0, 1]
    return T.origins[0, 0], T.origins[0, 1], False


@njit(cache=True)
def start_episode(S, P, T, w, b, seed, orr, occ, starts, goals, have_fields):
    """The state of env b at t = 0 of episode ``seed``: the fire at its
    origin, the rescuers at their starts, the evacuees at theirs in panic
    ``panic_init`` with a random herd heading, and their first observation."""
    H, W = T.terrain.shape
    S.episode_seed[b] = seed
    S.origin_cell[b, 0], S.origin_cell[b, 1] = orr, occ
    S.burning[b, :] = False
    S.seen_fire[b, :] = False
    S.burning[b, orr * W + occ] = True
    S.t[b] = 0
    S.done[b] = False
    S.outcome[b] = RUNNING
    for m in range(T.kinds.shape[0]):
        S.resc_pos[b, m, 0], S.resc_pos[b, m, 1] = T.resc_start[m, 0], T.resc_start[m, 1]
        S.resc_heading[b, m] = 0.0
        S.resc_escort[b, m] = -1
    for e in range(S.evac_pos.shape[1]):
        S.evac_pos[b, e, 0], S.evac_pos[b, e, 1] = starts[e, 0], starts[e, 1]
        S.goal[b, e, 0], S.goal[b, e, 1] = goals[e, 0], goals[e, 1]
        S.evac_heading[b, e] = math.atan2(-(goals[e, 0] - starts[e, 0]), goals[e, 1] - starts[e, 1])
        S.evac_vel[b, e, 0] = 0.0
        S.evac_vel[b, e, 1] = 0.0
        S.panic[b, e] = P.evacuee.panic_init if P.evacuee.panic_enabled else 0.0
        S.mode[b, e] = SELF
        S.panic_factors[b, e, :] = np.nan
        S.herd_angle[b, e] = (2.0 * rand_u01(S.rng_evac, b) - 1.0) * math.pi
        S.known_fire[b, e, :] = False
        S.known_count[b, e] = 0
        if not have_fields:  # else draw_scenario computed them
            distance_field(T.acc_evac, H, W, goals[e, 0], goals[e, 1], S.evac_dist[b, e], w.heap_keys, w.heap_vals)
        S.field_mode[b, e] = FIELD_OWN
        S.field_stamp[b, e] = 0
        for m in range(T.kinds.shape[0]):
            S.resc_memory_step[b, e, m] = -1
            S.resc_memory_pos[b, e, m, 0], S.resc_memory_pos[b, e, m, 1] = -1, -1
        S.intercepted[b, e] = False
        S.capture_step[b, e] = -1
        S.safe_step[b, e] = -1
        S.first_seen[b, e] = -1
        S.hazard_time[b, e] = 0
        S.fov_steps[b, e] = 0
    observe(S, P, T, b, False)
    for e in range(S.evac_pos.shape[1]):
        S.seen_prev[b, e] = S.in_view[b, e]
        S.prev_dist[b, e] = nearest_llr_distance(S, T, b, e)


@njit(cache=True)
def reset_kernel(idx, seeds, S, P, T):
    """Start new episodes in envs ``idx`` with episode seeds ``seeds``.  The
    fire, evacuee and scenario streams are seeded from the episode seed, so
    an episode depends on its seed alone."""
    H, W = T.terrain.shape
    N = S.evac_pos.shape[1]
    w = make_work(H * W, T.kinds.shape[0], N)
    starts = np.empty((N, 2), dtype=np.int64)
    goals = np.empty((N, 2), dtype=np.int64)
    blocked = T.acc_evac.copy()
    for j in range(idx.shape[0]):
        b, seed = idx[j], seeds[j]
        S.rng_fire[b] = derive_seed(seed, STREAM_FIRE)
        S.rng_evac[b] = derive_seed(seed, STREAM_EVACUEE)
        if P.crowd_clustered:
            orr, occ, drawn = draw_crowd(S, T, w, b, seed, starts, goals, blocked)
        else:
            orr, occ, drawn = draw_scenario(S, T, w, b, seed, starts, goals, blocked)
        start_episode(S, P, T, w, b, seed, orr, occ, starts, goals, drawn)


# ----------------------------------------------------------------------------
# observation encoding
# ----------------------------------------------------------------------------
@njit(cache=True, parallel=True)
def write_obs(idx, S, T, offsets, horizon, vec, grid):
    """Encode the shared observation of spec section 5 for envs ``idx`` at
    the ``offsets`` of the layout (``core/layout.py``).

    vector: per rescuer (row, col, cos h, sin h) with positions scaled to
    [0, 1]; per evacuee (visible, row, col, cos h, sin h), zero unless seen;
    then t / horizon.  grid (uint8 0/1): terrain Types I..IV (static, written
    once by ``Sim``), one field of view per rescuer, the fire seen so far."""
    H, W = T.terrain.shape
    M = T.kinds.shape[0]
    N = S.evac_pos.shape[1]
    row_scale = 1.0 / max(H - 1, 1)
    col_scale = 1.0 / max(W - 1, 1)
    for j in prange(idx.shape[0]):
        b = idx[j]
        for m in range(M):
            o = offsets.rescuer_base + m * offsets.rescuer_stride
            vec[b, o + RESCUER_ROW] = S.resc_pos[b, m, 0] * row_scale
            vec[b, o + RESCUER_COL] = S.resc_pos[b, m, 1] * col_scale
            vec[b, o + RESCUER_COS] = math.cos(S.resc_heading[b, m])
            vec[b, o + RESCUER_SIN] = math.sin(S.resc_heading[b, m])
        for e in range(N):
            o = offsets.evacuee_base + e * offsets.evacuee_stride
            if S.in_view[b, e]:
                vec[b, o + EVACUEE_VISIBLE] = 1.0
                vec[b, o + EVACUEE_ROW] = S.evac_pos[b, e, 0] * row_scale
                vec[b, o + EVACUEE_COL] = S.evac_pos[b, e, 1] * col_scale
                vec[b, o + EVACUEE_COS] = math.cos(S.evac_heading[b, e])
                vec[b, o + EVACUEE_SIN] = math.sin(S.evac_heading[b, e])
            else:
                for q in range(offsets.evacuee_stride):
                    vec[b, o + q] = 0.0
        vec[b, offsets.time_index] = min(1.0, S.t[b] / horizon)
        for m in range(M):  # one channel at a time, in memory order
            channel = grid[b, offsets.fov_base + m].ravel()
            fov = S.fov[b, m]
            for i in range(H * W):
                channel[i] = fov[i]
        channel, seen = grid[b, offsets.fire_channel].ravel(), S.seen_fire[b]
        for i in range(H * W):
            channel[i] = seen[i]
