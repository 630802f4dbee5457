"""Imperfect sensing and communication in the core (spec section 9): the perfect world is today's,
every degradation does what the spec says, and a degraded run shares the perfect run's world."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test
from same_world import assert_same_world
from user_error import assert_user_error

from fireevac.cli import main
from fireevac.config import SimConfig
from fireevac.core.layout import EVACUEE_FIELDS
from fireevac.core.sim import Sim
from fireevac.envs import JointEnv, parallel_env
from fireevac.policies.base import DecentralizedTeam
from fireevac.policies.registry import make_policy
from fireevac.rollout import rollout

PERFECT = {
    "sensing__p_detect": 1.0, "sensing__smoke_factor": 1.0, "sensing__smoke_radius": 1.0,
    "sensing__p_false_alarm": 0.0, "sensing__position_noise": 0.0, "comms__p_good_bad": 0.0,
    "comms__p_bad_good": 1.0, "comms__loss_good": 0.0, "comms__loss_bad": 1.0, "comms__delay": 0,
    "comms__execution": "centralized",
}  # fmt: skip
LOSSLESS = {"comms__p_good_bad": 0.5, "comms__p_bad_good": 0.5, "comms__loss_bad": 0.0}
"""Links that switch state but never lose a message: the per-rescuer views are built, and must equal."""


def _sim(B: int = 16, **kw) -> Sim:
    return Sim(B, config=SimConfig.from_kwargs(**kw))


def _run(sim: Sim, steps: int, seed: int = 3, action_seed: int = 0, record=None) -> list[dict[str, np.ndarray]]:
    """Step ``sim`` with random actions of its own generator; the observation and truth of each step."""
    rng = np.random.default_rng(action_seed)
    sim.reset(seed)
    out = []
    for _ in range(steps):
        a = rng.uniform(sim.action_low, sim.action_high, size=(sim.num_envs, len(sim.action_low)))
        sim.step(a, auto_reset=False)
        snap = {
            "vector": sim.obs_vector.copy(), "grid": sim.obs_grid.copy(), "evac_pos": sim.state.evac_pos.copy(),
            "burning": sim.state.burning.copy(), "in_view": sim.state.in_view.copy(),
            "resc_pos": sim.state.resc_pos.copy(), "done": sim.state.done.copy(),
        }  # fmt: skip
        if record is not None:
            snap.update(record(sim))
        out.append(snap)
    return out


def _live(run: list[dict[str, np.ndarray]]) -> np.ndarray:
    """``(T, B)``: whether each env was still running at each step (frozen afterwards)."""
    done = np.array([r["done"] for r in run])
    return np.concatenate([np.ones_like(done[:1]), ~done[:-1]])


def _same(a: list[dict[str, np.ndarray]], b: list[dict[str, np.ndarray]], keys=None) -> None:
    for x, y in zip(a, b, strict=True):
        for k in keys or x:
            np.testing.assert_array_equal(x[k], y[k], err_msg=k)


def test_explicit_perfect_values_run_as_the_defaults() -> None:
    default, explicit = _sim(), _sim(**PERFECT)
    assert explicit.channel is None
    _same(_run(default, 40), _run(explicit, 40))


def test_lossless_links_give_every_rescuer_the_shared_observation() -> None:
    """With links that deliver everything on time, every view is today's observation and the run is today's."""
    sim = _sim(rescuers=("hlr", "llr", "llr"), n_evacuees=2, **LOSSLESS)
    assert sim.channel is not None

    def views(s: Sim) -> dict[str, np.ndarray]:
        return {"views_v": s.channel.view_vector.copy(), "views_g": s.channel.view_grid.copy()}

    got = _run(sim, 40, record=views)
    want = _run(_sim(rescuers=("hlr", "llr", "llr"), n_evacuees=2), 40)
    _same(got, want, keys=("vector", "grid", "evac_pos", "burning", "resc_pos"))
    for g in got:
        for m in range(3):
            np.testing.assert_array_equal(g["views_v"][:, m], g["vector"])
            np.testing.assert_array_equal(g["views_g"][:, m], g["grid"])


def test_degraded_run_shares_fire_evacuees_and_scenario_with_the_perfect_run() -> None:
    """Rescuers that stay put (r = 0): nothing the team does differs, so the world must not."""
    field = {"sensing__p_detect": 0.5, "sensing__p_false_alarm": 0.2, "sensing__position_noise": 1.0,
             "comms__p_good_bad": 0.3, "comms__p_bad_good": 0.3, "comms__delay": 2}  # fmt: skip
    assert_same_world([{}, field])


def _solo_reports(steps: int = 100, B: int = 128, **kw) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A lone HLR (its view is its own reports): per env and step the true in-view flag, the reported
    flag, the reported and the true evacuee cells."""
    sim = _sim(B, rescuers=("hlr",), hlr__fov_radius=8, **kw)
    L = sim.layout.obs
    H, W = sim.city.shape
    e = L.evacuee_block.start
    vis = EVACUEE_FIELDS.index("visible")

    def grab(s: Sim) -> dict[str, np.ndarray]:
        v = s.obs_vector
        return {"reported": v[:, e + vis] > 0, "rc": np.rint(v[:, e + 1 : e + 3] * [H - 1, W - 1]).astype(int)}

    run = _run(sim, steps, seed=5, record=grab)
    live = _live(run)  # steps after an episode ended hold its frozen last observation
    truth = np.array([r["in_view"][:, 0] for r in run])[live]
    reported = np.array([r["reported"] for r in run])[live]
    rc = np.array([r["rc"] for r in run])[live]
    pos = np.array([r["evac_pos"][:, 0] for r in run])[live]
    return truth, reported, rc, pos


def test_missed_detections_at_about_one_minus_p_detect() -> None:
    truth, reported, rc, pos = _solo_reports(sensing__p_detect=0.6)
    assert truth.sum() > 500
    rate = reported[truth].mean()
    assert 0.55 < rate < 0.65, rate
    np.testing.assert_array_equal(rc[truth & reported], pos[truth & reported])  # no noise: the true cell
    assert not reported[~truth].any()  # no false alarms


def test_perfect_detection_reports_every_evacuee_in_view() -> None:
    truth, reported, _, _ = _solo_reports(comms__p_good_bad=0.5, comms__loss_bad=0.0)
    np.testing.assert_array_equal(truth, reported)


def test_false_alarms_appear_at_about_their_rate_where_no_evacuee_is() -> None:
    truth, reported, rc, pos = _solo_reports(sensing__p_false_alarm=0.2)
    assert (~truth).sum() > 1000
    rate = reported[~truth].mean()
    assert 0.16 < rate < 0.24, rate  # a field of view with no free viewable cell draws none
    false = ~truth & reported
    assert (rc[false] != pos[false]).any(axis=1).all()  # never at the evacuee's cell


def test_position_noise_spreads_reports_by_about_its_standard_deviation() -> None:
    truth, reported, rc, pos = _solo_reports(sensing__position_noise=1.0)
    err = (rc - pos)[truth]
    assert len(err) > 500
    rms = np.sqrt((err.astype(float) ** 2).mean())
    assert 0.7 < rms < 1.4, rms  # rounding and moving to a cell an evacuee may occupy blur it
    assert (err != 0).any(axis=1).mean() > 0.4


def test_gilbert_elliott_loss_matches_its_stationary_mean_and_comes_in_bursts() -> None:
    kw = {"comms__p_good_bad": 0.1, "comms__p_bad_good": 0.4, "comms__loss_bad": 1.0, "max_steps": 200}
    sim = _sim(64, **kw)
    assert sim.config.comms.mean_loss == pytest.approx(0.2)
    run = _run(sim, 200, record=lambda s: {"ok": s.channel.last_ok[:, 0, 1].copy()})
    ok = np.array([r["ok"] for r in run])  # (T, B): the HLR's message to the LLR
    live = _live(run)
    lost = ~ok[live]
    assert 0.17 < lost.mean() < 0.23, lost.mean()
    # bursts: a lost message is followed by another with probability 1 - p_bad_good = 0.6, not 0.2
    both = live[1:] & live[:-1]
    follow = (~ok[1:] & ~ok[:-1] & both).sum() / (~ok[:-1] & both).sum()
    assert 0.5 < follow < 0.7, follow
    stats = sim.channel_stats()
    assert 0.77 < np.nanmean(stats["delivery_rate"]) < 0.83


def test_delay_shifts_teammate_data_by_that_many_steps() -> None:
    k = 2

    def views(s: Sim) -> dict[str, np.ndarray]:
        return {"views_v": s.channel.view_vector.copy(), "age": s.channel.view_age.copy(), "t": s.state.t.copy()}

    sim = _sim(8, comms__delay=k, max_steps=30)
    run = _run(sim, 30, record=views)
    blk = sim.layout.obs.rescuer_block
    llr = slice(blk.start + 4, blk.start + 8)
    for t in range(k + 1, 30):
        running = run[t]["t"] == t + 1  # not ended yet
        got = run[t]["views_v"][running, 0, llr]  # the HLR's view of the LLR at step t + 1
        sent = run[t - k]["views_v"][running, 1, llr]  # what the LLR knew of itself k steps earlier
        np.testing.assert_array_equal(got, sent)
        assert (run[t]["age"][running, 0, 1] == k).all()
        assert (run[t]["age"][running, 0, 0] == 0).all()


def test_smoke_hides_evacuees_near_fire() -> None:
    truth_clear, rep_clear, _, _ = _solo_reports(sensing__smoke_factor=1.0)
    truth, reported, _, _ = _solo_reports(sensing__smoke_factor=0.0, sensing__smoke_radius=200.0)
    np.testing.assert_array_equal(truth, truth_clear)
    assert rep_clear[truth_clear].all()
    assert not reported.any()  # the fire burns from the first step: everything is in its smoke


# ----------------------------------------------------------------------------
# bad values, refused up front
# ----------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("setting", "needle"),
    [
        ("sensing.p_detect=1.5", "sensing.p_detect must be a finite number in [0, 1]"),
        ("sensing.p_false_alarm=-0.1", "sensing.p_false_alarm must be a finite number in [0, 1]"),
        ("sensing.smoke_factor=2", "sensing.smoke_factor must be a finite number in [0, 1]"),
        ("comms.loss_bad=1.01", "comms.loss_bad must be a finite number in [0, 1]"),
        ("comms.p_good_bad=-1", "comms.p_good_bad must be a finite number in [0, 1]"),
        ("comms.delay=-1", "comms.delay must be an integer >= 0"),
        ("comms.delay=1.5", "comms.delay must be an integer"),
        ("sensing.position_noise=-0.5", "sensing.position_noise must be a finite number"),
        ("comms.execution=anarchic", "comms.execution must be one of centralized, decentralized, got 'anarchic'"),
        ("comms.controller=5", "comms.controller must be the index of a rescuer of the team (0..1)"),
    ],
)
@pytest.mark.parametrize("command", ["evaluate", "simulate"])
def test_bad_sensing_and_comms_values_are_refused_with_exit_2(command: str, setting: str, needle: str, capsys) -> None:
    assert main([command, "--policy", "random", "--set", setting]) == 2
    assert_user_error(2, capsys.readouterr().err, needle)


# ----------------------------------------------------------------------------
# views in the interfaces
# ----------------------------------------------------------------------------
FIELD = {"sensing__p_detect": 0.7, "sensing__p_false_alarm": 0.1, "sensing__position_noise": 0.5,
         "comms__p_good_bad": 0.2, "comms__p_bad_good": 0.4, "comms__delay": 1}  # fmt: skip
"""Every degradation at once."""


@pytest.mark.parametrize("config", [FIELD, {**FIELD, "rescuers": ("hlr", "llr", "llr"), "n_evacuees": 2}])
def test_parallel_api_passes_with_degraded_sensing_and_links(config: dict) -> None:
    env = parallel_env(**config)
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        parallel_api_test(env, num_cycles=60)
    assert [str(w.message) for w in record] == []


def test_each_agent_gets_its_own_view_with_the_age_of_teammate_data() -> None:
    env = parallel_env(**FIELD)
    obs, _ = env.reset(seed=2)
    assert set(obs["hlr"]) == {"vector", "grid", "age"}
    differ = False
    for _ in range(30):
        if not env.agents:
            break
        obs, *_ = env.step({a: env.action_space(a).sample() for a in env.agents})
        if not env.agents:
            break
        for m, a in enumerate(env.possible_agents):
            assert obs[a]["age"][m] == 0  # its own data is fresh
            assert env.observation_space(a).contains(obs[a])
        differ |= not np.array_equal(obs["hlr"]["vector"], obs["llr"]["vector"])
    assert differ


def test_under_perfect_links_every_agent_view_is_the_joint_observation() -> None:
    """Default spaces and keys are kept: no age entry where the links are perfect."""
    pz, joint = parallel_env(), JointEnv()
    assert set(pz.observation_space("hlr").spaces) == {"vector", "grid"}
    o, _ = pz.reset(seed=4)
    j, _ = joint.reset(seed=4)
    rng = np.random.default_rng(0)
    for _ in range(20):
        for a in pz.possible_agents:
            assert set(o[a]) == {"vector", "grid"}
            np.testing.assert_array_equal(o[a]["vector"], j["vector"])
            np.testing.assert_array_equal(o[a]["grid"], j["grid"])
        acts = {a: rng.uniform(pz.action_space(a).low, pz.action_space(a).high) for a in pz.possible_agents}
        o, *_ = pz.step(acts)
        j, *_ = joint.step(np.concatenate([acts[a] for a in pz.possible_agents]))
        if not pz.agents:
            break


def test_joint_view_is_the_controller_nodes_view() -> None:
    for controller in (None, 1):
        kw = {**FIELD} if controller is None else {**FIELD, "comms__controller": controller}
        env = JointEnv(**kw)
        obs, _ = env.reset(seed=1)
        for _ in range(10):
            obs, *_ = env.step(env.action_space.sample())
        m = 0 if controller is None else controller  # the HLR is rescuer 0
        np.testing.assert_array_equal(obs["vector"], env.sim.channel.view_vector[0, m])
        assert obs["age"][m] == 0 and env.observation_space.contains(obs)


# ----------------------------------------------------------------------------
# execution
# ----------------------------------------------------------------------------
def test_centralized_rescuer_whose_commands_are_all_lost_repeats_its_last_one() -> None:
    """Links always bad and losing everything: the LLR never hears the HLR, so it keeps its start
    command (stay, keep heading) while the HLR, the controller, acts at once."""
    sim = _sim(8, comms__p_good_bad=1.0, comms__p_bad_good=0.0)
    run = _run(sim, 15)
    first = _sim(8)
    first.reset(3)
    for r in run:
        np.testing.assert_array_equal(r["resc_pos"][:, 1], first.state.resc_pos[:, 1])
    assert any((r["resc_pos"][:, 0] != first.state.resc_pos[:, 0]).any() for r in run)
    assert (sim.channel_stats()["commands_lost"] > 0).all()


def test_centralized_commands_arrive_delay_steps_late() -> None:
    """Delay 1, nothing lost: the LLR carries out at step t the command of step t - 1 (at the first
    step: stay, keep its heading); the HLR, the controller, its own at once."""
    sim = _sim(4, comms__delay=1)
    rng = np.random.default_rng(1)
    acts = rng.uniform(sim.action_low, sim.action_high, size=(12, 4, len(sim.action_low)))
    sim.reset(7)
    heading = sim.state.resc_heading[:, 1].copy()
    for t in range(12):
        running = ~sim.state.done
        sim.step(acts[t], auto_reset=False)
        applied = sim.channel.last_cmd[running]
        stay = np.stack([0 * heading, 0 * heading, heading], axis=1)
        want = sim.split_joint(acts[t - 1])[:, 1] if t else stay
        np.testing.assert_allclose(applied[:, 1], want[running])
        np.testing.assert_allclose(applied[:, 0], sim.split_joint(acts[t])[running, 0])


@pytest.mark.parametrize("team", [("hlr", "llr"), ("hlr", "llr", "llr")])
def test_decentralized_scripted_team_under_perfect_links_acts_as_centralized(team: tuple) -> None:
    results = []
    for execution in ("centralized", "decentralized"):
        sim = _sim(6, rescuers=team, comms__execution=execution)
        policy = make_policy("scripted", sim)
        assert isinstance(policy, DecentralizedTeam) == (execution == "decentralized")
        sim.reset(9)
        rollout(sim, policy, max_steps=40)
        results.append((sim.state.resc_pos.copy(), sim.info()["outcome"]))
    np.testing.assert_array_equal(results[0][0], results[1][0])
    np.testing.assert_array_equal(results[0][1], results[1][1])


@pytest.mark.parametrize(("policy", "team"), [("scripted", ("hlr", "llr", "llr")), ("trained", ("hlr", "llr"))])
@pytest.mark.parametrize("execution", ["centralized", "decentralized"])
def test_every_execution_mode_runs_degraded(policy: str, team: tuple, execution: str) -> None:
    sim = _sim(4, rescuers=team, comms__execution=execution, **FIELD)
    team_policy = make_policy(policy, sim)
    sim.reset(1)
    steps = rollout(sim, team_policy, max_steps=30)
    assert steps == 30 or sim.state.done.all()
    stats = sim.channel_stats()
    assert ((stats["delivery_rate"] > 0) & (stats["delivery_rate"] < 1)).any()


# ----------------------------------------------------------------------------
# reported
# ----------------------------------------------------------------------------
def test_evaluate_json_adds_delivery_rate_and_teammate_age_only_when_degraded(capsys) -> None:
    args = ["evaluate", "--policy", "scripted", "--episodes", "3", "--json", "--no-progress", "--set", "max_steps=30"]
    assert main(args) == 0
    plain = json.loads(capsys.readouterr().out)
    assert "delivery_rate" not in plain and "mean_teammate_age" not in plain
    lossy = ["comms.p_good_bad=0.25", "comms.p_bad_good=0.25", "comms.delay=1"]  # half the messages lost
    assert main([*args, *lossy]) == 0
    obj = json.loads(capsys.readouterr().out)
    assert 0.2 < obj["delivery_rate"]["mean"] < 0.8 and obj["delivery_rate"]["n"] == 3
    assert obj["mean_teammate_age"]["mean"] > 1  # at least the delay


# ----------------------------------------------------------------------------
# the scripted team copes
# ----------------------------------------------------------------------------
def _belief_steps(cope: bool, **kw) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Per step of a scripted episode batch: the cells the observation's fields of view can detect in,
    the reported flag of the evacuee, and the belief after the team's update, per env."""
    from fireevac.policies.scripted import ScriptedConfig, ScriptedTeam

    sim = _sim(6, **kw)
    team = ScriptedTeam(sim, ScriptedConfig(cope=cope))
    L = sim.layout.obs
    out = []

    def on_step(step) -> None:
        fov = team._looked(step.obs["grid"])
        seen = step.obs["vector"][:, L.evacuee_block.start] > 0
        belief = np.stack([team.replay_extras(b)["belief"] for b in range(sim.num_envs)])
        out.append((fov, seen, belief, step.running))

    sim.reset(21)
    rollout(sim, team, max_steps=25, on_step=on_step)
    return out


def test_coping_team_keeps_belief_on_an_empty_view_when_detection_can_miss() -> None:
    kept = {}
    for cope in (False, True):
        mass = np.array([
            belief[b][fov[b]].sum()
            for fov, seen, belief, running in _belief_steps(cope, sensing__p_detect=0.5)
            for b in np.flatnonzero(~seen & running)
        ])  # fmt: skip
        kept[cope] = (mass > 0.05).mean()  # steps that keep some belief on the cells just looked at
    assert kept[False] < 0.1 < 0.5 < kept[True], kept  # v2 zeroes it (but where its belief ran empty)


def test_coping_team_does_not_take_a_report_for_certain_when_false_alarms_happen() -> None:
    for cope in (False, True):
        top = [belief[b].max() for _, seen, belief, running in _belief_steps(cope, sensing__p_false_alarm=0.2)
               for b in np.flatnonzero(seen & running)]  # fmt: skip
        assert len(top) > 5
        if cope:
            assert max(top) < 0.95  # some belief stays off the reported cell
        else:
            assert min(top) > 0.99  # everyone to the reported cell


def test_scripted_team_copes_only_where_sensing_or_links_are_imperfect() -> None:
    from fireevac.policies.scripted import ScriptedTeam

    assert not ScriptedTeam(_sim(1)).cope
    assert not ScriptedTeam(_sim(1, **PERFECT)).cope
    assert ScriptedTeam(_sim(1, sensing__p_detect=0.9)).cope
    assert ScriptedTeam(_sim(1, comms__delay=1)).cope


# ----------------------------------------------------------------------------
# the robustness study
# ----------------------------------------------------------------------------
def test_robustness_study_writes_a_row_per_policy_and_setting(tmp_path, capsys) -> None:
    from fireevac.eval.robustness import CSV_COLUMNS, SETTINGS

    out = tmp_path / "study"
    args = ["robustness-study", "--out", str(out), "--episodes", "2", "--policies", "scripted", "--no-progress"]
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "| scripted | loss 30 % |" in text and "| scripted | field |" in text
    lines = (out / "robustness_study.csv").read_text().splitlines()
    assert lines[0] == ",".join(CSV_COLUMNS)
    assert len(lines) == 1 + len(SETTINGS)
    assert (out / "robustness_study.png").stat().st_size > 1000
    assert (out / "robustness_study.md").read_text().startswith("Robustness study: Env-I, 2 episodes")


def test_robustness_study_loss_levels_have_their_mean_loss() -> None:
    from fireevac.eval.robustness import SETTINGS

    losses = {label: SimConfig.from_kwargs(**{k.replace(".", "__"): v for k, v in kw.items()}).comms.mean_loss
              for _, label, kw in SETTINGS}  # fmt: skip
    assert losses["perfect"] == 0.0
    for pct in (10, 30, 50):
        assert losses[f"loss {pct} %"] == pytest.approx(pct / 100)


def test_robustness_study_refuses_an_unknown_policy_with_exit_2(tmp_path, capsys) -> None:
    assert main(["robustness-study", "--out", str(tmp_path / "s"), "--policies", "scripted,nonsense"]) == 2
    assert_user_error(2, capsys.readouterr().err, "nonsense")


# ----------------------------------------------------------------------------
# replays
# ----------------------------------------------------------------------------
def test_replay_records_each_rescuers_view_and_the_lost_messages(tmp_path, capsys) -> None:
    from fireevac.render.replay import load_replay

    lossy = ["comms.p_good_bad=0.3", "comms.p_bad_good=0.3", "comms.delay=1", "sensing.p_false_alarm=0.2"]
    for name, extra in (("perfect", []), ("lossy", lossy)):
        args = ["simulate", "--policy", "scripted", "--no-progress", "--out", str(tmp_path / f"{name}.gif"),
                "--record", str(tmp_path / f"{name}.json")]  # fmt: skip
        assert main([*args, "--set", "max_steps=30", *extra]) == 0
        assert main(["replay", str(tmp_path / f"{name}.json"), "--out", str(tmp_path / f"{name}.html")]) == 0
    capsys.readouterr()
    assert all("view" not in r for f in load_replay(tmp_path / "perfect.json")["frames"] for r in f["rescuers"])
    frames = load_replay(tmp_path / "lossy.json")["frames"]
    views = [r["view"] for f in frames for r in f["rescuers"]]
    assert len(views) == 2 * len(frames)
    assert any(v["lost_to"] for v in views) and any(v["command_lost"] for v in views)
    assert any(max(v["age"]) >= 1 for v in views)
    assert frames[3]["rescuers"][0]["view"]["age"][0] == 0  # its own data is fresh
    assert "message lost to" in (tmp_path / "lossy.html").read_text()


def test_torchrl_multi_agent_view_gives_each_rescuer_its_own_view() -> None:
    from fireevac.envs.torchrl_env import TorchMultiAgentEnv

    env = TorchMultiAgentEnv(num_envs=3, seed=0, **FIELD)
    td = env.reset()
    for _ in range(6):
        td = env.rand_step(td)
        td = td["next"]
    ch = env.sim.channel
    np.testing.assert_array_equal(td["hlr", "observation", "vector"][:, 0].numpy(), ch.view_vector[:, 0])
    np.testing.assert_array_equal(td["llr", "observation", "vector"][:, 0].numpy(), ch.view_vector[:, 1])
