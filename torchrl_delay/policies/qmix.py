"""QMIX for the MPE tasks (``simple_spread_v3``, ``simple_tag_v3``), in TorchRL (pre-trained, delay-free).

* **Agent**: one feed-forward Q network shared by the agents of the group
  (``MultiAgentMLP(centralised=False, share_params=True)``), optionally fed a one-hot agent index
  (``agent.agent_id``, as pymarl's ``obs_agent_id``) that is appended *inside* the network, so the
  policy still reads only ``(group, "observation")``. :class:`~torchrl.modules.QValueModule` turns
  ``(group, "action_value")`` into the greedy ``(group, "action")`` in the env's action format
  (categorical indices for ``Categorical`` specs, one-hot for ``OneHot`` specs) plus
  ``(group, "chosen_action_value")``. :func:`build_actor` returns exactly this deterministic, greedy,
  **stateless** module (a recurrent agent also reads and writes its state): it is what ships and
  what :func:`~torchrl_delay.policies.load_policy` rebuilds.
* **Exploration** (collection only): :class:`~torchrl.modules.EGreedyModule` after the actor, per-agent
  epsilon annealed linearly in env frames from ``eps_init`` to ``eps_end`` over ``eps_anneal_frames``
  (a function of the frame count, so a resumed run continues the schedule exactly).
* **Mixer**: :class:`~torchrl.modules.models.multiagent.QMixer` over the group's chosen-action values.
  *Decision on the global state*: the concatenation of the group's observations,
  ``(group, "observation")`` flattened to ``n_agents * obs_dim`` (the mixer reads the observation entry
  directly with ``state_shape=(n_agents, obs_dim)``; no extra ``"state"`` key in the env or the buffer).
  This is pymarl/RDC's MPE state (``get_state`` concatenates the agents' observations); MPE
  observations here are full-state, so it loses nothing. ``mixer.hypernet_layers: 2``
  (:class:`HyperQMixer`) gives pymarl's two-layer hypernetworks for the mixing weights instead of
  TorchRL's linear ones: on Spread the linear ones make the recipe below collapse after about 200k
  frames and the two-layer ones do not (``results/policies/qmix_diagnosis.md``).
* **Loss**: :class:`~torchrl.objectives.multiagent.QMixerLoss` with ``delay_value=True`` (target copies
  of agent and mixer) and a TD(λ) target (``value_estimator: td_lambda``, pymarl's ``td_lambda: 0.6``;
  ``td0`` also works). TorchRL's QMixerLoss has no double-DQN option (its target is the target
  network's own max), so :class:`DoubleQMixerLoss` (``double_q: true``, the default) subclasses it
  with a double-DQN target. Target updates: :class:`~torchrl.objectives.SoftUpdate` with
  ``target_tau`` or :class:`~torchrl.objectives.HardUpdate` every ``target_update_interval`` gradient
  steps. Adam, gradient-norm clipping.
* *Decision on stability* (measured on Spread, 32 envs, 8 updates per 32 episodes): pymarl's recipe
  as is (``gamma 0.99``, l2 loss, hard target updates every 50 steps, with or without double Q)
  diverges after 70-90k frames: the mixed Q and the TD loss explode (loss > 1e3) and the greedy
  policy collapses onto two or three move actions (return -65 to -76 against -28 for random); the
  far-off states it reaches give large observations, which the mixer's unbounded (linear-in-state)
  hypernetworks amplify. The defaults are therefore ``gamma 0.95`` (a ~20-step horizon inside the
  25-step episode), the Huber loss (``smooth_l1``), Polyak target updates (``tau 0.01``) and
  ``lr 3e-4``, which are stable over the same frames and improve steadily.
* **Team reward**: *decision*: the mean over the group's agents of ``(group, "reward")``, written at the
  root ``("next", "reward")`` (QMIX learns one global Q). It is the per-step quantity whose episode sum
  :func:`~torchrl_delay.policies.evaluation.evaluate_policy` reports, so the training target and the
  reported return agree. pymarl/RDC use the *sum* over agents (``reward_scalarisation: sum``): with
  identical dynamics this is ``n_agents`` times our number (see :func:`rdc_scale`).
* **Replay**: episode batches, as in pymarl. The collector runs ``num_envs`` envs for
  ``frames_per_batch = num_envs * max_steps`` frames, so each row of a batch is one episode of
  ``max_steps`` steps (MPE episodes end by truncation at ``max_steps``; ``terminated`` stays ``False``,
  so the target bootstraps through the time limit). Rows are stored in a
  ``ReplayBuffer(LazyTensorStorage(buffer_episodes))`` and ``batch_episodes`` rows are sampled per
  update, giving ``[batch_episodes, max_steps]`` batches on which TD(λ) runs along time. A row that
  happens to span two episodes is still correct: the done flags cut the λ-returns.

*Decision on the agent*: feed-forward by default, because MPE Spread/Tag observations are full
state here (positions and velocities of every entity), so a recurrent agent has little to remember
that the observation does not hold, and a stateless policy needs nothing from the env. With
``agent.rnn_hidden_dim > 0`` the agent is pymarl's recurrent one (:class:`RecurrentAgentQNetwork`:
MLP, GRU cell, Q head), unrolled along each episode by :class:`RecurrentQMixerLoss`; its hidden state
travels in the tensordict (``"<group>_rnn_hidden"``, zeroed where ``is_init``), and the actor carries
the transforms that put it there (:class:`~torchrl_delay.policies.inputs.RecurrentState`:
``InitTracker`` and a ``TensorDictPrimer``), which the trainer, the evaluations and the experiment
runner append to every env it acts in.

:class:`QMIX` is this recipe as an :class:`~torchrl_delay.policies.trainer.Algorithm` of the shared
:class:`~torchrl_delay.policies.trainer.Trainer`; :func:`train_qmix` runs it from a
:class:`QMIXConfig` (``configs/qmix_*.yaml``). The replay buffer is *not* in the training state (it
would be ~100 MB): a resumed run refills it before updates start again.

Example:
    >>> import torch
    >>> from torchrl_delay.envs import make_env
    >>> env = make_env("mpe/simple_spread_v3", num_envs=2, seed=0, max_steps=5)
    >>> config = {"task": "mpe/simple_spread_v3", "env": {"max_steps": 5}, "agent": {"num_cells": [16]}}
    >>> td = build_actor(config, env)(env.reset())
    >>> td["agent", "action"].shape, td["agent", "action"].dtype
    (torch.Size([2, 3]), torch.int64)
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.data import Categorical, LazyTensorStorage, OneHot, ReplayBuffer
from torchrl.data.replay_buffers.samplers import RandomSampler
from torchrl.envs import EnvBase
from torchrl.modules import EGreedyModule, QValueModule
from torchrl.modules.models.multiagent import QMixer
from torchrl.objectives import HardUpdate, SoftUpdate, ValueEstimators
from torchrl.objectives.multiagent import QMixerLoss
from torchrl.objectives.utils import _select_action_value, distance_loss

from torchrl_delay.layouts import get_layout
from torchrl_delay.policies.checkpoint import group_dims, group_keys, register_policy_builder
from torchrl_delay.policies.configs import AgentConfig, MixerConfig, QMIXConfig, ShapingConfig
from torchrl_delay.policies.delay_aware import (
    action_distillation_loss,
    distillation_loss,
    load_teacher,
    teacher_targets,
)
from torchrl_delay.policies.inputs import RecurrentState, add_policy_inputs
from torchrl_delay.policies.networks import ACTIVATIONS, multi_agent_mlp
from torchrl_delay.policies.trainer import Algorithm, as_config

__all__ = [
    "QMIX",
    "AgentConfig",
    "AgentQNetwork",
    "DoubleQMixerLoss",
    "HyperQMixer",
    "MixerConfig",
    "QMIXConfig",
    "RecurrentAgentQNetwork",
    "RecurrentQMixerLoss",
    "RewardStandardiser",
    "ShapingConfig",
    "build_actor",
    "build_exploration_policy",
    "distance_potential",
    "epsilon_at",
    "make_loss_module",
    "qmix_update",
    "rdc_scale",
    "state_key",
    "team_transitions",
    "train_qmix",
]

_ESTIMATORS = {"td0": ValueEstimators.TD0, "td_lambda": ValueEstimators.TDLambda}


def _keys(group: str) -> dict[str, tuple[str, str]]:
    names = ("observation", "action", "action_value", "chosen_action_value", "reward")
    keys = group_keys(group, **{n: n for n in names})
    return {**keys, "obs": keys["observation"], "chosen": keys["chosen_action_value"]}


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
        >>> net = AgentQNetwork(obs_dim=18, n_actions=5, n_agents=3, cfg=AgentConfig(num_cells=[16]))
        >>> net(torch.zeros(7, 3, 18)).shape
        torch.Size([7, 3, 5])
    """

    def __init__(self, obs_dim: int, n_actions: int, n_agents: int, cfg: AgentConfig) -> None:
        super().__init__()
        self.n_agents = n_agents
        self.agent_id = bool(cfg.agent_id)
        n_in = obs_dim + (n_agents if self.agent_id else 0)
        self.mlp = multi_agent_mlp(cfg, n_in, n_actions, n_agents)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        if self.agent_id:
            eye = torch.eye(self.n_agents, dtype=obs.dtype, device=obs.device)
            obs = torch.cat([obs, eye.expand(*obs.shape[:-1], self.n_agents)], dim=-1)
        return self.mlp(obs)


class RecurrentAgentQNetwork(nn.Module):
    """pymarl's recurrent agent: MLP encoder, a GRU cell, a linear Q head; shared by the agents.

    Step mode (:meth:`forward`, what the shipped actor runs): ``(obs [*B, A, F], hidden [*B, A, H],
    is_init [*B, 1]) -> (q [*B, A, n], next hidden)``, the state zeroed where ``is_init``. Sequence
    mode (:meth:`unroll`, the loss): a ``[B, T]`` batch of episodes from a zero state, and
    :meth:`next_q` the values of the next observations from the states after each step.

    Example:
        >>> cfg = AgentConfig(num_cells=[16], activation="relu", rnn_hidden_dim=8)
        >>> net = RecurrentAgentQNetwork(obs_dim=6, n_actions=5, n_agents=3, cfg=cfg)
        >>> q, h = net(torch.zeros(4, 3, 6), torch.zeros(4, 3, 8), torch.ones(4, 1, dtype=torch.bool))
        >>> q.shape, h.shape
        (torch.Size([4, 3, 5]), torch.Size([4, 3, 8]))
    """

    def __init__(self, obs_dim: int, n_actions: int, n_agents: int, cfg: AgentConfig) -> None:
        super().__init__()
        self.n_agents = n_agents
        self.agent_id = bool(cfg.agent_id)
        self.hidden = int(cfg.rnn_hidden_dim)
        n_in = obs_dim + (n_agents if self.agent_id else 0)
        layers: list[nn.Module] = []
        for width in cfg.num_cells:
            layers += [nn.Linear(n_in, width), ACTIVATIONS[cfg.activation]()]
            n_in = width
        self.encoder = nn.Sequential(*layers)
        self.rnn = nn.GRUCell(n_in, self.hidden)
        self.head = nn.Linear(self.hidden, n_actions)

    def _cell(self, obs: torch.Tensor, hidden: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if self.agent_id:
            eye = torch.eye(self.n_agents, dtype=obs.dtype, device=obs.device)
            obs = torch.cat([obs, eye.expand(*obs.shape[:-1], self.n_agents)], dim=-1)
        x = self.encoder(obs)
        lead = x.shape[:-1]
        h = self.rnn(x.reshape(-1, x.shape[-1]), hidden.reshape(-1, self.hidden))
        h = h.reshape(*lead, self.hidden)
        return self.head(h), h

    def forward(
        self, obs: torch.Tensor, hidden: torch.Tensor, is_init: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        hidden = torch.where(is_init.unsqueeze(-1), torch.zeros_like(hidden), hidden)
        return self._cell(obs, hidden)

    def unroll(self, obs: torch.Tensor, is_init: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Q values ``[B, T, A, n]`` and the states after each step ``[B, T, A, H]`` of episodes
        ``obs [B, T, A, F]`` (``is_init [B, T, 1]`` restarts the state inside a row)."""
        h = obs.new_zeros(*obs.shape[:-1], self.hidden)[:, 0]
        qs, hs = [], []
        for t in range(obs.shape[1]):
            q, h = self(obs[:, t], h, is_init[:, t])
            qs.append(q)
            hs.append(h)
        return torch.stack(qs, 1), torch.stack(hs, 1)

    def next_q(self, next_obs: torch.Tensor, states: torch.Tensor) -> torch.Tensor:
        """Q values of the next observations ``[B, T, A, F]`` from the states after each step."""
        return self._cell(next_obs, states)[0]


def hidden_key(group: str) -> str:
    """The root key of a recurrent agent's state for ``group`` (``"<group>_rnn_hidden"``)."""
    return f"{group}_rnn_hidden"


def build_actor(config: QMIXConfig | dict, env: EnvBase) -> TensorDictSequential:
    """The greedy QMIX policy of ``config`` for ``env``: ``(group, "observation")`` → ``(group, "action")``.

    Deterministic (argmax of the agent Q network) and stateless for a feed-forward agent (a
    recurrent one carries its state, see the module docstring); also writes ``(group,
    "action_value")`` and ``(group, "chosen_action_value")``. The action is in the env's
    format (indices for a ``Categorical`` spec).

    Example:
        >>> from torchrl_delay.envs import make_env
        >>> env = make_env("mpe/simple_spread_v3", num_envs=2, seed=0, max_steps=5)
        >>> config = {"task": "mpe/simple_spread_v3", "env": {"max_steps": 5}}
        >>> actor = build_actor({**config, "agent": {"num_cells": [16]}}, env)
        >>> actor(env.reset())["agent", "action_value"].shape
        torch.Size([2, 3, 5])
    """
    config = as_config(QMIXConfig, config)
    keys = _keys(config.group)
    dims = group_dims(env, config.group)
    if config.agent.rnn_hidden_dim:
        net = RecurrentAgentQNetwork(
            dims["obs_dim"], dims["action_dim"], dims["n_agents"], config.agent
        )
        hidden = hidden_key(config.group)
        q = TensorDictModule(
            net,
            in_keys=[keys["obs"], hidden, "is_init"],
            out_keys=[keys["action_value"], ("next", hidden)],
        )
    else:
        net = AgentQNetwork(dims["obs_dim"], dims["action_dim"], dims["n_agents"], config.agent)
        q = TensorDictModule(net, in_keys=[keys["obs"]], out_keys=[keys["action_value"]])
    greedy = QValueModule(
        action_value_key=keys["action_value"],
        out_keys=[keys["action"], keys["action_value"], keys["chosen"]],
        action_space=_action_space(env, config.group),
    )
    actor = TensorDictSequential(q, greedy)
    if config.agent.rnn_hidden_dim:
        add_policy_inputs(actor, recurrent_state(config, dims["n_agents"]))
    return actor


def recurrent_state(config: QMIXConfig, n_agents: int) -> RecurrentState:
    """The recurrent agent's state spec (its hidden state and ``is_init`` in the env)."""
    return RecurrentState(hidden_key(config.group), n_agents, config.agent.rnn_hidden_dim)


def build_exploration_policy(config: QMIXConfig | dict, env: EnvBase, actor: TensorDictSequential):
    """``actor`` followed by an :class:`~torchrl.modules.EGreedyModule` (per-agent epsilon).

    Returns ``(policy, egreedy)``; set the epsilon with ``egreedy.eps.fill_(epsilon_at(config, f))``.
    Exploration acts only under ``ExplorationType.RANDOM`` (the collector's default).
    """
    config = as_config(QMIXConfig, config)
    egreedy = EGreedyModule(
        env.full_action_spec_unbatched[config.group, "action"],
        eps_init=config.eps_init,
        eps_end=config.eps_end,
        annealing_num_steps=config.eps_anneal_frames,
        action_key=(config.group, "action"),
    )
    return TensorDictSequential(actor, egreedy), egreedy


def epsilon_at(config: QMIXConfig, frames: int) -> float:
    """The exploration epsilon after ``frames`` env frames (linear from ``eps_init`` to ``eps_end``).

    Example:
        >>> spread = {"task": "mpe/simple_spread_v3", "env": {"max_steps": 25}}
        >>> epsilon_at(as_config(QMIXConfig, {**spread, "eps_anneal_frames": 100}), 50)
        0.525
    """
    frac = min(1.0, frames / config.eps_anneal_frames)
    return config.eps_init + frac * (config.eps_end - config.eps_init)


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
        >>> config = {"task": "mpe/simple_spread_v3", "env": {"max_steps": 5}, "double_q": True}
        >>> loss = make_loss_module({**config, "agent": {"num_cells": [16]}}, env)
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
            return self._target_mixed(nxt, chosen)

    def _target_mixed(self, nxt: TensorDictBase, chosen: torch.Tensor) -> torch.Tensor:
        """The target mixer's value of the next steps ``nxt`` given each agent's ``chosen`` value."""
        nxt.set(self.tensor_keys.local_value, chosen)
        with self.target_mixer_network_params.to_module(
            self.mixer_network, preserve_module_state=False
        ):
            self.mixer_network(nxt)
        return nxt.get(self.tensor_keys.global_value)

    def _td_loss(
        self, tensordict: TensorDictBase, chosen: torch.Tensor, next_value: torch.Tensor
    ) -> TensorDict:
        """Mix the agents' ``chosen`` values, bootstrap the value estimator from ``next_value`` and
        return the (priority-weighted) distance loss; writes the priorities into ``tensordict``."""
        keys = self.tensor_keys
        td_copy = tensordict.clone(False)
        td_copy.set(keys.local_value, chosen)
        with self.mixer_network_params.to_module(self.mixer_network, preserve_module_state=False):
            self.mixer_network(td_copy)
        pred_val = td_copy.get(keys.global_value).squeeze(-1)
        target = self.value_estimator.value_estimate(td_copy, next_value=next_value).squeeze(-1)
        with torch.no_grad():
            priority = (pred_val - target).pow(2).unsqueeze(-1)
        tensordict.set(keys.priority, priority, inplace=True)
        loss = distance_loss(pred_val, target, self.loss_function)
        loss = self._reduce_loss(
            loss, reduction="mean", weights=self._maybe_get_priority_weight(tensordict)
        )
        return TensorDict({"loss": loss}, [])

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
        return self._td_loss(tensordict, pred, self._double_q_next_value(tensordict))


class RecurrentQMixerLoss(DoubleQMixerLoss):
    """The QMIX loss of a :class:`RecurrentAgentQNetwork` agent on ``[B, T]`` episode batches.

    The online and target agents are unrolled along each row from a zero state (``is_init`` restarts
    it where a new episode begins), as pymarl does; the value of step ``t``'s next observation comes
    from the state after step ``t`` (so a row spanning two episodes stays exact). With ``double_q``
    the next action is the online agent's argmax, its value the target agent's; the mixing, the
    TD(λ) target and the loss are :class:`DoubleQMixerLoss`'s.
    """

    def __init__(self, *args, double_q: bool = True, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.double_q = double_q

    def _agent_values(self, tensordict: TensorDictBase, params) -> tuple:
        q_module = self.local_value_network[0]
        obs_key = q_module.in_keys[0]
        with params.to_module(self.local_value_network, preserve_module_state=False):
            q, states = q_module.module.unroll(tensordict.get(obs_key), tensordict.get("is_init"))
            q_next = q_module.module.next_q(tensordict.get(("next", obs_key)), states)
        return q, q_next

    def forward(self, tensordict: TensorDictBase):
        keys = self.tensor_keys
        q, q_next_online = self._agent_values(tensordict, self.local_value_network_params)
        with torch.no_grad():
            _, q_next_target = self._agent_values(
                tensordict, self.target_local_value_network_params
            )
            source = q_next_online if self.double_q else q_next_target
            next_action = source.argmax(-1, keepdim=True)
            next_chosen = q_next_target.gather(-1, next_action)
            next_value = self._target_mixed(tensordict.get("next").clone(False), next_chosen)
        chosen = _select_action_value(
            self.action_space, tensordict.get(keys.action), q, keepdim=True
        )
        return self._td_loss(tensordict, chosen, next_value)


class HyperQMixer(QMixer):
    """:class:`~torchrl.modules.models.multiagent.QMixer` with pymarl's two-layer hypernetworks.

    TorchRL's QMixer computes the mixing weights ``|W1(s)|`` and ``|w2(s)|`` with one linear layer of
    the state; pymarl/epymarl/RDC's QMIX (``hypernet_layers: 2, hypernet_embed: 64``) puts a hidden
    layer of ``hypernet_embed`` units and a ReLU in between. The biases (``b1`` linear, ``V(s)``
    two-layer), the absolute values, the ELU and the mixing itself are the parent's.

    Example:
        >>> mixer = HyperQMixer(state_shape=(3, 18), mixing_embed_dim=8, n_agents=3, hypernet_embed=16)
        >>> mixer(torch.zeros(5, 3, 1), torch.zeros(5, 3, 18)).shape
        torch.Size([5, 1])
    """

    def __init__(self, state_shape, mixing_embed_dim: int, n_agents: int, hypernet_embed: int = 64):
        super().__init__(
            state_shape=state_shape,
            mixing_embed_dim=mixing_embed_dim,
            n_agents=n_agents,
            device="cpu",
        )
        self.hyper_w_1 = nn.Sequential(
            nn.Linear(self.state_dim, hypernet_embed),
            nn.ReLU(),
            nn.Linear(hypernet_embed, self.embed_dim * self.n_agents),
        )
        self.hyper_w_final = nn.Sequential(
            nn.Linear(self.state_dim, hypernet_embed),
            nn.ReLU(),
            nn.Linear(hypernet_embed, self.embed_dim),
        )


class RewardStandardiser(nn.Module):
    """Running mean and variance of the team reward; :meth:`__call__` updates them with a batch and
    returns the batch standardised (pymarl's ``standardise_rewards``: its ``RunningMeanStd``, the
    parallel Welford update from a count of ``1e-4``, applied to each sampled training batch).

    The statistics are buffers of this module; :class:`QMIX` saves them with the resume state.

    Example:
        >>> norm = RewardStandardiser()
        >>> out = norm(torch.tensor([1.0, 3.0]))
        >>> [round(v, 3) for v in out.tolist()], round(float(norm.mean), 3)
        ([-1.0, 1.0], 2.0)
    """

    def __init__(self, eps: float = 1e-4) -> None:
        super().__init__()
        self.register_buffer("mean", torch.zeros((), dtype=torch.float64))
        self.register_buffer("var", torch.ones((), dtype=torch.float64))
        self.register_buffer("count", torch.tensor(eps, dtype=torch.float64))

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        x = x.detach().to(torch.float64).reshape(-1)
        b_mean, b_var, b_count = x.mean(), x.var(unbiased=False), x.numel()
        delta = b_mean - self.mean
        total = self.count + b_count
        m2 = self.var * self.count + b_var * b_count + delta.pow(2) * self.count * b_count / total
        self.mean.copy_(self.mean + delta * b_count / total)
        self.var.copy_(m2 / total)
        self.count.copy_(total)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        self.update(x)
        return ((x - self.mean) / self.var.sqrt()).to(x.dtype)


def make_loss_module(config: QMIXConfig | dict, env: EnvBase) -> QMixerLoss:
    """``QMixerLoss(delay_value=True)`` over a fresh :func:`build_actor` and a ``QMixer``, group keys.

    The mixer's state is ``(group, "observation")`` (all agents' observations, flattened by the
    mixer); the loss reads the team reward at the root ``("next", "reward")`` and the root
    ``done``/``terminated`` (see :func:`team_transitions`).

    Example:
        >>> from torchrl_delay.envs import make_env
        >>> env = make_env("mpe/simple_spread_v3", num_envs=2, seed=0, max_steps=5)
        >>> config = {"task": "mpe/simple_spread_v3", "env": {"max_steps": 5}}
        >>> loss = make_loss_module({**config, "agent": {"num_cells": [16]}}, env)
        >>> type(loss).__name__, type(loss.local_value_network).__name__
        ('DoubleQMixerLoss', 'TensorDictSequential')
    """
    config = as_config(QMIXConfig, config)
    keys = _keys(config.group)
    dims = group_dims(env, config.group)
    actor = build_actor(config, env)
    state = state_key(config)
    shape = (dims["n_agents"], env.observation_spec[state].shape[-1])
    if config.mixer.hypernet_layers == 2:
        net = HyperQMixer(
            shape, config.mixer.embed_dim, dims["n_agents"], config.mixer.hypernet_embed
        )
    else:
        net = QMixer(
            state_shape=shape,
            mixing_embed_dim=config.mixer.embed_dim,
            n_agents=dims["n_agents"],
            device="cpu",
        )
    mixer = TensorDictModule(
        net,
        in_keys=[keys["chosen"], state],
        out_keys=["chosen_action_value"],
    )
    common = {
        "delay_value": True,
        "loss_function": config.loss_function,
        "action_space": _action_space(env, config.group),
    }
    if config.agent.rnn_hidden_dim:
        loss = RecurrentQMixerLoss(actor, mixer, double_q=config.double_q, **common)
    else:
        loss_cls = DoubleQMixerLoss if config.double_q else QMixerLoss
        loss = loss_cls(actor, mixer, **common)
    loss.set_keys(
        local_value=keys["chosen"],
        global_value="chosen_action_value",
        action_value=keys["action_value"],
        action=keys["action"],
        reward="reward",
        done="done",
        terminated="terminated",
    )
    hyper = {"gamma": config.gamma}
    if config.value_estimator == "td_lambda":
        hyper["lmbda"] = config.lmbda
    loss.make_value_estimator(_ESTIMATORS[config.value_estimator], **hyper)
    return loss


def state_key(config: QMIXConfig) -> tuple[str, str]:
    """The mixer's state: ``(group, "observation")``, or the channel's ``(group,
    "true_observation")`` for a delay-trained policy with ``privileged_critic``."""
    delay = config.delay_training
    entry = "true_observation" if delay is not None and delay.privileged_critic else "observation"
    return (config.group, entry)


def team_transitions(
    batch: TensorDictBase,
    group: str,
    reward_scale: float = 1.0,
    potential: Callable[[torch.Tensor], torch.Tensor] | None = None,
    gamma: float = 1.0,
    state: tuple[str, str] | None = None,
    bootstrap_time_limit: bool = True,
) -> TensorDictBase:
    """What the replay buffer stores from a collected ``[N, T]`` batch: the loss inputs only.

    ``("next", "reward")`` is the team reward, ``reward_scale`` times the mean over the group's agents
    of ``("next", group, "reward")``; the root ``done``/``terminated`` are the env's. With a
    ``potential`` Φ (group observations ``[..., A, F]`` → ``[..., 1]``) the reward gets the shaping
    term ``γ Φ(s') − Φ(s)`` (``Φ(s') = 0`` where terminated): potential-based shaping (Ng, Harada and
    Russell, 1999) leaves the optimal policies unchanged and only densifies the signal. It is a
    training device: evaluations and shipped returns use the env's reward. ``state`` (default: the
    observation) is the mixer's state entry, kept with its next value and read by ``potential``.
    With ``bootstrap_time_limit=False`` the stored ``terminated`` is ``done``: the value ends at the
    time limit as at a termination (pymarl/RDC's MPE runner: ``terminated or truncated``).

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
    state = keys["obs"] if state is None else state
    reward = batch.get(("next", *keys["reward"])).mean(-2) * reward_scale  # [N, T, 1]
    if potential is not None:
        phi = potential(batch.get(state))
        phi_next = potential(batch.get(("next", *state)))
        phi_next = torch.where(batch.get(("next", "terminated")), 0.0, phi_next)
        reward = reward + gamma * phi_next - phi
    out = batch.select(
        keys["obs"],
        keys["action"],
        ("next", *keys["obs"]),
        state,
        ("next", *state),
        ("next", "done"),
        ("next", "terminated"),
        *(["is_init"] if "is_init" in batch else []),  # a recurrent agent's restarts
    )
    out.set(("next", "reward"), reward)
    if not bootstrap_time_limit:
        out.set(("next", "terminated"), out.get(("next", "done")).clone())
    return out


def qmix_update(
    loss: QMixerLoss,
    optim: torch.optim.Optimizer,
    rb: ReplayBuffer,
    num_updates: int,
    max_grad_norm: float,
    target_updater=None,
    extra_loss: Callable[[TensorDictBase], torch.Tensor] | None = None,
    reward_norm: RewardStandardiser | None = None,
) -> dict:
    """``num_updates`` gradient steps on episode batches sampled from ``rb``; mean loss and grad norm.

    Each step: ``QMixerLoss`` on a ``[batch_episodes, T]`` sample (plus ``extra_loss(sample)``,
    e.g. the distillation term, logged as ``loss_extra``), Adam step after gradient-norm clipping,
    then ``target_updater.step()`` (hard or soft target update). With ``reward_norm`` the loss sees
    the sample's ``("next", "reward")`` standardised (the statistics updated with it first).
    """
    stats = {"loss": 0.0, "grad_norm": 0.0}
    if extra_loss is not None:
        stats["loss_extra"] = 0.0
    params = list(loss.parameters())
    for _ in range(num_updates):
        sample = rb.sample()
        if reward_norm is not None:
            sample.set(("next", "reward"), reward_norm(sample.get(("next", "reward"))))
        out = loss(sample)
        total = out["loss"]
        if extra_loss is not None:
            extra = extra_loss(sample)
            total = total + extra
            stats["loss_extra"] += float(extra.detach()) / num_updates
        total.backward()
        gn = nn.utils.clip_grad_norm_(params, max_grad_norm)
        optim.step()
        optim.zero_grad(set_to_none=True)
        if target_updater is not None:
            target_updater.step()
        stats["loss"] += float(out["loss"].detach()) / num_updates
        stats["grad_norm"] += float(gn) / num_updates
    return stats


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
    layout = get_layout(task)[group]
    names = [b.name for b in layout.blocks]
    if block not in names:
        raise ValueError(f"shaping block {block!r} is not in {task!r} group {group!r}: {names}.")
    features = torch.tensor(layout.blocks[names.index(block)].features)

    def potential(obs: torch.Tensor) -> torch.Tensor:
        rel = obs.index_select(-1, features.to(obs.device))
        return -coeff * rel.norm(dim=-1).mean(-1, keepdim=True)

    return potential


class QMIX(Algorithm):
    """QMIX as an :class:`~torchrl_delay.policies.trainer.Algorithm`: collect one episode per env
    with epsilon-greedy exploration, store the team transitions, then :func:`qmix_update` once the
    buffer holds ``learning_starts_episodes`` episodes."""

    config_class = QMIXConfig
    title = "QMIX"

    @property
    def frames_per_batch(self) -> int:
        return self.config.num_envs * self.config.max_steps  # one episode per env per batch

    def env_transforms(self) -> list:
        cfg = self.config
        if not cfg.agent.rnn_hidden_dim:
            return []
        n_agents = get_layout(cfg.task)[cfg.group].n_agents
        return recurrent_state(cfg, n_agents).transforms()

    def setup(self, env: EnvBase) -> None:
        cfg = self.config
        self.loss = make_loss_module(cfg, env)
        self.actor = self.loss.local_value_network
        self.collector_policy, self.egreedy = build_exploration_policy(cfg, env, self.actor)
        self.optim = torch.optim.Adam(self.loss.parameters(), lr=cfg.lr)
        if cfg.target_update == "hard":
            self.updater = HardUpdate(
                self.loss, value_network_update_interval=cfg.target_update_interval
            )
        else:
            self.updater = SoftUpdate(self.loss, tau=cfg.target_tau)
        self.rb = ReplayBuffer(
            storage=LazyTensorStorage(cfg.buffer_episodes),
            sampler=RandomSampler(),
            batch_size=cfg.batch_episodes,
        )
        self.potential = (
            None
            if cfg.shaping is None
            else distance_potential(cfg.task, cfg.group, cfg.shaping.block, cfg.shaping.coeff)
        )
        self.n_agents = group_dims(env, cfg.group)["n_agents"]
        self.reward_norm = RewardStandardiser() if cfg.standardise_rewards else None
        self.updates = 0
        self.teacher, self.teacher_target = load_teacher(cfg, ("action_value", "action"))

    def _distillation(self, sample: TensorDictBase) -> torch.Tensor:
        """``kd_coeff`` x the squared distance of the student's Q values to the teacher's, or the
        cross-entropy of the teacher's actions under the student's softmax Q."""
        group = self.config.group
        q = self._student_q(sample)
        teacher = sample.get((group, f"teacher_{self.teacher_target}"))
        if self.teacher_target == "action":
            kd = action_distillation_loss(q, teacher)
        else:
            kd = distillation_loss(q, teacher)
        return self.config.delay_training.kd_coeff * kd

    def _student_q(self, sample: TensorDictBase) -> torch.Tensor:
        group = self.config.group
        module = self.actor[0]
        if self.config.agent.rnn_hidden_dim:
            return module.module.unroll(sample.get((group, "observation")), sample.get("is_init"))[
                0
            ]
        return module(sample.select((group, "observation"))).get((group, "action_value"))

    def begin(self, frames: int) -> None:
        self.egreedy.eps.fill_(epsilon_at(self.config, frames))

    def update(self, batch, frames: int) -> dict[str, float]:
        cfg = self.config
        transitions = team_transitions(
            batch,
            cfg.group,
            cfg.reward_scale,
            self.potential,
            cfg.gamma,
            state_key(cfg),
            cfg.bootstrap_time_limit,
        )
        if self.teacher is not None:
            target = self.teacher_target
            out = teacher_targets(self.teacher, batch, [cfg.group], target)[cfg.group]
            transitions.set((cfg.group, f"teacher_{target}"), out)
        self.rb.extend(transitions)
        stats = {"loss": float("nan"), "grad_norm": float("nan")}
        if len(self.rb) >= max(cfg.learning_starts_episodes, cfg.batch_episodes):
            n = cfg.updates_per_batch
            extra = self._distillation if self.teacher is not None else None
            stats = qmix_update(
                self.loss,
                self.optim,
                self.rb,
                n,
                cfg.max_grad_norm,
                self.updater,
                extra,
                self.reward_norm,
            )
            self.updates += n
        self.egreedy.eps.fill_(epsilon_at(cfg, frames + batch.numel()))
        return {"updates": self.updates, "epsilon": round(float(self.egreedy.eps), 4), **stats}

    def state_dict(self) -> dict:
        state = {**super().state_dict(), "updates": self.updates}
        if self.reward_norm is not None:
            state["reward_norm"] = self.reward_norm.state_dict()
        return state

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        self.updates = state["updates"]
        if self.reward_norm is not None and "reward_norm" in state:
            self.reward_norm.load_state_dict(state["reward_norm"])

    def checkpoint_meta(self) -> dict:
        return {"updates": self.updates}

    def final_meta(self, final: dict) -> dict:
        return {"eval_return_mean_rdc_scale": rdc_scale(final["eval_return_mean"], self.n_agents)}

    def describe(self, row: dict) -> str:
        return f"eps {row['epsilon']:.3f} loss {row['loss']:.3f} gn {row['grad_norm']:.2f}"


def train_qmix(config: QMIXConfig | dict, out_dir=None, resume=None, verbose: bool = True) -> dict:
    """Train QMIX from ``config`` with the shared :class:`~torchrl_delay.policies.trainer.Trainer`.

    ``out_dir``, ``resume`` (a resumed run refills the replay buffer before updating again) and
    ``verbose`` and the returned summary are the trainer's.

    Example:
        >>> import tempfile
        >>> tiny = {"task": "mpe/simple_spread_v3", "num_envs": 4, "total_frames": 200,
        ...         "env": {"max_steps": 25}, "learning_starts_episodes": 4, "batch_episodes": 4,
        ...         "updates_per_batch": 1, "eval_every": 1, "eval_episodes": 4,
        ...         "final_eval_episodes": 4, "agent": {"num_cells": [16]}, "mixer": {"embed_dim": 8}}
        >>> summary = train_qmix(tiny, tempfile.mkdtemp(), verbose=False)
        >>> summary["frames"], summary["final_eval"]["eval_episodes"]
        (200, 4)
    """
    return QMIX(config).train(out_dir, resume=resume, verbose=verbose)


register_policy_builder("qmix", build_actor, QMIXConfig)
