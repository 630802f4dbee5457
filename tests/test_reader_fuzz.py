"""Property tests of the readers of scenario, replay, sweep and OpenStreetMap files with Hypothesis
(the map reader has its own, ``tests/test_map_fuzz.py``): any bytes, and valid documents with one
part replaced by any JSON or YAML value, either read or raise the reader's user error (the
``fireevac: error: ...`` of the command line, exit 2), never another exception."""

from __future__ import annotations

import contextlib
import copy
import functools
import json
import tempfile
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fireevac import MapError
from fireevac.settings import ConfigError
from fireevac.world.maps import load_map
from fireevac.world.scenario import parse_scenario, read_scenario, validate_scenario

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_SCENARIO = json.loads((ROOT / "src/fireevac/data/maps/default.scenario.json").read_text())

FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
SLOW_FUZZ = settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
"""For readers that cost tenths of a second a document (a sweep builds its cells, an import its map)."""

NUMBERS = st.one_of(
    st.integers(-(2**70), 2**70), st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([0, -1, 1, 10**30])
)
LEAVES = st.one_of(st.none(), st.booleans(), NUMBERS, st.text(max_size=20))
VALUES = st.recursive(
    LEAVES,
    lambda inner: st.one_of(st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=8), inner, max_size=4)),
    max_leaves=12,
)
"""Any JSON-like value (NaN, infinities and integers past 64 bits included)."""


def _paths(doc: Any, here: tuple = ()) -> list[tuple]:
    """The path (keys and indices) of every node of ``doc``, the root first."""
    out = [here]
    if isinstance(doc, dict):
        for k, v in doc.items():
            out += _paths(v, (*here, k))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            out += _paths(v, (*here, i))
    return out


@st.composite
def mutated(draw: st.DrawFn, base: Any) -> Any:
    """``base`` with one node replaced by any value, or one key removed, or a key added."""
    doc = copy.deepcopy(base)
    path = draw(st.sampled_from(_paths(doc)[1:]))
    parent = functools.reduce(lambda d, k: d[k], path[:-1], doc)
    action = draw(st.sampled_from(["replace", "remove", "add"]))
    if action == "remove" and isinstance(parent, dict):
        del parent[path[-1]]
    elif action == "add" and isinstance(parent, dict):
        parent[draw(st.text(max_size=8))] = draw(VALUES)
    else:
        parent[path[-1]] = draw(VALUES)
    return doc


def _file(data: bytes, name: str) -> Path:
    folder = Path(tempfile.mkdtemp(prefix="fireevac-fuzz-"))
    path = folder / name
    path.write_bytes(data)
    return path


# ----------------------------------------------------------------------------
# scenarios
# ----------------------------------------------------------------------------
@functools.cache
def _default_map():
    return load_map("default")


def _scenario(text: str) -> None:
    try:
        validate_scenario(parse_scenario(text, "fuzz.scenario.json"), _default_map())
    except MapError as exc:
        assert "fuzz.scenario.json" in str(exc)  # every message names the file


@FUZZ
@given(mutated(DEFAULT_SCENARIO))
def test_a_changed_scenario_reads_or_raises_map_error(doc: Any) -> None:
    _scenario(json.dumps(doc, allow_nan=True))


@FUZZ
@given(st.binary(max_size=400))
def test_any_file_content_reads_as_a_scenario_or_raises_map_error(data: bytes) -> None:
    path = _file(data, "fuzz.scenario.json")
    try:
        read_scenario(path)
    except MapError as exc:
        assert str(path) in str(exc)


# ----------------------------------------------------------------------------
# replays
# ----------------------------------------------------------------------------
@functools.cache
def _replay() -> dict:
    from fireevac.config import SimConfig
    from fireevac.core.sim import Sim
    from fireevac.policies.base import RandomTeam
    from fireevac.render import run_episode

    sim = Sim(1, config=SimConfig.from_kwargs(max_steps=6))
    ep = run_episode(sim, RandomTeam(sim, 0), 0, record=False, replay=True, replay_meta={"policy": "random"})
    return json.loads(json.dumps(ep.replay))


@FUZZ
@given(st.data())
def test_a_changed_replay_is_accepted_or_raises_replay_error(data: st.DataObject) -> None:
    from fireevac.render.replay import ReplayError, check_replay, load_replay, replay_json

    doc = data.draw(mutated(_replay()))
    try:
        check_replay(doc)
    except ReplayError:
        pass
    else:
        json.loads(replay_json(doc))  # an accepted replay is one the page can be given
    path = _file(json.dumps(doc, allow_nan=True).encode(), "fuzz.json")
    try:
        load_replay(path)
    except ReplayError as exc:
        assert str(path) in str(exc) or "replay" in str(exc)


@FUZZ
@given(st.binary(max_size=400))
def test_any_file_content_loads_as_a_replay_or_raises_replay_error(data: bytes) -> None:
    from fireevac.render.replay import ReplayError, load_replay

    with pytest.raises(ReplayError):
        load_replay(_file(data, "fuzz.json"))


# ----------------------------------------------------------------------------
# sweep files
# ----------------------------------------------------------------------------
SWEEP = {
    "name": "fuzz",
    "train": {"settings": {"warm_start": "none", "total_frames": 1024}, "grid": {"lr": [0.001, 0.002]}, "seeds": [1]},
    "evaluate": {"policies": ["scripted", "none"], "envs": ["I", "IV"], "radii": [5], "seeds": [0], "episodes": 2},
    "ray": {"cpus_per_task": 1, "max_retries": 1},
}


def _sweep(text: str) -> None:
    from fireevac.distributed.sweep import SweepError, load_sweep

    path = _file(text.encode(), "fuzz.yaml")
    try:
        load_sweep(path)
    except SweepError as exc:
        assert str(path) in str(exc) or "fuzz.yaml" in str(exc), str(exc)


@SLOW_FUZZ
@given(mutated(SWEEP))
def test_a_changed_sweep_file_loads_or_raises_sweep_error(doc: Any) -> None:
    _sweep(yaml.safe_dump(doc))


@FUZZ
@given(st.binary(max_size=300))
def test_any_file_content_loads_as_a_sweep_or_raises_sweep_error(data: bytes) -> None:
    from fireevac.distributed.sweep import SweepError, load_sweep

    with contextlib.suppress(SweepError):
        load_sweep(_file(data, "fuzz.yaml"))


# ----------------------------------------------------------------------------
# OpenStreetMap extracts
# ----------------------------------------------------------------------------
COORDS = st.one_of(
    st.floats(-200, 200).map(lambda v: f"{v:.7f}"),
    st.sampled_from(["nan", "inf", "-inf", "1e12", "95", "-91", "400.0", "", "x", "60.0001", "25.0001"]),
)
TAG_VALUES = st.one_of(st.sampled_from(["yes", "no", "house", "tree", "wood", "assembly_point", "3 m"]),
                       st.text(alphabet=st.characters(codec="ascii", categories=["L", "N"]), max_size=40),
                       st.integers(250, 6000).map(lambda n: "v" * n))  # fmt: skip
TAG_KEYS = st.sampled_from(["building", "natural", "landuse", "emergency", "highway", "width", "name", "leisure"])


def _refs(ids: list[int]) -> str:
    return "".join(f'<nd ref="{i}"/>' for i in ids)


@st.composite
def osm_files(draw: st.DrawFn) -> bytes:
    """An .osm (XML) extract near the format: a box of buildings around (25 E, 60 N), then nodes and
    ways whose coordinates, tags and node references are drawn."""
    import math

    lines, nid = [], 0

    def node(lat: str, lon: str, tags: dict[str, str]) -> int:
        nonlocal nid
        nid += 1
        t = "".join(f'<tag k="{k}" v="{v}"/>' for k, v in tags.items())
        lines.append(f'<node id="{nid}" version="1" lat="{lat}" lon="{lon}">{t}</node>')
        return nid

    d = 1 / 111_320
    dx = d / math.cos(math.radians(60))
    corners = [node(f"{60 + y * d:.8f}", f"{25 + x * dx:.8f}", {}) for x, y in ((-15, -15), (15, -15), (15, 15),
                                                                               (-15, 15))]  # fmt: skip
    drawn_nodes = [
        node(draw(COORDS), draw(COORDS), draw(st.dictionaries(TAG_KEYS, TAG_VALUES, max_size=2)))
        for _ in range(draw(st.integers(0, 5)))
    ]
    ways = [f'<way id="1000" version="1">{_refs([*corners, corners[0]])}<tag k="building" v="yes"/></way>']
    for w in range(draw(st.integers(0, 3))):
        refs = draw(st.lists(st.sampled_from([*corners, *drawn_nodes, 9999]), min_size=1, max_size=5))
        if draw(st.booleans()):
            refs.append(refs[0])
        tags = draw(st.dictionaries(TAG_KEYS, TAG_VALUES, max_size=2))
        t = "".join(f'<tag k="{k}" v="{v}"/>' for k, v in tags.items())
        ways.append(f'<way id="{1001 + w}" version="1">{_refs(refs)}{t}</way>')
    bounds = '<bounds minlat="59.9994" minlon="24.9989" maxlat="60.0006" maxlon="25.0011"/>'
    body = "\n".join([bounds, *lines, *ways])
    return f'<?xml version="1.0" encoding="UTF-8"?>\n<osm version="0.6">\n{body}\n</osm>\n'.encode()


def _import(data: bytes, name: str) -> None:
    osm = pytest.importorskip("fireevac.world.osm")
    pytest.importorskip("osmium")
    try:
        osm.import_osm(_file(data, name))
    except (osm.OSMError, ConfigError) as exc:
        assert name in str(exc), str(exc)


@SLOW_FUZZ
@given(osm_files())
def test_an_extract_near_the_format_imports_or_raises_osm_error(data: bytes) -> None:
    _import(data, "fuzz.osm")


@SLOW_FUZZ
@given(st.binary(max_size=300))
def test_any_file_content_imports_as_an_extract_or_raises_osm_error(data: bytes) -> None:
    _import(data, "fuzz.osm")
