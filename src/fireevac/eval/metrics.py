"""Metrics of spec section 6 (paper Section V), per episode and as mean +- standard error.

Per-episode records come from the three conditions of one cell run on the same
seeds (:mod:`fireevac.eval.runner`).  Definitions (``T_max`` = 100, the training
episode; ``H`` = 200, the evaluation horizon):

- ``intercepted`` (win): the LLR intercepts the evacuee at a step <= T_max.
- ``capture_time``: that step; defined on intercepted episodes.
- ``T_end``: end of the training episode: the capture step if intercepted, else
  the step the episode ended (safe alone or casualty), at most T_max.
- ``first_seen``: the first observation t (t = 0 is the reset) with the evacuee
  in either rescuer's field of view, if t <= T_end; defined on episodes where the
  evacuee is seen by then.
- ``fov_time``: share of the steps 1..T_end after which the evacuee was in
  either field of view; defined on the same episodes as ``first_seen``.
- ``t_rational``, ``t_panic``, ``t_rescue``: step at which the evacuee reaches
  the safe zone in each condition; undefined (never safe) if it becomes a
  casualty or is still out at H.  An episode not intercepted within T_max is,
  by common random numbers, the panic episode: its rescue values are the panic
  run's.  Time-to-safety means are over the episodes safe in that condition;
  never-safe episodes are counted separately.
- ``panic_ratio``: ``t_panic / t_rational``, a never-safe panic time counted as H
  (so the ratio is a lower bound and ranks above the episodes that got out);
  undefined if the rational evacuee is never safe.
- ``percent_improvement``: ``(t_panic - t_rescue) / (t_panic - t_rational)`` on
  intercepted episodes, never-safe panic or rescue times counted as H;
  undefined if not intercepted, if the rational evacuee is never safe, or if
  ``t_panic <= t_rational`` (panic cost no time: nothing to improve on).
- ``casualty`` and ``hazard_time`` (steps within distance 2 of fire, over the
  whole evaluation episode) in each condition.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from fireevac.core.outcome import CASUALTY, OUTCOME_NAMES, outcome_code
from fireevac.eval.results import ConditionResult
from fireevac.eval.scenarios import EvalError

STAT_METRICS = (
    "win_rate",
    "capture_time",
    "first_seen",
    "fov_time",
    "time_to_safety_rational",
    "time_to_safety_panic",
    "time_to_safety_rescue",
    "percent_improvement",
    "casualty_rate",
    "hazard_time",
)
"""Metrics reported as mean +- standard error, in the order of ``evaluate --json``."""

_STAT_COLUMNS = {
    "win_rate": "intercepted",
    "capture_time": "capture_time",
    "first_seen": "first_seen",
    "fov_time": "fov_time",
    "time_to_safety_rational": "t_rational",
    "time_to_safety_panic": "t_panic",
    "time_to_safety_rescue": "t_rescue",
    "percent_improvement": "percent_improvement",
    "casualty_rate": "casualty_rescue",
    "hazard_time": "hazard_rescue",
}
"""Record column each summary metric averages (over the rows where it is not None)."""

RECORD_COLUMNS = (
    "policy", "env", "radius", "pair_radius", "fire_radius", "seed", "outcome",
    "intercepted", "capture_time", "first_seen", "seen", "episode_steps", "fov_steps", "fov_time",
    "fate_rational", "fate_panic", "fate_rescue", "t_rational", "t_panic", "t_rescue",
    "casualty_rational", "casualty_panic", "casualty_rescue",
    "hazard_rational", "hazard_panic", "hazard_rescue", "panic_ratio", "percent_improvement",
    "start_row", "start_col", "safe_row", "safe_col", "fire_row", "fire_col",
)  # fmt: skip
"""Columns of the per-episode table, one row per episode."""


@dataclass(frozen=True)
class Stat:
    """Mean, standard error (sample std, ddof=1, over sqrt(n)) and the number of episodes it is defined on."""

    mean: float | None
    se: float | None
    n: int

    def to_dict(self) -> dict[str, float | int | None]:
        """``{"mean", "se", "n"}`` for JSON (``None`` where undefined)."""
        return {"mean": self.mean, "se": self.se, "n": self.n}


def mean_se(values: Iterable[float | int | bool | None]) -> Stat:
    """Mean +- standard error over the values that are not None (mean None if there are none,
    se None if fewer than two)."""
    x = np.array([float(v) for v in values if v is not None], dtype=np.float64)
    n = len(x)
    if n == 0:
        return Stat(None, None, 0)
    se = float(x.std(ddof=1) / math.sqrt(n)) if n > 1 else None
    return Stat(float(x.mean()), se, n)


def fate(safe_step: int, mode: int) -> str:
    """``safe``, ``casualty`` or ``not_safe`` from the core's ``safe_step`` and final mode."""
    if safe_step > 0:
        return "safe"
    return "casualty" if mode == CASUALTY else "not_safe"


def _check_aligned(results: Sequence[ConditionResult]) -> None:
    first = results[0]
    for r in results[1:]:
        if len(r) != len(first) or not np.array_equal(r.seeds, first.seeds):
            raise EvalError(
                f"conditions {first.condition!r} and {r.condition!r} were not run on the same seeds "
                "(common random numbers need identical episode seeds)"
            )


def _opt(v: int) -> int | None:
    return int(v) if v > 0 else None


def episode_records(
    rational: ConditionResult,
    panic: ConditionResult,
    rescue: ConditionResult,
    *,
    t_max: int,
    horizon: int,
    meta: dict[str, Any] | None = None,
) -> list[dict[str, Any]]:
    """One record per episode (columns :data:`RECORD_COLUMNS`) from the three conditions run
    on the same seeds; ``meta`` fills the leading columns (policy, env, radii)."""
    _check_aligned([rational, panic, rescue])
    meta = meta or {}
    rows = []
    for i in range(len(rescue)):
        cap = int(rescue.capture_step[i])
        intercepted = 1 <= cap <= t_max
        t_end = cap if intercepted else min(int(rescue.steps[i]), t_max)
        first = int(rescue.first_seen[i])
        seen = 0 <= first <= t_end
        fov_steps = int(rescue.in_view[i, 1 : t_end + 1].sum())
        safe_alone = 1 <= int(rescue.safe_step[i]) <= t_max
        # what happened within the mission: it ends at the interception
        died = rescue.mode[i] == CASUALTY and rescue.steps[i] <= t_max and not intercepted
        outcome = OUTCOME_NAMES[outcome_code(died, intercepted, safe_alone, True)]
        res = rescue if intercepted else panic
        f_rat = fate(int(rational.safe_step[i]), int(rational.mode[i]))
        f_pan = fate(int(panic.safe_step[i]), int(panic.mode[i]))
        f_res = fate(int(res.safe_step[i]), int(res.mode[i]))
        t_rat, t_pan, t_res = _opt(rational.safe_step[i]), _opt(panic.safe_step[i]), _opt(res.safe_step[i])
        ratio = improvement = None
        if t_rat is not None:
            tp = t_pan if t_pan is not None else horizon
            ratio = tp / t_rat
            if intercepted and tp > t_rat:
                tr = t_res if t_res is not None else horizon
                improvement = (tp - tr) / (tp - t_rat)
        row = {
            "policy": meta.get("policy"), "env": meta.get("env"), "radius": meta.get("radius"),
            "pair_radius": meta.get("pair_radius"), "fire_radius": meta.get("fire_radius"),
            "seed": int(rescue.seeds[i]), "outcome": outcome,
            "intercepted": int(intercepted), "capture_time": cap if intercepted else None,
            "first_seen": first if seen else None, "seen": int(seen), "episode_steps": t_end,
            "fov_steps": fov_steps, "fov_time": fov_steps / t_end if seen else None,
            "fate_rational": f_rat, "fate_panic": f_pan, "fate_rescue": f_res,
            "t_rational": t_rat, "t_panic": t_pan, "t_rescue": t_res,
            "casualty_rational": int(f_rat == "casualty"), "casualty_panic": int(f_pan == "casualty"),
            "casualty_rescue": int(f_res == "casualty"),
            "hazard_rational": int(rational.hazard_time[i]), "hazard_panic": int(panic.hazard_time[i]),
            "hazard_rescue": int(res.hazard_time[i]),
            "panic_ratio": ratio, "percent_improvement": improvement,
        }  # fmt: skip
        for name, arr in (("start", rescue.start), ("safe", rescue.safe_zone), ("fire", rescue.fire_origin)):
            row[f"{name}_row"] = int(arr[i, 0]) if arr is not None else None
            row[f"{name}_col"] = int(arr[i, 1]) if arr is not None else None
        rows.append(row)
    return rows


def summarize(records: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Summary of per-episode records: each of :data:`STAT_METRICS` as a :class:`Stat`, plus
    ``panic_ratio_median`` (and its ``panic_ratio_n``), ``percent_improvement_median`` (robust to
    the rare episodes where T_panic - T_rational is tiny), never-safe and casualty counts per
    condition and ``episodes``."""
    out: dict[str, Any] = {m: mean_se(r[col] for r in records) for m, col in _STAT_COLUMNS.items()}
    ratios = [r["panic_ratio"] for r in records if r["panic_ratio"] is not None]
    out["panic_ratio_median"] = float(np.median(ratios)) if ratios else None
    out["panic_ratio_n"] = len(ratios)
    pis = [r["percent_improvement"] for r in records if r["percent_improvement"] is not None]
    out["percent_improvement_median"] = float(np.median(pis)) if pis else None
    for cond in ("rational", "panic", "rescue"):
        out[f"never_safe_{cond}"] = sum(r[f"fate_{cond}"] != "safe" for r in records)
        out[f"casualties_{cond}"] = sum(r[f"fate_{cond}"] == "casualty" for r in records)
    out["episodes"] = len(records)
    return out


def json_summary(summary: dict[str, Any], *, policy: str, env: str, radius: float, episodes: int, seed: int) -> dict:
    """The ``evaluate --json`` object: exactly policy, env, radius, episodes, seed, every metric of
    :data:`STAT_METRICS` as ``{"mean", "se", "n"}``, and ``panic_ratio_median``."""
    obj: dict[str, Any] = {"policy": policy, "env": env, "radius": radius, "episodes": episodes, "seed": seed}
    for m in STAT_METRICS:
        obj[m] = summary[m].to_dict()
    obj["panic_ratio_median"] = summary["panic_ratio_median"]
    return obj


def format_stat(stat: Stat, scale: float = 1.0, digits: int = 2) -> str:
    """``"71.00 ± 4.56"`` (values times ``scale``), ``"-"`` where undefined."""
    if stat.mean is None:
        return "-"
    se = "-" if stat.se is None else f"{stat.se * scale:.{digits}f}"
    return f"{stat.mean * scale:.{digits}f} ± {se}"


TABLE_I = (
    ("win_rate", "Win rate (%)", 100.0),
    ("capture_time", "Capture time", 1.0),
    ("first_seen", "First seen", 1.0),
    ("fov_time", "FOV time (%)", 100.0),
)
"""Table I columns: metric, header, scale."""
