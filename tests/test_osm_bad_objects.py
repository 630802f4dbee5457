"""``fireevac import-osm`` on objects no map can hold: coordinates that are no numbers or lie off the
globe, tag values longer than OSM allows, nodes a clipped extract lacks; and the command's own
arguments that would break the map file (a name with a line break) or that argparse misreads (a
box west of Greenwich).

A file osmium cannot read to its end is refused naming the file (exit 2, no output); an object whose
geometry cannot be built is left out and reported, with its count and reason, on stderr and in the
map file's notes.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from test_osm import KLUUVI, Snippet
from user_error import assert_user_error

from fireevac import cli

osmium = pytest.importorskip("osmium")  # the [osm] extra, part of [dev]
from fireevac.world import osm  # noqa: E402


def two_buildings() -> Snippet:
    """Two buildings: nodes 1-4 (way 5) and nodes 6-9 (way 10)."""
    sn = Snippet()
    sn.rect(-15, -15, 15, 15, building="yes")
    sn.rect(20, 20, 40, 40, building="yes")
    return sn


def with_node(sn: Snippet, node_id: int, attrs: str, tags: str = "") -> Snippet:
    """``sn`` with node ``node_id`` rewritten to ``<node id=.. attrs>tags</node>``."""
    i = next(k for k, n in enumerate(sn.nodes) if n.startswith(f'<node id="{node_id}" '))
    sn.nodes[i] = f'<node id="{node_id}" version="1" {attrs}>{tags}</node>'
    return sn


def run(tmp_path: Path, capsys, src: Path, *extra: str) -> tuple[int, str, str, Path]:
    out = tmp_path / "out" / "m.txt"
    out.parent.mkdir(exist_ok=True)
    rc = cli.main(["import-osm", str(src), "--out", str(out), "--no-progress", *extra])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err, out


@pytest.mark.parametrize("attrs", ['lat="60.0" lon="400.0"', 'lat="nan" lon="25.0"', 'lat="1e12" lon="25.0"'])
def test_a_coordinate_osmium_cannot_read_is_refused_naming_the_file(tmp_path, capsys, attrs):
    src = with_node(two_buildings(), 6, attrs).write(tmp_path / "bad.osm")
    rc, _, err, out = run(tmp_path, capsys, src)
    assert_user_error(rc, err, "bad.osm", "not a readable OSM file", "coordinate", "-180..180")
    assert list(out.parent.iterdir()) == []


def test_a_tag_value_longer_than_osm_allows_is_refused_naming_the_file(tmp_path, capsys):
    sn = two_buildings()
    sn.node(0, 30, natural="tree", name="x" * 5000)
    rc, _, err, out = run(tmp_path, capsys, sn.write(tmp_path / "long.osm"))
    assert_user_error(rc, err, "long.osm", "tag value is too long")
    assert list(out.parent.iterdir()) == []


def test_a_building_with_a_node_off_the_globe_is_skipped_and_reported(tmp_path, capsys):
    src = with_node(two_buildings(), 6, 'lat="95" lon="25.0"').write(tmp_path / "north.osm")
    rc, stdout, err, out = run(tmp_path, capsys, src)
    assert rc == 0, err
    assert "1 tagged object was skipped: it has a node off the globe" in err
    assert "note: 1 tagged object was skipped: it has a node off the globe" in out.read_text()
    assert "skipped" not in stdout  # said once, on stderr
    res = osm.import_osm(src)
    assert res.skipped == {osm.OFF_THE_GLOBE: 1} and res.stats["skipped"] == 1
    assert res.stats["drawn"]["building"] == 100  # the other building only


def test_a_point_off_the_globe_is_skipped_for_that_reason(tmp_path):
    sn = two_buildings()
    tree = sn.node(0, 30, natural="tree")
    sn = with_node(sn, tree, 'lat="95" lon="25.0"', '<tag k="natural" v="tree"/>')
    res = osm.import_osm(sn.write(tmp_path / "tree.osm"))
    assert res.skipped == {osm.OFF_THE_GLOBE: 1}


def test_a_building_missing_a_node_is_skipped_and_reported(tmp_path, capsys):
    sn = two_buildings()
    sn.nodes = [n for n in sn.nodes if not n.startswith('<node id="6" ')]
    src = sn.write(tmp_path / "clipped.osm")
    rc, _, err, out = run(tmp_path, capsys, src)
    assert rc == 0, err
    assert f"1 tagged object was skipped: {osm.MISSING_NODES}" in err
    assert osm.import_osm(src).skipped == {osm.MISSING_NODES: 1}


@pytest.mark.parametrize("name", ["two\nlines", "cr\rhere", "tab\tbed", "nel\x85", "ls\u2028", "", "   "])
def test_a_map_name_that_is_not_one_printable_line_is_refused(tmp_path, capsys, name):
    rc, _, err, out = run(tmp_path, capsys, KLUUVI, "--name", name)
    assert_user_error(rc, err, "map name", "one line")
    assert list(out.parent.iterdir()) == []
    with pytest.raises(osm.OSMError, match="map name"):
        osm.import_osm(KLUUVI, name=name)


def test_a_bbox_west_of_greenwich_is_read_without_an_equals_sign(tmp_path, capsys):
    rc, _, err, _ = run(tmp_path, capsys, KLUUVI, "--bbox", "-0.2,51.4,-0.1,51.5", "--cell-size", "50")
    assert_user_error(rc, err, "bbox -0.2000000,51.4000000,-0.1000000,51.5000000 lies outside the data")
    assert cli.join_negative_lists(["import-osm", "f", "--bbox", "-0.2,51.4,-0.1,51.5", "--name", "-x"]) == [
        "import-osm", "f", "--bbox=-0.2,51.4,-0.1,51.5", "--name", "-x"
    ]  # fmt: skip
    assert cli.join_negative_lists(["--bbox=-1,2,3,4", "-1,2"]) == ["--bbox=-1,2,3,4", "-1,2"]


def test_a_box_of_the_wrong_size_names_each_fix_once(tmp_path, capsys):
    rc, _, err, _ = run(tmp_path, capsys, KLUUVI, "--cell-size", "0.2")
    assert_user_error(rc, err, "use a cell size from", "or change --bbox")
    assert err.count("--bbox") == 1
