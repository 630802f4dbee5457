"""Failed and killed writes: a full disk names the file and leaves no temporary file, and a process
killed with SIGKILL never leaves a torn file under its final name."""

from __future__ import annotations

import csv
import errno
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from user_error import assert_user_error

from fireevac import cli

ROOT = Path(__file__).resolve().parents[1]


def test_a_failed_write_names_the_file_and_leaves_no_temporary(tmp_path) -> None:
    from fireevac.atomic import atomic_write

    target = tmp_path / "table.csv"

    def full(f):
        f.write(b"half")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))  # a real full disk names no file

    with pytest.raises(OSError) as exc:
        atomic_write(target, full)
    assert exc.value.errno == errno.ENOSPC and exc.value.filename == str(target)
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(PermissionError) as exc:  # the subclass survives
        atomic_write(target, lambda f: (_ for _ in ()).throw(OSError(errno.EACCES, "Permission denied")))
    assert exc.value.filename == str(target)


def test_evaluate_records_on_a_full_disk_is_an_error_not_a_traceback(tmp_path, capsys, monkeypatch) -> None:
    import fireevac.atomic

    records = tmp_path / "records.csv"
    real = os.replace

    def replace(src, dst):
        if str(dst) == str(records):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(src, dst)

    monkeypatch.setattr(fireevac.atomic.os, "replace", replace)
    argv = ["evaluate", "--policy", "random", "--episodes", "2", "--no-progress", "--records", str(records)]
    assert_user_error(cli.main(argv), capsys.readouterr().err, str(records), "No space left on device")
    assert list(tmp_path.iterdir()) == []


def _complete(path: Path) -> None:
    """Raise unless ``path`` is a whole file of its kind."""
    data = path.read_bytes()
    if path.suffix == ".png":
        from PIL import Image

        with Image.open(path) as im:
            im.load()
        assert data.endswith(b"IEND\xaeB`\x82")
    elif path.suffix == ".json":
        json.loads(data)
    elif path.suffix == ".csv":
        rows = list(csv.reader(data.decode().splitlines()))
        assert rows and all(len(r) == len(rows[0]) for r in rows) and data.endswith(b"\n")
    else:
        assert data.endswith(b"\n") and data.strip()


@pytest.mark.slow  # four runs of reproduce
def test_kill_9_during_reproduce_never_leaves_a_torn_file(tmp_path) -> None:
    """Runs of ``fireevac reproduce`` into the folder of an earlier run, each killed with SIGKILL at
    a random point of its second half (where the files are written): every file that carries its
    final name is whole (temporary files of a killed write may remain, under their hidden names)."""
    out = tmp_path / "out"
    argv = [sys.executable, "-m", "fireevac", "reproduce", "--policy", "scripted", "--episodes", "2",
            "--batch-size", "2", "--no-progress", "--out", str(out)]  # fmt: skip
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    t0 = time.monotonic()
    subprocess.run(argv, env=env, check=True, capture_output=True, timeout=300)
    full = time.monotonic() - t0
    rng = np.random.default_rng(15)
    for _ in range(3):
        proc = subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(float(rng.uniform(0.5, 1.0)) * full)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=60)
        files = [p for p in tmp_path.rglob("*") if p.is_file() and not p.name.endswith(".tmp")]
        assert files
        for p in files:
            try:
                _complete(p)
            except Exception as exc:  # noqa: BLE001 - any failure to read it whole
                pytest.fail(f"{p} is torn after kill -9: {exc!r}")


def _tiny_run(tmp_path: Path) -> Path:
    from test_run_folder import _train_argv

    run = tmp_path / "run"
    assert cli.main(_train_argv("total_frames=256") + ["--run-dir", str(run)]) == 0
    return run


def test_resume_on_a_full_disk_names_the_events_file_and_leaves_no_empty_one(tmp_path, capsys, monkeypatch) -> None:
    """TensorBoard writes in a thread of its own: a full disk there is one error naming the events
    file, with no thread traceback, and the events file the failed opening made is removed."""
    from tensorboard.summary.writer.record_writer import RecordWriter

    run = _tiny_run(tmp_path)
    before = sorted(run.glob("events.out.tfevents.*"))
    capsys.readouterr()

    def full(self, data):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))  # a real full disk names no file

    monkeypatch.setattr(RecordWriter, "write", full)
    rc = cli.main(["train", "--resume", str(run), "--set", "total_frames=512"])
    err = capsys.readouterr().err
    assert_user_error(rc, err, str(run / "events.out.tfevents."), "No space left on device")
    assert "Exception in thread" not in err
    assert sorted(run.glob("events.out.tfevents.*")) == before
    assert all(p.stat().st_size > 0 for p in before)


def test_a_new_run_on_a_full_disk_leaves_no_empty_config(tmp_path, capsys, monkeypatch) -> None:
    """``config.yaml`` is written atomically: a failed write names it and leaves nothing under its name."""
    from test_run_folder import _train_argv

    import fireevac.atomic

    real = os.replace

    def replace(src, dst):
        if Path(dst).name == "config.yaml":
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(src, dst)

    monkeypatch.setattr(fireevac.atomic.os, "replace", replace)
    run = tmp_path / "run"
    rc = cli.main(_train_argv("total_frames=256") + ["--run-dir", str(run)])
    assert_user_error(rc, capsys.readouterr().err, str(run / "config.yaml"), "No space left on device")
    assert not (run / "config.yaml").exists() and not list(run.glob(".config.yaml.*"))


def test_a_full_disk_naming_no_file_names_the_run_folder(tmp_path, capsys, monkeypatch) -> None:
    from fireevac.train.ppo import Trainer

    def full(self):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(Trainer, "iterate", full)
    from test_run_folder import _train_argv

    run = tmp_path / "run"
    rc = cli.main(_train_argv("total_frames=256") + ["--run-dir", str(run)])
    assert_user_error(rc, capsys.readouterr().err, f"a file of the run folder {run}: No space left on device")
