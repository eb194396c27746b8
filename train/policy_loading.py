"""Policy loading for :mod:`train.evaluate` and the scripts built on it: :func:`load_policy`
turns a ``--policy`` spec (:data:`POLICY_FORMATS`) into a batched, deterministic policy
(observations (..., obs_dim) -> actions (..., n)): a built-in of :mod:`train.policies`, a
:mod:`train.ppo` run directory (:class:`SafePolicy`, the pickle-free files of
:mod:`train.artefacts`), or, with ``trust_pickle``, a stable-baselines3 ``.zip``
(:class:`TrainedPolicy`) or an RLlib checkpoint. A saved policy's observation and action sizes
are checked against the env before its network is built (:func:`check_policy_fits`);
:func:`policy_files` lists the files to ship to Ray workers. torch and stable-baselines3 are
imported only when a trained policy is loaded.
"""

from __future__ import annotations

import contextlib
import pickle
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from colav_env.config import EnvConfig
from train.policies import (
    EpisodeRandomPolicy,
    ObsLayout,
    aggressive_policy,
    forward_in_blocks,
    goal_policy,
)

__all__ = [
    "POLICY_FORMATS",
    "SafePolicy",
    "TrainedPolicy",
    "check_policy_fits",
    "load_policy",
    "one_torch_thread",
    "policy_files",
]

#: what ``--policy`` accepts, for error messages
POLICY_FORMATS = (
    "random, goal, aggressive; a train.ppo run directory DIR or DIR/policy.safetensors "
    "(or DIR/checkpoints/step_N), with vecnormalize.json beside it; with --trust-pickle "
    "also a stable-baselines3 model .zip (vecnormalize.pkl beside it) or a train.rllib_ppo "
    "checkpoint directory. TorchRL/BenchMARL policies (train.torchrl_mappo's policy.pt, "
    "BenchMARL experiment folders) are not loaded by train.evaluate"
)


@contextlib.contextmanager
def one_torch_thread() -> Iterator[None]:
    """Run torch on one thread inside, restoring its thread count after: the policies are
    small MLPs, for which a second thread only adds synchronisation (measured on this
    project's shared 2-core machine: 0.7 ms per 256-row forward pass on one thread, 40 ms
    on two while another process kept a core busy), and actions then never depend on the
    machine's core count."""
    import torch

    old = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(old)


def _sb3_actions(policy, obs: np.ndarray) -> np.ndarray:
    """Deterministic actions of an SB3 ``ActorCriticPolicy`` (clipped as ``predict`` does)."""
    import torch

    with torch.no_grad():
        act = policy._predict(torch.as_tensor(obs, dtype=torch.float32), deterministic=True)
    low, high = policy.action_space.low, policy.action_space.high
    return np.clip(act.numpy(), low, high).astype(np.float32)


def _layout_words(lay: ObsLayout) -> str:
    """A layout in words, e.g. ``n = 2, K = 1 neighbour, a 2-agent one-hot``."""
    k = f"K = {lay.k} neighbour{'s' if lay.k != 1 else ''}"
    return f"n = {lay.n}, {k}, " + (f"a {lay.n_id}-agent one-hot" if lay.n_id else "no one-hot")


def check_policy_fits(path: str | Path, obs_dim: int, act_dim: int, config: EnvConfig) -> None:
    """Refuse a saved policy whose observation or action size differs from ``config``'s,
    saying which size each has and how to make them agree (an ``ArtefactError``)."""
    from train import artefacts as art

    env = ObsLayout.of(config)
    if obs_dim != env.size:
        try:
            theirs = ObsLayout.infer(obs_dim)
        except ValueError:
            theirs = None
        if theirs is None:
            hint = "evaluate it with the env it was trained on (its config.json's n_agents, "
            hint += "obs_neighbours)"
        elif theirs.n_id:
            hint = f"trained at N = {theirs.n_id} ({_layout_words(theirs)}): evaluate it with "
            hint += f"--n-agents {theirs.n_id}"
        else:
            hint = f"trained with {_layout_words(theirs)}: evaluate it with --obs-neighbours "
            hint += f"{theirs.k} (any --n-agents > 2)"
        raise art.ArtefactError(
            path,
            f"the policy expects observations of {obs_dim} entries, this env gives {env.size} "
            f"(N = {config.n_agents}, {_layout_words(env)}); {hint}, or train one for this "
            f"env (train.ppo --n-agents {config.n_agents} --obs-neighbours K: a policy runs "
            "at another N only with the same --obs-neighbours and no one-hot)",
        )
    if act_dim != config.n_dof:
        raise art.ArtefactError(
            path, f"the policy gives actions of {act_dim} entries, this env's agents have "
            f"{config.n_dof} DOF (n_dof): evaluate it with the env it was trained on"
        )  # fmt: skip


class SafePolicy:
    """A policy saved by :mod:`train.ppo` as ``policy.safetensors`` + ``vecnormalize.json``
    (no pickle: see :mod:`train.artefacts`), deterministic and batched.

    Called on observations (..., obs_dim), returns actions (..., n).

    :param path: the run (or checkpoint) directory, or its ``policy.safetensors``
    :param config: the env it will run in: its observation and action sizes are checked
        before the network is built (``None``: not checked)
    """

    def __init__(self, path: str | Path, config: EnvConfig | None = None) -> None:
        from train import artefacts as art

        path = Path(path)
        directory = path.parent if path.suffix == ".safetensors" else path
        pf = art.read_policy_file(directory / art.POLICY_FILE)  # checked, nothing built
        if config is not None:
            check_policy_fits(pf.path, pf.obs_dim, pf.act_dim, config)
        self.normalizer = art.obs_normalizer(directory / art.NORMALIZER_FILE)
        if self.normalizer.mean.shape[0] != pf.obs_dim:
            raise art.ArtefactError(
                directory / art.NORMALIZER_FILE,
                f"statistics for {self.normalizer.mean.shape[0]} observation entries, the "
                f"policy takes {pf.obs_dim}",
            )
        self.policy = art.build_policy(pf)
        self.path = str(directory)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        flat = self.normalizer.normalize_obs(obs.reshape(-1, obs.shape[-1]))
        with one_torch_thread():
            act = forward_in_blocks(lambda o: _sb3_actions(self.policy, o), flat)
        return act.reshape(obs.shape[:-1] + (-1,))


class TrainedPolicy:
    """A stable-baselines3 ``model.zip`` with its ``vecnormalize.pkl`` beside it.

    Both files are pickles that run code when loaded: only for files from a trusted source
    (``--trust-pickle``). Called on observations (..., obs_dim), returns deterministic actions
    (..., n).

    :param config: the env it will run in: its observation and action sizes are checked
        (``None``: not checked)
    """

    def __init__(self, path: str | Path, config: EnvConfig | None = None) -> None:
        import zipfile

        from stable_baselines3 import PPO
        from stable_baselines3.common.vec_env import VecNormalize

        from train.artefacts import ArtefactError

        path = Path(path)
        if not path.is_file():
            raise ArtefactError(path, "no such model file")
        if not zipfile.is_zipfile(path):
            size = path.stat().st_size
            raise ArtefactError(path, f"not a zip archive ({size} bytes): truncated or no model")
        with zipfile.ZipFile(path) as z:
            names = z.namelist()
        if "data" not in names or "policy.pth" not in names:
            raise ArtefactError(path, f"a zip, but no stable-baselines3 model (holds {names[:5]})")
        vn_path = path.with_name("vecnormalize.pkl")
        if not vn_path.is_file():
            raise ArtefactError(vn_path, f"no such file: {path} needs its observation statistics")
        try:
            self.model = PPO.load(str(path), device="cpu")
        except (zipfile.BadZipFile, KeyError, ValueError, RuntimeError, EOFError, OSError,
                pickle.UnpicklingError) as exc:  # fmt: skip
            raise ArtefactError(path, f"unreadable model ({type(exc).__name__}: {exc})") from None
        obs_shape = self.model.observation_space.shape
        act_shape = self.model.action_space.shape
        if obs_shape is None or act_shape is None or len(obs_shape) != 1 or len(act_shape) != 1:
            raise ArtefactError(
                path, f"a model of observation shape {obs_shape} and action shape {act_shape}; "
                "colav policies take flat Box observations and actions"
            )  # fmt: skip
        if config is not None:
            check_policy_fits(path, obs_shape[0], act_shape[0], config)
        try:
            with vn_path.open("rb") as fh:
                self.normalizer = pickle.load(fh)
        except (pickle.UnpicklingError, EOFError, AttributeError, ImportError, TypeError,
                ValueError, IndexError, KeyError) as exc:  # fmt: skip
            raise ArtefactError(vn_path, f"unreadable ({type(exc).__name__}: {exc})") from None
        if not isinstance(self.normalizer, VecNormalize):
            kind = type(self.normalizer)
            raise ArtefactError(
                vn_path, f"holds a {kind.__module__}.{kind.__qualname__}, not a "
                "stable-baselines3 VecNormalize (the observation statistics train.ppo saves "
                "beside model.zip)"
            )  # fmt: skip
        stats = getattr(getattr(self.normalizer, "obs_rms", None), "mean", None)
        if np.shape(stats) != tuple(obs_shape):
            raise ArtefactError(
                vn_path, f"statistics of shape {np.shape(stats)}, the model takes observations "
                f"of shape {tuple(obs_shape)}"
            )  # fmt: skip
        self.path = str(path)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        flat = self.normalizer.normalize_obs(obs.reshape(-1, obs.shape[-1])).astype(np.float32)
        with one_torch_thread():
            act = forward_in_blocks(lambda o: _sb3_actions(self.model.policy, o), flat)
        return act.reshape(obs.shape[:-1] + (-1,))


def _pickle_refused(spec: str, what: str) -> ValueError:
    return ValueError(
        f"--policy {spec}: {what}, a pickle that runs code when loaded; pass --trust-pickle "
        "only if it comes from a trusted source, or evaluate the run directory (policy."
        "safetensors + vecnormalize.json) train.ppo writes beside it"
    )


def load_policy(
    spec: str, config: EnvConfig, seed: int, *, trust_pickle: bool = False
) -> Callable[[np.ndarray], np.ndarray]:
    """A batched policy from a name (``random``, ``goal``, ``aggressive``) or a saved policy
    (see :data:`POLICY_FORMATS`); pickled formats only with ``trust_pickle``."""
    from train import artefacts as art

    if spec in ("random", "goal", "aggressive"):  # the built-ins read the env's layout
        layout = ObsLayout.of(config)
        if spec == "random":
            return EpisodeRandomPolicy(seed, layout)
        if spec == "goal":  # each agent's own μ̄_i: by the one-hot, or along the agent axis
            mu_bar = tuple(a.mu_bar for a in config.agents)
            return lambda obs: goal_policy(obs, mu_bar=mu_bar, layout=layout)
        return lambda obs: aggressive_policy(obs, layout=layout)
    path = Path(spec)
    if path.suffix in (".zip", ".pkl"):
        if not trust_pickle:
            raise _pickle_refused(spec, "a stable-baselines3 file")
        return TrainedPolicy(path.with_suffix(".zip") if path.suffix == ".pkl" else path, config)
    if path.suffix in (".pt", ".pth"):
        raise art.ArtefactError(
            path,
            f"a torch file (train.torchrl_mappo's policy.pt?); --policy takes {POLICY_FORMATS}",
        )
    if path.suffix == ".safetensors" or art.is_policy_dir(path):
        return SafePolicy(path, config)
    if path.is_dir() and (path / "learner_group").is_dir():
        if not trust_pickle:
            raise _pickle_refused(spec, "an RLlib checkpoint")
        from train.rllib_ppo import RLlibPolicy

        return RLlibPolicy(path)
    if path.is_dir() and (path / "checkpoints" / art.LATEST_FILE).is_file():
        raise art.ArtefactError(
            path, "a train.ppo run without its final policy.safetensors (interrupted?): "
            f"evaluate {path / 'checkpoints'}/step_N"
        )  # fmt: skip
    if path.exists():
        raise art.ArtefactError(path, f"not a policy; --policy takes {POLICY_FORMATS}")
    raise ValueError(
        f"--policy {spec!r}: no such file or built-in; --policy takes {POLICY_FORMATS}"
    )


def policy_files(spec: str, *, trust_pickle: bool = False) -> dict[str, Path] | None:
    """The files a saved policy consists of (name -> path), to ship to another machine;
    ``None`` for a built-in. The rebuilt policy is ``load_policy(directory / first name)``."""
    from train import artefacts as art
    from train.policies import BUILTIN

    if spec in BUILTIN or spec in ("random", "goal", "aggressive"):
        return None
    path = Path(spec)
    if path.suffix in (".zip", ".pkl"):
        if not trust_pickle:
            raise _pickle_refused(spec, "a stable-baselines3 file")
        zip_path = path.with_suffix(".zip")
        return {"model.zip": zip_path, "vecnormalize.pkl": zip_path.with_name("vecnormalize.pkl")}
    directory = path.parent if path.suffix == ".safetensors" else path
    if art.is_policy_dir(directory):
        return {
            art.POLICY_FILE: directory / art.POLICY_FILE,
            art.NORMALIZER_FILE: directory / art.NORMALIZER_FILE,
        }
    raise ValueError(f"--policy {spec}: cannot be shipped to Ray workers; use {POLICY_FORMATS}")
