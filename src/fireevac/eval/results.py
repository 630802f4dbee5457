"""What an evaluation returns: one condition's raw per-episode arrays and one cell's three conditions.

Its own module so that the runner (:mod:`fireevac.eval.runner`), which
fills these, and the metrics (:mod:`fireevac.eval.metrics`), which read
them, do not import each other.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fireevac.eval.scenarios import effective_radii


@dataclass
class ConditionResult:
    """Raw per-episode results of one condition (arrays over E episodes, evacuee 0).

    ``in_view[e, t]`` and ``evac_pos[e, t]`` hold the observation after step t
    (t = 0 is the reset); past an episode's end ``in_view`` is False and the
    position stays where the episode ended.  Step counts follow the core:
    ``capture_step``/``safe_step``/``first_seen`` are -1 when it never happened.
    """

    condition: str
    seeds: np.ndarray
    steps: np.ndarray
    outcome: np.ndarray
    mode: np.ndarray
    capture_step: np.ndarray
    safe_step: np.ndarray
    first_seen: np.ndarray
    hazard_time: np.ndarray
    in_view: np.ndarray
    evac_pos: np.ndarray | None = None
    start: np.ndarray | None = None
    safe_zone: np.ndarray | None = None
    fire_origin: np.ndarray | None = None
    burning_cells: np.ndarray | None = None
    replays: dict[int, dict] = field(default_factory=dict)
    """Replays (:mod:`fireevac.render.replay`) of the episodes asked for, by episode seed."""
    per_evacuee: dict[str, np.ndarray] = field(default_factory=dict)
    """Every evacuee's results (the fields above are evacuee 0's): ``capture_step``,
    ``safe_step``, ``mode``, ``first_seen``, ``hazard_time`` (E, N), ``start`` and ``safe_zone``
    (E, N, 2) cells, ``in_view`` (E, T + 1, N); empty where the runner did not record them."""
    links: dict[str, np.ndarray] = field(default_factory=dict)
    """With imperfect sensing or links (spec section 9), per episode: ``delivery_rate`` (teammate
    messages delivered / sent) and ``mean_teammate_age`` (steps, the mean age of teammate data in
    the views), ``commands_lost`` and ``false_reports``; empty in the perfect world."""

    def __len__(self) -> int:
        return len(self.seeds)

    @property
    def n_evacuees(self) -> int:
        """N, the evacuees per episode (1 where :attr:`per_evacuee` is empty)."""
        return int(self.per_evacuee["mode"].shape[1]) if "mode" in self.per_evacuee else 1

    def evacuee(self, name: str, e: int) -> np.ndarray:
        """Evacuee e's values of field ``name`` over the episodes (``in_view``: (E, T + 1))."""
        if name in self.per_evacuee:
            return self.per_evacuee[name][:, :, e] if name == "in_view" else self.per_evacuee[name][:, e]
        if e != 0:
            raise IndexError(f"condition {self.condition!r} holds evacuee 0 only, asked for evacuee {e}")
        return getattr(self, name)


@dataclass
class CellResult:
    """One cell: a policy in one environment at one radius, the three conditions on the same seeds."""

    policy: str
    env: str
    radius: float
    t_max: int
    horizon: int
    results: dict[str, ConditionResult]
    records: list[dict] = field(default_factory=list)
    summary: dict = field(default_factory=dict)
    crowd: dict = field(default_factory=dict)
    """The crowd metrics of the rescue condition, any N (:func:`fireevac.eval.metrics.crowd_summary`)."""
    links: dict = field(default_factory=dict)
    """The rescue condition's link metrics (:func:`fireevac.eval.metrics.link_summary`); empty in
    the perfect world."""

    @property
    def pair_radius(self) -> float:
        """Radius of the start/safe-zone draw."""
        return effective_radii(self.env, self.radius)[0]

    @property
    def fire_radius(self) -> float:
        """Radius of the fire-origin draw."""
        return effective_radii(self.env, self.radius)[1]
