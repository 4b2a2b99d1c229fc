"""Per-block model choice by evidence: each block predicted by the candidate that predicts it best.

A learned world model is not the best transition model of every block: a block that barely moves,
or moves with inertia the GRU did not learn, is predicted better by holding it or by extrapolating
its velocity, and a user cannot know in advance which. :func:`choose_per_block` measures each
candidate's **open-loop error** (:func:`~torchrl_delay.filtering.calibration.open_loop_error`: rolled
from the true state for 1 to ``horizon`` steps, the way the filter predicts between packets, with
``horizon`` the channel's largest delay: the predictions the filter will make) on delay-free data
the world model was not trained on, and builds a :class:`PerBlockChoice`: one
transition model that runs every candidate and takes, per block, the prediction of the one with the
lowest error. Its process noise is each chosen candidate's own. The choice and the errors are in
:attr:`PerBlockChoice.report`.

*Decision*: choose, not blend, because a blend weighted by the errors mixes a good prediction with
a bad one wherever the errors are close, and is no better than the better one where they are not;
the choice keeps the filter's recursion exactly that of one model per block. Another candidate
replaces the first (the world model) only where its error is lower by more than
:data:`TIE_MARGIN` (5 %): the errors are measured on a finite roll-out, and a block both predict
alike (a static obstacle, to float rounding) keeps the world model.

Example:
    >>> import torch
    >>> from torchrl_delay.filtering import DampedKinematic, ZeroOrderHold
    >>> from torchrl_delay.filtering.selection import PerBlockChoice
    >>> from torchrl_delay.layouts import Block, GroupLayout, Segment
    >>> g = GroupLayout("agents", 2, 1, (Block("a", (Segment(0, 1),)), Block("b", (Segment(1, 1),))))
    >>> m = PerBlockChoice(g, {"hold": ZeroOrderHold(), "kinematic": DampedKinematic(1.0)}, [0, 1])
    >>> x = torch.tensor([[1.0], [1.0]]); h = m.init_hidden(torch.zeros(2, 1))
    >>> m.step(x, h, torch.tensor([0, 1]))[0].tolist()  # block a held, block b extrapolated
    [[1.0], [2.0]]
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
from torch import nn

from torchrl_delay._utils import key_tuple
from torchrl_delay.filtering.calibration import open_loop_error
from torchrl_delay.filtering.models import TransitionModel, executed_actions
from torchrl_delay.filtering.streams import StreamLayout
from torchrl_delay.layouts.base import GroupLayout

__all__ = [
    "TIE_MARGIN",
    "PerBlockChoice",
    "choose_from_errors",
    "choose_per_block",
    "open_loop_errors",
    "rollout_data",
]

#: Relative margin by which another candidate must beat the first to be chosen for a block.
TIE_MARGIN = 0.05


class PerBlockChoice(TransitionModel):
    """Per layout block, the prediction of one of several candidate transition models.

    Args:
        layout: the group's layout.
        models: the candidates by name (at most one of them reads a context; a joint one makes the
            streams joint, the others work on any streams).
        choice: per layout block, the index of its candidate in ``models``.
        process_noise: per candidate, its ``Q`` ``[K, D]`` in the streams' layout (``None``: the
            model's own); the choice's ``Q`` takes each block's from its candidate.
        report: what the choice was based on (kept for the caller's records).
    """

    def __init__(
        self,
        layout: GroupLayout,
        models: Mapping[str, TransitionModel],
        choice: Sequence[int],
        process_noise: Sequence[torch.Tensor | None] | None = None,
        report: dict | None = None,
    ) -> None:
        super().__init__()
        self.names = list(models)
        self.models = nn.ModuleList(models.values())
        if len(choice) != layout.n_blocks or not all(0 <= c < len(self.models) for c in choice):
            raise ValueError(
                f"PerBlockChoice: choice needs one candidate index in [0, {len(self.models)}) per "
                f"block ({layout.n_blocks} blocks), got {list(choice)}."
            )
        readers = [m for m in self.models if int(getattr(m, "context_dim", 0))]
        if len(readers) > 1:
            raise ValueError("PerBlockChoice: at most one candidate may read a context.")
        self.context_dim = int(readers[0].context_dim) if readers else 0
        self.known_inputs = tuple(getattr(readers[0], "known_inputs", ())) if readers else ()
        self.joint = any(bool(m.joint) for m in self.models)
        learned = [m for m in self.models if m.layout_identity is not None]
        self.layout_identity = learned[0].layout_identity if learned else None
        self.streams, self._layout = StreamLayout(layout, joint=self.joint), layout
        per_feature = torch.tensor(list(choice), dtype=torch.float32)[layout.comm_block]
        self.register_buffer(
            "table",
            self.streams.to_streams(per_feature.view(1, -1)).view(self.streams.k, -1).long(),
        )
        self.choice = {b.name: self.names[c] for b, c in zip(layout.blocks, choice, strict=True)}
        self._noise = list(process_noise) if process_noise is not None else None
        self.report = dict(report or {}, choice=self.choice)
        self._hidden: list[int] = []
        #: candidates some block uses: the others are not run (their state is carried unchanged)
        self._used = [i in set(choice) for i in range(len(self.models))]

    def init_hidden(self, x0: torch.Tensor) -> torch.Tensor:
        parts = [m.init_hidden(x0) for m in self.models]
        self._hidden = [p.shape[-1] for p in parts]
        return torch.cat(parts, -1)

    def _mask(self, block: torch.Tensor) -> torch.Tensor:
        return self.table.index_select(0, block)  # [S, D]

    def step(self, x, h, block, context=None):
        hs = h.split(self._hidden or [0] * len(self.models), -1)
        mask = self._mask(block)
        x_next, h_next = None, []
        for i, (m, h_i) in enumerate(zip(self.models, hs, strict=True)):
            if self._used[i]:
                ctx = context if int(getattr(m, "context_dim", 0)) else None
                x_i, h_i = m.step(x, h_i, block, ctx)
                x_next = x_i if x_next is None else torch.where(mask == i, x_i, x_next)
            h_next.append(h_i)
        return x_next, torch.cat(h_next, -1)

    def jacobian_diag(self, x, h, block):
        hs = h.split(self._hidden or [0] * len(self.models), -1)
        jacs = [
            m.jacobian_diag(x, h_i, block) if used else None
            for m, h_i, used in zip(self.models, hs, self._used, strict=True)
        ]
        if all(j is None for j in jacs):
            return None
        mask, out = self._mask(block), torch.ones_like(x)
        for i, j in enumerate(jacs):
            if j is not None:
                out = torch.where(mask == i, j, out)
        return out

    def prepare(self) -> None:
        for m in self.models:
            m.prepare()

    def release(self) -> None:
        for m in self.models:
            m.release()

    def process_noise(self) -> torch.Tensor | None:
        noise = self._noise or [None] * len(self.models)
        qs = [
            m.process_noise() if q is None else q for m, q in zip(self.models, noise, strict=True)
        ]
        if any(q is None for q in qs):
            return None
        out = torch.zeros(self.table.shape)
        for i, q in enumerate(qs):
            q = torch.as_tensor(q, dtype=torch.float32)
            if self.joint and tuple(q.shape) == (
                self._layout.n_blocks,
                max(self._layout.block_sizes),
            ):
                q = StreamLayout(self._layout).to_comm(q).view(1, -1)  # per-block Q, joint streams
            out = torch.where(self.table == i, q.expand(self.table.shape), out)
        return out

    def extra_repr(self) -> str:
        return f"choice={self.choice}"


@torch.no_grad()
def choose_per_block(
    layout: GroupLayout,
    models: Mapping[str, TransitionModel],
    observations: torch.Tensor,
    done: torch.Tensor,
    *,
    horizon: int = 12,
    actions: torch.Tensor | None = None,
    process_noise: Sequence[torch.Tensor | None] | None = None,
) -> PerBlockChoice:
    """The :class:`PerBlockChoice` of ``models`` with, per block, the lowest open-loop error on
    ``observations`` ``[B, T, A, F]`` (``done`` ``[B, T]``, ``actions`` as for
    :func:`~torchrl_delay.filtering.one_step_error`) over 1 to ``horizon`` steps: give the
    channel's largest delay, the predictions the filter makes (:func:`open_loop_errors` and
    :func:`choose_from_errors` in two steps, to choose for several horizons from one measurement)."""
    errors = open_loop_errors(layout, models, observations, done, horizon, actions)
    return choose_from_errors(layout, models, errors, horizon, process_noise)


@torch.no_grad()
def open_loop_errors(
    layout: GroupLayout,
    models: Mapping[str, TransitionModel],
    observations: torch.Tensor,
    done: torch.Tensor,
    horizon: int,
    actions: torch.Tensor | None = None,
) -> dict[str, torch.Tensor]:
    """Each candidate's :func:`~torchrl_delay.filtering.calibration.open_loop_error`
    ``[horizon, n_blocks]``, on the streams of the choice (joint if a candidate is)."""
    streams = StreamLayout(layout, joint=any(bool(m.joint) for m in models.values()))
    return {
        name: open_loop_error(m, layout, observations, done, horizon, actions, streams)
        for name, m in models.items()
    }


def choose_from_errors(
    layout: GroupLayout,
    models: Mapping[str, TransitionModel],
    errors: Mapping[str, torch.Tensor],
    horizon: int,
    process_noise: Sequence[torch.Tensor | None] | None = None,
) -> PerBlockChoice:
    """The :class:`PerBlockChoice` from measured errors: per block, the candidate with the lowest
    mean error over steps ``1..horizon`` (by more than :data:`TIE_MARGIN` to replace the first;
    among the others, the earlier of equals)."""
    names = list(models)
    table = torch.stack([errors[n][:horizon].mean(0) for n in names])  # [candidates, blocks]
    best = table.argmin(0)
    # another candidate only where it is clearly better than the first (not float noise)
    clearly = table.min(0).values < (1 - TIE_MARGIN) * table[0] - 1e-9
    choice = torch.where(clearly, best, 0).tolist()
    report = {
        "horizon": horizon,
        "open_loop_error": {
            b.name: {n: float(table[i, k]) for i, n in enumerate(names)}
            for k, b in enumerate(layout.blocks)
        },
    }
    return PerBlockChoice(layout, models, choice, process_noise, report)


def rollout_data(td, g: GroupLayout, action_classes: int | None = None, actions: bool = False):
    """Delay-free data of group ``g`` from a TorchRL rollout ``td`` ``[B, T]`` for
    :func:`choose_per_block`: the true observations of states ``0..T`` ``[B, T + 1, ...]``,
    ``done`` ``[B, T + 1]`` (state ``t`` ends its episode) and, with ``actions``, the executed
    action ``t`` (``0..T-1``, the last repeated) moving state ``t`` to ``t + 1``, encoded."""

    def get(*key):
        return td.get(tuple(k for part in key for k in key_tuple(part)))

    truth = g.key("true_observation")
    first = get(truth) if truth in td.keys(True) else get(g.obs_key)
    obs = torch.cat([first[:, :1], get("next", truth)], 1)
    done = get("next", "done").reshape(*td.shape, -1).any(-1)
    done = torch.cat([torch.zeros_like(done[:, :1]), done], 1)
    if not actions:
        return obs, done, None
    action = executed_actions(td, g, action_classes)
    return obs, done, torch.cat([action, action[:, -1:]], 1)
