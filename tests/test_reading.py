"""The guarded readers (fireevac.reading) and the replay reader built on them: every malformed
file is an error naming it, never a traceback or a value the caller does not expect."""

from __future__ import annotations

import copy
import json
import re

import pytest

from fireevac.cli import main
from fireevac.reading import ReadError, parse_yaml, read_json, read_text, read_yaml
from fireevac.render.replay import REPLAY_SCHEMA, ReplayError, check_replay, load_replay


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("[" * 100_000 + "]" * 100_000, "nested too deeply"),
        ('{"n": ' + "9" * 5000 + "}", "an integer of more than"),
        ('{"n": NaN}', "NaN is not a JSON number"),
        ('{"n": -Infinity}', "-Infinity is not a JSON number"),
        ('{"n": 1', "invalid JSON at line 1"),
    ],
)
def test_malformed_json_is_an_error_naming_the_file(tmp_path, text, needle):
    path = tmp_path / "bad.json"
    path.write_text(text)
    with pytest.raises(ReadError, match=needle) as err:
        read_json(path, "thing")
    assert str(err.value).startswith(f"{path}: not a thing file")


def test_text_readers_name_the_file_for_bytes_folders_and_size(tmp_path):
    latin = tmp_path / "latin.txt"
    latin.write_bytes(b"caf\xe9")
    with pytest.raises(ReadError, match=r"latin\.txt: not a map file \(not UTF-8 text: byte 3\)"):
        read_text(latin, "map")
    with pytest.raises(ReadError, match="is a folder"):
        read_text(tmp_path, "map")
    with pytest.raises(ReadError, match="no such map file"):
        read_text(tmp_path / "missing.txt", "map")
    with pytest.raises(ReadError, match="larger than a map file may be"):
        read_text(latin, "map", max_bytes=3)


@pytest.fixture(scope="module")
def replay(tmp_path_factory):
    path = tmp_path_factory.mktemp("replay") / "r.json"
    assert (
        main(["simulate", "--policy", "scripted", "--record", str(path), "--out", str(path.with_suffix(".gif"))]) == 0
    )
    return load_replay(path)


@pytest.mark.parametrize(
    ("change", "needle"),
    [
        (lambda d: d["rescuers"][0].update(kind="<img src=x onerror=alert(1)>"), "rescuers[0].kind must be one of"),
        (lambda d: d["frames"][1].update(t="<b>1</b>"), "frames[1].t must be an integer"),
        (lambda d: d["frames"][1]["evacuees"][0].pop("pos"), "frames[1].evacuees[0].pos is missing"),
        (lambda d: d["frames"][1]["rescuers"][0].update(pos=[0, 25]), "frames[1].rescuers[0].pos[1] = 25 is above 24"),
        (lambda d: d["frames"][1]["evacuees"][0].update(mode="flying"), "evacuees[0].mode must be one of self"),
        (lambda d: d["frames"][1].update(fire_on=[625]), "frames[1].fire_on[0] = 625 is above 624"),
        (lambda d: d["frames"][1]["evacuees"][0].update(in_view=1), "in_view must be true or false"),
        (lambda d: d["frames"][1]["rescuers"][0].update(escort=7), "escort = 7 is above 0"),
        (lambda d: d["frames"][1].update(policy=[]), "frames[1].policy must be an object"),
        (lambda d: d["final"].update(first_seen=[1, 2]), "final.first_seen must list 1 items"),
    ],
)
def test_every_field_of_a_replay_is_checked_against_the_schema(replay, change, needle):
    bad = copy.deepcopy(replay)
    change(bad)
    with pytest.raises(ReplayError, match=re.escape(needle)):
        check_replay(bad)


def test_the_schema_travels_to_the_page_as_json(replay):
    assert json.loads(json.dumps(REPLAY_SCHEMA)) == REPLAY_SCHEMA
    assert check_replay(replay) is replay


@pytest.mark.parametrize(
    ("text", "needle"),
    [("[" * 100_000 + "]" * 100_000, "nested too deeply"), ('{"format": 1' + "0" * 5000 + "}", "digits"),
     ('{"format": NaN}', "NaN")],
)  # fmt: skip
def test_the_replay_command_refuses_hostile_json_cleanly(tmp_path, capsys, text, needle):
    src = tmp_path / "hostile.json"
    src.write_text(text)
    assert main(["replay", str(src)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"fireevac: error: {src}: not a fireevac replay") and needle in err
    assert "Traceback" not in err and not src.with_suffix(".html").exists()


BILLION_LAUGHS = "a: &a [x, x, x, x, x, x, x, x, x, x]\n" + "".join(
    f"{chr(98 + i)}: &{chr(98 + i)} [{', '.join(['*' + chr(97 + i)] * 10)}]\n" for i in range(8)
)


def test_yaml_alias_bombs_are_refused_before_they_expand(tmp_path):
    assert len(BILLION_LAUGHS) < 1000
    path = tmp_path / "bomb.yaml"
    path.write_text(BILLION_LAUGHS)
    with pytest.raises(ReadError, match=r"bomb\.yaml: its aliases expand to more than"):
        read_yaml(path, "sweep")
    shared = "base: &b {lr: 0.001, seed: 1}\nruns: [*b, *b, *b]\n"  # ordinary anchors still work
    assert parse_yaml(shared, "x")["runs"][2] == {"lr": 0.001, "seed": 1}


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("lr: [1", "not valid YAML (line 1): expected ',' or ']'"),
        ("!!python/object/apply:os.system ['true']", "could not determine a constructor"),
        ("a: b: c", "not valid YAML (line 1): mapping values are not allowed here"),
    ],
)
def test_bad_yaml_is_an_error_naming_the_source(text, needle):
    with pytest.raises(ReadError, match=re.escape(needle)) as err:
        parse_yaml(text, "--set lr")
    assert str(err.value).startswith("--set lr: ")
