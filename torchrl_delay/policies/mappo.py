"""MAPPO, in TorchRL's standard multi-agent recipe (pre-trained, delay-free policies).

* **Actor**: one decentralised MLP shared by the agents of the group
  (``MultiAgentMLP(centralised=False, share_params=True)``) → :class:`NormalParamExtractor` →
  :class:`ProbabilisticActor` with a :class:`TanhNormal` bounded by the action spec. It reads
  ``(group, "observation")`` and writes ``(group, "action")`` (and ``loc``/``scale``/``action_log_prob``
  beside them); under ``set_exploration_type(ExplorationType.DETERMINISTIC)`` the action is
  ``tanh(loc)`` rescaled to the bounds. Several groups (MaMuJoCo Reacher's agents see 7 and 10
  features) get one actor each, run in sequence.
* **Critic**: a centralised MLP (``centralised=True``, ``share_params=True``): every agent's value sees
  the observations of the whole group (of all groups, for several).
* **Loss**: :class:`ClipPPOLoss` with GAE; the env-level ``done``/``terminated`` are expanded to the
  group level (``DoneTransform`` as the collector's ``postproc``) so that they match the per-agent
  reward. Minibatch epochs over a ``ReplayBuffer(LazyTensorStorage, SamplerWithoutReplacement)``,
  gradient-norm clipping, Adam.

:class:`MAPPO` is this recipe as an :class:`~torchrl_delay.policies.trainer.Algorithm` of the shared
:class:`~torchrl_delay.policies.trainer.Trainer` (evaluation, model selection, saving, resume,
curves); :func:`train_mappo` runs it from a :class:`MAPPOConfig` (``configs/mappo_*.yaml``).
:func:`build_actor` is the single constructor of the actor, used by training and by
:func:`~torchrl_delay.policies.load_policy`.

Training-only reward changes (the shipped numbers and model selection always use the task's own
reward, through ``env``): ``train_env`` (env kwargs over ``env`` for the training env only, e.g.
Walker2d's ``healthy_reward``), ``terminal_bonus`` (added to the reward of every step that
*terminates* its episode with a step reward above ``min_reward``; the time limit, which every task
reports as truncated, never gets it) and ``reward_scale`` (the losses see ``reward * reward_scale``).

Example:
    >>> import tempfile
    >>> tiny = {"task": "vmas/balance", "env": {"max_steps": 10}, "num_envs": 4,
    ...         "frames_per_batch": 40, "total_frames": 80, "num_epochs": 1, "minibatch_size": 20,
    ...         "eval_every": 1, "eval_episodes": 2, "final_eval_episodes": 2,
    ...         "actor": {"num_cells": [8]}, "critic": {"num_cells": [8]}}
    >>> summary = train_mappo(tiny, tempfile.mkdtemp(), verbose=False)
    >>> summary["frames"], summary["iterations"]
    (80, 2)
"""

from __future__ import annotations

import torch
from tensordict.nn import (
    NormalParamExtractor,
    TensorDictModule,
    TensorDictSequential,
    set_composite_lp_aggregate,
)
from tensordict.utils import unravel_key
from torch import nn
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
from torchrl.envs import EnvBase
from torchrl.envs.transforms import DoneTransform
from torchrl.modules import ProbabilisticActor, TanhNormal
from torchrl.objectives import ClipPPOLoss, ValueEstimators

from torchrl_delay.policies.checkpoint import group_dims, group_keys, register_policy_builder
from torchrl_delay.policies.configs import MAPPOConfig, TerminalBonus
from torchrl_delay.policies.delay_aware import distillation_loss, load_teacher, teacher_targets
from torchrl_delay.policies.networks import ACTIVATIONS, multi_agent_mlp
from torchrl_delay.policies.trainer import Algorithm, as_config

__all__ = [
    "MAPPO",
    "MAPPOConfig",
    "MultiGroupPPOLoss",
    "RunningObservationNorm",
    "TerminalBonus",
    "build_actor",
    "build_critic",
    "compute_advantage",
    "critic_key",
    "make_loss_module",
    "ppo_update",
    "train_mappo",
    "update_observation_norms",
]


def _keys(group: str) -> dict[str, tuple[str, str]]:
    return group_keys(
        group,
        obs="observation",
        action="action",
        reward="reward",
        log_prob="action_log_prob",
        value="state_value",
        done="done",
        terminated="terminated",
    )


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


def _norm(config: MAPPOConfig, key, size: int) -> nn.Module:
    return RunningObservationNorm(key, size) if config.obs_norm else nn.Identity()


def build_actor(config: MAPPOConfig | dict, env: EnvBase) -> TensorDictModule:
    """The MAPPO actor of ``config`` for ``env``: ``(group, "observation")`` → ``(group, "action")``.

    One :class:`ProbabilisticActor` per group; for several groups (``config.group`` a list) they
    run one after the other in a :class:`~tensordict.nn.TensorDictSequential`.

    Example:
        >>> from torchrl_delay.envs import make_env
        >>> env = make_env("vmas/balance", num_envs=2, seed=0, max_steps=5)
        >>> config = {"task": "vmas/balance", "env": {"max_steps": 5}, "actor": {"num_cells": [32]}}
        >>> actor = build_actor(config, env)
        >>> actor(env.reset())["agents", "action"].shape
        torch.Size([2, 3, 2])
    """
    config = as_config(MAPPOConfig, config)
    actors = [_group_actor(config, env, g) for g in config.groups]
    return actors[0] if len(actors) == 1 else TensorDictSequential(*actors)


def _group_actor(config: MAPPOConfig, env: EnvBase, group: str) -> ProbabilisticActor:
    keys = _keys(group)
    dims = group_dims(env, group)
    layers = [
        multi_agent_mlp(config.actor, dims["obs_dim"], 2 * dims["action_dim"], dims["n_agents"]),
        NormalParamExtractor(),
    ]
    if config.obs_norm:  # without normalisation the network is the MLP alone
        layers.insert(0, _norm(config, keys["obs"], dims["obs_dim"]))
    module = TensorDictModule(
        nn.Sequential(*layers), in_keys=[keys["obs"]], out_keys=[(group, "loc"), (group, "scale")]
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


def build_critic(
    config: MAPPOConfig | dict, env: EnvBase, group: str | None = None
) -> TensorDictModule:
    """The centralised MAPPO critic of ``group`` → ``(group, "state_value")``.

    One group: a centralised :class:`MultiAgentMLP` over the group's observations. Several groups:
    every group's value sees the observations of *all* groups (flattened and concatenated).
    """
    config = as_config(MAPPOConfig, config)
    groups = config.groups
    group = groups[0] if group is None else group
    keys = _keys(group)
    dims = group_dims(env, group)
    state = {g: critic_key(config, g) for g in groups}
    size = {g: env.observation_spec[state[g]].shape[-1] for g in groups}
    if len(groups) == 1:
        net = multi_agent_mlp(config.critic, size[group], 1, dims["n_agents"], True)
        if config.obs_norm:
            net = nn.Sequential(_norm(config, state[group], size[group]), net)
        return TensorDictModule(net, in_keys=[state[group]], out_keys=[keys["value"]])
    all_dims = {g: group_dims(env, g) for g in groups}
    layers, n_in = [], sum(all_dims[g]["n_agents"] * size[g] for g in groups)
    for width in config.critic.num_cells:
        layers += [nn.Linear(n_in, width), ACTIVATIONS[config.critic.activation]()]
        n_in = width
    layers.append(nn.Linear(n_in, dims["n_agents"]))
    norms = [_norm(config, state[g], size[g]) for g in groups]
    net = _JointCritic(norms, nn.Sequential(*layers), dims["n_agents"])
    return TensorDictModule(net, in_keys=[state[g] for g in groups], out_keys=[keys["value"]])


def critic_key(config: MAPPOConfig, group: str) -> tuple[str, str]:
    """What the critic reads of ``group``: ``observation``, or the channel's ``true_observation``
    for a delay-trained policy with ``privileged_critic``."""
    delay = config.delay_training
    entry = "true_observation" if delay is not None and delay.privileged_critic else "observation"
    return (group, entry)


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


def make_loss_module(config: MAPPOConfig | dict, env: EnvBase) -> ClipPPOLoss | MultiGroupPPOLoss:
    """``ClipPPOLoss`` over a fresh actor (:func:`build_actor`) and critic, with GAE and group keys;
    a :class:`MultiGroupPPOLoss` of one per group for several groups."""
    config = as_config(MAPPOConfig, config)
    losses = {}
    for group in config.groups:
        keys = _keys(group)
        loss = ClipPPOLoss(
            actor_network=_group_actor(config, env, group),
            critic_network=build_critic(config, env, group),
            clip_epsilon=config.clip_epsilon,
            entropy_coeff=config.entropy_coeff,
            critic_coeff=config.critic_coeff,
            loss_critic_type=config.loss_critic_type,
            normalize_advantage=config.normalize_advantage,
        )
        loss.set_keys(
            reward=keys["reward"],
            action=keys["action"],
            sample_log_prob=keys["log_prob"],
            value=keys["value"],
            done=keys["done"],
            terminated=keys["terminated"],
        )
        loss.make_value_estimator(ValueEstimators.GAE, gamma=config.gamma, lmbda=config.lmbda)
        losses[group] = loss
    return next(iter(losses.values())) if len(losses) == 1 else MultiGroupPPOLoss(losses)


def _group_losses(loss: ClipPPOLoss | MultiGroupPPOLoss) -> list[ClipPPOLoss]:
    return list(loss.losses.values()) if isinstance(loss, MultiGroupPPOLoss) else [loss]


def compute_advantage(loss: ClipPPOLoss | MultiGroupPPOLoss, batch) -> None:
    """GAE advantage and value target of ``batch`` (in place), with the current critic(s)."""
    with torch.no_grad():
        for lo in _group_losses(loss):
            lo.value_estimator(
                batch,
                params=lo.critic_network_params,
                target_params=lo.target_critic_network_params,
            )


def ppo_update(
    loss: ClipPPOLoss | MultiGroupPPOLoss,
    optim: torch.optim.Optimizer,
    batch,
    config: MAPPOConfig | dict,
    rb: ReplayBuffer | None = None,
    extra_loss=None,
) -> dict:
    """One MAPPO update on a collected batch (group-level done keys): GAE, then minibatch epochs.

    The batch's rewards get the config's ``terminal_bonus`` and ``reward_scale`` first (in place).
    ``extra_loss(minibatch)`` (e.g. the distillation term) is added to every step's loss and logged
    as ``loss_extra``. Returns the loss terms averaged over the minibatches.
    """
    config = as_config(MAPPOConfig, config)
    losses = _group_losses(loss)
    bonus = config.terminal_bonus
    rewards = {unravel_key(("next", lo.tensor_keys.reward)) for lo in losses}
    if bonus is not None:
        for lo in losses:
            key = unravel_key(("next", lo.tensor_keys.reward))
            reward = batch.get(key)
            terminated = batch.get(unravel_key(("next", lo.tensor_keys.terminated)))
            hit = terminated & (reward > bonus.min_reward)
            batch.set(key, reward + bonus.value * hit)
    if config.reward_scale != 1.0:
        for key in rewards:
            batch.set(key, batch.get(key) * config.reward_scale)
    compute_advantage(loss, batch)
    flat = batch.reshape(-1)
    if rb is None:
        rb = ReplayBuffer(
            storage=LazyTensorStorage(flat.numel()),
            sampler=SamplerWithoutReplacement(),
            batch_size=config.minibatch_size,
        )
    rb.extend(flat)
    stats = {"loss_objective": 0.0, "loss_critic": 0.0, "loss_entropy": 0.0}
    if extra_loss is not None:
        stats["loss_extra"] = 0.0
    n_mb = max(1, flat.numel() // config.minibatch_size)
    for _ in range(config.num_epochs):
        for _ in range(n_mb):
            sample = rb.sample()
            terms = loss(sample)
            if extra_loss is not None:
                terms["loss_extra"] = extra_loss(sample)
            total = sum(terms[k] for k in stats)
            total.backward()
            nn.utils.clip_grad_norm_(loss.parameters(), config.max_grad_norm)
            optim.step()
            optim.zero_grad()
            for k in stats:
                stats[k] += float(terms[k].detach()) / (n_mb * config.num_epochs)
    return stats


class MAPPO(Algorithm):
    """MAPPO as an :class:`~torchrl_delay.policies.trainer.Algorithm`: collect with the stochastic
    actor, then :func:`ppo_update` on each batch (with observation-norm updates and learning-rate
    annealing when configured)."""

    config_class = MAPPOConfig
    title = "MAPPO"

    @property
    def frames_per_batch(self) -> int:
        return self.config.frames_per_batch

    def train_env_kwargs(self) -> dict:
        return {**self.config.env, **self.config.train_env}

    def context(self):
        """Per-agent log-probs, as the multi-agent loss expects."""
        return set_composite_lp_aggregate(False)

    def setup(self, env: EnvBase) -> None:
        cfg = self.config
        # The losses want done flags beside each group's reward; VMAS has env-level ones only.
        missing = [g for g in cfg.groups if (g, "done") not in env.done_keys]
        if missing and len(cfg.groups) > 1:
            raise ValueError(f"groups {missing} have no group-level done entries in {cfg.task!r}.")
        if missing:
            self.postproc = DoneTransform(
                in_keys=["done", "terminated"], reward_key=(cfg.groups[0], "reward")
            )
        self.loss = make_loss_module(cfg, env)
        self.actor = self.collector_policy = self.loss.actor_network
        self.optim = torch.optim.Adam(self.loss.parameters(), lr=cfg.lr)
        self.rb = ReplayBuffer(
            storage=LazyTensorStorage(cfg.frames_per_batch),
            sampler=SamplerWithoutReplacement(),
            batch_size=cfg.minibatch_size,
        )
        self.teacher, _ = load_teacher(cfg, ("loc",))

    def _distillation(self, sample) -> torch.Tensor:
        """``kd_coeff`` x the squared distance of the student's action means to the teacher's."""
        terms = []
        for lo in _group_losses(self.loss):
            group = lo.tensor_keys.action[0]
            out = lo.actor_network.module[0](sample.select((group, "observation")))
            terms.append(
                distillation_loss(out.get((group, "loc")), sample.get((group, "teacher_loc")))
            )
        return self.config.delay_training.kd_coeff * sum(terms) / len(terms)

    def update(self, batch, frames: int) -> dict[str, float]:
        cfg = self.config
        if cfg.obs_norm:
            update_observation_norms(self.loss, batch)
        if cfg.lr_anneal:
            for g in self.optim.param_groups:
                g["lr"] = cfg.lr * max(0.0, 1.0 - frames / cfg.total_frames)
        extra = None
        if self.teacher is not None:
            for group, loc in teacher_targets(self.teacher, batch, cfg.groups, "loc").items():
                batch.set((group, "teacher_loc"), loc)
            extra = self._distillation
        return ppo_update(self.loss, self.optim, batch, cfg, self.rb, extra)

    def describe(self, row: dict) -> str:
        return f"loss obj {row['loss_objective']:+.3f} crit {row['loss_critic']:.3f}"


def train_mappo(
    config: MAPPOConfig | dict, out_dir=None, resume=None, verbose: bool = True
) -> dict:
    """Train MAPPO from ``config`` with the shared :class:`~torchrl_delay.policies.trainer.Trainer`.

    ``out_dir``, ``resume`` and ``verbose`` and the returned summary are the trainer's.
    """
    return MAPPO(config).train(out_dir, resume, verbose)


register_policy_builder("mappo", build_actor, MAPPOConfig)
