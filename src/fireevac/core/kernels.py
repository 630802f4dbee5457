"""Numba kernels of the batched simulation core.

Every rule of the model is written once, here: random streams, shortest
paths (Dijkstra fields and A*), line of sight, fields of view, fire spread,
the evacuee's panic and movement, rescuer moves, interception, reward and the
observation encoding.  ``sim.py`` holds the state arrays and calls these.

Grids are flattened: cell ``(r, c)`` is index ``r * W + c``.  Angles use
``x = col`` (east) and ``y = -row`` (north), counter-clockwise.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from fireevac.core.grid import (
    DANG,
    DC,
    DCOST,
    DR,
    INF,
    angle_diff,
    astar,
    can_step,
    descend,
    distance_field,
    field_is_exact,
    nearest_passable,
)
from fireevac.core.outcome import CASUALTY, GUIDED, RUNNING, SAFE, SELF, outcome_code
from fireevac.core.rng import STREAM_EVACUEE, STREAM_FIRE, STREAM_SCENARIO, derive_seed, rand_int, rand_normal, rand_u01
from fireevac.core.vision import los_fov, square_fov

# ----------------------------------------------------------------------------
# constants shared with sim.py
# ----------------------------------------------------------------------------
KIND_HLR, KIND_LLR = 0, 1
FIELD_NONE, FIELD_OWN, FIELD_JOINT, FIELD_TRUE = 0, 1, 2, 3
"""Which passable mask an evacuee's distance field was computed over: its own
knowledge of the fire (self mode), cells both it and the LLR may use with the
true fire (guided), or its own cells with the true fire (guided fallback)."""
S_ACC_LLR, S_ACC_EVAC, S_VIEW_LLR, S_VIEW_EVAC, S_ACC_HLR = 0, 1, 2, 3, 4
"""Rows of the static per-cell mask array built once per map."""


# float parameter vector indices (see sim.Params.floats)
F_P_FIRE, F_WIND, F_WIND_DIR, F_HAZARD = 0, 1, 2, 3
F_VIEW_R, F_PANIC0, F_D2M, F_D2S, F_D4M, F_D4S, F_HERD_STD = 4, 5, 6, 7, 8, 9, 10
F_FREEZE, F_MAX_TURN, F_HERD_R, F_DISCOMFORT = 11, 12, 13, 14
F_HLR_R, F_LLR_R, F_LLR_FOV_R, F_LLR_HALF, F_CAPTURE = 15, 16, 17, 18, 19
F_C0, F_C1, F_C2, F_C3, F_CCAP, F_ALPHA, F_DIAG = 20, 21, 22, 23, 24, 25, 26
F_PAIR_R, F_FIRE_R = 27, 28
N_FLOATS = 29
# int parameter vector indices
I_NEIGH, I_PANIC_ON, I_HLR_SPEED, I_LLR_SPEED, I_HLR_FOV, I_MAX_STEPS, I_STOP_CAPTURE = 0, 1, 2, 3, 4, 5, 6
N_INTS = 7


@njit(cache=True, inline="always")
def captures(r, c, er, ec, radius):
    """Does an LLR in (r, c) intercept an evacuee in (er, ec)?  Same cell, or
    closer than ``r_capture`` (spec section 3)."""
    return (r == er and c == ec) or (r - er) ** 2 + (c - ec) ** 2 < radius * radius


# ----------------------------------------------------------------------------
# one batched step
# ----------------------------------------------------------------------------
@njit(cache=True)
def _evacuee_fov(b, e, evac_pos, terrain, view_evac, H, W, fp, geo, scratch):
    off_dr, off_dc, off_d, off_a, los_ptr, los_dr, los_dc = geo
    for i in range(H * W):
        scratch[i] = False
    los_fov(
        evac_pos[b, e, 0],
        evac_pos[b, e, 1],
        0.0,
        fp[F_VIEW_R],
        math.pi,
        view_evac,
        H,
        W,
        off_dr,
        off_dc,
        off_d,
        off_a,
        los_ptr,
        los_dr,
        los_dc,
        scratch,
    )


@njit(cache=True)
def _update_field(b, e, mode, passable, H, W, evac_pos, goal, evac_dist, field_mode, field_stamp, stamp_now, hk, hv):
    """Keep evacuee e's distance field exact for the mask ``passable``."""
    r, c = evac_pos[b, e, 0], evac_pos[b, e, 1]
    gr, gc = goal[b, e, 0], goal[b, e, 1]
    dist = evac_dist[b, e]
    if field_mode[b, e] != mode:
        distance_field(passable, H, W, gr, gc, dist, hk, hv)
        field_mode[b, e] = mode
        field_stamp[b, e] = stamp_now
    elif field_stamp[b, e] != stamp_now:
        # The check proves dist exact only along the descent from (r, c): keep
        # the old stamp so that the next step, from another cell, checks again.
        if not field_is_exact(passable, H, W, dist, r, c, gr, gc):
            distance_field(passable, H, W, gr, gc, dist, hk, hv)
            field_stamp[b, e] = stamp_now


@njit(cache=True)
def _step_range(
    phase,
    lo,
    hi,
    actions,
    terrain,
    kinds,
    view,
    static,
    flam,
    fp,
    ip,
    geo,
    ring_dr,
    ring_dc,
    t,
    burning,
    seen_fire,
    rng_fire,
    rng_evac,
    done,
    outcome,
    reward,
    terminated,
    truncated,
    resc_pos,
    resc_heading,
    resc_escort,
    fov,
    evac_pos,
    evac_heading,
    evac_vel,
    panic,
    mode,
    goal,
    herd_angle,
    known_fire,
    known_count,
    evac_dist,
    field_mode,
    field_stamp,
    intercepted,
    capture_step,
    safe_step,
    first_seen,
    in_view,
    seen_hlr,
    seen_llr,
    seen_prev,
    prev_dist,
    hazard_time,
    fov_steps,
    captured,
):
    """Advance environments lo..hi-1 that are not done by one step.

    Order within a step: phase 0, rescuers move (interception along the
    LLR's path), evacuees perceive, update panic and move (interception if
    one steps onto an LLR); then the fire model spreads the fire (outside
    this kernel, see ``fireevac.core.fire``); phase 1, casualty if an
    evacuee's cell ignited, fields of view, sightings, reward, termination."""
    H, W = terrain.shape
    n = H * W
    M = kinds.shape[0]
    N = evac_pos.shape[1]
    diag = fp[F_DIAG]
    ws_b = np.zeros((6, n), dtype=np.bool_)
    ws_g = np.zeros(n, dtype=np.float64)
    ws_parent = np.zeros(n, dtype=np.int64)
    ws_stamp = np.zeros(n, dtype=np.int64)
    ws_closed = np.zeros(n, dtype=np.int64)
    ws_gen = np.zeros(1, dtype=np.int64)
    hk = np.zeros(8 * n + 8, dtype=np.float64)
    hv = np.zeros(8 * n + 8, dtype=np.int64)
    path = np.zeros((n + 1, 2), dtype=np.int64)
    stop_on_capture = ip[I_STOP_CAPTURE] != 0
    pass_hlr = static[S_ACC_HLR]  # the HLR flies over fire
    acc_llr = static[S_ACC_LLR]
    acc_evac = static[S_ACC_EVAC]
    view_evac = static[S_VIEW_EVAC]
    pass_llr = ws_b[0]
    pass_known = ws_b[1]
    pass_true = ws_b[2]
    scratch = ws_b[3]
    joint = ws_b[4]
    # evacuees update synchronously: neighbours are read from this snapshot
    snap_pos = np.zeros((N, 2), dtype=np.int64)
    rmoved = np.zeros(M, dtype=np.int64)  # cells each rescuer moved this step
    snap_vel = np.zeros((N, 2), dtype=np.float64)
    snap_head = np.zeros(N, dtype=np.float64)
    snap_panic = np.zeros(N, dtype=np.float64)
    snap_mode = np.zeros(N, dtype=np.int8)
    for b in range(lo, hi):
        if done[b]:
            continue
        tb = t[b]
        if phase == 0:
            for e in range(N):
                captured[b, e] = False
            for m in range(M):
                rmoved[m] = 0
            for i in range(n):
                pass_llr[i] = acc_llr[i] and not burning[b, i]
            # ---------------- rescuers move ----------------
            for m in range(M):
                kind = kinds[m]
                es = resc_escort[b, m]
                r0, c0 = resc_pos[b, m, 0], resc_pos[b, m, 1]
                if es >= 0:
                    if r0 == evac_pos[b, es, 0] and c0 == evac_pos[b, es, 1]:
                        continue  # escorting a guided evacuee: moves with it below
                    # left behind (its evacuee crossed cells it cannot use): catch up at its speed
                    tr, tc = evac_pos[b, es, 0], evac_pos[b, es, 1]
                else:
                    rad = fp[F_HLR_R] if kind == KIND_HLR else fp[F_LLR_R]
                    rr = min(max(actions[b, m, 0], 0.0), rad)
                    th = actions[b, m, 1]
                    tr = int(math.floor(r0 - rr * math.sin(th) + 0.5))
                    tc = int(math.floor(c0 + rr * math.cos(th) + 0.5))
                tr = min(max(tr, 0), H - 1)
                tc = min(max(tc, 0), W - 1)
                passable = pass_hlr if kind == KIND_HLR else pass_llr
                if not passable[tr * W + tc]:
                    tr, tc = nearest_passable(passable, H, W, tr, tc, ring_dr, ring_dc)
                    if tr < 0:
                        tr, tc = r0, c0
                ws_gen[0] += 1
                plen = astar(
                    passable, H, W, r0, c0, tr, tc, ws_g, ws_parent, ws_stamp, ws_closed, ws_gen[0], hk, hv, path
                )
                speed = ip[I_HLR_SPEED] if kind == KIND_HLR else ip[I_LLR_SPEED]
                steps = min(plen, speed)
                rmoved[m] = steps
                cr, cc = r0, c0
                for s in range(-1, steps):
                    # s = -1: the cell it starts from (an LLR sitting on the evacuee)
                    pr, pc = (r0, c0) if s < 0 else (path[s, 0], path[s, 1])
                    if kind == KIND_LLR:
                        for e in range(N):
                            if mode[b, e] == SELF and not captured[b, e]:
                                if captures(pr, pc, evac_pos[b, e, 0], evac_pos[b, e, 1], fp[F_CAPTURE]):
                                    captured[b, e] = True
                                    if resc_escort[b, m] < 0:
                                        resc_escort[b, m] = e
                    cr, cc = pr, pc
                if steps > 0 and kind == KIND_HLR:
                    resc_heading[b, m] = math.atan2(-(cr - r0), cc - c0)
                if kind == KIND_LLR and es < 0:
                    resc_heading[b, m] = actions[b, m, 2]
                resc_pos[b, m, 0] = cr
                resc_pos[b, m, 1] = cc
            for e in range(N):
                if captured[b, e]:
                    mode[b, e] = GUIDED
                    intercepted[b, e] = True
                    capture_step[b, e] = tb + 1
            # ---------------- evacuees ----------------
            for i in range(n):
                pass_true[i] = acc_evac[i] and not burning[b, i]
            for e in range(N):
                snap_pos[e, 0], snap_pos[e, 1] = evac_pos[b, e, 0], evac_pos[b, e, 1]
                snap_vel[e, 0], snap_vel[e, 1] = evac_vel[b, e, 0], evac_vel[b, e, 1]
                snap_head[e], snap_panic[e], snap_mode[e] = evac_heading[b, e], panic[b, e], mode[b, e]
            for e in range(N):
                # fixed draws per step, whatever the mode, so that streams stay
                # aligned across conditions (common random numbers)
                z2 = rand_normal(rng_evac, b)
                z4 = rand_normal(rng_evac, b)
                zt = rand_normal(rng_evac, b)
                herd_angle[b, e] += fp[F_HERD_STD] * zt
                me = mode[b, e]
                if me == SAFE or me == CASUALTY:
                    continue
                if captured[b, e]:
                    # intercepted by a rescuer's move this step: the interception
                    # takes the step, guidance starts with the next one
                    evac_vel[b, e, 0] = 0.0
                    evac_vel[b, e, 1] = 0.0
                    continue
                r, c = evac_pos[b, e, 0], evac_pos[b, e, 1]
                if me == SELF:
                    _evacuee_fov(b, e, evac_pos, terrain, view_evac, H, W, fp, geo, scratch)
                    fire_in_view = False
                    for i in range(n):
                        if scratch[i] and burning[b, i]:
                            fire_in_view = True
                            if not known_fire[b, e, i]:
                                known_fire[b, e, i] = True
                                known_count[b, e] += 1
                    # neighbours (section 7)
                    nh, hx, hy, nd = 0, 0.0, 0.0, 0
                    for o in range(N):
                        if o == e or snap_mode[o] == SAFE or snap_mode[o] == CASUALTY:
                            continue
                        orr, occ = snap_pos[o, 0], snap_pos[o, 1]
                        if scratch[orr * W + occ] and math.sqrt((orr - r) ** 2 + (occ - c) ** 2) <= fp[F_HERD_R]:
                            nh += 1
                            hx += math.cos(snap_head[o])
                            hy += math.sin(snap_head[o])
                            if snap_panic[o] > fp[F_DISCOMFORT]:
                                nd += 1
                    if nh > 0:
                        mvx, mvy = 0.0, 0.0
                        for o in range(N):
                            if o == e or snap_mode[o] == SAFE or snap_mode[o] == CASUALTY:
                                continue
                            orr, occ = snap_pos[o, 0], snap_pos[o, 1]
                            if scratch[orr * W + occ] and math.sqrt((orr - r) ** 2 + (occ - c) ** 2) <= fp[F_HERD_R]:
                                mvx += snap_vel[o, 0]
                                mvy += snap_vel[o, 1]
                        mvx /= nh
                        mvy /= nh
                        d2 = min(1.0, math.sqrt((mvx - snap_vel[e, 0]) ** 2 + (mvy - snap_vel[e, 1]) ** 2) / 2.0)
                        d4 = nd / nh
                        norm = math.sqrt(hx * hx + hy * hy)
                        if norm > 1e-9:
                            vhx, vhy = hx / norm, hy / norm
                        else:
                            vhx, vhy = 0.0, 0.0
                    else:
                        d2 = min(1.0, max(0.0, fp[F_D2M] + fp[F_D2S] * z2))
                        d4 = min(1.0, max(0.0, fp[F_D4M] + fp[F_D4S] * z4))
                        vhx, vhy = math.cos(herd_angle[b, e]), math.sin(herd_angle[b, e])
                    d1 = min(1.0, math.sqrt((r - goal[b, e, 0]) ** 2 + (c - goal[b, e, 1]) ** 2) / diag)
                    d3 = 1.0 if fire_in_view else 0.0
                    if ip[I_PANIC_ON] != 0:
                        panic[b, e] = 0.5 * (panic[b, e] + 0.25 * (d1 + d2 + d3 + d4))
                    else:
                        panic[b, e] = 0.0
                    gam = panic[b, e]
                    for i in range(n):
                        pass_known[i] = acc_evac[i] and not known_fire[b, e, i]
                    _update_field(
                        b,
                        e,
                        FIELD_OWN,
                        pass_known,
                        H,
                        W,
                        evac_pos,
                        goal,
                        evac_dist,
                        field_mode,
                        field_stamp,
                        known_count[b, e],
                        hk,
                        hv,
                    )
                    k = descend(pass_known, H, W, evac_dist[b, e], r, c)
                    if k >= 0 and evac_dist[b, e, r * W + c] < INF:
                        ox, oy = DC[k] / DCOST[k], -DR[k] / DCOST[k]
                    else:
                        ox, oy = 0.0, 0.0
                    vx = (1.0 - gam) * ox + gam * vhx
                    vy = (1.0 - gam) * oy + gam * vhy
                    speed = math.sqrt(vx * vx + vy * vy)
                    mk = -1
                    if speed >= fp[F_FREEZE]:
                        va = math.atan2(vy, vx)
                        bestd = INF
                        for kk in range(8):
                            ad = angle_diff(DANG[kk], va)
                            if (
                                ad <= fp[F_MAX_TURN] + 1e-9
                                and ad < bestd - 1e-12
                                and can_step(pass_true, H, W, r, c, kk)
                            ):
                                bestd, mk = ad, kk
                else:  # GUIDED: shortest path with full knowledge of the fire
                    for i in range(n):
                        joint[i] = pass_true[i] and acc_llr[i]
                    mk = -1
                    if field_mode[b, e] != FIELD_TRUE:
                        # stamp by time step: fire knowledge is the true fire
                        _update_field(
                            b,
                            e,
                            FIELD_JOINT,
                            joint,
                            H,
                            W,
                            evac_pos,
                            goal,
                            evac_dist,
                            field_mode,
                            field_stamp,
                            -(tb + 1),
                            hk,
                            hv,
                        )
                        if evac_dist[b, e, r * W + c] < INF:
                            mk = descend(joint, H, W, evac_dist[b, e], r, c)
                    if mk < 0:
                        _update_field(
                            b,
                            e,
                            FIELD_TRUE,
                            pass_true,
                            H,
                            W,
                            evac_pos,
                            goal,
                            evac_dist,
                            field_mode,
                            field_stamp,
                            -(tb + 1),
                            hk,
                            hv,
                        )
                        if evac_dist[b, e, r * W + c] < INF:
                            mk = descend(pass_true, H, W, evac_dist[b, e], r, c)
                if mk >= 0:
                    r, c = r + DR[mk], c + DC[mk]
                    evac_pos[b, e, 0] = r
                    evac_pos[b, e, 1] = c
                    evac_heading[b, e] = DANG[mk]
                    evac_vel[b, e, 0] = DC[mk] / DCOST[mk]
                    evac_vel[b, e, 1] = -DR[mk] / DCOST[mk]
                else:
                    evac_vel[b, e, 0] = 0.0
                    evac_vel[b, e, 1] = 0.0
                if me == GUIDED:
                    for m in range(M):
                        # the escort moves with it from the cell they shared, within its speed
                        with_it = resc_pos[b, m, 0] == snap_pos[e, 0] and resc_pos[b, m, 1] == snap_pos[e, 1]
                        fits = rmoved[m] + 1 <= ip[I_LLR_SPEED]
                        if resc_escort[b, m] == e and with_it and fits and pass_llr[r * W + c]:
                            resc_pos[b, m, 0] = r
                            resc_pos[b, m, 1] = c
                            # the escorting LLR intercepts a self-evacuating evacuee on its new cell
                            for o in range(N):
                                orr, occ = evac_pos[b, o, 0], evac_pos[b, o, 1]
                                if mode[b, o] == SELF and captures(r, c, orr, occ, fp[F_CAPTURE]):
                                    captured[b, o] = True
                                    mode[b, o] = GUIDED
                                    intercepted[b, o] = True
                                    capture_step[b, o] = tb + 1
                if r == goal[b, e, 0] and c == goal[b, e, 1]:
                    mode[b, e] = SAFE
                    safe_step[b, e] = tb + 1
                elif me == SELF:
                    for m in range(M):
                        if kinds[m] == KIND_LLR and captures(resc_pos[b, m, 0], resc_pos[b, m, 1], r, c, fp[F_CAPTURE]):
                            captured[b, e] = True
                            mode[b, e] = GUIDED
                            intercepted[b, e] = True
                            capture_step[b, e] = tb + 1
                            if resc_escort[b, m] < 0:
                                resc_escort[b, m] = e
                            break
        else:
            for e in range(N):
                if mode[b, e] == SELF or mode[b, e] == GUIDED:
                    r, c = evac_pos[b, e, 0], evac_pos[b, e, 1]
                    if burning[b, r * W + c]:
                        mode[b, e] = CASUALTY
            for m in range(M):
                es = resc_escort[b, m]
                if es >= 0 and mode[b, es] != GUIDED:
                    resc_escort[b, m] = -1
            t[b] = tb + 1
            # ---------------- observe, reward, termination ----------------
            observe_env(
                b,
                terrain,
                kinds,
                view,
                static,
                fp,
                ip,
                geo,
                burning,
                seen_fire,
                resc_pos,
                resc_heading,
                fov,
                evac_pos,
                mode,
                first_seen,
                in_view,
                seen_hlr,
                seen_llr,
                hazard_time,
                fov_steps,
                t,
                True,
            )
            ncap = 0
            for e in range(N):
                if captured[b, e]:
                    ncap += 1
            if ncap > 0:
                rew = fp[F_CCAP] * ncap
            else:
                rew = 0.0
                for e in range(N):
                    if mode[b, e] != SELF:
                        continue
                    l0 = 1.0 if seen_hlr[b, e] else 0.0
                    l1 = 1.0 if seen_llr[b, e] else 0.0
                    dnow = _llr_distance(b, e, kinds, resc_pos, evac_pos)
                    l2 = 0.0
                    if in_view[b, e] and seen_prev[b, e] and dnow < INF and prev_dist[b, e] < INF:
                        l2 = prev_dist[b, e] - dnow
                    rew += fp[F_C0] * l0 + fp[F_C1] * l1 + fp[F_C2] * l2
                rew = fp[F_ALPHA] * (rew - fp[F_C3] * tb)
            reward[b] = rew
            for e in range(N):
                seen_prev[b, e] = in_view[b, e]
                prev_dist[b, e] = _llr_distance(b, e, kinds, resc_pos, evac_pos)
            finished = True
            for e in range(N):
                me = mode[b, e]
                if me == SELF or (me == GUIDED and not stop_on_capture):
                    finished = False
            terminated[b] = finished
            truncated[b] = (not finished) and t[b] >= ip[I_MAX_STEPS]
            if finished or truncated[b]:
                done[b] = True
                outcome[b] = episode_outcome(b, mode, intercepted, truncated[b])


@njit(cache=True, parallel=True)
def step_kernel(
    phase,
    nchunks,
    actions,
    terrain,
    kinds,
    view,
    static,
    flam,
    fp,
    ip,
    geo,
    ring_dr,
    ring_dc,
    t,
    burning,
    seen_fire,
    rng_fire,
    rng_evac,
    done,
    outcome,
    reward,
    terminated,
    truncated,
    resc_pos,
    resc_heading,
    resc_escort,
    fov,
    evac_pos,
    evac_heading,
    evac_vel,
    panic,
    mode,
    goal,
    herd_angle,
    known_fire,
    known_count,
    evac_dist,
    field_mode,
    field_stamp,
    intercepted,
    capture_step,
    safe_step,
    first_seen,
    in_view,
    seen_hlr,
    seen_llr,
    seen_prev,
    prev_dist,
    hazard_time,
    fov_steps,
    captured,
):
    """Run phase 0 or 1 of ``_step_range`` for every environment with
    ``done[b] == False``, splitting the batch across threads (environments are independent, so
    the result does not depend on the thread count)."""
    B = t.shape[0]
    nch = min(B, nchunks)
    for ch in prange(nch):
        _step_range(
            phase,
            (ch * B) // nch,
            ((ch + 1) * B) // nch,
            actions,
            terrain,
            kinds,
            view,
            static,
            flam,
            fp,
            ip,
            geo,
            ring_dr,
            ring_dc,
            t,
            burning,
            seen_fire,
            rng_fire,
            rng_evac,
            done,
            outcome,
            reward,
            terminated,
            truncated,
            resc_pos,
            resc_heading,
            resc_escort,
            fov,
            evac_pos,
            evac_heading,
            evac_vel,
            panic,
            mode,
            goal,
            herd_angle,
            known_fire,
            known_count,
            evac_dist,
            field_mode,
            field_stamp,
            intercepted,
            capture_step,
            safe_step,
            first_seen,
            in_view,
            seen_hlr,
            seen_llr,
            seen_prev,
            prev_dist,
            hazard_time,
            fov_steps,
            captured,
        )


@njit(cache=True)
def _llr_distance(b, e, kinds, resc_pos, evac_pos):
    best = INF
    for m in range(kinds.shape[0]):
        if kinds[m] == KIND_LLR:
            d = math.sqrt((resc_pos[b, m, 0] - evac_pos[b, e, 0]) ** 2 + (resc_pos[b, m, 1] - evac_pos[b, e, 1]) ** 2)
            best = min(best, d)
    return best


@njit(cache=True)
def episode_outcome(b, mode, intercepted, trunc):
    """Outcome of a finished episode: casualty if any evacuee died, else
    intercepted if any was intercepted, else safe, else truncated."""
    N = mode.shape[1]
    anyc, anyi, alls = False, False, True
    for e in range(N):
        if mode[b, e] == CASUALTY:
            anyc = True
        if intercepted[b, e]:
            anyi = True
        if mode[b, e] != SAFE:
            alls = False
    return outcome_code(anyc, anyi, alls, trunc)


@njit(cache=True)
def observe_env(
    b,
    terrain,
    kinds,
    view,
    static,
    fp,
    ip,
    geo,
    burning,
    seen_fire,
    resc_pos,
    resc_heading,
    fov,
    evac_pos,
    mode,
    first_seen,
    in_view,
    seen_hlr,
    seen_llr,
    hazard_time,
    fov_steps,
    t,
    count_hazard,
):
    """Fields of view at the current positions, sightings of the evacuees,
    the shared fire map and the hazard-zone clock (spec sections 2, 4, 5)."""
    off_dr, off_dc, off_d, off_a, los_ptr, los_dr, los_dc = geo
    H, W = terrain.shape
    n = H * W
    terr = terrain.ravel()
    M = kinds.shape[0]
    N = evac_pos.shape[1]
    view_llr = static[S_VIEW_LLR]
    for m in range(M):
        f = fov[b, m]
        for i in range(n):
            f[i] = False
        r, c = resc_pos[b, m, 0], resc_pos[b, m, 1]
        if kinds[m] == KIND_HLR:
            square_fov(r, c, ip[I_HLR_FOV], H, W, f)
        else:
            los_fov(
                r,
                c,
                resc_heading[b, m],
                fp[F_LLR_FOV_R],
                fp[F_LLR_HALF],
                view_llr,
                H,
                W,
                off_dr,
                off_dc,
                off_d,
                off_a,
                los_ptr,
                los_dr,
                los_dc,
                f,
            )
        for i in range(n):
            if f[i] and burning[b, i]:
                seen_fire[b, i] = True
    for e in range(N):
        seen_hlr[b, e] = False
        seen_llr[b, e] = False
        me = mode[b, e]
        if me == SAFE or me == CASUALTY:
            in_view[b, e] = False
            continue
        i = evac_pos[b, e, 0] * W + evac_pos[b, e, 1]
        for m in range(M):
            k = kinds[m]
            if fov[b, m, i] and view[k, terr[i]]:
                if k == KIND_HLR:
                    seen_hlr[b, e] = True
                else:
                    seen_llr[b, e] = True
        in_view[b, e] = seen_hlr[b, e] or seen_llr[b, e]
        if in_view[b, e]:
            fov_steps[b, e] += 1
            if first_seen[b, e] < 0:
                first_seen[b, e] = t[b]
        if count_hazard:
            r, c = evac_pos[b, e, 0], evac_pos[b, e, 1]
            hz = fp[F_HAZARD]
            rad = int(math.floor(hz))
            hit = False
            for rr in range(max(0, r - rad), min(H, r + rad + 1)):
                for cc in range(max(0, c - rad), min(W, c + rad + 1)):
                    if burning[b, rr * W + cc] and (rr - r) ** 2 + (cc - c) ** 2 <= hz * hz + 1e-9:
                        hit = True
            if hit:
                hazard_time[b, e] += 1


@njit(cache=True, parallel=True)
def write_obs(
    idx,
    kinds,
    terrain,
    t,
    resc_pos,
    resc_heading,
    fov,
    evac_pos,
    evac_heading,
    in_view,
    seen_fire,
    max_steps,
    vec,
    grid,
):
    """Encode the shared observation of spec section 5 for envs ``idx``.

    vector: per rescuer (row, col, cos h, sin h) with positions scaled to
    [0, 1]; per evacuee (visible, row, col, cos h, sin h), zero unless seen;
    then t / T_max.  grid (uint8 0/1): terrain Types I..IV (static, written
    once by ``Sim``), one field of view per rescuer, the fire seen so far."""
    H, W = terrain.shape
    M = kinds.shape[0]
    N = evac_pos.shape[1]
    sr = 1.0 / max(H - 1, 1)
    sc = 1.0 / max(W - 1, 1)
    for j in prange(idx.shape[0]):
        b = idx[j]
        o = 0
        for m in range(M):
            vec[b, o] = resc_pos[b, m, 0] * sr
            vec[b, o + 1] = resc_pos[b, m, 1] * sc
            vec[b, o + 2] = math.cos(resc_heading[b, m])
            vec[b, o + 3] = math.sin(resc_heading[b, m])
            o += 4
        for e in range(N):
            if in_view[b, e]:
                vec[b, o] = 1.0
                vec[b, o + 1] = evac_pos[b, e, 0] * sr
                vec[b, o + 2] = evac_pos[b, e, 1] * sc
                vec[b, o + 3] = math.cos(evac_heading[b, e])
                vec[b, o + 4] = math.sin(evac_heading[b, e])
            else:
                for q in range(5):
                    vec[b, o + q] = 0.0
            o += 5
        vec[b, o] = min(1.0, t[b] / max_steps)
        for r in range(H):
            for c in range(W):
                i = r * W + c
                for m in range(M):
                    grid[b, 4 + m, r, c] = fov[b, m, i]
                grid[b, 4 + M, r, c] = seen_fire[b, i]


@njit(cache=True)
def on_llr_start(i, W, kinds, resc_start):
    """Is cell ``i`` the start cell of an LLR?"""
    for m in range(kinds.shape[0]):
        if kinds[m] == KIND_LLR and resc_start[m, 0] * W + resc_start[m, 1] == i:
            return True
    return False


@njit(cache=True)
def reset_kernel(
    idx,
    seeds,
    terrain,
    kinds,
    view,
    static,
    fp,
    ip,
    geo,
    origins,
    origin_ptr,
    origin_cand,
    pairs,
    start_ptr,
    start_cand,
    goal_ptr,
    goal_cand,
    comp,
    resc_start,
    episode_seed,
    t,
    burning,
    seen_fire,
    rng_fire,
    rng_evac,
    done,
    outcome,
    resc_pos,
    resc_heading,
    resc_escort,
    fov,
    evac_pos,
    evac_heading,
    evac_vel,
    panic,
    mode,
    goal,
    herd_angle,
    known_fire,
    known_count,
    evac_dist,
    field_mode,
    field_stamp,
    intercepted,
    capture_step,
    safe_step,
    first_seen,
    in_view,
    seen_hlr,
    seen_llr,
    seen_prev,
    prev_dist,
    hazard_time,
    fov_steps,
    origin_cell,
    hk,
    hv,
):
    """Start new episodes in envs ``idx`` with episode seeds ``seeds``.

    The scenario stream draws the fire origin and each evacuee's start/safe
    pair (and, with a randomisation radius, cells near them; spec section 6);
    the fire and evacuee streams are seeded from the same episode seed, so an
    episode depends on its seed alone."""
    H, W = terrain.shape
    n = H * W
    M = kinds.shape[0]
    N = evac_pos.shape[1]
    K = origins.shape[0]
    P = pairs.shape[0]
    scen = np.zeros(1, dtype=np.uint64)
    starts = np.empty((N, 2), dtype=np.int64)
    goals = np.empty((N, 2), dtype=np.int64)
    acc_evac = static[S_ACC_EVAC]
    blocked = acc_evac.copy()
    for j in range(idx.shape[0]):
        b = idx[j]
        s = seeds[j]
        episode_seed[b] = s
        rng_fire[b] = derive_seed(s, STREAM_FIRE)
        rng_evac[b] = derive_seed(s, STREAM_EVACUEE)
        scen[0] = derive_seed(s, STREAM_SCENARIO)
        ok = False
        orr, occ = 0, 0
        for _attempt in range(200):
            k = rand_int(scen, 0, K)
            q = origin_ptr[k] + rand_int(scen, 0, origin_ptr[k + 1] - origin_ptr[k])
            orr, occ = origin_cand[q, 0], origin_cand[q, 1]
            ok = True
            for e in range(N):
                p = rand_int(scen, 0, P)
                qs = start_ptr[p] + rand_int(scen, 0, start_ptr[p + 1] - start_ptr[p])
                qg = goal_ptr[p] + rand_int(scen, 0, goal_ptr[p + 1] - goal_ptr[p])
                starts[e, 0], starts[e, 1] = start_cand[qs, 0], start_cand[qs, 1]
                goals[e, 0], goals[e, 1] = goal_cand[qg, 0], goal_cand[qg, 1]
                si = starts[e, 0] * W + starts[e, 1]
                gi = goals[e, 0] * W + goals[e, 1]
                oi = orr * W + occ
                if si == gi or comp[si] < 0 or comp[si] != comp[gi] or si == oi or gi == oi:
                    ok = False
                elif on_llr_start(oi, W, kinds, resc_start):
                    ok = False  # the LLR would start in the fire
                else:
                    # refuse a start cut off from its safe zone by the burning
                    # origin at t=0 (spec section 1; matters for randomised draws)
                    blocked[oi] = False
                    distance_field(blocked, H, W, goals[e, 0], goals[e, 1], evac_dist[b, e], hk, hv)
                    blocked[oi] = acc_evac[oi]
                    if evac_dist[b, e, si] == INF:
                        ok = False
            if ok:
                break
        if not ok:  # unreachable in practice: fall back to the scenario's own cells
            orr, occ = origins[0, 0], origins[0, 1]
            for e in range(N):
                p = e % P
                starts[e, 0], starts[e, 1] = pairs[p, 0], pairs[p, 1]
                goals[e, 0], goals[e, 1] = pairs[p, 2], pairs[p, 3]
        origin_cell[b, 0] = orr
        origin_cell[b, 1] = occ
        for i in range(n):
            burning[b, i] = False
            seen_fire[b, i] = False
        burning[b, orr * W + occ] = True
        t[b] = 0
        done[b] = False
        outcome[b] = RUNNING
        for m in range(M):
            resc_pos[b, m, 0] = resc_start[m, 0]
            resc_pos[b, m, 1] = resc_start[m, 1]
            resc_heading[b, m] = 0.0
            resc_escort[b, m] = -1
        for e in range(N):
            evac_pos[b, e, 0], evac_pos[b, e, 1] = starts[e, 0], starts[e, 1]
            goal[b, e, 0], goal[b, e, 1] = goals[e, 0], goals[e, 1]
            evac_heading[b, e] = math.atan2(-(goals[e, 0] - starts[e, 0]), goals[e, 1] - starts[e, 1])
            evac_vel[b, e, 0] = 0.0
            evac_vel[b, e, 1] = 0.0
            panic[b, e] = fp[F_PANIC0] if ip[I_PANIC_ON] != 0 else 0.0
            mode[b, e] = SELF
            herd_angle[b, e] = (2.0 * rand_u01(rng_evac, b) - 1.0) * math.pi
            for i in range(n):
                known_fire[b, e, i] = False
            known_count[b, e] = 0
            distance_field(acc_evac, H, W, goals[e, 0], goals[e, 1], evac_dist[b, e], hk, hv)
            field_mode[b, e] = FIELD_OWN
            field_stamp[b, e] = 0
            intercepted[b, e] = False
            capture_step[b, e] = -1
            safe_step[b, e] = -1
            first_seen[b, e] = -1
            hazard_time[b, e] = 0
            fov_steps[b, e] = 0
        observe_env(
            b,
            terrain,
            kinds,
            view,
            static,
            fp,
            ip,
            geo,
            burning,
            seen_fire,
            resc_pos,
            resc_heading,
            fov,
            evac_pos,
            mode,
            first_seen,
            in_view,
            seen_hlr,
            seen_llr,
            hazard_time,
            fov_steps,
            t,
            False,
        )
        for e in range(N):
            seen_prev[b, e] = in_view[b, e]
            prev_dist[b, e] = _llr_distance(b, e, kinds, resc_pos, evac_pos)
