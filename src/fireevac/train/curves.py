"""Learning curves of training runs: ``fireevac plot-runs RUN_DIR... --out curves.png``.

Reads each run folder's ``scalars.csv`` (or ``scalars.csv.gz``, as ``records/runs/`` keeps them) and
``config.yaml``, groups the runs (by default by the run's ``name`` setting: the seeds of one recipe
form a group) and draws the evaluation win rate (``eval/win_rate``, deterministic Env-I episodes on
the validation seeds) as mean ± standard error across the runs of each group, against frames and
against wall-clock time.  Wall-clock time counts from the start of the run: from the run's own clock
where it logged one (``charts/elapsed_s``), else from its first logged value, with a warm start's own
duration (``imitation/wall_time``) added before its first PPO frame.

Runs of a group are put on a common axis by carrying each run's last value forward (a step
function) and dropping it beyond its last evaluation; the standard error needs two runs or more.
"""

from __future__ import annotations

import argparse
import csv
import io
import warnings
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fireevac.atomic import atomic_write
from fireevac.cliutil import check_output_path
from fireevac.config import ConfigError
from fireevac.reading import read_text, read_yaml

METRIC = "eval/win_rate"
"""The scalar the curves show by default."""
ELAPSED = "charts/elapsed_s"
"""The scalar of a run's own seconds since it started (its trainer's clock, a time budget's): where a run
logged it, its wall-clock axis starts at the run's start rather than at its first logged value."""


@dataclass
class RunCurve:
    """One run's curve: ``frames`` and ``wall`` (seconds since the run started) of each value."""

    path: Path
    group: str
    frames: np.ndarray
    wall: np.ndarray
    values: np.ndarray


def _read_scalars(run: Path) -> list[dict[str, str]]:
    plain, packed = run / "scalars.csv", run / "scalars.csv.gz"
    if plain.is_file():
        path, text = plain, read_text(plain, "training scalars")
    elif packed.is_file():
        path, text = packed, read_text(packed, "training scalars", packed=True)
    else:
        raise ConfigError(f"{run}: not a training run folder (no scalars.csv or scalars.csv.gz)")
    reader = csv.DictReader(io.StringIO(text))
    try:
        rows = list(reader)
    except csv.Error as e:  # a field past csv.field_size_limit(), a stray quote
        raise ConfigError(f"{path}: unreadable CSV (line {reader.line_num}: {e})") from None
    if rows and not {"frames", "wall_time", "tag", "value"} <= set(rows[0]):
        raise ConfigError(f"{path}: lacks the columns frames, wall_time, tag, value")
    return rows


def _read_config(run: Path) -> dict:
    """The run's ``config.yaml`` as a mapping ({} without one)."""
    path = run / "config.yaml"
    if not path.is_file():
        return {}
    config = read_yaml(path, "run configuration")
    if config is None:
        return {}
    if not isinstance(config, dict):
        raise ConfigError(f"{path}: a {type(config).__name__}, not a mapping of settings (key: value lines)")
    return config


def _group_name(run: Path, config: dict, group_by: str) -> str:
    """The value of setting ``group_by`` as a group name (the run folder's name before ``__`` without it)."""
    if group_by not in config:
        return run.name.split("__")[0]
    value = config[group_by]
    if value is not None and not isinstance(value, str | int | float | bool):  # str() of an alias bomb is gigabytes
        raise ConfigError(f"{run / 'config.yaml'}: setting {group_by!r} is a {type(value).__name__}, "
                          f"not one value to group by (choose another --group-by)")  # fmt: skip
    return str(value)


def load_run(run: str | Path, metric: str = METRIC, group_by: str = "name") -> RunCurve:
    """The curve of ``metric`` in run folder ``run``; its group is the config's ``group_by`` setting."""
    run = Path(run)
    if not run.is_dir():
        raise ConfigError(f"{run}: no such run folder")
    rows = _read_scalars(run)
    group = _group_name(run, _read_config(run), group_by)
    try:
        times = [float(r["wall_time"]) for r in rows]
        warm = sum(float(r["value"]) for r in rows if r["tag"] == "imitation/wall_time")
        picked = [(int(r["frames"]), float(r["wall_time"]), float(r["value"])) for r in rows if r["tag"] == metric]
        clock = [float(r["wall_time"]) - float(r["value"]) for r in rows if r["tag"] == ELAPSED]
    except (TypeError, ValueError) as e:
        raise ConfigError(f"{run}: unreadable scalars.csv ({e})") from None
    if not picked:
        raise ConfigError(f"{run}: no {metric!r} values (was the run evaluated? eval_interval > 0)")
    # a resumed run logs a checkpoint's frames again: keep the last value per frame count
    by_frames = {f: (w, v) for f, w, v in picked}
    frames = np.array(sorted(by_frames), dtype=np.int64)
    start = min(times) - warm
    if clock:  # the run logged its own elapsed seconds: its start, trainer setup and first batch included
        start = min(clock)
    wall = np.array([by_frames[f][0] - start for f in frames])
    values = np.array([by_frames[f][1] for f in frames])
    return RunCurve(run, group, frames, wall, values)


def seconds_to(curve: RunCurve, threshold: float) -> float | None:
    """The wall-clock seconds at which ``curve`` first reached ``threshold`` (None if it never did)."""
    hit = np.flatnonzero(curve.values >= threshold)
    return float(curve.wall[hit[0]]) if hit.size else None


def group_stats(curves: list[RunCurve], axis: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(x, mean, standard error, runs) of curves on the union of their x values (``axis``: ``frames``
    or ``wall``), each run's value carried forward up to its last point; se is NaN with one run."""
    xs = np.unique(np.concatenate([getattr(c, axis) for c in curves]).astype(np.float64))
    vals = np.full((len(curves), len(xs)), np.nan)
    for i, c in enumerate(curves):
        x = getattr(c, axis).astype(np.float64)
        idx = np.searchsorted(x, xs, side="right") - 1
        ok = (idx >= 0) & (xs <= x[-1])
        vals[i, ok] = c.values[idx[ok]]
    n = np.sum(~np.isnan(vals), axis=0)
    mean = np.nanmean(np.where(n > 0, vals, 0.0), axis=0)
    with warnings.catch_warnings(), np.errstate(invalid="ignore", divide="ignore"):
        warnings.simplefilter("ignore", RuntimeWarning)  # columns with one run: no spread
        sd = np.nanstd(vals, axis=0, ddof=1) if len(curves) > 1 else np.full(len(xs), np.nan)
        se = np.where(n >= 2, sd / np.sqrt(np.maximum(n, 1)), np.nan)
    return xs, mean, se, n


def value_label(metric: str, group_sizes: list[int]) -> str:
    """The value axis's label: ``metric``, with "mean ± se across runs" where a line is several runs'."""
    return f"{metric} (mean ± se across runs)" if max(group_sizes, default=1) > 1 else metric


def plot_runs(curves: list[RunCurve], out: str | Path, metric: str = METRIC, target: float | None = 0.71) -> Path:
    """Draw ``metric`` of ``curves`` grouped (mean ± se) against frames and wall-clock time into ``out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups: dict[str, list[RunCurve]] = defaultdict(list)
    for c in curves:
        groups[c.group].append(c)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), dpi=120, sharey=True)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, (name, members) in enumerate(groups.items()):
        color = colors[i % len(colors)]
        for ax, axis, scale in ((axes[0], "frames", 1e-6), (axes[1], "wall", 1 / 60)):
            x, mean, se, _ = group_stats(members, axis)
            ax.step(x * scale, mean, where="post", color=color, label=f"{name} ({len(members)} run(s))")
            if len(members) > 1:
                ax.fill_between(x * scale, mean - se, mean + se, step="post", color=color, alpha=0.25, lw=0)
    for ax, label in ((axes[0], "frames (millions)"), (axes[1], "wall-clock time (minutes)")):
        ax.set_xlabel(label)
        ax.grid(alpha=0.3)
        if target is not None:
            ax.axhline(target, color="grey", ls=":", lw=1)
    axes[0].set_ylabel(value_label(metric, [len(m) for m in groups.values()]))
    axes[0].legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    image = io.BytesIO()
    try:
        fig.savefig(image, format=Path(out).suffix.lstrip(".").lower() or "png")
    finally:
        plt.close(fig)
    # written whole or not at all: a full disk leaves the previous figure, and the message names the file
    return atomic_write(out, lambda f: f.write(image.getbuffer()))


def add_plot_runs_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("runs", nargs="+", metavar="RUN_DIR", help="training run folders (runs/<name>__<seed>__<time>)")
    p.add_argument("--out", default="curves.png", help="image to write (default: curves.png)")
    p.add_argument("--metric", default=METRIC, help=f"scalar tag to plot (default: {METRIC})")
    p.add_argument("--group-by", default="name",
                   help="config setting whose value groups the runs into one line each (default: name)")  # fmt: skip
    p.add_argument("--target", type=float, default=0.71,
                   help="draw a horizontal line at this value (default: 0.71, the paper's Env-I win rate)")  # fmt: skip


def run_plot_runs(args: argparse.Namespace) -> int:
    out = check_output_path(args.out, ".png")
    curves = [load_run(r, args.metric, args.group_by) for r in args.runs]
    plot_runs(curves, out, args.metric, args.target)
    for c in curves:
        best = int(np.argmax(c.values))
        print(f"{c.path}: group {c.group!r}, {len(c.values)} values, best {c.values[best]:.3f} at "
              f"{c.frames[best]:,} frames, last {c.values[-1]:.3f} at {c.frames[-1]:,}")  # fmt: skip
    print(f"wrote {out}")
    return 0
