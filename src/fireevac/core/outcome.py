"""Evacuee modes, episode outcome codes and the one rule that ranks an outcome.

A leaf module: the core's termination and the evaluation metrics both call
:func:`outcome_code`, so an episode's outcome is ranked the same way everywhere
(the metrics pass what happened within the rescuers' mission window, the core
what happened in the episode); the environments report the core's outcome.
"""

from __future__ import annotations

from numba import njit

SELF, GUIDED, SAFE, CASUALTY = 0, 1, 2, 3
"""Evacuee modes (spec section 3)."""
MODE_NAMES = ("self", "guided", "safe", "casualty")
"""Names of the evacuee modes in ``info["mode"]``."""
RUNNING, INTERCEPTED, REACHED_SAFETY, DIED, TRUNCATED = 0, 1, 2, 3, 4
"""Episode outcome codes."""
OUTCOME_NAMES = ("running", "intercepted", "safe", "casualty", "truncated")
"""Names of the outcome codes in ``info["outcome"]``."""


@njit(cache=True)
def outcome_code(died, intercepted, all_safe, truncated):
    """The outcome of an episode: a casualty outranks an interception, which
    outranks every evacuee reaching safety alone; otherwise truncated (or still
    running).  ``died``: an evacuee died; ``intercepted``: one was intercepted;
    ``all_safe``: every evacuee is safe; ``truncated``: the step limit was hit."""
    if died:
        return DIED
    if intercepted:
        return INTERCEPTED
    if all_safe:
        return REACHED_SAFETY
    return TRUNCATED if truncated else RUNNING
