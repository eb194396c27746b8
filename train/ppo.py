"""Train PPO (stable-baselines3) on colav, behind the avoidance shield or not.

Read top to bottom: the arguments, the env, the model, the callbacks, the run.

    python -m train.ppo --shield --timesteps 300000 --out runs/shielded
    python -m train.ppo --no-shield --out runs/unshielded
    python -m train.ppo --resume runs/shielded/checkpoints/latest.zip --timesteps 400000

``DIR/`` receives ``model.zip`` and ``vecnormalize.pkl`` (the observation statistics the
policy needs), ``config.json`` (env, shield design, PPO, these arguments), ``progress.csv``
and ``learning_curves.png``, TensorBoard logs in ``tb/``, and periodic checkpoints in
``checkpoints/`` (written atomically; ``latest.zip`` is the newest).
"""

from __future__ import annotations

import dataclasses
import pickle
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from colav_env.atomic import atomic_savefig, atomic_write, atomic_write_json
from colav_env.config import make_config
from train.cli import dataclass_parser

__all__ = ["Args", "train", "main", "atomic_write_json"]


@dataclass
class Args:
    """Command-line arguments of ``python -m train.ppo`` (each field is a ``--flag``)."""

    out: str = "runs/ppo"
    """output directory"""
    shield: bool = True
    """train behind the avoidance shield (``--no-shield`` for the plain env)"""
    timesteps: int = 1_000_000
    """total agent-steps of experience (slots × policy steps)"""
    seed: int = 0
    """seed of the env scenes, the policy initialisation and PPO's sampling"""
    n_scenes: int = 16
    """parallel scenes; 2 agent slots each share one policy"""
    max_cycles: int = 300
    """policy steps (0.05 s each) before an episode is truncated"""
    n_steps: int = 256
    """rollout length per slot between updates"""
    batch_size: int = 1024
    """minibatch size"""
    n_epochs: int = 10
    """optimisation epochs per update"""
    learning_rate: float = 3e-4
    """Adam step size"""
    gamma: float = 0.99
    """discount"""
    gae_lambda: float = 0.95
    """GAE λ"""
    clip_range: float = 0.2
    """PPO clipping"""
    ent_coef: float = 0.0
    """entropy bonus"""
    net_arch: list[int] = field(default_factory=lambda: [128, 128])
    """hidden layer sizes of the policy and value networks"""
    checkpoint_every: int = 100_000
    """agent-steps between checkpoints"""
    resume: str | None = None
    """checkpoint ``.zip`` to continue from (its ``vecnormalize.pkl`` must lie beside it)"""
    progress_bar: bool = True
    """show a progress bar"""
    threads: int = 2
    """torch threads"""


def parse_args(argv: list[str] | None = None) -> Args:
    p = dataclass_parser(Args, prog="python -m train.ppo", description=__doc__.split("\n")[0])
    args = Args(**vars(p.parse_args(argv)))
    validate(args)
    return args


def validate(args: Args) -> None:
    for name in (
        "timesteps",
        "n_scenes",
        "max_cycles",
        "n_steps",
        "batch_size",
        "n_epochs",
        "checkpoint_every",
        "threads",
    ):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    for name in ("learning_rate", "gamma", "gae_lambda", "clip_range"):
        v = getattr(args, name)
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"--{name.replace('_', '-')} must be > 0, got {v}")
    if args.resume is not None and not Path(args.resume).is_file():
        raise ValueError(f"--resume {args.resume}: no such checkpoint file")


def _json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if dataclasses.is_dataclass(o):
        return {"type": type(o).__name__, **dataclasses.asdict(o)}
    return repr(o)


def make_env(args: Args, seed: int):
    """The training VecEnv: the batched core, optionally shielded, with obs normalisation."""
    from stable_baselines3.common.vec_env import VecMonitor

    from colav_env.vec_env import make_vec_env

    venv = make_vec_env(args.n_scenes, shield=args.shield, seed=seed, max_cycles=args.max_cycles)
    return VecMonitor(venv, info_keywords=("success", "collision", "cost"))


def train(args: Args) -> Path:
    """Train, checkpoint and save into ``args.out``; returns the model path."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback
    from stable_baselines3.common.vec_env import VecNormalize

    torch.set_num_threads(args.threads)
    out = Path(args.out)
    (out / "checkpoints").mkdir(parents=True, exist_ok=True)
    venv = make_env(args, args.seed)
    if not args.resume:  # a fresh run's curves must not be merged with an older run's
        (out / "progress.csv").unlink(missing_ok=True)
    if args.resume:
        venv = VecNormalize.load(str(Path(args.resume).with_name("vecnormalize.pkl")), venv)
        model = PPO.load(args.resume, env=venv, device="cpu")
        model.tensorboard_log = str(out / "tb")
    else:
        venv = VecNormalize(venv, norm_obs=True, norm_reward=True, gamma=args.gamma)
        model = PPO(
            "MlpPolicy",
            venv,
            n_steps=args.n_steps,
            batch_size=args.batch_size,
            n_epochs=args.n_epochs,
            learning_rate=args.learning_rate,
            gamma=args.gamma,
            gae_lambda=args.gae_lambda,
            clip_range=args.clip_range,
            ent_coef=args.ent_coef,
            policy_kwargs={"net_arch": list(args.net_arch)},
            tensorboard_log=str(out / "tb"),
            seed=args.seed,
            device="cpu",
            verbose=0,
        )
    design = venv.get_attr("design")[0]
    atomic_write_json(
        out / "config.json",
        {
            "args": dataclasses.asdict(args),
            "env": venv.get_attr("config")[0],
            "design": None if design is None else design.to_dict(),
            "ppo": {
                k: _json_default(v) if not isinstance(v, (int, float, str, type(None))) else v
                for k, v in _ppo_params(model).items()
            },
            "argv": sys.argv,
        },
        default=_json_default,
    )

    class Curves(BaseCallback):
        """Record episode return, success and collision rates against agent-steps."""

        def __init__(self) -> None:
            super().__init__()
            self.rows: list[dict[str, float]] = []
            self.t0 = time.perf_counter()

        def _on_rollout_end(self) -> None:
            eps = list(self.model.ep_info_buffer)
            if not eps:
                return
            row = {
                "timesteps": float(self.num_timesteps),
                "wall_s": time.perf_counter() - self.t0,
                "ep_return": float(np.mean([e["r"] for e in eps])),
                "ep_length": float(np.mean([e["l"] for e in eps])),
                "success_rate": float(np.mean([e["success"] for e in eps])),
                "collision_rate": float(np.mean([e["collision"] for e in eps])),
            }
            self.rows.append(row)
            for k in ("success_rate", "collision_rate"):
                self.logger.record(f"colav/{k}", row[k])

        def _on_step(self) -> bool:
            return True

    class AtomicCheckpoint(CheckpointCallback):
        """SB3's checkpointing, but each file lands atomically and ``latest.zip`` follows."""

        def _on_step(self) -> bool:
            if self.n_calls % self.save_freq == 0:
                save_model(self.model, Path(self.save_path), f"step_{self.num_timesteps}")
                save_model(self.model, Path(self.save_path), "latest")
                write_curves(out, curves.rows, title=title)
            return True

    per_call = venv.num_envs
    curves = Curves()
    title = f"PPO {'shielded' if args.shield else 'unshielded'}"
    callbacks = [
        AtomicCheckpoint(max(1, args.checkpoint_every // per_call), str(out / "checkpoints")),
        curves,
    ]
    already = model.num_timesteps
    model.learn(
        total_timesteps=max(0, args.timesteps - already) if args.resume else args.timesteps,
        callback=callbacks,
        progress_bar=args.progress_bar,
        reset_num_timesteps=not args.resume,
        tb_log_name="ppo",
    )
    path = save_model(model, out, "model")
    write_curves(out, curves.rows, title=title)
    return path


def _ppo_params(model) -> dict[str, Any]:
    keys = (
        "n_steps",
        "batch_size",
        "n_epochs",
        "learning_rate",
        "gamma",
        "gae_lambda",
        "ent_coef",
        "vf_coef",
        "max_grad_norm",
        "seed",
    )
    out = {k: getattr(model, k) for k in keys}
    out["clip_range"] = model.clip_range(1.0)
    out["policy_kwargs"] = model.policy_kwargs
    return out


def save_model(model, directory: Path, name: str) -> Path:
    """Save ``name.zip`` and its ``vecnormalize.pkl`` atomically into ``directory``."""
    directory.mkdir(parents=True, exist_ok=True)
    path = atomic_write(directory / f"{name}.zip", model.save, mode="wb")
    vn = model.get_vec_normalize_env()
    if vn is not None:
        atomic_write(directory / "vecnormalize.pkl", lambda fh: pickle.dump(vn, fh), mode="wb")
    return path


def write_curves(out: Path, rows: list[dict[str, float]], *, title: str) -> None:
    """``progress.csv`` and ``learning_curves.png`` from the recorded rows (appending to an
    existing CSV when resuming)."""
    import csv

    csv_path = out / "progress.csv"
    old: list[dict[str, float]] = []
    if csv_path.exists():
        with csv_path.open() as fh:
            old = [{k: float(v) for k, v in r.items()} for r in csv.DictReader(fh)]
        if rows:
            old = [r for r in old if r["timesteps"] < rows[0]["timesteps"]]
    rows = old + rows
    if not rows:
        return

    def write(fh) -> None:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)

    atomic_write(csv_path, write)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.array([r["timesteps"] for r in rows])
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    axes[0].plot(t, [r["ep_return"] for r in rows])
    axes[0].set(xlabel="agent-steps", ylabel="mean episode return", title=title)
    axes[1].plot(t, [r["success_rate"] for r in rows], label="success")
    axes[1].plot(t, [r["collision_rate"] for r in rows], label="collision")
    axes[1].set(xlabel="agent-steps", ylabel="rate (last 100 episodes)", ylim=(-0.02, 1.02))
    axes[1].legend()
    fig.tight_layout()
    atomic_savefig(fig, out / "learning_curves.png")


def main(argv: list[str] | None = None) -> int:
    try:
        args = parse_args(argv)
    except ValueError as exc:
        print(f"train.ppo: {exc}", file=sys.stderr)
        return 2
    make_config(max_cycles=args.max_cycles)  # fail fast on a bad env option
    t0 = time.perf_counter()
    path = train(args)
    print(f"saved {path} after {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
