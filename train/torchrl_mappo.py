"""Train MAPPO (or IPPO) with TorchRL on colav, behind the avoidance shield or not.

Read top to bottom: the arguments, the env, the actor, the critic, the loss, the loop.

    python -m train.torchrl_mappo --frames 200000 --out runs/mappo
    python -m train.torchrl_mappo --ippo --no-shield --frames 200000 --out runs/ippo_plain
    python -m train.torchrl_mappo --n-agents 4 --scenario circle --out runs/mappo_n4

All agents share one actor (at N = 2 their observation ends with a one-hot agent index;
for N > 2 it has a fixed size, K nearest neighbours, so the actor runs at any N). MAPPO's
critic is centralised: it reads the true global state ``state`` (positions, velocities and
goals of all N agents) and has one value head per agent, since each agent has its own
reward; it is therefore built for one N. IPPO's critic reads only the agent's own
observation (shared parameters).

``DIR/`` receives ``policy.pt`` (the actor's ``state_dict``, a torch pickle; rebuild it with
:func:`make_actor`), the same actor without pickle for ``python -m train.evaluate --policy
DIR`` (``actor.safetensors``, its MLP's tensors, and ``actor.json``, its sizes, layer layout,
action box and the env flags it was trained with: :func:`save_actor`), ``tb/`` (each
iteration's metrics as TensorBoard scalars
``colav/<name>``) and ``metrics.json``: these arguments, the shield design, and per
iteration the mean per-agent reward per step, the mean episode return, the cost (fraction
of steps inside Ω, distance ≤ r), the collision rate (fraction of the episodes that ended
in the iteration and ended in a collision; ``null`` when none ended), the minimum distance
and the losses.
"""

from __future__ import annotations

import dataclasses
import io
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from colav_env.atomic import atomic_write, atomic_write_json
from colav_env.config import make_config
from train.cli import dataclass_parser, parse_into
from train.env_args import EnvArgs

if TYPE_CHECKING:  # torch and TorchRL are imported where they run: --help stays cheap
    from tensordict.nn import TensorDictModule
    from torchrl.envs import EnvBase
    from torchrl.modules import ProbabilisticActor

__all__ = [
    "Args",
    "parse_args",
    "env_options",
    "make_actor",
    "make_critic",
    "save_actor",
    "train",
    "main",
]

LOSSES = ("loss_objective", "loss_critic", "loss_entropy")
#: :func:`make_actor`'s MLP: hidden layers and their activation (recorded in ``actor.json``)
ACTOR_DEPTH, ACTOR_ACTIVATION = 2, "Tanh"
#: the agents' entries the networks and the loss read and write, under
#: ``colav_env.torchrl.GROUP`` (their keys are ``(GROUP, name)``)
OBS, ACTION, LOG_PROB, VALUE = "observation", "action", "action_log_prob", "state_value"


@dataclass(frozen=True)
class Args(EnvArgs):
    """Command-line arguments of ``python -m train.torchrl_mappo`` (each field a ``--flag``; the
    env's from :class:`train.env_args.EnvArgs`)."""

    out: str = "runs/torchrl_mappo"
    """output directory"""
    shield: bool = True
    """train behind the avoidance shield (``--no-shield`` for the plain env)"""
    ippo: bool = False
    """IPPO: a decentralised critic on each agent's observation instead of MAPPO's on the state"""
    frames: int = 200_000
    """total env steps to collect (one frame = one policy step of all agents)"""
    seed: int = 0
    """seed of torch (networks, sampling) and of the envs (TorchRL derives one per env)"""
    n_envs: int = 4
    """envs stepped one after the other (SerialEnv) by the collector"""
    frames_per_batch: int = 4_000
    """frames collected per iteration (a multiple of --n-envs)"""
    epochs: int = 10
    """optimisation passes over each batch"""
    minibatch_size: int = 500
    """frames per gradient step"""
    lr: float = 3e-4
    """Adam step size"""
    gamma: float = 0.99
    """discount"""
    lmbda: float = 0.95
    """GAE λ"""
    clip_epsilon: float = 0.2
    """PPO clipping"""
    entropy_coef: float = 1e-3
    """entropy bonus"""
    max_grad_norm: float = 1.0
    """gradient-norm clip"""
    hidden: int = 128
    """width of the two hidden layers of the actor and the critic"""
    threads: int = 1
    """torch threads (the networks are tiny: more threads only add synchronisation)"""


def parse_args(argv: list[str] | None = None) -> Args:
    p = dataclass_parser(Args, prog="python -m train.torchrl_mappo", description=__doc__)
    args = parse_into(Args, p, argv)
    validate(args)
    return args


def validate(args: Args) -> None:
    for name in ("frames", "n_envs", "frames_per_batch", "max_cycles", "epochs", "threads"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    make_config(**env_options(args))  # the env flags checked by the env's config
    if args.frames_per_batch % args.n_envs:
        raise ValueError(
            f"--frames-per-batch {args.frames_per_batch} must be a multiple of "
            f"--n-envs {args.n_envs}"
        )
    if not 1 <= args.minibatch_size <= args.frames_per_batch:
        raise ValueError(
            f"--minibatch-size must be in [1, --frames-per-batch = {args.frames_per_batch}], "
            f"got {args.minibatch_size}"
        )
    for name in ("lr", "gamma", "lmbda", "clip_epsilon", "max_grad_norm", "hidden"):
        if not getattr(args, name) > 0:
            raise ValueError(f"--{name.replace('_', '-')} must be > 0, got {getattr(args, name)}")
    if args.entropy_coef < 0:
        raise ValueError(f"--entropy-coef must be >= 0, got {args.entropy_coef}")


# ------------------------------------------------------------------ networks
def make_actor(env: EnvBase, hidden: int) -> ProbabilisticActor:
    """Shared-parameter Gaussian actor, squashed by tanh into the action box [-1, 1]^n.

    Reads ``(GROUP, "observation")`` (…, N, 3n+3); writes ``(GROUP, "action")`` (…, N, n)
    and its log-probability ``(GROUP, "action_log_prob")`` (…, N).
    """
    from tensordict.nn import NormalParamExtractor, TensorDictModule
    from torch import nn
    from torchrl.modules import MultiAgentMLP, ProbabilisticActor, TanhNormal

    from colav_env.torchrl import GROUP

    n_agents = env.observation_spec[GROUP, OBS].shape[-2]
    obs_dim = env.observation_spec[GROUP, OBS].shape[-1]
    action_spec = env.full_action_spec_unbatched[GROUP, ACTION]
    net = nn.Sequential(
        MultiAgentMLP(
            n_agent_inputs=obs_dim,
            n_agent_outputs=2 * action_spec.shape[-1],
            n_agents=n_agents,
            centralized=False,
            share_params=True,
            depth=ACTOR_DEPTH,
            num_cells=hidden,
            activation_class=getattr(nn, ACTOR_ACTIVATION),
        ),
        NormalParamExtractor(),  # (loc, softplus scale)
    )
    module = TensorDictModule(net, in_keys=[(GROUP, OBS)],
                              out_keys=[(GROUP, "loc"), (GROUP, "scale")])  # fmt: skip
    return ProbabilisticActor(
        module,
        spec=action_spec,
        in_keys=[(GROUP, "loc"), (GROUP, "scale")],
        out_keys=[(GROUP, ACTION)],
        distribution_class=TanhNormal,
        distribution_kwargs={"low": action_spec.space.low, "high": action_spec.space.high},
        return_log_prob=True,
        log_prob_key=(GROUP, LOG_PROB),
    )


#: where :func:`make_actor`'s state_dict keeps the MLP's tensors (ProbabilisticActor →
#: TensorDictModule → Sequential[0] = MultiAgentMLP, whose shared ``params`` are its MLP's)
_ACTOR_PREFIX = "module.0.module.0.params."


def save_actor(directory: str | Path, actor: ProbabilisticActor, *, hidden: int,
               extra: dict | None = None) -> dict:  # fmt: skip
    """Write ``actor`` (from :func:`make_actor`) without pickle: ``directory/actor.safetensors``
    (its MLP's tensors, named as in a ``torch.nn.Sequential``: ``0.weight`` ...) and
    ``directory/actor.json`` (format tag, ``obs_dim``, ``act_dim``, ``n_agents``,
    ``hidden``, ``depth``, ``activation``, the layer layout, the ``TanhNormal`` action box and
    ``extra``, e.g. the env flags). :class:`train.policy_loading.TorchRLPolicy` loads them
    with plain torch; before returning, the loaded policy is checked to give the actor's
    deterministic actions (a TorchRL whose layout differs fails here, not at evaluation, and
    leaves no actor files). Returns the description."""
    import torch
    from tensordict import TensorDict
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from colav_env.torchrl import GROUP
    from train import artefacts as art
    from train.policy_loading import (
        ACTOR_FILE,
        ACTOR_FORMAT,
        ACTOR_JSON,
        TorchRLPolicy,
        actor_layers,
    )

    directory = Path(directory)
    spec = actor.spec[GROUP, ACTION]  # (N, act_dim), the box TanhNormal maps into
    n_agents, act_dim = spec.shape[-2], spec.shape[-1]
    low, high = spec.space.low, spec.space.high
    if not ((low == low[0]).all() and (high == high[0]).all()):
        raise ValueError("the agents' action boxes differ: actor.json records one for all")
    # the TensorDict of the MLP's parameters also saves its batch size and device (no tensors)
    state = {k: v for k, v in actor.state_dict().items() if torch.is_tensor(v)}
    tensors = {k.removeprefix(_ACTOR_PREFIX): v for k, v in state.items()}
    obs_dim = tensors["0.weight"].shape[-1] if "0.weight" in tensors else 0
    layers = actor_layers(obs_dim, act_dim, hidden, ACTOR_DEPTH)
    want = {f"{layer['name']}.{p}" for layer in layers for p in ("weight", "bias")}
    if set(state) != {_ACTOR_PREFIX + k for k in want}:
        raise RuntimeError(
            f"the TorchRL actor's tensors {sorted(state)} are not the layout actor.json "
            f"describes ({sorted(want)} under {_ACTOR_PREFIX!r}): has TorchRL changed?"
        )
    desc = {
        "format": ACTOR_FORMAT,
        "obs_dim": int(obs_dim),
        "act_dim": int(act_dim),
        "n_agents": int(n_agents),
        "hidden": int(hidden),
        "depth": ACTOR_DEPTH,
        "activation": ACTOR_ACTIVATION,
        "layers": layers,
        "head": "NormalParamExtractor: loc = output[..., :act_dim], scale from the rest",
        "distribution": "TanhNormal",
        "deterministic_action": "clamp(tanh(loc), ±(1 - float32 resolution)), mapped "
        "affinely onto [action_low, action_high] when that is not [-1, 1]",
        "action_low": low[0].tolist(),
        "action_high": high[0].tolist(),
        **(extra or {}),
    }
    art._write_safetensors(directory / ACTOR_FILE, tensors, {"format": ACTOR_FORMAT})
    atomic_write_json(directory / ACTOR_JSON, desc)

    # the loaded policy must act as TorchRL's actor does, on observations of all scales
    gen = torch.Generator().manual_seed(0)
    obs = torch.randn(64, n_agents, obs_dim, generator=gen) * 3
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        td = actor(TensorDict({GROUP: {OBS: obs}}, batch_size=[64]))
    theirs = td[GROUP, ACTION].numpy()
    ours = TorchRLPolicy(directory)(obs.numpy())
    gap = float(abs(ours - theirs).max())
    if not gap <= 1e-6:
        for name in (ACTOR_FILE, ACTOR_JSON):
            (directory / name).unlink(missing_ok=True)
        raise RuntimeError(
            f"the actor rebuilt from {ACTOR_FILE} acts up to {gap:.3g} away from TorchRL's "
            "deterministic action: has TorchRL changed its MLP or TanhNormal?"
        )
    return desc


def _per_agent_heads(state_dim: int, n_agents: int, hidden: int):
    """An MLP on the global state with one value per agent: (…, S) → (…, N, 1)."""
    import torch
    from torch import nn
    from torchrl.modules import MLP

    class PerAgentHeads(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.n_agents = n_agents
            self.mlp = MLP(
                in_features=state_dim,
                out_features=n_agents,
                depth=2,
                num_cells=hidden,
                activation_class=nn.Tanh,
            )

        def forward(self, state: torch.Tensor) -> torch.Tensor:
            return self.mlp(state).unsqueeze(-1)

    return PerAgentHeads()


def make_critic(env: EnvBase, hidden: int, ippo: bool) -> TensorDictModule:
    """MAPPO: V_i(state) for each agent i; IPPO: V(o_i), shared over agents.

    Writes ``(GROUP, "state_value")`` (…, N, 1).
    """
    from tensordict.nn import TensorDictModule
    from torch import nn
    from torchrl.modules import MultiAgentMLP

    from colav_env.torchrl import GROUP

    n_agents = env.observation_spec[GROUP, OBS].shape[-2]
    if ippo:
        net = MultiAgentMLP(
            n_agent_inputs=env.observation_spec[GROUP, OBS].shape[-1],
            n_agent_outputs=1,
            n_agents=n_agents,
            centralized=False,
            share_params=True,
            depth=2,
            num_cells=hidden,
            activation_class=nn.Tanh,
        )
        return TensorDictModule(net, in_keys=[(GROUP, OBS)], out_keys=[(GROUP, VALUE)])
    net = _per_agent_heads(env.observation_spec["state"].shape[-1], n_agents, hidden)
    return TensorDictModule(net, in_keys=["state"], out_keys=[(GROUP, VALUE)])


# ------------------------------------------------------------------ training
def env_options(args: Args) -> dict:
    """The ``colav_v0.parallel_env`` options of every env of the run:
    :meth:`train.env_args.EnvArgs.env_options`."""
    return args.env_options()


def train(args: Args) -> dict:
    """Train, save ``policy.pt``, ``actor.safetensors`` + ``actor.json`` (:func:`save_actor`)
    and ``metrics.json`` into ``args.out``; returns the metrics."""
    import torch
    from torch import nn
    from torchrl.collectors import Collector
    from torchrl.data import LazyTensorStorage, ReplayBuffer
    from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
    from torchrl.envs import RewardSum, SerialEnv, TransformedEnv
    from torchrl.objectives import ClipPPOLoss, ValueEstimators

    from colav_env.torchrl import GROUP, env_factory, rollout_metrics
    from shields import design_for
    from shields.torchrl import env_factory as shielded_env_factory

    validate(args)
    torch.manual_seed(args.seed)
    torch.set_num_threads(args.threads)
    out = Path(args.out)

    # env: n_envs colav envs one after the other, with per-agent episode returns; the shield's
    # design (conditions (9)-(10) for the env's parameters) is solved once and shared
    options = env_options(args)
    design = design_for(make_config(**options)) if args.shield else None
    factory = (
        shielded_env_factory(design=design, seed=args.seed, **options)
        if args.shield
        else env_factory(seed=args.seed, **options)
    )
    base = SerialEnv(args.n_envs, factory)
    env = TransformedEnv(
        base,
        RewardSum(
            in_keys=[(GROUP, "reward")],
            out_keys=[(GROUP, "episode_reward")],
            reset_keys=["_reset"],
        ),
    )
    env.set_seed(args.seed)

    actor = make_actor(env, args.hidden)
    critic = make_critic(env, args.hidden, args.ippo)
    with torch.no_grad():  # materialise lazy shapes and check the keys once
        critic(actor(env.reset()))

    collector = Collector(
        env,
        actor,
        frames_per_batch=args.frames_per_batch,
        total_frames=args.frames,
        device="cpu",
    )
    buffer = ReplayBuffer(
        storage=LazyTensorStorage(args.frames_per_batch),
        sampler=SamplerWithoutReplacement(),
        batch_size=args.minibatch_size,
    )
    loss_module = ClipPPOLoss(
        actor_network=actor,
        critic_network=critic,
        clip_epsilon=args.clip_epsilon,
        entropy_coeff=args.entropy_coef,
        normalize_advantage=False,
    )
    # the env gives per-agent reward, done and terminated: the advantage is per agent too
    loss_module.set_keys(
        reward=(GROUP, "reward"),
        action=(GROUP, ACTION),
        sample_log_prob=(GROUP, LOG_PROB),
        value=(GROUP, VALUE),
        done=(GROUP, "done"),
        terminated=(GROUP, "terminated"),
    )
    loss_module.make_value_estimator(ValueEstimators.GAE, gamma=args.gamma, lmbda=args.lmbda)
    optim = torch.optim.Adam(loss_module.parameters(), lr=args.lr)

    history = []
    frames, t0 = 0, time.perf_counter()
    from train.tb import Scalars

    tb = Scalars(out / "tb")
    for it, batch in enumerate(collector):
        frames += batch.numel()
        with torch.no_grad():  # GAE over each env's time axis (the batch is (n_envs, T))
            loss_module.value_estimator(
                batch,
                params=loss_module.critic_network_params,
                target_params=loss_module.target_critic_network_params,
            )
        buffer.extend(batch.reshape(-1))
        losses = []
        for _ in range(args.epochs):
            for _ in range(args.frames_per_batch // args.minibatch_size):
                terms = loss_module(buffer.sample())
                loss = sum(terms[k] for k in LOSSES)
                optim.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(loss_module.parameters(), args.max_grad_norm)
                optim.step()
                losses.append(terms.select(*LOSSES).detach())
        collector.update_policy_weights_()

        row = {"iteration": it, "frames": frames, **rollout_metrics(batch)}
        done = batch["next", "done"].squeeze(-1)
        returns = batch["next", GROUP, "episode_reward"][done]  # (episodes, N, 1)
        row["episode_return"] = float(returns.mean()) if returns.numel() else float("nan")
        mean_losses = torch.stack(losses).mean()
        row.update({k: float(v) for k, v in mean_losses.items()})
        row["time"] = time.perf_counter() - t0
        print(
            f"it {it:4d}  frames {frames:8d}  reward {row['reward']:+.3f}  "
            f"return {row['episode_return']:+8.2f}  cost {row['cost']:.4f}  "
            f"collision {row['collision_rate']:.3f}  ({row['episodes']:.0f} episodes)",
            flush=True,
        )
        # no episode ended in the batch: the per-episode means are undefined (null in JSON)
        history.append({k: None if v != v else v for k, v in row.items()})
        tb.write(row, frames, skip=("iteration", "frames"))
    collector.shutdown()  # also closes the envs
    tb.close()

    metrics = {
        "algorithm": "IPPO" if args.ippo else "MAPPO",
        "args": dataclasses.asdict(args),
        "design": None if design is None else design.to_dict(),
        "argv": sys.argv,
        "iterations": history,
    }
    buf = io.BytesIO()
    torch.save(actor.state_dict(), buf)
    atomic_write(out / "policy.pt", lambda fh: fh.write(buf.getvalue()), mode="wb")
    save_actor(out, actor, hidden=args.hidden, extra={
        "algorithm": metrics["algorithm"],
        "shield": args.shield,
        # the env flags (train.env_args.EnvArgs) it was trained with, as on the command line
        "env_args": {f.name: getattr(args, f.name) for f in dataclasses.fields(EnvArgs)},
    })  # fmt: skip
    atomic_write_json(out / "metrics.json", metrics)
    return metrics


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    train(args)
    out = Path(args.out)
    print(f"saved {out / 'policy.pt'}, {out / 'actor.safetensors'} + {out / 'actor.json'} "
          f"(python -m train.evaluate --policy {out}) and {out / 'metrics.json'}")  # fmt: skip


if __name__ == "__main__":
    main()
