"""``fireevac plot-runs``: learning curves of run folders, grouped, mean ± se."""

from __future__ import annotations

import gzip
import math
from pathlib import Path

import numpy as np
import pytest

from fireevac import cli
from fireevac.config import ConfigError
from fireevac.train.curves import group_stats, load_run, plot_runs


def _run(tmp: Path, name: str, seed: int, evals: list[tuple[int, float, float]], warm: float | None = None,
         packed: bool = False) -> Path:  # fmt: skip
    """A run folder whose ``eval/win_rate`` is ``(frames, seconds after the first row, value)``."""
    run = tmp / f"{name}__{seed}__x"
    run.mkdir()
    (run / "config.yaml").write_text(f"name: {name}\nseed: {seed}\nwarm_start: none\n")
    lines = ["frames,wall_time,tag,value", "0,1000.000,charts/SPS,1000"]
    if warm is not None:
        lines.append(f"0,1000.000,imitation/wall_time,{warm}")
    lines += [f"{f},{1000 + t:.3f},eval/win_rate,{v}" for f, t, v in evals]
    lines.append(f"{evals[-1][0]},{1000 + evals[-1][1]:.3f},eval/win_rate,{evals[-1][2]}")  # a resume's repeat
    text = "\n".join(lines) + "\n"
    if packed:
        (run / "scalars.csv.gz").write_bytes(gzip.compress(text.encode()))
    else:
        (run / "scalars.csv").write_text(text)
    return run


def test_runs_are_read_grouped_and_averaged(tmp_path: Path) -> None:
    a = load_run(_run(tmp_path, "scratch", 1, [(0, 0, 0.1), (100, 10, 0.3), (200, 20, 0.5)]))
    b = load_run(_run(tmp_path, "scratch", 2, [(0, 0, 0.2), (100, 12, 0.5)], packed=True))
    w = load_run(_run(tmp_path, "warm", 1, [(0, 0, 0.8)], warm=300.0))
    assert (a.group, b.group, w.group) == ("scratch", "scratch", "warm")
    assert list(a.frames) == [0, 100, 200] and list(b.frames) == [0, 100]  # the repeated row is one value
    assert w.wall[0] == pytest.approx(300.0)  # the warm start's time comes before its first frame
    x, mean, se, n = group_stats([a, b], "frames")
    assert list(x) == [0, 100, 200] and list(n) == [2, 2, 1]
    assert mean == pytest.approx([0.15, 0.4, 0.5])
    expected_se = [np.std(pair, ddof=1) / math.sqrt(2) for pair in ([0.1, 0.2], [0.3, 0.5])]
    assert se[:2] == pytest.approx(expected_se)
    assert math.isnan(se[2])
    x, mean, _, n = group_stats([a, b], "wall")
    assert list(x) == [0, 10, 12, 20] and list(n) == [2, 2, 2, 1]
    assert mean == pytest.approx([0.15, 0.25, 0.4, 0.5])  # each run's value carried forward


def test_plot_runs_command(tmp_path: Path, capsys) -> None:
    runs = [_run(tmp_path, "scratch", s, [(0, 0, 0.1 * s), (50, 5, 0.2 * s)]) for s in (1, 2)]
    out = tmp_path / "curves.png"
    assert cli.main(["plot-runs", *map(str, runs), "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "best 0.400 at 50 frames" in capsys.readouterr().out
    assert cli.main(["plot-runs", str(tmp_path / "missing"), "--out", str(out)]) == 2
    assert "no such run folder" in capsys.readouterr().err
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "scalars.csv").write_text("frames,wall_time,tag,value\n0,1,charts/SPS,3\n")
    with pytest.raises(ConfigError, match="no 'eval/win_rate' values"):
        load_run(empty)
    assert cli.main(["plot-runs", str(runs[0]), "--out", str(tmp_path / "x.gif")]) == 2


def test_the_value_axis_claims_a_spread_across_runs_only_where_a_line_has_several(tmp_path: Path, monkeypatch) -> None:
    from matplotlib.axes import Axes

    labels: list[str] = []
    original = Axes.set_ylabel
    monkeypatch.setattr(Axes, "set_ylabel", lambda ax, text, *a, **k: (labels.append(text), original(ax, text))[1])
    one = load_run(_run(tmp_path, "alone", 1, [(0, 0, 0.1), (50, 5, 0.2)]))
    pair = [load_run(_run(tmp_path, "pair", s, [(0, 0, 0.1 * s), (50, 5, 0.2 * s)])) for s in (1, 2)]
    plot_runs([one], tmp_path / "one.png")
    plot_runs([one, *pair], tmp_path / "three.png")
    assert [t for t in labels if t] == ["eval/win_rate", "eval/win_rate (mean ± se across runs)"]


def _bomb(levels: int) -> str:
    """A YAML alias bomb: ``levels`` lists of ten references to the one below (10**levels leaves)."""
    lines = ['a0: &a0 ["x"]']
    lines += [f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 10)}]" for i in range(1, levels + 1)]
    return "\n".join(lines) + f"\nname: *a{levels}\n"


@pytest.mark.parametrize(
    ("name", "content", "problem"),
    [
        ("scalars.csv", b"frames,wall_time,tag,value\n0,1,eval/win_rate,0.5\n\xff\xfe\n", "not UTF-8 text"),
        ("scalars.csv", b"frames,wall_time,tag,value\n0,1,note," + b"x" * 131_073 + b"\n", "unreadable CSV"),
        ("scalars.csv.gz", gzip.compress(b"frames,wall_time,tag,value\n\xe9\n"), "not UTF-8 text"),
        ("scalars.csv.gz", b"frames,wall_time,tag,value\n", "not a gzip file"),
        ("scalars.csv.gz", gzip.compress(b"frames,wall_time,tag,value\n" * 100)[:-12], "not a gzip file"),
        ("config.yaml", "name: caf\xe9\n".encode("latin-1"), "not UTF-8 text"),
        ("config.yaml", b"- name\n- scratch\n", "a list, not a mapping of settings"),
        ("config.yaml", b"[" * 100_000, "nested too deeply"),
        ("config.yaml", b"name: [scratch, warm]\n", "setting 'name' is a list, not one value to group by"),
        ("config.yaml", _bomb(6).encode(), "its aliases expand to more than"),
    ],
    ids=[
        "csv-latin1",
        "csv-long-field",
        "gz-latin1",
        "gz-not-gzip",
        "gz-truncated",
        "yaml-latin1",
        "yaml-list",
        "yaml-deep",
        "yaml-group-list",
        "yaml-alias-bomb",
    ],  # fmt: skip
)
def test_unreadable_run_files_are_errors_naming_the_file(
    tmp_path: Path, capsys, name: str, content: bytes, problem: str
) -> None:
    run = _run(tmp_path, "scratch", 1, [(0, 0, 0.1), (50, 5, 0.2)])
    if name.endswith(".gz"):
        (run / "scalars.csv").unlink()
    (run / name).write_bytes(content)
    out = tmp_path / "curves.png"
    assert cli.main(["plot-runs", str(run), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"fireevac: error: {run / name}: ") and problem in err, err
    assert not out.exists()


def test_plot_runs_replaces_its_figure_atomically(tmp_path: Path, capsys, monkeypatch) -> None:
    """A full disk left a torn 4,096-byte figure in place of the old one; now the old one stays,
    the message names the figure, and no temporary file is left behind."""
    import errno
    import io
    import os

    run = _run(tmp_path, "scratch", 1, [(0, 0, 0.1), (50, 5, 0.2)])
    out = tmp_path / "curves.png"
    out.write_bytes(b"the old figure")

    class FullDisk(io.FileIO):
        def write(self, data) -> int:
            super().write(bytes(data)[:4096])
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    with monkeypatch.context() as m:
        m.setattr(os, "fdopen", lambda fd, *args, **kwargs: FullDisk(fd, "wb"))
        assert cli.main(["plot-runs", str(run), "--out", str(out)]) == 2
    assert capsys.readouterr().err == f"fireevac: error: {out}: No space left on device\n"
    assert out.read_bytes() == b"the old figure"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["curves.png", run.name]
    assert cli.main(["plot-runs", str(run), "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
