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

Also in the same run (unless ``--baseline none``), the same measurement of
another commit, by default the last one before the core redesign of issue 8
(``BASELINE_REV``): it is checked out into a temporary folder with ``git
archive`` and measured in subprocesses alternating with this tree, so that
the printed ratio compares the two under the same machine load.

Also in the same run (unless ``--maps none``), the compiled core on larger maps (issue 12): the
shipped real district ``helsinki`` (80 x 80, imported from OpenStreetMap) and a generated 256 x 256
city (``random-256x256-s0``: :func:`fireevac.world.generate.random_city` with seed 0), with a
smaller batch (``--map-envs``, observations grow with the map) and fewer steps.

Usage::

    python benchmarks/bench_env.py                  # B = 1024, 500 steps, reference 16 x 200, vs fcea0f4
    python benchmarks/bench_env.py --cold-compile   # and the compile times from an empty Numba cache
    python benchmarks/bench_env.py --baseline none  # without the comparison with the baseline commit
    python benchmarks/bench_env.py --maps helsinki  # larger maps: only the shipped district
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
AGREEMENT_TOL = 1e-9
"""Largest reward difference allowed between the compiled and interpreted cores (libm rounding)."""
BASELINE_REV = "fcea0f4"
"""The commit measured against by default: the last one before the core redesign (issue 8)."""
DEFAULT_ROUNDS = 3
"""Alternating rounds (this tree, then the baseline) of the comparison; the ratio is of the medians."""
DEFAULT_MAPS = ("helsinki", "random-256x256-s0")
"""The larger maps measured besides the default one: the shipped district and a generated 256 x 256 city."""
DEFAULT_MAP_ENVS = 256
"""B on the larger maps (at most ``--num-envs``): a 256 x 256 map's observations take 0.5 MB per env."""
DEFAULT_MAP_STEPS = 100
"""Timed batched steps on the larger maps (at most ``--steps``)."""
REPO = Path(__file__).resolve().parents[1]
"""The repository this benchmark belongs to (its ``src/`` is the tree measured)."""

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


def _worker(args: list[str], src: Path | None = None, **env: str) -> dict[str, Any]:
    """Run this script's hidden worker mode ``args`` in a subprocess and return its JSON line;
    ``src`` puts another tree's ``src/`` first on the path (the baseline)."""
    environ = dict(os.environ, **env)
    if src is not None:
        environ["PYTHONPATH"] = os.pathsep.join([str(src), *filter(None, [environ.get("PYTHONPATH")])])
    cmd = [sys.executable, str(Path(__file__).resolve()), *args]
    proc = subprocess.run(cmd, env=environ, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"the worker run {' '.join(args)} failed (exit {proc.returncode}):\n{proc.stderr}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def measure_cold_compile(map: str = "default", src: Path | None = None) -> dict[str, Any]:
    """Compile time from an empty Numba cache, in a subprocess with a fresh ``NUMBA_CACHE_DIR``
    (of the tree ``src``, this one by default).

    ``construct_s`` includes compiling the distance field, ``warmup_s`` the reset,
    observation and step kernels."""
    with tempfile.TemporaryDirectory(prefix="fireevac-numba-cache-") as cache:
        out = _worker(["--_cold-worker", "--map", map], src, NUMBA_CACHE_DIR=cache)
    out["compile_s"] = out["construct_s"] + out["warmup_s"]
    return out


def export_revision(rev: str, dest: Path) -> Path:
    """Write the files of commit ``rev`` of this repository into ``dest`` (``git archive``) and
    return its ``src/`` folder."""
    try:
        archive = subprocess.run(
            ["git", "-C", str(REPO), "archive", "--format=tar", rev], capture_output=True, check=False
        )
    except OSError as exc:
        raise RuntimeError(f"cannot run git to check out the baseline {rev!r}: {exc}") from exc
    if archive.returncode != 0:
        raise RuntimeError(f"cannot check out the baseline {rev!r}: {archive.stderr.decode().strip()}")
    with tarfile.open(fileobj=io.BytesIO(archive.stdout)) as tar:
        tar.extractall(dest, filter="data")
    return dest / "src"


def compare_baseline(
    rev: str = BASELINE_REV,
    num_envs: int = DEFAULT_NUM_ENVS,
    steps: int = DEFAULT_STEPS,
    seed: int = DEFAULT_SEED,
    map: str = "default",
    rounds: int = DEFAULT_ROUNDS,
    cold_compile: bool = False,
) -> dict[str, Any]:
    """This tree against commit ``rev``, measured in the same run: ``rounds`` alternating pairs of
    subprocesses (this tree, then the baseline, each warmed up and then timed like :func:`measure`)
    on the same seeds and actions; ``ratio`` is the median of the paired ratios of env-steps/s
    (``cpu_ratio`` the same per CPU-second of all threads, steadier on a loaded machine).  With
    ``cold_compile`` both trees' compile times from an empty cache are measured too."""
    args = ["--_measure-worker", "--num-envs", str(num_envs), "--steps", str(steps), "--seed", str(seed)]
    args += ["--map", map]
    if rounds < 1:
        raise ValueError(f"rounds must be >= 1, got {rounds}")
    with tempfile.TemporaryDirectory(prefix="fireevac-baseline-") as tmp:
        base_src = export_revision(rev, Path(tmp))
        trees = {"current": REPO / "src", "baseline": base_src}
        _worker(["--_cold-worker", "--map", map], base_src)  # fills the baseline's own Numba cache
        runs: dict[str, list[float]] = {"current": [], "baseline": []}
        per_cpu: dict[str, list[float]] = {"current": [], "baseline": []}
        for _ in range(rounds):
            for name, src in trees.items():
                r = _worker(args, src)
                runs[name].append(r["env_steps_per_s"])
                per_cpu[name].append(r["env_steps"] / r["cpu_seconds"])
        out: dict[str, Any] = {"rev": rev, "rounds": rounds, "env_steps_per_s": runs}
        out["current_env_steps_per_s"] = float(np.median(runs["current"]))
        out["baseline_env_steps_per_s"] = float(np.median(runs["baseline"]))
        # the median of the paired ratios: load from other processes cancels out as far as it can
        out["ratio"] = float(np.median(np.array(runs["current"]) / np.array(runs["baseline"])))
        out["cpu_ratio"] = float(np.median(np.array(per_cpu["current"]) / np.array(per_cpu["baseline"])))
        if cold_compile:
            out["cold_compile_s"] = {name: measure_cold_compile(map, src)["compile_s"] for name, src in trees.items()}
            out["cold_compile_ratio"] = out["cold_compile_s"]["current"] / out["cold_compile_s"]["baseline"]
    return out


def bench_map(spec: str):
    """A map for the benchmark: ``random-HxW-sS`` is :func:`fireevac.world.generate.random_city` (H, W,
    seed S); anything else is a shipped map name or a map file path, as the simulation takes it."""
    import re

    m = re.fullmatch(r"random-(\d+)x(\d+)-s(\d+)", spec)
    if m is None:
        return spec
    from fireevac.world.generate import random_city

    return random_city(int(m.group(1)), int(m.group(2)), seed=int(m.group(3)))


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
    city = bench_map(map)
    t0 = time.perf_counter()
    sim = Sim(num_envs, map=city)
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
        "map": map,
        "map_shape": [sim.H, sim.W],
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

        sim = Sim(1, map=bench_map(map))
        sim.reset(seed)
        sim.step(np.zeros((1, sim.action_size)))
    seen = sorted({f"{Path(w.filename).name}:{w.lineno}: {w.category.__name__}: {w.message}" for w in caught})
    with np.errstate(over="ignore"):
        out = measure(num_envs, steps, seed, map, record_envs=num_envs)
    out["warnings"] = seen
    return out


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
    maps: tuple[str, ...] = (),
    map_envs: int = DEFAULT_MAP_ENVS,
    map_steps: int = DEFAULT_MAP_STEPS,
) -> dict[str, Any]:
    """The whole benchmark: compiled run, pure-Python reference, ratio, machine (with
    ``cold_compile``, the compile time from an empty cache; with ``baseline``, the comparison
    with that commit, :func:`compare_baseline`; with ``maps``, :func:`measure` on each of them with
    ``min(num_envs, map_envs)`` envs and ``min(steps, map_steps)`` steps)."""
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
    if baseline:
        out["baseline"] = compare_baseline(baseline, num_envs, steps, seed, map, rounds, cold_compile)
    if maps:
        out["maps"] = [measure(min(num_envs, map_envs), min(steps, map_steps), seed, m) for m in maps]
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
        b = r["baseline"]
        lines.append(
            f"against {b['rev']} (median of {b['rounds']} alternating rounds, same run): "
            f"{b['current_env_steps_per_s']:,.0f} vs {b['baseline_env_steps_per_s']:,.0f} env-steps/s, "
            f"ratio {b['ratio']:.2f}x (per CPU-second {b['cpu_ratio']:.2f}x)"
        )
        if "cold_compile_s" in b:
            c = b["cold_compile_s"]
            lines.append(
                f"  compile from an empty cache: {c['current']:.1f} s vs {c['baseline']:.1f} s "
                f"(ratio {b['cold_compile_ratio']:.2f})"
            )
    for mr in r.get("maps", ()):
        h, w = mr["map_shape"]
        lines.append(
            f"map {mr['map']} ({h}x{w}), B={mr['num_envs']}: {mr['env_steps_per_s']:,.0f} env-steps/s "
            f"({mr['steps']} steps in {mr['seconds']:.2f} s, {mr['episodes_finished']} episodes finished; "
            f"construct + reset {mr['construct_s']:.2f} s)"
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
        default=BASELINE_REV,
        metavar="REV",
        help=f"also measure this git commit, checked out into a temporary folder, in alternating rounds "
        f"(default {BASELINE_REV}, the last commit before the core redesign; 'none' skips it)",
    )
    ap.add_argument("--rounds", type=int, default=DEFAULT_ROUNDS, help="alternating rounds of the baseline comparison")
    ap.add_argument(
        "--maps",
        default=",".join(DEFAULT_MAPS),
        metavar="MAP[,MAP...]",
        help="larger maps also measured (names, paths or random-HxW-sS for a generated city; 'none' skips them; "
        f"default {','.join(DEFAULT_MAPS)})",
    )
    ap.add_argument("--map-envs", type=int, default=DEFAULT_MAP_ENVS, help="batch size on the larger maps (at most B)")
    ap.add_argument("--map-steps", type=int, default=DEFAULT_MAP_STEPS, help="timed steps on the larger maps")
    ap.add_argument("--_reference-worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--_measure-worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--_cold-worker", action="store_true", help=argparse.SUPPRESS)
    return ap


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status."""
    args = build_parser().parse_args(argv)
    for name in ("num_envs", "steps", "reference_envs", "reference_steps", "rounds", "map_envs", "map_steps"):
        if getattr(args, name) < 1:
            print(f"error: --{name.replace('_', '-')} must be >= 1", file=sys.stderr)
            return 2
    if args._reference_worker:
        print(json.dumps(_reference_worker(args.num_envs, args.steps, args.seed, args.map)))
        return 0
    if args._cold_worker:
        print(json.dumps(measure(2, 1, args.seed, args.map)))
        return 0
    if args._measure_worker:
        print(json.dumps(measure(args.num_envs, args.steps, args.seed, args.map)))
        return 0
    baseline = None if args.baseline.lower() == "none" else args.baseline
    maps = () if args.maps.lower() == "none" else tuple(m.strip() for m in args.maps.split(",") if m.strip())
    try:
        result = run(
            args.num_envs, args.steps, args.reference_envs, args.reference_steps, args.seed, args.map,
            args.cold_compile, baseline, args.rounds, maps, args.map_envs, args.map_steps,
        )  # fmt: skip
    except (ValueError, RuntimeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(json.dumps(result) if args.json else _report(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
