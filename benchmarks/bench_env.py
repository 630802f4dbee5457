"""Batched environment steps per second of the simulation core (issue 2, point 9).

Steps ``fireevac.core.sim.Sim`` with B environments on the default map, with
uniform random joint actions drawn in advance, full observations (vector and
grid) written every step and auto-reset of finished episodes.  The first step
(Numba compile or cache load) is timed separately and excluded.

In the same run, a pure-Python reference: the same core in a subprocess with
``NUMBA_DISABLE_JIT=1`` (every kernel runs as plain Python/NumPy, ``prange``
as ``range``), with a much smaller batch and step count.  Both runs use the
same seeds and the same per-environment action sequences, so the reference
also checks that the interpreted core reproduces the compiled one step by
step (``reference_agrees``).

With ``--baseline [REF]``, also the same measurement of an older commit
(by default :data:`BASELINE_REF`, the commit before issue 8), extracted with
``git archive`` into a temporary folder: the baseline and the working tree
each run in fresh subprocesses, alternately, ``--rounds`` times, and the
ratio of their rates is reported (the median of the paired ratios, so that
load from other processes on a shared machine cancels out as far as it can).

Usage::

    python benchmarks/bench_env.py                  # B = 1024, 500 steps, reference 16 x 200
    python benchmarks/bench_env.py --baseline       # ... and the ratio to the commit before issue 8
    python benchmarks/bench_env.py --json           # one JSON object
    python benchmarks/bench_env.py --help
"""

from __future__ import annotations

import argparse
import io
import json
import os
import platform
import subprocess
import sys
import tarfile
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

DEFAULT_NUM_ENVS = 1024
"""B of the measured run (issue 2, point 9)."""
DEFAULT_STEPS = 500
"""Timed batched steps of the measured run (after the warm-up step)."""
DEFAULT_REFERENCE_ENVS = 16
"""B of the pure-Python reference run."""
DEFAULT_REFERENCE_STEPS = 200
"""Timed batched steps of the reference run (about 30 s on one core)."""
DEFAULT_SEED = 0
"""Environment i starts with episode seed ``seed + i``; its actions come from ``default_rng([seed, i])``."""
BASELINE_REF = "fcea0f4"
"""The commit before issue 8 (``a991b9e^``), the default of ``--baseline``."""
DEFAULT_ROUNDS = 3
"""Alternating baseline / working-tree runs of ``--baseline``."""
AGREEMENT_TOL = 1e-9
"""Largest reward difference allowed between the compiled and interpreted cores (libm rounding)."""

RESULT_KEYS = (
    "num_envs",
    "steps",
    "env_steps",
    "seconds",
    "cpu_seconds",
    "env_steps_per_s",
    "batched_steps_per_s",
    "construct_s",
    "warmup_s",
    "episodes_finished",
    "jit_disabled",
    "kernels_from",
)
"""Keys of the dictionary returned by :func:`measure`."""


def machine_info() -> dict[str, Any]:
    """CPU model, core counts and the Numba/NumPy setup the figures were measured on."""
    import numba

    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count()
    try:
        layer = numba.threading_layer()
    except ValueError:  # no parallel kernel has run yet
        layer = "not initialised"
    return {
        "cpu_model": model,
        "cpu_count": os.cpu_count(),
        "usable_cores": usable,
        "numba_threads": numba.get_num_threads(),
        "numba_threading_layer": layer,
        "numba_disable_jit": bool(numba.config.DISABLE_JIT),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "numba": numba.__version__,
        "platform": platform.platform(),
    }


def kernels_from() -> str:
    """Where the kernels used so far came from: ``"cache"`` (loaded from Numba's
    on-disk cache), ``"compiled"`` (compiled in this process) or ``"interpreted"`` (JIT disabled)."""
    from fireevac.core import kernels as K

    hits = misses = 0
    for name in ("distance_field", "reset_kernel", "write_obs", "step_kernel"):
        f = getattr(K, name, None)
        if f is None:
            continue
        stats = getattr(f, "stats", None)
        if stats is None:
            return "interpreted"
        hits += sum(stats.cache_hits.values())
        misses += sum(stats.cache_misses.values())
    return "compiled" if misses else "cache" if hits else "unknown"


def measure_cold_compile(map: str = "default") -> dict[str, Any]:
    """Compile time from an empty Numba cache, in a subprocess with a fresh ``NUMBA_CACHE_DIR``.

    ``construct_s`` includes compiling the distance field, ``warmup_s`` the reset,
    observation and step kernels."""
    with tempfile.TemporaryDirectory(prefix="fireevac-numba-cache-") as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        cmd = [sys.executable, str(Path(__file__).resolve()), "--_cold-worker", "--map", map]
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"the cold-compile run failed (exit {proc.returncode}):\n{proc.stderr}")
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    out["compile_s"] = out["construct_s"] + out["warmup_s"]
    return out


def draw_actions(low: np.ndarray, high: np.ndarray, num_envs: int, steps: int, seed: int) -> np.ndarray:
    """Uniform joint actions ``(steps, num_envs, D)`` inside the bounds.

    Environment i's sequence comes from its own generator ``default_rng([seed, i])``,
    so its first k actions are the same whatever ``num_envs`` and ``steps``
    (the reference run replays the measured run's first environments)."""
    D = low.shape[0]
    out = np.empty((steps, num_envs, D), dtype=np.float64)
    for i in range(num_envs):
        out[:, i] = np.random.default_rng([seed, i]).uniform(low, high, size=(steps, D))
    return out


def measure(
    num_envs: int = DEFAULT_NUM_ENVS,
    steps: int = DEFAULT_STEPS,
    seed: int = DEFAULT_SEED,
    map: str = "default",
    record_envs: int = 0,
) -> dict[str, Any]:
    """Time ``steps`` batched steps of B = ``num_envs`` environments after one warm-up step.

    Returns the keys of :data:`RESULT_KEYS`; with ``record_envs > 0`` also
    ``rewards`` and ``done`` (lists ``[steps + 1][record_envs]``, warm-up step
    first) of the first environments, for the reference comparison."""
    import numba

    from fireevac.core.sim import Sim

    if num_envs < 1 or steps < 1:
        raise ValueError(f"num_envs and steps must be >= 1, got {num_envs} and {steps}")
    t0 = time.perf_counter()
    sim = Sim(num_envs, map=map)
    sim.reset(seed)
    construct_s = time.perf_counter() - t0
    actions = draw_actions(sim.action_low, sim.action_high, num_envs, steps + 1, seed)
    k = min(record_envs, num_envs)
    rewards, done = [], []

    t0 = time.perf_counter()
    res = sim.step(actions[0])  # warm-up: Numba compile (or cache load) happens here
    warmup_s = time.perf_counter() - t0
    if k:
        rewards.append(res.reward[:k].tolist())
        done.append((res.terminated[:k] | res.truncated[:k]).tolist())

    finished = 0
    t0, c0 = time.perf_counter(), time.process_time()
    for i in range(1, steps + 1):
        res = sim.step(actions[i])
        finished += len(res.final_index)
        if k:
            rewards.append(res.reward[:k].tolist())
            done.append((res.terminated[:k] | res.truncated[:k]).tolist())
    seconds = time.perf_counter() - t0
    cpu_seconds = time.process_time() - c0  # all threads of this process

    out: dict[str, Any] = {
        "num_envs": num_envs,
        "steps": steps,
        "env_steps": num_envs * steps,
        "seconds": seconds,
        "cpu_seconds": cpu_seconds,
        "env_steps_per_s": num_envs * steps / seconds,
        "batched_steps_per_s": steps / seconds,
        "construct_s": construct_s,
        "warmup_s": warmup_s,
        "episodes_finished": finished,
        "jit_disabled": bool(numba.config.DISABLE_JIT),
        "kernels_from": kernels_from(),
    }
    if k:
        out["rewards"] = rewards
        out["done"] = done
    return out


def measure_reference(num_envs: int, steps: int, seed: int = DEFAULT_SEED, map: str = "default") -> dict[str, Any]:
    """Run :func:`measure` in a subprocess with ``NUMBA_DISABLE_JIT=1`` (pure Python).

    The SplitMix64 streams rely on uint64 wrap-around; without the JIT NumPy
    warns on each wrap (it still wraps correctly), so the timed loop runs with
    overflow warnings silenced and the distinct warnings of the warm-up step
    are returned under ``warnings``."""
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    cmd = [
        sys.executable,
        str(Path(__file__).resolve()),
        "--_reference-worker",
        "--num-envs",
        str(num_envs),
        "--steps",
        str(steps),
        "--seed",
        str(seed),
        "--map",
        map,
    ]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"the NUMBA_DISABLE_JIT=1 reference run failed (exit {proc.returncode}):\n{proc.stderr}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _reference_worker(num_envs: int, steps: int, seed: int, map: str) -> dict[str, Any]:
    """Body of the reference subprocess: warm-up with warnings recorded, timed loop silenced."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("default")
        from fireevac.core.sim import Sim

        sim = Sim(1, map=map)
        sim.reset(seed)
        sim.step(np.zeros((1, sim.action_size)))
    seen = sorted({f"{Path(w.filename).name}:{w.lineno}: {w.category.__name__}: {w.message}" for w in caught})
    with np.errstate(over="ignore"):
        out = measure(num_envs, steps, seed, map, record_envs=num_envs)
    out["warnings"] = seen
    return out


def _measure_subprocess(src: Path | None, num_envs: int, steps: int, seed: int, map: str) -> dict[str, Any]:
    """:func:`measure` in a fresh Python process, importing ``fireevac`` from ``src``
    (the working tree's package when None)."""
    env = dict(os.environ)
    if src is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(src), *filter(None, [env.get("PYTHONPATH")])])
    cmd = [sys.executable, str(Path(__file__).resolve()), "--_measure-worker", "--num-envs", str(num_envs),
           "--steps", str(steps), "--seed", str(seed), "--map", map]  # fmt: skip
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"a measurement run failed (exit {proc.returncode}):\n{proc.stderr}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def measure_baseline(
    ref: str = BASELINE_REF,
    num_envs: int = DEFAULT_NUM_ENVS,
    steps: int = DEFAULT_STEPS,
    seed: int = DEFAULT_SEED,
    map: str = "default",
    rounds: int = DEFAULT_ROUNDS,
) -> dict[str, Any]:
    """Rates of commit ``ref`` and of the working tree, measured alternately in the same run.

    ``ref`` is extracted with ``git archive`` from the repository holding this file into a
    temporary folder (its Numba cache lives there too, so its first run compiles; the warm-up
    step is excluded as always).  Each round runs the baseline, then the working tree, each in
    a fresh subprocess; ``ratio`` is the median over rounds of working tree / baseline
    (``cpu_ratio`` the same for rates per CPU-second, steadier on a loaded machine)."""
    if rounds < 1:
        raise ValueError(f"rounds must be >= 1, got {rounds}")
    root = Path(__file__).resolve().parents[1]
    git = subprocess.run(["git", "-C", str(root), "archive", "--format=tar", ref], capture_output=True, check=False)
    if git.returncode != 0:
        raise RuntimeError(f"git archive {ref} failed: {git.stderr.decode(errors='replace').strip()}")
    base_rates, tree_rates, base_cpu, tree_cpu = [], [], [], []
    with tempfile.TemporaryDirectory(prefix="fireevac-baseline-") as tmp:
        with tarfile.open(fileobj=io.BytesIO(git.stdout)) as tar:
            if hasattr(tarfile, "data_filter"):  # Python >= 3.11.4
                tar.extractall(tmp, filter="data")
            else:
                tar.extractall(tmp)  # noqa: S202 (our own repository's archive)
        for _ in range(rounds):
            for src, rates, cpu in ((Path(tmp) / "src", base_rates, base_cpu), (None, tree_rates, tree_cpu)):
                r = _measure_subprocess(src, num_envs, steps, seed, map)
                rates.append(r["env_steps_per_s"])
                cpu.append(r["env_steps"] / r["cpu_seconds"])
    return {
        "ref": ref,
        "rounds": rounds,
        "baseline_env_steps_per_s": base_rates,
        "tree_env_steps_per_s": tree_rates,
        "ratio": float(np.median(np.array(tree_rates) / np.array(base_rates))),
        "cpu_ratio": float(np.median(np.array(tree_cpu) / np.array(base_cpu))),
    }


def compare(jit: dict[str, Any], ref: dict[str, Any]) -> dict[str, Any]:
    """Do the compiled and interpreted cores give the same rewards and episode ends?"""
    k = len(ref["rewards"][0])
    n = len(ref["rewards"])
    a = np.array([row[:k] for row in jit["rewards"][:n]])
    b = np.array(ref["rewards"])
    same_done = [row[:k] for row in jit["done"][:n]] == ref["done"]
    diff = float(np.max(np.abs(a - b))) if a.size else 0.0
    return {
        "compared_envs": k,
        "compared_steps": n,
        "max_reward_diff": diff,
        "same_episode_ends": same_done,
        "reference_agrees": bool(same_done and diff <= AGREEMENT_TOL),
    }


def run(
    num_envs: int = DEFAULT_NUM_ENVS,
    steps: int = DEFAULT_STEPS,
    reference_envs: int = DEFAULT_REFERENCE_ENVS,
    reference_steps: int = DEFAULT_REFERENCE_STEPS,
    seed: int = DEFAULT_SEED,
    map: str = "default",
    cold_compile: bool = False,
    baseline: str | None = None,
    rounds: int = DEFAULT_ROUNDS,
) -> dict[str, Any]:
    """The whole benchmark: compiled run, pure-Python reference, ratio, machine
    (with ``cold_compile``, the compile time from an empty cache; with
    ``baseline``, the ratio to that commit, see :func:`measure_baseline`)."""
    if reference_envs > num_envs or reference_steps > steps:
        raise ValueError("the reference replays the measured run's first envs and steps: it cannot be larger")
    jit = measure(num_envs, steps, seed, map, record_envs=reference_envs)
    ref = measure_reference(reference_envs, reference_steps, seed, map)
    agreement = compare(jit, ref)
    for d in (jit, ref):
        d.pop("rewards", None)
        d.pop("done", None)
    out = {
        "machine": machine_info(),
        "jit": jit,
        "reference": ref,
        "speedup": jit["env_steps_per_s"] / ref["env_steps_per_s"],
        **agreement,
    }
    if cold_compile:
        out["cold_compile"] = measure_cold_compile(map)
    if baseline is not None:
        out["baseline"] = measure_baseline(baseline, num_envs, steps, seed, map, rounds)
    return out


def _report(r: dict[str, Any]) -> str:
    m, j, p = r["machine"], r["jit"], r["reference"]
    lines = [
        f"machine: {m['cpu_model']}, {m['cpu_count']} cores ({m['usable_cores']} usable), "
        f"numba {m['numba']} with {m['numba_threads']} threads ({m['numba_threading_layer']}), "
        f"numpy {m['numpy']}, python {m['python']}",
        f"Numba core      B={j['num_envs']:5d}: {j['env_steps_per_s']:12,.0f} env-steps/s "
        f"({j['batched_steps_per_s']:.1f} batched steps/s, {j['steps']} steps in {j['seconds']:.2f} s, "
        f"{j['episodes_finished']} episodes finished)",
        f"  construct + reset {j['construct_s']:.2f} s; first step (excluded) {j['warmup_s']:.2f} s; "
        f"kernels from: {j['kernels_from']}",
        f"pure Python     B={p['num_envs']:5d}: {p['env_steps_per_s']:12,.1f} env-steps/s "
        f"({p['steps']} steps in {p['seconds']:.2f} s; NUMBA_DISABLE_JIT=1)",
        f"ratio (Numba / pure Python): {r['speedup']:,.0f}x",
        f"reference reproduces the first {r['compared_envs']} envs x {r['compared_steps']} steps: "
        f"{r['reference_agrees']} (max reward difference {r['max_reward_diff']:.2e}, "
        f"same episode ends: {r['same_episode_ends']})",
    ]
    if "cold_compile" in r:
        c = r["cold_compile"]
        lines.append(
            f"Numba compile from an empty cache: {c['compile_s']:.1f} s "
            f"(construct + reset {c['construct_s']:.1f} s, first step {c['warmup_s']:.1f} s)"
        )
    if "baseline" in r:
        bl = r["baseline"]
        rates = ", ".join(f"{a:,.0f} / {b:,.0f}" for a, b in zip(bl["baseline_env_steps_per_s"],
                                                              bl["tree_env_steps_per_s"], strict=True))  # fmt: skip
        lines.append(
            f"against {bl['ref']} (alternating fresh runs, baseline / this tree env-steps/s: {rates}): "
            f"{bl['ratio']:.2f}x (median of {bl['rounds']} rounds; per CPU-second {bl['cpu_ratio']:.2f}x)"
        )
    if p.get("warnings"):
        lines.append("warnings without the JIT (silenced in the timed loop; uint64 wrap-around is intended):")
        lines += [f"  {w}" for w in p["warnings"]]
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    """Command-line options of the benchmark."""
    ap = argparse.ArgumentParser(
        description="Batched env-steps/s of the fireevac core (Numba) against the same core with the JIT disabled."
    )
    ap.add_argument("--num-envs", type=int, default=DEFAULT_NUM_ENVS, help="batch size B of the Numba run")
    ap.add_argument("--steps", type=int, default=DEFAULT_STEPS, help="timed batched steps of the Numba run")
    ap.add_argument("--reference-envs", type=int, default=DEFAULT_REFERENCE_ENVS, help="batch size of the reference")
    ap.add_argument("--reference-steps", type=int, default=DEFAULT_REFERENCE_STEPS, help="timed steps of the reference")
    ap.add_argument("--seed", type=int, default=DEFAULT_SEED, help="base seed of episodes and actions")
    ap.add_argument("--map", default="default", help="map name or path (default: the shipped 25x25 map)")
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of the text report")
    ap.add_argument(
        "--cold-compile", action="store_true", help="also time Numba compilation from an empty cache (slow)"
    )
    ap.add_argument(
        "--baseline",
        nargs="?",
        const=BASELINE_REF,
        default=None,
        metavar="REF",
        help=f"also measure git commit REF (default {BASELINE_REF}, before issue 8) and report the ratio",
    )
    ap.add_argument("--rounds", type=int, default=DEFAULT_ROUNDS, help="alternating runs of --baseline")
    ap.add_argument("--_reference-worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--_measure-worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--_cold-worker", action="store_true", help=argparse.SUPPRESS)
    return ap


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status."""
    args = build_parser().parse_args(argv)
    for name in ("num_envs", "steps", "reference_envs", "reference_steps", "rounds"):
        if getattr(args, name) < 1:
            print(f"error: --{name.replace('_', '-')} must be >= 1", file=sys.stderr)
            return 2
    if args._reference_worker:
        print(json.dumps(_reference_worker(args.num_envs, args.steps, args.seed, args.map)))
        return 0
    if args._measure_worker:
        print(json.dumps(measure(args.num_envs, args.steps, args.seed, args.map)))
        return 0
    if args._cold_worker:
        print(json.dumps(measure(2, 1, args.seed, args.map)))
        return 0
    try:
        result = run(
            args.num_envs,
            args.steps,
            args.reference_envs,
            args.reference_steps,
            args.seed,
            args.map,
            args.cold_compile,
            args.baseline,
            args.rounds,
        )
    except (ValueError, RuntimeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(json.dumps(result) if args.json else _report(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
