"""``fireevac evaluate`` and ``fireevac reproduce`` (spec section 6; ``docs/evaluation.md``).

Each command is a pair ``add_*_arguments(parser)`` / ``run_*(args) -> exit code``
for the command-line registry of :mod:`fireevac.cli` (which imports this
module on use; the helpers both need are in :mod:`fireevac.cliutil`).  Bad
input (unknown policy or environment, a missing checkpoint, an unwritable
output, a full disk) raises the command line's ``UsageError``: ``fireevac:
error: <message>``, exit code 2.  ``evaluate`` writes a file only when asked
(``--records PATH``); ``reproduce`` builds its output folder beside ``--out``
and moves it into place whole (:func:`fireevac.eval.reproduce.reproduce`).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from fireevac.cliutil import (
    UsageError,
    add_set_argument,
    check_output_path,
    non_negative_int,
    positive_int,
)
from fireevac.eval.metrics import format_share
from fireevac.eval.runner import CONDITIONS, EvalConfig
from fireevac.eval.scenarios import (
    ENVIRONMENTS,
    EvalError,
    check_radius,
    env_radius,
    format_radius,
    parse_env,
)
from fireevac.policies.registry import PolicyError, add_policy_argument, check_policy, policy_label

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
    add_set_argument(
        p,
        "; the environment's radii (--env, --radius) replace pair_radius and fire_radius, and the rescue condition "
        "keeps going after the interception until the evaluation horizon",
    )


def _base_config(args: argparse.Namespace):
    """The ``SimConfig`` the cells start from: the defaults with ``--set`` applied."""
    from fireevac.config import build_config
    from fireevac.settings import parse_assignments

    return build_config(parse_assignments(args.overrides))


def _progress_bar(total: int, desc: str, disabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="episode", file=sys.stderr, disable=True if disabled else None,
                leave=False, dynamic_ncols=True)  # fmt: skip


def _check_inputs(args: argparse.Namespace) -> None:
    from fireevac.policies.registry import resolve_policy
    from fireevac.world.maps import load_map

    args.policy, note = resolve_policy(args.policy, load_map(args.map))  # a bad map fails here too
    if note:
        print(f"fireevac: note: {note}", file=sys.stderr)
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
        metavar="{R,all}",
        help="position randomisation radius r in cells, for Env-II..IV; 'all': drawn over the whole map "
        "(default: %(default)g)",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the table row")
    parser.add_argument(
        "--records",
        default=None,
        metavar="PATH",
        help="write the per-episode records to this CSV file (default: none are written)",
    )
    parser.add_argument(
        "--record-dir",
        default=None,
        metavar="DIR",
        help="write replays of chosen episodes of the rescue condition (the team acting, the evacuee guided "
        "after an interception until it is safe) into DIR as episode-SEED.json, recorded as they run in "
        "the evaluation; `fireevac replay` turns one into an HTML player (DIR is created if missing; "
        "default: none are written)",
    )
    parser.add_argument(
        "--record-seeds",
        type=_seed_list,
        default=None,
        metavar="S[,S...]",
        help="episode seeds to record with --record-dir, comma-separated, among the seeds evaluated "
        "(default: the first, --seed)",
    )


def _seed_list(text: str) -> tuple[int, ...]:
    """argparse type: comma-separated non-negative integers."""
    seeds = []
    for part in text.split(","):
        try:
            seeds.append(non_negative_int(part.strip()))
        except argparse.ArgumentTypeError:
            raise argparse.ArgumentTypeError(f"expected comma-separated episode seeds, got {text!r}") from None
    return tuple(seeds)


def check_record_dir(path: str) -> Path:
    """Refuse, before any episode runs, a replay folder that cannot be written or created."""
    import os

    d = Path(path)
    if d.exists() and not d.is_dir():
        raise UsageError(f"--record-dir {str(d)!r} is not a directory")
    where = d if d.is_dir() else (d.parent if str(d.parent) else Path("."))
    if not where.is_dir():
        raise UsageError(f"cannot create {str(d)!r}: directory {str(where)!r} does not exist")
    if not os.access(where, os.W_OK | os.X_OK):
        raise UsageError(f"cannot write into {str(where)!r}: permission denied")
    return d


def write_replays_or_fail(replays: dict[int, dict], folder: Path) -> list[Path]:
    """Each replay as ``folder/episode-SEED.json``, atomically (the folder created if missing)."""
    from fireevac.render.replay import write_replay

    written = []
    try:
        folder.mkdir(exist_ok=True)
        for seed in sorted(replays):
            written.append(write_replay(replays[seed], folder / f"episode-{seed}.json"))
    except OSError as exc:
        raise UsageError(f"cannot write replays into {str(folder)!r}: {exc.strerror or exc}") from None
    return written


def write_records_or_fail(records: list[dict], path: Path) -> None:
    """The per-episode CSV, atomically; a failed write (full disk, ...) is a ``UsageError`` naming
    ``path`` and leaves any previous file whole."""
    from fireevac.eval.tables import write_records

    try:
        write_records(records, path)
    except OSError as exc:
        raise UsageError(f"cannot write {str(path)!r}: {exc.strerror or exc}") from None


def run_evaluate(args: argparse.Namespace) -> int:
    """``fireevac evaluate``: the three conditions on N seeds, a Table I row (or JSON), and, with
    ``--records``, the per-episode records."""
    from fireevac.eval.metrics import json_summary
    from fireevac.eval.runner import evaluate_cell
    from fireevac.eval.tables import table1_row_text

    base = _base_config(args)
    _check_inputs(args)
    radius = env_radius(args.env, args.radius)
    out = check_output_path(args.records, ".csv") if args.records is not None else None
    if args.record_seeds is not None and args.record_dir is None:
        raise UsageError("--record-seeds needs --record-dir (the folder the replays go to)")
    record_dir = check_record_dir(args.record_dir) if args.record_dir is not None else None
    record_seeds: tuple[int, ...] = ()
    if record_dir is not None:
        record_seeds = args.record_seeds if args.record_seeds is not None else (args.seed,)
        last = args.seed + args.episodes - 1
        outside = [v for v in record_seeds if not args.seed <= v <= last]
        if outside:
            raise UsageError(f"--record-seeds {outside[0]} is not among the seeds evaluated ({args.seed}..{last})")
    ec = EvalConfig(episodes=args.episodes, seed=args.seed, batch_size=args.batch_size)
    bar = _progress_bar(len(CONDITIONS) * args.episodes, f"Env-{args.env} r={format_radius(radius)}", args.no_progress)
    try:
        cell = evaluate_cell(args.policy, args.env, args.radius, eval_config=ec, map=args.map, base=base,
                             scenario=args.scenario, progress=bar.update, record_seeds=record_seeds)  # fmt: skip
    except (EvalError, PolicyError) as exc:
        raise UsageError(str(exc)) from None
    finally:
        bar.close()
    if out is not None:
        write_records_or_fail(cell.records, out)
    s = cell.summary
    lines = [f"wrote {out} ({len(cell.records)} episodes)"] if out is not None else []
    if record_dir is not None:
        replays = cell.results["rescue"].replays
        for path in write_replays_or_fail(replays, record_dir):
            steps = len(replays[int(path.stem.split("-")[1])]["frames"]) - 1
            lines.append(f"wrote {path} (replay of {steps} steps)")
    if args.json:
        obj = json_summary(s, policy=args.policy, env=args.env, radius=radius, episodes=args.episodes, seed=args.seed,
                           crowd=cell.crowd, links=cell.links)  # fmt: skip
        print(json.dumps(obj, indent=2, allow_nan=False))
        for line in lines:
            print(line, file=sys.stderr)
        return 0
    print(
        f"fireevac evaluate: {cell.policy} team, Env-{args.env} (r = {format_radius(radius)}), {args.episodes} "
        f"episodes (seeds {args.seed}..{args.seed + args.episodes - 1})"
    )
    print(table1_row_text(cell))
    print(summary_text(s, cell.horizon))
    if cell.links:
        lk = cell.links
        print(f"links: delivery rate {_st(lk['delivery_rate'], 100, ' %')}, mean age of teammate data "
              f"{_st(lk['mean_teammate_age'], unit=' steps')}, commands lost per episode {_st(lk['commands_lost'])}, "
              f"false detections per episode {_st(lk['false_reports'])}")  # fmt: skip
    for line in lines:
        print(line)
    return 0


def _st(st: Any, scale: float = 1.0, unit: str = "") -> str:
    if st.mean is None:
        return "undefined (n=0)"
    se = "" if st.se is None else f" ± {st.se * scale:.2f}"
    return f"{st.mean * scale:.2f}{se}{unit} (n={st.n})"


def _count(st: Any) -> int:
    return 0 if st.mean is None else round(st.mean * st.n)


def summary_text(s: dict[str, Any], horizon: int) -> str:
    """The metrics beyond Table I, as a few lines of text."""
    med = s["panic_ratio_median"]
    med_txt = "undefined" if med is None or not math.isfinite(med) else f"{med:.2f}"
    return "\n".join(
        [
            f"time to safety (steps): rational {_st(s['time_to_safety_rational'])}, "
            f"panic {_st(s['time_to_safety_panic'])}, rescue {_st(s['time_to_safety_rescue'])}",
            f"panic ratio mean(T_panic)/mean(T_rational) {_st(s['panic_ratio'])} over the episodes safe in both "
            f"(median of per-episode ratios {med_txt})",
            f"panicking evacuee never safe within {horizon} steps: {format_share(s['panic_never_safe'])}",
            f"casualties: rational {format_share(s['rational_casualty'])}, panic {format_share(s['panic_casualty'])}, "
            f"rescue {format_share(s['rescue_casualty'])}",
            f"percent improvement {_st(s['percent_improvement'], 100, ' %')} (intercepted, safe in all three "
            f"conditions)",
            f"intercepted evacuees never safe while guided: {format_share(s['guided_never_safe'])}; "
            f"dead while guided: {format_share(s['guided_casualty'])}, {_count(s['guided_harm'])} of whom "
            "survive unaided (panic condition)",
            f"hazard-zone time {_st(s['hazard_time'], 1, ' steps')} (rescue condition)",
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
        help="directory for the figures, tables and report.md, replaced whole at the end (built beside it, then "
        "moved into place); it must be missing, empty or an earlier run's output (default: %(default)s)",
    )
    from fireevac.distributed.cluster import add_ray_arguments

    parser.add_argument(
        "--ray",
        action="store_true",
        help="run the cells as Ray tasks, on a local Ray or a cluster (--address); the tables are the serial "
        'run\'s, number for number (needs the ray extra: pip install -e ".[ray]")',
    )
    add_ray_arguments(parser, only_with="--ray")


def run_reproduce(args: argparse.Namespace) -> int:
    """``fireevac reproduce``: Q1, Table I, the scatter and the radius sweep, with report.md."""
    from contextlib import nullcontext

    from fireevac.eval.reproduce import ARTEFACTS, prepare_out_dir, reproduce, reproduce_cells

    ray_args = getattr(args, "address", None) is not None or getattr(args, "num_cpus", None) is not None
    if ray_args and not getattr(args, "ray", False):
        raise UsageError("--address and --num-cpus go with --ray")
    base = _base_config(args)
    _check_inputs(args)
    try:
        prepare_out_dir(args.out)  # before any simulation; reproduce() checks again when it moves the run in
    except EvalError as exc:
        raise UsageError(str(exc)) from None
    ec = EvalConfig(episodes=args.episodes, seed=args.seed, batch_size=args.batch_size)
    session, run_cells = nullcontext(), None
    if getattr(args, "ray", False):
        from fireevac.distributed.cluster import RayConfig, ray_cell_runner, ray_session

        ray_cfg = RayConfig(address=args.address, num_cpus=args.num_cpus)
        session, run_cells = ray_session(ray_cfg, "reproduce --ray"), ray_cell_runner(ray_cfg)
    with session:
        bar = _progress_bar(len(reproduce_cells(ec)) * len(CONDITIONS) * args.episodes, "reproduce", args.no_progress)

        def progress(label: str, n: int) -> None:
            bar.set_description(label, refresh=False)
            bar.update(n)

        try:
            res = reproduce(args.policy, args.out, ec, map=args.map, scenario=args.scenario, progress=progress,
                            run_cells=run_cells, base=base)  # fmt: skip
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
