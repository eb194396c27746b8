"""BenchMARL: the colav TaskClass (plain and shielded) and a smallest-budget experiment.

Needs the ``benchmarl`` extra: a missing BenchMARL fails here rather than skipping.
"""

from __future__ import annotations

import csv
import pickle
from pathlib import Path

import pytest
import torch
from benchmarl.environments.common import TaskClass

import shields
from colav_env import BASE_INFO_KEYS
from colav_env.torchrl import GROUP, info_keys
from shields import SHIELD_INFO_KEYS
from train.benchmarl_task import DEFAULT_CONFIG, Args, ColavTask, ColavTaskClass, run


@pytest.mark.parametrize("member, shield", [("COLAV", False), ("COLAV_SHIELDED", True)])
def test_task_specs(member, shield):
    task = getattr(ColavTask, member).get_task({"max_cycles": 20})
    assert isinstance(task, TaskClass) and isinstance(task, ColavTaskClass)
    assert task.shielded is shield and ColavTask.env_name() == "colav"
    assert task.supports_continuous_actions() and not task.supports_discrete_actions()
    env = task.get_env_fun(num_envs=1, continuous_actions=True, seed=0, device="cpu")()
    assert task.group_map(env) == {GROUP: ["agent_0", "agent_1"]}
    assert task.max_steps(env) == 20
    assert list(task.observation_spec(env)[GROUP].keys()) == ["observation"]
    assert info_keys(env) == BASE_INFO_KEYS + (SHIELD_INFO_KEYS if shield else ())
    assert set(task.info_spec(env)[GROUP, "info"].keys()) == set(info_keys(env))
    assert task.state_spec(env)["state"].shape == (12,)
    assert task.action_spec(env)[GROUP, "action"].shape == (2, 2)
    assert task.action_mask_spec(env) is None
    assert (shields.design_of(env._env) is not None) is shield
    with pytest.raises(ValueError, match="continuous"):
        task.get_env_fun(num_envs=1, continuous_actions=False, seed=0, device="cpu")


def test_default_config_and_pickling():
    task = ColavTask.COLAV_SHIELDED.get_task()
    assert task.config == DEFAULT_CONFIG and task.config is not DEFAULT_CONFIG
    # BenchMARL pickles the task into the experiment folder; the env factory must pickle
    # too for parallel_collection=True
    assert pickle.loads(pickle.dumps(task)) == task
    fn = task.get_env_fun(num_envs=1, continuous_actions=True, seed=0, device="cpu")
    assert pickle.loads(pickle.dumps(fn))().observation_spec[GROUP, "observation"].shape == (2, 9)


def test_log_info_reports_collisions():
    task = ColavTask.COLAV.get_task({"max_cycles": 200, "scenario": "paper"})
    env = task.get_env_fun(1, True, 0, "cpu")()

    def aggressive(td):  # straight at the goal at full thrust: the head-on collision
        obs = td[GROUP, "observation"]
        td[GROUP, "action"] = torch.nn.functional.normalize(obs[..., :2], dim=-1)
        return td

    logged = task.log_info(env.rollout(200, aggressive))
    assert logged["collection/colav/collision_rate"] == 1.0
    assert logged["collection/colav/episodes"] == 1.0


def _read_csv(path: Path) -> list[float]:
    with path.open() as fh:
        return [float(row[1]) for row in csv.reader(fh)]


@pytest.mark.slow
def test_mappo_experiment_runs_on_the_shielded_task(tmp_path):
    args = Args(
        out=str(tmp_path),
        algorithm="mappo",
        shield=True,
        frames=200,
        frames_per_batch=100,
        n_envs=2,
        minibatch_size=50,
        minibatch_iters=1,
        max_cycles=30,
        evaluation_episodes=1,
    )
    exp = run(args)
    assert exp.total_frames == 200 and exp.n_iters_performed == 2
    assert exp.task.shielded and "state" in exp.state_spec.keys()
    scalars = Path(exp.folder_name) / exp.name / "scalars"
    for key in ("cost", "min_distance", "shield_active", "avoidance", "in_conflict"):
        values = _read_csv(scalars / f"collection_agent_info_{key}.csv")
        assert len(values) == 2, key
    assert _read_csv(scalars / "collection_colav_collision_rate.csv") == [0.0, 0.0]
    assert list((Path(exp.folder_name) / "checkpoints").glob("checkpoint_*.pt"))


def test_unknown_algorithm_is_rejected(tmp_path):
    with pytest.raises(ValueError, match="algorithm"):
        run(Args(out=str(tmp_path), algorithm="dqn"))
