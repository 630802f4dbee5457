"""The generalist study: a learned policy beside the scripted team and random actions on the held-out
worlds, its files, and its refusals."""

from __future__ import annotations

import csv

import pytest

from fireevac.cli import main
from fireevac.eval.generalist_study import ROW_NAMES, STUDY_ROWS
from fireevac.policies import registry
from fireevac.world.generate import HELD_OUT_CITIES, held_out_city, is_held_out, random_city
from fireevac.world.maps import load_map

TINY = [
    "frames_per_batch=256", "sub_batch_size=128", "num_envs=8", "num_epochs=1", "progress=false",
    "eval_episodes=2", "eval_interval=0", "checkpoint_interval=0", "warm_start=none", "torch_threads=1",
    "sim_threads=1",
]  # fmt: skip


@pytest.fixture(scope="module")
def generalist(tmp_path_factory):
    """A generalist trained for 256 frames on a 20 x 20 generated city that is not held out."""
    root = tmp_path_factory.mktemp("generalist")
    city = root / "city20.txt"
    city.write_text(random_city(20, 20, seed=5).to_text())
    sets = [f"--set={s}" for s in [*TINY, "model.architecture=generalist", f"map={city}", "total_frames=256"]]
    assert main(["train", "--run-dir", str(root / "run"), *sets]) == 0
    return root / "run" / "policy.pt"


def test_the_study_writes_every_artefact_with_the_baselines_in_every_row(generalist, tmp_path, capsys):
    out = tmp_path / "study"
    rows = "env-IV,city20,crowd4"
    code = main(["generalist-study", "--out", str(out), "--policy", str(generalist), "--episodes", "2",
                 "--rows", rows, "--batch-size", "2", "--no-progress"])  # fmt: skip
    assert code == 0
    assert {p.name for p in out.iterdir()} == {"generalist_study.csv", "generalist_study.md", "generalist_study.png"}
    with open(out / "generalist_study.csv", newline="") as f:
        table = list(csv.DictReader(f))
    got = {(r["row"], r["policy"]) for r in table}
    assert got == {(row, p) for row in rows.split(",") for p in ("policy", "scripted", "random")}
    assert all(r["episodes"] == "2" and r["seeds"] == "0..1" and r["mean"] != "" for r in table)  # acts everywhere
    city = next(r for r in table if r["row"] == "city20")
    assert (city["height"], city["map_seed"]) == ("20", str(HELD_OUT_CITIES[0][2]))
    assert {r["metric"] for r in table if r["row"] == "crowd4"} == {"rescued_share"}
    for r in table:  # where the evacuees not rescued went: parts of the lost share, which is 1 - the share
        lost, unseen, died, safe = (float(r[c]) for c in ("lost", "lost_unseen", "lost_died", "lost_safe"))
        assert lost == pytest.approx(1 - float(r["mean"])) and max(unseen, died + safe) <= lost + 1e-12
    md = (out / "generalist_study.md").read_text()
    assert "policy − scripted" in md and "| city20 |" in md
    assert "| row | policy | lost | never seen | died | reached safety first |" in md
    assert sum(ln.startswith("| crowd4 | ") for ln in md.splitlines()) == 1 + 3  # the result and three loss rows
    assert (out / "generalist_study.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("rows", ["nowhere", "env-I,env-V", ","])
def test_a_bad_rows_value_exits_2(rows, tmp_path, capsys):
    assert main(["generalist-study", "--out", str(tmp_path / "s"), "--policy", "scripted", "--rows", rows]) == 2
    assert "--rows" in capsys.readouterr().err
    assert not (tmp_path / "s").exists()


def test_the_generalist_not_shipped_is_refused_with_exit_2(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(registry, "shipped_policy_path", lambda name="trained": tmp_path / f"{name}.pt")
    assert main(["generalist-study", "--out", str(tmp_path / "s"), "--episodes", "1"]) == 2
    err = capsys.readouterr().err
    assert "not shipped yet" in err and "--policy PATH" in err and "Traceback" not in err


def test_the_study_rows_cover_the_held_out_cities_of_sizes_20_to_64():
    cities = [r.city for r in STUDY_ROWS if r.city is not None]
    assert cities == list(HELD_OUT_CITIES) and len(cities) >= 5
    assert min(h for h, _, _ in cities) == 20 and max(h for h, _, _ in cities) == 64
    assert {"env-I", "env-II", "env-III", "env-IV", "helsinki", "crowd4", "crowd16"} <= set(ROW_NAMES)


def test_a_held_out_city_is_recognised_however_it_was_stored(tmp_path):
    h, w, s = HELD_OUT_CITIES[0]
    path = tmp_path / "any-name.txt"
    path.write_text(held_out_city(h, w, s).to_text())
    assert is_held_out(load_map(path))
    assert not is_held_out(random_city(h, w, seed=s + 1))
    assert not is_held_out(load_map("default"))


def test_the_difference_from_the_scripted_team_is_paired_seed_by_seed(tmp_path):
    """The untrained hint network acts as the scripted team, episode for episode: the paired difference is
    exactly 0 ± 0, where the unpaired formula would give an se of sqrt(2) times the row's."""
    from fireevac.eval.generalist_study import BASELINES, GeneralistStudyConfig, difference, run_study, select_rows
    from fireevac.train.config import TrainConfig
    from fireevac.train.ppo import Trainer

    cfg = TrainConfig().with_overrides([*TINY, "model.architecture=generalist", "model.scripted_hint=true"])
    trainer = Trainer(cfg, tmp_path / "run")
    path = trainer.checkpoint()  # the untrained network
    trainer.close()
    rows = run_study(GeneralistStudyConfig(episodes=6, batch_size=6), [str(path)], select_rows(["crowd4"]))
    by = {r["policy"]: r for r in rows}
    learned = next(r for p, r in by.items() if p not in BASELINES)
    assert learned["mean"] == by["scripted"]["mean"] and learned["se"] > 0
    assert (learned["minus_scripted"], learned["minus_scripted_se"]) == (0.0, 0.0)
    assert difference(learned, by["scripted"]) == (0.0, 0.0)
    assert by["random"]["minus_scripted"] is None and by["scripted"]["minus_scripted"] is None
    unpaired = {k: v for k, v in learned.items() if not k.startswith("minus_")}
    assert difference(unpaired, by["scripted"])[1] == pytest.approx(2**0.5 * learned["se"])
