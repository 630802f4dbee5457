"""The settings path (fireevac.settings): dotted keys, YAML values, the one type check, suggestions."""

from __future__ import annotations

import ast
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from fireevac import settings
from fireevac.settings import (
    ConfigError,
    Range,
    apply,
    check_numbers,
    coerce,
    declare_ranges,
    from_mapping,
    keyword_key,
    parse_assignments,
    read_yaml,
    setting_keys,
    unknown_key,
)


@dataclass(frozen=True)
class Inner:
    speed: int = 2
    radius: float = 1.0
    kinds: tuple[str, ...] = ("a",)


@dataclass(frozen=True)
class Outer:
    steps: int = 10
    scale: float | None = None
    flag: bool = True
    name: str = "x"
    inner: Inner = field(default_factory=Inner)
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        check_numbers(self)


@dataclass(frozen=True)
class Checked:
    n: int = 1

    def __post_init__(self) -> None:
        if self.n > 5:
            raise ConfigError(f"n must be <= 5, got {self.n}", "n")


@dataclass(frozen=True)
class Holder:
    part: Checked = field(default_factory=Checked)


declare_ranges(Outer, {"steps": Range(1, 100, integer=True), "scale": Range(0, 1, lo_open=True, optional=True)})
declare_ranges(Inner, {"speed": Range(1, 9, integer=True), "radius": Range(0, 5)})


def test_settings_imports_only_the_guarded_readers_of_the_package():
    tree = ast.parse(Path(settings.__file__).read_text())
    names = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
    names += [n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
    assert names and [m for m in names if m.split(".")[0] == "fireevac"] == ["fireevac.reading"]


def test_dotted_keys_reach_sections_and_mappings():
    cfg = apply(Outer(), {"steps": "2e1", "inner.speed": 3.0, "inner.kinds": "a,b", "extra.llr.speed": 3})
    assert (cfg.steps, cfg.inner.speed, cfg.inner.kinds, cfg.extra) == (20, 3, ("a", "b"), {"llr.speed": 3})
    assert apply(Outer(), {"inner": {"radius": 2}}).inner.radius == 2.0
    assert setting_keys(Outer) == [
        "steps",
        "scale",
        "flag",
        "name",
        "inner.speed",
        "inner.radius",
        "inner.kinds",
        "extra",
    ]


def test_user_values_are_typed_by_the_field_and_python_values_only_checked():
    assert coerce("k", "1e3", float, text=True) == 1000.0  # YAML 1.1 reads 1e3 as a string
    assert coerce("k", 2e2, int, text=True) == 200 and isinstance(coerce("k", 2e2, int, text=True), int)
    assert isinstance(coerce("k", 1, float, text=True), float)
    assert coerce("k", 1, float) == 1 and isinstance(coerce("k", 1, float), int)  # Python code: checked only
    assert coerce("k", "hlr", tuple[str, ...], text=True) == ("hlr",)
    assert coerce("k", [[0, 1]], tuple[tuple[int, int], ...], text=True) == ((0, 1),)
    assert coerce("k", None, float | None) is None
    with pytest.raises(ConfigError, match=r"^k must be an integer >= 1 and <= 9, got 2.5"):
        coerce("k", 2.5, int, text=True, allowed=Range(1, 9, integer=True))
    with pytest.raises(ConfigError, match="^k must be true or false, got 1"):
        coerce("k", 1, bool)
    with pytest.raises(ConfigError, match=r"^k\[1\] must be an integer, got 'x'"):
        coerce("k", "1,x", tuple[int, ...], text=True)
    with pytest.raises(ConfigError, match="^k needs 2 values"):
        coerce("k", [1], tuple[float, float], text=True)


def test_mistakes_name_the_key_the_range_and_the_closest_key():
    with pytest.raises(ConfigError, match=r"^inner.speed must be an integer >= 1 and <= 9, got 'fast'"):
        apply(Outer(), {"inner.speed": "fast"})
    with pytest.raises(ConfigError, match=r"^scale must be a finite number in \(0, 1\] or None, got 0"):
        apply(Outer(), {"scale": 0})
    with pytest.raises(ConfigError, match=r"unknown setting 'inner.sped'; did you mean inner.speed"):
        apply(Outer(), {"inner.sped": 1})
    with pytest.raises(ConfigError, match=r"did you mean inner.speed\? \(keys are spelt with dots\)"):
        apply(Outer(), {"inner__speed": 1})
    with pytest.raises(ConfigError, match=r"unknown setting 'name.x'"):
        apply(Outer(), {"name.x": 1})  # a plain field has no sub-keys
    err = unknown_key("stpes", ["steps", "flag"], "training setting", listing=True)
    assert str(err) == "unknown training setting 'stpes'; did you mean steps? (valid keys: flag, steps)"
    with pytest.raises(ConfigError, match="^expected a mapping of Outer settings"):
        from_mapping(Outer, ["steps"])


def test_a_section_check_names_the_section():
    with pytest.raises(ConfigError, match=r"^part.n must be <= 5, got 6"):
        apply(Holder(), {"part.n": 6})


@pytest.mark.parametrize(
    ("item", "message"),
    [
        ("lr=[1", r"^lr: cannot read '\[1' as a YAML value"),
        ('lr=!!python/object/apply:os.system ["true"]', "^lr: cannot read .*could not determine a constructor"),
        ("lr", "^--set expects KEY=VALUE, got 'lr'"),
        ("=1", "^--set expects KEY=VALUE"),
        ("model={lstm_hidden: 8}", r"^model: give one setting at a time \(model.FIELD=VALUE\)"),
    ],
)
def test_bad_assignments_are_config_errors(item, message):
    with pytest.raises(ConfigError, match=message):
        parse_assignments([item])


def test_assignments_read_yaml_values_and_a_later_one_wins():
    got = parse_assignments(["a=0.2", "b=[x, y]", "c=null", "d=", "e=true", "a=3"])
    assert got == {"a": 3, "b": ["x", "y"], "c": None, "d": None, "e": True}
    assert keyword_key("llr__speed") == "llr.speed" and keyword_key("max_steps") == "max_steps"


def test_a_yaml_file_error_names_the_file_and_line():
    with pytest.raises(ConfigError, match=r"^sweep file 's.yaml': not valid YAML \(line \d+\): expected ','"):
        read_yaml("a: 1\nb: [1\n", "sweep file 's.yaml'")


def test_training_settings_keep_the_sim_section_as_dotted_checked_values():
    from fireevac.train.config import TrainConfig

    cfg = TrainConfig().with_overrides(["rescuers=hlr,llr,llr", "sim.llr.speed=3", "sim.fire.p_fire=1e-1"])
    assert cfg.sim == {"rescuers": ["hlr", "llr", "llr"], "llr.speed": 3, "fire.p_fire": 0.1}
    assert TrainConfig(sim={"fire": {"p_fire": 0.2}}).sim == {"fire.p_fire": 0.2}
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg
    # a checkpoint written before the dotted spelling stored keyword keys
    old = {**cfg.to_dict(), "sim": {"llr__speed": 3}}
    assert TrainConfig.from_checkpoint_config(old).sim_config().llr.speed == 3
    with pytest.raises(ConfigError, match=r"'sim.llr__speed'; did you mean sim.llr.speed\?"):
        TrainConfig.from_dict(old)
