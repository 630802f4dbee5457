"""``fireevac sweep`` refuses before Ray starts: a train grid that lists a value twice (or two values
that are the same setting), a grid of more cells than a sweep may hold (before any cell is built),
and an output folder it cannot fill (a file there, a folder of other files, a place it cannot
write); Ray is shut down whatever ends the sweep; many cells are built under a progress bar."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from user_error import assert_user_error

from fireevac import cli
from fireevac.distributed import cluster
from fireevac.distributed import sweep as sweep_mod
from fireevac.distributed.sweep import MAX_SWEEP_CELLS, SweepError, load_sweep

pytest.importorskip("ray")

EVAL = "evaluate: {policies: [scripted], envs: [I], seeds: [0], episodes: 1}\n"


@pytest.fixture
def no_ray(monkeypatch):
    """Ray must not start: the sweep is refused first."""

    def start(*args, **kwargs):
        raise AssertionError("Ray was started")

    monkeypatch.setattr(cluster, "start_ray", start)


def _sweep(tmp_path: Path, text: str) -> str:
    path = tmp_path / "s.yaml"
    path.write_text(text)
    return str(path)


def _refused(tmp_path, capsys, text: str, *needles: str, out: Path | None = None) -> None:
    out = out or tmp_path / "out"
    rc = cli.main(["sweep", _sweep(tmp_path, text), "--out", str(out), "--no-progress"])
    assert_user_error(rc, capsys.readouterr().err, *needles)


def test_a_train_grid_listing_a_value_twice_is_refused_before_ray_starts(tmp_path, capsys, no_ray):
    text = "train: {grid: {lr: [0.001, 0.001]}, seeds: [1]}\n"
    _refused(tmp_path, capsys, text, "s.yaml", "train.grid.lr", "the value 0.001 is listed twice")
    assert not (tmp_path / "out").exists()


def test_two_grid_values_that_are_one_setting_are_refused(tmp_path):
    with pytest.raises(SweepError, match=r"runs 'train num_epochs=2 seed=1' and 'train num_epochs=2.0 seed=1' are"):
        load_sweep(_sweep(tmp_path, "train: {grid: {num_epochs: [2, 2.0]}, seeds: [1]}\n"))


def test_a_grid_past_the_limit_is_refused_with_its_count_before_a_cell_is_built(tmp_path, capsys, no_ray,
                                                                                   monkeypatch):  # fmt: skip
    def build(*args):
        raise AssertionError("a cell was built")

    monkeypatch.setattr(sweep_mod, "_train_group", build)
    ten = "[" + ", ".join(str(i) for i in range(1, 11)) + "]"
    grid = ", ".join(f"{k}: {ten}" for k in ("lr", "gamma", "a", "b", "c", "d", "e"))
    _refused(tmp_path, capsys, f"train: {{grid: {{{grid}}}, seeds: [1, 2, 3]}}\n",
             "train.grid", "30,000,000 cells", "10 lr values x", "x 3 seeds", f"{MAX_SWEEP_CELLS:,}")  # fmt: skip


def test_an_evaluation_grid_past_the_limit_is_refused_before_a_policy_loads(tmp_path, monkeypatch):
    def check(*args):
        raise AssertionError("a policy was loaded")

    monkeypatch.setattr("fireevac.policies.registry.check_policy", check)
    seeds = list(range(0, 2_000_000, 100))
    text = f"evaluate: {{policies: [scripted, none], envs: [I, II, III, IV], seeds: {seeds}}}\n"
    with pytest.raises(SweepError, match=r"evaluate: the grid makes 160,000 cells \(2 policies x 4 envs x 1 radii"):
        load_sweep(_sweep(tmp_path, text))


def test_many_cells_are_built_under_a_progress_bar(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(sweep_mod, "PROGRESS_CELLS", 2)
    path = _sweep(tmp_path, "train: {grid: {lr: [0.001, 0.002]}, seeds: [1, 2]}\n")
    assert len(load_sweep(path, progress=True).cells) == 4
    assert "building training cells" in capsys.readouterr().err
    load_sweep(path, progress=False)
    assert capsys.readouterr().err == ""


def test_an_output_path_that_is_a_file_is_refused_before_ray_starts(tmp_path, capsys, no_ray):
    afile = tmp_path / "afile"
    afile.write_text("x")
    _refused(tmp_path, capsys, EVAL, "output folder", "afile", "is not a folder", out=afile)
    assert afile.read_text() == "x"


def test_a_folder_of_other_files_is_refused_before_ray_starts(tmp_path, capsys, no_ray):
    out = tmp_path / "busy"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    _refused(tmp_path, capsys, EVAL, "output folder", "notes.txt", out=out)
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="needs a user whom permissions bind")
def test_a_read_only_location_is_refused_before_ray_starts(tmp_path, capsys, no_ray):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        _refused(tmp_path, capsys, EVAL, "output folder", str(ro / "out"), out=ro / "out")
    finally:
        ro.chmod(0o755)


def test_a_read_only_location_is_refused_without_write_access(tmp_path, capsys, no_ray, monkeypatch):
    """As the test above, for any user: the folder the sweep would write is reported unwritable."""
    real_access = os.access
    monkeypatch.setattr(sweep_mod.os, "access", lambda p, mode: False if "out" in str(p) else real_access(p, mode))
    _refused(tmp_path, capsys, EVAL, "cannot write output folder", str(tmp_path / "out"))


def test_ray_is_shut_down_when_the_sweep_fails(tmp_path, capsys, monkeypatch):
    import ray

    shut = []
    monkeypatch.setattr(cluster, "start_ray", lambda *a, **k: True)
    monkeypatch.setattr(ray, "shutdown", lambda: shut.append(True))

    def fail(*args, **kwargs):
        raise SweepError("a cell's folder cannot be written")

    monkeypatch.setattr(sweep_mod, "run_sweep", fail)
    _refused(tmp_path, capsys, EVAL, "a cell's folder cannot be written")
    assert shut == [True]


@pytest.mark.parametrize(
    ("text", "key"),
    [("?\n", "top level"), ("train: {settings: {1: 2}, seeds: [1]}\n", "train.settings"),
     ("train: {grid: {null: [1]}, seeds: [1]}\n", "train.grid"), ("evaluate: {true: 1}\n", "evaluate")],
)  # fmt: skip
def test_a_key_that_is_not_text_is_refused_naming_where(tmp_path, text, key):
    with pytest.raises(SweepError, match=f"s.yaml', {key}: keys are setting names"):
        load_sweep(_sweep(tmp_path, text))
