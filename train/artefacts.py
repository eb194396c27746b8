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

Files are input like any other. Before a policy is built (:func:`read_policy_file`), its
metadata's types, the layer count and widths and the parameter count are checked against
:data:`MAX_LAYERS`, :data:`MAX_LAYER_WIDTH` and :data:`MAX_POLICY_PARAMETERS`, every tensor's
name, shape and dtype against what the declared ``net_arch``/``obs_dim``/action size make,
and every value for being finite; a file larger than the limit allows is not read at all.
Every ``vecnormalize.json`` field and every ``state.json`` counter is type- and
range-checked. A safetensors header is written with sorted keys, so the same tensors and
metadata always give the same bytes (a hash check of a run's files works).
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import struct
import sys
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
    "PolicyFile",
    "read_policy_file",
    "build_policy",
    "policy_parameter_count",
    "policy_size_problem",
    "remove_stale_temporaries",
    "MAX_LAYERS",
    "MAX_LAYER_WIDTH",
    "MAX_POLICY_PARAMETERS",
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
#: the most hidden layers a policy file may declare (train.ppo's default has 2)
MAX_LAYERS = 16
#: the widest hidden layer a policy file may declare (train.ppo's default is 128)
MAX_LAYER_WIDTH = 4096
#: the most parameters a policy may have: 2^24, 64 MiB of float32 (the default 2-agent
#: policy has about 36,000); train.ppo refuses a --net-arch beyond it
MAX_POLICY_PARAMETERS = 2**24
#: bytes a safetensors header may take beyond its tensors' data
_HEADER_SLACK = 1 << 16


class ArtefactError(ValueError):
    """A missing, truncated or foreign artefact file; the message starts with its path."""

    def __init__(self, path: str | Path, problem: str) -> None:
        super().__init__(f"{path}: {problem}")
        self.path = str(path)


# ---------------------------------------------------------------------- safetensors I/O
def _canonical_header(data: bytes) -> bytes:
    """``data`` (a safetensors file) with its JSON header rewritten in sorted key order.

    safetensors keeps the metadata in a hash map whose order changes from one call to the
    next, so the same tensors and metadata gave different bytes. The data offsets are
    relative to the end of the header, so only the header changes; it is padded with spaces
    to a multiple of 8 bytes as safetensors pads it (the data stays aligned)."""
    (n,) = struct.unpack("<Q", data[:8])
    header = json.loads(data[8 : 8 + n])
    text = json.dumps(header, sort_keys=True, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 8)
    return struct.pack("<Q", len(text)) + text + data[8 + n :]


def _write_safetensors(path: Path, tensors: dict, metadata: dict[str, str]) -> None:
    """Write tensors and metadata; the same ones give the same bytes whatever the dicts'
    order (tensors and header keys sorted by name)."""
    from safetensors.torch import save

    ordered = {k: tensors[k].detach().cpu().contiguous() for k in sorted(tensors)}
    data = _canonical_header(save(ordered, {k: metadata[k] for k in sorted(metadata)}))
    atomic_write(path, lambda fh: fh.write(data), mode="wb")


def _read_safetensors(
    path: Path, what: str, *, max_bytes: int | None = None
) -> tuple[dict, dict[str, str]]:
    """(tensors, metadata) of a safetensors file, checked to be one of ours and, with
    ``max_bytes``, refused unread if larger."""
    from safetensors.torch import load

    if not path.is_file():
        raise ArtefactError(path, f"no such file (the {what})")
    size = path.stat().st_size
    if max_bytes is not None and size > max_bytes:
        raise ArtefactError(
            path, f"{size:,} bytes, larger than a {what} within the limit of "
            f"{MAX_POLICY_PARAMETERS:,} parameters can be ({max_bytes:,} bytes); not read"
        )  # fmt: skip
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
    except (ValueError, RecursionError) as exc:  # JSONDecodeError, bad UTF-8, huge ints
        raise ArtefactError(path, f"not a safetensors file (unreadable header: {exc})") from None
    if not isinstance(header, dict):
        raise ArtefactError(path, "not a safetensors file (header is not an object)")
    meta = header.get("__metadata__") or {}
    if not isinstance(meta, dict):
        raise ArtefactError(path, "not a safetensors file (__metadata__ is not an object)")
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


def _check_finite(path: Path, tensors: dict) -> None:
    """Refuse a floating-point tensor holding NaN or ±inf, naming it."""
    import torch

    for name in sorted(tensors):
        t = tensors[name]
        if t.is_floating_point() and not bool(torch.isfinite(t).all()):
            bad = int((~torch.isfinite(t)).sum())
            raise ArtefactError(
                path, f"tensor {name!r} holds non-finite values ({bad} of {t.numel()} NaN or "
                "±inf): a diverged or damaged training run"
            )  # fmt: skip


def _meta_json(path: Path, meta: dict[str, str], key: str) -> Any:
    if key not in meta:
        raise ArtefactError(path, f"metadata lacks {key!r}")
    try:
        return json.loads(meta[key])
    except (ValueError, RecursionError) as exc:  # JSONDecodeError, huge ints
        raise ArtefactError(path, f"metadata {key!r} is not JSON ({exc})") from None


def _shown(v: Any) -> str:
    """``repr(v)``, at most 60 characters (a crafted value may be megabytes long)."""
    if isinstance(v, int) and not isinstance(v, bool) and abs(v) >= 10**40:
        return f"a {len(str(abs(v)))}-digit integer"
    text = repr(v)
    return text if len(text) <= 60 else text[:57] + "..."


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


def policy_parameter_count(obs_dim: int, act_dim: int, net_arch: list[int]) -> int:
    """Parameters of SB3's ``ActorCriticPolicy`` for flat Box spaces: policy and value
    networks of ``net_arch`` each, the action and value heads and ``log_std``."""
    widths = [obs_dim, *net_arch]
    hidden = sum(a * b + b for a, b in zip(widths, widths[1:], strict=False))
    last = widths[-1]
    return 2 * hidden + (last * act_dim + act_dim) + (last + 1) + act_dim


def policy_size_problem(obs_dim: int, act_dim: int, net_arch: list[int]) -> str | None:
    """Why a policy of these sizes exceeds the limits (:data:`MAX_LAYERS`,
    :data:`MAX_LAYER_WIDTH`, :data:`MAX_POLICY_PARAMETERS`), or ``None``."""
    if len(net_arch) > MAX_LAYERS:
        return f"{len(net_arch)} hidden layers, at most {MAX_LAYERS} layers are allowed"
    if net_arch and max(net_arch) > MAX_LAYER_WIDTH:
        return f"a layer of width {max(net_arch):,}, at most {MAX_LAYER_WIDTH} is allowed"
    count = policy_parameter_count(obs_dim, act_dim, net_arch)
    if count > MAX_POLICY_PARAMETERS:
        return (
            f"{count:,} parameters (obs_dim {obs_dim:,}, {act_dim} actions, net_arch "
            f"{net_arch}), over the limit of {MAX_POLICY_PARAMETERS:,}"
        )
    return None


def _policy_shapes(obs_dim: int, act_dim: int, net_arch: list[int]) -> dict[str, tuple]:
    """The state_dict shapes of SB3's ``ActorCriticPolicy`` (MlpPolicy, flat Box spaces)."""
    shapes: dict[str, tuple] = {"log_std": (act_dim,)}
    widths = [obs_dim, *net_arch]
    for net in ("policy_net", "value_net"):
        for i, (a, b) in enumerate(zip(widths, widths[1:], strict=False)):
            shapes[f"mlp_extractor.{net}.{2 * i}.weight"] = (b, a)
            shapes[f"mlp_extractor.{net}.{2 * i}.bias"] = (b,)
    shapes["action_net.weight"], shapes["action_net.bias"] = (act_dim, widths[-1]), (act_dim,)
    shapes["value_net.weight"], shapes["value_net.bias"] = (1, widths[-1]), (1,)
    return shapes


@dataclass(frozen=True)
class PolicyFile:
    """A ``policy.safetensors`` read and checked by :func:`read_policy_file`; nothing built.

    :param tensors: tensor name -> float32 tensor, the shapes ``net_arch`` and the spaces make
    :param action_low: (act_dim,) float32 lower action bounds (``action_high`` the upper)
    """

    path: Path
    tensors: dict
    net_arch: list[int]
    activation: str
    obs_dim: int
    action_low: np.ndarray
    action_high: np.ndarray

    @property
    def act_dim(self) -> int:
        return int(self.action_low.shape[0])


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _max_policy_bytes(params: int) -> int:
    return 4 * params + _HEADER_SLACK


def read_policy_file(path: str | Path) -> PolicyFile:
    """Read and check a ``policy.safetensors`` written by :func:`save_policy`, building
    nothing: metadata types, the size limits, then every tensor's name, shape, dtype and
    values against what the metadata declares. Raises :class:`ArtefactError`."""
    import torch

    path = Path(path)
    tensors, meta = _read_safetensors(
        path, "policy", max_bytes=_max_policy_bytes(MAX_POLICY_PARAMETERS)
    )
    net_arch = _meta_json(path, meta, "net_arch")
    obs_dim = _meta_json(path, meta, "obs_dim")
    low = _meta_json(path, meta, "action_low")
    high = _meta_json(path, meta, "action_high")
    activation = meta.get("activation")
    if activation not in ACTIVATIONS:
        raise ArtefactError(path, f"activation {_shown(activation)} is not one of {ACTIVATIONS}")
    if not (isinstance(net_arch, list) and all(_is_int(h) and h > 0 for h in net_arch)):
        raise ArtefactError(
            path, f"metadata net_arch must be a list of positive layer sizes, got "
            f"{_shown(net_arch)}"
        )  # fmt: skip
    if not (_is_int(obs_dim) and obs_dim > 0):
        raise ArtefactError(path, f"metadata obs_dim must be an integer > 0, got {_shown(obs_dim)}")
    bounds = []
    for key, b in (("action_low", low), ("action_high", high)):
        ok = (
            isinstance(b, list)
            and 0 < len(b) <= MAX_LAYER_WIDTH
            and all(
                isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
                for x in b
            )
        )
        if not ok:
            raise ArtefactError(
                path, f"metadata {key} must be a non-empty list of finite numbers, got "
                f"{_shown(b)}"
            )  # fmt: skip
        bounds.append(np.asarray(b, dtype=np.float32))
    low_a, high_a = bounds
    if low_a.shape != high_a.shape or not (low_a < high_a).all():
        raise ArtefactError(
            path, f"metadata action bounds must be of one length with low < high, got "
            f"{_shown(low)} and {_shown(high)}"
        )  # fmt: skip
    act_dim = int(low_a.shape[0])
    problem = policy_size_problem(obs_dim, act_dim, net_arch)
    if problem is not None:
        raise ArtefactError(path, f"metadata net_arch/obs_dim declare {problem}; not built")
    want = _policy_shapes(obs_dim, act_dim, net_arch)
    extra = sorted(set(tensors) - set(want))
    if extra:
        raise ArtefactError(path, f"tensors {_shown(extra)} are not part of an SB3 policy")
    declared = f"net_arch {net_arch}, obs_dim {obs_dim}, {act_dim} actions"
    for name, shape in want.items():
        if name not in tensors:
            raise ArtefactError(path, f"lacks tensor {name!r} that {declared} needs")
        t = tensors[name]
        if tuple(t.shape) != shape:
            raise ArtefactError(
                path, f"tensor {name!r} has shape {tuple(t.shape)}, {declared} needs {shape}"
            )
        if t.dtype != torch.float32:
            raise ArtefactError(path, f"tensor {name!r} is {t.dtype}, not torch.float32")
    _check_finite(path, tensors)
    return PolicyFile(path, tensors, list(net_arch), activation, obs_dim, low_a, high_a)


def build_policy(pf: PolicyFile):
    """The SB3 ``ActorCriticPolicy`` of a checked :class:`PolicyFile`, in evaluation mode
    (built without the orthogonal initialisation: every weight is loaded from the file)."""
    import gymnasium as gym
    import torch
    from stable_baselines3.common.policies import ActorCriticPolicy

    policy = ActorCriticPolicy(
        gym.spaces.Box(-np.inf, np.inf, (pf.obs_dim,), np.float32),
        gym.spaces.Box(pf.action_low, pf.action_high, dtype=np.float32),
        lambda _: 0.0,
        net_arch=list(pf.net_arch),
        activation_fn=getattr(torch.nn, pf.activation),
        ortho_init=False,
    )
    try:
        policy.load_state_dict(pf.tensors, strict=True)
    except RuntimeError as exc:  # cannot happen after read_policy_file's checks: say so
        first = str(exc).strip().splitlines()
        raise ArtefactError(
            pf.path, f"tensors do not fit the policy ({' '.join(first)[:300]})"
        ) from None
    policy.set_training_mode(False)
    return policy


def load_policy_file(path: str | Path):
    """The SB3 ``ActorCriticPolicy`` saved by :func:`save_policy`, in evaluation mode
    (:func:`read_policy_file`'s checks first, then :func:`build_policy`)."""
    return build_policy(read_policy_file(path))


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


#: each vecnormalize.json field: its kind and its range ("" for any finite number)
_NORMALIZER_FIELDS = {
    "norm_obs": ("bool", ""), "norm_reward": ("bool", ""),
    "clip_obs": ("number", "> 0"), "clip_reward": ("number", "> 0"),
    "epsilon": ("number", "> 0"), "gamma": ("number", "in (0, 1]"),
    "obs_mean": ("list", ""), "obs_var": ("list", ">= 0"), "obs_count": ("number", "> 0"),
    "ret_mean": ("number", ""), "ret_var": ("number", ">= 0"), "ret_count": ("number", "> 0"),
}  # fmt: skip


def _in_range(x: float, rng: str) -> bool:
    if not math.isfinite(x):
        return False
    return {"": True, "> 0": x > 0, ">= 0": x >= 0, "in (0, 1]": 0 < x <= 1}[rng]


def _number(v: Any) -> float | None:
    """``v`` as a float if it is a JSON number (not a bool), else ``None``; a number too
    large for a float (a 400-digit integer) becomes inf."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    try:
        return float(v)
    except OverflowError:
        return math.inf


def _read_json(path: Path, *, missing: str, wrong: str) -> dict[str, Any]:
    """A colav JSON artefact (a dict with our ``format``), or ArtefactError naming the file
    and the problem: ``missing``, not JSON, or ``wrong`` (another kind of file)."""
    if not path.is_file():
        raise ArtefactError(path, missing)
    try:
        d = json.loads(path.read_text())
    except (ValueError, RecursionError) as exc:  # JSONDecodeError, bad UTF-8, huge ints
        raise ArtefactError(path, f"not JSON (truncated?): {exc}") from None
    if not isinstance(d, dict) or d.get("format") != FORMAT:
        raise ArtefactError(path, wrong)
    return d


def read_normalizer(path: str | Path) -> dict[str, Any]:
    """The statistics saved by :func:`save_normalizer`, each field's type and range checked
    (numbers returned as floats, the two lists as lists of floats)."""
    path = Path(path)
    d = _read_json(path, missing="no such file (the observation statistics)",
                   wrong=f"not {FORMAT} observation statistics")  # fmt: skip
    out: dict[str, Any] = {"format": FORMAT}
    for key, (kind, rng) in _NORMALIZER_FIELDS.items():
        v = d.get(key)
        where = "" if rng == "" else f" {rng}"
        if kind == "bool":
            if not isinstance(v, bool):
                raise ArtefactError(path, f"{key!r} must be true or false, got {_shown(v)}")
            out[key] = v
        elif kind == "number":
            x = _number(v)
            if x is None or not _in_range(x, rng):
                raise ArtefactError(path, f"{key!r} must be a finite number{where}, got "
                                          f"{_shown(v)}")  # fmt: skip
            out[key] = x
        else:
            if not (isinstance(v, list) and v):
                raise ArtefactError(path, f"{key!r} must be a non-empty list of finite "
                                          f"numbers{where}, got {_shown(v)}")  # fmt: skip
            xs = [_number(e) for e in v]
            for i, (e, x) in enumerate(zip(v, xs, strict=True)):
                if x is None or not _in_range(x, rng):
                    raise ArtefactError(path, f"{key!r} must hold finite numbers{where}, "
                                              f"got entry {i} = {_shown(e)}")  # fmt: skip
            out[key] = xs
    if len(out["obs_mean"]) != len(out["obs_var"]):
        raise ArtefactError(
            path, f"obs_mean has {len(out['obs_mean'])} entries, obs_var {len(out['obs_var'])}"
        )
    return out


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
    # Adam keeps two moments per parameter (and a step count): twice a policy's size
    tensors, meta = _read_safetensors(
        path, "optimizer state", max_bytes=2 * _max_policy_bytes(MAX_POLICY_PARAMETERS)
    )
    _check_finite(path, tensors)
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
        if not (_is_int(state.get(key)) and state[key] >= 0):
            raise ArtefactError(
                state_path, f"{key!r} must be an integer >= 0, got {_shown(state.get(key))}"
            )
    wall = _number(state.get("wall_s"))
    if wall is None or not _in_range(wall, ">= 0"):
        raise ArtefactError(
            state_path, f"'wall_s' must be a finite number >= 0, got {_shown(state.get('wall_s'))}"
        )
    state = {**state, "wall_s": wall}
    policy = read_policy_file(path / POLICY_FILE).tensors
    optimizer = _read_optimizer(path / OPTIMIZER_FILE)
    normalizer = read_normalizer(path / NORMALIZER_FILE)
    return Checkpoint(path, policy, optimizer, normalizer, state)


# ---------------------------------------------------------------------- stale temporaries
#: tempfile's random part: 8 characters of ``tempfile._RandomNameSequence``
_RANDOM = r"[a-z0-9_]{8}"
#: what save_checkpoint's mkdtemp calls name: ``.step_N.XXXXXXXX.tmp`` (a checkpoint being
#: written) and ``.step_N.XXXXXXXX.old`` (the one it replaces, moved aside)
_CHECKPOINT_TMP = re.compile(rf"^\.(step_\d+)\.{_RANDOM}\.(tmp|old)$")


def _atomic_tmp(names: tuple[str, ...]) -> re.Pattern:
    """atomic_write's temporary file names for these destinations: ``.NAME.XXXXXXXX.tmp``."""
    alts = "|".join(re.escape(n) for n in names)
    return re.compile(rf"^\.({alts})\.{_RANDOM}\.tmp$")


def remove_stale_temporaries(checkpoints: str | Path, run_files: tuple[str, ...] = (),
                             run_dir: str | Path | None = None) -> list[Path]:  # fmt: skip
    """Delete what an interrupted (SIGKILLed) write left in a run, and only that.

    In ``checkpoints``: :func:`save_checkpoint`'s ``.step_N.XXXXXXXX.tmp`` directories and
    the ``.latest.json.XXXXXXXX.tmp`` files of ``atomic_write``. A ``.step_N.XXXXXXXX.old``
    directory holds the checkpoint ``step_N`` that a re-save moved aside: it is put back if
    ``step_N`` is missing (the kill fell between the two renames), else deleted. In
    ``run_dir``, the ``.NAME.XXXXXXXX.tmp`` files of each name in ``run_files``. Nothing
    else is touched: the names are matched exactly as the writers make them, and only
    directories or files as they make them (never through a symbolic link).

    :return: the paths removed (or put back), sorted
    """
    removed: list[Path] = []
    checkpoints = Path(checkpoints)
    latest_tmp = _atomic_tmp((LATEST_FILE,))
    for p in sorted(checkpoints.iterdir()) if checkpoints.is_dir() else []:
        m = _CHECKPOINT_TMP.match(p.name)
        if m and p.is_dir() and not p.is_symlink():
            moved = p / m.group(1)
            final = checkpoints / m.group(1)
            if m.group(2) == "old" and moved.is_dir() and not final.exists():
                os.replace(moved, final)
            shutil.rmtree(p)
            removed.append(p)
        elif latest_tmp.match(p.name) and p.is_file() and not p.is_symlink():
            p.unlink()
            removed.append(p)
    if run_dir is not None and run_files and Path(run_dir).is_dir():
        pattern = _atomic_tmp(run_files)
        for p in sorted(Path(run_dir).iterdir()):
            if pattern.match(p.name) and p.is_file() and not p.is_symlink():
                p.unlink()
                removed.append(p)
    if removed:
        print(f"note: removed {len(removed)} stale temporar{'y' if len(removed) == 1 else 'ies'} "
              f"of an interrupted write: {', '.join(p.name for p in removed)}",
              file=sys.stderr)  # fmt: skip
    return sorted(removed)
