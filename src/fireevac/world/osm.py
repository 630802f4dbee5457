"""OpenStreetMap extracts as fireevac maps and scenarios (docs/osm.md).

:func:`import_osm` reads an ``.osm`` (XML) or ``.osm.pbf`` file with pyosmium
(``osmium``: both formats, node locations for ways, multipolygon areas
assembled from ways and relations), projects it to metres with ``pyproj`` (a
transverse Mercator projection centred on the bounding box), and rasterises
the objects that the tag table (:class:`TagTable`, by default
``fireevac/data/osm_tags.yaml``) matches with ``shapely`` 2: a cell takes the
terrain of the last rule, in layer order, whose geometry holds the cell's
centre (``shapely.contains_xy``; broken polygons of clipped extracts are
repaired with ``shapely.make_valid``).  Lines become bands and nodes discs of
the rule's width, never narrower than :attr:`OSMImportConfig.min_line_cells`
cells.  The scenario is :func:`fireevac.world.scenario.district_scenario`,
with the extract's ``emergency=assembly_point`` objects as safe zones when
it has any.  :func:`write_import` writes the map (with the source, bounding
box, cell size, date and the OpenStreetMap attribution in its ``;`` comment
lines) and its scenario next to it, both atomically.

The three libraries are the optional extra ``[osm]``; this module imports them
only inside :func:`import_osm` (:func:`require_osm`), so the command line's
help and the rest of the package work without them.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import hashlib
import math
import os
import re
import sys
import tempfile
import unicodedata
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from fireevac.reading import ReadError, parse_yaml, read_yaml
from fireevac.settings import ConfigError, Range, check_numbers, declare_ranges
from fireevac.world.maps import MAX_SIZE, MIN_SIZE, CityMap, MapError, parse_map
from fireevac.world.scenario import (
    DistrictScenarioConfig,
    Scenario,
    access_mask,
    district_scenario,
    street_network,
)
from fireevac.world.terrain import EVACUEE, OPEN, TERRAIN_CHARS, TYPE_I, TYPE_II, TYPE_III, TYPE_IV, TerrainTable

OSM_EXTRA = 'pip install -e ".[osm]"'
"""How to install what :func:`import_osm` needs (from a clone; ``pip install "fireevac[osm]"`` otherwise)."""
ATTRIBUTION = "Map data (c) OpenStreetMap contributors, ODbL 1.0 (https://www.openstreetmap.org/copyright)"
"""The attribution the Open Database License asks for, written into every imported map."""
TERRAIN_NAMES = {"open": OPEN, "I": TYPE_I, "II": TYPE_II, "III": TYPE_III, "IV": TYPE_IV}
"""Terrain names of a tag table, with the map characters accepted as well (``#``, ``T``, ...)."""
TERRAIN_LABELS = ("open", "Type I", "Type II", "Type III", "Type IV")
DEFAULT_TAGS = "default (fireevac/data/osm_tags.yaml)"
"""How the shipped tag table is named in reports and map files."""
GEOMETRIES = ("area", "line", "point")
"""What a tag rule is drawn from: assembled areas, ways, nodes."""


class OSMError(MapError):
    """An OSM file or an import request that cannot be turned into a map; the message names the problem."""


class MissingExtraError(ImportError):
    """``osmium``, ``shapely`` or ``pyproj`` is not installed; the message says which extra to install."""


def require_osm() -> tuple[Any, Any, Any]:
    """The modules ``osmium``, ``shapely`` and ``pyproj``, or :class:`MissingExtraError`."""
    try:
        import osmium
        import pyproj
        import shapely
    except ImportError as exc:
        raise MissingExtraError(
            f"importing OpenStreetMap data needs the optional extra [osm] ({exc.name} is missing): {OSM_EXTRA}"
        ) from None
    if int(shapely.__version__.split(".")[0]) < 2:
        raise MissingExtraError(f"importing OpenStreetMap data needs shapely >= 2 (found {shapely.__version__}): "
                                f"{OSM_EXTRA}")  # fmt: skip
    return osmium, shapely, pyproj


# ----------------------------------------------------------------------------
# configuration
# ----------------------------------------------------------------------------
@dataclass(frozen=True)
class OSMImportConfig:
    """Numbers of the importer.  The scenario's are :class:`DistrictScenarioConfig`."""

    cell_size: float = 3.0
    """Side of a map cell, metres.  3 m makes a residential street (7 m carriageway, pavements beside
    it) 3 to 6 cells wide, and a 1.5 km extract fits the largest map (512 cells)."""
    min_line_cells: float = 1.5
    """Narrowest band a line (an alley, a road, a wall) is drawn as, cells: wider than sqrt 2, so that
    the cells of a drawn line are always 4-connected (the evacuee can walk along a diagonal alley
    without cutting a corner); trees (points) get a disc at least this wide."""
    alley_width_m: float = 5.0
    """Open ground between two Type I cells (buildings, walls, water) of a row or a column, in a run
    narrower than this (metres), becomes Type III: a gap between buildings too narrow for the LLR to fly
    through and hidden from the HLR by the walls, the paper's "narrow alleys" (OpenStreetMap rarely tags
    them).  At 3 m cells, one-cell gaps are alleys and every open street is at least two cells wide.
    0 turns the rule off."""
    snap_radius_m: float = 15.0
    """An assembly point off the evacuee's street network (inside a building, in a closed courtyard)
    moves to the nearest cell of the network within this distance, metres; beyond it, it is not placed."""
    min_cell_size: float = 0.1
    """Smallest cell size accepted, metres."""
    max_cell_size: float = 1000.0
    """Largest cell size accepted, metres."""

    def __post_init__(self) -> None:
        check_numbers(self, sep=".")  # the ranges declared below the class


declare_ranges(
    OSMImportConfig,
    {
        "cell_size": Range(0.1, 1000.0),
        "min_line_cells": Range(0, 16),
        "alley_width_m": Range(0, 1000),
        "snap_radius_m": Range(0, 10_000),
        "min_cell_size": Range(0.01, 1000.0),
        "max_cell_size": Range(0.01, 100_000.0),
    },
)


# ----------------------------------------------------------------------------
# the tag table
# ----------------------------------------------------------------------------
def _values(raw: Any, where: str) -> tuple[str, ...] | None:
    """A rule's tag value: None for ``"*"`` (any value but ``no``), else the accepted values."""
    if raw == "*":
        return None
    if isinstance(raw, bool):  # YAML reads an unquoted yes/no as a boolean
        return ("yes",) if raw else ("no",)
    if isinstance(raw, str | int | float):
        return (str(raw),)
    if isinstance(raw, list) and raw and all(isinstance(v, str | int | float | bool) for v in raw):
        return tuple(v for r in raw for v in _values(r, where))  # type: ignore[union-attr]
    raise ConfigError(f'{where}: a tag value must be a string, a list of strings or "*", got {raw!r}')


def _tag_condition(raw: Any, where: str) -> tuple[tuple[str, tuple[str, ...] | None], ...]:
    if raw is None:
        return ()
    if not isinstance(raw, dict) or not raw:
        raise ConfigError(f'{where} must be a mapping of OSM keys to values, e.g. {{building: "*"}}')
    return tuple((str(k), _values(v, f"{where}.{k}")) for k, v in raw.items())


def _holds(tags: Mapping[str, str], key: str, values: tuple[str, ...] | None) -> bool:
    v = tags.get(key)
    if v is None:
        return False
    return v != "no" if values is None else v in values


def parse_width(text: str | None) -> float | None:
    """Metres in an OSM width-like tag (``"3"``, ``"2.5 m"``, ``"1,5"``), or None if it is not one."""
    if text is None:
        return None
    m = re.fullmatch(r"\s*(\d+(?:[.,]\d+)?)\s*(m|metres|meters)?\s*", text)
    if m is None:
        return None
    w = float(m.group(1).replace(",", "."))
    return w if w > 0 else None


@dataclass(frozen=True)
class TagRule:
    """One row of a tag table: the OSM objects it matches and the terrain they become."""

    name: str
    """What it is, for the import report."""
    on: str
    """``area``, ``line`` or ``point``."""
    tags: tuple[tuple[str, tuple[str, ...] | None], ...]
    """Every (key, values) must hold; values None means any value but ``no``."""
    terrain: int
    """Terrain code (``terrain.py``)."""
    layer: int
    """Painting order: a higher layer paints over a lower one."""
    exclude: tuple[tuple[str, tuple[str, ...] | None], ...] = ()
    """The rule does not match if any of these holds (the ``not`` key of the YAML)."""
    width: float | None = None
    """Lines: band width, metres; points: disc diameter, metres."""
    narrower_than: float | None = None
    """Lines: match only ways whose width tag is below this, metres."""

    def matches(self, tags: Mapping[str, str]) -> bool:
        """Does an object with these tags fall under this rule?"""
        if not all(_holds(tags, k, v) for k, v in self.tags):
            return False
        if any(_holds(tags, k, v) for k, v in self.exclude):
            return False
        if self.narrower_than is not None:
            w = parse_width(tags.get("width"))
            return w is not None and w < self.narrower_than
        return True

    def object_width(self, tags: Mapping[str, str]) -> float:
        """The width (lines) or diameter (points) to draw an object with, metres: its own ``width``
        (lines) or ``diameter_crown`` (points) tag when it has a valid one, else the rule's."""
        own = parse_width(tags.get("width" if self.on == "line" else "diameter_crown"))
        return own if own is not None else float(self.width or 0.0)


@dataclass(frozen=True)
class TagTable:
    """The mapping from OSM tags to terrain (``fireevac/data/osm_tags.yaml`` by default)."""

    rules: tuple[TagRule, ...]
    """In file order; painted by (layer, file order)."""
    default: int = OPEN
    """Terrain of a cell no rule covers."""
    source: str = "default"
    """Where the table came from (a path, or ``default``)."""

    @classmethod
    def from_dict(cls, data: Any, source: str = "<dict>") -> TagTable:
        """Build from the YAML structure of ``osm_tags.yaml``; a malformed table is a ConfigError naming
        the rule and key."""
        if not isinstance(data, dict) or not isinstance(data.get("rules"), list) or not data["rules"]:
            raise ConfigError(f"{source}: a tag table is a mapping with a non-empty list 'rules'")
        unknown = set(data) - {"rules", "default"}
        if unknown:
            raise ConfigError(f"{source}: unknown keys {sorted(unknown)} (a tag table has 'default' and 'rules')")
        default = _terrain(data.get("default", "open"), f"{source}: default")
        rules = []
        for i, raw in enumerate(data["rules"]):
            where = f"{source}: rules[{i}]"
            if not isinstance(raw, dict):
                raise ConfigError(f"{where} must be a mapping")
            bad = set(raw) - {"name", "geometry", "tags", "not", "terrain", "layer", "width", "narrower_than"}
            if bad:
                raise ConfigError(f"{where}: unknown keys {sorted(bad)}")
            where = f"{source}: rules[{i}] ({raw.get('name', 'unnamed')})"
            on = raw.get("geometry")
            if on not in GEOMETRIES:
                raise ConfigError(f"{where}: 'geometry' must be one of {', '.join(GEOMETRIES)}, got {on!r}")
            if "tags" not in raw:
                raise ConfigError(f"{where}: 'tags' is missing")
            layer = raw.get("layer", 0)
            if not isinstance(layer, int) or isinstance(layer, bool):
                raise ConfigError(f"{where}: 'layer' must be an integer, got {layer!r}")
            width = _positive(raw.get("width"), f"{where}: width")
            if on != "area" and width is None:
                raise ConfigError(f"{where}: a {on} rule needs a 'width' in metres")
            narrower = _positive(raw.get("narrower_than"), f"{where}: narrower_than")
            rules.append(TagRule(
                name=str(raw.get("name", f"rule {i}")), on=on, tags=_tag_condition(raw["tags"], f"{where}: tags"),
                terrain=_terrain(raw.get("terrain"), f"{where}: terrain"), layer=layer,
                exclude=_tag_condition(raw.get("not"), f"{where}: not"), width=width, narrower_than=narrower,
            ))  # fmt: skip
        return cls(rules=tuple(rules), default=default, source=source)

    @classmethod
    def from_yaml(cls, path: str | Path) -> TagTable:
        """Read a tag table file; an unreadable or malformed one is a ConfigError naming it."""
        p = Path(path)
        try:
            data = read_yaml(p, "tag table")
        except OSError as exc:
            raise ConfigError(f"cannot read the tag table {str(p)!r}: {exc.strerror}") from None
        except ReadError as exc:
            raise ConfigError(f"the tag table {exc}") from None
        return cls.from_dict(data, str(p))

    def keys(self) -> set[str]:
        """Every OSM key a rule looks at (objects without any are skipped early)."""
        return {k for r in self.rules for k, _ in r.tags}


def _terrain(raw: Any, where: str) -> int:
    if isinstance(raw, str) and raw in TERRAIN_NAMES:
        return TERRAIN_NAMES[raw]
    if isinstance(raw, str) and raw in TERRAIN_CHARS:
        return TERRAIN_CHARS[raw]
    raise ConfigError(f"{where} must be one of {', '.join(TERRAIN_NAMES)} (or a map character), got {raw!r}")


def _positive(raw: Any, where: str) -> float | None:
    if raw is None:
        return None
    if isinstance(raw, bool) or not isinstance(raw, int | float) or not math.isfinite(raw) or raw <= 0:
        raise ConfigError(f"{where} must be a positive number of metres, got {raw!r}")
    return float(raw)


def default_tags_text() -> str:
    """The text of the shipped tag table."""
    return (resources.files("fireevac") / "data" / "osm_tags.yaml").read_text(encoding="utf-8")


def default_tag_table() -> TagTable:
    """The shipped tag table (``fireevac/data/osm_tags.yaml``)."""
    return TagTable.from_dict(parse_yaml(default_tags_text(), DEFAULT_TAGS), DEFAULT_TAGS)


# ----------------------------------------------------------------------------
# bounding box and grid
# ----------------------------------------------------------------------------
@dataclass(frozen=True)
class BBox:
    """A longitude/latitude box, degrees (WGS84): west, south, east, north."""

    west: float
    south: float
    east: float
    north: float

    @classmethod
    def parse(cls, text: str) -> BBox:
        """``"W,S,E,N"`` (degrees); an empty or impossible box is an OSMError."""
        parts = [p.strip() for p in str(text).split(",")]
        try:
            values = [float(p) for p in parts]
        except ValueError:
            values = []
        if len(values) != 4 or not all(math.isfinite(v) for v in values):
            raise OSMError(f"--bbox expects four numbers W,S,E,N in degrees, got {text!r}")
        return cls(*values).checked()

    def checked(self) -> BBox:
        """This box, or an OSMError if it is empty or off the globe."""
        if not (-180 <= self.west <= 180 and -180 <= self.east <= 180 and -90 <= self.south <= 90
                and -90 <= self.north <= 90):  # fmt: skip
            raise OSMError(f"bbox {self} is off the globe (longitudes -180..180, latitudes -90..90)")
        if self.west >= self.east or self.south >= self.north:
            raise OSMError(f"bbox {self} is empty: it needs west < east and south < north")
        return self

    def intersection(self, other: BBox) -> BBox | None:
        """The common part of two boxes, or None."""
        w, s = max(self.west, other.west), max(self.south, other.south)
        e, n = min(self.east, other.east), min(self.north, other.north)
        return BBox(w, s, e, n) if w < e and s < n else None

    def area(self) -> float:
        """Area in square degrees (only ratios of it are used)."""
        return (self.east - self.west) * (self.north - self.south)

    def __str__(self) -> str:
        return f"{self.west:.7f},{self.south:.7f},{self.east:.7f},{self.north:.7f}"


@dataclass(frozen=True)
class Grid:
    """The raster: ``H x W`` cells of ``cell`` metres in a transverse Mercator projection centred on the
    box (row 0 north, column 0 west); the box's centre is the grid's centre."""

    H: int
    W: int
    cell: float
    lon0: float
    lat0: float

    @property
    def proj(self) -> str:
        """The PROJ string of the projection."""
        return (f"+proj=tmerc +lat_0={self.lat0:.9f} +lon_0={self.lon0:.9f} +k=1 +x_0=0 +y_0=0 "
                "+ellps=WGS84 +units=m +no_defs")  # fmt: skip

    @property
    def x0(self) -> float:
        """Projected x of the west edge."""
        return -self.W * self.cell / 2

    @property
    def y0(self) -> float:
        """Projected y of the north edge."""
        return self.H * self.cell / 2

    def cell_of(self, x: float, y: float) -> tuple[int, int]:
        """(row, col) of the cell holding projected point (x, y) (may be off the grid)."""
        return int(math.floor((self.y0 - y) / self.cell)), int(math.floor((x - self.x0) / self.cell))


def plan_grid(bbox: BBox, cell_size: float, pyproj: Any) -> Grid:
    """The grid of ``bbox`` at ``cell_size`` metres; refuses a map outside the accepted sizes."""
    lon0, lat0 = (bbox.west + bbox.east) / 2, (bbox.south + bbox.north) / 2
    probe = Grid(1, 1, cell_size, lon0, lat0)
    tr = pyproj.Transformer.from_crs("EPSG:4326", probe.proj, always_xy=True)
    xw, _ = tr.transform(bbox.west, lat0)
    xe, _ = tr.transform(bbox.east, lat0)
    _, ys = tr.transform(lon0, bbox.south)
    _, yn = tr.transform(lon0, bbox.north)
    width_m, height_m = xe - xw, yn - ys
    W, H = round(width_m / cell_size), round(height_m / cell_size)
    if not (MIN_SIZE <= H <= MAX_SIZE and MIN_SIZE <= W <= MAX_SIZE):
        longest, shortest = max(width_m, height_m), min(width_m, height_m)
        lo, hi = longest / (MAX_SIZE + 0.49), shortest / (MIN_SIZE - 0.5)
        fix = (f"use a cell size from {lo:.3g} to {hi:.3g} m, or change --bbox" if lo <= hi
               else "no cell size fits this box's shape: change --bbox")  # fmt: skip
        what = "too large" if max(H, W) > MAX_SIZE else "too small"
        raise OSMError(
            f"at a cell size of {cell_size:g} m the bbox ({width_m:.0f} m x {height_m:.0f} m) makes a {H}x{W} map, "
            f"{what}: maps from {MIN_SIZE}x{MIN_SIZE} to {MAX_SIZE}x{MAX_SIZE} cells are accepted; {fix}"
        )
    return Grid(H, W, float(cell_size), lon0, lat0)


# ----------------------------------------------------------------------------
# reading
# ----------------------------------------------------------------------------
@dataclass
class _Feature:
    rule: int
    seq: int
    geom: Any  # shapely geometry, lon/lat until projected
    width: float


@dataclass
class Extract:
    """What :func:`read_extract` found in a file."""

    features: list[_Feature] = field(default_factory=list)
    assembly_points: list[tuple[float, float]] = field(default_factory=list)
    """(lon, lat) of each ``emergency=assembly_point`` (an area's is its representative point)."""
    extent: BBox | None = None
    """The box the file says it covers (its header), else the extent of its nodes."""
    header_box: bool = False
    """Whether ``extent`` came from the file's header."""
    objects: int = 0
    """Nodes, ways, relations and assembled areas read."""
    skipped: dict[str, int] = field(default_factory=dict)
    """Tagged objects left out, by reason (:data:`MISSING_NODES`, :data:`OFF_THE_GLOBE`)."""
    buildings: int = 0
    """Objects tagged ``building`` (not ``no``) inside the box."""
    timestamp: str | None = None
    """The file's replication timestamp, when its header has one."""
    counts: dict[int, int] = field(default_factory=dict)
    """Matched objects per rule index."""


MISSING_NODES = "nodes of it are missing from the extract (clipped at its edge)"
"""Why a tagged object is skipped: a way (or area) whose nodes a clipped extract lacks."""
OFF_THE_GLOBE = "it has a node off the globe (latitude beyond -90..90 or longitude beyond -180..180)"
"""Why a tagged object is skipped: it is, or holds, a node with a location no map can hold."""
_UNDEFINED = 2**31 - 1
"""osmium's coordinate of a location that is not set (a node missing from the extract)."""


def _format_error(path: Path, exc: Exception) -> OSMError:
    text = str(exc)
    if "Could not detect file format" in text:
        return OSMError("cannot tell the file's format from its name: name it .osm (XML) or .osm.pbf (PBF)", path)
    if "coordinate" in text:  # osmium's XML parser stops at a number it cannot read as one
        return OSMError(f"not a readable OSM file ({text}; a coordinate is a decimal number of degrees, "
                        "longitudes -180..180, latitudes -90..90)", path)  # fmt: skip
    return OSMError(f"not a readable OSM file ({text})", path)


def _why_unbuilt(obj: Any) -> str:
    """Why the geometry of ``obj`` cannot be built: :data:`OFF_THE_GLOBE` if it is, or holds, a node
    whose location is set but invalid, else :data:`MISSING_NODES`."""
    locations = [obj.location] if obj.is_node() else [n.location for n in getattr(obj, "nodes", ())]
    for loc in locations:
        if not loc.valid() and (loc.x, loc.y) != (_UNDEFINED, _UNDEFINED):
            return OFF_THE_GLOBE
    return MISSING_NODES


def _lost_area(way: Any, tags: Mapping[str, str], area_rules: list[tuple[int, TagRule]]) -> bool:
    """Is ``way`` a closed way that an area rule (or the building count) would take, whose area osmium
    cannot assemble because a node of it has no valid location?"""
    if not way.is_closed() or all(n.location.valid() for n in way.nodes):
        return False
    return tags.get("building", "no") != "no" or any(r.matches(tags) for _, r in area_rules)


def _objects(path: Path, osmium: Any) -> Iterator[Any]:
    """The objects of ``path`` with their areas; what osmium cannot read (a broken file, a coordinate
    that is no number, a tag longer than OSM allows) is an :class:`OSMError` naming the file."""
    try:
        yield from osmium.FileProcessor(str(path)).with_areas()
    except (RuntimeError, ValueError, osmium.InvalidLocationError) as exc:
        raise _format_error(path, exc) from None


def _near(obj: Any, bbox: BBox | None) -> bool:
    """Does an object whose geometry could not be built have a located node inside ``bbox`` (any node
    without a box)?  An area assembled from a relation has no node list here: it counts."""
    nodes = getattr(obj, "nodes", None)
    if nodes is None or bbox is None:
        return True
    for n in nodes:
        loc = n.location
        if loc.valid() and bbox.west <= loc.lon <= bbox.east and bbox.south <= loc.lat <= bbox.north:
            return True
    return False


def read_header(path: Path) -> tuple[BBox | None, str | None]:
    """The box a file's header says it covers (None if it gives none) and its replication timestamp;
    a file osmium cannot open is an :class:`OSMError`."""
    osmium = require_osm()[0]
    try:
        reader = osmium.io.Reader(str(path), osmium.osm.osm_entity_bits.NOTHING)
        header = reader.header()
        reader.close()
    except RuntimeError as exc:
        raise _format_error(path, exc) from None
    box, extent = header.box(), None
    if box.valid():
        w, s, e, n = box.bottom_left.lon, box.bottom_left.lat, box.top_right.lon, box.top_right.lat
        extent = BBox(w, s, e, n) if w < e and s < n else None
    return extent, header.get("osmosis_replication_timestamp") or None


def read_extract(path: Path, table: TagTable, bbox: BBox | None, progress: bool | None = False) -> Extract:
    """Every object of ``path`` that a rule of ``table`` matches (inside ``bbox``, when given), as
    lon/lat geometry, with the file's extent and its assembly points."""
    osmium, shapely, _ = require_osm()
    from tqdm import tqdm

    out = Extract()
    out.extent, out.timestamp = read_header(path)
    out.header_box = out.extent is not None
    wkb = osmium.geom.WKBFactory()
    keys = table.keys() | {"emergency", "building"}
    lon_min = lat_min = math.inf
    lon_max = lat_max = -math.inf
    by_geometry = {g: [(i, r) for i, r in enumerate(table.rules) if r.on == g] for g in GEOMETRIES}
    seq = 0
    bar = tqdm(desc=f"reading {path.name}", unit=" objects", unit_scale=True, leave=False, file=sys.stderr,
               disable=True if progress is False else None, mininterval=0.5)  # fmt: skip
    try:
        for obj in _objects(path, osmium):
            out.objects += 1
            if out.objects % 4096 == 0:
                bar.update(4096)
            if obj.is_node():
                loc = obj.location
                if loc.valid():
                    lon_min, lon_max = min(lon_min, loc.lon), max(lon_max, loc.lon)
                    lat_min, lat_max = min(lat_min, loc.lat), max(lat_max, loc.lat)
                kind = "point"
            elif obj.is_area():
                kind = "area"
            elif obj.is_way():
                kind = "line"
            else:
                continue  # relations: their areas come through the assembler
            tags = obj.tags
            if not any(k in tags for k in keys):
                continue
            tags = dict(tags)
            rules = [(i, r) for i, r in by_geometry[kind] if r.matches(tags)]
            assembly = tags.get("emergency") == "assembly_point" and kind != "line"
            building = kind == "area" and tags.get("building", "no") != "no"
            if not rules and not assembly and not building:
                if kind == "line" and _lost_area(obj, tags, by_geometry["area"]) and _near(obj, bbox):
                    _skip(out, _why_unbuilt(obj))  # osmium makes no area of it: it comes no more
                continue
            try:
                if kind == "point":
                    geom = shapely.from_wkb(wkb.create_point(obj))
                elif kind == "line":
                    geom = shapely.from_wkb(wkb.create_linestring(obj))
                else:
                    geom = shapely.from_wkb(wkb.create_multipolygon(obj))
            except (RuntimeError, osmium.InvalidLocationError, shapely.errors.GEOSException):
                if _near(obj, bbox):
                    _skip(out, _why_unbuilt(obj))
                continue
            if bbox is not None:
                x0, y0, x1, y1 = geom.bounds
                if x1 < bbox.west or x0 > bbox.east or y1 < bbox.south or y0 > bbox.north:
                    continue
            if building:
                out.buildings += 1
            if assembly:
                p = geom if kind == "point" else shapely.point_on_surface(geom)
                out.assembly_points.append((p.x, p.y))
            for i, r in rules:
                out.features.append(_Feature(i, seq, geom, r.object_width(tags)))
                out.counts[i] = out.counts.get(i, 0) + 1
                seq += 1
    finally:
        bar.close()
    if out.extent is None and lon_min <= lon_max:
        out.extent = BBox(lon_min, lat_min, lon_max, lat_max) if lon_min < lon_max and lat_min < lat_max else None
    return out


def _skip(out: Extract, why: str) -> None:
    out.skipped[why] = out.skipped.get(why, 0) + 1


# ----------------------------------------------------------------------------
# rasterising
# ----------------------------------------------------------------------------
def _project(geom: Any, transformer: Any, shapely: Any) -> Any:
    def fn(xy: np.ndarray) -> np.ndarray:
        x, y = transformer.transform(xy[:, 0], xy[:, 1])
        return np.column_stack([x, y])

    return shapely.transform(geom, fn)


def _cells(geom: Any, grid: Grid, shapely: Any) -> tuple[np.ndarray, np.ndarray]:
    """Rows and columns of the cells whose centre lies inside ``geom`` (projected)."""
    xmin, ymin, xmax, ymax = geom.bounds
    cs = grid.cell
    c_lo = max(0, math.ceil((xmin - grid.x0) / cs - 0.5))
    c_hi = min(grid.W - 1, math.floor((xmax - grid.x0) / cs - 0.5))
    r_lo = max(0, math.ceil((grid.y0 - ymax) / cs - 0.5))
    r_hi = min(grid.H - 1, math.floor((grid.y0 - ymin) / cs - 0.5))
    if c_lo > c_hi or r_lo > r_hi:
        return np.empty(0, np.int64), np.empty(0, np.int64)
    rows, cols = np.mgrid[r_lo : r_hi + 1, c_lo : c_hi + 1]
    xs = grid.x0 + (cols + 0.5) * cs
    ys = grid.y0 - (rows + 0.5) * cs
    shapely.prepare(geom)
    inside = shapely.contains_xy(geom, xs, ys)
    return rows[inside], cols[inside]


def _polygonal(geom: Any, shapely: Any) -> Any:
    """The polygons of ``geom``, repaired with ``make_valid`` if it is invalid (a clipped extract's
    self-touching rings); None if nothing polygonal is left."""
    if not shapely.is_valid(geom):
        geom = shapely.make_valid(geom)
    parts = [g for g in shapely.get_parts(geom) if g.geom_type in ("Polygon", "MultiPolygon")]
    if not parts:
        return None
    return parts[0] if len(parts) == 1 else shapely.union_all(parts)


def rasterise(ex: Extract, table: TagTable, grid: Grid, cfg: OSMImportConfig, progress: bool | None = False):
    """The terrain array of the extract's features on ``grid`` and the cells each rule drew."""
    _, shapely, pyproj = require_osm()
    from tqdm import tqdm

    tr = pyproj.Transformer.from_crs("EPSG:4326", grid.proj, always_xy=True)
    terrain = np.full((grid.H, grid.W), table.default, dtype=np.int8)
    min_width = cfg.min_line_cells * grid.cell
    order = sorted(ex.features, key=lambda f: (table.rules[f.rule].layer, f.rule, f.seq))
    drawn: dict[int, int] = {}
    for f in tqdm(order, desc="rasterising", unit=" objects", leave=False, file=sys.stderr,
                  disable=True if progress is False else None, mininterval=0.5):  # fmt: skip
        rule = table.rules[f.rule]
        g = _project(f.geom, tr, shapely)
        if rule.on == "area":
            g = _polygonal(g, shapely)
            if g is None:
                continue
        else:
            g = shapely.buffer(g, max(f.width, min_width) / 2, quad_segs=4)
        rows, cols = _cells(g, grid, shapely)
        if len(rows):
            terrain[rows, cols] = rule.terrain
            drawn[f.rule] = drawn.get(f.rule, 0) + len(rows)
    alleys = narrow_gaps(terrain, cfg.alley_width_m / grid.cell)
    terrain[alleys] = TYPE_III
    drawn[-1] = int(alleys.sum())
    return terrain, drawn, tr


def narrow_gaps(terrain: np.ndarray, max_cells: float) -> np.ndarray:
    """(H, W) mask of the open cells in a run of non-Type-I cells, along a row or a column, that is
    shorter than ``max_cells`` and has a Type I cell at both ends (:attr:`OSMImportConfig.alley_width_m`)."""
    out = np.zeros(terrain.shape, dtype=np.bool_)
    if max_cells <= 1:
        return out
    for grid, mask in ((terrain, out), (terrain.T, out.T)):
        wall = grid == TYPE_I
        for r in range(grid.shape[0]):
            w = np.flatnonzero(wall[r])
            gaps = np.diff(w) - 1  # non-wall cells between consecutive wall cells
            for k in np.flatnonzero((gaps > 0) & (gaps < max_cells)):
                seg = slice(w[k] + 1, w[k + 1])
                mask[r, seg] |= grid[r, seg] == OPEN
    return out


# ----------------------------------------------------------------------------
# the whole import
# ----------------------------------------------------------------------------
@dataclass
class ImportResult:
    """A map and scenario built from an OSM file, with what the import found and could not place."""

    city: CityMap
    scenario: Scenario
    grid: Grid
    bbox: BBox
    source: Path
    table: TagTable
    notes: list[str]
    """Everything that could not be placed or drawn as asked, one line each (also in the map file)."""
    stats: dict[str, Any]
    """Counts: objects read, drawn per rule, terrain shares, assembly points, unreachable cells."""
    skipped: dict[str, int] = field(default_factory=dict)
    """Tagged objects left out, by reason (also among the notes)."""

    def terrain_shares(self) -> dict[str, float]:
        """Share of the map's cells of each terrain, by label (open, Type I, ...)."""
        counts = np.bincount(self.city.terrain.ravel(), minlength=5)
        return {TERRAIN_LABELS[k]: counts[k] / counts.sum() for k in range(5)}


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def import_osm(
    path: str | Path,
    bbox: BBox | str | None = None,
    cell_size: float | None = None,
    tags: TagTable | str | Path | None = None,
    name: str | None = None,
    config: OSMImportConfig | None = None,
    scenario_config: DistrictScenarioConfig | None = None,
    progress: bool | None = False,
) -> ImportResult:
    """Read an OSM extract and build its map and scenario (see the module docstring).

    ``bbox``: ``BBox`` or ``"W,S,E,N"``; default the file's header box, else its nodes' extent.
    ``cell_size``: metres (default :attr:`OSMImportConfig.cell_size`).  ``tags``: a table, a YAML
    path, or None for the shipped one.  Raises :class:`OSMError` (a ``MapError``) for input that
    cannot make a map, ``ConfigError`` for a bad tag table, :class:`MissingExtraError` without the
    ``[osm]`` extra."""
    require_osm()
    cfg = config or OSMImportConfig()
    p = Path(path)
    if name is not None:
        check_map_name(name)
    if not p.is_file():
        raise OSMError("no such file" if not p.exists() else "not a file", p)
    size = _checked_cell_size(cell_size, cfg)
    table = tags if isinstance(tags, TagTable) else default_tag_table() if tags is None else TagTable.from_yaml(tags)
    box = BBox.parse(bbox) if isinstance(bbox, str) else bbox.checked() if bbox is not None else None
    header_box, _ = read_header(p)
    if box is not None or header_box is not None:  # a map size out of range fails before the file is read
        plan_grid(box or header_box, float(size), require_osm()[2])
    ex = read_extract(p, table, box, progress)
    if ex.extent is None:
        raise OSMError("the file holds no located node: it is empty or not an OSM extract", p)
    notes: list[str] = []
    box = _box_on_the_data(box, ex, table, p, notes)
    grid = plan_grid(box, float(size), require_osm()[2])
    if ex.buildings == 0:
        raise OSMError(f"the extract has no buildings (building=*) inside bbox {box}: fire origins are placed in "
                       "buildings", p)  # fmt: skip
    terrain, drawn, tr = rasterise(ex, table, grid, cfg, progress)
    notes += skipped_notes(ex.skipped)
    stem = name or re.sub(r"(\.osm)?(\.pbf|\.xml|\.osm)$", "", p.name) or "osm"
    if not (terrain == OPEN).any():
        raise OSMError("the map has no open cell: every cell is covered by a rule of the tag table", p)
    city = CityMap(terrain=terrain, name=stem)
    safe = _assembly_cells(ex, tr, grid)
    scfg = scenario_config or DistrictScenarioConfig(snap_radius=cfg.snap_radius_m / grid.cell)
    scenario, scn_notes = district_scenario(city, safe_zones=safe or None, config=scfg)
    notes += scn_notes
    pockets = _cut_off_cells(city, notes)
    stats = {
        "objects": ex.objects,
        "features": len(ex.features),
        "buildings": ex.buildings,
        "skipped": sum(ex.skipped.values()),
        "assembly_points": len(ex.assembly_points),
        "assembly_points_in_map": len(safe),
        "drawn": {
            **{table.rules[i].name: drawn.get(i, 0) for i in sorted(ex.counts)},
            "narrow gaps (alleys)": drawn.get(-1, 0),
        },
        "unreachable_cells": pockets,
        "safe_zones": (
            f"{len(set(map(tuple, scenario.pairs[:, 2:].tolist())))} cells of {len(safe)} assembly points"
            if safe and not any(n.startswith("no given safe zone") for n in scn_notes)
            else "the open perimeter"
        ),  # fmt: skip
        "timestamp": ex.timestamp,
        "sha256": _sha256(p),
    }
    return ImportResult(city, scenario, grid, box, p, table, notes, stats, dict(ex.skipped))


def check_map_name(name: str) -> str:
    """``name``, or an :class:`OSMError` if it cannot stand in a map file's header line: empty, or
    holding a line break or another control character."""
    bad = sorted({ch for ch in name if unicodedata.category(ch) in ("Cc", "Cf", "Cs", "Co", "Cn", "Zl", "Zp")})
    if not name.strip() or bad:
        what = "is empty" if not bad else "holds " + ", ".join(f"U+{ord(ch):04X}" for ch in bad)
        raise OSMError(f"map name {name!r} {what}: it goes into the map file's first line, so it must be one line "
                       "of printable text")  # fmt: skip
    return name


def skipped_notes(skipped: Mapping[str, int]) -> list[str]:
    """One note per reason objects were skipped for, with their count."""
    return [f"{n} tagged object{'s were' if n != 1 else ' was'} skipped: {why}" for why, n in skipped.items()]


def _checked_cell_size(cell_size: float | None, cfg: OSMImportConfig) -> float:
    """The cell size in metres: ``cell_size``, or the configured one; an :class:`OSMError` outside
    ``min_cell_size..max_cell_size``."""
    size = cell_size if cell_size is not None else cfg.cell_size
    if not (isinstance(size, int | float) and math.isfinite(size) and cfg.min_cell_size <= size <= cfg.max_cell_size):
        raise OSMError(f"cell size must be from {cfg.min_cell_size:g} to {cfg.max_cell_size:g} m, got {size!r}")
    return size


def _box_on_the_data(box: BBox | None, ex: Extract, table: TagTable, p: Path, notes: list[str]) -> BBox:
    """The box to map: ``box``, or the extract's extent without one.  A box beside the data is an
    :class:`OSMError`; one that lies more than 1 % outside it gets a note (that part is the table's
    default terrain)."""
    if box is None:
        return ex.extent
    common = box.intersection(ex.extent)
    if common is None:
        raise OSMError(f"bbox {box} lies outside the data (the file covers {ex.extent})", p)
    outside = 1 - common.area() / box.area()
    if outside > 0.01:
        notes.append(f"{outside:.0%} of the bbox lies outside the file's data ({ex.extent}): it is "
                     f"{TERRAIN_LABELS[table.default]} on the map")  # fmt: skip
    return box


def _assembly_cells(ex: Extract, tr, grid: Grid) -> list[tuple[int, int]]:
    """The safe zones: the cells of the extract's assembly points inside the grid (``tr``: the
    transformer from longitude and latitude to the grid's metres)."""
    safe = []
    for lon, lat in ex.assembly_points:
        x, y = tr.transform(lon, lat)
        r, c = grid.cell_of(x, y)
        if 0 <= r < grid.H and 0 <= c < grid.W:
            safe.append((r, c))
    return safe


def _cut_off_cells(city: CityMap, notes: list[str]) -> int:
    """How many cells the evacuee may enter lie off its street network (a note if any: they are kept
    as drawn)."""
    network = street_network(city)
    evac = access_mask(city, TerrainTable(), EVACUEE)
    pockets = int((evac & ~network).sum())
    if pockets:
        notes.append(f"{pockets} cells the evacuee may enter ({pockets / evac.sum():.1%}) are cut off from the street "
                     "network (closed courtyards, unmapped doors); they are kept as drawn")  # fmt: skip
    return pockets


def map_file_text(res: ImportResult, date: _dt.date | None = None) -> str:
    """The map file of an import: provenance and attribution as ``;`` comments, then the grid."""
    from fireevac._version import __version__

    g = res.grid
    day = (date or _dt.date.today()).isoformat()
    shares = ", ".join(f"{k} {v:.1%}" for k, v in res.terrain_shares().items())
    lines = [
        f"fireevac map {res.city.name}: imported from OpenStreetMap by `fireevac import-osm` (fireevac {__version__})",
        ATTRIBUTION,
        f"source: {res.source.name} (sha256 {res.stats['sha256'][:16]}...)"
        + (f", data as of {res.stats['timestamp']}" if res.stats.get("timestamp") else ""),
        f"bbox (W,S,E,N degrees, WGS84): {res.bbox}",
        f"cell size: {g.cell:g} m; {g.H} rows x {g.W} columns ({g.H * g.cell:.0f} m x {g.W * g.cell:.0f} m); row 0 is "
        "north",
        f"projection: transverse Mercator centred at {g.lat0:.6f} N {g.lon0:.6f} E",
        f"date: {day}",
        f"tag table: {res.table.source}",
        f"terrain: {shares}",
        ". open  # Type I (building, water)  T Type II (trees)  A Type III (alley)  I Type IV (indoor)",
    ]
    lines += [f"note: {n}" for n in res.notes]
    return "".join(f"; {line}\n" for line in lines) + res.city.to_text()


def write_import(res: ImportResult, out: str | Path, date: _dt.date | None = None) -> tuple[Path, Path]:
    """Write the map to ``out`` and its scenario to ``<out stem>.scenario.json``, both or neither:
    each goes to a temporary file first, and only when both are complete are they moved into place."""
    out = Path(out)
    scn_path = out.with_suffix(".scenario.json")
    texts = [(out, map_file_text(res, date)), (scn_path, res.scenario.to_json())]
    parse_map(texts[0][1], out)  # the written map reads back (a bug here must not leave a file)
    temps: list[str] = []
    try:
        for target, text in texts:
            parent = target.parent if str(target.parent) else Path(".")
            fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=parent)
            temps.append(tmp)
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                f.write(text)
            mask = os.umask(0)
            os.umask(mask)
            os.chmod(tmp, 0o666 & ~mask)
        for (target, _), tmp in zip(texts, temps, strict=True):
            os.replace(tmp, target)
    except BaseException as exc:
        for tmp in temps:
            Path(tmp).unlink(missing_ok=True)
        if isinstance(exc, OSError) and exc.errno is not None:
            raise OSError(exc.errno, exc.strerror or str(exc), str(out)) from exc
        raise
    return out, scn_path


# ----------------------------------------------------------------------------
# command line: fireevac import-osm
# ----------------------------------------------------------------------------
def add_import_osm_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``fireevac import-osm``."""
    d = OSMImportConfig()
    p.add_argument("file", nargs="?", metavar="FILE", help="OpenStreetMap extract: .osm (XML) or .osm.pbf (PBF)")
    p.add_argument(
        "--bbox", default=None, metavar="W,S,E,N",
        help="the area to convert, degrees (west, south, east, north longitude/latitude); default: the box the "
        "file's header gives, else the extent of its nodes",
    )  # fmt: skip
    p.add_argument(
        "--cell-size", type=float, default=d.cell_size, metavar="METRES",
        help=f"side of one map cell in metres (default: %(default)g); the map must come out from {MIN_SIZE} to "
        f"{MAX_SIZE} cells a side",
    )  # fmt: skip
    p.add_argument(
        "--out", default=None, metavar="PATH",
        help="map file to write (.txt); its scenario goes next to it as <stem>.scenario.json (default: the "
        "file's name without .osm/.pbf, in the current directory)",
    )  # fmt: skip
    p.add_argument(
        "--tags", default=None, metavar="FILE",
        help="tag table (YAML) mapping OSM tags to terrain, replacing the shipped one; --print-tags writes the "
        "shipped one to start from (docs/osm.md)",
    )  # fmt: skip
    p.add_argument("--name", default=None, help="map name in the file's header (default: the output file's stem)")
    p.add_argument("--print-tags", action="store_true", help="print the shipped tag table (YAML) and exit")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bars")


def _default_out(source: Path) -> Path:
    stem = re.sub(r"(\.osm)?(\.pbf|\.xml|\.osm)$", "", source.name) or "osm"
    return Path(f"{stem}.txt")


def run_import_osm(args: argparse.Namespace, report: Callable[[str], None] = print) -> int:
    """``fireevac import-osm``: convert an extract, write the map and scenario, print a report."""
    from fireevac.cliutil import UsageError, check_output_path

    if args.print_tags:
        sys.stdout.write(default_tags_text())
        return 0
    if args.file is None:
        raise UsageError("import-osm needs an OSM FILE (.osm or .osm.pbf)")
    try:
        require_osm()
    except MissingExtraError as exc:
        raise UsageError(str(exc)) from None
    source = Path(args.file)
    out = Path(args.out) if args.out is not None else _default_out(source)
    check_output_path(out, ".txt")
    scn_out = out.with_suffix(".scenario.json")
    if scn_out.is_dir():
        raise UsageError(f"output path {str(scn_out)!r} is a directory")
    if out.resolve() == source.resolve():
        raise UsageError(f"--out {str(out)!r} is the input file")
    if args.name is not None:
        check_map_name(args.name)
    bbox = BBox.parse(args.bbox) if args.bbox is not None else None
    res = import_osm(source, bbox, args.cell_size, args.tags, name=args.name or out.stem,
                     progress=False if args.no_progress else None)  # fmt: skip
    write_import(res, out)
    g = res.grid
    report(f"fireevac import-osm: {source.name} -> {out} ({g.H}x{g.W} cells of {g.cell:g} m, bbox {res.bbox})")
    report("terrain: " + ", ".join(f"{k} {v:.1%}" for k, v in res.terrain_shares().items()))
    drawn = ", ".join(f"{k} {v}" for k, v in res.stats["drawn"].items() if v)
    report(f"read {res.stats['objects']} objects, {res.stats['features']} matched the tag table ({res.table.source}); "
           f"cells drawn per rule: {drawn}")  # fmt: skip
    s = res.scenario
    safe = res.stats["safe_zones"]
    report(f"scenario {scn_out}: {len(s.fire_origins)} fire origins in buildings near the centre, {len(s.pairs)} "
           f"start/safe pairs (safe zones: {safe}), rescuers at {s.rescuer_starts}")  # fmt: skip
    skipped = skipped_notes(res.skipped)
    for n in skipped:  # input left out: on stderr too, where a script's log keeps it
        print(f"fireevac import-osm: warning: {n}", file=sys.stderr)
    for n in res.notes:
        if n not in skipped:
            report(f"note: {n}")
    return 0
