"""What running fireevac's work on Ray costs (figures in docs/scaling.md).

Measures, on a new local Ray (``--num-cpus``, default 2):

- ``ray_start_s`` / ``ray_stop_s``: ``ray.init`` and ``ray.shutdown``;
- ``worker_warmup_s``: the first evaluation cell on each fresh worker less the same cell on a warm
  one (importing fireevac, loading the Numba cache);
- ``noop_task_ms``: one no-op task through :func:`fireevac.distributed.cluster.run_tasks`
  (submit, schedule, run, return), in a batch of ``--noop`` tasks over all CPUs: the wall time over
  the number of tasks, times the CPUs (the CPU time a task costs);
- ``cell_overhead_ms``: one small evaluation cell (``--episodes`` episodes of the ``none`` policy)
  as a Ray task, one at a time on a warm worker, less the same cell in this process right before
  it (one thread in both; median over ``--cells`` pairs): what a task adds to a cell (its arguments
  and its result through Ray's object store included).

Usage::

    python benchmarks/bench_ray.py [--num-cpus 2] [--noop 400] [--cells 20] [--episodes 10] [--json]
"""

from __future__ import annotations

import argparse
import json
import logging
import statistics
import time


def _noop() -> None:
    return None


def _cell(episodes: int) -> float:
    from fireevac.eval.runner import EvalConfig, evaluate_cell

    t0 = time.perf_counter()
    evaluate_cell("none", "IV", 5, eval_config=EvalConfig(episodes=episodes))
    return time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--num-cpus", type=int, default=2)
    parser.add_argument("--noop", type=int, default=400, help="no-op tasks")
    parser.add_argument("--cells", type=int, default=20, help="small cells, one at a time")
    parser.add_argument("--episodes", type=int, default=10, help="episodes of a small cell")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()

    import ray

    from fireevac.distributed.cluster import RayConfig, Task, limit_threads, run_tasks

    limit_threads(1)  # as in a task that reserved one CPU
    _cell(args.episodes)  # this process: Numba cache loaded
    local = statistics.median(_cell(args.episodes) for _ in range(3))

    t0 = time.perf_counter()
    ray.init(num_cpus=args.num_cpus, include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING)
    start = time.perf_counter() - t0
    cfg = RayConfig(max_retries=0)
    try:
        # the first cell on each fresh worker, measured inside the task
        first = run_tasks([Task(f"w{i}", _cell, (args.episodes,)) for i in range(args.num_cpus)], cfg)
        warmup = statistics.mean(first.results.values()) - local
        t0 = time.perf_counter()
        run_tasks([Task(f"n{i}", _noop) for i in range(args.noop)], cfg)
        noop_ms = (time.perf_counter() - t0) / args.noop * args.num_cpus * 1e3
        extra, locals_ = [], []
        for i in range(args.cells):  # alternating, so that both see the same machine load
            locals_.append(_cell(args.episodes))
            t0 = time.perf_counter()
            run_tasks([Task(f"c{i}", _cell, (args.episodes,))], cfg)
            extra.append(time.perf_counter() - t0 - locals_[-1])
        local = statistics.median(locals_)
        cell_ms = statistics.median(extra) * 1e3
    finally:
        t0 = time.perf_counter()
        ray.shutdown()
        stop = time.perf_counter() - t0
    out = {
        "num_cpus": args.num_cpus,
        "ray_start_s": round(start, 2),
        "ray_stop_s": round(stop, 2),
        "worker_warmup_s": round(warmup, 2),
        "noop_task_ms": round(noop_ms, 2),
        "cell_in_process_ms": round(local * 1e3, 1),
        "cell_overhead_ms": round(cell_ms, 1),
    }
    if args.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k:>20}: {v}")


if __name__ == "__main__":
    main()
