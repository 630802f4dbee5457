"""Test-wide settings.

The property tests (Hypothesis) draw their examples from a fixed seed by default, so that a run of the
suite is the same every time: a property that fails, fails on every run and in CI, not now and then.
``FIREEVAC_FUZZ_EXPLORE=1`` draws new examples each run (Hypothesis' own default), to search further."""

from __future__ import annotations

import os

from hypothesis import settings

settings.register_profile("fixed", derandomize=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile("explore" if os.environ.get("FIREEVAC_FUZZ_EXPLORE") else "fixed")
