"""Without the training extra (torch, TorchRL, TensorDict, TensorBoard) the environments and the
commands that do not train run, and those that need it name the extra to install.

Each check runs in a fresh interpreter where those packages cannot be imported (``sys.modules[name] =
None``, as if they were not installed)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.user_error import assert_user_error

ROOT = Path(__file__).resolve().parents[1]
BLOCKED = ("torch", "torchrl", "tensordict", "tensorboard")
EXTRA = "pip install 'fireevac[train]'"

PRELUDE = f"""
import sys
for name in {BLOCKED!r}:
    sys.modules[name] = None  # an import of it, or of a submodule, raises ModuleNotFoundError
"""

CLI = (
    PRELUDE
    + """
from fireevac.cli import main
code = main(sys.argv[1:])
assert sys.modules["torch"] is None, "torch was imported"
sys.exit(code)
"""
)


def _python(code: str, *args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src") + os.pathsep + os.environ.get("PYTHONPATH", "")}
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, env=env, cwd=cwd,
                          timeout=600)  # fmt: skip


def _fireevac(tmp_path: Path, *args: str) -> subprocess.CompletedProcess:
    return _python(CLI, *args, cwd=tmp_path)


def test_the_environments_run_without_torch(tmp_path: Path) -> None:
    code = (
        PRELUDE
        + """
import gymnasium as gym
import numpy as np
import fireevac
from pettingzoo.test import parallel_api_test

env = fireevac.parallel_env(max_steps=20)
parallel_api_test(env, num_cycles=30)
venv = fireevac.VectorEnv(4, seed=0, max_steps=20)
venv.reset()
for _ in range(30):
    venv.step(venv.action_space.sample())
genv = gym.make("fireevac/Joint-v0", max_steps=20)
genv.reset(seed=0)
genv.step(genv.action_space.sample())
try:
    fireevac.TorchEnv
except ModuleNotFoundError as exc:
    print("TorchEnv:", exc)
else:
    raise AssertionError("fireevac.TorchEnv loaded without torch")
assert sys.modules["torch"] is None
"""
    )
    run = _python(code, cwd=tmp_path)
    assert run.returncode == 0, run.stderr[-3000:]
    assert "TorchEnv: fireevac.TorchEnv needs torch" in run.stdout and EXTRA in run.stdout


def test_help_simulate_and_scripted_evaluate_run_without_torch(tmp_path: Path) -> None:
    run = _fireevac(tmp_path, "--help")
    assert run.returncode == 0 and "train" in run.stdout, run.stderr[-3000:]
    run = _fireevac(tmp_path, "train", "--help")
    assert run.returncode == 0 and EXTRA in run.stdout, run.stderr[-3000:]
    run = _fireevac(tmp_path, "simulate", "--policy", "scripted", "--no-progress", "--out", "episode.gif")
    assert run.returncode == 0, run.stderr[-3000:]
    assert (tmp_path / "episode.gif").is_file()
    run = _fireevac(tmp_path, "evaluate", "--policy", "scripted", "--episodes", "4", "--no-progress", "--json")
    assert run.returncode == 0 and "win_rate" in run.stdout, run.stderr[-3000:]


def test_demo_without_torch_runs_the_scripted_team_with_a_note(tmp_path: Path) -> None:
    run = _fireevac(tmp_path, "demo", "--no-progress")
    assert run.returncode == 0, run.stderr[-3000:]
    assert "fireevac: note: torch is not installed" in run.stderr and EXTRA in run.stderr
    assert "running the scripted team instead of trained" in run.stderr
    assert "fireevac demo: scripted team" in run.stdout
    assert (tmp_path / "demo.gif").is_file()


@pytest.mark.parametrize(
    "args",
    [
        ("train", "--set", "total_frames=1024"),
        ("simulate", "--policy", "trained", "--no-progress"),
        ("evaluate", "--episodes", "2", "--no-progress"),
    ],  # fmt: skip
    ids=["train", "simulate-trained", "evaluate-default"],
)
def test_commands_that_need_torch_name_the_extra(tmp_path: Path, args: tuple[str, ...]) -> None:
    run = _fireevac(tmp_path, *args)
    assert_user_error(run.returncode, run.stderr, f"fireevac {args[0]}: torch is not installed", EXTRA)
    assert not (tmp_path / "runs").exists()


def test_the_base_install_requires_no_torch_and_dev_pulls_the_training_extra() -> None:
    import re
    import tomllib

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    name = lambda req: re.split(r"[<>=!~\[; ]", req, maxsplit=1)[0].lower()  # noqa: E731
    assert not {name(r) for r in project["dependencies"]} & set(BLOCKED)
    extras = project["optional-dependencies"]
    assert {name(r) for r in extras["train"]} == set(BLOCKED)
    assert "fireevac[train]" in extras["dev"]
    assert "torch>=2.4,<2.14" in extras["train"]
