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


@pytest.fixture(scope="module")
def mappo_run(tmp_path_factory) -> Path:
    """A tiny shielded MAPPO run through the CLI (hidden 16, N = 2): its run directory.
    Tests that change its files copy it first."""
    out = tmp_path_factory.mktemp("torchrl") / "mappo"
    proc = subprocess.run(
        [sys.executable, "-m", "train.torchrl_mappo", *TINY, "--seed", "2", "--out", str(out)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "actor.safetensors" in proc.stdout  # the final line names the evaluable files
    return out


def test_mappo_cli_trains_and_saves(mappo_run):
    out = mappo_run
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


# ------------------------------------------------------------------ the pickle-free actor
def run_actor(run: Path):
    """The run's TorchRL actor: make_actor with policy.pt's state_dict."""
    env = shields.torchrl.make_env(seed=0, max_cycles=40)
    actor = tm.make_actor(env, hidden=16)
    actor.load_state_dict(torch.load(run / "policy.pt"))
    return actor


def torchrl_actions(actor, obs: torch.Tensor) -> np.ndarray:
    """TorchRL's own deterministic actions of ``actor`` on observations (B, N, obs_dim)."""
    from tensordict import TensorDict
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        td = actor(TensorDict({GROUP: {"observation": obs}}, batch_size=obs.shape[:1]))
    return td[GROUP, "action"].numpy()


def test_the_run_directory_holds_the_actor_without_pickle(mappo_run):
    from safetensors.torch import load_file

    from train.policy_loading import ACTOR_FORMAT, actor_layers

    desc = json.loads((mappo_run / "actor.json").read_text())
    assert desc["format"] == ACTOR_FORMAT and desc["distribution"] == "TanhNormal"
    assert (desc["obs_dim"], desc["act_dim"], desc["n_agents"]) == (9, 2, 2)
    assert (desc["hidden"], desc["depth"], desc["activation"]) == (16, 2, "Tanh")
    assert desc["layers"] == actor_layers(9, 2, 16, 2)
    assert [(la["in_features"], la["out_features"]) for la in desc["layers"]] == [
        (9, 16), (16, 16), (16, 4)
    ]  # fmt: skip
    assert (desc["action_low"], desc["action_high"]) == ([-1.0, -1.0], [1.0, 1.0])
    assert desc["shield"] is True and desc["algorithm"] == "MAPPO"
    assert desc["env_args"]["max_cycles"] == 40 and desc["env_args"]["n_agents"] == 2
    tensors = load_file(mappo_run / "actor.safetensors")
    assert {k: tuple(v.shape) for k, v in tensors.items()} == {
        "0.weight": (16, 9), "0.bias": (16,), "2.weight": (16, 16), "2.bias": (16,),
        "4.weight": (4, 16), "4.bias": (4,),
    }  # fmt: skip
    state = torch.load(mappo_run / "policy.pt")  # the same trained numbers as policy.pt's
    for name, t in tensors.items():
        assert torch.equal(t, state[f"module.0.module.0.params.{name}"]), name


def test_loaded_actor_acts_as_torchrl_deterministic_actor(mappo_run):
    from colav_env.config import make_config
    from train.policy_loading import TorchRLPolicy, load_policy

    policy = load_policy(str(mappo_run), make_config(max_cycles=40), 0)
    assert isinstance(policy, TorchRLPolicy)
    # observations the env gives, and far larger ones (tanh saturates: TorchRL's clamp)
    env = shields.torchrl.make_env(seed=4, max_cycles=40)
    seen = env.rollout(30, scripted(aggressive_policy))[GROUP, "observation"]  # (30, 2, 9)
    wide = torch.randn(300, 2, 9, generator=torch.Generator().manual_seed(1)) * 50
    actor = run_actor(mappo_run)
    for obs in (seen, wide):
        theirs = torchrl_actions(actor, obs)
        ours = policy(obs.numpy().astype(np.float64))  # as train.evaluate's core gives them
        assert ours.shape == theirs.shape == (obs.shape[0], 2, 2) and ours.dtype == np.float32
        np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-6)
        assert np.abs(theirs).max() > 0.05  # not all near 0: the check has something to see
    assert (policy(wide.numpy()[:7]) == policy(wide.numpy())[:7]).all()  # batch-independent


def test_saturated_actions_are_torchrl_clamped_tanh_exactly(mappo_run, tmp_path):
    """Where tanh(loc) rounds to ±1, TorchRL's SafeTanhTransform clamps it to ±(1 - ε), ε =
    finfo(float32).resolution: the loaded policy gives those very numbers (a plain tanh would
    give ±1, 1e-6 away)."""
    from train.policy_loading import TorchRLPolicy

    actor = run_actor(mappo_run)
    state = torch.load(mappo_run / "policy.pt")  # a last layer 1000 times larger: |loc| ≫ 9
    for k in ("weight", "bias"):
        state[f"module.0.module.0.params.4.{k}"] *= 1000
    actor.load_state_dict(state)
    tm.save_actor(tmp_path, actor, hidden=16)
    obs = torch.randn(200, 2, 9, generator=torch.Generator().manual_seed(3))
    theirs, ours = torchrl_actions(actor, obs), TorchRLPolicy(tmp_path)(obs.numpy())
    lim = np.float32(1 - 1e-6)
    clamped = np.abs(theirs) == lim
    assert clamped.mean() > 0.5 and np.abs(theirs).max() == lim
    np.testing.assert_array_equal(ours[clamped], theirs[clamped])
    np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-6)


def test_loaded_actor_maps_tanh_onto_a_wider_box_as_torchrl_does(mappo_run, tmp_path):
    """An action box other than [-1, 1]: TanhNormal's affine map after the tanh."""
    from torchrl.modules.distributions import TanhNormal

    from train.policy_loading import TorchRLPolicy

    run = tmp_path / "run"
    run.mkdir()
    for name in ("actor.safetensors", "actor.json"):
        (run / name).write_bytes((mappo_run / name).read_bytes())
    desc = json.loads((run / "actor.json").read_text())
    desc.update(action_low=[-2.0, 0.5], action_high=[3.0, 1.5])
    (run / "actor.json").write_text(json.dumps(desc))
    policy = TorchRLPolicy(run)
    obs = torch.randn(50, 2, 9, generator=torch.Generator().manual_seed(2)) * 5
    loc = policy.net(obs)[..., :2].detach()
    low, high = torch.tensor([-2.0, 0.5]), torch.tensor([3.0, 1.5])
    want = TanhNormal(loc, torch.ones_like(loc), low=low, high=high).deterministic_sample
    np.testing.assert_allclose(policy(obs.numpy()), want.numpy(), rtol=0, atol=1e-6)
    assert not np.allclose(policy(obs.numpy()), np.tanh(loc.numpy()), atol=1e-2)


def test_evaluate_runs_the_torchrl_run_directory(mappo_run, tmp_path, capsys):
    from train import evaluate as ev

    summary_path = tmp_path / "summary.json"
    argv = ["--policy", str(mappo_run), "--episodes", "4", "--n-scenes", "2"]
    code = ev.main([*argv, "--max-cycles", "40", "--no-progress", "--json", str(summary_path)])
    assert code == 0
    summary = json.loads(summary_path.read_text())
    assert summary["episodes"] == 4 and summary["config"]["policy"] == str(mappo_run)
    assert summary["seeds"] == [10_000, 10_003] and not summary["partial"]
    assert 0 <= summary["collisions"] <= 4 and np.isfinite(summary["mean_return"])
    assert str(mappo_run) in capsys.readouterr().out  # the table names the run
    # the same numbers as the policy run by hand: evaluate used the TorchRL actor
    from colav_env.config import make_config
    from train.policy_loading import TorchRLPolicy

    direct, _ = ev.evaluate(policy=str(mappo_run), episodes=4, n_scenes=2, max_cycles=40)
    goal, _ = ev.evaluate(policy="goal", episodes=4, n_scenes=2, max_cycles=40)
    assert direct["mean_return"] == summary["mean_return"] != goal["mean_return"]
    assert isinstance(ev.load_policy(str(mappo_run / "actor.safetensors"),
                                     make_config(max_cycles=40), 0), TorchRLPolicy)  # fmt: skip
    files = ev.policy_files(str(mappo_run))  # what Ray workers receive
    assert files == {"actor.safetensors": mappo_run / "actor.safetensors",
                     "actor.json": mappo_run / "actor.json"}  # fmt: skip


def copy_run(run: Path, dest: Path, *names: str) -> Path:
    dest.mkdir()
    for name in names:
        (dest / name).write_bytes((run / name).read_bytes())
    return dest


def test_a_torchrl_actor_that_does_not_fit_or_lacks_a_file_is_refused(mappo_run, tmp_path):
    from colav_env.config import make_config
    from train.artefacts import ArtefactError
    from train.policy_loading import load_policy

    n4 = make_config(n_agents=4, scenario="circle", max_cycles=40)
    fits = r"observations of 9 entries, this env gives \d+ \(N = 4.*--n-agents 2"
    with pytest.raises(ArtefactError, match=fits + r".*actor\.json: trained with n_agents = 2"):
        load_policy(str(mappo_run), n4, 0)
    no_json = copy_run(mappo_run, tmp_path / "no_json", "actor.safetensors", "policy.pt")
    with pytest.raises(ArtefactError, match=r"actor\.json: no such file: the description"):
        load_policy(str(no_json), make_config(), 0)
    no_tensors = copy_run(mappo_run, tmp_path / "no_tensors", "actor.json")
    with pytest.raises(ArtefactError, match=r"actor\.safetensors: no such file"):
        load_policy(str(no_tensors), make_config(), 0)
    # a description that does not fit the tensors: refused naming both shapes
    bad = copy_run(mappo_run, tmp_path / "bad", "actor.safetensors", "actor.json")
    desc = json.loads((bad / "actor.json").read_text())
    desc["hidden"] = 32
    desc["layers"] = [{**la, "in_features": 32 if la["name"] != "0" else 9,
                       "out_features": 32 if la["name"] != "4" else 4}
                      for la in desc["layers"]]  # fmt: skip
    (bad / "actor.json").write_text(json.dumps(desc))
    with pytest.raises(ArtefactError, match=r"'0\.weight' is torch\.float32 of shape \(16, 9\)"
                       r".*shape \(32, 9\)"):  # fmt: skip
        load_policy(str(bad), make_config(), 0)
    desc["layers"] = desc["layers"][:2]  # layers that are not make_actor's layout
    (bad / "actor.json").write_text(json.dumps(desc))
    with pytest.raises(ArtefactError, match="are not the layout of obs_dim 9"):
        load_policy(str(bad), make_config(), 0)
    # policy.pt is still refused, now pointing at the run directory beside it
    with pytest.raises(ArtefactError, match=rf"torch pickle.*pass the run directory {mappo_run}"):
        load_policy(str(mappo_run / "policy.pt"), make_config(), 0)
    old = copy_run(mappo_run, tmp_path / "old", "policy.pt", "metrics.json")  # no actor files
    for spec in (old / "policy.pt", old):
        with pytest.raises(ArtefactError, match="torch pickle.*a run from before they were"):
            load_policy(str(spec), make_config(), 0)


def test_save_actor_refuses_an_actor_its_files_do_not_reproduce(tmp_path, monkeypatch):
    """save_actor checks the loaded policy against TorchRL's deterministic action: a rebuilt
    forward pass that differs (here: no tanh) fails the run and leaves no actor files."""
    from train.policy_loading import TorchRLPolicy

    env = shields.torchrl.make_env(seed=0, max_cycles=40)
    actor = tm.make_actor(env, hidden=8)
    with torch.no_grad():
        actor(env.reset())
    tm.save_actor(tmp_path / "ok", actor, hidden=8)
    assert {p.name for p in (tmp_path / "ok").iterdir()} == {"actor.json", "actor.safetensors"}
    raw = TorchRLPolicy.actions
    monkeypatch.setattr(TorchRLPolicy, "actions", lambda self, o: np.arctanh(raw(self, o)))
    with pytest.raises(RuntimeError, match="away from TorchRL's deterministic action"):
        tm.save_actor(tmp_path / "bad", actor, hidden=8)
    assert not list((tmp_path / "bad").iterdir())


def test_loading_a_torchrl_actor_imports_no_torchrl(mappo_run):
    code = (
        "import sys, numpy as np; from train.policy_loading import load_policy; "
        "from colav_env.config import make_config; "
        f"p = load_policy({str(mappo_run)!r}, make_config(max_cycles=40), 0); "
        "p(np.zeros((3, 2, 9))); "
        "print(sorted(m for m in ('torchrl', 'tensordict') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=REPO, timeout=120)  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "[]"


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
