"""Issue 15: every bad setting refused up front, no traceback for a user mistake, training runs that
survive their own settings and kills, and the probe's positive findings (malicious pickles never run,
killed writes never leave a torn file)."""

from __future__ import annotations

import dataclasses
import json
import math
import re
from pathlib import Path

import pytest

from fireevac import cli
from fireevac.config import ConfigError, SimConfig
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


# ----------------------------------------------------------------------------
# point 3: --set values the core cannot hold
# ----------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("setting", "words"),
    [
        ("pair_radius=.inf", ("pair_radius", "[0, 1024]")),
        ("fire_radius=.inf", ("fire_radius", "[0, 1024]")),
        ("llr__fov_radius=.inf", ("llr__fov_radius", "(0, 1024]")),
        ("evacuee__view_radius=.inf", ("evacuee__view_radius", "(0, 1024]")),
        ("evacuee.view_radius=.nan", ("evacuee__view_radius", "(0, 1024]")),
        ("max_steps=9223372036854775808", ("max_steps", "<= 1000000000")),
        ("hlr__speed=100000000000000000000", ("hlr__speed", "<= 1024")),
        ("hlr__speed=1e20", ("hlr__speed", "<= 1024")),
        ("hlr__speed=1.0e+20", ("hlr__speed", "<= 1024")),
        ("llr__action_radius=1e300", ("llr__action_radius", "(0, 1024]")),
        ("reward__alpha=.nan", ("reward__alpha", "(0, 1e+06]")),
        ("reward__c_capture=.inf", ("reward__c_capture", "[-1e+06, 1e+06]")),
    ],
)
def test_set_values_the_core_cannot_hold_are_refused_up_front(tmp_path, capsys, setting, words) -> None:
    out = tmp_path / "x.gif"
    rc = cli.main(["simulate", "--policy", "random", "--set", setting, "--out", str(out)])
    err = capsys.readouterr().err
    _user_error(rc, err, *words)
    assert not out.exists()


def test_set_numbers_in_exponent_notation_are_numbers(tmp_path) -> None:
    """YAML 1.1 reads 1e3 as a string; a number setting takes it as the number it spells."""
    assert cli.build_config(cli.parse_overrides(["llr__fov_radius=1e3", "max_steps=2e2"])).llr.fov_radius == 1000.0
    assert cli.build_config(cli.parse_overrides(["max_steps=2e2"])).max_steps == 200
    with pytest.raises(cli.UsageError, match=r"max_steps.*an integer >= 1 and <= 1000000000"):
        cli.build_config(cli.parse_overrides(["max_steps=2.5"]))


# ----------------------------------------------------------------------------
# point 4: every number of every configuration dataclass has a range, and it is enforced
# ----------------------------------------------------------------------------
def _configs() -> list[tuple[str, object, str]]:
    """(name, default instance, key separator) of every configuration dataclass."""
    from fireevac.eval.plots import PlotConfig
    from fireevac.eval.runner import EvalConfig
    from fireevac.policies.scripted import ScriptedConfig
    from fireevac.render import RenderConfig
    from fireevac.train.config import ImitationConfig, TrainConfig
    from fireevac.world.generate import CityGenConfig

    return [
        ("SimConfig", SimConfig(), "__"),
        ("TrainConfig", TrainConfig(), "."),  # with its model and imitation sections
        ("ImitationConfig", ImitationConfig(), "."),
        ("ScriptedConfig", ScriptedConfig(), "."),
        ("EvalConfig", EvalConfig(), "."),
        ("CityGenConfig", CityGenConfig(), "."),
        ("RenderConfig", RenderConfig(), "."),
        ("PlotConfig", PlotConfig(), "."),
    ]


def _numeric_keys(obj, sep: str, prefix: str = "") -> list[tuple[str, tuple[str, ...], object]]:
    """(key as the user spells it, field path, value) of every number or optional number field."""
    import typing

    out = []
    hints = typing.get_type_hints(type(obj))
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        key = prefix + f.name
        if dataclasses.is_dataclass(value):
            out += [(k, (f.name, *p), v) for k, p, v in _numeric_keys(value, sep, key + sep)]
            continue
        hint = str(hints[f.name])
        items = value if isinstance(value, tuple) else (value,)
        numeric = any(isinstance(v, int | float) and not isinstance(v, bool) for v in items)
        if numeric or (value is None and ("float" in hint or "int" in hint)):
            out.append((key, (f.name,), value))
    return out


def _yaml(value) -> str:
    """``value`` as a ``--set`` writes it."""
    if isinstance(value, tuple):
        return "[" + ", ".join(_yaml(v) for v in value) + "]"
    if value is None:
        return "null"
    if isinstance(value, float) and not math.isfinite(value):
        return ".nan" if math.isnan(value) else (".inf" if value > 0 else "-.inf")
    return repr(value)


def _set(obj, key: str, path: tuple[str, ...], value):
    """``obj`` with the number at ``path`` (the first element of a tuple) replaced, the way a user
    sets it: keyword arguments for SimConfig, ``--set`` overrides for TrainConfig, the constructor
    for the others."""
    from fireevac.train.config import TrainConfig

    current = obj
    for part in path:
        current = getattr(current, part)
    if isinstance(current, tuple):
        value = (value, *current[1:])
    if isinstance(obj, SimConfig):
        return SimConfig.from_kwargs(**{key: value})
    if isinstance(obj, TrainConfig):
        return TrainConfig().with_overrides([f"{key}={_yaml(value)}"])
    assert len(path) == 1
    return dataclasses.replace(obj, **{path[0]: value})


def test_every_number_of_every_config_has_a_declared_range() -> None:
    from fireevac.config import allowed_range

    missing = []
    for name, obj, sep in _configs():
        for key, path, _ in _numeric_keys(obj, sep):
            if allowed_range(obj, path) is None:
                missing.append(f"{name}: {key}")
    assert not missing, f"numbers without a declared range: {missing}"


def test_every_number_refuses_nan_inf_and_out_of_range_values() -> None:
    """Each number of each configuration dataclass, set to NaN, +-inf, just past either end of its
    range, a huge integer and (for integers) a fraction, is refused with a message naming the key and
    the allowed range."""
    from fireevac.config import allowed_range

    tried = 0
    for name, obj, sep in _configs():
        for key, path, value in _numeric_keys(obj, sep):
            allowed = allowed_range(obj, path)
            shown = key + ("[0]" if isinstance(value, tuple) else "")
            bad = [math.nan, math.inf, -math.inf, 10**30, allowed.hi * 2 + 1, allowed.lo - 1]
            if allowed.integer:
                bad += [allowed.lo + 0.5]
            elif allowed.lo_open:
                bad += [allowed.lo]
            for v in bad:
                with pytest.raises(ValueError) as exc:
                    _set(obj, key, path, v)
                msg = str(exc.value)
                assert msg.startswith(f"{shown} must be {allowed.describe()}, got "), (name, key, v, msg)
                tried += 1
            if not allowed.optional and value is not None:
                with pytest.raises(ValueError, match=f"^{re.escape(shown)} must be"):
                    _set(obj, key, path, None)
    assert tried > 500


@pytest.mark.parametrize(
    "kwargs",
    [
        {"reward__alpha": math.nan},
        {"reward__c_capture": math.inf},
        {"reward__c3": math.nan},
        {"fire__hazard_radius": math.nan},
        {"fire__wind_direction": math.nan},
        {"fire__flammability": (1.0, math.nan, 1.0, 1.0, 1.0)},
        {"evacuee__herd_turn_std": math.nan},
        {"evacuee__d2_mean": math.nan},
        {"evacuee__max_turn": math.nan},
        {"evacuee__herd_radius": math.nan},
        {"evacuee__discomfort_threshold": math.nan},
        {"llr__fov_half_angle": math.nan},
        {"llr__action_radius": 1e300},
        {"max_steps": 2**63},
        {"hlr__speed": 10**20},
    ],
)
def test_the_probes_settings_are_refused_by_every_interface(kwargs) -> None:
    from fireevac.envs import JointEnv, VectorEnv, parallel_env

    key = next(iter(kwargs))
    for make in (lambda: SimConfig.from_kwargs(**kwargs), lambda: VectorEnv(8, **kwargs),
                 lambda: parallel_env(**kwargs), lambda: JointEnv(**kwargs)):  # fmt: skip
        with pytest.raises(ConfigError, match=f"^{key}"):
            make()


def test_training_settings_from_the_probe_are_refused(tmp_path, capsys) -> None:
    from fireevac.train.config import TrainConfig

    with pytest.raises(ConfigError, match=r"^checkpoint_interval must be an integer >= 0"):
        TrainConfig().with_overrides(["checkpoint_interval=-1"])
    with pytest.raises(ConfigError, match=r"^lr must be a finite number in \(0, 1\], got nan"):
        TrainConfig().with_overrides(["lr=.nan"])
    with pytest.raises(ConfigError, match=r"^imitation\.lr must be a finite number"):
        TrainConfig().with_overrides(["imitation.lr=.inf"])
    with pytest.raises(ConfigError, match=r"^model\.lstm_hidden must be an integer"):
        TrainConfig().with_overrides(["model.lstm_hidden=1e30"])
    with pytest.raises(ConfigError, match=r"^sim\.llr__fov_radius must be a finite number in \(0, 1024\]"):
        TrainConfig().with_overrides(["sim.llr__fov_radius=.inf"])
    with pytest.raises(ConfigError, match=r"^sim\.max_steps must be an integer"):
        TrainConfig(sim={"max_steps": 2**63})
    cfg = tmp_path / "c.yaml"
    cfg.write_text("total_frames: .nan\n")
    rc = cli.main(["train", "--config", str(cfg)])
    _user_error(rc, capsys.readouterr().err, "total_frames must be an integer")
    rc = cli.main(["train", "--set", "num_envs=abc"])
    _user_error(rc, capsys.readouterr().err, "num_envs")
