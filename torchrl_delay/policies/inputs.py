"""What a policy needs in the env it acts in, beyond the observation: its *input transforms*.

Most policies read ``(group, "observation")`` and need nothing more. Some need transforms after
the env's own (and after any delay channel or belief filter):

* a delay-trained policy with a history window or block ages
  (:class:`~torchrl_delay.policies.delay_aware.DelayInputs`);
* a recurrent policy, whose hidden state travels in the tensordict
  (:class:`RecurrentState`: torchrl's :class:`~torchrl.envs.transforms.InitTracker` and a
  :class:`~torchrl.envs.transforms.TensorDictPrimer` for the hidden state).

The actor carries a list of such specs (:func:`add_policy_inputs`, set by its builder or by
:func:`~torchrl_delay.policies.load_policy`); :func:`policy_input_transforms` turns them into fresh
transforms for one env. The trainer, the evaluations and the experiment runner append them last;
:func:`with_policy_inputs` wraps an env factory with them behind a delay-free channel, the env that
world-model data is collected from
(:func:`~torchrl_delay.world_model.collect_streams` refuses a policy whose inputs its env lacks).

*Decision*: the spec lives on the module and is rebuilt from the checkpoint's config by the same
builder that rebuilds the weights, so a shipped policy cannot be loaded without what it reads.

Example:
    >>> from torch import nn
    >>> actor = nn.Identity()
    >>> add_policy_inputs(actor, RecurrentState("agents_rnn_hidden", n_agents=3, hidden=8))
    >>> [type(t).__name__ for t in policy_input_transforms(actor, None)]
    ['InitTracker', 'TensorDictPrimer']
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from torchrl.data import Unbounded
from torchrl.envs import EnvBase
from torchrl.envs.transforms import InitTracker, TensorDictPrimer, Transform

__all__ = [
    "INPUTS_ATTRIBUTE",
    "PolicyInputs",
    "RecurrentState",
    "add_policy_inputs",
    "policy_input_transforms",
    "with_policy_inputs",
]

#: the attribute of an actor that holds its input specs (a list)
INPUTS_ATTRIBUTE = "policy_inputs"


class PolicyInputs(Protocol):
    """Something that builds the transforms a policy reads through (for one env)."""

    def transforms(self, layout) -> list[Transform]:
        """Fresh transforms for one env of ``layout`` (a task name or an observation layout)."""
        ...


@dataclass(frozen=True)
class RecurrentState:
    """A recurrent policy's hidden state ``key`` ``[..., n_agents, hidden]`` and ``is_init``.

    The policy reads ``key`` and ``"is_init"`` and writes ``("next", key)``; the primer puts zeros
    in ``key`` at every (partial) reset and :class:`~torchrl.envs.transforms.InitTracker` marks the
    first step of each episode, where the policy starts from a zero state.
    """

    key: str
    n_agents: int
    hidden: int

    def transforms(self, layout=None) -> list[Transform]:
        primer = TensorDictPrimer(
            {self.key: Unbounded(shape=(self.n_agents, self.hidden))},
            reset_key="_reset",
            expand_specs=True,
        )
        return [InitTracker(), primer]


def add_policy_inputs(actor, spec: PolicyInputs) -> None:
    """Record that ``actor`` reads through ``spec``'s transforms (appended to its list)."""
    specs = list(getattr(actor, INPUTS_ATTRIBUTE, None) or [])
    specs.append(spec)
    object.__setattr__(actor, INPUTS_ATTRIBUTE, specs)


def policy_input_transforms(policy, layout) -> list[Transform]:
    """Fresh input transforms of ``policy`` for one env of ``layout`` (``[]`` for most policies)."""
    specs = getattr(policy, INPUTS_ATTRIBUTE, None) or []
    return [t for spec in specs for t in spec.transforms(layout)]


def with_policy_inputs(factory: Callable[..., EnvBase], policy, layout) -> Callable[..., EnvBase]:
    """``factory`` with the input transforms ``policy`` reads through, behind a delay-free channel.

    The env a recurrent or delay-aware policy collects delay-free data in
    (:func:`~torchrl_delay.world_model.collect_streams`); ``factory`` itself for a policy that reads
    the plain observation. The returned factory takes the same keyword arguments
    (``num_envs``, ``seed``, ``max_steps``).

    *Decision*: the channel comes first and the policy's transforms after it, as in the experiment
    runner, because the transforms read what the policy would see (a history of the shown
    observation, its recurrent state), and ``collect_streams`` uses an env that already holds a
    channel as it is.

    Args:
        factory: an env factory, called as ``factory(num_envs=, seed=, max_steps=)``.
        policy: the data-collecting policy (its input specs, :func:`add_policy_inputs`).
        layout: the env's layout (an ``ObservationLayout``, what the channel takes).

    Example:
        >>> import functools
        >>> from torch import nn
        >>> from torchrl_delay.envs import make_env
        >>> from torchrl_delay.layouts import get_layout
        >>> factory = functools.partial(make_env, "vmas/balance")
        >>> layout = get_layout("vmas/balance")
        >>> with_policy_inputs(factory, nn.Identity(), layout) is factory  # reads nothing more
        True
        >>> actor = nn.Identity()
        >>> add_policy_inputs(actor, RecurrentState("agents_rnn_hidden", n_agents=4, hidden=8))
        >>> env = with_policy_inputs(factory, actor, layout)(num_envs=2, seed=0, max_steps=10)
        >>> td = env.reset()
        >>> td["is_init"].shape, td["agents_rnn_hidden"].shape
        (torch.Size([2, 1]), torch.Size([2, 4, 8]))
    """
    if not policy_input_transforms(policy, layout):
        return factory
    from torchrl.envs import Compose

    from torchrl_delay.channel import DelayChannel
    from torchrl_delay.seeding import SeededTransformedEnv

    def make(**kwargs) -> EnvBase:
        transforms = [DelayChannel(layout, emit_packets=False)]
        transforms += policy_input_transforms(policy, layout)
        return SeededTransformedEnv(factory(**kwargs), Compose(*transforms))

    return make
