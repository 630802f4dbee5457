"""The shipped generalist (src/fireevac/data/policies/generalist.md): one network for every map, team and
crowd, as good in the rows of its generalist study as its record says."""

from __future__ import annotations

import re

import pytest

from fireevac.eval import EvalConfig, evaluate_cell
from fireevac.eval.generalist_study import STUDY_ROWS, sim_config_of
from fireevac.train.checkpoint import load_checkpoint
from fireevac.train.policy import shipped_policy_path

RECORD = shipped_policy_path("generalist").with_suffix(".md")


def recorded(row: str) -> tuple[float, float]:
    """The generalist's mean and se (shares) in ``row`` of the record's study table."""
    lines = [ln for ln in RECORD.read_text().splitlines() if ln.startswith("|")]
    header = [c.strip() for c in lines[0].strip("|").split("|")]
    column = header.index("generalist")
    for ln in lines[2:]:
        cells = [c.strip() for c in ln.strip("|").split("|")]
        if cells[0] == row:
            mean, se = re.fullmatch(r"([\d.]+) ± ([\d.]+)", cells[column]).groups()
            return float(mean) / 100, float(se) / 100
    raise AssertionError(f"no row {row!r} in {RECORD}")


@pytest.fixture(scope="module")
def shipped() -> dict:
    return load_checkpoint(shipped_policy_path("generalist"))


def test_the_shipped_generalist_is_the_size_free_network_and_its_record_states_frames_and_time(shipped):
    assert shipped["config"]["model"]["architecture"] == "generalist"
    assert "optimizer" not in shipped  # exported: the policy only
    text = RECORD.read_text()
    frames = int(shipped.get("imitation", {}).get("frames", 0)) + int(shipped["frames"])
    assert frames > 0 and f"{frames:,} total" in text  # the record states the frames of the file it describes
    assert "wall-clock" in text.lower()
    worlds = shipped["config"]["worlds"]
    assert len({w.get("map", "default") for w in worlds}) >= 5  # trained over a distribution of maps
    assert all(not str(w.get("map", "")).startswith("/") for w in worlds)  # the record's maps, not a machine's


@pytest.mark.parametrize("name", ["env-I", "city28", "crowd4"])
def test_the_shipped_generalist_scores_what_its_record_says(name):
    """The study's protocol (200 episodes, seeds 0..199, deterministic): the recorded share within two
    standard errors (the same machine gives it exactly; another one's floating point may flip an episode)."""
    row = next(r for r in STUDY_ROWS if r.name == name)
    ec = EvalConfig(episodes=200, seed=0, batch_size=100)
    cell = evaluate_cell("generalist", row.env, row.radius, eval_config=ec, base=sim_config_of(row), map=row.world(),
                         conditions=("rescue",))  # fmt: skip
    got = cell.crowd["rescued_share"].mean
    mean, se = recorded(name)
    assert abs(got - mean) <= max(2 * se, 0.03), f"{name}: {got:.3f} against the record's {mean:.3f} ± {se:.3f}"
