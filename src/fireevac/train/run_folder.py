"""A training run's folder: one run at a time, and its TensorBoard log opened and written so that a
failed write (a full disk) is an error naming the file.

Two ``fireevac train`` into one ``--run-dir`` (or a run and a ``--resume`` of it) would interleave
their rows in ``scalars.csv`` and overwrite each other's checkpoints.  A run therefore holds an
exclusive lock on ``RUN_DIR/.lock`` (:func:`lock_run_folder`, ``fcntl.flock``) from the moment it
starts, before it changes any file of the folder, until it closes; the file records the holder's
process id, host and start time, which a refused run names.

The operating system drops the lock when the holder's process ends, however it ends (kill -9, a
power cut): a lock file left behind by a dead run is stale and the next run or resume takes it
over.  ``flock`` excludes the processes of one machine; on a network file system that does not
support it the lock may hold only for the processes of one node.  Where ``fcntl`` is missing
(Windows) the holder is recorded but not enforced.

The TensorBoard events file (:class:`EventLog`) is written by a background thread of
``SummaryWriter``; a failed write there would print the thread's traceback and reach the run as an
``OSError`` naming no file, and a log that failed as it opened would leave a 0-byte events file.
:class:`EventLog` raises the error once, in the run, naming the events file, and removes the file a
failed opening left.

TensorBoard reads a folder's events files in the order of their names (which begin with the second
the file was opened); on a resume, the events logged past the checkpoint are hidden only when the
new file is read after the old ones.  A file opened in the same second as an existing one can sort
before it (its writer's counter passes from 9 to 10), so :class:`EventLog` then reopens the log a
second later.
"""

from __future__ import annotations

import datetime as _dt
import os
import socket
import threading
import time
from pathlib import Path
from typing import Any

from fireevac.cliutil import UsageError

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX
    fcntl = None  # type: ignore[assignment]

LOCK_NAME = ".lock"
"""The lock file in a run folder (hidden: tools that list a run's files pass over it)."""


class RunFolderLocked(UsageError):
    """The run folder is held by another training run; the message names the holder."""


class RunLock:
    """An exclusive lock on a run folder, held until :meth:`release` (or the process ends)."""

    def __init__(self, run_dir: Path, fd: int) -> None:
        self.run_dir = run_dir
        self.path = run_dir / LOCK_NAME
        self._fd: int | None = fd

    @property
    def held(self) -> bool:
        """Whether this object still holds the lock."""
        return self._fd is not None

    def release(self) -> None:
        """Give the folder back (the lock file stays, and is stale from now on)."""
        if self._fd is not None:
            fd, self._fd = self._fd, None
            os.close(fd)  # closing the descriptor drops the flock

    def __enter__(self) -> RunLock:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()

    def __del__(self) -> None:
        self.release()


def holder_text() -> str:
    """What a lock file records of the process that holds it: pid, host, start time (UTC)."""
    now = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
    return f"pid {os.getpid()} on {socket.gethostname()}, started {now}\n"


def lock_run_folder(run_dir: str | Path, create: bool = True) -> RunLock:
    """Take the run folder ``run_dir`` for this process: a :class:`RunLock`, or
    :class:`RunFolderLocked` naming the run that holds it.  A stale lock file (its holder dead) is
    taken over.  ``create``: make a missing folder (a new run), else refuse it (a resume)."""
    run_dir = Path(run_dir)
    if not create and not run_dir.is_dir():
        raise UsageError(f"no run folder {run_dir} to resume")
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        fd = os.open(run_dir / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o666)
    except OSError as exc:
        raise UsageError(f"cannot write the run folder {run_dir}: {exc.strerror or exc}") from None
    if fcntl is not None:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:  # BlockingIOError: another open lock file holds it
            holder = os.pread(fd, 1024, 0).decode("utf-8", "replace").strip() or "a process that has not said which"
            os.close(fd)
            raise RunFolderLocked(
                f"run folder {run_dir} is in use by another training run ({holder}); two runs in one folder would "
                "mix their logs and checkpoints: wait for it to end, stop it, or choose another --run-dir"
            ) from None
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, holder_text().encode(), 0)
    except OSError as exc:
        os.close(fd)
        raise OSError(exc.errno, exc.strerror or str(exc), str(run_dir / LOCK_NAME)) from None
    return RunLock(run_dir, fd)


EVENTS_GLOB = "events.out.tfevents.*"
"""The names of TensorBoard's events files in a run folder."""
_REOPEN_TRIES = 3
"""How often :class:`EventLog` opens its file anew (a second apart) to sort after the existing
ones; a file whose name sorts later still (a clock set back) is left as it is."""


def _named(exc: OSError, path: Path) -> OSError:
    """``exc`` (its errno, so its subclass) naming ``path`` when it names no file."""
    if exc.filename:
        return exc
    return OSError(exc.errno, exc.strerror or str(exc), str(path))


_previous_hook = None


def _quiet_writer_threads(args: Any) -> None:
    """``threading.excepthook`` passing over the failures of TensorBoard's writer threads: their
    error is raised again in the thread that writes next (:class:`EventLog` names the file)."""
    if type(args.thread).__name__ == "_AsyncWriterThread" and isinstance(args.exc_value, OSError):
        return
    (_previous_hook or threading.__excepthook__)(args)


class EventLog:
    """TensorBoard's ``SummaryWriter`` on ``run_dir`` whose failed writes raise an ``OSError``
    naming the events file (see the module docstring).  ``purge_step``: as ``SummaryWriter``'s (on
    resume, the events logged past the checkpoint are hidden)."""

    def __init__(self, run_dir: str | Path, purge_step: int | None = None) -> None:
        global _previous_hook
        from torch.utils.tensorboard import SummaryWriter

        if threading.excepthook is not _quiet_writer_threads:
            _previous_hook, threading.excepthook = threading.excepthook, _quiet_writer_threads
        run_dir = Path(run_dir)
        before = set(run_dir.glob(EVENTS_GLOB))
        self.path = run_dir / EVENTS_GLOB
        """The events file (its pattern until it is open)."""
        last = max((p.name for p in before), default="")
        for attempt in range(_REOPEN_TRIES):
            try:
                self.writer = SummaryWriter(str(run_dir), purge_step=purge_step)
            except OSError as exc:
                new = sorted(set(run_dir.glob(EVENTS_GLOB)) - before)
                for p in new:
                    p.unlink(missing_ok=True)
                raise _named(exc, new[0] if new else self.path) from exc
            name = getattr(getattr(self.writer.file_writer, "event_writer", None), "_file_name", None)
            self.path = Path(name) if name else self.path
            if not name or self.path.name > last or attempt == _REOPEN_TRIES - 1:
                break
            # read before an older file: TensorBoard would show the hidden events again
            self.writer.close()
            self.path.unlink(missing_ok=True)
            time.sleep(1.0 - time.time() % 1.0 + 0.01)

    def add_scalar(self, tag: str, value: float, step: int) -> None:
        """Log one scalar."""
        try:
            self.writer.add_scalar(tag, value, step)
        except OSError as exc:
            raise _named(exc, self.path) from exc

    def flush(self) -> None:
        """Write what is queued."""
        try:
            self.writer.flush()
        except OSError as exc:
            raise _named(exc, self.path) from exc

    def close(self) -> None:
        """Flush and close the events file."""
        try:
            self.writer.close()
        except OSError as exc:
            raise _named(exc, self.path) from exc
