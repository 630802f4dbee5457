"""Atomic file writes: a temporary file in the same folder, then ``os.replace``.

A reader (or a crash, or Ctrl-C mid-write) sees either the old file or the
complete new one, never a torn one.  Used for every artefact the package
writes: GIFs, tables and reports, checkpoints.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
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
