"""``fireevac evaluate`` and ``fireevac reproduce`` (issue 3, points 4 and 5).

Each command is a pair ``add_*_arguments(parser)`` / ``run_*(args) -> exit code``
for the command-line registry of :mod:`fireevac.cli` (which imports this
module on use; the helpers both need are in :mod:`fireevac.cliutil`).  Bad
input (unknown policy or environment, a missing checkpoint, an unwritable
output) raises the command line's ``UsageError``: ``fireevac: error:
<message>``, exit code 2.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from fireevac.cliutil import UsageError, add_policy_argument, check_output_path, non_negative_int, positive_int
from fireevac.eval.runner import CONDITIONS, EvalConfig
from fireevac.eval.scenarios import ENVIRONMENTS, EvalError, check_radius, env_radius, parse_env
from fireevac.policies.registry import PolicyError, check_policy, policy_label

_DEFAULTS = EvalConfig()


def _env_arg(text: str) -> str:
    try:
        return parse_env(text)
    except EvalError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _radius_arg(text: str) -> float:
    try:
        return check_radius(text)
    except EvalError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _add_common(p: argparse.ArgumentParser, episodes_help: str) -> None:
    add_policy_argument(p)
    p.add_argument("--episodes", type=positive_int, default=_DEFAULTS.episodes, metavar="N", help=episodes_help)
    p.add_argument(
        "--seed",
        type=non_negative_int,
        default=_DEFAULTS.seed,
        metavar="S",
        help="first episode seed: episodes use seeds S..S+N-1, the same in every condition (default: %(default)s)",
    )
    p.add_argument(
        "--batch-size",
        type=positive_int,
        default=_DEFAULTS.batch_size,
        metavar="B",
        help="episodes simulated at once (default: %(default)s)",
    )
    p.add_argument("--map", default="default", metavar="PATH", help="map file or shipped map name (default: default)")
    p.add_argument(
        "--scenario",
        default="default",
        metavar="PATH",
        help="scenario file; 'default' uses the file next to the map or derives one (default: default)",
    )
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def _progress_bar(total: int, desc: str, disabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="episode", file=sys.stderr, disable=True if disabled else None,
                leave=False, dynamic_ncols=True)  # fmt: skip


def _check_inputs(args: argparse.Namespace) -> None:
    try:
        check_policy(args.policy)
    except PolicyError as exc:
        raise UsageError(str(exc)) from None
    from fireevac.world.scenario import resolve

    resolve(args.map, args.scenario)  # a bad map or scenario fails here, before any simulation


# ----------------------------------------------------------------------------
# evaluate
# ----------------------------------------------------------------------------
def add_evaluate_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``fireevac evaluate``."""
    _add_common(parser, f"episodes to run (default: {_DEFAULTS.episodes})")
    parser.add_argument(
        "--env",
        type=_env_arg,
        default="I",
        metavar="{I,II,III,IV}",
        help="evaluation environment: " + "; ".join(f"{k}: {v.description}" for k, v in ENVIRONMENTS.items())
        + " (default: %(default)s)",
    )  # fmt: skip
    parser.add_argument(
        "--radius",
        type=_radius_arg,
        default=_DEFAULTS.radius,
        metavar="R",
        help="position randomisation radius r in cells, for Env-II..IV (default: %(default)g)",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the table row")
    parser.add_argument(
        "--records",
        default=None,
        metavar="PATH",
        help="CSV file for the per-episode records (default: evaluate_<policy>_env<ENV>_r<R>_seed<S>.csv)",
    )


def default_records_path(policy: str, env: str, radius: float, seed: int) -> str:
    """``evaluate_<policy>_env<ENV>_r<R>_seed<S>.csv`` in the current directory."""
    return f"evaluate_{policy_label(policy)}_env{env}_r{radius:g}_seed{seed}.csv"


def run_evaluate(args: argparse.Namespace) -> int:
    """``fireevac evaluate``: the three conditions on N seeds, a Table I row (or JSON), and the records."""
    from fireevac.eval.metrics import json_summary
    from fireevac.eval.runner import evaluate_cell
    from fireevac.eval.tables import table1_row_text, write_records

    _check_inputs(args)
    radius = env_radius(args.env, args.radius)
    path = args.records or default_records_path(args.policy, args.env, radius, args.seed)
    out = check_output_path(path, ".csv")
    ec = EvalConfig(episodes=args.episodes, seed=args.seed, batch_size=args.batch_size)
    bar = _progress_bar(len(CONDITIONS) * args.episodes, f"Env-{args.env} r={radius:g}", args.no_progress)
    try:
        cell = evaluate_cell(args.policy, args.env, args.radius, eval_config=ec, map=args.map,
                             scenario=args.scenario, progress=bar.update)  # fmt: skip
    except (EvalError, PolicyError) as exc:
        raise UsageError(str(exc)) from None
    finally:
        bar.close()
    write_records(cell.records, out)
    s = cell.summary
    if args.json:
        obj = json_summary(s, policy=args.policy, env=args.env, radius=radius, episodes=args.episodes, seed=args.seed)
        print(json.dumps(obj, indent=2, allow_nan=False))
        print(f"wrote {out} ({len(cell.records)} episodes)", file=sys.stderr)
        return 0
    print(
        f"fireevac evaluate: {cell.policy} team, Env-{args.env} (r = {radius:g}), {args.episodes} episodes "
        f"(seeds {args.seed}..{args.seed + args.episodes - 1})"
    )
    print(table1_row_text(cell))
    print(summary_text(s, cell.horizon))
    print(f"wrote {out} ({len(cell.records)} episodes)")
    return 0


def _st(st: Any, scale: float = 1.0, unit: str = "") -> str:
    if st.mean is None:
        return "undefined (n=0)"
    se = "" if st.se is None else f" ± {st.se * scale:.2f}"
    return f"{st.mean * scale:.2f}{se}{unit} (n={st.n})"


def summary_text(s: dict[str, Any], horizon: int) -> str:
    """The metrics beyond Table I, as a few lines of text."""
    ratio = s["panic_ratio_median"]
    ratio_txt = "undefined" if ratio is None or not math.isfinite(ratio) else f"{ratio:.2f}"
    n = s["episodes"]
    return "\n".join(
        [
            f"time to safety (steps): rational {_st(s['time_to_safety_rational'])}, "
            f"panic {_st(s['time_to_safety_panic'])}, rescue {_st(s['time_to_safety_rescue'])}",
            f"never safe within {horizon} steps: rational {s['never_safe_rational']}, panic {s['never_safe_panic']}, "
            f"rescue {s['never_safe_rescue']} of {n}",
            f"percent improvement {_st(s['percent_improvement'], 100, ' %')}; median panic ratio "
            f"T_panic/T_rational {ratio_txt} (n={s['panic_ratio_n']})",
            f"casualty rate {_st(s['casualty_rate'], 100, ' %')} with rescuers ({s['casualties_panic']} of {n} "
            f"without, {s['casualties_rational']} rational); hazard-zone time {_st(s['hazard_time'], 1, ' steps')}",
        ]
    )


# ----------------------------------------------------------------------------
# reproduce
# ----------------------------------------------------------------------------
def add_reproduce_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``fireevac reproduce``."""
    _add_common(parser, f"episodes per cell (environment and radius) (default: {_DEFAULTS.episodes})")
    parser.add_argument(
        "--out",
        default="reproduce",
        metavar="DIR",
        help="directory for the figures, tables and report.md (created if missing; default: %(default)s)",
    )


def run_reproduce(args: argparse.Namespace) -> int:
    """``fireevac reproduce``: Q1, Table I, the scatter and the radius sweep, with report.md."""
    import os

    from fireevac.eval.reproduce import ARTEFACTS, reproduce
    from fireevac.eval.scenarios import effective_radii

    _check_inputs(args)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"output directory {str(out)!r} exists and is not a directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"cannot create output directory {str(out)!r}: {exc.strerror or exc}") from None
    if not os.access(out, os.W_OK | os.X_OK):
        raise UsageError(f"cannot write into {str(out)!r}: permission denied")
    ec = EvalConfig(episodes=args.episodes, seed=args.seed, batch_size=args.batch_size)
    radii = {effective_radii(e, ec.radius) for e in ENVIRONMENTS} | {effective_radii("IV", r) for r in ec.sweep_radii}
    bar = _progress_bar(len(radii) * len(CONDITIONS) * args.episodes, "reproduce", args.no_progress)

    def progress(label: str, n: int) -> None:
        bar.set_description(label, refresh=False)
        bar.update(n)

    try:
        res = reproduce(args.policy, out, ec, map=args.map, scenario=args.scenario, progress=progress)
    except (EvalError, PolicyError) as exc:
        raise UsageError(str(exc)) from None
    finally:
        bar.close()
    print(
        f"fireevac reproduce: {policy_label(args.policy)} team, {args.episodes} episodes per cell, "
        f"{res.cells_run} cells in {res.wall_s:.0f} s"
    )
    for key in ARTEFACTS:
        print(f"wrote {res.files[key]}")
    return 0
