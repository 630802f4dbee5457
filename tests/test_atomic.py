"""Atomic writes: an interrupted write leaves the previous file whole."""

import os

import pytest

from fireevac.atomic import atomic_write


def test_interrupted_write_keeps_the_old_file_and_no_temporary(tmp_path):
    target = tmp_path / "table.csv"
    target.write_bytes(b"previous")

    def torn(f):
        f.write(b"half of the new ")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        atomic_write(target, torn)
    assert target.read_bytes() == b"previous"
    assert os.listdir(tmp_path) == ["table.csv"]


def test_complete_write_replaces_with_usual_permissions(tmp_path):
    target = tmp_path / "out.bin"
    atomic_write(target, lambda f: f.write(b"new"), fsync=True)
    assert target.read_bytes() == b"new"
    umask = os.umask(0)
    os.umask(umask)
    assert target.stat().st_mode & 0o777 == 0o666 & ~umask
