"""The calibration sweep of the evacuee model (spec section 3, v2).

For each setting of the freezing parameters it measures, on the same Env-I seeds, what the
paper's Q1 states (``panic_ratio``: the ratio of mean times to safety of the persistently
panicking and the rational evacuee over the episodes in which both reach safety) and what a
slower evacuee costs in lives (the casualty shares), plus the scripted team's Env-I win rate
and its rescued evacuees' casualty share.  ``docs/evaluation.md`` ("Calibration of the
evacuee") holds the table this writes::

    python -m fireevac.eval.calibrate --episodes 1000 --out calibration.md

Each ``--row`` is a comma-separated list of ``key=value`` settings (``SimConfig`` keys, e.g.
``evacuee.freeze_max=0.45``) applied to the defaults; without ``--row`` the built-in grid
below runs.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from fireevac.config import ConfigError, build_config
from fireevac.eval.metrics import Stat
from fireevac.eval.runner import EvalConfig, evaluate_cell, measure_panic_ratio
from fireevac.settings import parse_assignments

V1 = "evacuee.freeze_panic=1,evacuee.herd_turn_std=0.7853981633974483,evacuee.freeze_speed=0.3"
"""The spec's literal v1 values: herd pi/4, |v| threshold 0.3, no panic-driven freezing."""
FIRST = "evacuee.freeze_panic=1,evacuee.herd_turn_std=2.356194490192345,evacuee.freeze_speed=0.75"
"""The first implementation's retuned values (white-noise herd, |v| threshold 0.75)."""
GRID = (
    V1,
    FIRST,
    # the spec's example form, p = clip((gamma - g_f) / (1 - g_f)) ** k, p_max = 1
    "evacuee.freeze_panic=0.25,evacuee.freeze_exponent=1,evacuee.freeze_max=1",
    "evacuee.freeze_panic=0,evacuee.freeze_exponent=1,evacuee.freeze_max=1",
    "evacuee.freeze_panic=0,evacuee.freeze_exponent=0.5,evacuee.freeze_max=1",
    "evacuee.freeze_panic=0.1,evacuee.freeze_exponent=0.5,evacuee.freeze_max=1",
    # capped at p_max
    "evacuee.freeze_panic=0.1,evacuee.freeze_exponent=0.25,evacuee.freeze_max=0.6",
    "evacuee.freeze_panic=0,evacuee.freeze_exponent=0.25,evacuee.freeze_max=0.5",
    "evacuee.freeze_panic=0.05,evacuee.freeze_exponent=0.25,evacuee.freeze_max=0.55",
    "evacuee.freeze_panic=0.05,evacuee.freeze_exponent=0.1,evacuee.freeze_max=0.45",
    "evacuee.freeze_panic=0.05,evacuee.freeze_exponent=0.1,evacuee.freeze_max=0.5",
    # panic-independent freezing at the same mean rate, for comparison (not the model)
    "evacuee.freeze_panic=0,evacuee.freeze_exponent=0.001,evacuee.freeze_max=0.38",
)
"""Settings of the built-in sweep (``--row`` replaces it)."""


def parse_row(text: str) -> dict[str, object]:
    """``"k=v,k=v"`` as simulation settings (:func:`fireevac.settings.parse_assignments`)."""
    return parse_assignments([x.strip() for x in text.split(",") if x.strip()], option="--row")


def _pct(st: Stat) -> str:
    return "-" if st.mean is None else f"{100 * st.mean:.1f}"


def sweep(rows: list[str], episodes: int, seed: int, team_episodes: int) -> str:
    """The markdown table of the sweep (one line per row of settings)."""
    head = (
        "| settings | panic_ratio (n) | panic never safe (%) | panic casualty (%) | neither safe nor dead (%) "
        "| rational casualty (%) | scripted Env-I win (%) | rescue casualty (%) |\n"
        "|---|---|---:|---:|---:|---:|---:|---:|\n"
    )
    lines = []
    for text in rows:
        base = build_config(parse_row(text))
        t0 = time.perf_counter()
        pr = measure_panic_ratio("I", 0.0, eval_config=EvalConfig(episodes=episodes, seed=seed), base=base)
        r = pr.panic_ratio
        ratio = "-" if r.mean is None else f"{r.mean:.2f} ± {r.se:.2f} ({r.n})"
        win = resc = "-"
        if team_episodes:
            cell = evaluate_cell("scripted", "I", 0.0, eval_config=EvalConfig(episodes=team_episodes), base=base)
            win, resc = _pct(cell.summary["win_rate"]), _pct(cell.summary["rescue_casualty"])
        lines.append(
            f"| `{text}` | {ratio} | {_pct(pr.panic_never_safe)} | {_pct(pr.panic_casualty)} "
            f"| {_pct(pr.panic_stranded)} | {_pct(pr.rational_casualty)} | {win} | {resc} |"
        )
        print(lines[-1], f"({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)
    return head + "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m fireevac.eval.calibrate", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    ap.add_argument("--row", action="append", help="settings of one row, 'key=value,key=value' (repeatable)")
    ap.add_argument("--episodes", type=int, default=1000, help="Env-I episodes per row for Q1 (default 1000)")
    ap.add_argument("--seed", type=int, default=777, help="first episode seed (default 777)")
    ap.add_argument("--team-episodes", type=int, default=200,
                    help="episodes of the scripted team per row, 0 to skip it (default 200, seeds 0..)")  # fmt: skip
    ap.add_argument("--out", type=Path, help="write the markdown table here (default: print it)")
    args = ap.parse_args(argv)
    try:
        table = sweep(args.row or list(GRID), args.episodes, args.seed, args.team_episodes)
    except ConfigError as e:
        print(f"calibrate: error: {e}", file=sys.stderr)
        return 2
    if args.out:
        args.out.write_text(table)
    else:
        print(table, end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
