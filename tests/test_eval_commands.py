"""``fireevac evaluate`` and ``fireevac reproduce`` (issue 3, points 4, 5 and 7)."""

from __future__ import annotations

import argparse
import csv
import json

import numpy as np
import pytest
from PIL import Image

from fireevac.cli import UsageError
from fireevac.eval import commands
from fireevac.eval.metrics import STAT_METRICS, mean_se
from fireevac.eval.reproduce import ARTEFACTS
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
    "percent_improvement": "percent_improvement",
    "casualty_rate": "casualty_rescue",
    "hazard_time": "hazard_rescue",
}


def test_evaluate_json_matches_the_records(tmp_path, capsys) -> None:
    out = tmp_path / "rec.csv"
    argv = ["evaluate", "--policy", "scripted", "--env", "IV", "--radius", "3", "--episodes", "12", "--seed", "5"]
    assert _run([*argv, "--json", "--no-progress", "--records", str(out)]) == 0
    obj = json.loads(capsys.readouterr().out)
    assert list(obj) == ["policy", "env", "radius", "episodes", "seed", *STAT_METRICS, "panic_ratio_median"]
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
    ratios = [r["panic_ratio"] for r in rows if r["panic_ratio"] is not None]
    assert obj["panic_ratio_median"] == pytest.approx(float(np.median(ratios)))
    assert obj["win_rate"]["n"] == 12 and obj["win_rate"]["mean"] > 0


def test_evaluate_prints_a_table_row_and_refuses_bad_input(tmp_path, capsys, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert _run(["evaluate", "--policy", "none", "--env", "ii", "--episodes", "3", "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "Win rate (%)" in text and "II (5, 0)" in text and "0.00 ± 0.00" in text
    written = tmp_path / "evaluate_none_envII_r5_seed0.csv"
    assert len(read_records(written)) == 3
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
    assert cells == {("I", 0.0), ("II", 5.0), ("III", 5.0)} | {("IV", float(r)) for r in range(11)}
    assert len(rows) == 4 * len(cells)
    summary = json.loads((out / ARTEFACTS["summary"]).read_text())
    assert summary["Env-IV r=5"]["episodes"] == 4
    iv5 = [r for r in rows if r["env"] == "IV" and r["radius"] == 5.0]
    assert summary["Env-IV r=5"]["win_rate"]["mean"] == pytest.approx(np.mean([r["intercepted"] for r in iv5]))
