"""``fireevac import-osm``: OpenStreetMap extracts as maps and scenarios (docs/osm.md).

Hand-made ``.osm`` snippets check the tag table (a building, an alley, a park with trees, an
assembly point, indoor spaces); the shipped real extract ``tests/data/helsinki-kluuvi.osm.pbf``
goes end to end (import, load, an episode, evaluate); both file formats give the same map; bad
input is refused with exit status 2 and no output; the shipped district ``helsinki`` is checked.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from fireevac import cli
from fireevac.world.scenario import resolve, street_network
from fireevac.world.terrain import OPEN, TYPE_I, TYPE_II, TYPE_III, TYPE_IV

osmium = pytest.importorskip("osmium")  # the [osm] extra, part of [dev]
from fireevac.world import osm  # noqa: E402

DATA = Path(__file__).resolve().parent / "data"
KLUUVI = DATA / "helsinki-kluuvi.osm.pbf"
LAT0, LON0 = 60.0, 25.0
HALF = 60.0
"""Snippets cover +-60 m around (LAT0, LON0): 40 x 40 cells of 3 m."""


# ----------------------------------------------------------------------------
# hand-made snippets
# ----------------------------------------------------------------------------
def lonlat(x: float, y: float) -> tuple[float, float]:
    """Longitude and latitude of the point x metres east, y metres north of the snippet's centre."""
    return LON0 + x / (111_320 * math.cos(math.radians(LAT0))), LAT0 + y / 111_320


class Snippet:
    """A tiny OSM XML file built from points in metres around the centre."""

    def __init__(self, half: float = HALF):
        self.half = half
        self.nodes: list[str] = []
        self.ways: list[str] = []
        self._id = 0

    def _tags(self, tags: dict[str, str]) -> str:
        return "".join(f'<tag k="{k}" v="{v}"/>' for k, v in tags.items())

    def node(self, x: float, y: float, **tags: str) -> int:
        self._id += 1
        lon, lat = lonlat(x, y)
        attrs = f'id="{self._id}" version="1" lat="{lat:.8f}" lon="{lon:.8f}"'
        self.nodes.append(f"<node {attrs}>{self._tags(tags)}</node>")
        return self._id

    def way(self, points: list[tuple[float, float]], closed: bool = False, tags: dict[str, str] | None = None) -> int:
        ids = [self.node(x, y) for x, y in points]
        if closed:
            ids.append(ids[0])
        self._id += 1
        refs = "".join(f'<nd ref="{i}"/>' for i in ids)
        self.ways.append(f'<way id="{self._id}" version="1">{refs}{self._tags(tags or {})}</way>')
        return self._id

    def rect(self, x0: float, y0: float, x1: float, y1: float, **tags: str) -> int:
        return self.way([(x0, y0), (x1, y0), (x1, y1), (x0, y1)], closed=True, tags=tags)

    def write(self, path: Path) -> Path:
        w, s = lonlat(-self.half, -self.half)
        e, n = lonlat(self.half, self.half)
        body = "\n".join(self.nodes + self.ways)
        path.write_text(
            '<?xml version="1.0" encoding="UTF-8"?>\n<osm version="0.6" generator="fireevac tests">\n'
            f'<bounds minlat="{s:.8f}" minlon="{w:.8f}" maxlat="{n:.8f}" maxlon="{e:.8f}"/>\n{body}\n</osm>\n',
            encoding="utf-8",
        )
        return path


def cell(res: osm.ImportResult, x: float, y: float) -> int:
    """Terrain of the cell holding the point x, y metres from the centre."""
    tr = __import__("pyproj").Transformer.from_crs("EPSG:4326", res.grid.proj, always_xy=True)
    r, c = res.grid.cell_of(*tr.transform(*lonlat(x, y)))
    return int(res.city.terrain[r, c])


def to_pbf(xml: Path, pbf: Path) -> Path:
    """The same data written by osmium as PBF (the header box carried over)."""
    reader = osmium.io.Reader(str(xml), osmium.osm.osm_entity_bits.NOTHING)
    header = reader.header()
    reader.close()
    writer = osmium.SimpleWriter(str(pbf), header=header, overwrite=True)
    try:
        for obj in osmium.FileProcessor(str(xml)):
            writer.add(obj)
    finally:
        writer.close()
    return pbf


def test_one_building_is_type_i_and_holds_the_fire(tmp_path):
    sn = Snippet()
    sn.rect(-15, -15, 15, 15, building="yes")
    res = osm.import_osm(sn.write(tmp_path / "one.osm"))
    t = res.city.terrain
    assert res.city.shape == (40, 40) and res.grid.cell == 3.0
    assert 90 <= (t == TYPE_I).sum() <= 110  # 30 m x 30 m at 3 m cells: 100 cells
    assert set(np.unique(t)) == {OPEN, TYPE_I}
    assert cell(res, 0, 0) == TYPE_I and cell(res, 30, 0) == OPEN
    for r, c in res.scenario.fire_origins:  # fire origins: building cells at the street
        assert t[r, c] == TYPE_I
        assert any(t[r + dr, c + dc] == OPEN for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1)))
    # safe zones: the open perimeter (no assembly point); every pair reaches its safe zone
    pairs = res.scenario.pairs
    assert ((pairs[:, 2] % 39 == 0) | (pairs[:, 3] % 39 == 0)).all()
    assert res.stats["safe_zones"] == "the open perimeter"


def test_an_alley_between_buildings_is_type_iii(tmp_path):
    sn = Snippet()
    sn.rect(-40, -30, -2, 30, building="yes")
    sn.rect(2, -30, 40, 30, building="yes")
    sn.way([(0, -45), (0, 45)], tags={"highway": "service", "service": "alley"})
    res = osm.import_osm(sn.write(tmp_path / "alley.osm"))
    assert cell(res, 0, 0) == TYPE_III and cell(res, 0, 20) == TYPE_III
    assert cell(res, -20, 0) == TYPE_I and cell(res, 20, 0) == TYPE_I
    assert res.stats["drawn"]["service alley"] > 0
    # the evacuee walks through it from north to south; the LLR may not enter it
    net = street_network(res.city)
    alley = res.city.terrain == TYPE_III
    assert (net & alley).any()


def test_a_narrow_unmapped_gap_between_buildings_is_an_alley(tmp_path):
    sn = Snippet()
    sn.rect(-40, -30, -0.5, 30, building="yes")
    sn.rect(2.5, -30, 40, 30, building="yes")  # a 3 m gap (one column of cell centres), no way mapped in it
    sn.rect(-40, 40, 40, 50, building="yes")  # 10 m north of them: a street, not an alley
    res = osm.import_osm(sn.write(tmp_path / "gap.osm"))
    assert cell(res, 1, 0) == TYPE_III
    assert cell(res, 0, 35) == OPEN
    assert res.stats["drawn"]["narrow gaps (alleys)"] > 0
    off = osm.import_osm(tmp_path / "gap.osm", config=osm.OSMImportConfig(alley_width_m=0))
    assert cell(off, 1, 0) == OPEN


def test_a_park_with_trees_and_a_wood(tmp_path):
    sn = Snippet()
    sn.rect(-50, -50, -30, -30, building="yes")
    sn.rect(-20, -20, 40, 40, leisure="park")
    for x, y in ((0, 0), (15, 0), (0, 15)):
        sn.node(x, y, natural="tree")
    sn.node(30, 30, natural="tree", diameter_crown="9")
    sn.rect(-50, 20, -30, 40, natural="wood")
    res = osm.import_osm(sn.write(tmp_path / "park.osm"))
    for x, y in ((0, 0), (15, 0), (0, 15), (30, 30)):
        assert cell(res, x, y) == TYPE_II
    assert cell(res, 7.5, 7.5) == OPEN  # the park's grass between its trees is open ground
    assert cell(res, -40, 30) == TYPE_II  # the wood
    trees = res.city.terrain == TYPE_II
    wood = 7 * 7  # 20 m x 20 m
    small = trees.sum() - wood
    assert 4 <= small <= 4 * 9  # each tree a small disc: 1.5 cells across or its crown (9 m: 3 cells)


def test_assembly_points_are_the_safe_zones(tmp_path):
    sn = Snippet()
    sn.rect(-15, -15, 15, 15, building="yes")
    sn.node(-40, -40, emergency="assembly_point")
    sn.node(0, 0, emergency="assembly_point")  # inside the building: moved to its street side
    res = osm.import_osm(sn.write(tmp_path / "assembly.osm"))
    safe = {tuple(p) for p in res.scenario.pairs[:, 2:].tolist()}
    tr = __import__("pyproj").Transformer.from_crs("EPSG:4326", res.grid.proj, always_xy=True)
    corner = res.grid.cell_of(*tr.transform(*lonlat(-40, -40)))
    assert corner in safe and len(safe) == 2
    assert res.stats["assembly_points_in_map"] == 2 and "assembly points" in res.stats["safe_zones"]
    for r, c in safe:
        assert res.city.terrain[r, c] == OPEN
    far = Snippet()
    far.rect(-45, -45, 45, 45, building="yes")
    far.rect(-10, -10, 10, 10, building="no", leisure="garden")  # nothing: still inside the building
    far.node(0, 0, emergency="assembly_point")  # 45 m from the street: too far to be moved there
    res = osm.import_osm(far.write(tmp_path / "far.osm"))
    assert any("not placed" in n for n in res.notes)
    assert any("open perimeter cells are the safe zones" in n for n in res.notes)
    assert res.stats["safe_zones"] == "the open perimeter"


def test_indoor_spaces_and_passages_are_type_iv(tmp_path):
    sn = Snippet()
    sn.rect(-50, -10, -10, 30, building="retail", shop="mall")
    sn.rect(10, -10, 50, 30, building="yes")
    sn.way([(30, -20), (30, 40)], tags={"highway": "footway", "tunnel": "building_passage"})
    sn.way([(-50, -30), (50, -30)], tags={"highway": "footway", "covered": "yes"})
    res = osm.import_osm(sn.write(tmp_path / "indoor.osm"))
    assert cell(res, -30, 10) == TYPE_IV  # the mall
    assert cell(res, 30, 10) == TYPE_IV and cell(res, 20, 10) == TYPE_I  # a passage through a building
    assert cell(res, 0, -30) == TYPE_III  # a covered footway


def test_both_file_formats_give_the_same_map(tmp_path):
    sn = Snippet()
    sn.rect(-15, -15, 15, 15, building="yes")
    sn.rect(20, 20, 40, 40, natural="wood")
    sn.way([(-50, 0), (-20, 0)], tags={"highway": "service", "service": "alley"})
    xml = sn.write(tmp_path / "both.osm")
    pbf = to_pbf(xml, tmp_path / "both.osm.pbf")
    a, b = osm.import_osm(xml), osm.import_osm(pbf)
    assert np.array_equal(a.city.terrain, b.city.terrain)
    assert a.scenario.to_json() == b.scenario.to_json()
    assert a.bbox == b.bbox
    k = osm.import_osm(KLUUVI)
    xml2 = tmp_path / "kluuvi.osm"
    writer = osmium.SimpleWriter(str(xml2), header=osmium.io.Reader(str(KLUUVI), osmium.osm.osm_entity_bits.NOTHING)
                                 .header())  # fmt: skip
    try:
        for obj in osmium.FileProcessor(str(KLUUVI)):
            writer.add(obj)
    finally:
        writer.close()
    assert np.array_equal(osm.import_osm(xml2).city.terrain, k.city.terrain)


def test_the_tag_table_is_overridable(tmp_path):
    sn = Snippet()
    sn.rect(-15, -15, 15, 15, building="yes")
    sn.rect(20, 20, 40, 40, natural="water")
    xml = sn.write(tmp_path / "water.osm")
    assert cell(osm.import_osm(xml), 30, 30) == TYPE_I  # water: impassable, as Type I
    table = tmp_path / "tags.yaml"
    table.write_text(
        "default: open\nrules:\n"
        "  - {name: building, geometry: area, tags: {building: '*'}, terrain: I, layer: 1}\n"
        "  - {name: water as trees, geometry: area, tags: {natural: water}, terrain: II, layer: 2}\n"
    )
    res = osm.import_osm(xml, tags=table)
    assert cell(res, 30, 30) == TYPE_II and res.table.source == str(table)
    assert osm.default_tag_table().rules  # the shipped table parses
    for bad, needle in (
        ("rules: []", "non-empty list"),
        ("rules:\n  - {geometry: area, tags: {building: '*'}, terrain: V}", "terrain"),
        ("rules:\n  - {geometry: blob, tags: {building: '*'}, terrain: I}", "geometry"),
        ("rules:\n  - {geometry: line, tags: {highway: '*'}, terrain: I}", "width"),
        ("rules:\n  - {geometry: area, tags: {building: '*'}, terrain: I, colour: red}", "unknown keys"),
        ("rules: [", "not valid YAML"),
    ):
        table.write_text(bad)
        with pytest.raises(osm.ConfigError, match=needle):
            osm.import_osm(xml, tags=table)


# ----------------------------------------------------------------------------
# the command line, end to end on a real extract
# ----------------------------------------------------------------------------
def test_real_extract_end_to_end(tmp_path, capsys):
    out = tmp_path / "kluuvi.txt"
    rc = cli.main(["import-osm", str(KLUUVI), "--out", str(out), "--no-progress"])
    text = capsys.readouterr().out
    assert rc == 0, text
    assert "50x50 cells of 3 m" in text and "terrain: open" in text
    assert sorted(p.name for p in tmp_path.iterdir()) == ["kluuvi.scenario.json", "kluuvi.txt"]
    head = [line for line in out.read_text().splitlines() if line.startswith(";")]
    joined = "\n".join(head)
    for needle in ("(c) OpenStreetMap contributors, ODbL", "source: helsinki-kluuvi.osm.pbf", "bbox (W,S,E,N",
                   "cell size: 3 m", "date: "):  # fmt: skip
        assert needle in joined, needle
    city, scn = resolve(out)  # the scenario next to the map is read and passes validation
    assert city.shape == (50, 50) and len(scn.pairs) == 40
    assert {OPEN, TYPE_I, TYPE_II, TYPE_IV} <= set(np.unique(city.terrain).tolist())
    from fireevac.core.sim import Sim
    from fireevac.policies.registry import make_policy
    from fireevac.render.episode import run_episode

    sim = Sim(1, map=out)
    ep = run_episode(sim, make_policy("scripted", sim, 0), seed=1, record=False)
    assert ep.steps > 0 and ep.outcome in ("intercepted", "safe", "casualty", "truncated")
    rc = cli.main(["evaluate", "--map", str(out), "--episodes", "2", "--batch-size", "2", "--no-progress"])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    assert "running the scripted team instead" in cap.err  # the trained policy is for 25x25 maps
    assert "scripted team, Env-I" in cap.out and "Win rate" in cap.out


def _assert_refused(capsys, tmp_path, argv, *needles):
    before = sorted(p.name for p in tmp_path.iterdir())
    rc = cli.main(argv)
    err = capsys.readouterr().err
    assert rc == 2, err
    assert err.startswith("fireevac: error: ") and "Traceback" not in err, err
    for n in needles:
        assert n in err, (n, err)
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # no partial output, no temporary file


def test_bad_input_is_refused_without_output(tmp_path, capsys):
    out = str(tmp_path / "out" / "m.txt")
    (tmp_path / "out").mkdir()
    base = ["import-osm", "--out", out, "--no-progress"]
    notosm = tmp_path / "notes.osm"
    notosm.write_text("hello, not XML\n")
    _assert_refused(capsys, tmp_path / "out", [*base, str(notosm)], "not a readable OSM file", "notes.osm")
    garbage = tmp_path / "garbage.osm.pbf"
    garbage.write_bytes(bytes(range(256)) * 8)
    _assert_refused(capsys, tmp_path / "out", [*base, str(garbage)], "not a readable OSM file")
    odd = tmp_path / "data.bin"
    odd.write_bytes(KLUUVI.read_bytes())
    _assert_refused(capsys, tmp_path / "out", [*base, str(odd)], ".osm.pbf")
    _assert_refused(capsys, tmp_path / "out", [*base, str(tmp_path / "missing.osm")], "no such file")
    k = str(KLUUVI)
    _assert_refused(capsys, tmp_path / "out", [*base, k, "--bbox", "24.944,60.168,24.942,60.169"], "empty")
    _assert_refused(capsys, tmp_path / "out", [*base, k, "--bbox", "1,2,3"], "four numbers")
    _assert_refused(capsys, tmp_path / "out", [*base, k, "--bbox", "10.0,50.0,10.01,50.01"], "outside the data")
    _assert_refused(capsys, tmp_path / "out", [*base, k, "--cell-size", "0.2"], "too large", "cell size from")
    _assert_refused(capsys, tmp_path / "out", [*base, k, "--cell-size", "40"], "too small")
    _assert_refused(capsys, tmp_path / "out", [*base, k, "--cell-size", "nan"], "cell size")
    sn = Snippet()
    sn.rect(-20, -20, 20, 20, natural="wood")
    _assert_refused(capsys, tmp_path / "out", [*base, str(sn.write(tmp_path / "wood.osm"))], "no buildings")
    _assert_refused(capsys, tmp_path / "out", ["import-osm", k, "--out", str(tmp_path / "out" / "m.map")], ".txt")
    _assert_refused(capsys, tmp_path / "out", ["import-osm"], "needs an OSM FILE")


def test_without_the_extra_it_says_which_to_install(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "osmium", None)  # import osmium now raises ImportError
    _assert_refused(capsys, tmp_path, ["import-osm", str(KLUUVI), "--out", str(tmp_path / "m.txt")],
                    "optional extra [osm]", 'pip install -e ".[osm]"')  # fmt: skip


def test_print_tags_and_help(capsys):
    assert cli.main(["import-osm", "--print-tags"]) == 0
    assert capsys.readouterr().out == osm.default_tags_text()
    with pytest.raises(SystemExit):
        cli.build_parser().parse_args(["import-osm", "--help"])
    text = capsys.readouterr().out
    for opt in ("--bbox", "--cell-size", "--out", "--tags", "--print-tags", "[osm]"):
        assert opt in text, opt


# ----------------------------------------------------------------------------
# the shipped district
# ----------------------------------------------------------------------------
def test_the_shipped_district():
    city, scn = resolve("helsinki")
    t = city.terrain
    assert city.shape == (80, 80)
    assert set(np.unique(t).tolist()) == {OPEN, TYPE_I, TYPE_II, TYPE_III, TYPE_IV}
    text = Path(city.path).read_text()
    assert "(c) OpenStreetMap contributors, ODbL" in text and "cell size: 3 m" in text
    assert len(scn.pairs) == 40 and len(scn.fire_origins) == 4
    assert all(t[r, c] == TYPE_I for r, c in scn.fire_origins)
    # streets at least 2 cells wide: no open cell lies in a one-cell run between two Type I cells
    for grid in (t, t.T):
        wall = grid == TYPE_I
        lone = (grid[:, 1:-1] == OPEN) & wall[:, :-2] & wall[:, 2:]
        assert not lone.any()


def test_simulate_on_the_shipped_district_falls_back_to_the_scripted_team(tmp_path, capsys):
    out = tmp_path / "h.gif"
    rc = cli.main(["simulate", "--map", "helsinki", "--max-steps", "4", "--out", str(out), "--no-progress"])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    assert "note: the shipped trained policy acts on 25x25 maps" in cap.err
    assert "scripted team, map helsinki (80x80)" in cap.out
    from PIL import Image

    with Image.open(out) as im:
        assert im.n_frames == 5
        assert max(im.size) <= 1000  # 10-pixel cells: the 80x80 map is 800 pixels wide
    rc = cli.main(["simulate", "--map", "helsinki", "--policy", "trained", "--out", str(out), "--no-progress"])
    assert rc == 2 and "was made for" in capsys.readouterr().err  # asked for explicitly: refused, not replaced
