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

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from fireevac.config import MAX_DISTANCE, MAX_SEED, MAX_STEPS, Range, SimConfig, check_numbers, declare_ranges
from fireevac.core.sim import Sim
from fireevac.eval.metrics import episode_records, summarize
from fireevac.eval.results import CellResult, ConditionResult
from fireevac.eval.scenarios import EvalError, effective_radii, env_radius, parse_env, scenario_config
from fireevac.policies.base import TeamPolicy
from fireevac.policies.registry import POLICY_NAMES, check_policy, make_policy, needs_rescuers, policy_label
from fireevac.rollout import Step, rollout
from fireevac.train import loaders
from fireevac.world.maps import CityMap
from fireevac.world.scenario import Scenario

CONDITIONS = ("rational", "panic", "rescue")
"""The three time-to-safety conditions of Q1, in report order."""

loaders.register()  # the trainer's checkpoints ("trained", PATH) load through the registry; no torch until used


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
    """Default position randomisation radius r."""
    sweep_radii: tuple[float, ...] = tuple(float(r) for r in range(11))
    """Radii of the Env-IV sweep (paper: r = 0..10)."""

    def __post_init__(self) -> None:
        check_numbers(self, sep=".")  # the ranges declared below the class (a ConfigError names the key)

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
    t_max: int,
    early_stop: bool,
    progress: ProgressFn | None,
) -> None:
    """Run the episodes ``seeds`` together in ``sim`` and write them into rows ``lo..`` of ``out``."""
    s = sim.state
    hi = lo + len(seeds)
    sim.reset(seeds)
    view, pos = out.in_view[lo:hi], out.evac_pos[lo:hi]
    view[:, 0] = s.in_view[:, 0]
    pos[:, 0] = s.evac_pos[:, 0]
    out.start[lo:hi] = s.evac_pos[:, 0]

    def record(step: Step) -> None:
        view[:, step.index] = s.in_view[:, 0] & step.running
        pos[:, step.index] = s.evac_pos[:, 0]
        if progress is not None and len(step.result.final_index):
            progress(len(step.result.final_index))

    def mission_over(k: int) -> bool:
        """Past T_max with no running episode intercepted within it: the rest is the panic run's."""
        if not early_stop or k < t_max:
            return False
        cap = s.capture_step[:, 0]
        return not (~s.done & (cap >= 1) & (cap <= t_max)).any()

    k = rollout(sim, team, on_step=record, stop=mission_over)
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


def run_condition(
    condition: str,
    config: SimConfig,
    policy: str,
    seeds: Sequence[int] | np.ndarray,
    *,
    t_max: int,
    map: str | Path | CityMap = "default",
    scenario: str | Path | Scenario = "default",
    batch_size: int = 100,
    policy_seed: int = 0,
    progress: ProgressFn | None = None,
) -> ConditionResult:
    """Run ``len(seeds)`` episodes of ``config`` with ``policy``, ``batch_size`` at a time.

    With ``stop_on_capture=False`` (the rescue condition) the batch stops
    stepping once ``t_max`` steps have passed and no running episode was
    intercepted within them (their later steps are the panic run's)."""
    seeds = np.asarray(seeds, dtype=np.uint64)
    E, T = len(seeds), config.max_steps
    if config.n_evacuees != 1:
        raise EvalError(f"the evaluation harness measures one evacuee, got n_evacuees={config.n_evacuees}")
    early_stop = not config.stop_on_capture and config.rescuers != ()
    out = ConditionResult(
        condition=condition, seeds=seeds.copy(), steps=np.zeros(E, np.int64), outcome=np.zeros(E, np.int8),
        mode=np.zeros(E, np.int8), capture_step=np.full(E, -1, np.int64), safe_step=np.full(E, -1, np.int64),
        first_seen=np.full(E, -1, np.int64), hazard_time=np.zeros(E, np.int64), in_view=np.zeros((E, T + 1), bool),
        evac_pos=np.zeros((E, T + 1, 2), np.int16), start=np.zeros((E, 2), np.int64),
        safe_zone=np.zeros((E, 2), np.int64), fire_origin=np.zeros((E, 2), np.int64),
        burning_cells=np.zeros(E, np.int64),
    )  # fmt: skip
    sim: Sim | None = None
    team: TeamPolicy | None = None
    for lo in range(0, E, batch_size):
        hi = min(E, lo + batch_size)
        B = hi - lo
        if sim is None or sim.num_envs != B:
            sim = Sim(B, map=map, scenario=scenario, config=config)
            team = make_policy(policy, sim, seed=policy_seed)
        _run_batch(sim, team, seeds[lo:hi], out, lo, t_max=t_max, early_stop=early_stop, progress=progress)
    return out


def evaluate_cell(
    policy: str,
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
) -> CellResult:
    """Evaluate ``policy`` in environment ``env`` at ``radius``: the three conditions on the
    same seeds (``eval_config.seeds()`` unless ``seeds`` is given), then per-episode records
    and their summary (:mod:`fireevac.eval.metrics`).  ``T_max`` is ``base.max_steps``."""
    ec = eval_config or EvalConfig()
    env = parse_env(env)
    check_policy(policy)
    base = base or SimConfig()
    t_max = base.max_steps
    if ec.horizon < t_max:
        raise EvalError(f"evaluation horizon ({ec.horizon}) must be at least T_max ({t_max})")
    cfg = scenario_config(env, radius, base)
    seeds = ec.seeds() if seeds is None else np.asarray(seeds, dtype=np.uint64)
    if len(seeds) == 0:
        raise EvalError("need at least one episode seed")
    unknown = [c for c in conditions if c not in CONDITIONS]
    if unknown:
        raise EvalError(f"unknown condition {unknown[0]!r}: choose from {', '.join(CONDITIONS)}")
    if policy not in POLICY_NAMES and "rescue" in conditions:  # a checkpoint: fail before any episode runs
        make_policy(policy, Sim(1, map=map, scenario=scenario, config=condition_config("rescue", cfg, ec.horizon)))
    results = {}
    for cond in conditions:
        pol = policy if cond == "rescue" else "none"
        results[cond] = run_condition(
            cond, condition_config(cond, cfg, ec.horizon, policy), pol, seeds, t_max=t_max, map=map,
            scenario=scenario, batch_size=ec.batch_size, policy_seed=ec.policy_seed, progress=progress,
        )  # fmt: skip
    cell = CellResult(policy_label(policy), env, env_radius(env, radius), t_max, ec.horizon, results)
    if set(CONDITIONS) <= set(results):
        cell.records = episode_records(
            results["rational"], results["panic"], results["rescue"], t_max=t_max, horizon=ec.horizon,
            meta={"policy": cell.policy, "env": env, "radius": cell.radius,
                  "pair_radius": cell.pair_radius, "fire_radius": cell.fire_radius},
        )  # fmt: skip
        cell.summary = summarize(cell.records)
    return cell


def relabel(cell: CellResult, env: str, radius: float) -> CellResult:
    """The same results under another name whose randomisation radii are identical (e.g. Env-IV
    at r = 0 is Env-I); refuses a relabel that would change the radii."""
    env = parse_env(env)
    if effective_radii(env, radius) != (cell.pair_radius, cell.fire_radius):
        raise EvalError(f"Env-{env} at r={radius:g} is not the same environment as Env-{cell.env} at r={cell.radius:g}")
    new = replace(cell, env=env, radius=env_radius(env, radius))
    new.records = [
        {**r, "env": env, "radius": new.radius, "pair_radius": new.pair_radius, "fire_radius": new.fire_radius}
        for r in cell.records
    ]
    return new


@dataclass(frozen=True)
class PanicRatio:
    """Calibration of the human model (issue 3, point 6): T_panic / T_rational over episodes."""

    median: float | None
    """Median ratio, a never-safe panic episode counted at the horizon (the reported number)."""
    median_both_safe: float | None
    """Median over the episodes safe in both conditions only (survivors)."""
    n: int
    """Episodes with a rational time to safety (where the ratio is defined)."""
    never_safe_rational: int
    """Episodes the rational evacuee never gets out of within the horizon."""
    never_safe_panic: int
    """Episodes the panicking evacuee never gets out of within the horizon."""
    episodes: int
    """Episodes run."""


def measure_panic_ratio(
    env: str = "I",
    radius: float = 0.0,
    *,
    eval_config: EvalConfig | None = None,
    base: SimConfig | None = None,
    map: str | Path | CityMap = "default",
    scenario: str | Path | Scenario = "default",
) -> PanicRatio:
    """Median of T_panic / T_rational over ``eval_config.episodes`` episodes (rational and panic
    conditions only, no rescuers), defined as in :mod:`fireevac.eval.metrics`."""
    ec = eval_config or EvalConfig()
    base = base or SimConfig()
    cfg = scenario_config(env, radius, base)
    seeds = ec.seeds()
    runs = {
        c: run_condition(
            c,
            condition_config(c, cfg, ec.horizon),
            "none",
            seeds,
            t_max=base.max_steps,
            map=map,
            scenario=scenario,
            batch_size=ec.batch_size,
        )  # fmt: skip
        for c in ("rational", "panic")
    }
    t_rat, t_pan = runs["rational"].safe_step.astype(float), runs["panic"].safe_step.astype(float)
    ok = t_rat > 0
    ratio = np.where(t_pan > 0, t_pan, ec.horizon)[ok] / t_rat[ok]
    both = ok & (t_pan > 0)
    return PanicRatio(
        median=float(np.median(ratio)) if ok.any() else None,
        median_both_safe=float(np.median(t_pan[both] / t_rat[both])) if both.any() else None,
        n=int(ok.sum()),
        never_safe_rational=int((~ok).sum()),
        never_safe_panic=int((t_pan <= 0).sum()),
        episodes=len(seeds),
    )
