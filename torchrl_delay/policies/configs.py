"""The policy configs: the typed configs of every trainer and of the scripted policies.

:class:`PolicyConfig` (what every shipped policy's config holds) and :class:`TrainConfig` (the
fields of the shared :class:`~torchrl_delay.policies.trainer.Trainer`), the algorithms' configs
:class:`MAPPOConfig` and :class:`QMIXConfig` with their parts (:class:`MLPConfig`,
:class:`AgentConfig`, :class:`MixerConfig`, :class:`ShapingConfig`, :class:`TerminalBonus`),
:class:`DelayTrainingConfig` (training under delay, :mod:`~torchrl_delay.policies.delay_aware`) and
:class:`ChaseConfig` (the scripted Tag predators), and the range checks they share (:func:`require`,
:func:`require_range`). ``configs/*.yaml`` mirror them field for field; each is also importable
from the module that uses it (``torchrl_delay.policies.mappo.MAPPOConfig``) and from
:mod:`torchrl_delay.policies`.

*Decision*: the configs live apart from the trainers, in a module that imports neither torch nor
torchrl, because ``torchrl-delay-train-policy --help`` builds its text from them and answers in
well under a second that way, while the trainers need torchrl, whose import takes seconds.

Example:
    >>> cfg = MAPPOConfig(task="vmas/balance", env={"max_steps": 100}, group="agents")
    >>> cfg.name, cfg.actor.activation
    ('mappo_vmas_balance', 'tanh')
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Literal, TypeVar

from torchrl_delay.config import load_config, option
from torchrl_delay.envs.factory import TASKS

__all__ = [
    "DEFAULT_OUT",
    "AgentConfig",
    "ChaseConfig",
    "DelayTrainingConfig",
    "MAPPOConfig",
    "MLPConfig",
    "MixerConfig",
    "PolicyConfig",
    "QMIXConfig",
    "ShapingConfig",
    "TerminalBonus",
    "TrainConfig",
    "as_config",
    "require",
    "require_range",
]


#: where training writes unless told otherwise
DEFAULT_OUT = Path("outputs/policies")

C = TypeVar("C")


def require(condition: bool, message: str) -> None:
    """Raise ``ValueError(message)`` unless ``condition``: the range checks of the configs.

    Example:
        >>> require(0.5 > 0, "lr must be > 0")
        >>> require(float("nan") > 0, "lr must be > 0, got nan")
        Traceback (most recent call last):
        ...
        ValueError: lr must be > 0, got nan
    """
    if not condition:
        raise ValueError(message)


def require_range(
    config, names: tuple[str, ...], low: float, high: float = math.inf, *, open_low: bool = False
) -> None:
    """Check that each field ``names`` of ``config`` lies in ``[low, high]`` (``(low, high]``).

    Example:
        >>> from types import SimpleNamespace
        >>> require_range(SimpleNamespace(lr=0.0), ("lr",), 0.0, open_low=True)
        Traceback (most recent call last):
        ...
        ValueError: lr must be > 0.0, got 0.0
    """
    for name in names:
        value = getattr(config, name)
        above = value > low if open_low else value >= low
        if math.isinf(high):
            bound = f"{'>' if open_low else '>='} {low}"
        else:
            bound = f"in {'(' if open_low else '['}{low}, {high}]"
        require(above and value <= high, f"{name} must be {bound}, got {value!r}")


def as_config(cls: type[C], config: C | Mapping) -> C:
    """``config`` as a ``cls`` instance: a mapping is read with :func:`~torchrl_delay.config.load_config`."""
    return config if isinstance(config, cls) else load_config(cls, config)


@dataclass
class PolicyConfig:
    """The fields of every shipped policy's config: what it acts on and how it is evaluated."""

    ALGORITHM: ClassVar[str] = ""

    task: str = option(help="the task the policy acts in, one of torchrl_delay.envs.TASKS")
    algorithm: str | None = option(
        None,
        help="the algorithm, 'mappo', 'qmix' or 'chase' (picks the trainer); null means the one "
        "of this config class",
    )
    name: str | None = option(
        None, help="file stem of the shipped policy; null means <algorithm>_<task, / as _>"
    )
    env: dict[str, Any] = option(
        default_factory=dict,
        help="keyword arguments of torchrl_delay.envs.make_env for training and every evaluation; "
        "max_steps (the episode length) is required",
    )
    group: str | list[str] | None = option(
        None,
        help="the agent group(s) the policy acts for; null means every group of the task layout",
    )
    final_eval_episodes: int = option(
        500, help="episodes of the shipped (final, held-out) evaluation on seed eval_seed + 1"
    )
    eval_seed: int = option(
        10_000,
        help="seed of the model-selection evaluations; the final evaluation uses eval_seed + 1",
    )

    def __post_init__(self) -> None:
        require(self.task in TASKS, f"task must be one of {sorted(TASKS)}, got {self.task!r}")
        if self.algorithm is None:
            self.algorithm = self.ALGORITHM
        require(
            self.algorithm == self.ALGORITHM,
            f"a {type(self).__name__} has algorithm {self.ALGORITHM!r}, got {self.algorithm!r}",
        )
        if self.name is None:
            self.name = f"{self.algorithm}_{self.task.replace('/', '_')}"
        max_steps = self.env.get("max_steps")
        require(
            isinstance(max_steps, int) and not isinstance(max_steps, bool) and max_steps >= 1,
            f"env.max_steps (the episode length) must be an integer >= 1, got {max_steps!r}; "
            "set it, e.g. env: {max_steps: 100}",
        )
        if self.group is None:
            from torchrl_delay.layouts import get_layout  # the layouts import torchrl

            self.group = [g.group for g in get_layout(self.task).groups]
            if len(self.group) == 1:
                self.group = self.group[0]
        require_range(self, ("final_eval_episodes",), 2)

    @property
    def groups(self) -> list[str]:
        """``group`` as a list."""
        return [self.group] if isinstance(self.group, str) else list(self.group)

    @property
    def max_steps(self) -> int:
        """The episode length, ``env["max_steps"]``."""
        return int(self.env["max_steps"])


@dataclass
class DelayTrainingConfig:
    """How a policy is trained under delay (DR, DR + H, DR + H + KD); see the module docstring."""

    delay: list[int] = option(
        default_factory=lambda: [0, 12],
        help="[low, high]: the training channel's per-packet delay, uniform on low..high steps",
    )
    draws: Literal["uniform", "rdc"] = option(
        "uniform",
        help="how the delay is drawn on [low, high]: uniform (each packet its own delay, "
        "torchrl_delay.channel.UniformDelay) or rdc (RDC's draws: a receiver-side age per receiver "
        "and block each step, growing by at most 1, RDCUniformDelay; RDC trains on rdc [3, 9])",
    )
    history: int = option(
        1, help="delayed observations the policy reads (1: the current delayed view only)"
    )
    ages: bool = option(False, help="the policy also reads every block's age (steps / delay[1])")
    teacher: str | None = option(
        None,
        help="a delay-free policy checkpoint distilled from (on the true observation); null: none",
    )
    kd_coeff: float = option(1.0, help="weight of the distillation loss, > 0")
    privileged_critic: bool = option(
        True, help="the MAPPO critic / QMIX mixer read the true (undelayed) observations"
    )

    def __post_init__(self) -> None:
        ok = (
            isinstance(self.delay, list | tuple)
            and len(self.delay) == 2
            and all(isinstance(d, int) and not isinstance(d, bool) for d in self.delay)
            and 0 <= self.delay[0] <= self.delay[1]
        )
        if not ok:
            raise ValueError(
                f"delay_training.delay must be [low, high] with integers 0 <= low <= high, got "
                f"{self.delay!r}; e.g. delay: [0, 12]"
            )
        self.delay = [int(d) for d in self.delay]
        if not (isinstance(self.history, int) and self.history >= 1):
            raise ValueError(
                f"delay_training.history must be an integer >= 1, got {self.history!r}"
            )
        if not self.kd_coeff > 0:
            raise ValueError(f"delay_training.kd_coeff must be > 0, got {self.kd_coeff!r}")

    @property
    def has_inputs(self) -> bool:
        """Whether the policy's input differs from the delayed observation (history or ages)."""
        return self.history > 1 or self.ages


@dataclass
class TrainConfig(PolicyConfig):
    """The fields of the shared training loop (:class:`Trainer`); each algorithm adds its own."""

    seed: int = option(0, help="seed of the networks, the training env and the collection")
    num_envs: int = option(32, help="batched training envs the collector steps together")
    total_frames: int = option(
        1_000_000, help="env frames (steps x envs) of the run, resumed runs included"
    )
    eval_every: int = option(5, help="iterations between deterministic model-selection evaluations")
    eval_episodes: int = option(
        100, help="episodes of each model-selection evaluation (seed eval_seed)"
    )
    curve_episodes: int = option(
        0,
        help="episodes of a larger deterministic evaluation for the curve alone at every "
        "model-selection evaluation (seed eval_seed + 2; curve_return in the curve, not used for "
        "selection); 0: none",
    )
    averaged_policy_decay: float = option(
        0.0,
        help="decay per iteration of an exponential moving average of the actor's weights; > 0: "
        "every evaluation, the model selection and the shipped policy use the averaged weights "
        "(collection and learning the online ones); 0: the online weights",
    )
    num_threads: int = option(1, help="torch CPU threads of the training process")
    delay_training: DelayTrainingConfig | None = option(
        None,
        help="train under delay (DR, + history/ages, + distillation; "
        "torchrl_delay.policies.delay_aware); null: the delay-free policy",
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        require_range(self, ("num_envs", "eval_episodes"), 2)
        require_range(self, ("total_frames", "eval_every", "num_threads"), 1)
        require(
            0.0 <= self.averaged_policy_decay < 1.0,
            "averaged_policy_decay must be in [0, 1) (0: no averaging; e.g. 0.99 averages over "
            f"about 100 iterations), got {self.averaged_policy_decay!r}",
        )
        require(
            self.curve_episodes == 0 or self.curve_episodes >= 2,
            f"curve_episodes must be 0 (no curve evaluation) or >= 2, got {self.curve_episodes!r}",
        )


@dataclass
class MLPConfig:
    """An MLP: hidden layer widths and activation."""

    num_cells: list[int] = option(
        default_factory=lambda: [256, 256], help="widths of the hidden layers, input to output"
    )
    activation: Literal["tanh", "relu", "elu", "silu"] = option(
        "tanh", help="activation after every hidden layer"
    )

    def __post_init__(self) -> None:
        require(
            len(self.num_cells) >= 1 and all(w >= 1 for w in self.num_cells),
            f"num_cells must list at least one width >= 1, got {self.num_cells}",
        )


@dataclass
class TerminalBonus:
    """A training-only reward for the steps that end an episode by the scenario's own rule."""

    value: float = option(help="added to the reward of a terminating step (negative: a penalty)")
    min_reward: float = option(
        help="only terminating steps whose reward is above this get the bonus (e.g. -5 tells "
        "buzz_wire's goal, reward about 0, from a wall contact, reward -10)"
    )


@dataclass
class MAPPOConfig(TrainConfig):
    """MAPPO hyperparameters (``configs/mappo_*.yaml`` mirror it field for field)."""

    ALGORITHM = "mappo"

    frames_per_batch: int = option(6000, help="env frames collected per iteration (all envs)")
    num_epochs: int = option(30, help="passes over each collected batch")
    minibatch_size: int = option(400, help="frames per gradient step")
    lr: float = option(3e-4, help="Adam learning rate of actor and critic")
    lr_anneal: bool = option(False, help="decay the learning rate linearly to 0 over total_frames")
    max_grad_norm: float = option(1.0, help="gradient-norm clipping threshold")
    gamma: float = option(0.99, help="discount factor, in (0, 1]")
    lmbda: float = option(0.9, help="GAE lambda, in [0, 1]")
    clip_epsilon: float = option(0.2, help="PPO ratio clipping, > 0")
    entropy_coeff: float = option(1e-4, help="weight of the entropy bonus, >= 0")
    critic_coeff: float = option(1.0, help="weight of the critic loss, >= 0")
    loss_critic_type: Literal["l1", "l2", "smooth_l1"] = option(
        "smooth_l1", help="distance between value and value target"
    )
    normalize_advantage: bool = option(False, help="standardise the advantages of each minibatch")
    reward_scale: float = option(
        1.0,
        help="the losses see reward x reward_scale (value targets near unit scale for long "
        "episodes); logged and evaluated returns stay unscaled",
    )
    obs_norm: bool = option(
        False,
        help="running observation normalisation inside actor and critic (its statistics ship "
        "in the checkpoint)",
    )
    train_env: dict[str, Any] = option(
        default_factory=dict,
        help="env kwargs over env for the training env only (training-only reward weights)",
    )
    terminal_bonus: TerminalBonus | None = option(
        None, help="training-only reward of the steps that terminate an episode; null: none"
    )
    actor: MLPConfig = option(default_factory=MLPConfig, help="the actor's MLP")
    critic: MLPConfig = option(default_factory=MLPConfig, help="the critic's MLP")

    def __post_init__(self) -> None:
        super().__post_init__()
        require_range(self, ("frames_per_batch", "num_epochs"), 1)
        require_range(self, ("minibatch_size",), 1, self.frames_per_batch)  # <= frames_per_batch
        require_range(
            self, ("lr", "max_grad_norm", "clip_epsilon", "reward_scale"), 0, open_low=True
        )
        require_range(self, ("entropy_coeff", "critic_coeff"), 0)
        require_range(self, ("gamma",), 0, 1, open_low=True)
        require_range(self, ("lmbda",), 0, 1)


@dataclass
class AgentConfig(MLPConfig):
    """The agent Q network: an MLP, optionally fed a one-hot agent index."""

    agent_id: bool = option(True, help="append a one-hot agent index to each agent's observation")
    rnn_hidden_dim: int = option(
        0,
        help="0: a feed-forward agent; > 0: a recurrent agent (the MLP, then a GRU cell of this "
        "width, then a linear Q head: pymarl's RNN agent with num_cells [64], rnn_hidden_dim 64)",
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        require(self.rnn_hidden_dim >= 0, f"rnn_hidden_dim must be >= 0, got {self.rnn_hidden_dim}")


@dataclass
class MixerConfig:
    """The QMixer's hypernetworks."""

    embed_dim: int = option(32, help="width of the mixing layer")
    hypernet_layers: int = option(
        1,
        help="layers of the hypernetworks of the mixing weights: 1 (linear in the state, TorchRL's "
        "QMixer) or 2 (hypernet_embed hidden units and a ReLU, pymarl's hypernet_layers 2)",
    )
    hypernet_embed: int = option(64, help="hidden width of 2-layer hypernetworks (pymarl's 64)")

    def __post_init__(self) -> None:
        require(self.embed_dim >= 1, f"embed_dim must be >= 1, got {self.embed_dim}")
        require(
            self.hypernet_layers in (1, 2), f"hypernet_layers is 1 or 2, got {self.hypernet_layers}"
        )
        require(self.hypernet_embed >= 1, f"hypernet_embed must be >= 1, got {self.hypernet_embed}")


@dataclass
class ShapingConfig:
    """Potential-based reward shaping towards a relative-position block (training only)."""

    block: str = option(help="a relative-position block of the task layout, e.g. prey_pos")
    coeff: float = option(help="the potential is -coeff x the mean distance to the block")


@dataclass
class QMIXConfig(TrainConfig):
    """QMIX hyperparameters (``configs/qmix_*.yaml`` mirror it field for field)."""

    ALGORITHM = "qmix"

    buffer_episodes: int = option(5000, help="replay capacity in episodes (pymarl buffer_size)")
    batch_episodes: int = option(32, help="episodes per gradient step (pymarl batch_size)")
    updates_per_batch: int = option(
        8, help="gradient steps per collected batch of num_envs episodes"
    )
    learning_starts_episodes: int = option(
        256, help="episodes in the buffer before the first update"
    )
    lr: float = option(3e-4, help="Adam learning rate")
    max_grad_norm: float = option(10.0, help="gradient-norm clipping threshold")
    gamma: float = option(0.95, help="discount factor, in (0, 1]")
    bootstrap_time_limit: bool = option(
        True,
        help="the TD target bootstraps through the episode's time limit (true) or the time limit "
        "ends the value like a termination (false: pymarl/RDC's MPE runner, terminated = "
        "terminated or truncated)",
    )
    value_estimator: Literal["td0", "td_lambda"] = option(
        "td_lambda", help="the TD target: one-step or TD(lambda) along each episode"
    )
    lmbda: float = option(0.6, help="TD(lambda)'s lambda, in [0, 1] (pymarl td_lambda)")
    loss_function: Literal["l1", "l2", "smooth_l1"] = option(
        "smooth_l1", help="distance between mixed Q and its target"
    )
    double_q: bool = option(True, help="double-DQN target: online argmax, target network's value")
    reward_scale: float = option(1.0, help="the team reward the loss sees is multiplied by this")
    standardise_rewards: bool = option(
        False,
        help="the loss sees (reward - running mean) / running std, the statistics updated on every "
        "sampled batch (pymarl's standardise_rewards)",
    )
    shaping: ShapingConfig | None = option(
        None, help="potential-based reward shaping (training only); null: none"
    )
    eps_init: float = option(1.0, help="exploration epsilon at frame 0, in [0, 1]")
    eps_end: float = option(0.05, help="exploration epsilon after eps_anneal_frames, in [0, 1]")
    eps_anneal_frames: int = option(300_000, help="env frames of the linear epsilon decay")
    target_update: Literal["hard", "soft"] = option(
        "soft", help="hard copies every target_update_interval steps, or soft (Polyak) updates"
    )
    target_update_interval: int = option(50, help="gradient steps between hard target updates")
    target_tau: float = option(0.01, help="Polyak rate of soft target updates, in (0, 1]")
    agent: AgentConfig = option(
        default_factory=lambda: AgentConfig(num_cells=[128, 128], activation="relu"),
        help="the agent Q network",
    )
    mixer: MixerConfig = option(default_factory=MixerConfig, help="the mixer")

    def __post_init__(self) -> None:
        super().__post_init__()
        require(len(self.groups) == 1, f"QMIX acts for one group, got {self.group}")
        self.group = self.groups[0]
        require_range(self, ("buffer_episodes", "updates_per_batch", "eps_anneal_frames"), 1)
        require_range(self, ("batch_episodes",), 1, self.buffer_episodes)  # <= buffer_episodes
        require_range(self, ("target_update_interval",), 1)
        require_range(self, ("lr", "max_grad_norm", "reward_scale"), 0, open_low=True)
        require_range(self, ("learning_starts_episodes",), 0)
        require_range(self, ("gamma", "target_tau"), 0, 1, open_low=True)
        require_range(self, ("lmbda", "eps_init", "eps_end"), 0, 1)


@dataclass
class ChaseConfig(PolicyConfig):
    """The scripted Tag predators (``configs/chase_*.yaml`` mirror it field for field)."""

    ALGORITHM = "chase"

    lead: float = option(
        0.5, help="each predator heads for prey_pos + lead x prey_vel (0: the prey's position)"
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        require(isinstance(self.group, str), f"the chase rule acts for one group, got {self.group}")
