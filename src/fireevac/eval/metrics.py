"""Metrics of spec section 6 (version 2; paper Section V), per episode and as mean +- standard error.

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
  casualty or is still out at H.  The rescue values are the rescue run's in
  every episode: the team acts up to H, and the v2 evacuee reacts to the
  rescuers it sees before any interception, so an episode not intercepted
  within T_max is not the panic episode (it was, by common random numbers,
  under the v1 model).  An interception after T_max is not a win, but the
  guidance that follows counts in ``t_rescue``.  Time-to-safety means are over the episodes safe in that condition;
  never-safe episodes are counted separately.
- ``panic_ratio`` (Q1, v2): the ratio of *mean* times, ``mean(t_panic) /
  mean(t_rational)``, over the episodes in which both the rational and the
  panicking evacuee reach safety (n = their number); its standard error is the
  delta method's for a ratio of paired means, see :func:`ratio_of_means`.  The
  per-episode column ``panic_ratio`` is ``t_panic / t_rational`` on those same
  episodes; ``panic_ratio_median`` is its median, reported beside the ratio of
  means, never instead of it.
- ``panic_never_safe``: share of all episodes in which the panicking evacuee
  (panic condition) does not reach safety within H; within it
  ``panic_casualty``, those that die; the rest are neither safe nor dead at H.
  ``rational_casualty``, ``rescue_casualty``: the casualty shares of the other
  two conditions (all episodes).
- ``percent_improvement`` (v2): ``(t_panic - t_rescue) / (t_panic - t_rational)``
  on intercepted episodes in which the evacuee reaches safety in all three
  conditions; undefined otherwise, and if ``t_panic <= t_rational`` (panic cost
  no time: nothing to improve on).  ``percent_improvement_median`` beside it.
- ``guided_never_safe``, ``guided_casualty``, ``guided_harm``: over intercepted
  episodes, the share whose guided evacuee never reaches safety within H, the
  share that dies while guided, and, within the latter, the share that dies
  guided although the same episode's panicking evacuee without rescuers does
  not die (the harm a guide does).
- ``hazard_time`` (steps within distance 2 of fire, over the whole evaluation
  episode) in each condition; the summary's is the rescue condition's.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from fireevac.core.outcome import CASUALTY, OUTCOME_NAMES, outcome_code
from fireevac.eval.results import ConditionResult
from fireevac.eval.scenarios import EvalError, check_radius, radius_value

STAT_METRICS = (
    "win_rate",
    "capture_time",
    "first_seen",
    "fov_time",
    "time_to_safety_rational",
    "time_to_safety_panic",
    "time_to_safety_rescue",
    "panic_ratio",
    "panic_never_safe",
    "rational_casualty",
    "panic_casualty",
    "rescue_casualty",
    "percent_improvement",
    "guided_never_safe",
    "guided_casualty",
    "guided_harm",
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
    "rescue_casualty": "casualty_rescue",
    "percent_improvement": "percent_improvement",
    "guided_never_safe": "guided_never_safe",
    "guided_casualty": "guided_casualty",
    "guided_harm": "guided_harm",
    "hazard_time": "hazard_rescue",
}
"""Record column each summary metric averages (over the rows where it is not None); the Q1 metrics
(``panic_ratio``, a ratio of two means, and the panic and rational shares) come from
:func:`panic_statistics`."""

RECORD_COLUMNS = (
    "policy", "env", "radius", "pair_radius", "fire_radius", "seed", "outcome",
    "intercepted", "capture_time", "first_seen", "seen", "episode_steps", "fov_steps", "fov_time",
    "fate_rational", "fate_panic", "fate_rescue", "t_rational", "t_panic", "t_rescue",
    "never_safe_rational", "never_safe_panic", "never_safe_rescue",
    "casualty_rational", "casualty_panic", "casualty_rescue",
    "hazard_rational", "hazard_panic", "hazard_rescue", "panic_ratio", "percent_improvement",
    "guided_never_safe", "guided_casualty", "guided_harm",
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


def ratio_of_means(x: Sequence[float], y: Sequence[float]) -> Stat:
    """``mean(x) / mean(y)`` over paired samples ``(x_i, y_i)``, with the delta method's standard
    error of a ratio estimator:

        R = xbar / ybar,   se(R) = sqrt( sum_i (x_i - R y_i)^2 / (n (n - 1)) ) / ybar,

    which equals ``sqrt((s_x^2 - 2 R s_xy + R^2 s_y^2) / n) / ybar`` with the sample (ddof = 1)
    variances and covariance.  ``n`` is the number of pairs; se is None for n < 2, mean None for
    n = 0 or ``ybar = 0``."""
    xa, ya = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    if xa.shape != ya.shape or xa.ndim != 1:
        raise ValueError(f"ratio_of_means needs two paired 1-d samples, got shapes {xa.shape} and {ya.shape}")
    n = len(xa)
    if n == 0 or ya.mean() == 0:
        return Stat(None, None, n)
    ybar = float(ya.mean())
    r = float(xa.mean()) / ybar
    se = float(math.sqrt(float(((xa - r * ya) ** 2).sum()) / (n * (n - 1))) / abs(ybar)) if n > 1 else None
    return Stat(r, se, n)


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
    meta: dict[str, Any] | None = None,
) -> list[dict[str, Any]]:
    """One record per episode (columns :data:`RECORD_COLUMNS`) from the three conditions run
    on the same seeds; ``meta`` fills the leading columns (policy, env, radii).  With N > 1
    evacuees, one record per evacuee of each episode, in episode order, evacuee 0 first (the
    rows of an episode share its seed): each evacuee is a trial of the one-evacuee metrics, and
    the episode's ``outcome`` column tells that evacuee's fate within the mission."""
    _check_aligned([rational, panic, rescue])
    meta = meta or {}
    rows = []
    N = rescue.n_evacuees
    for e, i in ((e, i) for i in range(len(rescue)) for e in range(N)):
        # the episode's evacuee e: its own arrays (evacuee 0's fields for one evacuee)
        rat = {k: rational.evacuee(k, e) for k in ("safe_step", "mode", "hazard_time")}
        pan = {k: panic.evacuee(k, e) for k in ("safe_step", "mode", "hazard_time")}
        res = {k: rescue.evacuee(k, e) for k in ("capture_step", "first_seen", "safe_step", "mode", "hazard_time")}
        cap = int(res["capture_step"][i])
        intercepted = 1 <= cap <= t_max
        t_end = cap if intercepted else min(int(rescue.steps[i]), t_max)
        first = int(res["first_seen"][i])
        seen = 0 <= first <= t_end
        fov_steps = int(rescue.evacuee("in_view", e)[i, 1 : t_end + 1].sum())
        safe_alone = 1 <= int(res["safe_step"][i]) <= t_max
        # what happened within the mission: it ends at the interception
        died = res["mode"][i] == CASUALTY and rescue.steps[i] <= t_max and not intercepted
        outcome = OUTCOME_NAMES[outcome_code(died, intercepted, safe_alone, True)]
        f_rat = fate(int(rat["safe_step"][i]), int(rat["mode"][i]))
        f_pan = fate(int(pan["safe_step"][i]), int(pan["mode"][i]))
        f_res = fate(int(res["safe_step"][i]), int(res["mode"][i]))
        t_rat, t_pan, t_res = _opt(rat["safe_step"][i]), _opt(pan["safe_step"][i]), _opt(res["safe_step"][i])
        both_safe = t_rat is not None and t_pan is not None
        ratio = t_pan / t_rat if both_safe else None
        improvement = None
        if intercepted and both_safe and t_res is not None and t_pan > t_rat:
            improvement = (t_pan - t_res) / (t_pan - t_rat)
        guided = {k: None for k in ("guided_never_safe", "guided_casualty", "guided_harm")}
        if intercepted:
            guided["guided_never_safe"] = int(f_res != "safe")
            guided["guided_casualty"] = int(f_res == "casualty")
            guided["guided_harm"] = int(f_res == "casualty" and f_pan != "casualty")
        row = {
            "policy": meta.get("policy"), "env": meta.get("env"), "radius": radius_value(meta.get("radius")),
            "pair_radius": radius_value(meta.get("pair_radius")), "fire_radius": radius_value(meta.get("fire_radius")),
            "seed": int(rescue.seeds[i]), "outcome": outcome,
            "intercepted": int(intercepted), "capture_time": cap if intercepted else None,
            "first_seen": first if seen else None, "seen": int(seen), "episode_steps": t_end,
            "fov_steps": fov_steps, "fov_time": fov_steps / t_end if seen else None,
            "fate_rational": f_rat, "fate_panic": f_pan, "fate_rescue": f_res,
            "t_rational": t_rat, "t_panic": t_pan, "t_rescue": t_res,
            "never_safe_rational": int(f_rat != "safe"), "never_safe_panic": int(f_pan != "safe"),
            "never_safe_rescue": int(f_res != "safe"),
            "casualty_rational": int(f_rat == "casualty"), "casualty_panic": int(f_pan == "casualty"),
            "casualty_rescue": int(f_res == "casualty"),
            "hazard_rational": int(rat["hazard_time"][i]), "hazard_panic": int(pan["hazard_time"][i]),
            "hazard_rescue": int(res["hazard_time"][i]),
            "panic_ratio": ratio, "percent_improvement": improvement, **guided,
        }  # fmt: skip
        cells = (("start", rescue.start), ("safe", rescue.safe_zone))
        if N > 1:
            cells = (("start", rescue.per_evacuee["start"][:, e]), ("safe", rescue.per_evacuee["safe_zone"][:, e]))
        for name, arr in (*cells, ("fire", rescue.fire_origin)):
            row[f"{name}_row"] = int(arr[i, 0]) if arr is not None else None
            row[f"{name}_col"] = int(arr[i, 1]) if arr is not None else None
        rows.append(row)
    return rows


def panic_statistics(records: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Q1 statistics of records with ``t_rational``, ``t_panic`` (None where never safe),
    ``fate_rational`` and ``fate_panic``: ``panic_ratio`` (:func:`ratio_of_means` of the times
    over the episodes safe in both conditions), ``panic_ratio_median`` (median of the per-episode
    ratios over the same episodes), the mean times over them (``t_rational_both``,
    ``t_panic_both``), and the shares over all episodes ``panic_never_safe``, ``panic_casualty``,
    ``panic_stranded`` (neither safe nor dead at the horizon), ``rational_never_safe`` and
    ``rational_casualty``, each a :class:`Stat`."""
    both = [
        (r["t_panic"], r["t_rational"]) for r in records if r["t_panic"] is not None and r["t_rational"] is not None
    ]
    tp = [p for p, _ in both]
    tr = [q for _, q in both]
    ratios = [p / q for p, q in both]
    return {
        "panic_ratio": ratio_of_means(tp, tr),
        "panic_ratio_median": float(np.median(ratios)) if ratios else None,
        "t_panic_both": mean_se(tp),
        "t_rational_both": mean_se(tr),
        "panic_never_safe": mean_se(r["fate_panic"] != "safe" for r in records),
        "panic_casualty": mean_se(r["fate_panic"] == "casualty" for r in records),
        "panic_stranded": mean_se(r["fate_panic"] == "not_safe" for r in records),
        "rational_never_safe": mean_se(r["fate_rational"] != "safe" for r in records),
        "rational_casualty": mean_se(r["fate_rational"] == "casualty" for r in records),
    }


def summarize(records: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Summary of per-episode records: each of :data:`STAT_METRICS` as a :class:`Stat`; the other
    :func:`panic_statistics`; ``panic_ratio_median``; ``percent_improvement_median`` (robust to
    the rare episodes where T_panic - T_rational is tiny); never-safe and casualty counts per
    condition (``never_safe_<cond>``, ``casualties_<cond>``); ``intercepted`` (count) and
    ``episodes``."""
    out: dict[str, Any] = {m: mean_se(r[col] for r in records) for m, col in _STAT_COLUMNS.items()}
    out.update(panic_statistics(records))
    pis = [r["percent_improvement"] for r in records if r["percent_improvement"] is not None]
    out["percent_improvement_median"] = float(np.median(pis)) if pis else None
    for cond in ("rational", "panic", "rescue"):
        out[f"never_safe_{cond}"] = sum(r[f"fate_{cond}"] != "safe" for r in records)
        out[f"casualties_{cond}"] = sum(r[f"fate_{cond}"] == "casualty" for r in records)
    out["intercepted"] = sum(r["intercepted"] for r in records)
    out["episodes"] = len(records)
    return {k: out[k] for k in (*STAT_METRICS, *(k for k in out if k not in STAT_METRICS))}


CROWD_METRICS = ("rescued_share", "safe_share", "casualty_share")
"""Crowd metrics of the rescue condition, any N (:func:`crowd_summary`), each a :class:`Stat` over
episodes, in the order of ``evaluate --json`` (after :data:`JSON_EXTRAS`, then ``evacuees`` and
``time_to_safety``)."""


def share_metric(n_evacuees: int) -> str:
    """The name a world's headline share goes by: ``win_rate`` with one evacuee, ``rescued_share`` with a
    crowd (the same share, intercepted within the mission, :func:`crowd_shares`)."""
    return "win_rate" if n_evacuees == 1 else "rescued_share"


def _by_evacuee(rescue: ConditionResult, name: str) -> np.ndarray:
    """Field ``name`` of every evacuee, (episodes, N)."""
    return np.stack([rescue.evacuee(name, e) for e in range(rescue.n_evacuees)], axis=1)


def crowd_shares(rescue: ConditionResult, *, t_max: int) -> dict[str, np.ndarray]:
    """Per episode, the shares of :data:`CROWD_METRICS` (arrays over the episodes, in seed order; see
    :func:`crowd_summary`)."""
    cap, safe, mode = (_by_evacuee(rescue, k) for k in ("capture_step", "safe_step", "mode"))
    # an evacuee's fate as fate() tells it: safe if it got there, else a casualty if it died
    return {
        "rescued_share": ((cap >= 1) & (cap <= t_max)).mean(1),
        "safe_share": (safe > 0).mean(1),
        "casualty_share": ((safe <= 0) & (mode == CASUALTY)).mean(1),
    }


LOSS_METRICS = ("lost_share", "lost_unseen_share", "lost_died_share", "lost_safe_share")
"""Where the evacuees not rescued went (:func:`loss_shares`)."""


def loss_shares(rescue: ConditionResult, *, t_max: int) -> dict[str, np.ndarray]:
    """Per episode, the shares of its N evacuees that were *lost*, not intercepted within the mission
    (``lost_share``, one minus ``rescued_share``), and of those: never seen by the team within the
    mission (``lost_unseen_share``: a search failure), dead without reaching safety
    (``lost_died_share``) and at safety without an interception in the mission (``lost_safe_share``:
    it got there first).  The lost evacuees neither dead nor safe were still out at the horizon or
    caught after the mission.  Arrays over the episodes, in seed order."""
    cap, safe, mode, seen = (_by_evacuee(rescue, k) for k in ("capture_step", "safe_step", "mode", "first_seen"))
    lost = ~((cap >= 1) & (cap <= t_max))
    unseen = (seen < 0) | (seen > t_max)
    return {
        "lost_share": lost.mean(1),
        "lost_unseen_share": (lost & unseen).mean(1),
        "lost_died_share": (lost & (safe <= 0) & (mode == CASUALTY)).mean(1),
        "lost_safe_share": (lost & (safe > 0)).mean(1),
    }


def crowd_summary(rescue: ConditionResult, *, t_max: int) -> dict[str, Any]:
    """The rescue condition's crowd metrics (spec section 7), for any number N of evacuees.
    Per episode: ``rescued_share``, the share of its N evacuees intercepted within the mission
    (``1 <= capture step <= t_max``, the win of the one-evacuee metrics); ``safe_share``, the
    share that reach safety by any means (alone, or guided after an interception) within the
    evaluation horizon; ``casualty_share``, the share that die.  Each is a :class:`Stat` over the
    episodes (n = episodes).  ``time_to_safety``: per evacuee e, a :class:`Stat` of the step it
    reaches safety, over the episodes in which it does; ``evacuees``: N.  With one evacuee the
    three shares equal ``win_rate``, ``1 - never_safe_rescue / episodes`` and ``rescue_casualty``,
    and ``time_to_safety[0]`` is ``time_to_safety_rescue``."""
    shares = crowd_shares(rescue, t_max=t_max)
    safe = _by_evacuee(rescue, "safe_step")
    out: dict[str, Any] = {k: mean_se(v.tolist()) for k, v in shares.items()}
    out["evacuees"] = rescue.n_evacuees
    out["time_to_safety"] = [mean_se(int(t) if t > 0 else None for t in safe[:, e]) for e in range(rescue.n_evacuees)]
    return out


JSON_EXTRAS = ("panic_ratio_median", "percent_improvement_median")
"""Plain numbers of ``evaluate --json`` after the metrics (medians; null where undefined)."""


LINK_METRICS = ("delivery_rate", "mean_teammate_age")
"""The link metrics of ``evaluate --json`` with imperfect sensing or links (spec section 9)."""
LINK_FIELDS = (*LINK_METRICS, "commands_lost", "false_reports")
"""The per-episode link counts the runner keeps (``ConditionResult.links``)."""


def link_summary(rescue: ConditionResult) -> dict[str, Stat]:
    """The rescue condition's :data:`LINK_FIELDS` as mean +- se over its episodes: the share of
    teammate messages delivered, the mean age in steps of teammate data in the views, the
    commands lost and the false detections per episode; empty in the perfect world."""
    if not rescue.links:
        return {}
    return {k: mean_se(None if np.isnan(v) else float(v) for v in rescue.links[k]) for k in LINK_FIELDS}


def json_summary(
    summary: dict[str, Any],
    *,
    policy: str,
    env: str,
    radius: float | str,
    episodes: int,
    seed: int,
    crowd: dict[str, Any] | None = None,
    links: dict[str, Stat] | None = None,
) -> dict:
    """The ``evaluate --json`` object: exactly policy, env, radius (a number or ``"all"``),
    episodes, seed, every metric of :data:`STAT_METRICS` as ``{"mean", "se", "n"}``, then
    :data:`JSON_EXTRAS`; with ``crowd`` (:func:`crowd_summary`), then each of :data:`CROWD_METRICS`
    as ``{"mean", "se", "n"}``, ``evacuees`` (N) and ``time_to_safety`` (a list of N
    ``{"mean", "se", "n"}``, one per evacuee); with ``links`` (:func:`link_summary`, imperfect
    sensing or links), then each of :data:`LINK_FIELDS` as ``{"mean", "se", "n"}``."""
    obj: dict[str, Any] = {"policy": policy, "env": env, "radius": radius_value(check_radius(radius)),
                           "episodes": episodes, "seed": seed}  # fmt: skip
    for m in STAT_METRICS:
        obj[m] = summary[m].to_dict()
    for k in JSON_EXTRAS:
        obj[k] = summary[k]
    if crowd:
        for m in CROWD_METRICS:
            obj[m] = crowd[m].to_dict()
        obj["evacuees"] = crowd["evacuees"]
        obj["time_to_safety"] = [st.to_dict() for st in crowd["time_to_safety"]]
    for k, st in (links or {}).items():
        obj[k] = st.to_dict()
    return obj


def format_stat(stat: Stat, scale: float = 1.0, digits: int = 2) -> str:
    """``"71.00 ± 4.56"`` (values times ``scale``), ``"-"`` where undefined."""
    if stat.mean is None:
        return "-"
    se = "-" if stat.se is None else f"{stat.se * scale:.{digits}f}"
    return f"{stat.mean * scale:.{digits}f} ± {se}"


def format_share(stat: Stat) -> str:
    """``"12 of 100 (12.0 ± 3.3 %)"``: a share as a count and a percentage with its standard error."""
    if stat.mean is None:
        return "undefined (n = 0)"
    se = "" if stat.se is None else f" ± {100 * stat.se:.1f}"
    return f"{round(stat.mean * stat.n)} of {stat.n} ({100 * stat.mean:.1f}{se} %)"


TABLE_I = (
    ("win_rate", "Win rate (%)", 100.0),
    ("capture_time", "Capture time", 1.0),
    ("first_seen", "First seen", 1.0),
    ("fov_time", "FOV time (%)", 100.0),
)
"""Table I columns: metric, header, scale."""
