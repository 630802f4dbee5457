"""``fireevac plot-runs``: learning curves of run folders, grouped, mean ± se."""

from __future__ import annotations

import gzip
import math
from pathlib import Path

import numpy as np
import pytest

from fireevac import cli
from fireevac.config import ConfigError
from fireevac.train.curves import group_stats, load_run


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
