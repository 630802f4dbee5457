"""Wider digests of the policies' behaviour: more episodes than ``test_digests.py``.

``test_digests.py`` was recorded before the core redesign and covers 20 episodes of each
policy; these cover 200 episodes of the scripted team in Env-IV at r = 5, recorded after
the scripted team's belief took the core's own evacuee rules, and re-recorded for the v2 evacuee
model (spec section 3, v2) and the scripted team without privileged knowledge (spec section 6), so
that later refactors keep it bit-exact too.  ``python tests/test_digests_wide.py`` prints them.
"""

from __future__ import annotations

import hashlib
import json
import sys

import pytest

from fireevac.eval.runner import EvalConfig, evaluate_cell

EXPECTED = {
    "scripted-IV": "96343713607c9524e7050447a567170dc0489bec29cef6b0636f1a09c01b9473",
}


def digest(name: str) -> str:
    policy, env = name.split("-")
    cell = evaluate_cell(policy, env, 5.0, eval_config=EvalConfig(episodes=200, batch_size=100))
    text = json.dumps({"records": cell.records, "summary": cell.summary}, sort_keys=True, default=repr)
    return hashlib.sha256(text.encode()).hexdigest()


@pytest.mark.parametrize("name", list(EXPECTED))
def test_wide_digest_unchanged(name: str) -> None:
    assert digest(name) == EXPECTED[name], f"behaviour of {name!r} changed (see this module's docstring)"


if __name__ == "__main__":
    for n in sys.argv[1:] or EXPECTED:
        print(f'    "{n}": "{digest(n)}",')
