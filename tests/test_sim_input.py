"""Arguments of the batched core ``Sim``: env indices, seeds and actions are checked before any
compiled kernel runs, so a bad argument raises a ``ValueError`` naming it and changes nothing,
where it used to write out of bounds, crash the interpreter or be silently converted."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fireevac.config import SimConfig
from fireevac.core import kernels as K
from fireevac.core.sim import Sim

SRC = str(Path(__file__).resolve().parents[1] / "src")


@pytest.fixture(scope="module")
def sim() -> Sim:
    s = Sim(4)
    s.reset(0)
    return s


def _snapshot(sim: Sim) -> tuple[np.ndarray, ...]:
    s = sim.state
    return s.episode_seed.copy(), s.t.copy(), s.evac_pos.copy(), s.resc_pos.copy(), sim.obs_vector.copy()


def _unchanged(sim: Sim, before: tuple[np.ndarray, ...]) -> bool:
    return all(np.array_equal(a, b) for a, b in zip(before, _snapshot(sim), strict=True))


def test_far_out_of_range_reset_index_is_an_error_not_a_crash() -> None:
    """The kernel wrote to env 10**7 of a batch of 4 (a segmentation fault, exit code 139)."""
    code = "import numpy as np\nfrom fireevac.core.sim import Sim\nSim(4).reset(0, index=np.array([10**7]))\n"
    env = {**os.environ, "PYTHONPATH": SRC + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=600)
    assert proc.returncode == 1, (proc.returncode, proc.stderr[-2000:])
    assert "ValueError: index holds env 10000000, outside [0, 4) (num_envs = 4)" in proc.stderr


@pytest.mark.parametrize(
    ("index", "message"),
    [
        ([4], r"index holds env 4, outside \[0, 4\)"),
        (np.array([-1]), r"index holds env -1, outside \[0, 4\)"),
        (np.array([0.7]), r"index must hold integer env indices, got dtype float64"),
        (np.array([True, False, False, False]), r"got dtype bool \(for a mask use np.flatnonzero\(mask\)\)"),
        (np.array([[0]]), r"index must be a 1-D array of env indices, got shape \(1, 1\)"),
        (np.array([1, 2, 1]), r"index names env 1 more than once"),
        (["a"], r"index must hold integer env indices, got dtype <U1"),
    ],
)
def test_bad_reset_indices_are_refused_before_any_env_changes(sim: Sim, index: object, message: str) -> None:
    before = _snapshot(sim)
    with pytest.raises(ValueError, match=message):
        sim.reset(7, index=index)
    assert _unchanged(sim, before)


@pytest.mark.parametrize(
    ("seeds", "message"),
    [
        (1.5, r"seeds must be an integer, got 1.5 \(float\)"),
        (-(2**63) - 1, r"seeds must lie in \[-2\*\*63, 2\*\*64\), got -9223372036854775809"),
        (2**64, r"seeds must lie in \[-2\*\*63, 2\*\*64\), got 18446744073709551616"),
        ("12", r"seeds must be an integer, got '12'"),
        (True, r"seeds must be an integer, got True \(bool\)"),
        (np.array([np.nan, 1.0, 2.0, 3.0]), r"seeds must be integers, got dtype float64"),
        ([0, 1, 2, 3.0], r"seeds\[3\] must be an integer, got 3.0"),
        (np.zeros(3, dtype=np.uint64), r"need one seed per environment reset \(4\), got \(3,\)"),
    ],
)
def test_bad_seeds_are_refused_before_any_env_changes(sim: Sim, seeds: object, message: str) -> None:
    before = _snapshot(sim)
    with pytest.raises(ValueError, match=message):
        sim.reset(seeds)
    assert _unchanged(sim, before)


def test_good_seeds_and_indices_still_reset_as_before() -> None:
    a, b = Sim(4), Sim(4)
    a.reset(5)
    b.reset(np.arange(5, 9, dtype=np.int64))
    assert np.array_equal(a.state.episode_seed, [5, 6, 7, 8]) and np.array_equal(a.obs_vector, b.obs_vector)
    b.reset([2**64 - 1, 3], index=np.array([3, 0], dtype=np.uint8))  # Python ints past 2**63, small int dtypes
    assert list(b.state.episode_seed) == [3, 6, 7, 2**64 - 1]
    b.reset(np.uint64(9), index=[])  # nothing to reset
    assert list(b.state.episode_seed) == [3, 6, 7, 2**64 - 1]
    b.reset(np.int64(1), index=np.arange(4).repeat(2)[::2])  # a strided view of indices 0..3
    assert list(b.state.episode_seed) == [1, 2, 3, 4]


@pytest.mark.parametrize("dtype", ["datetime64[s]", "timedelta64[s]", "U8", "S8", "O", "bool", "complex128"], ids=str)
def test_actions_that_are_not_real_numbers_are_refused(sim: Sim, dtype: str) -> None:
    before = _snapshot(sim)
    for shape in ((4, sim.action_size), (4, sim.M, 3)):
        actions = np.zeros(shape).astype(dtype)
        with pytest.raises(ValueError, match=r"actions must be real numbers, got "):
            sim.step(actions)
        with pytest.raises(ValueError, match=r"actions must be real numbers, got "):
            sim.planned_paths(actions, 0)
    with pytest.raises(ValueError, match=r"actions must be real numbers, got "):
        sim.split_joint(np.zeros((4, sim.action_size)).astype(dtype))
    assert _unchanged(sim, before)


def test_ragged_actions_are_refused(sim: Sim) -> None:
    with pytest.raises(ValueError, match=r"actions must be an array of real numbers"):
        sim.step([[0.0, 1.0], [0.0]])


def test_fortran_ordered_actions_step_like_c_ordered_without_a_new_compilation() -> None:
    """The kernels are compiled for C-ordered arrays; another layout compiled a second version
    of the step (minutes) before giving the same result."""
    a, b = Sim(3), Sim(3)
    a.reset(11)
    b.reset(11)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1.0, 3.0, size=(3, a.M, 3))
    a.step(actions)
    signatures = len(K.step_kernel.signatures)
    b.step(np.asfortranarray(actions))
    assert len(K.step_kernel.signatures) == signatures
    assert np.array_equal(a.obs_vector, b.obs_vector) and np.array_equal(a.state.evac_pos, b.state.evac_pos)


@pytest.mark.parametrize(
    ("index", "message"),
    [
        (np.array([True, False, True, True]), r"got dtype bool"),
        (np.array([0, 4]), r"index holds env 4, outside \[0, 4\)"),
        (np.array([-1]), r"index holds env -1"),
        (np.array([0.0]), r"got dtype float64"),
    ],
)
def test_bad_indices_of_info_and_global_state_are_refused(sim: Sim, index: np.ndarray, message: str) -> None:
    """``global_state`` turned a boolean mask into the indices 0 and 1."""
    with pytest.raises(ValueError, match=message):
        sim.global_state(index)
    with pytest.raises(ValueError, match=message):
        sim.info(index)


def test_single_env_accessors_take_only_integer_indices_in_range(sim: Sim) -> None:
    """``planned_paths(b=1.5)`` reached the kernel's type inference; ``burning_grid(-1)`` gave the last env."""
    actions = np.zeros((4, sim.action_size))
    with pytest.raises(ValueError, match=r"b must be an integer env index, got 1.5 \(float\)"):
        sim.planned_paths(actions, 1.5)
    for method in (sim.burning_grid, sim.fov_grid):
        with pytest.raises(IndexError, match=r"env index -1 out of range for a batch of 4"):
            method(-1)
        with pytest.raises(ValueError, match=r"b must be an integer env index, got True"):
            method(True)
    assert sim.burning_grid(np.int64(3)).shape == (sim.H, sim.W)


def test_constructor_arguments_are_checked() -> None:
    with pytest.raises(ValueError, match=r"num_envs must be a positive integer, got True"):
        Sim(True)
    with pytest.raises(TypeError, match=r"config must be a SimConfig \(SimConfig.from_kwargs\(...\)\), got dict"):
        Sim(2, config={"max_steps": 5})
    assert Sim(1, config=SimConfig.from_kwargs(max_steps=5)).config.max_steps == 5


def test_negative_seeds_are_the_int64_reading_of_the_same_seed() -> None:
    a, b = Sim(3), Sim(3)
    a.reset([2**64 - 1, 2**63, 5])
    b.reset(np.array([-1, -(2**63), 5], dtype=np.int64))
    assert np.array_equal(a.state.episode_seed, b.state.episode_seed) and np.array_equal(a.obs_grid, b.obs_grid)
    assert a.info()["episode_seed"].tolist() == [-1, -(2**63), 5]
    b.reset(-2)  # an int: env j gets -2 + j, modulo 2**64
    assert list(b.state.episode_seed) == [2**64 - 2, 2**64 - 1, 0]
