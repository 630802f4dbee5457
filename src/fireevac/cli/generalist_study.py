"""``fireevac generalist-study``: the generalist (or any policy) beside the scripted team and random
actions on every row of :mod:`fireevac.eval.generalist_study`."""

from __future__ import annotations

import argparse

from fireevac.cliutil import UsageError
from fireevac.eval.generalist_study import (
    BASELINES,
    ROW_NAMES,
    STUDY_ARTEFACTS,
    GeneralistStudyConfig,
    generalist_study,
    markdown_table,
    select_rows,
)
from fireevac.eval.study import add_study_run_arguments

_DEFAULTS = GeneralistStudyConfig()


def _names(values: list[str] | None) -> list[str] | None:
    """Repeated options of comma lists, flattened (None: not given)."""
    if values is None:
        return None
    return [v.strip() for item in values for v in item.split(",") if v.strip()]


def add_generalist_study_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``fireevac generalist-study``."""
    d = _DEFAULTS
    parser.add_argument(
        "--out",
        default="generalist_study",
        metavar="DIR",
        help=f"directory for {', '.join(STUDY_ARTEFACTS.values())}, replaced whole at the end; it must be "
        "missing, empty or an earlier generalist study's output (default: %(default)s)",
    )
    parser.add_argument(
        "--policy",
        action="append",
        default=None,
        metavar="NAME|PATH[,...]",
        help="the learned policy (or policies) to compare: a policy name (generalist, trained, ppo-fast, ...) or "
        f"a training checkpoint or run folder; repeatable or a comma list; {' and '.join(BASELINES)} always run "
        "beside it (default: generalist, the shipped one)",
    )
    parser.add_argument(
        "--rows",
        action="append",
        default=None,
        metavar="ROW[,...]",
        help=f"the study rows to run, repeatable or a comma list, of: {', '.join(ROW_NAMES)} (default: all)",
    )
    add_study_run_arguments(parser, d, "row and policy")


def _check_policies(specs: list[str]) -> tuple[str, ...]:
    """The policies to compare, each refused (UsageError) unless it can be loaded."""
    from fireevac.policies.registry import PolicyError, check_policy, shipped_policy_path

    if not specs:
        raise UsageError("--policy needs at least one policy name or checkpoint path")
    for spec in specs:
        if spec == "generalist" and not shipped_policy_path("generalist").is_file():
            raise UsageError(
                f"the generalist policy is not shipped yet (no {shipped_policy_path('generalist')}): give a trained "
                "generalist's checkpoint with --policy PATH (train one with fireevac train --set "
                "model.architecture=generalist)"
            )
        try:
            check_policy(spec)
        except PolicyError as exc:
            raise UsageError(str(exc)) from None
    return tuple(dict.fromkeys(specs))


def run_generalist_study(args: argparse.Namespace) -> int:
    """``fireevac generalist-study``: the table and the figure, then where they went."""
    from fireevac.config import ConfigError
    from fireevac.eval.study import run_study_command

    try:
        rows = select_rows(_names(args.rows))
    except ValueError as exc:
        raise UsageError(f"{exc}: --rows takes a comma list of {', '.join(ROW_NAMES)}") from None
    policies = _check_policies(_names(args.policy) or ["generalist"])
    try:
        config = GeneralistStudyConfig(episodes=args.episodes, seed=args.seed, batch_size=args.batch_size)
    except (ConfigError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    runs = len(set(policies) | set(BASELINES))
    return run_study_command(
        "generalist study",
        len(rows) * runs * config.episodes,
        args.no_progress,
        lambda progress: generalist_study(args.out, config, policies, rows, progress=progress),
        lambda rows: markdown_table(rows, config),
    )
