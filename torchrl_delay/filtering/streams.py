"""Streams: how the belief filter, the Q calibration and the world model index communicated blocks.

A *stream* is what one filter recursion runs on. Per-block streams (the default) are (environment,
receiver, block) triples, each holding one block padded to the largest block size; joint streams are
(environment, receiver) pairs holding the receiver's whole communicated vector, for a joint receiver
model (:attr:`TransitionModel.joint <torchrl_delay.filtering.models.TransitionModel.joint>`).
:class:`StreamLayout` converts between the layout's communicated vector ``[..., C]`` and streams
``[..., K, D]``.
"""

from __future__ import annotations

import torch

from torchrl_delay._utils import check_bool
from torchrl_delay.layouts.base import GroupLayout

__all__ = ["StreamLayout"]


class StreamLayout:
    """Block ⇄ stream re-indexing for one group: ``[.., C]`` ⇄ ``[.., K, D]``.

    Per-block streams (the default) hold one block each, padded to the largest block ``D``; with
    ``joint=True`` a receiver's stream holds its whole communicated vector (``K = 1``, ``D = C``,
    no padding) for a joint receiver model (:attr:`TransitionModel.joint
    <torchrl_delay.filtering.models.TransitionModel.joint>`). ``blocks`` is the number of layout
    blocks one stream holds (1 or the group's ``K``) and ``feature_block`` ``[D]`` the block
    (within its stream) of each state feature, so a per-block packet mask ``[..., blocks]`` becomes a
    per-feature one with :meth:`features`. Shared by the filter, the Q calibration and the world
    model, so all three see streams alike.

    Example:
        >>> from torchrl_delay.layouts import get_layout
        >>> s = StreamLayout(get_layout("vmas/balance")["agents"])
        >>> (s.k, s.d), s.to_streams(torch.zeros(5, 12)).shape
        ((2, 6), torch.Size([5, 2, 6]))
        >>> j = StreamLayout(get_layout("vmas/balance")["agents"], joint=True)
        >>> (j.k, j.d, j.blocks), j.feature_block.tolist()
        ((1, 12, 2), [0, 0, 0, 0, 0, 0, 1, 1, 1, 1, 1, 1])
    """

    def __init__(self, g: GroupLayout, joint: bool = False) -> None:
        sizes = g.block_sizes
        self.joint = check_bool(joint, "joint", "StreamLayout")
        feature_block = torch.zeros(g.comm_dim, dtype=torch.long)
        for k, sl in enumerate(g.block_slices):
            feature_block[sl] = k
        if self.joint:
            self.k, self.d, self.blocks = 1, g.comm_dim, len(sizes)
            index = torch.arange(g.comm_dim).view(1, -1)
            self.feature_block = feature_block
        else:
            self.k, self.d, self.blocks = len(sizes), max(sizes), 1
            index = torch.full(
                (self.k, self.d), g.comm_dim, dtype=torch.long
            )  # pad -> an extra zero column
            for k, sl in enumerate(g.block_slices):
                index[k, : sl.stop - sl.start] = torch.arange(sl.start, sl.stop)
            self.feature_block = torch.zeros(self.d, dtype=torch.long)
        self.index = index.view(-1)
        self.valid = (index < g.comm_dim).view(-1)
        self.valid_index = self.valid.nonzero().squeeze(-1)  # positions in [K*D] of the C features
        self.equal = self.joint or len(set(sizes)) == 1
        self.period = self.to_streams(g.comm_period)  # [K, D], 0 for non-circular (and padding)
        self.circular = bool((self.period > 0).any())

    def features(self, block_mask: torch.Tensor) -> torch.Tensor:
        """A per-block mask ``[..., blocks]`` as a per-feature one ``[..., D]``."""
        if self.blocks == 1:
            return block_mask.expand(*block_mask.shape[:-1], self.d)
        return block_mask.index_select(-1, self.feature_block.to(block_mask.device))

    def block_any(self, feature_mask: torch.Tensor) -> torch.Tensor:
        """``[..., D]`` → ``[..., blocks]``: whether any feature of each block is set."""
        if self.blocks == 1:
            return feature_mask.any(-1, keepdim=True)
        out = feature_mask.new_zeros(*feature_mask.shape[:-1], self.blocks, dtype=torch.float32)
        index = self.feature_block.to(feature_mask.device)
        return out.index_add_(-1, index, feature_mask.float()) > 0

    def to_streams(self, comm: torch.Tensor) -> torch.Tensor:
        """``[..., C]`` → ``[..., K, D]``."""
        if self.equal:
            return comm.reshape(*comm.shape[:-1], self.k, self.d)
        padded = torch.cat([comm, comm.new_zeros(*comm.shape[:-1], 1)], -1)
        return padded.index_select(-1, self.index.to(comm.device)).view(
            *comm.shape[:-1], self.k, self.d
        )

    def to_comm(self, streams: torch.Tensor) -> torch.Tensor:
        """``[..., K, D]`` → ``[..., C]``."""
        flat = streams.reshape(*streams.shape[:-2], self.k * self.d)
        if self.equal:
            return flat
        return flat.index_select(-1, self.valid_index.to(streams.device))
