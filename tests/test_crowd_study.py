"""``fireevac crowd-study`` and the crowd metrics of ``evaluate --json``: the files, their
contents, the refusals, and the one-evacuee equivalence."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from fireevac.cli import main
from fireevac.config import SimConfig
from fireevac.eval.crowd import CROWD_ARTEFACTS, CSV_COLUMNS, CrowdStudyConfig
from fireevac.eval.metrics import CROWD_METRICS, JSON_EXTRAS, STAT_METRICS, json_summary, mean_se
from fireevac.eval.runner import EvalConfig, evaluate_cell


def test_crowd_study_writes_its_table_and_figure(tmp_path, capsys):
    out = tmp_path / "study"
    argv = ["crowd-study", "--out", str(out), "--crowds", "1,3", "--llrs", "1,2", "--episodes", "2",
            "--batch-size", "2", "--no-progress"]  # fmt: skip
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert sorted(p.name for p in out.iterdir()) == sorted(CROWD_ARTEFACTS.values())
    with open(out / "crowd_study.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == list(CSV_COLUMNS)
    # per N: the no-rescuer baseline, then one HLR with 1 and 2 LLRs
    assert [(r["policy"], r["evacuees"], r["hlrs"], r["llrs"], r["team_size"]) for r in rows] == [
        ("none", "1", "0", "0", "0"), ("scripted", "1", "1", "1", "2"), ("scripted", "1", "1", "2", "3"),
        ("none", "3", "0", "0", "0"), ("scripted", "3", "1", "1", "2"), ("scripted", "3", "1", "2", "3"),
    ]  # fmt: skip
    for r in rows:
        assert r["episodes"] == "2"
        shares = [float(r[k]) for k in ("rescued_share", "safe_share", "casualty_share")]
        assert all(0.0 <= v <= 1.0 for v in shares)
        assert shares[1] + shares[2] <= 1.0 + 1e-12  # safe and dead are exclusive
        if r["policy"] == "none":
            assert shares[0] == 0.0  # nobody to intercept
        # with 3 evacuees a share is a multiple of 1/3 per episode: the mean of two is one of 1/6
        n = int(r["evacuees"])
        assert all(abs(v * 2 * n - round(v * 2 * n)) < 1e-9 for v in shares)
    md = (out / "crowd_study.md").read_text()
    policies = [line.split("|")[1].strip() for line in md.splitlines() if line.startswith("| ") and "---" not in line]
    assert policies == ["policy", "none", "scripted", "scripted", "none", "scripted", "scripted"]
    assert "1 HLR + 2 LLR" in md
    assert md in printed.replace("\r", "") or md.splitlines()[2] in printed
    assert (out / "crowd_study.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # an earlier study's folder is replaced whole
    assert main([*argv[:-1], "--episodes", "1", "--crowds", "1", "--llrs", "1", "--no-progress"]) == 0
    with open(out / "crowd_study.csv", newline="") as f:
        assert len(list(csv.DictReader(f))) == 2


def test_crowd_study_refuses_before_running(tmp_path, capsys):
    foreign = tmp_path / "taken"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    assert main(["crowd-study", "--out", str(foreign), "--episodes", "1", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("fireevac: error:") and "notes.txt" in err and "Traceback" not in err
    assert sorted(p.name for p in foreign.iterdir()) == ["notes.txt"]
    for bad in (["--crowds", "65"], ["--llrs", "16"], ["--trained", str(tmp_path / "missing.pt")]):
        assert main(["crowd-study", "--out", str(tmp_path / "x"), *bad, "--no-progress"]) == 2
        assert capsys.readouterr().err.startswith("fireevac: error:")
        assert not (tmp_path / "x").exists()
    assert main(["crowd-study", "--crowds", "0"]) == 2  # argparse's refusal
    assert "positive integers" in capsys.readouterr().err
    with pytest.raises(ValueError):
        CrowdStudyConfig(llr_counts=())


def test_one_evacuee_crowd_keys_equal_the_existing_ones():
    """N = 1: ``evaluate --json`` keeps every existing key and its value, and the crowd keys agree
    with them (rescued share = win rate, safe share = 1 - never safe, casualty share = rescue
    casualties, time to safety of evacuee 0 = the rescue condition's)."""
    cell = evaluate_cell("scripted", "I", 0, eval_config=EvalConfig(episodes=8, batch_size=8, seed=40))
    s, c = cell.summary, cell.crowd
    obj = json_summary(s, policy="scripted", env="I", radius=0.0, episodes=8, seed=40, crowd=c)
    assert list(obj)[: 5 + len(STAT_METRICS) + len(JSON_EXTRAS)] == [
        "policy", "env", "radius", "episodes", "seed", *STAT_METRICS, *JSON_EXTRAS]  # fmt: skip
    assert list(obj)[5 + len(STAT_METRICS) + len(JSON_EXTRAS) :] == [*CROWD_METRICS, "evacuees", "time_to_safety"]
    plain = json_summary(s, policy="scripted", env="I", radius=0.0, episodes=8, seed=40)
    assert {k: obj[k] for k in plain} == plain
    assert obj["rescued_share"] == obj["win_rate"]
    assert obj["casualty_share"] == obj["rescue_casualty"]
    assert obj["safe_share"]["mean"] == pytest.approx(1 - s["never_safe_rescue"] / 8)
    assert obj["evacuees"] == 1 and obj["time_to_safety"] == [obj["time_to_safety_rescue"]]


def test_crowd_metrics_over_episodes_for_many_evacuees():
    """N = 3 with two LLRs: one record per evacuee of each episode, and the crowd shares are the
    per-episode shares of its evacuees, averaged over episodes (n = episodes)."""
    base = SimConfig(rescuers=("hlr", "llr", "llr"), n_evacuees=3)
    cell = evaluate_cell("scripted", "I", 0, eval_config=EvalConfig(episodes=4, batch_size=4, seed=7), base=base)
    assert len(cell.records) == 12 and [r["seed"] for r in cell.records[:3]] == [7, 7, 7]
    per_episode = np.array([r["intercepted"] for r in cell.records]).reshape(4, 3).mean(1)
    assert cell.crowd["rescued_share"].n == 4
    assert cell.crowd["rescued_share"].mean == pytest.approx(per_episode.mean())
    casualty = np.array([r["fate_rescue"] == "casualty" for r in cell.records]).reshape(4, 3).mean(1)
    st = mean_se(casualty.tolist())
    assert (cell.crowd["casualty_share"].mean, cell.crowd["casualty_share"].se) == pytest.approx((st.mean, st.se))
    safe = np.array([r["fate_rescue"] == "safe" for r in cell.records]).reshape(4, 3)
    assert cell.crowd["safe_share"].mean == pytest.approx(safe.mean())
    assert len(cell.crowd["time_to_safety"]) == 3
    for e, st in enumerate(cell.crowd["time_to_safety"]):
        times = [r["t_rescue"] for r in cell.records[e::3] if r["t_rescue"] is not None]
        assert st.n == len(times) and (st.mean is None or st.mean == pytest.approx(np.mean(times)))
    obj = json.loads(json.dumps(json_summary(cell.summary, policy="scripted", env="I", radius=0.0, episodes=4,
                                             seed=7, crowd=cell.crowd)))  # fmt: skip
    assert obj["evacuees"] == 3 and set(obj["rescued_share"]) == {"mean", "se", "n"}
