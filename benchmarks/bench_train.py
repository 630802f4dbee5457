"""Training throughput of recurrent PPO: frames per second including the PPO updates (issue 4, point 8).

Runs ``Trainer.iterate`` (collect ``frames_per_batch`` frames, then
``num_epochs`` passes of sub-batch updates, the paper's hyperparameters) for
a few iterations after a warm-up one, without evaluations or checkpoints, and
reports:

- ``frames_per_s``: frames / wall time of whole iterations (the headline);
- ``collect_frames_per_s`` and ``update_s_per_batch``: the two phases
  (collection is TorchRL's ``Collector`` over the batched environment);
- the load average before and after, since the machine is shared.

Usage::

    python benchmarks/bench_train.py                   # defaults of TrainConfig, 5 iterations
    python benchmarks/bench_train.py --iterations 10 --set num_envs=16 --json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from typing import Any

import torch

DEFAULT_ITERATIONS = 5
"""Timed PPO iterations (after one warm-up iteration)."""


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


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print a summary (or JSON)."""
    from fireevac.train.config import TrainConfig

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--iterations", type=int, default=DEFAULT_ITERATIONS, help="timed PPO iterations")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="TrainConfig override, as for fireevac train")  # fmt: skip
    p.add_argument("--json", action="store_true", help="print one JSON object")
    args = p.parse_args(argv)
    cfg = TrainConfig(progress=False, eval_interval=0, checkpoint_interval=0).with_overrides(args.overrides)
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
    res.update({
        "loadavg_before": load0,
        "loadavg_after": _loadavg(),
        "cpu_count": os.cpu_count(),
        "machine": platform.processor() or platform.machine(),
        "torch": str(torch.__version__),
    })  # fmt: skip
    if args.json:
        print(json.dumps(res, indent=1))
    else:
        print(
            f"recurrent PPO, {cfg.num_envs} envs, {cfg.frames_per_batch} frames/batch, {cfg.num_epochs} epochs of "
            f"{cfg.sub_batch_size}-frame sub-batches: {res['frames_per_s']:.0f} frames/s including updates\n"
            f"  collection {res['collect_frames_per_s']:.0f} frames/s ({res['collect_s_per_batch']:.3f} s/batch), "
            f"update {res['update_s_per_batch']:.3f} s/batch"
        )
        print(f"  load average {load0} -> {res['loadavg_after']} on {res['cpu_count']} CPUs (shared machine)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
