"""``fireevac train``: the command-line entry of recurrent PPO training.

``fireevac train [--recipe NAME] [--config FILE] [--set key=value ...] [--resume RUN_DIR]``
creates ``runs/<name>__<seed>__<time>/`` with the resolved ``config.yaml``,
TensorBoard scalars, ``scalars.csv`` (frames, wall time, tag, value),
periodic Env-I evaluations and ``checkpoints/``.  ``--resume`` continues a
run from its newest intact checkpoint to the same total; there ``--set`` may
only change ``total_frames``.  A bad setting, checkpoint or run folder, and a
write that fails (a full disk), print ``fireevac: error: ...`` and exit 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from fireevac.cliutil import UsageError, train_extra_missing, train_extra_note
from fireevac.config import ConfigError


def field_docs(cls: type) -> dict[str, str]:
    """The docstring under each field of a dataclass (read from its source)."""
    import ast
    import inspect
    import textwrap

    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    body = tree.body[0].body
    out: dict[str, str] = {}
    for node, nxt in zip(body, body[1:], strict=False):
        named = isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
        doc = isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant) and isinstance(nxt.value.value, str)
        if named and doc:
            out[node.target.id] = " ".join(nxt.value.value.split())
    return out


def settings_help() -> str:
    """Every training setting with its default, its allowed values and its docstring, for ``--help``."""
    import dataclasses

    from fireevac.config import allowed_range
    from fireevac.train.config import IMITATION_SHARED as shared
    from fireevac.train.config import ImitationConfig, TrainConfig
    from fireevac.train.model import ModelConfig

    lines = ["settings (--set KEY=VALUE, or keys of a --config YAML file):"]
    sections = (("", TrainConfig, TrainConfig()), ("model.", ModelConfig, ModelConfig()))
    sections += (("imitation.", ImitationConfig, ImitationConfig()),)
    for prefix, cls, obj in sections:
        docs = field_docs(cls)
        for f in dataclasses.fields(cls):
            if f.name in ("model", "imitation") or (prefix == "imitation." and f.name in shared):
                continue
            value = getattr(obj, f.name)
            allowed = allowed_range(obj, f.name)
            lines.append(f"  {prefix}{f.name} = {value!r}" + (f"  ({allowed.describe()})" if allowed else ""))
            lines.append(f"      {docs.get(f.name, '')}")
    lines.append("  sim.<key> = ...")
    lines.append("      a simulation setting (fireevac simulate --set), e.g. sim.max_steps=100, sim.fire.p_fire=0.2")
    return "\n".join(lines)


def add_train_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``fireevac train`` to ``parser`` (and list every setting in its help)."""
    from fireevac.train.recipes import RECIPES, recipes_help

    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    missing = train_extra_missing()  # the settings' list reads the trainer's classes, which import torch
    parser.epilog = recipes_help() + "\n\n" + (train_extra_note(missing) if missing else settings_help())
    parser.add_argument(
        "--recipe",
        choices=list(RECIPES),
        help="start from a shipped recipe's settings (listed below; --config and --set override them)",
    )
    parser.add_argument(
        "--config", metavar="FILE", help="YAML file of training settings (see TrainConfig), applied after --recipe"
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override one setting, e.g. --set total_frames=20480 --set model.lstm_hidden=128 (repeatable)",
    )
    parser.add_argument(
        "--resume", metavar="RUN_DIR", help="continue the run in RUN_DIR from its newest intact checkpoint"
    )
    parser.add_argument(
        "--init",
        metavar="CHECKPOINT",
        help="start from the network weights (and model sizes) of a checkpoint, e.g. an imitation warm start",
    )
    parser.add_argument(
        "--run-dir", metavar="DIR", help="write the new run here instead of runs/<name>__<seed>__<time>"
    )
    parser.add_argument("--print-config", action="store_true", help="print the resolved config as YAML and exit")


def check_run_dir(run_dir: Path, create: bool) -> None:
    """Refuse, before any training, a run folder that cannot be written (a read-only or full disk, a
    path through a file); ``create`` makes it (a new run), else it must exist (``--resume``)."""
    import tempfile

    try:
        if create:
            run_dir.mkdir(parents=True, exist_ok=True)
        elif not run_dir.is_dir():
            raise UsageError(f"no run folder {run_dir} to resume")
        with tempfile.TemporaryFile(dir=run_dir):
            pass
    except OSError as e:
        raise UsageError(f"cannot write the run folder {run_dir}: {e.strerror or e}") from None


def run_train(args: argparse.Namespace) -> int:
    """Run ``fireevac train``; returns the exit status: 2 (``fireevac: error: ...``) on a bad config,
    checkpoint or run folder, or a failed write (a full disk), 130 when interrupted."""
    from fireevac.settings import parse_assignments
    from fireevac.train.checkpoint import CheckpointError, latest_checkpoint
    from fireevac.train.config import TrainConfig, with_init_model
    from fireevac.train.ppo import new_run_dir, resume, train
    from fireevac.train.recipes import recipe_settings
    from fireevac.train.worlds import refuse_held_out_maps

    run_dir = None
    try:
        if args.resume:
            if args.config or getattr(args, "init", None) or getattr(args, "recipe", None):
                raise ConfigError(
                    "--resume continues a run with its own config; do not pass --recipe, --config or --init"
                )
            settings = parse_assignments(args.overrides)
            if set(settings) - {"total_frames"}:
                raise ConfigError(f"--resume only accepts --set total_frames=N, got --set {', '.join(settings)}")
            total = TrainConfig().with_overrides(settings).total_frames if settings else None
            run_dir = Path(args.resume)
            check_run_dir(run_dir, create=False)
            run_dir, final = resume(run_dir, total_frames=total)
        else:
            cfg = TrainConfig()
            if getattr(args, "recipe", None):
                cfg = cfg.with_overrides(recipe_settings(args.recipe))
            if args.config:
                cfg = TrainConfig.from_yaml(args.config, base=cfg)
            cfg = cfg.with_overrides(args.overrides)
            if getattr(args, "init", None):
                cfg = with_init_model(dataclasses.replace(cfg, init_checkpoint=str(args.init)))
            if args.print_config:
                print(cfg.to_yaml(), end="")
                return 0
            refuse_held_out_maps(cfg)  # before the run folder is made (the trainer checks again)
            run_dir = Path(args.run_dir) if args.run_dir else new_run_dir(cfg)
            check_run_dir(run_dir, create=True)
            run_dir, final = train(cfg, run_dir)
    except (UsageError, ConfigError, CheckpointError, ValueError) as e:
        return _error(str(e))
    except OSError as e:  # a write that failed mid-run: a full disk, a folder made read-only
        where = e.filename or (f"a file of the run folder {run_dir}" if run_dir is not None else None)
        return _error(f"{where}: {e.strerror or e}" if where else str(e.strerror or e))
    except KeyboardInterrupt:
        last = latest_checkpoint(run_dir) if run_dir is not None else None
        hint = f"; continue from {last.name} with: fireevac train --resume {run_dir}" if last else ""
        print(f"fireevac train: interrupted{hint}", file=sys.stderr)
        return 130
    win = final.get("win_rate")
    cap = final.get("capture_time")
    msg = f"run folder: {run_dir}\nfinal Env-I evaluation: win rate {win:.3f}"
    if "rescued_share" in final:  # several evacuees
        msg += f", rescued share {final['rescued_share']:.3f}"
    if cap is not None:
        msg += f", capture time {cap:.1f} steps"
    if final.get("elapsed_s") is not None:
        msg += f"\ntrained {int(final['frames'])} frames in {final['elapsed_s']:.0f} s"
    if "policy_frames" in final:
        metric = next(m for m in ("worlds_score", "win_rate", "rescued_share") if f"policy_{m}" in final)
        what = "mean score over the worlds" if metric == "worlds_score" else f"Env-I {metric.replace('_', ' ')}"
        msg += (
            f"\npolicy: {run_dir / 'policy.pt'} ({what} {final['policy_' + metric]:.3f} on"
            f" the validation seeds, after {int(final['policy_frames'])} PPO frames)"
        )
    print(msg)
    return 0


def _error(message: str) -> int:
    """Report a user-facing error the way every ``fireevac`` command does (exit status 2)."""
    print(f"fireevac: error: {message}", file=sys.stderr)
    return 2
