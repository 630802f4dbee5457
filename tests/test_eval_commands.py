"""``fireevac evaluate`` and ``fireevac reproduce``: their tables, files and refusals."""

from __future__ import annotations

import argparse
import csv
import errno
import json
import os

import numpy as np
import pytest
from PIL import Image

from fireevac import cli
from fireevac.cli import UsageError
from fireevac.cli import evaluate as commands
from fireevac.eval import tables
from fireevac.eval.metrics import CROWD_METRICS, JSON_EXTRAS, STAT_METRICS, mean_se, ratio_of_means
from fireevac.eval.plots import sweep_positions
from fireevac.eval.reproduce import ARTEFACTS
from fireevac.eval.scenarios import RADIUS_ALL
from fireevac.eval.tables import read_records


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="fireevac")
    sub = p.add_subparsers(dest="command")
    commands.add_evaluate_arguments(sub.add_parser("evaluate"))
    commands.add_reproduce_arguments(sub.add_parser("reproduce"))
    return p


def _run(argv: list[str]) -> int:
    args = _parser().parse_args(argv)
    run = commands.run_evaluate if args.command == "evaluate" else commands.run_reproduce
    return run(args)


_COLUMN = {
    "win_rate": "intercepted",
    "capture_time": "capture_time",
    "first_seen": "first_seen",
    "fov_time": "fov_time",
    "time_to_safety_rational": "t_rational",
    "time_to_safety_panic": "t_panic",
    "time_to_safety_rescue": "t_rescue",
    "panic_never_safe": "never_safe_panic",
    "rational_casualty": "casualty_rational",
    "panic_casualty": "casualty_panic",
    "rescue_casualty": "casualty_rescue",
    "percent_improvement": "percent_improvement",
    "guided_never_safe": "guided_never_safe",
    "guided_casualty": "guided_casualty",
    "guided_harm": "guided_harm",
    "hazard_time": "hazard_rescue",
}


def test_evaluate_json_matches_the_records(tmp_path, capsys) -> None:
    out = tmp_path / "rec.csv"
    argv = ["evaluate", "--policy", "scripted", "--env", "IV", "--radius", "3", "--episodes", "12", "--seed", "5"]
    assert _run([*argv, "--json", "--no-progress", "--records", str(out)]) == 0
    obj = json.loads(capsys.readouterr().out)
    assert list(obj) == ["policy", "env", "radius", "episodes", "seed", *STAT_METRICS, *JSON_EXTRAS, *CROWD_METRICS,
                         "evacuees", "time_to_safety"]  # fmt: skip
    assert set(STAT_METRICS) == set(_COLUMN) | {"panic_ratio"}
    assert (obj["policy"], obj["env"], obj["radius"], obj["episodes"], obj["seed"]) == ("scripted", "IV", 3.0, 12, 5)
    rows = read_records(out)
    assert len(rows) == 12 and [r["seed"] for r in rows] == list(range(5, 17))
    assert {r["env"] for r in rows} == {"IV"} and {r["pair_radius"] for r in rows} == {3.0}
    for metric, col in _COLUMN.items():
        st = mean_se(r[col] for r in rows)
        got = obj[metric]
        assert set(got) == {"mean", "se", "n"}
        assert got["n"] == st.n, metric
        assert got["mean"] == pytest.approx(st.mean), metric
        assert got["se"] == pytest.approx(st.se), metric
    assert 0.0 <= obj["win_rate"]["mean"] <= 1.0 and 0.0 <= obj["fov_time"]["mean"] <= 1.0
    both = [(r["t_panic"], r["t_rational"]) for r in rows if r["t_panic"] is not None and r["t_rational"] is not None]
    ratio = ratio_of_means([p for p, _ in both], [q for _, q in both])
    assert obj["panic_ratio"] == {"mean": pytest.approx(ratio.mean), "se": pytest.approx(ratio.se), "n": len(both)}
    assert obj["panic_ratio_median"] == pytest.approx(float(np.median([p / q for p, q in both])))
    assert obj["win_rate"]["n"] == 12 and obj["win_rate"]["mean"] > 0
    assert obj["guided_never_safe"]["n"] == round(obj["win_rate"]["mean"] * 12)


def test_evaluate_radius_all(tmp_path, capsys) -> None:
    out = tmp_path / "all.csv"
    argv = ["evaluate", "--policy", "none", "--env", "IV", "--radius", "ALL", "--episodes", "6", "--no-progress"]
    assert _run([*argv, "--json", "--records", str(out)]) == 0
    obj = json.loads(capsys.readouterr().out)
    assert obj["radius"] == "all" and obj["episodes"] == 6
    rows = read_records(out)
    assert {(r["radius"], r["pair_radius"], r["fire_radius"]) for r in rows} == {("all", "all", "all")}
    assert _run(argv) == 0
    assert "IV (all, all)" in capsys.readouterr().out
    assert _parser().parse_args(["evaluate", "--radius", "all"]).radius == RADIUS_ALL
    for bad in ("nan", "-1", "everything"):
        with pytest.raises(SystemExit):
            _parser().parse_args(["evaluate", "--radius", bad])


def test_simulate_accepts_radius_all(tmp_path, capsys) -> None:
    gif = tmp_path / "e.gif"
    argv = ["simulate", "--policy", "none", "--max-steps", "3", "--no-progress", "--out", str(gif)]
    assert cli.main([*argv, "--set", "pair_radius=all", "fire_radius=ALL"]) == 0 and gif.stat().st_size > 0
    assert cli.main([*argv, "--set", "pair_radius=everything"]) == 2
    assert "pair_radius" in capsys.readouterr().err


def test_sweep_positions_put_all_after_the_largest_radius() -> None:
    assert sweep_positions([0.0, 5.0, 10.0, RADIUS_ALL]).tolist() == [0.0, 5.0, 10.0, 12.0]
    assert sweep_positions([RADIUS_ALL], 3.0).tolist() == [0.0]


def test_evaluate_prints_a_table_row_and_refuses_bad_input(tmp_path, capsys, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert _run(["evaluate", "--policy", "none", "--env", "ii", "--episodes", "3", "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "Win rate (%)" in text and "II (5, 0)" in text and "0.00 ± 0.00" in text
    assert "panic ratio" in text and "casualties: rational" in text and "wrote" not in text
    assert os.listdir(tmp_path) == []  # no --records: no file
    with pytest.raises(UsageError, match="not one of scripted, random, none.*not found"):
        _run(["evaluate", "--policy", "nosuch.pt", "--episodes", "1"])
    with pytest.raises(UsageError, match=r"must end in \.csv"):
        _run(["evaluate", "--episodes", "1", "--records", "x.txt"])
    for bad in (["--env", "V"], ["--radius", "-1"], ["--episodes", "0"]):
        with pytest.raises(SystemExit):
            _parser().parse_args(["evaluate", *bad])


def test_reproduce_writes_every_artefact(tmp_path, capsys) -> None:
    out = tmp_path / "rep"
    assert _run(["reproduce", "--episodes", "4", "--out", str(out), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    for name in ARTEFACTS.values():
        path = out / name
        assert path.is_file() and path.stat().st_size > 0, name
        assert str(path) in printed
        if name.endswith(".png"):
            with Image.open(path) as im:
                im.verify()
            with Image.open(path) as im:
                assert im.format == "PNG" and im.width > 200 and im.height > 200
                assert len(np.unique(np.asarray(im.convert("L")))) > 10, "not a blank image"
    report = (out / ARTEFACTS["report"]).read_text()
    for name in ("q1", "scatter", "sweep"):
        assert f"]({ARTEFACTS[name]})" in report
    assert "Machine:" in report and "episode seeds 0..3" in report and "71.00 ± 4.54" in report
    table_md = (out / ARTEFACTS["table1_md"]).read_text().splitlines()
    assert [line.split("|")[1].strip() for line in table_md[2:]] == ["I (0, 0)", "II (5, 0)", "III (0, 5)", "IV (5, 5)"]
    with open(out / ARTEFACTS["table1_csv"], newline="") as f:
        table = list(csv.DictReader(f))
    assert [r["env"] for r in table] == ["I", "II", "III", "IV"] and {r["episodes"] for r in table} == {"4"}
    rows = read_records(out / ARTEFACTS["episodes"])
    cells = {(r["env"], r["radius"]) for r in rows}
    assert cells == {("I", 0.0), ("II", 5.0), ("III", 5.0), ("IV", "all")} | {("IV", float(r)) for r in range(11)}
    assert len(rows) == 4 * len(cells)
    summary = json.loads((out / ARTEFACTS["summary"]).read_text())
    assert summary["Env-IV r=5"]["episodes"] == 4 and summary["Env-IV r=all"]["radius"] == "all"
    iv5 = [r for r in rows if r["env"] == "IV" and r["radius"] == 5.0]
    assert summary["Env-IV r=5"]["win_rate"]["mean"] == pytest.approx(np.mean([r["intercepted"] for r in iv5]))
    s1 = summary["Env-I r=0"]
    for key in ("panic_ratio", "panic_never_safe", "rational_casualty", "panic_casualty", "rescue_casualty"):
        assert set(s1[key]) == {"mean", "se", "n"}
    assert "| panic ratio mean(T_panic) / mean(T_rational)" in report and "| median of the per-episode" in report
    for label in ("casualties, rational", "casualties, panic without", "casualties, panic with", "never safe while"):
        assert label in report, label
    assert "| all |" in report and ", 10, all;" in report
    assert sorted(os.listdir(tmp_path)) == ["rep"]  # the temporary folder moved into place, nothing left beside


def _full_disk_after(monkeypatch, good_writes: int) -> None:
    """Every write after the first ``good_writes`` fails half-way with OSError 28 (ENOSPC)."""
    real = tables.atomic_write
    done = [0]

    def write(path, fn, fsync=False):
        done[0] += 1
        if done[0] <= good_writes:
            return real(path, fn, fsync)

        def torn(f):
            f.write(b"half a file")
            raise OSError(errno.ENOSPC, "No space left on device")

        return real(path, torn, fsync)

    monkeypatch.setattr(tables, "atomic_write", write)


def _tree(folder) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def test_reproduce_out_is_replaced_whole_or_not_at_all(tmp_path, capsys, monkeypatch) -> None:
    """A full disk leaves no torn output and exits 2 naming the file; a rerun into an earlier run's
    folder replaces it whole; a folder holding other files is refused."""
    out = tmp_path / "rep"
    argv = ["reproduce", "--policy", "none", "--episodes", "2", "--out", str(out), "--no-progress"]
    # a full disk on a first run: no folder at all
    with monkeypatch.context() as m:
        _full_disk_after(m, 3)
        assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert f"fireevac: error: cannot write '{out / ARTEFACTS['scatter']}': No space left on device" in err
    assert "Traceback" not in err and os.listdir(tmp_path) == []
    assert cli.main(argv) == 0
    before = _tree(out)
    assert set(before) == set(ARTEFACTS.values())
    # a full disk on a rerun with other seeds: the earlier run stays whole
    with monkeypatch.context() as m:
        _full_disk_after(m, 6)
        assert cli.main([*argv, "--seed", "7"]) == 2
    assert f"cannot write '{out / ARTEFACTS['summary']}'" in capsys.readouterr().err
    assert _tree(out) == before and os.listdir(tmp_path) == ["rep"]
    # the rerun that succeeds replaces every file
    assert cli.main([*argv, "--seed", "7"]) == 0
    after = _tree(out)
    assert set(after) == set(before) and "episode seeds 7..8" in after["report.md"].decode()
    assert after["episodes.csv"] != before["episodes.csv"] and os.listdir(tmp_path) == ["rep"]
    # other files in the folder: refused before any work, nothing touched
    (out / "notes.txt").write_text("mine")
    assert cli.main(argv) == 2
    assert "holds files reproduce did not write (notes.txt)" in capsys.readouterr().err
    assert (out / "notes.txt").read_text() == "mine" and _tree(out)["episodes.csv"] == after["episodes.csv"]
    (tmp_path / "afile").write_text("x")
    assert cli.main([*argv[:-3], "--out", str(tmp_path / "afile"), "--no-progress"]) == 2
    assert f"output folder '{tmp_path / 'afile'}' exists and is not a folder" in capsys.readouterr().err


def test_evaluate_records_on_a_full_disk(tmp_path, capsys, monkeypatch) -> None:
    out = tmp_path / "rec.csv"
    out.write_text("previous")
    _full_disk_after(monkeypatch, 0)
    argv = ["evaluate", "--policy", "none", "--episodes", "2", "--no-progress", "--records", str(out)]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert f"fireevac: error: cannot write '{out}': No space left on device" in err and "Traceback" not in err
    assert out.read_text() == "previous" and os.listdir(tmp_path) == ["rec.csv"]
