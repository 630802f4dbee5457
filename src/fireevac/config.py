"""Configuration dataclasses: every number a user can change lives here.

Each field's docstring names the section of ``model-spec.md`` (and of the
paper) it comes from.  ``SimConfig.from_kwargs`` turns the ``**config``
keyword arguments of the environment constructors into a validated config and
refuses unknown keys with a message that suggests the closest valid one.
:func:`check_numbers` refuses every number of a configuration dataclass that is
not finite or lies outside the :class:`Range` declared for its field (here for
the simulation, next to their classes for the trainer, the evaluation, the
scripted team, the map generator and the renderer).
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import numbers
from dataclasses import dataclass, field, fields, replace
from typing import Any

from fireevac.world.terrain import TerrainTable


class ConfigError(ValueError):
    """A configuration key or value is invalid; ``key`` is the setting it names, when there is one."""

    def __init__(self, message: str, key: str | None = None):
        super().__init__(message)
        self.key = key

    def within(self, prefix: str) -> ConfigError:
        """The same error for a setting nested under ``prefix`` (``"sim."``, ``"imitation."``): a
        message that starts with its key gets the prefix."""
        if self.key is None or not str(self).startswith(self.key):
            return self
        return ConfigError(prefix + str(self), prefix + self.key)


@dataclass(frozen=True)
class FireConfig:
    """Fire spread (spec section 2, paper equation 1)."""

    model: str = "stochastic"
    """Name of the fire model (``fireevac.core.fire.register_fire_model`` adds others)."""
    p_fire: float = 0.10
    """Probability that one burning neighbour ignites a cell in one step."""
    neighbourhood: int = 4
    """Neighbourhood N(c) of equation 1: 4 (von Neumann) or 8 (Moore)."""
    flammability: tuple[float, float, float, float, float] = (1.0, 1.0, 1.0, 1.0, 1.0)
    """Per-terrain multiplier of p_fire, in the order open, I, II, III, IV."""
    wind_strength: float = 0.0
    """Wind bias in [0, 1]: spread along the wind is multiplied by (1 + w cos a).
    0 gives the paper's isotropic model exactly."""
    wind_direction: float = 0.0
    """Direction the wind blows towards, radians (0 = east, pi/2 = north)."""
    hazard_radius: float = 2.0
    """A cell within this distance of a burning cell is a hazard zone."""


@dataclass(frozen=True)
class EvacueeConfig:
    """The panicking evacuee (spec section 3, after Trivedi & Rao 2018)."""

    view_radius: float = 6.0
    """Radius of the evacuee's all-around field of view, cells."""
    panic_init: float = 0.5
    """gamma(0): the evacuee starts in panic."""
    panic_enabled: bool = True
    """False holds gamma at 0: the rational baseline of Q1."""
    d2_mean: float = 0.2
    """Mean of the misalignment factor d2 (one evacuee)."""
    d2_std: float = 0.1
    """Standard deviation of d2 (one evacuee)."""
    d4_mean: float = 0.2
    """Mean of the discomfort factor d4 (one evacuee)."""
    d4_std: float = 0.1
    """Standard deviation of d4 (one evacuee)."""
    herd_turn_std: float = math.pi / 4
    """Standard deviation of the per-step turn of the exogenous herd heading, radians (spec
    section 3).  The herd is a persistent social force: the lag-1 mean resultant length
    exp(-std^2 / 2) of the heading is 0.73 at pi/4; the spec (v2) asks it to stay >= 0.5
    (std <= 1.18).  The first implementation's 3 pi / 4 made it white noise (0.06)."""
    freeze_speed: float = 0.3
    """If |v| is below this the step direction is meaningless and the evacuee stays (spec
    section 3)."""
    freeze_panic: float = 0.05
    """g_f of the panic-driven freezing (spec section 3, v2): each step the evacuee freezes
    with probability p = freeze_max * clip((gamma - g_f) / (1 - g_f), 0, 1) ** freeze_exponent,
    so never while gamma <= g_f and more the more it panics.  1 switches panic-driven
    freezing off (the v1 model).  Calibrated with freeze_exponent and freeze_max on the
    paper's Q1 ratio (docs/evaluation.md, "Calibration of the evacuee")."""
    freeze_exponent: float = 0.1
    """k of the panic-driven freezing probability (see freeze_panic).  Small k makes p rise
    steeply just above g_f and then slowly (0.34 at gamma = 0.1, 0.42 at 0.5 with the
    defaults); larger k concentrates freezing at high panic, which is where the fire is in
    view: the calibration found that it kills more evacuees for the same Q1 ratio."""
    freeze_max: float = 0.45
    """p_max: the freezing probability never exceeds it (1 is the spec's example form)."""
    max_turn: float = math.pi / 2
    """The evacuee only steps to a neighbour within this angle of v."""
    herd_radius: float = 4.0
    """With several evacuees: neighbours within this distance form the herd (section 7)."""
    discomfort_threshold: float = 0.5
    """With several evacuees: a neighbour with panic above this is in discomfort."""
    rescuer_calm: float = 0.1
    """A rescuer in the evacuee's view lowers the panic increment delta(t) = mean(d1..d4) by
    this, clipped at 0 (spec section 3, v2; the paper: last known rescuer locations "feed
    into both panic updates and path decisions").  0 gives the v1 model.  A modelling
    choice, not calibrated (the paper gives no value): 0.1 is about half the increment of
    the exit-distance and social factors on the default map."""
    rescuer_pull: float = 0.3
    """Weight of the unit vector toward the last known LLR position in the evacuee's herd
    heading, v_herd = normalise((1 - w) herd + w toward), while that memory is younger
    than rescuer_memory steps (spec section 3, v2).  0 gives the v1 model.  A modelling
    choice (the paper gives no value): people drift toward a rescuer they saw."""
    rescuer_memory: int = 10
    """Steps for which the evacuee's memory of where it last saw an LLR pulls its heading."""


@dataclass(frozen=True)
class HLRConfig:
    """High-level rescuer (spec section 4)."""

    speed: int = 3
    """Cells moved per step along the A* path."""
    fov_radius: int = 4
    """Chebyshev radius of the downward square field of view (4 gives 9x9)."""
    action_radius: float = 6.0
    """R, the largest r of the polar action."""


@dataclass(frozen=True)
class LLRConfig:
    """Low-level rescuer (spec section 4)."""

    speed: int = 2
    """Cells moved per step along the A* path."""
    fov_radius: float = 6.0
    """Range of the front camera, cells."""
    fov_half_angle: float = math.pi / 4
    """Half-angle of the camera cone (pi/4 gives a 90 degree cone)."""
    action_radius: float = 6.0
    """R, the largest r of the polar action."""
    capture_radius: float = 0.5
    """r_capture: the LLR intercepts when its path passes within this distance."""
    guide_fire_margin: float = 4.0
    """Extra path cost of a cell next to a burning cell on the guided path (spec section 3,
    v2): a guide keeps its evacuee away from the fire.  0 gives the v1 model.  Chosen by
    measurement (docs/evaluation.md, "The guide's fire margin"): over 800 scripted episodes
    (Env-I..IV, r = 5) 4 saved the most guided evacuees (94 of 731 died guided, against 109
    at 0) and lengthened rescues by 0.2 %; values from 1 to 8 were within two lives."""


@dataclass(frozen=True)
class RewardConfig:
    """Team reward (spec section 5, paper Section IV-B)."""

    c0: float = 1.0
    """Weight of l0, evacuee in the HLR's field of view."""
    c1: float = 1.0
    """Weight of l1, evacuee in the LLR's field of view."""
    c2: float = 1.0
    """Weight of l2, decrease of the LLR-evacuee distance."""
    c3: float = 0.05
    """Weight of the time penalty l3 = t."""
    c_capture: float = 10.0
    """Reward for an interception."""
    alpha: float | None = None
    """Scale of the shaped terms; None means 1 / LLR speed."""


CROWD_STARTS = ("pairs", "clustered")
"""The ways a crowd of evacuees may start (:attr:`CrowdConfig.start`)."""
CROWD_RADIUS = 3.0
"""Radius, cells, of a clustered crowd's start region when neither the configuration nor the scenario
gives one: 29 cells of open ground, room for a few dozen people at a gathering point."""


@dataclass(frozen=True)
class CrowdConfig:
    """Where the N evacuees of an episode start and which safe zone each heads for (spec section 7,
    with the scenario of section 6; docs/model.md, "Where a crowd starts").  With
    ``start = "pairs"`` (the default, and the paper's one-evacuee draw) each evacuee draws its
    own start/safe pair from the scenario.  With
    ``start = "clustered"`` the whole crowd starts in one region and each evacuee heads for the
    safe zone of a set nearest to it by route (the fire origin burning)."""

    start: str = "pairs"
    """``"pairs"``: each evacuee draws its own start/safe pair from the scenario (independently,
    with replacement); ``"clustered"``: the crowd starts within ``radius`` of one centre cell."""
    centre: tuple[int, ...] = ()
    """Clustered crowd: the ``(row, col)`` of the start region's centre.  Empty: the scenario's
    ``crowd.centre`` if its file gives one, else each episode draws the start of one of the
    scenario's pairs (uniformly, from the scenario stream) as the centre."""
    radius: float | None = None
    """Clustered crowd: each evacuee starts on a cell drawn uniformly among the evacuee-accessible
    cells within this Euclidean distance of the centre (0: all on the centre), with replacement
    (several may share a cell: agents never block one another).  None: the scenario's
    ``crowd.radius`` if its file gives one, else :data:`CROWD_RADIUS`."""
    safe_zones: tuple[tuple[int, int], ...] = ()
    """Clustered crowd: the set of safe-zone cells ``((row, col), ...)``; each evacuee heads for
    the one with the shortest route from its start (the fire origin burning; ties: the first).
    Empty: the scenario's ``crowd.safe_zones`` if its file gives them, else the distinct safe
    zones of the scenario's pairs."""

    def __post_init__(self) -> None:
        if isinstance(self.centre, list):
            object.__setattr__(self, "centre", tuple(self.centre))
        zones = self.safe_zones
        if isinstance(zones, list | tuple) and all(isinstance(z, list | tuple) for z in zones):
            object.__setattr__(self, "safe_zones", tuple(tuple(z) for z in zones))


@dataclass(frozen=True)
class SimConfig:
    """Everything the simulation core needs besides the map and scenario."""

    max_steps: int = 100
    """T_max: episodes are truncated after this many steps (spec section 5)."""
    stop_on_capture: bool = True
    """End the episode at interception (training). False continues in guided
    mode until every evacuee is safe or a casualty (evaluation, Q1)."""
    n_evacuees: int = 1
    """N, number of evacuees (spec section 7)."""
    rescuers: tuple[str, ...] = ("hlr", "llr")
    """Kinds of the M rescuers (``"hlr"``/``"llr"``, at most 16), in observation and action order;
    also given as one comma-separated string (``"hlr,llr,llr"``)."""
    obs_time_horizon: int | None = None
    """The observed time is min(1, t / obs_time_horizon); None means max_steps.  An
    evaluation run longer than training keeps the training scale with this."""
    pair_radius: float = 0.0
    """Env-II/IV: start and safe zone drawn within this radius of a scenario pair (spec section 6)."""
    fire_radius: float = 0.0
    """Env-III/IV: fire origin drawn within this radius of a scenario origin (spec section 6)."""
    parallel_min_batch: int = 64
    """Performance only: batches smaller than this step on the calling thread
    (waking Numba's worker threads costs more than a small batch's step)."""
    fire: FireConfig = field(default_factory=FireConfig)
    """Fire model."""
    evacuee: EvacueeConfig = field(default_factory=EvacueeConfig)
    """Evacuee model."""
    hlr: HLRConfig = field(default_factory=HLRConfig)
    """High-level rescuer."""
    llr: LLRConfig = field(default_factory=LLRConfig)
    """Low-level rescuer."""
    reward: RewardConfig = field(default_factory=RewardConfig)
    """Team reward."""
    crowd: CrowdConfig = field(default_factory=CrowdConfig)
    """Where the evacuees start (each its own pair, or a clustered crowd)."""
    terrain: TerrainTable = field(default_factory=TerrainTable)
    """Accessibility and viewability per terrain and agent kind (spec section 1)."""

    def __post_init__(self) -> None:
        if isinstance(self.rescuers, str):  # "hlr,llr,llr", as --set rescuers=hlr,llr,llr gives it
            object.__setattr__(self, "rescuers", tuple(k.strip() for k in self.rescuers.split(",") if k.strip()))
        elif isinstance(self.rescuers, list):
            object.__setattr__(self, "rescuers", tuple(self.rescuers))
        _validate(self)

    @property
    def alpha(self) -> float:
        """alpha of the reward: configured value or 1 / LLR speed."""
        return self.reward.alpha if self.reward.alpha is not None else 1.0 / self.llr.speed

    @classmethod
    def from_kwargs(cls, base: SimConfig | None = None, **kwargs: Any) -> SimConfig:
        """Build a config from keyword arguments.

        Accepted keys: a top-level field (``max_steps=50``), a section given as
        a dict or dataclass (``fire={"p_fire": 0.2}``), or ``section__field``
        (``fire__p_fire=0.2``).  Unknown keys raise :class:`ConfigError`.
        """
        cfg = base if base is not None else cls()
        top: dict[str, Any] = {}
        nested: dict[str, dict[str, Any]] = {}
        sections = _sections()
        for key, value in kwargs.items():
            if "__" in key:
                sec, sub = key.split("__", 1)
                if sec not in sections:
                    raise ConfigError(_unknown(key, _all_keys()))
                nested.setdefault(sec, {})[sub] = value
            elif key in sections and isinstance(value, dict):
                nested.setdefault(key, {}).update(value)
            elif key in {f.name for f in fields(cls)}:
                top[key] = value
            else:
                raise ConfigError(_unknown(key, _all_keys()))
        for sec, values in nested.items():
            current = getattr(cfg, sec)
            valid = {f.name for f in fields(current)}
            for sub in values:
                if sub not in valid:
                    raise ConfigError(_unknown(f"{sec}__{sub}", _all_keys()))
            top[sec] = replace(current, **values)
        if "rescuers" in top and isinstance(top["rescuers"], list | tuple):
            top["rescuers"] = tuple(top["rescuers"])
        return replace(cfg, **top)


def _sections() -> set[str]:
    return {"fire", "evacuee", "hlr", "llr", "reward", "crowd", "terrain"}


def _all_keys() -> list[str]:
    keys = [f.name for f in fields(SimConfig)]
    defaults = SimConfig.__dataclass_fields__
    for sec in _sections() - {"terrain"}:
        sub = defaults[sec].default_factory()
        keys += [f"{sec}__{f.name}" for f in fields(sub)]
    return keys


def _unknown(key: str, valid: list[str]) -> str:
    close = difflib.get_close_matches(key, valid, n=3)
    hint = f"; did you mean {', '.join(close)}?" if close else ""
    return f"unknown configuration key {key!r}{hint} (valid keys: {', '.join(sorted(valid))})"


def _check_types(obj: Any, prefix: str = "") -> None:
    """Refuse values whose type differs from the field's default (ints pass for floats)."""
    for f in fields(obj):
        value = getattr(obj, f.name)
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]
        key = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(default):
            if type(value) is not type(default):
                raise ConfigError(f"{key} must be a {type(default).__name__}, got {value!r}")
            if not isinstance(default, TerrainTable):
                _check_types(value, f"{key}__")
            continue
        if default is None:  # optional number
            ok = value is None or (isinstance(value, numbers.Real) and not isinstance(value, bool))
        elif isinstance(default, bool):
            ok = isinstance(value, bool)
        elif isinstance(default, float):
            ok = isinstance(value, numbers.Real) and not isinstance(value, bool)
        elif isinstance(default, int):
            ok = isinstance(value, numbers.Integral) and not isinstance(value, bool)
        elif isinstance(default, tuple):
            ok = isinstance(value, tuple)
        else:
            ok = isinstance(value, type(default))
        if not ok:
            raise ConfigError(f"{key} must be of type {type(default).__name__}, got {value!r}")


def _validate(cfg: SimConfig) -> None:
    def need(cond: bool, msg: str) -> None:
        if not cond:
            raise ConfigError(msg)

    check_numbers(cfg)  # every number: finite and within its range (declared at the end of this module)
    _check_types(cfg)

    need(
        all(k in ("hlr", "llr") for k in cfg.rescuers),
        f"rescuers must be 'hlr' or 'llr' (e.g. rescuers=hlr,llr,llr), got {cfg.rescuers}",
    )
    need(len(cfg.rescuers) <= 16, f"at most 16 rescuers, got {len(cfg.rescuers)}")
    cr = cfg.crowd
    need(cr.start in CROWD_STARTS, f"crowd__start must be one of {', '.join(CROWD_STARTS)}, got {cr.start!r}")
    need(
        len(cr.centre) in (0, 2),
        f"crowd__centre must be empty or a (row, col) cell, e.g. crowd__centre=[12, 3], got {cr.centre!r}",
    )
    need(
        all(isinstance(z, tuple) and len(z) == 2 for z in cr.safe_zones),
        f"crowd__safe_zones must be a list of (row, col) cells, e.g. [[0, 24], [24, 0]], got {cr.safe_zones!r}",
    )
    need(len(cfg.fire.flammability) == 5, "fire flammability needs 5 values (open, I, II, III, IV)")


# ----------------------------------------------------------------------------
# numeric ranges (issue 15, point 4): one walker for every configuration dataclass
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
    """The declared range of the field at ``path`` (field names from ``obj`` down) or None."""
    path = (path,) if isinstance(path, str) else path
    for name in path[:-1]:
        obj = getattr(obj, name)
    return _RANGES.get(type(obj), {}).get(path[-1])


def check_numbers(obj: Any, prefix: str = "", sep: str = "__") -> None:
    """Refuse every number of the dataclass ``obj``, sections (nested dataclasses) and tuples included,
    that is NaN or infinite, an integer beyond int64, or outside the range declared for its field
    (:func:`declare_ranges`; a ranged field also refuses a non-number, and a fraction where it wants
    an integer).  The message names the key as the user spells it (``prefix`` and the field names
    joined by ``sep``: ``llr__fov_radius``, ``model.lstm_hidden``) and the allowed range."""
    ranges = _RANGES.get(type(obj), {})
    for f in fields(obj):
        value = getattr(obj, f.name)
        key = prefix + f.name
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            check_numbers(value, key + sep, sep)
        else:
            _check_number(key, value, ranges.get(f.name))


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


declare_ranges(
    SimConfig,
    {
        "max_steps": Range(1, MAX_STEPS, integer=True),
        "n_evacuees": Range(1, 64, integer=True),
        "obs_time_horizon": Range(1, MAX_STEPS, integer=True, optional=True),
        "pair_radius": Range(0, MAX_DISTANCE),
        "fire_radius": Range(0, MAX_DISTANCE),
        "parallel_min_batch": Range(0, MAX_STEPS, integer=True),
    },
)
declare_ranges(
    CrowdConfig,
    {
        "centre": Range(0, 511, integer=True),  # a cell of the largest map (512 x 512, spec section 1)
        "radius": Range(0, MAX_DISTANCE, optional=True),
        "safe_zones": Range(0, 511, integer=True),
    },
)
declare_ranges(
    FireConfig,
    {
        "p_fire": Range(0, 1),
        "neighbourhood": Range(4, 8, integer=True, choices=(4, 8)),
        "flammability": Range(0, MAX_WEIGHT),
        "wind_strength": Range(0, 1),
        "wind_direction": Range(-2 * math.pi, 2 * math.pi),
        "hazard_radius": Range(0, MAX_DISTANCE),
    },
)
declare_ranges(
    EvacueeConfig,
    {
        "view_radius": Range(0, MAX_DISTANCE, lo_open=True),
        "panic_init": Range(0, 1),
        "d2_mean": Range(0, 1),
        "d2_std": Range(0, 1),
        "d4_mean": Range(0, 1),
        "d4_std": Range(0, 1),
        "herd_turn_std": Range(0, 2 * math.pi),
        "freeze_speed": Range(0, 2),  # |v| <= 1: above 1 the evacuee never steps (a test's frozen evacuee)
        "freeze_panic": Range(0, 1),
        "freeze_exponent": Range(0, 100, lo_open=True),
        "freeze_max": Range(0, 1),
        "max_turn": Range(0, math.pi),
        "herd_radius": Range(0, MAX_DISTANCE),
        "discomfort_threshold": Range(0, 1),
        "rescuer_calm": Range(0, 1),
        "rescuer_pull": Range(0, 1),
        "rescuer_memory": Range(0, MAX_STEPS, integer=True),
    },
)
declare_ranges(
    HLRConfig,
    {
        "speed": Range(0, MAX_DISTANCE, integer=True),
        "fov_radius": Range(0, MAX_DISTANCE, integer=True),
        "action_radius": Range(0, MAX_DISTANCE, lo_open=True),
    },
)
declare_ranges(
    LLRConfig,
    {
        "speed": Range(1, MAX_DISTANCE, integer=True),
        "fov_radius": Range(0, MAX_DISTANCE, lo_open=True),
        "fov_half_angle": Range(0, math.pi),
        "action_radius": Range(0, MAX_DISTANCE, lo_open=True),
        "capture_radius": Range(0, MAX_DISTANCE),
        "guide_fire_margin": Range(0, MAX_WEIGHT),
    },
)
declare_ranges(
    RewardConfig,
    {
        **{name: Range(-MAX_WEIGHT, MAX_WEIGHT) for name in ("c0", "c1", "c2", "c3", "c_capture")},
        "alpha": Range(0, MAX_WEIGHT, lo_open=True, optional=True),
    },
)
