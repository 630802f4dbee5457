"""A training run's folder: refused up front when it cannot be written, a full disk is an error and
not a traceback, and a resume after a kill repairs the folder (temporary files, torn checkpoints,
rows logged past the checkpoint) and continues."""

from __future__ import annotations

import csv
import errno
import os
from pathlib import Path

import torch
from user_error import assert_user_error

from fireevac import cli

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "src/fireevac/data/policies/trained.pt"


TINY = [
    "frames_per_batch=256", "sub_batch_size=128", "num_envs=8", "num_epochs=1", "eval_episodes=2",
    "eval_interval=0", "checkpoint_interval=256", "progress=false", "warm_start=none",
]  # fmt: skip
"""A small PPO run: 256 frames per batch, no evaluation, no warm start."""


def _train_argv(*sets: str) -> list[str]:
    return ["train", *(a for s in (*TINY, *sets) for a in ("--set", s))]


def test_run_dir_that_cannot_be_created_is_refused_up_front(tmp_path, capsys, monkeypatch) -> None:
    """A read-only place (OSError 30) or a path through a file: exit 2 before any training."""
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    rc = cli.main(_train_argv("total_frames=256") + ["--run-dir", str(blocker / "run")])
    assert_user_error(rc, capsys.readouterr().err, "cannot write the run folder", str(blocker / "run"))
    real_mkdir = os.mkdir
    readonly = tmp_path / "readonly"

    def mkdir(path, *args, **kwargs):
        if str(path).startswith(str(readonly)):
            raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(path))
        return real_mkdir(path, *args, **kwargs)

    monkeypatch.setattr(os, "mkdir", mkdir)
    rc = cli.main(_train_argv("total_frames=256") + ["--run-dir", str(readonly / "run")])
    assert_user_error(rc, capsys.readouterr().err, "cannot write the run folder", "Read-only file system")


def test_disk_full_during_training_is_an_error_not_a_traceback(tmp_path, capsys, monkeypatch) -> None:
    """A write that fails mid-run (OSError 28, which names no file): exit 2 naming the file, and the
    temporary file of the failed write removed."""

    def full(obj, f):
        f.write(b"partial")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(torch, "save", full)
    run = tmp_path / "run"
    rc = cli.main(_train_argv("total_frames=256") + ["--run-dir", str(run)])
    ckpt = str(run / "checkpoints/ckpt_0000000256.pt")
    assert_user_error(rc, capsys.readouterr().err, "No space left on device", ckpt)
    assert not list(run.rglob("*.pt*"))


def _rows(run: Path) -> list[tuple[int, str]]:
    with open(run / "scalars.csv", newline="") as f:
        return [(int(r["frames"]), r["tag"]) for r in csv.DictReader(f)]


def test_resume_cleans_litter_drops_logged_rows_past_the_checkpoint_and_skips_a_corrupt_one(
    tmp_path, capsys, monkeypatch
) -> None:
    """A run killed at 768 frames, its last checkpoint (512) written and a newer
    one (768) torn, temporary files of interrupted writes beside them, scalars logged up to 768: resume
    removes the temporaries, moves the torn checkpoint aside and says so, continues from 512, and
    no (frames, tag) pair is logged twice, in scalars.csv or in TensorBoard's event files."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from fireevac.train.checkpoint import latest_checkpoint, load_checkpoint
    from fireevac.train.ppo import Trainer

    real = Trainer.iterate
    calls = {"n": 0}

    def iterate(self):
        calls["n"] += 1
        if calls["n"] == 4:  # after the rows of 768 frames were logged
            raise KeyboardInterrupt
        return real(self)

    run = tmp_path / "run"
    monkeypatch.setattr(Trainer, "iterate", iterate)
    argv = _train_argv("total_frames=1024", "checkpoint_interval=512") + ["--run-dir", str(run)]
    assert cli.main(argv) == 130
    monkeypatch.setattr(Trainer, "iterate", real)
    ckpts = run / "checkpoints"
    assert [p.name for p in ckpts.iterdir()] == ["ckpt_0000000512.pt"]
    (ckpts / "ckpt_0000000768.pt").write_bytes((ckpts / "ckpt_0000000512.pt").read_bytes()[:1000])
    litter = [ckpts / ".ckpt_0000001024.pt.k2j3h4.tmp", run / ".policy.pt.abc123.tmp"]
    for p in litter:
        p.write_bytes(b"partial")
    assert max(f for f, _ in _rows(run)) == 768
    capsys.readouterr()

    assert cli.main(["train", "--resume", str(run)]) == 0
    err = capsys.readouterr().err
    assert "ckpt_0000000768.pt" in err and "not a fireevac checkpoint" in err and "ckpt_0000000512.pt" in err
    assert not any(p.exists() for p in litter)
    assert not list(run.rglob("*.tmp"))
    assert (ckpts / "ckpt_0000000768.pt.corrupt").is_file()
    assert load_checkpoint(latest_checkpoint(run))["frames"] == 1024
    rows = _rows(run)
    assert len(rows) == len(set(rows)), [r for r in rows if rows.count(r) > 1][:5]
    assert [f for f, t in rows if t == "charts/SPS"] == [256, 512, 768, 1024]
    events = EventAccumulator(str(run))
    events.Reload()
    assert [e.step for e in events.Scalars("charts/SPS")] == [256, 512, 768, 1024]


def test_resume_without_an_intact_checkpoint_says_why(tmp_path, capsys) -> None:
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / "checkpoints" / "ckpt_0000000512.pt").write_bytes(SHIPPED.read_bytes()[:2000])
    (run / "checkpoints" / "ckpt_0000000256.pt").write_text("junk")
    rc = cli.main(["train", "--resume", str(run)])
    assert_user_error(rc, capsys.readouterr().err, "no intact checkpoint", "ckpt_0000000512.pt", "ckpt_0000000256.pt")


def test_an_events_file_opened_in_the_same_second_as_an_existing_one_sorts_after_it(tmp_path) -> None:
    """TensorBoard reads events files in name order, and a resume's purge of the rows logged past
    the checkpoint works only when the new file is read last: a file opened in the second of an
    existing one (whose writer counter sorts later) is reopened until its name sorts after."""
    import socket
    import time

    from fireevac.train.run_folder import EventLog

    now = int(time.time())
    # the same second (or the next), the same host and process, a counter that sorts after any
    existing = tmp_path / f"events.out.tfevents.{now + 1:010d}.{socket.gethostname()}.{os.getpid()}.zz"
    existing.write_bytes(b"")
    log = EventLog(tmp_path, purge_step=5)
    try:
        assert log.path.name > existing.name
        assert sorted(p.name for p in tmp_path.iterdir()) == [existing.name, log.path.name]
    finally:
        log.close()
