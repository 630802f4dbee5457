"""Smoke tests of ``benchmarks/bench_train.py`` with tiny sizes (no wall-time assertions)."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_train.py"
TINY = ["--set", "num_envs=8", "--set", "frames_per_batch=128", "--set", "sub_batch_size=64", "--set", "num_epochs=1"]


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_train", BENCH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_trainer_figures_are_positive_and_finite(bench, capsys):
    assert bench.main(["--iterations", "1", "--baseline", "none", "--sb3", "none", "--json", *TINY]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["frames"] == 128 and "comparison" not in res
    for key in ("frames_per_s", "collect_frames_per_s", "update_s_per_batch"):
        assert math.isfinite(res[key]) and res[key] > 0, key


def test_comparison_workers_run_the_overrides(bench):
    """``--set`` reaches the compared processes: they time the same settings as the headline."""
    out = bench.compare(1, 1, None, False, [*TINY[1::2], "model.lstm_hidden=32"])
    assert out["settings"]["current"]["num_envs"] == 8
    assert out["settings"]["current"]["frames_per_batch"] == 128
    assert out["settings"]["current"]["model"]["lstm_hidden"] == 32
    assert math.isfinite(out["median_frames_per_s"]["current"])


@pytest.mark.slow
def test_sb3_recurrent_ppo_on_joint_env_runs(bench):
    pytest.importorskip("sb3_contrib")
    res = bench.bench_sb3(iterations=1, num_envs=2, frames_per_batch=32)
    assert res["frames"] == 32 and res["frames_per_s"] > 0


def test_a_bad_setting_is_an_error_message_not_a_traceback(bench, capsys):
    assert bench.main(["--baseline", "none", "--sb3", "none", "--set", "init_scale=0.3"]) == 2
    err = capsys.readouterr().err
    assert "bench_train: error:" in err and "init_scale" in err and "Traceback" not in err
