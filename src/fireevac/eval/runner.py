"""Batched evaluation runs on explicit seeds, three conditions on common random numbers (spec section 6).

One *cell* of an experiment (a policy in one environment at one radius) runs
the same episode seeds under three conditions:

- ``rational``: no rescuers, panic disabled (gamma held at 0: the shortest path);
- ``panic``: no rescuers, the panic model on;
- ``rescue``: panic on, the rescuer team acting; after an interception the
  evacuee is guided (``stop_on_capture=False``) until it is safe.

Every condition runs to the evaluation horizon (200 steps) so that time to
safety is measured.  The fire and the evacuee's random draws depend only on
the episode seed and the evacuee draws a fixed number of numbers per step
whatever its mode, so the three conditions share the same fire and, until the
interception, the same evacuee (common random numbers).  Episodes run B at a
time in one ``Sim`` with ``auto_reset=False``, stepping until all are done
(:func:`fireevac.rollout.rollout`).

The rescuers' mission is the training episode, ``T_max = 100`` steps: an
interception counts (win) only within it.  An episode not intercepted within
``T_max`` is, by common random numbers, the panic episode, so its rescue-run
values after ``T_max`` are not needed and the rescue run stops once only such
episodes remain (the metrics take them from the panic run).
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from fireevac.config import SimConfig
from fireevac.core.sim import Sim
from fireevac.eval.metrics import (
    LINK_FIELDS,
    Stat,
    crowd_summary,
    episode_records,
    fate,
    link_summary,
    panic_statistics,
    summarize,
)
from fireevac.eval.results import CellResult, ConditionResult
from fireevac.eval.scenarios import (
    RADIUS_ALL,
    EvalError,
    check_radius,
    effective_radii,
    env_radius,
    format_radius,
    parse_env,
    radius_value,
    scenario_config,
)
from fireevac.policies.base import TeamPolicy, for_execution
from fireevac.policies.registry import POLICY_NAMES, check_policy, make_policy, needs_rescuers, policy_label
from fireevac.rollout import Step, rollout
from fireevac.settings import MAX_DISTANCE, MAX_SEED, MAX_STEPS, Range, check_numbers, declare_ranges
from fireevac.world.maps import CityMap, load_map
from fireevac.world.scenario import Scenario

CONDITIONS = ("rational", "panic", "rescue")
"""The three time-to-safety conditions of Q1, in report order."""


def _all_as_inf(radius: object) -> object:
    """``"all"`` (any case) as :data:`RADIUS_ALL`; anything else as it is (the ranges check it)."""
    return RADIUS_ALL if isinstance(radius, str) and radius.strip().lower() == "all" else radius


@dataclass(frozen=True)
class EvalConfig:
    """Numbers of the evaluation protocol (spec section 6)."""

    episodes: int = 100
    """Episodes per cell (N)."""
    horizon: int = 200
    """Evaluation horizon: steps an episode may run to measure time to safety."""
    batch_size: int = 100
    """Episodes simulated at once in one batched Sim."""
    seed: int = 0
    """First episode seed; a cell runs seeds ``seed .. seed + episodes - 1``."""
    policy_seed: int = 0
    """Seed of the policy's own randomness (scripted particles, random actions)."""
    radius: float = 5.0
    """Default position randomisation radius r (Table I)."""
    sweep_radii: tuple[float, ...] = (*(float(r) for r in range(11)), RADIUS_ALL)
    """Radii of the Env-IV sweep: the paper's r = 0..10, then r = all (spec section 6, v2:
    :data:`~fireevac.eval.scenarios.RADIUS_ALL`, the whole map)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "radius", _all_as_inf(self.radius))
        object.__setattr__(self, "sweep_radii", tuple(_all_as_inf(r) for r in self.sweep_radii))
        # every number within its declared range (a ConfigError names the key); r = all stands in
        # the radii as RADIUS_ALL (infinite), checked apart from the finite ones
        finite = {
            "radius": 0.0 if self.radius == RADIUS_ALL else self.radius,
            "sweep_radii": tuple(0.0 if r == RADIUS_ALL else r for r in self.sweep_radii),
        }
        check_numbers(replace(self, **finite) if RADIUS_ALL in (self.radius, *self.sweep_radii)
                      else self, sep=".")  # fmt: skip

    def seeds(self) -> np.ndarray:
        """The episode seeds of one cell."""
        return np.arange(self.seed, self.seed + self.episodes, dtype=np.uint64)


declare_ranges(
    EvalConfig,
    {
        "episodes": Range(1, MAX_STEPS, integer=True),
        "horizon": Range(1, MAX_STEPS, integer=True),
        "batch_size": Range(1, 65536, integer=True),
        "seed": Range(0, MAX_SEED, integer=True),
        "policy_seed": Range(0, MAX_SEED, integer=True),
        "radius": Range(0, MAX_DISTANCE),
        "sweep_radii": Range(0, MAX_DISTANCE),
    },
)


ProgressFn = Callable[[int], None]
"""Called with the number of episodes that just finished."""
PolicyMaker = Callable[[Sim], TeamPolicy]
"""Builds a team for a ``Sim``: a policy held in memory (e.g. a trainer's network) in place of a spec."""
POLICY_FREE = ("rational", "panic")
"""The conditions without rescuers: their results depend on the simulation config and the seeds only."""


def condition_config(condition: str, base: SimConfig, horizon: int, policy: str = "scripted") -> SimConfig:
    """The ``SimConfig`` of a condition: no rescuers and panic off/on for rational/panic; the
    team (or none, for ``policy="none"``) with guided continuation for rescue."""
    # the observed time stays on the training scale t / T_max over the longer horizon
    common = {"max_steps": horizon, "obs_time_horizon": base.obs_time_horizon or base.max_steps}
    if condition == "rational":
        return SimConfig.from_kwargs(base, rescuers=(), evacuee__panic_enabled=False, **common)
    if condition == "panic":
        return SimConfig.from_kwargs(base, rescuers=(), evacuee__panic_enabled=True, **common)
    if condition == "rescue":
        kw = {} if needs_rescuers(policy) else {"rescuers": ()}
        return SimConfig.from_kwargs(base, stop_on_capture=False, evacuee__panic_enabled=True, **common, **kw)
    raise EvalError(f"unknown condition {condition!r}: choose one of {', '.join(CONDITIONS)}")


def _run_batch(
    sim: Sim,
    team: TeamPolicy,
    seeds: np.ndarray,
    out: ConditionResult,
    lo: int,
    *,
    progress: ProgressFn | None,
    record_seeds: Collection[int] = (),
    record_meta: dict | None = None,
) -> None:
    """Run the episodes ``seeds`` together in ``sim`` and write them into rows ``lo..`` of ``out``;
    the episodes whose seed is in ``record_seeds`` are recorded as replays into ``out.replays``."""
    from fireevac.render.replay import RecordingTeam, ReplayRecorder

    s = sim.state
    hi = lo + len(seeds)
    sim.reset(seeds)
    view, pos = out.in_view[lo:hi], out.evac_pos[lo:hi]
    view[:, 0] = s.in_view[:, 0]
    pos[:, 0] = s.evac_pos[:, 0]
    view_all = out.per_evacuee["in_view"][lo:hi]
    view_all[:, 0] = s.in_view
    out.start[lo:hi] = s.evac_pos[:, 0]
    out.per_evacuee["start"][lo:hi] = s.evac_pos
    wanted = {int(v) for v in record_seeds}
    recorders = {int(seed): ReplayRecorder(sim, b, meta=record_meta) for b, seed in enumerate(seeds)
                 if int(seed) in wanted}  # fmt: skip
    for rec in recorders.values():
        rec.start()
    acting = RecordingTeam(team, list(recorders.values())) if recorders else team

    def record(step: Step) -> None:
        view[:, step.index] = s.in_view[:, 0] & step.running
        view_all[:, step.index] = s.in_view & step.running[:, None]
        pos[:, step.index] = s.evac_pos[:, 0]
        for rec in recorders.values():
            rec.after_step(step)
        if progress is not None and len(step.result.final_index):
            progress(len(step.result.final_index))

    k = rollout(sim, acting, on_step=record)
    stats = sim.channel_stats()
    if stats is not None:
        for name in LINK_FIELDS:
            if name not in out.links:
                out.links[name] = np.full(len(out), np.nan)
            out.links[name][lo:hi] = stats[name]
    out.replays.update({seed: rec.to_dict() for seed, rec in recorders.items()})
    pos[:, k + 1 :] = pos[:, k : k + 1]
    if progress is not None and not s.done.all():
        progress(int((~s.done).sum()))
    info = sim.info()
    out.steps[lo:hi] = info["t"]
    out.outcome[lo:hi] = info["outcome"]
    out.mode[lo:hi] = info["mode"][:, 0]
    out.capture_step[lo:hi] = info["capture_step"][:, 0]
    out.safe_step[lo:hi] = info["safe_step"][:, 0]
    out.first_seen[lo:hi] = info["first_seen"][:, 0]
    out.hazard_time[lo:hi] = info["hazard_time"][:, 0]
    out.safe_zone[lo:hi] = info["safe_zone"][:, 0]
    out.fire_origin[lo:hi] = info["fire_origin"]
    out.burning_cells[lo:hi] = info["burning_cells"]
    per = out.per_evacuee
    for name in ("capture_step", "safe_step", "mode", "first_seen", "hazard_time", "safe_zone"):
        per[name][lo:hi] = info[name]


def run_condition(
    condition: str,
    config: SimConfig,
    policy: str | PolicyMaker,
    seeds: Sequence[int] | np.ndarray,
    *,
    map: str | Path | CityMap = "default",
    scenario: str | Path | Scenario = "default",
    batch_size: int = 100,
    policy_seed: int = 0,
    progress: ProgressFn | None = None,
    record_seeds: Collection[int] = (),
    record_meta: dict | None = None,
) -> ConditionResult:
    """Run ``len(seeds)`` episodes of ``config`` with ``policy``, ``batch_size`` at a time.

    Every episode runs until it ends or reaches the horizon ``config.max_steps``: in the rescue
    condition the team acts throughout, since the evacuee of the v2 model reacts to the rescuers it
    sees (spec section 3) and an episode not intercepted within ``t_max`` is no longer the panic
    run's.  The records decide what counts as a win (an interception within T_max).  The episodes
    whose seed is in ``record_seeds`` are recorded, as they run in their batch, into
    ``replays`` (with ``record_meta`` in each replay's ``episode`` section).  ``policy`` is a
    ``make_policy`` spec or a :data:`PolicyMaker`."""
    seeds = np.asarray(seeds, dtype=np.uint64)
    E, T = len(seeds), config.max_steps
    out = ConditionResult(
        condition=condition, seeds=seeds.copy(), steps=np.zeros(E, np.int64), outcome=np.zeros(E, np.int8),
        mode=np.zeros(E, np.int8), capture_step=np.full(E, -1, np.int64), safe_step=np.full(E, -1, np.int64),
        first_seen=np.full(E, -1, np.int64), hazard_time=np.zeros(E, np.int64), in_view=np.zeros((E, T + 1), bool),
        evac_pos=np.zeros((E, T + 1, 2), np.int16), start=np.zeros((E, 2), np.int64),
        safe_zone=np.zeros((E, 2), np.int64), fire_origin=np.zeros((E, 2), np.int64),
        burning_cells=np.zeros(E, np.int64),
    )  # fmt: skip
    N = config.n_evacuees
    out.per_evacuee = {
        "capture_step": np.full((E, N), -1, np.int64), "safe_step": np.full((E, N), -1, np.int64),
        "mode": np.zeros((E, N), np.int8), "first_seen": np.full((E, N), -1, np.int64),
        "hazard_time": np.zeros((E, N), np.int64), "start": np.zeros((E, N, 2), np.int64),
        "safe_zone": np.zeros((E, N, 2), np.int64), "in_view": np.zeros((E, T + 1, N), bool),
    }  # fmt: skip
    sim: Sim | None = None
    team: TeamPolicy | None = None
    for lo in range(0, E, batch_size):
        hi = min(E, lo + batch_size)
        B = hi - lo
        if sim is None or sim.num_envs != B:
            sim = Sim(B, map=map, scenario=scenario, config=config)
            if callable(policy):
                team = for_execution(sim, lambda s=sim: policy(s))
            else:
                team = make_policy(policy, sim, seed=policy_seed)
        _run_batch(sim, team, seeds[lo:hi], out, lo, progress=progress, record_seeds=record_seeds,
                   record_meta=record_meta)  # fmt: skip
    return out


def evaluate_cell(
    policy: str | PolicyMaker,
    env: str,
    radius: float,
    *,
    eval_config: EvalConfig | None = None,
    seeds: Sequence[int] | np.ndarray | None = None,
    base: SimConfig | None = None,
    map: str | Path | CityMap = "default",
    scenario: str | Path | Scenario = "default",
    conditions: Sequence[str] = CONDITIONS,
    progress: ProgressFn | None = None,
    record_seeds: Collection[int] = (),
    label: str = "trained",
    baselines: Mapping[str, ConditionResult] | None = None,
) -> CellResult:
    """Evaluate ``policy`` in environment ``env`` at ``radius``: the three conditions on the
    same seeds (``eval_config.seeds()`` unless ``seeds`` is given), then per-episode records
    and their summary (:mod:`fireevac.eval.metrics`).  ``T_max`` is ``base.max_steps``.  The
    rescue-condition episodes whose seed is in ``record_seeds`` are recorded as replays
    (``cell.results["rescue"].replays``).

    ``policy`` is a ``make_policy`` spec, or a :data:`PolicyMaker` reported under ``label``.
    ``baselines`` holds results of the :data:`POLICY_FREE` conditions already run for this cell
    (:func:`policy_free_conditions` with the same arguments): they are used, not run again."""
    ec = eval_config or EvalConfig()
    env = parse_env(env)
    spec = policy if isinstance(policy, str) else None
    if spec is not None:
        check_policy(spec)
    name = policy_label(spec) if spec is not None else label
    base = base or SimConfig()
    t_max = base.max_steps
    if ec.horizon < t_max:
        raise EvalError(f"evaluation horizon ({ec.horizon}) must be at least T_max ({t_max})")
    cfg = scenario_config(env, radius, base, _map_shape(map, env, radius))
    seeds = _cell_seeds(ec, seeds)
    unknown = [c for c in conditions if c not in CONDITIONS]
    if unknown:
        raise EvalError(f"unknown condition {unknown[0]!r}: choose from {', '.join(CONDITIONS)}")
    if spec is not None and spec not in POLICY_NAMES and "rescue" in conditions:  # fail before any episode runs
        make_policy(spec, Sim(1, map=map, scenario=scenario, config=condition_config("rescue", cfg, ec.horizon)))
    missing = sorted({int(v) for v in record_seeds} - {int(v) for v in seeds})
    if missing:
        raise EvalError(f"cannot record episode seed {missing[0]}: this evaluation runs seeds {int(seeds[0])}.."
                        f"{int(seeds[-1])}")  # fmt: skip
    meta = {"command": "evaluate", "policy": name, "env": env, "radius": radius_value(
        env_radius(env, radius)), "condition": "rescue", "until_safe": True}  # fmt: skip
    given = dict(baselines or {})
    results = {}
    for cond in conditions:
        if cond in given and cond in POLICY_FREE:
            if not np.array_equal(given[cond].seeds, seeds):
                raise EvalError(f"the given {cond} condition was run on other seeds than this evaluation's")
            results[cond] = given[cond]
            continue
        pol = policy if cond == "rescue" else "none"
        rec = record_seeds if cond == "rescue" else ()
        results[cond] = run_condition(
            cond, condition_config(cond, cfg, ec.horizon, spec or name), pol, seeds, map=map,
            scenario=scenario, batch_size=ec.batch_size, policy_seed=ec.policy_seed, progress=progress,
            record_seeds=rec, record_meta=meta,
        )  # fmt: skip
    cell = CellResult(name, env, env_radius(env, radius), t_max, ec.horizon, results)
    if set(CONDITIONS) <= set(results):
        cell.records = episode_records(
            results["rational"], results["panic"], results["rescue"], t_max=t_max,
            meta={"policy": cell.policy, "env": env, "radius": cell.radius,
                  "pair_radius": cell.pair_radius, "fire_radius": cell.fire_radius},
        )  # fmt: skip
        cell.summary = summarize(cell.records)
    if "rescue" in results:
        cell.crowd = crowd_summary(results["rescue"], t_max=t_max)
        cell.links = link_summary(results["rescue"])
    return cell


def policy_free_conditions(
    env: str,
    radius: float,
    *,
    eval_config: EvalConfig | None = None,
    seeds: Sequence[int] | np.ndarray | None = None,
    base: SimConfig | None = None,
    map: str | Path | CityMap = "default",
    scenario: str | Path | Scenario = "default",
    progress: ProgressFn | None = None,
) -> dict[str, ConditionResult]:
    """The :data:`POLICY_FREE` conditions (no rescuers) of a cell, as :func:`evaluate_cell` runs them: the
    same for every policy, so a caller evaluating many policies on one cell runs them once and passes
    them as ``evaluate_cell``'s ``baselines``."""
    ec = eval_config or EvalConfig()
    env = parse_env(env)
    cfg = scenario_config(env, radius, base or SimConfig(), _map_shape(map, env, radius))
    seeds = _cell_seeds(ec, seeds)
    return {
        c: run_condition(c, condition_config(c, cfg, ec.horizon), "none", seeds, map=map, scenario=scenario,
                         batch_size=ec.batch_size, policy_seed=ec.policy_seed, progress=progress)
        for c in POLICY_FREE
    }  # fmt: skip


def _cell_seeds(ec: EvalConfig, seeds: Sequence[int] | np.ndarray | None) -> np.ndarray:
    """The episode seeds of a cell: ``seeds`` if given, else ``ec.seeds()``; refuses none."""
    seeds = ec.seeds() if seeds is None else np.asarray(seeds, dtype=np.uint64)
    if len(seeds) == 0:
        raise EvalError("need at least one episode seed")
    return seeds


def _map_shape(map: str | Path | CityMap, env: str, radius: float | str) -> tuple[int, int] | None:
    """The map's shape where ``r = all`` needs it (loading the map only then), else None."""
    if RADIUS_ALL not in effective_radii(env, radius):
        return None
    return (map if isinstance(map, CityMap) else load_map(map)).shape


def relabel(cell: CellResult, env: str, radius: float) -> CellResult:
    """The same results under another name whose randomisation radii are identical (e.g. Env-IV
    at r = 0 is Env-I); refuses a relabel that would change the radii."""
    env = parse_env(env)
    if effective_radii(env, radius) != (cell.pair_radius, cell.fire_radius):
        raise EvalError(
            f"Env-{env} at r={format_radius(check_radius(radius))} is not the same environment as Env-{cell.env} "
            f"at r={format_radius(cell.radius)}"
        )
    new = replace(cell, env=env, radius=env_radius(env, radius))
    new.records = [
        {**r, "env": env, "radius": radius_value(new.radius), "pair_radius": radius_value(new.pair_radius),
         "fire_radius": radius_value(new.fire_radius)}
        for r in cell.records
    ]  # fmt: skip
    return new


@dataclass(frozen=True)
class PanicRatio:
    """Calibration statistics of the human model (spec section 3 v2): Q1 as the
    paper measures it, and what a slower evacuee costs in lives.  Shares are fractions of
    :attr:`episodes`; definitions in :mod:`fireevac.eval.metrics`."""

    panic_ratio: Stat
    """mean(T_panic) / mean(T_rational) over the episodes where both reach safety (n: their number),
    se by the delta method (:func:`fireevac.eval.metrics.ratio_of_means`).  Target 1.7 to 2.1."""
    panic_ratio_median: float | None
    """Median of the per-episode ratios over the same episodes (beside the ratio, never instead)."""
    t_rational: Stat
    """Mean rational time to safety over the episodes where both reach safety."""
    t_panic: Stat
    """Mean panic time to safety over the same episodes."""
    panic_never_safe: Stat
    """Share of episodes in which the panicking evacuee does not reach safety within the horizon."""
    panic_casualty: Stat
    """Share of episodes in which the panicking evacuee dies (part of ``panic_never_safe``)."""
    panic_stranded: Stat
    """Share neither safe nor dead at the horizon: ``panic_never_safe - panic_casualty`` (target < 5 %)."""
    rational_never_safe: Stat
    """Share of episodes in which the rational evacuee does not reach safety."""
    rational_casualty: Stat
    """Share of episodes in which the rational evacuee dies."""
    episodes: int
    """Episodes run."""

    def to_dict(self) -> dict:
        """Every field, statistics as ``{"mean", "se", "n"}`` (for JSON)."""
        return {k: (v.to_dict() if isinstance(v, Stat) else v) for k, v in self.__dict__.items()}


def panic_records(rational: ConditionResult, panic: ConditionResult) -> list[dict]:
    """Per episode: ``seed``, ``t_rational``, ``t_panic`` (None where never safe), ``fate_rational``,
    ``fate_panic``, as in :func:`fireevac.eval.metrics.episode_records`."""
    if not np.array_equal(rational.seeds, panic.seeds):
        raise EvalError("the rational and panic conditions were not run on the same seeds")
    rows = []
    for i in range(len(rational)):
        row = {"seed": int(rational.seeds[i])}
        for name, res in (("rational", rational), ("panic", panic)):
            t = int(res.safe_step[i])
            row[f"t_{name}"] = t if t > 0 else None
            row[f"fate_{name}"] = fate(t, int(res.mode[i]))
        rows.append(row)
    return rows


def measure_panic_ratio(
    env: str = "I",
    radius: float = 0.0,
    *,
    eval_config: EvalConfig | None = None,
    base: SimConfig | None = None,
    map: str | Path | CityMap = "default",
    scenario: str | Path | Scenario = "default",
) -> PanicRatio:
    """Q1 statistics over ``eval_config.episodes`` episodes of the rational and panic conditions
    (no rescuers) on common random numbers: :class:`PanicRatio`."""
    ec = eval_config or EvalConfig()
    runs = policy_free_conditions(env, radius, eval_config=ec, base=base, map=map, scenario=scenario)
    st = panic_statistics(panic_records(runs["rational"], runs["panic"]))
    return PanicRatio(
        panic_ratio=st["panic_ratio"],
        panic_ratio_median=st["panic_ratio_median"],
        t_rational=st["t_rational_both"],
        t_panic=st["t_panic_both"],
        panic_never_safe=st["panic_never_safe"],
        panic_casualty=st["panic_casualty"],
        panic_stranded=st["panic_stranded"],
        rational_never_safe=st["rational_never_safe"],
        rational_casualty=st["rational_casualty"],
        episodes=len(runs["rational"]),
    )
