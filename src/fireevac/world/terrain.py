"""Terrain types and the per-agent accessibility/viewability table (spec section 1)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

OPEN, TYPE_I, TYPE_II, TYPE_III, TYPE_IV = 0, 1, 2, 3, 4
"""Terrain codes stored in a map's ``terrain`` array."""

TERRAIN_CHARS = {".": OPEN, "#": TYPE_I, "T": TYPE_II, "A": TYPE_III, "I": TYPE_IV}
"""Map-file character of each terrain code."""

HLR, LLR, EVACUEE = 0, 1, 2
"""Agent-kind rows of the terrain table."""

AGENT_KINDS = ("hlr", "llr", "evacuee")


@dataclass(frozen=True)
class TerrainTable:
    """Accessibility and viewability of each terrain for each agent kind.

    Rows are agent kinds (hlr, llr, evacuee), columns terrain codes (open, I,
    II, III, IV).  The default is the table of spec section 1; a user can pass
    another (for instance one read from a file with :meth:`from_dict`).
    """

    access: tuple[tuple[bool, ...], ...] = (
        (True, True, True, True, True),  # HLR flies over everything
        (True, False, True, False, False),  # LLR: open and Type II
        (True, False, True, True, True),  # evacuee: all but Type I
    )
    """access[kind][terrain]: may the agent occupy the cell?"""
    view: tuple[tuple[bool, ...], ...] = (
        (True, False, False, False, False),  # HLR sees only open ground
        (True, False, True, True, False),  # LLR: open, II, III
        (True, False, True, True, True),  # evacuee: all but Type I
    )
    """view[kind][terrain]: can the agent detect another agent in or through the cell?"""

    def __post_init__(self) -> None:
        for name in ("access", "view"):
            table = getattr(self, name)
            if len(table) != 3 or any(len(row) != 5 for row in table):
                raise ValueError(f"terrain table {name!r} must be 3 agent kinds x 5 terrains")

    def access_array(self) -> np.ndarray:
        """(3, 5) boolean array of :attr:`access`."""
        return np.array(self.access, dtype=np.bool_)

    def view_array(self) -> np.ndarray:
        """(3, 5) boolean array of :attr:`view`."""
        return np.array(self.view, dtype=np.bool_)

    @classmethod
    def from_dict(cls, data: dict) -> TerrainTable:
        """Build from ``{"access": {"hlr": [5 bools], ...}, "view": {...}}``."""
        rows = {}
        for name in ("access", "view"):
            part = data[name]
            rows[name] = tuple(tuple(bool(v) for v in part[k]) for k in AGENT_KINDS)
        return cls(**rows)
