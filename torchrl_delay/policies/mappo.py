"""MAPPO for the VMAS tasks, in TorchRL's standard multi-agent recipe (pre-trained, delay-free policies).

* **Actor**: one decentralised MLP shared by the agents of the group
  (``MultiAgentMLP(centralised=False, share_params=True)``) → :class:`NormalParamExtractor` →
  :class:`ProbabilisticActor` with a :class:`TanhNormal` bounded by the action spec. It reads
  ``(group, "observation")`` and writes ``(group, "action")`` (and ``loc``/``scale``/``action_log_prob``
  beside them); under ``set_exploration_type(ExplorationType.DETERMINISTIC)`` the action is
  ``tanh(loc)`` rescaled to the bounds.
* **Critic**: a centralised MLP (``centralised=True``, ``share_params=True``): every agent's value sees
  the observations of the whole group.
* **Loss**: :class:`ClipPPOLoss` with GAE; the env-level ``done``/``terminated`` are expanded to the
  group level (``DoneTransform`` as the collector's ``postproc``) so that they match the per-agent
  reward. Minibatch epochs over a ``ReplayBuffer(LazyTensorStorage, SamplerWithoutReplacement)``,
  gradient-norm clipping, Adam.

:func:`train_mappo` trains from a config dict (see ``configs/mappo_vmas_*.yaml``), logs per-iteration
scalars with torchrl's :class:`CSVLogger`, evaluates the deterministic policy every ``eval_every``
iterations, ships the best one with :func:`~torchrl_delay.policies.checkpoint.save_policy` and keeps a
training state for ``resume``. :func:`build_actor` is the single constructor of the actor, used by
training and by :func:`~torchrl_delay.policies.checkpoint.load_policy`.

Config keys (defaults in :data:`DEFAULT_CONFIG`): ``task``, ``name``, ``seed``, ``env`` (kwargs of
:func:`~torchrl_delay.envs.make_env`, e.g. ``max_steps``), ``group``, ``num_envs``,
``frames_per_batch``, ``total_frames``, ``num_epochs``, ``minibatch_size``, ``lr``, ``max_grad_norm``,
``gamma``, ``lmbda``, ``clip_epsilon``, ``entropy_coeff``, ``critic_coeff``, ``loss_critic_type``,
``normalize_advantage``, ``reward_scale`` (the losses see ``reward * reward_scale``: keeps value
targets near unit scale for long-horizon tasks such as Walker2d, whose discounted returns are about
300; logged episode rewards stay unscaled), ``lr_anneal`` (linear decay of the learning rate to 0 over
``total_frames``), ``actor``/``critic`` (``num_cells``, ``activation``), ``eval_every``,
``eval_episodes`` (model selection), ``final_eval_episodes`` (the shipped number, on held-out seeds),
``eval_seed``.

Training-only reward changes (the shipped numbers and model selection always use the task's own
reward, through ``env``):

* ``train_env``: env kwargs merged over ``env`` for the training env only, e.g. Walker2d's
  ``healthy_reward`` (gymnasium's weight of the per-step survival reward).
* ``terminal_bonus``: ``{"value": v, "min_reward": r}`` adds ``v`` to the reward of every step that
  *terminates* its episode (the scenario's own end, never the time limit, which every task reports as
  truncated) with a step reward above ``r``. *Decision*, for ``vmas/buzz_wire``: its reward is pure
  distance progress, so hovering 4 cm from the goal is worth as much as reaching it (the 0.01 radius
  that ends the episode) and the policy learned to hover; a wall contact also terminates, with -10,
  hence ``min_reward`` separates the two ends.
"""

from __future__ import annotations

import copy
import csv
import math
import time
from pathlib import Path

import torch
from tensordict.nn import (
    NormalParamExtractor,
    TensorDictModule,
    TensorDictSequential,
    set_composite_lp_aggregate,
)
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
from torchrl.envs import EnvBase, RewardSum, TransformedEnv
from torchrl.envs.transforms import DoneTransform
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import MultiAgentMLP, ProbabilisticActor, TanhNormal
from torchrl.objectives import ClipPPOLoss, ValueEstimators
from torchrl.record.loggers.csv import CSVLogger

from torchrl_delay.envs import make_env, task_layout
from torchrl_delay.experiments.evaluate import episode_returns
from torchrl_delay.policies.checkpoint import group_dims, load_policy, read_meta, save_policy

__all__ = [
    "DEFAULT_CONFIG",
    "MultiGroupPPOLoss",
    "RunningObservationNorm",
    "build_actor",
    "build_critic",
    "compute_advantage",
    "config_groups",
    "evaluate_policy",
    "make_loss_module",
    "merge_config",
    "ppo_update",
    "train_mappo",
    "update_observation_norms",
]

DEFAULT_CONFIG: dict = {
    "task": "vmas/balance",
    "algorithm": "mappo",
    "name": None,  # file stem of the shipped policy; defaults to mappo_<task with / -> _>
    "seed": 0,
    "env": {"max_steps": 100},
    "train_env": {},  # kwargs over `env` for the training env only (training-only reward weights)
    "terminal_bonus": None,  # {"value": v, "min_reward": r}: see the module docstring
    "group": "agents",  # or a list of groups (one actor each, e.g. MaMuJoCo Reacher's agent_0/agent_1)
    "obs_norm": False,  # running observation normalisation inside actor and critic
    "num_envs": 60,
    "frames_per_batch": 6000,
    "total_frames": 600_000,
    "num_epochs": 30,
    "minibatch_size": 400,
    "lr": 3e-4,
    "max_grad_norm": 1.0,
    "gamma": 0.99,
    "lmbda": 0.9,
    "clip_epsilon": 0.2,
    "entropy_coeff": 1e-4,
    "critic_coeff": 1.0,
    "loss_critic_type": "smooth_l1",
    "normalize_advantage": False,
    "reward_scale": 1.0,
    "lr_anneal": False,
    "actor": {"num_cells": [256, 256], "activation": "tanh"},
    "critic": {"num_cells": [256, 256], "activation": "tanh"},
    "eval_every": 5,
    "eval_episodes": 100,
    "final_eval_episodes": 500,
    "eval_seed": 10_000,
    "num_threads": 1,
}

_ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU, "silu": nn.SiLU}


def merge_config(config: dict) -> dict:
    """``DEFAULT_CONFIG`` updated by ``config`` (nested dicts merged one level deep)."""
    out = copy.deepcopy(DEFAULT_CONFIG)
    for k, v in config.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = {**out[k], **v}
        else:
            out[k] = copy.deepcopy(v)
    unknown = sorted(set(out) - set(DEFAULT_CONFIG))
    if unknown:
        raise ValueError(f"Unknown MAPPO config keys {unknown}; known: {sorted(DEFAULT_CONFIG)}.")
    if out["name"] is None:
        out["name"] = "mappo_" + out["task"].replace("/", "_")
    return out


def _keys(group: str) -> dict:
    return {
        "obs": (group, "observation"),
        "action": (group, "action"),
        "reward": (group, "reward"),
        "log_prob": (group, "action_log_prob"),
        "value": (group, "state_value"),
        "done": (group, "done"),
        "terminated": (group, "terminated"),
        "episode_reward": (group, "episode_reward"),
    }


def config_groups(config: dict) -> list[str]:
    """The groups a MAPPO config acts for: ``config["group"]`` as a list."""
    group = config["group"]
    return [group] if isinstance(group, str) else list(group)


class RunningObservationNorm(nn.Module):
    """``(x - mean) / std`` with statistics accumulated by :meth:`update`, clamped to ``±clip``.

    The statistics are buffers, so they travel in the shipped ``state_dict`` and the loaded policy
    normalises exactly as at the end of training. They change only when :meth:`update` is called (once
    per collected batch by :func:`train_mappo`), never in ``forward``: evaluation and the PPO epochs see
    fixed statistics. Updates are in place, so a loss module holding the same buffers sees them.

    Args:
        key: the observation entry whose statistics are kept (used by :func:`update_observation_norms`).
        size: number of features (last dim).

    Example:
        >>> import torch
        >>> norm = RunningObservationNorm(("agents", "observation"), 2)
        >>> norm.update(torch.tensor([[0.0, 10.0], [2.0, 30.0]]))
        >>> norm(torch.tensor([1.0, 20.0]))
        tensor([0., 0.])
    """

    def __init__(self, key, size: int, clip: float = 10.0, eps: float = 1e-4) -> None:
        super().__init__()
        self.key = key
        self.clip, self.eps = float(clip), float(eps)
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))
        self.register_buffer("mean", torch.zeros(size, dtype=torch.float64))
        self.register_buffer("var", torch.ones(size, dtype=torch.float64))

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        """Merge the statistics of ``x`` (any leading dims, features last), Chan et al.'s formula."""
        x = x.reshape(-1, x.shape[-1]).to(torch.float64)
        x = x[torch.isfinite(x).all(-1)]
        n = x.shape[0]
        if n == 0:
            return
        mean, var = x.mean(0), x.var(0, unbiased=False)
        total = self.count + n
        delta = mean - self.mean
        m2 = self.var * self.count + var * n + delta.pow(2) * self.count * n / total
        self.mean.add_(delta * n / total)
        self.var.copy_(m2 / total)
        self.count.fill_(total)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        mean = self.mean.to(x.dtype)
        std = (self.var.to(x.dtype) + self.eps).sqrt()
        return ((x - mean) / std).clamp(-self.clip, self.clip)


def update_observation_norms(module: nn.Module, batch) -> None:
    """Update every :class:`RunningObservationNorm` inside ``module`` (a loss too) from ``batch``.

    A torchrl loss module hides its actor and critic from ``modules()``; their buffers are shared
    with the loss's functional parameters, so updating them in place updates what the loss uses.
    """
    roots = [module]
    for m in module.modules():
        roots += [getattr(m, a) for a in ("actor_network", "critic_network") if hasattr(m, a)]
    seen: set[int] = set()
    for root in roots:
        for m in root.modules():
            if isinstance(m, RunningObservationNorm) and id(m) not in seen:
                seen.add(id(m))
                m.update(batch.get(m.key))


class _JointCritic(nn.Module):
    """A centralised value over several groups: all groups' observations (flattened, each normalised
    when asked) → MLP → one value per agent of the target group."""

    def __init__(self, norms: list[nn.Module], mlp: nn.Module, n_target: int) -> None:
        super().__init__()
        self.norms = nn.ModuleList(norms)
        self.mlp = mlp
        self.n_target = n_target

    def forward(self, *observations: torch.Tensor) -> torch.Tensor:
        flat = [n(o).flatten(-2) for n, o in zip(self.norms, observations)]
        value = self.mlp(torch.cat(flat, -1))
        return value.unflatten(-1, (self.n_target, 1))


def _norm(config: dict, key, size: int) -> nn.Module:
    return RunningObservationNorm(key, size) if config["obs_norm"] else nn.Identity()


def _mlp(cfg: dict, n_in: int, n_out: int, n_agents: int, centralised: bool) -> MultiAgentMLP:
    cells = cfg["num_cells"]
    cells = [cells] if isinstance(cells, int) else list(cells)
    return MultiAgentMLP(
        n_agent_inputs=n_in,
        n_agent_outputs=n_out,
        n_agents=n_agents,
        centralised=centralised,
        share_params=True,
        depth=len(cells),
        num_cells=cells,
        activation_class=_ACTIVATIONS[cfg.get("activation", "tanh")],
    )


def build_actor(config: dict, env: EnvBase) -> TensorDictModule:
    """The MAPPO actor of ``config`` for ``env``: ``(group, "observation")`` → ``(group, "action")``.

    One :class:`ProbabilisticActor` per group; for several groups (``config["group"]`` a list) they
    run one after the other in a :class:`~tensordict.nn.TensorDictSequential`.

    Example:
        >>> from torchrl_delay.envs import make_env, task_layout
        >>> env = make_env("vmas/balance", num_envs=2, seed=0, max_steps=5)
        >>> actor = build_actor({"actor": {"num_cells": [32]}}, env)
        >>> actor(env.reset())["agents", "action"].shape
        torch.Size([2, 3, 2])
    """
    config = merge_config(config)
    actors = [_group_actor(config, env, g) for g in config_groups(config)]
    return actors[0] if len(actors) == 1 else TensorDictSequential(*actors)


def _group_actor(config: dict, env: EnvBase, group: str) -> ProbabilisticActor:
    keys = _keys(group)
    dims = group_dims(env, group)
    net = nn.Sequential(
        _norm(config, keys["obs"], dims["obs_dim"]),
        _mlp(config["actor"], dims["obs_dim"], 2 * dims["action_dim"], dims["n_agents"], False),
        NormalParamExtractor(),
    )
    if not config["obs_norm"]:  # the layout of the checkpoints shipped before obs_norm existed
        net = nn.Sequential(*list(net)[1:])
    module = TensorDictModule(
        net, in_keys=[keys["obs"]], out_keys=[(group, "loc"), (group, "scale")]
    )
    action_spec = env.full_action_spec_unbatched
    space = action_spec[keys["action"]].space
    return ProbabilisticActor(
        module=module,
        spec=action_spec[keys["action"]],
        in_keys=[(group, "loc"), (group, "scale")],
        out_keys=[keys["action"]],
        distribution_class=TanhNormal,
        distribution_kwargs={"low": space.low.clone(), "high": space.high.clone()},
        return_log_prob=True,
        log_prob_key=keys["log_prob"],
    )


def build_critic(config: dict, env: EnvBase, group: str | None = None) -> TensorDictModule:
    """The centralised MAPPO critic of ``group`` → ``(group, "state_value")``.

    One group: a centralised :class:`MultiAgentMLP` over the group's observations. Several groups:
    every group's value sees the observations of *all* groups (flattened and concatenated).
    """
    config = merge_config(config)
    groups = config_groups(config)
    group = groups[0] if group is None else group
    keys = _keys(group)
    dims = group_dims(env, group)
    if len(groups) == 1:
        net = _mlp(config["critic"], dims["obs_dim"], 1, dims["n_agents"], True)
        if config["obs_norm"]:
            net = nn.Sequential(_norm(config, keys["obs"], dims["obs_dim"]), net)
        return TensorDictModule(net, in_keys=[keys["obs"]], out_keys=[keys["value"]])
    all_dims = {g: group_dims(env, g) for g in groups}
    cells = config["critic"]["num_cells"]
    cells = [cells] if isinstance(cells, int) else list(cells)
    layers, n_in = [], sum(d["n_agents"] * d["obs_dim"] for d in all_dims.values())
    act = _ACTIVATIONS[config["critic"].get("activation", "tanh")]
    for width in cells:
        layers += [nn.Linear(n_in, width), act()]
        n_in = width
    layers.append(nn.Linear(n_in, dims["n_agents"]))
    norms = [_norm(config, (g, "observation"), all_dims[g]["obs_dim"]) for g in groups]
    net = _JointCritic(norms, nn.Sequential(*layers), dims["n_agents"])
    return TensorDictModule(
        net, in_keys=[(g, "observation") for g in groups], out_keys=[keys["value"]]
    )


class MultiGroupPPOLoss(nn.Module):
    """One :class:`ClipPPOLoss` per group (its own actor, a critic over all groups), terms summed.

    For tasks whose agents cannot share one group (MaMuJoCo Reacher's agents see 7 and 10 features).
    ``actor_network`` is the joint policy (the groups' actors in sequence), as for a single loss.
    """

    def __init__(self, losses: dict[str, ClipPPOLoss]) -> None:
        super().__init__()
        self.losses = nn.ModuleDict(losses)
        self.actor_network = TensorDictSequential(*[lo.actor_network for lo in losses.values()])

    def forward(self, batch) -> dict[str, torch.Tensor]:
        out: dict[str, torch.Tensor] = {}
        for loss in self.losses.values():
            for k, v in loss(batch).items():
                if k.startswith("loss_"):
                    out[k] = out.get(k, 0.0) + v
        return out


def make_loss_module(config: dict, env: EnvBase) -> ClipPPOLoss | MultiGroupPPOLoss:
    """``ClipPPOLoss`` over a fresh actor (:func:`build_actor`) and critic, with GAE and group keys;
    a :class:`MultiGroupPPOLoss` of one per group for several groups."""
    config = merge_config(config)
    losses = {}
    for group in config_groups(config):
        keys = _keys(group)
        loss = ClipPPOLoss(
            actor_network=_group_actor(config, env, group),
            critic_network=build_critic(config, env, group),
            clip_epsilon=config["clip_epsilon"],
            entropy_coeff=config["entropy_coeff"],
            critic_coeff=config["critic_coeff"],
            loss_critic_type=config["loss_critic_type"],
            normalize_advantage=config["normalize_advantage"],
        )
        loss.set_keys(
            reward=keys["reward"],
            action=keys["action"],
            sample_log_prob=keys["log_prob"],
            value=keys["value"],
            done=keys["done"],
            terminated=keys["terminated"],
        )
        loss.make_value_estimator(ValueEstimators.GAE, gamma=config["gamma"], lmbda=config["lmbda"])
        losses[group] = loss
    return next(iter(losses.values())) if len(losses) == 1 else MultiGroupPPOLoss(losses)


def compute_advantage(loss: ClipPPOLoss | MultiGroupPPOLoss, batch) -> None:
    """GAE advantage and value target of ``batch`` (in place), with the current critic(s)."""
    losses = loss.losses.values() if isinstance(loss, MultiGroupPPOLoss) else [loss]
    with torch.no_grad():
        for lo in losses:
            lo.value_estimator(
                batch,
                params=lo.critic_network_params,
                target_params=lo.target_critic_network_params,
            )


def _as_tuple(key) -> tuple:
    return (key,) if isinstance(key, str) else tuple(key)


def ppo_update(
    loss: ClipPPOLoss | MultiGroupPPOLoss,
    optim: torch.optim.Optimizer,
    batch,
    config: dict,
    rb=None,
) -> dict:
    """One MAPPO update on a collected batch (group-level done keys): GAE, then minibatch epochs.

    Returns the loss terms averaged over the minibatches.
    """
    config = merge_config(config)
    losses = loss.losses.values() if isinstance(loss, MultiGroupPPOLoss) else [loss]
    bonus = config["terminal_bonus"]
    if bonus:
        for lo in losses:
            key = ("next", *_as_tuple(lo.tensor_keys.reward))
            reward = batch.get(key)
            terminated = batch.get(("next", *_as_tuple(lo.tensor_keys.terminated)))
            hit = terminated & (reward > float(bonus["min_reward"]))
            batch.set(key, reward + float(bonus["value"]) * hit)
    scale = float(config["reward_scale"])
    if scale != 1.0:
        for key in {("next", *_as_tuple(lo.tensor_keys.reward)) for lo in losses}:
            batch.set(key, batch.get(key) * scale)
    compute_advantage(loss, batch)
    flat = batch.reshape(-1)
    if rb is None:
        rb = ReplayBuffer(
            storage=LazyTensorStorage(flat.numel()),
            sampler=SamplerWithoutReplacement(),
            batch_size=int(config["minibatch_size"]),
        )
    rb.extend(flat)
    stats = {"loss_objective": 0.0, "loss_critic": 0.0, "loss_entropy": 0.0}
    n_mb = max(1, flat.numel() // int(config["minibatch_size"]))
    n_epochs = int(config["num_epochs"])
    for _ in range(n_epochs):
        for _ in range(n_mb):
            losses = loss(rb.sample())
            total = losses["loss_objective"] + losses["loss_critic"] + losses["loss_entropy"]
            total.backward()
            nn.utils.clip_grad_norm_(loss.parameters(), config["max_grad_norm"])
            optim.step()
            optim.zero_grad()
            for k in stats:
                stats[k] += float(losses[k].detach()) / (n_mb * n_epochs)
    return stats


def evaluate_policy(
    policy,
    task: str,
    num_episodes: int,
    seed: int,
    env_kwargs: dict | None = None,
    deterministic: bool = True,
) -> torch.Tensor:
    """Returns (mean over agents) of ``num_episodes`` episodes, one per env of a batched env: ``[N]``.

    ``policy=None`` is the random policy. The episode length is ``env_kwargs["max_steps"]``. Runs on
    a forked RNG seeded with ``seed``: reproducible, and the caller's RNG stream is left as it was.
    """
    env_kwargs = dict(env_kwargs or {})
    max_steps = int(env_kwargs.get("max_steps", 100))
    mode = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
    # A private RNG stream: the random policy's actions are reproducible, the caller's are untouched.
    with torch.random.fork_rng(devices=[]), set_exploration_type(mode):
        torch.manual_seed(seed)
        env = make_env(task, num_envs=num_episodes, seed=seed, **env_kwargs)
        return episode_returns(env, policy, max_steps, reward_key=task_layout(task))


def _git_commit(cwd: Path) -> tuple[str | None, bool | None]:
    import subprocess

    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=cwd, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = bool(
            subprocess.run(
                ["git", "status", "--porcelain", "--untracked-files=no"],
                cwd=cwd,
                capture_output=True,
                text=True,
                check=True,
            ).stdout.strip()
        )
        return commit, dirty
    except (OSError, subprocess.CalledProcessError):
        return None, None


def _write_curve(history: list[dict], path: Path) -> None:
    fields = sorted({k for row in history for k in row}, key=lambda k: (k != "iteration", k))
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        writer.writerows(history)


def plot_curve(curve_csv: Path, png: Path, title: str = "") -> None:
    """Training curve (mean episode reward per iteration, deterministic evaluations) as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with open(curve_csv) as f:
        rows = list(csv.DictReader(f))
    frames = [float(r["frames"]) for r in rows]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    train = [(x, float(r["train_episode_reward"])) for x, r in zip(frames, rows)]
    train = [(x, y) for x, y in train if not math.isnan(y)]
    if train:
        ax.plot(*zip(*train), label="train (stochastic)", lw=1)
    ev = [(x, float(r["eval_return"])) for x, r in zip(frames, rows) if r.get("eval_return")]
    if ev:
        ax.plot(*zip(*ev), "o-", label="eval (deterministic)", ms=3)
    ax.set_xlabel("frames")
    ax.set_ylabel("mean episode return")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(png, dpi=120)
    plt.close(fig)


def train_mappo(config: dict, out_dir, resume=None, verbose: bool = True) -> dict:
    """Train MAPPO from ``config``; ship the best deterministic policy to ``out_dir/<name>.pt|.json``.

    Args:
        config: hyperparameters (merged over :data:`DEFAULT_CONFIG`).
        out_dir: where the shipped policy, its curve (``<name>_curve.csv``/``.png``), the CSVLogger
            scalars (``<name>_logs/``) and the training state (``<name>_train_state.pt``) go.
        resume: a training state written by an earlier call (``True`` for the default path in
            ``out_dir``); training continues from its iteration, with its optimiser, RNG and
            best-so-far, towards ``total_frames`` of the given ``config``.
        verbose: print one line per iteration.

    Returns:
        a summary dict (paths, frames, wall time, CPU time, best and final evaluation).

    Sets ``torch.set_num_threads(config["num_threads"])`` for the process.
    """
    config = merge_config(config)
    torch.set_num_threads(int(config["num_threads"]))
    with set_composite_lp_aggregate(False):  # per-agent log-probs, as the multi-agent loss expects
        return _train_mappo(config, out_dir, resume, verbose)


def _train_mappo(config: dict, out_dir, resume, verbose: bool) -> dict:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    name = config["name"]
    state_path = out_dir / f"{name}_train_state.pt"
    policy_path = out_dir / f"{name}.pt"
    curve_path = out_dir / f"{name}_curve.csv"
    task, groups = config["task"], config_groups(config)
    keys = _keys(groups[0])  # logging: the first group's (team) reward
    seed = int(config["seed"])
    torch.manual_seed(seed)

    env_kwargs = {**config["env"], **config["train_env"]}
    base_env = make_env(task, num_envs=config["num_envs"], seed=seed, **env_kwargs)
    env = TransformedEnv(
        base_env,
        RewardSum(
            in_keys=[_keys(g)["reward"] for g in groups],
            out_keys=[_keys(g)["episode_reward"] for g in groups],
        ),
    )
    # The losses want done flags beside each group's reward; VMAS has env-level ones only.
    missing = [g for g in groups if (g, "done") not in env.done_keys]
    if missing and len(groups) > 1:
        raise ValueError(f"groups {missing} have no group-level done entries in {task!r}.")
    postproc = (
        DoneTransform(in_keys=["done", "terminated"], reward_key=keys["reward"])
        if missing
        else None
    )
    loss = make_loss_module(config, env)
    actor = loss.actor_network
    optim = torch.optim.Adam(loss.parameters(), lr=config["lr"])

    it, frames, wall, cpu0, history = 0, 0, 0.0, 0.0, []
    best = {"eval_return": -math.inf, "iteration": None, "frames": None}
    if resume:
        rpath = state_path if resume is True else Path(resume)
        state = torch.load(rpath, weights_only=False)  # our own file: optimiser + RNG state
        if state["config"]["task"] != task:
            raise ValueError(f"Cannot resume {task!r} from a {state['config']['task']!r} state.")
        loss.load_state_dict(state["loss"])
        optim.load_state_dict(state["optim"])
        torch.set_rng_state(state["rng"])
        it, frames, wall = state["iteration"], state["frames"], state["wall_time_s"]
        cpu0 = state.get("cpu_time_s", 0.0)
        history, best = state["history"], state["best"]
        base_env.set_seed(seed + 7919 * it)  # fresh env randomness after the break
        if verbose:
            print(f"resumed {rpath} at iteration {it}, {frames} frames, {wall:.0f} s", flush=True)

    fpb = int(config["frames_per_batch"])
    remaining = int(config["total_frames"]) - frames
    if remaining < fpb and verbose:
        print(f"nothing to do: {frames} of {config['total_frames']} frames done", flush=True)
    logger = CSVLogger(exp_name=f"{name}_logs", log_dir=str(out_dir))
    rb = ReplayBuffer(
        storage=LazyTensorStorage(fpb),
        sampler=SamplerWithoutReplacement(),
        batch_size=int(config["minibatch_size"]),
    )
    commit, dirty = _git_commit(Path(__file__).resolve().parent)

    def ship(eval_returns: torch.Tensor) -> None:
        save_policy(
            actor,
            policy_path,
            {
                "task": task,
                "algorithm": "mappo",
                "config": config,
                "group": config["group"],
                "dims": {g: group_dims(env, g) for g in groups},
                "frames": frames,
                "iteration": it,
                "wall_time_s": round(wall, 1),
                "cpu_time_s": round(cpu(), 1),
                "eval_return_mean": float(eval_returns.mean()),
                "eval_return_std": float(eval_returns.std()),
                "eval_episodes": int(eval_returns.numel()),
                "eval_seed": int(config["eval_seed"]),
                "eval_kind": "model selection",
                "eval_max_steps": int(config["env"].get("max_steps", 100)),
                "git_commit": commit,
                "git_dirty": dirty,
            },
        )

    collector = None
    if remaining >= fpb:
        collector = Collector(
            env,
            actor,
            frames_per_batch=fpb,
            total_frames=remaining - remaining % fpb,
            postproc=postproc,
            auto_register_policy_transforms=False,  # a feed-forward policy: no InitTracker needed
        )
    p_start = time.process_time()

    def cpu() -> float:  # CPU seconds of training (this process), across resumes
        return cpu0 + time.process_time() - p_start

    t_last = time.perf_counter()
    for batch in collector or ():
        t_collect = time.perf_counter() - t_last
        t0 = time.perf_counter()
        if config["obs_norm"]:
            update_observation_norms(loss, batch)
        if config["lr_anneal"]:
            for g in optim.param_groups:
                g["lr"] = float(config["lr"]) * max(0.0, 1.0 - frames / int(config["total_frames"]))
        stats = ppo_update(loss, optim, batch, config, rb)
        collector.update_policy_weights_()
        t_train = time.perf_counter() - t0
        it += 1
        frames += batch.numel()
        done = batch["next", keys["done"]]
        ep_rew = batch["next", keys["episode_reward"]][done]
        row = {
            "iteration": it,
            "frames": frames,
            "train_episode_reward": float(ep_rew.mean()) if ep_rew.numel() else float("nan"),
            "train_episodes": int(batch["next", "done"].sum()),
            **stats,
            "time_collect_s": round(t_collect, 2),
            "time_train_s": round(t_train, 2),
        }
        wall += t_collect + t_train
        if it % int(config["eval_every"]) == 0 or frames + fpb > int(config["total_frames"]):
            t0 = time.perf_counter()
            rets = evaluate_policy(
                actor, task, int(config["eval_episodes"]), int(config["eval_seed"]), config["env"]
            )
            row["eval_return"] = float(rets.mean())
            row["eval_return_std"] = float(rets.std())
            wall += time.perf_counter() - t0
            if row["eval_return"] > best["eval_return"]:
                best = {"eval_return": row["eval_return"], "iteration": it, "frames": frames}
                ship(rets)
        row["wall_time_s"] = round(wall, 1)
        row["cpu_time_s"] = round(cpu(), 1)
        history.append(row)
        for k, v in row.items():
            if k != "iteration":
                logger.log_scalar(k, v, step=it)
        torch.save(
            {
                "config": config,
                "loss": loss.state_dict(),
                "optim": optim.state_dict(),
                "rng": torch.get_rng_state(),
                "iteration": it,
                "frames": frames,
                "wall_time_s": wall,
                "cpu_time_s": cpu(),
                "history": history,
                "best": best,
            },
            state_path,
        )
        _write_curve(history, curve_path)
        if verbose:
            ev = f" eval {row['eval_return']:7.2f}" if "eval_return" in row else ""
            print(
                f"it {it:4d} frames {frames:8d} reward {row['train_episode_reward']:7.2f}{ev}"
                f" | loss obj {stats['loss_objective']:+.3f} crit {stats['loss_critic']:.3f}"
                f" | collect {t_collect:.1f}s train {t_train:.1f}s wall {wall:.0f}s cpu {cpu():.0f}s",
                flush=True,
            )
        t_last = time.perf_counter()
    if collector is not None:
        collector.shutdown()

    summary = {"policy": str(policy_path), "curve": str(curve_path), "state": str(state_path)}
    summary.update(frames=frames, iterations=it, wall_time_s=round(wall, 1))
    summary.update(cpu_time_s=round(cpu(), 1), best=best)
    if policy_path.exists():
        # Re-evaluate the selected policy on held-out seeds: the shipped number.
        meta = read_meta(policy_path)
        if meta.get("eval_kind") != "final (held-out seed)":
            policy = load_policy(policy_path)
            final_seed = int(config["eval_seed"]) + 1
            rets = evaluate_policy(
                policy, task, int(config["final_eval_episodes"]), final_seed, config["env"]
            )
            meta.update(
                selection_eval_return_mean=meta["eval_return_mean"],
                selection_eval_episodes=meta["eval_episodes"],
                eval_return_mean=float(rets.mean()),
                eval_return_std=float(rets.std()),
                eval_episodes=int(rets.numel()),
                eval_seed=final_seed,
                eval_kind="final (held-out seed)",
            )
            save_policy(policy, policy_path, meta)
        summary["final_eval"] = {
            k: meta[k] for k in ("eval_return_mean", "eval_return_std", "eval_episodes")
        }
        try:
            plot_curve(curve_path, out_dir / f"{name}_curve.png", title=f"MAPPO {task}")
        except Exception as err:  # plotting is a convenience
            print(f"could not plot the curve: {err}")
        if verbose:
            print(f"summary: {summary}", flush=True)
    return summary
