"""Ray for the train scripts: start or join a cluster, keep its logs quiet, and spread an
evaluation's episodes over its workers — same totals as the local run, any cluster.

This module imports no evaluation code: :func:`evaluate_on_ray` runs the functions of the
:class:`Evaluation` it is handed. :mod:`train.distributed` hands it :mod:`train.evaluate`'s
(``from train.distributed import evaluate_on_ray``), and ``train.evaluate``'s CLI hands its
own, so ``train.evaluate`` uses Ray without an import circle.

Episode e of :func:`train.evaluate.evaluate` is the scene ``reset(seed=seed + e)`` gives and
does not depend on which other episodes run beside it. So the episodes split into contiguous
chunks: the chunk starting at episode e0 runs ``evaluate(episodes=n, seed=seed + e0)`` on a
Ray worker, the per-episode :class:`train.evaluate.EpisodeResults` are concatenated in
episode order and summarised by :func:`train.evaluate.summarize` — the summary equals the
local ``evaluate(...)`` for the same arguments, field by field.

``policy="random"`` too: its actions are keyed by (seed + e, step), not drawn from a shared
stream (:class:`train.policies.EpisodeRandomPolicy`).

Address (``address`` argument, the CLIs' ``--ray [ADDRESS]``):

* ``None`` (``--ray`` without a value): start a private cluster on this machine, on the
  loopback interface only (127.0.0.1), with this machine's CPUs, no dashboard, usage
  statistics off; it is shut down afterwards.
* ``HOST:PORT`` of a cluster started with ``ray start --head``, ``auto`` (``RAY_ADDRESS``
  or the newest cluster on this machine) or ``ray://HOST:10001`` (Ray Client). This
  checkout's ``colav_env``, ``shields`` and ``train`` packages are shipped to the workers
  (``runtime_env`` ``py_modules``); their Python dependencies must be installed on every
  node. A trained policy (``policy.safetensors`` with its ``vecnormalize.json``; with
  ``trust_pickle`` an SB3 ``model.zip`` with its ``vecnormalize.pkl``) is shipped too, so no
  shared file system is needed.

Joining by address uses token authentication when ``RAY_AUTH_MODE=token`` or, if that is
unset, when a token is at hand (``RAY_AUTH_TOKEN``, ``~/.ray/auth_token``), so a head
started with ``ray start --head`` (token auth on by default) is joined as it is.

Loopback: Ray on Linux swaps 127.0.0.1 for the machine's outward IP, even when told
``--node-ip-address=127.0.0.1``; it keeps loopback only with
``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0``, which this module sets for the clusters it starts
and for joining one at a loopback address. Set it for ``ray start`` too::

    RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0 ray start --head --node-ip-address=127.0.0.1 \
        --port=6379 --include-dashboard=false --disable-usage-stats

With ``progress=True`` a bar counts finished chunks; with ``allow_partial=True`` Ctrl-C
cancels the running chunks and returns the finished chunks from the first up to the first
unfinished one (``partial``; later finished chunks are dropped, as
:func:`train.evaluate.run_episodes` drops episodes after the first unfinished one). If Ray
is already initialised (e.g. inside :func:`ray_session`), that connection is used and
``address`` is ignored.
"""

from __future__ import annotations

import contextlib
import dataclasses
import inspect
import logging
import os
import sys
import tempfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "LOCAL",
    "RAY_NOISE",
    "quiet_ray_logs",
    "init_ray",
    "RayStartTimeout",
    "ray_session",
    "chunk_bounds",
    "concat_results",
    "Evaluation",
    "evaluate_on_ray",
    "RayArgs",
    "maybe_ray",
]

#: ``--ray`` given without an address: a private cluster on this machine's loopback
LOCAL = "local"
#: object store of a local cluster [bytes]; episode results are small
LOCAL_OBJECT_STORE = 200 * 2**20


def _is_loopback(address: str) -> bool:
    """Whether a Ray address (``HOST:PORT``, ``ray://HOST:PORT``) names this machine's
    loopback interface."""
    host = address.split("://", 1)[-1].rsplit(":", 1)[0].strip("[]")
    return host == "localhost" or host == "::1" or host.startswith("127.")


@contextlib.contextmanager
def _loopback_only() -> Iterator[None]:
    """Keep a Ray node (or a driver joining one) on 127.0.0.1.

    On Linux Ray replaces a loopback node address by the machine's outward IP (ray-project/ray
    #26293, ``services.resolve_ip_for_localhost``), even for ``_node_ip_address="127.0.0.1"``
    or ``ray start --node-ip-address=127.0.0.1``; it keeps loopback only where multi-node
    clusters are off (``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0``). That switch is read when Ray
    is imported, so it is set for the processes Ray starts now and patched in this one.
    """
    from ray._private import ray_constants

    var = ray_constants.ENABLE_RAY_CLUSTERS_ENV_VAR
    old_env, old_flag = os.environ.get(var), ray_constants.ENABLE_RAY_CLUSTER
    os.environ[var] = "0"
    ray_constants.ENABLE_RAY_CLUSTER = False
    try:
        yield
    finally:
        ray_constants.ENABLE_RAY_CLUSTER = old_flag
        if old_env is None:
            os.environ.pop(var, None)
        else:
            os.environ[var] = old_env


def _token_auth_for_address() -> None:
    """Before joining a cluster by address: use token authentication if ``RAY_AUTH_MODE``
    says so, or, when it is unset, if a token is at hand (``RAY_AUTH_TOKEN``,
    ``~/.ray/auth_token``) — as Ray itself does for ``auto`` but not for an explicit
    address, so ``ray start --head`` (token auth on by default) and ``--ray HOST:PORT`` work
    together. Ray caches the mode when imported; it is re-read here."""
    try:
        from ray._private.authentication import authentication_token_setup as auth
        from ray._raylet import AuthenticationTokenLoader, Config
    except ImportError:  # a Ray without token authentication
        return
    global _TOKEN_MODE_SET_HERE
    if os.environ.get(auth.AUTH_MODE_ENV_VAR) is None:
        _TOKEN_MODE_SET_HERE = auth.maybe_enable_token_auth_if_token_available(
            warn_if_disabled=False
        )
    Config.initialize("")
    AuthenticationTokenLoader.instance().reset_cache()


#: whether :func:`_token_auth_for_address` put ``RAY_AUTH_MODE=token`` into this process's
#: environment (Ray does it process-wide); a later private local cluster must not inherit it
_TOKEN_MODE_SET_HERE = False


def _undo_token_auth_for_address() -> None:
    """Before a private local cluster: drop a token mode this module set, and make Ray
    re-read its authentication settings from the current environment (its cached config may
    hold an earlier connection's mode and token)."""
    global _TOKEN_MODE_SET_HERE
    try:
        from ray._private.authentication import authentication_token_setup as auth
        from ray._raylet import AuthenticationTokenLoader, Config
    except ImportError:  # a Ray without token authentication
        return
    if _TOKEN_MODE_SET_HERE:
        os.environ.pop(auth.AUTH_MODE_ENV_VAR, None)
        _TOKEN_MODE_SET_HERE = False
    Config.initialize("")
    AuthenticationTokenLoader.instance().reset_cache()


def _check_loopback() -> None:
    import ray

    ips = sorted({n["NodeManagerAddress"] for n in ray.nodes() if n.get("Alive")})
    if any(not _is_loopback(ip) for ip in ips):
        ray.shutdown()
        raise RuntimeError(
            f"the Ray cluster meant for 127.0.0.1 runs on {ips}; this Ray version ignores "
            "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0: give an explicit address instead"
        )


#: Ray/RLlib log lines that are expected and harmless in colav's use, each with the reason it
#: is dropped (``quiet_ray_logs``); README "RLlib on Ray" says the same.
RAY_NOISE = {
    "Token authentication is enabled": "colav's private cluster is on 127.0.0.1 and uses the "
    "token Ray set up for it; nothing to do",
    "Started a local Ray instance": "init_ray() started it on purpose",
    "You are running PPO on the new API stack": "train.rllib_ppo uses the new API stack on purpose",
    "RLModule(config=[RLModuleConfig object])` has been deprecated": "emitted inside RLlib's own "
    "default module construction, not by colav's code",
    "Install gputil for GPU system monitoring": "there is no GPU to monitor",
    "Trainable.setup took": "RLlib timing its own actor set-up; not actionable here",
}


class _RayNoiseFilter(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        msg = record.getMessage()
        return not any(key in msg for key in RAY_NOISE)


def quiet_ray_logs() -> None:
    """Drop the log lines of :data:`RAY_NOISE` from Ray's and RLlib's loggers (idempotent).
    Set ``COLAV_RAY_VERBOSE=1`` to keep everything."""
    if os.environ.get("COLAV_RAY_VERBOSE") == "1":
        return
    for name in ("ray", "ray.rllib", "ray.tune", "ray.train"):
        logger = logging.getLogger(name)
        for target in (logger, *logger.handlers):
            if not any(isinstance(f, _RayNoiseFilter) for f in target.filters):
                target.addFilter(_RayNoiseFilter())
    for handler in logging.getLogger().handlers:
        if not any(isinstance(f, _RayNoiseFilter) for f in handler.filters):
            handler.addFilter(_RayNoiseFilter())


def _runtime_env(*, env_vars: dict[str, str] | None, ship_code: bool = False) -> dict:
    """Ray's runtime_env for colav's workers: the quiet-log hook in every worker process, the
    environment variables, and (joining a cluster) this checkout's packages."""
    env: dict[str, Any] = {"worker_process_setup_hook": "train.ray_cluster.quiet_ray_logs"}
    if ship_code:
        import colav_env
        import shields
        import train

        env["py_modules"] = [colav_env, shields, train]
    if env_vars:
        env["env_vars"] = dict(env_vars)
    return env


def init_ray(
    address: str | None = None,
    *,
    num_cpus: int | None = None,
    object_store_memory: int = LOCAL_OBJECT_STORE,
    ship_code: bool = True,
    env_vars: dict[str, str] | None = None,
) -> None:
    """Connect to a Ray cluster, or start a private one on 127.0.0.1.

    Usage statistics are off unless ``RAY_USAGE_STATS_ENABLED`` says otherwise. A new local
    cluster, or a cluster joined at a loopback address, stays on 127.0.0.1 (checked).

    :param address: ``None`` for a new local cluster bound to the loopback interface (it never
        joins a running cluster, nor reads ``RAY_ADDRESS``); else a Ray address
        (``HOST:PORT``, ``auto``, ``ray://HOST:PORT``)
    :param num_cpus: CPUs of a local cluster (default: this machine's)
    :param object_store_memory: object store of a local cluster [bytes]
    :param ship_code: when joining a cluster, ship this checkout's ``colav_env``, ``shields``
        and ``train`` packages to its workers
    :param env_vars: environment variables of every worker process (Ray's ``runtime_env``
        ``env_vars``; set before the worker's interpreter starts, so ``PYTHONHASHSEED`` works)
    """
    import ray

    quiet_ray_logs()
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    if not sys.stderr.isatty():  # workers' log lines reach the driver without colour codes
        os.environ.setdefault("RAY_COLOR_PREFIX", "0")
    if address is None:
        _undo_token_auth_for_address()
        with _loopback_only(), _start_timeout_is_one_line(None):
            ray.init(
                address="local",
                num_cpus=num_cpus or os.cpu_count() or 1,
                object_store_memory=object_store_memory,
                include_dashboard=False,
                _node_ip_address="127.0.0.1",
                runtime_env=_runtime_env(env_vars=env_vars),
            )
        _check_loopback()
        return
    if not address:
        raise ValueError("a Ray address must be HOST:PORT, auto or ray://HOST:PORT, got ''")
    runtime_env = _runtime_env(env_vars=env_vars, ship_code=ship_code)
    _token_auth_for_address()
    if _is_loopback(address):
        with _loopback_only(), _start_timeout_is_one_line(address):
            ray.init(address=address, runtime_env=runtime_env)
        _check_loopback()
    else:
        with _start_timeout_is_one_line(address):
            ray.init(address=address, runtime_env=runtime_env)


class RayStartTimeout(ConnectionError):
    """Ray did not start (or join) its node in time: a loaded machine, or a cluster that is
    not up. The CLIs print it as one line and exit 2 (a ``ConnectionError``:
    :meth:`train.cli.Interrupts.run`)."""


def _is_start_timeout(exc: BaseException) -> bool:
    """Whether ``exc`` is Ray's report that its node did not come up in time: a bare
    ``Exception("The current node timed out during startup ...")`` (the raylet did not
    register within 30 s), a ``TimeoutError("Timed out after ... waiting for node to
    startup")`` or a ``RuntimeError("Timed out waiting for node info ...")`` (Ray 2.60)."""
    return isinstance(exc, TimeoutError) or "timed out" in str(exc).lower()


@contextlib.contextmanager
def _start_timeout_is_one_line(address: str | None) -> Iterator[None]:
    """Turn Ray's start-up timeout (:func:`_is_start_timeout`) into a
    :class:`RayStartTimeout` with the advice, after shutting down what Ray had started; any
    other error goes on as it was."""
    import ray

    try:
        yield
    except Exception as exc:  # Ray raises a bare Exception for a node start-up timeout
        if not _is_start_timeout(exc):
            raise
        ray.shutdown()  # the half-started node's processes
        said = " ".join(str(exc).split())
        said = said if len(said) <= 160 else said[:157] + "..."
        if address is None:
            what = "the local Ray cluster did not start in time"
            advice = ("retry when the machine is less loaded, or run without --ray (the same "
                      "totals, locally)")  # fmt: skip
        else:
            what = f"joining the Ray cluster at {address} timed out"
            advice = ("check that the cluster is up and not overloaded (ray status), then "
                      "retry, or run without --ray")  # fmt: skip
        raise RayStartTimeout(f"{what} ({type(exc).__name__}: {said}); {advice}") from None


@contextlib.contextmanager
def ray_session(address: str | None = None, **init_kwargs: Any) -> Iterator[None]:
    """Use the current Ray connection, or :func:`init_ray` one and shut it down on exit."""
    import ray

    if ray.is_initialized():
        yield
        return
    init_ray(address, **init_kwargs)
    try:
        yield
    finally:
        ray.shutdown()


def chunk_bounds(episodes: int, chunks: int) -> list[tuple[int, int]]:
    """Contiguous ``(e0, n)`` chunks covering episodes ``0 … episodes − 1`` in order; sizes
    differ by at most one and none is empty (``chunks`` is capped at ``episodes``)."""
    if episodes < 1 or chunks < 1:
        raise ValueError(f"need episodes >= 1 and chunks >= 1, got {episodes} and {chunks}")
    chunks = min(chunks, episodes)
    base, extra = divmod(episodes, chunks)
    out, e0 = [], 0
    for c in range(chunks):
        n = base + (c < extra)
        out.append((e0, n))
        e0 += n
    return out


def concat_results(parts: list) -> Any:
    """Per-episode results of consecutive chunks (dataclasses of one type, such as
    :class:`train.evaluate.EpisodeResults`), joined in order (``partial`` if any is)."""
    if not parts:
        raise ValueError("no results to join")
    cls = type(parts[0])
    joined: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        values = [getattr(p, f.name) for p in parts]
        if isinstance(values[0], np.ndarray):
            joined[f.name] = np.concatenate(values)
        elif isinstance(values[0], list):
            joined[f.name] = [x for v in values for x in v]
        elif isinstance(values[0], (bool, np.bool_)):
            joined[f.name] = bool(any(values))
        elif isinstance(values[0], dict):  # named per-episode arrays, joined key by key
            joined[f.name] = {k: np.concatenate([v[k] for v in values]) for k in values[0]}
        else:
            raise TypeError(f"cannot join {cls.__name__}.{f.name} of type {type(values[0])}")
    return cls(**joined)


@dataclass(frozen=True)
class Evaluation:
    """What :func:`evaluate_on_ray` runs: :mod:`train.evaluate`'s functions of these names
    (``Evaluation.of(train.evaluate)``), handed in so that this module imports none of them."""

    evaluate: Callable[..., tuple[dict[str, Any], Any]]
    """``evaluate(**kwargs) -> (summary, per-episode results)``, run on the workers"""
    load_policy: Callable[..., Any]
    """``load_policy(policy, config, seed, trust_pickle=...)``: fails on a bad policy"""
    policy_files: Callable[..., dict[str, Path] | None]
    """``policy_files(policy, trust_pickle=...)``: a saved policy's files, shipped to workers"""
    summarize: Callable[..., dict[str, Any]]
    """``summarize(results, r=..., r_star=...)``: the summary of the joined results"""

    @classmethod
    def of(cls, namespace: Any) -> Evaluation:
        """The functions of these names in ``namespace`` (a module such as train.evaluate)."""
        return cls(**{f.name: getattr(namespace, f.name) for f in dataclasses.fields(cls)})


def _policy_payload(
    evaluation: Evaluation, policy: str, trust_pickle: bool
) -> dict[str, bytes] | None:
    """A trained policy's files as bytes, to rebuild on a worker without a shared disk."""
    files = evaluation.policy_files(policy, trust_pickle=trust_pickle)
    if files is None:
        return None
    return {name: path.read_bytes() for name, path in files.items()}


def _use_assigned_cpus() -> None:
    """Run the compiled core's parallel kernel on this task's CPUs only (numba would use
    every core of the node in each task)."""
    import numba  # always installed: colav_env's core is numba-compiled kernels
    import ray

    cpus = int(ray.get_runtime_context().get_assigned_resources().get("CPU", 1)) or 1
    numba.set_num_threads(max(1, min(cpus, numba.config.NUMBA_NUM_THREADS)))


def _run_chunk(
    evaluate: Callable[..., tuple[dict, Any]],
    kwargs: dict[str, Any],
    payload: dict[str, bytes] | None,
) -> tuple[dict, Any]:
    """One chunk on a worker: ``evaluate`` (:func:`train.evaluate.evaluate`) with the chunk's
    seed."""
    _use_assigned_cpus()
    if payload is None:
        return evaluate(**kwargs)
    with tempfile.TemporaryDirectory(prefix="colav-policy-") as tmp:
        for name, data in payload.items():
            Path(tmp, name).write_bytes(data)
        spec = Path(tmp, "model.zip") if "model.zip" in payload else Path(tmp)
        return evaluate(**{**kwargs, "policy": str(spec)})


def evaluate_on_ray(
    evaluation: Evaluation,
    address: str | None = None,
    *,
    chunks: int | None = None,
    **evaluate_kwargs: Any,
) -> tuple[dict[str, Any], Any]:
    """``evaluation.evaluate`` (:func:`train.evaluate.evaluate`) with its episodes spread
    over Ray workers.

    The summary and per-episode results equal the local ``evaluate(**evaluate_kwargs)``
    exactly.

    :param evaluation: the functions to run (:class:`Evaluation`)
    :param address: the Ray cluster (see :func:`init_ray`); ignored if Ray is initialised
    :param chunks: number of contiguous episode chunks, one Ray task (1 CPU) each; default:
        the cluster's CPUs. Each chunk runs up to ``n_scenes`` episodes at a time.
    :param evaluate_kwargs: the arguments of :func:`train.evaluate.evaluate`
    :return: ``(summary, per-episode results)``, as :func:`train.evaluate.evaluate`
    """
    import ray

    evaluate = evaluation.evaluate
    params = inspect.signature(evaluate).parameters
    own = {k: p.default for k, p in params.items() if p.kind is p.KEYWORD_ONLY}
    args = {**own, **evaluate_kwargs}
    episodes, seed, record = int(args["episodes"]), int(args["seed"]), int(args["record"])
    policy, progress = str(args["policy"]), bool(args["progress"])
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if chunks is not None and chunks < 1:
        raise ValueError(f"chunks must be >= 1, got {chunks}")
    # fail here, before any worker starts, on arguments evaluate() would reject
    from colav_env.config import make_config

    env_kwargs = {k: v for k, v in evaluate_kwargs.items() if k not in own}
    trust_pickle = bool(args.get("trust_pickle", False))
    evaluation.load_policy(policy, make_config(**env_kwargs), seed, trust_pickle=trust_pickle)
    payload = _policy_payload(evaluation, policy, trust_pickle)

    with ray_session(address):
        if chunks is None:
            chunks = max(1, int(ray.cluster_resources().get("CPU", 1)))
        bounds = chunk_bounds(episodes, chunks)
        task = ray.remote(num_cpus=1)(_run_chunk)
        evaluate_ref, payload_ref = ray.put(evaluate), ray.put(payload)
        refs = [
            task.remote(
                evaluate_ref,
                {
                    **evaluate_kwargs,
                    "episodes": n,
                    "seed": seed + e0,
                    "record": max(0, min(record - e0, n)),
                    "progress": False,
                    **({"allow_partial": False} if "allow_partial" in own else {}),
                },
                payload_ref,
            )
            for e0, n in bounds
        ]
        done = _wait(refs, [n for _, n in bounds], progress, bool(args.get("allow_partial")))
        prefix = refs[: next((i for i, r in enumerate(refs) if r not in done), len(refs))]
        outs = [ray.get(ref) for ref in prefix]  # the finished chunks from the first on
        if not outs:
            raise RuntimeError("interrupted before any chunk finished")
        partial = len(outs) < len(refs)

    summaries = [s for s, _ in outs]
    first = summaries[0]
    for s in summaries[1:]:
        if (s["r"], s["r_star"], s["config"]["design"]) != (
            first["r"],
            first["r_star"],
            first["config"]["design"],
        ):
            raise RuntimeError(
                f"chunks used different designs or radii ({s['r']}, {s['r_star']} vs "
                f"{first['r']}, {first['r_star']}): are all nodes running the same code?"
            )
    res = concat_results([r for _, r in outs])
    res.partial = res.partial or partial
    summary = evaluation.summarize(res, r=first["r"], r_star=first["r_star"])
    for key, value in first.items():  # what evaluate() adds to summarize()'s summary
        if key not in summary:
            summary[key] = value
    if "partial" in summary:
        summary["partial"] = res.partial
    if "seeds" in summary:
        summary["seeds"] = [int(res.seed[0]), int(res.seed[-1])]
    summary["config"] = {**first["config"], "seed": seed}
    if "policy" in summary["config"]:  # not a worker's temporary copy of a trained policy
        summary["config"]["policy"] = policy
    return summary, res


def _wait(refs: list, sizes: list[int], progress: bool, allow_partial: bool) -> set:
    """Wait for the chunk tasks; the finished ones. On Ctrl-C cancel the others and return
    the finished ones if ``allow_partial``, else re-raise."""
    import ray

    size = dict(zip(refs, sizes, strict=True))
    done: set = set()
    pending = list(refs)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=sum(sizes), desc="episodes", unit="ep", file=sys.stderr)
    try:
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            done.update(ready)
            if bar is not None:
                bar.update(sum(size[r] for r in ready))
    except KeyboardInterrupt:
        for ref in pending:
            ray.cancel(ref, force=True)
        if not allow_partial:
            raise
    finally:
        if bar is not None:
            bar.close()
    return done


# ---------------------------------------------------------------------- CLI plumbing
@dataclass(frozen=True)
class RayArgs:
    """``--ray [ADDRESS]`` and ``--ray-chunks N`` of an evaluation CLI: a base of its ``Args``
    (:func:`train.cli.dataclass_parser` lists them after the CLI's own flags). ``ray`` is
    ``None`` (run locally), :data:`LOCAL` (``--ray`` alone) or the address; pass both to
    :func:`maybe_ray`."""

    ray: str | None = field(default=None, metadata={"const": LOCAL, "metavar": "ADDRESS"})
    """spread the episodes over Ray workers (same totals as a local run): alone, start a
    cluster on this machine's loopback; ADDRESS (HOST:PORT, auto, ray://HOST:PORT) joins a
    running one"""
    ray_chunks: int | None = field(default=None, metadata={"metavar": "N"})
    """with --ray: split the episodes into N chunks, one task each (None: one per CPU of the
    cluster)"""


def maybe_ray(
    evaluation: Evaluation,
    ray_arg: str | None,
    *,
    chunks: int | None = None,
    **evaluate_kwargs: Any,
) -> tuple[dict[str, Any], Any]:
    """``evaluation.evaluate(**evaluate_kwargs)`` locally if ``ray_arg`` is ``None`` (Ray is
    not even imported), else on Ray (:func:`evaluate_on_ray`).

    :param ray_arg: the parsed ``--ray`` value (:attr:`RayArgs.ray`)
    :param chunks: the parsed ``--ray-chunks`` value (:attr:`RayArgs.ray_chunks`)
    """
    if ray_arg is None:
        if chunks is not None:
            raise ValueError("--ray-chunks needs --ray")
        return evaluation.evaluate(**evaluate_kwargs)
    address = None if ray_arg == LOCAL else ray_arg
    return evaluate_on_ray(evaluation, address, chunks=chunks, **evaluate_kwargs)
