"""Settings: the one path from what a user writes to a validated configuration dataclass.

Every setting of the package (the simulation's ``SimConfig`` and its sections, the trainer's, the
evaluation's, the scripted team's, ...) is a field of a frozen or plain dataclass, and every way of
giving one goes through this module:

* a key is spelt with dots, from the dataclass down: ``max_steps``, ``llr.speed``,
  ``fire.p_fire``, ``model.memory``, ``sim.llr.speed`` (the trainer's simulation section).  Python
  keyword arguments, which cannot hold a dot, spell it ``llr__speed``; :func:`keyword_key` is the
  only translation;
* :func:`parse_assignments` reads ``KEY=VALUE`` items (``--set`` of every command), each value as
  YAML (:func:`parse_value`);
* :func:`apply` sets dotted keys on a dataclass, and :func:`from_mapping` builds one from a
  (nested) mapping such as a YAML file holds; both refuse an unknown key with a suggestion
  (:func:`unknown_key`) and give each value to :func:`coerce`, the one type check;
* :func:`check_numbers` refuses numbers outside the :class:`Range` declared for their field with
  :func:`declare_ranges`.

A mistake is a :class:`ConfigError` whose message starts with the key.  The module imports only
the guarded readers (:mod:`fireevac.reading`) of the package, so every folder may use it.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import numbers
import types
import typing
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, fields
from functools import cache
from typing import Any

from fireevac.reading import ReadError, parse_yaml


class ConfigError(ValueError):
    """A configuration key or value is invalid; ``key`` is the setting it names, when there is one."""

    def __init__(self, message: str, key: str | None = None):
        super().__init__(message)
        self.key = key

    def within(self, prefix: str) -> ConfigError:
        """The same error for a setting nested under ``prefix`` (``"sim."``, ``"imitation."``): a
        message that starts with its key gets the prefix (once: a key under ``prefix`` already keeps it)."""
        if self.key is None or self.key.startswith(prefix) or not str(self).startswith(self.key):
            return self
        return type(self)(prefix + str(self), prefix + self.key)


class UnknownKeyError(ConfigError, TypeError):
    """A key that names no setting.  Also a ``TypeError``, as Python's own error for an unexpected
    keyword argument is: callers that retry a call without an optional keyword on ``TypeError``
    (TorchRL's ``GymEnv`` passes ``frameskip=``) work with the environments' keyword settings."""


# ----------------------------------------------------------------------------
# the allowed values of numbers
# ----------------------------------------------------------------------------
MAX_STEPS = 1_000_000_000
"""Largest step count a setting may hold (``max_steps``, ``obs_time_horizon``, ...): far beyond
any episode, and clocks that stay exact in the core's int64 and float64 arrays."""
MAX_DISTANCE = 1024
"""Largest distance, cells, a radius or a speed may hold: twice the side of the largest map the
spec accepts (512 x 512, section 1, whose diagonal is 724 cells).  A radius beyond the map's
diagonal sees or reaches nothing more (the sight tables stop there, docs/model.md)."""
MAX_WEIGHT = 1e6
"""Largest magnitude of a weight or multiplier without a natural bound (reward weights,
flammability, extra path costs): sums over an episode stay far from float overflow."""
MAX_SEED = 2**32 - 1
"""Largest seed a setting may hold: 32 bits, so that the seeds derived from it (episode seed
offsets, per-iteration seeds) stay within 64 bits."""
INT64 = (-(2**63), 2**63 - 1)
"""Integers outside this range are refused everywhere, ranged or not (the core's arrays are int64)."""


@dataclass(frozen=True)
class Range:
    """The values a numeric setting may take: from ``lo`` to ``hi``, each end included unless
    ``lo_open`` / ``hi_open``; ``integer`` asks for an int (never a bool or a float), ``optional``
    also allows None.  Declared per dataclass with :func:`declare_ranges`."""

    lo: float
    hi: float
    integer: bool = False
    lo_open: bool = False
    hi_open: bool = False
    optional: bool = False
    choices: tuple[int, ...] = ()
    """If given, the only allowed values (integers between ``lo`` and ``hi``)."""

    def admits(self, value: Any) -> bool:
        """Whether ``value`` is an allowed value."""
        if value is None:
            return self.optional
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            return False
        if self.integer and not isinstance(value, numbers.Integral):
            return False
        if isinstance(value, numbers.Integral):
            if not INT64[0] <= value <= INT64[1]:
                return False
        elif not math.isfinite(value):
            return False
        above = value > self.lo if self.lo_open else value >= self.lo
        below = value < self.hi if self.hi_open else value <= self.hi
        return above and below and (not self.choices or value in self.choices)

    def describe(self) -> str:
        """The range as a message gives it: ``an integer >= 1 and <= 64``, ``a finite number in (0, 1]``."""
        if self.choices:
            text = ", ".join(map(str, self.choices[:-1])) + f" or {self.choices[-1]}"
        elif self.integer:
            text = f"an integer >= {_show(self.lo)} and <= {_show(self.hi)}"
        else:
            text = f"a finite number in {'(' if self.lo_open else '['}{_show(self.lo)}, {_show(self.hi)}"
            text += ")" if self.hi_open else "]"
        return text + (" or None" if self.optional else "")


def _show(x: float) -> str:
    """A range end as a reader wants it: ints as they are, multiples of pi/4 by name, else ``%g``."""
    if isinstance(x, int):
        return str(x)
    quarters = x / (math.pi / 4)
    if x != 0 and abs(quarters - round(quarters)) < 1e-12 and abs(quarters) <= 16:
        from fractions import Fraction

        f = Fraction(round(quarters), 4)
        num = {1: "", -1: "-"}.get(f.numerator, str(f.numerator))
        return f"{num}pi" + ("" if f.denominator == 1 else f"/{f.denominator}")
    return f"{x:g}"


_RANGES: dict[type, dict[str, Range]] = {}


def declare_ranges(cls: type, ranges: dict[str, Range]) -> None:
    """Declare the :class:`Range` of numeric fields of the dataclass ``cls`` (a tuple field's range
    holds for each element); :func:`check_numbers` enforces them.  Unknown field names are refused."""
    unknown = set(ranges) - {f.name for f in fields(cls)}
    if unknown:
        raise ValueError(f"{cls.__name__} has no fields {', '.join(sorted(unknown))}")
    _RANGES.setdefault(cls, {}).update(ranges)


def allowed_range(obj: Any, path: tuple[str, ...] | str) -> Range | None:
    """The declared range of the field at ``path`` (a dotted key, or field names from ``obj`` down), or None."""
    path = tuple(path.split(".")) if isinstance(path, str) else path
    for name in path[:-1]:
        obj = getattr(obj, name)
    return _RANGES.get(obj if isinstance(obj, type) else type(obj), {}).get(path[-1])


def check_numbers(obj: Any, prefix: str = "", sep: str = ".") -> None:
    """Refuse every number of the dataclass ``obj``, sections (nested dataclasses) and tuples included,
    that is NaN or infinite, an integer beyond int64, or outside the range declared for its field
    (:func:`declare_ranges`; a ranged field also refuses a non-number, and a fraction where it wants
    an integer).  The message names the key (``prefix`` and the field names joined by ``sep``:
    ``llr.fov_radius``, ``model.lstm_hidden``) and the allowed range."""
    ranges = _RANGES.get(type(obj), {})
    for name in _names(type(obj)):
        value = getattr(obj, name)
        key = prefix + name
        if hasattr(type(value), "__dataclass_fields__"):
            check_numbers(value, key + sep, sep)
        else:
            _check_number(key, value, ranges.get(name))


@cache
def _names(cls: type) -> tuple[str, ...]:
    return tuple(f.name for f in fields(cls))


def _check_number(key: str, value: Any, allowed: Range | None) -> None:
    if isinstance(value, tuple | list):
        for i, v in enumerate(value):
            _check_number(f"{key}[{i}]", v, allowed)
        return
    if allowed is not None:
        if not allowed.admits(value):
            raise ConfigError(f"{key} must be {allowed.describe()}, got {value!r}", key)
        return
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        return
    if isinstance(value, numbers.Integral) and not INT64[0] <= value <= INT64[1]:
        raise ConfigError(f"{key} must be an integer within int64, got {value!r}", key)
    if not isinstance(value, numbers.Integral) and not math.isfinite(value):
        raise ConfigError(f"{key} must be a finite number, got {value!r}", key)


# ----------------------------------------------------------------------------
# keys: one spelling, and the suggestion for a wrong one
# ----------------------------------------------------------------------------
def keyword_key(name: str) -> str:
    """The dotted key a Python keyword argument spells (``llr__speed`` -> ``llr.speed``)."""
    return name.replace("__", ".")


def unknown_key(key: str, valid: Iterable[str], what: str = "setting", listing: bool = False) -> ConfigError:
    """The error for the unknown ``key``: the closest valid keys as a suggestion (a key in an old
    spelling, ``llr__speed``, ``sim.llr__speed``, gets its dotted form), and with ``listing`` every
    valid key."""
    valid = sorted(valid)
    dotted = keyword_key(key)
    close = [dotted] if dotted != key and dotted in valid else difflib.get_close_matches(dotted, valid, n=3)
    hint = f"; did you mean {', '.join(close)}?" if close else ""
    if dotted != key and close == [dotted]:
        hint += " (keys are spelt with dots)"
    every = f" (valid keys: {', '.join(valid)})" if listing else ""
    return UnknownKeyError(f"unknown {what} {key!r}{hint}{every}", key)


@cache
def field_types(cls: type) -> dict[str, Any]:
    """The resolved type of each field of the dataclass ``cls``."""
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in fields(cls)}


def _is_section(hint: Any) -> bool:
    return isinstance(hint, type) and dataclasses.is_dataclass(hint)


def setting_keys(cls: type, prefix: str = "") -> list[str]:
    """Every dotted key of the dataclass ``cls``, sections included (``fire.p_fire``)."""
    out = []
    for name, hint in field_types(cls).items():
        out += setting_keys(hint, f"{prefix}{name}.") if _is_section(hint) else [prefix + name]
    return out


# ----------------------------------------------------------------------------
# values: YAML text, and the one type check
# ----------------------------------------------------------------------------
def parse_value(key: str, raw: str) -> Any:
    """The YAML value ``raw`` spells (``0.2``, ``true``, ``null``, ``[1, 2]``; empty: None); a
    :class:`ConfigError` naming ``key`` if it is not YAML or asks for a Python object."""
    if not raw.strip():
        return None
    try:
        return parse_yaml(raw, key)
    except ReadError as exc:
        raise ConfigError(f"{key}: cannot read {raw!r} as a YAML value ({exc.problem})", key) from None


def parse_assignments(items: Sequence[str] | None, option: str = "--set") -> dict[str, Any]:
    """``["fire.p_fire=0.2", "rescuers=[hlr, llr]"]`` as ``{key: value}``, each value read by
    :func:`parse_value` (a later item wins).  ``option`` names the items in a message."""
    out: dict[str, Any] = {}
    for item in items or ():
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ConfigError(f"{option} expects KEY=VALUE, got {item!r}")
        value = parse_value(key, raw)
        if isinstance(value, dict):
            raise ConfigError(f"{key}: give one setting at a time ({key}.FIELD=VALUE), got a mapping", key)
        out[key] = value
    return out


def parse_number(text: str) -> int | float | str:
    """``text`` as the int or float it spells (``"12"``, ``"1e3"``, ``"-2.5"``), else unchanged."""
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


_KINDS: dict[type, tuple[Any, str]] = {
    bool: (lambda v: isinstance(v, bool), "true or false"),
    int: (lambda v: isinstance(v, numbers.Integral) and not isinstance(v, bool), "an integer"),
    float: (lambda v: isinstance(v, numbers.Real) and not isinstance(v, bool), "a number"),
}
"""The plain types a setting may have: the check of a value and how a message names the type."""


@cache
def _shape(hint: Any) -> tuple[Any, Any, tuple, bool]:
    """``hint`` without its ``| None``: the type, its origin and arguments, and whether None is allowed."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin not in (typing.Union, types.UnionType):
        return hint, origin, args, False
    inner = next(a for a in args if a is not type(None))
    return inner, typing.get_origin(inner), typing.get_args(inner), type(None) in args


def coerce(key: str, value: Any, hint: Any, text: bool = False, allowed: Range | None = None) -> Any:
    """``value`` checked against the field type ``hint`` (ints pass for floats; a list or a
    comma-separated string, ``"hlr,llr"``, for a tuple, whose elements are checked in turn); a
    :class:`ConfigError` naming ``key`` and the allowed values (``allowed``, else the type)
    otherwise.  ``text``: the value was written by a user (a command line, a YAML file), so a number
    may come as a string (YAML 1.1 reads ``1e3`` as one), a whole float is an integer field's int
    and an int a float field's float."""
    if type(value) is hint and not text:
        return value
    hint, origin, args, optional = _shape(hint)
    if value is None and optional:
        return None
    if hint is Any or isinstance(hint, typing.TypeVar):
        return value
    if text and hint in (int, float):
        if isinstance(value, str):
            value = parse_number(value.strip())
        if hint is int and isinstance(value, float) and value.is_integer():
            value = int(value)
    if hint in _KINDS:
        ok, kind = _KINDS[hint]
        if not ok(value):
            raise _bad(key, value, allowed, kind)
        return float(value) if hint is float and text else value
    if origin is tuple:
        return _coerce_tuple(key, value, args, text, allowed)
    if origin is dict or hint is dict:
        if not isinstance(value, Mapping):
            raise _bad(key, value, None, "a mapping")
        return value
    if isinstance(hint, type) and not isinstance(value, hint):
        raise _bad(key, value, None, "a string" if hint is str else f"a {hint.__name__}")
    return value


def _coerce_tuple(key: str, value: Any, args: tuple, text: bool, allowed: Range | None) -> tuple:
    if isinstance(value, str):  # rescuers=hlr,llr or rescuers=llr, also from Python code
        value = [v.strip() for v in value.split(",") if v.strip()]
    if not isinstance(value, tuple | list):
        raise _bad(key, value, None, "a list, e.g. [a, b]")
    if len(args) == 2 and args[1] is Ellipsis:
        hints = [args[0]] * len(value)
    elif len(args) != len(value):
        raise ConfigError(f"{key} needs {len(args)} values, got {value!r}", key)
    else:
        hints = list(args)
    return tuple(coerce(f"{key}[{i}]", v, h, text, allowed) for i, (v, h) in enumerate(zip(value, hints, strict=True)))


def _bad(key: str, value: Any, allowed: Range | None, kind: str) -> ConfigError:
    return ConfigError(f"{key} must be {allowed.describe() if allowed else kind}, got {value!r}", key)


def check_types(obj: Any, prefix: str = "") -> None:
    """Refuse every field of the dataclass ``obj`` (sections included) whose value does not fit its
    type (:func:`coerce` on the value as Python code gives it)."""
    ranges = _RANGES.get(type(obj), {})
    for name, hint in field_types(type(obj)).items():
        value = getattr(obj, name)
        if _is_section(hint):
            if not isinstance(value, hint):
                raise ConfigError(f"{prefix}{name} must be a {hint.__name__}, got {value!r}", prefix + name)
            check_types(value, f"{prefix}{name}.")
        else:
            coerce(prefix + name, value, hint, allowed=ranges.get(name))


# ----------------------------------------------------------------------------
# dataclasses from settings
# ----------------------------------------------------------------------------
def flatten(items: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"fire": {"p_fire": 0.2}, "llr.speed": 3}`` as ``{"fire.p_fire": 0.2, "llr.speed": 3}``."""
    out: dict[str, Any] = {}
    for key, value in items.items():
        if isinstance(value, Mapping):
            out.update(flatten(value, f"{prefix}{key}."))
        else:
            out[prefix + str(key)] = value
    return out


def apply(obj: Any, items: Mapping[str, Any], text: bool = True, what: str = "setting", prefix: str = "",
          listing: bool = False) -> Any:  # fmt: skip
    """A copy of the dataclass ``obj`` with each dotted key of ``items`` set (a section also as a
    mapping or as a dataclass; a key under a ``dict`` field, ``sim.llr.speed``, goes into that
    mapping as ``llr.speed``).  Each value goes through :func:`coerce` (``text``: as a user wrote
    it); an unknown key is refused by :func:`unknown_key` (``what``, ``listing``; messages name a
    key after ``prefix``).  The copy is validated as its class validates on construction."""
    return _rebuild(obj, checked_items(type(obj), items, text, what, prefix, listing))


def checked_items(cls: type, items: Mapping[str, Any], text: bool = True, what: str = "setting", prefix: str = "",
                  listing: bool = False) -> dict[str, Any]:  # fmt: skip
    """The settings ``items`` of the dataclass ``cls`` (dotted keys, or sections as mappings) checked
    and coerced as :func:`apply` does, as a nested ``{field: value or {field: ...}}`` mapping; a key
    under a ``dict`` field keeps its value as given, in a :class:`Merge`."""
    changes: dict[str, Any] = {}
    for key, value in items.items():
        if isinstance(value, Mapping) and _is_section(field_types(cls).get(key)):
            for sub, v in flatten(value, f"{key}.").items():
                _place(cls, changes, sub, v, text, (what, prefix, listing))
        else:
            _place(cls, changes, str(key), value, text, (what, prefix, listing))
    return changes


class Merge(dict):
    """Settings to merge into a ``dict`` field (``{"llr.speed": 3}`` for ``TrainConfig.sim``)."""


def _place(top: type, changes: dict, key: str, value: Any, text: bool, how: tuple[str, str, bool]) -> None:
    what, prefix, listing = how
    cls, node, parts = top, changes, key.split(".")
    for i, part in enumerate(parts):
        hint = field_types(cls).get(part)
        if i == len(parts) - 1 and hint is not None:
            node[part] = coerce(prefix + key, value, hint, text, _RANGES.get(cls, {}).get(part))
            return
        if _is_section(hint):
            cls, node = hint, node.setdefault(part, {})
        elif hint is not None and (typing.get_origin(hint) is dict or hint is dict):
            node.setdefault(part, Merge())[".".join(parts[i + 1 :])] = value
            return
        else:
            valid = [prefix + k for k in setting_keys(top)]
            raise unknown_key(prefix + key, valid, what, listing)


def _rebuild(obj: Any, changes: dict[str, Any]) -> Any:
    values = {}
    for name, change in changes.items():
        if isinstance(change, Merge):
            values[name] = {**getattr(obj, name), **change}
        elif isinstance(change, dict) and not isinstance(getattr(obj, name), Mapping):
            try:
                values[name] = _rebuild(getattr(obj, name), change)
            except ConfigError as e:  # the section's own check names its field
                raise e.within(f"{name}.") from None
        else:
            values[name] = change
    return dataclasses.replace(obj, **values) if values else obj


def from_mapping(cls: type, items: Mapping[str, Any], text: bool = True, what: str = "setting") -> Any:
    """The dataclass ``cls`` from ``items``, a (nested) mapping of its settings as a YAML file holds
    them: :func:`apply` to the defaults, so the same keys, checks and messages."""
    if not isinstance(items, Mapping):
        raise ConfigError(f"expected a mapping of {cls.__name__} settings, got {items!r}")
    return apply(cls(), items, text=text, what=what)


def read_yaml(text: str, source: str) -> Any:
    """The YAML document ``text`` through the guarded reader (:func:`fireevac.reading.parse_yaml`: no
    Python tags, no alias bombs); a :class:`ConfigError` naming ``source`` (a file) and the line if
    it is not valid YAML."""
    try:
        return parse_yaml(text, source)
    except ReadError as exc:
        raise ConfigError(str(exc)) from None
