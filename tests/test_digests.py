"""Bit-exact behaviour of the core, recorded as digests.

Fixed-seed rollouts hash every observation, reward, termination flag and info
array they produce; the digests below were recorded on the core before its
redesign, so any change to what the simulator computes (a rule, a random draw,
the order of two updates) fails here.  Changing behaviour on purpose means
re-recording them (``python tests/test_digests.py`` prints the current ones)
and saying so in the commit.

Version 2 of the evacuee model (spec section 3, v2) changed the defaults on purpose.  Its new
effects have switches that give the v1 model exactly (``V1``: the first
implementation's herd and freezing values, panic-driven freezing off, rescuers
unseen by the evacuee, no fire margin on the guided path), so the rollouts keep their recorded digests under ``V1``:
the v2 code is proved to add its effects without touching anything else.  The
info keys that v2 added (``V2_INFO_KEYS``) are left out of those hashes.  The two
policy cells run on the defaults and were re-recorded with the v2 model.

The escort rule (``docs/model.md`` section 3.3) changed the crowd rollout on purpose, and only it:
an LLR escorts one evacuee at a time, so a busy LLR no longer intercepts (before, the evacuees it
met were guided by nobody); with one LLR and one evacuee nothing changes, and the other digests
are those recorded before.

The rollouts: ``VectorEnv`` with B = 8, 300 steps of seeded random actions with
same-step auto-reset, on the default map, on two generated maps and with a crowd
(three evacuees, a second LLR); and one Table I cell
(Env-I, r = 5, 20 episodes) of the scripted team and of the shipped policy.

The rollouts hash ``info`` in the layout it had when they were recorded (:func:`_recorded_layout`):
``final_obs`` and ``final_info`` on every step, without per-key masks, and ``episode_seed`` as
uint64.  ``VectorEnv`` now follows Gymnasium's conventions (those keys only on steps where an
episode ended, masks inside ``final_info``, ``episode_seed`` read as int64); the layout changed,
not a number the simulator computes, and mapping it back keeps the recorded digests.
"""

from __future__ import annotations

import hashlib
import json
import math
import sys

import numpy as np
import pytest

from fireevac.envs import VectorEnv
from fireevac.eval.runner import EvalConfig, evaluate_cell
from fireevac.world.generate import random_city

STEPS = 300
B = 8
V1 = {
    "evacuee__herd_turn_std": 3 * math.pi / 4,
    "evacuee__freeze_speed": 0.75,
    "evacuee__freeze_panic": 1.0,
    "evacuee__rescuer_calm": 0.0,
    "evacuee__rescuer_pull": 0.0,
    "llr__guide_fire_margin": 0.0,
}
"""The settings under which the v2 model is the v1 model the rollout digests were recorded on."""
V2_INFO_KEYS = frozenset({"evacuee_rescuer_memory", "evacuee_rescuer_memory_step"})
"""Info keys added by the v2 model, not part of the v1 digests."""

EXPECTED = {
    "default": "2550c7e0ca37f7b0c66541f5125ecea9ad95ce85c2015ba3578958d333d96a3d",
    "random-19x23-s4": "739bcd60bbb2e83763496ca42a878f3c25b7a418111033a5f78dbf63150c5162",
    "random-31x27-s11": "58d4826b161e8cc3ca783506e887414dba8fee318e0c66600008beaf9401bcb3",
    "crowd-default": "7369b7f4723bb8142f5b790be57a4638469b6b104c44169fedfbdbd0b3b69e17",
    "cell-scripted": "a2fe1ed585c70d8f8263eba8036ad020e8c9b2710674680a9d4064abba95f482",
    "cell-trained": "de420800c006412d8102a74d42bae1c5c944ab49133dcddbfedb9bd41428798b",
}


def _update(h: hashlib._Hash, name: str, value: object) -> None:
    """Feed one named value into the hash: arrays by dtype, shape and bytes."""
    h.update(name.encode())
    if isinstance(value, dict):
        for k in sorted(value):
            _update(h, f"{name}.{k}", value[k])
    elif isinstance(value, np.ndarray) and value.dtype == object:
        for i, v in enumerate(value):
            _update(h, f"{name}[{i}]", v)
    elif isinstance(value, np.ndarray):
        a = np.ascontiguousarray(value)
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    elif value is None:
        h.update(b"None")
    else:
        h.update(repr(value).encode())


def _map(name: str):
    if name in ("default", "crowd-default"):
        return "default"
    _, size, seed = name.split("-")
    height, width = (int(x) for x in size.split("x"))
    return random_city(height, width, seed=int(seed[1:]))


def rollout_digest(name: str) -> str:
    """SHA-256 over a 300-step B = 8 random-action rollout with auto-reset on map ``name``."""
    # beyond the paper's team: three evacuees (herd neighbours) and a second LLR
    crowd = {"n_evacuees": 3, "rescuers": ("hlr", "llr", "llr")} if name.startswith("crowd") else {}
    env = VectorEnv(B, map=_map(name), seed=17, autoreset_mode="SameStep", **crowd, **V1)
    rng = np.random.default_rng(23)
    low, high = env.single_action_space.low, env.single_action_space.high
    h = hashlib.sha256()
    obs, info = env.reset()
    _update(h, "reset.obs", obs)
    _update(h, "reset.info", _v1_info(_recorded_layout(info, final=False)))
    for t in range(STEPS):
        actions = rng.uniform(low, high, size=(B, len(low))).astype(np.float32)
        obs, reward, terminated, truncated, info = env.step(actions)
        for key, value in (("obs", obs), ("reward", reward), ("terminated", terminated), ("truncated", truncated)):
            _update(h, f"{t}.{key}", value)
        _update(h, f"{t}.info", _v1_info(_recorded_layout(info)))
    return h.hexdigest()


def _recorded_layout(info: dict, final: bool = True) -> dict:
    """``info`` of a same-step ``VectorEnv`` in the layout the digests were recorded with: the
    uint64 ``episode_seed``, and (with ``final``) ``final_obs``, ``final_info`` and their masks
    on every step, ``final_info`` without its per-key masks."""
    out = {k: v for k, v in info.items() if k not in ("final_obs", "_final_obs", "final_info", "_final_info")}
    out["episode_seed"] = info["episode_seed"].view(np.uint64)
    if not final:
        return out
    mask = info.get("_final_obs", np.zeros(B, dtype=np.bool_))
    final_info = info.get("final_info", {k: np.zeros_like(v) for k, v in out.items()})
    final_info = {k: v for k, v in final_info.items() if not k.startswith("_")}
    final_info["episode_seed"] = final_info["episode_seed"].view(np.uint64)
    final_obs = info.get("final_obs", np.full(B, None, dtype=object))
    out.update({"final_obs": final_obs, "_final_obs": mask, "final_info": final_info, "_final_info": mask.copy()})
    return out


def _v1_info(info: dict) -> dict:
    """``info`` (and its ``final_info``) without the keys the v2 model added."""
    return {k: _v1_info(v) if isinstance(v, dict) else v for k, v in info.items() if k not in V2_INFO_KEYS}


def cell_digest(policy: str) -> str:
    """SHA-256 over the per-episode records and the summary of one Env-I cell (r = 5, 20 episodes)."""
    cell = evaluate_cell(policy, "I", 5.0, eval_config=EvalConfig(episodes=20, batch_size=20))
    text = json.dumps({"records": cell.records, "summary": cell.summary}, sort_keys=True, default=repr)
    return hashlib.sha256(text.encode()).hexdigest()


def digest(name: str) -> str:
    return cell_digest(name.split("-", 1)[1]) if name.startswith("cell-") else rollout_digest(name)


@pytest.mark.parametrize("name", list(EXPECTED))
def test_digest_unchanged(name: str) -> None:
    assert digest(name) == EXPECTED[name], f"behaviour of {name!r} changed (see this module's docstring)"


if __name__ == "__main__":
    for n in sys.argv[1:] or EXPECTED:
        print(f'    "{n}": "{digest(n)}",')
