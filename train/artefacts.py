"""colav's own training artefacts, in formats that cannot run code when loaded.

A stable-baselines3 ``.zip`` carries cloudpickled fields and a ``vecnormalize.pkl`` is a
pickle: loading either runs whatever code the file holds. :mod:`train.ppo` therefore saves
what :mod:`train.evaluate` and ``--resume`` need as plain data:

==========================  ===================================================================
``policy.safetensors``      the SB3 ``ActorCriticPolicy``'s tensors; its metadata holds the
                            format tag, ``net_arch``, the activation, the observation size
                            and the action bounds (the policy is rebuilt from code)
``vecnormalize.json``       the observation and return statistics of ``VecNormalize``
                            (means, variances, counts, clip values, ε, γ; exact float64)
``optimizer.safetensors``   checkpoints only: Adam's tensors; its ``param_groups`` as JSON
``state.json``              checkpoints only: agent-steps, updates and wall time so far
==========================  ===================================================================

A run directory ``DIR/`` holds the final policy (``policy.safetensors``,
``vecnormalize.json``); each checkpoint is a directory ``DIR/checkpoints/step_N/`` holding all
four (written to a temporary directory, then renamed: a crash never leaves half of one), and
``DIR/checkpoints/latest.json`` names the newest. A damaged file raises
:class:`ArtefactError`, a ``ValueError`` whose message starts with the file's path.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import struct
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from colav_env.atomic import atomic_write, atomic_write_json

__all__ = [
    "FORMAT",
    "POLICY_FILE",
    "NORMALIZER_FILE",
    "OPTIMIZER_FILE",
    "STATE_FILE",
    "LATEST_FILE",
    "ArtefactError",
    "ObsNormalizer",
    "Checkpoint",
    "save_policy",
    "load_policy_file",
    "save_normalizer",
    "read_normalizer",
    "apply_normalizer",
    "save_checkpoint",
    "read_checkpoint",
    "latest_checkpoint",
    "is_policy_dir",
]

#: format tag in every file's metadata
FORMAT = "colav-ppo-v1"
POLICY_FILE = "policy.safetensors"
NORMALIZER_FILE = "vecnormalize.json"
OPTIMIZER_FILE = "optimizer.safetensors"
STATE_FILE = "state.json"
LATEST_FILE = "latest.json"
#: activations a policy file may name (looked up in ``torch.nn`` only from this list)
ACTIVATIONS = ("Tanh", "ReLU", "ELU", "LeakyReLU")


class ArtefactError(ValueError):
    """A missing, truncated or foreign artefact file; the message starts with its path."""

    def __init__(self, path: str | Path, problem: str) -> None:
        super().__init__(f"{path}: {problem}")
        self.path = str(path)


# ---------------------------------------------------------------------- safetensors I/O
def _write_safetensors(path: Path, tensors: dict, metadata: dict[str, str]) -> None:
    from safetensors.torch import save

    data = save({k: v.detach().cpu().contiguous() for k, v in tensors.items()}, metadata)
    atomic_write(path, lambda fh: fh.write(data), mode="wb")


def _read_safetensors(path: Path, what: str) -> tuple[dict, dict[str, str]]:
    """(tensors, metadata) of a safetensors file, checked to be one of ours."""
    from safetensors.torch import load

    if not path.is_file():
        raise ArtefactError(path, f"no such file (the {what})")
    data = path.read_bytes()
    if len(data) < 8:
        raise ArtefactError(path, f"truncated: {len(data)} bytes, not a safetensors {what}")
    (n,) = struct.unpack("<Q", data[:8])
    if 8 + n > len(data):
        raise ArtefactError(
            path, f"truncated or not safetensors: header of {n} bytes, file of {len(data)}"
        )
    try:
        header = json.loads(data[8 : 8 + n])
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ArtefactError(path, f"not a safetensors file (unreadable header: {exc})") from None
    if not isinstance(header, dict):
        raise ArtefactError(path, "not a safetensors file (header is not an object)")
    meta = header.get("__metadata__") or {}
    if meta.get("format") != FORMAT:
        raise ArtefactError(
            path, f"not a {FORMAT} {what} (format tag {meta.get('format')!r}); write it with "
            "train.ppo"
        )  # fmt: skip
    try:
        tensors = load(data)
    except Exception as exc:  # safetensors raises its own SafetensorError: name it
        raise ArtefactError(path, f"corrupt safetensors data ({exc})") from None
    return tensors, meta


def _meta_json(path: Path, meta: dict[str, str], key: str) -> Any:
    if key not in meta:
        raise ArtefactError(path, f"metadata lacks {key!r}")
    try:
        return json.loads(meta[key])
    except json.JSONDecodeError as exc:
        raise ArtefactError(path, f"metadata {key!r} is not JSON ({exc})") from None


# ---------------------------------------------------------------------- the policy
def save_policy(path: str | Path, policy, *, net_arch: list[int]) -> Path:
    """Save an SB3 ``ActorCriticPolicy`` (Box observations and actions) as safetensors."""
    obs_space, act_space = policy.observation_space, policy.action_space
    if len(obs_space.shape) != 1 or len(act_space.shape) != 1:
        raise ValueError(
            f"only flat Box spaces are supported, got {obs_space.shape} and {act_space.shape}"
        )
    meta = {
        "format": FORMAT,
        "net_arch": json.dumps([int(h) for h in net_arch]),
        "activation": policy.activation_fn.__name__,
        "obs_dim": json.dumps(int(obs_space.shape[0])),
        "action_low": json.dumps(np.asarray(act_space.low, dtype=float).tolist()),
        "action_high": json.dumps(np.asarray(act_space.high, dtype=float).tolist()),
    }
    path = Path(path)
    _write_safetensors(path, policy.state_dict(), meta)
    return path


def load_policy_file(path: str | Path):
    """The SB3 ``ActorCriticPolicy`` saved by :func:`save_policy`, in evaluation mode."""
    import gymnasium as gym
    import torch
    from stable_baselines3.common.policies import ActorCriticPolicy

    path = Path(path)
    tensors, meta = _read_safetensors(path, "policy")
    net_arch = _meta_json(path, meta, "net_arch")
    obs_dim = _meta_json(path, meta, "obs_dim")
    low = np.asarray(_meta_json(path, meta, "action_low"), dtype=np.float32)
    high = np.asarray(_meta_json(path, meta, "action_high"), dtype=np.float32)
    activation = meta.get("activation")
    if activation not in ACTIVATIONS:
        raise ArtefactError(path, f"activation {activation!r} is not one of {ACTIVATIONS}")
    if not (isinstance(net_arch, list) and all(isinstance(h, int) and h > 0 for h in net_arch)):
        raise ArtefactError(path, f"net_arch must be positive layer sizes, got {net_arch!r}")
    if not (isinstance(obs_dim, int) and obs_dim > 0) or low.shape != high.shape or low.ndim != 1:
        raise ArtefactError(path, f"bad spaces: obs_dim {obs_dim!r}, action bounds {low}, {high}")
    policy = ActorCriticPolicy(
        gym.spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32),
        gym.spaces.Box(low, high, dtype=np.float32),
        lambda _: 0.0,
        net_arch=net_arch,
        activation_fn=getattr(torch.nn, activation),
    )
    try:
        policy.load_state_dict(tensors, strict=True)
    except RuntimeError as exc:
        first = str(exc).strip().splitlines()
        raise ArtefactError(
            path, f"tensors do not fit the policy ({' '.join(first)[:300]})"
        ) from None
    policy.set_training_mode(False)
    return policy


# ---------------------------------------------------------------------- VecNormalize
@dataclass(frozen=True)
class ObsNormalizer:
    """``VecNormalize.normalize_obs`` from saved statistics (never updated).

    :param mean: (obs_dim,) running mean
    :param var: (obs_dim,) running variance
    :param clip_obs: normalised observations are clipped to ±clip_obs
    :param epsilon: added to the variance
    :param norm_obs: normalise at all
    """

    mean: np.ndarray
    var: np.ndarray
    clip_obs: float
    epsilon: float
    norm_obs: bool = True

    def normalize_obs(self, obs: np.ndarray) -> np.ndarray:
        """(..., obs_dim) → (..., obs_dim) float32, as SB3's ``VecNormalize`` does."""
        if not self.norm_obs:
            return np.asarray(obs, dtype=np.float32)
        z = (obs - self.mean) / np.sqrt(self.var + self.epsilon)
        return np.clip(z, -self.clip_obs, self.clip_obs).astype(np.float32)


def save_normalizer(path: str | Path, vn) -> Path:
    """Save a ``VecNormalize``'s statistics as JSON (float64 values round-trip exactly)."""
    d = {
        "format": FORMAT,
        "norm_obs": bool(vn.norm_obs),
        "norm_reward": bool(vn.norm_reward),
        "clip_obs": float(vn.clip_obs),
        "clip_reward": float(vn.clip_reward),
        "epsilon": float(vn.epsilon),
        "gamma": float(vn.gamma),
        "obs_mean": np.asarray(vn.obs_rms.mean, dtype=float).tolist(),
        "obs_var": np.asarray(vn.obs_rms.var, dtype=float).tolist(),
        "obs_count": float(vn.obs_rms.count),
        "ret_mean": float(np.asarray(vn.ret_rms.mean)),
        "ret_var": float(np.asarray(vn.ret_rms.var)),
        "ret_count": float(vn.ret_rms.count),
    }
    return atomic_write_json(path, d)


_NORMALIZER_KEYS = {
    "norm_obs": bool, "norm_reward": bool, "clip_obs": float, "clip_reward": float,
    "epsilon": float, "gamma": float, "obs_mean": list, "obs_var": list, "obs_count": float,
    "ret_mean": float, "ret_var": float, "ret_count": float,
}  # fmt: skip


def _read_json(path: Path, *, missing: str, wrong: str) -> dict[str, Any]:
    """A colav JSON artefact (a dict with our ``format``), or ArtefactError naming the file
    and the problem: ``missing``, not JSON, or ``wrong`` (another kind of file)."""
    if not path.is_file():
        raise ArtefactError(path, missing)
    try:
        d = json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ArtefactError(path, f"not JSON (truncated?): {exc}") from None
    if not isinstance(d, dict) or d.get("format") != FORMAT:
        raise ArtefactError(path, wrong)
    return d


def read_normalizer(path: str | Path) -> dict[str, Any]:
    """The statistics saved by :func:`save_normalizer`, checked."""
    path = Path(path)
    d = _read_json(path, missing="no such file (the observation statistics)",
                   wrong=f"not {FORMAT} observation statistics")  # fmt: skip
    for key, kind in _NORMALIZER_KEYS.items():
        v = d.get(key)
        ok = isinstance(v, kind) or (
            kind is float and isinstance(v, int) and not isinstance(v, bool)
        )
        if not ok:
            raise ArtefactError(path, f"{key!r} must be a {kind.__name__}, got {v!r}")
    if len(d["obs_mean"]) != len(d["obs_var"]):
        raise ArtefactError(
            path, f"obs_mean has {len(d['obs_mean'])} entries, obs_var {len(d['obs_var'])}"
        )
    return d


def obs_normalizer(path: str | Path) -> ObsNormalizer:
    """An :class:`ObsNormalizer` from a ``vecnormalize.json``."""
    d = read_normalizer(path)
    return ObsNormalizer(
        mean=np.asarray(d["obs_mean"], dtype=np.float64),
        var=np.asarray(d["obs_var"], dtype=np.float64),
        clip_obs=d["clip_obs"],
        epsilon=d["epsilon"],
        norm_obs=d["norm_obs"],
    )


def apply_normalizer(vn, d: dict[str, Any], *, path: str | Path) -> None:
    """Load statistics from :func:`read_normalizer` into a ``VecNormalize``."""
    mean = np.asarray(d["obs_mean"], dtype=np.float64)
    if mean.shape != vn.obs_rms.mean.shape:
        raise ArtefactError(
            path, f"statistics for {mean.shape[0]} observation entries, the env has "
            f"{vn.obs_rms.mean.shape[0]}"
        )  # fmt: skip
    vn.obs_rms.mean = mean
    vn.obs_rms.var = np.asarray(d["obs_var"], dtype=np.float64)
    vn.obs_rms.count = d["obs_count"]
    vn.ret_rms.mean = np.float64(d["ret_mean"])
    vn.ret_rms.var = np.float64(d["ret_var"])
    vn.ret_rms.count = d["ret_count"]
    vn.norm_obs, vn.norm_reward = d["norm_obs"], d["norm_reward"]
    vn.clip_obs, vn.clip_reward = d["clip_obs"], d["clip_reward"]
    vn.epsilon, vn.gamma = d["epsilon"], d["gamma"]


def is_policy_dir(path: str | Path) -> bool:
    """Whether ``path`` is a directory holding a ``policy.safetensors``."""
    return Path(path).is_dir() and (Path(path) / POLICY_FILE).is_file()


# ---------------------------------------------------------------------- checkpoints
@dataclass
class Checkpoint:
    """Everything :func:`read_checkpoint` found in a checkpoint directory, validated."""

    path: Path
    policy: dict  # tensor name -> tensor
    optimizer: dict  # a torch optimizer state_dict
    normalizer: dict[str, Any]
    state: dict[str, Any]  # num_timesteps, n_updates, wall_s


def save_checkpoint(
    directory: str | Path, name: str, model, *, net_arch: list[int], wall_s: float
) -> Path:
    """Write ``directory/name/`` (policy, optimizer, statistics, state) all at once and
    point ``directory/latest.json`` at it."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    final = directory / name
    tmp = Path(tempfile.mkdtemp(prefix=f".{name}.", suffix=".tmp", dir=directory))
    try:
        save_policy(tmp / POLICY_FILE, model.policy, net_arch=net_arch)
        _save_optimizer(tmp / OPTIMIZER_FILE, model.policy.optimizer)
        vn = model.get_vec_normalize_env()
        if vn is None:
            raise ValueError("the model has no VecNormalize env to save statistics from")
        save_normalizer(tmp / NORMALIZER_FILE, vn)
        state = {
            "format": FORMAT,
            "num_timesteps": int(model.num_timesteps),
            "n_updates": int(model._n_updates),
            "wall_s": float(wall_s),
        }
        atomic_write_json(tmp / STATE_FILE, state)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o777 & ~umask)
        if final.exists():  # the same step saved again (e.g. a resumed run's first save)
            old = Path(tempfile.mkdtemp(prefix=f".{name}.", suffix=".old", dir=directory))
            os.replace(final, old / name)
            os.replace(tmp, final)
            shutil.rmtree(old)
        else:
            os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    atomic_write_json(directory / LATEST_FILE, {"checkpoint": name, **state})
    return final


def _save_optimizer(path: Path, optimizer) -> None:
    import torch

    sd = optimizer.state_dict()
    tensors, scalars = {}, {}
    for idx, st in sd["state"].items():
        for k, v in st.items():
            if torch.is_tensor(v):
                tensors[f"state.{idx}.{k}"] = v
            else:
                scalars[f"{idx}.{k}"] = v
    meta = {
        "format": FORMAT,
        "param_groups": json.dumps(sd["param_groups"]),
        "scalars": json.dumps(scalars),
    }
    _write_safetensors(path, tensors, meta)


def _read_optimizer(path: Path) -> dict:
    tensors, meta = _read_safetensors(path, "optimizer state")
    groups = _meta_json(path, meta, "param_groups")
    scalars = _meta_json(path, meta, "scalars")
    state: dict[int, dict[str, Any]] = {}
    try:
        for key, t in tensors.items():
            _, idx, name = key.split(".", 2)
            state.setdefault(int(idx), {})[name] = t
        for key, v in scalars.items():
            idx, name = key.split(".", 1)
            state.setdefault(int(idx), {})[name] = v
    except ValueError:
        raise ArtefactError(path, f"unexpected tensor name {key!r}") from None
    if not isinstance(groups, list):
        raise ArtefactError(path, "param_groups must be a list")
    return {"state": state, "param_groups": groups}


def latest_checkpoint(checkpoints: str | Path) -> Path:
    """The checkpoint directory ``checkpoints/latest.json`` names."""
    pointer = Path(checkpoints) / LATEST_FILE
    if not pointer.is_file():
        raise ArtefactError(pointer, "no such file: the run has no checkpoint yet")
    try:
        name = json.loads(pointer.read_text())["checkpoint"]
    except (UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError) as exc:
        raise ArtefactError(pointer, f"unreadable ({type(exc).__name__}: {exc})") from None
    if not isinstance(name, str) or "/" in name or name.startswith("."):
        raise ArtefactError(pointer, f"names {name!r}, not a checkpoint of this folder")
    return Path(checkpoints) / name


def read_checkpoint(path: str | Path) -> Checkpoint:
    """Read and validate a checkpoint directory written by :func:`save_checkpoint`."""
    path = Path(path)
    if not path.is_dir():
        raise ArtefactError(path, "not a checkpoint directory")
    state_path = path / STATE_FILE
    state = _read_json(state_path, missing="no such file: not a train.ppo checkpoint",
                       wrong=f"not a {FORMAT} checkpoint state")  # fmt: skip
    for key in ("num_timesteps", "n_updates"):
        if not (isinstance(state.get(key), int) and state[key] >= 0):
            raise ArtefactError(
                state_path, f"{key!r} must be an integer >= 0, got {state.get(key)!r}"
            )
    wall = state.get("wall_s")
    if not (isinstance(wall, (int, float)) and math.isfinite(wall) and wall >= 0):
        raise ArtefactError(state_path, f"'wall_s' must be a finite number >= 0, got {wall!r}")
    policy, _ = _read_safetensors(path / POLICY_FILE, "policy")
    optimizer = _read_optimizer(path / OPTIMIZER_FILE)
    normalizer = read_normalizer(path / NORMALIZER_FILE)
    return Checkpoint(path, policy, optimizer, normalizer, state)
