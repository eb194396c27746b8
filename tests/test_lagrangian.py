"""PPO-Lagrangian's pieces: the penalised reward r − λ·c on the env's cost signal, the dual
ascent on the measured episode cost, and λ in the SB3 logs."""

from __future__ import annotations

import csv

import numpy as np
import pytest

import colav_env
from train.lagrangian import DualAscent, LagrangianReward
from train.policies import aggressive_policy


def test_rewards_are_penalised_by_lambda_times_cost_and_lambda_follows_the_dual_step():
    plain = colav_env.make_vec_env(8, seed=1, max_cycles=60)
    env = LagrangianReward(colav_env.make_vec_env(8, seed=1, max_cycles=60), cost_limit=0.5,
                           lambda_lr=0.1, lam=2.0)  # fmt: skip
    obs, obs_p = env.reset(), plain.reset()
    costs = []
    for _ in range(60):
        a = aggressive_policy(obs.reshape(8, 2, -1)).reshape(16, -1)
        obs, rew, done, infos = env.step(a)
        obs_p, rew_p, _, _ = plain.step(a)
        c = np.array([i["cost"] for i in infos])
        np.testing.assert_allclose(rew, rew_p - 2.0 * c, rtol=1e-6, atol=1e-6)
        costs.append(c)
    assert np.sum(costs) > 0  # the chasers do enter Ω
    ep = list(env._finished)
    assert ep and all(e >= 0 for e in ep)
    lam = env.update()
    assert lam == pytest.approx(max(0.0, 2.0 + 0.1 * (np.mean(ep) - 0.5)))
    assert env.update() == lam  # no episode since: unchanged
    with pytest.raises(ValueError, match="lambda_lr must be finite and > 0"):
        LagrangianReward(plain, lambda_lr=0.0)


def test_ppo_logs_lambda_to_progress_csv(tmp_path):
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import configure

    env = LagrangianReward(colav_env.make_vec_env(4, seed=0, max_cycles=20), lambda_lr=0.5)
    model = PPO("MlpPolicy", env, n_steps=32, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(32 * 8 * 3, callback=DualAscent(env))
    model.logger.close()  # SB3 leaves its CSV file open; unclosed, it warns in a later test
    with open(tmp_path / "progress.csv") as fh:
        rows = list(csv.DictReader(fh))
    lams = [float(r["lagrangian/lambda"]) for r in rows if r.get("lagrangian/lambda")]
    assert len(lams) >= 2 and all(v >= 0 for v in lams)


def test_train_ppo_lagrangian_logs_lambda_and_refuses_a_shield(tmp_path):
    import train.lagrangian as lag
    from train import ppo

    assert (ppo.Args.cost_limit, ppo.Args.lambda_lr) == (
        lag.DEFAULT_COST_LIMIT,
        lag.DEFAULT_LAMBDA_LR,
    )  # fmt: skip  (the CLI's defaults are the module's)
    with pytest.raises(ValueError, match="--no-shield"):
        ppo.parse_args(["--lagrangian", "--out", str(tmp_path / "x")])
    out = tmp_path / "run"
    args = ppo.parse_args(["--no-shield", "--lagrangian", "--lambda-lr", "0.5", "--timesteps",
                           "2000", "--n-scenes", "4", "--n-steps", "64", "--batch-size", "128",
                           "--n-epochs", "1", "--max-cycles", "40", "--out", str(out),
                           "--no-progress-bar", "--no-sb3-zip"])  # fmt: skip
    ppo.train(args)
    with open(out / "progress.csv") as fh:
        rows = list(csv.DictReader(fh))
    lams = [float(r["lambda"]) for r in rows]
    assert len(lams) >= 2 and all(np.isfinite(lams)) and min(lams) >= 0
