"""The learning curve of an example run: the training episodes' interception share against steps.

    python examples/plot_curve.py runs/cleanrl --out curve.png

Reads ``episodes.csv`` (``step`` and ``intercepted`` columns, as the examples write it; or
``episodes.csv.gz``) of each run folder given and plots the share of intercepted episodes in
consecutive blocks of ``--window`` episodes against the step at which the block's last episode
ended.  Where the folder's ``summary.json`` has the final evaluation (``eval_win_rate``,
``eval_random_win_rate``), the deterministic policy's win rate is marked at the last step and
random actions' drawn as a horizontal line.
"""

from __future__ import annotations

import argparse
import csv
import gzip
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def blocks(path: Path, window: int) -> tuple[list[int], list[float]]:
    """(last step, interception share) of each full block of ``window`` episodes in ``path`` (or, where it
    is missing, in ``path`` gzipped, as records keep it)."""
    gz = path.with_name(path.name + ".gz")
    with path.open() if path.is_file() or not gz.is_file() else gzip.open(gz, "rt") as f:
        rows = [(int(r["step"]), int(r["intercepted"])) for r in csv.DictReader(f)]
    steps, shares = [], []
    for i in range(0, len(rows) - window + 1, window):
        block = rows[i : i + window]
        steps.append(block[-1][0])
        shares.append(sum(w for _, w in block) / window)
    return steps, shares


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("runs", type=Path, nargs="+", help="run folders holding episodes.csv (and summary.json)")
    p.add_argument("--out", type=Path, required=True, help="the PNG to write")
    p.add_argument("--window", type=int, default=500, help="episodes per point")
    p.add_argument("--title", default="CleanRL-style PPO on fireevac.VectorEnv")
    a = p.parse_args(argv)
    fig, ax = plt.subplots(figsize=(7, 4))
    for run in a.runs:
        steps, shares = blocks(run / "episodes.csv", a.window)
        (line,) = ax.plot(steps, shares, label=f"{run.name}: training episodes (sampled actions)")
        summary_path = run / "summary.json"
        summary = json.loads(summary_path.read_text()) if summary_path.is_file() else {}
        if "eval_win_rate" in summary:
            n = summary["eval_episodes"]
            ax.plot([summary["steps"]], [summary["eval_win_rate"]], "o", color=line.get_color(),
                    label=f"{run.name}: deterministic, {n} Env-I episodes")  # fmt: skip
            ax.axhline(summary["eval_random_win_rate"], ls="--", color=line.get_color(), alpha=0.6,
                       label=f"{run.name}: random actions, the same {n} episodes")  # fmt: skip
    ax.set_xlabel("environment steps")
    ax.set_ylabel(f"interception share (blocks of {a.window} episodes)")
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.set_title(a.title)
    ax.legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    a.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(a.out, dpi=110)


if __name__ == "__main__":
    main()
