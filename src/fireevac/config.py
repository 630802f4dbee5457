"""Configuration dataclasses: every number a user can change lives here.

Each field's docstring names the section of ``model-spec.md`` (and of the
paper) it comes from.  ``SimConfig.from_kwargs`` turns the ``**config``
keyword arguments of the environment constructors into a validated config and
:func:`build_config` the settings a user writes (``--set fire.p_fire=0.2``, a
YAML file's ``sim`` section); both go through :mod:`fireevac.settings`, which
refuses unknown keys with a message that suggests the closest valid one and
every number outside the :class:`Range` declared for its field (here for the
simulation, next to their classes for the trainer, the evaluation, the
scripted team, the map generator and the renderer).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from fireevac.settings import (  # noqa: F401 (the settings machinery, also importable from here)
    INT64,
    MAX_DISTANCE,
    MAX_SEED,
    MAX_STEPS,
    MAX_WEIGHT,
    ConfigError,
    Range,
    UnknownKeyError,
    allowed_range,
    apply,
    check_numbers,
    check_types,
    declare_ranges,
    keyword_key,
)
from fireevac.world.terrain import TerrainTable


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
class SensingConfig:
    """Imperfect sensing (spec section 9, v3): per rescuer and step, what its camera reports of the
    evacuees.  The defaults are the paper's perfect sensing (every evacuee in view is reported, at
    its true cell, and nothing else).  The reward, the interception and the evaluation clocks
    (first seen, time in view) stay physical: they do not depend on detection (docs/model.md, section 10)."""

    p_detect: float = 1.0
    """Probability that a rescuer detects an evacuee in its field of view on a cell it can see into."""
    smoke_factor: float = 1.0
    """Within ``smoke_radius`` cells of a burning cell the detection probability is multiplied by this."""
    smoke_radius: float = 1.0
    """Euclidean distance, cells, from a burning cell within which smoke lowers detection."""
    p_false_alarm: float = 0.0
    """Probability, per rescuer and step, of one false detection at a uniformly drawn cell of its
    field of view that it can see into and that holds no evacuee; it looks exactly like a true one."""
    position_noise: float = 0.0
    """Standard deviation, cells, of the Gaussian noise on a detected evacuee's reported row and
    column (rounded, clamped to the map, then moved to the nearest cell an evacuee may occupy)."""

    @property
    def perfect(self) -> bool:
        """Whether the cameras are the perfect world's (``smoke_radius`` alone changes nothing)."""
        return self.p_detect == 1 and self.smoke_factor == 1 and self.p_false_alarm == 0 and self.position_noise == 0


EXECUTION_MODES = ("centralized", "decentralized")
"""How the team's policy runs (:attr:`CommsConfig.execution`)."""


@dataclass(frozen=True)
class CommsConfig:
    """Imperfect communication between the rescuers (spec section 9, v3).

    Each rescuer sends every step one message (its position and heading, its field of view, the fire
    it has seen and its detections) to each teammate over a directed link.  Each link is a
    Gilbert-Elliott channel with a good and a bad state: it switches good to bad with ``p_good_bad``
    and bad to good with ``p_bad_good`` each step, and loses a message with ``loss_good`` in the good
    state and ``loss_bad`` in the bad one; a delivered message arrives ``delay`` steps late.

    Mean loss: the channel is bad a share ``p_good_bad / (p_good_bad + p_bad_good)`` of the time
    (its stationary distribution, which the first state of an episode is drawn from), so the mean
    share of lost messages is

        loss_good * p_bad_good / (p_good_bad + p_bad_good) + loss_bad * p_good_bad / (p_good_bad + p_bad_good)

    which is ``loss_bad * p_good_bad / (p_good_bad + p_bad_good)`` for ``loss_good = 0``; the mean
    length of a bad burst is ``1 / p_bad_good`` steps.  For example ``p_good_bad = 0.1``,
    ``p_bad_good = 0.4``, ``loss_bad = 1`` loses 20 % of the messages in bursts of 2.5 steps on
    average.  The defaults are the paper's perfect links."""

    p_good_bad: float = 0.0
    """Probability per step that a link in the good state switches to the bad state."""
    p_bad_good: float = 1.0
    """Probability per step that a link in the bad state switches back to the good state."""
    loss_good: float = 0.0
    """Probability that a message sent in the good state is lost."""
    loss_bad: float = 1.0
    """Probability that a message sent in the bad state is lost."""
    delay: int = 0
    """Steps a delivered message (and a command) takes to arrive."""
    execution: str = "centralized"
    """``"centralized"``: the controller node computes the joint action from its own view and sends
    every other rescuer its part over the same lossy links (a rescuer whose command is lost repeats
    its last one); ``"decentralized"``: the team policy runs once per rescuer on that rescuer's own
    view and each rescuer applies its own part."""
    controller: int | None = None
    """Team index of the node that runs the centralized policy, whose view the joint interfaces
    (Gymnasium, TorchRL, the evaluation) give; None: the team's first HLR (rescuer 0 if it has none)."""

    @property
    def perfect(self) -> bool:
        """Whether every link setting is the perfect world's default (``execution`` and ``controller``
        are not link settings).  A channel set to never lose a message is not ``perfect`` in this
        sense: it runs the per-rescuer views, which then equal the shared observation."""
        return (self.p_good_bad, self.p_bad_good, self.loss_good, self.loss_bad, self.delay) == (0.0, 1.0, 0.0, 1.0, 0)

    @property
    def mean_loss(self) -> float:
        """The mean share of lost messages (class docstring)."""
        switch = self.p_good_bad + self.p_bad_good
        bad = self.p_good_bad / switch if switch > 0 else 0.0
        return self.loss_good * (1.0 - bad) + self.loss_bad * bad


RANDOMIZED_SENSING = ("p_detect", "smoke_factor", "p_false_alarm", "position_noise")
"""The :class:`SensingConfig` fields that :class:`RandomizeConfig` may draw per episode."""
RANDOMIZED_COMMS = ("p_good_bad", "p_bad_good", "loss_good", "loss_bad", "delay")
"""The :class:`CommsConfig` fields that :class:`RandomizeConfig` may draw per episode."""


@dataclass(frozen=True)
class RandomizeConfig:
    """Per-episode randomisation of the section 9 settings (domain randomisation, for training teams
    that cope with imperfect sensing and links; docs/model.md, section 10, "Settings drawn per episode").

    Each field names a setting of ``sensing`` or ``comms`` and holds either nothing (the default:
    every episode uses the fixed setting) or a range ``(lo, hi)``: at each reset every env of a batch
    draws its own value for its episode, uniformly in ``[lo, hi]`` (``delay``: a uniform integer in
    ``lo..hi``), from a stream of its own seeded from the episode seed (``STREAM_RANDOMIZE`` of
    :mod:`fireevac.core.rng`).  The draws of an episode are a fixed count whatever the ranges (one
    uniform per field and one for ``perfect_share``), so the fire, the evacuees, the scenario and
    the sensing and link draws are those of the run without randomisation on the same seed.  With
    every field empty (the default) nothing is drawn and the simulator is the one of the fixed
    settings, bit for bit."""

    p_detect: tuple[float, ...] = ()
    """Range of ``sensing.p_detect`` per episode (empty: the fixed setting)."""
    smoke_factor: tuple[float, ...] = ()
    """Range of ``sensing.smoke_factor`` per episode (empty: the fixed setting)."""
    p_false_alarm: tuple[float, ...] = ()
    """Range of ``sensing.p_false_alarm`` per episode (empty: the fixed setting)."""
    position_noise: tuple[float, ...] = ()
    """Range, cells, of ``sensing.position_noise`` per episode (empty: the fixed setting)."""
    p_good_bad: tuple[float, ...] = ()
    """Range of ``comms.p_good_bad`` per episode (empty: the fixed setting)."""
    p_bad_good: tuple[float, ...] = ()
    """Range of ``comms.p_bad_good`` per episode (empty: the fixed setting)."""
    loss_good: tuple[float, ...] = ()
    """Range of ``comms.loss_good`` per episode (empty: the fixed setting)."""
    loss_bad: tuple[float, ...] = ()
    """Range of ``comms.loss_bad`` per episode (empty: the fixed setting)."""
    delay: tuple[int, ...] = ()
    """Range, steps, of ``comms.delay`` per episode, both ends included (empty: the fixed setting)."""
    perfect_share: float = 0.0
    """Share of the episodes that keep the fixed settings (``sensing`` and ``comms`` as configured,
    the perfect world's by default) instead of drawing; only with at least one range."""

    def __post_init__(self) -> None:
        for name in (*RANDOMIZED_SENSING, *RANDOMIZED_COMMS):
            value = getattr(self, name)
            if isinstance(value, list):
                object.__setattr__(self, name, tuple(value))

    def ranges(self) -> dict[str, tuple]:
        """The fields given a range, by name."""
        return {k: getattr(self, k) for k in (*RANDOMIZED_SENSING, *RANDOMIZED_COMMS) if getattr(self, k)}

    @property
    def active(self) -> bool:
        """Whether any setting is drawn per episode."""
        return bool(self.ranges())

    @property
    def sensing(self) -> bool:
        """Whether a sensing setting is drawn per episode."""
        return any(getattr(self, k) for k in RANDOMIZED_SENSING)

    @property
    def comms(self) -> bool:
        """Whether a link setting is drawn per episode."""
        return any(getattr(self, k) for k in RANDOMIZED_COMMS)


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
    (several may share a cell, even with a ``cell_capacity``).  None: the scenario's
    ``crowd.radius`` if its file gives one, else :data:`CROWD_RADIUS`."""
    safe_zones: tuple[tuple[int, int], ...] = ()
    """Clustered crowd: the set of safe-zone cells ``((row, col), ...)``; each evacuee heads for
    the one with the shortest route from its start (the fire origin burning; ties: the first).
    Empty: the scenario's ``crowd.safe_zones`` if its file gives them, else the distinct safe
    zones of the scenario's pairs."""
    cell_capacity: int = 0
    """Evacuees a cell may hold (0: any number, the paper's model, where agents never block one
    another).  With a capacity, an evacuee whose step would enter a cell that already holds
    ``cell_capacity`` living evacuees not yet safe waits on its cell instead; evacuees move in
    index order within a step, so an earlier one's move is seen by a later one.  A beyond-paper
    extension for the congestion tests (docs/model.md, "Cell capacity")."""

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
    sensing: SensingConfig = field(default_factory=SensingConfig)
    """What the rescuers' cameras report (spec section 9, v3; perfect by default)."""
    comms: CommsConfig = field(default_factory=CommsConfig)
    """The links between the rescuers and how the team's policy runs (spec section 9, v3; perfect by default)."""
    randomize: RandomizeConfig = field(default_factory=RandomizeConfig)
    """Ranges of the ``sensing`` and ``comms`` settings drawn per episode (none by default)."""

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
        """Build a config from keyword arguments, as Python code gives them.

        Accepted keys: a top-level field (``max_steps=50``), a section given as a dict or
        dataclass (``fire={"p_fire": 0.2}``), or ``section__field`` (``fire__p_fire=0.2``), the
        keyword spelling of the key ``fire.p_fire`` (:mod:`fireevac.settings`).  Unknown keys
        raise :class:`ConfigError` with the closest valid one; it is also a ``TypeError`` whose message
        starts as Python's own for an unexpected keyword (``unexpected keyword argument 'frameskip'``),
        which callers that retry without an optional keyword look for.
        """
        items = {keyword_key(k): v for k, v in kwargs.items()}
        try:
            return apply(base if base is not None else cls(), items, text=False, what="configuration key", listing=True)
        except UnknownKeyError as e:
            word = e.key.replace(".", "__") if e.key else "?"
            raise UnknownKeyError(f"unexpected keyword argument {word!r}: {e}", e.key) from None


def build_config(settings: Mapping[str, Any], base: SimConfig | None = None) -> SimConfig:
    """A ``SimConfig`` from settings a user wrote (``--set`` of every command, a YAML file's
    ``sim`` section: ``{"fire.p_fire": "1e3", "rescuers": "hlr,llr"}``), over ``base`` or the
    defaults; every mistake is a :class:`ConfigError` naming the key."""
    cfg = base if base is not None else SimConfig()
    try:
        return apply(cfg, settings, text=True, what="configuration key", listing=True)
    except ConfigError:
        raise
    except (TypeError, ValueError) as exc:  # a section's own check (the terrain table's shape)
        keys = ", ".join(f"{k}={v!r}" for k, v in settings.items())
        raise ConfigError(f"invalid configuration value ({keys}): {exc}") from None


def _validate(cfg: SimConfig) -> None:
    def need(cond: bool, key: str, msg: str) -> None:
        if not cond:
            raise ConfigError(msg, key)

    check_numbers(cfg)  # every number: finite and within its range (declared at the end of this module)
    check_types(cfg)

    need(
        all(k in ("hlr", "llr") for k in cfg.rescuers),
        "rescuers",
        f"rescuers must be 'hlr' or 'llr' (e.g. rescuers=hlr,llr,llr), got {cfg.rescuers}",
    )
    need(len(cfg.rescuers) <= 16, "rescuers", f"at most 16 rescuers, got {len(cfg.rescuers)}")
    cr = cfg.crowd
    need(
        cr.start in CROWD_STARTS,
        "crowd.start",
        f"crowd.start must be one of {', '.join(CROWD_STARTS)}, got {cr.start!r}",
    )
    need(
        len(cr.centre) in (0, 2),
        "crowd.centre",
        f"crowd.centre must be empty or a (row, col) cell, e.g. crowd.centre=[12, 3], got {cr.centre!r}",
    )
    need(
        all(isinstance(z, tuple) and len(z) == 2 for z in cr.safe_zones),
        "crowd.safe_zones",
        f"crowd.safe_zones must be a list of (row, col) cells, e.g. [[0, 24], [24, 0]], got {cr.safe_zones!r}",
    )
    need(
        cfg.comms.execution in EXECUTION_MODES,
        "comms.execution",
        f"comms.execution must be one of {', '.join(EXECUTION_MODES)}, got {cfg.comms.execution!r}",
    )
    need(
        cfg.comms.controller is None or cfg.comms.controller < len(cfg.rescuers),
        "comms.controller",
        f"comms.controller must be the index of a rescuer of the team (0..{len(cfg.rescuers) - 1}) or None, "
        f"got {cfg.comms.controller!r}",
    )
    for name, span in cfg.randomize.ranges().items():
        need(
            len(span) == 2 and span[0] <= span[1],
            f"randomize.{name}",
            f"randomize.{name} must be empty or a range lo,hi with lo <= hi (e.g. randomize.{name}=0,1), got {span!r}",
        )
    need(
        len(cfg.fire.flammability) == 5,
        "fire.flammability",
        "fire.flammability needs 5 values (open, I, II, III, IV)",
    )


# ----------------------------------------------------------------------------
# the allowed values of every number (the walker: fireevac.settings.check_numbers)
# ----------------------------------------------------------------------------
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
        "cell_capacity": Range(0, 64, integer=True),  # 64: the most evacuees an episode has (n_evacuees)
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
declare_ranges(
    SensingConfig,
    {
        "p_detect": Range(0, 1),
        "smoke_factor": Range(0, 1),
        "smoke_radius": Range(0, MAX_DISTANCE),
        "p_false_alarm": Range(0, 1),
        "position_noise": Range(0, MAX_DISTANCE),
    },
)
_COMMS_RANGES = {
    "p_good_bad": Range(0, 1),
    "p_bad_good": Range(0, 1),
    "loss_good": Range(0, 1),
    "loss_bad": Range(0, 1),
    "delay": Range(0, MAX_STEPS, integer=True),
}
declare_ranges(CommsConfig, {**_COMMS_RANGES, "controller": Range(0, 15, integer=True, optional=True)})
declare_ranges(
    RandomizeConfig,
    {
        **{k: allowed_range(SensingConfig, k) for k in RANDOMIZED_SENSING},
        **_COMMS_RANGES,
        "perfect_share": Range(0, 1),
    },
)
