"""The random crossing scenario (:class:`colav_env.scenarios.RandomCrossing`), drawn in
compiled code from each scene's own stream."""

from __future__ import annotations

import math

import numpy as np

from colav_env._jit import jit
from colav_env.numerics import norm_plain
from colav_env.rng import next_uniform, normal_pair

__all__ = ["reset_random_kernel"]


@jit
def reset_random_kernel(scenes, state, L, clearance, q, goal, attempts):
    """Random crossing scenario for each listed scene; returns the first scene that failed
    to find a valid draw within ``attempts`` candidates, or -1.

    Each agent's path is a line through a crossing point c uniform in [-L/2, L/2]^n, in a
    uniform random direction; start and goal lie 0.4–0.9 L before and after c. A candidate
    is accepted when starts and goals lie in [-L, L]^n and are more than ``clearance``
    apart.
    """
    N, n = q.shape[1], q.shape[2]
    c = np.empty(n)
    dirs = np.empty((N, n))
    st = np.empty((N, n))
    gl = np.empty((N, n))
    for col in range(scenes.shape[0]):
        b = scenes[col]
        ok = False
        for _ in range(attempts):
            for k in range(n):
                c[k] = -L / 2 + L * next_uniform(state, b)
            for a in range(N):
                k = 0
                while k < n:
                    z0, z1 = normal_pair(state, b)
                    dirs[a, k] = z0
                    if k + 1 < n:
                        dirs[a, k + 1] = z1
                    k += 2
                nrm = max(norm_plain(dirs[a], n), 1e-12)
                s = (0.4 + 0.5 * next_uniform(state, b)) * L
                g = (0.4 + 0.5 * next_uniform(state, b)) * L
                for k in range(n):
                    u = dirs[a, k] / nrm
                    st[a, k] = c[k] - s * u
                    gl[a, k] = c[k] + g * u
            inside = True
            for a in range(N):
                for k in range(n):
                    if abs(st[a, k]) > L or abs(gl[a, k]) > L:
                        inside = False
            if not inside:
                continue
            apart = True
            for a in range(N):
                for e in range(a + 1, N):
                    ds = 0.0
                    dg = 0.0
                    for k in range(n):
                        ds += (st[a, k] - st[e, k]) ** 2
                        dg += (gl[a, k] - gl[e, k]) ** 2
                    if not (math.sqrt(ds) > clearance and math.sqrt(dg) > clearance):
                        apart = False
            if apart:
                ok = True
                break
        if not ok:
            return b
        for a in range(N):
            for k in range(n):
                q[b, a, k] = st[a, k]
                goal[b, a, k] = gl[a, k]
    return -1
