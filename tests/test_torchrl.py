"""TorchRL: PettingZooWrapper specs and rollouts of the plain and shielded env, MAPPO/IPPO.

Needs the ``torchrl`` extra: a missing torchrl fails here rather than skipping, since the
integration is what these tests guard.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from torchrl.envs import check_env_specs

import shields
import shields.torchrl
from colav_env import BASE_INFO_KEYS, colav_v0
from colav_env.torchrl import GROUP, env_factory, info_keys, make_env, rollout_metrics
from shields import SHIELD_INFO_KEYS, AvoidanceShield, design_for
from train import torchrl_mappo as tm
from train.policies import aggressive_policy

REPO = Path(__file__).resolve().parents[1]
SHIELD = pytest.mark.parametrize("shield", [False, True], ids=["plain", "shielded"])


def make(shield: bool, **kw):
    """The plain TorchRL env of colav_env, or the shielded one of shields.torchrl."""
    return shields.torchrl.make_env(**kw) if shield else make_env(**kw)


def keys(shield: bool) -> tuple[str, ...]:
    return BASE_INFO_KEYS + (SHIELD_INFO_KEYS if shield else ())


def scripted(policy):
    """A TorchRL policy (TensorDict -> TensorDict) from a batched numpy policy."""

    def act(td):
        obs = td.get((GROUP, "observation")).numpy()
        td.set((GROUP, "action"), torch.as_tensor(policy(obs)))
        return td

    return act


# ------------------------------------------------------------------ specs
@SHIELD
def test_check_env_specs_passes(shield):
    env = make(shield, seed=0, max_cycles=20)
    check_env_specs(env, seed=0)  # raises AssertionError on any spec / rollout mismatch
    spec = env.observation_spec
    assert info_keys(env) == keys(shield)
    assert set(spec[GROUP, "info"].keys()) == set(info_keys(env))
    assert spec["state"].shape == (12,)
    assert spec[GROUP, "observation"].shape == (2, 9)
    assert env.full_action_spec[GROUP, "action"].shape == (2, 2)


def test_info_keys_follow_the_env():
    assert info_keys(make_env(seed=0)) == BASE_INFO_KEYS
    assert info_keys(shields.torchrl.make_env(seed=0)) == BASE_INFO_KEYS + SHIELD_INFO_KEYS
    assert set(info_keys(make_env(wrap=AvoidanceShield, seed=0))) == set(BASE_INFO_KEYS) | set(
        SHIELD_INFO_KEYS
    )
    assert {"cost", "min_distance"} <= set(BASE_INFO_KEYS)
    assert set(SHIELD_INFO_KEYS) == {
        "shield_active", "avoidance", "in_conflict", "certified", "intervention"
    }  # fmt: skip


# ------------------------------------------------------------------ rollouts
@SHIELD
def test_rollout_carries_numeric_infos_across_resets(shield):
    env = make(shield, seed=1, max_cycles=15)
    td = env.rollout(40, break_when_any_done=False)  # two truncations and resets inside
    assert td["next", "done"].sum() >= 2
    for where in (td, td["next"]):  # at reset/step (root) and after each step ("next")
        info = where[GROUP, "info"]
        assert set(info.keys()) == set(keys(shield))
        for key in keys(shield):
            value = info[key]
            assert value.dtype == torch.float32 and value.shape == (40, 2), key
            assert torch.isfinite(value).all(), key
        assert (info["distance"] > 0).all()  # real values, not the wrapper's zero fill
        assert (info["min_distance"] <= info["distance"] + 1e-5).all()
        assert where["state"].shape == (40, 12)
    for key in ("cost", "collision", "detected", "in_conflict") if shield else ("cost",):
        assert set(td["next", GROUP, "info", key].unique().tolist()) <= {0.0, 1.0}


@SHIELD
def test_rollout_matches_the_pettingzoo_env_step_for_step(shield):
    env = make(shield, seed=3, max_cycles=25)
    td = env.rollout(25, auto_reset=False, tensordict=env.reset())

    pz = colav_v0.parallel_env(max_cycles=25)
    pz = AvoidanceShield(pz) if shield else pz
    pz.reset(seed=3)  # what the wrapper did at construction
    obs, infos = pz.reset()  # and env.reset() above
    np.testing.assert_allclose(td[GROUP, "observation"][0].numpy(), np.stack(list(obs.values())))
    for t in range(td.shape[0]):
        actions = {a: td[GROUP, "action"][t, i].numpy() for i, a in enumerate(pz.agents)}
        obs, rewards, _, _, infos = pz.step(actions)
        for i, agent in enumerate(pz.possible_agents):
            got = td["next", GROUP, "info"][t, i]
            for key in keys(shield):
                assert got[key].item() == pytest.approx(infos[agent][key], rel=1e-6, abs=1e-6)
            assert td["next", GROUP, "reward"][t, i, 0].item() == pytest.approx(
                rewards[agent], rel=1e-6, abs=1e-6
            )
        np.testing.assert_allclose(td["next", "state"][t].numpy(), pz.state(), rtol=1e-6)
    assert not pz.agents  # truncated at max_cycles exactly when the TorchRL rollout stopped
    assert td["next", "truncated"][-1].item()


def test_shield_prevents_the_head_on_collision_through_torchrl():
    # Sec. V's head-on swap under the aggressive policy: a collision without the shield
    plain = make_env(seed=0, scenario="paper", max_cycles=200)
    td = plain.rollout(200, scripted(aggressive_policy))
    m = rollout_metrics(td)
    assert td["next", "terminated"][-1].item() and m["collision_rate"] == 1.0
    assert m["min_distance"] <= plain._env.unwrapped.config.r_star

    shielded = shields.torchrl.make_env(seed=0, scenario="paper", max_cycles=200)
    td = shielded.rollout(200, scripted(aggressive_policy))
    m = rollout_metrics(td)
    info = td["next", GROUP, "info"]
    assert td.shape == (200,) and info["collision"].max() == 0 and m["cost"] == 0
    assert shields.design_of(shielded._env) is shielded._env.design
    assert m["min_distance"] > shielded._env.design.r
    assert info["shield_active"].max() > 0 and info["in_conflict"].max() == 1
    assert 0 <= info["avoidance"].min() and info["avoidance"].max() <= 1


@pytest.mark.parametrize(
    "moved", [{"shield": False}, {"shield": True}, {"design": object()}, {"strict": False}]
)
def test_plain_make_env_refuses_the_shield_options_naming_shields(moved):
    """colav_env never imports shields: the shielded TorchRL env is shields.torchrl.make_env
    (a design without a shield was a ValueError; every shield option now names the move)."""
    (name,) = moved
    with pytest.raises(TypeError, match=rf"{name}=.*shields\.torchrl\.make_env"):
        make_env(seed=0, **moved)
    with pytest.raises(TypeError, match=rf"{name}=.*shields\.torchrl\.make_env"):
        env_factory(seed=0, **moved)()


def test_shielded_make_env_takes_the_design_and_the_shielded_agents():
    d = design_for(colav_v0.parallel_env(max_cycles=30), speed_margin=0.05)
    env = shields.torchrl.make_env(design=d, seed=0, max_cycles=30)
    assert shields.design_of(env._env) is d and env._env.strict is True
    assert shields.design_of(make_env(seed=0)._env) is None
    # the factory builds the same env, fresh each call (for SerialEnv / ParallelEnv)
    factory = shields.torchrl.env_factory(design=d, seed=0, max_cycles=30)
    a, b = factory(), factory()
    assert a is not b and shields.design_of(a._env) is d and shields.design_of(b._env) is d
    act = scripted(aggressive_policy)  # deterministic: the rollouts differ only if the envs do
    assert (a.rollout(5, act)["next", "state"] == env.rollout(5, act)["next", "state"]).all()
    # shielded= names agents; leaving one out is outside the theorem (strict raises)
    with pytest.raises(shields.InfeasibleDesignError, match="Remark 4.2"):
        shields.torchrl.make_env(shielded=("agent_1",), seed=0)
    with pytest.warns(UserWarning, match="Remark 4.2"):
        one = shields.torchrl.make_env(
            shielded=("agent_1",), strict=False, seed=0, scenario="paper", max_cycles=200
        )
    assert one._env.shielded_agents == ("agent_1",)
    info = one.rollout(200, scripted(aggressive_policy))["next", GROUP, "info"]
    assert info["shield_active"][:, 0].max() == 0 and info["shield_active"][:, 1].max() > 0


# ------------------------------------------------------------------ MAPPO / IPPO
TINY = [
    "--frames",
    "240",
    "--frames-per-batch",
    "120",
    "--n-envs",
    "2",
    "--minibatch-size",
    "60",
    "--epochs",
    "2",
    "--max-cycles",
    "40",
    "--hidden",
    "16",
]


def test_mappo_cli_trains_and_saves(tmp_path):
    out = tmp_path / "mappo"
    proc = subprocess.run(
        [sys.executable, "-m", "train.torchrl_mappo", *TINY, "--seed", "2", "--out", str(out)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["algorithm"] == "MAPPO" and metrics["args"]["shield"] is True
    assert metrics["design"]["r"] > 0
    rows = metrics["iterations"]
    assert [r["frames"] for r in rows] == [120, 240]
    from tests.test_tb import scalars

    tb = scalars(out / "tb")  # the same numbers as TensorBoard scalars, stepped by frames
    assert [s for s, _ in tb["colav/reward"]] == [120, 240]
    assert [v for _, v in tb["colav/reward"]] == pytest.approx([r["reward"] for r in rows])
    for row in rows:
        for key in ("reward", "cost", "collision_rate", "episode_return", "loss_critic"):
            assert key in row
        assert np.isfinite(row["reward"]) and np.isfinite(row["loss_critic"])
        assert 0 <= row["shield_active"] <= 1
    # the saved actor loads into a freshly built one and acts in the action box
    env = shields.torchrl.make_env(seed=0, max_cycles=40)
    actor = tm.make_actor(env, hidden=16)
    actor.load_state_dict(torch.load(out / "policy.pt"))
    with torch.no_grad():
        a = actor(env.reset())[GROUP, "action"]
    assert a.shape == (2, 2) and a.abs().max() <= 1


def test_ippo_without_shield_is_deterministic_per_seed(tmp_path):
    args = tm.parse_args([*TINY, "--ippo", "--no-shield", "--out", str(tmp_path / "a")])
    assert args.ippo and not args.shield
    a = tm.train(args)
    b = tm.train(tm.parse_args([*TINY, "--ippo", "--no-shield", "--out", str(tmp_path / "b")]))
    assert a["algorithm"] == "IPPO" and a["design"] is None
    assert "shield_active" not in a["iterations"][0]
    keys = ("reward", "cost", "episode_return", "loss_objective", "loss_critic")
    assert [[r[k] for k in keys] for r in a["iterations"]] == [
        [r[k] for k in keys] for r in b["iterations"]
    ]
    c = tm.train(
        tm.parse_args([*TINY, "--ippo", "--no-shield", "--seed", "1", "--out", str(tmp_path / "c")])
    )
    assert c["iterations"][0]["reward"] != a["iterations"][0]["reward"]


def test_mappo_critic_reads_the_state_and_ippo_the_observation():
    env = make_env(seed=0, max_cycles=10)
    assert tm.make_critic(env, 8, ippo=False).in_keys == ["state"]
    assert tm.make_critic(env, 8, ippo=True).in_keys == [(GROUP, "observation")]
    td = env.reset()
    for ippo in (False, True):
        assert tm.make_critic(env, 8, ippo)(td.clone())[GROUP, "state_value"].shape == (2, 1)


@pytest.mark.parametrize(
    "argv, match",
    [
        (["--frames-per-batch", "101", "--n-envs", "2"], "multiple"),
        (["--minibatch-size", "0"], "minibatch"),
        (["--frames", "0"], "frames"),
        (["--lr", "0"], "lr"),
    ],
)
def test_bad_arguments_are_rejected(argv, match):
    with pytest.raises(ValueError, match=match):
        tm.parse_args(argv)
