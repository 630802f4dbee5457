"""Smoke tests of ``benchmarks/bench_env.py`` with tiny sizes (no wall-time assertions)."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_env.py"


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_env", BENCH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _positive_finite(x) -> bool:
    return isinstance(x, int | float) and math.isfinite(x) and x > 0


def test_measure_returns_positive_finite_figures(bench):
    r = bench.measure(num_envs=3, steps=2, record_envs=2)
    assert set(bench.RESULT_KEYS) <= set(r)
    for key in ("env_steps", "seconds", "env_steps_per_s", "batched_steps_per_s", "construct_s", "warmup_s"):
        assert _positive_finite(r[key]), key
    assert r["env_steps"] == 6
    assert r["jit_disabled"] is False
    assert len(r["rewards"]) == 3 and all(len(row) == 2 for row in r["rewards"])


def test_actions_of_an_env_do_not_depend_on_batch_or_length(bench):
    import numpy as np

    low, high = np.array([0.0, -1.0]), np.array([6.0, 1.0])
    big = bench.draw_actions(low, high, num_envs=5, steps=7, seed=3)
    small = bench.draw_actions(low, high, num_envs=2, steps=4, seed=3)
    assert big.shape == (7, 5, 2)
    assert np.array_equal(big[:4, :2], small)
    assert (big >= low).all() and (big <= high).all()


def test_json_run_with_reference(bench, capsys):
    argv = ["--num-envs", "4", "--steps", "3", "--reference-envs", "2", "--reference-steps", "2", "--json"]
    argv += ["--baseline", "none", "--maps", "none"]
    assert bench.main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    assert {"machine", "jit", "reference", "speedup", "reference_agrees", "max_reward_diff"} <= set(out)
    for part in ("jit", "reference"):
        assert set(bench.RESULT_KEYS) <= set(out[part])
        assert _positive_finite(out[part]["env_steps_per_s"])
    assert out["reference"]["jit_disabled"] is True
    assert out["jit"]["jit_disabled"] is False
    assert out["jit"]["kernels_from"] in ("cache", "compiled")
    assert out["reference"]["kernels_from"] == "interpreted"
    assert _positive_finite(out["speedup"])
    for key in ("cpu_model", "cpu_count", "numba_threads"):
        assert key in out["machine"]
    # the interpreted core replays the compiled one exactly on the same seeds and actions
    assert out["reference_agrees"] is True


def test_larger_maps_are_measured(bench, capsys):
    argv = ["--num-envs", "3", "--steps", "2", "--reference-envs", "1", "--reference-steps", "1", "--baseline", "none"]
    argv += ["--maps", "helsinki,random-40x48-s1", "--map-envs", "2", "--map-steps", "1"]
    assert bench.main(argv) == 0
    text = capsys.readouterr().out
    assert "map helsinki (80x80), B=2:" in text and "map random-40x48-s1 (40x48), B=2:" in text
    r = bench.measure(num_envs=2, steps=1, map="random-40x48-s1")
    assert r["map_shape"] == [40, 48] and _positive_finite(r["env_steps_per_s"])


def test_help_and_bad_sizes(bench, capsys):
    with pytest.raises(SystemExit) as exc:
        bench.main(["--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    for opt in ("--num-envs", "--steps", "--reference-envs", "--reference-steps", "--json", "--baseline", "--rounds"):
        assert opt in text
    assert bench.main(["--num-envs", "0"]) == 2
    assert bench.main(["--num-envs", "2", "--reference-envs", "4", "--steps", "2", "--reference-steps", "1"]) == 1


@pytest.mark.slow
def test_cold_compile_is_measured(bench):
    out = bench.measure_cold_compile()
    assert out["kernels_from"] == "compiled"
    assert _positive_finite(out["compile_s"])


def test_unknown_baseline_is_refused_by_name(bench, capsys):
    argv = ["--num-envs", "2", "--steps", "1", "--reference-envs", "1", "--reference-steps", "1"]
    assert bench.main([*argv, "--baseline", "no-such-commit-xyz"]) == 1
    assert "no-such-commit-xyz" in capsys.readouterr().err
    assert bench.main(["--rounds", "0"]) == 2


@pytest.mark.slow
def test_baseline_comparison_measures_both_trees(bench, tmp_path):
    """The comparison checks out the baseline and times it against this tree (a cold compile of
    the baseline: slow).  The baseline here is this tree's own HEAD, so both sides run the same code."""
    out = bench.compare_baseline("HEAD", num_envs=4, steps=3, rounds=1)
    assert out["rev"] == "HEAD" and out["rounds"] == 1
    assert len(out["env_steps_per_s"]["current"]) == len(out["env_steps_per_s"]["baseline"]) == 1
    assert _positive_finite(out["ratio"]) and _positive_finite(out["cpu_ratio"])


def test_profiled_step_gives_the_states_of_the_real_step(bench, monkeypatch):
    """The profile's driver (``--scale``) runs the step's phases as ``kernels.step_envs`` does."""
    import numpy as np

    from fireevac.config import SimConfig
    from fireevac.core import kernels as K
    from fireevac.core.sim import Sim

    cfg = SimConfig.from_kwargs(n_evacuees=4, rescuers=bench.team(3))
    sims = [Sim(4, config=cfg) for _ in range(2)]
    for sim in sims:
        sim.reset(5)
    actions = bench.draw_actions(sims[0].action_low, sims[0].action_high, 4, 40, seed=2)
    driver, clock = bench._profile_kernels(), np.zeros(5, dtype=np.int64)
    real = K.step_kernel
    for a in actions:
        sims[0].step(a)
        monkeypatch.setattr(K, "step_kernel", lambda phase, x, st, pa, ta: driver(phase, x, st[0], pa[0], ta[0], clock))
        sims[1].step(a)
        monkeypatch.setattr(K, "step_kernel", real)
    for name in sims[0].state._fields:
        assert np.array_equal(getattr(sims[0].state, name), getattr(sims[1].state, name), equal_nan=True), name
    assert np.array_equal(sims[0].obs_grid, sims[1].obs_grid)
    assert (clock >= 0).all() and clock[1] >= clock[2]


def test_scale_run_reports_every_case(bench):
    r = bench.run_scale(("default",), (1, 3), (2, 3), num_envs=2, steps=2, targets=(), profile=None)
    assert [(c["n_evacuees"], c["n_rescuers"]) for c in r["cases"]] == [(1, 2), (1, 3), (3, 2), (3, 3)]
    for c in r["cases"]:
        assert _positive_finite(c["env_steps_per_s"]) and _positive_finite(c["agent_steps_per_s"])
        assert c["agent_steps_per_s"] == pytest.approx(c["env_steps_per_s"] * (c["n_evacuees"] + c["n_rescuers"]))
    p = bench.profile_step("default", 3, 3, num_envs=2, steps=3)
    assert set(p["parts"]) == {key for key, _ in bench.PROFILE_ROWS}
    assert all(v >= 0 for v in p["parts"].values())
    assert sum(p["parts"].values()) == pytest.approx(p["seconds"], rel=1e-6) or p["parts"]["other"] == 0.0
    assert "where a step's time goes" in bench._report_scale({**r, "profile": p})
