"""The self-evacuating evacuee's step has one home, ``core.evacuee.evacuee_step``: the core's
kernel takes it with the truth, the scripted team's particles with what the team believes.

The first test runs the core and the team as Python (``NUMBA_DISABLE_JIT=1``, in a subprocess)
with the shared function wrapped by a recorder in both callers' modules: each caller must take
every decision through it and keep what it returns, so a caller that re-implemented the sequence
(or a part of it) fails.  The second feeds one set of inputs to the compiled function directly
and to a compiled particle, which must decide the same.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from fireevac.config import EvacueeConfig
from fireevac.core.evacuee import Perception, evacuee_params, evacuee_step
from fireevac.policies.scripted import propagate_particles, static_route_velocity

_SRC = Path(__file__).resolve().parents[1] / "src"
_DR, _DC = (0, -1, -1, -1, 0, 1, 1, 1), (1, 1, 0, -1, -1, -1, 0, 1)

_RECORD = r"""
import json, math
import numpy as np
from fireevac.config import SimConfig
from fireevac.core import evacuee, kernels
from fireevac.core.sim import Sim
from fireevac.policies import scripted
from fireevac.world.generate import random_city

calls = {"kernel": [], "particles": []}


def recorder(name):
    def step(prm, gamma, seen, z2, z4, u, velocity, route, passable, H, W, r, c):
        out = evacuee.evacuee_step(prm, gamma, seen, z2, z4, u, velocity, route, passable, H, W, r, c)
        calls[name].append(dict(seen=[float(x) for x in seen], r=int(r), c=int(c), k=int(out[0]),
                                panic=float(out[1]), factors=[float(x) for x in out[2]], prm=list(prm),
                                e=int(route[4]) if name == "kernel" else -1))
        return out
    return step


kernels.evacuee_step = recorder("kernel")
scripted.evacuee_step = recorder("particles")
sim = Sim(1, map=random_city(10, 10, seed=3), config=SimConfig(n_evacuees=3))
team = scripted.ScriptedTeam(sim, scripted.ScriptedConfig(crowd_particles=4))
sim.reset(seeds=5)
rng = np.random.default_rng(0)
steps, first = [], np.ones(1, dtype=bool)
for _ in range(6):
    obs = {"vector": sim.obs_vector.copy(), "grid": sim.obs_grid.copy()}
    calls["particles"].clear()
    team.act(obs, first)
    first[:] = False
    # the one-step prediction of every track: the particles' recorded decisions, in order
    particles = dict(calls=list(calls["particles"]), cell=team.p_cell.tolist(), n_cell=team.n_cell.tolist(),
                     n_panic=team.n_panic.tolist(), W=team.W)
    calls["kernel"].clear()
    pos, mode = sim.state.evac_pos[0].copy(), sim.state.mode[0].copy()
    sim.step(rng.uniform(sim.action_low, sim.action_high, size=(1, sim.action_size)), auto_reset=False)
    steps.append(dict(kernel=list(calls["kernel"]), particles=particles, pos=pos.tolist(), mode=mode.tolist(),
                      after=sim.state.evac_pos[0].tolist(), panic=sim.state.panic[0].tolist(),
                      factors=sim.state.panic_factors[0].tolist(), params=list(sim.params.evacuee)))
    if sim.state.done[0]:
        break
print(json.dumps(steps))
"""


def _recorded_steps() -> list[dict]:
    env = dict(os.environ, NUMBA_DISABLE_JIT="1", PYTHONPATH=f"{_SRC}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    done = subprocess.run([sys.executable, "-c", _RECORD], env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.splitlines()[-1])


def test_kernel_and_particles_take_every_decision_through_the_evacuee_step():
    steps = _recorded_steps()
    assert len(steps) >= 3
    kernel_calls = particle_calls = 0
    for s in steps:
        # the kernel: one call per self-evacuating evacuee, whose result is what the state keeps
        evacuees = [call["e"] for call in s["kernel"]]
        assert len(set(evacuees)) == len(evacuees) and all(s["mode"][e] == 0 for e in evacuees)
        for call in s["kernel"]:
            kernel_calls += 1
            e = call["e"]
            assert (call["r"], call["c"]) == tuple(s["pos"][e]) and call["prm"] == s["params"]
            assert s["panic"][e] == call["panic"] and s["factors"][e] == call["factors"]
            dr, dc = s["after"][e][0] - call["r"], s["after"][e][1] - call["c"]
            if call["k"] < 0:
                assert (dr, dc) == (0, 0)
            else:  # it took the step (unless an interception by its move held it: not in this run)
                assert (dr, dc) == (_DR[call["k"]], _DC[call["k"]])
        # the particles: one call per particle of every track, in order, whose result is the one-step
        # prediction (the LLRs' interception may roll some of them further: later calls)
        p = s["particles"]
        W = p["W"]
        flat_cells = [c for row in p["cell"] for c in row]
        assert len(p["calls"]) >= len(flat_cells)
        n_cells, n_panics = [c for row in p["n_cell"] for c in row], [x for row in p["n_panic"] for x in row]
        first_calls = p["calls"][: len(flat_cells)]
        for call, cell, n_cell, n_panic in zip(first_calls, flat_cells, n_cells, n_panics, strict=True):
            particle_calls += 1
            assert (call["r"], call["c"]) == (cell // W, cell % W) and call["prm"] == s["params"]
            seen = dict(zip(Perception._fields, call["seen"], strict=True))
            # what the team believes: alone, no rescuer calming or pulling it
            assert seen["neighbours"] == 0 and seen["rescuer_in_view"] == 0 and seen["remembered"] == 0
            assert call["panic"] == n_panic
            k = call["k"]
            assert n_cell == (cell if k < 0 else cell + _DR[k] * W + _DC[k])
    assert kernel_calls > 5 and particle_calls > 20


def test_a_particle_decides_as_the_evacuee_step_on_the_same_inputs():
    """Open 9 x 9 map, no fire, a particle on the centre heading for the corner (0, 0): the compiled
    particle's move and panic equal the shared function's, called directly with the same numbers
    (d1 and v_opt as float32, as the team's tables hold them), for freezing and moving draws."""
    H = W = 9
    n, c0 = H * W, 4 * W + 4
    prm = evacuee_params(EvacueeConfig(), H, W)
    d1 = np.full((1, n), 0.75, dtype=np.float32)
    vx, vy = np.full((1, n), -0.70710677, dtype=np.float32), np.full((1, n), 0.70710677, dtype=np.float32)
    passable = np.ones(n, dtype=np.bool_)
    rng = np.random.default_rng(4)
    moved = frozen = 0
    for _ in range(40):
        herd, panic, z, u = rng.uniform(-math.pi, math.pi), rng.uniform(0, 1), rng.normal(size=3), rng.uniform()
        heading = herd + prm.herd_turn_std * z[0]
        seen = Perception(np.float64(d1[0, c0]), False, False, 0, 0.0, 0.0, 0.0, 0.0, heading, 0.0, 0.0, False)
        k, want_panic, _ = evacuee_step(prm, panic, seen, z[1], z[2], u, static_route_velocity, (vx, vy, 0, c0),
                                        passable, H, W, 4, 4)  # fmt: skip
        out = np.empty((1, 1), dtype=np.int64), np.empty((1, 1)), np.empty((1, 1))
        propagate_particles(prm, np.full((1, 1), c0), np.zeros((1, 1), dtype=np.int64), np.full((1, 1), herd),
                            np.full((1, 1), panic), (z.reshape(1, 3), np.full((1, 1), u)),
                            np.zeros((1, n), dtype=np.bool_), np.zeros((1, n), dtype=np.bool_), passable, (vx, vy),
                            d1, H, W, out)  # fmt: skip
        assert out[2][0, 0] == want_panic and out[1][0, 0] == heading
        want_cell = c0 if k < 0 else c0 + _DR[k] * W + _DC[k]
        assert out[0][0, 0] == want_cell
        moved += k >= 0
        frozen += k < 0
    assert moved > 5 and frozen > 5
