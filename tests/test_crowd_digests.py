"""Crowd rollouts stay bit-exact through the optimisations of the crowd step (``docs/model.md`` section 9).

The evacuees' path fields are shared between evacuees and the knowledge updates are
incremental, which must be a pure optimisation: the digests in
``tests/data/crowd_trajectories.json`` were recorded on the core *before* that work
(``docs/model.md`` section 9 names the commit) and hash every observation, reward, flag and state array of fixed-seed
crowd rollouts, except the path-field caches themselves (:data:`CACHE_FIELDS`, whose
layout the optimisation changes and which nothing outside the kernels reads).

Changing crowd behaviour on purpose (a rule, not an optimisation) means re-recording
them: ``python tests/test_crowd_digests.py --record`` (and saying so in the commit).
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from fireevac.config import SimConfig
from fireevac.core.sim import Sim
from fireevac.world.generate import random_city

DATA = Path(__file__).with_name("data") / "crowd_trajectories.json"
"""The recorded digests, one per case of :data:`CASES`."""
CACHE_FIELDS = frozenset({"evac_dist", "field_mode", "field_stamp"})
"""State arrays that only cache the evacuees' path fields (left out of the digests)."""
HASHED_FIELDS = (
    "episode_seed", "t", "rng_fire", "rng_evac", "done", "outcome", "reward", "terminated", "truncated",
    "origin_cell", "burning", "seen_fire", "resc_pos", "resc_heading", "resc_escort", "fov", "evac_pos",
    "evac_heading", "evac_vel", "panic", "panic_factors", "mode", "goal", "herd_angle", "known_fire",
    "known_count", "resc_memory_pos", "resc_memory_step", "captured", "intercepted", "capture_step",
    "safe_step", "first_seen", "in_view", "seen_hlr", "seen_llr", "seen_prev", "prev_dist", "hazard_time",
    "fov_steps",
)  # fmt: skip
"""The state arrays hashed: every one the core had when the digests were recorded, less the caches."""
CASES = {
    # N = 8, M = 4 (one HLR, three LLRs) on the default map, the default (v2) model
    "default-n8-m4": dict(map="default", n_evacuees=8, rescuers=("hlr", "llr", "llr", "llr"), set={}),
    # half/half team on a generated 40 x 40 city without the guide's fire margin (the incremental guided fields)
    "random40-n8-m4-nomargin": dict(
        map=(40, 40, 3), n_evacuees=8, rescuers=("hlr", "hlr", "llr", "llr"), set={"llr__guide_fire_margin": 0.0}
    ),
    # a larger crowd with a fast fire on a generated 48 x 48 city (many fire sightings, shared fields)
    "random48-n24-m3-fastfire": dict(
        map=(48, 48, 5), n_evacuees=24, rescuers=("hlr", "llr", "llr"), set={"fire__p_fire": 0.25}
    ),
}
"""The recorded rollouts: B = 8 environments, :data:`STEPS` steps of seeded random actions with auto-reset."""
B = 8
STEPS = 150


def _update(h: hashlib._Hash, name: str, a: np.ndarray) -> None:
    a = np.ascontiguousarray(a)
    h.update(f"{name}{a.dtype.str}{a.shape}".encode())
    h.update(a.tobytes())


def trajectory_digest(case: str) -> str:
    """SHA-256 over the observations, rewards, flags and hashed state arrays of every step of ``case``."""
    spec = CASES[case]
    city = "default" if spec["map"] == "default" else random_city(*spec["map"][:2], seed=spec["map"][2])
    cfg = SimConfig.from_kwargs(n_evacuees=spec["n_evacuees"], rescuers=spec["rescuers"], **spec["set"])
    sim = Sim(B, map=city, config=cfg)
    sim.reset(101)
    rng = np.random.default_rng(7)
    h = hashlib.sha256()
    for t in range(STEPS + 1):
        if t:
            res = sim.step(rng.uniform(sim.action_low, sim.action_high, size=(B, sim.action_size)))
            _update(h, f"{t}.reward", res.reward)
            _update(h, f"{t}.ended", res.final_index)
        _update(h, f"{t}.vector", sim.obs_vector)
        _update(h, f"{t}.grid", sim.obs_grid)
        for name in HASHED_FIELDS:
            _update(h, f"{t}.{name}", getattr(sim.state, name))
    return h.hexdigest()


@pytest.mark.parametrize("case", list(CASES))
def test_crowd_trajectory_unchanged(case: str) -> None:
    expected = json.loads(DATA.read_text())
    assert trajectory_digest(case) == expected[case], f"crowd behaviour of {case!r} changed (see the docstring)"


def test_fire_margin_costs_are_the_near_fire_rule():
    """The guide's margin costs, computed once per env and step by dilation, are ``near_fire`` with radius 1.5."""
    from fireevac.core import kernels as K

    rng = np.random.default_rng(3)
    H, W = 9, 11
    burning = rng.random(H * W) < 0.08
    extra = np.empty(H * W)
    K.fire_margin_costs(burning, H, W, 4.0, extra)
    expected = [4.0 if K.near_fire(burning, H, W, i // W, i % W, 1.5) else 0.0 for i in range(H * W)]
    assert extra.tolist() == expected


if __name__ == "__main__":
    digests = {case: trajectory_digest(case) for case in CASES}
    print(json.dumps(digests, indent=2))
    if "--record" in sys.argv[1:]:
        DATA.write_text(json.dumps(digests, indent=2) + "\n")
