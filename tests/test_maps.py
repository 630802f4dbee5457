"""Maps and scenarios (spec sections 1 and 6): the shipped map and scenario,
random maps, derived scenarios, and the errors malformed input must raise."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from user_error import assert_user_error

from fireevac import MapError, cli
from fireevac.config import SimConfig
from fireevac.core.sim import Sim
from fireevac.world.generate import CityGenConfig, random_city
from fireevac.world.maps import CityMap, load_map, parse_map
from fireevac.world.scenario import (
    Scenario,
    access_mask,
    components,
    derive_scenario,
    parse_scenario,
    perimeter_cells,
    read_scenario,
    resolve,
    validate_scenario,
)
from fireevac.world.terrain import EVACUEE, OPEN, TYPE_I, TYPE_II, TYPE_III, TYPE_IV, TerrainTable

OBSTACLES = (TYPE_I, TYPE_II, TYPE_III, TYPE_IV)
ROOT = Path(__file__).resolve().parents[1]
SCENARIO = json.loads((ROOT / "src/fireevac/data/maps/default.scenario.json").read_text())
RANDOM_SIZES = [(5, 5), (5, 9), (8, 6), (13, 11), (25, 25), (40, 31), (64, 64)]


def open_perimeter(city: CityMap) -> list[tuple[int, int]]:
    return [p for p in perimeter_cells(*city.shape) if city.terrain[p] == OPEN]


def assert_perimeter_connected(city: CityMap) -> None:
    """Every open perimeter cell reaches every other one (evacuee moves, no corner cutting)."""
    labels = components(access_mask(city, TerrainTable(), EVACUEE))
    ring = open_perimeter(city)
    assert len(ring) >= 2
    assert len({int(labels[p]) for p in ring}) == 1, "open perimeter cells in several evacuee regions"


def side_of(cell: tuple[int, int], H: int, W: int) -> set[str]:
    r, c = cell
    return {s for s, on in (("N", r == 0), ("S", r == H - 1), ("W", c == 0), ("E", c == W - 1)) if on}


def assert_scenario_shape(scn: Scenario, city: CityMap) -> None:
    """4 distinct fire origins, 40 pairs of distinct open perimeter cells, starts and
    safe zones on every side, spread around the whole perimeter."""
    H, W = city.shape
    assert scn.fire_origins.shape == (4, 2)
    assert len({tuple(o) for o in scn.fire_origins.tolist()}) == 4
    assert scn.pairs.shape == (40, 4)
    ring = open_perimeter(city)
    index = {p: i for i, p in enumerate(perimeter_cells(H, W))}
    for sr, sc, gr, gc in scn.pairs.tolist():
        assert (sr, sc) in ring and (gr, gc) in ring
        assert (sr, sc) != (gr, gc)
    for cols in ((0, 1), (2, 3)):
        sides = set().union(*(side_of((int(p[cols[0]]), int(p[cols[1]])), H, W) for p in scn.pairs))
        assert sides == {"N", "S", "E", "W"}, f"cells {cols} use only sides {sides}"
    # spread: consecutive starts (in perimeter order) leave no gap over a quarter of the perimeter
    pos = sorted({index[(int(p[0]), int(p[1]))] for p in scn.pairs})
    n = len(index)
    gaps = np.diff(pos + [pos[0] + n])
    assert gaps.max() <= n / 4, f"starts leave a gap of {gaps.max()} of {n} perimeter cells"


# ----------------------------------------------------------------------------
# the shipped map and scenario
# ----------------------------------------------------------------------------
def test_default_map_is_a_25x25_city_with_all_obstacle_types() -> None:
    city = load_map("default")
    assert city.shape == (25, 25)
    counts = np.bincount(city.terrain.ravel(), minlength=5)
    for code in (OPEN, *OBSTACLES):
        assert counts[code] > 0, f"terrain {code} missing from the default map"
    assert counts[OPEN] > counts[TYPE_II], "the map should be mostly open streets"
    assert_perimeter_connected(city)
    assert parse_map(city.to_text()).terrain.tolist() == city.terrain.tolist()


def test_default_scenario_has_symmetric_origins_and_40_spread_pairs() -> None:
    city, scn = resolve("default", "default")
    H, W = city.shape
    assert_scenario_shape(scn, city)
    origins = {tuple(o) for o in scn.fire_origins.tolist()}
    mirrored = {(H - 1 - r, W - 1 - c) for r, c in origins}
    assert origins == mirrored, "fire origins are not symmetric about the centre"
    assert all(city.terrain[o] == OPEN for o in origins)
    validate_scenario(scn, city)  # every start reaches its safe zone with any origin burning


def test_default_scenario_file_is_shipped_or_derivation_matches_the_rules() -> None:
    city = load_map("default")
    derived = validate_scenario(derive_scenario(city), city)
    assert_scenario_shape(derived, city)
    H, W = city.shape
    origins = {tuple(o) for o in derived.fire_origins.tolist()}
    assert origins == {(H - 1 - r, W - 1 - c) for r, c in origins}


# ----------------------------------------------------------------------------
# random maps and derived scenarios
# ----------------------------------------------------------------------------
@pytest.mark.parametrize(("H", "W"), RANDOM_SIZES)
def test_random_city_guarantees(H: int, W: int) -> None:
    for seed in range(4):
        city = random_city(H, W, seed)
        assert city.shape == (H, W)
        counts = np.bincount(city.terrain.ravel(), minlength=5)
        assert all(counts[code] > 0 for code in (OPEN, *OBSTACLES)), counts
        assert_perimeter_connected(city)
        # every cell the evacuee may occupy is reachable from the perimeter
        labels = components(access_mask(city, TerrainTable(), EVACUEE))
        assert labels.max() == 0
        assert parse_map(city.to_text()).terrain.tolist() == city.terrain.tolist()
        scn = validate_scenario(derive_scenario(city), city)
        assert all(city.terrain[tuple(o)] == OPEN for o in scn.fire_origins)
        if min(H, W) >= 8:  # smaller maps have too few open cells to spread 4 origins and 40 pairs
            assert_scenario_shape(scn, city)


def test_random_city_is_a_function_of_its_arguments() -> None:
    a, b = random_city(20, 30, 7), random_city(20, 30, 7)
    assert np.array_equal(a.terrain, b.terrain)
    assert not np.array_equal(a.terrain, random_city(20, 30, 8).terrain)
    sparse = random_city(40, 40, 1, density=0.0)
    dense = random_city(40, 40, 1, density=1.0)
    assert (sparse.terrain == OPEN).sum() > (dense.terrain == OPEN).sum()


def test_random_city_without_ring_road_keeps_the_guarantees() -> None:
    cfg = CityGenConfig(ring_road=False)
    for seed in range(4):
        city = random_city(30, 24, seed, config=cfg)
        assert_perimeter_connected(city)
        assert all((city.terrain == code).any() for code in OBSTACLES)
        validate_scenario(derive_scenario(city), city)


def test_random_city_refuses_bad_arguments() -> None:
    with pytest.raises(ValueError, match="height"):
        random_city(4, 10, 0)
    with pytest.raises(ValueError, match="width"):
        random_city(10, 513, 0)
    with pytest.raises(ValueError, match="density"):
        random_city(10, 10, 0, density=1.5)
    with pytest.raises(ValueError, match="block_min"):
        CityGenConfig(block_min=5, block_max=3)


def test_sim_runs_on_a_map_file_alone(tmp_path) -> None:
    path = tmp_path / "city.txt"
    path.write_text(random_city(17, 23, 3).to_text(), encoding="utf-8")
    sim = Sim(3, map=path, config=SimConfig(max_steps=20))
    assert sim.scenario.pairs.shape == (40, 4)
    sim.reset(0)
    rng = np.random.default_rng(0)
    for _ in range(30):
        sim.step(rng.uniform(sim.action_low, sim.action_high, (3, sim.action_size)))
    assert np.isfinite(sim.obs_vector).all()


def test_scenario_file_next_to_the_map_is_used(tmp_path) -> None:
    city = random_city(12, 12, 5)
    path = tmp_path / "block.txt"
    path.write_text(city.to_text(), encoding="utf-8")
    scn = derive_scenario(city)
    one = Scenario(scn.fire_origins[:1], scn.pairs[:2], {})
    (tmp_path / "block.scenario.json").write_text(one.to_json(), encoding="utf-8")
    _, loaded = resolve(path, "default")
    assert loaded.pairs.tolist() == scn.pairs[:2].tolist()
    assert loaded.fire_origins.tolist() == scn.fire_origins[:1].tolist()


# ----------------------------------------------------------------------------
# malformed input
# ----------------------------------------------------------------------------
GOOD = ".....\n.#T#.\n.AIA.\n.#.#.\n.....\n"


def test_comments_and_blank_lines_are_ignored() -> None:
    city = parse_map("; a comment\n\n" + GOOD.replace("\n", "\n\n", 1))
    assert city.shape == (5, 5)


@pytest.mark.parametrize("sep", ["\x85", "\u2028", "\u2029", "\x0b", "\x0c", "\x1c", "\x1d", "\x1e"], ids=ascii)
def test_only_newlines_end_map_lines(tmp_path, sep: str) -> None:
    """``str.splitlines`` also broke lines at NEL, the Unicode line and paragraph separators and
    the ASCII separators: a comment holding one added a row (the default map read as 26 x 25)."""
    default = load_map("default")
    text = default.path.read_text(encoding="utf-8")
    edited = tmp_path / "default.txt"
    edited.write_text(f"; a comment{sep}{'.' * 25}\n" + text, encoding="utf-8", newline="")
    city = load_map(edited)
    assert city.shape == (25, 25) and np.array_equal(city.terrain, default.terrain)
    crlf = tmp_path / "crlf.txt"
    crlf.write_bytes(edited.read_bytes().replace(b"\n", b"\r\n"))
    assert np.array_equal(load_map(crlf).terrain, default.terrain)
    with pytest.raises(MapError, match=r"unknown map character") as info:
        parse_map(GOOD.replace(".....", f"..{sep}..", 1))  # inside a row it is a character, not a line end
    assert (info.value.line, info.value.col) == (1, 3)


@pytest.mark.parametrize(
    ("text", "line", "col", "words"),
    [
        (".....\n.....\n....\n.....\n.....\n", 3, 5, "ragged"),
        (".....\n......\n.....\n.....\n.....\n", 2, 6, "ragged"),
        ("; header\n.....\n..X..\n.....\n.....\n.....\n", 3, 3, "unknown map character"),
        (".....\n.....\n.. ..\n.....\n.....\n", 3, 3, "unknown map character"),
        ("....\n....\n....\n....\n", None, None, "4x4"),
        ("." * 513 + "\n" + ("." * 513 + "\n") * 5, None, None, "6x513"),
        (("#####\n") * 5, None, None, "no open cell"),
        ("; only a comment\n\n", None, None, "no rows"),
    ],
)
def test_malformed_map_names_file_line_and_column(text: str, line, col, words: str) -> None:
    with pytest.raises(MapError, match=words) as info:
        parse_map(text, path="maps/bad.txt")
    err = info.value
    assert str(err).startswith("maps/bad.txt")
    assert (err.line, err.col) == (line, col)
    if line is not None:
        assert str(err).startswith(f"maps/bad.txt:{line}:{col}: ")


def test_map_files_not_utf8_or_missing_raise_map_error(tmp_path) -> None:
    bad = tmp_path / "latin1.txt"
    bad.write_bytes(GOOD.encode() + "caf\xe9\n".encode("latin-1"))
    with pytest.raises(MapError, match="UTF-8") as info:
        load_map(bad)
    assert str(bad) in str(info.value)
    with pytest.raises(MapError, match="no such map"):
        load_map(tmp_path / "missing.txt")
    bom = tmp_path / "bom.txt"
    bom.write_bytes(b"\xef\xbb\xbf" + GOOD.encode())
    assert load_map(bom).shape == (5, 5)
    ragged = tmp_path / "ragged.txt"
    ragged.write_text(".....\n.....\n...\n.....\n.....\n", encoding="utf-8")
    with pytest.raises(MapError, match=rf"{ragged.name}:3:4: ragged"):
        load_map(ragged)


WALLED = """\
...#...
...#...
...#...
...#...
...#...
"""


def test_unreachable_safe_zone_is_refused() -> None:
    city = parse_map(WALLED, path="walled.txt")
    scn = Scenario(np.array([[2, 1]]), np.array([[0, 0, 4, 6]]), {})
    with pytest.raises(MapError, match="cannot reach the safe zone"):
        validate_scenario(scn, city)
    with pytest.raises(MapError, match="cannot reach the safe zone"):
        Sim(1, map=city, scenario=scn)
    # reachable at t=0 only if the fire origin does not cut the corridor
    corridor = parse_map(".....\n##.##\n##.##\n##.##\n.....\n", path="c.txt")
    cut = Scenario(np.array([[2, 2]]), np.array([[0, 0, 4, 4]]), {})
    with pytest.raises(MapError, match="with fire_origins"):
        validate_scenario(cut, corridor)


def test_bad_scenario_files_raise_map_error(tmp_path) -> None:
    city = parse_map(GOOD, path=str(tmp_path / "m.txt"))
    path = tmp_path / "m.scenario.json"
    for text, words in [
        ('{"fire_origins": [[0, 0]], "pairs": [', "invalid JSON"),
        ('{"fire_origins": [[0, 0]], "pairs": [{"start": [0, 1], "safe": [9, 9]}]}', "off the 5x5 map"),
        ('{"fire_origins": [[2, 2]], "pairs": [{"start": [0, 0], "safe": [1, 1]}]}', "may not occupy"),
        ('{"fire_origins": [[2, 2]], "pairs": [{"start": [0, 0], "safe": [0, 0]}]}', "same cell"),
        ('{"fire_origins": [[0, 0]], "pairs": [{"start": [0, 0], "safe": [4, 4]}]}', "fire_origins"),
        ('{"fire_origin": [[0, 0]], "pairs": []}', "unknown scenario keys"),
    ]:
        path.write_text(text, encoding="utf-8")
        with pytest.raises(MapError, match=words) as info:
            resolve(city, path)
        assert str(path) in str(info.value)


def _scenario(**changes) -> str:
    return json.dumps({**SCENARIO, **changes})


@pytest.mark.parametrize(
    ("text", "words"),
    [
        (_scenario(fire_origins=[[1000000000000000000000, 6]]), "fire_origins[0]"),
        (_scenario(fire_origins=[[6, -(10**30)]]), "fire_origins[0]"),
        (_scenario(pairs=[{"start": [2**63, 0], "safe": [24, 20]}]), "pairs[0].start"),
        (_scenario(rescuer_starts={"llr": [12, 10**25]}), "rescuer_starts.llr"),
        (_scenario(rescuer_starts=[[12, 12]]), "rescuer_starts"),
        (_scenario(rescuer_starts="hlr"), "rescuer_starts"),
        (_scenario(rescuer_starts=5), "rescuer_starts"),
        ("[" * 100_000 + "]" * 100_000, "nested"),
        ('{"fire_origins": ' + "[" * 50_000 + "]" * 50_000 + "}", "nested"),
    ],
)
def test_malformed_scenario_json_is_a_map_error(tmp_path, text: str, words: str) -> None:
    """Huge integers (OverflowError), a non-object rescuer_starts (AttributeError) and deep nesting
    (RecursionError) are MapErrors naming the file and the entry, from the API and the CLI."""
    with pytest.raises(MapError, match="bad.json") as exc:
        parse_scenario(text, "bad.json")
    assert words in str(exc.value)
    path = tmp_path / "bad.scenario.json"
    path.write_text(text)
    with pytest.raises(MapError, match="bad.scenario.json"):
        read_scenario(path)


def test_scenario_file_not_utf8_is_a_map_error(tmp_path, capsys) -> None:
    path = tmp_path / "latin.scenario.json"
    path.write_bytes(b'{"fire_origins": [[6, 6]], "pairs": "\xff\xfe"}')
    with pytest.raises(MapError, match=r"latin\.scenario\.json: not a scenario file \(not UTF-8 text"):
        read_scenario(path)
    rc = cli.main(["simulate", "--policy", "random", "--scenario", str(path), "--out", str(tmp_path / "x.gif")])
    assert_user_error(rc, capsys.readouterr().err, "latin.scenario.json", "not UTF-8")


def test_malformed_scenario_on_the_command_line_exits_2(tmp_path, capsys) -> None:
    for name, text in (
        ("huge", _scenario(fire_origins=[[10**21, 6]])),
        ("list", _scenario(rescuer_starts=[[12, 12]])),
        ("deep", "[" * 100_000 + "]" * 100_000),
    ):
        path = tmp_path / f"{name}.scenario.json"
        path.write_text(text)
        rc = cli.main(["simulate", "--policy", "random", "--scenario", str(path), "--out", str(tmp_path / "x.gif")])
        assert_user_error(rc, capsys.readouterr().err, f"{name}.scenario.json")
    assert not (tmp_path / "x.gif").exists()


def test_maps_up_to_512_cells_a_side_run() -> None:
    """Spec section 1 (v2): sides up to 512 (real-city imports), not only 128."""
    city = random_city(512, 300, seed=1)
    assert city.shape == (512, 300)
    sim = Sim(2, map=city)
    sim.reset(np.arange(2))
    res = sim.step(np.zeros((2, sim.action_size)))
    assert res.reward.shape == (2,) and sim.obs_grid.shape[-2:] == (512, 300)
    text = "\n".join(["." * 512] * 512) + "\n"
    assert parse_map(text).shape == (512, 512)
