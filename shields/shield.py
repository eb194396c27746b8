"""The paper's avoidance law (eqs. 2–5) as a PettingZoo wrapper around colav_env."""

from __future__ import annotations

import functools
import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np
from pettingzoo.utils.env import AECEnv
from pettingzoo.utils.wrappers import BaseParallelWrapper

from colav_env.config import EnvConfig
from colav_env.controller import Controller, damped_controller
from colav_env.core import BatchedCore
from colav_env.env import ColavParallelEnv
from shields.conditions import Design, InfeasibleDesignError, design
from shields.law import (
    CONTROLLER_INFO,
    CONTROLLER_REDUCE,
    PARAM_NAMES,
    avoidance_controller,
    check_law_parameters,
    k_a,
)

__all__ = [
    "AvoidanceShield",
    "SHIELD_INFO_KEYS",
    "shield_controller",
    "shielded_flags",
    "design_for",
    "design_of",
    "install",
    "hypothesis_problems",
    "DEFAULT_SPEED_MARGIN",
    "unshielded_base",
]

#: The separating-speed margin [m/s] of :func:`design_for`'s designs: in the worst case each
#: agent still moves away from the other at more than this when their distance first reaches
#: r + ε, so the certificate does not rest on a zero slack that rounding could break.
DEFAULT_SPEED_MARGIN = 0.01
#: the info keys a shield adds to the env's (:data:`colav_env.BASE_INFO_KEYS`)
SHIELD_INFO_KEYS = CONTROLLER_INFO


def shielded_flags(config: EnvConfig, shielded: Sequence[str] | None) -> tuple[bool, ...]:
    """Which agents apply the law, from the agent names in ``shielded`` (``None``: all) —
    the one spelling of "which agents are shielded" across colav's fronts."""
    names = [f"agent_{i}" for i in range(config.n_agents)]
    if shielded is None:
        return tuple(True for _ in names)
    if isinstance(shielded, str) or not all(isinstance(a, str) for a in shielded):
        raise TypeError(
            f"shielded must be a sequence of agent names like {names}, got {shielded!r}"
        )
    unknown = sorted(set(shielded) - set(names))
    if unknown:
        raise ValueError(f"unknown agents {unknown} in shielded; the env has {names}")
    return tuple(a in shielded for a in names)


def shield_controller(config: EnvConfig, design: Design, shielded: Sequence[bool]) -> Controller:
    """The law of eqs. (2)–(5) with ``design``'s r and h_i as an env controller
    (:func:`shields.law.avoidance_controller`): per agent [shielded, μ̄_i, r, h_i, R_i, K^a_i,
    k_i, ρ_i], ρ_i the crosstalk share the design tolerates at the env's hold
    (:meth:`shields.Design.crosstalk_tolerance`, ``docs/n_agents.md``). It sets the ``cost``
    radius to r, the start clearance to max r̄_i and the regions drawn to (r, r̄_i)."""
    agents = config.agents
    mu_bar = np.array([a.mu_bar for a in agents])
    R = np.array([a.R for a in agents])
    h = np.array(design.h, dtype=float)
    check_law_parameters(mu_bar=mu_bar, r=design.r, h=h, R=R)
    params = {
        "shielded": np.asarray(shielded, dtype=float),
        "mu_bar": mu_bar,
        "r": design.r,
        "h": h,
        "R": R,
        "k_a": k_a(mu_bar, design.r, h, R),
        "k": [a.k for a in agents],
        # the crosstalk share the design tolerates in the system we simulate (its hold)
        "rho": design.crosstalk_tolerance(config.hold),
    }
    return Controller(
        avoidance_controller,
        params,
        param_names=PARAM_NAMES,
        info_keys=CONTROLLER_INFO,
        reduce=CONTROLLER_REDUCE,
        cost_radius=float(design.r),
        start_clearance=float(max(design.r_bar)),
        regions=(float(design.r), tuple(float(x) for x in design.r_bar)),
        name="avoidance law (eqs. 2-5)",
        owner=design,
    )


def design_of(env_or_core) -> Design | None:
    """The :class:`shields.Design` a colav env, VecEnv or core runs (its controller's), or
    ``None`` when it runs no shield."""
    core = getattr(getattr(env_or_core, "unwrapped", env_or_core), "core", env_or_core)
    owner = core.controller.owner
    return owner if isinstance(owner, Design) else None


def design_for(env_or_config, **kwargs) -> Design:
    """Solve the design for an env's own μ_i, η_i, R_i, r*, the Δ_i of its sensing models and
    its zero-order hold h = dt/substeps (the sampled-data condition of
    ``docs/sampled_data.md``), with a separating-speed margin of
    :data:`DEFAULT_SPEED_MARGIN`.

    :param env_or_config: a colav env (possibly wrapped) or its :class:`colav_env.EnvConfig`
    :param kwargs: passed to :func:`shields.design` (``eps``, ``r``, ``theta_step``,
        ``hold`` — 0 for the paper's continuous-time design —, ``speed_margin``)
    """
    cfg = _config_of(env_or_config)
    kwargs.setdefault("hold", cfg.hold)
    kwargs.setdefault("speed_margin", DEFAULT_SPEED_MARGIN)
    return _cached_design(
        tuple(a.mu for a in cfg.agents),
        tuple(a.eta for a in cfg.agents),
        tuple(cfg.delta),
        tuple(a.R for a in cfg.agents),
        cfg.r_star,
        tuple(sorted(kwargs.items())),
    )


@functools.lru_cache(maxsize=64)
def _cached_design(mu, eta, delta, R, r_star, kwargs) -> Design:
    """:func:`shields.design` memoised (designs are immutable; envs are built often)."""
    return design(mu=mu, eta=eta, delta=delta, R=R, r_star=r_star, **dict(kwargs))


def unshielded_base(env, wrapper: str) -> ColavParallelEnv:
    """The colav parallel env under ``env`` for a shield named ``wrapper`` to wrap: refuses an
    AEC env, anything that is not a colav parallel env, and an env that already runs a
    controller other than its own damped objective (one shield per env)."""
    if isinstance(env, AECEnv):
        raise TypeError(
            f"{wrapper} wraps a colav *parallel* env (colav_v0.parallel_env()), got "
            f"{type(env).__name__}; for the AEC view shield the parallel env first and "
            f"convert it: pettingzoo.utils.parallel_to_aec({wrapper}(parallel_env()))"
        )
    if not isinstance(getattr(env, "unwrapped", None), ColavParallelEnv):
        raise TypeError(f"{wrapper} wraps a colav parallel env, got {env!r}")
    base = env.unwrapped
    installed = base.core.controller
    if installed.name != damped_controller(base.core.k).name:
        raise ValueError(f"this env already runs the controller {installed.name!r}")
    return base


def _config_of(env_or_config) -> EnvConfig:
    if isinstance(env_or_config, EnvConfig):
        return env_or_config
    cfg = getattr(getattr(env_or_config, "unwrapped", env_or_config), "config", None)
    if not isinstance(cfg, EnvConfig):
        raise TypeError(f"expected a colav env or EnvConfig, got {type(env_or_config).__name__}")
    return cfg


def hypothesis_problems(
    config: EnvConfig, d: Design, shielded: Sequence[str] | None = None
) -> list[str]:
    """The hypotheses of Theorem 4.1 that an env with ``config`` and design ``d`` violates.

    Checked: the design itself (:meth:`shields.Design.verify`: its derived k_i, r̄_i and h_i
    recomputed from θ_i, r, ε and its specification and compared, and (9), (10) / (S1)
    re-checked, so a record whose stored numbers were edited is refused by name);
    Δ_i(env) ≤ Δ_i(design); μ_i, η_i of the design are the env's;
    R_i > r̄_i + Δ_i; r ≥ r*; both agents shielded; and the env's zero-order hold
    h = dt/substeps: the design must have been solved for a hold at least h and satisfy the
    sampled-data condition at h itself (``docs/sampled_data.md``). (Starts are checked at
    reset.)
    """
    if not isinstance(d, Design):
        raise TypeError(
            f"design must be a shields.Design (design_for(env), shields.design(...) or "
            f"Design.from_dict(record)), got {type(d).__name__}"
        )
    if d.n_agents != config.n_agents:
        raise InfeasibleDesignError(
            f"the design is for {d.n_agents} agents but the env has {config.n_agents}"
        )
    out = []
    try:
        d.verify()
    except InfeasibleDesignError as exc:
        out.append(f"the design does not verify (Design.verify): {exc}")
    h = config.hold
    if h > d.hold * (1 + 1e-12):
        out.append(
            f"the env's hold h = dt/substeps = {h:.6g} s exceeds the hold the design was "
            f"solved for ({d.hold:.6g} s{', continuous time' if d.hold == 0 else ''}); solve "
            f"it with design_for(env) or design(..., hold={h:.6g}), or use more substeps"
        )
    else:
        for why in d.covers_hold(h):
            out.append(
                f"the design (solved for hold {d.hold:.6g} s) does not cover the env's hold "
                f"h = {h:.6g} s: {why}"
            )
    env_delta = config.delta
    for i, a in enumerate(config.agents):
        if env_delta[i] > d.delta[i] * (1 + 1e-12):
            out.append(
                f"agent_{i}'s sensing error bound Delta_{i} = {env_delta[i]:.4g} m exceeds "
                f"the design's {d.delta[i]:.4g} m"
            )
        if not np.isclose(a.mu, d.mu[i], rtol=1e-9) or not np.isclose(a.eta, d.eta[i], rtol=1e-9):
            out.append(
                f"agent_{i}: env mu = {a.mu:.4g}, eta = {a.eta:.4g} differ from the design's "
                f"mu = {d.mu[i]:.4g}, eta = {d.eta[i]:.4g}"
            )
        delta_i = max(d.delta[i], env_delta[i])  # the law needs h_i = r̄_i + Δ_i(design) < R_i
        if not a.R > d.r_bar[i] + delta_i:
            out.append(
                f"agent_{i}: R_{i} = {a.R:.4g} m must exceed r_bar_{i} + Delta_{i} = "
                f"{d.r_bar[i]:.4g} + {delta_i:.4g} m"
            )
    if config.r_star > d.r:
        out.append(f"design r = {d.r:.4g} m is below the env's r_star = {config.r_star:.4g} m")
    if not all(shielded_flags(config, shielded)):
        out.append("not every agent is shielded; the theorem needs all of them (Remark 4.2)")
    return out


def checked_controller(
    config: EnvConfig,
    design: Design | None = None,
    *,
    strict: bool = True,
    shielded: Sequence[str] | None = None,
    stacklevel: int = 2,
) -> tuple[Design, Controller]:
    """The design (``None``: :func:`design_for`) and its :func:`shield_controller` for an
    env with ``config``, after checking the hypotheses of Theorem 4.1: a failed one raises
    :class:`shields.InfeasibleDesignError` if ``strict``, else warns. Every shielded front
    builds its controller here."""
    d = design_for(config) if design is None else design
    for problem in hypothesis_problems(config, d, shielded):
        if strict:
            raise InfeasibleDesignError(problem + " (strict=False to run anyway)")
        warnings.warn(f"Theorem 4.1 does not apply: {problem}", stacklevel=stacklevel + 1)
    R = [a.R for a in config.agents]
    h_over_R = [i for i in range(len(d.h)) if not d.h[i] < R[i]]
    if h_over_R:  # eq. (5) itself is undefined then (R² − h² ≤ 0): no law to run, strict or not
        i = h_over_R[0]
        raise InfeasibleDesignError(
            f"agent_{i}: the law needs h_{i} = r_bar_{i} + Delta_{i} = {d.h[i]:.4g} m < "
            f"R_{i} = {R[i]:.4g} m (eq. 5); enlarge R or redesign"
        )
    return d, shield_controller(config, d, shielded_flags(config, shielded))


def install(
    core: BatchedCore,
    design: Design | None = None,
    *,
    strict: bool = True,
    shielded: Sequence[str] | None = None,
    stacklevel: int = 2,
) -> tuple[Design, Controller]:
    """Run the law as ``core``'s per-substep controller (``core.use_controller``), checked
    by :func:`checked_controller`. The core's ``cost`` radius becomes the design's r and its
    start clearance max r̄_i (random starts redrawn outside W_i ∪ Ω, fixed ones raise).

    :return: the design used and the controller
    """
    d, controller = checked_controller(
        core.config, design, strict=strict, shielded=shielded, stacklevel=stacklevel + 1
    )
    core.use_controller(controller)
    return d, controller


class AvoidanceShield(BaseParallelWrapper):
    """Shield a colav env with the avoidance law of eqs. (2)–(5).

    The policy's action keeps its meaning — it is mapped to the objective control u_i^o
    exactly as in the unshielded env — and the law, installed as the core's per-substep
    controller, adds u_i^a and attenuates u_i^o by (1 − ‖u_i^a‖/μ̄_i) on every fresh
    measurement. Under the hypotheses of Theorem 4.1 the true distance stays > r. With N > 2
    agents each agent sums its detected neighbours' terms, scaled back to ‖u^a‖ ≤ μ̄_i; the
    pairwise guarantee then holds while the certificate of ``docs/n_agents.md`` does (the
    ``certified`` info), not otherwise.

    Checked at construction (:class:`shields.InfeasibleDesignError` if ``strict``, else a
    warning): the env's Δ_i do not exceed the design's; R_i > r̄_i + Δ_i; the design's μ_i
    and η_i are the env's; every agent shielded. At reset, random starts are redrawn until
    they lie outside W_i ∪ Ω; fixed starts (the paper scenario, ``options``) inside raise.

    Infos gain ``shield_active`` (fraction of the step's substeps with u^a ≠ 0),
    ``avoidance`` (max ‖u^a‖/μ̄_i over the step), ``in_conflict`` (1 if a perceived
    distance was < h_i at any substep), ``certified`` (1 if the N-agent certificate held at
    every substep: the other neighbours' push on an agent in conflict at most ρ_i μ̄_i;
    always for two agents, never for an unshielded agent) and ``intervention`` (mean
    ‖u − (u^o − k q̇)‖/μ̄_i). Rendering draws Ω and W_i.

    :param env: a colav parallel env (possibly wrapped)
    :param design: the :class:`shields.Design`; ``None`` solves it with :func:`design_for`
    :param strict: raise (True) or warn (False) when a hypothesis fails
    :param shielded: the names of the agents that apply the law (default: all)
    """

    def __init__(
        self,
        env,
        design: Design | None = None,
        *,
        strict: bool = True,
        shielded: Sequence[str] | None = None,
        **renamed: Any,
    ) -> None:
        if "agents" in renamed:
            raise TypeError("AvoidanceShield(agents=...) is now AvoidanceShield(shielded=...)")
        if renamed:
            raise TypeError(f"AvoidanceShield got unexpected keyword(s) {sorted(renamed)}")
        base = unshielded_base(env, "AvoidanceShield")
        super().__init__(env)
        flags = shielded_flags(base.config, shielded)
        named = zip(base.possible_agents, flags, strict=True)
        self.shielded_agents = tuple(a for a, f in named if f)
        self.strict = strict
        self.design, self.controller = install(
            base.core, design, strict=strict, shielded=shielded, stacklevel=3
        )

    def render(self, mode: str | None = None):
        """The wrapped env's frame (``mode`` as in :meth:`ColavParallelEnv.render`)."""
        return self.env.render() if mode is None else self.env.render(mode)
