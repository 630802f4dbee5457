"""Property tests of the map reader (``parse_map``, ``load_map``) with Hypothesis: any text or any
bytes either read as a consistent map or raise :class:`MapError`, never another exception; and a
map written with arbitrary comments, blank lines and line ends reads back as its rows."""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from fireevac import MapError
from fireevac.world.maps import MAX_SIZE, MIN_SIZE, CityMap, load_map, parse_map
from fireevac.world.terrain import OPEN, TERRAIN_CHARS

FUZZ = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])

LINE_BREAKERS = ["\n", "\r", "\r\n", "\x0b", "\x0c", "\x1c", "\x1d", "\x1e", "\x85", "\u2028", "\u2029"]
"""Every character ``str.splitlines`` breaks lines at; only ``\\n`` (after an optional ``\\r``) ends a map line."""

BREAKERS = st.sampled_from([c for c in LINE_BREAKERS if len(c) == 1 and c != "\n"])
PIECES = st.sampled_from([*TERRAIN_CHARS, *LINE_BREAKERS, ";", " ", "\t", "x", "\x00", "é", ".....", "\n.....\n"])
"""Pieces of text that make the reader's branches likely: cells, line ends, comments, blanks, strangers."""


def _assert_consistent(city: CityMap) -> None:
    H, W = city.shape
    assert MIN_SIZE <= H <= MAX_SIZE and MIN_SIZE <= W <= MAX_SIZE
    assert city.terrain.dtype == np.int8
    assert set(np.unique(city.terrain)) <= set(TERRAIN_CHARS.values())
    assert (city.terrain == OPEN).any()
    assert np.array_equal(parse_map(city.to_text()).terrain, city.terrain)  # the file format round-trips


def _read(text: str) -> CityMap | None:
    try:
        city = parse_map(text, path="fuzz.txt")
    except MapError as exc:
        assert str(exc).startswith("fuzz.txt")  # every message names the file
        return None
    _assert_consistent(city)
    return city


@FUZZ
@given(st.text())
def test_any_text_reads_as_a_map_or_raises_map_error(text: str) -> None:
    _read(text)


@FUZZ
@given(st.lists(PIECES, min_size=10, max_size=200).map("".join))
def test_text_near_the_map_format_reads_as_a_map_or_raises_map_error(text: str) -> None:
    _read(text)


@FUZZ
@given(st.binary(max_size=600))
def test_any_file_content_loads_as_a_map_or_raises_map_error(data: bytes) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "fuzz.txt"
        path.write_bytes(data)
        try:
            city = load_map(path)
        except MapError as exc:
            assert str(path) in str(exc)
            return
        _assert_consistent(city)


@st.composite
def written_maps(draw: st.DrawFn) -> tuple[np.ndarray, str]:
    """A valid terrain and a file text of it: rows with trailing blanks, comments and blank lines
    holding any text but a newline (line separators included), ``\\n`` or ``\\r\\n`` line ends."""
    H, W = draw(st.integers(MIN_SIZE, 9)), draw(st.integers(MIN_SIZE, 9))
    codes = list(TERRAIN_CHARS.values())
    terrain = draw(arrays(np.int8, (H, W), elements=st.sampled_from(codes)))
    terrain[draw(st.integers(0, H - 1)), draw(st.integers(0, W - 1))] = OPEN
    chars = {v: k for k, v in TERRAIN_CHARS.items()}
    no_newline = st.text(alphabet=st.characters(exclude_characters="\n", codec="utf-8") | BREAKERS, max_size=30)
    blank = st.text(alphabet=st.sampled_from([" ", "\t", "\x0b", "\x0c", "\x85", "\u2028", "\u3000"]), max_size=4)
    lines: list[str] = []
    for row in terrain:
        for _ in range(draw(st.integers(0, 2))):
            lines.append(draw(st.one_of(no_newline.map(lambda s: ";" + s), blank)))
        lines.append("".join(chars[int(v)] for v in row) + draw(st.sampled_from(["", " ", "\t", "  \x0c"])))
    end = draw(st.sampled_from(["\n", "\r\n"]))
    return terrain, end.join(lines) + draw(st.sampled_from(["", end]))


@FUZZ
@given(written_maps())
def test_a_written_map_reads_back_as_its_rows(case: tuple[np.ndarray, str]) -> None:
    terrain, text = case
    city = parse_map(text, path="fuzz.txt")
    assert np.array_equal(city.terrain, terrain)
    _assert_consistent(city)
