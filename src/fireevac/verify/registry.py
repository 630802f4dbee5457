"""The registry of verification tests: what each checks, its criterion, and the items that do not apply.

A :class:`VerifyTest` pairs a *measure* (runs episodes, returns the measured values as a dict) with a
*judge* (the criterion: the measured dict -> pass or fail).  Keeping the two apart lets a unit test
feed a fabricated measurement to the judge and see the criterion fail.  :data:`TESTS` is filled by
:func:`register` in :mod:`fireevac.verify.tests`; :data:`NOT_APPLICABLE` lists the clauses of the
three sources that this model cannot be tested on, each with its reason.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any


@dataclass
class Context:
    """What every measure is given: the size of the run and where figures go."""

    quick: bool = False
    """Fewer episodes (the default test run's suite)."""
    figures: dict[str, Callable[[Any], None]] = field(default_factory=dict)
    """Figures to write: file name -> function drawing it into a path (filled by the measures)."""
    progress: Callable[[int], None] | None = None
    """Called with the number of episodes that just finished."""

    def episodes(self, full: int, quick: int) -> int:
        """``quick`` episodes in a quick run, else ``full``."""
        return quick if self.quick else full

    def tick(self, n: int) -> None:
        """Report ``n`` finished episodes."""
        if self.progress is not None:
            self.progress(n)


@dataclass(frozen=True)
class VerifyTest:
    """One verification test."""

    id: str
    """Short id, after its main source (``RiMEA-1``, ``NIST-4.1``, ``ISO-5.4-casualty``)."""
    standard: str
    """Its source(s) and clause(s)."""
    title: str
    """What it is, in a few words."""
    checks: str
    """What it checks, on which map and scenario."""
    criterion: str
    """The pass criterion, in words (the judge implements it)."""
    measure: Callable[[Context], dict]
    """Runs the test: the measured values (JSON-serialisable)."""
    judge: Callable[[dict], bool]
    """The criterion: pass (True) or fail for a measurement."""
    episodes: tuple[int, int] = (0, 0)
    """Episodes it runs (full, quick), for the progress bar."""
    details: Callable[[dict], str] | None = None
    """A Markdown section of the report drawn from the measurement (e.g. a table), if any."""


@dataclass(frozen=True)
class NotApplicable:
    """A clause of a source that does not apply to this model, and why."""

    clause: str
    what: str
    reason: str


TESTS: list[VerifyTest] = []
"""Every test, in report order."""


def register(test: VerifyTest) -> VerifyTest:
    """Add ``test`` to :data:`TESTS` (an id used twice is refused)."""
    if any(t.id == test.id for t in TESTS):
        raise ValueError(f"verification test {test.id!r} is registered twice")
    TESTS.append(test)
    return test


def run_test(test: VerifyTest, ctx: Context) -> dict:
    """Run ``test``: its row of ``results.json`` (``id``, ``standard``, ``title``, ``checks``,
    ``criterion``, ``measured``, ``passed``)."""
    measured = test.measure(ctx)
    return {
        "id": test.id, "standard": test.standard, "title": test.title, "checks": test.checks,
        "criterion": test.criterion, "measured": measured, "passed": bool(test.judge(measured)),
    }  # fmt: skip


_WAITS = (
    "in the paper's model agents occupy no space; with a cell capacity (crowd.cell_capacity, the tests RiMEA-9, "
    "RiMEA-12 and NIST-5.2) an evacuee whose next cell is full waits, and its route stays the shortest to its safe "
    "zone whatever the crowd"
)

NOT_APPLICABLE: list[NotApplicable] = [
    NotApplicable("NIST Verif.1.1, RiMEA 5", "pre-evacuation / pre-movement time distribution",
                  "every evacuee starts moving at step 1; the model has no pre-movement time (panic-driven "
                  "freezing is a per-step behaviour, not a delay drawn per person)"),
    NotApplicable("NIST Verif.2.2, RiMEA 2, RiMEA 3, RiMEA 13, ISO 20414 5.2 (stairs)", "walking on stairs",
                  "one floor on a 2D grid: there are no stairs"),
    NotApplicable("NIST Verif.2.4, RiMEA 7, ISO 20414 5.2 (demographics)", "assigned demographics and speed "
                  "distributions", "every evacuee walks one cell per step; the model has no age, sex or "
                  "speed distribution"),
    NotApplicable("NIST Verif.2.5", "reduced visibility and walking speed", "the fire has no smoke: vision is "
                  "blocked only by Type I cells and speed does not depend on visibility"),
    NotApplicable("NIST Verif.2.6", "occupant incapacitation (toxicity)", "there is no fractional effective "
                  "dose: an evacuee dies only when its own cell ignites (checked by ISO-5.4-casualty); the time "
                  "in the hazard zone is recorded, not integrated into a dose"),
    NotApplicable("NIST Verif.2.7", "elevator usage", "no elevators"),
    NotApplicable("NIST Verif.2.8", "horizontal counter-flows", _WAITS + ": it never sidesteps or swaps "
                  "places, so two opposing streams in a corridor jam where they meet; the model has no counter-flow "
                  "behaviour to measure"),
    NotApplicable("NIST Verif.2.9", "group behaviours", "no groups or families; the herd (social influence) is "
                  "tested by NIST-3.2"),
    NotApplicable("NIST Verif.2.10", "people with reduced mobility", "one walking speed for everyone"),
    NotApplicable("NIST Verif.3.3", "affiliation (familiar routes)", "every evacuee knows the whole map; only "
                  "its knowledge of the fire is partial"),
    NotApplicable("RiMEA 4", "fundamental diagram (speed against density)", "an evacuee's speed does not "
                  "depend on density: it steps one cell or, with a cell capacity, waits at a full cell; the "
                  "capacity bounds a door's flow (NIST-5.2) but gives no speed-density relation to compare with "
                  "a fundamental diagram"),
    NotApplicable("RiMEA 14", "route choice between a short congested and a long free route",
                  _WAITS + ": it takes the shortest route (checked by RiMEA-10 and NIST-4.1) and never weighs a "
                  "congested route against a longer free one"),
    NotApplicable("RiMEA 1 (metric travel time)", "walking speed of 1.33 m/s over 40 m", "the grid has no metric "
                  "scale of time: RiMEA-1 checks the model's own speed, one cell per step"),
]  # fmt: skip
"""The clauses of the three sources that do not apply, with the reason (the report lists them)."""
