"""Atomic writes: an interrupted write leaves the previous file, or the previous output folder, whole."""

import errno
import os
import shutil

import pytest

from fireevac.atomic import OutFolderError, atomic_write, check_out_folder, staged_folder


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


# ----------------------------------------------------------------------------
# output folders: staged whole, then swapped into place
# ----------------------------------------------------------------------------
FILES = ("table.csv", "figure.png")


def _run(out, texts: dict[str, bytes], **kw):
    with staged_folder(out, FILES, command="study", **kw) as stage:
        for name, data in texts.items():
            stage.put(name, lambda p, data=data: p.write_bytes(data))


def _tree(folder) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def test_staged_folder_writes_a_new_folder_and_replaces_an_earlier_run_whole(tmp_path):
    out = tmp_path / "deep" / "out"
    _run(out, {"table.csv": b"1", "figure.png": b"png"})
    assert _tree(out) == {"table.csv": b"1", "figure.png": b"png"}
    umask = os.umask(0)
    os.umask(umask)
    assert out.stat().st_mode & 0o777 == 0o777 & ~umask  # not mkdtemp's 0700
    _run(out, {"table.csv": b"2"})
    assert _tree(out) == {"table.csv": b"2"}  # the earlier figure went with the earlier run
    assert os.listdir(out.parent) == ["out"]  # no temporary or moved-aside folder left


def test_staged_folder_refuses_an_existing_file_naming_it(tmp_path):
    target = tmp_path / "out"
    target.write_text("mine")
    with pytest.raises(OutFolderError, match=f"output folder '{target}' exists and is not a folder"):
        _run(target, {"table.csv": b"1"})
    assert target.read_text() == "mine" and os.listdir(tmp_path) == ["out"]


def test_staged_folder_refuses_a_folder_of_other_files_before_and_at_the_swap(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    (out / "figure.png").mkdir()  # an artefact's name, but a folder: not ours either
    with pytest.raises(OutFolderError) as info:
        _run(out, {"table.csv": b"1"})
    msg = str(info.value)
    assert f"'{out}' holds files study did not write (figure.png, notes.txt)" in msg
    assert "choose a new or empty folder" in msg
    assert sorted(os.listdir(out)) == ["figure.png", "notes.txt"] and os.listdir(tmp_path) == ["out"]
    # a file that appears while the run writes: the swap refuses, the run's stage is removed
    shutil.rmtree(out)
    _run(out, {"table.csv": b"1"})
    with pytest.raises(OutFolderError, match="notes.txt"), staged_folder(out, FILES, command="study") as stage:
        stage.put("table.csv", lambda p: p.write_bytes(b"2"))
        (out / "notes.txt").write_text("mine")
    assert _tree(out) == {"table.csv": b"1", "notes.txt": b"mine"} and os.listdir(tmp_path) == ["out"]


def test_a_failure_mid_write_leaves_the_earlier_folder_intact(tmp_path):
    out = tmp_path / "out"
    _run(out, {"table.csv": b"old", "figure.png": b"old png"})
    before = _tree(out)

    def full_disk(p):
        p.write_bytes(b"half a fig")
        raise OSError(errno.ENOSPC, "No space left on device")

    class Failed(Exception):
        pass

    full = f"cannot write '{out / 'figure.png'}': No space left on device"
    with pytest.raises(Failed, match=full), staged_folder(out, FILES, command="study", error=Failed) as stage:
        stage.put("table.csv", lambda p: p.write_bytes(b"new"))
        stage.put("figure.png", full_disk)
    assert _tree(out) == before and os.listdir(tmp_path) == ["out"]
    with pytest.raises(ValueError, match="'notes.txt' is not one of"), staged_folder(out, FILES, command="s") as stage:
        stage.put("notes.txt", lambda p: p.write_bytes(b"a file the next run would refuse"))
    assert _tree(out) == before and os.listdir(tmp_path) == ["out"]
    with pytest.raises(KeyboardInterrupt), staged_folder(out, FILES, command="study") as stage:  # Ctrl-C
        stage.put("table.csv", lambda p: p.write_bytes(b"new"))
        raise KeyboardInterrupt
    assert _tree(out) == before and os.listdir(tmp_path) == ["out"]


def test_sweep_style_check_accepts_its_folders_and_hidden_temporaries(tmp_path):
    out = tmp_path / "sweep"
    (out / "cells").mkdir(parents=True)
    (out / "results.csv").write_text("x")
    (out / ".results.md.abc.tmp").write_text("torn")
    check_out_folder(out, ("results.csv",), ("cells",), command="a sweep", advice="resume", hidden_ok=True)
    with pytest.raises(OutFolderError, match=r"holds files a sweep did not write \(.results.md.abc.tmp\); resume"):
        check_out_folder(out, ("results.csv",), ("cells",), command="a sweep", advice="resume")
    check_out_folder(tmp_path / "missing", (), command="a sweep", advice="resume")  # missing: nothing to check


def test_staged_folder_refuses_a_parent_it_cannot_write(tmp_path, monkeypatch):
    parent = tmp_path / "ro"
    parent.mkdir()
    real_access = os.access
    # as if ``parent`` were read-only (a chmod would not stop root, who may run the tests)
    monkeypatch.setattr(os, "access", lambda p, mode: False if str(p) == str(parent) else real_access(p, mode))
    with pytest.raises(OutFolderError, match=f"cannot write output folder '{parent / 'out'}': permission denied"):
        _run(parent / "out", {"table.csv": b"1"})
    assert os.listdir(parent) == []
