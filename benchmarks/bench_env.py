"""Batched environment steps per second of the simulation core.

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
another commit, by default the last one before the core redesign
(``BASELINE_REV``): it is checked out into a temporary folder with ``git
archive`` and measured in subprocesses alternating with this tree, so that
the printed ratio compares the two under the same machine load.

Also in the same run (unless ``--maps none``), the compiled core on larger maps: the
shipped real district ``helsinki`` (80 x 80, imported from OpenStreetMap) and a generated 256 x 256
city (``random-256x256-s0``: :func:`fireevac.world.generate.random_city` with seed 0), with a
smaller batch (``--map-envs``, observations grow with the map) and fewer steps.

With ``--scale`` it measures crowds and teams instead: env-steps/s and
agent-steps/s (env-steps times N + M) for N evacuees in :data:`SCALE_N` and M rescuers in
:data:`SCALE_M` (one HLR and M - 1 LLRs) on the default map and on a generated 64 x 64 city, B = 256,
random actions; the two throughput targets (:data:`SCALE_TARGETS`); and a profile of the largest
case, a table of where a step's time goes (:func:`profile_step`).

Usage::

    python benchmarks/bench_env.py                  # B = 1024, 500 steps, reference 16 x 200, vs BASELINE_REV
    python benchmarks/bench_env.py --cold-compile   # and the compile times from an empty Numba cache
    python benchmarks/bench_env.py --baseline none  # without the comparison with the baseline commit
    python benchmarks/bench_env.py --maps helsinki  # larger maps: only the shipped district
    python benchmarks/bench_env.py --json           # one JSON object
    python benchmarks/bench_env.py --scale          # crowds and teams: N x M grid, targets, profile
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
"""B of the measured run."""
DEFAULT_STEPS = 500
"""Timed batched steps of the measured run (after the warm-up step)."""
DEFAULT_REFERENCE_ENVS = 16
"""B of the pure-Python reference run."""
DEFAULT_REFERENCE_STEPS = 200
"""Timed batched steps of the reference run (few: the interpreted core is slow)."""
DEFAULT_SEED = 0
"""Environment i starts with episode seed ``seed + i``; its actions come from ``default_rng([seed, i])``."""
AGREEMENT_TOL = 1e-9
"""Largest reward difference allowed between the compiled and interpreted cores (libm rounding)."""
BASELINE_REV = "fcea0f4"
"""The commit measured against by default: the last one before the core redesign."""
DEFAULT_ROUNDS = 3
"""Alternating rounds (this tree, then the baseline) of the comparison; the ratio is of the medians."""
DEFAULT_MAPS = ("helsinki", "random-256x256-s0")
"""The larger maps measured besides the default one: the shipped district and a generated 256 x 256 city."""
DEFAULT_MAP_ENVS = 256
"""B on the larger maps (at most ``--num-envs``): a 256 x 256 map's observations take 0.5 MB per env."""
DEFAULT_MAP_STEPS = 100
"""Timed batched steps on the larger maps (at most ``--steps``)."""
SCALE_N = (1, 8, 32, 64)
"""Evacuee counts N of ``--scale``."""
SCALE_M = (2, 4, 8)
"""Rescuer counts M of ``--scale``: one HLR and M - 1 LLRs (the crowd study's teams)."""
SCALE_MAPS = ("default", "random-64x64-s0")
"""Maps of ``--scale``: the shipped 25 x 25 map and a generated 64 x 64 city."""
SCALE_ENVS = 256
"""B of ``--scale``."""
SCALE_STEPS = 40
"""Timed batched steps per case of ``--scale`` (after one warm-up step)."""
SCALE_TARGETS = (("random-40x40-s0", 4, 4, 20_000.0), ("random-64x64-s0", 64, 8, 4_000.0))
"""The throughput targets for crowds and teams on 2 cores: (map, N, M, env-steps/s)."""
PROFILE_CASE = ("random-64x64-s0", 64, 8)
"""The case ``--scale`` profiles: the largest (map, N, M)."""
PROFILE_STEPS = 30
"""Timed batched steps of the profile."""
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
    settings: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Time ``steps`` batched steps of B = ``num_envs`` environments after one warm-up step
    (``settings``: ``SimConfig`` keys, e.g. ``n_evacuees`` and ``rescuers``; the defaults without).

    Returns the keys of :data:`RESULT_KEYS`; with ``record_envs > 0`` also
    ``rewards`` and ``done`` (lists ``[steps + 1][record_envs]``, warm-up step
    first) of the first environments, for the reference comparison."""
    import numba

    from fireevac.config import SimConfig
    from fireevac.core.sim import Sim

    if num_envs < 1 or steps < 1:
        raise ValueError(f"num_envs and steps must be >= 1, got {num_envs} and {steps}")
    city = bench_map(map)
    t0 = time.perf_counter()
    sim = Sim(num_envs, map=city, config=SimConfig.from_kwargs(**settings) if settings else None)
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


def team(M: int) -> tuple[str, ...]:
    """The team of M rescuers of ``--scale``: one HLR and M - 1 LLRs."""
    if M < 2:
        raise ValueError(f"a team needs at least one HLR and one LLR, got M = {M}")
    return ("hlr",) + ("llr",) * (M - 1)


def measure_case(map: str, N: int, M: int, num_envs: int, steps: int, seed: int = DEFAULT_SEED) -> dict[str, Any]:
    """:func:`measure` of N evacuees and the team of M rescuers (:func:`team`) on ``map``, with
    ``agent_steps_per_s`` (env-steps/s times N + M) and ``cpu_env_steps_per_s`` (env-steps per
    CPU-second of all threads: what the step costs, less sensitive than wall time to other load)."""
    r = measure(num_envs, steps, seed, map, settings={"n_evacuees": N, "rescuers": team(M)})
    r.update(n_evacuees=N, n_rescuers=M)
    r["agent_steps_per_s"] = r["env_steps_per_s"] * (N + M)
    r["cpu_env_steps_per_s"] = r["env_steps"] / r["cpu_seconds"]
    return r


K: Any = None
"""``fireevac.core.kernels`` once :func:`_profile_kernels` has imported it (lazily, like every fireevac import here)."""

PROFILE_ROWS = (
    ("rescuers", "rescuers: A* paths, moves, interceptions"),
    ("evacuee_fields", "evacuees: path fields (distance fields, descent)"),
    ("evacuee_rest", "evacuees: perception, panic, herd, moves"),
    ("fire", "fire spread (the fire model)"),
    ("observe", "observation: fields of view, sightings, fire map"),
    ("encode", "observation encoding (vector and grid)"),
    ("outcome", "casualties, reward, termination"),
    ("reset", "episode resets (auto-reset)"),
    ("other", "Python around the kernels (actions, results)"),
)
"""Rows of the profile table (:func:`profile_step`): key and description."""


def _profile_kernels():
    """The profile's own Numba driver of one kernel phase (compiled on first use): the phases of
    ``kernels.step_envs`` for every env of the batch, on one thread, with the cycle counter
    (``kernels.cycles``) read between the named parts.  ``clock``: rescuers, evacuees, their path
    fields (``kernels.WORK_TYPE.clock``), casualties/reward/termination, observation."""
    global K  # a global, not a closure variable: Numba's cache hashes closure variables
    from numba import njit

    from fireevac.core import kernels as K

    # not cached: Numba cannot reload a cached closure of a module loaded from a file path (the tests load
    # this script with importlib; a cache written by `python benchmarks/bench_env.py` then fails to load)
    @njit(cache=False)
    def profiled_phase(phase, actions, S, P, T, clock):
        H, W = T.terrain.shape
        if phase == 0:
            w = K.make_work(H * W, T.kinds.shape[0], S.evac_pos.shape[1])
            for b in range(S.t.shape[0]):
                if not S.done[b]:
                    t0 = K.cycles()
                    K.move_rescuers(S, P, T, w, actions, b)
                    t1 = K.cycles()
                    K.move_evacuees(S, P, T, w, b)
                    clock[0] += t1 - t0
                    clock[1] += K.cycles() - t1
            clock[2] += w.clock[0]
            return
        for b in range(S.t.shape[0]):
            if not S.done[b]:
                t0 = K.cycles()
                t_before = S.t[b]
                K.casualties(S, T, b)
                S.t[b] = t_before + 1
                t1 = K.cycles()
                K.observe(S, P, T, b, True)
                t2 = K.cycles()
                K.reward(S, P, T, b, t_before)
                K.terminate(S, P, b)
                clock[3] += (t1 - t0) + (K.cycles() - t2)
                clock[4] += t2 - t1

    return profiled_phase


def profile_step(
    map: str = PROFILE_CASE[0],
    N: int = PROFILE_CASE[1],
    M: int = PROFILE_CASE[2],
    num_envs: int = SCALE_ENVS,
    steps: int = PROFILE_STEPS,
    seed: int = DEFAULT_SEED,
) -> dict[str, Any]:
    """Where a step's time goes, on one thread: ``Sim.step`` with random actions, its fire model,
    observation encoding and resets timed from Python (wall clock), and its two kernel phases run by
    :func:`_profile_kernels` and split between their parts by the cycle counter.  Returns
    ``seconds`` (the timed loop), ``env_steps`` and ``parts``: per :data:`PROFILE_ROWS` key the wall
    seconds (``other`` is the loop less every timed part).  The run gives the same states as
    ``Sim.step`` (``tests/test_benchmarks.py``).  Without a cycle counter (not x86-64) the kernel
    phases are not split (their parts are 0 and ``split`` is False)."""
    import numba

    from fireevac.config import SimConfig
    from fireevac.core import kernels as K
    from fireevac.core.sim import Sim

    driver = _profile_kernels()
    cfg = SimConfig.from_kwargs(n_evacuees=N, rescuers=team(M))
    sim = Sim(num_envs, map=bench_map(map), config=cfg)
    actions = draw_actions(sim.action_low, sim.action_high, num_envs, steps + 1, seed)
    wall = dict.fromkeys(("phase0", "phase1", "fire", "encode", "reset"), 0.0)
    clock = np.zeros(5, dtype=np.int64)
    real_kernel = K.step_kernel

    def step_kernel(phase, a, states, params, tables):
        t = time.perf_counter()
        driver(phase, a, states[0], params[0], tables[0], clock)
        wall[f"phase{phase}"] += time.perf_counter() - t

    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        sim.reset(seed)
        K.step_kernel = step_kernel
        sim.step(actions[0])  # warm-up: compiles the driver (or loads it from the cache)
        _time_python_parts(sim, wall)
        for key in wall:
            wall[key] = 0.0
        clock[:] = 0
        t0 = time.perf_counter()
        for i in range(1, steps + 1):
            sim.step(actions[i])
        seconds = time.perf_counter() - t0
    finally:
        K.step_kernel = real_kernel
        numba.set_num_threads(threads)
    parts, split = _step_parts(wall, clock, seconds)
    return {
        "map": map, "map_shape": [sim.H, sim.W], "n_evacuees": N, "n_rescuers": M, "num_envs": num_envs,
        "steps": steps, "env_steps": num_envs * steps, "seconds": seconds, "parts": parts, "split": split,
    }  # fmt: skip


def _time_python_parts(sim: Any, wall: dict[str, float]) -> None:
    """Wrap the parts of ``sim.step`` outside the kernel (its fire model's spread, the observation
    encoding, the resets) so that each adds its wall seconds to ``wall`` under its key."""

    def timed(key, fn):
        def call(*args):
            t = time.perf_counter()
            out = fn(*args)
            wall[key] += time.perf_counter() - t
            return out

        return call

    fire = sim.fire_model
    sim.fire_model = type("TimedFire", (), {"spread": staticmethod(timed("fire", fire.spread))})()
    sim._write_obs = timed("encode", sim._write_obs)
    reset = sim._reset

    def timed_reset(*args):  # less the observation encoding inside it (timed as "encode")
        t, e = time.perf_counter(), wall["encode"]
        reset(*args)
        wall["reset"] += time.perf_counter() - t - (wall["encode"] - e)

    sim._reset = timed_reset


def _step_parts(wall: dict[str, float], clock: np.ndarray, seconds: float) -> tuple[dict[str, float], bool]:
    """The wall seconds of every :data:`PROFILE_ROWS` part: the two kernel phases' wall time shared
    among their parts in proportion to the cycle counts in ``clock``, the parts timed from Python as
    they are, and ``other`` the rest of ``seconds``.  Also whether the phases could be split (a
    cycle counter ran); if not, each phase's time goes to one part (``evacuee_rest``, ``outcome``)."""
    c = clock.astype(np.float64)
    split = bool(c[0] + c[1] > 0 and c[3] + c[4] > 0)
    p0 = wall["phase0"] / (c[0] + c[1]) if split else 0.0
    p1 = wall["phase1"] / (c[3] + c[4]) if split else 0.0
    parts = {
        "rescuers": p0 * c[0],
        "evacuee_fields": p0 * c[2],
        "evacuee_rest": p0 * (c[1] - c[2]) if split else wall["phase0"],
        "fire": wall["fire"],
        "observe": p1 * c[4],
        "encode": wall["encode"],
        "outcome": p1 * c[3] if split else wall["phase1"],
        "reset": wall["reset"],
    }
    parts["other"] = max(0.0, seconds - sum(parts.values()))
    return parts, split


def run_scale(
    maps: tuple[str, ...] = SCALE_MAPS,
    ns: tuple[int, ...] = SCALE_N,
    ms: tuple[int, ...] = SCALE_M,
    num_envs: int = SCALE_ENVS,
    steps: int = SCALE_STEPS,
    seed: int = DEFAULT_SEED,
    targets: tuple[tuple[str, int, int, float], ...] = SCALE_TARGETS,
    profile: tuple[str, int, int] | None = PROFILE_CASE,
    profile_steps: int = PROFILE_STEPS,
) -> dict[str, Any]:
    """``--scale``: :func:`measure_case` for every map, N and M, then each target case of
    ``targets`` (measured anew, with its goal), then :func:`profile_step` of ``profile``."""
    out: dict[str, Any] = {"machine": machine_info(), "load_before": os.getloadavg()}
    out["cases"] = [measure_case(m, N, M, num_envs, steps, seed) for m in maps for N in ns for M in ms]
    out["targets"] = []
    for m, N, M, goal in targets:
        r = measure_case(m, N, M, num_envs, steps, seed)
        r["target_env_steps_per_s"] = goal
        out["targets"].append(r)
    if profile is not None:
        out["profile"] = profile_step(*profile, num_envs=num_envs, steps=profile_steps, seed=seed)
    out["load_after"] = os.getloadavg()
    out["machine"] = machine_info()
    return out


def _report_scale(r: dict[str, Any]) -> str:
    m = r["machine"]
    load = (
        ", ".join(f"{x:.1f}" for x in r["load_before"]) + " before; " + ", ".join(f"{x:.1f}" for x in r["load_after"])
    )
    lines = [
        f"machine: {m['cpu_model']}, {m['cpu_count']} cores ({m['usable_cores']} usable), numba {m['numba']} with "
        f"{m['numba_threads']} threads ({m['numba_threading_layer']}); load average {load} after",
        "team: one HLR and M - 1 LLRs; random actions, full observations, auto-reset; "
        "agent-steps = env-steps x (N + M);",
        "cpu: env-steps per CPU-second of all threads (the step's cost, less sensitive to other load than wall time)",
        "",
        "| map | N | M | B | env-steps/s | agent-steps/s | cpu env-steps/s | episodes ended |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for c in r["cases"]:
        h, w = c["map_shape"]
        lines.append(
            f"| {c['map']} ({h}x{w}) | {c['n_evacuees']} | {c['n_rescuers']} | {c['num_envs']} | "
            f"{c['env_steps_per_s']:,.0f} | {c['agent_steps_per_s']:,.0f} | {c['cpu_env_steps_per_s']:,.0f} | "
            f"{c['episodes_finished']} |"
        )
    if r["targets"]:
        lines += ["", "targets (on 2 cores):"]
    for t in r["targets"]:
        h, w = t["map_shape"]
        lines.append(
            f"  N={t['n_evacuees']}, M={t['n_rescuers']} on {t['map']} ({h}x{w}): {t['env_steps_per_s']:,.0f} "
            f"env-steps/s (cpu {t['cpu_env_steps_per_s']:,.0f}), target {t['target_env_steps_per_s']:,.0f}"
        )
    if "profile" in r:
        p = r["profile"]
        h, w = p["map_shape"]
        total = p["seconds"]
        lines += [
            "",
            f"where a step's time goes: N={p['n_evacuees']}, M={p['n_rescuers']} on {p['map']} ({h}x{w}), "
            f"B={p['num_envs']}, {p['steps']} steps on one thread ({p['env_steps'] / total:,.0f} env-steps/s)",
            "",
            "| part | share | us per env-step |",
            "|---|---:|---:|",
        ]
        for key, label in PROFILE_ROWS:
            sec = p["parts"][key]
            lines.append(f"| {label} | {100 * sec / total:.1f} % | {1e6 * sec / p['env_steps']:.1f} |")
        if not p["split"]:
            lines.append("(no cycle counter on this machine: the kernel phases are not split)")
    return "\n".join(lines)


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
    ap.add_argument(
        "--scale",
        action="store_true",
        help="measure crowds and teams instead: N evacuees x M rescuers on the default map and a "
        "generated 64x64 city, the two throughput targets and a profile of the largest case",
    )
    ap.add_argument(
        "--scale-envs", type=int, default=SCALE_ENVS, help=f"batch size B of --scale (default {SCALE_ENVS})"
    )
    ap.add_argument(
        "--scale-steps", type=int, default=SCALE_STEPS, help=f"timed steps per case of --scale (default {SCALE_STEPS})"
    )
    ap.add_argument(
        "--scale-n",
        default=",".join(map(str, SCALE_N)),
        metavar="N[,N...]",
        help=f"evacuee counts of --scale (default {','.join(map(str, SCALE_N))})",
    )
    ap.add_argument(
        "--scale-m",
        default=",".join(map(str, SCALE_M)),
        metavar="M[,M...]",
        help=f"rescuer counts of --scale, one HLR and M - 1 LLRs (default {','.join(map(str, SCALE_M))})",
    )
    ap.add_argument(
        "--scale-maps",
        default=",".join(SCALE_MAPS),
        metavar="MAP[,MAP...]",
        help=f"maps of --scale ('none': only the targets and the profile; default {','.join(SCALE_MAPS)})",
    )
    ap.add_argument(
        "--profile-steps", type=int, default=PROFILE_STEPS, help=f"timed steps of the profile (default {PROFILE_STEPS})"
    )
    ap.add_argument("--no-targets", action="store_true", help="--scale without the target cases")
    ap.add_argument("--no-profile", action="store_true", help="--scale without the profile")
    ap.add_argument("--_reference-worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--_measure-worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--_cold-worker", action="store_true", help=argparse.SUPPRESS)
    return ap


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status."""
    args = build_parser().parse_args(argv)
    for name in ("num_envs", "steps", "reference_envs", "reference_steps", "rounds", "map_envs", "map_steps",
                 "scale_envs", "scale_steps", "profile_steps"):  # fmt: skip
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
    if args.scale:
        try:
            ns = tuple(int(x) for x in args.scale_n.split(","))
            ms = tuple(int(x) for x in args.scale_m.split(","))
            scale_maps = tuple(x.strip() for x in args.scale_maps.split(",") if x.strip() and x.strip() != "none")
            result = run_scale(
                scale_maps, ns, ms, args.scale_envs, args.scale_steps, args.seed,
                () if args.no_targets else SCALE_TARGETS, None if args.no_profile else PROFILE_CASE,
                args.profile_steps,
            )  # fmt: skip
        except (ValueError, RuntimeError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1
        print(json.dumps(result) if args.json else _report_scale(result))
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
