"""Whether two simulations of one seed live in the same world: a check shared by the tests of the
degraded and the randomised sensing and links (their draws must not touch fire, evacuees or scenario)."""

from __future__ import annotations

import numpy as np

from fireevac.config import SimConfig
from fireevac.core.sim import Sim


def assert_same_world(settings: list[dict], B: int = 16, seed: int = 11, steps: int = 30) -> None:
    """Rescuers that stay put (zero actions): the simulations of ``settings`` (``SimConfig.from_kwargs``
    keywords), reset on ``seed``, start alike (evacuees, safe zones, fire origins) and then burn,
    move the evacuees and hold the rescuers alike for ``steps`` steps."""
    out = []
    for kw in settings:
        sim = Sim(B, config=SimConfig.from_kwargs(**kw))
        sim.reset(seed)
        start = sim.info()
        trace = []
        for _ in range(steps):
            sim.step(np.zeros((sim.num_envs, len(sim.action_low))), auto_reset=False)
            trace.append((sim.state.burning.copy(), sim.state.evac_pos.copy(), sim.state.resc_pos.copy()))
        out.append((start, trace))
    (s0, a), *rest = out
    for s1, b in rest:
        for k in ("evacuee_pos", "safe_zone", "fire_origin"):
            np.testing.assert_array_equal(s0[k], s1[k], err_msg=k)
        for x, y in zip(a, b, strict=True):
            for u, v in zip(x, y, strict=True):
                np.testing.assert_array_equal(u, v)
