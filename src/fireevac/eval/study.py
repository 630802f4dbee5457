"""What the studies of ``fireevac.eval`` share (the crowd, robustness and generalist studies): the
ranges of their common settings, their result, and the command-line run of one with a progress bar."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fireevac.config import MAX_SEED, MAX_STEPS, Range

STUDY_RANGES: dict[str, Range] = {
    "episodes": Range(1, MAX_STEPS, integer=True),
    "seed": Range(0, MAX_SEED, integer=True),
    "batch_size": Range(1, 65536, integer=True),
    "horizon": Range(1, MAX_STEPS, integer=True),
    "policy_seed": Range(0, MAX_SEED, integer=True),
    "dpi": Range(10, 1200, integer=True),
}
"""Ranges of the settings every study config has (each adds its own to ``declare_ranges``)."""


@dataclass
class StudyResult:
    """What a study measured and wrote."""

    rows: list[dict[str, Any]]
    """One per row of its table, in table order."""
    files: dict[str, Path] = field(default_factory=dict)
    """The files written, by artefact (the study's ``*_ARTEFACTS``)."""
    wall_s: float = 0.0
    """Seconds the study took."""


def add_study_run_arguments(parser: argparse.ArgumentParser, defaults: Any, per: str) -> None:
    """The options every study takes for its episodes: ``--episodes`` (``per`` says per what), ``--seed``,
    ``--batch-size`` (defaults from the study's config ``defaults``) and ``--no-progress``."""
    from fireevac.cliutil import non_negative_int, positive_int

    parser.add_argument("--episodes", type=positive_int, default=defaults.episodes, metavar="E",
                        help=f"episodes per {per} (default: %(default)s)")  # fmt: skip
    parser.add_argument("--seed", type=non_negative_int, default=defaults.seed, metavar="S",
                        help="first episode seed; every row runs seeds S..S+E-1 (default: %(default)s)")  # fmt: skip
    parser.add_argument("--batch-size", type=positive_int, default=defaults.batch_size, metavar="B",
                        help="episodes simulated at once (default: %(default)s)")  # fmt: skip
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def run_study_command(
    name: str,
    total: int,
    no_progress: bool,
    study: Callable[[Callable[[int], Any]], StudyResult],
    table: Callable[[list[dict[str, Any]]], str],
) -> int:
    """Run ``study`` (called with a progress callback taking a number of episodes done) under a progress
    bar of ``total`` episodes, print its ``table``, the files it wrote and its time; an evaluation or
    policy error is a :class:`~fireevac.cliutil.UsageError` (a message, exit 2).  Returns 0."""
    from tqdm import tqdm

    from fireevac.cliutil import UsageError
    from fireevac.eval.scenarios import EvalError
    from fireevac.policies.registry import PolicyError

    bar = tqdm(total=total, desc=name, unit="episode", file=sys.stderr, disable=True if no_progress else None,
               leave=False, dynamic_ncols=True)  # fmt: skip
    try:
        res = study(bar.update)
    except (EvalError, PolicyError) as exc:
        raise UsageError(str(exc)) from None
    finally:
        bar.close()
    print(table(res.rows), end="")
    for path in res.files.values():
        print(f"wrote {path}")
    print(f"{name}: {len(res.rows)} rows in {res.wall_s:.0f} s")
    return 0
