"""The numbers of the paper's example (Sec. V), written once.

Everything else that means "the paper's value" imports it from here, and the paper's
objective control as an action, :func:`goal_seeking_action`: the env's defaults
(:mod:`colav_env.config`), the scripted objective (:func:`train.policies.goal_policy`), the
Gymnasium partner (:mod:`shields.single`) and the reproduction (:mod:`train.reproduce_paper`).
"""

from __future__ import annotations

import numpy as np

#: maximum accelerations μ_i [m/s²] of agents 1 and 2
MU = (50.0, 60.0)
#: damping gains k_i [1/s]
K = (6.25, 6.0)
#: speed bounds η_i = μ̄_i / k_i [m/s] (Lemma 3.1) for μ̄_i = μ_i / 2
ETA = (4.0, 5.0)
#: objective authority μ̄_i = μ_i / 2 [m/s²]
MU_BAR = (25.0, 30.0)
#: detection radii R_i [m]
R = (5.5, 5.5)
#: antitarget radius r* [m] and the reported avoidance radius r [m]
R_STAR = 1.0
R_AVOID = 2.33
#: the margin ε [m] of the design conditions
EPS = 0.01
#: the reported design: θ_i [rad] and r̄_i [m] at r = 2.33 m
THETA = (0.63, 0.66)
R_BAR = (3.81, 3.88)
#: sensing errors Δ_i [m]: agent 1 delay 0.3 s; agent 2 delay 0.2 s + noise 0.5 m + bias
DELTA = (1.5, 1.5)
DELAY = (0.3, 0.2)
NOISE_RADIUS = 0.5
BIAS = 0.2
#: the objective ũ_i = K_p (q^d_i − q_i) saturated at μ̄_i, K_p [1/s²]
KP = 8.0
#: the head-on swap: agent 1 starts at (−8, …, −8), agent 2 at (8, …, 8), goals swapped [m]
START = 8.0
#: the policy step [s] and the plotted horizon [policy steps] (20 s)
DT = 0.05
HORIZON = 400


def goal_seeking_action(obs: np.ndarray, *, mu_bar: float, kp: float = KP):
    """Sec. V's objective ũ = K_p (q^d − q) saturated at μ̄ (erratum fixed: μ̄ ũ/‖ũ‖), as an
    action of the colav action space.

    With u^o = μ̄ a for ‖a‖ ≤ 1 that is a = (K_p/μ̄)(q^d − q) radially clipped to norm 1.
    ``train.policies.goal_policy`` is this with each agent's μ̄ read from the observation.

    :param obs: one agent's observation (..., 3n + 3), layout of :class:`ColavParallelEnv`
    :param mu_bar: μ̄ of the agent it drives [m/s²], a float or broadcastable to ``...``
    :param kp: K_p [1/s²]
    :return: action (..., n) float32 with norm ≤ 1
    """
    n = (obs.shape[-1] - 3) // 3  # the two-agent layout 3n + 1 + 2
    gain = (kp / np.asarray(mu_bar, dtype=np.float64))[..., None]  # μ̄ broadcasts over ...
    a = gain * np.asarray(obs[..., :n], dtype=np.float64)
    norm = np.linalg.norm(a, axis=-1, keepdims=True)
    return (a / np.maximum(1.0, norm)).astype(np.float32)
