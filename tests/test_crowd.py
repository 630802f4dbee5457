"""Crowds and teams (spec section 7): configuration and clustered crowds, agent names, the
interfaces with any team (M = 4 rescuers, N = 8 evacuees), the global state, and escorts (an LLR
escorts one evacuee at a time; a busy LLR intercepts nobody)."""

from __future__ import annotations

import json
import math
import warnings

import numpy as np
import pytest

from fireevac.cli import main
from fireevac.config import ConfigError, SimConfig
from fireevac.core.outcome import GUIDED, SAFE, SELF
from fireevac.core.sim import Sim
from fireevac.envs import JointEnv, VectorEnv, parallel_env
from fireevac.world.maps import MapError, load_map
from fireevac.world.scenario import _route_lengths, access_mask, parse_scenario, resolve
from fireevac.world.terrain import EVACUEE

TEAM = {"rescuers": ("hlr", "hlr", "llr", "llr"), "n_evacuees": 8}
"""M = 4 (two HLRs, two LLRs), N = 8."""
NAMES = ["hlr_0", "hlr_1", "llr_0", "llr_1"]


# ----------------------------------------------------------------------------
# configuration
# ----------------------------------------------------------------------------
def test_rescuers_as_a_comma_separated_string() -> None:
    assert SimConfig.from_kwargs(rescuers="hlr,llr,llr").rescuers == ("hlr", "llr", "llr")
    assert SimConfig(rescuers=["llr", "hlr"]).rescuers == ("llr", "hlr")
    with pytest.raises(ConfigError, match=r"rescuers must be 'hlr' or 'llr' \(e.g. rescuers=hlr,llr,llr\)"):
        SimConfig.from_kwargs(rescuers="hlr,ufo")
    with pytest.raises(ConfigError, match="at most 16 rescuers, got 17"):
        SimConfig.from_kwargs(rescuers=("llr",) * 17)
    with pytest.raises(ConfigError, match="n_evacuees must be an integer >= 1 and <= 64"):
        SimConfig.from_kwargs(n_evacuees=65)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"crowd__start": "huddled"}, "crowd.start must be one of pairs, clustered, got 'huddled'"),
        ({"crowd__centre": (3,)}, r"crowd.centre must be empty or a \(row, col\) cell"),
        ({"crowd__centre": (3, -1)}, r"crowd.centre\[1\] must be an integer >= 0"),
        ({"crowd__radius": -1.0}, "crowd.radius must be a finite number in"),
        ({"crowd__safe_zones": ((1, 2, 3),)}, r"crowd.safe_zones\[0\] needs 2 values, got \(1, 2, 3\)"),
        ({"crowd__radii": 2}, "did you mean crowd.radius"),
    ],
)
def test_bad_crowd_settings_are_refused(kwargs: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        SimConfig.from_kwargs(**kwargs)


def test_crowd_cells_off_the_map_or_on_a_wall_are_refused() -> None:
    with pytest.raises(MapError, match=r"crowd.centre = \(30, 0\) is off the 25x25 map"):
        Sim(1, config=SimConfig.from_kwargs(crowd__start="clustered", crowd__centre=(30, 0)))
    city = load_map("default")
    wall = tuple(int(v) for v in np.argwhere(~access_mask(city, SimConfig().terrain, EVACUEE))[0])
    with pytest.raises(MapError, match=r"crowd.safe_zones\[0\] = .* a cell the evacuee may not occupy"):
        Sim(1, config=SimConfig.from_kwargs(crowd__start="clustered", crowd__safe_zones=(wall,)))


def _nearest_zone(city, cfg: SimConfig, start, zones, origin) -> tuple[int, int]:
    passable = access_mask(city, cfg.terrain, EVACUEE).copy()
    passable[tuple(origin)] = False
    lengths = [_route_lengths(passable, *z)[tuple(start)] if tuple(z) != tuple(start) else np.inf for z in zones]
    return tuple(zones[int(np.argmin(lengths))])


def test_clustered_crowd_starts_in_its_region_and_heads_for_the_nearest_safe_zone() -> None:
    zones = ((0, 24), (24, 24), (24, 0), (0, 12))
    cfg = SimConfig.from_kwargs(
        n_evacuees=12, crowd__start="clustered", crowd__centre=(12, 0), crowd__radius=3.0, crowd__safe_zones=zones
    )
    sim = Sim(16, config=cfg)
    sim.reset(100)
    city = sim.city
    acc = access_mask(city, cfg.terrain, EVACUEE)
    chosen = set()
    for b in range(16):
        info = sim.info(np.array([b]))
        origin = info["fire_origin"][0]
        for e in range(12):
            start, goal = info["evacuee_pos"][0, e], info["safe_zone"][0, e]
            assert math.dist(start, (12, 0)) <= 3.0 and acc[tuple(start)]
            assert tuple(goal) in zones
            assert tuple(goal) == _nearest_zone(city, cfg, start, zones, origin)
            chosen.add(tuple(goal))
    assert len({tuple(p) for p in sim.state.evac_pos.reshape(-1, 2).tolist()}) > 5  # spread over the region
    assert (24, 24) not in chosen  # the far corner is never the nearest from the west side
    again = Sim(16, config=cfg)
    again.reset(100)
    np.testing.assert_array_equal(again.state.evac_pos, sim.state.evac_pos)  # the seed fixes the crowd


def test_clustered_crowd_without_a_centre_gathers_at_a_scenario_start() -> None:
    cfg = SimConfig.from_kwargs(n_evacuees=6, crowd__start="clustered", crowd__radius=2.0)
    sim = Sim(8, config=cfg)
    sim.reset(3)
    pairs = sim.scenario.pairs
    safe = {(int(p[2]), int(p[3])) for p in pairs}
    for b in range(8):
        pos = sim.state.evac_pos[b]
        centres = [p[:2] for p in pairs if all(math.dist(x, p[:2]) <= 2.0 for x in pos)]
        assert centres, f"env {b}: the crowd {pos.tolist()} is not within 2 cells of one pair's start"
        assert {tuple(g) for g in sim.state.goal[b].tolist()} <= safe
    # the default draw: each evacuee its own pair, so a crowd spreads around the perimeter
    spread = Sim(8, config=SimConfig.from_kwargs(n_evacuees=6))
    spread.reset(3)
    assert max(np.ptp(spread.state.evac_pos[b], axis=0).max() for b in range(8)) > 4


def test_scenario_file_crowd_region() -> None:
    base = resolve("default")[1]
    text = json.loads(base.to_json())
    text["crowd"] = {"centre": [24, 12], "radius": 1, "safe_zones": [[0, 0]]}
    scn = parse_scenario(json.dumps(text), "crowd.scenario.json")
    assert scn.crowd.centre == (24, 12) and scn.crowd.radius == 1.0 and scn.crowd.safe_zones == ((0, 0),)
    assert json.loads(scn.to_json())["crowd"] == text["crowd"]  # written back as read
    sim = Sim(4, scenario=scn, config=SimConfig.from_kwargs(n_evacuees=5, crowd__start="clustered"))
    sim.reset(0)
    assert all(math.dist(p, (24, 12)) <= 1.0 for p in sim.state.evac_pos.reshape(-1, 2))
    assert (sim.state.goal == (0, 0)).all()
    # the configuration wins over the file
    sim = Sim(2, scenario=scn, config=SimConfig.from_kwargs(n_evacuees=3, crowd__start="clustered",
                                                           crowd__centre=(0, 12), crowd__radius=0.0))  # fmt: skip
    sim.reset(0)
    assert (sim.state.evac_pos == (0, 12)).all()
    for bad, message in [
        ({"centre": [24, 12], "size": 2}, r"crowd has unknown keys \['size'\]"),
        ({"radius": -2}, "crowd.radius must be a number >= 0"),
        ({"safe_zones": []}, "crowd.safe_zones must be a non-empty list"),
        ([1, 2], "'crowd' must be an object"),
    ]:
        text["crowd"] = bad
        with pytest.raises(MapError, match=message):
            parse_scenario(json.dumps(text), "bad.scenario.json")
    text["crowd"] = {"centre": [40, 1]}
    with pytest.raises(MapError, match=r"crowd.centre = \(40, 1\) is off the 25x25 map"):
        Sim(1, scenario=parse_scenario(json.dumps(text), "off.scenario.json"))


# ----------------------------------------------------------------------------
# interfaces
# ----------------------------------------------------------------------------
def test_agent_names_of_the_default_team_and_of_a_larger_one() -> None:
    assert parallel_env().possible_agents == ["hlr", "llr"]
    env = parallel_env(**TEAM)
    assert env.possible_agents == NAMES
    assert [env.action_space(a).shape for a in NAMES] == [(2,), (2,), (3,), (3,)]
    assert env.sim.layout.action_names[:3] == ["hlr_0.r", "hlr_0.theta", "hlr_1.r"]
    assert env.sim.layout.obs.evacuee_names[:2] == ("evacuee_0", "evacuee_1")


def test_parallel_api_and_state_with_four_rescuers_and_eight_evacuees() -> None:
    from pettingzoo.test import parallel_api_test
    from pettingzoo.test.state_test import test_parallel_env as state_test_parallel

    env = parallel_env(**TEAM)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        parallel_api_test(env, num_cycles=150)
    state_test_parallel(env)
    space = env.state_space
    L = env.sim.state_layout
    assert space.shape == (5 * 4 + 12 * 8 + 1 + 2 * 25 * 25,) == (L.size,)
    obs, infos = env.reset(seed=4)
    rng = np.random.default_rng(0)
    for _ in range(30):
        state = env.state()
        assert state in space and state.dtype == np.float32
        info = infos["hlr_0"]
        for e in range(8):
            pos = info["evacuee_pos"][e]
            assert state[L.evacuee_index(e, "row")] == pytest.approx(pos[0] / 24, abs=1e-6)
            assert state[L.evacuee_index(e, "col")] == pytest.approx(pos[1] / 24, abs=1e-6)
            assert state[L.evacuee_index(e, "panic")] == pytest.approx(info["panic"][e], abs=1e-6)
            assert state[L.evacuee_index(e, MODE_FIELDS[info["mode"][e]])] == 1.0
        burning = env.sim.burning_grid(0).ravel()
        np.testing.assert_array_equal(state[L.grid_slice("burning")], burning)
        assert state[L.time_index] == pytest.approx(info["t"] / 100, abs=1e-6)
        if not env.agents:
            break
        actions = {a: rng.uniform(env.action_space(a).low, env.action_space(a).high) for a in env.agents}
        obs, _, _, _, infos = env.step(actions)


MODE_FIELDS = ("self", "guided", "safe", "casualty")


def _pz_episode(seed: int, actions_seed: int) -> list:
    env = parallel_env(**TEAM)
    obs, infos = env.reset(seed=seed)
    rng = np.random.default_rng(actions_seed)
    trace = [(obs["hlr_0"]["vector"].copy(), env.state())]
    while env.agents:
        actions = {a: rng.uniform(env.action_space(a).low, env.action_space(a).high) for a in NAMES}
        obs, rew, term, trunc, infos = env.step(actions)
        trace.append((obs["llr_1"]["vector"].copy(), env.state(), rew["hlr_1"], term["llr_0"], trunc["hlr_0"]))
    return trace


def _same(a: list, b: list) -> bool:
    return len(a) == len(b) and all(
        all(np.array_equal(x, y) for x, y in zip(s, t, strict=True)) for s, t in zip(a, b, strict=True)
    )


def test_whole_episodes_are_fixed_by_the_seed_with_a_team() -> None:
    first = _pz_episode(11, 0)
    assert _same(first, _pz_episode(11, 0))
    assert not _same(first, _pz_episode(12, 0))
    # the PettingZoo episode is env 0 of VectorEnv(1) with the same seed, acting with the joint action
    venv = VectorEnv(1, seed=11, **TEAM)
    obs, _ = venv.reset()
    rng = np.random.default_rng(0)
    envs = parallel_env(**TEAM)
    slices = envs.sim.layout.action_slices
    np.testing.assert_array_equal(obs["vector"][0], first[0][0])
    np.testing.assert_array_equal(venv.state()[0], first[0][1])
    for step in first[1:]:
        parts = [rng.uniform(envs.action_space(a).low, envs.action_space(a).high) for a in NAMES]
        joint = np.zeros((1, venv.single_action_space.shape[0]))
        for part, sl in zip(parts, slices, strict=True):
            joint[0, sl] = part
        obs, rew, term, trunc, info = venv.step(joint)
        assert rew[0] == step[2] and term[0] == step[3] and trunc[0] == step[4]
        if term[0] or trunc[0]:
            np.testing.assert_array_equal(obs["vector"][0], step[0])  # next-step auto-reset: the final one
            break
        np.testing.assert_array_equal(obs["vector"][0], step[0])
        np.testing.assert_array_equal(venv.state()[0], step[1])


def test_joint_spaces_follow_the_layout() -> None:
    venv = VectorEnv(3, seed=0, **TEAM)
    D = 2 + 2 + 3 + 3
    assert venv.single_action_space.shape == (D,) and venv.action_space.shape == (3, D)
    assert venv.single_state_space.shape == (venv.sim.state_layout.size,)
    venv.reset()
    venv.step(venv.action_space.sample())
    assert venv.state().shape == (3, venv.single_state_space.shape[0])
    with pytest.raises(ValueError, match=r"actions must have shape \(3, 10\)"):
        venv.step(np.zeros((3, 5)))
    genv = JointEnv(**TEAM)
    assert genv.action_space.shape == (D,)
    genv.reset(seed=0)
    genv.step(genv.action_space.sample())
    with pytest.raises(ValueError, match=r"must have shape \(10,\)"):
        genv.step(np.zeros(5))


def test_torchrl_env_with_a_team() -> None:
    torch = pytest.importorskip("torch")
    from torchrl.envs.utils import check_env_specs

    from fireevac.envs.torchrl_env import FireEvacTorchEnv

    env = FireEvacTorchEnv(3, config=SimConfig.from_kwargs(**TEAM), seed=0)
    check_env_specs(env)
    td = env.rand_step(env.reset())
    assert td["action"].shape == (3, 10)
    assert td["next", "info", "intercepted"].shape == (3, 8)
    assert td["next", "observation", "vector"].shape == (3, 4 * 4 + 5 * 8 + 1)
    assert torch.equal(env.action_spec.space.high[0], torch.as_tensor(env.sim.action_high))


# ----------------------------------------------------------------------------
# escorts
# ----------------------------------------------------------------------------
def _evacuees_on_the_llr(*which: int) -> Sim:
    """One LLR at the map centre, two evacuees, those in ``which`` put on its cell before the first step."""
    sim = Sim(1, config=SimConfig.from_kwargs(rescuers=("llr",), n_evacuees=2))
    sim.reset(5)
    for e in which:
        sim.state.evac_pos[0, e] = sim.state.resc_pos[0, 0]
    return sim


def test_a_busy_llr_intercepts_nobody() -> None:
    sim = _evacuees_on_the_llr(0, 1)
    s = sim.state
    sim.step(np.zeros((1, 3)), auto_reset=False)
    # the free LLR takes the first evacuee it meets; then it is busy: the second stays self-evacuating
    assert s.intercepted[0].tolist() == [True, False]
    assert s.resc_escort[0, 0] == 0 and s.mode[0, 1] == SELF and s.capture_step[0, 1] == -1
    assert not s.done[0]  # an evacuee still runs: the episode goes on (stop_on_capture)


def test_every_guided_evacuee_has_its_own_escort() -> None:
    """In random rollouts of a crowd with two LLRs, an LLR escorts at most one evacuee and every
    guided evacuee is escorted (before this rule, a busy LLR left evacuees guided by nobody)."""
    sim = Sim(16, config=SimConfig.from_kwargs(**TEAM, stop_on_capture=False, max_steps=150))
    sim.reset(0)
    rng = np.random.default_rng(1)
    s = sim.state
    guided_seen = 0
    for _ in range(150):
        sim.step(rng.uniform(sim.action_low, sim.action_high, size=(16, sim.action_size)), auto_reset=False)
        for b in range(16):
            escorted = s.resc_escort[b][s.resc_escort[b] >= 0]
            assert len(set(escorted.tolist())) == len(escorted)
            guided = np.flatnonzero(s.mode[b] == GUIDED)
            assert sorted(guided.tolist()) == sorted(escorted.tolist())
            guided_seen += len(guided)
        if s.done.all():
            break
    assert guided_seen > 0 and s.intercepted.sum() > 0


def test_a_free_llr_acts_again_once_its_evacuee_is_safe() -> None:
    sim = _evacuees_on_the_llr(0)  # the second evacuee stays at its start, far away: the episode goes on
    s = sim.state
    r0, c0 = (int(v) for v in s.resc_pos[0, 0])
    s.goal[0, 0] = (r0, c0 + 1)  # the first one's safe zone is next door, on the open street
    assert sim.city.terrain[r0, c0 + 1] == 0
    sim.step(np.array([[0.0, 0.0, 1.0]]), auto_reset=False)  # interception (it takes the step)
    assert s.resc_escort[0, 0] == 0 and s.mode[0, 0] == GUIDED and s.resc_heading[0, 0] == 1.0
    sim.step(np.array([[2.0, math.pi, 2.0]]), auto_reset=False)  # guided next door: safe, the escort along
    assert s.mode[0, 0] == SAFE and tuple(s.resc_pos[0, 0]) == (r0, c0 + 1)
    assert s.resc_heading[0, 0] == 1.0  # while escorting it ignored its action
    assert s.resc_escort[0, 0] == -1 and s.mode[0, 1] == SELF and not s.done[0]
    sim.step(np.array([[2.0, math.pi, 0.5]]), auto_reset=False)  # free: its action counts again
    assert tuple(s.resc_pos[0, 0]) == (r0, c0 - 1) and s.resc_heading[0, 0] == 0.5


# ----------------------------------------------------------------------------
# the command line
# ----------------------------------------------------------------------------
@pytest.mark.parametrize("command", ["demo", "simulate", "evaluate", "reproduce"])
def test_every_simulation_command_takes_set(command: str, capsys) -> None:
    assert main([command, "--help"]) == 0
    assert "--set KEY=VALUE" in capsys.readouterr().out
    assert main([command, "--set", "rescuers=hlr,ufo"]) == 2
    assert "rescuers must be 'hlr' or 'llr'" in capsys.readouterr().err


def test_evaluate_uses_its_settings(capsys) -> None:
    args = ["evaluate", "--policy", "none", "--episodes", "3", "--json", "--no-progress"]
    assert main([*args, "--set", "fire.p_fire=0", "--set", "max_steps=20"]) == 0
    obj = json.loads(capsys.readouterr().out)
    # no spread: nobody dies; T_max = 20 is the step limit of the win (interception) window
    assert obj["panic_casualty"]["mean"] == 0.0 and obj["rescue_casualty"]["mean"] == 0.0
    assert main([*args, "--set", "fire.p_fire=1", "--set", "fire.neighbourhood=8"]) == 0
    obj = json.loads(capsys.readouterr().out)
    assert obj["panic_casualty"]["mean"] > 0.0
