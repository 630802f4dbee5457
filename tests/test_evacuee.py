"""The v2 evacuee model (spec section 3, v2): a persistent herd, freezing from panic,
rescuers the evacuee sees.  The exact step rule is checked against the plain-Python
reference in ``tests/test_rules.py``; these tests check the model's properties."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fireevac.config import ConfigError, SimConfig
from fireevac.core.evacuee import freeze_probability, panic_update, pulled_heading
from fireevac.core.outcome import SELF
from fireevac.core.sim import Sim
from fireevac.envs import VectorEnv


def test_herd_heading_is_persistent() -> None:
    """Lag-1 mean resultant length of the herd heading's turns >= 0.5 (spec: exp(-sigma^2 / 2),
    0.73 at the default pi/4), measured over a long run."""
    sim = Sim(64, config=SimConfig.from_kwargs(max_steps=400, rescuers=(), fire__p_fire=0.0))
    sim.reset(np.arange(64))
    turns = []
    for _ in range(300):
        before, running = sim.state.herd_angle[:, 0].copy(), ~sim.state.done
        sim.step(np.zeros((64, 0)), auto_reset=False)
        turns.append((sim.state.herd_angle[:, 0] - before)[running])
    turns = np.concatenate(turns)
    assert len(turns) > 2000
    mrl = abs(np.exp(1j * turns).mean())
    assert mrl >= 0.5
    sigma = SimConfig().evacuee.herd_turn_std
    assert mrl == pytest.approx(math.exp(-(sigma**2) / 2), abs=0.02)


def test_freeze_probability_rises_with_panic() -> None:
    g = np.linspace(0, 1, 101)
    p = np.array([freeze_probability(x, 0.2, 2.0, 0.8) for x in g])
    assert (p[g <= 0.2] == 0).all() and (np.diff(p) >= 0).all() and p[-1] == pytest.approx(0.8)
    assert p[60] == pytest.approx(0.8 * ((0.6 - 0.2) / 0.8) ** 2)
    assert all(freeze_probability(x, 1.0, 1.0, 1.0) == 0.0 for x in g)  # g_f = 1: freezing off
    ev = SimConfig().evacuee
    defaults = [freeze_probability(x, ev.freeze_panic, ev.freeze_exponent, ev.freeze_max) for x in g]
    assert defaults[0] == 0.0 and max(defaults) <= ev.freeze_max and np.all(np.diff(defaults) >= 0)


def test_pure_rescuer_rules() -> None:
    assert panic_update(0.4, 0.2, 0.2, 0.0, 0.2, 0.0) == pytest.approx(0.5 * (0.4 + 0.15))
    assert panic_update(0.4, 0.2, 0.2, 0.0, 0.2, 0.1) == pytest.approx(0.5 * (0.4 + 0.05))
    assert panic_update(0.4, 0.2, 0.2, 0.0, 0.2, 0.5) == pytest.approx(0.2)  # delta clipped at 0
    x, y = pulled_heading(1.0, 0.0, 0.0, 1.0, 0.5)
    assert (x, y) == pytest.approx((math.sqrt(0.5), math.sqrt(0.5)))
    assert pulled_heading(1.0, 0.0, -1.0, 0.0, 0.5) == (0.0, 0.0)
    assert pulled_heading(0.6, 0.8, -1.0, 0.0, 0.0) == pytest.approx((0.6, 0.8))


def test_panic_freezes_more_when_it_is_high() -> None:
    """Steps without a move of a self-evacuating evacuee: with panic-driven freezing on, a
    higher initial panic keeps it in place more often in the first steps."""

    def stays(panic_init: float) -> float:
        cfg = SimConfig.from_kwargs(
            rescuers=(), fire__p_fire=0.0, evacuee__panic_init=panic_init, evacuee__freeze_panic=0.3,
            evacuee__freeze_exponent=1.0, evacuee__freeze_max=1.0,
        )  # fmt: skip
        sim = Sim(200, config=cfg)
        sim.reset(np.arange(200))
        before = sim.state.evac_pos[:, 0].copy()
        moved = 0
        for _ in range(3):
            sim.step(np.zeros((200, 0)), auto_reset=False)
            moved += int((sim.state.evac_pos[:, 0] != before).any(axis=1).sum())
            before = sim.state.evac_pos[:, 0].copy()
        return 1 - moved / 600

    assert stays(1.0) > stays(0.3) + 0.2


def _panic_and_rescue(**cfg):
    """The same episodes without rescuers and with the default team taking random actions."""
    seeds = np.arange(48)
    alone = Sim(48, config=SimConfig.from_kwargs(rescuers=(), max_steps=60, **cfg))
    team = Sim(48, config=SimConfig.from_kwargs(stop_on_capture=False, max_steps=60, **cfg))
    alone.reset(seeds)
    team.reset(seeds)
    rng = np.random.default_rng(3)
    rows = []
    for _ in range(60):
        pre_alone, pre_team = alone.state.evac_pos[:, 0].copy(), team.state.evac_pos[:, 0].copy()
        seen_before = (team.state.resc_memory_step[:, 0] >= 0).any(axis=1)
        running = (alone.state.mode[:, 0] == SELF) & (team.state.mode[:, 0] == SELF)
        alone.step(np.zeros((48, 0)), auto_reset=False)
        team.step(rng.uniform(team.action_low, team.action_high, (48, team.action_size)), auto_reset=False)
        rows.append((pre_alone, pre_team, seen_before, running))
    return rows, team


def test_rescuers_change_the_evacuee_only_once_it_has_seen_one() -> None:
    rows, team = _panic_and_rescue()
    differ_after = 0
    for pre_alone, pre_team, seen_before, running in rows:
        unseen = ~seen_before & running
        assert np.array_equal(pre_alone[unseen], pre_team[unseen])
        differ_after += int((pre_alone != pre_team).any(axis=1)[seen_before & running].sum())
    assert differ_after > 0  # the effects are real
    info = team.info()
    assert info["evacuee_rescuer_memory"].shape == (48, 1, 2, 2)
    seen = info["evacuee_rescuer_memory_step"] >= 0
    assert seen.any() and (info["evacuee_rescuer_memory"][seen] >= 0).all()
    assert (info["evacuee_rescuer_memory"][~seen] == -1).all()


def test_rescuer_effects_off_leave_the_evacuee_alone() -> None:
    """Both effects at 0 (spec: the v1 model): the evacuee moves exactly as without rescuers
    until it is intercepted."""
    rows, _ = _panic_and_rescue(evacuee__rescuer_calm=0.0, evacuee__rescuer_pull=0.0)
    for pre_alone, pre_team, _, running in rows:
        assert np.array_equal(pre_alone[running], pre_team[running])


def test_memory_is_in_the_hidden_truth_of_every_interface() -> None:
    env = VectorEnv(2, seed=1)
    _, info = env.reset()
    assert (info["evacuee_rescuer_memory_step"] == -1).all()
    assert info["evacuee_rescuer_memory"].shape == (2, 1, 2, 2)


@pytest.mark.parametrize(
    "key, value",
    [("evacuee__freeze_panic", 1.5), ("evacuee__freeze_exponent", 0.0), ("evacuee__freeze_max", -0.1),
     ("evacuee__rescuer_pull", 2.0), ("evacuee__rescuer_calm", -1.0), ("llr__guide_fire_margin", -1.0)],
)  # fmt: skip
def test_bad_evacuee_settings_are_refused(key: str, value: float) -> None:
    with pytest.raises(ConfigError, match=key.split("__")[1]):
        SimConfig.from_kwargs(**{key: value})


def test_guide_fire_margin_runs_and_guides_to_safety() -> None:
    """With a margin the guided evacuees still reach safety (the weighted path is a path)."""
    cfg = SimConfig.from_kwargs(stop_on_capture=False, max_steps=200, llr__guide_fire_margin=4.0)
    sim = Sim(16, config=cfg)
    sim.reset(np.arange(16))
    s = sim.state
    # put each LLR on its evacuee: intercepted at the first step
    s.resc_pos[:, 1] = s.evac_pos[:, 0]
    guided = 0
    for _ in range(200):
        sim.step(np.zeros((16, sim.action_size)), auto_reset=False)
        guided = max(guided, int(s.intercepted[:, 0].sum()))
        if s.done.all():
            break
    assert guided >= 12
    assert (s.safe_step[s.intercepted[:, 0], 0] > 0).mean() > 0.7
