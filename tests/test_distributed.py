"""train.distributed: episodes spread over Ray workers give exactly the local totals, on a
private loopback cluster and on a running one joined by address; the --ray CLI plumbing."""

from __future__ import annotations

import contextlib
import dataclasses
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

ray = pytest.importorskip("ray")

from train import distributed as dist  # noqa: E402
from train import evaluate as ev  # noqa: E402
from train import ray_cluster as rc  # noqa: E402
from train.cli import dataclass_parser, parse_into  # noqa: E402

# Ray clusters share ~/.ray (auth token, sessions): run every Ray test on one xdist worker
pytestmark = pytest.mark.xdist_group("ray")

SMALL = dict(episodes=40, seed=123, n_scenes=8, max_cycles=80)


def assert_same_results(a: ev.EpisodeResults, b: ev.EpisodeResults) -> None:
    for f in dataclasses.fields(ev.EpisodeResults):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if f.name == "trajectories":
            assert len(x) == len(y)
            for tx, ty in zip(x, y, strict=True):
                np.testing.assert_array_equal(tx, ty)
        else:
            np.testing.assert_array_equal(x, y, err_msg=f.name)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


#: a custom resource only the test head has, to tell it from a local cluster
HEAD_RESOURCE = "colav_test_head"


@contextlib.contextmanager
def ray_head_on_loopback() -> Iterator[tuple[str, dict[str, str], Path]]:
    """``ray start --head`` on 127.0.0.1 in its own process group, with a private auth
    token and temp dir; yields its address, the environment a driver needs and the temp
    dir. Ended by process group id (never ``ray stop``, which would end every Ray cluster
    of this user)."""
    port = free_port()
    temp_dir = Path(tempfile.mkdtemp(prefix="ray-", dir="/tmp"))  # short: socket paths
    env = {
        "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0",  # keep the node on 127.0.0.1 (see distributed)
        "RAY_USAGE_STATS_ENABLED": "0",
        "RAY_AUTH_MODE": "token",
        "RAY_AUTH_TOKEN": secrets.token_hex(32),
    }
    cmd = [
        str(Path(sys.executable).with_name("ray")),
        "start",
        "--head",
        "--block",
        "--node-ip-address=127.0.0.1",
        f"--port={port}",
        f"--ray-client-server-port={free_port()}",
        "--num-cpus=2",
        f"--object-store-memory={dist.LOCAL_OBJECT_STORE}",
        "--include-dashboard=false",
        "--disable-usage-stats",
        f"--temp-dir={temp_dir}",
        f'--resources={{"{HEAD_RESOURCE}": 1}}',
    ]
    proc = subprocess.Popen(
        cmd,
        env={**os.environ, **env},
        start_new_session=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 60
        while True:
            with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", port), 0.5):
                break
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"ray start --head failed (exit {proc.returncode})")
            time.sleep(0.2)
        yield f"127.0.0.1:{port}", env, temp_dir
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGTERM)
        try:  # the head drains for up to 30 s on SIGTERM; nothing here needs draining
            proc.wait(timeout=3)
        except subprocess.TimeoutExpired:
            pass
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        shutil.rmtree(temp_dir, ignore_errors=True)


@pytest.fixture(scope="class")
def local_cluster():
    """A private 2-CPU cluster on loopback, shut down after the class using it."""
    with dist.ray_session(None, num_cpus=2):
        yield


# ------------------------------------------------------------------ pure helpers
@pytest.mark.parametrize("episodes, chunks", [(40, 4), (10, 3), (5, 8), (1, 1), (7, 7)])
def test_chunks_are_contiguous_balanced_and_cover_every_episode(episodes, chunks):
    b = dist.chunk_bounds(episodes, chunks)
    assert len(b) == min(episodes, chunks)
    starts = np.cumsum([0] + [n for _, n in b[:-1]])
    assert [e0 for e0, _ in b] == starts.tolist()
    assert sum(n for _, n in b) == episodes
    sizes = [n for _, n in b]
    assert min(sizes) >= 1 and max(sizes) - min(sizes) <= 1


@pytest.mark.parametrize("episodes, chunks", [(0, 1), (5, 0)])
def test_chunk_bounds_rejects_empty(episodes, chunks):
    with pytest.raises(ValueError, match="episodes >= 1 and chunks >= 1"):
        dist.chunk_bounds(episodes, chunks)


@pytest.mark.parametrize(
    "address, loopback",
    [
        ("127.0.0.1:6379", True),
        ("localhost:6379", True),
        ("ray://127.0.0.1:10001", True),
        ("[::1]:6379", True),
        ("10.0.0.5:6379", False),
        ("head.example:6379", False),
        ("auto", False),
    ],
)
def test_loopback_addresses_are_recognised(address, loopback):
    assert rc._is_loopback(address) is loopback


def test_ray_argument_parsing_and_local_fallback():
    p = dataclass_parser(dist.RayArgs, prog="test", description="")
    assert parse_into(dist.RayArgs, p, []) == dist.RayArgs(ray=None, ray_chunks=None)
    assert parse_into(dist.RayArgs, p, ["--ray"]).ray == dist.LOCAL
    a = parse_into(dist.RayArgs, p, ["--ray", "127.0.0.1:6379", "--ray-chunks", "3"])
    assert (a.ray, a.ray_chunks) == ("127.0.0.1:6379", 3)
    # no --ray: the plain local evaluation, without starting Ray
    assert not ray.is_initialized()
    got, _ = dist.maybe_ray(None, policy="goal", episodes=3, seed=1, max_cycles=20)
    want, _ = ev.evaluate(policy="goal", episodes=3, seed=1, max_cycles=20)
    assert got == want and not ray.is_initialized()
    with pytest.raises(ValueError, match="--ray-chunks needs --ray"):
        dist.maybe_ray(None, chunks=2, policy="goal", episodes=3)
    from train.certify import certify

    with pytest.raises(ValueError, match="--ray-chunks needs --ray"):  # certify alike
        certify(policy="goal", episodes=3, ray_chunks=2)
    assert not ray.is_initialized()


def test_bad_arguments_fail_before_any_cluster_starts():
    with pytest.raises(ValueError, match="episodes"):
        dist.evaluate_on_ray(None, episodes=0)
    with pytest.raises(ValueError, match="chunks"):
        dist.evaluate_on_ray(None, chunks=0, episodes=4)
    with pytest.raises(ValueError, match="--policy"):
        dist.evaluate_on_ray(None, policy="no-such-policy", episodes=4)
    # the old unshielded_agent= (now shielded=, agent names) is refused in the driver too
    with pytest.raises(TypeError, match="unshielded_agent"):
        dist.evaluate_on_ray(None, policy="goal", episodes=4, unshielded_agent=1)
    assert not ray.is_initialized()


# ------------------------------------------------------------------ on a local cluster
@pytest.mark.usefixtures("local_cluster")
class TestOnALocalCluster:
    """One private loopback cluster for these tests, shut down after them."""

    def test_local_cluster_runs_on_loopback_only(self):
        ips = {n["NodeManagerAddress"] for n in ray.nodes() if n["Alive"]}
        assert ips == {"127.0.0.1"}
        assert ray.cluster_resources()["CPU"] == 2

    @pytest.mark.parametrize(
        "kwargs",
        [
            dict(policy="goal", shield=True, record=13),  # the recorded episodes span two chunks
            dict(policy="aggressive", shield=False, shielded=None),
            dict(policy="aggressive", shield=True, shielded=("agent_0",)),  # agent_1 unshielded
            dict(policy="random", shield=False),  # actions keyed by (seed + e, step)
        ],
    )
    def test_ray_equals_local_field_by_field(self, kwargs):
        want, want_res = ev.evaluate(**SMALL, **kwargs)
        got, got_res = dist.evaluate_on_ray(None, chunks=4, **SMALL, **kwargs)
        assert got == want
        assert_same_results(got_res, want_res)
        assert got["episodes"] == SMALL["episodes"]
        np.testing.assert_array_equal(got_res.seed, SMALL["seed"] + np.arange(SMALL["episodes"]))

    def test_ray_totals_depend_on_the_seed_not_on_the_chunking(self):
        a, _ = dist.evaluate_on_ray(None, chunks=3, policy="goal", **SMALL)
        b, _ = dist.evaluate_on_ray(None, chunks=5, policy="goal", **SMALL)
        assert a == b
        c, _ = dist.evaluate_on_ray(None, chunks=3, policy="goal", **{**SMALL, "seed": 124})
        assert c["min_distance"] != a["min_distance"]

    def test_chunks_run_as_ray_tasks(self):
        # an argument only evaluate() checks fails inside the chunk: the error is a Ray task's
        with pytest.raises(ValueError, match="unknown agents") as info:
            dist.evaluate_on_ray(None, chunks=2, policy="goal", episodes=4, shielded=("agent_7",))
        assert isinstance(info.value, ray.exceptions.RayTaskError)

    def test_ctrl_c_keeps_the_finished_chunks_when_partial_results_are_allowed(self, monkeypatch):
        real_wait, first = ray.wait, []

        def wait_then_interrupt(pending, **kwargs):  # Ctrl-C once the first chunk finished
            if first:  # the second call: the first chunk is in, the others still listed
                raise KeyboardInterrupt
            first.append(pending[0])
            real_wait([pending[0]], num_returns=1)  # deterministic: whichever finishes first
            return [pending[0]], list(pending[1:])

        monkeypatch.setattr(ray, "wait", wait_then_interrupt)
        kw = dict(policy="goal", episodes=9, seed=3, max_cycles=40)
        got, res = dist.evaluate_on_ray(None, chunks=3, allow_partial=True, **kw)
        monkeypatch.undo()
        assert got["partial"] and res.partial
        # the finished chunks from the first on: seeds 3 … 3 + k - 1, nothing after a gap
        k = got["episodes"]
        assert k == 3 and len(res.seed) == k and got["seeds"] == [3, 3 + k - 1]
        np.testing.assert_array_equal(res.seed, 3 + np.arange(k))
        want, _ = ev.evaluate(**{**kw, "episodes": k})
        assert got["min_distance"] == want["min_distance"]
        assert got["mean_return"] == want["mean_return"]
        with pytest.raises(KeyboardInterrupt):
            first.clear()
            monkeypatch.setattr(ray, "wait", wait_then_interrupt)
            dist.evaluate_on_ray(None, chunks=3, **kw)

    def test_trained_policy_files_are_shipped_to_the_workers(self, tmp_path):
        pytest.importorskip("stable_baselines3")
        from stable_baselines3 import PPO
        from stable_baselines3.common.vec_env import VecNormalize

        from train import artefacts as art
        from train import ppo

        args = ppo.Args(out=str(tmp_path), n_scenes=2, max_cycles=20, net_arch=[8], threads=1)
        venv = VecNormalize(ppo.make_env(args, seed=0))
        venv.obs_rms.mean += 0.25  # statistics that matter
        sb3 = PPO("MlpPolicy", venv, n_steps=16, batch_size=16, seed=0, device="cpu",
                  policy_kwargs={"net_arch": [8]})  # fmt: skip
        run_dir = tmp_path / "run"
        art.save_policy(run_dir / art.POLICY_FILE, sb3.policy, net_arch=[8])
        art.save_normalizer(run_dir / art.NORMALIZER_FILE, venv)
        small = dict(episodes=6, seed=5, n_scenes=3, max_cycles=30)
        want, want_res = ev.evaluate(policy=str(run_dir), **small)
        got, got_res = dist.evaluate_on_ray(None, chunks=2, policy=str(run_dir), **small)
        assert got == want
        assert got["config"]["policy"] == str(run_dir)  # not the worker's temporary copy
        assert_same_results(got_res, want_res)

        # the SB3 pickles only when trusted, locally and on Ray alike
        sb3.save(tmp_path / "model.zip")
        venv.save(str(tmp_path / "vecnormalize.pkl"))
        model = str(tmp_path / "model.zip")
        with pytest.raises(ValueError, match="--trust-pickle"):
            dist.evaluate_on_ray(None, chunks=2, policy=model, **small)
        want, want_res = ev.evaluate(policy=model, trust_pickle=True, **small)
        got, got_res = dist.evaluate_on_ray(None, chunks=2, policy=model, trust_pickle=True,
                                            **small)  # fmt: skip
        assert got == want
        assert_same_results(got_res, want_res)
        # the same weights give the same episodes whichever format carried them
        np.testing.assert_array_equal(got_res.ep_return, ev.evaluate(policy=str(run_dir),
                                      **small)[1].ep_return)  # fmt: skip


# ------------------------------------------------------------------ joining a running cluster
def test_joining_a_running_cluster_by_address(monkeypatch):
    assert not ray.is_initialized()
    with ray_head_on_loopback() as (address, env, temp_dir):
        for k, v in env.items():
            monkeypatch.setenv(k, v)
        kwargs = dict(policy="goal", episodes=12, seed=7, n_scenes=4, max_cycles=60)
        got, got_res = dist.evaluate_on_ray(address, chunks=3, **kwargs)
        assert not ray.is_initialized()  # the connection evaluate_on_ray made is closed
        # the chunks ran on that cluster, with this checkout's packages shipped to it
        shipped = list(temp_dir.glob("session_*/runtime_resources/py_modules_files/_ray_pkg_*"))
        assert len(shipped) >= 3, shipped  # colav_env, shields, train
    want, want_res = ev.evaluate(**kwargs)
    assert got == want
    assert_same_results(got_res, want_res)
