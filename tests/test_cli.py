"""The ``fireevac`` command line: demo, simulate, --help, the command registry, ``--set`` overrides, and
user mistakes (exit 2 with a message, no traceback, no partial output)."""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import pytest
from PIL import Image
from user_error import assert_user_error

from fireevac import cli, cliutil
from fireevac.config import ConfigError, build_config
from fireevac.settings import parse_assignments

BAD_MAP = ".....\n..#..\n..X..\n.....\n.....\n"


def _gif_frames(path: Path) -> int:
    with Image.open(path) as im:
        assert im.format == "GIF"
        return im.n_frames


def test_demo_with_no_arguments_writes_demo_gif_and_prints_the_outcome(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert cli.main(["demo"]) == 0
    out = capsys.readouterr().out
    assert "trained team" in out and "map default (25x25)" in out
    assert "intercepted" in out  # "intercepted by the LLR at step k" or "not intercepted: ..."
    assert "first seen at step" in out or "never seen" in out
    assert "steps" in out and "wrote demo.gif" in out
    if "intercepted by the LLR" in out:
        assert "time to capture" in out
    n = _gif_frames(tmp_path / "demo.gif")
    assert n > 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demo.gif"]  # nothing else, no temporary file


def test_default_policy_is_the_shipped_trained_team():
    parser = cli.build_parser()
    for command in ("demo", "simulate", "evaluate", "reproduce"):
        assert parser.parse_args([command]).policy == "trained"
    from fireevac.train.policy import shipped_policy_path

    assert shipped_policy_path().is_file()  # the default is usable from a clean clone


def test_simulate_writes_the_episode_gif(tmp_path, capsys):
    out = tmp_path / "episode.gif"
    rc = cli.main(["simulate", "--policy", "random", "--seed", "3", "--out", str(out), "--max-steps", "6"])
    assert rc == 0
    n = _gif_frames(out)
    assert 1 < n <= 7  # the first observation plus at most 6 steps
    text = capsys.readouterr().out
    assert "random team" in text and "seed 3" in text and f"wrote {out}" in text


def test_simulate_set_overrides_reach_the_simulation(tmp_path, capsys):
    out = tmp_path / "e.gif"
    rc = cli.main(
        ["simulate", "--policy", "random", "--out", str(out), "--set", "max_steps=3", "fire.p_fire=1.0",
         "--set", "evacuee.panic_enabled=false", "--fps", "10", "--cell-px", "10"]
    )  # fmt: skip
    assert rc == 0
    assert _gif_frames(out) <= 4
    with Image.open(out) as im:
        assert im.info["duration"] == 100
        assert im.size[0] < 25 * 24  # --cell-px took effect


def test_simulate_on_a_map_file_derives_the_scenario(tmp_path, capsys):
    m = tmp_path / "town.txt"
    m.write_text("; small town\n" + "\n".join(["........", ".##..TT.", ".##..TT.", "........", ".AA.II..", "........"]))
    out = tmp_path / "town.gif"
    assert cli.main(["simulate", "--map", str(m), "--policy", "random", "--out", str(out), "--max-steps", "4"]) == 0
    assert "map town (6x8)" in capsys.readouterr().out
    assert _gif_frames(out) > 1


def test_malformed_map_prints_file_line_column_without_traceback(tmp_path, capsys):
    bad = tmp_path / "bad.txt"
    bad.write_text(BAD_MAP)
    out = tmp_path / "x.gif"
    rc = cli.main(["simulate", "--map", str(bad), "--out", str(out)])
    assert_user_error(rc, capsys.readouterr().err, f"{bad}:3:3", "unknown map character 'X'")
    assert not out.exists()


@pytest.mark.parametrize(
    ("args", "needles"),
    [
        (["--set", "fire.p_fyre=0.2"], ["unknown configuration key 'fire.p_fyre'", "did you mean fire.p_fire"]),
        (["--set", "fire__p_fire=0.2"], ["unknown configuration key 'fire__p_fire'", "did you mean fire.p_fire"]),
        (["--set", "nonsense=1"], ["unknown configuration key 'nonsense'"]),
        (["--set", "fire.p_fire=abc"], ["fire.p_fire must be a finite number in [0, 1], got 'abc'"]),
        (["--set", "fire.p_fire=3"], ["fire.p_fire must be a finite number in [0, 1], got 3.0"]),
        (["--set", "max_steps=2.5"], ["max_steps must be an integer >= 1 and <= 1000000000, got 2.5"]),
        (["--set", "max_steps"], ["expects KEY=VALUE"]),
        (["--set", "fire.p_fire=["], ["cannot read '['"]),
        (["--set", "rescuers=[hlr,ufo]"], ["rescuers must be 'hlr' or 'llr'"]),
        (["--map", "no/such/map.txt"], ["no such map file"]),
        (["--scenario", "missing.scenario.json"], ["missing.scenario.json", "no such scenario file"]),
        (["--out", "no/such/dir/e.gif"], ["directory", "does not exist"]),
        (["--out", "episode.mp4"], ["must end in .gif"]),
    ],
)
def test_user_mistakes_exit_2_with_a_message(tmp_path, monkeypatch, capsys, args, needles):
    monkeypatch.chdir(tmp_path)
    rc = cli.main(["simulate", "--policy", "random", *args])
    assert_user_error(rc, capsys.readouterr().err, *needles)
    assert list(tmp_path.iterdir()) == []  # no output, not even a partial one


@pytest.mark.parametrize(
    ("setting", "words"),
    [
        ("pair_radius=.inf", ("pair_radius", "[0, 1024]")),
        ("fire_radius=.inf", ("fire_radius", "[0, 1024]")),
        ("llr.fov_radius=.inf", ("llr.fov_radius", "(0, 1024]")),
        ("evacuee.view_radius=.inf", ("evacuee.view_radius", "(0, 1024]")),
        ("evacuee.view_radius=.nan", ("evacuee.view_radius", "(0, 1024]")),
        ("max_steps=9223372036854775808", ("max_steps", "<= 1000000000")),
        ("hlr.speed=100000000000000000000", ("hlr.speed", "<= 1024")),
        ("hlr.speed=1e20", ("hlr.speed", "<= 1024")),
        ("hlr.speed=1.0e+20", ("hlr.speed", "<= 1024")),
        ("llr.action_radius=1e300", ("llr.action_radius", "(0, 1024]")),
        ("reward.alpha=.nan", ("reward.alpha", "(0, 1e+06]")),
        ("reward.c_capture=.inf", ("reward.c_capture", "[-1e+06, 1e+06]")),
    ],
)
def test_set_values_the_core_cannot_hold_are_refused_up_front(tmp_path, capsys, setting, words) -> None:
    out = tmp_path / "x.gif"
    rc = cli.main(["simulate", "--policy", "random", "--set", setting, "--out", str(out)])
    err = capsys.readouterr().err
    assert_user_error(rc, err, *words)
    assert not out.exists()


def test_set_numbers_in_exponent_notation_are_numbers(tmp_path) -> None:
    """YAML 1.1 reads 1e3 as a string; a number setting takes it as the number it spells."""
    assert build_config(parse_assignments(["llr.fov_radius=1e3", "max_steps=2e2"])).llr.fov_radius == 1000.0
    assert build_config(parse_assignments(["max_steps=2e2"])).max_steps == 200
    with pytest.raises(ConfigError, match=r"max_steps.*an integer >= 1 and <= 1000000000"):
        build_config(parse_assignments(["max_steps=2.5"]))


def test_an_output_directory_is_refused(tmp_path, capsys):
    (tmp_path / "d.gif").mkdir()
    rc = cli.main(["simulate", "--out", str(tmp_path / "d.gif")])
    assert_user_error(rc, capsys.readouterr().err, "is a directory")


def test_unwritable_output_is_refused_before_running(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(cliutil.os, "access", lambda path, mode: False)
    rc = cli.main(["simulate", "--out", str(tmp_path / "e.gif")])
    assert_user_error(rc, capsys.readouterr().err, "permission denied")


def test_a_failed_run_keeps_an_existing_output_file(tmp_path, capsys):
    out = tmp_path / "e.gif"
    out.write_bytes(b"previous")
    bad = tmp_path / "bad.txt"
    bad.write_text(BAD_MAP)
    assert cli.main(["simulate", "--map", str(bad), "--out", str(out)]) == 2
    assert out.read_bytes() == b"previous"


def test_argparse_mistakes_exit_2(capsys):
    assert cli.main(["simulate", "--policy", "telepathy"]) == 2
    err = capsys.readouterr().err
    assert "policy 'telepathy' is not one of scripted, random, none" in err and "Traceback" not in err
    assert cli.main(["simulate", "--fps", "0"]) == 2
    assert cli.main(["frobnicate"]) == 2
    assert cli.main([]) == 2
    assert "COMMAND" in capsys.readouterr().err


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


def test_help_of_every_subcommand_documents_every_option(capsys):
    assert cli.main(["--help"]) == 0
    top = capsys.readouterr().out
    subs = _subparsers(cli.build_parser())
    assert {"demo", "simulate"} <= set(subs)
    for name, sub in subs.items():
        assert name in top
        assert cli.main([name, "--help"]) == 0
        text = capsys.readouterr().out
        assert text.startswith(f"usage: fireevac {name}")
        for action in sub._actions:
            assert action.help and action.help != argparse.SUPPRESS, (name, action.dest)
            for flag in action.option_strings:
                assert flag in text, (name, flag)


def test_subcommands_are_registered_in_a_registry(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(cli, "COMMANDS", list(cli.COMMANDS))
    calls = []

    def add(p):
        p.add_argument("--times", type=int, default=1, help="how many times")

    def run(args):
        calls.append(args.times)
        return 0

    cli.register_command("echo", "test command", add, run)
    assert cli.main(["echo", "--times", "3"]) == 0 and calls == [3]
    cli.register_command("lazy", "imported on use", add, "fireevac.cli:error")
    assert "lazy" in _subparsers(cli.build_parser())


def test_set_values_are_read_as_yaml_and_typed_by_the_setting():
    got = parse_assignments(["fire.p_fire=0.25", "rescuers=[hlr, llr, llr]", "reward.alpha=null", "x=true"])
    assert got == {"fire.p_fire": 0.25, "rescuers": ["hlr", "llr", "llr"], "reward.alpha": None, "x": True}
    cfg = build_config({"fire.p_fire": 1, "rescuers": "hlr,llr,llr", "llr.fov_radius": "1e3", "max_steps": 2e2})
    assert cfg.fire.p_fire == 1.0 and isinstance(cfg.fire.p_fire, float) and cfg.rescuers == ("hlr", "llr", "llr")
    assert cfg.llr.fov_radius == 1000.0 and cfg.max_steps == 200 and isinstance(cfg.max_steps, int)


SET_COMMANDS = [
    ["simulate", "--policy", "random"],
    ["demo", "--policy", "random"],
    ["evaluate", "--policy", "random", "--episodes", "1"],
    ["train", "--print-config"],
]


@pytest.mark.parametrize("command", SET_COMMANDS, ids=lambda c: c[0])
@pytest.mark.parametrize(
    ("item", "needles"),
    [
        ("lr=[1", ["lr: cannot read '[1' as a YAML value"]),
        ('lr=!!python/object/apply:os.system ["true"]', ["lr: cannot read", "could not determine a constructor"]),
        ("llr__speed=3", ["'llr__speed'", "did you mean llr.speed?", "spelt with dots"]),
        ("llr.sped=3", ["'llr.sped'", "did you mean llr.speed"]),
    ],
)
def test_every_command_reads_set_through_the_one_parser(tmp_path, monkeypatch, capsys, command, item, needles):
    monkeypatch.chdir(tmp_path)
    if command[0] == "train" and item.startswith("llr"):
        item, needles = (
            "sim." + item,
            [n.replace("'llr", "'sim.llr").replace("mean llr", "mean sim.llr") for n in needles],
        )
    rc = cli.main([*command, "--set", item])
    assert_user_error(rc, capsys.readouterr().err, *needles)
    assert list(tmp_path.iterdir()) == []


def test_installed_entry_point_reports_a_bad_map_without_traceback(tmp_path):
    exe = Path(sys.executable).with_name("fireevac")
    if not exe.exists():
        pytest.skip("the fireevac console script is not installed in this environment")
    bad = tmp_path / "bad.txt"
    bad.write_text(BAD_MAP)
    proc = subprocess.run(
        [str(exe), "simulate", "--map", str(bad), "--out", str(tmp_path / "x.gif")],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 2
    assert proc.stderr.startswith("fireevac: error: ") and f"{bad}:3:3" in proc.stderr
    assert "Traceback" not in proc.stderr
    version = subprocess.run([str(exe), "--version"], capture_output=True, text=True, timeout=120)
    assert version.returncode == 0 and version.stdout.startswith("fireevac ")
