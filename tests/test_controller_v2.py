"""The controller interface's named parameters and memory (:mod:`colav_env.controller`): the
built-in controllers' tables built by name are the hand-packed arrays of the positional
interface bit for bit, their memory layouts the hand-computed offsets, bad names and values
are refused with the names in the message, and a controller written with named parameters
and memory runs in the env."""

from __future__ import annotations

import math

import numpy as np
import pytest

from colav_env import colav_v0, make_config
from colav_env.controller import (
    DAMPED_PARAMS,
    REDUCE_MAX,
    Controller,
    control_function,
    damped,
    damped_controller,
    memory_layout,
    param_columns,
    params_table,
)
from shields import cbf, crowd, law
from shields.cbf import CBF_INFO, VARIANTS, cbf_controller, memory_blocks, memory_size
from shields.crowd import CROWD_INFO, crowd_controller
from shields.qp import work_size
from shields.shield import design_for, shield_controller
from train.policies import goal_policy


def default_config():
    return colav_v0.parallel_env().config


def four_agents_one_obstacle():
    return make_config(n_agents=4, obstacles=[((0.0, 0.0), 1.0)], arena=20.0, R=7.0)


CONFIGS = {"default": default_config, "N=4 with an obstacle": four_agents_one_obstacle}


def assert_bit_equal(got: np.ndarray, want: np.ndarray) -> None:
    assert got.dtype == want.dtype == np.float64
    assert got.shape == want.shape
    assert got.tobytes() == want.tobytes(), (got, want)


# ------------------------------------------------- the tables as the positional code packed them
def hand_packed_law(config, design, shielded) -> np.ndarray:
    agents = config.agents
    mu_bar = np.array([a.mu_bar for a in agents])
    R = np.array([a.R for a in agents])
    h = np.array(design.h, dtype=float)
    par = np.zeros((len(agents), 8))
    par[:, 0] = np.asarray(shielded, dtype=float)
    par[:, 1] = mu_bar
    par[:, 2] = design.r
    par[:, 3] = h
    par[:, 4] = R
    par[:, 5] = law.k_a(mu_bar, design.r, h, R)
    par[:, 6] = [a.k for a in agents]
    par[:, 7] = design.crosstalk_tolerance(config.hold)
    return par


def hand_packed_cbf(config, p: cbf.CBFParams) -> np.ndarray:
    agents = config.agents
    N = config.n_agents
    delta = np.array(config.delta, dtype=float) if p.variant == "cbf_robust" else np.zeros(N)
    par = np.zeros((N, 11))
    par[:, 0] = np.asarray(p.shielded, dtype=float)
    par[:, 1] = np.array([a.mu_bar for a in agents])
    par[:, 2] = p.alpha
    par[:, 3] = [a.k for a in agents]
    par[:, 4] = [a.eta for a in agents]
    par[:, 5] = p.D_s
    par[:, 6] = p.gamma
    par[:, 7] = delta
    par[:, 8] = p.velocity_margin
    par[:, 9] = config.hold
    par[:, 10] = math.exp(-config.hold / p.velocity_tau) if p.velocity_tau > 0 else 0.0
    return par


def hand_packed_crowd(config, d: crowd.CrowdDesign, flags) -> np.ndarray:
    par = np.zeros((config.n_agents, 11))
    par[:, 0] = np.asarray(flags, dtype=float)
    par[:, 1] = d.mu_bar
    par[:, 2] = d.k
    par[:, 3] = d.hold
    par[:, 4] = d.r_g
    par[:, 5] = d.delta
    par[:, 6] = d.sweep
    par[:, 7] = d.rotation_step
    par[:, 8] = d.rotations
    par[:, 9] = d.bias
    par[:, 10] = d.bias_range
    return par


@pytest.mark.parametrize("env", CONFIGS)
def test_the_law_built_by_name_is_the_hand_packed_table(env):
    cfg = CONFIGS[env]()
    d = design_for(cfg)
    for shielded in ((True,) * cfg.n_agents, (False,) + (True,) * (cfg.n_agents - 1)):
        c = shield_controller(cfg, d, shielded)
        assert_bit_equal(c.params, hand_packed_law(cfg, d, shielded))
        assert c.param_names == law.PARAM_NAMES
        assert c.param("h").tolist() == list(d.h)
        assert c.param("shielded").tolist() == [float(s) for s in shielded]


CBF_CASES = [{"variant": v} for v in VARIANTS] + [
    {"variant": "cbf_robust", "alpha": 20.0, "velocity_margin": 0.25, "shielded": ["agent_1"]},
    {"variant": "cbf", "gamma": 0.5, "velocity_tau": 0.2, "D_s": 2.5},
]


@pytest.mark.parametrize("env", CONFIGS)
@pytest.mark.parametrize(
    "kwargs", CBF_CASES, ids=lambda k: ",".join(f"{a}={b}" for a, b in k.items())
)
def test_the_cbf_variants_built_by_name_are_the_hand_packed_tables(env, kwargs):
    cfg = CONFIGS[env]()
    c = cbf_controller(cfg, **kwargs)
    assert_bit_equal(c.params, hand_packed_cbf(cfg, c.owner))
    assert c.param_names == cbf.PARAM_NAMES
    assert c.params.shape[1] == cbf.N_PAR == 11


@pytest.mark.parametrize("env", CONFIGS)
def test_the_crowd_rule_built_by_name_is_the_hand_packed_table(env):
    cfg = CONFIGS[env]()
    c = crowd_controller(cfg)
    assert_bit_equal(c.params, hand_packed_crowd(cfg, c.owner, (True,) * cfg.n_agents))
    flags = (False,) + (True,) * (cfg.n_agents - 1)
    with pytest.warns(UserWarning, match="not every agent runs the rule"):
        c = crowd_controller(
            cfg, strict=False, shielded=[f"agent_{i}" for i in range(1, cfg.n_agents)]
        )
    assert_bit_equal(c.params, hand_packed_crowd(cfg, c.owner, flags))
    assert c.param_names == crowd.PARAM_NAMES and crowd.N_PAR == 11


def test_the_default_controller_keeps_its_single_gain_column():
    k = np.array([6.25, 6.0, 5.5])
    c = damped_controller(k)
    assert c.param_names == DAMPED_PARAMS == ("k",)
    assert_bit_equal(c.params, k.reshape(-1, 1))


def test_the_compiled_columns_are_the_positional_ones():
    """The module constants the kernels read are the columns the positional tables had."""
    assert (law.P_SHIELDED, law.P_MU_BAR, law.P_R, law.P_H, law.P_RDET, law.P_KA, law.P_K,
            law.P_RHO) == tuple(range(8))  # fmt: skip
    assert (cbf.P_SHIELDED, cbf.P_MU_BAR, cbf.P_ALPHA, cbf.P_K, cbf.P_ETA, cbf.P_DS,
            cbf.P_GAMMA, cbf.P_DELTA, cbf.P_VMARGIN, cbf.P_HOLD,
            cbf.P_THETA) == tuple(range(11))  # fmt: skip
    assert (crowd.P_SHIELDED, crowd.P_MU_BAR, crowd.P_K, crowd.P_HOLD, crowd.P_RG,
            crowd.P_DELTA, crowd.P_SWEEP, crowd.P_STEP, crowd.P_NROT, crowd.P_BIAS,
            crowd.P_BIAS_RANGE) == tuple(range(11))  # fmt: skip
    for names in (law.PARAM_NAMES, cbf.PARAM_NAMES, crowd.PARAM_NAMES):
        assert all(type(c) is int for c in param_columns(names).values())


# ------------------------------------------------------------------------ the memory layouts
def hand_computed_cbf_memory(N: int, n: int, K: int) -> int:
    A = max(N - 1, 1)
    return 1 + n + A * (2 * n + 1) + work_size(A + K, n)


@pytest.mark.parametrize(("N", "n", "K"), [(2, 2, 0), (4, 2, 1), (1, 2, 0), (1, 2, 3), (3, 3, 2)])
def test_the_cbf_memory_blocks_are_the_offsets_the_filter_computes(N, n, K):
    C = len(CBF_INFO)
    assert memory_size(N, n, K) == hand_computed_cbf_memory(N, n, K)
    layout = memory_layout(memory_blocks(N, n, K))
    # the filter's own arithmetic (shields/cbf.py: _OWN, nb_at, qp)
    own = C
    nb_at = own + 1 + n
    qp = nb_at + (N - 1) * (2 * n + 1)
    assert C + layout["started"][0] == own
    assert C + layout["velocity"][0] == own + 1 and layout["velocity"][1] == n
    assert C + layout["tracks"][0] == nb_at and layout["tracks"][1] == (N - 1) * (2 * n + 1)
    assert C + layout["qp"][0] == qp
    # the QP the filter runs on M = N - 1 + K slots fits its block
    assert layout["qp"][1] >= work_size(N - 1 + K, n)
    assert sum(size for _, size in layout.values()) == hand_computed_cbf_memory(N, n, K)


@pytest.mark.parametrize("env", CONFIGS)
def test_the_controllers_memory_offsets_are_the_hand_computed_ones(env):
    cfg = CONFIGS[env]()
    N, n, K = cfg.n_agents, cfg.n_dof, len(cfg.all_obstacles)
    C = len(CBF_INFO)
    for variant in VARIANTS:
        c = cbf_controller(cfg, variant=variant)
        assert c.memory == hand_computed_cbf_memory(N, n, K)
        assert c.memory_offset("started") == C
        assert c.memory_offset("velocity") == C + 1
        assert c.memory_offset("tracks") == C + 1 + n
        assert c.memory_offset("qp") == C + 1 + n + (N - 1) * (2 * n + 1)
    c = crowd_controller(cfg)
    assert c.memory == 2 * n
    assert c.memory_offset("away") == len(CROWD_INFO) == crowd._BASE
    assert c.memory_offset("objective") == crowd._BASE + n
    assert shield_controller(cfg, design_for(cfg), (True,) * N).memory_blocks == ()


def test_memory_given_as_a_count_is_one_block():
    c = Controller(damped, np.zeros((2, 1)), memory=3)
    assert c.memory == 3 and c.memory_blocks == (("memory", 3),)
    assert c.memory_offset("memory") == 0
    assert Controller(damped, np.zeros((2, 1))).memory_blocks == ()


def test_memory_layout_lays_blocks_out_in_order():
    assert memory_layout((("a", 2), ("b", 0), ("c", 3))) == {"a": (0, 2), "b": (2, 0), "c": (2, 3)}
    assert memory_layout(()) == {}


@pytest.mark.parametrize(
    ("blocks", "match"),
    [
        ((("a", 2), ("a", 1)), r"repeat \['a'\]"),
        ((("a", -1),), r"sizes must be ints >= 0, got \[\('a', -1\)\]"),
        ((("a", 1.5),), r"sizes must be ints >= 0, got \[\('a', 1.5\)\]"),
        ((("a", True),), r"sizes must be ints >= 0"),
        ((("a", 1, 2),), r"\(name, size\) pairs"),
        ({"a": 1}, r"sequence of \(name, size\)"),
        ((("", 1),), r"non-empty strings"),
    ],
)
def test_bad_memory_blocks_are_refused_by_name(blocks, match):
    with pytest.raises(ValueError, match=match):
        memory_layout(blocks)
    with pytest.raises(ValueError, match=match):
        Controller(damped, np.zeros((2, 1)), memory=blocks)


def test_an_unknown_memory_block_is_refused_with_the_blocks():
    c = crowd_controller(default_config())
    with pytest.raises(
        ValueError, match=r"no memory block 'qp'; its blocks are \('away', 'objective'\)"
    ):
        c.memory_offset("qp")


# ------------------------------------------------------------------- named parameters: checks
NAMES = ("gain", "radius")


def test_params_table_places_each_name_in_its_column_and_broadcasts_scalars():
    t = params_table(NAMES, {"radius": 4.0, "gain": [1.0, 2.0, 3.0]})
    np.testing.assert_array_equal(t, [[1.0, 4.0], [2.0, 4.0], [3.0, 4.0]])
    t = params_table(NAMES, {"radius": [5.0], "gain": [1.0, 2.0]})
    np.testing.assert_array_equal(t, [[1.0, 5.0], [2.0, 5.0]])
    np.testing.assert_array_equal(
        params_table(NAMES, {"gain": 1.0, "radius": 2.0}, 2), [[1.0, 2.0]] * 2
    )


@pytest.mark.parametrize(
    ("values", "match"),
    [
        ({"gain": 1.0}, r"missing \['radius'\], not declared \[\]"),
        (
            {"gain": 1.0, "radius": [1.0, 2.0], "radius2": 3.0},
            r"missing \[\], not declared \['radius2'\]",
        ),
        ({"gain": [1.0, 2.0], "rad": 3.0}, r"missing \['radius'\], not declared \['rad'\]"),
        ({"gain": [1.0, math.nan], "radius": 2.0}, r"must be finite, got \{'gain': \[1.0, nan\]\}"),
        ({"gain": [1.0, 2.0], "radius": math.inf}, r"must be finite, got \{'radius': inf\}"),
        (
            {"gain": [1.0, 2.0], "radius": [1.0, 2.0, 3.0]},
            r"share one length N.*'gain': \(2,\).*'radius': \(3,\)",
        ),
        (
            {"gain": [[1.0, 2.0]], "radius": 1.0},
            r"scalars or \(N,\) arrays, got shapes \{'gain': \(1, 2\)\}",
        ),
        ({"gain": "fast", "radius": [1.0]}, r"parameter 'gain' must be a float or an \(N,\) array"),
        ({"gain": 1.0, "radius": 2.0}, r"cannot tell the number of agents N.*\('gain', 'radius'\)"),
    ],
)
def test_bad_parameter_values_are_refused_with_their_names(values, match):
    with pytest.raises(ValueError, match=match):
        params_table(NAMES, values)
    with pytest.raises(ValueError, match=match):
        Controller(damped, values, param_names=NAMES)


def test_values_that_do_not_fit_the_given_number_of_agents_are_refused():
    with pytest.raises(ValueError, match=r"broadcast to \(3,\), got shapes \{'gain': \(2,\)\}"):
        params_table(NAMES, {"gain": [1.0, 2.0], "radius": 1.0}, n_agents=3)
    with pytest.raises(ValueError, match=r"n_agents must be an int >= 1, got 0"):
        params_table(NAMES, {"gain": 1.0, "radius": 1.0}, n_agents=0)


@pytest.mark.parametrize(
    ("names", "match"),
    [
        (("gain", "gain"), r"parameter names repeat \['gain'\]"),
        ("gain", r"parameter names must be a sequence of names, got 'gain'"),
        (("gain", 3), r"parameter names must be non-empty strings, got \[3\]"),
    ],
)
def test_bad_declared_names_are_refused(names, match):
    with pytest.raises(ValueError, match=match):
        param_columns(names)
    with pytest.raises(ValueError, match=match):
        Controller(damped, np.zeros((2, len(names))), param_names=names)


def test_named_values_need_declared_names():
    with pytest.raises(ValueError, match=r"given by name \('gain', 'radius'\) need param_names"):
        Controller(damped, {"gain": [1.0, 2.0], "radius": 3.0})


def test_an_unknown_parameter_name_is_refused_with_the_names():
    c = Controller(damped, {"gain": [1.0, 2.0], "radius": 3.0}, param_names=NAMES, name="mine")
    with pytest.raises(
        ValueError, match=r"'mine' has no parameter 'k'; its parameters are \('gain', 'radius'\)"
    ):
        c.param("k")


# ------------------------------------------------------------------ the positional interface
def test_a_plain_array_still_works_with_positional_names():
    par = np.array([[6.25, 4.0], [6.0, 4.0]])
    c = Controller(damped, par)
    assert c.param_names == ("p0", "p1")
    assert_bit_equal(c.params, par)
    np.testing.assert_array_equal(c.param("p1"), [4.0, 4.0])
    with pytest.raises(ValueError, match="read-only"):
        c.param("p0")[0] = 1.0
    named = Controller(damped, par, param_names=("k", "radius"))
    np.testing.assert_array_equal(named.param("k"), [6.25, 6.0])
    with pytest.raises(ValueError, match=r"param_names \('k',\) name 1 columns, params has 2"):
        Controller(damped, par, param_names=("k",))


# ---------------------------------------------------------------- a user's named controller
BRAKE_PARAMS = ("scale", "k")
_BRAKE = param_columns(BRAKE_PARAMS)
SCALE, GAIN = _BRAKE["scale"], _BRAKE["k"]
#: the memory: a substep counter; sv[b, i, 0] is the one info, so the block starts at 1
COUNTED_AT = 1


@control_function
def scaled_damped(b, i, x, det, uo, v, par, u, sv, topo):
    sv[b, i, COUNTED_AT] += 1.0
    sv[b, i, 0] = sv[b, i, COUNTED_AT]
    for k in range(uo.shape[2]):
        u[b, i, k] = par[i, SCALE] * uo[b, i, k] - par[i, GAIN] * v[b, i, k]


def run(env, steps: int = 15) -> tuple[np.ndarray, list]:
    obs, _ = env.reset(seed=7)
    infos = []
    for _ in range(steps):
        obs, _, _, _, info = env.step({a: goal_policy(obs[a]) for a in env.agents})
        infos.append(info)
    return env.core.q.copy(), infos


def test_a_controller_with_named_parameters_and_memory_runs_in_the_env():
    plain = colav_v0.parallel_env()
    q_plain, _ = run(plain)
    env = colav_v0.parallel_env()
    k = np.array([a.k for a in env.config.agents])
    ctrl = Controller(
        scaled_damped,
        {"k": k, "scale": 1.0},
        param_names=BRAKE_PARAMS,
        info_keys=("substeps",),
        reduce=(REDUCE_MAX,),
        memory=(("counter", 1),),
        name="scaled damping (test)",
    )
    assert ctrl.memory == 1 and ctrl.memory_offset("counter") == COUNTED_AT
    env.core.use_controller(ctrl)
    q, infos = run(env)
    # scale 1 is the env's own controller: the same trajectory, bit for bit
    assert q.tobytes() == q_plain.tobytes()
    S = env.config.substeps
    assert [info["agent_0"]["substeps"] for info in infos] == [
        S * (t + 1) for t in range(len(infos))
    ]
    # the parameters reach the kernel by name: half the objective is another trajectory
    slow = colav_v0.parallel_env()
    slow.core.use_controller(
        Controller(scaled_damped, {"scale": 0.5, "k": k}, param_names=BRAKE_PARAMS,
                   info_keys=("substeps",), reduce=(REDUCE_MAX,), memory=(("counter", 1),))
    )  # fmt: skip
    q_slow, _ = run(slow)
    assert not np.allclose(q_slow, q_plain)
