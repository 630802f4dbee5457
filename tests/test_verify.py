"""fireevac verify: the quick suite passes and writes its report; every criterion can fail; the helpers."""

from __future__ import annotations

import contextlib
import copy
import io
import json

import numpy as np
import pytest
from user_error import assert_user_error

from fireevac.cli import main
from fireevac.verify import NOT_APPLICABLE, TESTS
from fireevac.verify.cases import illegal_moves, route_steps
from fireevac.verify.episodes import Trace, shipped, transformed
from fireevac.verify.registry import VerifyTest, register
from fireevac.verify.report import FIGURES, OUT_FILES
from fireevac.world.scenario import access_mask, validate_scenario
from fireevac.world.terrain import EVACUEE, TerrainTable

FIELDS = ("id", "standard", "criterion", "measured", "passed")


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    """``fireevac verify --quick --out DIR`` run once: (exit status, printed text, DIR)."""
    out = tmp_path_factory.mktemp("verify") / "report"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["verify", "--quick", "--out", str(out), "--no-progress"])
    return rc, buf.getvalue(), out


def test_the_quick_suite_passes_and_writes_its_report(quick_run):
    rc, printed, out = quick_run
    results = json.loads((out / "results.json").read_text())
    failed = [r["id"] for r in results["tests"] if not r["passed"]]
    assert failed == [], printed
    assert rc == 0
    assert [r["id"] for r in results["tests"]] == [t.id for t in TESTS]
    for row in results["tests"]:
        assert set(FIELDS) <= set(row), row["id"]
        assert isinstance(row["measured"], dict) and row["measured"]
    assert results["quick"] is True and results["passed"] is True
    assert len(results["not_applicable"]) == len(NOT_APPLICABLE) > 0
    report = (out / "report.md").read_text()
    for t in TESTS:
        assert f"| {t.id} |" in report
    assert "## Not applicable" in report and "cell capacity" in report
    for name in FIGURES:
        assert (out / name).stat().st_size > 0 and f"]({name})" in report
    assert f"{len(TESTS)} of {len(TESTS)} tests passed" in printed


# each test's measurement, broken the way its criterion must catch
BREAK = {
    "RiMEA-1": lambda m: m["rational"]["time"].update(mean=m["route_cells"] + 1),
    "RiMEA-6": lambda m: m["panic"].update(illegal_moves=1),
    "RiMEA-15": lambda m: m["rational"]["steps_beyond_route"].update(mean=0.5),
    "RiMEA-10": lambda m: m["panic"].update(nearest_share=0.99),
    "NIST-4.1": lambda m: m["rational"].update(rerouted_share=0.98),
    "NIST-4.1-lost": lambda m: m["panic"].update(furthest_col=21),
    "ISO-5.4-casualty": lambda m: m["panic"].update(death_cell_in_hazard_zone_before_share=0.97),
    "ISO-5.4-avoid": lambda m: m["rational"].update(moves_into_burning=1),
    "NIST-3.2": lambda m: m.update(reduction=0.1),
    "RiMEA-12": lambda m: m["panic"]["16"].update(peak_flow=2),
    "NIST-5.2": lambda m: m["rational"]["1"].update(peak_flow=m["door_width"] + 1),
    "RiMEA-9": lambda m: m["panic"]["1"]["evacuation_time"].update(mean=m["panic"]["2"]["evacuation_time"]["mean"]),
    "RiMEA-8": lambda m: m["parameters"]["freeze_max"]["at_high"].update(
        panic_ratio=m["parameters"]["freeze_max"]["at_low"]["panic_ratio"] - 0.01
    ),
    "DET-1": lambda m: m["same_seeds_identical"].update(burning=False),
    "INV-1": lambda m: m["mirrored"].update(z_casualty=3.5),
}


@pytest.mark.parametrize("test", TESTS, ids=[t.id for t in TESTS])
def test_every_criterion_fails_on_a_broken_measurement(test: VerifyTest, quick_run):
    measured = next(r for r in json.loads((quick_run[2] / "results.json").read_text())["tests"] if r["id"] == test.id)
    measured = measured["measured"]
    assert test.id in BREAK, f"add a broken measurement of {test.id} to BREAK"
    assert test.judge(copy.deepcopy(measured))
    broken = copy.deepcopy(measured)
    BREAK[test.id](broken)
    assert not test.judge(broken)


def test_the_same_id_is_not_registered_twice():
    with pytest.raises(ValueError, match="registered twice"):
        register(TESTS[0])


def test_a_failing_test_exits_with_status_1(capsys, tmp_path):
    never = VerifyTest("X-1", "nowhere", "a test that fails", "nothing", "never", lambda ctx: {"x": 1}, lambda m: False)
    saved = TESTS[:]
    TESTS[:] = [never]
    try:
        rc = main(["verify", "--out", str(tmp_path / "r"), "--no-progress"])
    finally:
        TESTS[:] = saved
    assert rc == 1
    assert "FAIL  X-1" in capsys.readouterr().out
    row = json.loads((tmp_path / "r" / "results.json").read_text())["tests"][0]
    assert row["passed"] is False and "**FAIL**" in (tmp_path / "r" / "report.md").read_text()


def test_verify_refuses_an_unknown_test_and_a_foreign_folder_before_running(tmp_path, capsys):
    assert main(["verify", "--only", "RiMEA-99", "--no-progress"]) == 2
    assert_user_error(2, capsys.readouterr().err, "RiMEA-99", "RiMEA-1")
    foreign = tmp_path / "f"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    assert main(["verify", "--out", str(foreign), "--no-progress"]) == 2
    assert_user_error(2, capsys.readouterr().err, "notes.txt")
    assert set(OUT_FILES) >= {"results.json", "report.md"}


def test_route_steps_counts_moves_without_cutting_corners():
    passable = np.array([[1, 1, 1], [1, 0, 1], [1, 1, 1]], bool)
    d = route_steps(passable, (0, 0))
    assert d[0, 2] == 2 and d[2, 0] == 2 and d[2, 2] == 4 and d[1, 1] == -1


def test_illegal_moves_sees_a_wall_a_jump_and_a_cut_corner():
    passable = np.array([[1, 1, 1], [1, 0, 1], [1, 1, 1]], bool)

    def trace(*cells):
        pos = np.array(cells, np.int64).reshape(1, len(cells), 1, 2)
        z = np.zeros(pos.shape[:3])
        return Trace(np.zeros(1), pos, z.astype(np.int8), z, np.zeros(pos.shape), np.zeros((1, len(cells), 9), bool),
                     np.zeros((1, 1, 2), np.int64), z[:, 0], z[:, 0], np.zeros(1), 3, 3)  # fmt: skip

    assert illegal_moves(trace((0, 0), (0, 1), (0, 2)), passable) == 0
    assert illegal_moves(trace((0, 1), (1, 1)), passable) == 1  # onto the wall
    assert illegal_moves(trace((0, 0), (0, 2)), passable) == 1  # two cells at once
    assert illegal_moves(trace((0, 1), (1, 2)), passable) == 1  # past the wall's corner


@pytest.mark.parametrize("kw", [{"pad": (8, 8), "shift": (8, 8)}, {"pad": (8, 8), "shift": (4, 4), "mirror": True}])
def test_a_moved_city_is_the_same_city(kw):
    city, scn = shipped("default")
    moved, mscn = transformed(city, scn, **kw)
    validate_scenario(mscn, moved)
    r, c = kw["shift"]
    inner = moved.terrain[r : r + city.shape[0], c : c + city.shape[1]]
    assert np.array_equal(inner[:, ::-1] if kw.get("mirror") else inner, city.terrain)
    acc = access_mask(moved, TerrainTable(), EVACUEE)
    assert acc.sum() == access_mask(city, TerrainTable(), EVACUEE).sum()
    assert len(mscn.pairs) == len(scn.pairs)


@pytest.mark.slow
def test_the_full_suite_passes(tmp_path, capsys):
    assert main(["verify", "--out", str(tmp_path / "full"), "--no-progress"]) == 0, capsys.readouterr().out
    results = json.loads((tmp_path / "full" / "results.json").read_text())
    assert results["quick"] is False and all(r["passed"] for r in results["tests"])
