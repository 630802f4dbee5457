"""The shipped training recipes (``fireevac train --recipe``) and the wall-clock budget of a run."""

from __future__ import annotations

import argparse

import pytest
import yaml

from fireevac.cli import main
from fireevac.cli.train import add_train_arguments, run_train
from fireevac.train.checkpoint import load_checkpoint
from fireevac.train.config import TrainConfig, recipe_differences
from fireevac.train.ppo import Trainer, noise_cap, resume, schedule_progress
from fireevac.train.recipes import RECIPES, recipe_settings
from tests.user_error import assert_user_error

TINY = dict(
    frames_per_batch=256, sub_batch_size=128, num_envs=8, num_epochs=1, progress=False, eval_episodes=4,
    eval_interval=0, checkpoint_interval=0, warm_start="none",
)  # fmt: skip


def _printed_config(capsys, *argv: str) -> dict:
    assert main(["train", *argv, "--print-config"]) == 0
    return yaml.safe_load(capsys.readouterr().out)


def test_a_recipe_sets_its_settings_and_records_its_name(capsys):
    for name, recipe in RECIPES.items():
        cfg = _printed_config(capsys, "--recipe", name)
        assert cfg["recipe"] == name
        for key, value in recipe.settings.items():
            section, _, field = key.rpartition(".")
            assert (cfg[section][field] if section else cfg[key]) == value, key
    assert _printed_config(capsys)["recipe"] is None


def test_a_run_differs_from_its_recipe_in_exactly_the_settings_it_changed(capsys):
    """``recipe_differences`` finds nothing in a run of the recipe (named and seeded as it likes), and names
    each other setting with the run's and the recipe's value, a recipe's own setting the run lacks too."""
    same = _printed_config(capsys, "--recipe", "fast", "--set", "seed=7", "--set", "name=mine")
    assert recipe_differences(same, "fast") == {}
    changed = _printed_config(capsys, "--recipe", "fast", "--set", "lr=0.0003", "--set", "num_epochs=3")
    assert recipe_differences(changed, "fast") == {"lr": (0.0003, 0.001), "num_epochs": (3, 4)}
    del same["time_budget_s"]
    assert recipe_differences(same, "fast") == {"time_budget_s": (None, 600)}
    assert "lr" in recipe_differences(_printed_config(capsys, "--recipe", "paper"), "fast")


def test_config_and_set_override_a_recipe(capsys, tmp_path):
    path = tmp_path / "my.yaml"
    path.write_text("num_epochs: 7\ntime_budget_s: 300\n")
    cfg = _printed_config(capsys, "--recipe", "fast", "--config", str(path), "--set", "time_budget_s=120")
    assert cfg["num_epochs"] == 7 and cfg["time_budget_s"] == 120 and cfg["frames_per_batch"] == 4096


def test_help_lists_the_recipes_and_what_each_sets(capsys):
    parser = argparse.ArgumentParser()
    add_train_arguments(parser)
    text = parser.format_help()
    for name in RECIPES:
        assert f"  {name}: " in text
    assert "time_budget_s=600.0" in text and "target_kl=0.2" in text


def test_unknown_recipe_and_recipe_with_resume_are_refused(capsys, tmp_path):
    assert main(["train", "--recipe", "turbo", "--print-config"]) == 2
    assert "invalid choice: 'turbo'" in capsys.readouterr().err
    with pytest.raises(KeyError, match="the recipes are paper, fast"):
        recipe_settings("turbo")
    with pytest.raises(ValueError, match="recipe must be one of paper, fast"):
        TrainConfig(recipe="turbo")
    rc = main(["train", "--resume", str(tmp_path), "--recipe", "fast"])
    assert_user_error(rc, capsys.readouterr().err, "do not pass --recipe")


def test_schedules_follow_the_larger_of_the_frame_and_the_time_fraction():
    cfg = TrainConfig(total_frames=1000, time_budget_s=100.0, noise_anneal_start=0.5, noise_anneal_to=0.01)
    assert schedule_progress(cfg, 100, 20.0) == pytest.approx(0.2)
    assert schedule_progress(cfg, 300, 20.0) == pytest.approx(0.3)
    assert schedule_progress(cfg, 0, 500.0) == 1.0
    assert noise_cap(cfg, 0, 49.0) is None
    assert noise_cap(cfg, 0, 50.0) == pytest.approx(1.0)
    assert noise_cap(cfg, 0, 75.0) == pytest.approx(0.1)
    assert noise_cap(cfg, 750, 10.0) == pytest.approx(0.1)  # the frames ahead of the clock
    assert noise_cap(cfg, 0, 100.0) == pytest.approx(0.01)


def _virtual_clock(monkeypatch, seconds_per_batch: float = 1.0) -> dict:
    """Make the trainer's clock read its frames: each batch of 256 takes ``seconds_per_batch``, everything
    else no time, so the budget's decisions do not depend on the machine."""
    holder: dict = {}

    def clock() -> float:
        t = holder.get("trainer")
        return getattr(t, "frames", 0) / 256 * seconds_per_batch  # 0 until the trainer has its frames

    monkeypatch.setattr(Trainer, "clock", staticmethod(clock))
    original = Trainer.__init__

    def init(self, *args, **kwargs):
        holder["trainer"] = self
        original(self, *args, **kwargs)

    monkeypatch.setattr(Trainer, "__init__", init)
    return holder


def test_the_time_budget_ends_training_before_a_batch_that_would_overrun_it(monkeypatch, tmp_path):
    _virtual_clock(monkeypatch)
    cfg = TrainConfig(**TINY, total_frames=256 * 100, time_budget_s=4.5, runs_dir=str(tmp_path))
    trainer = Trainer(cfg, tmp_path / "run")
    final = trainer.train()
    # at 3 batches the clock reads 3 s, one more batch (1 s) and the final evaluation (0 s) fit in 4.5 s,
    # at 4 batches they do not
    assert trainer.frames == 4 * 256 and final["frames"] == 4 * 256
    assert final["elapsed_s"] == pytest.approx(4.0)
    assert (tmp_path / "run" / "policy.pt").exists()
    ckpt = load_checkpoint(sorted((tmp_path / "run" / "checkpoints").glob("ckpt_*.pt"))[-1])
    assert ckpt["elapsed_s"] == pytest.approx(4.0)


def test_a_run_without_a_budget_trains_all_its_frames(monkeypatch, tmp_path):
    _virtual_clock(monkeypatch, seconds_per_batch=1000.0)
    trainer = Trainer(TrainConfig(**TINY, total_frames=256 * 3), tmp_path / "run")
    assert trainer.train()["frames"] == 3 * 256


def test_a_resumed_run_spends_the_rest_of_its_budget(monkeypatch, tmp_path):
    holder = _virtual_clock(monkeypatch)
    cfg = TrainConfig(**{**TINY, "checkpoint_interval": 256}, total_frames=256 * 3, time_budget_s=6.5)
    Trainer(cfg, tmp_path / "run").train()  # 3 batches, 3 s of the budget: the frames end it
    # continued to a larger total, the clock of the new process starts where the last one read 3 s
    monkeypatch.setattr(Trainer, "clock", staticmethod(lambda: getattr(holder["trainer"], "frames", 768) / 256 - 3.0))
    _, final = resume(tmp_path / "run", total_frames=256 * 100)
    assert final["frames"] == 6 * 256 and final["elapsed_s"] == pytest.approx(6.0)


def test_a_fast_run_on_the_command_line_reports_its_frames_and_seconds(capsys, monkeypatch, tmp_path):
    _virtual_clock(monkeypatch)
    parser = argparse.ArgumentParser()
    add_train_arguments(parser)
    sets = [f"{k}={v}" for k, v in TINY.items()] + ["time_budget_s=2.5", "total_frames=100000"]
    args = parser.parse_args(["--recipe", "fast", "--run-dir", str(tmp_path / "r"), *[
        a for s in sets for a in ("--set", s)]])  # fmt: skip
    assert run_train(args) == 0
    out = capsys.readouterr().out
    assert "trained 512 frames in 2 s" in out
    assert yaml.safe_load((tmp_path / "r" / "config.yaml").read_text())["recipe"] == "fast"
