"""Per-scene random streams: xoshiro256** states seeded from ``numpy.random.SeedSequence``.

Each scene owns a state (4 × uint64); :func:`draw_uniforms` (the Python-side draws) and the
kernels (:func:`next_uniform`) advance it in the same order, so every path consumes
identical numbers, and a scene's numbers do not depend on how many scenes run beside it.
"""

from __future__ import annotations

import math

import numpy as np

from colav_env._jit import inline, jit

__all__ = ["seed_states", "next_uniform", "normal_pair", "draw_uniforms"]


def seed_states(seeds) -> np.ndarray:
    """(B, 4) uint64 xoshiro256** states, scene b from ``SeedSequence(seeds[b])``."""
    out = np.empty((len(seeds), 4), dtype=np.uint64)
    for b, s in enumerate(seeds):
        st = np.random.SeedSequence(s).generate_state(4, dtype=np.uint64)
        if not st.any():  # the all-zero state is the one xoshiro cannot leave
            st[0] = 1
        out[b] = st
    return out


@inline
def _rotl(x, k):
    return (x << np.uint64(k)) | (x >> np.uint64(64 - k))


@inline
def next_uniform(state, b):
    """xoshiro256** step of scene b's state; returns a float64 in [0, 1)."""
    s0, s1, s2, s3 = state[b, 0], state[b, 1], state[b, 2], state[b, 3]
    result = _rotl(s1 * np.uint64(5), 7) * np.uint64(9)
    t = s1 << np.uint64(17)
    s2 ^= s0
    s3 ^= s1
    s1 ^= s2
    s0 ^= s3
    s2 ^= t
    s3 = _rotl(s3, 45)
    state[b, 0], state[b, 1], state[b, 2], state[b, 3] = s0, s1, s2, s3
    return float(result >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@jit
def _draw_uniforms(state, scenes, rows, K, out):
    for col in range(scenes.shape[0]):
        b = scenes[col]
        for r in range(rows):
            for k in range(K):
                out[r, col, k] = next_uniform(state, b)


def draw_uniforms(state: np.ndarray, scenes: np.ndarray, rows: int, K: int) -> np.ndarray:
    """(rows, len(scenes), K) U[0,1) draws, each scene from its own stream, row-major."""
    out = np.empty((rows, len(scenes), K))
    if K:
        _draw_uniforms(state, np.asarray(scenes, dtype=np.int64), rows, K, out)
    return out


@jit
def normal_pair(state, b):
    """Two independent standard normals (Box–Muller) from scene b's stream."""
    u1 = 1.0 - next_uniform(state, b)
    u2 = next_uniform(state, b)
    rad = math.sqrt(-2.0 * math.log(u1))
    return rad * math.cos(2 * math.pi * u2), rad * math.sin(2 * math.pi * u2)
