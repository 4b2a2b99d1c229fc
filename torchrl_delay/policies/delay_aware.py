"""Delay-aware training: the alternative to the plug-in filter, retraining the policy under delay.

:class:`DelayTrainingConfig` (the ``delay_training`` field of every trainer's config) turns the
shared :class:`~torchrl_delay.policies.trainer.Trainer` into the three variants of RDC's recipe, in
their simplest faithful form:

* **DR** (delay randomisation): the training env has a :class:`~torchrl_delay.channel.DelayChannel`
  with a uniform per-packet delay on ``delay = [low, high]`` (inclusive; FIFO streams, as the
  evaluation channel), or RDC's draws on that range (``draws: rdc``), and the policy learns on the
  delay-unaware view it will be shown.
* **DR + H** (``history > 1`` and/or ``ages``): the policy reads the last ``history`` delayed
  observations (torchrl's :class:`~torchrl.envs.transforms.CatFrames`, which repeats the reset
  observation at the start of an episode) and the age of every block (the channel's ``block_age``,
  divided by ``delay[1]``), concatenated by :class:`~torchrl.envs.transforms.CatTensors` into the
  group's ``observation``. The policy's architecture is the task's; only its input is wider.
* **DR + H + KD** (``teacher``): plus distillation from a delay-free policy (feed-forward, or
  recurrent as RDC's QMIX teacher: stepped through each episode) that sees the true observation
  (the channel's ``true_observation``), during training only: the student's Q values
  (QMIX) or action means (MAPPO) regress the teacher's, weighted by ``kd_coeff``; a teacher without
  Q values (a scripted discrete policy) is distilled through its actions (cross-entropy).

With ``privileged_critic`` (default) the centralised parts that never act, the MAPPO critic and the
QMIX mixer, read the true observations: centralised training may use what execution cannot.

*Decision*: the history and ages are transforms after the channel that rewrite the group's
``observation``, not a second input key, because then the actor, critic and mixer builders, the
checkpoints and the runner's "the policy reads ``(group, "observation")``" hold unchanged; a loaded
checkpoint carries its input spec (:class:`DelayInputs`, see :mod:`torchrl_delay.policies.inputs`),
and every env the policy acts in (model selection, the shipped evaluation, the experiment runner)
appends those transforms last.

Example:
    >>> from torchrl_delay.envs import make_env
    >>> from torchrl_delay.seeding import SeededTransformedEnv
    >>> from torchrl.envs import Compose
    >>> config = DelayTrainingConfig(delay=[0, 12], history=9, ages=True)
    >>> base = make_env("mpe/simple_spread_v3", num_envs=2, seed=0, max_steps=5)
    >>> transforms = training_transforms(config, "mpe/simple_spread_v3", ["agent"])
    >>> env = SeededTransformedEnv(base, Compose(*transforms))
    >>> env.observation_spec["agent", "observation"].shape  # 5 block ages + 9 x 18 delayed features
    torch.Size([2, 3, 167])
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import nn
from torchrl.envs.transforms import (
    CatFrames,
    CatTensors,
    Compose,
    DTypeCastTransform,
    ObservationNorm,
    Transform,
    TransformedEnv,
)

from torchrl_delay.channel import DelayChannel, RDCUniformDelay, UniformDelay
from torchrl_delay.layouts import get_layout
from torchrl_delay.policies.configs import DelayTrainingConfig
from torchrl_delay.policies.inputs import (
    INPUTS_ATTRIBUTE,
    RecurrentState,
    policy_input_transforms,
)

__all__ = [
    "DelayInputs",
    "DelayTrainingConfig",
    "action_distillation_loss",
    "distillation_loss",
    "input_transforms",
    "load_teacher",
    "recurrent_state_of",
    "teacher_targets",
    "training_transforms",
]


def input_transforms(config: DelayTrainingConfig, task, groups: Sequence[str]) -> list[Transform]:
    """The transforms that build the policy's input after a channel (empty for plain DR).

    Args:
        config: the delay-training config.
        task: a registered task name or an :class:`~torchrl_delay.layouts.ObservationLayout`.
        groups: the agent groups the policy acts for.

    Each group's ``observation`` becomes ``cat(block ages / delay[1], last history observations)``
    (the keys in :class:`~torchrl.envs.transforms.CatTensors`' sorted order); the env must carry a
    :class:`~torchrl_delay.channel.DelayChannel` (its ``block_age``) before them.
    """
    if not config.has_inputs:
        return []
    layout = get_layout(task) if isinstance(task, str) else task
    out: list[Transform] = []
    for group in groups:
        g = layout[group]
        obs = g.obs_key
        parts = [obs]
        if config.history > 1:
            hist = (group, "observation_history")
            out.append(
                CatFrames(
                    N=config.history, dim=-1, in_keys=[obs], out_keys=[hist], reset_key="_reset"
                )
            )
            parts = [hist]
        if config.ages:
            age = (group, "block_age_input")
            out += [
                DTypeCastTransform(
                    torch.long, torch.float32, in_keys=[g.key("block_age")], out_keys=[age]
                ),
                ObservationNorm(
                    loc=0.0,
                    scale=1.0 / max(1, config.delay[1]),
                    in_keys=[age],
                    standard_normal=False,
                ),
            ]
            parts.append(age)
        out.append(CatTensors(in_keys=parts, out_key=obs, del_keys=False))
    return out


def training_transforms(
    config: DelayTrainingConfig, task, groups: Sequence[str]
) -> list[Transform]:
    """The training env's transforms: the randomised :class:`~torchrl_delay.channel.DelayChannel`
    (a delay on ``config.delay`` drawn as ``config.draws`` says, no loss), then
    :func:`input_transforms`.

    The env holding them must be seeded with ``env.set_seed`` of a
    :class:`~torchrl_delay.seeding.SeededTransformedEnv` (the channel's random streams).
    """
    layout = get_layout(task) if isinstance(task, str) else task
    low, high = config.delay
    delay = (RDCUniformDelay if config.draws == "rdc" else UniformDelay)(low, high)
    channel = DelayChannel(layout, delay, emit_packets=False)
    return [channel, *input_transforms(config, layout, groups)]


@dataclass(frozen=True)
class DelayInputs:
    """The input spec of a policy trained with history or ages (a
    :class:`~torchrl_delay.policies.inputs.PolicyInputs`): :func:`input_transforms` of its config."""

    config: DelayTrainingConfig
    groups: tuple[str, ...]

    def transforms(self, layout) -> list[Transform]:
        return input_transforms(self.config, layout, self.groups)


def recurrent_state_of(policy) -> RecurrentState | None:
    """The :class:`~torchrl_delay.policies.inputs.RecurrentState` a policy carries, or ``None``."""
    specs = getattr(policy, INPUTS_ATTRIBUTE, None) or []
    return next((spec for spec in specs if isinstance(spec, RecurrentState)), None)


def teacher_targets(teacher: nn.Module, batch, groups: Sequence[str], target: str) -> dict:
    """The teacher's ``(group, target)`` entries on the true observations of ``batch``.

    The teacher acts on a copy of ``batch`` whose ``(group, "observation")`` is the channel's
    ``(group, "true_observation")``: it is the delay-free policy seeing what the student cannot.

    A recurrent teacher (one that carries a :class:`~torchrl_delay.policies.inputs.RecurrentState`,
    e.g. a recurrent QMIX) is stepped along the batch's last dimension (``[N, T]``, time last, as a
    collector's batch), from a zero state at each row's first step and after every step marked
    ``("next", "done")``, so it reads each episode exactly as it would acting in the env.
    """
    from tensordict import TensorDict

    def observe(td) -> TensorDict:
        return TensorDict(
            {(g, "observation"): td.get((g, "true_observation")) for g in groups},
            batch_size=td.batch_size,
        )

    state = recurrent_state_of(teacher)
    with torch.no_grad():
        if state is None:
            out = teacher(observe(batch))
            return {g: out.get((g, target)) for g in groups}
        if batch.ndim < 1:
            raise ValueError("a recurrent teacher needs a batch with a time dimension, [..., T].")
        done = batch.get(("next", "done")).reshape(*batch.shape, -1).any(-1)
        starts = torch.ones_like(done)
        starts[..., 1:] = done[..., :-1]
        hidden = None
        steps: dict[str, list[torch.Tensor]] = {g: [] for g in groups}
        for t in range(batch.shape[-1]):
            td = observe(batch[..., t])
            td.set("is_init", starts[..., t, None])
            if hidden is None:
                hidden = torch.zeros(*td.batch_size, state.n_agents, state.hidden, device=td.device)
            td.set(state.key, hidden)
            out = teacher(td)
            hidden = out.get(("next", state.key))
            for g in groups:
                steps[g].append(out.get((g, target)))
    return {g: torch.stack(steps[g], batch.ndim - 1) for g in groups}


def load_teacher(config, targets: Sequence[str]) -> tuple[nn.Module, str] | tuple[None, None]:
    """The distillation teacher of a trainer ``config`` and the entry it is distilled through
    (``(None, None)`` without ``delay_training.teacher``).

    The teacher is a delay-free checkpoint of the same task, feed-forward or recurrent (it reads the
    plain observation, fed the true one by :func:`teacher_targets`); the target is the first of
    ``targets`` it writes for every group the student acts for: a QMIX student takes
    ``"action_value"`` (a QMIX teacher's Q values) or ``"action"`` (any discrete teacher, e.g. the
    scripted Tag predators: its greedy action), a MAPPO student ``"loc"`` (the action means).

    Raises:
        ValueError: the teacher reads more than its observation (and its recurrent state), or
            writes none of ``targets``.
    """
    delay = config.delay_training
    if delay is None or delay.teacher is None:
        return None, None
    from torchrl_delay.envs import make_env
    from torchrl_delay.policies.checkpoint import load_policy

    teacher = load_policy(delay.teacher, task=config.task)
    specs = getattr(teacher, INPUTS_ATTRIBUTE, None) or []
    if any(not isinstance(spec, RecurrentState) for spec in specs):
        raise ValueError(
            f"delay_training.teacher {delay.teacher!r} reads more than its observation (a history "
            "or block ages); the teacher must be a delay-free policy (feed-forward or recurrent)."
        )
    env = make_env(config.task, num_envs=2, seed=0, **config.env)
    if specs:
        env = TransformedEnv(env, Compose(*policy_input_transforms(teacher, config.task)))
    with torch.no_grad():
        out = teacher(env.reset())
    env.close()
    for target in targets:
        if all((g, target) in out.keys(True) for g in config.groups):
            return teacher, target
    raise ValueError(
        f"delay_training.teacher {delay.teacher!r} writes none of {list(targets)} for the groups "
        f"{config.groups}; a {config.algorithm} student distils a teacher that does "
        "(QMIX: Q values or discrete actions, MAPPO: action means)."
    )


def action_distillation_loss(q: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
    """Cross-entropy of the teacher's discrete ``action`` (indices ``[...]`` or one-hot
    ``[..., n]``) under ``softmax(q)``: the student's greedy action is pulled to the teacher's.

    Example:
        >>> q = torch.tensor([[0.0, 10.0], [10.0, 0.0]])
        >>> action_distillation_loss(q, torch.tensor([1, 0])) < 1e-3
        tensor(True)
    """
    if action.shape == q.shape:  # one-hot
        action = action.argmax(-1)
    return torch.nn.functional.cross_entropy(q.reshape(-1, q.shape[-1]), action.reshape(-1).long())


def distillation_loss(student: torch.Tensor, teacher: torch.Tensor) -> torch.Tensor:
    """Mean squared difference of the student's and teacher's outputs (Q values or action means).

    Example:
        >>> distillation_loss(torch.ones(2, 3), torch.zeros(2, 3))
        tensor(1.)
    """
    return (student - teacher).pow(2).mean()
