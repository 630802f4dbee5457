"""Configuration dataclasses: every number a user can change lives here.

Each field's docstring names the section of ``model-spec.md`` (and of the
paper) it comes from.  ``SimConfig.from_kwargs`` turns the ``**config``
keyword arguments of the environment constructors into a validated config and
refuses unknown keys with a message that suggests the closest valid one.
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
    """A configuration key or value is invalid."""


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
    """Kinds of the M rescuers, in observation and action order."""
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
    terrain: TerrainTable = field(default_factory=TerrainTable)
    """Accessibility and viewability per terrain and agent kind (spec section 1)."""

    def __post_init__(self) -> None:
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
        if "rescuers" in top:
            top["rescuers"] = tuple(top["rescuers"])
        return replace(cfg, **top)


def _sections() -> set[str]:
    return {"fire", "evacuee", "hlr", "llr", "reward", "terrain"}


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

    _check_types(cfg)

    need(isinstance(cfg.max_steps, int) and cfg.max_steps >= 1, "max_steps must be an integer >= 1")
    need(isinstance(cfg.n_evacuees, int) and 1 <= cfg.n_evacuees <= 64, "n_evacuees must be in 1..64")
    need(all(k in ("hlr", "llr") for k in cfg.rescuers), f"rescuers must be 'hlr' or 'llr', got {cfg.rescuers}")
    need(len(cfg.rescuers) <= 16, "at most 16 rescuers")
    need(cfg.obs_time_horizon is None or cfg.obs_time_horizon >= 1, "obs_time_horizon must be >= 1 or None")
    need(cfg.pair_radius >= 0 and cfg.fire_radius >= 0, "randomisation radii must be >= 0")
    need(0.0 <= cfg.fire.p_fire <= 1.0, "fire p_fire must lie in [0, 1]")
    need(cfg.fire.neighbourhood in (4, 8), "fire neighbourhood must be 4 or 8")
    need(len(cfg.fire.flammability) == 5, "fire flammability needs 5 values (open, I, II, III, IV)")
    need(all(f >= 0.0 for f in cfg.fire.flammability), "fire flammability must be >= 0")
    need(0.0 <= cfg.fire.wind_strength <= 1.0, "fire wind_strength must lie in [0, 1]")
    need(0.0 <= cfg.evacuee.panic_init <= 1.0, "evacuee panic_init must lie in [0, 1]")
    need(cfg.evacuee.view_radius > 0, "evacuee view_radius must be > 0")
    need(cfg.evacuee.herd_turn_std >= 0, "evacuee herd_turn_std must be >= 0")
    need(cfg.evacuee.freeze_speed >= 0, "evacuee freeze_speed must be >= 0")
    need(0.0 <= cfg.evacuee.freeze_panic <= 1.0, "evacuee freeze_panic must lie in [0, 1]")
    need(cfg.evacuee.freeze_exponent > 0, "evacuee freeze_exponent must be > 0")
    need(0.0 <= cfg.evacuee.freeze_max <= 1.0, "evacuee freeze_max must lie in [0, 1]")
    need(cfg.evacuee.rescuer_calm >= 0, "evacuee rescuer_calm must be >= 0")
    need(0.0 <= cfg.evacuee.rescuer_pull <= 1.0, "evacuee rescuer_pull must lie in [0, 1]")
    need(cfg.evacuee.rescuer_memory >= 0, "evacuee rescuer_memory must be >= 0")
    need(cfg.llr.guide_fire_margin >= 0, "llr guide_fire_margin must be >= 0")
    need(cfg.hlr.speed >= 0 and cfg.llr.speed >= 1, "speeds must be >= 0 (HLR) and >= 1 (LLR)")
    need(cfg.hlr.fov_radius >= 0 and cfg.llr.fov_radius > 0, "fields of view must be non-negative")
    need(cfg.hlr.action_radius > 0 and cfg.llr.action_radius > 0, "action radii must be > 0")
    need(cfg.llr.capture_radius >= 0, "capture_radius must be >= 0")
