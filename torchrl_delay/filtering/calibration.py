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

__all__ = ["one_step_error"]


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
    if layout.n_agents is None:
        observations = observations.unsqueeze(-2)
    streams = StreamLayout(layout, joint=bool(getattr(model, "joint", False)))
    b, t, a = observations.shape[:3]
    comm = layout.to_absolute(observations.float())  # [B, T, A, C]
    if streams.circular:  # unwrap circular features along time, as the filter's state is unwrapped
        steps = layout.wrap_difference(comm[:, 1:] - comm[:, :-1])
        comm = torch.cat([comm[:, :1], comm[:, :1] + steps.cumsum(1)], 1)
    x = streams.to_streams(comm)  # [B, T, A, K, D]
    x = x.permute(1, 0, 2, 3, 4).reshape(t, b * a * streams.k, streams.d)
    context = _known_inputs(model, layout, streams, observations, actions)
    live = (~done.bool()).permute(1, 0).repeat_interleave(a * streams.k, dim=1)  # [T, S]
    blocks = torch.arange(streams.k).repeat(b * a)
    h = model.init_hidden(x[0])
    sq = torch.zeros(streams.k, streams.d)
    count = torch.zeros(streams.k, 1)
    for i in range(t - 1):
        pred, h = model.step(x[i], h, blocks, None if context is None else context(i))
        err = ((pred - x[i + 1]) ** 2) * live[i].unsqueeze(-1)
        sq += err.view(b * a, streams.k, streams.d).sum(0)
        count += live[i].view(b * a, streams.k).sum(0).unsqueeze(-1)
        restart = ~live[i]  # the next step starts a new episode
        if bool(restart.any()):
            h = torch.where(restart.unsqueeze(-1), model.init_hidden(x[i + 1]), h)
    return sq / count.clamp_min(1)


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
