"""Every number of every configuration dataclass has a declared range, and every interface (keyword
arguments, the environments, ``--set``, configuration files) refuses values outside it, NaN and
infinity with a message naming the key and the range."""

from __future__ import annotations

import dataclasses
import math
import re

import pytest
from user_error import assert_user_error

from fireevac import cli
from fireevac.config import ConfigError, SimConfig


def _configs() -> list[tuple[str, object, str]]:
    """(name, default instance, key separator) of every configuration dataclass."""
    from fireevac.eval.plots import PlotConfig
    from fireevac.eval.runner import EvalConfig
    from fireevac.policies.scripted import ScriptedConfig
    from fireevac.render import RenderConfig
    from fireevac.render.replay import ReplayConfig
    from fireevac.render.viewer import ViewerConfig
    from fireevac.train.config import ImitationConfig, TrainConfig
    from fireevac.world.generate import CityGenConfig

    return [
        ("SimConfig", SimConfig(), "."),
        ("TrainConfig", TrainConfig(), "."),  # with its model and imitation sections
        ("ImitationConfig", ImitationConfig(), "."),
        ("ScriptedConfig", ScriptedConfig(), "."),
        ("EvalConfig", EvalConfig(), "."),
        ("CityGenConfig", CityGenConfig(), "."),
        ("RenderConfig", RenderConfig(), "."),
        ("PlotConfig", PlotConfig(), "."),
        ("ReplayConfig", ReplayConfig(), "."),
        ("ViewerConfig", ViewerConfig(), "."),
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
            if name == "EvalConfig" and key in ("radius", "sweep_radii"):
                bad.remove(math.inf)  # r = all (spec section 6, v2)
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
def test_out_of_range_settings_are_refused_by_every_interface(kwargs) -> None:
    from fireevac.envs import JointEnv, VectorEnv, parallel_env

    key = next(iter(kwargs))
    for make in (lambda: SimConfig.from_kwargs(**kwargs), lambda: VectorEnv(8, **kwargs),
                 lambda: parallel_env(**kwargs), lambda: JointEnv(**kwargs)):  # fmt: skip
        with pytest.raises(ConfigError, match=f"^{key.replace('__', '.')}"):
            make()


def test_out_of_range_training_settings_are_refused_from_api_file_and_command_line(tmp_path, capsys) -> None:
    from fireevac.train.config import TrainConfig

    with pytest.raises(ConfigError, match=r"^checkpoint_interval must be an integer >= 0"):
        TrainConfig().with_overrides(["checkpoint_interval=-1"])
    with pytest.raises(ConfigError, match=r"^lr must be a finite number in \(0, 1\], got nan"):
        TrainConfig().with_overrides(["lr=.nan"])
    with pytest.raises(ConfigError, match=r"^imitation\.lr must be a finite number"):
        TrainConfig().with_overrides(["imitation.lr=.inf"])
    with pytest.raises(ConfigError, match=r"^model\.lstm_hidden must be an integer"):
        TrainConfig().with_overrides(["model.lstm_hidden=1e30"])
    with pytest.raises(ConfigError, match=r"^sim\.llr\.fov_radius must be a finite number in \(0, 1024\]"):
        TrainConfig().with_overrides(["sim.llr.fov_radius=.inf"])
    with pytest.raises(ConfigError, match=r"^sim\.max_steps must be an integer"):
        TrainConfig(sim={"max_steps": 2**63})
    cfg = tmp_path / "c.yaml"
    cfg.write_text("total_frames: .nan\n")
    rc = cli.main(["train", "--config", str(cfg)])
    assert_user_error(rc, capsys.readouterr().err, "total_frames must be an integer")
    rc = cli.main(["train", "--set", "num_envs=abc"])
    assert_user_error(rc, capsys.readouterr().err, "num_envs")
