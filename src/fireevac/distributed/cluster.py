"""Ray for fireevac: start or join it, and run named tasks on it with retries and per-task errors.

:func:`ray_session` starts a local Ray with the machine's cores (``ray.init(num_cpus=...)``) or
joins a running cluster (``address="auto"``, an address ``HOST:PORT``, or the ``RAY_ADDRESS``
environment variable); a session that finds Ray already initialised (a test, a notebook) uses it
and leaves it running.

:func:`run_tasks` submits every :class:`Task` at once (Ray queues them by their CPU demand) and
collects them as they finish.  A task whose worker process dies (killed, out of memory, a node
lost) is run again by Ray up to ``max_retries`` times; a task that raises is not retried (its error
would recur) and is reported by name with its error while the other tasks go on.  Every task runs a
module-level function, so a worker needs the same fireevac installed (on a cluster: on every node).

Ray is imported only here and only when used; without it, :func:`require_ray` says which extra to
install (a :class:`~fireevac.cliutil.UsageError`: exit 2).
"""

from __future__ import annotations

import logging
import os
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fireevac.cliutil import UsageError
from fireevac.settings import Range, check_numbers, declare_ranges

RAY_EXTRA = 'pip install -e ".[ray]"'
"""How to install the optional Ray extra (from a clone; ``pip install "fireevac[ray]"`` from an index)."""


@dataclass(frozen=True)
class RayConfig:
    """How work is spread over Ray (``fireevac sweep``, ``fireevac reproduce --ray``)."""

    address: str | None = None
    """Cluster to join: ``"auto"`` (the cluster started on this machine by ``ray start``), ``HOST:PORT``,
    or None: the ``RAY_ADDRESS`` environment variable if set, else a new local Ray."""
    num_cpus: int | None = None
    """CPUs of a new local Ray; None: the cores this process may use.  Not allowed when joining a
    cluster (its nodes declare their CPUs in ``ray start``)."""
    cpus_per_task: int = 1
    """CPUs each task reserves (an evaluation cell or a training run; it also runs that many threads)."""
    max_retries: int = 2
    """Times a task whose worker process died is run again before it counts as failed (a task that
    raises an error is never retried)."""

    def __post_init__(self) -> None:
        check_numbers(self, sep=".")


declare_ranges(
    RayConfig,
    {
        "num_cpus": Range(1, 1 << 20, integer=True, optional=True),
        "cpus_per_task": Range(1, 1024, integer=True),
        "max_retries": Range(0, 100, integer=True),
    },
)


def add_ray_arguments(parser: Any, *, only_with: str | None = None) -> None:
    """``--address`` and ``--num-cpus`` (``only_with``: the flag they need, e.g. ``--ray``)."""
    need = f" (with {only_with})" if only_with else ""
    parser.add_argument(
        "--address",
        default=None,
        metavar="ADDR",
        help=f"Ray cluster to join{need}: 'auto' (the cluster started on this machine with ray start), or "
        "HOST:PORT of its head node; default: $RAY_ADDRESS if set, else a new local Ray on this machine's cores",
    )
    parser.add_argument(
        "--num-cpus",
        type=_positive_int,
        default=None,
        metavar="N",
        help=f"CPUs of the new local Ray{need} (default: the cores this process may use); not with --address",
    )


def _positive_int(text: str) -> int:
    from fireevac.cliutil import positive_int

    return positive_int(text)


def require_ray(what: str = "this command") -> Any:
    """The ``ray`` module, or a :class:`UsageError` saying which extra installs it."""
    try:
        import ray
    except ImportError:
        raise UsageError(
            f"{what} runs on Ray, which is not installed; install the ray extra: {RAY_EXTRA} "
            '(or pip install "fireevac[ray]")'
        ) from None
    return ray


def local_cores() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


@contextmanager
def ray_session(config: RayConfig | None = None, what: str = "this command") -> Iterator[Any]:
    """Ray, initialised for the duration of the block (see the module docstring); yields the module."""
    ray = require_ray(what)
    started = start_ray(config, what)
    try:
        yield ray
    finally:
        if started:
            ray.shutdown()


def start_ray(config: RayConfig | None = None, what: str = "this command") -> bool:
    """Start a local Ray or join a cluster (see the module docstring), unless Ray is initialised
    already; returns whether it did (the caller then calls ``ray.shutdown()`` when done)."""
    cfg = config or RayConfig()
    ray = require_ray(what)
    if ray.is_initialized():
        return False
    address = cfg.address or os.environ.get("RAY_ADDRESS") or None
    if address and cfg.num_cpus is not None:
        raise UsageError(
            f"--num-cpus sets the size of a new local Ray; the cluster at {address!r} is joined as it is "
            "(give each node its CPUs with ray start --num-cpus)"
        )
    if address:
        _check_reachable(address)
    kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False, "logging_level": logging.WARNING}
    if address:
        kwargs["address"] = address
    else:
        kwargs["num_cpus"] = cfg.num_cpus or local_cores()
    try:
        ray.init(**kwargs)
    except (ConnectionError, RuntimeError, ValueError) as exc:
        where = f"the Ray cluster at {address!r}" if address else "a local Ray"
        raise UsageError(f"cannot start or join {where}: {str(exc).splitlines()[0] if str(exc) else exc!r}") from None
    return True


CONNECT_TIMEOUT_S = 10.0
"""Seconds to wait for a cluster's head node (``HOST:PORT``) to accept a connection before Ray is asked
to join it (Ray itself would keep trying for minutes)."""


def _check_reachable(address: str) -> None:
    """Refuse at once a ``HOST:PORT`` (or ``ray://HOST:PORT``) nothing listens on."""
    import re
    import socket

    m = re.fullmatch(r"(?:ray://)?\[?([^\]]+?)\]?:(\d+)", address.strip())
    if m is None:
        return  # "auto", or a form Ray reads itself
    try:
        socket.create_connection((m.group(1), int(m.group(2))), timeout=CONNECT_TIMEOUT_S).close()
    except OSError as exc:
        raise UsageError(
            f"cannot reach the Ray cluster at {address!r}: {exc.strerror or exc} (is `ray start --head` running "
            "there, and is this its address?)"
        ) from None


def cluster_cpus() -> int:
    """CPUs of the Ray cluster this process is connected to."""
    import ray

    return int(ray.cluster_resources().get("CPU", 0))


def limit_threads(n: int) -> None:
    """Let this process use ``n`` threads in the simulation's Numba kernels and in PyTorch (a task
    that reserved ``n`` CPUs must not use more; a Ray worker starts with one per core)."""
    import numba

    numba.set_num_threads(max(1, min(int(n), numba.config.NUMBA_NUM_THREADS)))
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(max(1, int(n)))


def _call(fn: Callable[..., Any], threads: int, *args: Any) -> Any:
    """What a Ray worker runs for a :class:`Task`."""
    limit_threads(threads)
    return fn(*args)


@dataclass(frozen=True)
class Task:
    """One unit of work: ``fn(*args)`` on some worker, known by ``name`` in progress and errors."""

    name: str
    fn: Callable[..., Any]
    """A module-level function (a worker imports it by name)."""
    args: tuple = ()


@dataclass(frozen=True)
class TaskFailure:
    """A task that did not finish: its name and its error (or how its worker was lost)."""

    name: str
    error: str


@dataclass
class TaskReport:
    """What :func:`run_tasks` did: results by task name, failures, timings."""

    results: dict[str, Any] = field(default_factory=dict)
    failures: list[TaskFailure] = field(default_factory=list)
    wall_s: float = 0.0


def describe_error(exc: BaseException, max_retries: int) -> str:
    """One line for a failed task: the task's own exception (``ValueError: ...``), or the loss of
    its worker after the retries."""
    import ray.exceptions as rex

    if isinstance(exc, rex.RayTaskError):
        cause = getattr(exc, "cause", None)
        if cause is not None and not isinstance(cause, rex.RayError):
            text = str(cause).strip().splitlines()
            return f"{type(cause).__name__}: {text[0] if text else ''}".rstrip(": ")
    lines = [s for s in str(exc).strip().splitlines() if s.strip()]
    first = lines[0] if lines else ""
    lost = (rex.WorkerCrashedError, rex.NodeDiedError, rex.ObjectLostError)
    if isinstance(exc, lost) or "worker" in first.lower():
        return f"its worker process was lost {max_retries + 1} times ({type(exc).__name__}: {first})"
    return f"{type(exc).__name__}: {first}"


def run_tasks(
    tasks: Sequence[Task],
    config: RayConfig | None = None,
    *,
    on_result: Callable[[Task, Any], None] | None = None,
    on_finish: Callable[[Task, bool], None] | None = None,
) -> TaskReport:
    """Run ``tasks`` on the connected Ray (see the module docstring).  ``on_result(task, value)`` is
    called in this process as each task succeeds (to save its result at once), ``on_finish(task, ok)``
    after each task succeeds or fails (progress).  Ctrl-C cancels the tasks still running and is
    raised again."""
    import ray

    cfg = config or RayConfig()
    names = [t.name for t in tasks]
    if len(set(names)) != len(names):
        raise ValueError("task names must be unique")
    remote = ray.remote(_call)
    opts = {"num_cpus": cfg.cpus_per_task, "max_retries": cfg.max_retries, "retry_exceptions": False}
    t0 = time.perf_counter()
    by_ref = {remote.options(name=t.name, **opts).remote(t.fn, cfg.cpus_per_task, *t.args): t for t in tasks}
    pending = list(by_ref)
    report = TaskReport()
    try:
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                task = by_ref[ref]
                try:
                    value = ray.get(ref)
                except ray.exceptions.RayError as exc:
                    report.failures.append(TaskFailure(task.name, describe_error(exc, cfg.max_retries)))
                    ok = False
                else:
                    report.results[task.name] = value
                    if on_result is not None:
                        on_result(task, value)
                    ok = True
                if on_finish is not None:
                    on_finish(task, ok)
    except BaseException:
        for ref in pending:
            ray.cancel(ref, force=True)
        raise
    report.wall_s = time.perf_counter() - t0
    order = {n: i for i, n in enumerate(names)}
    report.failures.sort(key=lambda f: order[f.name])
    return report


def portable_path(spec: str) -> str:
    """``spec`` as an absolute path when it names an existing file or folder (a worker's working
    directory is not the caller's), else unchanged (a shipped map or policy name)."""
    p = Path(spec)
    return str(p.resolve()) if isinstance(spec, str) and not p.is_absolute() and p.exists() else spec


# ----------------------------------------------------------------------------
# evaluation cells on Ray (fireevac reproduce --ray)
# ----------------------------------------------------------------------------
def evaluate_cell_task(policy: str, env: str, radius: float, eval_config: Any, base: Any, map: str, scenario: str):
    """One evaluation cell on a worker: :func:`fireevac.eval.runner.evaluate_cell`, as in the serial run."""
    from fireevac.eval.runner import evaluate_cell

    return evaluate_cell(policy, env, radius, eval_config=eval_config, base=base, map=map, scenario=scenario)


def ray_cell_runner(config: RayConfig | None = None) -> Callable[..., list]:
    """A :data:`fireevac.eval.reproduce.CellRunner` that runs every cell as a Ray task on the
    connected Ray (:func:`ray_session`); progress counts a cell's episodes when it finishes.  A
    failed cell is an :class:`~fireevac.eval.scenarios.EvalError` naming every failed cell."""
    from fireevac.eval.reproduce import cell_label
    from fireevac.eval.runner import CONDITIONS
    from fireevac.eval.scenarios import EvalError

    def run(policy, jobs, *, eval_config, base, map="default", scenario="default", progress=None) -> list:
        args = (portable_path(policy), eval_config, base, portable_path(str(map)), portable_path(str(scenario)))
        tasks = [Task(cell_label(env, r), evaluate_cell_task, (args[0], env, r, *args[1:])) for env, r in jobs]
        per_cell = len(CONDITIONS) * eval_config.episodes

        def finished(task: Task, ok: bool) -> None:
            if progress is not None:
                progress(task.name, per_cell)

        report = run_tasks(tasks, config, on_finish=finished)
        if report.failures:
            raise EvalError("cells failed on Ray: " + "; ".join(f"{f.name}: {f.error}" for f in report.failures))
        return [report.results[t.name] for t in tasks]

    return run
