"""Scenarios: fire origins, evacuee start/safe-zone pairs, rescuer starts (spec section 6).

A scenario lives in a JSON file next to its map (``<map>.scenario.json``)::

    {"fire_origins": [[6, 6], ...],
     "pairs": [{"start": [0, 3], "safe": [24, 20]}, ...],
     "rescuer_starts": {"hlr": [12, 12], "llr": [12, 12]}}

Given a map without one, :func:`derive_scenario` builds a scenario of the
same kind.  :func:`validate_scenario` refuses cells off the map, cells the
evacuee may not occupy, and pairs whose start cannot reach the safe zone at
t = 0.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fireevac.reading import ReadError, parse_json, read_text
from fireevac.settings import ConfigError, Range, check_numbers, declare_ranges
from fireevac.world.grid import distance_field
from fireevac.world.maps import CityMap, MapError, load_map
from fireevac.world.terrain import EVACUEE, HLR, LLR, OPEN, TYPE_I, TerrainTable

N_PAIRS = 40
"""Start/safe-zone pairs of a derived scenario (spec section 6)."""


@dataclass(frozen=True)
class CrowdRegion:
    """Where a clustered crowd starts (the ``"crowd"`` object of a scenario file; used with
    ``crowd.start=clustered``, docs/model.md "Episode start").  Each field may be left out (None);
    the configuration's ``crowd.*`` settings, when given, take precedence."""

    centre: tuple[int, int] | None = None
    """``(row, col)`` of the start region's centre (an evacuee-accessible cell)."""
    radius: float | None = None
    """Radius of the start region, cells (>= 0)."""
    safe_zones: tuple[tuple[int, int], ...] | None = None
    """The safe-zone cells the crowd heads for (each evacuee: the nearest by route)."""

    def to_dict(self) -> dict:
        """The ``"crowd"`` object of the file format (only the fields that are set)."""
        out: dict = {}
        if self.centre is not None:
            out["centre"] = list(self.centre)
        if self.radius is not None:
            out["radius"] = self.radius
        if self.safe_zones is not None:
            out["safe_zones"] = [list(z) for z in self.safe_zones]
        return out


@dataclass(frozen=True)
class Scenario:
    """Fire origins ``(K, 2)``, start/safe pairs ``(P, 4)`` as (sr, sc, gr, gc),
    optional rescuer start cells by kind, and an optional clustered-crowd region."""

    fire_origins: np.ndarray
    pairs: np.ndarray
    rescuer_starts: dict[str, tuple[int, int]]
    name: str = "derived"
    path: Path | None = None
    crowd: CrowdRegion | None = None

    def to_json(self) -> str:
        """The scenario in file format, one entry per line."""
        origins = ",\n  ".join(json.dumps(o) for o in self.fire_origins.tolist())
        pairs = ",\n  ".join(json.dumps({"start": p[:2].tolist(), "safe": p[2:].tolist()}) for p in self.pairs)
        starts = json.dumps({k: list(v) for k, v in self.rescuer_starts.items()})
        crowd = f',\n "crowd": {json.dumps(self.crowd.to_dict())}' if self.crowd is not None else ""
        return (
            f'{{\n "fire_origins": [\n  {origins}\n ],\n "pairs": [\n  {pairs}\n ],\n "rescuer_starts": {starts}'
            f"{crowd}\n}}\n"
        )


def access_mask(city: CityMap, table: TerrainTable, kind: int) -> np.ndarray:
    """(H, W) mask of the cells agent ``kind`` may occupy (static terrain)."""
    return table.access_array()[kind][city.terrain]


def components(passable: np.ndarray) -> np.ndarray:
    """Connected-component label of each passable cell (-1 elsewhere), under
    the movement rule of the core (8-connected, no corner cutting)."""
    H, W = passable.shape
    flat = np.ascontiguousarray(passable.ravel())
    labels = np.full(H * W, -1, dtype=np.int32)
    dist = np.empty(H * W, dtype=np.float64)
    heap_keys = np.empty(8 * H * W + 8, dtype=np.float64)
    heap_vals = np.empty(8 * H * W + 8, dtype=np.int64)
    label = 0
    for i in np.flatnonzero(flat):
        if labels[i] >= 0:
            continue
        distance_field(flat, H, W, i // W, i % W, dist, heap_keys, heap_vals)
        labels[np.isfinite(dist)] = label
        label += 1
    return labels.reshape(H, W)


def _nearest(mask: np.ndarray, r: float, c: float) -> tuple[int, int]:
    cells = np.argwhere(mask)
    d = (cells[:, 0] - r) ** 2 + (cells[:, 1] - c) ** 2
    k = int(np.argmin(d))
    return int(cells[k, 0]), int(cells[k, 1])


def default_rescuer_starts(city: CityMap, table: TerrainTable) -> dict[str, tuple[int, int]]:
    """Rescuers start at the map centre, each on the nearest cell it may occupy."""
    H, W = city.shape
    cr, cc = (H - 1) / 2, (W - 1) / 2
    return {
        "hlr": _nearest(access_mask(city, table, HLR), cr, cc),
        "llr": _nearest(access_mask(city, table, LLR), cr, cc),
    }


def perimeter_cells(H: int, W: int) -> list[tuple[int, int]]:
    """Perimeter cells in clockwise order from the top-left corner."""
    top = [(0, c) for c in range(W)]
    right = [(r, W - 1) for r in range(1, H)]
    bottom = [(H - 1, c) for c in range(W - 2, -1, -1)]
    left = [(r, 0) for r in range(H - 2, 0, -1)]
    return top + right + bottom + left


def derive_scenario(city: CityMap, table: TerrainTable | None = None, n_pairs: int = N_PAIRS) -> Scenario:
    """A training scenario for any valid map (spec section 6).

    Fire origins: 4 points symmetric about the centre at a quarter of the map
    size, snapped to the nearest open cell.  Pairs: open perimeter cells of
    the largest evacuee-connected region, starts evenly spaced around the
    perimeter; each safe zone lies between a quarter and a half of the
    perimeter further on (five separations, interleaved), so that the 40
    routes cross the centre, the corners and every side of the map.  (With
    only opposite pairs every route crosses the centre, where the rescuers
    start, and a team that never moves would intercept more than half of
    the evacuees.)"""
    table = table or TerrainTable()
    H, W = city.shape
    opened = city.terrain == OPEN
    cr, cc = (H - 1) / 2, (W - 1) / 2
    origins: list[tuple[int, int]] = []
    starts = default_rescuer_starts(city, table)
    snap = opened.copy()
    snap[starts["llr"]] = False  # the LLR never starts in the fire
    for sr, sc in ((-1, -1), (-1, 1), (1, -1), (1, 1)):
        origins.append(_nearest(snap if snap.any() else opened, cr + sr * H / 4, cc + sc * W / 4))
        snap[origins[-1]] = False  # four distinct origins where the map has four open cells
    # Pairs avoid the origins and stay connected with every origin burning,
    # so the derived scenario always passes validate_scenario.
    free = access_mask(city, table, EVACUEE).copy()
    for r, c in origins:
        free[r, c] = False
    labels = components(free)
    ring = [p for p in perimeter_cells(H, W) if opened[p] and free[p]]
    if ring:
        counts = np.bincount([labels[p] for p in ring])
        best = int(np.argmax(counts))
        ring = [p for p in ring if labels[p] == best]
    if len(ring) < 2:
        where = city.path if city.path else city.name
        raise MapError("a derived scenario needs two open perimeter cells the evacuee can travel between", where)
    n = len(ring)
    pairs = []
    for i in range(n_pairs):
        s = (i * n) // n_pairs
        g = (s + n // 4 + ((3 * i) % 5) * (n // 16)) % n
        if g == s:
            g = (s + 1) % n
        pairs.append((*ring[s], *ring[g]))
    return Scenario(
        fire_origins=np.array(origins, dtype=np.int64),
        pairs=np.array(pairs, dtype=np.int64),
        rescuer_starts=starts,
        name=f"{city.name} (derived)",
    )


# ----------------------------------------------------------------------------
# the scenario of a real district (imported maps)
# ----------------------------------------------------------------------------
@dataclass(frozen=True)
class DistrictScenarioConfig:
    """Numbers of :func:`district_scenario`, the scenario ``fireevac import-osm`` writes next to an
    imported map.  Lengths are in cells (the core's unit: the evacuee walks one cell a step)."""

    n_pairs: int = N_PAIRS
    """Start/safe-zone pairs (spec section 6: 40, as in a derived scenario)."""
    n_origins: int = 4
    """Fire origins, each on a building cell at the street (a facade cell) near the centre."""
    origin_offset: float = 0.125
    """The origins are the facade cells nearest to ``centre + (+-origin_offset * H, +-origin_offset * W)``:
    near the centre, where the rescuers start, a quarter of the map apart."""
    route_min: float = 30.0
    """Shortest route (evacuee moves, diagonal steps sqrt 2, every origin burning) from a start to its
    safe zone: the default map's pairs are 25 to 48 cells apart."""
    route_max: float = 90.0
    """Longest such route: a panicking evacuee takes about 1.8 times the shortest route (docs/evaluation.md),
    so that it can reach safety within the evaluation horizon (200 steps)."""
    snap_radius: float = 5.0
    """A safe zone given off the evacuee's street network (an assembly point inside a building or a closed
    courtyard) moves to the nearest cell of the network within this distance; beyond it, it is not placed."""

    def __post_init__(self) -> None:
        check_numbers(self, sep=".")  # the ranges declared below the class
        if self.route_min > self.route_max:
            raise ConfigError(f"need route_min <= route_max, got {self.route_min:g} and {self.route_max:g}")


declare_ranges(
    DistrictScenarioConfig,
    {
        "n_pairs": Range(1, 10_000, integer=True),
        "n_origins": Range(1, 1_000, integer=True),
        "origin_offset": Range(0, 0.5),
        "route_min": Range(0, 4 * 512),
        "route_max": Range(0, 4 * 512),
        "snap_radius": Range(0, 1024),
    },
)


def _route_lengths(passable: np.ndarray, r: int, c: int) -> np.ndarray:
    """(H, W) shortest route lengths to (r, c) over ``passable`` (the core's distance field)."""
    H, W = passable.shape
    dist = np.empty(H * W, dtype=np.float64)
    keys = np.empty(8 * H * W + 8, dtype=np.float64)
    vals = np.empty(8 * H * W + 8, dtype=np.int64)
    distance_field(np.ascontiguousarray(passable.ravel()), H, W, r, c, dist, keys, vals)
    return dist.reshape(H, W)


def street_network(city: CityMap, table: TerrainTable | None = None) -> np.ndarray:
    """(H, W) mask of the evacuee's main region: the connected evacuee cells that hold the most open
    perimeter cells (the largest region if no perimeter cell is open).  Closed courtyards and other
    pockets the evacuee cannot reach from there are outside it."""
    table = table or TerrainTable()
    acc = access_mask(city, table, EVACUEE)
    labels = components(acc)
    if labels.max() < 0:
        return np.zeros_like(acc)
    ring = [p for p in perimeter_cells(*city.shape) if city.terrain[p] == OPEN and labels[p] >= 0]
    counts = np.bincount([labels[p] for p in ring]) if ring else np.bincount(labels[labels >= 0])
    return labels == int(np.argmax(counts))


def facade_cells(city: CityMap, network: np.ndarray) -> np.ndarray:
    """(H, W) mask of the Type I cells with a 4-neighbour in ``network`` (a building's street side)."""
    building = city.terrain == TYPE_I
    near = np.zeros_like(network)
    near[1:] |= network[:-1]
    near[:-1] |= network[1:]
    near[:, 1:] |= network[:, :-1]
    near[:, :-1] |= network[:, 1:]
    return building & near


def district_scenario(
    city: CityMap,
    table: TerrainTable | None = None,
    safe_zones: list[tuple[int, int]] | None = None,
    config: DistrictScenarioConfig | None = None,
) -> tuple[Scenario, list[str]]:
    """The scenario of a real district: fire in buildings near the centre, evacuees starting on the
    open perimeter and walking to a safe zone, the rescuers at the centre.

    - Fire origins: ``n_origins`` facade cells (:func:`facade_cells` of the :func:`street_network`)
      nearest to the points ``centre + (+-origin_offset * H, +-origin_offset * W)``, in distinct
      buildings where there are enough.
    - Safe zones: ``safe_zones`` (e.g. the cells of the extract's ``emergency=assembly_point``s),
      each moved to the nearest cell of the street network within ``snap_radius``; if none is
      given or none can be placed, the open perimeter cells, as in :func:`derive_scenario`.
    - Starts: the open perimeter cells of the street network (where the training distribution's
      evacuees start), pair ``i`` in the ``i``-th of ``n_pairs`` equal shares of them in clockwise
      order (as :func:`derive_scenario` spaces them).  Pair ``i`` goes to the safe zone whose route from
      the start (every origin burning) is nearest to ``route_min + ((3 i) mod 5) / 4 * (route_max -
      route_min)``, five lengths interleaved; its start is the first cell of its share with a safe
      zone at a route length within ``route_min..route_max`` (the first cell if none has one).
    - Rescuers: the HLR at the centre; the LLR on the cell nearest the centre of the largest region
      it can travel in.

    Returns the scenario (validated, :func:`validate_scenario`) and notes, one line each, on what
    could not be placed as asked (too few facade cells, assembly points off the network, routes
    outside ``route_min..route_max``).  Raises :class:`MapError` when no scenario is possible: no
    building at the street, or fewer than two open perimeter cells on the network."""
    table = table or TerrainTable()
    cfg = config or DistrictScenarioConfig()
    where = city.path if city.path else city.name
    notes: list[str] = []
    network = street_network(city, table)
    origins = _district_origins(city, network, cfg, where, notes)
    ring, region = _evacuee_ring(city, table, network, origins, where)
    safe = _district_safe_zones(region, safe_zones, cfg, notes) or ring  # none placed: the perimeter
    pairs = _district_pairs(ring, region, safe, cfg, notes)
    scn = Scenario(
        fire_origins=np.array(origins, dtype=np.int64),
        pairs=np.array(pairs, dtype=np.int64),
        rescuer_starts=_central_rescuer_starts(city, table),
        name=f"{city.name} (district)",
    )
    return validate_scenario(scn, city, table), notes


def _district_origins(
    city: CityMap, network: np.ndarray, cfg: DistrictScenarioConfig, where, notes: list[str]
) -> list[tuple[int, int]]:
    """Fire origins: facade cells near the centre, one per building while there are buildings left
    (a note when fewer than ``n_origins`` facade cells exist)."""
    facade = facade_cells(city, network)
    if not facade.any():
        raise MapError("no building (Type I) borders the evacuee's street network: no fire origin can be placed", where)
    buildings = components(city.terrain == TYPE_I)
    H, W = city.shape
    cr, cc = (H - 1) / 2, (W - 1) / 2
    dr, dc = cfg.origin_offset * H, cfg.origin_offset * W
    targets = [(cr + sr * dr, cc + sc * dc) for sr, sc in ((-1, -1), (-1, 1), (1, -1), (1, 1))]
    targets = [targets[k % 4] for k in range(cfg.n_origins)]
    origins: list[tuple[int, int]] = []
    free = facade.copy()
    for tr, tc in targets:
        if not free.any():
            break
        used = {int(buildings[o]) for o in origins}
        other = free & ~np.isin(buildings, list(used)) if used else free
        origins.append(_nearest(other if other.any() else free, tr, tc))
        free[origins[-1]] = False
    if len(origins) < cfg.n_origins:
        notes.append(f"fire origins: only {len(origins)} building cells border the street network "
                     f"({cfg.n_origins} asked)")  # fmt: skip
    return origins


def _evacuee_ring(
    city: CityMap, table: TerrainTable, network: np.ndarray, origins: list[tuple[int, int]], where
) -> tuple[list[tuple[int, int]], np.ndarray]:
    """The open perimeter cells of the evacuee's region with every origin burning (clockwise), and
    that region's (H, W) mask: of the regions the burning origins leave, the one with the most open
    perimeter cells.  Origins are Type I, so nothing changes with the default table, but a terrain
    table where the evacuee may enter buildings is allowed."""
    acc = access_mask(city, table, EVACUEE) & network
    for o in origins:
        acc[o] = False
    labels = components(acc)
    ring = [p for p in perimeter_cells(*city.shape) if city.terrain[p] == OPEN and acc[p]]
    if ring:
        best = int(np.argmax(np.bincount([labels[p] for p in ring])))
        ring = [p for p in ring if labels[p] == best]
    if len(ring) < 2:
        raise MapError("a district scenario needs two open perimeter cells on the evacuee's street network", where)
    return ring, labels == best


def _district_safe_zones(
    region: np.ndarray, safe_zones: list[tuple[int, int]] | None, cfg: DistrictScenarioConfig, notes: list[str]
) -> list[tuple[int, int]]:
    """The given safe zones on ``region``, each snapped to its nearest region cell within ``snap_radius``
    (a note for each one farther, and one when none could be placed); without duplicates."""
    H, W = region.shape
    safe: list[tuple[int, int]] = []
    for r, c in safe_zones or ():
        if 0 <= r < H and 0 <= c < W and region[r, c]:
            cell = (int(r), int(c))
        else:
            cell = _nearest(region, r, c)
            if math.hypot(cell[0] - r, cell[1] - c) > cfg.snap_radius:
                notes.append(f"safe zone at ({r}, {c}) not placed: no cell of the street network within "
                             f"{cfg.snap_radius:g} cells")  # fmt: skip
                continue
        if cell not in safe:
            safe.append(cell)
    if safe_zones and not safe:
        notes.append("no given safe zone could be placed: the open perimeter cells are the safe zones")
    return safe


def _district_pairs(
    ring: list[tuple[int, int]],
    region: np.ndarray,
    safe: list[tuple[int, int]],
    cfg: DistrictScenarioConfig,
    notes: list[str],
) -> list[tuple[int, int, int, int]]:
    """The start/safe-zone pairs (start row, column, safe row, column): pair ``i`` in the ``i``-th
    share of ``ring``, to the safe zone at the route length nearest its target (see
    :func:`district_scenario`); a note when some have no route length in ``route_min..route_max``."""
    safe_arr = np.array(safe, dtype=np.int64)
    n = len(ring)
    pairs = []
    outside = []
    for i in range(cfg.n_pairs):
        target = cfg.route_min + ((3 * i) % 5) / 4 * (cfg.route_max - cfg.route_min)
        lo, hi = (i * n) // cfg.n_pairs, max(((i + 1) * n) // cfg.n_pairs, (i * n) // cfg.n_pairs + 1)
        best = None  # (outside the range?, |length - target|, start, safe zone index, length)
        for s in ring[lo:hi]:  # the pair's share of the ring: its first start with a route in range
            dist = _route_lengths(region, *s)[safe_arr[:, 0], safe_arr[:, 1]]
            dist[(safe_arr[:, 0] == s[0]) & (safe_arr[:, 1] == s[1])] = np.inf
            if not np.isfinite(dist).any():
                continue
            k = int(np.argmin(np.abs(dist - target)))
            cand = (not cfg.route_min <= dist[k] <= cfg.route_max, abs(dist[k] - target), s, k, float(dist[k]))
            if best is None or cand[:2] < best[:2]:
                best = cand
            if not cand[0]:
                break
        if best is None:
            continue  # no safe zone reachable from this share of the ring (one region: cannot happen)
        if best[0]:
            outside.append(best[4])
        pairs.append((*best[2], *safe[best[3]]))
    if outside:
        notes.append(f"{len(outside)} of {len(pairs)} pairs have no safe zone at a route length of "
                     f"{cfg.route_min:g}..{cfg.route_max:g} cells from their start: the nearest length was "
                     f"taken ({min(outside):.1f}..{max(outside):.1f} cells)")  # fmt: skip
    return pairs


def _central_rescuer_starts(city: CityMap, table: TerrainTable) -> dict[str, tuple[int, int]]:
    """The HLR on the cell nearest the centre it may occupy; the LLR on the cell nearest the centre of
    the largest region it can travel in (none if it can travel nowhere)."""
    H, W = city.shape
    cr, cc = (H - 1) / 2, (W - 1) / 2
    starts = {"hlr": _nearest(access_mask(city, table, HLR), cr, cc)}
    llr = components(access_mask(city, table, LLR))
    if llr.max() >= 0:
        starts["llr"] = _nearest(llr == int(np.argmax(np.bincount(llr[llr >= 0]))), cr, cc)
    return starts


MAX_CELL_INDEX = 2**31 - 1
"""Largest row or column a scenario file may name: far beyond any map (spec section 1), and small
enough for the int64 arrays of the core; a cell off the map is refused by :func:`validate_scenario`."""


def _cell(value, where: str, path) -> tuple[int, int]:
    if (
        not isinstance(value, list | tuple)
        or len(value) != 2
        or not all(isinstance(v, int) and not isinstance(v, bool) for v in value)
    ):
        raise MapError(f"{where} must be a [row, col] pair of integers, got {_short(value)}", path)
    if not all(abs(v) <= MAX_CELL_INDEX for v in value):
        raise MapError(f"{where} = {_short(value)} is off any map (rows and columns are at most {MAX_CELL_INDEX})",
                       path)  # fmt: skip
    return int(value[0]), int(value[1])


def _short(value, limit: int = 80) -> str:
    """``repr(value)``, cut to ``limit`` characters (a scenario entry may be huge)."""
    try:
        text = repr(value)
    except RecursionError:
        return "a deeply nested value"
    return text if len(text) <= limit else text[: limit - 3] + "..."


def parse_scenario(text: str, path: str | Path = "<string>") -> Scenario:
    """Parse scenario JSON; structural problems raise :class:`MapError` naming ``path`` (so do
    integers beyond the core's range and what the guarded JSON reader refuses: nesting too deep,
    integers of thousands of digits, ``NaN``)."""
    try:
        data = parse_json(text, str(path), "scenario")
    except ReadError as exc:  # its message names the file
        raise MapError(str(exc)) from None
    if not isinstance(data, dict):
        raise MapError("a scenario file holds a JSON object", path)
    unknown = set(data) - {"fire_origins", "pairs", "rescuer_starts", "crowd", "map"}
    if unknown:
        raise MapError(f"unknown scenario keys {sorted(unknown)}", path)
    origins = data.get("fire_origins")
    pairs = data.get("pairs")
    if not isinstance(origins, list) or not origins:
        raise MapError("'fire_origins' must be a non-empty list of [row, col]", path)
    if not isinstance(pairs, list) or not pairs:
        raise MapError("'pairs' must be a non-empty list of {'start': [r, c], 'safe': [r, c]}", path)
    o = [_cell(v, f"fire_origins[{i}]", path) for i, v in enumerate(origins)]
    p = []
    for i, v in enumerate(pairs):
        if not isinstance(v, dict) or set(v) != {"start", "safe"}:
            raise MapError(f"pairs[{i}] must be an object with keys 'start' and 'safe'", path)
        p.append((*_cell(v["start"], f"pairs[{i}].start", path), *_cell(v["safe"], f"pairs[{i}].safe", path)))
    starts = {}
    given = data.get("rescuer_starts")
    if given is not None and not isinstance(given, dict):
        raise MapError(f"'rescuer_starts' must be an object like {{\"hlr\": [r, c]}}, got {_short(given)}", path)
    for kind, v in (given or {}).items():
        if kind not in ("hlr", "llr"):
            raise MapError(f"rescuer_starts has unknown kind {_short(kind)} (use 'hlr' or 'llr')", path)
        starts[kind] = _cell(v, f"rescuer_starts.{kind}", path)
    return Scenario(
        fire_origins=np.array(o, dtype=np.int64),
        pairs=np.array(p, dtype=np.int64),
        rescuer_starts=starts,
        name=Path(str(path)).name,
        path=Path(str(path)),
        crowd=_parse_crowd(data["crowd"], path) if "crowd" in data else None,
    )


def _parse_crowd(given, path) -> CrowdRegion:
    """The ``"crowd"`` object of a scenario file: ``{"centre": [r, c], "radius": 3, "safe_zones": [[r, c], ...]}``,
    every key optional."""
    if not isinstance(given, dict):
        example = '{"centre": [r, c], "radius": 3}'
        raise MapError(f"'crowd' must be an object like {example}, got {_short(given)}", path)
    unknown = set(given) - {"centre", "radius", "safe_zones"}
    if unknown:
        raise MapError(f"crowd has unknown keys {sorted(unknown)} (use centre, radius, safe_zones)", path)
    centre = _cell(given["centre"], "crowd.centre", path) if "centre" in given else None
    radius = given.get("radius")
    if radius is not None and (
        isinstance(radius, bool) or not isinstance(radius, int | float) or not math.isfinite(radius) or radius < 0
    ):
        raise MapError(f"crowd.radius must be a number >= 0, got {_short(radius)}", path)
    zones = None
    if "safe_zones" in given:
        if not isinstance(given["safe_zones"], list) or not given["safe_zones"]:
            raise MapError("crowd.safe_zones must be a non-empty list of [row, col]", path)
        zones = tuple(_cell(z, f"crowd.safe_zones[{i}]", path) for i, z in enumerate(given["safe_zones"]))
    return CrowdRegion(centre, None if radius is None else float(radius), zones)


def validate_scenario(scn: Scenario, city: CityMap, table: TerrainTable | None = None) -> Scenario:
    """Refuse off-map cells, inaccessible cells and unreachable pairs."""
    table = table or TerrainTable()
    H, W = city.shape
    where = scn.path if scn.path is not None else scn.name
    acc = access_mask(city, table, EVACUEE)

    def on_map(r: int, c: int, what: str) -> None:
        if not (0 <= r < H and 0 <= c < W):
            raise MapError(f"{what} = ({r}, {c}) is off the {H}x{W} map", where)

    for i, (r, c) in enumerate(scn.fire_origins):
        on_map(r, c, f"fire_origins[{i}]")
    for kind, (r, c) in scn.rescuer_starts.items():
        on_map(r, c, f"rescuer_starts.{kind}")
        k = HLR if kind == "hlr" else LLR
        if not access_mask(city, table, k)[r, c]:
            raise MapError(f"rescuer_starts.{kind} = ({r}, {c}) is a cell the {kind.upper()} may not occupy", where)
    for i, (sr, sc, gr, gc) in enumerate(scn.pairs):
        on_map(sr, sc, f"pairs[{i}].start")
        on_map(gr, gc, f"pairs[{i}].safe")
        for what, (r, c) in (("start", (sr, sc)), ("safe", (gr, gc))):
            if not acc[r, c]:
                raise MapError(f"pairs[{i}].{what} = ({r}, {c}) is a cell the evacuee may not occupy", where)
        if (sr, sc) == (gr, gc):
            raise MapError(f"pairs[{i}]: start and safe zone are the same cell ({sr}, {sc})", where)
    if scn.crowd is not None:
        check_crowd_cells(scn.crowd.centre, scn.crowd.safe_zones, city, table, where, "crowd.")
    llr_start = scn.rescuer_starts.get("llr")
    for k, (orr, occ) in enumerate(scn.fire_origins):
        if llr_start is not None and (orr, occ) == tuple(llr_start):
            raise MapError(f"fire_origins[{k}] = ({orr}, {occ}) is the LLR's start cell", where)
        blocked = acc.copy()
        blocked[orr, occ] = False
        labels = components(blocked)
        for i, (sr, sc, gr, gc) in enumerate(scn.pairs):
            if (orr, occ) in ((sr, sc), (gr, gc)):
                raise MapError(f"pairs[{i}] has a cell on fire_origins[{k}] = ({orr}, {occ})", where)
            if labels[sr, sc] != labels[gr, gc]:
                raise MapError(
                    f"pairs[{i}]: the start ({sr}, {sc}) cannot reach the safe zone ({gr}, {gc}) "
                    f"at t=0 (with fire_origins[{k}] burning)",
                    where,
                )
    return scn


def check_crowd_cells(centre, safe_zones, city: CityMap, table: TerrainTable, where, prefix: str) -> None:
    """Refuse a crowd centre or safe zone off the map or on a cell the evacuee may not occupy
    (``prefix`` names the setting: ``"crowd."`` in a scenario file and in the configuration)."""
    H, W = city.shape
    acc = access_mask(city, table, EVACUEE)
    cells = [(f"{prefix}centre", centre)] if centre is not None else []
    cells += [(f"{prefix}safe_zones[{i}]", z) for i, z in enumerate(safe_zones or ())]
    for what, (r, c) in cells:
        if not (0 <= r < H and 0 <= c < W):
            raise MapError(f"{what} = ({r}, {c}) is off the {H}x{W} map", where)
        if not acc[r, c]:
            raise MapError(f"{what} = ({r}, {c}) is a cell the evacuee may not occupy", where)


def scenario_path_for(city: CityMap) -> Path | None:
    """The scenario file next to a map file, if there is one."""
    if city.path is None:
        return None
    p = city.path.with_suffix(".scenario.json")
    return p if p.exists() else None


def read_scenario(path: str | Path) -> Scenario:
    """Read and parse a scenario file (not yet validated against a map)."""
    p = Path(path)
    try:
        text = read_text(p, "scenario").removeprefix("\ufeff")  # a byte-order mark is no part of the JSON
    except ReadError as exc:
        raise MapError(str(exc)) from None
    except OSError as exc:
        raise MapError(f"cannot read scenario: {exc.strerror}", p) from None
    return parse_scenario(text, p)


def load_scenario(path: str | Path, city: CityMap, table: TerrainTable | None = None) -> Scenario:
    """Read and validate a scenario file for ``city``."""
    return validate_scenario(read_scenario(path), city, table)


def resolve(
    map: str | Path | CityMap = "default",
    scenario: str | Path | Scenario = "default",
    table: TerrainTable | None = None,
) -> tuple[CityMap, Scenario]:
    """Map and validated scenario from names or paths.  ``scenario="default"``
    takes the file next to the map if there is one, else derives one from the
    map.  Rescuers a scenario does not place start at the map centre."""
    city = map if isinstance(map, CityMap) else load_map(map)
    if isinstance(scenario, Scenario):
        scn = scenario
    elif str(scenario) in ("default", "derived"):
        p = scenario_path_for(city) if str(scenario) == "default" else None
        scn = read_scenario(p) if p else derive_scenario(city, table)
    else:
        scn = read_scenario(scenario)
    starts = default_rescuer_starts(city, table or TerrainTable())
    starts.update(scn.rescuer_starts)
    full = Scenario(scn.fire_origins, scn.pairs, starts, scn.name, scn.path, scn.crowd)
    return city, validate_scenario(full, city, table)
