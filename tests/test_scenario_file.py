"""A scenario file goes through the guarded JSON reader: what it refuses (an integer of thousands of
digits, ``NaN``, nesting too deep, bytes that are not UTF-8, a folder) is a :class:`MapError` naming
the file, and on the command line ``fireevac: error: ...`` with exit 2; a byte-order mark is read."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from user_error import assert_user_error

from fireevac import MapError, cli
from fireevac.world.scenario import read_scenario

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = (ROOT / "src/fireevac/data/maps/default.scenario.json").read_text()


@pytest.mark.parametrize(
    ("data", "needle"),
    [
        (DEFAULT.replace("6", "9" * 5000, 1).encode(), "an integer of more than"),
        (DEFAULT.replace("6", "NaN", 1).encode(), "NaN is not a JSON number"),
        (b"[" * 100_000 + b"]" * 100_000, "nested too deeply"),
        (DEFAULT.encode()[:20] + b"\xff\xfe" + DEFAULT.encode()[20:], "not UTF-8"),
        (b'{"fire_origins": [[0, 0]], "pairs": [', "invalid JSON at line 1"),
    ],
)
def test_a_scenario_the_guarded_reader_refuses_is_an_error_naming_the_file(tmp_path, capsys, data, needle):
    path = tmp_path / "bad.scenario.json"
    path.write_bytes(data)
    with pytest.raises(MapError, match=needle) as info:
        read_scenario(path)
    assert str(path) in str(info.value)
    rc = cli.main(["simulate", "--scenario", str(path), "--out", str(tmp_path / "x.gif")])
    assert_user_error(rc, capsys.readouterr().err, str(path), needle)
    assert not (tmp_path / "x.gif").exists()


def test_a_folder_given_as_a_scenario_is_named_as_one(tmp_path):
    with pytest.raises(MapError, match="is a folder, not a scenario file"):
        read_scenario(tmp_path)


def test_a_scenario_with_a_byte_order_mark_is_read(tmp_path):
    path = tmp_path / "bom.scenario.json"
    path.write_bytes(b"\xef\xbb\xbf" + DEFAULT.encode())
    assert read_scenario(path).fire_origins.tolist() == json.loads(DEFAULT)["fire_origins"]
