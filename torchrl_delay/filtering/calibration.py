"""Process noise from data: a transition model's one-step error per block and feature.

The paper sets ``Q`` per component from the world model's training error; this measures the same
quantity for any :class:`~torchrl_delay.filtering.models.TransitionModel` on delay-free observations
(teacher forcing: each step starts from the true state, the recurrent state follows the true sequence
and restarts at episode boundaries), so the non-learned baselines get their ``Q`` the same way.
"""

from __future__ import annotations

import torch

from torchrl_delay.filtering.models import TransitionModel, known_inputs_of
from torchrl_delay.filtering.streams import StreamLayout
from torchrl_delay.layouts.base import GroupLayout

__all__ = ["one_step_error", "open_loop_error"]


@torch.no_grad()
def one_step_error(
    model: TransitionModel,
    layout: GroupLayout,
    observations: torch.Tensor,
    done: torch.Tensor,
    actions: torch.Tensor | None = None,
) -> torch.Tensor:
    """Mean squared one-step prediction error ``[K, D]`` of ``model`` on delay-free data (``[1, C]``
    for a joint receiver model).

    Args:
        model: the transition model.
        layout: the group's layout (blocks, frames).
        observations: true observations ``[B, T, A, F]`` (``[B, T, F]`` for a single-agent env).
        done: ``[B, T]``: ``True`` where step ``t`` ends an episode (no transition ``t → t+1``).
        actions: the receivers' executed actions ``[B, T, A, A_dim]`` (encoded, see
            :func:`~torchrl_delay.filtering.models.encode_action`; ``[B, T, A_dim]`` single-agent),
            action ``t`` moving the state from ``t`` to ``t + 1``; needed by a model that reads them.

    Example:
        >>> import torch
        >>> from torchrl_delay.filtering import ZeroOrderHold
        >>> from torchrl_delay.layouts import Block, GroupLayout, Segment
        >>> g = GroupLayout("agents", 2, 1, (Block("b", (Segment(0, 2),)),))
        >>> obs = torch.arange(5.0).view(1, 5, 1, 1).expand(1, 5, 1, 2)  # moves by 1 per step
        >>> one_step_error(ZeroOrderHold(), g, obs, torch.zeros(1, 5, dtype=torch.bool))
        tensor([[1., 1.]])
    """
    streams = StreamLayout(layout, joint=bool(getattr(model, "joint", False)))
    x, context, live = _prepared(model, layout, streams, observations, done, actions)
    t, s = x.shape[:2]
    blocks = torch.arange(streams.k).repeat(s // streams.k)
    h = model.init_hidden(x[0])
    sq = torch.zeros(streams.k, streams.d)
    count = torch.zeros(streams.k, 1)
    for i in range(t - 1):
        pred, h = model.step(x[i], h, blocks, None if context is None else context(i))
        err = ((pred - x[i + 1]) ** 2) * live[i].unsqueeze(-1)
        sq += err.view(-1, streams.k, streams.d).sum(0)
        count += live[i].view(-1, streams.k).sum(0).unsqueeze(-1)
        restart = ~live[i]  # the next step starts a new episode
        if bool(restart.any()):
            h = torch.where(restart.unsqueeze(-1), model.init_hidden(x[i + 1]), h)
    return sq / count.clamp_min(1)


@torch.no_grad()
def open_loop_error(
    model: TransitionModel,
    layout: GroupLayout,
    observations: torch.Tensor,
    done: torch.Tensor,
    horizon: int,
    actions: torch.Tensor | None = None,
    streams: StreamLayout | None = None,
) -> torch.Tensor:
    """Open-loop prediction error per step and layout block ``[horizon, n_blocks]`` of ``model`` on
    delay-free data: from every state ``t`` of an episode (the model's recurrent state
    teacher-forced up to ``t``), rolled ``j = 1..horizon`` steps on its own predictions; row ``j - 1``
    is the squared error of step ``j`` against the truth, divided by each feature's variance in the
    data (per block and feature, over every state), averaged over the block's features and the
    starts whose roll stays inside their episode. Arguments as :func:`one_step_error`; ``streams``
    (default: the model's own) sets how blocks are grouped into streams.

    Example:
        >>> import torch
        >>> from torchrl_delay.filtering import DampedKinematic, ZeroOrderHold
        >>> from torchrl_delay.layouts import Block, GroupLayout, Segment
        >>> g = GroupLayout("agents", 1, 1, (Block("b", (Segment(0, 1),)),))
        >>> obs = torch.arange(8.0).view(1, 8, 1, 1)  # moves by 1 per step
        >>> done = torch.zeros(1, 8, dtype=torch.bool)
        >>> open_loop_error(ZeroOrderHold(), g, obs, done, 3).view(-1)  # j^2 / var
        tensor([0.1667, 0.6667, 1.5000])
        >>> open_loop_error(DampedKinematic(1.0), g, obs, done, 3).view(-1)  # wrong only from t = 0
        tensor([0.0238, 0.1111, 0.3000])
    """
    if streams is None:
        streams = StreamLayout(layout, joint=bool(getattr(model, "joint", False)))
    x, context, live = _prepared(model, layout, streams, observations, done, actions)
    t, s, d = x.shape
    k = streams.k
    blocks = torch.arange(k).repeat(s // k)
    hidden = _teacher_forced(model, x, blocks, context, live)
    starts = t - 1
    xs, hs = x[:starts].reshape(-1, d), torch.stack(hidden[:starts]).reshape(starts * s, -1)
    rows = torch.arange(starts).repeat_interleave(s)  # the start of each rolled row
    column = torch.arange(starts * s) % s  # the stream of each rolled row
    ok = torch.ones(starts * s, dtype=torch.bool)
    # per (block of the stream, feature), over every state of every receiver: [S, D] rows
    var = x.view(t, -1, k, d).var((0, 1)).clamp_min(1e-12).repeat(s // k, 1)
    contexts = None if context is None else torch.stack([context(i) for i in range(t - 1)])
    out = torch.zeros(horizon, layout.n_blocks)
    for j in range(1, horizon + 1):
        step = (rows + j - 1).clamp_max(t - 2)  # the step each row takes now
        ok = ok & (rows + j <= t - 1) & live.reshape(-1)[step * s + column]
        if not bool(ok.any()):
            break
        ctx = None if contexts is None else contexts[step, column]
        xs, hs = model.step(xs, hs, blocks.repeat(starts), ctx)
        target = x[(rows + j).clamp_max(t - 1), column]
        out[j - 1] = _per_block((xs - target) ** 2 / var[column], ok, streams, layout)
    return out


def _per_block(err: torch.Tensor, ok: torch.Tensor, streams: StreamLayout, layout) -> torch.Tensor:
    """Mean of ``err`` ``[R, D]`` over the rows ``ok``, per layout block (over its features)."""
    k, d = streams.k, streams.d
    sq = (err * ok.unsqueeze(-1)).view(-1, k, d).sum(0)
    count = ok.view(-1, k).sum(0).clamp_min(1).unsqueeze(-1)
    per_feature = streams.to_comm((sq / count).view(1, k, d)).view(-1)
    out = torch.zeros(layout.n_blocks).index_add_(0, layout.comm_block, per_feature)
    return out / torch.tensor(layout.block_sizes, dtype=torch.float32)


def _teacher_forced(model, x, blocks, context, live) -> list[torch.Tensor]:
    """The model's recurrent state before each step ``i`` of ``x`` ``[T, S, D]``, fed the true
    states (restarted at episode starts)."""
    hidden = [model.init_hidden(x[0])]
    for i in range(x.shape[0] - 1):
        _, h = model.step(x[i], hidden[-1], blocks, None if context is None else context(i))
        restart = ~live[i]
        if bool(restart.any()):
            h = torch.where(restart.unsqueeze(-1), model.init_hidden(x[i + 1]), h)
        hidden.append(h)
    return hidden


def _prepared(model, layout, streams, observations, done, actions):
    """Delay-free data as streams ``x`` ``[T, S, D]`` (absolute, circular features unwrapped along
    time), the model's known inputs per step and ``live`` ``[T, S]`` (a transition ``t -> t+1``)."""
    if layout.n_agents is None:
        observations = observations.unsqueeze(-2)
    b, t, a = observations.shape[:3]
    comm = layout.to_absolute(observations.float())  # [B, T, A, C]
    if streams.circular:  # unwrap circular features along time, as the filter's state is unwrapped
        steps = layout.wrap_difference(comm[:, 1:] - comm[:, :-1])
        comm = torch.cat([comm[:, :1], comm[:, :1] + steps.cumsum(1)], 1)
    x = streams.to_streams(comm)  # [B, T, A, K, D]
    x = x.permute(1, 0, 2, 3, 4).reshape(t, b * a * streams.k, streams.d)
    context = _known_inputs(model, layout, streams, observations, actions)
    live = (~done.bool()).permute(1, 0).repeat_interleave(a * streams.k, dim=1)  # [T, S]
    return x, context, live


def _known_inputs(model, layout: GroupLayout, streams: StreamLayout, observations, actions):
    """The model's known inputs of step ``i -> i + 1`` per stream, as a function of ``i`` (``None``
    when the model reads none): ``[local(i), local(i + 1)]`` and the action ``i``."""
    b, t, a = observations.shape[:3]
    parts = known_inputs_of(model)
    local = act = None
    if "local" in parts:  # the receiver's local features [T, S, L], repeated over its blocks
        local = observations[..., layout.local_index].float().permute(1, 0, 2, 3)
        local = local.reshape(t, b * a, -1).repeat_interleave(streams.k, dim=1)
    if "action" in parts:
        if actions is None:
            raise ValueError(
                "this model reads the receiver's actions: pass actions=[B, T, A, A_dim]."
            )
        act = actions.float().unsqueeze(-2) if layout.n_agents is None else actions.float()
        act = act.permute(1, 0, 2, 3).reshape(t, b * a, -1).repeat_interleave(streams.k, dim=1)
    if local is None and act is None:
        return None

    def context(i: int) -> torch.Tensor:
        ctx = [] if local is None else [local[i], local[i + 1]]
        return torch.cat(ctx + ([] if act is None else [act[i]]), -1)

    return context
