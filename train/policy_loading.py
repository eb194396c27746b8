"""Policy loading for :mod:`train.evaluate` and the scripts built on it: :func:`load_policy`
turns a ``--policy`` spec (:data:`POLICY_FORMATS`) into a batched, deterministic policy
(observations (..., obs_dim) -> actions (..., n)): a built-in of :mod:`train.policies`, a
:mod:`train.ppo` run directory (:class:`SafePolicy`, the pickle-free files of
:mod:`train.artefacts`), a :mod:`train.torchrl_mappo` run directory (:class:`TorchRLPolicy`,
its pickle-free ``actor.safetensors`` + ``actor.json``), or, with ``trust_pickle``, a
stable-baselines3 ``.zip`` (:class:`TrainedPolicy`) or an RLlib checkpoint. A saved
policy's observation and action sizes are checked against the env before its network is
built (:func:`check_policy_fits`); :func:`policy_files` lists the files to ship to Ray
workers. torch and stable-baselines3 are imported only when a trained policy is loaded
(TorchRL never: a TorchRL actor runs on plain torch).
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
    "ACTOR_FILE",
    "ACTOR_FORMAT",
    "ACTOR_JSON",
    "SafePolicy",
    "TorchRLPolicy",
    "TrainedPolicy",
    "actor_layers",
    "is_torchrl_dir",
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
    "checkpoint directory; a TorchRL run directory of train.torchrl_mappo, DIR or "
    "DIR/actor.safetensors (with actor.json beside it; not its pickled policy.pt). BenchMARL "
    "experiment folders are not loaded by train.evaluate"
)

#: a train.torchrl_mappo run's actor without pickle: its tensors (``make_actor``'s MLP, in
#: ``torch.nn.Sequential`` names) and their description (sizes, layer layout, action box, the
#: env it was trained in)
ACTOR_FILE = "actor.safetensors"
ACTOR_JSON = "actor.json"
#: format tag of both files
ACTOR_FORMAT = "colav-torchrl-actor-v1"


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


# ---------------------------------------------------------------------- TorchRL actors
def actor_layers(obs_dim: int, act_dim: int, hidden: int, depth: int) -> list[dict]:
    """The linear layers of ``train.torchrl_mappo.make_actor``'s network, as ``actor.json``
    records them: TorchRL's ``MultiAgentMLP(share_params=True, centralized=False, depth,
    num_cells=hidden)`` is one ``MLP`` for all agents, a ``torch.nn.Sequential`` of
    ``Linear(obs_dim, hidden)``, the activation, ``depth - 1`` times ``Linear(hidden,
    hidden)`` and the activation, and ``Linear(hidden, 2 act_dim)`` (no activation after it).
    The Linear layers sit at the even indices, which name their tensors (``"2.weight"``)."""
    widths = [obs_dim, *[hidden] * depth, 2 * act_dim]
    return [
        {"name": str(2 * i), "in_features": a, "out_features": b, "activation": i < depth}
        for i, (a, b) in enumerate(zip(widths, widths[1:], strict=False))
    ]


def is_torchrl_dir(path: str | Path) -> bool:
    """Whether ``path`` is a directory holding a ``train.torchrl_mappo`` actor (either of
    :data:`ACTOR_FILE` and :data:`ACTOR_JSON`: a lone one is refused when loaded)."""
    path = Path(path)
    return path.is_dir() and ((path / ACTOR_FILE).is_file() or (path / ACTOR_JSON).is_file())


def _positive_int(path: Path, d: dict, key: str, limit: int) -> int:
    from train import artefacts as art

    v = d.get(key)
    if not (isinstance(v, int) and not isinstance(v, bool) and 0 < v <= limit):
        raise art.ArtefactError(
            path, f"{key!r} must be an integer in [1, {limit:,}], got {art._shown(v)}"
        )
    return v


def _bounds(path: Path, d: dict, key: str, act_dim: int) -> np.ndarray:
    from train import artefacts as art

    v = d.get(key)
    xs = [art._number(x) for x in v] if isinstance(v, list) and len(v) == act_dim else None
    top = float(np.finfo(np.float32).max)  # finite as float32 too
    ok = xs is not None and all(x is not None and abs(x) <= top for x in xs)
    if not ok:
        raise art.ArtefactError(
            path, f"{key!r} must be a list of {act_dim} finite numbers (act_dim), got "
            f"{art._shown(v)}"
        )  # fmt: skip
    return np.asarray(xs, dtype=np.float32)


def read_actor_json(path: str | Path) -> dict:
    """The description ``train.torchrl_mappo`` writes beside ``actor.safetensors``, each
    field's type and range checked and the layer layout checked against the sizes (an
    ``ArtefactError`` naming the file and the field otherwise)."""
    import json

    from train import artefacts as art

    path = Path(path)
    if not path.is_file():
        raise art.ArtefactError(
            path, f"no such file: the description of {ACTOR_FILE} (its sizes and layers), "
            "which train.torchrl_mappo writes beside it; without it the actor cannot be "
            "rebuilt"
        )  # fmt: skip
    try:
        d = json.loads(path.read_text())
    except (ValueError, RecursionError) as exc:  # JSONDecodeError, bad UTF-8, huge ints
        raise art.ArtefactError(path, f"not JSON (truncated?): {exc}") from None
    if not isinstance(d, dict) or d.get("format") != ACTOR_FORMAT:
        got = d.get("format") if isinstance(d, dict) else type(d).__name__
        raise art.ArtefactError(
            path, f"not a {ACTOR_FORMAT} actor description (format {art._shown(got)})"
        )
    obs_dim = _positive_int(path, d, "obs_dim", art.MAX_POLICY_PARAMETERS)
    act_dim = _positive_int(path, d, "act_dim", art.MAX_LAYER_WIDTH)
    hidden = _positive_int(path, d, "hidden", art.MAX_LAYER_WIDTH)
    depth = _positive_int(path, d, "depth", art.MAX_LAYERS)
    if d.get("activation") not in art.ACTIVATIONS:
        raise art.ArtefactError(
            path, f"activation {art._shown(d.get('activation'))} is not one of {art.ACTIVATIONS}"
        )
    if d.get("distribution") != "TanhNormal":
        raise art.ArtefactError(
            path, f"distribution {art._shown(d.get('distribution'))}: only TanhNormal actors "
            "(train.torchrl_mappo's) are loaded"
        )  # fmt: skip
    want = actor_layers(obs_dim, act_dim, hidden, depth)
    if d.get("layers") != want:
        raise art.ArtefactError(
            path, f"layers {art._shown(d.get('layers'))} are not the layout of obs_dim "
            f"{obs_dim}, act_dim {act_dim}, hidden {hidden}, depth {depth} (train."
            "torchrl_mappo.make_actor's MLP)"
        )  # fmt: skip
    count = sum(a["in_features"] * a["out_features"] + a["out_features"] for a in want)
    if count > art.MAX_POLICY_PARAMETERS:
        raise art.ArtefactError(
            path, f"{count:,} parameters, over the limit of {art.MAX_POLICY_PARAMETERS:,}; "
            "not built"
        )  # fmt: skip
    low = _bounds(path, d, "action_low", act_dim)
    high = _bounds(path, d, "action_high", act_dim)
    if not (low < high).all():
        raise art.ArtefactError(path, f"action bounds need low < high, got {low} and {high}")
    return {**d, "action_low": low, "action_high": high, "parameters": count}


def read_actor_tensors(path: str | Path, desc: dict) -> dict:
    """The tensors of ``actor.safetensors``, checked against the description ``desc``
    (:func:`read_actor_json`): the format tag, every name, shape and dtype, finite values; a
    file larger than the declared layers can be is not read."""
    import json
    import struct

    import torch
    from safetensors.torch import load

    from train import artefacts as art

    path = Path(path)
    if not path.is_file():
        raise art.ArtefactError(
            path, f"no such file: the actor's tensors ({ACTOR_JSON} describes them)"
        )
    limit = 4 * desc["parameters"] + art._HEADER_SLACK
    size = path.stat().st_size
    if size > limit:
        raise art.ArtefactError(
            path, f"{size:,} bytes, more than the layers {ACTOR_JSON} declares can take "
            f"({limit:,}); not read"
        )  # fmt: skip
    data = path.read_bytes()
    try:
        (n,) = struct.unpack("<Q", data[:8])
        meta = json.loads(data[8 : 8 + n]).get("__metadata__") or {}
        tensors = load(data)
    except Exception as exc:  # struct.error, JSON, safetensors' own SafetensorError
        raise art.ArtefactError(
            path, f"truncated or not safetensors ({type(exc).__name__}: {exc})"
        ) from None
    if not isinstance(meta, dict) or meta.get("format") != ACTOR_FORMAT:
        tag = meta.get("format") if isinstance(meta, dict) else meta
        raise art.ArtefactError(path, f"not a {ACTOR_FORMAT} actor (format tag {art._shown(tag)})")
    want = {}
    for layer in desc["layers"]:
        want[f"{layer['name']}.weight"] = (layer["out_features"], layer["in_features"])
        want[f"{layer['name']}.bias"] = (layer["out_features"],)
    if set(tensors) != set(want):
        raise art.ArtefactError(
            path, f"holds tensors {sorted(tensors)}, {ACTOR_JSON}'s layers need {sorted(want)}"
        )
    for name, shape in want.items():
        t = tensors[name]
        if tuple(t.shape) != shape or t.dtype != torch.float32:
            raise art.ArtefactError(
                path, f"tensor {name!r} is {t.dtype} of shape {tuple(t.shape)}, {ACTOR_JSON}'s "
                f"layers need torch.float32 of shape {shape}"
            )  # fmt: skip
    art._check_finite(path, tensors)
    return tensors


class TorchRLPolicy:
    """A ``train.torchrl_mappo`` actor saved as ``actor.safetensors`` + ``actor.json`` (no
    pickle), deterministic and batched: TorchRL's deterministic action, computed with plain
    torch (TorchRL is not imported).

    The actor's network gives (loc, scale) per agent (``NormalParamExtractor`` halves its
    output: loc is the first ``act_dim`` entries); its ``TanhNormal``'s deterministic sample
    (``TanhNormal.deterministic_sample``: the base Normal's mean, loc, through its
    transforms) is TorchRL's ``SafeTanhTransform``, tanh(loc) clamped to ±(1 − ε) with ε =
    ``torch.finfo(float32).resolution``, then, for an action box other than [-1, 1], the
    affine map (high + low)/2 + (high − low)/2 · y.

    Called on observations (..., obs_dim) (the agents' stacked observations), returns
    actions (..., act_dim) in the action box.

    :param path: the run directory, or its ``actor.safetensors``
    :param config: the env it will run in: its observation and action sizes are checked
        before the network is built (``None``: not checked)
    """

    def __init__(self, path: str | Path, config: EnvConfig | None = None) -> None:
        import torch
        from torch import nn

        from train import artefacts as art

        path = Path(path)
        directory = path.parent if path.name in (ACTOR_FILE, ACTOR_JSON) else path
        desc = read_actor_json(directory / ACTOR_JSON)
        self.obs_dim, self.act_dim = desc["obs_dim"], desc["act_dim"]
        if config is not None:
            try:
                check_policy_fits(directory / ACTOR_FILE, self.obs_dim, self.act_dim, config)
            except art.ArtefactError as exc:
                trained = desc.get("env_args")
                if not isinstance(trained, dict):
                    raise
                flags = ", ".join(
                    f"{k} = {art._shown(trained[k])}"
                    for k in ("n_agents", "obs_neighbours", "scenario")
                    if k in trained
                )  # fmt: skip
                raise art.ArtefactError(
                    exc.path, f"{str(exc)[len(exc.path) + 2 :]} ({ACTOR_JSON}: trained with "
                    f"{flags})"
                ) from None  # fmt: skip
        tensors = read_actor_tensors(directory / ACTOR_FILE, desc)
        act = getattr(nn, desc["activation"])
        modules: list[nn.Module] = []
        for layer in desc["layers"]:
            modules.append(nn.Linear(layer["in_features"], layer["out_features"]))
            if layer["activation"]:
                modules.append(act())
        self.net = nn.Sequential(*modules)
        self.net.load_state_dict(tensors, strict=True)  # names and shapes checked above
        self.net.eval()
        low = torch.as_tensor(desc["action_low"])
        high = torch.as_tensor(desc["action_high"])
        # TanhNormal adds the affine map only when the box is not [-1, 1] (non_trivial_*)
        self._affine = None
        if bool((low != -1.0).any() or (high != 1.0).any()):
            self._affine = ((high + low) / 2, (high - low) / 2)
        self.env_args = desc.get("env_args")
        self.path = str(directory)

    def actions(self, obs: np.ndarray) -> np.ndarray:
        """TorchRL's deterministic actions for rows of observations (M, obs_dim) float32."""
        import torch

        with torch.no_grad():
            loc = self.net(torch.as_tensor(obs))[..., : self.act_dim]
            lim = 1.0 - torch.finfo(loc.dtype).resolution  # SafeTanhTransform's clamp
            act = loc.tanh().clamp(-lim, lim)
            if self._affine is not None:
                act = self._affine[0] + self._affine[1] * act
        return act.numpy()

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        flat = np.asarray(obs, dtype=np.float32).reshape(-1, obs.shape[-1])
        with one_torch_thread():
            act = forward_in_blocks(self.actions, flat)
        return act.reshape(obs.shape[:-1] + (-1,))


def _pickle_refused(spec: str, what: str) -> ValueError:
    return ValueError(
        f"--policy {spec}: {what}, a pickle that runs code when loaded; pass --trust-pickle "
        "only if it comes from a trusted source, or evaluate the run directory (policy."
        "safetensors + vecnormalize.json) train.ppo writes beside it"
    )


def _torch_file_refusal(pt: Path) -> str:
    """Why a torch file (``train.torchrl_mappo``'s ``policy.pt``) is not loaded, and what to
    pass instead."""
    why = (
        "a torch pickle (the TorchRL actor's policy.pt of train.torchrl_mappo?), which runs "
        "code when loaded: not loaded by train.evaluate"
    )
    if is_torchrl_dir(pt.parent):
        return f"{why}; pass the run directory {pt.parent}, which holds {ACTOR_FILE}"
    return (
        f"{why}; pass a train.torchrl_mappo run directory, which holds {ACTOR_FILE} + "
        f"{ACTOR_JSON} beside policy.pt (no {ACTOR_FILE} beside this one: a run from before "
        f"they were written, retrain it); --policy takes {POLICY_FORMATS}"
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
        raise art.ArtefactError(path, _torch_file_refusal(path))
    if path.name in (ACTOR_FILE, ACTOR_JSON) or is_torchrl_dir(path):
        return TorchRLPolicy(path, config)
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
    if path.is_dir() and (path / "policy.pt").is_file():
        raise art.ArtefactError(path, _torch_file_refusal(path / "policy.pt"))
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
    if path.name in (ACTOR_FILE, ACTOR_JSON) or is_torchrl_dir(path):
        directory = path.parent if path.name in (ACTOR_FILE, ACTOR_JSON) else path
        return {ACTOR_FILE: directory / ACTOR_FILE, ACTOR_JSON: directory / ACTOR_JSON}
    directory = path.parent if path.suffix == ".safetensors" else path
    if art.is_policy_dir(directory):
        return {
            art.POLICY_FILE: directory / art.POLICY_FILE,
            art.NORMALIZER_FILE: directory / art.NORMALIZER_FILE,
        }
    raise ValueError(f"--policy {spec}: cannot be shipped to Ray workers; use {POLICY_FORMATS}")
