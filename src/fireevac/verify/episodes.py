"""Episodes of the self-evacuating evacuee (no rescuers) with every step kept: the raw material of the tests.

:func:`run_trace` runs the policy-free conditions of the evaluation (``rational``: panic held at 0;
``panic``: the panic model on; :func:`fireevac.eval.runner.condition_config`) on a verification
map and scenario and records, per step, where every evacuee is, its mode, panic and velocity, and
which cells burn.  The maps are small, so the whole history fits in memory.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from importlib import resources
from pathlib import Path

import numpy as np

from fireevac.config import SimConfig
from fireevac.core.outcome import MODE_NAMES
from fireevac.core.sim import Sim
from fireevac.eval.runner import condition_config
from fireevac.policies.registry import make_policy
from fireevac.rollout import Step, rollout
from fireevac.world.maps import CityMap
from fireevac.world.scenario import Scenario, resolve

HORIZON = 200
"""Steps an episode may run (the evaluation horizon, spec section 6)."""


def data_path(name: str) -> Path:
    """The shipped verification map ``name`` (``data/verify/<name>.txt``; its scenario lies next to it)."""
    return Path(str(resources.files("fireevac") / "data" / "verify" / f"{name}.txt"))


@cache
def shipped(name: str) -> tuple[CityMap, Scenario]:
    """The verification map ``name`` and its scenario, validated; ``"default"`` is the package's default city."""
    return resolve("default" if name == "default" else data_path(name))


@dataclass
class Trace:
    """Every step of ``E`` episodes of ``N`` evacuees on an ``H x W`` map (index 0: the start)."""

    seeds: np.ndarray
    pos: np.ndarray
    """``(E, T + 1, N, 2)`` cells; after an episode ends its last position repeats."""
    mode: np.ndarray
    """``(E, T + 1, N)`` mode codes (``fireevac.core.outcome.MODE_NAMES``)."""
    panic: np.ndarray
    """``(E, T + 1, N)`` gamma."""
    vel: np.ndarray
    """``(E, T + 1, N, 2)`` the evacuee's desired velocity of the step."""
    burning: np.ndarray
    """``(E, T + 1, H * W)`` burning cells."""
    goal: np.ndarray
    """``(E, N, 2)`` each evacuee's safe zone."""
    safe_step: np.ndarray
    """``(E, N)`` step it reached safety, -1 never."""
    hazard_time: np.ndarray
    """``(E, N)`` steps spent in the hazard zone."""
    steps: np.ndarray
    """``(E,)`` steps the episode ran."""
    H: int
    W: int

    @property
    def casualty(self) -> np.ndarray:
        """``(E, N)``: died in the fire."""
        return self.mode[:, -1] == MODE_NAMES.index("casualty")

    @property
    def safe(self) -> np.ndarray:
        """``(E, N)``: reached its safe zone."""
        return self.safe_step > 0


def run_trace(
    condition: str,
    city: CityMap,
    scenario: Scenario,
    seeds: np.ndarray | range,
    *,
    horizon: int = HORIZON,
    batch_size: int = 100,
    progress=None,
    **settings,
) -> Trace:
    """Run ``condition`` (``"rational"`` or ``"panic"``) with the simulation settings ``settings``
    (``SimConfig`` keywords, e.g. ``fire__p_fire=0``) on ``seeds``; ``progress(n)`` after each batch."""
    seeds = np.asarray(seeds, dtype=np.uint64)
    cfg = condition_config(condition, SimConfig.from_kwargs(**settings), horizon)
    E, T, N, HW = len(seeds), horizon, cfg.n_evacuees, city.shape[0] * city.shape[1]
    tr = Trace(
        seeds=seeds, pos=np.zeros((E, T + 1, N, 2), np.int64), mode=np.zeros((E, T + 1, N), np.int8),
        panic=np.zeros((E, T + 1, N)), vel=np.zeros((E, T + 1, N, 2)), burning=np.zeros((E, T + 1, HW), bool),
        goal=np.zeros((E, N, 2), np.int64), safe_step=np.zeros((E, N), np.int64),
        hazard_time=np.zeros((E, N), np.int64), steps=np.zeros(E, np.int64), H=city.shape[0], W=city.shape[1],
    )  # fmt: skip
    sim = None
    for lo in range(0, E, batch_size):
        hi = min(E, lo + batch_size)
        if sim is None or sim.num_envs != hi - lo:
            sim = Sim(hi - lo, map=city, scenario=scenario, config=cfg)
            team = make_policy("none", sim, seed=0)
        s = sim.state
        sim.reset(seeds[lo:hi])

        def keep(k: int, s=s, lo=lo, hi=hi) -> None:
            tr.pos[lo:hi, k], tr.mode[lo:hi, k], tr.panic[lo:hi, k] = s.evac_pos, s.mode, s.panic
            tr.vel[lo:hi, k], tr.burning[lo:hi, k] = s.evac_vel, s.burning

        keep(0)

        def on_step(step: Step) -> None:
            keep(step.index)

        k = rollout(sim, team, on_step=on_step)
        for name in ("pos", "mode", "panic", "vel", "burning"):
            arr = getattr(tr, name)
            arr[lo:hi, k + 1 :] = arr[lo:hi, k : k + 1]
        info = sim.info()
        tr.goal[lo:hi], tr.safe_step[lo:hi] = info["safe_zone"], info["safe_step"]
        tr.hazard_time[lo:hi], tr.steps[lo:hi] = info["hazard_time"], info["t"]
        if progress is not None:
            progress(hi - lo)
    return tr


def transformed(city: CityMap, scenario: Scenario, *, shift: tuple[int, int] = (0, 0), pad: tuple[int, int] = (0, 0),
                mirror: bool = False, fill: str = "#") -> tuple[CityMap, Scenario]:  # fmt: skip
    """``city`` and ``scenario`` mirrored left to right (``mirror``), then placed at offset ``shift`` in a
    map ``pad`` cells taller and wider filled with ``fill``: the same world, moved."""
    from fireevac.world.maps import parse_map

    rows = city.to_text().splitlines()
    rows = [r for r in rows if r and not r.startswith(";")]
    W = len(rows[0])
    if mirror:
        rows = [r[::-1] for r in rows]
    H2, W2 = len(rows) + pad[0], W + pad[1]
    grid = [[fill] * W2 for _ in range(H2)]
    for i, row in enumerate(rows):
        grid[i + shift[0]][shift[1] : shift[1] + W] = list(row)
    moved = parse_map("\n".join("".join(r) for r in grid) + "\n", name=f"{city.name}-moved")

    def cells(a: np.ndarray) -> np.ndarray:
        a = np.array(a, dtype=np.int64).reshape(-1, 2)
        if mirror:
            a[:, 1] = W - 1 - a[:, 1]
        return a + np.array(shift)

    pairs = np.concatenate([cells(scenario.pairs[:, :2]), cells(scenario.pairs[:, 2:])], axis=1)
    starts = {k: tuple(int(v) for v in cells(p)[0]) for k, p in scenario.rescuer_starts.items()}
    return moved, Scenario(cells(scenario.fire_origins), pairs, starts, name=f"{scenario.name}-moved")
