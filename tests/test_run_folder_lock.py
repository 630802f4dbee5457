"""One training run at a time in a run folder: a second ``fireevac train --run-dir D`` or a
``--resume D`` while a run holds ``D`` is refused (exit 2) naming the holder, before it changes any
file there; a lock left by a run that died is taken over."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from test_run_folder import _train_argv
from user_error import assert_user_error

from fireevac import cli
from fireevac.train.run_folder import LOCK_NAME, RunFolderLocked, lock_run_folder

ROOT = Path(__file__).resolve().parents[1]


def test_a_second_run_into_a_held_folder_is_refused_naming_the_holder(tmp_path, capsys) -> None:
    run = tmp_path / "run"
    with lock_run_folder(run):
        assert f"pid {os.getpid()} on " in (run / LOCK_NAME).read_text()
        rc = cli.main(_train_argv("total_frames=256") + ["--run-dir", str(run)])
        assert_user_error(rc, capsys.readouterr().err, f"run folder {run} is in use by another training run",
                          f"pid {os.getpid()}", "--run-dir")  # fmt: skip
        assert sorted(p.name for p in run.iterdir()) == [LOCK_NAME]  # nothing written


def test_a_resume_is_refused_while_the_run_is_held_and_takes_over_a_stale_lock(tmp_path, capsys) -> None:
    run = tmp_path / "run"
    assert cli.main(_train_argv("total_frames=256") + ["--run-dir", str(run)]) == 0
    litter = run / ".scalars.csv.abc.tmp"
    litter.write_text("partial")
    with lock_run_folder(run):
        rc = cli.main(["train", "--resume", str(run), "--set", "total_frames=512"])
        assert_user_error(rc, capsys.readouterr().err, "is in use by another training run", f"pid {os.getpid()}")
        assert litter.exists()  # the resume changed nothing
    (run / LOCK_NAME).write_text("pid 999999 on a-host-long-gone, started 2000-01-01T00:00:00+00:00\n")
    assert cli.main(["train", "--resume", str(run), "--set", "total_frames=512"]) == 0
    assert not litter.exists()
    assert f"pid {os.getpid()} on " in (run / LOCK_NAME).read_text()
    with lock_run_folder(run):  # released when the run ended
        pass


def test_the_lock_holds_across_processes_and_dies_with_its_holder(tmp_path) -> None:
    run = tmp_path / "run"
    code = "import sys, time; from fireevac.train.run_folder import lock_run_folder; " \
           f"l = lock_run_folder({str(run)!r}); print('held', flush=True); time.sleep(120)"  # fmt: skip
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    proc = subprocess.Popen([sys.executable, "-c", code], env=env, stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "held"
        with pytest.raises(RunFolderLocked, match=f"pid {proc.pid} on "):
            lock_run_folder(run)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=60)
    with lock_run_folder(run) as lock:  # the dead holder's lock file is stale
        assert lock.held
    assert not lock.held


def test_a_resume_of_a_missing_folder_creates_nothing(tmp_path) -> None:
    from fireevac.cliutil import UsageError
    from fireevac.train.ppo import resume

    with pytest.raises(UsageError, match="no run folder"):
        resume(tmp_path / "missing")
    assert not (tmp_path / "missing").exists()
