"""Training data for the world model: delay-free rollouts of any TorchRL env cut into streams.

Three ways in, all giving the same transitions:

* :func:`collect_streams` runs an env (a registered task name, an env factory or an env, with its
  layout) and a data-collecting policy through a torchrl :class:`~torchrl.collectors.Collector`,
  behind a zero-delay :class:`~torchrl_delay.channel.DelayChannel` (so ``true_observation`` exists
  and equals ``observation``);
* :func:`rollout_to_streams` converts data a user collected: a rollout, collector batches or a
  replay buffer's content, of a delay-free env or of a delayed one (its ``true_observation``);
* :func:`sequences_to_streams` takes whole episodes of states (synthetic systems, tests).

Each group's communicated vector (absolute coordinates,
:meth:`~torchrl_delay.layouts.GroupLayout.to_absolute`) is split into per-block streams ``[K, D]``
exactly as the belief filter does (``StreamLayout``: padded to the largest block), circular features
are unwrapped along each episode (as :func:`~torchrl_delay.filtering.one_step_error` and the filter's
state do), and every stream becomes a run of transitions, one episode after the other, in time order,
held by :func:`make_stream_buffer` in a :class:`~torchrl.data.TensorDictReplayBuffer` over a
:class:`~torchrl.data.LazyTensorStorage`:

========================  ==========  ===========================================================
key                       shape       meaning
========================  ==========  ===========================================================
``("stream", "x")``       ``[D]``     block features at ``t`` (absolute, unwrapped, zero padding)
``("next","stream","x")`` ``[D]``     the same at ``t + 1``
``("stream", "block")``   ``[]``      block index ``k``
``("stream", "receiver")````[]``      receiving agent
``("stream", "is_init")`` ``[]``      first transition of the stream's episode
``("stream","env_episode")`` ``[]``   the env-level episode (collector trajectory id)
``"episode"``             ``[]``      unique id per (env episode, receiver, block): the ``traj_key``
``("next", "done")``      ``[1]``     last transition of the episode (terminal, or cut at the end
                                      of the collection)
``("next","truncated")``  ``[1]``     the episode was cut by the end of the collected data
``("stream", "context")`` ``[2L]``    with ``context=True``: the receiver's local features at ``t``
                                      and ``t + 1`` (the receiver context of
                                      :mod:`torchrl_delay.filtering.models`)
========================  ==========  ===========================================================

*Decision* (``dedupe_sources=True``): a block whose source (``"entity:package"``, ``"agent:agent_1"``)
is the same for several receivers holds the same absolute values for all of them (VMAS balance: the
three agents see one package), so only the first receiver's stream is kept. That removes exact
duplicates (3x less data on balance) and keeps the train/validation split honest; ``"self"`` sources
(a receiver's own delayed sensor) are never merged. With a receiver context the streams of one source
differ in their context, so nothing is merged (``dedupe_sources`` defaults to ``not context``).
A layout that gives one source string to blocks of different entities would lose data here: the
streams of one source are compared and a ``UserWarning`` names the block when they differ.

Example:
    >>> buffer = collect_streams("vmas/balance", num_envs=2, frames=2 * 10, max_steps=10, seed=0)
    >>> len(buffer), buffer[:]["stream", "x"].shape  # 2 envs x 10 steps x 2 blocks (one receiver)
    (40, torch.Size([40, 6]))
"""

from __future__ import annotations

import functools
import math
import warnings
from collections.abc import Callable
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import EnvBase, TransformedEnv
from tqdm.auto import tqdm

from torchrl_delay._utils import iter_transforms, key_tuple
from torchrl_delay.channel import DelayChannel, FixedDelay
from torchrl_delay.envs.resolve import is_callable_spec, resolve_env_factory, resolve_layout
from torchrl_delay.filtering.models import action_classes, executed_actions
from torchrl_delay.filtering.streams import StreamLayout
from torchrl_delay.layouts import get_layout
from torchrl_delay.layouts.base import GroupLayout, ObservationLayout
from torchrl_delay.world_model.configs import StreamDataConfig

__all__ = [
    "StreamDataConfig",
    "collect_streams",
    "make_stream_buffer",
    "resolve_group",
    "rollout_to_streams",
    "sequences_to_streams",
    "unwrap_episodes",
]


def resolve_group(layout: ObservationLayout | GroupLayout, group: str | None = None) -> GroupLayout:
    """The :class:`GroupLayout` of ``group`` (default: the first group of the layout)."""
    if isinstance(layout, GroupLayout):
        if group is not None and group != layout.group:
            raise ValueError(f"group {group!r} asked but the layout is for group {layout.group!r}.")
        return layout
    if group is None:
        return layout.groups[0]
    return layout[group]


def _executed_actions(td: TensorDictBase, g: GroupLayout, classes: int | None) -> torch.Tensor:
    """:func:`~torchrl_delay.filtering.models.executed_actions`, with the error naming
    ``actions=True``."""
    try:
        return executed_actions(td, g, classes)
    except KeyError:
        raise KeyError(
            f"actions=True needs the executed actions {g.key('action')!r} in the data (a torchrl "
            "rollout or collector batch holds them)."
        ) from None


def unwrap_episodes(comm: torch.Tensor, starts: torch.Tensor, layout: GroupLayout) -> torch.Tensor:
    """Unwrap the circular features of ``comm`` ``[N, T, ..., C]`` along time, restarting at episodes.

    ``starts`` ``[N, T]`` is ``True`` at the first step of each episode (and should be at ``t = 0``).
    Within an episode each step moves by the wrapped difference, so a circular feature is continuous;
    at an episode start it is the observed value again (what the filter starts from).

    Example:
        >>> import math, torch
        >>> from torchrl_delay.layouts import Block, GroupLayout, Segment
        >>> g = GroupLayout("a", 1, 1, (Block("rot", (Segment(0, 1, period=math.pi),)),))
        >>> obs = torch.tensor([[3.0, 0.1, 0.2, 3.0]]).view(1, 4, 1)
        >>> starts = torch.tensor([[True, False, True, False]])
        >>> unwrap_episodes(obs, starts, g).view(-1)  # 0.1 follows 3.0 across the jump; restarts at 2
        tensor([ 3.0000,  3.2416,  0.2000, -0.1416])
    """
    period = layout.comm_period.to(comm.device, comm.dtype)
    if not bool((period > 0).any()) or comm.shape[1] < 2:
        return comm
    raw = comm[:, 1:] - comm[:, :-1]
    inc = layout.wrap_difference(raw) - raw  # multiples of the period
    extra = (1,) * (comm.dim() - 2)
    inc = torch.where(starts[:, 1:].view(*starts[:, 1:].shape, *extra), torch.zeros_like(inc), inc)
    cum = torch.cat([torch.zeros_like(comm[:, :1]), inc.cumsum(1)], 1)  # offset since t = 0
    t = torch.arange(comm.shape[1], device=comm.device).expand_as(starts)
    start_t = torch.where(starts, t, torch.zeros_like(t)).cummax(1).values  # start of the episode
    index = start_t.view(*start_t.shape, *extra).expand_as(cum)
    offset = cum - torch.gather(cum, 1, index)
    safe = torch.where(period > 0, period, torch.ones_like(period))
    offset = torch.where(period > 0, torch.round(offset / safe) * safe, torch.zeros_like(offset))
    return comm + offset


def rollout_to_streams(
    td: TensorDictBase,
    layout: ObservationLayout | GroupLayout,
    group: str | None = None,
    *,
    obs_name: str = "true_observation",
    traj_ids: torch.Tensor | None = None,
    dedupe_sources: bool | None = None,
    keep_last_fraction: float = 1.0,
    context: bool = False,
    actions: bool = False,
    action_classes: int | None = None,
    joint: bool = False,
) -> TensorDict:
    """Per-stream transitions (see the module docstring) from a rollout or collected data ``td``.

    ``td`` is what a user's own collection gives: ``env.rollout(T)`` of a batched env ``[N, T]`` or
    of a single env ``[T]`` (taken as ``N = 1``), concatenated collector batches ``[N, T]`` (time
    along dim 1, consecutive batches continuing each env), or a replay buffer's content ``rb[:]``
    in insertion order ``[M]`` (one sequence, cut into episodes where ``("collector", "traj_ids")``
    changes or after each done). It must hold, with ``key = (group, obs_name)`` (``obs_name`` at the
    root for a single-agent layout, ``group=None``):

    ==============================  ===================  ==========================================
    key                             shape                meaning
    ==============================  ===================  ==========================================
    ``key``                         ``[*B, A, F]``       the state at ``t`` (``[*B, F]`` single-agent)
    ``("next", *key)``              ``[*B, A, F]``       the state at ``t + 1``
    ``("next", "done")``            ``[*B, ...]``        episode ends (any trailing dims)
    ``("collector", "traj_ids")``   ``[*B]`` (optional)  episode ids; else derived from done
    ==============================  ===================  ==========================================

    The state is the true observation. An env with a
    :class:`~torchrl_delay.channel.DelayChannel` records it as ``true_observation`` (the default
    ``obs_name``): a delay-free env gets one with ``FixedDelay(0)``, and the batches of a *delayed*
    env can be used as they are (their ``true_observation`` is the state, whatever the delays). The
    rollout of a plain delay-free env without a channel has it as ``obs_name="observation"``.

    Args:
        td: the data, batch ``[N, T]``, ``[T]`` or ``[M]`` (see above).
        layout: the env's layout; ``group`` selects the group (default: the first).
        obs_name: the observation entry (``"true_observation"``, or ``"observation"`` for a bare env).
        traj_ids: ``[N, T]`` env-level episode ids (default: ``("collector", "traj_ids")`` if present,
            else derived from ``("next", "done")``).
        dedupe_sources: keep one receiver per shared block source (module docstring); default
            ``not context``. A ``UserWarning`` names a block whose streams of one source differ
            (the layout gives one ``source`` to blocks that are not the same entity).
        keep_last_fraction: keep only the last fraction of the time steps (the paper trains on data
            from late in policy training); an episode cut at the start begins at the first kept step.
        context: also record ``("stream", "context")``, the receiver's local features at ``t`` and
            ``t + 1`` (for a world model with a receiver context).
        actions: also record, in ``("stream", "context")`` after the local features, the
            receiver's action executed from ``t`` to ``t + 1`` (``("next", *group, "executed_action")``
            of an :class:`~torchrl_delay.channel.ActionDelay` when present, else the group's
            ``action``), encoded by :func:`~torchrl_delay.filtering.models.encode_action`; the
            known input ``"action"`` of :mod:`torchrl_delay.filtering.models`.
        action_classes: the number of classes of a categorical (integer) action, for its one-hot.
        joint: one stream per receiver holding its whole communicated vector (``D = C``, block 0),
            the data of a joint receiver world model (``GRUWorldModel(..., joint=True)``); no
            source is merged (each receiver's vector differs).

    Raises:
        KeyError: ``td`` has no ``key`` or ``("next", *key)`` (the message says how to record it).
        ValueError: a batch of more than two dims.

    Example (a single env's rollout through a delay-free channel):
        >>> from torchrl.envs import GymEnv, TransformedEnv
        >>> from torchrl_delay.channel import DelayChannel, FixedDelay
        >>> from torchrl_delay.layouts import Block, GroupLayout, Segment
        >>> layout = GroupLayout(None, 3, None, (Block("angle", (Segment(0, 2),)),),
        ...                      local=("velocity", 2, 1))
        >>> env = TransformedEnv(GymEnv("Pendulum-v1"), DelayChannel(layout, FixedDelay(0)))
        >>> td = env.rollout(10)
        >>> td.batch_size, rollout_to_streams(td, layout)["stream", "x"].shape
        (torch.Size([10]), torch.Size([10, 2]))
    """
    g = resolve_group(layout, group)
    if dedupe_sources is None:
        dedupe_sources = not (context or actions or joint)
    if dedupe_sources and (context or actions or joint):
        raise ValueError(
            "dedupe_sources=True drops the streams of other receivers, whose receiver context "
            "(or, for joint streams, whole vector) differs: use dedupe_sources=False (the "
            "default) with context=True, actions=True or joint=True."
        )
    if not 0.0 < keep_last_fraction <= 1.0:
        raise ValueError(f"keep_last_fraction must be in (0, 1], got {keep_last_fraction}.")
    if td.batch_dims == 1:  # a single env's rollout, or a replay buffer's transitions in order
        td = td.unsqueeze(0)
    if td.batch_dims != 2:
        raise ValueError(
            f"expected data of batch [N, T] (N envs, time along dim 1) or [T], got batch size "
            f"{tuple(td.batch_size)}; reshape it to [N, T] with the env dims first."
        )
    key = g.key(obs_name)
    next_key = ("next", *key_tuple(key))
    missing = [k for k in (key, next_key) if k not in td.keys(True)]
    if missing:
        raise KeyError(
            f"the data has no {missing[0]!r}, the state rollout_to_streams reads. Record it with a "
            f"DelayChannel on the env (DelayChannel(layout, FixedDelay(0)) for delay-free data: it "
            f"writes 'true_observation' in every step), or, for a plain delay-free env without a "
            f"channel, pass obs_name='observation'."
        )
    if ("next", "done") not in td.keys(True):
        raise KeyError(
            "the data has no ('next', 'done'), which cuts it into episodes: pass whole transitions "
            "as a torchrl rollout, collector batch or replay buffer holds them."
        )
    obs, nxt = td.get(key), td.get(next_key)
    act = _executed_actions(td, g, action_classes) if actions else None  # [N, T, (A,) A_dim]
    if g.n_agents is None:
        obs, nxt = obs.unsqueeze(-2), nxt.unsqueeze(-2)
        act = None if act is None else act.unsqueeze(-2)
    n, t, a = obs.shape[:3]
    done = td.get(("next", "done")).reshape(n, t, -1).any(-1)
    if traj_ids is None:
        traj_ids = td.get(("collector", "traj_ids"), None)
    if traj_ids is None:  # a new episode after every done
        shifted = torch.cat([torch.zeros_like(done[:, :1]), done[:, :-1]], 1)
        traj_ids = shifted.long().cumsum(1) + torch.arange(n).view(n, 1) * (t + 1)
    traj_ids = traj_ids.reshape(n, t).long()
    cut = t - max(1, math.ceil(keep_last_fraction * t))
    obs, nxt, done, traj_ids = obs[:, cut:], nxt[:, cut:], done[:, cut:], traj_ids[:, cut:]
    act = None if act is None else act[:, cut:]
    t = obs.shape[1]
    starts = torch.ones(n, t, dtype=torch.bool)
    starts[:, 1:] = traj_ids[:, 1:] != traj_ids[:, :-1]
    # absolute frame, circular features unwrapped along each episode; next = x + wrapped step
    x_abs = g.to_absolute(obs.float())  # [N, T, A, C]
    n_abs = g.to_absolute(nxt.float())
    x_abs = unwrap_episodes(x_abs, starts, g)
    period = g.comm_period.to(x_abs.dtype)
    if bool((period > 0).any()):
        n_abs = torch.where(period > 0, x_abs + g.wrap_difference(n_abs - x_abs), n_abs)
    streams = StreamLayout(g, joint=joint)
    xs, ns = streams.to_streams(x_abs), streams.to_streams(n_abs)  # [N, T, A, K, D]
    keep = torch.ones(a, streams.k, dtype=torch.bool)
    if dedupe_sources:
        for k, block in enumerate(g.blocks):
            first: dict[str, int] = {}
            for i in range(a):
                src = block.source_of(i)
                if src == "self" or src not in first:
                    first.setdefault(src, i)
                    continue
                keep[i, k] = False
                _warn_if_different(xs[:, :, first[src], k], xs[:, :, i, k], block.name, src, i)
    # stream-major order [N, A, K, T]: every stream's episodes are contiguous runs in time order
    xs = xs.permute(0, 2, 3, 1, 4)[:, keep]  # [N, S', T, D]
    ns = ns.permute(0, 2, 3, 1, 4)[:, keep]
    receiver, block = keep.nonzero(as_tuple=True)
    s = int(receiver.numel())
    shape = (n, s, t)
    extra = {}
    parts = []  # the known inputs, in the order of filtering.models.KNOWN_INPUTS
    if context:  # [N, T, A, 2L]: the receiver's local features at t and t + 1
        local = g.local_index
        parts += [obs[..., local].float(), nxt[..., local].float()]
    if act is not None:  # [N, T, A, A_dim]: the receiver's action executed from t to t + 1
        parts.append(act)
    if parts:  # per kept stream, the receiver's row
        extra["context"] = torch.cat(parts, -1).permute(0, 2, 1, 3)[:, receiver]  # [N, S', T, W]
    env_ep = traj_ids.view(n, 1, t).expand(shape)
    episode = env_ep * (a * streams.k) + (receiver * streams.k + block).view(1, s, 1)
    truncated = torch.zeros(n, t, dtype=torch.bool)
    truncated[:, -1] = ~done[:, -1]
    out = TensorDict(
        {
            "episode": episode,
            "stream": {
                "x": xs,
                "block": block.view(1, s, 1).expand(shape),
                "receiver": receiver.view(1, s, 1).expand(shape),
                "is_init": starts.view(n, 1, t).expand(shape),
                "env_episode": env_ep,
                **extra,
            },
            "next": {
                "stream": {"x": ns},
                "done": (done | truncated).view(n, 1, t, 1).expand(*shape, 1),
                "truncated": truncated.view(n, 1, t, 1).expand(*shape, 1),
            },
        },
        batch_size=shape,
    )
    return out.reshape(-1).contiguous()


def _warn_if_different(
    kept: torch.Tensor, dropped: torch.Tensor, block: str, source: str, receiver: int
) -> None:
    """Warn when deduplication would drop a stream whose values differ from the kept one's."""
    scale = kept.abs().amax().clamp_min(1.0)
    if bool(((kept - dropped).abs() > 1e-4 * scale).any()):
        warnings.warn(
            f"block {block!r}: receiver {receiver}'s stream has the source {source!r} of an "
            f"earlier receiver but different values, so deduplication would drop data that is not "
            f"a copy. Give one source per agent in the layout (e.g. 'agent:agent_{receiver}'), or "
            f"pass dedupe_sources=False.",
            UserWarning,
            stacklevel=3,
        )


def sequences_to_streams(states: torch.Tensor, block: torch.Tensor, first_episode: int = 0):
    """Transitions from whole episodes of states ``[B, T + 1, D]`` (one episode per row).

    ``block`` ``[B]`` gives each row's block. Handy for synthetic systems (tests, known dynamics).

    Example:
        >>> import torch
        >>> td = sequences_to_streams(torch.arange(8.0).view(2, 4, 1), torch.tensor([0, 0]))
        >>> td["stream", "x"].view(-1).tolist(), td["next", "stream", "x"].view(-1).tolist()
        ([0.0, 1.0, 2.0, 4.0, 5.0, 6.0], [1.0, 2.0, 3.0, 5.0, 6.0, 7.0])
    """
    b, t1, _ = states.shape
    t = t1 - 1
    shape = (b, t)
    ids = torch.arange(first_episode, first_episode + b).view(b, 1).expand(shape)
    init = torch.zeros(shape, dtype=torch.bool)
    init[:, 0] = True
    done = torch.zeros(*shape, 1, dtype=torch.bool)
    done[:, -1] = True
    td = TensorDict(
        {
            "episode": ids,
            "stream": {
                "x": states[:, :-1].float(),
                "block": block.long().view(b, 1).expand(shape),
                "receiver": torch.zeros(shape, dtype=torch.long),
                "is_init": init,
                "env_episode": ids,
            },
            "next": {
                "stream": {"x": states[:, 1:].float()},
                "done": done,
                "truncated": torch.zeros_like(done),
            },
        },
        batch_size=shape,
    )
    return td.reshape(-1).contiguous()


def make_stream_buffer(transitions: TensorDictBase, sampler=None) -> TensorDictReplayBuffer:
    """A replay buffer over a :class:`~torchrl.data.LazyTensorStorage` holding ``transitions`` in order."""
    n = transitions.shape[0]
    kwargs = {} if sampler is None else {"sampler": sampler}
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(max(n, 1)), **kwargs)
    if n:
        buffer.extend(transitions)
    return buffer


def _has_channel(env: EnvBase) -> bool:
    return any(isinstance(t, DelayChannel) for t in iter_transforms(env))


def _check_policy_inputs(env: EnvBase, policy) -> None:
    """Raise if ``policy`` reads keys that ``env`` produces nowhere (its specs).

    *Decision*: checked before collecting, from the policy's ``in_keys`` and the env's observation,
    state, done and action specs, because a recurrent or delay-aware policy on a bare env otherwise
    fails inside the collector with a bare ``KeyError`` after the env is built.
    """
    in_keys = getattr(policy, "in_keys", None)
    if not in_keys:
        return
    produced = set()
    for spec in (env.observation_spec, env.state_spec, env.full_done_spec, env.full_action_spec):
        produced.update(key_tuple(k) for k in spec.keys(True))
    missing = [k for k in in_keys if key_tuple(k) not in produced]
    if missing:
        raise ValueError(
            f"collect_streams: the policy reads {missing}, which the env does not produce. A "
            "recurrent or delay-aware policy reads through its input transforms: pass the env "
            "factory as torchrl_delay.policies.with_policy_inputs(factory, policy, layout), or an "
            "env that holds them."
        )


def collect_streams(
    env: str | EnvBase | Callable[..., EnvBase],
    policy: TensorDictModuleBase | Callable | None = None,
    num_envs: int = 32,
    frames: int = 32 * 100,
    seed: int | None = 0,
    max_steps: int = 100,
    *,
    layout: ObservationLayout | GroupLayout | str | Callable[[], Any] | None = None,
    group: str | None = None,
    keep_last_fraction: float = 1.0,
    dedupe_sources: bool | None = None,
    context: bool = False,
    actions: bool = False,
    joint: bool = False,
    progress: bool = False,
    **task_kwargs,
) -> TensorDictReplayBuffer:
    """Run delay-free rollouts of an env and return the per-stream transitions as a replay buffer.

    Args:
        env: the env to collect from, one of

            * a registered task name (``"vmas/balance"``): the env is
              ``make_env(task, num_envs=..., seed=..., max_steps=..., **task_kwargs)`` and the layout
              ``get_layout(task, **task_kwargs)``;
            * an env factory, a callable or a ``"module:function"`` string, called as
              ``factory(num_envs=num_envs, seed=seed, max_steps=max_steps)`` (the factory contract
              of :mod:`torchrl_delay.envs.resolve`);
            * an env instance, seeded with ``env.set_seed(seed)`` (``seed=None`` leaves it as it is).

            A delay-free :class:`~torchrl_delay.channel.DelayChannel` (``FixedDelay(0)``) is put on
            top so that ``true_observation`` exists and equals ``observation``; an env that holds a
            ``DelayChannel`` already is used as it is (its ``true_observation`` is the state; the
            policy then acts on what that channel shows).
        policy: the data-collecting policy, a TensorDict module reading the group's
            ``observation`` or ``true_observation`` (identical on a delay-free env), e.g. a
            loaded policy or :class:`~torchrl_delay.policies.VmasHeuristicPolicy` with
            ``obs_key=(group, "true_observation")``; ``None`` for uniform random actions. A
            policy that reads more than the env produces (a recurrent state, a history) is refused
            with a ``ValueError``: give it the env of
            :func:`torchrl_delay.policies.with_policy_inputs`.
        num_envs: parallel envs (the batch size a task or factory builds).
        frames: env steps collected in total (summed over envs), rounded up to whole batches of
            ``batch size * max_steps``.
        seed: seed of the env and of the torch RNG (random actions); ``None``: neither is seeded.
        max_steps: episode length (passed to the task or factory); also the steps per env in each
            collector batch.

    Keyword Args:
        layout (ObservationLayout, GroupLayout or str): the env's layout, or what
            :func:`~torchrl_delay.envs.resolve.resolve_layout` takes (a registered name, a
            ``"module:function"``); required unless ``env`` is a registered task name.
        group (str): the group whose streams are recorded (default: the layout's first).
        keep_last_fraction, dedupe_sources, context, actions, joint: see
            :func:`rollout_to_streams` (the number of classes of a categorical action is read from
            the env's action spec).
        progress (bool): show a progress bar.
        **task_kwargs: task options, passed to ``make_env`` and ``get_layout`` (a task name only).

    Example (an env no registry knows: a factory and a layout):
        >>> from torchrl.envs import GymEnv
        >>> from torchrl_delay.layouts import Block, GroupLayout, Segment
        >>> layout = GroupLayout(None, 3, None, (Block("angle", (Segment(0, 2),)),),
        ...                      local=("velocity", 2, 1))
        >>> def make_pendulum(num_envs, seed, max_steps):  # the factory contract (one env here)
        ...     return GymEnv("Pendulum-v1")
        >>> buffer = collect_streams(make_pendulum, layout=layout, frames=50, max_steps=25)
        >>> len(buffer), buffer[:]["stream", "x"].shape
        (50, torch.Size([50, 2]))
    """
    if isinstance(env, str) and not is_callable_spec(env):
        if layout is not None:
            raise ValueError(
                f"layout= is given with the registered task {env!r}, whose layout is "
                f"get_layout({env!r}); pass the env factory (resolve_env_factory({env!r})) instead "
                "of the task name to use your own layout."
            )
        layout = get_layout(env, **task_kwargs)
        env = functools.partial(resolve_env_factory(env), **task_kwargs)
    elif task_kwargs:
        raise TypeError(
            f"unexpected arguments {sorted(task_kwargs)}: task options go with a registered task "
            "name; give an env factory its own options with functools.partial."
        )
    if layout is None:
        raise ValueError(
            "collect_streams needs layout= (an ObservationLayout, a GroupLayout, a registered name "
            "or 'module:function') for an env that is not a registered task name."
        )
    layout = resolve_layout(layout)
    g = resolve_group(layout, group)
    if seed is not None:
        torch.manual_seed(seed)
    if isinstance(env, EnvBase):
        if seed is not None:
            env.set_seed(seed)
    else:
        factory = resolve_env_factory(env)
        env = factory(num_envs=num_envs, seed=seed, max_steps=max_steps)
        if not isinstance(env, EnvBase):
            raise TypeError(
                f"the env factory {factory!r} returned a {type(env).__name__}, not a TorchRL env."
            )
    if not _has_channel(env):
        channel = DelayChannel(layout, FixedDelay(0), emit_packets=False)
        env = TransformedEnv(env, channel, auto_unwrap=False)  # no nesting warning
    try:
        _check_policy_inputs(env, policy)
    except ValueError:
        env.close(raise_if_closed=False)
        raise
    return _collect(
        env,
        g,
        policy,
        frames,
        max_steps,
        keep_last_fraction,
        dedupe_sources,
        context,
        progress,
        actions=actions,
        joint=joint,
    )


def _collect(
    env: EnvBase,
    g: GroupLayout,
    policy,
    frames: int,
    steps: int,
    keep_last_fraction: float,
    dedupe_sources: bool | None,
    context: bool,
    progress: bool,
    *,
    actions: bool = False,
    joint: bool = False,
) -> TensorDictReplayBuffer:
    """Collect ``frames`` steps of ``env`` (it holds a channel) and cut them into streams."""
    per_batch = max(1, env.batch_size.numel()) * steps
    total = math.ceil(frames / per_batch) * per_batch
    collector = Collector(
        env,
        policy,
        frames_per_batch=per_batch,
        total_frames=total,
        auto_register_policy_transforms=False,
    )
    batches = []
    with torch.no_grad():
        for batch in tqdm(
            collector, total=total // per_batch, disable=not progress, desc="collect"
        ):
            batches.append(batch.reshape(-1, batch.shape[-1]))
    collector.shutdown()
    env.close(raise_if_closed=False)  # the collector may have closed it already
    td = torch.cat(batches, 1)  # [N, T_total]: consecutive batches continue each env in time
    return make_stream_buffer(
        rollout_to_streams(
            td,
            g,
            obs_name="true_observation",
            dedupe_sources=dedupe_sources,
            keep_last_fraction=keep_last_fraction,
            context=context,
            actions=actions,
            action_classes=action_classes(env.full_action_spec[g.key("action")])
            if actions
            else None,
            joint=joint,
        )
    )
