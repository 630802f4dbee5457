"""fireevac on Ray: reproduce --ray gives the serial tables, sweeps merge, resume, survive a
killed worker and report a failing cell, training collects on Ray actors, and a missing extra is a
clear error.  One local Ray with 2 CPUs serves the whole module."""

from __future__ import annotations

import csv
import functools
import json
import math
import os
import signal
import sys
from pathlib import Path

import pytest
import torch

from fireevac import cli
from fireevac.distributed import sweep as sweep_mod
from fireevac.distributed.cluster import RayConfig
from fireevac.distributed.sweep import SweepError, load_sweep, run_sweep
from fireevac.eval.metrics import mean_se

ray = pytest.importorskip("ray")

SMALL_TRAIN = {
    "warm_start": "none",
    "frames_per_batch": 256,
    "sub_batch_size": 128,
    "num_envs": 8,
    "num_epochs": 2,
    "eval_episodes": 4,
    "eval_interval": 0,
    "checkpoint_interval": 1024,
}


@pytest.fixture(scope="module")
def local_ray():
    """One local Ray with 2 CPUs for the module (the commands find it initialised and leave it running)."""
    import logging

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING)
    # the fault test's task wrapper lives in this module, which the workers cannot import
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    yield ray
    ray.shutdown()


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def _eval_sweep(tmp_path: Path, policies: str = "[scripted, none]", seeds: str = "[0, 10]") -> Path:
    return _write(
        tmp_path / "ev.yaml",
        f"name: small\nevaluate:\n  policies: {policies}\n  envs: [I, IV]\n  radii: [5]\n  seeds: {seeds}\n"
        "  episodes: 3\n",
    )


def _csv(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _saved(out: Path) -> dict[str, dict]:
    """Every saved cell result by cell name, without its timing."""
    found = {}
    for p in (out / "cells").glob("*.json"):
        obj = json.loads(p.read_text())
        obj["result"].pop("wall_s", None)
        found[obj["name"]] = obj["result"]
    return found


# ----------------------------------------------------------------------------
# reproduce --ray
# ----------------------------------------------------------------------------
def test_reproduce_on_ray_writes_the_serial_tables(local_ray, tmp_path, capsys):
    base = ["reproduce", "--policy", "scripted", "--episodes", "2", "--no-progress"]
    assert cli.main([*base, "--out", str(tmp_path / "serial")]) == 0
    assert cli.main([*base, "--out", str(tmp_path / "ray"), "--ray"]) == 0
    assert "14 cells" in capsys.readouterr().out
    for name in ("table1.md", "table1.csv", "episodes.csv", "summary.json"):
        serial, on_ray = (tmp_path / d / name for d in ("serial", "ray"))
        assert serial.read_bytes() == on_ray.read_bytes(), name
    assert (tmp_path / "ray" / "report.md").is_file()


# ----------------------------------------------------------------------------
# sweeps
# ----------------------------------------------------------------------------
def test_sweep_merges_evaluations_and_training_and_resumes(local_ray, tmp_path, capsys):
    spec = _eval_sweep(tmp_path).read_text() + "train:\n  settings: " + json.dumps(
        {**SMALL_TRAIN, "total_frames": 256}
    ) + "\n  grid: {lr: [0.001]}\n  seeds: [3]\n"  # fmt: skip
    path = _write(tmp_path / "both.yaml", spec)
    out = tmp_path / "out"
    assert cli.main(["sweep", str(path), "--out", str(out), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "9 cells (1 training runs, 8 evaluation cells), 0 already in" in printed and "9 of 9 cells done" in printed
    rows = _csv(out / "results.csv")
    assert len(rows) == 9 and {r["kind"] for r in rows} == {"train", "eval"}
    # an evaluation cell is evaluate_cell on its replicate's seeds; the table is mean ± se across seeds
    from fireevac.eval.runner import EvalConfig, evaluate_cell

    wins = [
        evaluate_cell("scripted", "IV", 5, eval_config=EvalConfig(episodes=3, seed=s)).summary["win_rate"].mean * 100
        for s in (0, 10)
    ]
    iv = [r for r in rows if r["group"] == "scripted Env-IV r=5"]
    assert sorted(float(r["win_rate"]) for r in iv) == pytest.approx(sorted(wins))
    stat = mean_se(wins)
    table = (out / "results.md").read_text()
    assert f"| scripted | IV | 5 | {stat.mean:.2f} ± {stat.se:.2f} |" in table
    assert "| none | I | 0 |" in table and "| lr=0.001 |" in table
    (train,) = [r for r in rows if r["kind"] == "train"]
    assert train["cell"] == "train lr=0.001 seed=3" and int(train["frames"]) == 256
    run = out / train["run_dir"]
    assert (run / "policy.pt").is_file() and "lr: 0.001" in (run / "config.yaml").read_text()
    assert "seed: 3" in (run / "config.yaml").read_text()
    episodes = _csv(out / "episodes.csv")
    assert len(episodes) == 8 * 3
    # run again: nothing is redone (no Ray needed), the tables are written again the same
    stamps = {p: p.stat().st_mtime_ns for p in (out / "cells").iterdir()}
    before = (out / "results.csv").read_text()
    assert cli.main(["sweep", str(path), "--out", str(out), "--no-progress"]) == 0
    assert "9 already in" in capsys.readouterr().out
    assert {p: p.stat().st_mtime_ns for p in (out / "cells").iterdir()} == stamps
    assert (out / "results.csv").read_text() == before
    # one more seed: only its cells run
    _write(path, spec.replace("seeds: [0, 10]", "seeds: [0, 10, 20]"))
    report = run_sweep(load_sweep(path), out)
    assert (report.ran, report.skipped, report.failures) == (4, 9, [])


def _die_on_first_attempt(marker: str, real, *args):
    """A cell task whose first attempt, of all the sweep's, kills its own worker process."""
    try:
        fd = os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        return real(*args)
    os.write(fd, str(os.getpid()).encode())
    os.close(fd)
    os.kill(os.getpid(), signal.SIGKILL)


def test_a_killed_worker_is_retried_and_a_failing_cell_is_reported_while_the_others_finish(
    local_ray, tmp_path, monkeypatch, capsys
):
    (tmp_path / "broken.pt").write_bytes(b"not a checkpoint")
    path = _eval_sweep(tmp_path, policies=f"[scripted, {tmp_path / 'broken.pt'}]", seeds="[0]")
    _write(path, "ray: {max_retries: 1}\n" + path.read_text())
    marker = tmp_path / "killed"
    real = sweep_mod.eval_cell_task
    monkeypatch.setattr(sweep_mod, "eval_cell_task", functools.partial(_die_on_first_attempt, str(marker), real))
    out = tmp_path / "out"
    assert cli.main(["sweep", str(path), "--out", str(out), "--no-progress"]) == 1
    captured = capsys.readouterr()
    assert marker.is_file() and int(marker.read_text()) != os.getpid()  # a worker did die, and was replaced
    assert "2 of 4 cells done" in captured.out and "Traceback" not in captured.err
    for env, r in (("I", 0), ("IV", 5)):
        assert f"cell failed: eval broken Env-{env} r={r} seed=0: PolicyError: cannot" in captured.err
    # the healthy cells finished with the results of an undisturbed run (here, in this process)
    sweep = load_sweep(path)
    expected = {c.name: real(*c.args) for c in sweep.cells if c.meta["policy"] == "scripted"}
    for v in expected.values():
        v.pop("wall_s")
    assert _saved(out) == expected
    assert [r["policy"] for r in _csv(out / "results.csv")] == ["scripted", "scripted"]
    assert "## Cells without a result" in (out / "results.md").read_text()
    # run again: only the failed cells run; without retries, the worker's death fails its cell by name
    marker.unlink()
    report = run_sweep(load_sweep(path), out, RayConfig(max_retries=0))
    assert (report.ran, report.skipped) == (2, 2)
    errors = sorted(f.error for f in report.failures)
    assert errors[0].startswith("PolicyError: cannot") and errors[1].startswith("its worker process was lost 1 times")


def test_sweep_file_mistakes_name_the_key(tmp_path):
    cases = {
        "evaluate: {policies: [scripted], envs: [V]}": "unknown environment 'V'",
        "evaluate: {policies: [scripted], seeds: [0, 50]}": "evaluate.seeds: the replicates 0 and 50 overlap",
        "evaluate: {policies: [nothing.pt]}": "evaluate.policies: policy 'nothing.pt'",
        "evaluate: {policies: [scripted], episodes: 0}": "episodes must be an integer >= 1",
        "evaluate: {policies: [scripted], sim: {fire.p_fire: 2}}": "evaluate.sim: fire.p_fire must be",
        "evaluate: {policies: [scripted], sim: {fire: {p_fire: 2}}}": "evaluate.sim: fire.p_fire must be",
        "evaluate: {policies: [scripted], sim: {fire__p_fire: 0.2}}": "'fire__p_fire'; did you mean fire.p_fire?",
        "evaluate: {policies: [scripted], colour: red}": "unknown key 'colour'",
        "train: {settings: {lrr: 0.1}, seeds: [1]}": "did you mean lr?",
        "train: {grid: {model.width: [1]}, seeds: [1]}": "train.grid: run model.width=1: unknown training setting",
        "train: {grid: {sim.llr__speed: [3]}, seeds: [1]}": "'sim.llr__speed'; did you mean sim.llr.speed?",
        "train: {grid: {lr: [2.0]}, seeds: [1]}": "run lr=2.0: lr must be",
        "train: {seeds: [1, 1]}": "train.seeds: seeds repeat",
        "train: {settings: {seed: 4}, seeds: [1]}": "'seed' is set by the sweep",
        "ray: {max_retries: -1}\nevaluate: {policies: [scripted]}": "ray: max_retries must be",
        "name: nothing": "nothing to run",
        "evaluate: [1": "not valid YAML (line 2)",
    }
    for i, (text, needle) in enumerate(cases.items()):
        with pytest.raises(SweepError, match=None) as info:
            load_sweep(_write(tmp_path / f"bad{i}.yaml", text + "\n"))
        assert needle in str(info.value), (text, str(info.value))
        assert f"bad{i}.yaml" in str(info.value)


def test_sweep_refuses_a_folder_of_other_files(local_ray, tmp_path, capsys):
    out = tmp_path / "busy"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    rc = cli.main(["sweep", str(_eval_sweep(tmp_path)), "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("fireevac: error: output folder") and "notes.txt" in err
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]


def test_sweep_out_folder_is_checked_before_it_is_filled(tmp_path):
    """A file is refused; an earlier sweep's folder (its files, folders and the hidden temporaries of
    an interrupted write) is accepted to resume; anything else is refused, naming it."""
    afile = tmp_path / "afile"
    afile.write_text("x")
    with pytest.raises(SweepError, match=f"output folder '{afile}' exists and is not a folder"):
        sweep_mod.prepare_out(afile)
    out = tmp_path / "earlier"
    (out / "runs").mkdir(parents=True)
    (out / "results.csv").write_text("")
    (out / ".results.md.abc.tmp").write_text("torn")
    assert sweep_mod.prepare_out(out) == out and (out / "cells").is_dir()
    (out / "runs.txt").write_text("mine")
    with pytest.raises(SweepError, match=r"holds files a sweep did not write \(runs.txt\); choose a new folder or"):
        sweep_mod.prepare_out(out)


def test_without_the_ray_extra_the_commands_say_what_to_install(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray raises ImportError
    argvs = [
        ["sweep", str(_eval_sweep(tmp_path))],
        ["reproduce", "--ray", "--episodes", "1", "--out", str(tmp_path / "r")],
    ]
    for argv in argvs:
        assert cli.main(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith("fireevac: error: ") and 'pip install -e ".[ray]"' in err and "Traceback" not in err
    assert cli.main(["reproduce", "--address", "auto", "--out", str(tmp_path / "r")]) == 2
    assert "--address and --num-cpus go with --ray" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


# ----------------------------------------------------------------------------
# training with Ray collectors
# ----------------------------------------------------------------------------
def test_training_collects_on_ray_actors(local_ray, tmp_path):
    """--set collector=ray --set num_collectors=2: two actors feed the learner for 2048 frames."""
    from fireevac.config import ConfigError
    from fireevac.train.checkpoint import latest_checkpoint, load_checkpoint
    from fireevac.train.config import TrainConfig
    from fireevac.train.ppo import Trainer

    sets = {**SMALL_TRAIN, "total_frames": 2048, "progress": "false", "collector": "ray", "num_collectors": 2}
    cfg = TrainConfig().with_overrides([f"{k}={v}" for k, v in sets.items()])  # as fireevac train --set
    run = tmp_path / "run"
    trainer = Trainer(cfg, run)
    # the actors' environments are seeded apart: their halves of a batch are not copies of each other
    batch, _ = trainer.collector.collect()
    assert batch.batch_size == (8, 256 // 8 + 1)
    vec = batch.get(("observation", "vector"))
    assert not torch.equal(vec[:4], vec[4:])
    trainer.train()
    assert ray.is_initialized()  # the module's Ray is left running
    ckpt = load_checkpoint(latest_checkpoint(run))
    assert ckpt["frames"] == 2048 and ckpt["config"]["collector"] == "ray"
    assert (run / "policy.pt").is_file()
    logged: dict[str, list[tuple[int, float]]] = {}
    for row in _csv(run / "scalars.csv"):
        logged.setdefault(row["tag"], []).append((int(row["frames"]), float(row["value"])))
    assert [f for f, _ in logged["losses/loss_objective"]] == list(range(256, 2049, 256))
    assert all(math.isfinite(v) for tag, vals in logged.items() if tag.startswith("losses/") for _, v in vals)
    assert "charts/episodic_return" in logged  # episodes that finished on the actors are counted
    with pytest.raises(ConfigError, match="num_collectors"):
        cfg.with_overrides(["num_collectors=3"])  # it must divide num_envs


def test_an_address_nothing_listens_on_is_refused_at_once():
    from fireevac.cliutil import UsageError
    from fireevac.distributed.cluster import _check_reachable

    with pytest.raises(UsageError, match="cannot reach the Ray cluster at '127.0.0.1:1'"):
        _check_reachable("127.0.0.1:1")
    _check_reachable("auto")  # Ray finds that one itself
