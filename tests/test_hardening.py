"""Issue 15: every bad setting refused up front, no traceback for a user mistake, training runs that
survive their own settings and kills, and the probe's positive findings (malicious pickles never run,
killed writes never leave a torn file)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from fireevac import cli
from fireevac.world.maps import MapError
from fireevac.world.scenario import parse_scenario, read_scenario

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = json.loads((ROOT / "src/fireevac/data/maps/default.scenario.json").read_text())


def _user_error(rc: int, err: str, *needles: str) -> None:
    assert rc == 2, err
    assert err.startswith("fireevac: error: "), err
    assert "Traceback" not in err
    for n in needles:
        assert n in err, (n, err)


# ----------------------------------------------------------------------------
# point 3: scenario files
# ----------------------------------------------------------------------------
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
    with pytest.raises(MapError, match=r"latin\.scenario\.json: not UTF-8 text"):
        read_scenario(path)
    rc = cli.main(["simulate", "--policy", "random", "--scenario", str(path), "--out", str(tmp_path / "x.gif")])
    _user_error(rc, capsys.readouterr().err, "latin.scenario.json", "not UTF-8")


def test_malformed_scenario_on_the_command_line_exits_2(tmp_path, capsys) -> None:
    for name, text in (
        ("huge", _scenario(fire_origins=[[10**21, 6]])),
        ("list", _scenario(rescuer_starts=[[12, 12]])),
        ("deep", "[" * 100_000 + "]" * 100_000),
    ):
        path = tmp_path / f"{name}.scenario.json"
        path.write_text(text)
        rc = cli.main(["simulate", "--policy", "random", "--scenario", str(path), "--out", str(tmp_path / "x.gif")])
        _user_error(rc, capsys.readouterr().err, f"{name}.scenario.json")
    assert not (tmp_path / "x.gif").exists()
