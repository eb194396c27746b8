"""shields.shield end to end: Theorem 4.1 holds in the env, and the wrapper's API.

Tiers: Monte Carlo and property-based safety runs under every built-in
sensing model and the worst-case adversary at full Δ_i, each with an unshielded twin that must
violate what the shielded run guarantees (otherwise the run proves nothing); Lemma 3.1 and
‖u_i‖ ≤ μ_i at every substep; runs outside the hypotheses (recorded, not asserted); the
shield's API (design, strict checks, infos, reset hypotheses, "on/off differ only by u^a").

Every substep is checked by :class:`SubstepRecorder`, which reads the kernel's own
per-substep maxima (``core.diagnostics``) and the exact minimum distance over every instant
(``core.min_dist``) after each step — the compiled path users run.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import math
import re
import warnings
from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from colav_env import BASE_INFO_KEYS, BatchedCore, colav_v0
from colav_env.controller import Controller, damped, damped_controller
from colav_env.sensing import (
    Bias,
    Delay,
    Exact,
    Scaled,
    Sum,
    TangentAdversary,
    UniformNoise,
    paper_sensing,
)
from shields import (
    SHIELD_INFO_KEYS,
    AvoidanceShield,
    Design,
    InfeasibleDesignError,
    design,
    design_for,
    design_of,
    install,
)
from shields.law import P_H, avoidance_controller
from tests.controllers import StepMax
from train.policies import aggressive_policy, goal_policy

SHIELD_KEYS = ("shield_active", "avoidance", "in_conflict")
NOT_APPLICABLE = "Theorem 4.1 does not apply: "


@contextlib.contextmanager
def warns_not_applicable(pattern: str):
    """Every warning inside says Theorem 4.1 does not apply; one matches ``pattern``."""
    with pytest.warns(UserWarning) as record:
        yield
    messages = [str(w.message) for w in record]
    assert all(m.startswith(NOT_APPLICABLE) for m in messages), messages
    assert any(re.search(pattern, m) for m in messages), (pattern, messages)


# ------------------------------------------------------------------------------ cases
@dataclass(frozen=True)
class Case:
    """A sensing configuration: the models of (agent_0, agent_1), each at its full Δ_i.

    :param twin_collides: whether the unshielded twin's runs reach a collision (≤ r*). Every
        twin must enter Ω (≤ r, the negation of the guarantee); with a tangent adversary of
        radius Δ > r* the unshielded chaser is itself pushed back inside Δ, so it need not
        reach r*.
    """

    sensing: tuple
    n_dof: int = 2
    twin_collides: bool = True


CASES = {
    "exact": Case((Exact(), Exact())),
    "delay": Case((Delay(0.2), Delay(0.3))),
    "uniform": Case((UniformNoise(1.0), UniformNoise(0.5))),
    "bias": Case((Bias((0.5, -0.5)), Bias((-1.0, 0.0)))),
    "sum": Case(
        (Sum(Delay(0.1), UniformNoise(0.3), Bias((0.2, 0.1))), Sum(Delay(0.1), UniformNoise(0.3)))
    ),
    "paper": Case(paper_sensing(2)),
    "tangent+": Case((TangentAdversary(1.5), TangentAdversary(1.5)), twin_collides=False),
    "tangent-": Case(
        (TangentAdversary(1.5, side=-1), TangentAdversary(1.5, side=-1)), twin_collides=False
    ),
    "tangent+-": Case(
        (TangentAdversary(1.5, side=1), TangentAdversary(1.5, side=-1)), twin_collides=False
    ),
    "tangent0.9+-": Case((TangentAdversary(0.9, side=1), TangentAdversary(0.9, side=-1))),
    "far": Case((TangentAdversary(1.5, mode="far"), TangentAdversary(1.5, mode="far"))),
    "tangent-vs-far": Case((TangentAdversary(1.5, side=-1), TangentAdversary(1.5, mode="far"))),
    "paper-3dof": Case(paper_sensing(3), n_dof=3),
    "tangent-3dof": Case(
        (TangentAdversary(1.5), TangentAdversary(1.5, mode="far")), n_dof=3, twin_collides=False
    ),
}
PLANAR = [name for name, c in CASES.items() if c.n_dof == 2]


def make_env(case: Case, **options) -> colav_v0.ColavParallelEnv:
    return colav_v0.parallel_env(sensing=case.sensing, n_dof=case.n_dof, **options)


@functools.cache
def case_design(name: str) -> Design:
    """The design solved for the case's own Δ_i (cached: the solve takes ~0.1 s)."""
    return design_for(make_env(CASES[name]))


def shielded_env(name: str, **options) -> AvoidanceShield:
    return AvoidanceShield(make_env(CASES[name], **options), design=case_design(name))


# ------------------------------------------------------------------------------ recording
class SubstepRecorder(StepMax):
    """The kernel's own per-substep maxima (speed, ‖u_i‖, ‖d_i‖, the measured distance the
    law sees) over every recorded step, and each scene's exact minimum distance (every
    instant, not only the samples). Call :meth:`after_step` after each policy step."""

    @property
    def substeps(self) -> int:
        return self.steps * self.core.substeps * self.core.B


def plain_twin(core: BatchedCore) -> Controller:
    """The default controller (eq. 2 with u^a ≡ 0) with the installed shield's start
    clearance and cost radius: the unshielded twin of a shielded run, same draws."""
    c = core.controller
    return dataclasses.replace(
        damped_controller(core.k), start_clearance=c.start_clearance, cost_radius=c.cost_radius
    )


def run_batched(
    config, d: Design, *, scenes: int, steps: int, seed: int = 0, avoid: bool = True, **install_kw
):
    """``scenes`` random-scenario episodes of ``steps`` policy steps under the aggressive
    policy, in one core with the law of design ``d`` installed by :func:`shields.install`.
    ``avoid=False`` is the unshielded twin: the same core, start clearance and draws, with
    the default controller (eq. 2 with u^a ≡ 0).

    :return: (recorder, initial positions (B, 2, n))
    """
    core = BatchedCore(config, n_scenes=scenes)
    install(core, d, **install_kw)
    if not avoid:
        core.use_controller(plain_twin(core))
    rec = SubstepRecorder(core)
    core.seed(list(range(seed, seed + scenes)))
    core.reset_scenes(range(scenes))
    start = core.q.copy()
    for _ in range(steps):
        core.step(aggressive_policy(core.observations()))
        rec.after_step()
    return rec, start


def run_episode(env, *, seed, options=None, policy=aggressive_policy, states=False):
    """One PettingZoo episode; returns (recorder, list of per-step infos incl. the reset's),
    and with ``states`` also the (q, v) after every step."""
    base = env.unwrapped
    obs, info = env.reset(seed=seed, options=options)
    rec = SubstepRecorder(base.core)
    infos = [info]
    trail = []
    while env.agents:
        obs, _, _, _, info = env.step({a: policy(obs[a]) for a in env.agents})
        rec.after_step()
        infos.append(info)
        trail.append(np.concatenate([base.core.q[0], base.core.v[0]]))
    return (rec, infos, np.array(trail)) if states else (rec, infos)


def assert_bounds(rec: SubstepRecorder, core: BatchedCore, exercised: bool = False) -> None:
    """Lemma 3.1 (‖q̇_i‖ ≤ η_i; the discrete bound is exact for k_i h ≤ 1) and ‖u_i‖ ≤ μ_i.

    ``exercised``: also check the bounds were approached (speeds within 5 % of η_i, ‖u_i‖
    above μ̄_i, i.e. the terms of eq. 2 did add up), so the check is not vacuous.
    """
    eta, mu = core.eta, 2 * core.mu_bar
    assert np.all(rec.max_speed <= eta * (1 + 1e-12)), (rec.max_speed, eta)
    assert np.all(rec.max_control <= mu * (1 + 1e-12)), (rec.max_control, mu)
    if exercised:
        assert np.all(rec.max_speed >= 0.95 * eta), (rec.max_speed, eta)
        assert np.all(rec.max_control > 0.5 * mu), (rec.max_control, mu)


def head_on(eta, *, distance: float, angle: float = 0.0, n: int = 2) -> dict:
    """Reset options: agents ``distance`` apart on a line at ``angle``, each at full speed
    η_i straight at the other, goals beyond the other agent."""
    e = np.zeros(n)
    e[0], e[1] = math.cos(angle), math.sin(angle)
    q = np.array([-0.5 * distance * e, 0.5 * distance * e])
    if angle == 0.0:  # exact: ‖v_i‖ = η_i to the bit
        v = np.array([eta[0] * e, -eta[1] * e])
    else:  # a rotated unit vector may be an ulp longer than 1
        v = np.array([eta[0] * e, -eta[1] * e]) * (1 - 1e-12)
    return {"q": q, "v": v, "goal": np.array([q[1] + 6 * e, q[0] - 6 * e])}


# ============================================================================ safety
@pytest.mark.parametrize("name", list(CASES))
def test_monte_carlo_shield_keeps_distance_above_r_at_every_substep(name, record_property):
    """300 random-scenario episodes per sensing model, starts redrawn outside W_i ∪ Ω by the
    shield (start_min_distance 1.5 m, so the shield's clearance is what binds), both agents
    chasing the other's measured position at full μ̄_i."""
    case = CASES[name]
    d = case_design(name)
    config = make_env(case, start_min_distance=1.5).config
    assert config.delta == pytest.approx(d.delta)  # the design is for this env's Δ_i
    scenes, steps = 300, 50
    rec, start = run_batched(config, d, scenes=scenes, steps=steps, seed=1000)
    d0 = np.linalg.norm(start[:, 0] - start[:, 1], axis=-1)
    assert d0.min() > max(d.r_bar)
    assert d0.min() < max(d.r_bar) + 0.3  # the starts do come close to the boundary
    core = BatchedCore(config)
    assert rec.min_distance.min() > d.r, (name, rec.min_distance.min(), d.r)
    assert_bounds(rec, core, exercised=True)
    # the runs use the full error bound Δ_i
    assert np.all(rec.max_error <= np.array(d.delta) * (1 + 1e-9) + 1e-12)
    assert np.all(rec.max_error >= 0.9 * np.array(d.delta)), (rec.max_error, d.delta)

    twin, twin_start = run_batched(config, d, scenes=scenes, steps=steps, seed=1000, avoid=False)
    np.testing.assert_array_equal(twin_start, start)  # the same runs, u^a ≡ 0
    assert np.all(twin.min_distance <= d.r), (name, twin.min_distance.max())
    collided = float(np.mean(twin.min_distance <= config.r_star))
    if case.twin_collides:
        assert collided == 1.0
    record_property("shielded_min_distance", float(rec.min_distance.min()))
    record_property("r", d.r)
    record_property("episodes", scenes)
    record_property("substeps", rec.substeps)
    record_property("twin_collision_rate", collided)
    print(
        f"{name}: shielded min distance {rec.min_distance.min():.4f} m > r = {d.r:.4f} m over "
        f"{scenes} episodes / {rec.substeps} substeps; unshielded max-min "
        f"{twin.min_distance.max():.3f} m, collision rate {collided:.2f}"
    )


@pytest.mark.parametrize("name", PLANAR)
def test_pettingzoo_episodes_shielded_safe_and_unshielded_twin_collides(name):
    """The same property through the PettingZoo wrapper (``AvoidanceShield(env)``, design
    solved from the env), with ``info["min_distance"]`` and the substep recorder."""
    env = AvoidanceShield(make_env(CASES[name], max_cycles=50, start_min_distance=1.5))
    twin = make_env(CASES[name], max_cycles=50)
    d = env.design
    assert d == case_design(name)
    for seed in range(3):
        rec, infos = run_episode(env, seed=seed)
        info_min = min(i[a]["min_distance"] for i in infos for a in i)
        assert info_min > d.r and rec.min_distance.min() > d.r
        assert info_min == rec.min_distance.min()  # the info covers every substep
        assert all(i[a]["cost"] == 0.0 and i[a]["collision"] == 0.0 for i in infos for a in i)
        assert len(infos) == 51  # not terminated early: the shielded run went the distance
        assert_bounds(rec, env.unwrapped.core)
        # the unshielded twin from the same start
        _, twin_infos = run_episode(twin, seed=seed, options=start_of(env, seed))
        assert min(i["agent_0"]["min_distance"] for i in twin_infos) <= d.r


def start_of(env, seed) -> dict:
    """The start state a reset with ``seed`` draws (as reset options)."""
    env.reset(seed=seed)
    core = env.unwrapped.core
    return {"q": core.q[0].copy(), "v": core.v[0].copy(), "goal": core.goal[0].copy()}


@pytest.mark.parametrize("name", PLANAR)
@pytest.mark.parametrize("angle", [0.0, 0.7, 2.5])
def test_head_on_at_full_speed_on_the_hypothesis_boundary(name, angle):
    """Fixed starts a hair outside W_i (distance max r̄_i + 1e-9 m) with both agents at
    ‖q̇_i‖ = η_i straight at each other, chasing at full μ̄_i: the hardest admissible start."""
    env = shielded_env(name, max_cycles=40)
    d, core = env.design, env.unwrapped.core
    opts = head_on(core.eta, distance=max(d.r_bar) + 1e-9, angle=angle)
    rec, infos = run_episode(env, seed=7, options=opts)
    assert infos[0]["agent_0"]["distance"] > max(d.r_bar)
    assert rec.min_distance.min() > d.r, (name, rec.min_distance.min(), d.r)
    assert np.all(rec.max_speed <= core.eta * (1 + 1e-12))
    assert np.all(rec.max_control <= 2 * core.mu_bar * (1 + 1e-12))
    twin = make_env(CASES[name], max_cycles=40)
    twin_rec, _ = run_episode(twin, seed=7, options=opts)
    assert twin_rec.min_distance.min() <= d.r
    if CASES[name].twin_collides:
        assert twin_rec.min_distance.min() <= twin.config.r_star


@st.composite
def admissible_starts(draw):
    """A planar case and a start satisfying Theorem 4.1's hypotheses: distance in
    (max r̄_i, max r̄_i + 3] m, any bearing, any velocities with ‖q̇_i(0)‖ ≤ η_i."""
    name = draw(st.sampled_from(PLANAR))
    d = case_design(name)
    eta = (d.eta[0] * (1 - 1e-12), d.eta[1] * (1 - 1e-12))
    margin = draw(st.floats(1e-6, 3.0))
    bearing = draw(st.floats(0.0, 2 * math.pi))
    centre = np.array([draw(st.floats(-5.0, 5.0)), draw(st.floats(-5.0, 5.0))])
    dist = max(d.r_bar) + margin
    e = np.array([math.cos(bearing), math.sin(bearing)])
    q = np.array([centre - 0.5 * dist * e, centre + 0.5 * dist * e])
    v = []
    for i, toward in enumerate((e, -e)):
        frac = draw(st.floats(0.0, 1.0))
        dev = draw(st.floats(-math.pi, math.pi))
        c, s = math.cos(dev), math.sin(dev)
        v.append(
            frac * eta[i] * np.array([c * toward[0] - s * toward[1], s * toward[0] + c * toward[1]])
        )
    goal = np.array([q[1] + 6 * e, q[0] - 6 * e])
    seed = draw(st.integers(0, 2**31 - 1))
    return name, {"q": q, "v": np.array(v), "goal": goal}, seed


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(admissible_starts())
def test_property_any_admissible_start_stays_outside_omega(start):
    name, opts, seed = start
    env = shielded_env(name, max_cycles=50)
    d, core = env.design, env.unwrapped.core
    rec, infos = run_episode(env, seed=seed, options=opts)
    assert rec.min_distance.min() > d.r, (name, opts, seed, rec.min_distance.min())
    assert min(i["agent_0"]["min_distance"] for i in infos) > d.r
    assert np.all(rec.max_speed <= core.eta * (1 + 1e-12))
    assert np.all(rec.max_control <= 2 * core.mu_bar * (1 + 1e-12))
    twin_rec, _ = run_episode(make_env(CASES[name], max_cycles=50), seed=seed, options=opts)
    assert twin_rec.min_distance.min() <= d.r, (name, opts, seed)


# ============================================================================ outside
@pytest.mark.parametrize("base", ["paper", "tangent+", "far"])
@pytest.mark.parametrize("factor", [1.5, 2.0, 3.0])
def test_actual_error_beyond_the_design_is_recorded_not_asserted(base, factor, record_property):
    """Actual ‖d_i‖ up to factor × the designed Δ_i (the design of the unscaled env,
    strict=False): the shield warns and runs; the distances are recorded only."""
    d = case_design(base)
    scaled = Case(tuple(Scaled(m, factor) for m in CASES[base].sensing))
    env = make_env(scaled, max_cycles=20)
    assert env.delta == pytest.approx(tuple(factor * x for x in d.delta))
    with warns_not_applicable(r"Delta_0 = .* m exceeds the design's 1.5 m"):
        sh = AvoidanceShield(env, design=d, strict=False)
    assert sh.design is d
    run_episode(sh, seed=0)  # the wrapper runs
    config = make_env(scaled, start_min_distance=1.5).config
    with warns_not_applicable("exceeds the design's"):
        rec, _ = run_batched(config, d, scenes=100, steps=50, seed=2000, strict=False)
    m = rec.min_distance
    assert np.isfinite(m).all()
    record_property("min_distance", float(m.min()))
    record_property("omega_entry_rate", float(np.mean(m <= d.r)))
    record_property("collision_rate", float(np.mean(m <= config.r_star)))
    print(
        f"{base} x{factor}: min distance {m.min():.3f} m (r = {d.r:.3f}), entered Omega in "
        f"{np.mean(m <= d.r):.2f}, collided in {np.mean(m <= config.r_star):.2f} of 100"
    )


@pytest.mark.parametrize("name", ["paper", "exact", "tangent+"])
@pytest.mark.parametrize("only", ["agent_0", "agent_1"])
def test_one_agent_shielded_is_recorded_not_asserted(name, only, record_property):
    """Remark 4.2: the non-cooperative partner chases at full μ̄_j unshielded."""
    env = make_env(CASES[name], max_cycles=50, start_min_distance=1.5)
    with warns_not_applicable("not every agent is shielded"):
        sh = AvoidanceShield(env, design=case_design(name), shielded=[only], strict=False)
    assert sh.shielded_agents == (only,)
    rec, infos = run_episode(sh, seed=0)
    other = "agent_1" if only == "agent_0" else "agent_0"
    assert max(i[only]["avoidance"] for i in infos) > 0  # the shielded one avoids
    assert all(i[other][k] == 0.0 for i in infos for k in SHIELD_KEYS)  # the other never
    config = env.unwrapped.config
    with warns_not_applicable("not every agent is shielded"):
        batch, _ = run_batched(
            config,
            case_design(name),
            scenes=100,
            steps=50,
            seed=3000,
            strict=False,
            shielded=[only],
        )
    m = batch.min_distance
    record_property("min_distance", float(m.min()))
    record_property("omega_entry_rate", float(np.mean(m <= case_design(name).r)))
    record_property("collision_rate", float(np.mean(m <= config.r_star)))
    print(
        f"{name}, only {only}: min distance {m.min():.3f} m, entered Omega in "
        f"{np.mean(m <= case_design(name).r):.2f}, collided in "
        f"{np.mean(m <= config.r_star):.2f} of 100"
    )


# ============================================================================ paper
@pytest.mark.parametrize("sensing", [None, (Exact(), Exact())], ids=["paper-sensing", "noise-free"])
def test_paper_scenario_stays_outside_omega(sensing):
    kw = {} if sensing is None else {"sensing": sensing}
    env = AvoidanceShield(colav_v0.parallel_env(scenario="paper", **kw))
    d = env.design
    assert d == design_for(env)
    rec, infos = run_episode(env, seed=0, policy=goal_policy)
    assert rec.min_distance.min() > d.r, rec.min_distance.min()
    assert min(i["agent_0"]["min_distance"] for i in infos) > d.r
    assert max(i["agent_0"]["in_conflict"] for i in infos) == 1.0  # a real encounter
    core = env.unwrapped.core
    assert np.all(rec.max_speed <= core.eta * (1 + 1e-12))
    assert np.all(rec.max_control <= 2 * core.mu_bar * (1 + 1e-12))
    twin_rec, _ = run_episode(
        colav_v0.parallel_env(scenario="paper", **kw), seed=0, policy=goal_policy
    )
    assert twin_rec.min_distance.min() <= env.unwrapped.config.r_star  # unshielded: collision


# ============================================================================ API
def test_design_exposed_and_solved_from_the_env_by_default():
    for name in ("paper", "delay", "exact"):
        env = make_env(CASES[name])
        sh = AvoidanceShield(env)
        assert isinstance(sh.design, Design)
        assert sh.design == design_for(env)
        assert sh.design.delta == pytest.approx(env.delta)
        core = env.unwrapped.core
        assert core.start_clearance == max(sh.design.r_bar)
        assert core.r == sh.design.r
    assert case_design("delay").delta != case_design("paper").delta  # not a fixed default


def test_an_explicit_design_is_used():
    env = colav_v0.parallel_env()
    d = design(
        mu=(50, 60), eta=(4, 5), delta=(1.5, 1.5), R=(5.5, 5.5), r_star=1.0, r=2.33, hold=0.005
    )
    sh = AvoidanceShield(env, design=d)
    assert sh.design is d
    assert env.core.r == 2.33 and env.core.start_clearance == max(d.r_bar)
    assert env.core.controller.control is avoidance_controller
    assert env.core.controller.owner is d and design_of(env) is d
    np.testing.assert_array_equal(env.core.controller.params[:, P_H], d.h)
    assert env.render_regions == (d.r, d.r_bar)
    assert env.info_keys == BASE_INFO_KEYS + SHIELD_INFO_KEYS


def assert_plain(env) -> None:
    """No shield installed: the env runs its own damped objective, nothing else."""
    c = env.core.controller
    assert c.control is damped and design_of(env) is None
    assert c.start_clearance is None and c.cost_radius is None and env.render_regions is None
    assert env.info_keys == BASE_INFO_KEYS


def test_valid_env_and_design_give_no_warning():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        AvoidanceShield(colav_v0.parallel_env())
        AvoidanceShield(make_env(CASES["delay"]), design=case_design("delay"))
        # a design for a larger Δ is valid for a smaller actual error
        AvoidanceShield(make_env(CASES["delay"]), design=case_design("paper"))


PAPER_MODELS = paper_sensing(2)
VIOLATIONS = {
    "delta": ({"sensing": tuple(Scaled(m, 2.0) for m in PAPER_MODELS)}, r"Delta_0 = 3 m exceeds"),
    "R": ({"R": (4.0, 4.0)}, r"R_0 = 4 m must exceed r_bar_0 \+ Delta_0"),
    "mu": ({"mu": (60.0, 60.0), "eta": (4.0, 5.0)}, r"agent_0: env mu = 60.*design's mu = 50"),
    "eta": ({"eta": (4.0, 4.0)}, r"agent_1: env mu = 60, eta = 4 differ.*eta = 5"),
    "r_star": ({"r_star": 2.5, "r": 3.0}, r"design r = 2.3\d* m is below the env's r_star = 2.5"),
    "hold": (
        {"substeps": 5},
        r"env's hold h = dt/substeps = 0.01 s exceeds the hold the design was solved for "
        r"\(0.005 s\)",
    ),
}


@pytest.mark.parametrize("what", list(VIOLATIONS))
def test_strict_raises_naming_the_violated_hypothesis(what):
    options, match = VIOLATIONS[what]
    env = colav_v0.parallel_env(**options)
    with pytest.raises(InfeasibleDesignError, match=match) as err:
        AvoidanceShield(env, design=case_design("paper"))
    assert isinstance(err.value, ValueError)
    assert "strict=False" in str(err.value)
    # nothing was installed
    assert_plain(env)


@pytest.mark.parametrize("what", [w for w in VIOLATIONS if w != "R"])
def test_not_strict_warns_and_installs(what):
    options, match = VIOLATIONS[what]
    env = colav_v0.parallel_env(max_cycles=5, **options)
    with warns_not_applicable(match):
        sh = AvoidanceShield(env, design=case_design("paper"), strict=False)
    assert design_of(env) is sh.design and env.core.controller is sh.controller
    run_episode(sh, seed=0)


def test_not_strict_still_refuses_when_the_law_is_undefined():
    # with R_i <= h_i eq. (5) has R² − h² <= 0: there is no law to run, strict or not
    env = colav_v0.parallel_env(max_cycles=5, R=(4.0, 4.0))
    with pytest.raises(InfeasibleDesignError, match=r"h_0 = .* < R_0 = 4 m"):
        AvoidanceShield(env, design=case_design("paper"), strict=False)
    assert_plain(env)


def test_strict_raises_infeasible_when_R_does_not_exceed_the_designs_h():
    env = colav_v0.parallel_env(R=(5.0, 5.0), sensing=(Exact(), Exact()))  # h = (5.30, 5.38)
    with pytest.raises(InfeasibleDesignError, match="R_0"):
        AvoidanceShield(env, design=case_design("paper"))


def test_unknown_shielded_agent_raises():
    env = colav_v0.parallel_env()
    with pytest.raises(ValueError, match=r"unknown agents \['agent_7'\]"):
        AvoidanceShield(env, shielded=["agent_0", "agent_7"])
    with pytest.raises(TypeError, match=r"now AvoidanceShield\(shielded=...\)"):
        AvoidanceShield(env, agents=["agent_0"])
    assert_plain(env)


def test_wrapping_twice_raises():
    env = colav_v0.parallel_env()
    sh = AvoidanceShield(env)
    with pytest.raises(ValueError, match="already runs the controller 'avoidance law"):
        AvoidanceShield(sh)
    with pytest.raises(ValueError, match="already runs the controller 'avoidance law"):
        AvoidanceShield(env)
    assert env.core.controller is sh.controller


def test_shield_infos_at_reset_and_every_step_numeric_bounded_nonzero_in_encounters():
    env = shielded_env("paper", max_cycles=60)
    rec, infos = run_episode(env, seed=0, options=head_on(env.unwrapped.core.eta, distance=8.0))
    for info in infos:
        for agent in env.possible_agents:
            for k in SHIELD_KEYS:
                x = info[agent][k]
                assert type(x) is float and math.isfinite(x)
                assert 0.0 <= x <= 1.0 + 1e-12, (k, x)
            assert info[agent]["in_conflict"] in (0.0, 1.0)
    for agent in env.possible_agents:
        assert all(infos[0][agent][k] == 0.0 for k in SHIELD_KEYS)
        # far apart at the start (> R): inactive; then the encounter switches it on fully
        assert infos[1][agent]["shield_active"] == 0.0
        assert max(i[agent]["shield_active"] for i in infos) > 0.0
        assert max(i[agent]["avoidance"] for i in infos) == pytest.approx(1.0)
        assert max(i[agent]["in_conflict"] for i in infos) == 1.0
    # the keys are the same at reset and step (TorchRL builds specs from the reset infos)
    assert all(info[a].keys() == infos[0][a].keys() for info in infos for a in info)
    # the plain env has none of them
    plain = colav_v0.parallel_env()
    _, info = plain.reset(seed=0)
    assert not set(SHIELD_KEYS) & set(info["agent_0"])


def test_avoidance_info_never_exceeds_one():
    env = shielded_env("paper", max_cycles=60, start_min_distance=1.5)
    values = []
    for seed in range(5):
        _, infos = run_episode(env, seed=seed)
        values += [i[a]["avoidance"] for i in infos for a in i]
    assert max(values) <= 1.0


def test_far_apart_shield_on_and_off_are_bit_identical():
    """Beyond R_i the law adds nothing: same seed, same actions, bit-identical trajectories
    (the shield only adds u^a; the action map, the noise stream and the rest are shared)."""
    opts = {
        "q": np.array([[-15.0, 0.0], [15.0, 0.0]]),
        "goal": np.array([[-25.0, 8.0], [25.0, -8.0]]),
    }
    on = AvoidanceShield(colav_v0.parallel_env(max_cycles=40))
    off = colav_v0.parallel_env(max_cycles=40)
    traces = []
    for env in (on, off):
        rng = np.random.default_rng(11)
        obs, _ = env.reset(seed=4, options=opts)
        trace = [env.state().copy()]
        while env.agents:
            acts = {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents}
            obs, rew, _, _, info = env.step(acts)
            trace += [env.state().copy(), *obs.values(), np.array(list(rew.values()))]
            trace.append(np.array([info["agent_1"]["measured_distance"]]))
            trace.append(np.array([info["agent_0"]["min_distance"]]))
        traces.append(trace)
        if env is on:
            assert info["agent_0"]["min_distance"] > max(env.unwrapped.core.R)  # stayed far
    assert len(traces[0]) == len(traces[1]) > 100
    for a, b in zip(traces[0], traces[1], strict=True):
        np.testing.assert_array_equal(a, b)
    assert not np.array_equal(traces[0][0], traces[0][-5])  # the agents did move


def test_objective_is_switched_off_inside_h():
    """Agents held inside h_i (the measured distance < h_i at every substep): two opposite
    actions give the same trajectory, up to rounding — u^o has no effect; without the law
    they differ (by 2 μ̄_i in control at the first substep)."""
    d = case_design("paper")
    opts = {"q": np.array([[0.0, 0.0], [4.0, 0.0]])}  # 4 m > max r̄ = 3.88 m, < h_i ≈ 5.3 m
    acts = [
        {"agent_0": np.array([1.0, 0.0]), "agent_1": np.array([-1.0, 0.0])},  # at each other
        {"agent_0": np.array([-1.0, 0.0]), "agent_1": np.array([1.0, 0.0])},  # apart
    ]

    def runs(env):
        return [run_episode(env, seed=5, options=opts, states=True, policy=_fixed(a)) for a in acts]

    shield = runs(shielded_env("paper", max_cycles=3))
    for rec, infos, _ in shield:
        assert np.all(rec.max_measured < np.array(d.h))
        assert all(i[a]["in_conflict"] == 1.0 for i in infos[1:] for a in i)
    np.testing.assert_allclose(shield[0][2], shield[1][2], rtol=0, atol=1e-9)
    plain = runs(make_env(CASES["paper"], max_cycles=3))
    # v after the first step differs by 2 μ̄_i a h Σ (1 − k h)^m over its substeps
    dv = np.linalg.norm(plain[0][2][0, 2:] - plain[1][2][0, 2:], axis=-1)
    env = make_env(CASES["paper"])
    k, h, S = env.core.k, env.config.hold, env.config.substeps
    expected = 2 * env.core.mu_bar * h * np.array([sum((1 - ki * h) ** m for m in range(S))
                                                    for ki in k])  # fmt: skip
    np.testing.assert_allclose(dv, expected, rtol=1e-9)


def _fixed(actions: dict):
    by_index = [actions["agent_0"], actions["agent_1"]]

    def policy(obs):
        return by_index[int(obs[-1] > 0.5)]

    return policy


# ============================================================================ reset
def test_random_starts_are_redrawn_outside_the_conflict_regions():
    env = AvoidanceShield(colav_v0.parallel_env(start_min_distance=1.5))
    plain = colav_v0.parallel_env(start_min_distance=1.5)
    r_bar = max(env.design.r_bar)
    shielded_d, plain_d = [], []
    for seed in range(300):
        _, info = env.reset(seed=seed)
        shielded_d.append(info["agent_0"]["distance"])
        _, info = plain.reset(seed=seed)
        plain_d.append(info["agent_0"]["distance"])
    assert min(shielded_d) > r_bar
    assert min(plain_d) <= r_bar  # without the shield these seeds start inside W_i
    assert sum(x <= r_bar for x in plain_d) >= 10


@pytest.mark.parametrize(
    "what, match",
    [
        ("on_boundary", r"conflict region.*max r_bar_i"),
        ("inside_W", r"conflict region.*max r_bar_i"),
        ("inside_omega", r"conflict region.*max r_bar_i"),
        ("speed_0", r"agent_0 initial speed .* exceeds eta_0"),
        ("speed_1", r"agent_1 initial speed .* exceeds eta_1"),
    ],
)
def test_fixed_starts_outside_the_hypotheses_raise(what, match):
    env = shielded_env("paper")
    d, eta = env.design, env.unwrapped.core.eta
    dist = {"on_boundary": max(d.r_bar), "inside_W": 3.5, "inside_omega": d.r}.get(what, 6.0)
    opts = {"q": np.array([[0.0, 0.0], [dist, 0.0]]), "v": np.zeros((2, 2))}
    if what.startswith("speed"):
        i = int(what[-1])
        opts["v"][i, 1] = eta[i] * (1 + 1e-9)
    with pytest.raises(ValueError, match=match):
        env.reset(seed=0, options=opts)
    if not what.startswith("speed"):
        colav_v0.parallel_env().reset(seed=0, options=opts)  # only the shield forbids it


def test_fixed_starts_just_inside_the_hypotheses_are_accepted():
    env = shielded_env("paper")
    d, eta = env.design, env.unwrapped.core.eta
    _, info = env.reset(seed=0, options=head_on(eta, distance=max(d.r_bar) + 1e-9))
    assert info["agent_0"]["distance"] > max(d.r_bar)
    np.testing.assert_array_equal(np.linalg.norm(env.unwrapped.core.v[0], axis=-1), eta)
