"""Smoke tests of ``benchmarks/bench_train.py`` with tiny sizes (no wall-time assertions)."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import pytest
import yaml

from fireevac.train.config import TrainConfig
from fireevac.train.recipes import recipe_settings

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


def test_a_recipe_runs_its_settings_and_reads_its_records_time_to_competence(bench, tmp_path, capsys):
    """``--recipe`` times the recipe's batch settings (the command line's ``--set`` still wins) and reports,
    per committed run of that recipe, the first wall-clock second at 70 % and 80 % validation wins."""
    sets = bench.recipe_overrides("fast")
    assert "frames_per_batch=4096" in sets and not any(s.startswith(("time_budget_s", "recipe")) for s in sets)
    assert bench.main(["--recipe", "fast", "--iterations", "1", "--baseline", "none", "--sb3", "none", "--json",
                       *TINY, "--set", "seq_len=16", "--set", "model.memory=false"]) == 0  # fmt: skip
    res = json.loads(capsys.readouterr().out)
    assert res["frames_per_batch"] == 128 and res["num_epochs"] == 1 and res["recipe"] == "fast"
    fast_config = TrainConfig().with_overrides(recipe_settings("fast")).to_dict()
    for name, seed, curve in (("a", 1, [0.5, 0.75, 0.85]), ("b", 2, [0.72, 0.6, 0.79]), ("c", 3, [0.5, 0.6])):
        run = tmp_path / name
        run.mkdir()
        (run / "config.yaml").write_text(yaml.safe_dump({**fast_config, "seed": seed}))
        rows = ["frames,wall_time,tag,value", "4096,1000.0,charts/elapsed_s,10.0"]
        rows += [f"{4096 * (i + 1)},{1000 + 100 * (i + 1)},eval/win_rate,{v}" for i, v in enumerate(curve)]
        (run / "scalars.csv").write_text("\n".join(rows) + "\n")
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "config.yaml").write_text("name: paper\nrecipe: paper\n")
    (tmp_path / "changed").mkdir()  # the recipe with a setting changed: another recipe's run
    (tmp_path / "changed" / "config.yaml").write_text(
        yaml.safe_dump({**fast_config, "model": {**fast_config["model"], "scale_max": 0.3}})
    )
    (tmp_path / "changed" / "scalars.csv").write_text("frames,wall_time,tag,value\n4096,1.0,eval/win_rate,0.9\n")
    ttc = bench.time_to_competence("fast", tmp_path)
    # each run started 10 s before its first logged row (its own clock): 990.0
    assert ttc["runs"]["a"] == {"70%": 210.0, "80%": 310.0}
    assert ttc["runs"]["b"] == {"70%": 110.0, "80%": None} and ttc["runs"]["c"] == {"70%": None, "80%": None}
    assert ttc["median_s"] == {"70%": 160.0, "80%": 310.0}
    assert bench.main(["--recipe", "turbo", "--baseline", "none", "--sb3", "none"]) == 2
    assert "unknown recipe 'turbo'" in capsys.readouterr().err
