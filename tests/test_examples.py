"""The scripts in examples/ run as their docstrings say, for a few thousand steps, and write
their summaries."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _run(script: str, out: Path, *args: str) -> dict:
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src") + os.pathsep + os.environ.get("PYTHONPATH", "")}
    cmd = [sys.executable, str(ROOT / "examples" / script), "--out", str(out), *args]
    run = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=900)
    assert run.returncode == 0, run.stderr[-3000:]
    return json.loads((out / "summary.json").read_text())


def test_sb3_ppo_example_trains_and_logs_episodes(tmp_path: Path) -> None:
    pytest.importorskip("stable_baselines3")
    summary = _run("sb3_ppo.py", tmp_path, "--total-steps", "1024", "--n-steps", "256")
    assert summary["steps"] >= 1024 and summary["episodes"] >= 1
    assert (tmp_path / "model.zip").is_file() and 0.0 <= summary["intercepted_share"] <= 1.0


def test_cleanrl_style_ppo_example_trains_and_logs_episodes(tmp_path: Path) -> None:
    pytest.importorskip("torch")
    summary = _run("cleanrl_ppo.py", tmp_path, "--total-steps", "4096", "--num-envs", "16", "--num-steps", "128",
                   "--eval-episodes", "8")  # fmt: skip
    assert summary["steps"] == 4096 and summary["episodes"] >= 16
    lines = (tmp_path / "episodes.csv").read_text().splitlines()
    assert lines[0] == "step,seconds,return,length,intercepted" and len(lines) == summary["episodes"] + 1
    assert summary["eval_episodes"] == 8
    assert 0.0 <= summary["eval_win_rate"] <= 1.0 and 0.0 <= summary["eval_random_win_rate"] <= 1.0


def test_torchrl_mappo_example_trains_both_groups(tmp_path: Path) -> None:
    pytest.importorskip("torchrl")
    summary = _run("torchrl_mappo.py", tmp_path, "--total-steps", "2048", "--num-envs", "8", "--num-steps", "128")
    assert summary["steps"] == 2048 and summary["episodes"] >= 8
    assert 0.0 <= summary["intercepted_share"] <= 1.0


def test_skrl_mappo_example_trains_on_the_pettingzoo_env(tmp_path: Path) -> None:
    pytest.importorskip("skrl")
    summary = _run("skrl_mappo.py", tmp_path, "--total-steps", "2048", "--rollouts", "256")
    assert summary["steps"] == 2048 and summary["episodes"] >= 8
    assert 0.0 <= summary["intercepted_share"] <= 1.0
    assert any((tmp_path / "skrl").rglob("events.out.tfevents.*"))  # skrl's own TensorBoard log


def test_tianshou_ppo_example_trains_on_the_flattened_gymnasium_env(tmp_path: Path) -> None:
    pytest.importorskip("tianshou")
    args = ("--total-steps", "2048", "--num-envs", "4", "--steps-per-collect", "512")
    summary = _run("tianshou_ppo.py", tmp_path, *args)
    assert summary["steps"] >= 2048 and summary["episodes"] >= 8
    assert 0.0 <= summary["intercepted_share"] <= 1.0
