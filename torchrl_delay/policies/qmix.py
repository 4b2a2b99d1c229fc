"""QMIX for the MPE tasks (``simple_spread_v3``, ``simple_tag_v3``), in TorchRL (pre-trained, delay-free).

* **Agent**: one feed-forward Q network shared by the agents of the group
  (``MultiAgentMLP(centralised=False, share_params=True)``), optionally fed a one-hot agent index
  (``agent.agent_id``, as pymarl's ``obs_agent_id``) that is appended *inside* the network, so the
  policy still reads only ``(group, "observation")``. :class:`~torchrl.modules.QValueModule` turns
  ``(group, "action_value")`` into the greedy ``(group, "action")`` in the env's action format
  (categorical indices for ``Categorical`` specs, one-hot for ``OneHot`` specs) plus
  ``(group, "chosen_action_value")``. :func:`build_actor` returns exactly this deterministic, greedy,
  **stateless** module: it is what ships and what :func:`~torchrl_delay.policies.load_policy` rebuilds.
* **Exploration** (collection only): :class:`~torchrl.modules.EGreedyModule` after the actor, per-agent
  epsilon annealed linearly in env frames from ``eps_init`` to ``eps_end`` over ``eps_anneal_frames``
  (a function of the frame count, so a resumed run continues the schedule exactly).
* **Mixer**: :class:`~torchrl.modules.models.multiagent.QMixer` over the group's chosen-action values.
  *Decision on the global state*: the concatenation of the group's observations,
  ``(group, "observation")`` flattened to ``n_agents * obs_dim`` (the mixer reads the observation entry
  directly with ``state_shape=(n_agents, obs_dim)``; no extra ``"state"`` key in the env or the buffer).
  This is pymarl/RDC's MPE state (``get_state`` concatenates the agents' observations); MPE
  observations here are full-state, so it loses nothing.
* **Loss**: :class:`~torchrl.objectives.multiagent.QMixerLoss` with ``delay_value=True`` (target copies
  of agent and mixer) and a TD(λ) target (``value_estimator: td_lambda``, pymarl's ``td_lambda: 0.6``;
  ``td0`` also works). QMixerLoss has no double-DQN option in TorchRL 0.15 (its target is the target
  network's own max), so :class:`DoubleQMixerLoss` (``double_q: true``, the default) subclasses it
  with a double-DQN target. Target updates: :class:`~torchrl.objectives.SoftUpdate` with
  ``target_tau`` or :class:`~torchrl.objectives.HardUpdate` every ``target_update_interval`` gradient
  steps. Adam, gradient-norm clipping.
* *Decisions on stability* (measured on Spread, 32 envs, 8 updates per 32 episodes): pymarl's recipe
  as is (``gamma 0.99``, l2 loss, hard target updates every 50 steps, with or without double Q)
  diverged after 70-90k frames: the mixed Q and the TD loss exploded (loss > 1e3) and the greedy
  policy collapsed onto two or three move actions (return -65 to -76 against -28 for random); the
  far-off states it reaches give large observations, which the mixer's unbounded (linear-in-state)
  hypernetworks amplify. ``gamma 0.95`` (a ~20-step horizon,
  inside the 25-step episode, instead of a ~100-step one that exists only through bootstrapping at
  the time limit), the Huber loss (``smooth_l1``), Polyak target updates (``tau 0.01``) and
  ``lr 3e-4`` were stable over the same frames and improved steadily.
* **Team reward**: *decision*: the mean over the group's agents of ``(group, "reward")``, written at the
  root ``("next", "reward")`` (QMIX learns one global Q). It is the per-step quantity whose episode sum
  :func:`~torchrl_delay.experiments.evaluate.episode_returns` reports, so the training target and the
  reported return agree. pymarl/RDC use the *sum* over agents (``reward_scalarisation: sum``): with
  identical dynamics this is ``n_agents`` times our number (see :func:`rdc_scale`).
* **Replay**: episode batches, as in pymarl. The collector runs ``num_envs`` envs for
  ``frames_per_batch = num_envs * max_steps`` frames, so each row of a batch is one episode of
  ``max_steps`` steps (MPE episodes end by truncation at ``max_steps``; ``terminated`` stays ``False``,
  so the target bootstraps through the time limit). Rows are stored in a
  ``ReplayBuffer(LazyTensorStorage(buffer_episodes))`` and ``batch_episodes`` rows are sampled per
  update, giving ``[batch_episodes, max_steps]`` batches on which TD(λ) runs along time. A row that
  happens to span two episodes is still correct: the done flags cut the λ-returns.

*Decision on the agent*: feed-forward, not recurrent. The shipped policy must be stateless: the delay
filter sits in front of it and the runner calls ``env.rollout(policy)`` with no recurrent-state primer,
and MPE Spread/Tag observations are full state here (positions and velocities of every entity), so a
recurrent agent has nothing to remember that the observation does not hold. The rest of pymarl's
recipe that matters (episode batches, TD(λ), target network, many parallel envs) is kept.

:func:`train_qmix` mirrors :func:`~torchrl_delay.policies.mappo.train_mappo`: config dict (see
``configs/qmix_mpe_*.yaml``), torchrl :class:`~torchrl.record.loggers.csv.CSVLogger`, deterministic
evaluation every ``eval_every`` iterations on ``eval_seed`` (model selection), the best policy shipped
with :func:`~torchrl_delay.policies.checkpoint.save_policy` and re-evaluated at the end on the held-out
seed ``eval_seed + 1`` with ``final_eval_episodes`` episodes, the curve as csv + png, and a training
state (networks, targets, optimiser, RNG, history) for ``resume``. The replay buffer is *not* in the
training state (it would be ~100 MB): a resumed run refills it before updates start again.

Config keys (defaults in :data:`DEFAULT_CONFIG`): ``task``, ``name``, ``seed``, ``env`` (kwargs of
:func:`~torchrl_delay.envs.make_env`), ``group``, ``num_envs``, ``total_frames``, ``buffer_episodes``,
``batch_episodes``, ``updates_per_batch``, ``learning_starts_episodes``, ``lr``, ``max_grad_norm``,
``gamma``, ``value_estimator`` (``td0`` | ``td_lambda``), ``lmbda``, ``loss_function``, ``double_q``,
``reward_scale``, ``shaping`` (``None`` or ``{"block": name, "coeff": c}``: potential-based reward
shaping, see :func:`team_transitions`), ``eps_init``, ``eps_end``, ``eps_anneal_frames``, ``target_update``
(``hard`` | ``soft``), ``target_update_interval``, ``target_tau``, ``agent`` (``num_cells``,
``activation``, ``agent_id``), ``mixer`` (``embed_dim``), ``eval_every``, ``eval_episodes``,
``final_eval_episodes``, ``eval_seed``, ``num_threads``.

Example:
    >>> import torch
    >>> from torchrl_delay.envs import make_env
    >>> env = make_env("mpe/simple_spread_v3", num_envs=2, seed=0, max_steps=5)
    >>> actor = build_actor({"agent": {"num_cells": [16]}}, env)
    >>> td = actor(env.reset())
    >>> td["agent", "action"].shape, td["agent", "action"].dtype
    (torch.Size([2, 3]), torch.int64)
"""

from __future__ import annotations

import copy
import csv
import math
import time
from collections.abc import Callable
from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import Categorical, LazyTensorStorage, OneHot, ReplayBuffer
from torchrl.data.replay_buffers.samplers import RandomSampler
from torchrl.envs import EnvBase, RewardSum, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import EGreedyModule, MultiAgentMLP, QValueModule
from torchrl.modules.models.multiagent import QMixer
from torchrl.objectives import HardUpdate, SoftUpdate, ValueEstimators
from torchrl.objectives.multiagent import QMixerLoss
from torchrl.objectives.utils import _select_action_value, distance_loss
from torchrl.record.loggers.csv import CSVLogger

from torchrl_delay.envs import make_env
from torchrl_delay.experiments.evaluate import episode_returns
from torchrl_delay.policies.checkpoint import group_dims, load_policy, read_meta, save_policy

__all__ = [
    "DEFAULT_CONFIG",
    "AgentQNetwork",
    "DoubleQMixerLoss",
    "build_actor",
    "build_exploration_policy",
    "distance_potential",
    "epsilon_at",
    "evaluate_group_policy",
    "make_loss_module",
    "merge_config",
    "qmix_update",
    "rdc_scale",
    "team_transitions",
    "train_qmix",
]

DEFAULT_CONFIG: dict = {
    "task": "mpe/simple_spread_v3",
    "algorithm": "qmix",
    "name": None,  # file stem of the shipped policy; defaults to qmix_<task with / -> _>
    "seed": 0,
    "env": {"max_steps": 25},
    "group": "agent",
    "num_envs": 32,
    "total_frames": 1_000_000,
    "buffer_episodes": 5000,
    "batch_episodes": 32,
    "updates_per_batch": 8,
    "learning_starts_episodes": 256,
    "lr": 3e-4,
    "max_grad_norm": 10.0,
    "gamma": 0.95,
    "value_estimator": "td_lambda",
    "lmbda": 0.6,
    "loss_function": "smooth_l1",
    "double_q": True,
    "reward_scale": 1.0,
    "shaping": None,  # {"block": "prey_pos", "coeff": 0.1}: potential-based, training only
    "eps_init": 1.0,
    "eps_end": 0.05,
    "eps_anneal_frames": 300_000,
    "target_update": "soft",
    "target_update_interval": 50,  # gradient steps (hard updates); pymarl: 200 episodes
    "target_tau": 0.01,  # soft updates
    "agent": {"num_cells": [128, 128], "activation": "relu", "agent_id": True},
    "mixer": {"embed_dim": 32},
    "eval_every": 10,
    "eval_episodes": 100,
    "final_eval_episodes": 500,
    "eval_seed": 10_000,
    "num_threads": 1,
}

_ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU, "silu": nn.SiLU}
_ESTIMATORS = {"td0": ValueEstimators.TD0, "td_lambda": ValueEstimators.TDLambda}


def merge_config(config: dict) -> dict:
    """``DEFAULT_CONFIG`` updated by ``config`` (nested dicts merged one level deep).

    Example:
        >>> merge_config({"task": "mpe/simple_tag_v3", "group": "adversary"})["name"]
        'qmix_mpe_simple_tag_v3'
    """
    out = copy.deepcopy(DEFAULT_CONFIG)
    for k, v in config.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = {**out[k], **v}
        else:
            out[k] = copy.deepcopy(v)
    unknown = sorted(set(out) - set(DEFAULT_CONFIG))
    if unknown:
        raise ValueError(f"Unknown QMIX config keys {unknown}; known: {sorted(DEFAULT_CONFIG)}.")
    if out["algorithm"] != "qmix":
        raise ValueError(f"A QMIX config has algorithm 'qmix', got {out['algorithm']!r}.")
    if out["value_estimator"] not in _ESTIMATORS:
        raise ValueError(f"value_estimator must be one of {sorted(_ESTIMATORS)}.")
    if out["target_update"] not in ("hard", "soft"):
        raise ValueError("target_update must be 'hard' or 'soft'.")
    if out["name"] is None:
        out["name"] = "qmix_" + out["task"].replace("/", "_")
    return out


def _keys(group: str) -> dict:
    return {
        "obs": (group, "observation"),
        "action": (group, "action"),
        "action_value": (group, "action_value"),
        "chosen": (group, "chosen_action_value"),
        "reward": (group, "reward"),
        "episode_reward": (group, "episode_reward"),
    }


def _action_space(env: EnvBase, group: str) -> str:
    spec = env.full_action_spec_unbatched[group, "action"]
    if isinstance(spec, Categorical):
        return "categorical"
    if isinstance(spec, OneHot):
        return "one_hot"
    raise TypeError(f"QMIX needs discrete actions; ({group!r}, 'action') is {type(spec).__name__}.")


class AgentQNetwork(nn.Module):
    """Per-agent Q values ``[*B, n_agents, n_actions]`` from observations ``[*B, n_agents, obs_dim]``.

    One MLP shared by the agents (``MultiAgentMLP(centralised=False, share_params=True)``); with
    ``agent_id=True`` a one-hot agent index is appended to each agent's observation first (the network
    builds it, so callers pass the plain observation).

    Example:
        >>> net = AgentQNetwork(obs_dim=18, n_actions=5, n_agents=3, num_cells=[16])
        >>> net(torch.zeros(7, 3, 18)).shape
        torch.Size([7, 3, 5])
    """

    def __init__(
        self,
        obs_dim: int,
        n_actions: int,
        n_agents: int,
        num_cells: list[int] | int = (64, 64),
        activation: str = "relu",
        agent_id: bool = True,
    ) -> None:
        super().__init__()
        cells = [num_cells] if isinstance(num_cells, int) else list(num_cells)
        self.n_agents = n_agents
        self.agent_id = bool(agent_id)
        self.mlp = MultiAgentMLP(
            n_agent_inputs=obs_dim + (n_agents if self.agent_id else 0),
            n_agent_outputs=n_actions,
            n_agents=n_agents,
            centralised=False,
            share_params=True,
            depth=len(cells),
            num_cells=cells,
            activation_class=_ACTIVATIONS[activation],
        )

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        if self.agent_id:
            eye = torch.eye(self.n_agents, dtype=obs.dtype, device=obs.device)
            obs = torch.cat([obs, eye.expand(*obs.shape[:-1], self.n_agents)], dim=-1)
        return self.mlp(obs)


def build_actor(config: dict, env: EnvBase) -> TensorDictSequential:
    """The greedy QMIX policy of ``config`` for ``env``: ``(group, "observation")`` → ``(group, "action")``.

    Deterministic (argmax of the agent Q network) and stateless; also writes
    ``(group, "action_value")`` and ``(group, "chosen_action_value")``. The action is in the env's
    format (indices for a ``Categorical`` spec).

    Example:
        >>> from torchrl_delay.envs import make_env
        >>> env = make_env("mpe/simple_spread_v3", num_envs=2, seed=0, max_steps=5)
        >>> actor = build_actor({"agent": {"num_cells": [16]}}, env)
        >>> actor(env.reset())["agent", "action_value"].shape
        torch.Size([2, 3, 5])
    """
    config = merge_config(config)
    group = config["group"]
    keys = _keys(group)
    dims = group_dims(env, group)
    agent = config["agent"]
    net = AgentQNetwork(
        dims["obs_dim"],
        dims["action_dim"],
        dims["n_agents"],
        num_cells=agent["num_cells"],
        activation=agent.get("activation", "relu"),
        agent_id=agent.get("agent_id", True),
    )
    q = TensorDictModule(net, in_keys=[keys["obs"]], out_keys=[keys["action_value"]])
    greedy = QValueModule(
        action_value_key=keys["action_value"],
        out_keys=[keys["action"], keys["action_value"], keys["chosen"]],
        action_space=_action_space(env, group),
    )
    return TensorDictSequential(q, greedy)


def build_exploration_policy(config: dict, env: EnvBase, actor: TensorDictSequential):
    """``actor`` followed by an :class:`~torchrl.modules.EGreedyModule` (per-agent epsilon).

    Returns ``(policy, egreedy)``; set the epsilon with ``egreedy.eps.fill_(epsilon_at(config, f))``.
    Exploration acts only under ``ExplorationType.RANDOM`` (the collector's default).
    """
    config = merge_config(config)
    group = config["group"]
    egreedy = EGreedyModule(
        env.full_action_spec_unbatched[group, "action"],
        eps_init=float(config["eps_init"]),
        eps_end=float(config["eps_end"]),
        annealing_num_steps=max(1, int(config["eps_anneal_frames"])),
        action_key=(group, "action"),
    )
    return TensorDictSequential(actor, egreedy), egreedy


def epsilon_at(config: dict, frames: int) -> float:
    """The exploration epsilon after ``frames`` env frames (linear from ``eps_init`` to ``eps_end``).

    Example:
        >>> epsilon_at({"eps_init": 1.0, "eps_end": 0.05, "eps_anneal_frames": 100}, 50)
        0.525
    """
    e0, e1 = float(config["eps_init"]), float(config["eps_end"])
    frac = min(1.0, frames / max(1, int(config["eps_anneal_frames"])))
    return e0 + frac * (e1 - e0)


class DoubleQMixerLoss(QMixerLoss):
    """:class:`~torchrl.objectives.multiagent.QMixerLoss` with a double-DQN target.

    TorchRL 0.15's QMixerLoss bootstraps with the target network's own ``max`` over actions (plain
    DQN), which overestimates; on MPE Spread that let the mixed Q drift upwards and diverge. Here the
    next action of every agent is the *online* network's argmax and its value is read from the
    *target* agent network, then mixed by the *target* mixer (van Hasselt et al., 2016; pymarl's
    ``double_q``). Everything else (keys, value estimators, prioritised weights) is the parent's.

    Example:
        >>> from torchrl_delay.envs import make_env
        >>> env = make_env("mpe/simple_spread_v3", num_envs=2, seed=0, max_steps=5)
        >>> loss = make_loss_module({"agent": {"num_cells": [16]}, "double_q": True}, env)
        >>> type(loss).__name__
        'DoubleQMixerLoss'
    """

    def _double_q_next_value(self, tensordict: TensorDictBase) -> torch.Tensor:
        keys = self.tensor_keys
        with torch.no_grad():
            nxt = tensordict.get("next").clone(False)
            with self.local_value_network_params.to_module(
                self.local_value_network, preserve_module_state=False
            ):
                self.local_value_network(nxt)
            online_action = nxt.get(keys.action)
            with self.target_local_value_network_params.to_module(
                self.local_value_network, preserve_module_state=False
            ):
                self.local_value_network(nxt)
            chosen = _select_action_value(
                self.action_space, online_action, nxt.get(keys.action_value), keepdim=True
            )
            nxt.set(keys.local_value, chosen)
            with self.target_mixer_network_params.to_module(
                self.mixer_network, preserve_module_state=False
            ):
                self.mixer_network(nxt)
            return nxt.get(keys.global_value)

    def forward(self, tensordict: TensorDictBase):
        keys = self.tensor_keys
        td_copy = tensordict.clone(False)
        with self.local_value_network_params.to_module(
            self.local_value_network, preserve_module_state=False
        ):
            self.local_value_network(td_copy)
        pred = _select_action_value(
            self.action_space,
            tensordict.get(keys.action),
            td_copy.get(keys.action_value),
            keepdim=True,
        )
        td_copy.set(keys.local_value, pred)
        with self.mixer_network_params.to_module(self.mixer_network, preserve_module_state=False):
            self.mixer_network(td_copy)
        pred_val = td_copy.get(keys.global_value).squeeze(-1)
        target = self.value_estimator.value_estimate(
            td_copy, next_value=self._double_q_next_value(tensordict)
        ).squeeze(-1)
        with torch.no_grad():
            priority = (pred_val - target).pow(2).unsqueeze(-1)
        tensordict.set(keys.priority, priority, inplace=True)
        loss = distance_loss(pred_val, target, self.loss_function)
        loss = self._reduce_loss(
            loss, reduction="mean", weights=self._maybe_get_priority_weight(tensordict)
        )
        return TensorDict({"loss": loss}, [])


def make_loss_module(config: dict, env: EnvBase) -> QMixerLoss:
    """``QMixerLoss(delay_value=True)`` over a fresh :func:`build_actor` and a ``QMixer``, group keys.

    The mixer's state is ``(group, "observation")`` (all agents' observations, flattened by the
    mixer); the loss reads the team reward at the root ``("next", "reward")`` and the root
    ``done``/``terminated`` (see :func:`team_transitions`).

    Example:
        >>> from torchrl_delay.envs import make_env
        >>> env = make_env("mpe/simple_spread_v3", num_envs=2, seed=0, max_steps=5)
        >>> loss = make_loss_module({"agent": {"num_cells": [16]}}, env)
        >>> type(loss.local_value_network).__name__
        'TensorDictSequential'
    """
    config = merge_config(config)
    group = config["group"]
    keys = _keys(group)
    dims = group_dims(env, group)
    actor = build_actor(config, env)
    mixer = TensorDictModule(
        QMixer(
            state_shape=(dims["n_agents"], dims["obs_dim"]),
            mixing_embed_dim=int(config["mixer"]["embed_dim"]),
            n_agents=dims["n_agents"],
            device="cpu",
        ),
        in_keys=[keys["chosen"], keys["obs"]],
        out_keys=["chosen_action_value"],
    )
    loss_cls = DoubleQMixerLoss if config["double_q"] else QMixerLoss
    loss = loss_cls(
        actor,
        mixer,
        delay_value=True,
        loss_function=config["loss_function"],
        action_space=_action_space(env, group),
    )
    loss.set_keys(
        local_value=keys["chosen"],
        global_value="chosen_action_value",
        action_value=keys["action_value"],
        action=keys["action"],
        reward="reward",
        done="done",
        terminated="terminated",
    )
    hyper = {"gamma": float(config["gamma"])}
    if config["value_estimator"] == "td_lambda":
        hyper["lmbda"] = float(config["lmbda"])
    loss.make_value_estimator(_ESTIMATORS[config["value_estimator"]], **hyper)
    return loss


def team_transitions(
    batch: TensorDictBase,
    group: str,
    reward_scale: float = 1.0,
    potential: Callable[[torch.Tensor], torch.Tensor] | None = None,
    gamma: float = 1.0,
) -> TensorDictBase:
    """What the replay buffer stores from a collected ``[N, T]`` batch: the loss inputs only.

    ``("next", "reward")`` is the team reward, ``reward_scale`` times the mean over the group's agents
    of ``("next", group, "reward")``; the root ``done``/``terminated`` are the env's. With a
    ``potential`` Φ (group observations ``[..., A, F]`` → ``[..., 1]``) the reward gets the shaping
    term ``γ Φ(s') − Φ(s)`` (``Φ(s') = 0`` where terminated): potential-based shaping (Ng, Harada and
    Russell, 1999) leaves the optimal policies unchanged and only densifies the signal. It is a
    training device: evaluations and shipped returns use the env's reward.

    Example:
        >>> from tensordict import TensorDict
        >>> b = TensorDict({"agent": {"observation": torch.zeros(2, 4, 3, 6),
        ...                           "action": torch.zeros(2, 4, 3, dtype=torch.long)},
        ...     "next": {"agent": {"observation": torch.zeros(2, 4, 3, 6),
        ...                        "reward": torch.arange(3.0).expand(2, 4, 3).unsqueeze(-1)},
        ...              "done": torch.zeros(2, 4, 1, dtype=torch.bool),
        ...              "terminated": torch.zeros(2, 4, 1, dtype=torch.bool)}}, [2, 4])
        >>> team_transitions(b, "agent")["next", "reward"][0, 0]
        tensor([1.])
    """
    keys = _keys(group)
    reward = batch.get(("next", *keys["reward"])).mean(-2) * reward_scale  # [N, T, 1]
    if potential is not None:
        phi = potential(batch.get(keys["obs"]))
        phi_next = potential(batch.get(("next", *keys["obs"])))
        phi_next = torch.where(batch.get(("next", "terminated")), 0.0, phi_next)
        reward = reward + gamma * phi_next - phi
    out = batch.select(
        keys["obs"],
        keys["action"],
        ("next", *keys["obs"]),
        ("next", "done"),
        ("next", "terminated"),
    )
    out.set(("next", "reward"), reward)
    return out


def qmix_update(
    loss: QMixerLoss,
    optim: torch.optim.Optimizer,
    rb: ReplayBuffer,
    num_updates: int,
    max_grad_norm: float,
    target_updater=None,
) -> dict:
    """``num_updates`` gradient steps on episode batches sampled from ``rb``; mean loss and grad norm.

    Each step: ``QMixerLoss`` on a ``[batch_episodes, T]`` sample, Adam step after gradient-norm
    clipping, then ``target_updater.step()`` (hard or soft target update).
    """
    stats = {"loss": 0.0, "grad_norm": 0.0}
    params = list(loss.parameters())
    for _ in range(num_updates):
        out = loss(rb.sample())
        out["loss"].backward()
        gn = nn.utils.clip_grad_norm_(params, max_grad_norm)
        optim.step()
        optim.zero_grad(set_to_none=True)
        if target_updater is not None:
            target_updater.step()
        stats["loss"] += float(out["loss"].detach()) / num_updates
        stats["grad_norm"] += float(gn) / num_updates
    return stats


def evaluate_group_policy(
    policy,
    task: str,
    num_episodes: int,
    seed: int,
    env_kwargs: dict | None = None,
    group: str = "agent",
    deterministic: bool = True,
) -> torch.Tensor:
    """Returns of ``num_episodes`` episodes (one per env of a batched env), mean over ``group``: ``[N]``.

    ``policy=None`` is the random policy (uniform actions from the spec). The return is the sum over
    the episode of the mean over the group's agents of ``(group, "reward")``
    (:func:`~torchrl_delay.experiments.evaluate.episode_returns`). Runs on a forked RNG seeded with
    ``seed``: reproducible, and the caller's RNG stream is left as it was.

    Example:
        >>> evaluate_group_policy(None, "mpe/simple_spread_v3", 2, 0, {"max_steps": 5}).shape
        torch.Size([2])
    """
    env_kwargs = dict(env_kwargs or {})
    max_steps = int(env_kwargs.get("max_steps", 25))
    mode = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
    num_episodes = max(2, int(num_episodes))  # batch [N] for every backend
    with torch.random.fork_rng(devices=[]), set_exploration_type(mode):
        torch.manual_seed(seed)
        env = make_env(task, num_envs=num_episodes, seed=seed, **env_kwargs)
        try:
            return episode_returns(env, policy, max_steps, reward_key=(group, "reward"))
        finally:
            env.close()


def rdc_scale(mean_return: float, n_agents: int) -> float:
    """Our return (mean over agents) in pymarl/RDC's definition (team reward = *sum* over agents).

    pymarl's ``GymmaEnvWrapper`` with ``common_reward: True, reward_scalarisation: "sum"`` sums the
    agents' rewards each step and the episode return sums that over the 25 steps; with the same
    per-agent rewards that is ``n_agents`` times our per-step mean.

    Example:
        >>> rdc_scale(-11.0, 3)
        -33.0
    """
    return float(mean_return) * int(n_agents)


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


def train_qmix(config: dict, out_dir, resume=None, verbose: bool = True) -> dict:
    """Train QMIX from ``config``; ship the best greedy policy to ``out_dir/<name>.pt|.json``.

    Args:
        config: hyperparameters (merged over :data:`DEFAULT_CONFIG`).
        out_dir: where the shipped policy, its curve (``<name>_curve.csv``/``.png``), the CSVLogger
            scalars (``<name>_logs/``) and the training state (``<name>_train_state.pt``) go.
        resume: a training state written by an earlier call (``True`` for the default path in
            ``out_dir``); training continues from its iteration (networks, targets, optimiser, RNG,
            best-so-far, epsilon schedule) towards ``total_frames`` of the given ``config``, with an
            empty replay buffer that is refilled before updates resume.
        verbose: print one line per iteration.

    Returns:
        a summary dict (paths, frames, wall time, CPU time, best and final evaluation).

    Sets ``torch.set_num_threads(config["num_threads"])`` for the process.

    Example:
        >>> import tempfile
        >>> tiny = {"num_envs": 4, "total_frames": 200, "env": {"max_steps": 25},
        ...         "learning_starts_episodes": 4, "batch_episodes": 4, "updates_per_batch": 1,
        ...         "eval_every": 1, "eval_episodes": 4, "final_eval_episodes": 4,
        ...         "agent": {"num_cells": [16]}, "mixer": {"embed_dim": 8}}
        >>> summary = train_qmix(tiny, tempfile.mkdtemp(), verbose=False)
        >>> summary["frames"], summary["final_eval"]["eval_episodes"]
        (200, 4)
    """
    config = merge_config(config)
    torch.set_num_threads(int(config["num_threads"]))
    return _train_qmix(config, out_dir, resume, verbose)


def _train_qmix(config: dict, out_dir, resume, verbose: bool) -> dict:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    name = config["name"]
    state_path = out_dir / f"{name}_train_state.pt"
    policy_path = out_dir / f"{name}.pt"
    curve_path = out_dir / f"{name}_curve.csv"
    task, group = config["task"], config["group"]
    keys = _keys(group)
    seed = int(config["seed"])
    torch.manual_seed(seed)
    max_steps = int(config["env"].get("max_steps", 25))
    num_envs = int(config["num_envs"])
    if num_envs < 2:
        raise ValueError("num_envs must be >= 2 (batched collection).")
    fpb = num_envs * max_steps  # one episode per env per batch

    base_env = make_env(task, num_envs=num_envs, seed=seed, **config["env"])
    env = TransformedEnv(
        base_env, RewardSum(in_keys=[keys["reward"]], out_keys=[keys["episode_reward"]])
    )
    loss = make_loss_module(config, env)
    actor = loss.local_value_network
    policy, egreedy = build_exploration_policy(config, env, actor)
    optim = torch.optim.Adam(loss.parameters(), lr=float(config["lr"]))
    if config["target_update"] == "hard":
        updater = HardUpdate(
            loss, value_network_update_interval=int(config["target_update_interval"])
        )
    else:
        updater = SoftUpdate(loss, tau=float(config["target_tau"]))

    it, frames, updates, wall, cpu0, history = 0, 0, 0, 0.0, 0.0, []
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
        updates = state.get("updates", 0)
        cpu0 = state.get("cpu_time_s", 0.0)
        history, best = state["history"], state["best"]
        base_env.set_seed(seed + 7919 * it)  # fresh env randomness after the break
        if verbose:
            print(f"resumed {rpath} at iteration {it}, {frames} frames, {wall:.0f} s", flush=True)

    remaining = int(config["total_frames"]) - frames
    if remaining < fpb and verbose:
        print(f"nothing to do: {frames} of {config['total_frames']} frames done", flush=True)
    logger = CSVLogger(exp_name=f"{name}_logs", log_dir=str(out_dir))
    rb = ReplayBuffer(
        storage=LazyTensorStorage(int(config["buffer_episodes"])),
        sampler=RandomSampler(),
        batch_size=int(config["batch_episodes"]),
    )
    learning_starts = max(int(config["learning_starts_episodes"]), int(config["batch_episodes"]))
    commit, dirty = _git_commit(Path(__file__).resolve().parent)
    dims = group_dims(env, group)
    shaping = config["shaping"]
    potential = (
        None
        if not shaping
        else distance_potential(task, group, shaping["block"], float(shaping["coeff"]))
    )

    def ship(eval_returns: torch.Tensor) -> None:
        save_policy(
            actor,
            policy_path,
            {
                "task": task,
                "algorithm": "qmix",
                "config": config,
                "group": group,
                "dims": {group: dims},
                "frames": frames,
                "iteration": it,
                "updates": updates,
                "wall_time_s": round(wall, 1),
                "cpu_time_s": round(cpu(), 1),
                "eval_return_mean": float(eval_returns.mean()),
                "eval_return_std": float(eval_returns.std()),
                "eval_episodes": int(eval_returns.numel()),
                "eval_seed": int(config["eval_seed"]),
                "eval_kind": "model selection",
                "eval_max_steps": max_steps,
                "return_definition": (
                    f"sum over the episode of the mean over the {group!r} agents of their reward"
                ),
                "git_commit": commit,
                "git_dirty": dirty,
            },
        )

    collector = None
    if remaining >= fpb:
        collector = Collector(
            env,
            policy,
            frames_per_batch=fpb,
            total_frames=remaining - remaining % fpb,
            auto_register_policy_transforms=False,  # a feed-forward policy: no InitTracker needed
        )
    p_start = time.process_time()

    def cpu() -> float:  # CPU seconds of training (this process), across resumes
        return cpu0 + time.process_time() - p_start

    egreedy.eps.fill_(epsilon_at(config, frames))
    t_last = time.perf_counter()
    for batch in collector or ():
        t_collect = time.perf_counter() - t_last
        t0 = time.perf_counter()
        rb.extend(
            team_transitions(
                batch, group, float(config["reward_scale"]), potential, float(config["gamma"])
            )
        )
        it += 1
        frames += batch.numel()
        stats = {"loss": float("nan"), "grad_norm": float("nan")}
        if len(rb) >= learning_starts:
            n_up = int(config["updates_per_batch"])
            stats = qmix_update(loss, optim, rb, n_up, float(config["max_grad_norm"]), updater)
            updates += n_up
        egreedy.eps.fill_(epsilon_at(config, frames))
        collector.update_policy_weights_()
        t_train = time.perf_counter() - t0
        done = batch["next", "done"].squeeze(-1)
        ep_rew = batch["next", keys["episode_reward"]].mean(-2).squeeze(-1)[done]
        row = {
            "iteration": it,
            "frames": frames,
            "updates": updates,
            "epsilon": round(float(egreedy.eps), 4),
            "train_episode_reward": float(ep_rew.mean()) if ep_rew.numel() else float("nan"),
            "train_episodes": int(done.sum()),
            **stats,
            "time_collect_s": round(t_collect, 2),
            "time_train_s": round(t_train, 2),
        }
        wall += t_collect + t_train
        last = frames + fpb > int(config["total_frames"])
        if it % int(config["eval_every"]) == 0 or last:
            t0 = time.perf_counter()
            rets = evaluate_group_policy(
                actor,
                task,
                int(config["eval_episodes"]),
                int(config["eval_seed"]),
                config["env"],
                group,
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
        if "eval_return" in row or last:  # the state is ~1 MB: write it with the evaluations
            torch.save(
                {
                    "config": config,
                    "loss": loss.state_dict(),
                    "optim": optim.state_dict(),
                    "rng": torch.get_rng_state(),
                    "iteration": it,
                    "frames": frames,
                    "updates": updates,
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
                f"it {it:4d} frames {frames:8d} eps {row['epsilon']:.3f} reward "
                f"{row['train_episode_reward']:7.2f}{ev} | loss {stats['loss']:.3f} "
                f"gn {stats['grad_norm']:.2f} | collect {t_collect:.1f}s train {t_train:.1f}s "
                f"wall {wall:.0f}s cpu {cpu():.0f}s",
                flush=True,
            )
        t_last = time.perf_counter()
    if collector is not None:
        collector.shutdown()

    summary = {"policy": str(policy_path), "curve": str(curve_path), "state": str(state_path)}
    summary.update(frames=frames, iterations=it, updates=updates, wall_time_s=round(wall, 1))
    summary.update(cpu_time_s=round(cpu(), 1), best=best)
    if policy_path.exists():
        # Re-evaluate the selected policy on held-out seeds: the shipped number.
        meta = read_meta(policy_path)
        if meta.get("eval_kind") != "final (held-out seed)":
            shipped = load_policy(policy_path)
            final_seed = int(config["eval_seed"]) + 1
            n_final = int(config["final_eval_episodes"])
            rets = evaluate_group_policy(shipped, task, n_final, final_seed, config["env"], group)
            rand = evaluate_group_policy(None, task, n_final, final_seed, config["env"], group)
            meta.update(
                selection_eval_return_mean=meta["eval_return_mean"],
                selection_eval_episodes=meta["eval_episodes"],
                eval_return_mean=float(rets.mean()),
                eval_return_std=float(rets.std()),
                eval_episodes=int(rets.numel()),
                eval_seed=final_seed,
                eval_kind="final (held-out seed)",
                random_return_mean=float(rand.mean()),
                random_return_std=float(rand.std()),
                eval_return_mean_rdc_scale=rdc_scale(rets.mean(), dims["n_agents"]),
            )
            save_policy(shipped, policy_path, meta)
        summary["final_eval"] = {
            k: meta[k]
            for k in ("eval_return_mean", "eval_return_std", "eval_episodes", "random_return_mean")
        }
        try:
            from torchrl_delay.policies.mappo import plot_curve

            plot_curve(curve_path, out_dir / f"{name}_curve.png", title=f"QMIX {task}")
        except Exception as err:  # plotting is a convenience
            print(f"could not plot the curve: {err}")
        if verbose:
            print(f"summary: {summary}", flush=True)
    return summary


def distance_potential(task: str, group: str, block: str, coeff: float):
    """Φ(s) = −coeff × (mean over the group's agents of the distance to ``block``), a relative
    position block of the task layout (e.g. ``"prey_pos"`` in ``simple_tag``): the potential of
    :func:`team_transitions`.

    Example:
        >>> phi = distance_potential("mpe/simple_tag_v3", "adversary", "prey_pos", 0.1)
        >>> obs = torch.zeros(3, 16); obs[:, 12] = 2.0  # every predator 2 from the prey
        >>> phi(obs)
        tensor([-0.2000])
    """
    from torchrl_delay.envs import task_layout

    layout = task_layout(task)[group]
    names = [b.name for b in layout.blocks]
    if block not in names:
        raise ValueError(f"shaping block {block!r} is not in {task!r} group {group!r}: {names}.")
    features = torch.tensor(layout.blocks[names.index(block)].features)

    def potential(obs: torch.Tensor) -> torch.Tensor:
        rel = obs.index_select(-1, features.to(obs.device))
        return -coeff * rel.norm(dim=-1).mean(-1, keepdim=True)

    return potential
