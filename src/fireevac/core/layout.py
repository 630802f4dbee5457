"""The one description of the observation and joint-action layout (spec sections 4 and 5).

Everything that reads or writes an observation or a joint action by position
(the core's ``Sim``, the Gymnasium/PettingZoo spaces, the scripted team, the
network's feature code, imitation) takes the positions from here.

Observation (one environment, shared by every rescuer), for M rescuers and N
evacuees (:class:`ObservationLayout`; it does not depend on the rescuers' kinds):

- vector, float32, ``4M + 5N + 1`` entries: one record per rescuer in team
  order, :data:`RESCUER_FIELDS` = (row, col, cos, sin); one record per evacuee,
  :data:`EVACUEE_FIELDS` = (visible, row, col, cos, sin), all zero unless a
  rescuer sees it this step; then :data:`TIME_FIELD`, ``min(1, t / T_max)``.
  Rows and cols are scaled to [0, 1] by ``H - 1`` and ``W - 1``, cos/sin of the
  heading lie in [-1, 1], the visible flag is 0 or 1.
- grid, uint8 0/1, ``4 + M + 1`` channels of H x W: the static terrain masks
  of :data:`TERRAIN_TYPES` (Types I..IV, open ground is all zero), one field
  of view per rescuer in team order, the fire seen so far.

Joint action (:class:`Layout`, which adds the kinds and the action radii):
per rescuer in team order its :data:`ACTION_COMPONENTS`, HLR ``(r, theta)``,
LLR ``(r, theta, psi)``, concatenated; ``r`` in [0, R] with R the kind's
``action_radius``, angles in [-pi, pi].  The core's per-rescuer ``(B, M, 3)``
array holds the components at :data:`RESCUER_ACTION` positions (psi unused by
an HLR); :attr:`Layout.joint_slots` maps one to the other.

Names: rescuers are named by :func:`agent_names` (``"hlr"``, ``"llr"`` for the
default team; ``"hlr_0"``, ``"llr_0"``, ``"llr_1"``... for any team with two
agents of a kind), evacuees the same way (``"evacuee"`` alone, else
``"evacuee_0"``, ``"evacuee_1"``...);
a vector entry is ``"<agent>.<field>"`` or ``"time"``, a grid channel
``"terrain.type_i"``..., ``"fov.<rescuer>"`` or ``"seen_fire"``, a joint action
component ``"<rescuer>.<component>"``.

A leaf module: it imports only the terrain codes of ``fireevac.world.terrain``.
"""

from __future__ import annotations

import math
from collections import namedtuple
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fireevac.world.terrain import TYPE_I, TYPE_II, TYPE_III, TYPE_IV

RESCUER_KINDS: tuple[str, ...] = ("hlr", "llr")
"""The rescuer kinds a team may hold."""

RESCUER_FIELDS: tuple[str, ...] = ("row", "col", "cos", "sin")
"""Fields of one rescuer's record in the observation vector: position scaled to [0, 1], heading."""
EVACUEE_FIELDS: tuple[str, ...] = ("visible", "row", "col", "cos", "sin")
"""Fields of one evacuee's record in the observation vector (all zero unless it is in view)."""
TIME_FIELD = "time"
"""Name of the last vector entry, ``min(1, t / T_max)``."""
RESCUER_ROW, RESCUER_COL, RESCUER_COS, RESCUER_SIN = (RESCUER_FIELDS.index(f) for f in ("row", "col", "cos", "sin"))
"""Offsets of the fields inside a rescuer's record (``kernels.write_obs`` reads them)."""
EVACUEE_VISIBLE, EVACUEE_ROW, EVACUEE_COL, EVACUEE_COS, EVACUEE_SIN = (
    EVACUEE_FIELDS.index(f) for f in ("visible", "row", "col", "cos", "sin")
)
"""Offsets of the fields inside an evacuee's record."""

ObsOffsets = namedtuple(
    "ObsOffsets", ["rescuer_base", "rescuer_stride", "evacuee_base", "evacuee_stride", "time_index", "fov_base",
                   "fire_channel"],
)  # fmt: skip
ObsOffsets.__doc__ = "Where ``kernels.write_obs`` writes each record (from :meth:`ObservationLayout.offsets`)."

_FIELD_LOW = {"visible": 0.0, "row": 0.0, "col": 0.0, "cos": -1.0, "sin": -1.0, TIME_FIELD: 0.0}
_FIELD_HIGH = {"visible": 1.0, "row": 1.0, "col": 1.0, "cos": 1.0, "sin": 1.0, TIME_FIELD: 1.0}

TERRAIN_TYPES: tuple[int, ...] = (TYPE_I, TYPE_II, TYPE_III, TYPE_IV)
"""Terrain codes of the static grid channels, in channel order (channel k is the mask of TERRAIN_TYPES[k])."""
TERRAIN_CHANNEL_NAMES: tuple[str, ...] = ("terrain.type_i", "terrain.type_ii", "terrain.type_iii", "terrain.type_iv")
"""Names of the static terrain channels."""
TERRAIN_CHANNELS = len(TERRAIN_TYPES)
"""The first ``TERRAIN_CHANNELS`` grid channels are the static terrain masks, for every team."""
FIRE_CHANNEL_NAME = "seen_fire"
"""Name of the last grid channel, the fire seen so far by any rescuer."""

RESCUER_ACTION: tuple[str, ...] = ("r", "theta", "psi")
"""Components of the core's per-rescuer ``(B, M, 3)`` action array, in order."""
ACTION_COMPONENTS: dict[str, tuple[str, ...]] = {"hlr": ("r", "theta"), "llr": ("r", "theta", "psi")}
"""Components of each rescuer kind's action, in the order of the joint vector (spec section 4)."""


def agent_names(kinds: tuple[str, ...] | list[str]) -> list[str]:
    """Names for agents of the given kinds in order.  A team with at most one agent of each kind
    (the paper's ``("hlr", "llr")``, one evacuee) calls each by its kind (``"hlr"``, ``"llr"``,
    ``"evacuee"``); any other team numbers every agent within its kind from 0, in team order
    (``("hlr", "llr", "llr")``: ``"hlr_0"``, ``"llr_0"``, ``"llr_1"``)."""
    kinds = list(kinds)
    if len(set(kinds)) == len(kinds):
        return kinds
    seen: dict[str, int] = {}
    names = []
    for kind in kinds:
        k = seen.get(kind, 0)
        names.append(f"{kind}_{k}")
        seen[kind] = k + 1
    return names


def record_slice(fields: tuple[str, ...], first: str, last: str) -> slice:
    """Slice of the consecutive fields ``first``..``last`` within one record of ``fields``
    (e.g. ``record_slice(EVACUEE_FIELDS, "row", "col")`` is ``slice(1, 3)``)."""
    a, b = fields.index(first), fields.index(last)
    if b < a:
        raise ValueError(f"{last!r} comes before {first!r} in {fields}")
    return slice(a, b + 1)


@dataclass(frozen=True)
class ObservationLayout:
    """Positions of the observation vector entries and grid channels for the rescuers named
    ``rescuer_names`` (team order) and ``n_evacuees`` evacuees.  Only the counts matter for
    positions; the names only name entries."""

    rescuer_names: tuple[str, ...]
    n_evacuees: int
    evacuee_names: tuple[str, ...] = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "rescuer_names", tuple(self.rescuer_names))
        if not isinstance(self.n_evacuees, int | np.integer) or self.n_evacuees < 0:
            raise ValueError(f"n_evacuees must be a non-negative integer, got {self.n_evacuees!r}")
        object.__setattr__(self, "n_evacuees", int(self.n_evacuees))
        object.__setattr__(self, "evacuee_names", tuple(agent_names(("evacuee",) * self.n_evacuees)))

    def offsets(self) -> ObsOffsets:
        """The record positions the core's observation kernel writes to."""
        return ObsOffsets(
            self.rescuer_block.start, self.rescuer_stride, self.evacuee_block.start, self.evacuee_stride,
            self.time_index, self.fov_channels.start, self.fire_channel,
        )  # fmt: skip

    # ---------------- counts ----------------
    @property
    def n_rescuers(self) -> int:
        """M, the number of rescuers."""
        return len(self.rescuer_names)

    # ---------------- vector ----------------
    @property
    def rescuer_stride(self) -> int:
        """Entries per rescuer record (4)."""
        return len(RESCUER_FIELDS)

    @property
    def evacuee_stride(self) -> int:
        """Entries per evacuee record (5)."""
        return len(EVACUEE_FIELDS)

    @property
    def rescuer_block(self) -> slice:
        """The rescuer records, ``M * rescuer_stride`` entries from 0."""
        return slice(0, self.n_rescuers * self.rescuer_stride)

    @property
    def evacuee_block(self) -> slice:
        """The evacuee records, ``N * evacuee_stride`` entries after the rescuers'."""
        start = self.rescuer_block.stop
        return slice(start, start + self.n_evacuees * self.evacuee_stride)

    @property
    def time_index(self) -> int:
        """Index of the time entry (the last one)."""
        return self.evacuee_block.stop

    @property
    def vector_size(self) -> int:
        """Length of the observation vector, ``4M + 5N + 1``."""
        return self.time_index + 1

    def rescuer_offset(self, m: int) -> int:
        """Index of rescuer ``m``'s first entry."""
        _check_index(m, self.n_rescuers, "rescuer")
        return m * self.rescuer_stride

    def evacuee_offset(self, e: int) -> int:
        """Index of evacuee ``e``'s first entry (its visible flag)."""
        _check_index(e, self.n_evacuees, "evacuee")
        return self.evacuee_block.start + e * self.evacuee_stride

    def rescuer_index(self, m: int, name: str) -> int:
        """Index of field ``name`` of :data:`RESCUER_FIELDS` of rescuer ``m``."""
        return self.rescuer_offset(m) + RESCUER_FIELDS.index(name)

    def evacuee_index(self, e: int, name: str) -> int:
        """Index of field ``name`` of :data:`EVACUEE_FIELDS` of evacuee ``e``."""
        return self.evacuee_offset(e) + EVACUEE_FIELDS.index(name)

    @property
    def vector_names(self) -> list[str]:
        """Name of every vector entry: ``"hlr.row"``, ..., ``"evacuee.visible"``, ..., ``"time"``."""
        names = [f"{a}.{f}" for a in self.rescuer_names for f in RESCUER_FIELDS]
        names += [f"{a}.{f}" for a in self.evacuee_names for f in EVACUEE_FIELDS]
        return [*names, TIME_FIELD]

    def vector_index(self, name: str) -> int:
        """Index of the vector entry called ``name`` (see :attr:`vector_names`)."""
        return _lookup(self.vector_names, name, "vector entry")

    def _bound(self, table: dict[str, float]) -> np.ndarray:
        values = [table[f] for _ in self.rescuer_names for f in RESCUER_FIELDS]
        values += [table[f] for _ in self.evacuee_names for f in EVACUEE_FIELDS]
        return np.array([*values, table[TIME_FIELD]], dtype=np.float32)

    @property
    def vector_low(self) -> np.ndarray:
        """Lower bound of every vector entry (float32, a fresh array)."""
        return self._bound(_FIELD_LOW)

    @property
    def vector_high(self) -> np.ndarray:
        """Upper bound of every vector entry (float32, a fresh array)."""
        return self._bound(_FIELD_HIGH)

    # ---------------- grid ----------------
    @property
    def terrain_channels(self) -> slice:
        """The static terrain channels (the first :data:`TERRAIN_CHANNELS`)."""
        return slice(0, TERRAIN_CHANNELS)

    @property
    def terrain_channel_codes(self) -> tuple[tuple[int, int], ...]:
        """``(channel, terrain code)`` of each static terrain channel: the channel is ``terrain == code``."""
        return tuple(enumerate(TERRAIN_TYPES))

    @property
    def fov_channels(self) -> slice:
        """The rescuers' field-of-view channels, one per rescuer in team order."""
        return slice(TERRAIN_CHANNELS, TERRAIN_CHANNELS + self.n_rescuers)

    def fov_channel(self, m: int) -> int:
        """Channel of rescuer ``m``'s field of view."""
        _check_index(m, self.n_rescuers, "rescuer")
        return self.fov_channels.start + m

    @property
    def fire_channel(self) -> int:
        """Channel of the fire seen so far (the last one)."""
        return self.fov_channels.stop

    @property
    def grid_channels(self) -> int:
        """Number of grid channels, ``4 + M + 1``."""
        return self.fire_channel + 1

    @property
    def grid_names(self) -> list[str]:
        """Name of every grid channel: ``"terrain.type_i"``..., ``"fov.hlr"``..., ``"seen_fire"``."""
        return [*TERRAIN_CHANNEL_NAMES, *(f"fov.{a}" for a in self.rescuer_names), FIRE_CHANNEL_NAME]

    def grid_index(self, name: str) -> int:
        """Channel called ``name`` (see :attr:`grid_names`)."""
        return _lookup(self.grid_names, name, "grid channel")


@dataclass(frozen=True)
class Layout:
    """Observation and joint-action layout of a team of rescuer ``rescuers`` (kinds in team order,
    ``"hlr"``/``"llr"``, any number) with ``n_evacuees`` evacuees and the given action radii.

    ``obs`` is the :class:`ObservationLayout`; the rest describes the joint action."""

    rescuers: tuple[str, ...]
    n_evacuees: int
    hlr_action_radius: float
    llr_action_radius: float
    obs: ObservationLayout = field(init=False)

    def __post_init__(self) -> None:
        kinds = tuple(self.rescuers)
        bad = [k for k in kinds if k not in RESCUER_KINDS]
        if bad:
            raise ValueError(f"rescuer kinds must be in {RESCUER_KINDS}, got {bad}")
        for kind in RESCUER_KINDS:
            R = getattr(self, f"{kind}_action_radius")
            if not (isinstance(R, int | float | np.integer | np.floating) and math.isfinite(R) and R > 0):
                raise ValueError(f"{kind}_action_radius must be a finite number > 0, got {R!r}")
        object.__setattr__(self, "rescuers", kinds)
        object.__setattr__(self, "obs", ObservationLayout(tuple(agent_names(kinds)), self.n_evacuees))
        object.__setattr__(self, "n_evacuees", self.obs.n_evacuees)

    @classmethod
    def from_config(cls, cfg: Any) -> Layout:
        """The layout of a ``SimConfig`` (its ``rescuers``, ``n_evacuees`` and action radii)."""
        return cls(tuple(cfg.rescuers), cfg.n_evacuees, cfg.hlr.action_radius, cfg.llr.action_radius)

    @property
    def rescuer_names(self) -> tuple[str, ...]:
        """Agent names of the rescuers (:func:`agent_names`)."""
        return self.obs.rescuer_names

    def action_radius(self, m: int) -> float:
        """Action radius R of rescuer ``m`` (its kind's)."""
        _check_index(m, len(self.rescuers), "rescuer")
        return float(getattr(self, f"{self.rescuers[m]}_action_radius"))

    def action_components(self, m: int) -> tuple[str, ...]:
        """Components of rescuer ``m``'s action, ``(r, theta)`` or ``(r, theta, psi)``."""
        _check_index(m, len(self.rescuers), "rescuer")
        return ACTION_COMPONENTS[self.rescuers[m]]

    @property
    def action_slices(self) -> list[slice]:
        """For each rescuer, the slice of the joint action vector that holds its action."""
        out, o = [], 0
        for kind in self.rescuers:
            n = len(ACTION_COMPONENTS[kind])
            out.append(slice(o, o + n))
            o += n
        return out

    def action_index(self, m: int, component: str) -> int:
        """Index in the joint vector of ``component`` (``"r"``, ``"theta"``, ``"psi"``) of rescuer ``m``."""
        comps = self.action_components(m)
        if component not in comps:
            raise ValueError(f"rescuer {m} ({self.rescuers[m]}) has no action component {component!r}: {comps}")
        return self.action_slices[m].start + comps.index(component)

    @property
    def action_size(self) -> int:
        """Length D of the joint action vector (5 for the default team)."""
        return sum(len(ACTION_COMPONENTS[k]) for k in self.rescuers)

    @property
    def joint_slots(self) -> list[tuple[int, int]]:
        """For each joint component, ``(m, q)``: it goes to ``actions[:, m, q]`` of the core's
        ``(B, M, 3)`` array, q indexing :data:`RESCUER_ACTION`."""
        return [(m, RESCUER_ACTION.index(c)) for m, kind in enumerate(self.rescuers) for c in ACTION_COMPONENTS[kind]]

    @property
    def action_names(self) -> list[str]:
        """Name of each joint component, e.g. ``["hlr.r", "hlr.theta", "llr.r", "llr.theta", "llr.psi"]``."""
        return [
            f"{name}.{c}" for name, kind in zip(self.rescuer_names, self.rescuers, strict=True)
            for c in ACTION_COMPONENTS[kind]
        ]  # fmt: skip

    def _action_bound(self, high: bool) -> np.ndarray:
        values = []
        for m, kind in enumerate(self.rescuers):
            for c in ACTION_COMPONENTS[kind]:
                if c == "r":
                    values.append(self.action_radius(m) if high else 0.0)
                else:
                    values.append(math.pi if high else -math.pi)
        return np.array(values, dtype=np.float32)

    @property
    def action_low(self) -> np.ndarray:
        """Lower bounds of the joint action: 0 for r, -pi for angles (float32, a fresh array)."""
        return self._action_bound(high=False)

    @property
    def action_high(self) -> np.ndarray:
        """Upper bounds of the joint action: R for r, pi for angles (float32, a fresh array)."""
        return self._action_bound(high=True)


def _check_index(i: int, n: int, what: str) -> None:
    if not 0 <= i < n:
        raise IndexError(f"{what} index {i} out of range for {n} {what}s")


def _lookup(names: list[str], name: str, what: str) -> int:
    try:
        return names.index(name)
    except ValueError:
        raise KeyError(f"no {what} called {name!r}; there are {names}") from None


# ----------------------------------------------------------------------------
# the global state (a centralized critic's input; PettingZoo's state())
# ----------------------------------------------------------------------------
STATE_RESCUER_FIELDS: tuple[str, ...] = ("row", "col", "cos", "sin", "escorting")
"""Fields of one rescuer's record in the global state: position scaled to [0, 1], heading, and 1 while
it escorts an evacuee (an LLR is then busy and ignores its actions), else 0."""
STATE_EVACUEE_FIELDS: tuple[str, ...] = (
    "self", "guided", "safe", "casualty", "row", "col", "cos", "sin", "panic", "safe_row", "safe_col", "in_view",
)  # fmt: skip
"""Fields of one evacuee's record in the global state, its true values whether seen or not: its mode one-hot
(self, guided, safe, casualty), position scaled to [0, 1], heading, panic gamma, its safe zone scaled to
[0, 1], and 1 when a rescuer sees it this step."""
STATE_GRIDS: tuple[str, ...] = ("burning", "seen_fire")
"""The flattened H x W grids at the end of the global state, row-major: the true fire, and the fire the
team has seen so far."""


@dataclass(frozen=True)
class StateLayout:
    """Positions of the entries of the global state, a float32 vector for a centralized critic
    (PettingZoo's ``state()``): the hidden truth the rescuers' observation leaves out.

    ``M * 5 + N * 12 + 1 + 2 * H * W`` entries: per rescuer :data:`STATE_RESCUER_FIELDS`, per
    evacuee :data:`STATE_EVACUEE_FIELDS` (true values, seen or not), the time ``min(1, t / T_max)``
    as in the observation, then the :data:`STATE_GRIDS` (true fire, seen fire), each ``H * W``
    0/1 entries in row-major order.  Every entry lies in [0, 1] except cos/sin in [-1, 1].  The
    static terrain is not repeated (it is in the observation's grid and never changes)."""

    n_rescuers: int
    n_evacuees: int
    height: int
    width: int

    @property
    def rescuer_stride(self) -> int:
        """Entries per rescuer record."""
        return len(STATE_RESCUER_FIELDS)

    @property
    def evacuee_stride(self) -> int:
        """Entries per evacuee record."""
        return len(STATE_EVACUEE_FIELDS)

    @property
    def evacuee_base(self) -> int:
        """Index of the first evacuee record."""
        return self.n_rescuers * self.rescuer_stride

    @property
    def time_index(self) -> int:
        """Index of the time entry."""
        return self.evacuee_base + self.n_evacuees * self.evacuee_stride

    def grid_slice(self, name: str) -> slice:
        """The entries of the flattened grid ``name`` of :data:`STATE_GRIDS`."""
        k = STATE_GRIDS.index(name)
        cells = self.height * self.width
        start = self.time_index + 1 + k * cells
        return slice(start, start + cells)

    @property
    def size(self) -> int:
        """Length of the global state vector."""
        return self.time_index + 1 + len(STATE_GRIDS) * self.height * self.width

    def rescuer_index(self, m: int, name: str) -> int:
        """Index of field ``name`` of :data:`STATE_RESCUER_FIELDS` of rescuer ``m``."""
        _check_index(m, self.n_rescuers, "rescuer")
        return m * self.rescuer_stride + STATE_RESCUER_FIELDS.index(name)

    def evacuee_index(self, e: int, name: str) -> int:
        """Index of field ``name`` of :data:`STATE_EVACUEE_FIELDS` of evacuee ``e``."""
        _check_index(e, self.n_evacuees, "evacuee")
        return self.evacuee_base + e * self.evacuee_stride + STATE_EVACUEE_FIELDS.index(name)

    def names(self, rescuer_names: tuple[str, ...], evacuee_names: tuple[str, ...]) -> list[str]:
        """Name of every entry: ``"hlr.row"``, ..., ``"evacuee.panic"``, ..., ``"time"``, ``"burning[0]"``..."""
        out = [f"{a}.{f}" for a in rescuer_names for f in STATE_RESCUER_FIELDS]
        out += [f"{a}.{f}" for a in evacuee_names for f in STATE_EVACUEE_FIELDS]
        out.append(TIME_FIELD)
        for g in STATE_GRIDS:
            out += [f"{g}[{i}]" for i in range(self.height * self.width)]
        return out

    @property
    def low(self) -> np.ndarray:
        """Lower bound of every entry (float32): -1 for cos/sin, else 0."""
        low = np.zeros(self.size, dtype=np.float32)
        for m in range(self.n_rescuers):
            low[[self.rescuer_index(m, "cos"), self.rescuer_index(m, "sin")]] = -1.0
        for e in range(self.n_evacuees):
            low[[self.evacuee_index(e, "cos"), self.evacuee_index(e, "sin")]] = -1.0
        return low

    @property
    def high(self) -> np.ndarray:
        """Upper bound of every entry (float32): 1."""
        return np.ones(self.size, dtype=np.float32)
