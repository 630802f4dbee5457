"""The structured arguments of the core's kernels: state, parameters, map tables.

Three named tuples hold everything the kernels read and write, by name:

- :class:`State`: all per-environment state, arrays with leading dimension B.
  Its fields and their shapes are listed once, in :data:`STATE_FIELDS`; adding
  a state array means adding a line there and using it in a kernel.
- :class:`Params`: the configuration's numbers, by name (:func:`build_params`);
  the evacuee model's are one :class:`~fireevac.core.evacuee.EvacueeParams`
  (``Params.evacuee``).
- :class:`Tables`: what is fixed per map and scenario: terrain, per-agent
  access and view masks, line-of-sight offsets, scenario candidate cells
  (:func:`build_tables`).

The kernels do not take the named tuples themselves: :func:`kernel_view` wraps the same
arrays and numbers in a Numba struct passed by reference (:class:`KernelState`,
:class:`KernelParams`, :class:`KernelTables`), so that a kernel receives one pointer per
argument instead of every field (with ``NUMBA_DISABLE_JIT=1`` the kernels run as Python
and take the named tuples).
"""

from __future__ import annotations

import math
from collections import namedtuple

import numba
import numpy as np
from numba.core import types as nbtypes
from numba.experimental import structref

from fireevac.config import SimConfig
from fireevac.core.evacuee import evacuee_params
from fireevac.core.vision import los_table
from fireevac.world.maps import CityMap
from fireevac.world.scenario import Scenario, access_mask, components
from fireevac.world.terrain import EVACUEE, HLR, LLR

KIND_HLR, KIND_LLR = HLR, LLR
"""Codes of the rescuer kinds in ``Tables.kinds`` (also their rows of the terrain tables)."""
FIELD_OWN, FIELD_JOINT, FIELD_TRUE = 1, 2, 3
"""Which passable mask an evacuee's distance field was computed over (0: none
yet): its own knowledge of the fire (self mode), cells both it and the LLR may
use with the true fire (guided), or its own cells with the true fire (guided
fallback)."""

# ----------------------------------------------------------------------------
# state
# ----------------------------------------------------------------------------
STATE_FIELDS: dict[str, tuple[tuple[str, ...], type]] = {
    # episode
    "episode_seed": (("B",), np.uint64),
    "t": (("B",), np.int64),
    "rng_fire": (("B",), np.uint64),
    "rng_evac": (("B",), np.uint64),
    "done": (("B",), np.bool_),
    "outcome": (("B",), np.int8),
    "reward": (("B",), np.float64),
    "terminated": (("B",), np.bool_),
    "truncated": (("B",), np.bool_),
    "origin_cell": (("B", 2), np.int64),
    # fire: the truth and what the rescuers have seen of it
    "burning": (("B", "cells"), np.bool_),
    "seen_fire": (("B", "cells"), np.bool_),
    # rescuers
    "resc_pos": (("B", "M", 2), np.int64),
    "resc_heading": (("B", "M"), np.float64),
    "resc_escort": (("B", "M"), np.int64),
    "fov": (("B", "M", "cells"), np.bool_),
    # evacuees
    "evac_pos": (("B", "N", 2), np.int64),
    "evac_heading": (("B", "N"), np.float64),
    "evac_vel": (("B", "N", 2), np.float64),
    "panic": (("B", "N"), np.float64),
    "panic_factors": (("B", "N", 5), np.float64),  # d1..d4 and the calm of this step's panic update (NaN: none)
    "mode": (("B", "N"), np.int8),
    "goal": (("B", "N", 2), np.int64),
    "herd_angle": (("B", "N"), np.float64),
    "known_fire": (("B", "N", "cells"), np.bool_),
    "known_count": (("B", "N"), np.int64),
    "evac_dist": (("B", "N", "cells"), np.float64),
    "field_mode": (("B", "N"), np.int8),
    "field_stamp": (("B", "N"), np.int64),
    "resc_memory_pos": (("B", "N", "M", 2), np.int64),  # where the evacuee last saw each rescuer ...
    "resc_memory_step": (("B", "N", "M"), np.int64),  # ... and when (-1: never)
    # interception, sightings and the clocks of the metrics
    "captured": (("B", "N"), np.bool_),
    "intercepted": (("B", "N"), np.bool_),
    "capture_step": (("B", "N"), np.int64),
    "safe_step": (("B", "N"), np.int64),
    "first_seen": (("B", "N"), np.int64),
    "in_view": (("B", "N"), np.bool_),
    "seen_hlr": (("B", "N"), np.bool_),
    "seen_llr": (("B", "N"), np.bool_),
    "seen_prev": (("B", "N"), np.bool_),
    "prev_dist": (("B", "N"), np.float64),
    "hazard_time": (("B", "N"), np.int64),
    "fov_steps": (("B", "N"), np.int64),
}
"""Every state array: its shape (``B`` environments, ``M`` rescuers, ``N``
evacuees, ``cells`` = H * W) and dtype."""

State = namedtuple("State", list(STATE_FIELDS))
State.__doc__ = "All per-environment state of B environments (fields: :data:`STATE_FIELDS`)."


class Struct(nbtypes.StructRef):
    """A Numba struct passed by reference: a kernel receives one pointer, not every field."""

    def preprocess_fields(self, fields):
        return tuple((name, nbtypes.unliteral(typ)) for name, typ in fields)


@structref.register
class StateStruct(Struct):
    """Numba type of :class:`KernelState`."""


class KernelState(structref.StructRefProxy):
    """The kernels' view of a :class:`State`: the same arrays, in one struct passed by reference
    (a named tuple of 40 arrays would be flattened into hundreds of arguments of every kernel,
    which makes compiling the core much slower)."""


structref.define_proxy(KernelState, StateStruct, list(STATE_FIELDS))


@structref.register
class TablesStruct(Struct):
    """Numba type of :class:`KernelTables`."""


class KernelTables(structref.StructRefProxy):
    """The kernels' view of :class:`Tables` (the same arrays, passed by reference)."""


def kernel_view(value: State | Tables | Params):
    """The struct the kernels take for a :class:`State`, :class:`Tables` or :class:`Params` (the
    same arrays and numbers).  With ``NUMBA_DISABLE_JIT=1`` the kernels run as Python and take
    the named tuple itself."""
    if numba.config.DISABLE_JIT:
        return value
    proxy = {State: KernelState, Tables: KernelTables, Params: KernelParams}[type(value)]
    return proxy(*value)


def allocate_state(B: int, H: int, W: int, M: int, N: int) -> State:
    """Zeroed state of B environments; every env starts ``done`` until reset."""
    sizes = {"B": B, "M": M, "N": N, "cells": H * W}
    arrays = {}
    for name, (dims, dtype) in STATE_FIELDS.items():
        shape = tuple(sizes.get(d, d) for d in dims)
        arrays[name] = np.ones(shape, dtype) if name == "done" else np.zeros(shape, dtype)
    return State(**arrays)


# ----------------------------------------------------------------------------
# parameters
# ----------------------------------------------------------------------------
def _param_values(cfg: SimConfig, H: int, W: int) -> dict[str, float | int | bool]:
    """The kernels' parameters of ``cfg`` on an H x W map, by name (the one list of them:
    :class:`Params` takes its fields from it); the evacuee model's numbers are one
    :class:`~fireevac.core.evacuee.EvacueeParams` (:func:`~fireevac.core.evacuee.evacuee_params`)."""
    rw = cfg.reward
    return dict(
        hazard_radius=float(cfg.fire.hazard_radius),
        evacuee=evacuee_params(cfg.evacuee, H, W),
        guide_fire_margin=float(cfg.llr.guide_fire_margin),
        hlr_speed=int(cfg.hlr.speed),
        hlr_fov_radius=int(cfg.hlr.fov_radius),
        hlr_action_radius=float(cfg.hlr.action_radius),
        llr_speed=int(cfg.llr.speed),
        llr_fov_radius=float(cfg.llr.fov_radius),
        llr_fov_half_angle=float(cfg.llr.fov_half_angle),
        llr_action_radius=float(cfg.llr.action_radius),
        capture_radius=float(cfg.llr.capture_radius),
        c0=float(rw.c0),
        c1=float(rw.c1),
        c2=float(rw.c2),
        c3=float(rw.c3),
        c_capture=float(rw.c_capture),
        alpha=float(cfg.alpha),
        max_steps=int(cfg.max_steps),
        stop_on_capture=bool(cfg.stop_on_capture),
        crowd_clustered=bool(cfg.crowd.start == "clustered"),
        cell_capacity=int(cfg.crowd.cell_capacity),
    )


Params = namedtuple("Params", list(_param_values(SimConfig(), 2, 2)))
Params.__doc__ = "The configuration's numbers the kernels use, by name (see :class:`fireevac.config.SimConfig`)."


def build_params(cfg: SimConfig, H: int, W: int) -> Params:
    """The kernels' parameters of ``cfg`` on an H x W map."""
    return Params(**_param_values(cfg, H, W))


@structref.register
class ParamsStruct(Struct):
    """Numba type of :class:`KernelParams`."""


class KernelParams(structref.StructRefProxy):
    """The kernels' view of :class:`Params` (passed by reference)."""


structref.define_proxy(KernelParams, ParamsStruct, list(Params._fields))


# ----------------------------------------------------------------------------
# per-map tables
# ----------------------------------------------------------------------------
Tables = namedtuple(
    "Tables",
    [
        "terrain",  # (H, W) int64 terrain codes
        "kinds",  # (M,) KIND_HLR / KIND_LLR per rescuer
        "sees_into",  # (3, 5) bool: may agent kind k see into terrain type j
        "acc_hlr",  # (cells,) bool: the HLR may fly over the cell (fire does not stop it)
        "acc_llr",  # (cells,) bool: the LLR may enter the cell (without fire)
        "acc_evac",  # (cells,) bool: the evacuee may enter the cell (without fire)
        "view_llr",  # (cells,) bool: the LLR sees through the cell
        "view_evac",  # (cells,) bool: the evacuee sees through the cell
        "sight_dr",  # line-of-sight offsets within the largest view radius, nearest first ...
        "sight_dc",
        "sight_dist",  # ... their length
        "sight_angle",  # ... and direction
        "sight_ptr",  # CSR: cells the line to offset j crosses are sight_line_*[ptr[j]:ptr[j+1]]
        "sight_line_dr",
        "sight_line_dc",
        "ring_dr",  # every offset of the map, nearest first (nearest passable cell)
        "ring_dc",
        "resc_start",  # (M, 2) rescuer start cells
        "component",  # (cells,) connected component of the evacuee's cells, -1 if inaccessible
        "origins",  # (K, 2) scenario fire origins
        "origin_ptr",  # CSR: candidate origin cells of origin k within fire_radius
        "origin_cells",
        "pairs",  # (P, 4) scenario start/safe pairs
        "start_ptr",  # CSR: candidate start cells of pair p within pair_radius
        "start_cells",
        "goal_ptr",  # CSR: candidate safe cells of pair p within pair_radius
        "goal_cells",
        "crowd_ptr",  # CSR: a clustered crowd's candidate start cells, per region (empty unless clustered)
        "crowd_cells",
        "crowd_goals",  # (Z, 2) the safe zones a clustered crowd heads for
    ],
)
Tables.__doc__ = "What is fixed per map, team and scenario (see :func:`build_tables`)."
structref.define_proxy(KernelTables, TablesStruct, list(Tables._fields))


def ring_table(H: int, W: int) -> tuple[np.ndarray, np.ndarray]:
    """All offsets covering an HxW map, nearest first (ties by angle)."""
    R = max(H, W)
    dr, dc = np.meshgrid(np.arange(-R, R + 1), np.arange(-R, R + 1), indexing="ij")
    dr, dc = dr.ravel(), dc.ravel()
    order = np.lexsort((np.arctan2(-dr, dc), dr * dr + dc * dc))
    return dr[order].astype(np.int64), dc[order].astype(np.int64)


def candidates(centres: np.ndarray, radius: float, allowed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each centre, the allowed cells within Euclidean ``radius`` (CSR).
    Radius 0 gives the centre itself, so Env-I is the r = 0 case."""
    H, W = allowed.shape
    ptr, cells = [0], []
    for r, c in centres:
        r, c = int(r), int(c)
        if radius <= 0:
            cells.append(np.array([[r, c]], dtype=np.int64))
        else:
            R = int(math.floor(radius))
            rows, cols = np.mgrid[max(0, r - R) : min(H, r + R + 1), max(0, c - R) : min(W, c + R + 1)]
            keep = ((rows - r) ** 2 + (cols - c) ** 2 <= radius * radius + 1e-9) & allowed[rows, cols]
            found = np.column_stack([rows[keep], cols[keep]]).astype(np.int64)  # row-major, as the box is read
            cells.append(found if len(found) else np.array([[r, c]], dtype=np.int64))
        ptr.append(ptr[-1] + len(cells[-1]))
    out = np.concatenate(cells) if cells else np.zeros((0, 2), dtype=np.int64)
    return np.array(ptr, dtype=np.int64), out.reshape(-1, 2)


def build_tables(cfg: SimConfig, city: CityMap, scenario: Scenario) -> Tables:
    """The per-map tables of ``city`` and ``scenario`` for the team of ``cfg``."""
    H, W = city.shape
    terrain = np.ascontiguousarray(city.terrain.astype(np.int64))
    cell_types = terrain.ravel()
    access, view = cfg.terrain.access_array(), cfg.terrain.view_array()
    # only offsets that can land inside the map: a view radius beyond its diagonal sees the same
    # cells, and the table (quadratic in the radius) stops growing there
    sight = los_table(max(cfg.evacuee.view_radius, cfg.llr.fov_radius), (H, W))
    ring_dr, ring_dc = ring_table(H, W)
    acc_evac_grid = access_mask(city, cfg.terrain, EVACUEE)
    origins = scenario.fire_origins.astype(np.int64)
    pairs = scenario.pairs.astype(np.int64)
    origin_ptr, origin_cells = candidates(origins, cfg.fire_radius, np.ones((H, W), dtype=np.bool_))
    start_ptr, start_cells = candidates(pairs[:, :2], cfg.pair_radius, acc_evac_grid)
    goal_ptr, goal_cells = candidates(pairs[:, 2:], cfg.pair_radius, acc_evac_grid)
    M = len(cfg.rescuers)
    crowd_ptr, crowd_cells, crowd_goals = crowd_tables(cfg, city, scenario, acc_evac_grid)
    return Tables(
        terrain,
        np.array([KIND_HLR if k == "hlr" else KIND_LLR for k in cfg.rescuers], dtype=np.int64),
        view,
        access[HLR][cell_types],
        access[LLR][cell_types],
        access[EVACUEE][cell_types],
        view[LLR][cell_types],
        view[EVACUEE][cell_types],
        *sight,
        ring_dr,
        ring_dc,
        np.array([scenario.rescuer_starts[k] for k in cfg.rescuers], dtype=np.int64).reshape(M, 2),
        components(acc_evac_grid).ravel().astype(np.int64),
        origins,
        origin_ptr,
        origin_cells,
        pairs,
        start_ptr,
        start_cells,
        goal_ptr,
        goal_cells,
        crowd_ptr,
        crowd_cells,
        crowd_goals,
    )


def crowd_tables(
    cfg: SimConfig, city: CityMap, scenario: Scenario, acc_evac: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The start regions (CSR: ``ptr``, ``cells``) and safe zones ``(Z, 2)`` of a clustered crowd
    (``cfg.crowd``, docs/model.md "Episode start"); empty unless ``crowd.start == "clustered"``.

    The centre, radius and safe zones come from the configuration, else from the scenario's
    ``crowd`` region, else: one region per scenario pair around its start (each episode draws
    one), radius :data:`fireevac.config.CROWD_RADIUS`, and the distinct safe zones of the pairs.
    A region holds the evacuee-accessible cells within the radius of its centre that are connected
    to it (a start across a wall could never reach a safe zone the centre reaches)."""
    from fireevac.config import CROWD_RADIUS
    from fireevac.world.scenario import check_crowd_cells

    empty = (np.zeros(1, dtype=np.int64), np.zeros((0, 2), dtype=np.int64), np.zeros((0, 2), dtype=np.int64))
    crowd = cfg.crowd
    if crowd.start != "clustered":
        return empty
    region = scenario.crowd
    check_crowd_cells(crowd.centre or None, crowd.safe_zones, city, cfg.terrain, "configuration", "crowd.")
    centre = tuple(crowd.centre) or (region.centre if region is not None else None)
    radius = crowd.radius
    if radius is None:
        radius = region.radius if region is not None and region.radius is not None else CROWD_RADIUS
    zones = tuple(crowd.safe_zones) or (region.safe_zones if region is not None else None)
    if not zones:
        zones = tuple(dict.fromkeys((int(p[2]), int(p[3])) for p in scenario.pairs))
    centres = np.array([centre], dtype=np.int64) if centre is not None else scenario.pairs[:, :2].astype(np.int64)
    labels = components(acc_evac)
    ptr, cells = [0], []
    for r, c in centres:
        cand_ptr, cand = candidates(np.array([[r, c]]), float(radius), acc_evac)
        keep = cand[labels[cand[:, 0], cand[:, 1]] == labels[r, c]]
        cells.append(keep)
        ptr.append(ptr[-1] + len(keep))
    return (
        np.array(ptr, dtype=np.int64),
        np.concatenate(cells).astype(np.int64).reshape(-1, 2),
        np.array(zones, dtype=np.int64).reshape(-1, 2),
    )
