"""The closed-form projection onto halfspace ∩ ball (shields.projection) against solvers.

References, each on the exact problem: daqp through qpsolvers for the QP without the ball
(its solution is the projection whenever it lies in the ball: the FEASIBLE and HALFSPACE
cases, to 1e-9); for every instance the KKT conditions of the convex problem, which certify
optimality (multipliers ≥ 0, stationarity to 1e-9); and scipy's SLSQP with the quadratic
constraint, whose objective the closed form never exceeds (SLSQP ends up to ~1e-5
outside the ball, so positions are not compared with it).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from shields.projection import BALL, BOTH, FEASIBLE, HALFSPACE, INFEASIBLE, project_batch

qpsolvers = pytest.importorskip("qpsolvers")
optimize = pytest.importorskip("scipy.optimize")


def qp_halfspace(u0, a, beta):
    """min ‖u − u0‖² s.t. aᵀu ≥ β (daqp)."""
    return qpsolvers.solve_qp(np.eye(2), -u0, -a[None, :], np.array([-beta]), solver="daqp")


def slsqp(u0, a, beta, mu):
    """min ‖u − u0‖² s.t. aᵀu ≥ β, ‖u‖² ≤ μ² (SLSQP from the origin's projection)."""
    cons = [
        {"type": "ineq", "fun": lambda u: a @ u - beta, "jac": lambda u: a},
        {"type": "ineq", "fun": lambda u: mu * mu - u @ u, "jac": lambda u: -2 * u},
    ]
    x0 = a * (beta / (a @ a)) if beta > 0 else np.zeros(2)
    res = optimize.minimize(lambda u: (u - u0) @ (u - u0), x0, jac=lambda u: 2 * (u - u0),
                            constraints=cons, method="SLSQP",
                            options={"ftol": 1e-14, "maxiter": 500})  # fmt: skip
    return res.x


def random_instances(m: int, seed: int):
    rng = np.random.default_rng(seed)
    mu = rng.uniform(0.5, 30.0, m)
    u0 = rng.normal(size=(m, 2)) * mu[:, None] * rng.uniform(0.1, 3.0, (m, 1))
    a = rng.normal(size=(m, 2)) * rng.uniform(0.01, 10.0, (m, 1))
    beta = rng.uniform(-1.5, 1.2, m) * mu * np.linalg.norm(a, axis=1)  # > 1: infeasible
    return u0, a, beta, mu


def kkt_multipliers(u0, u, a, mu, case):
    """(λ_halfspace, λ_ball) with u − u0 = λ_h a − λ_b u for the active constraints."""
    r = u0 - u  # = −λ_h a + λ_b u
    if case == FEASIBLE:
        return 0.0, 0.0
    if case == HALFSPACE:
        return -float(r @ a) / float(a @ a), 0.0
    if case == BALL:
        return 0.0, float(r @ u) / float(u @ u)
    lam = np.linalg.solve(np.stack([-a, u], axis=1), r)  # both active (n = 2)
    return float(lam[0]), float(lam[1])


def test_closed_form_matches_the_solvers_on_random_instances():
    u0, a, beta, mu = random_instances(1500, 0)
    out, case = project_batch(u0, a, beta, mu)
    seen = set()
    for m in range(len(u0)):
        if case[m] == INFEASIBLE:
            assert beta[m] > mu[m] * np.linalg.norm(a[m])  # the halfspace misses the ball
            assert np.isnan(out[m]).all()  # out is left to the caller's fallback
            seen.add(INFEASIBLE)
            continue
        seen.add(int(case[m]))
        u, scale = out[m], 1 + mu[m] + np.linalg.norm(u0[m])
        # feasible
        assert a[m] @ u >= beta[m] - 1e-9 * (1 + abs(beta[m]))
        assert np.linalg.norm(u) <= mu[m] * (1 + 1e-12)
        # optimal: the KKT conditions (sufficient, the problem is convex)
        lh, lb = kkt_multipliers(u0[m], u, a[m], mu[m], case[m])
        assert lh >= -1e-9 and lb >= -1e-9, (m, lh, lb)
        resid = u - u0[m] - lh * a[m] + lb * u
        assert np.linalg.norm(resid) <= 1e-9 * scale, (m, resid)
        if case[m] in (FEASIBLE, HALFSPACE):  # the QP solver's answer, exactly
            half = qp_halfspace(u0[m], a[m], beta[m])
            np.testing.assert_allclose(u, half, rtol=0, atol=1e-9 * scale)
        else:  # the ball is active: the halfspace-only solution leaves it
            assert np.linalg.norm(qp_halfspace(u0[m], a[m], beta[m])) > mu[m] * (1 - 1e-12)
        ref = slsqp(u0[m], a[m], beta[m], mu[m])
        f, f_ref = (u - u0[m]) @ (u - u0[m]), (ref - u0[m]) @ (ref - u0[m])
        assert f <= f_ref + 1e-5 * (1 + f_ref), (m, f, f_ref)
    assert seen == {FEASIBLE, HALFSPACE, BALL, BOTH, INFEASIBLE}  # every case exercised


def test_the_cases_on_hand_made_instances():
    a, mu = np.array([[1.0, 0.0]]), np.array([2.0])
    # feasible: unchanged
    out, case = project_batch([[1.0, 0.5]], a, [0.5], mu)
    assert case[0] == FEASIBLE and out[0].tolist() == [1.0, 0.5]
    # halfspace alone: x raised to beta
    out, case = project_batch([[-1.0, 0.5]], a, [0.5], mu)
    assert case[0] == HALFSPACE and out[0].tolist() == [0.5, 0.5]
    # ball alone: scaled to radius
    out, case = project_batch([[3.0, 4.0]], a, [0.5], mu)
    assert case[0] == BALL
    np.testing.assert_allclose(out[0], [1.2, 1.6], rtol=1e-15)
    # both: on the circle at x = beta, the side of u0
    out, case = project_batch([[-1.0, 5.0]], a, [1.0], mu)
    assert case[0] == BOTH
    np.testing.assert_allclose(out[0], [1.0, math.sqrt(3.0)], rtol=1e-15)
    # u0 on the line through a: the halfspace's projection c = βa/‖a‖² is in the ball
    out, case = project_batch([[-5.0, 0.0]], a, [1.0], mu)
    assert case[0] == HALFSPACE and out[0].tolist() == [1.0, 0.0]
    # infeasible: beta beyond mu ||a||
    out, case = project_batch([[0.0, 0.0]], a, [2.5], mu)
    assert case[0] == INFEASIBLE
