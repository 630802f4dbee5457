"""The self-evacuating evacuee's decision (spec section 3): the one home of its rules.

:func:`evacuee_step` runs the whole sequence of one step, from the panic factors d1..d4 (with
their clips) through the panic update and the panic-driven freeze to the mix of v_opt with the
herd heading and the choice of the neighbour to step to.  Two callers feed it:

- the simulation core (``kernels.self_evacuation_move``) with the truth: what the evacuee
  perceives in its own view, its neighbours, the rescuers it sees and remembers, and v_opt
  around the fire it knows of;
- the scripted team's belief (``policies.scripted.propagate_particles``) with what the team
  believes: a particle is alone, d3 is seen fire near it, v_opt is the static shortest path, and
  no rescuer calms or pulls it.

Its numbers are one struct, :class:`EvacueeParams`, built from the configuration's
:class:`~fireevac.config.EvacueeConfig` and the map's size by :func:`evacuee_params`.  v_opt is
asked for through a callback (``velocity(route)``) only when the evacuee does not freeze: for the
core it is a distance field kept exact as the fire grows, the costly part of the step.

A leaf of the core: it imports only ``world.grid``.  Angles use ``x = col`` (east) and ``y = -row``
(north), counter-clockwise.
"""

from __future__ import annotations

import math
from collections import namedtuple

from numba import njit

from fireevac.world.grid import DANG, INF, angle_diff, can_step

EvacueeParams = namedtuple(
    "EvacueeParams",
    [
        "view_radius",
        "panic_init",
        "panic_enabled",
        "d2_mean",
        "d2_std",
        "d4_mean",
        "d4_std",
        "herd_turn_std",
        "freeze_speed",
        "freeze_panic",
        "freeze_exponent",
        "freeze_max",
        "max_turn",
        "herd_radius",
        "discomfort_threshold",
        "rescuer_calm",
        "rescuer_pull",
        "rescuer_memory",
        "diagonal",  # the map's diagonal, which scales d1 (:func:`map_diagonal`)
    ],
)
EvacueeParams.__doc__ = "The evacuee model's numbers (:class:`~fireevac.config.EvacueeConfig`) on one map."

Perception = namedtuple(
    "Perception",
    [
        "d1",  # the distance factor (:func:`exit_distance_factor`)
        "fire_in_view",  # d3: fire in view
        "rescuer_in_view",  # a rescuer in view calms it by ``rescuer_calm``
        "neighbours",  # neighbours in view within ``herd_radius`` (0: alone)
        "d2",  # with neighbours: their velocity misalignment ...
        "d4",  # ... and their share in discomfort
        "herd_x",  # with neighbours, the herd heading: their mean heading ...
        "herd_y",
        "herd_angle",  # ... alone, the angle of its own random walk
        "toward_x",  # unit vector toward the LLR it remembers ...
        "toward_y",
        "remembered",  # ... if it remembers one (else it is not pulled)
    ],
)
Perception.__doc__ = "What the evacuee knows at the start of its step, the input of :func:`evacuee_step`."


def map_diagonal(H: int, W: int) -> float:
    """The diagonal of an H x W map in cells (at least 1): the length that scales d1."""
    return max(math.hypot(H - 1, W - 1), 1.0)


def evacuee_params(ev, H: int, W: int) -> EvacueeParams:
    """The :class:`EvacueeParams` of the evacuee configuration ``ev`` on an H x W map."""
    return EvacueeParams(
        view_radius=float(ev.view_radius),
        panic_init=float(ev.panic_init),
        panic_enabled=bool(ev.panic_enabled),
        d2_mean=float(ev.d2_mean),
        d2_std=float(ev.d2_std),
        d4_mean=float(ev.d4_mean),
        d4_std=float(ev.d4_std),
        herd_turn_std=float(ev.herd_turn_std),
        freeze_speed=float(ev.freeze_speed),
        freeze_panic=float(ev.freeze_panic),
        freeze_exponent=float(ev.freeze_exponent),
        freeze_max=float(ev.freeze_max),
        max_turn=float(ev.max_turn),
        herd_radius=float(ev.herd_radius),
        discomfort_threshold=float(ev.discomfort_threshold),
        rescuer_calm=float(ev.rescuer_calm),
        rescuer_pull=float(ev.rescuer_pull),
        rescuer_memory=int(ev.rescuer_memory),
        diagonal=map_diagonal(H, W),
    )


@njit(cache=True)
def exit_distance_factor(r, c, gr, gc, diagonal):
    """d1: the evacuee's straight-line distance from (r, c) to its safe zone (gr, gc) over the
    map's diagonal, at most 1 (spec section 3)."""
    return min(1.0, math.sqrt((r - gr) ** 2 + (c - gc) ** 2) / diagonal)


@njit(cache=True)
def herd_turn(prm, angle, z):
    """The herd heading's random walk: ``angle`` turned by ``herd_turn_std`` times the normal ``z``."""
    return angle + prm.herd_turn_std * z


@njit(cache=True)
def lone_social_factors(prm, z2, z4):
    """d2 and d4 of an evacuee without neighbours in view: noisy draws (normals z2, z4) around
    their means, clipped to [0, 1] (spec sections 3 and 7)."""
    d2 = min(1.0, max(0.0, prm.d2_mean + prm.d2_std * z2))
    d4 = min(1.0, max(0.0, prm.d4_mean + prm.d4_std * z4))
    return d2, d4


@njit(cache=True)
def panic_update(gamma, d1, d2, d3, d4, calm):
    """Trivedi & Rao's panic recursion gamma(t) = (gamma(t-1) + delta(t)) / 2 with
    delta(t) = mean(d1..d4), lowered by ``calm`` (clipped at 0) when a rescuer is in
    view (spec section 3, v2; ``calm = 0`` is the v1 rule)."""
    return 0.5 * (gamma + max(0.0, 0.25 * (d1 + d2 + d3 + d4) - calm))


@njit(cache=True)
def freeze_probability(gamma, freeze_panic, freeze_exponent, freeze_max):
    """Probability that an evacuee with panic ``gamma`` freezes this step (spec section 3,
    v2): ``p_max * clip((gamma - g_f) / (1 - g_f), 0, 1) ** k``, 0 while ``gamma <= g_f``."""
    if gamma <= freeze_panic or freeze_panic >= 1.0:
        return 0.0
    return freeze_max * min(1.0, (gamma - freeze_panic) / (1.0 - freeze_panic)) ** freeze_exponent


@njit(cache=True)
def pulled_heading(hx, hy, tx, ty, pull):
    """The herd heading (hx, hy) pulled toward the unit vector (tx, ty) to a remembered
    rescuer with weight ``pull``, normalised (spec section 3, v2); (0, 0) if they cancel."""
    x, y = (1.0 - pull) * hx + pull * tx, (1.0 - pull) * hy + pull * ty
    norm = math.sqrt(x * x + y * y)
    if norm <= 1e-9:
        return 0.0, 0.0
    return x / norm, y / norm


@njit(cache=True)
def mix_velocity(gamma, ox, oy, hx, hy):
    """The evacuee's desired velocity: (1 - gamma) v_opt + gamma v_herd."""
    return (1.0 - gamma) * ox + gamma * hx, (1.0 - gamma) * oy + gamma * hy


@njit(cache=True)
def choose_move(passable, H, W, r, c, vx, vy, freeze_speed, max_turn):
    """The direction the evacuee steps in for desired velocity (vx, vy), or -1:
    it freezes below ``freeze_speed``; otherwise the steppable neighbour
    closest in angle to v, within ``max_turn`` of it (spec section 3)."""
    speed = math.sqrt(vx * vx + vy * vy)
    best_k = -1
    if speed >= freeze_speed:
        va = math.atan2(vy, vx)
        best = INF
        for k in range(8):
            ad = angle_diff(DANG[k], va)
            if ad <= max_turn + 1e-9 and ad < best - 1e-12 and can_step(passable, H, W, r, c, k):
                best, best_k = ad, k
    return best_k


@njit(cache=True, inline="always")
def evacuee_step(prm, gamma, seen, z2, z4, u_freeze, velocity, route, passable, H, W, r, c):
    """One step of a self-evacuating evacuee on (r, c) with panic ``gamma`` that knows ``seen``
    (a :class:`Perception`): d2 and d4 from its neighbours, or alone :func:`lone_social_factors`
    of the normals z2, z4; the panic update (:func:`panic_update`, calmed by a rescuer in view;
    0 with panic off); it freezes when the uniform ``u_freeze`` falls below
    :func:`freeze_probability`, else it steps by :func:`choose_move` over ``passable`` toward
    :func:`mix_velocity` of v_opt, ``velocity(route)``, and the herd heading (the neighbours', or
    alone its own random walk) pulled toward the LLR it remembers (:func:`pulled_heading`).  What
    only a moving evacuee needs is worked out after the freeze.

    Returns (direction or -1 to stay, the new panic, (d1, d2, d3, d4, calm): the panic update's
    inputs).  Inlined into its callers, so that ``velocity`` is resolved when they compile (a
    function passed by value would keep them out of Numba's cache)."""
    alone = seen.neighbours == 0
    d2, d4 = lone_social_factors(prm, z2, z4) if alone else (seen.d2, seen.d4)
    d3 = 1.0 if seen.fire_in_view else 0.0
    calm = prm.rescuer_calm if seen.rescuer_in_view else 0.0
    panic = panic_update(gamma, seen.d1, d2, d3, d4, calm) if prm.panic_enabled else 0.0
    factors = (seen.d1, d2, d3, d4, calm)
    if u_freeze < freeze_probability(panic, prm.freeze_panic, prm.freeze_exponent, prm.freeze_max):
        return -1, panic, factors  # frozen by panic
    if alone:
        herd_x, herd_y = math.cos(seen.herd_angle), math.sin(seen.herd_angle)
    else:
        herd_x, herd_y = seen.herd_x, seen.herd_y
    if seen.remembered and prm.rescuer_pull > 0.0:
        herd_x, herd_y = pulled_heading(herd_x, herd_y, seen.toward_x, seen.toward_y, prm.rescuer_pull)
    opt_x, opt_y = velocity(route)
    vx, vy = mix_velocity(panic, opt_x, opt_y, herd_x, herd_y)
    return choose_move(passable, H, W, r, c, vx, vy, prm.freeze_speed, prm.max_turn), panic, factors
