"""Atomic writes of files and of whole output folders.

A file (:func:`atomic_write`) is written to a temporary file in the same
folder, then moved into place with ``os.replace``: a reader (or a crash, or
Ctrl-C mid-write) sees either the old file or the complete new one, never a
torn one.  Used for every artefact the package writes: GIFs, tables and
reports, checkpoints.

An output folder (:func:`staged_folder`, for ``fireevac reproduce`` and
``fireevac crowd-study``) is written whole or not at all: its files go into a
fresh hidden folder beside it (``.<name>.<random>.tmp``), which then takes the
folder's place by renames (an earlier run's folder is moved aside first and
removed after).  A failed write (a full disk) removes the temporary folder and
leaves the earlier folder as it was; a kill leaves at most the hidden temporary
folder (or, in the instant between the two renames, the earlier run under
``.<name>.old.<random>``) and never a folder mixing two runs.  A folder holding
anything the command did not write is refused, never replaced
(:func:`check_out_folder`, which ``fireevac sweep`` uses for the folder it
fills in place).
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Callable, Collection, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import BinaryIO


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write(path: str | Path, write: Callable[[BinaryIO], None], fsync: bool = False) -> Path:
    """Call ``write(file)`` on a temporary file next to ``path``, then move it into place.

    The new file gets the usual permissions (0666 less the umask; ``mkstemp``
    alone would leave 0600).  ``fsync``: flush to disk before the move (for
    checkpoints that must survive a power cut).  An ``OSError`` with an errno (a full or read-only
    disk) names ``path``."""
    p = Path(path)
    parent = p.parent if str(p.parent) else Path(".")
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=parent)
    except OSError as exc:
        if exc.errno is None:
            raise
        raise _naming(exc, p) from exc
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            if fsync:
                f.flush()
                os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, p)
    except BaseException as exc:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(exc, OSError) and exc.errno is not None:
            raise _naming(exc, p) from exc
        raise
    return p


def _naming(exc: OSError, path: Path) -> OSError:
    """The same error (errno, and so its subclass) naming ``path``, the file the caller asked for,
    rather than the temporary one or none (a write to a full disk names no file)."""
    return OSError(exc.errno, exc.strerror or str(exc), str(path))


class OutFolderError(ValueError):
    """An output folder that cannot be written; the message names it."""


ErrorType = Callable[[str], Exception]
"""What a folder check raises: the caller's error class (a message in, an exception out)."""


def _foreign_entries(folder: Path, files: Collection[str], folders: Collection[str], hidden_ok: bool) -> list[str]:
    """Names in ``folder`` that are neither a plain file named in ``files`` nor a folder named in
    ``folders`` (nor, with ``hidden_ok``, hidden), sorted."""

    def ours(e: os.DirEntry) -> bool:
        if hidden_ok and e.name.startswith("."):
            return True
        if e.name in files:
            return e.is_file(follow_symlinks=False)
        return e.name in folders and e.is_dir(follow_symlinks=False)

    return sorted(e.name for e in os.scandir(folder) if not ours(e))


def check_out_folder(
    out: str | Path,
    files: Collection[str],
    folders: Collection[str] = (),
    *,
    command: str,
    advice: str,
    hidden_ok: bool = False,
    error: ErrorType = OutFolderError,
) -> None:
    """Check that ``out`` is missing or a folder holding only what ``command`` writes there: plain
    files named in ``files``, folders named in ``folders`` and, with ``hidden_ok``, hidden entries
    (the temporary files of :func:`atomic_write`).  Raises ``error(message)`` naming ``out``: a
    file there, a folder that cannot be read, or one holding other things (the first five named,
    then ``advice``)."""
    path = Path(out)
    if path.exists() and not path.is_dir():
        raise error(f"output folder {str(out)!r} exists and is not a folder")
    if not path.is_dir():
        return
    try:
        foreign = _foreign_entries(path, set(files), set(folders), hidden_ok)
    except OSError as exc:
        raise error(f"cannot read output folder {str(out)!r}: {exc.strerror or exc}") from None
    if foreign:
        shown = ", ".join(foreign[:5]) + (", ..." if len(foreign) > 5 else "")
        raise error(f"output folder {str(out)!r} holds files {command} did not write ({shown}); {advice}")


def prepare_out_folder(
    out: str | Path, files: Collection[str], *, command: str, error: ErrorType = OutFolderError
) -> Path:
    """Check, before any work, that a folder of ``files`` can replace ``out`` whole (see the module
    docstring): ``out`` is missing, empty or an earlier run's output (:func:`check_out_folder`),
    and its parent can be created and written.  Returns the real path (a symbolic link resolved)
    the folder goes to; raises ``error(message)`` naming ``out``."""
    check_out_folder(out, files, command=command, error=error,
                     advice=f"{command} replaces its output folder whole, so choose a new or empty folder")  # fmt: skip
    path = Path(out)
    real = path.resolve() if path.is_symlink() else Path(os.path.abspath(path))
    try:
        real.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise error(f"cannot create output folder {str(out)!r}: {exc.strerror or exc}") from None
    if not os.access(real.parent, os.W_OK | os.X_OK):
        raise error(f"cannot write output folder {str(out)!r}: permission denied in {str(real.parent)!r}")
    return real


class StagedFolder:
    """The temporary folder :func:`staged_folder` fills; :meth:`put` writes one file into it."""

    def __init__(self, out: Path, stage: Path, files: Collection[str], error: ErrorType) -> None:
        self.out = out
        """The output folder as the caller named it (how messages name its files)."""
        self.path = stage
        """The temporary folder."""
        self._files = set(files)
        self._error = error

    def put(self, name: str, write: Callable[[Path], object]) -> Path:
        """Call ``write(path)`` for the file ``name`` of the temporary folder; an ``OSError`` (a
        full disk) raises the folder's error naming the file in the output folder.  Returns where
        the file will be: ``out / name``.  Only the folder's ``files`` may be written: a later run
        would refuse a folder holding another."""
        if name not in self._files:
            raise ValueError(f"{name!r} is not one of the output folder's files ({', '.join(sorted(self._files))})")
        try:
            write(self.path / name)
        except OSError as exc:
            raise self._error(f"cannot write {str(self.out / name)!r}: {exc.strerror or exc}") from None
        return self.out / name


@contextmanager
def staged_folder(
    out: str | Path, files: Collection[str], *, command: str, error: ErrorType = OutFolderError
) -> Iterator[StagedFolder]:
    """Write the output folder ``out`` whole or not at all (see the module docstring)::

        with staged_folder(out, ("table.csv", "figure.png"), command="crowd-study") as stage:
            stage.put("table.csv", lambda p: write_text(p, text))

    ``out`` is checked first (:func:`prepare_out_folder`); the ``files`` written into the stage
    replace it when the block ends.  Any exception removes the stage and leaves ``out`` as it was;
    a failed write or move raises ``error(message)`` naming the file or the folder."""
    real = prepare_out_folder(out, files, command=command, error=error)
    stage = Path(tempfile.mkdtemp(prefix=f".{real.name}.", suffix=".tmp", dir=real.parent))
    try:
        yield StagedFolder(Path(out), stage, files, error)
        try:
            _swap_into_place(stage, real, out, files, command, error)
        except OSError as exc:
            raise error(f"cannot write {str(out)!r}: {exc.strerror or exc}") from None
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise


def _swap_into_place(
    stage: Path, real: Path, out: str | Path, files: Collection[str], command: str, error: ErrorType
) -> None:
    """Put the complete folder ``stage`` at ``real`` by renames; an earlier run there (only
    ``files``, checked again now) is moved aside and then removed."""
    os.chmod(stage, 0o777 & ~_umask())
    if not real.exists() or not any(os.scandir(real)):
        os.replace(stage, real)  # onto a missing or empty folder: one rename
        return
    prepare_out_folder(out, files, command=command, error=error)  # still only an earlier run's files
    old = Path(tempfile.mkdtemp(prefix=f".{real.name}.old.", dir=real.parent))
    os.replace(real, old)
    try:
        os.replace(stage, real)
    except BaseException:
        os.replace(old, real)
        raise
    shutil.rmtree(old, ignore_errors=True)
