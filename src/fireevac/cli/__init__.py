"""The ``fireevac`` command line.

Subcommands live in a small registry, :data:`COMMANDS`: each entry is a name,
a one-line help, a function that adds the subcommand's options to its
argparse parser, and a function that runs it and returns the exit code.  A
module adds a subcommand with :func:`register_command`; ``run`` may be given as
a ``"module:function"`` string so that heavy imports (torch, ...) happen only
when that subcommand runs.

Mistakes in user input (a malformed map, an unknown ``--set`` key, a bad
value, an unwritable output path, a missing file) and writes that fail (a
full disk) print ``fireevac: error: <message>`` on stderr, without a
traceback, and exit with code 2.  Output files
are written atomically (temporary file, then ``os.replace``).
"""

from __future__ import annotations

import argparse
import importlib
import re
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from fireevac._version import __version__
from fireevac.cliutil import (
    TRAIN_EXTRA,
    UsageError,
    add_set_argument,
    add_world_arguments,
    check_output_path,
    non_negative_int,
    positive_float,
    positive_int,
    train_extra_missing,
    train_extra_note,
)
from fireevac.config import ConfigError, SimConfig, build_config
from fireevac.policies.registry import PolicyError, add_policy_argument, policy_label
from fireevac.reading import ReadError
from fireevac.settings import parse_assignments
from fireevac.world.maps import MapError

EXIT_USAGE = 2
"""Exit code for mistakes in the user's input (as argparse uses)."""
EXIT_INTERRUPTED = 130
"""Exit code after Ctrl-C (128 + SIGINT)."""


USER_ERRORS: tuple[type[BaseException], ...] = (UsageError, MapError, ConfigError, PolicyError, ReadError)
"""Exceptions :func:`main` reports as user mistakes (message, no traceback, exit 2)."""


# ----------------------------------------------------------------------------
# registries
# ----------------------------------------------------------------------------
@dataclass(frozen=True)
class Command:
    """One subcommand: ``add_arguments(parser)`` declares its options, ``run(args) -> exit code`` runs it.
    Either may be a callable or a ``"module:function"`` string imported when needed."""

    name: str
    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None] | str
    run: Callable[[argparse.Namespace], int] | str
    description: str | None = None


COMMANDS: list[Command] = []
"""The registered subcommands, in the order ``--help`` lists them."""


def register_command(
    name: str,
    help: str,
    add_arguments: Callable[[argparse.ArgumentParser], None] | str,
    run: Callable[[argparse.Namespace], int] | str,
    description: str | None = None,
) -> None:
    """Add (or replace) the subcommand ``name``; see :class:`Command`."""
    cmd = Command(name, help, add_arguments, run, description)
    for i, existing in enumerate(COMMANDS):
        if existing.name == name:
            COMMANDS[i] = cmd
            return
    COMMANDS.append(cmd)


def _resolve(target: Callable | str) -> Callable:
    if callable(target):
        return target
    module, _, attr = target.partition(":")
    return getattr(importlib.import_module(module), attr)


def make_policy(spec: str, sim: Any, seed: int) -> Any:
    """Build policy ``spec`` (a name or a checkpoint path) for ``sim`` through the one policy
    registry, :func:`fireevac.policies.registry.make_policy`, with the trainer's checkpoint loader
    registered; a bad spec is a :class:`UsageError`."""
    from fireevac.policies.registry import make_policy as build

    try:
        return build(spec, sim, seed)
    except PolicyError as exc:
        raise UsageError(str(exc)) from None


# ----------------------------------------------------------------------------
# shared argument helpers
# ----------------------------------------------------------------------------
def _add_episode_arguments(p: argparse.ArgumentParser, out_default: str) -> None:
    add_policy_argument(p)
    p.add_argument(
        "--seed", type=non_negative_int, default=0, help="episode seed: fire, evacuee and scenario draw (default: 0)"
    )
    add_world_arguments(p)
    p.add_argument("--out", default=out_default, metavar="PATH", help="animated GIF to write (default: %(default)s)")
    p.add_argument(
        "--fps", type=positive_float, default=4.0, help="frames (simulation steps) per second of the GIF "
        "(default: %(default)s)"
    )  # fmt: skip
    p.add_argument(
        "--cell-px",
        type=positive_int,
        default=None,
        metavar="N",
        help="pixels per map cell (default: 24, less on a map "
        "larger than 33 cells a side, so that the map is at most 800 pixels wide)",
    )
    p.add_argument(
        "--record", default=None, metavar="PATH", help="also write the episode's replay, a JSON file that "
        "`fireevac replay` turns into an interactive HTML player (schema: docs/replay.md; default: none)"
    )  # fmt: skip
    p.add_argument(
        "--until-safe", action="store_true", help="do not stop at the interception: keep going, the evacuee "
        "guided by its escort, until every evacuee is safe or a casualty (stop_on_capture=false), up to the "
        "evaluation horizon of `fireevac evaluate` unless the step limit is set (the observed time then keeps the "
        "training scale, as evaluate runs it); the GIF and the replay both show the rescue"
    )  # fmt: skip
    p.add_argument("--no-progress", action="store_true", help="hide the progress bars")


# ----------------------------------------------------------------------------
# demo and simulate
# ----------------------------------------------------------------------------
def describe_episode(ep: Any) -> str:
    """Human-readable outcome of a recorded :class:`fireevac.render.Episode`."""
    from fireevac.core.outcome import MODE_NAMES

    info = ep.info
    lines = []
    for n in range(len(info["intercepted"])):
        who = f"evacuee {n}: " if len(info["intercepted"]) > 1 else ""
        first = int(info["first_seen"][n])
        seen = f"first seen at step {first}" if first >= 0 else "never seen by the rescuers"
        if info["intercepted"][n]:
            cap = int(info["capture_step"][n])
            after = {
                "safe": f", then guided to the safe zone by step {int(info['safe_step'][n])}",
                "casualty": ", then became a casualty while guided",
            }.get(MODE_NAMES[int(info["mode"][n])], "")
            lines.append(f"{who}intercepted by the LLR at step {cap} ({seen}; time to capture {cap} steps){after}")
        else:
            mode = MODE_NAMES[int(info["mode"][n])]
            fate = {
                "safe": f"reached the safe zone unaided at step {int(info['safe_step'][n])}",
                "casualty": "became a casualty",
            }.get(mode, "was still evacuating")
            lines.append(f"{who}not intercepted: the evacuee {fate} ({seen})")
        lines.append(f"{who}hazard-zone time {int(info['hazard_time'][n])} steps, final panic {info['panic'][n]:.2f}")
    lines.append(
        f"episode: {ep.outcome} after {ep.steps} steps, team return {ep.total_reward:.2f}, "
        f"{int(info['burning_cells'])} cells burning"
    )
    return "\n".join(lines)


def _run_simulation(args: argparse.Namespace, overrides: dict[str, Any], label: str) -> int:
    from fireevac.core.sim import Sim
    from fireevac.eval.scenarios import expand_all_radii
    from fireevac.render import RenderConfig, run_episode, write_gif

    out = check_output_path(args.out, ".gif")
    record = check_output_path(args.record, ".json") if args.record is not None else None
    if record is not None and record.resolve() == out.resolve():
        raise UsageError(f"--record and --out name the same file {str(out)!r}")
    if args.until_safe:
        overrides = {**overrides, **until_safe_overrides(overrides)}
    cfg = build_config(expand_all_radii(overrides, args.map))  # pair_radius=all, fire_radius=all: the whole map
    from fireevac.policies.registry import (
        FALLBACK_POLICY,
        POLICY_NAMES,
        SHIPPED_POLICIES,
        DefaultPolicy,
        needs_rescuers,
        resolve_policy,
    )

    learned = args.policy not in POLICY_NAMES or args.policy in SHIPPED_POLICIES
    if learned and (label == "demo" or isinstance(args.policy, DefaultPolicy)):
        missing = train_extra_missing()
        if missing:  # the showcase runs without the training extra: the scripted team instead
            print(f"fireevac: note: {train_extra_note(missing)}; running the {FALLBACK_POLICY} team instead of "
                  f"{policy_label(args.policy)}", file=sys.stderr)  # fmt: skip
            args.policy = FALLBACK_POLICY
    args.policy, note = resolve_policy(args.policy, args.map)
    if note:
        print(f"fireevac: note: {note}", file=sys.stderr)
    if not needs_rescuers(args.policy):
        cfg = SimConfig.from_kwargs(cfg, rescuers=())
    try:
        sim = Sim(1, map=args.map, scenario=args.scenario, config=cfg)
    except (MapError, ConfigError):
        raise
    except (TypeError, ValueError) as exc:  # a setting that passed validation but the core cannot use
        raise UsageError(f"cannot build the simulation with these settings: {exc}") from None
    try:
        render_cfg = (
            RenderConfig().for_map(sim.H, sim.W) if args.cell_px is None else RenderConfig(cell_px=args.cell_px)
        )
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    policy = make_policy(args.policy, sim, args.seed)
    progress = False if args.no_progress else None
    print(
        f"fireevac {label}: {args.policy} team, map {sim.city.name} ({sim.H}x{sim.W}), "
        f"scenario {sim.scenario.name}, seed {args.seed}"
    )
    meta = {"command": label, "policy": policy_label(args.policy), "until_safe": bool(args.until_safe)}
    ep = run_episode(sim, policy, args.seed, record=True, render_config=render_cfg, progress=progress,
                     replay=record is not None, replay_meta=meta)  # fmt: skip
    print(describe_episode(ep))
    try:
        write_gif(ep.frames, out, fps=args.fps, progress=progress)
    except OSError as exc:
        raise UsageError(f"cannot write {str(out)!r}: {exc.strerror or exc}") from None
    print(f"wrote {out} ({len(ep.frames)} frames at {args.fps:g} fps)")
    if record is not None and ep.replay is not None:
        from fireevac.render.replay import write_replay

        try:
            write_replay(ep.replay, record)
        except OSError as exc:
            raise UsageError(f"cannot write {str(record)!r}: {exc.strerror or exc}") from None
        print(f"wrote {record} (replay of {ep.steps} steps; `fireevac replay {record}` makes its HTML player)")
    return 0


def until_safe_overrides(overrides: dict[str, Any]) -> dict[str, Any]:
    """The settings ``--until-safe`` adds to ``overrides``: no stop at the interception and, unless
    ``overrides`` sets the step limit, the evaluation horizon, the observed time on the training
    scale (``fireevac.eval.runner.condition_config`` runs the rescue condition so)."""
    from fireevac.eval.runner import EvalConfig

    extra: dict[str, Any] = {"stop_on_capture": False}
    if "max_steps" not in overrides:
        extra["max_steps"] = EvalConfig().horizon
        if "obs_time_horizon" not in overrides:
            extra["obs_time_horizon"] = SimConfig().max_steps
    return extra


def add_demo_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``fireevac demo`` (all optional)."""
    _add_episode_arguments(p, out_default="demo.gif")
    add_set_argument(p, "; pair_radius=all and fire_radius=all draw over the whole map")


def run_demo(args: argparse.Namespace) -> int:
    """``fireevac demo``: one episode of the default (trained) team on the default map, printed and animated."""
    return _run_simulation(args, parse_assignments(args.overrides), "demo")


def add_simulate_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``fireevac simulate``."""
    _add_episode_arguments(p, out_default="episode.gif")
    p.add_argument(
        "--max-steps", type=positive_int, default=None, metavar="N", help="T_max, steps before truncation "
        "(default: the configuration's, 100)"
    )  # fmt: skip
    add_set_argument(p, "; pair_radius=all and fire_radius=all draw over the whole map")


def run_simulate(args: argparse.Namespace) -> int:
    """``fireevac simulate``: one episode of the chosen policy, with any settings, as a GIF."""
    overrides: dict[str, Any] = {}
    if args.max_steps is not None:
        overrides["max_steps"] = args.max_steps
    overrides.update(parse_assignments(args.overrides))
    return _run_simulation(args, overrides, "simulate")


register_command(
    "demo",
    "run one episode of the trained rescuer team on the default map and write demo.gif",
    add_demo_arguments,
    run_demo,
    description="Run one episode of the rescuer team (the shipped trained policy by default) on the default "
    "25x25 city, print "
    "whether the LLR intercepted the evacuee, after how many steps and when the evacuee was first seen, "
    "and write the animation to demo.gif in the current directory.",
)
register_command(
    "simulate",
    "run one episode of a policy with any settings and write it as an animated GIF",
    add_simulate_arguments,
    run_simulate,
    description="Run one episode of a rescuer-team policy on a map and scenario of your choice, with any "
    "simulation setting overridden by --set, print its outcome and write the animation.",
)
register_command(
    "replay",
    "turn a recorded replay (simulate --record, evaluate --record-dir) into one self-contained HTML player",
    "fireevac.render.viewer:add_replay_arguments",
    "fireevac.render.viewer:run_replay",
    description="Write one HTML file that plays a replay in any browser, offline: play/pause, step, scrubber, "
    "speed, layer toggles (terrain, fire, seen fire, fields of view, belief, paths, hidden truth), the step's "
    "numbers and small plots of panic and reward. Keys: space plays or pauses, left/right step, up/down change "
    "the speed. Schema of the replay and a tour of the player: docs/replay.md.",
)
register_command(
    "evaluate",
    "measure a policy over many episodes in Env-I..IV: a Table I row (or --json), per-episode records with --records",
    "fireevac.cli.evaluate:add_evaluate_arguments",
    "fireevac.cli.evaluate:run_evaluate",
    description="Run N episodes of a rescuer-team policy in one evaluation environment (Env-I..IV at radius r) "
    "under three conditions on the same seeds (rational, panic without rescuers, panic with rescuers), print "
    "the Table I metrics and the times to safety as mean ± standard error, and, with --records, write one CSV row per "
    "episode. "
    "Metric definitions: docs/evaluation.md.",
)
register_command(
    "reproduce",
    "regenerate the paper's Section V: Q1, Table I, the capture/improvement scatter, the radius sweep, report.md",
    "fireevac.cli.evaluate:add_reproduce_arguments",
    "fireevac.cli.evaluate:run_reproduce",
    description="Run Table I (Env-I..IV at r = 5) and the Env-IV sweep over r = 0..10 and all with one policy, then "
    "write the Q1 figure, Table I as Markdown and CSV, the scatter, the sweep figure, every episode's record "
    "and report.md (each result beside the paper's) into --out.",
)
register_command(
    "crowd-study",
    "rescued and casualty shares of the scripted team (and a trained one) over crowd sizes and LLR counts",
    "fireevac.eval.crowd:add_crowd_study_arguments",
    "fireevac.eval.crowd:run_crowd_study",
    description="Run the rescue condition (panic on, the team acting, intercepted evacuees guided to safety) for "
    "crowds of N in --crowds evacuees and teams of one HLR and L in --llrs LLRs on the same seeds, plus the "
    "no-rescuer baseline per N, and write a table (CSV, Markdown) and a figure of the rescued and casualty shares "
    "against team size into --out.",
)
register_command(
    "robustness-study",
    "win rate, capture time and rescued share of the rescuer teams under imperfect sensing and links",
    "fireevac.eval.robustness:add_robustness_study_arguments",
    "fireevac.eval.robustness:run_robustness_study",
    description="Run the rescue condition for each policy under the perfect world, each degradation of sensing "
    "and communication alone (missed detections, false alarms, bursty link loss, delay, position noise) and a "
    "combined field setting, on the same seeds, and write a table (CSV, Markdown) and a figure of the win rate "
    "with standard errors into --out.",
)
register_command(
    "generalist-study",
    "a learned policy (default: the shipped generalist) beside the scripted team and random actions on every world",
    "fireevac.cli.generalist_study:add_generalist_study_arguments",
    "fireevac.cli.generalist_study:run_generalist_study",
    description="Run the rescue condition with --policy (the shipped generalist unless a name or checkpoint is "
    "given), the scripted team and random actions on the same evaluation seeds in every row: the default map in "
    "Env-I..IV at r = 5, five generated cities of 20 to 64 cells held out of training, the Helsinki district, and "
    "crowds of 4 evacuees (1 HLR + 2 LLRs) and 16 (1 HLR + 4 LLRs); write the win rates (rescued shares for "
    "crowds) as CSV, Markdown (with the learned policy minus the scripted team) and a bar figure into --out. "
    "Details: docs/evaluation.md.",
)
register_command(
    "verify",
    "run the evacuation model's verification tests (ISO 20414, NIST TN 1822, RiMEA) and report pass or fail",
    "fireevac.cli.verify:add_verify_arguments",
    "fireevac.cli.verify:run_verify",
    description="Run every test of ISO 20414:2020, NIST TN 1822 and RiMEA's test cases that applies to this model "
    "(free walking, a corner, route choice and exit allocation, dynamic exit availability, fire-people "
    "interaction, herding, a bottleneck, maximum flow and a large room with a cell capacity, a parameter study, "
    "determinism, translation and mirror invariance), each on a "
    "purpose-built map, and print one line per test; --out writes results.json, report.md (with the clauses that "
    "do not apply and why) and the figures. Exit status: 0 if every test passed, 1 if one failed, 2 on a user "
    "mistake. Details: docs/verification.md.",
)
register_command(
    "train",
    "train the rescuer team with recurrent PPO (TorchRL, the paper's hyperparameters); a run folder under runs/",
    "fireevac.cli.train:add_train_arguments",
    "fireevac.cli.train:run_train",
    description="Train the centralized recurrent (LSTM) PPO team policy of paper Appendix A. Writes "
    "runs/<name>__<seed>__<time>/ with the resolved config, TensorBoard scalars and a CSV of them, periodic "
    "Env-I evaluations and atomic checkpoints; --resume continues a run. Details: docs/training.md.",
)
register_command(
    "import-osm",
    "convert an OpenStreetMap extract (.osm or .osm.pbf) into a map file and its scenario (needs the [osm] extra)",
    "fireevac.world.osm:add_import_osm_arguments",
    "fireevac.world.osm:run_import_osm",
    description="Read an OpenStreetMap extract (.osm XML or .osm.pbf), cut it to --bbox, project it to metres and "
    "rasterise it at --cell-size: buildings and water become Type I, trees and woods Type II, narrow alleys and "
    "covered footways Type III, malls, stations, covered markets and building passages Type IV, the rest open "
    "ground (the tag table, replaceable with --tags). Writes the map, with the source and the OpenStreetMap "
    "attribution in its comment lines, and its scenario next to it. Needs the optional extra: "
    'pip install -e ".[osm]". Details: docs/osm.md.',
)
register_command(
    "sweep",
    "run a grid of training runs and evaluation cells on Ray (a local Ray, or a cluster with --address)",
    "fireevac.cli.sweep:add_sweep_arguments",
    "fireevac.cli.sweep:run_sweep_command",
    description="Run every cell of a sweep file (training runs: settings x seeds; evaluation cells: policies x "
    "environments x radii x seeds) as Ray tasks on this machine's cores or on a Ray cluster, show progress as cells "
    "finish, and merge the results into results.csv and results.md (mean ± standard error across seeds). Cells "
    'already done in --out are not run again. Needs the ray extra (pip install -e ".[ray]"); file format and '
    "cluster recipe: docs/scaling.md.",
)
register_command(
    "plot-runs",
    "plot training runs' evaluation win rate against frames and wall-clock time (mean ± se per group)",
    "fireevac.train.curves:add_plot_runs_arguments",
    "fireevac.train.curves:run_plot_runs",
    description="Read the scalars.csv (or scalars.csv.gz) of training run folders, group the runs by a config "
    "setting (default: name, so the seeds of one recipe form a group) and draw the Env-I evaluation win rate "
    "as mean ± standard error across each group's runs against frames and against wall-clock time.",
)


# ----------------------------------------------------------------------------
# entry point
# ----------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    """The top-level parser with one subparser per registered command."""
    parser = argparse.ArgumentParser(
        prog="fireevac",
        description="UAV-assisted fire evacuation: a partially observable city with a panicking evacuee, "
        "a high-level (HLR) and a low-level (LLR) rescuer drone.",
    )
    parser.add_argument("--version", action="version", version=f"fireevac {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", title="commands")
    for cmd in COMMANDS:
        p = sub.add_parser(cmd.name, help=cmd.help, description=cmd.description or cmd.help)
        _resolve(cmd.add_arguments)(p)
        p.set_defaults(_command=cmd)
    return parser


def error(message: str) -> int:
    """Print a user-facing error the way every subcommand does; returns the exit code."""
    print(f"fireevac: error: {message}", file=sys.stderr)
    return EXIT_USAGE


_NEGATIVE_LIST = re.compile(r"-\d*\.?\d+(?:[eE][-+]?\d+)?(?:,\s*[-+]?\d*\.?\d+(?:[eE][-+]?\d+)?)+")
"""A comma-separated list of numbers whose first is negative (``--bbox -0.2,51.4,-0.1,51.5``)."""


def join_negative_lists(argv: Sequence[str]) -> list[str]:
    """``argv`` with each ``--option VALUE`` whose value is a list of numbers starting with a minus
    written ``--option=VALUE``: argparse takes such a value for an option and stops with "expected
    one argument" (a box west of Greenwich), while ``--bbox=...`` is read as meant."""
    out: list[str] = []
    for tok in argv:
        if out and out[-1].startswith("--") and "=" not in out[-1] and _NEGATIVE_LIST.fullmatch(tok):
            out[-1] = f"{out[-1]}={tok}"
        else:
            out.append(tok)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``fireevac`` console script; returns the exit code."""
    parser = build_parser()
    try:
        args = parser.parse_args(join_negative_lists(sys.argv[1:] if argv is None else argv))
    except SystemExit as exc:  # --help, --version and argparse's own usage errors
        return exc.code if isinstance(exc.code, int) else EXIT_USAGE
    cmd: Command | None = getattr(args, "_command", None)
    if cmd is None:
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    try:
        return int(_resolve(cmd.run)(args) or 0)
    except USER_ERRORS as exc:
        return error(str(exc))
    except ModuleNotFoundError as exc:
        if (exc.name or "").partition(".")[0] not in TRAIN_EXTRA:
            raise
        return error(f"fireevac {cmd.name}: {train_extra_note(exc.name.partition('.')[0])}")
    except FileNotFoundError as exc:
        return error(f"no such file: {exc.filename or exc}")
    except OSError as exc:  # a write that failed: a full or read-only disk
        return error(f"{exc.filename}: {exc.strerror}" if exc.filename else str(exc.strerror or exc))
    except KeyboardInterrupt:
        print("fireevac: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
