"""A native stable-baselines3 VecEnv over the batched core (parameter sharing).

``n_scenes`` scenes of N agents give ``num_envs = N * n_scenes`` slots; slot ``N*b + i`` is
agent ``agent_i`` of scene ``b``. All slots share one policy. Dynamics, sensing, rewards,
controller and info keys are the PettingZoo env's — the same
:class:`colav_env.core.BatchedCore` runs both. The shielded VecEnv is
:func:`shields.make_vec_env` (this one with the law as its ``controller``).

Seeding: ``seed(s)`` (which ``PPO(seed=s)`` calls) gives scene b the seed ``s + b`` at the
next ``reset()``, so scene b replays ``colav_v0.parallel_env().reset(seed=s + b)`` exactly.
When a scene's episode ends, both its slots report ``done``, their infos carry
``terminal_observation`` and ``TimeLimit.truncated`` (True for a time-limit end, so SB3
bootstraps it), and the scene restarts from its own Generator.
"""

from __future__ import annotations

from collections.abc import MutableMapping
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvWrapper

from colav_env.config import EnvConfig, make_config
from colav_env.controller import Controller
from colav_env.core import BatchedCore

__all__ = ["ColavVecEnv", "make_vec_env", "MarkTruncations", "SlotInfo"]


class _Frame:
    """One step's info arrays (flat over slots) and the extra keys set on slots."""

    __slots__ = ("arrays", "extra")

    def __init__(self, arrays: dict[str, np.ndarray]) -> None:
        self.arrays = arrays
        self.extra: dict[int, dict[str, Any]] = {}


class SlotInfo(MutableMapping):
    """One slot's info dict: a view of the latest step's info arrays.

    Behaves as the PettingZoo env's per-agent info dict (the same keys, float values) plus
    what is set on it (``terminal_observation``, ``TimeLimit.truncated``, ...). The
    ``num_envs`` views are made once and rebound to each step's arrays, so a step costs no
    per-slot allocation; like a NumPy buffer, a view read after the next ``step()`` shows
    that step's values — ``copy()`` gives a plain-dict snapshot (SB3's wrappers copy).
    """

    __slots__ = ("_owner", "_slot")

    def __init__(self, owner: ColavVecEnv, slot: int) -> None:
        self._owner = owner
        self._slot = slot

    def __getitem__(self, key: str) -> Any:
        frame = self._owner._frame
        extra = frame.extra.get(self._slot)
        if extra is not None and key in extra:
            return extra[key]
        return float(frame.arrays[key][self._slot])

    def __setitem__(self, key: str, value: Any) -> None:
        self._owner._frame.extra.setdefault(self._slot, {})[key] = value

    def __delitem__(self, key: str) -> None:
        del self._owner._frame.extra[self._slot][key]

    def __iter__(self):
        frame = self._owner._frame
        yield from frame.arrays
        yield from (k for k in frame.extra.get(self._slot, ()) if k not in frame.arrays)

    def __len__(self) -> int:
        return sum(1 for _ in self)

    def get(self, key: str, default: Any = None) -> Any:
        frame = self._owner._frame
        extra = frame.extra.get(self._slot)
        if extra is not None and key in extra:
            return extra[key]
        arr = frame.arrays.get(key)
        return default if arr is None else float(arr[self._slot])

    def copy(self) -> dict[str, Any]:
        return dict(self)

    def __repr__(self) -> str:
        return repr(dict(self))


class ColavVecEnv(VecEnv):
    """SB3 VecEnv of ``n_scenes`` × N agent slots; see the module docstring.

    :param n_scenes: number of scenes B
    :param config: the environment configuration
    :param controller: the per-substep :class:`colav_env.controller.Controller` (``None``:
        the env's damped objective)
    """

    def __init__(
        self, n_scenes: int, config: EnvConfig, *, controller: Controller | None = None
    ) -> None:
        self.config = config
        self.core = BatchedCore(config, n_scenes, controller)
        self.n_scenes = n_scenes
        self.n_agents = N = config.n_agents
        self.render_mode = None
        #: the info keys of every slot: the env's and the controller's
        self.info_keys: tuple[str, ...] = self.core.info_keys
        low, high = self.core.obs_bounds()
        obs_space = spaces.Box(low, high, dtype=np.float32)
        act_space = spaces.Box(-1.0, 1.0, (config.n_dof,), dtype=np.float32)
        super().__init__(N * n_scenes, obs_space, act_space)
        self._actions: np.ndarray | None = None
        self._views = [SlotInfo(self, s) for s in range(N * n_scenes)]
        self._frame = _Frame({})
        self._ep_return = np.zeros((n_scenes, N))
        self._ep_len = np.zeros(n_scenes, dtype=np.int64)

    # ------------------------------------------------------------------ seeding
    def seed(self, seed: int | None = None) -> list[int | None]:
        """Scene b gets ``seed + b`` at the next reset (both its slots report that seed)."""
        if seed is None:
            seed = int(np.random.SeedSequence().generate_state(1)[0])
        self._seeds = [seed + b for b in range(self.n_scenes) for _ in range(self.n_agents)]
        return self._seeds

    # ------------------------------------------------------------------ API
    def reset(self) -> np.ndarray:
        seeds = self._seeds[:: self.n_agents]
        for b, s in enumerate(seeds):
            if s is not None:
                self.core.seed_scene(b, s)
        self.core.reset_scenes(range(self.n_scenes))
        self._reset_seeds()
        self._ep_return[:] = 0
        self._ep_len[:] = 0
        info = self.core.reset_info()
        self.reset_infos = self._infos(info)
        return self.core.observations().reshape(self.num_envs, -1)

    def step_async(self, actions: np.ndarray) -> None:
        a = np.asarray(actions, dtype=float)
        n = self.config.n_dof
        if a.shape != (self.num_envs, n):
            raise ValueError(f"actions must have shape ({self.num_envs}, {n}), got {a.shape}")
        bad = ~np.isfinite(a).all(axis=1)
        if bad.any():
            slot = int(np.flatnonzero(bad)[0])
            b, i = divmod(slot, self.n_agents)
            raise ValueError(
                f"action of slot {slot} (scene {b}, agent_{i}) "
                f"must be finite, got {a[slot].tolist()}"
            )
        self._actions = a.reshape(self.n_scenes, self.n_agents, n)

    def step_wait(self):
        if self._actions is None:
            raise RuntimeError("step_wait() without step_async()")
        actions, self._actions = self._actions, None
        out = self.core.step(actions)
        obs = out.obs.reshape(self.num_envs, -1)
        rewards = out.reward.reshape(-1).astype(np.float32)
        done_scene = out.terminated | out.truncated
        dones = np.repeat(done_scene, self.n_agents)
        infos = self._infos(out.info)
        self._ep_return += out.reward
        self._ep_len += 1
        ended = np.flatnonzero(done_scene)
        if ended.size:
            for b in ended:
                for i in range(self.n_agents):
                    slot = self.n_agents * b + i
                    infos[slot]["terminal_observation"] = obs[slot].copy()
                    infos[slot]["TimeLimit.truncated"] = bool(out.truncated[b])
                    infos[slot]["episode_return"] = float(self._ep_return[b, i])
                    infos[slot]["episode_length"] = int(self._ep_len[b])
            self._ep_return[ended] = 0
            self._ep_len[ended] = 0
            self.core.reset_scenes(ended)
            fresh = self.core.observations()
            for b in ended:
                obs[self.n_agents * b : self.n_agents * (b + 1)] = fresh[b]
        return obs, rewards, dones, infos

    def _infos(self, info: dict[str, np.ndarray]) -> list[SlotInfo]:
        self._frame = _Frame({k: info[k].reshape(-1) for k in self.info_keys})
        return list(self._views)

    def close(self) -> None:
        pass

    # ------------------------------------------------------------------ SB3 plumbing
    def _indices(self, indices) -> list[int]:
        return list(self._get_indices(indices))

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        """Attributes are shared by all slots (one core): the same value for each index."""
        value = getattr(self, attr_name)
        return [value for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        if indices is not None and len(self._indices(indices)) != self.num_envs:
            raise ValueError("colav slots share one core: set_attr applies to all slots only")
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs):
        method = getattr(self, method_name)
        return [method(*method_args, **method_kwargs) for _ in self._indices(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False for _ in self._indices(indices)]

    def get_images(self):
        raise NotImplementedError("render a single scene with colav_v0.parallel_env instead")


def make_vec_env(
    n_scenes: int,
    *,
    seed: int | None = None,
    config: EnvConfig | None = None,
    controller: Controller | None = None,
    **env_kwargs: Any,
) -> ColavVecEnv:
    """A :class:`ColavVecEnv` of ``n_scenes`` scenes (``N * n_scenes`` slots).

    :param n_scenes: number of scenes
    :param seed: if given, the next ``reset()`` seeds scene b with ``seed + b``
    :param config: a base :class:`colav_env.EnvConfig`
    :param controller: the per-substep controller (``None``: the damped objective)
    :param env_kwargs: the same options as ``colav_v0.parallel_env``
    """
    moved = sorted({"shield", "shielded", "strict"} & set(env_kwargs))
    if moved:
        raise TypeError(
            f"colav_env.make_vec_env({', '.join(a + '=' for a in moved)}...) moved: the "
            "shielded VecEnv is shields.make_vec_env(n_scenes, design=None, shielded=None, "
            "strict=True, ...)"
        )
    venv = ColavVecEnv(n_scenes, make_config(config, **env_kwargs), controller=controller)
    if seed is not None:
        venv.seed(seed)
    return venv


class MarkTruncations(VecEnvWrapper):
    """Add SB3's ``TimeLimit.truncated`` to a SuperSuit-built SB3 VecEnv's infos
    (``docs/integrations.md``).

    SuperSuit 3.11 loses the termination/truncation distinction on two paths:

    - ``SB3VecEnvWrapper.step_wait`` (what ``concat_vec_envs_v1(...,
      base_class="stable_baselines3")`` returns) folds the per-slot ``terminations`` and
      ``truncations`` arrays into one ``done`` and drops them, so SB3 sees no
      ``TimeLimit.truncated`` and never bootstraps a time-limit end;
    - the infos cannot recover it: at an episode end ``MarkovVectorEnv.step`` auto-resets
      and returns ``{**step_info, **reset_info}`` per agent, so every key the reset infos
      carry too (all of colav's: ``success``, ``collision``, ...) shows the *reset's* value
      (``collision = success = 0`` at every end).

    So this wrapper reads the flags, not the infos. It steps the gymnasium vector env under
    ``SB3VecEnvWrapper`` itself (``ConcatVecEnv``, or ``ProcConcatVec`` for
    ``num_cpus >= 2``), whose ``terminations`` / ``truncations`` are the PettingZoo
    ``terminations`` / ``truncations`` dicts of the terminal step, taken before the reset.
    At a ``done``, slot s gets ``TimeLimit.truncated = truncations[s] and not
    terminations[s]`` (as SB3's ``DummyVecEnv`` sets it): a collision, or a success with
    ``terminate_on_success``, is a termination (False, not bootstrapped); a ``max_cycles``
    end is a truncation (True, bootstrapped from ``terminal_observation``). This is exact
    for any N and number of copies and does not depend on what the infos hold. ``dones``
    is returned as bool, as SB3's VecEnvs do.

    At a ``done`` the env's own info keys still read the reset's values (SuperSuit's merge,
    above); ``terminal_observation`` is the terminal step's. The native
    :class:`ColavVecEnv` has neither issue.

    :param venv: the VecEnv ``concat_vec_envs_v1(..., base_class="stable_baselines3")``
        returned, unwrapped; SB3 wrappers (``VecMonitor``, ``VecNormalize``) go outside

    >>> import supersuit as ss
    >>> venv = ss.concat_vec_envs_v1(ss.pettingzoo_env_to_vec_env_v1(env), 4,
    ...                              base_class="stable_baselines3")   # doctest: +SKIP
    >>> venv = MarkTruncations(venv)                                    # doctest: +SKIP
    """

    def __init__(self, venv: VecEnv) -> None:
        from supersuit.vector.sb3_vector_wrapper import SB3VecEnvWrapper

        if not isinstance(venv, SB3VecEnvWrapper):
            raise TypeError(
                "MarkTruncations reads the terminations and truncations that SuperSuit's "
                "SB3VecEnvWrapper drops, so it wraps the VecEnv that supersuit."
                "concat_vec_envs_v1(..., base_class='stable_baselines3') returned, got "
                f"{type(venv).__name__}: apply MarkTruncations first, other SB3 wrappers "
                "around it"
            )
        super().__init__(venv)

    def reset(self):
        return self.venv.reset()

    def step_wait(self):
        # what SB3VecEnvWrapper.step_wait calls, keeping the two arrays it drops
        obs, rew, terminations, truncations, infos = self.venv.venv.step_wait()
        terminated = np.asarray(terminations, dtype=bool)
        truncated = np.asarray(truncations, dtype=bool)
        dones = terminated | truncated
        for s in np.flatnonzero(dones):
            infos[s]["TimeLimit.truncated"] = bool(truncated[s] and not terminated[s])
        return obs, rew, dones, infos
