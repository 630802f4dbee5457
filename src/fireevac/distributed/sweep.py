"""``fireevac sweep SWEEP.yaml``: a grid of training runs and evaluation cells on Ray.

A sweep file (YAML) has up to two sections, ``train`` and ``evaluate``, and an optional ``ray``
section (``cpus_per_task``, ``max_retries``: :class:`~fireevac.distributed.cluster.RayConfig`)::

    name: lr-study                    # optional: the title of the results
    train:                            # settings x seeds, each a `fireevac train` run folder
      settings: {warm_start: none, total_frames: 200000}  # every run (keys as in `fireevac train --config`)
      grid: {lr: [3.0e-4, 1.0e-4], model.lstm_hidden: [64, 128]}   # every combination
      seeds: [1, 2, 3]
    evaluate:                         # policies x environments x radii x seeds
      policies: [scripted, trained, runs/x/policy.pt]
      envs: [I, IV]
      radii: [5, all]                 # Env-I has no radius: it runs once
      seeds: [0, 1000, 2000]          # first episode seed of each replicate
      episodes: 100                   # per replicate (seeds s .. s + episodes - 1)

Every *cell* (one training run, or one policy in one environment at one radius on one replicate's
seeds) is a Ray task (:func:`fireevac.distributed.cluster.run_tasks`).  Its result is saved in
``OUT/cells/<id>.json`` as soon as it finishes, so a sweep that is interrupted, fails in a cell or is
run again skips the cells it has (the id is a digest of everything the cell's result depends on, so
a changed setting runs anew).  A training cell writes its run folder in ``OUT/runs/<id>/``; run again
after its worker died, it continues from the run's newest checkpoint.  At the end the results are
merged: ``results.csv`` (one row per cell), ``results.md`` (mean ± standard error across the seeds
of each group: a policy in one environment at one radius, or one training setting) and, for the
evaluation cells, every episode's record in ``episodes.csv``.

Mistakes in the file are :class:`~fireevac.cliutil.UsageError` s naming the key (exit 2), found
before Ray starts: among them a grid that lists a value twice (two runs that would be one) and a
grid of more than :data:`MAX_SWEEP_CELLS` cells.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import os
import re
import shutil
import socket
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from fireevac.atomic import check_out_folder
from fireevac.cliutil import UsageError
from fireevac.config import SimConfig, build_config
from fireevac.distributed.cluster import RayConfig, Task, TaskFailure, portable_path
from fireevac.eval.metrics import TABLE_I, format_stat, mean_se
from fireevac.settings import ConfigError, from_mapping, read_yaml, unknown_key

TOP_KEYS = ("name", "train", "evaluate", "ray")
"""Keys of a sweep file."""
TRAIN_KEYS = ("settings", "grid", "seeds")
"""Keys of its ``train`` section."""
EVAL_KEYS = ("policies", "envs", "radii", "seeds", "episodes", "batch_size", "horizon", "map", "scenario", "sim")
"""Keys of its ``evaluate`` section (``episodes``, ``batch_size``, ``horizon``: as in ``EvalConfig``)."""
RAY_KEYS = ("cpus_per_task", "max_retries")
"""Keys of its ``ray`` section (:class:`~fireevac.distributed.cluster.RayConfig`)."""
EVAL_METRICS = (*TABLE_I, ("percent_improvement", "Percent improvement (%)", 100.0))
"""Metrics of an evaluation cell in ``results.csv`` and ``results.md``: key, header, scale."""
TRAIN_METRICS = (
    ("win_rate", "Final Env-I win rate (%)", 100.0),
    ("capture_time", "Capture time", 1.0),
    ("policy_win_rate", "policy.pt win rate (%)", 100.0),
)
"""Metrics of a training cell (its final and its best Env-I validation evaluation): key, header, scale."""
RESULT_COLUMNS = (
    "kind", "cell", "id", "group", "seed", "policy", "env", "radius", "episodes",
    *(k for k, _, _ in EVAL_METRICS), "frames", "policy_frames", "policy_win_rate", "wall_s", "run_dir",
)  # fmt: skip
"""Columns of ``results.csv`` (rates in percent, as in Table I; blank where a kind has no such value)."""
FORMAT = "fireevac-sweep-cell"
"""``format`` of a saved cell result."""
MAX_SWEEP_CELLS = 10_000
"""The most cells (training runs and evaluation cells, seeds counted) a sweep file may make.  A grid
is a product, so a few keys of ten values reach millions of cells, each of which takes some
milliseconds to validate and a task to run; such a file is refused before any cell is built, with
its count.  Larger studies are several sweeps (each with its own output folder)."""
PROGRESS_CELLS = 200
"""Building more cells than this shows a progress bar (on stderr, when it is a terminal)."""


class SweepError(UsageError):
    """A mistake in a sweep file or its output folder (``fireevac: error: ...``, exit 2)."""


# ----------------------------------------------------------------------------
# cells
# ----------------------------------------------------------------------------
@dataclass(frozen=True)
class Cell:
    """One task of a sweep: a training run or an evaluation cell."""

    kind: str
    """``"train"`` or ``"eval"``."""
    name: str
    """How progress, errors and tables name it (``"eval scripted Env-IV r=5 seed=0"``)."""
    id: str
    """File-name-safe key: readable part and a digest of everything its result depends on."""
    group: str
    """Cells of one group differ only by seed; ``results.md`` has one row per group."""
    seed: int
    fn: str
    """Name of the task function of this module the worker runs (looked up when the sweep runs)."""
    args: tuple
    meta: dict = field(default_factory=dict)
    """Columns of ``results.csv`` known before it runs (policy, env, radius, episodes)."""


def _digest(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:10]


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._=+-]+", "_", text).strip("_")[:80]


@dataclass
class Sweep:
    """A validated sweep file: its cells in order and how to run them."""

    path: Path
    name: str
    cells: list[Cell]
    ray: RayConfig
    text: str
    """The file as given (copied into the output folder)."""


def _where(path: Path, key: str) -> str:
    return f"sweep file {str(path)!r}, {key}"


def _mapping(value: Any, path: Path, key: str, allowed: tuple[str, ...]) -> dict:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise SweepError(f"{_where(path, key)}: expected a mapping with keys {', '.join(allowed)}, got {value!r}")
    _string_keys(value, path, key)
    unknown = [k for k in value if k not in allowed]
    if unknown:
        raise SweepError(f"{_where(path, key)}: {unknown_key(unknown[0], allowed, 'key', listing=True)}")
    return value


def _string_keys(value: dict, path: Path, key: str) -> None:
    """A :class:`SweepError` naming ``key`` if a key of the mapping ``value`` is not a string (YAML
    reads ``?``, ``1:`` or ``null:`` as keys of other types)."""
    for k in value:
        if not isinstance(k, str):
            raise SweepError(f"{_where(path, key)}: keys are setting names (text), got {k!r}")


def _list(value: Any, path: Path, key: str, *, required: bool = True) -> list:
    if value is None and not required:
        return []
    if isinstance(value, str | int | float) and not isinstance(value, bool):
        value = [value]
    if not isinstance(value, list) or (required and not value):
        raise SweepError(f"{_where(path, key)}: expected a non-empty list, got {value!r}")
    return value


def _seeds(value: Any, path: Path, key: str) -> list[int]:
    from fireevac.settings import MAX_SEED

    seeds = _list(value, path, key)
    for s in seeds:
        if isinstance(s, bool) or not isinstance(s, int) or not 0 <= s <= MAX_SEED:
            raise SweepError(f"{_where(path, key)}: seeds must be integers >= 0 and <= {MAX_SEED}, got {s!r}")
    if len(set(seeds)) != len(seeds):
        raise SweepError(f"{_where(path, key)}: seeds repeat ({seeds})")
    return seeds


def _check_count(counts: list[tuple[str, int]], path: Path, key: str) -> int:
    """The product of ``counts`` ((what, how many) per axis), or a :class:`SweepError` naming ``key``
    and the count when it is past :data:`MAX_SWEEP_CELLS`."""
    n = math.prod(c for _, c in counts)
    if n > MAX_SWEEP_CELLS:
        shown = " x ".join(f"{c} {what}" for what, c in counts)
        raise SweepError(f"{_where(path, key)}: the grid makes {n:,} cells ({shown}), more than the "
                         f"{MAX_SWEEP_CELLS:,} a sweep may hold: split it into smaller sweeps")  # fmt: skip
    return n


def _no_repeats(values: list, path: Path, key: str) -> None:
    """A :class:`SweepError` naming ``key`` and the value if a grid lists a value twice (the two
    runs would be one)."""
    shown = [_show(v) for v in values]
    for i, v in enumerate(shown):
        if v in shown[:i]:
            raise SweepError(f"{_where(path, key)}: the value {v} is listed twice ({_show(values)}); each value "
                             "makes its own runs, so give it once")  # fmt: skip


def _bar(total: int, what: str, progress: bool | None) -> Any:
    """A progress bar (stderr) for building ``total`` cells: off for a few cells or ``progress`` False,
    with None only when stderr is a terminal."""
    from tqdm import tqdm

    off = progress is False or total <= PROGRESS_CELLS
    return tqdm(total=total, desc=f"building {what} cells", unit=" cells", leave=False, file=sys.stderr,
                disable=True if off else None if progress is None else False, mininterval=0.5)  # fmt: skip


def _show(value: Any) -> str:
    return yaml.safe_dump(value, default_flow_style=True, width=1 << 20).strip().removesuffix("...").strip()


def _train_cells(section: dict, path: Path, progress: bool | None = False) -> list[Cell]:
    from fireevac.train.config import TrainConfig

    section = _mapping(section, path, "train", TRAIN_KEYS)
    settings = section.get("settings") or {}
    if not isinstance(settings, dict):
        raise SweepError(f"{_where(path, 'train.settings')}: expected a mapping of training settings, got {settings!r}")
    grid = section.get("grid") or {}
    if not isinstance(grid, dict):
        raise SweepError(f"{_where(path, 'train.grid')}: expected a mapping of setting: [values], got {grid!r}")
    _string_keys(settings, path, "train.settings")
    _string_keys(grid, path, "train.grid")
    for key in ("seed", "run_dir"):
        if key in settings or key in grid:
            raise SweepError(f"{_where(path, 'train')}: {key!r} is set by the sweep (the seeds: train.seeds)")
    seeds = _seeds(section.get("seeds"), path, "train.seeds")
    try:
        base = TrainConfig.from_dict(settings)
    except ConfigError as exc:
        raise SweepError(f"{_where(path, 'train.settings')}: {exc}") from None
    axes = [(k, _list(v, path, f"train.grid.{k}")) for k, v in grid.items()]
    for k, vals in axes:
        _no_repeats(vals, path, f"train.grid.{k}")
    total = _check_count([*((f"{k} values", len(v)) for k, v in axes), ("seeds", len(seeds))], path, "train.grid")
    cells: list[Cell] = []
    with _bar(total, "training", progress) as bar:
        for combo in itertools.product(*(vals for _, vals in axes)):
            cells += _train_group(dict(zip((k for k, _ in axes), combo, strict=True)), base, settings, grid, seeds,
                                  path)  # fmt: skip
            bar.update(len(seeds))
    first: dict[str, str] = {}
    for c in cells:  # values that differ as written but not as settings (1 and 1.0) make one run twice
        digest = c.id.rsplit("__", 1)[-1]
        if digest in first:
            raise SweepError(f"{_where(path, 'train.grid')}: runs {first[digest]!r} and {c.name!r} are the same "
                             "run (their settings are equal): give each value once")  # fmt: skip
        first[digest] = c.name
    return cells


def _train_group(chosen: dict, base: Any, settings: dict, grid: dict, seeds: list[int], path: Path) -> list[Cell]:
    """The cells (one per seed) of the training runs with the grid's values ``chosen``."""
    from fireevac.train.config import TrainConfig

    cells = []
    group = ", ".join(f"{k}={_show(v)}" for k, v in chosen.items()) or "settings"
    try:
        d = base.with_overrides(chosen).to_dict()
    except ConfigError as exc:
        raise SweepError(f"{_where(path, 'train.grid')}: run {group}: {exc} (see fireevac train --help)") from None
    threads = {k: d[k] for k in ("torch_threads", "sim_threads")}
    for seed in seeds:
        cfg_d = {**d, "seed": seed, "progress": False}
        try:
            cfg = TrainConfig.from_dict(cfg_d)
        except ConfigError as exc:
            raise SweepError(f"{_where(path, 'train')}: run {group}, seed {seed}: {exc}") from None
        cfg_d = cfg.to_dict()
        digest = _digest({"kind": "train", "config": cfg_d})
        cid = f"train__{_slug(group)}__seed={seed}__{digest}"
        explicit = {k: v for k, v in threads.items() if k in settings or k in grid}
        cells.append(Cell("train", f"train {group} seed={seed}", cid, group, seed, "train_cell_task",
                          (cfg_d, explicit), {}))  # fmt: skip
    return cells


def _eval_cells(section: dict, path: Path, progress: bool | None = False) -> list[Cell]:
    from fireevac.eval.scenarios import EvalError, check_radius, env_radius, format_radius, parse_env, radius_value
    from fireevac.policies.registry import POLICY_NAMES, SHIPPED_POLICIES

    section = _mapping(section, path, "evaluate", EVAL_KEYS)
    axes = {"policies": None, "envs": ["I"], "radii": [5], "seeds": [0]}
    raw = {k: _list(section.get(k, default), path, f"evaluate.{k}") for k, default in axes.items()}
    total = _check_count([(k, len(v)) for k, v in raw.items()], path, "evaluate")  # before a policy loads
    policies, labels = _eval_policies(section, path)
    try:
        envs = [parse_env(str(e)) for e in raw["envs"]]
        radii = [check_radius(r) for r in raw["radii"]]
    except EvalError as exc:
        raise SweepError(f"{_where(path, 'evaluate')}: {exc}") from None
    seeds = _seeds(raw["seeds"], path, "evaluate.seeds")
    ec = _eval_config(section, path, seeds)
    base, map_, scenario = _eval_world(section, path)
    cells, seen = [], set()
    bar = _bar(total, "evaluation", progress)
    for policy, label in zip(policies, labels, strict=True):
        spec = portable_path(policy)
        for env in envs:
            for radius in radii:
                bar.update(len(seeds))
                r = env_radius(env, radius)
                if (label, env, r) in seen:
                    continue  # Env-I has no radius: one cell whatever the radii
                seen.add((label, env, r))
                group = f"{label} Env-{env} r={format_radius(r)}"
                for seed in seeds:
                    ecs = dataclasses.replace(ec, seed=seed)
                    key = {
                        "kind": "eval", "policy": spec, "env": env, "radius": radius_value(r),
                        "eval": dataclasses.asdict(ecs), "sim": dataclasses.asdict(base), "map": map_,
                        "scenario": scenario,
                    }  # fmt: skip
                    if policy not in POLICY_NAMES or policy in SHIPPED_POLICIES:
                        key["policy_file"] = _file_digest(spec)
                    cid = f"eval__{_slug(group)}__seed={seed}__{_digest(key)}"
                    meta = {"policy": label, "env": env, "radius": format_radius(r), "episodes": ec.episodes}
                    cells.append(Cell("eval", f"eval {group} seed={seed}", cid, group, seed, "eval_cell_task",
                                      (spec, env, r, ecs, base, map_, scenario), meta))  # fmt: skip
    bar.close()
    return cells


def _eval_policies(section: dict, path: Path) -> tuple[list[str], list[str]]:
    """The ``evaluate.policies`` (names or checkpoint paths, each one that loads) and the labels
    that name them in the results (distinct)."""
    from fireevac.policies.registry import PolicyError, check_policy, policy_label

    policies = _list(section.get("policies"), path, "evaluate.policies")
    for p in policies:
        if not isinstance(p, str):
            raise SweepError(f"{_where(path, 'evaluate.policies')}: a policy is a name or a path, got {p!r}")
        try:
            check_policy(p)
        except PolicyError as exc:
            raise SweepError(f"{_where(path, 'evaluate.policies')}: {exc}") from None
    labels = [policy_label(p) for p in policies]
    if len(set(labels)) != len(labels):
        raise SweepError(f"{_where(path, 'evaluate.policies')}: two policies have the same name {labels}; "
                         "rename a checkpoint file")  # fmt: skip
    return policies, labels


def _eval_config(section: dict, path: Path, seeds: list[int]) -> Any:
    """The ``EvalConfig`` of the section's ``episodes``, ``batch_size`` and ``horizon``; the
    replicates' episode seeds (``seed .. seed + episodes - 1`` each) must not overlap."""
    from fireevac.eval.runner import EvalConfig

    known = {k: section[k] for k in ("episodes", "batch_size", "horizon") if k in section}
    try:
        ec = from_mapping(EvalConfig, known)
    except ConfigError as exc:
        raise SweepError(f"{_where(path, 'evaluate')}: {exc}") from None
    ordered = sorted(seeds)
    for a, b in itertools.pairwise(ordered):
        if b - a < ec.episodes:
            raise SweepError(
                f"{_where(path, 'evaluate.seeds')}: the replicates {a} and {b} overlap (each runs {ec.episodes} "
                f"episode seeds from its own); space the seeds at least {ec.episodes} apart"
            )
    return ec


def _eval_world(section: dict, path: Path) -> tuple[SimConfig, str, str]:
    """The simulation settings of ``evaluate.sim``, and the map and scenario (each one that loads),
    as paths that every node of the cluster can read."""
    from fireevac.eval.scenarios import expand_all_radii
    from fireevac.world.maps import MapError
    from fireevac.world.scenario import resolve

    sim = section.get("sim") or {}
    if not isinstance(sim, dict):
        raise SweepError(f"{_where(path, 'evaluate.sim')}: expected a mapping of simulation settings, got {sim!r}")
    map_, scenario = str(section.get("map", "default")), str(section.get("scenario", "default"))
    try:
        base = build_config(expand_all_radii(sim, map_))
    except ConfigError as exc:
        raise SweepError(f"{_where(path, 'evaluate.sim')}: {exc}") from None
    try:
        resolve(map_, scenario)
    except (MapError, ConfigError, ValueError, OSError) as exc:
        raise SweepError(f"{_where(path, 'evaluate')}: {exc}") from None
    return base, portable_path(map_), portable_path(scenario)


def _file_digest(spec: str) -> str:
    """Size and modification time of a checkpoint (a retrained policy at the same path runs anew)."""
    from fireevac.policies.registry import _checkpoint_path

    p = _checkpoint_path(spec)
    target = p / "policy.pt" if p.is_dir() else p
    try:
        st = target.stat()
    except OSError:
        return ""
    return f"{st.st_size}-{st.st_mtime_ns}"


def load_sweep(path: str | Path, progress: bool | None = False) -> Sweep:
    """Read and validate a sweep file (see the module docstring); raises :class:`SweepError`.
    ``progress``: a progress bar while many cells are built (None: when stderr is a terminal)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise SweepError(f"no such sweep file: {str(path)!r}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SweepError(f"cannot read sweep file {str(path)!r}: {getattr(exc, 'strerror', None) or exc}") from None
    try:
        data = read_yaml(text, f"sweep file {str(path)!r}")
    except ConfigError as exc:
        raise SweepError(str(exc)) from None
    data = _mapping(data, path, "top level", TOP_KEYS)
    if not data.get("train") and not data.get("evaluate"):
        raise SweepError(f"sweep file {str(path)!r} has nothing to run: give a train or an evaluate section")
    ray_section = _mapping(data.get("ray"), path, "ray", RAY_KEYS)
    try:
        ray_cfg = from_mapping(RayConfig, ray_section)
    except ConfigError as exc:
        raise SweepError(f"{_where(path, 'ray')}: {exc}") from None
    cells: list[Cell] = []
    if data.get("train"):
        cells += _train_cells(data["train"], path, progress)
    if data.get("evaluate"):
        cells += _eval_cells(data["evaluate"], path, progress)
    _check_count([("training runs and evaluation cells", len(cells))], path, "train and evaluate")
    name = data.get("name") or path.stem
    return Sweep(path, str(name), cells, ray_cfg, text)


def default_out_dir(path: str | Path) -> Path:
    """Where a sweep writes without ``--out``: ``sweeps/<file stem>``."""
    return Path("sweeps") / Path(path).stem


# ----------------------------------------------------------------------------
# what a worker runs
# ----------------------------------------------------------------------------
def eval_cell_task(policy: str, env: str, radius: float, eval_config: Any, base: SimConfig, map: str, scenario: str):
    """One evaluation cell: its summary (as ``evaluate --json``) and its per-episode records."""
    from fireevac.eval.metrics import json_summary
    from fireevac.eval.runner import evaluate_cell

    t0 = time.perf_counter()
    cell = evaluate_cell(policy, env, radius, eval_config=eval_config, base=base, map=map, scenario=scenario)
    summary = json_summary(cell.summary, policy=cell.policy, env=env, radius=cell.radius,
                           episodes=eval_config.episodes, seed=eval_config.seed)  # fmt: skip
    return {"summary": summary, "records": cell.records, "wall_s": time.perf_counter() - t0}


def train_cell_task(config: dict, explicit_threads: dict, run_dir: str, cpus: int) -> dict:
    """One training run into ``run_dir``; after a lost worker it continues from the run's newest
    checkpoint.  Its thread counts are the task's ``cpus`` unless the sweep file set them."""
    from fireevac.distributed.cluster import local_cores
    from fireevac.train.checkpoint import CheckpointError, latest_checkpoint
    from fireevac.train.config import TrainConfig
    from fireevac.train.ppo import resume, train

    run = Path(run_dir)
    if not run.parent.parent.is_dir():
        raise RuntimeError(
            f"the sweep folder {str(run.parent.parent)!r} is not on node {socket.gethostname()}: training cells "
            "write their run folders there, so put --out on a file system every node shares"
        )
    cfg = TrainConfig.from_dict({**config, **{k: min(cpus, local_cores()) for k in ("torch_threads", "sim_threads")},
                                 **explicit_threads})  # fmt: skip
    t0 = time.perf_counter()
    resumed = False
    if latest_checkpoint(run) is not None:
        try:
            _, final = resume(run)
            resumed = True
        except CheckpointError:
            shutil.rmtree(run)
    if not resumed:
        if run.exists():
            shutil.rmtree(run)
        _, final = train(cfg, run)
    ckpt = latest_checkpoint(run)
    frames = int(re.search(r"(\d+)", ckpt.name).group(1)) if ckpt is not None else None
    return {"final": {k: float(v) for k, v in final.items()}, "frames": frames, "resumed": resumed,
            "wall_s": time.perf_counter() - t0}  # fmt: skip


# ----------------------------------------------------------------------------
# the output folder
# ----------------------------------------------------------------------------
OUTPUT_FILES = ("sweep.yaml", "results.csv", "results.md", "episodes.csv")
"""The files a sweep writes into its output folder."""
OUTPUT_FOLDERS = ("cells", "runs")
"""The folders a sweep writes into its output folder: the cells' results and the training runs."""


def prepare_out(out: Path) -> Path:
    """Create ``out`` (or accept an earlier sweep's folder there, to resume it); refuse a folder
    holding other things (:func:`fireevac.atomic.check_out_folder`: the sweep fills its folder in
    place, so the hidden temporary files of an interrupted atomic write are its own)."""
    check_out_folder(out, OUTPUT_FILES, OUTPUT_FOLDERS, command="a sweep", hidden_ok=True, error=SweepError,
                     advice="choose a new folder or the folder of the sweep to resume")  # fmt: skip
    try:
        (out / "cells").mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise SweepError(f"cannot create output folder {str(out)!r}: {exc.strerror or exc}") from None
    if not os.access(out / "cells", os.W_OK | os.X_OK):
        raise SweepError(f"cannot write output folder {str(out)!r}: permission denied")
    return out


def _cell_file(out: Path, cell: Cell) -> Path:
    return out / "cells" / f"{cell.id}.json"


def load_done(out: Path, cell: Cell) -> dict | None:
    """The saved result of ``cell`` in ``out``, or None (missing or unreadable: it runs again)."""
    try:
        saved = json.loads(_cell_file(out, cell).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    ok = isinstance(saved, dict) and saved.get("format") == FORMAT and saved.get("id") == cell.id
    return saved if ok and isinstance(saved.get("result"), dict) else None


def save_done(out: Path, cell: Cell, result: dict) -> None:
    """Save a finished cell's result atomically."""
    from fireevac.eval.tables import write_text

    obj = {"format": FORMAT, "id": cell.id, "kind": cell.kind, "name": cell.name, "group": cell.group,
           "seed": cell.seed, "meta": cell.meta, "result": result}  # fmt: skip
    write_text(_cell_file(out, cell), json.dumps(obj, allow_nan=False, default=_json_default) + "\n")


def _json_default(v: Any) -> Any:
    if hasattr(v, "item"):
        return v.item()
    raise TypeError(f"cannot save {type(v).__name__} in a cell result")


# ----------------------------------------------------------------------------
# merging
# ----------------------------------------------------------------------------
def _num(v: Any) -> Any:
    return None if v is None or (isinstance(v, float) and not math.isfinite(v)) else v


def result_rows(out: Path, cells: list[Cell], done: dict[str, dict]) -> list[dict]:
    """One ``results.csv`` row per finished cell, in the sweep's order."""
    rows = []
    for c in cells:
        if c.id not in done:
            continue
        res = done[c.id]
        row: dict[str, Any] = {"kind": c.kind, "cell": c.name, "id": c.id, "group": c.group, "seed": c.seed, **c.meta}
        row["wall_s"] = round(res.get("wall_s", 0.0), 3)
        if c.kind == "eval":
            s = res["summary"]
            for key, _, scale in EVAL_METRICS:
                m = s[key]["mean"]
                row[key] = None if m is None else m * scale
        else:
            final = res["final"]
            for key, _, scale in TRAIN_METRICS:
                v = _num(final.get(key))
                row[key] = None if v is None else v * scale
            row["frames"] = res.get("frames")
            row["policy_frames"] = _num(final.get("policy_frames"))
            row["run_dir"] = f"runs/{c.id}"
        rows.append(row)
    return rows


def _group_rows(rows: list[dict], kind: str) -> dict[str, list[dict]]:
    groups: dict[str, list[dict]] = {}
    for r in rows:
        if r["kind"] == kind:
            groups.setdefault(r["group"], []).append(r)
    return groups


def results_markdown(title: str, rows: list[dict], failures: list[TaskFailure], missing: list[Cell]) -> str:
    """``results.md``: per group, each metric's mean ± standard error across the group's seeds
    (the se of the per-seed values, ddof = 1; "-" with one seed), then the cells that failed."""
    L = [f"# Sweep {title}", ""]
    evals = _group_rows(rows, "eval")
    if evals:
        L += ["## Evaluation cells", "",
              "Mean ± standard error across the seeds (replicates) of each cell's mean; n: replicates.", "",
              "| Policy | Env | r | " + " | ".join(h for _, h, _ in EVAL_METRICS) + " | n |",
              "|---|---|---|" + "---:|" * len(EVAL_METRICS) + "---:|"]  # fmt: skip
        for rs in evals.values():
            vals = [format_stat(mean_se(r[k] for r in rs)) for k, _, _ in EVAL_METRICS]
            first = rs[0]
            L.append(f"| {first['policy']} | {first['env']} | {first['radius']} | " + " | ".join(vals)
                     + f" | {len(rs)} |")  # fmt: skip
        L.append("")
    trains = _group_rows(rows, "train")
    if trains:
        L += ["## Training runs", "",
              "Final and best (`policy.pt`) Env-I validation evaluations; mean ± standard error across seeds.", "",
              "| Settings | " + " | ".join(h for _, h, _ in TRAIN_METRICS) + " | Frames | Wall time (min) | n |",
              "|---|" + "---:|" * len(TRAIN_METRICS) + "---:|---:|---:|"]  # fmt: skip
        for group, rs in trains.items():
            vals = [format_stat(mean_se(r[k] for r in rs)) for k, _, _ in TRAIN_METRICS]
            frames = mean_se(r["frames"] for r in rs)
            wall = mean_se(r["wall_s"] / 60 for r in rs)
            fr = "-" if frames.mean is None else f"{frames.mean:.0f}"
            L.append(f"| {group} | " + " | ".join(vals) + f" | {fr} | {format_stat(wall, digits=1)} | {len(rs)} |")
        L.append("")
    if failures or missing:
        L += ["## Cells without a result", ""]
        L += [f"- {f.name}: {f.error}" for f in failures]
        L += [f"- {c.name}: not run (interrupted)" for c in missing]
        L.append("")
    return "\n".join(L)


def write_results(sweep: Sweep, out: Path, done: dict[str, dict], failures: list[TaskFailure]) -> dict[str, Path]:
    """Merge the finished cells into ``results.csv``, ``results.md`` and ``episodes.csv`` (atomically)."""
    from fireevac.eval.tables import csv_text, write_records, write_text

    rows = result_rows(out, sweep.cells, done)
    failed = {f.name for f in failures}
    missing = [c for c in sweep.cells if c.id not in done and c.name not in failed]
    files = {"results_csv": out / "results.csv", "results_md": out / "results.md"}
    write_text(files["results_csv"], csv_text(rows, RESULT_COLUMNS))
    write_text(files["results_md"], results_markdown(sweep.name, rows, failures, missing))
    records = [r for c in sweep.cells if c.kind == "eval" and c.id in done for r in done[c.id]["records"]]
    if records:
        files["episodes"] = write_records(records, out / "episodes.csv")
    return files


# ----------------------------------------------------------------------------
# running
# ----------------------------------------------------------------------------
@dataclass
class SweepReport:
    """What :func:`run_sweep` did."""

    out: Path
    total: int
    skipped: int
    """Cells already done in ``out`` (not run again)."""
    ran: int
    failures: list[TaskFailure]
    files: dict[str, Path]
    wall_s: float


def run_sweep(
    sweep: Sweep,
    out: str | Path,
    ray_config: RayConfig | None = None,
    *,
    on_finish: Callable[[Cell, bool], None] | None = None,
    on_start: Callable[[int, int], None] | None = None,
) -> SweepReport:
    """Run the cells of ``sweep`` that ``out`` has no result for, on the connected Ray
    (:func:`fireevac.distributed.cluster.ray_session`), saving each result as it comes, then merge
    every result into the tables.  ``on_start(to_run, skipped)`` is called before the first task,
    ``on_finish(cell, ok)`` after each.  After Ctrl-C the tables of the cells finished so far are
    written, then ``KeyboardInterrupt`` is raised again."""
    from fireevac.distributed.cluster import run_tasks

    out = prepare_out(Path(out))
    t0 = time.perf_counter()
    cfg = ray_config or sweep.ray
    done: dict[str, dict] = {}
    todo = []
    for c in sweep.cells:
        saved = load_done(out, c)
        if saved is not None:
            done[c.id] = saved["result"]
        else:
            todo.append(c)
    from fireevac.eval.tables import write_text

    write_text(out / "sweep.yaml", sweep.text)
    if any(c.kind == "train" for c in todo):
        (out / "runs").mkdir(exist_ok=True)
    if on_start is not None:
        on_start(len(todo), len(sweep.cells) - len(todo))
    by_name = {c.name: c for c in todo}
    runs = Path(os.path.abspath(out)) / "runs"

    def task(c: Cell) -> Task:
        # a training run gets its run folder, and threads for the CPUs its task reserves
        extra = (str(runs / c.id), cfg.cpus_per_task) if c.kind == "train" else ()
        return Task(c.name, globals()[c.fn], c.args + extra)

    tasks = [task(c) for c in todo]

    def saved(task: Task, value: dict) -> None:
        cell = by_name[task.name]
        save_done(out, cell, value)
        done[cell.id] = value

    def finished(task: Task, ok: bool) -> None:
        if on_finish is not None:
            on_finish(by_name[task.name], ok)

    failures: list[TaskFailure] = []
    try:
        report = run_tasks(tasks, cfg, on_result=saved, on_finish=finished) if tasks else None
        failures = report.failures if report is not None else []
    finally:
        files = write_results(sweep, out, done, failures)
    return SweepReport(out, len(sweep.cells), len(sweep.cells) - len(todo), len(todo), failures, files,
                       time.perf_counter() - t0)  # fmt: skip
