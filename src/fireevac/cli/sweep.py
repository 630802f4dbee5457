"""``fireevac sweep SWEEP.yaml [--address ADDR] [--num-cpus N] [--out DIR]``.

The pair ``add_sweep_arguments(parser)`` / ``run_sweep_command(args) -> exit code`` for the
command-line registry of :mod:`fireevac.cli`.  The sweep file is validated before Ray starts (a
mistake: ``fireevac: error: ...``, exit 2); cells that fail are listed by name with their error
(exit 1) while the others finish; Ctrl-C keeps what finished (exit 130); running the same command
again resumes.  The file format: :mod:`fireevac.distributed.sweep` and ``docs/scaling.md``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from fireevac.distributed.cluster import RayConfig, add_ray_arguments

EXIT_FAILED_CELLS = 1
"""Exit code of a sweep in which some cell failed (the others finished and were merged)."""


def add_sweep_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``fireevac sweep``."""
    parser.add_argument(
        "sweep", metavar="SWEEP.yaml", help="the sweep file: its train and/or evaluate grids (docs/scaling.md)"
    )
    add_ray_arguments(parser)
    parser.add_argument(
        "--out",
        default=None,
        metavar="DIR",
        help="folder for the cell results, the training run folders and the merged results.csv / results.md; "
        "running again with the same folder skips the cells it has (default: sweeps/<file name without .yaml>)",
    )
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def run_sweep_command(args: argparse.Namespace) -> int:
    """``fireevac sweep``: run the cells the output folder has no result for, then merge all of them."""
    from tqdm import tqdm

    from fireevac.distributed.cluster import cluster_cpus, ray_session, require_ray
    from fireevac.distributed.sweep import default_out_dir, load_sweep, prepare_out, run_sweep

    require_ray("fireevac sweep")
    out = Path(args.out) if args.out else default_out_dir(args.sweep)
    sweep = load_sweep(args.sweep, progress=False if args.no_progress else None)
    prepare_out(out)  # an output folder that cannot be the sweep's is refused before Ray starts
    cfg = RayConfig(address=args.address, num_cpus=args.num_cpus, cpus_per_task=sweep.ray.cpus_per_task,
                    max_retries=sweep.ray.max_retries)  # fmt: skip
    bar = None

    def start(to_run: int, skipped: int) -> None:
        nonlocal bar
        kinds = {k: sum(c.kind == k for c in sweep.cells) for k in ("train", "eval")}
        print(
            f"fireevac sweep {sweep.name}: {len(sweep.cells)} cells ({kinds['train']} training runs, {kinds['eval']} "
            f"evaluation cells), {skipped} already in {out}, {to_run} to run"
            + (f" on Ray with {cluster_cpus()} CPUs" if to_run else ""),
            flush=True,
        )
        bar = tqdm(total=to_run, desc="sweep", unit="cell", file=sys.stderr, dynamic_ncols=True,
                   disable=True if args.no_progress else None)  # fmt: skip

    failed = 0

    def finish(cell, ok: bool) -> None:
        nonlocal failed
        failed += not ok
        if bar is not None:
            bar.set_postfix_str(f"last: {cell.name}" + (f", {failed} failed" if failed else ""), refresh=False)
            bar.update(1)

    from contextlib import nullcontext

    from fireevac.distributed.sweep import load_done

    # a sweep whose cells are all done only merges them again: no Ray needed
    pending = not out.is_dir() or any(load_done(out, c) is None for c in sweep.cells)
    try:
        with ray_session(cfg, "fireevac sweep") if pending else nullcontext():
            try:
                report = run_sweep(sweep, out, cfg, on_start=start, on_finish=finish)
            finally:
                if bar is not None:
                    bar.close()
    except KeyboardInterrupt:
        print(f"fireevac sweep: interrupted; the finished cells are merged in {out}; run the same command again "
              "to resume", file=sys.stderr)  # fmt: skip
        return 130
    for f in report.failures:
        print(f"fireevac sweep: cell failed: {f.name}: {f.error}", file=sys.stderr)
    done = report.total - len(report.failures)
    print(f"fireevac sweep: {done} of {report.total} cells done ({report.ran} run now, {report.skipped} from before) "
          f"in {report.wall_s:.0f} s")  # fmt: skip
    for path in report.files.values():
        print(f"wrote {path}")
    if report.failures:
        print(f"fireevac sweep: {len(report.failures)} cells failed; fix the cause and run the same command again to "
              "run only them", file=sys.stderr)  # fmt: skip
        return EXIT_FAILED_CELLS
    return 0
