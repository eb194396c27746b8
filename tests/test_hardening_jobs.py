"""Hardening, round two (issue 23), long jobs: the render trail is bounded; the run-writing
CLIs (train.compare_shields, train.n_agents, train.demo) keep their finished work on a
signal, mark it partial, refuse a used --out unless told, lock their output against a second
process, and check their input paths up front; a Ray start that times out is one line."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from colav_env import colav_v0
from colav_env.env import TRAIL_STEPS
from train import rundir

REPO = Path(__file__).resolve().parents[1]


def _no_timing(config, controllers, **kw):
    """compare_shields.step_costs without the timing (these tests are about files)."""
    return {k: {"us": 1.0, "filter_us": None, "filter_us_range": None} for k in controllers}


def one_line(stderr: str) -> str:
    """The single line a refused input or a signal must give (no traceback)."""
    lines = [ln for ln in stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, stderr
    assert "Traceback" not in stderr
    return lines[0]


def dead_pid() -> int:
    """The pid of a process that has ended (and been reaped)."""
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def no_temporaries(directory: Path) -> bool:
    return not [p for p in directory.rglob(".*") if p.name.endswith(".tmp")]


# ------------------------------------------------------------------ 8. the render trail
def _run_steps(env, steps: int) -> None:
    env.reset(seed=0)
    zero = {a: np.zeros(2, dtype=np.float32) for a in env.agents}
    for _ in range(steps):
        env.step(zero)


def test_the_render_trail_is_not_kept_without_a_render_mode():
    env = colav_v0.parallel_env(max_cycles=10 * TRAIL_STEPS)
    _run_steps(env, TRAIL_STEPS + 50)
    assert len(env.unwrapped._trail) == 0


def test_the_render_trail_is_bounded_and_still_drawn():
    env = colav_v0.parallel_env(render_mode="rgb_array", max_cycles=10 * TRAIL_STEPS)
    _run_steps(env, TRAIL_STEPS + 50)
    trail = env.unwrapped._trail
    assert len(trail) == TRAIL_STEPS  # the newest TRAIL_STEPS positions, oldest dropped
    np.testing.assert_array_equal(trail[-1], env.unwrapped.core.q[0])
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
    env.reset(seed=1)  # a new episode starts a new trail
    assert len(env.unwrapped._trail) == 1


@pytest.mark.parametrize("render_mode", [None, "rgb_array"])
def test_the_single_agent_envs_trail_is_kept_only_when_rendering_and_bounded(render_mode):
    from shields import ColavSingleEnv

    env = ColavSingleEnv(render_mode=render_mode, max_cycles=10 * TRAIL_STEPS)
    env.reset(seed=0)
    for _ in range(TRAIL_STEPS + 50):
        _, _, term, trunc, _ = env.step(np.zeros(2, np.float32))
        if term or trunc:
            env.reset()
    want = 0 if render_mode is None else TRAIL_STEPS
    assert len(env._trail) == want
    if render_mode:
        assert env.render().dtype == np.uint8


# ------------------------------------------------------------------ 13. a Ray start timeout
#: what Ray 2.60 raises when its node does not come up in time (ray/_private/node.py,
#: services.py): a bare Exception, a TimeoutError, a RuntimeError
RAY_TIMEOUTS = (
    Exception("The current node timed out during startup. This could happen because some of "
              "the raylet failed to startup or the GCS has become overloaded."),
    TimeoutError("Timed out after 30 seconds while waiting for node to startup. Did not find "
                 "socket name /tmp/ray/session/sockets/plasma_store in the list of object "
                 "store socket names."),
    RuntimeError("Timed out waiting for node info for node_id=abc."),
)  # fmt: skip


@pytest.mark.parametrize("error", RAY_TIMEOUTS, ids=["Exception", "TimeoutError", "RuntimeError"])
@pytest.mark.parametrize("cli", ["certify", "evaluate"])
def test_a_ray_start_that_times_out_is_one_line_with_the_advice(cli, error, monkeypatch, capsys):
    ray = pytest.importorskip("ray")
    import importlib

    def late(*args, **kwargs):
        raise error

    monkeypatch.setattr(ray, "init", late)
    main = importlib.import_module(f"train.{cli}").main
    code = main(["--ray", "--policy", "goal", "--episodes", "4", "--max-cycles", "20",
                 "--no-progress"])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2
    (line,) = err.strip().splitlines()
    assert line.startswith(f"train.{cli}: the local Ray cluster did not start in time")
    assert "retry" in line and "without --ray" in line and "Traceback" not in err
    assert not ray.is_initialized()


def test_other_ray_start_failures_are_not_taken_for_a_timeout(monkeypatch):
    ray = pytest.importorskip("ray")
    from train import ray_cluster as rc

    def broken(*args, **kwargs):
        raise RuntimeError("Failed to start the GCS server")

    monkeypatch.setattr(ray, "init", broken)
    with pytest.raises(RuntimeError, match="Failed to start the GCS"):
        rc.init_ray(None)
    monkeypatch.setattr(ray, "init", lambda *a, **k: (_ for _ in ()).throw(RAY_TIMEOUTS[0]))
    with pytest.raises(rc.RayStartTimeout, match="127.0.0.1:6379 timed out.*ray status"):
        rc.init_ray("127.0.0.1:6379")


def test_rllib_ppo_reports_a_ray_start_timeout_in_one_line(monkeypatch, capsys, tmp_path):
    ray = pytest.importorskip("ray")
    pytest.importorskip("ray.rllib")
    from train import rllib_ppo

    monkeypatch.setenv("PYTHONHASHSEED", "0")  # else a note on reproducibility comes first
    monkeypatch.setattr(ray, "init", lambda *a, **k: (_ for _ in ()).throw(RAY_TIMEOUTS[0]))
    assert rllib_ppo.main(["--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    (line,) = err.strip().splitlines()
    assert line.startswith("train.rllib_ppo: the local Ray cluster did not start in time")


# ------------------------------------------------------------------ 9. the shared --out rules
def test_a_run_lock_refuses_a_live_holder_and_takes_over_a_dead_ones(tmp_path, capsys):
    out = tmp_path / "out"
    lock = rundir.RunLock.for_dir(out, prog="test")
    with lock:
        text = (out / rundir.LOCK_NAME).read_text().split()
        assert int(text[0]) == os.getpid() and text[1] == socket.gethostname()
        with pytest.raises(ValueError, match=r"--out .*out is in use by this process"):
            rundir.RunLock.for_dir(out, prog="other").acquire()
    assert not out.exists()  # released, and the directory it made for itself removed
    out.mkdir()
    # another live process (the parent of this one) holds it: refused, named
    (out / rundir.LOCK_NAME).write_text(f"{os.getppid()} {socket.gethostname()} ab x\n")
    with pytest.raises(ValueError, match=f"in use by process {os.getppid()}"):
        rundir.RunLock.for_dir(out, prog="test").acquire()
    # one from another machine cannot be checked: refused, with what to do
    (out / rundir.LOCK_NAME).write_text("1 elsewhere ab x\n")
    with pytest.raises(ValueError, match="on elsewhere.*delete the lock"):
        rundir.RunLock.for_dir(out, prog="test").acquire()
    # a dead process's lock (crash, kill -9) is taken over, with a note
    pid = dead_pid()
    (out / rundir.LOCK_NAME).write_text(f"{pid} {socket.gethostname()} ab x\n")
    capsys.readouterr()
    with rundir.RunLock.for_dir(out, prog="test"):
        assert int((out / rundir.LOCK_NAME).read_text().split()[0]) == os.getpid()
    err = capsys.readouterr().err
    assert f"took over the stale lock {out / rundir.LOCK_NAME} (its process {pid} is gone)" in err
    assert sorted(p.name for p in out.iterdir()) == []  # nothing left beside it
    (tmp_path / "file").write_text("")
    with pytest.raises(ValueError, match="--out .*file/sub: .*file is a file, not a directory"):
        rundir.RunLock.for_dir(tmp_path / "file" / "sub", prog="test").acquire()


def test_the_out_rules_refuse_a_used_out_and_overwrite_removes_only_the_outputs(tmp_path):
    out = tmp_path / "out"
    outputs = ("summary.json", "episodes", "ppo")
    rundir.check_out(out, outputs=outputs, resume=False, overwrite=False)  # absent: fine
    out.mkdir()
    (out / "notes.txt").write_text("mine")  # not an output: left alone, does not count
    rundir.check_out(out, outputs=outputs, resume=False, overwrite=False)
    (out / "episodes").mkdir()
    (out / "episodes" / "a.csv").write_text("old")
    target = tmp_path / "elsewhere"
    target.mkdir()
    (target / "keep").write_text("keep")
    (out / "ppo").symlink_to(target)  # a symlinked output: the link goes, not its target
    with pytest.raises(ValueError, match=r"--out .* holds an earlier run's outputs "
                       r"\(episodes, ppo\): pass --resume .* --overwrite"):  # fmt: skip
        rundir.check_out(out, outputs=outputs, resume=False, overwrite=False)
    with pytest.raises(ValueError, match="--resume and --overwrite exclude each other"):
        rundir.check_out(out, outputs=outputs, resume=True, overwrite=True)
    assert rundir.remove_outputs(out, outputs) == ["episodes", "ppo"]
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]
    assert (target / "keep").read_text() == "keep"
    (tmp_path / "file").write_text("")
    with pytest.raises(ValueError, match="is a file, not a directory"):
        rundir.check_out(tmp_path / "file", outputs=outputs, resume=False, overwrite=True)


@dataclass(frozen=True)
class _Args:
    """Test arguments."""

    out: str = "o"
    """out"""
    seed: int = 0
    """seed"""
    scales: tuple[float, ...] = (1.0,)
    """scales"""
    progress: bool = False
    """progress"""


def test_resumed_arguments_come_from_the_record_and_contradictions_are_refused(tmp_path):
    src = tmp_path / "summary.json"
    saved = {"out": "o", "seed": 3, "scales": [1.0, 2.0], "progress": False}
    kw = dict(may_change=("out", "progress"), source=src)
    got = rundir.resumed_args(_Args, _Args(progress=True), {"progress"}, saved, **kw)
    assert got == _Args(out="o", seed=3, scales=(1.0, 2.0), progress=True)
    same = rundir.resumed_args(_Args, _Args(seed=3), {"seed"}, saved, **kw)
    assert same.seed == 3
    with pytest.raises(ValueError, match=r"--seed 1 conflicts with the resumed run \(.*seed = 3"):
        rundir.resumed_args(_Args, _Args(seed=1), {"seed"}, saved, **kw)
    with pytest.raises(ValueError, match=r"args.seed = '3' is not a valid int"):
        rundir.resumed_args(_Args, _Args(), set(), {**saved, "seed": "3"}, **kw)
    with pytest.raises(ValueError, match=r"args lack 'scales'"):
        rundir.resumed_args(_Args, _Args(), set(), {"seed": 3}, **kw)


# ------------------------------------------------------------------ 6, 10. compare_shields
def _interrupt_at(monkeypatch, module, name: str, signum: int, call: int) -> None:
    """Send ``signum`` to this process as ``module.name`` is called the ``call``-th time
    (the parts before it are finished)."""
    real, calls = getattr(module, name), {"n": 0}

    def interrupting(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == call:
            os.kill(os.getpid(), signum)
        return real(*args, **kwargs)

    monkeypatch.setattr(module, name, interrupting)


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_compare_shields_keeps_its_finished_rows_on_a_signal(signum, monkeypatch, tmp_path,
                                                             capsys):  # fmt: skip
    from train import compare_shields as cs
    from train import evaluate as ev

    monkeypatch.setattr(cs, "step_costs", _no_timing)  # no timing here
    _interrupt_at(monkeypatch, ev, "run_episodes", signum, call=3)  # rows 1, 2 are finished
    handlers = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    out, md = tmp_path / "c.json", tmp_path / "c.md"
    code = cs.main(["--episodes", "2", "--max-cycles", "20", "--json", str(out), "--md", str(md)])
    assert code == 128 + signum
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == handlers
    line = one_line(capsys.readouterr().err)
    name = signal.Signals(signum).name
    assert line.startswith(f"train.compare_shields: {name}: PARTIAL, 2 of 30 rows written to")
    data = json.loads(out.read_text())
    assert data["partial"] is True and len(data["rows"]) == 2
    assert [(w["shield"], w["policy"]) for w in data["rows"]] == [
        ("none", "goal"),
        ("none", "aggressive"),
    ]
    assert data["missing"] == cs.row_plan()[2:]  # every row not written, named
    assert data["args"]["episodes"] == 2
    assert "PARTIAL: 28 parts missing" in md.read_text()
    assert no_temporaries(tmp_path) and not (tmp_path / "c.json.lock").exists()


def test_compare_shields_marks_a_complete_run_and_its_plan_is_its_order(monkeypatch, tmp_path):
    from train import compare_shields as cs

    monkeypatch.setattr(cs, "step_costs", _no_timing)
    rows = cs.compare(episodes=2, seed=0, shields=("none", "cbf"), sensings=("exact", "paper"),
                      policies=("goal",), max_cycles=10, lagrangian="goal")  # fmt: skip
    plan = cs.row_plan(shields=("none", "cbf"), sensings=("exact", "paper"), policies=("goal",),
                       lagrangian=True)  # fmt: skip
    assert [cs.row_key(w["shield"], w["sensing"], w["policy"]) for w in rows] == plan
    out = tmp_path / "c.json"
    args = cs.Args(
        episodes=2,
        max_cycles=10,
        json=str(out),
        md=str(tmp_path / "c.md"),
        figures=str(tmp_path / "fig"),
        sweep_scales=(1.0,),
        sweep_episodes=2,
    )
    cs.Comparison(args, shields=("none",), sensings=("exact",)).run()
    data = json.loads(out.read_text())
    assert data["partial"] is False and data["missing"] == [] and len(data["rows"]) == 2
    assert set(data["sweep"]) == {"none"} and "PARTIAL" not in (tmp_path / "c.md").read_text()
    assert (tmp_path / "fig" / "compare_head_on.png").is_file()


@pytest.fixture(scope="module")
def tiny_policy(tmp_path_factory) -> Path:
    """A train.ppo run of one 256-agent-step update at N = 2 (policy.safetensors +
    vecnormalize.json), trained in this process."""
    pytest.importorskip("stable_baselines3")
    from train import ppo

    out = tmp_path_factory.mktemp("ppo") / "run"
    ppo.train(ppo.parse_args(["--timesteps", "256", "--out", str(out), "--n-scenes", "2",
                              "--n-steps", "64", "--batch-size", "64", "--n-epochs", "1",
                              "--max-cycles", "40", "--threads", "1", "--no-progress-bar",
                              "--no-sb3-zip"]))  # fmt: skip
    return out


def test_compare_shields_checks_every_input_before_the_first_episode(
    tiny_policy, tmp_path, monkeypatch, capsys
):
    from train import compare_shields as cs
    from train import evaluate as ev

    def never(*args, **kwargs):
        raise AssertionError("an episode ran before the inputs were checked")

    monkeypatch.setattr(ev, "run_episodes", never)
    monkeypatch.setattr(cs, "step_costs", never)
    empty = tmp_path / "empty"
    empty.mkdir()
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "policy.safetensors").write_bytes(b"\x00" * 12)
    (broken / "vecnormalize.json").write_text("{}")
    j = str(tmp_path / "c.json")
    cases = [
        (["--model", f"ppo={tmp_path / 'nope'}"], f"--model ppo={tmp_path / 'nope'}: no such"),
        (["--lagrangian", str(tmp_path / "nope")], f"--lagrangian {tmp_path / 'nope'}: no such"),
        (["--model", f"ppo={empty}"], f"--model ppo={empty}: {empty}: not a policy"),
        (["--model", f"ok={tiny_policy}", "--lagrangian", str(broken)],
         f"--lagrangian {broken}: {broken / 'policy.safetensors'}: "),
        (["--model", f"ppo={tiny_policy / 'model.zip'}"], "no such file"),
        (["--json", str(tmp_path)], f"--json {tmp_path}: a directory, not a file"),
        (["--figures", j], None),  # fine: checked below with a file in its place
    ]  # fmt: skip
    (tmp_path / "fig").write_text("")
    cases[-1] = (["--figures", str(tmp_path / "fig")], "--figures")
    for flags, want in cases:
        code = cs.main(["--episodes", "2", "--json", j, *flags])
        line = one_line(capsys.readouterr().err)
        assert code == 2 and line.startswith("train.compare_shields: "), line
        assert want in line, (line, want)
    assert not os.path.exists(j)  # nothing written for a refused input
    with pytest.raises(SystemExit):  # a model named like a built-in row would replace it
        cs.main(["--model", f"goal={tiny_policy}"])
    assert "the name 'goal' is taken" in capsys.readouterr().err


def test_compare_shields_refuses_a_policy_for_another_observation_size(tmp_path, capsys):
    pytest.importorskip("stable_baselines3")
    from train import compare_shields as cs
    from train import ppo

    out = tmp_path / "n3"
    ppo.train(ppo.parse_args(["--timesteps", "384", "--out", str(out), "--n-agents", "3",
                              "--scenario", "circle", "--n-scenes", "2", "--n-steps", "64",
                              "--batch-size", "64", "--n-epochs", "1", "--max-cycles", "20",
                              "--threads", "1", "--no-progress-bar", "--no-sb3-zip"]))  # fmt: skip
    capsys.readouterr()
    assert cs.main(["--episodes", "2", "--json", str(tmp_path / "c.json"),
                    "--model", f"n3={out}"]) == 2  # fmt: skip
    line = one_line(capsys.readouterr().err)
    assert line.startswith(f"train.compare_shields: --model n3={out}: ")
    assert "observation" in line


def test_compare_shields_refuses_a_second_process_on_its_json(tmp_path, capsys):
    from train import compare_shields as cs

    j = tmp_path / "c.json"
    (tmp_path / "c.json.lock").write_text(f"{os.getppid()} {socket.gethostname()} ab x\n")
    assert cs.main(["--episodes", "2", "--json", str(j)]) == 2
    line = one_line(capsys.readouterr().err)
    assert f"--json {j} is in use by process {os.getppid()}" in line
    assert not j.exists()


# ------------------------------------------------------------------ 6, 9. train.n_agents
N_TINY = ["--train-n", "3", "--eval-n", "3", "--eval-max-cycles", "20", "--max-cycles", "20",
          "--timesteps", "384", "--n-scenes", "2", "--n-steps", "64", "--batch-size", "64",
          "--n-epochs", "1", "--episodes", "2", "--n-scenes-eval", "2"]  # fmt: skip


def _count_calls(monkeypatch, module, name: str, *, fail: bool = False) -> dict[str, int]:
    """Count the calls of ``module.name`` (or fail on any, with ``fail``)."""
    real, calls = getattr(module, name), {"n": 0}

    def counted(*args, **kwargs):
        calls["n"] += 1
        if fail:
            raise AssertionError(f"{name} was called")
        return real(*args, **kwargs)

    monkeypatch.setattr(module, name, counted)
    return calls


@pytest.fixture(scope="module")
def n_run(tmp_path_factory) -> Path:
    """A complete tiny train.n_agents run (N = 3: two trainings, four rows), made once."""
    pytest.importorskip("stable_baselines3")
    from train import n_agents as exp

    out = tmp_path_factory.mktemp("n_agents") / "run"
    assert exp.main(["--out", str(out), *N_TINY]) == 0
    return out


@pytest.fixture
def n_copy(n_run, tmp_path) -> Path:
    import shutil

    dest = tmp_path / "run"
    shutil.copytree(n_run, dest)
    return dest


def test_n_agents_keeps_its_work_on_a_signal_and_resumes_where_it_stopped(
    tmp_path, monkeypatch, capsys
):
    pytest.importorskip("stable_baselines3")
    from train import evaluate as ev
    from train import n_agents as exp
    from train import ppo

    out = tmp_path / "n"
    _interrupt_at(monkeypatch, ev, "evaluate", signal.SIGTERM, call=3)  # rows 1, 2 finished
    assert exp.main(["--out", str(out), *N_TINY]) == 143
    err = capsys.readouterr().err
    line = [ln for ln in err.splitlines() if ln.startswith("train.n_agents:")][-1]
    assert "Traceback" not in err
    assert line.startswith(f"train.n_agents: SIGTERM: PARTIAL, 4 of 6 parts in {out}")
    assert line.endswith("continue with --resume")
    s = json.loads((out / "summary.json").read_text())
    assert s["partial"] is True and len(s["rows"]) == 2
    assert s["missing"] == exp.plan(exp.Args(**s["args"]))[4:]
    assert sorted(p.name for p in (out / "episodes").iterdir()) == sorted(
        exp._csv_path(out, name).name for name in s["rows"]
    )
    assert not (out / "summary.md").exists() and not (out / ".colav.lock").exists()
    monkeypatch.undo()
    # --resume (no other flag: the recorded settings) trains nothing, evaluates the rest
    trains = _count_calls(monkeypatch, ppo, "train", fail=True)
    evals = _count_calls(monkeypatch, ev, "evaluate")
    assert exp.main(["--out", str(out), "--resume"]) == 0
    err = capsys.readouterr().err
    assert err.count("--resume: keeping") == 4 and trains["n"] == 0 and evals["n"] == 2
    s = json.loads((out / "summary.json").read_text())
    assert s["partial"] is False and s["missing"] == [] and len(s["rows"]) == 4
    assert list(s["rows"]) == exp.plan(exp.Args(**s["args"]))[2:]  # in the plan's order
    assert s["resumed_from"]["kept"][:2] == ["training shielded", "training unshielded"]
    assert len(list((out / "episodes").glob("*.csv"))) == 4
    assert (out / "summary.md").read_text().count("| PPO trained") == 4


def test_n_agents_refuses_a_used_out_and_resume_keeps_only_what_still_fits(
    n_copy, monkeypatch, capsys
):
    from train import evaluate as ev
    from train import n_agents as exp
    from train import ppo

    out = str(n_copy)
    assert exp.main(["--out", out, *N_TINY]) == 2  # a fresh run into a used --out
    line = one_line(capsys.readouterr().err)
    assert f"--out {out} holds an earlier run's outputs" in line and "--resume" in line
    assert exp.main(["--out", out, "--resume", "--seed", "1"]) == 2
    line = one_line(capsys.readouterr().err)
    assert "--seed 1 conflicts with the resumed run" in line and "seed = 0" in line
    with pytest.raises(SystemExit):  # argparse: both at once
        exp.main(["--out", out, "--resume", "--overwrite"])
    capsys.readouterr()
    # a training whose settings are not the run's any more is trained again, with its rows
    cfg_path = n_copy / "ppo_unshielded" / "config.json"
    cfg = json.loads(cfg_path.read_text())
    cfg["args"]["seed"] = 5
    cfg_path.write_text(json.dumps(cfg))
    trains = _count_calls(monkeypatch, ppo, "train")
    evals = _count_calls(monkeypatch, ev, "evaluate")
    assert exp.main(["--out", out, "--resume", "--progress"]) == 0  # --progress may change
    err = capsys.readouterr().err
    assert (
        "training " + str(n_copy / "ppo_unshielded") + " again: it was trained with seed = 5" in err
    )
    assert trains["n"] == 1 and evals["n"] == 2  # the unshielded training and its two rows
    assert json.loads(cfg_path.read_text())["args"]["seed"] == 0
    s = json.loads((n_copy / "summary.json").read_text())
    assert s["partial"] is False and s["args"]["progress"] is True


def test_n_agents_overwrite_replaces_the_whole_earlier_run(n_copy, capsys):
    from train import n_agents as exp

    (n_copy / "episodes" / "stale.csv").write_text("seed\n1\n")
    (n_copy / "mine.txt").write_text("not an output")
    assert exp.main(["--out", str(n_copy), *N_TINY, "--seed", "1", "--overwrite"]) == 0
    assert "--overwrite: removed summary.json, summary.md, episodes, ppo_shielded" in (
        capsys.readouterr().err
    )
    s = json.loads((n_copy / "summary.json").read_text())
    assert s["args"]["seed"] == 1 and s["partial"] is False
    for k in ("shielded", "unshielded"):  # every training of this run, none of the old one
        assert json.loads((n_copy / f"ppo_{k}" / "config.json").read_text())["args"]["seed"] == 1
    assert sorted(p.name for p in (n_copy / "episodes").iterdir()) == sorted(
        exp._csv_path(n_copy, name).name for name in s["rows"]
    )  # no stale CSV
    assert (n_copy / "mine.txt").read_text() == "not an output"


def test_n_agents_refuses_a_second_process_on_its_out(tmp_path, capsys):
    from train import n_agents as exp

    assert exp.main(["--out", str(tmp_path / "none"), "--resume"]) == 2  # nothing to resume
    assert "nothing to resume there" in one_line(capsys.readouterr().err)
    assert not (tmp_path / "none").exists()  # and no empty --out left behind
    (tmp_path / "f").write_text("")
    assert exp.main(["--out", str(tmp_path / "f"), *N_TINY]) == 2
    assert "is a file, not a directory" in one_line(capsys.readouterr().err)

    out = tmp_path / "n"
    out.mkdir()
    (out / ".colav.lock").write_text(f"{os.getppid()} {socket.gethostname()} ab x\n")
    assert exp.main(["--out", str(out), *N_TINY]) == 2
    assert f"--out {out} is in use by process {os.getppid()}" in one_line(capsys.readouterr().err)
    assert sorted(p.name for p in out.iterdir()) == [".colav.lock"]  # nothing written


# ------------------------------------------------------------------ 6, 9. train.demo
DEMO_TINY = ["--timesteps", "256", "--n-scenes", "2", "--episodes", "2", "--sweep-episodes",
             "2", "--sweep-scales", "1", "--max-cycles", "20"]  # fmt: skip


@pytest.fixture
def fast_demo(monkeypatch):
    """train.demo with its trainings run in this process (one after the other), the paper's
    example stubbed and no step timings: the demo's own logic, in seconds."""
    pytest.importorskip("stable_baselines3")
    from train import compare_shields as cs
    from train import demo, ppo, reproduce_paper

    command = demo.ppo_command
    tiny = ["--n-steps", "64", "--batch-size", "64", "--n-epochs", "1", "--no-sb3-zip"]

    def train_here(args, out, names, on_done):
        for name in names:
            ppo.train(ppo.parse_args(demo.ppo_command(args, out, name)[2:]))
            on_done(name, 0.0)

    def paper(argv):
        out = Path(argv[argv.index("--out") + 1])
        out.mkdir(parents=True, exist_ok=True)
        for f in ("summary.json", "fig4_trajectories.png", "fig5_distance.png"):
            (out / f).write_text("{}")
        return {"design": {"r": 2.33}, "runs": [], "noise_free": {}}

    monkeypatch.setattr(demo, "ppo_command", lambda *a: [*command(*a), *tiny])
    monkeypatch.setattr(demo, "train_all", train_here)
    monkeypatch.setattr(reproduce_paper, "main", paper)
    monkeypatch.setattr(cs, "step_costs", _no_timing)
    return demo


def test_demo_keeps_its_work_on_a_signal_and_resume_skips_what_is_complete(
    fast_demo, tmp_path, monkeypatch, capsys
):
    from train import compare_shields as cs
    from train import evaluate as ev
    from train import ppo, reproduce_paper

    out = tmp_path / "results"
    (out / "n_agents").mkdir(parents=True)  # make demo-n's: not the demo's, left alone
    with monkeypatch.context() as m:
        _interrupt_at(m, ev, "evaluate", signal.SIGTERM, call=3)  # two rows are finished
        assert fast_demo.main(["--out", str(out), *DEMO_TINY]) == 143
    err = capsys.readouterr().err
    assert "Traceback" not in err
    line = err.strip().splitlines()[-1]
    total = len(fast_demo.plan(fast_demo.parse_args(DEMO_TINY)))
    assert line.startswith(f"train.demo: SIGTERM: PARTIAL, 6 of {total} parts in {out}")
    s = json.loads((out / "summary.json").read_text())
    assert s["partial"] is True and list(s["runs"]) == list(fast_demo.PLAN_ROWS)[:2]
    assert s["missing"][0] == list(fast_demo.PLAN_ROWS)[2] and s["missing"][-1] == "compare_shields"
    # a fresh demo into it is refused; --resume trains nothing and redoes no finished row
    assert fast_demo.main(["--out", str(out), *DEMO_TINY]) == 2
    assert "holds an earlier run's outputs" in one_line(capsys.readouterr().err)
    trains = _count_calls(monkeypatch, ppo, "train", fail=True)
    evals = _count_calls(monkeypatch, ev, "evaluate")
    assert fast_demo.main(["--out", str(out), "--resume"]) == 0
    err = capsys.readouterr().err
    # the trainings and the second row are kept; the first row is evaluated again, as the
    # figures (not drawn yet) need its episodes
    assert err.count("--resume: keeping") == 3 + 1 and trains["n"] == 0
    assert "evaluating 'PPO trained shielded, shield on' again: the figures need" in err
    assert evals["n"] == 10 - 1 + 3  # nine rows and the three sweep points
    s = json.loads((out / "summary.json").read_text())
    assert s["partial"] is False and s["missing"] == [] and len(s["runs"]) == 10
    assert {"shielded", "unshielded", "runs", "error_sweep", "paper"} <= set(s)
    assert json.loads((out / "compare_shields.json").read_text())["partial"] is False
    assert (out / "n_agents").is_dir() and (out / "summary.md").is_file()
    # resuming a complete demo does nothing again but write its summary
    monkeypatch.setattr(ev, "evaluate", lambda *a, **k: pytest.fail("evaluated again"))
    monkeypatch.setattr(cs.Comparison, "run", lambda self: pytest.fail("compared again"))
    monkeypatch.setattr(reproduce_paper, "main", lambda argv: pytest.fail("paper again"))
    assert fast_demo.main(["--out", str(out), "--resume"]) == 0
    err = capsys.readouterr().err
    assert (
        err.count("--resume: keeping") == len(fast_demo.plan(fast_demo.parse_args(DEMO_TINY))) - 2
    )
    assert json.loads((out / "summary.json").read_text())["partial"] is False


def test_demo_stops_its_training_processes_on_a_signal(monkeypatch, tmp_path):
    from train import demo

    monkeypatch.setattr(demo, "ppo_command",
                        lambda args, out, name: ["-c", "import time; time.sleep(120)"])  # fmt: skip
    started = []
    real_popen = subprocess.Popen

    def popen(cmd, *a, **k):
        proc = real_popen(cmd, *a, **k)
        started.append(proc)
        if len(started) == 3:  # all three running: the signal comes
            os.kill(os.getpid(), signal.SIGTERM)
        return proc

    monkeypatch.setattr(subprocess, "Popen", popen)
    from train.cli import Interrupts

    with Interrupts(), pytest.raises(KeyboardInterrupt):
        demo.train_all(demo.parse_args([]), tmp_path, list(demo.TRAININGS), lambda *a: None)
    assert len(started) == 3 and all(p.poll() is not None for p in started)
    assert {p.returncode for p in started} == {-signal.SIGTERM}


def test_sigterm_to_a_real_compare_shields_process(tmp_path):
    """The same from outside: a scheduler's SIGTERM to a running comparison."""
    import time

    out = tmp_path / "c.json"
    proc = subprocess.Popen(
        [sys.executable, "-m", "train.compare_shields", "--episodes", "2", "--max-cycles", "20",
         "--json", str(out)],
        cwd=REPO, stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
        start_new_session=True,  # its own process group: only the signal sent here reaches it
    )  # fmt: skip
    rows = 0
    deadline = time.monotonic() + 300
    while rows < 1:  # until the first row is on disk
        assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read()
        time.sleep(0.2)
        try:
            rows = len(json.loads(out.read_text())["rows"])
        except (OSError, ValueError):
            rows = 0
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err
    assert one_line(err).startswith("train.compare_shields: SIGTERM: PARTIAL, ")
    data = json.loads(out.read_text())
    assert data["partial"] is True and len(data["rows"]) >= 1 and data["missing"]


@pytest.mark.parametrize("module", ["train.demo", "train.n_agents"])
def test_a_run_started_with_overwrite_resumes_with_resume_alone(module, tmp_path):
    """make demo / demo-n start with --overwrite; that is how the run was started, not one
    of its settings, so --resume alone must continue it (it was refused: '--resume and
    --overwrite exclude each other')."""
    import dataclasses
    import importlib

    Args = importlib.import_module(module).Args
    saved = json.loads(json.dumps(dataclasses.asdict(Args())))  # as a record holds it
    saved.update(overwrite=True, resume=False)
    given = Args(resume=True)
    may = ("out", "resume", "overwrite")
    got = rundir.resumed_args(Args, given, {"resume"}, saved, may_change=may,
                              source=tmp_path / "summary.json")  # fmt: skip
    assert got.resume is True and got.overwrite is False
