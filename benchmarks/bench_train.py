"""Training throughput of recurrent PPO: frames per second including the PPO updates.

Runs ``Trainer.iterate`` (collect ``frames_per_batch`` frames, then
``num_epochs`` passes of sub-batch updates, the paper's hyperparameters) for
a few iterations after a warm-up one, without evaluations or checkpoints, and
reports:

- ``frames_per_s``: frames / wall time of whole iterations (the headline);
- ``collect_frames_per_s`` and ``update_s_per_batch``: the two phases;
- the load average before and after, since the machine is shared.

In the same run, unless ``--baseline none`` / ``--sb3 none``, in subprocesses
alternating with this tree so that all three see the same machine load:

- the same benchmark of another commit (``--baseline REV``, default
  ``BASELINE_REV``, checked out with ``git archive`` into a temporary folder);
- SB3-contrib's ``RecurrentPPO`` (``MultiInputLstmPolicy``) on
  ``fireevac.JointEnv`` with the same batch settings: 64 envs x 16 steps per
  1024-frame batch, sub-batches of 256, 10 epochs, the paper's gamma, lambda,
  clip, coefficients and learning rate (extra ``[bench]``: ``pip install -e
  ".[bench]"``).

The printed ratios are of the medians over the rounds.

Usage::

    python benchmarks/bench_train.py                   # this tree, the baseline and SB3, 2 rounds
    python benchmarks/bench_train.py --baseline none --sb3 none --iterations 10 --set num_envs=32 --json
    python benchmarks/bench_train.py --baseline e2235b8 --sb3 none   # against the Numba LSTM recurrence
    python benchmarks/bench_train.py --recipe fast --baseline none --sb3 none   # a recipe's settings

With ``--recipe NAME`` the iterations run that recipe's batch and network settings (its settings become
``--set`` items, so a baseline commit that predates the recipes runs the same ones), and the summary adds,
from the committed run records of that recipe (``records/runs/*/config.yaml`` holding its resolved settings, but
for the name, seed and display), the median wall-clock seconds to a validation win rate of 70 % and of 80 %.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import torch

DEFAULT_ITERATIONS = 5
"""Timed PPO iterations (after one warm-up iteration)."""
BASELINE_REV = "f388ae2"
"""The commit measured against by default: the last one with TorchRL's ``Collector`` and ``ClipPPOLoss``."""
DEFAULT_ROUNDS = 2
"""Alternating rounds (this tree, the baseline) of the comparison; SB3 runs in the first only."""
SB3_ITERATIONS = 2
"""Timed 1024-frame iterations of SB3's RecurrentPPO (after a warm-up one; it is slow)."""
HERE = Path(__file__).resolve().parent
RECORDS = HERE.parent / "records" / "runs"
"""The committed run records the time-to-competence figures are read from."""
THRESHOLDS = (0.7, 0.8)
"""Validation win rates whose first wall-clock time ``--recipe`` reports (median over the records)."""
BENCH_SKIPS = (
    "name", "recipe", "time_budget_s", "total_frames", "eval_interval", "eval_episodes", "checkpoint_interval",
)  # fmt: skip
"""Recipe settings that do not change an iteration (or that an older commit does not know): not passed on."""


def _loadavg() -> float | None:
    try:
        return os.getloadavg()[0]
    except OSError:
        return None


def bench_trainer(cfg, iterations: int) -> dict[str, Any]:
    """Time whole PPO iterations and their collection / update phases."""
    from fireevac.train.ppo import Trainer

    with tempfile.TemporaryDirectory() as tmp:
        tr = Trainer(cfg, tmp)
        tr.iterate()  # warm-up: Numba cache load, allocator
        t_collect = t_total = 0.0
        orig = tr.collector.collect

        def timed_collect():
            nonlocal t_collect
            t = time.perf_counter()
            out = orig()
            t_collect += time.perf_counter() - t
            return out

        tr.collector.collect = timed_collect
        t0 = time.perf_counter()
        for _ in range(iterations):
            tr.iterate()
        t_total = time.perf_counter() - t0
        tr.close()
    frames = iterations * cfg.frames_per_batch
    return {
        "frames": frames,
        "seconds": t_total,
        "frames_per_s": frames / t_total,
        "collect_frames_per_s": frames / t_collect,
        "update_s_per_batch": (t_total - t_collect) / iterations,
        "collect_s_per_batch": t_collect / iterations,
    }


def bench_sb3(iterations: int = SB3_ITERATIONS, num_envs: int = 64, frames_per_batch: int = 1024) -> dict[str, Any]:
    """SB3-contrib's RecurrentPPO on ``fireevac.JointEnv`` with the paper's batch settings: frames/s of
    ``learn`` (collection and updates), after a warm-up iteration."""
    from sb3_contrib import RecurrentPPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    import fireevac

    torch.set_num_threads(2)
    env = DummyVecEnv([lambda: fireevac.JointEnv() for _ in range(num_envs)])
    model = RecurrentPPO(
        "MultiInputLstmPolicy", env, n_steps=frames_per_batch // num_envs, batch_size=min(256, frames_per_batch),
        n_epochs=10,
        gamma=0.99, gae_lambda=0.95, clip_range=0.2, ent_coef=0.005, vf_coef=0.5, learning_rate=3e-4,
        max_grad_norm=1.0, verbose=0, seed=0, device="cpu",
    )  # fmt: skip
    model.learn(frames_per_batch)  # warm-up
    t0 = time.perf_counter()
    model.learn(iterations * frames_per_batch, reset_num_timesteps=False)
    seconds = time.perf_counter() - t0
    return {
        "frames": iterations * frames_per_batch,
        "seconds": seconds,
        "frames_per_s": iterations * frames_per_batch / seconds,
    }


def recipe_overrides(name: str) -> list[str]:
    """The ``--set`` items of recipe ``name``'s settings that shape an iteration."""
    from fireevac.train.recipes import recipe_settings

    return [f"{k}={v}" for k, v in recipe_settings(name).items() if k not in BENCH_SKIPS]


def time_to_competence(name: str, records: Path = RECORDS) -> dict[str, Any]:
    """From the committed records of recipe ``name``: each run's seconds to every :data:`THRESHOLDS` win
    rate (None where it never got there) and their medians over the runs that did."""
    import statistics

    import yaml

    from fireevac.train.curves import load_run, seconds_to

    runs: dict[str, dict[str, float | None]] = {}
    for config in sorted(records.glob("*/config.yaml")):
        if not _ran_recipe(yaml.safe_load(config.read_text()) or {}, name):
            continue
        curve = load_run(config.parent)
        runs[config.parent.name] = {f"{t:.0%}": seconds_to(curve, t) for t in THRESHOLDS}
    medians = {}
    for t in THRESHOLDS:
        hits = [r[f"{t:.0%}"] for r in runs.values() if r[f"{t:.0%}"] is not None]
        medians[f"{t:.0%}"] = statistics.median(hits) if hits else None
    return {"runs": runs, "median_s": medians}


def _ran_recipe(config: dict[str, Any], name: str) -> bool:
    """Whether a run's config is recipe ``name``'s resolved config but for the settings that only name,
    seed or display a run (``fireevac.train.config.recipe_differences``): a run of the recipe with anything else changed
    is another recipe's."""
    from fireevac.train.config import recipe_differences

    return not recipe_differences(config, name)


def _subprocess_json(cmd: list[str], src: Path | None = None) -> dict[str, Any]:
    env = dict(os.environ)
    if src is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(src), *filter(None, [env.get("PYTHONPATH")])])
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed (exit {proc.returncode}):\n{proc.stderr[-2000:]}")
    return json.loads(proc.stdout[proc.stdout.index("{") :])


_SETTINGS = ("num_envs", "frames_per_batch", "sub_batch_size", "num_epochs", "seq_len", "model")
"""The batch and network settings a worker reports (``compare``'s ``settings``)."""


def compare(iterations: int, rounds: int, baseline: str | None, sb3: bool, overrides: list[str] = ()) -> dict[str, Any]:
    """This tree, commit ``baseline`` and SB3, each in its own subprocess, alternating for ``rounds``;
    the ``--set`` ``overrides`` apply to this tree and the baseline alike."""
    sys.path.insert(0, str(HERE))
    from bench_env import export_revision

    sets = [a for o in overrides for a in ("--set", o)]
    runs: dict[str, list[float]] = {"current": []}
    settings: dict[str, dict[str, Any]] = {}  # what each worker ran (the overrides reach them all)
    with tempfile.TemporaryDirectory(prefix="fireevac-train-baseline-") as tmp:
        cmds: dict[str, tuple[list[str], Path | None]] = {
            "current": ([sys.executable, str(Path(__file__).resolve()), "--_worker", "--iterations", str(iterations),
                         *sets], None),
        }  # fmt: skip
        if baseline:
            src = export_revision(baseline, Path(tmp))
            script = Path(tmp) / "benchmarks" / "bench_train.py"
            # a revision whose benchmark compares too (this one's form) runs as a worker, not a comparison
            form = ["--_worker"] if "--_worker" in script.read_text() else ["--json"]
            cmds["baseline"] = ([sys.executable, str(script), *form, "--iterations", str(iterations), *sets],
                                src)  # fmt: skip
        if sb3:
            cmds["sb3"] = ([sys.executable, str(Path(__file__).resolve()), "--_sb3-worker"], None)
        for r in range(rounds):
            for name, (cmd, src) in cmds.items():
                if name == "sb3" and r > 0:
                    continue  # one round: it is slow, and its ratio is far from the noise
                res = _subprocess_json(cmd, src)
                runs.setdefault(name, []).append(res["frames_per_s"])
                settings.setdefault(name, {k: res[k] for k in _SETTINGS if k in res})
    import statistics

    out: dict[str, Any] = {"rounds": rounds, "frames_per_s": runs, "baseline_rev": baseline, "settings": settings}
    med = {k: statistics.median(v) for k, v in runs.items()}
    out["median_frames_per_s"] = med
    for name in ("baseline", "sb3"):
        if name in med:
            out[f"ratio_to_{name}"] = med["current"] / med[name]
    return out


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print a summary (or JSON)."""
    from fireevac.config import ConfigError
    from fireevac.train.config import TrainConfig

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--iterations", type=int, default=DEFAULT_ITERATIONS, help="timed PPO iterations")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="TrainConfig override, as for fireevac train")  # fmt: skip
    p.add_argument("--baseline", default=BASELINE_REV, metavar="REV",
                   help=f"commit to compare with in the same run (default {BASELINE_REV}, the last one with "
                        "TorchRL's collector and loss); 'none' to skip")  # fmt: skip
    p.add_argument(
        "--sb3",
        default="yes",
        choices=("yes", "none"),
        help="compare with SB3-contrib's RecurrentPPO on JointEnv (needs the [bench] extra)",
    )
    p.add_argument("--rounds", type=int, default=DEFAULT_ROUNDS, help="alternating rounds of the comparison")
    p.add_argument("--recipe", metavar="NAME",
                   help="run a shipped recipe's settings (fireevac train --recipe) and report its records' "
                        "median seconds to 70 %% and 80 %% validation wins")  # fmt: skip
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--_worker", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--_sb3-worker", dest="sb3_worker", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.sb3_worker:
        print(json.dumps(bench_sb3()))
        return 0
    try:
        if args.recipe:
            args.overrides = recipe_overrides(args.recipe) + args.overrides
    except KeyError as e:
        print(f"bench_train: error: {e.args[0]}", file=sys.stderr)
        return 2
    try:
        cfg = TrainConfig(progress=False, eval_interval=0, checkpoint_interval=0).with_overrides(args.overrides)
    except ConfigError as e:
        print(f"bench_train: error: {e}", file=sys.stderr)
        return 2
    load0 = _loadavg()
    res: dict[str, Any] = {
        "num_envs": cfg.num_envs,
        "frames_per_batch": cfg.frames_per_batch,
        "sub_batch_size": cfg.sub_batch_size,
        "num_epochs": cfg.num_epochs,
        "seq_len": cfg.seq_len,
        "model": cfg.to_dict()["model"],
        "torch_threads": cfg.torch_threads,
        "sim_threads": cfg.sim_threads,
    }
    res.update(bench_trainer(cfg, args.iterations))
    if args._worker:
        print(json.dumps(res))
        return 0
    baseline = None if args.baseline == "none" else args.baseline
    sb3 = args.sb3 == "yes"
    if sb3 and args.overrides:
        print("bench_train: SB3's RecurrentPPO runs the paper's settings only; skipping it with --set", file=sys.stderr)
        sb3 = False
    if sb3:
        try:
            import sb3_contrib  # noqa: F401
        except ImportError:
            print('bench_train: SB3-contrib is not installed (pip install -e ".[bench]"); skipping it',
                  file=sys.stderr)  # fmt: skip
            sb3 = False
    if baseline or sb3:
        res["comparison"] = compare(args.iterations, args.rounds, baseline, sb3, args.overrides)
    if args.recipe:
        res["recipe"] = args.recipe
        res["time_to_competence"] = time_to_competence(args.recipe)
    res.update({
        "loadavg_before": load0,
        "loadavg_after": _loadavg(),
        "cpu_count": os.cpu_count(),
        "machine": platform.processor() or platform.machine(),
        "torch": str(torch.__version__),
    })  # fmt: skip
    if args.json:
        print(json.dumps(res, indent=1))
        return 0
    print_summary(cfg, res, baseline)
    return 0


def print_summary(cfg: Any, res: dict[str, Any], baseline: str | None) -> None:
    """The benchmark's result ``res`` for the settings ``cfg`` as text."""
    print(
        f"recurrent PPO, {cfg.num_envs} envs, {cfg.frames_per_batch} frames/batch, {cfg.num_epochs} epochs of "
        f"{cfg.sub_batch_size}-frame sub-batches: {res['frames_per_s']:.0f} frames/s including updates\n"
        f"  collection {res['collect_frames_per_s']:.0f} frames/s ({res['collect_s_per_batch']:.3f} s/batch), "
        f"update {res['update_s_per_batch']:.3f} s/batch"
    )
    cmp_ = res.get("comparison")
    if cmp_:
        med = cmp_["median_frames_per_s"]
        print(f"  in the same run, medians of {cmp_['rounds']} alternating rounds (each in its own process):")
        print(f"    this tree            {med['current']:8.0f} frames/s")
        if "baseline" in med:
            print(f"    commit {baseline:<13} {med['baseline']:8.0f} frames/s  (this tree: "
                  f"{cmp_['ratio_to_baseline']:.2f}x)")  # fmt: skip
        if "sb3" in med:
            print(f"    SB3-contrib RecurrentPPO on JointEnv {med['sb3']:8.0f} frames/s  (this tree: "
                  f"{cmp_['ratio_to_sb3']:.1f}x)")  # fmt: skip
    if "time_to_competence" in res:
        ttc = res["time_to_competence"]
        med = ", ".join(f"{k}: {'never' if v is None else f'{v:.0f} s'}" for k, v in ttc["median_s"].items())
        print(f"  recipe {res['recipe']}, {len(ttc['runs'])} committed runs, median seconds to a validation win "
              f"rate of {med}")  # fmt: skip
    load = f"{res['loadavg_before']} -> {res['loadavg_after']}"
    print(f"  load average {load} on {res['cpu_count']} CPUs (shared machine)")


if __name__ == "__main__":
    sys.exit(main())
