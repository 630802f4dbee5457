"""Replays (``docs/replay.md``): recorded from the simulation itself, versioned, checked; the
``--record``/``--until-safe``/``--record-dir`` options and ``fireevac replay``.  The page itself is
driven in a real browser in ``tests/test_viewer.py``."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from fireevac import cli
from fireevac.cli import make_policy
from fireevac.config import SimConfig
from fireevac.core import evacuee
from fireevac.core.outcome import MODE_NAMES
from fireevac.core.sim import Sim
from fireevac.policies.base import RandomTeam
from fireevac.render import run_episode
from fireevac.render.replay import (
    REPLAY_VERSION,
    ReplayConfig,
    ReplayError,
    check_replay,
    load_replay,
    mask_runs,
    replay_json,
    runs_to_cells,
    write_replay,
)
from fireevac.render.viewer import ViewerConfig, render_html
from fireevac.rollout import rollout

LONG = {  # a 200-step episode of the scripted team on the default map (size check)
    "max_steps": 200,
    "pair_radius": 1e3,  # starts anywhere: seed 63 starts indoors, where no rescuer can reach or see it
    "fire__p_fire": 0.05,
    "evacuee__freeze_max": 1.0,  # ... and it freezes there
    "evacuee__freeze_panic": 0.0,
    "evacuee__freeze_exponent": 0.01,
}


def _episode(policy: str = "scripted", seed: int = 0, **config) -> tuple[Sim, dict]:
    sim = Sim(1, config=SimConfig.from_kwargs(**config))
    team = make_policy(policy, sim, 0)
    ep = run_episode(sim, team, seed, record=False, replay=True, replay_meta={"policy": policy})
    return sim, ep.replay


def _truth(policy: str, seed: int, **config) -> list[dict]:
    """The same episode stepped without a recorder: what the state holds after each step."""
    sim = Sim(1, config=SimConfig.from_kwargs(**config))
    team = make_policy(policy, sim, 0)
    sim.reset(seed)
    s = sim.state

    def snap() -> dict:
        return {
            "burning": s.burning[0].copy(), "seen": s.seen_fire[0].copy(), "fov": s.fov[0].copy(),
            "resc": s.resc_pos[0].copy(), "evac": s.evac_pos[0].copy(), "panic": s.panic[0].copy(),
            "mode": s.mode[0].copy(), "reward": float(s.reward[0]),
        }  # fmt: skip

    out = [snap()]
    rollout(sim, team, on_step=lambda step: out.append(snap()))
    return out


def _fire(frames: list[dict], k: int, on: str, off: str, n: int) -> np.ndarray:
    mask = np.zeros(n, dtype=bool)
    for f in frames[: k + 1]:
        mask[f[off]] = False
        mask[f[on]] = True
    return mask


@pytest.mark.parametrize("policy", ["scripted", "random"])
def test_replay_holds_what_the_simulation_did_step_by_step(policy):
    sim, rep = _episode(policy, seed=4)
    truth = _truth(policy, 4)
    frames = rep["frames"]
    assert check_replay(json.loads(replay_json(rep))) is not None
    assert len(frames) == len(truth) == rep["final"]["steps"] + 1
    n = sim.H * sim.W
    for k, (f, t) in enumerate(zip(frames, truth, strict=True)):
        assert f["t"] == k
        assert [r["pos"] for r in f["rescuers"]] == t["resc"].tolist()
        assert [e["pos"] for e in f["evacuees"]] == t["evac"].tolist()
        assert [e["mode"] for e in f["evacuees"]] == [MODE_NAMES[m] for m in t["mode"]]
        assert f["evacuees"][0]["panic"] == pytest.approx(t["panic"][0], abs=1e-4)
        np.testing.assert_array_equal(_fire(frames, k, "fire_on", "fire_off", n), t["burning"])
        np.testing.assert_array_equal(_fire(frames, k, "seen_on", "seen_off", n), t["seen"])
        for m, r in enumerate(f["rescuers"]):
            np.testing.assert_array_equal(runs_to_cells(r["fov"]), np.flatnonzero(t["fov"][m]))
        if k:
            assert f["reward"] == pytest.approx(t["reward"], abs=1e-4)
    assert frames[0]["reward"] is None
    assert frames[-1]["return"] == pytest.approx(sum(t["reward"] for t in truth[1:]), abs=1e-3)
    assert rep["version"] == REPLAY_VERSION and rep["map"]["rows"] == sim.city.to_text().splitlines()
    assert rep["terrain_table"]["access"][1] == list(SimConfig().terrain.access[1])
    assert rep["evacuees"][0]["safe_zone"] == sim.state.goal[0, 0].tolist()


def test_planned_paths_are_the_paths_the_step_follows():
    """``Sim.planned_paths`` runs the step's own target and A* rules: each rescuer ends the step
    ``speed`` cells along its planned path (while nobody is escorted)."""
    sim = Sim(4, config=SimConfig.from_kwargs(stop_on_capture=True))
    sim.reset(3)
    rng = np.random.default_rng(0)
    speed = [sim.config.hlr.speed, sim.config.llr.speed]
    checked = 0
    for _ in range(40):
        a = rng.uniform(sim.action_low, sim.action_high, size=(4, sim.action_size))
        plans = [sim.planned_paths(a, b) for b in range(4)]
        running = ~sim.state.done.copy()
        before = sim.state.resc_pos.copy()
        sim.step(a, auto_reset=False)
        for b in np.flatnonzero(running):
            paths, aims = plans[b]
            for m in range(sim.M):
                p = paths[m]
                expect = p[min(speed[m], len(p)) - 1] if len(p) else before[b, m]
                np.testing.assert_array_equal(sim.state.resc_pos[b, m], expect)
                assert ((aims[m] >= 0) & (aims[m] < (sim.H, sim.W))).all()
                checked += 1
        if sim.state.done.all():
            break
    assert checked > 40


def test_recorded_panic_factors_are_the_inputs_of_the_cores_panic_update():
    sim = Sim(1)
    sim.reset(9)
    rng = np.random.default_rng(2)
    updated = 0
    while not sim.state.done[0]:
        before = sim.state.panic[0, 0]
        sim.step(rng.uniform(sim.action_low, sim.action_high, size=(1, sim.action_size)), auto_reset=False)
        f = sim.state.panic_factors[0, 0]
        if np.isfinite(f).all():
            assert sim.state.panic[0, 0] == evacuee.panic_update(before, *f)
            updated += 1
        else:  # no update: the evacuee was guided, intercepted by this step's moves, safe or dead
            assert MODE_NAMES[sim.state.mode[0, 0]] != "self"
    assert updated > 3


def test_policy_extras_belief_goals_and_value():
    _, rep = _episode("scripted", seed=1)
    assert rep["policy_extras"] == ["belief", "hlr_goal", "llr_goal", "llr_mode", "particles"]
    for f in rep["frames"][:-1]:
        b = f["policy"]["belief"]
        assert b["levels"] == ReplayConfig().belief_levels
        assert len(b["cells"]) == len(b["mass"]) > 0 and abs(sum(b["mass"]) - b["levels"]) <= len(b["cells"])
        assert f["policy"]["llr_mode"] in ("search", "chase", "strike")
    assert rep["frames"][-1]["policy"] is None  # nothing acts on the final state
    _, rep = _episode("trained", seed=1)
    assert rep["policy_extras"] == ["value"]
    values = [f["policy"]["value"] for f in rep["frames"][:-1]]
    assert all(isinstance(v, float) and math.isfinite(v) for v in values) and len(set(values)) > 1


def test_the_final_frame_has_no_plan_and_every_other_has_one():
    _, rep = _episode("random", seed=2)
    for f in rep["frames"][:-1]:
        assert all(isinstance(r["path"], list) for r in f["rescuers"])
    assert all(r["path"] is None and r["target"] is None for r in rep["frames"][-1]["rescuers"])


def test_any_team_and_several_evacuees_are_recorded():
    cfg = {"n_evacuees": 3, "rescuers": ("hlr", "llr", "llr"), "max_steps": 15}
    sim = Sim(1, config=SimConfig.from_kwargs(**cfg))
    rep = run_episode(sim, RandomTeam(sim, 1), 5, record=False, replay=True).replay
    check_replay(rep)
    assert [r["kind"] for r in rep["rescuers"]] == ["hlr", "llr", "llr"] and len(rep["evacuees"]) == 3
    assert all(len(f["evacuees"]) == 3 and len(f["rescuers"]) == 3 for f in rep["frames"])
    sim = Sim(1, config=SimConfig.from_kwargs(rescuers=(), max_steps=10))
    rep = run_episode(sim, make_policy("none", sim, 0), 5, record=False, replay=True).replay
    assert rep["rescuers"] == [] and check_replay(rep)


def test_mask_runs_round_trip():
    rng = np.random.default_rng(0)
    for p in (0.0, 0.1, 0.5, 1.0):
        m = rng.random(97) < p
        runs = mask_runs(m)
        np.testing.assert_array_equal(runs_to_cells(runs), np.flatnonzero(m))
    assert mask_runs(np.array([0, 1, 1, 0, 1], bool)) == [1, 2, 4, 1]


def test_a_200_step_replay_on_the_default_map_is_under_2_mb_of_html():
    sim, rep = _episode("scripted", seed=63, **LONG)
    assert len(rep["frames"]) == 201 and sim.city.name == "default"
    assert rep["frames"][-1]["policy"] is None and rep["frames"][-2]["policy"]["belief"]["cells"]
    assert len(render_html(rep).encode("utf-8")) < 2_000_000


def test_check_replay_refuses_what_it_cannot_read(tmp_path):
    _, rep = _episode("random", seed=0, max_steps=5)
    path = write_replay(rep, tmp_path / "ok.json")
    assert load_replay(path)["frames"] == json.loads(path.read_text())["frames"]
    bad = {
        "a list": ([1, 2], "not a fireevac replay"),
        "another format": ({**rep, "format": "x"}, "not a fireevac replay"),
        "a newer version": ({**rep, "version": REPLAY_VERSION + 1}, "newer than this fireevac reads"),
        "no frames": ({**rep, "frames": []}, "no frames"),
        "short rows": ({**rep, "map": {**rep["map"], "rows": rep["map"]["rows"][1:]}}, "rows of"),
        "a frame short of rescuers": (
            {**rep, "frames": [{**rep["frames"][0], "rescuers": []}]}, "does not list its 2 rescuers"),
    }  # fmt: skip
    for name, (data, needle) in bad.items():
        with pytest.raises(ReplayError, match=needle):
            check_replay(data)
        p = tmp_path / f"{name}.json"
        p.write_text(json.dumps(data))
        with pytest.raises(ReplayError, match=needle):
            load_replay(p)
    (tmp_path / "broken.json").write_text('{"format": "fireevac-replay", ')
    with pytest.raises(ReplayError, match="invalid JSON at line 1"):
        load_replay(tmp_path / "broken.json")


def test_a_field_this_version_does_not_read_is_kept_if_json_can_carry_it():
    """Fields outside the schema are allowed (a later version's), but not a NaN or an infinity in them,
    which the page's strict JSON could not be given."""
    from fireevac.render.replay import replay_json

    _, rep = _episode("random", seed=0, max_steps=5)
    later = {**rep, "notes": {"by": "a later fireevac", "scores": [1.5, 2]}}
    assert json.loads(replay_json(check_replay(later)))["notes"]["scores"] == [1.5, 2]
    for bad in (float("inf"), float("nan"), [0.0, {"deep": -float("inf")}]):
        with pytest.raises(ReplayError, match="not a finite number"):
            check_replay({**rep, "": bad})
    frame = {**rep["frames"][0], "extra": float("nan")}
    with pytest.raises(ReplayError, match=r"frames\[0\]\.extra = nan is not a finite number"):
        check_replay({**rep, "frames": [frame]})


def test_replay_and_viewer_configs_refuse_bad_values():
    with pytest.raises(ValueError, match="belief_levels"):
        ReplayConfig(belief_levels=0)
    with pytest.raises(ValueError, match="one of the speeds"):
        ViewerConfig(fps=3.0)
    with pytest.raises(ValueError, match="min_cell_px"):
        ViewerConfig(min_cell_px=30)


# ----------------------------------------------------------------------------
# command line
# ----------------------------------------------------------------------------
def test_simulate_record_and_until_safe(tmp_path, capsys):
    """Seed 0: the scripted team intercepts.  Without --until-safe the episode (GIF and replay)
    stops at the capture; with it, the evacuee is guided on to its safe zone, and the GIF shows
    the same steps as the replay."""
    from PIL import Image

    runs = {}
    for until in (False, True):
        rec, gif = tmp_path / f"ep{until}.json", tmp_path / f"ep{until}.gif"
        argv = ["simulate", "--policy", "scripted", "--seed", "0", "--out", str(gif), "--record", str(rec)]
        assert cli.main(argv + (["--until-safe"] if until else [])) == 0
        out = capsys.readouterr().out
        assert f"wrote {rec} (replay of " in out
        runs[until] = json.loads(rec.read_text())
        with Image.open(gif) as im:
            assert im.n_frames <= len(runs[until]["frames"])  # Pillow merges identical frames
        assert ("then guided to the safe zone" in out) == until
    short, full = runs[False], runs[True]
    cap = short["final"]["capture_step"][0]
    assert cap > 0 and short["final"]["steps"] == cap and short["episode"]["until_safe"] is False
    assert full["episode"] == {"seed": 0, "command": "simulate", "policy": "scripted", "until_safe": True}
    assert full["config"]["stop_on_capture"] is False and full["config"]["max_steps"] == 200
    assert full["config"]["obs_time_horizon"] == 100
    modes = [f["evacuees"][0]["mode"] for f in full["frames"]]
    assert modes[cap] == "guided" and modes[-1] == "safe" and len(modes) > cap + 1
    assert full["frames"][:cap] == short["frames"][:cap]  # the same episode up to the capture
    assert full["frames"][cap]["evacuees"] == short["frames"][cap]["evacuees"]
    assert short["frames"][cap]["outcome"] == "intercepted" and full["frames"][cap]["outcome"] == "running"


def test_evaluate_record_dir_records_the_episodes_it_evaluates(tmp_path, capsys):
    d = tmp_path / "replays"
    argv = ["evaluate", "--policy", "scripted", "--episodes", "2", "--no-progress", "--record-dir", str(d)]
    assert cli.main([*argv, "--record-seeds", "0,1"]) == 0
    out = capsys.readouterr().out
    assert sorted(p.name for p in d.iterdir()) == ["episode-0.json", "episode-1.json"]
    assert f"wrote {d / 'episode-1.json'} (replay of" in out
    rep = load_replay(d / "episode-0.json")
    assert rep["episode"]["env"] == "I" and rep["episode"]["condition"] == "rescue"
    sim_rec = tmp_path / "sim.json"
    assert cli.main(["simulate", "--policy", "scripted", "--seed", "0", "--until-safe", "--record", str(sim_rec),
                     "--out", str(tmp_path / "sim.gif")]) == 0  # fmt: skip
    assert json.loads(sim_rec.read_text())["frames"] == rep["frames"]  # the evaluated episode itself
    capsys.readouterr()
    assert cli.main([*argv, "--record-seeds", "7"]) == 2
    assert "--record-seeds 7 is not among the seeds evaluated (0..1)" in capsys.readouterr().err
    assert cli.main(["evaluate", "--policy", "scripted", "--record-seeds", "0"]) == 2
    assert "--record-seeds needs --record-dir" in capsys.readouterr().err
    (tmp_path / "file").write_text("x")
    assert cli.main([*argv[:-1], str(tmp_path / "file")]) == 2
    assert "is not a directory" in capsys.readouterr().err


def test_replay_command_writes_one_self_contained_page(tmp_path, capsys):
    _, rep = _episode("scripted", seed=0)
    src = write_replay(rep, tmp_path / "episode.json")
    assert cli.main(["replay", str(src)]) == 0
    page = tmp_path / "episode.html"
    assert f"wrote {page} (" in capsys.readouterr().out
    text = page.read_text()
    assert "http://" not in text and "https://" not in text  # nothing to fetch
    assert "<script src" not in text and '<link rel="stylesheet"' not in text
    embedded = text.split('<script type="application/json" id="replay-data">')[1].split("</script>")[0]
    assert json.loads(embedded) == rep
    assert cli.main(["replay", str(src), "--out", str(tmp_path / "x.htm")]) == 2
    assert "must end in .html" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("content", "needle"),
    [
        ("{not json", "invalid JSON"),
        ('{"format": "fireevac-replay", "version": 99}', "version 99 is newer"),
        ('{"format": "something else"}', "not a fireevac replay"),
    ],
)
def test_replay_command_refuses_a_bad_replay(tmp_path, capsys, content, needle):
    src = tmp_path / "bad.json"
    src.write_text(content)
    assert cli.main(["replay", str(src)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("fireevac: error: ") and needle in err and "Traceback" not in err
    assert not (tmp_path / "bad.html").exists()
    assert cli.main(["replay", str(tmp_path / "missing.json")]) == 2
    assert "no such replay file" in capsys.readouterr().err


def test_embedded_text_cannot_close_the_script_element():
    page = render_html('{"x": "</script><script>alert(1)</script>"}')
    body = page.split('id="replay-data">')[1]
    assert body.index("</script>") > body.index("\\u003c/script>")


def test_replay_command_names_a_folder_as_one(tmp_path, capsys):
    assert cli.main(["replay", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("fireevac: error: ") and "is a folder, not a replay file" in err, err
