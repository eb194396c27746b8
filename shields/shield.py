"""The paper's avoidance law (eqs. 2–5) as a PettingZoo wrapper around colav_env."""

from __future__ import annotations

import functools
import warnings
from collections.abc import Sequence

import numpy as np
from pettingzoo.utils.env import AECEnv
from pettingzoo.utils.wrappers import BaseParallelWrapper

from colav_env.config import EnvConfig
from colav_env.core import BatchedCore
from colav_env.env import BASE_INFO_KEYS, SHIELD_INFO_KEYS, ColavParallelEnv
from shields.design import Design, InfeasibleDesignError, design
from shields.law import avoidance_control, check_law_parameters, combined_control, k_a

__all__ = [
    "AvoidanceShield",
    "ShieldController",
    "design_for",
    "install",
    "hypothesis_problems",
    "DEFAULT_SPEED_MARGIN",
]

#: The separating-speed margin [m/s] of :func:`design_for`'s designs: in the worst case each
#: agent still moves away from the other at more than this when their distance first reaches
#: r + ε, so the certificate does not rest on a zero slack that rounding could break.
DEFAULT_SPEED_MARGIN = 0.01


class ShieldController:
    """Eq. (2) with the avoidance of eq. (5), for the core's per-substep controller hook.

    All per-agent parameters have shape (N,); arrays passed at call time are (B, N, n) and
    ``detected`` (B, N). An agent not in ``shielded`` gets u^a ≡ 0 (the plain damped
    objective), for evaluating a non-cooperative partner (Remark 4.2).

    :param mu_bar: μ̄_i [m/s²]
    :param k: k_i [1/s]
    :param r: avoidance radius r [m]
    :param h: full-avoidance radii h_i = r̄_i + Δ_i [m]
    :param R: detection radii R_i [m]
    :param shielded: (N,) bool, which agents apply the avoidance
    """

    def __init__(self, *, mu_bar, k, r, h, R, shielded=(True, True)) -> None:
        self.mu_bar = np.asarray(mu_bar, dtype=float)
        self.k = np.asarray(k, dtype=float)
        self.r = float(r)
        self.h = np.asarray(h, dtype=float)
        self.R = np.asarray(R, dtype=float)
        self.shielded = np.asarray(shielded, dtype=bool)
        self._kernel_for = None
        self._kernel = None
        check_law_parameters(mu_bar=self.mu_bar, r=self.r, h=self.h, R=self.R)

    def kernel_params(self, core):
        """The compiled kernel's view of this controller: (mode, shielded, r, h, K^a), or
        ``None`` if it was built for other μ̄, k or R than ``core``'s (the NumPy path then
        runs it as given). Computed once per core."""
        if self._kernel_for is not core:
            same = (np.array_equal(self.mu_bar, core.mu_bar) and np.array_equal(self.k, core.k)
                    and np.array_equal(self.R, core.R))  # fmt: skip
            ka = np.asarray(k_a(self.mu_bar, self.r, self.h, self.R), dtype=float)
            self._kernel = (1, self.shielded.copy(), self.r, self.h.copy(), ka) if same else None
            self._kernel_for = core
        return self._kernel

    def __call__(self, u_o, q, v, q_hat_rel, detected):
        u_a = avoidance_control(q_hat_rel, mu_bar=self.mu_bar, r=self.r, h=self.h, R=self.R)
        on = detected & self.shielded
        u_a = np.where(on[..., None], u_a, 0.0)
        u = combined_control(u_o, u_a, v, mu_bar=self.mu_bar, k=self.k)
        # ‖μ̄ q/‖q‖‖ can be μ̄(1 + 1 ulp); combined_control already rejects anything larger,
        # so the clip removes only rounding and keeps the info in [0, 1] as documented
        frac = np.minimum(np.linalg.norm(u_a, axis=-1) / self.mu_bar, 1.0)
        conflict = on & (np.linalg.norm(q_hat_rel, axis=-1) < self.h)
        return u, frac, conflict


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
    kwargs.setdefault("hold", cfg.h)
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


def _config_of(env_or_config) -> EnvConfig:
    if isinstance(env_or_config, EnvConfig):
        return env_or_config
    cfg = getattr(getattr(env_or_config, "unwrapped", env_or_config), "config", None)
    if not isinstance(cfg, EnvConfig):
        raise TypeError(f"expected a colav env or EnvConfig, got {type(env_or_config).__name__}")
    return cfg


def hypothesis_problems(config: EnvConfig, d: Design, shielded=(True, True)) -> list[str]:
    """The hypotheses of Theorem 4.1 that an env with ``config`` and design ``d`` violates.

    Checked: Δ_i(env) ≤ Δ_i(design); μ_i, η_i of the design are the env's;
    R_i > r̄_i + Δ_i; r ≥ r*; both agents shielded; and the env's zero-order hold
    h = dt/substeps: the design must have been solved for a hold at least h and satisfy the
    sampled-data condition at h itself (``docs/sampled_data.md``). (Starts are checked at
    reset.)
    """
    out = []
    h = config.h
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
    if not all(shielded):
        out.append("only one agent is shielded; the theorem needs both (Remark 4.2)")
    return out


def install(
    core: BatchedCore,
    design: Design | None = None,
    *,
    strict: bool = True,
    shielded: Sequence[bool] = (True, True),
    stacklevel: int = 2,
) -> tuple[Design, ShieldController]:
    """Install the law as ``core``'s per-substep controller; every front shares this.

    Sets the core's avoidance radius r (for the ``cost`` signal) to the design's and its
    start clearance to max r̄_i (random starts redrawn outside W_i ∪ Ω, fixed ones raise).

    :return: the design used and the installed controller
    """
    d = design_for(core.config) if design is None else design
    for problem in hypothesis_problems(core.config, d, shielded):
        if strict:
            raise InfeasibleDesignError(problem + " (strict=False to run anyway)")
        warnings.warn(f"Theorem 4.1 does not apply: {problem}", stacklevel=stacklevel + 1)
    h_over_R = [i for i in range(len(d.h)) if not d.h[i] < core.R[i]]
    if h_over_R:  # eq. (5) itself is undefined then (R² − h² ≤ 0): no law to run, strict or not
        i = h_over_R[0]
        raise InfeasibleDesignError(
            f"agent_{i}: the law needs h_{i} = r_bar_{i} + Delta_{i} = {d.h[i]:.4g} m < "
            f"R_{i} = {core.R[i]:.4g} m (eq. 5); enlarge R or redesign"
        )
    controller = ShieldController(
        mu_bar=core.mu_bar, k=core.k, r=d.r, h=np.array(d.h), R=core.R, shielded=shielded
    )
    core.set_controller(controller)
    core.r = d.r
    core.hypothesis_radius = float(max(d.r_bar))
    return d, controller


class AvoidanceShield(BaseParallelWrapper):
    """Shield a colav env with the avoidance law of eqs. (2)–(5).

    The policy's action keeps its meaning — it is mapped to the objective control u_i^o
    exactly as in the unshielded env — and the law, installed as the core's per-substep
    controller, adds u_i^a and attenuates u_i^o by (1 − ‖u_i^a‖/μ̄_i) on every fresh
    measurement. Under the hypotheses of Theorem 4.1 the true distance stays > r.

    Checked at construction (:class:`shields.InfeasibleDesignError` if ``strict``, else a
    warning): the env's Δ_i do not exceed the design's; R_i > r̄_i + Δ_i; the design's μ_i
    and η_i are the env's; both agents shielded. At reset, random starts are redrawn until
    they lie outside W_i ∪ Ω; fixed starts (the paper scenario, ``options``) inside raise.

    Infos gain ``shield_active`` (fraction of the step's substeps with u^a ≠ 0),
    ``avoidance`` (max ‖u^a‖/μ̄_i over the step) and ``in_conflict`` (1 if the perceived
    distance was < h_i at any substep). Rendering draws Ω and W_i.

    :param env: a colav parallel env (possibly wrapped)
    :param design: the :class:`shields.Design`; ``None`` solves it with :func:`design_for`
    :param strict: raise (True) or warn (False) when a hypothesis fails
    :param agents: the agents that apply the law (default: both)
    """

    def __init__(
        self,
        env,
        design: Design | None = None,
        *,
        strict: bool = True,
        agents: Sequence[str] | None = None,
    ) -> None:
        if isinstance(env, AECEnv):
            raise TypeError(
                f"AvoidanceShield wraps a colav *parallel* env (colav_v0.parallel_env()), got "
                f"{type(env).__name__}; for the AEC view shield the parallel env first and "
                "convert it: pettingzoo.utils.parallel_to_aec(AvoidanceShield(parallel_env()))"
            )
        if not isinstance(getattr(env, "unwrapped", None), ColavParallelEnv):
            raise TypeError(f"AvoidanceShield wraps a colav parallel env, got {env!r}")
        super().__init__(env)
        base = env.unwrapped
        if getattr(base, "shield", None) is not None:
            raise ValueError("this env already has an AvoidanceShield installed")
        agents = list(base.possible_agents if agents is None else agents)
        unknown = set(agents) - set(base.possible_agents)
        if unknown:
            raise ValueError(f"unknown agents {sorted(unknown)}; have {base.possible_agents}")
        shielded = tuple(a in agents for a in base.possible_agents)
        self.shielded_agents = tuple(agents)
        self.strict = strict
        self.design, self.controller = install(
            base.core, design, strict=strict, shielded=shielded, stacklevel=3
        )
        base.info_keys = BASE_INFO_KEYS + SHIELD_INFO_KEYS
        base.render_regions = (self.design.r, np.array(self.design.r_bar))
        base.shield = self

    def render(self, mode: str | None = None):
        """The wrapped env's frame (``mode`` as in :meth:`ColavParallelEnv.render`)."""
        return self.env.render() if mode is None else self.env.render(mode)
