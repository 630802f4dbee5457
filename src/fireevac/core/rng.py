"""Random streams of the core: SplitMix64, one state word per environment and stream.

An episode's seed is hashed with a stream id into the seed of each stream
(fire, evacuee, scenario, next episode; the sensing and the communication links
of spec section 9, and the per-episode draw of their settings), so every stream
of an episode depends on its seed alone and streams never share draws: a run with imperfect sensing or links shares the
fire, the evacuees and the scenario with the perfect run of the same seed.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_S30, _S27, _S31, _S11 = np.uint64(30), np.uint64(27), np.uint64(31), np.uint64(11)
STREAM_FIRE, STREAM_EVACUEE, STREAM_SCENARIO, STREAM_NEXT = 1, 2, 3, 4
STREAM_SENSING, STREAM_COMMS = 5, 6
STREAM_RANDOMIZE = 7


@njit(cache=True, inline="always")
def _mix(z):
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    return z ^ (z >> _S31)


@njit(cache=True)
def derive_seed(seed, stream):
    """Seed of one stream of an episode: a hash of (episode seed, stream id)."""
    return _mix(np.uint64(seed) + _GOLDEN * np.uint64(stream + 1))


@njit(cache=True, inline="always")
def rand_u01(rng, b):
    """Uniform in [0, 1) from stream word ``rng[b]``."""
    rng[b] += _GOLDEN
    return (_mix(rng[b]) >> _S11) * (1.0 / 9007199254740992.0)


@njit(cache=True, inline="always")
def rand_normal(rng, b):
    """Standard normal (Box-Muller, two uniforms per draw)."""
    u1 = 1.0 - rand_u01(rng, b)
    u2 = rand_u01(rng, b)
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)


@njit(cache=True, inline="always")
def rand_int(rng, b, n):
    """Uniform integer in [0, n)."""
    k = int(rand_u01(rng, b) * n)
    return k if k < n else n - 1


@njit(cache=True)
def next_episode_seed(seeds):
    """Seeds of the episodes that follow ``seeds`` (auto-reset)."""
    out = np.empty_like(seeds)
    for j in range(seeds.shape[0]):
        out[j] = derive_seed(seeds[j], STREAM_NEXT)
    return out


@njit(cache=True)
def derive_seeds(seeds, stream):
    """:func:`derive_seed` of every seed of ``seeds`` (uint64) for one stream."""
    out = np.empty_like(seeds)
    for j in range(seeds.shape[0]):
        out[j] = derive_seed(seeds[j], stream)
    return out


@njit(cache=True)
def uniform_block(rng, idx, out):
    """Fill row ``j`` of ``out`` (``(len(idx), k)`` float64) with the next ``k`` uniforms in [0, 1)
    of stream word ``rng[idx[j]]``."""
    for j in range(idx.shape[0]):
        b = idx[j]
        for q in range(out.shape[1]):
            out[j, q] = rand_u01(rng, b)
