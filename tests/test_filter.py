"""``shields.filter`` (the law as an array function for other environments) against the
compiled controller the env runs, :func:`shields.law.avoidance_controller`: its NumPy path
runs that controller (the test checks the wiring: measurements, detection, parameters), its
torch twin must equal it to 1e-12; and its errors."""

from __future__ import annotations

import numba as nb
import numpy as np
import pytest

import shields
from colav_env import colav_v0
from colav_env.topology import topology
from shields.arrays import FILTER_INFO
from shields.law import CONTROLLER_INFO, avoidance_controller
from shields.shield import shield_controller


@nb.njit(cache=False)
def _run_compiled(x, det, uo, v, par, u, sv, topo):
    B, N = uo.shape[0], uo.shape[1]
    for i in range(N):
        xi = x[:, i].copy()
        di = det[:, i].copy()
        for b in range(B):
            avoidance_controller(b, i, xi, di, uo, v, par, u, sv, topo)


def compiled(q, v, q_meas, u_o, config, design, shielded):
    """The compiled law's u and infos at the given arrays (q_meas (B, N, N, n))."""
    B, N, n = q.shape
    par = shield_controller(config, design, shielded).params
    topo = topology(N, (), n)
    x = np.zeros((B, N, N - 1, n))
    det = np.zeros((B, N, N - 1))
    for i in range(N):
        for m, j in enumerate(topo.others[i, : N - 1]):
            x[:, i, m] = q[:, i] - q_meas[:, i, j]
            det[:, i, m] = np.linalg.norm(q[:, i] - q[:, j], axis=-1) <= par[i, 4]
    u = np.zeros((B, N, n))
    sv = np.zeros((B, N, len(CONTROLLER_INFO)))
    _run_compiled(x, det, u_o.copy(), v.copy(), par, u, sv, (topo.others, topo.kind, topo.radius))
    return u, {k: sv[..., c] for c, k in enumerate(CONTROLLER_INFO)}


def scenes(rng, B, N, scale, design, n=2):
    """Random scenes where pairs fall in every region of eq. (5): beyond R, the roll-off,
    inside h, and at a measured distance of 0."""
    q = rng.uniform(-scale, scale, (B, N, n))
    v = rng.uniform(-3, 3, (B, N, n))
    err = rng.uniform(-1, 1, (B, N, N, n))
    err *= (np.asarray(design.delta)[None, :, None, None] / np.sqrt(n)) * rng.uniform(0, 1)
    q_meas = q[:, None, :, :] + err
    q_meas[0, 0, 1] = q[0, 0]  # agent 0 measures agent 1 on itself: the s = 0 convention
    direction = rng.normal(size=(B, N, n))
    mu = np.asarray(design.mu_bar)[None, :, None]
    u_o = direction / np.linalg.norm(direction, axis=-1, keepdims=True) * mu * rng.uniform(
        0, 1, (B, N, 1))  # fmt: skip
    return q, v, q_meas, u_o


@pytest.mark.parametrize("N", [2, 5])
def test_filter_equals_the_compiled_law(N):
    env = colav_v0.parallel_env(n_agents=N, R=7.0 if N > 2 else 5.5)
    design = shields.design_for(env, **({"crosstalk": 0.1} if N > 2 else {}))
    shielded = (True,) * (N - 1) + (N == 2,)  # one unshielded agent among five
    rng = np.random.default_rng(3)
    q, v, q_meas, u_o = scenes(rng, 400, N, 7.0, design)
    u_ref, info_ref = compiled(q, v, q_meas, u_o, env.config, design, shielded)
    u, info = shields.filter(q, v, q_meas, u_o, design, shielded=shielded)
    np.testing.assert_allclose(u, u_ref, rtol=0, atol=1e-12)
    for key in CONTROLLER_INFO:
        np.testing.assert_allclose(info[key], info_ref[key], rtol=0, atol=1e-12, err_msg=key)
    assert set(info) == set(FILTER_INFO)
    # every branch ran: no avoidance, the roll-off, saturation inside h, several terms
    frac = info["avoidance"][..., : N - 1 if N > 2 else N]
    assert (frac == 0).any() and ((frac > 0) & (frac < 1)).any() and (frac == 1).any()
    if N > 2:
        on = info["in_conflict"][..., :-1] > 0
        assert (info["certified"][..., :-1][on] == 0).any()  # the certificate can fail
        assert (info["certified"][..., :-1][on] == 1).any()
        assert (info["certified"][..., -1] == 0).all()  # never for the unshielded agent
    torch = pytest.importorskip("torch")  # the twin for tensors: the same, to 1e-12
    ut, infot = shields.filter(*(torch.from_numpy(a.copy()) for a in (q, v, q_meas, u_o)),
                               design, shielded=shielded)  # fmt: skip
    np.testing.assert_allclose(ut.numpy(), u_ref, rtol=0, atol=1e-12)
    for key in CONTROLLER_INFO:
        np.testing.assert_allclose(infot[key].numpy(), info_ref[key], rtol=0, atol=1e-12)
    # the damping switch only removes −k q̇
    w, _ = shields.filter(q, v, q_meas, u_o, design, shielded=shielded, damping=False)
    np.testing.assert_allclose(w - np.asarray(design.k)[:, None] * v, u, rtol=0, atol=1e-12)


def test_shared_measurements_and_the_sensing_check():
    env = colav_v0.parallel_env()
    design = shields.design_for(env)
    rng = np.random.default_rng(0)
    q, v, _, u_o = scenes(rng, 50, 2, 3.0, design)
    shared = q + 0.5 * np.asarray(design.delta)[None, :, None] / np.sqrt(2)
    per_obs = np.broadcast_to(shared[:, None], (50, 2, 2, 2))
    a, ia = shields.filter(q, v, shared, u_o, design)
    b, ib = shields.filter(q, v, per_obs, u_o, design)
    np.testing.assert_array_equal(a, b)
    assert not ia["sensing_bound_exceeded"].any()
    far = q.copy()
    far[:, 1] += 1.01 * design.delta[0]  # agent 0's measurement of agent 1 off by > Δ_0
    _, ic = shields.filter(q, v, far, u_o, design)
    near = np.linalg.norm(q[:, 0] - q[:, 1], axis=-1) <= design.R[0]
    assert near.any() and (ic["sensing_bound_exceeded"][near, 0] == 1).all()
    assert (ic["sensing_bound_exceeded"][~near, 0] == 0).all()  # undetected: not read


def test_torch_matches_numpy_on_the_tensors_device_and_dtype():
    torch = pytest.importorskip("torch")
    env = colav_v0.parallel_env(n_agents=4, R=7.0)
    design = shields.design_for(env, crosstalk=0.1)
    rng = np.random.default_rng(1)
    arrays = scenes(rng, 200, 4, 7.0, design)
    u, info = shields.filter(*arrays, design)
    ut, infot = shields.filter(*(torch.from_numpy(a.copy()) for a in arrays), design)
    assert ut.dtype == torch.float64 and ut.device.type == "cpu"
    np.testing.assert_allclose(ut.numpy(), u, rtol=0, atol=1e-12)
    for key in FILTER_INFO:
        np.testing.assert_allclose(infot[key].numpy(), info[key], rtol=0, atol=1e-12)
    u32, _ = shields.filter(*(torch.from_numpy(a.astype(np.float32)) for a in arrays), design)
    assert u32.dtype == torch.float32
    np.testing.assert_allclose(u32.numpy(), u, rtol=0, atol=1e-3)


def test_bad_input_is_refused_with_the_values():
    env = colav_v0.parallel_env()
    design = shields.design_for(env)
    q = np.array([[[0.0, 0.0], [3.0, 0.0]]])
    z = np.zeros_like(q)
    with pytest.raises(ValueError, match="u_o_i"):
        shields.filter(q, z, q, z + 100.0, design)
    with pytest.raises(ValueError, match="not finite"):
        shields.filter(q, z + np.nan, q, z, design)
    with pytest.raises(ValueError, match="q_meas must be"):
        shields.filter(q, z, q[..., :1], z, design)
    with pytest.raises(ValueError, match="v must have q's shape"):
        shields.filter(q, z[..., :1], q, z, design)
    with pytest.raises(ValueError, match="for 2 agents, q has N = 3"):
        shields.filter(np.zeros((1, 3, 2)), np.zeros((1, 3, 2)), np.zeros((1, 3, 2)),
                       np.zeros((1, 3, 2)), design)  # fmt: skip
    with pytest.raises(ValueError, match="shielded needs one value per agent"):
        shields.filter(q, z, q, z, design, shielded=[True, True, False])
    with pytest.raises(TypeError, match="shields.Design"):
        shields.filter(q, z, q, z, {"r": 2.3})
    torch = pytest.importorskip("torch")
    with pytest.raises(TypeError, match="all NumPy arrays or all torch tensors"):
        shields.filter(torch.from_numpy(q), z, q, z, design)


def test_reserve_scales_the_command_and_is_bounded_by_the_crosstalk_share():
    env = colav_v0.parallel_env(n_agents=4, R=7.0)
    design = shields.design_for(env, crosstalk=0.1)
    rho = min(design.crosstalk_tolerance())
    rng = np.random.default_rng(2)
    q, v, q_meas, u_o = scenes(rng, 100, 4, 7.0, design)
    w, info = shields.filter(q, v, q_meas, u_o, design, damping=False)
    w2, info2 = shields.filter(q, v, q_meas, u_o, design, damping=False, reserve=rho / 4)
    np.testing.assert_allclose(w2, w * (1 - rho / 4), rtol=0, atol=1e-12)
    assert (info2["certified"] <= info["certified"]).all()  # a smaller share for the others
    for bad in (rho / 3, -1e-9, float("nan")):
        with pytest.raises(ValueError, match=r"reserve must be 0 or in \(0, rho_i/3\)"):
            shields.filter(q, v, q_meas, u_o, design, reserve=bad)
