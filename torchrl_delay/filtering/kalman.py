"""The Kalman recursion of the belief filter, batched over streams, with its state as named buffers.

:class:`KalmanStreams` is the filter of ``S`` streams (see :mod:`~torchrl_delay.filtering.streams`):
per stream a state ``(x̂, P, h)`` (the block's features in absolute coordinates, a diagonal
covariance, the transition model's recurrent state) kept on a short **trajectory** ring over the
channel's stamp window (the last ``M = max_delay + 1`` stamps plus the one before), with the packets
received for each stamp. The entry at the newest packet's stamp is the *verified* state; the entries
after it are the open-loop *roll-out* from it, which never overwrites the verified state. Each control
step (:meth:`KalmanStreams.advance`):

1. the ring advances one stamp (regime C, outage, is only this: the roll-out is extended);
2. the packets that arrived are stored at their stamps; NaN/inf packets are skipped and counted;
3. from the oldest new packet on, the trajectory is re-computed stamp by stamp
   (:mod:`~torchrl_delay.filtering.rollout`): predict one step from the previous entry
   (``x = f(x, h)``, ``P = J² P + Q``, ``J = I`` unless the model gives its diagonal), then a Kalman
   update with ``H = I`` where a packet of that stamp was received (:func:`kalman_update`:
   ``K = P / (P + R)``, elementwise, no matrix inverse). Regime A (a timely packet) is one update;
   regime B (several packets in one step) is several, in timestamp order.

Noise: ``Q`` per block and feature (the world model's one-step error, or given); ``R`` per block and
feature (see :class:`~torchrl_delay.filtering.transform.BeliefFilter`'s ``measurement_noise``). ``P``
is capped at ``R + covariance_cap · Q`` (a packet's own error plus a hundred steps of open-loop drift
by default): beyond that the next packet is trusted almost fully anyway, and ``P`` stays bounded in
long outages. *Decision*: ``R`` is part of the cap, because an episode starts at ``P = R`` and a cap
below it (a noisy channel, a small ``Q``) would cut that uncertainty at the first step and freeze
the estimate at the reset packet. At an episode
start ``x̂`` is the reset packet, ``P = R`` and ``h`` the model's initial state. ``standalone=True`` is
the paper's noise ablation ("GRU alone"): a packet resets the state (``x̂ = z``, ``P = R``) instead of
a Kalman update.

*Joint streams* hold several layout blocks each: the packet mask is kept per feature, so each block's
packet updates only its own features at its own stamp, and the newest stamp used is kept per block.

*Receiver context*: a model that reads known inputs gets, at every step from stamp ``s - 1`` to ``s``,
the receiver's own local features at both stamps and its executed action into ``s``; both are kept in
rings beside the trajectory (one row per receiver, shared by its blocks), so re-walks from an old
stamp see the inputs of that stamp.

Example:
    >>> import torch
    >>> from torchrl_delay.filtering.kalman import kalman_update
    >>> x, P, z = torch.zeros(1, 2), torch.ones(1, 2), torch.ones(1, 2)
    >>> R = torch.tensor([[1.0, 0.0]])  # the second feature's packet is exact
    >>> kalman_update(x, P, z, R, (R == 0).float())
    (tensor([[0.5000, 1.0000]]), tensor([[0.5000, 0.0000]]))
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from torchrl_delay.filtering.models import TransitionModel
from torchrl_delay.filtering.streams import StreamLayout

__all__ = ["CircularFeatures", "KalmanStreams", "StreamConstants", "kalman_update"]


@dataclass(frozen=True)
class CircularFeatures:
    """Circular (angle-like) features of the streams ``[S', D]``: innovations are wrapped to
    ``[-period/2, period/2)`` where ``circular`` is set; ``period`` is 1 elsewhere (never divides by 0).
    """

    circular: torch.Tensor
    period: torch.Tensor
    half: torch.Tensor

    def wrap(self, innovation: torch.Tensor) -> torch.Tensor:
        wrapped = torch.remainder(innovation + self.half, self.period) - self.half
        return torch.where(self.circular, wrapped, innovation)

    def rows(self, index: torch.Tensor) -> CircularFeatures:
        return CircularFeatures(
            self.circular.index_select(0, index),
            self.period.index_select(0, index),
            self.half.index_select(0, index),
        )


def kalman_update(
    x: torch.Tensor,
    P: torch.Tensor,
    z: torch.Tensor,
    R: torch.Tensor,
    exact: torch.Tensor,
    circular: CircularFeatures | None = None,
    standalone: bool = False,
    features: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The elementwise Kalman update (``H = I``) of states ``x`` ``[S', D]`` by packets ``z``.

    ``exact`` is 1 where ``R = 0`` (0 elsewhere): the gain ``(P + e) / (P + e + R)`` is exactly
    ``P / (P + R)`` where ``R > 0`` and exactly 1 where ``R = 0``, without branches. ``standalone``
    resets to the packet (``x = z``, ``P = R``). ``features`` ``[S', D]`` (joint streams): only these
    features are updated, the others keep their prediction.
    """
    innovation = z - x
    if circular is not None:
        innovation = circular.wrap(innovation)
    if standalone:
        x_new, P_new = x + innovation, R.expand_as(P).clone()
    else:
        pe = P + exact
        gain = pe / (pe + R)
        # the same operation order as the textbook form (bit-compatible with the reference)
        x_new, P_new = x + gain * innovation, (1 - gain) * P
    if features is None:
        return x_new, P_new
    return torch.where(features, x_new, x), torch.where(features, P_new, P)


@dataclass(frozen=True)
class StreamConstants:
    """Per-stream constants ``[S, D]`` of the recursion (streams in (env, receiver, block) order).
    A gathered subset of streams takes the same rows (``index_select``)."""

    process_noise: torch.Tensor  # Q
    measurement_noise: torch.Tensor  # R
    cap: torch.Tensor  # covariance_cap · Q + R
    exact: torch.Tensor  # 1 where R = 0
    circular: CircularFeatures | None
    block: torch.Tensor  # [S] the block (within a receiver) of each stream
    window: int  # M
    #: ring slot of window position i when the current stamp is at ring slot p: [M + 1, M]
    slot_index: torch.Tensor
    positions: torch.Tensor  # [M, 1] window positions 0..M-1
    positions_1: torch.Tensor  # [M, 1] uint8 1..M
    reverse_positions: torch.Tensor  # [M, 1] uint8 M..1

    @classmethod
    def build(
        cls,
        q: torch.Tensor,
        R: torch.Tensor,
        covariance_cap: float,
        period: torch.Tensor | None,
        receivers: int,
        window: int,
    ) -> StreamConstants:
        """``q``, ``R`` and ``period`` per block ``[K, D]``, repeated over ``receivers``."""
        k, device = q.shape[0], q.device

        def rows(t: torch.Tensor) -> torch.Tensor:
            return t.expand(receivers, *t.shape).reshape(-1, t.shape[-1])

        q_s, R_s = rows(q), rows(R)
        circular = None
        if period is not None:
            safe = torch.where(period > 0, period, 1.0)
            circular = CircularFeatures(rows(period > 0), rows(safe), rows(safe / 2))
        m = window
        slot_index = (
            torch.arange(m + 1, device=device).view(-1, 1)
            - (m - 1)
            + torch.arange(m, device=device)
        ) % (m + 1)
        return cls(
            process_noise=q_s,
            measurement_noise=R_s,
            cap=covariance_cap * q_s + R_s,
            exact=(R_s == 0).to(q.dtype),
            circular=circular,
            block=torch.arange(k, device=device).repeat(receivers),
            window=m,
            slot_index=slot_index,
            positions=torch.arange(m, device=device).view(m, 1),
            positions_1=torch.arange(1, m + 1, dtype=torch.uint8, device=device).view(m, 1),
            reverse_positions=torch.arange(m, 0, -1, dtype=torch.uint8, device=device).view(m, 1),
        )

    def update(self, x, P, z, index=None, standalone=False, features=None):
        """:func:`kalman_update` of all streams, or of the streams ``index`` (gathered rows)."""
        if index is None:
            R, exact, circular = self.measurement_noise, self.exact, self.circular
        else:
            R = self.measurement_noise.index_select(0, index)
            exact = self.exact.index_select(0, index)
            circular = None if self.circular is None else self.circular.rows(index)
        return kalman_update(x, P, z, R, exact, circular, standalone, features)


class KalmanStreams(nn.Module):
    """The trajectory ring of ``S`` streams and the bookkeeping of one control step.

    Args:
        envs: ``N``, environments.
        receivers: ``A``, receivers per environment (``S = N·A·K`` streams).
        layout: the group's :class:`~torchrl_delay.filtering.streams.StreamLayout` (``K`` streams
            per receiver of ``D`` features, each holding ``blocks`` layout blocks).
        hidden_dim: ``H``, the model's recurrent state.
        constants: the recursion's :class:`StreamConstants`.
        local_dim / action_dim: the receivers' known inputs kept for the model (0: none).
        commands: the receivers' last commands kept for a look-ahead (0: none).
        propagated: keep each step's frozen affine map (``rollout="propagated"``).

    Buffers (ring ``[M + 1, S, ...]``, ring slot :attr:`ring` is the current stamp): ``estimate``,
    ``covariance``, ``hidden``, ``packet`` (the packet stored at each stamp), ``has_packet``
    (``[M + 1, S]``), ``packet_features`` (joint streams: which features hold a packet), ``offset``
    and ``jacobian`` (propagated roll-out), ``local`` and ``action`` (the receivers' known inputs,
    ``[M + 1, N·A, ...]``), ``commands`` (``[lookahead, N·A, A_dim]``), ``newest`` (stamp of the newest
    packet used per stream and block) and ``stamp`` (the current stamp of each stream).
    """

    def __init__(
        self,
        envs: int,
        receivers: int,
        layout: StreamLayout,
        hidden_dim: int,
        constants: StreamConstants,
        *,
        local_dim: int = 0,
        action_dim: int = 0,
        commands: int = 0,
        propagated: bool = False,
    ) -> None:
        super().__init__()
        n, a, k, blocks = envs, receivers, layout.k, layout.blocks
        r, s, d = constants.window + 1, n * a * k, layout.d
        like = constants.process_noise
        dev, dtype = like.device, like.dtype

        def zeros(*size, dtype=dtype):
            return torch.zeros(*size, device=dev, dtype=dtype)

        self.shape, self.blocks, self.const, self.layout = (n, a, k), blocks, constants, layout
        self.register_buffer("estimate", zeros(r, s, d))
        self.register_buffer("covariance", zeros(r, s, d))
        self.register_buffer("hidden", zeros(r, s, hidden_dim))
        self.register_buffer("packet", zeros(r, s, d))
        self.register_buffer("has_packet", zeros(r, s, dtype=torch.bool))
        self.register_buffer(
            "packet_features", zeros(r, s, d, dtype=torch.bool) if blocks > 1 else None
        )
        self.register_buffer("offset", zeros(r, s, d) if propagated else None)
        self.register_buffer("jacobian", None)  # allocated by the first model that gives one
        self.register_buffer("local", zeros(r, n * a, local_dim) if local_dim else None)
        self.register_buffer("action", zeros(r, n * a, action_dim) if action_dim else None)
        self.register_buffer(
            "commands", zeros(commands, n * a, action_dim) if commands and action_dim else None
        )
        self.register_buffer("newest", zeros(s * blocks, dtype=torch.long))
        self.register_buffer("stamp", zeros(s, dtype=torch.long))
        self.has_context = bool(local_dim or action_dim)
        self.propagated = propagated
        self.ring = 0  # slot of the current stamp
        self.held: tuple[torch.Tensor, torch.Tensor] | None = None  # horizon: last shown (x, P)
        self.skipped = 0  # packets with NaN/inf values
        self.model_steps = 0  # stream-steps of the transition model (the GRU's work)
        self.propagated_steps = 0  # stream-steps re-walked with a frozen affine map (no model)
        self.stream_steps = 0  # stream-control-steps filtered
        self.receiver_steps = 0  # receiver-control-steps filtered (N·A per control step)

    @property
    def n_streams(self) -> int:
        return self.estimate.shape[1]

    def slots(self) -> list[int]:
        """Ring slot of each window position, oldest first (the last is the current stamp)."""
        m, r = self.const.window, self.const.window + 1
        return [(self.ring - (m - 1) + i) % r for i in range(m)]

    def context(self, prev: int, slot: int) -> torch.Tensor:
        """The known inputs of a model step from ring slot ``prev`` to ``slot``, per stream
        ``[S, W]``: ``[local(prev), local(slot)]`` and the action into ``slot``, each receiver's row
        repeated over its streams."""
        return self.known_inputs(prev, slot, None if self.action is None else self.action[slot])

    def known_inputs(self, prev: int, slot: int, action: torch.Tensor | None) -> torch.Tensor:
        """``[local(prev), local(slot)]`` and ``action`` ``[N·A, A_dim]`` (``None``: none), each
        receiver's row repeated over its streams."""
        parts = [] if self.local is None else [self.local[prev], self.local[slot]]
        if action is not None:
            parts.append(action)
        return torch.cat(parts, -1).repeat_interleave(self.shape[2], 0)

    # ------------------------------------------------------------------ reset
    def reset(
        self,
        x0: torch.Tensor,
        model: TransitionModel,
        starting: torch.Tensor,
        local: torch.Tensor | None,
    ) -> None:
        """Start the episodes of the streams ``starting`` ``[S]`` (bool) at the reset packet ``x0``
        ``[S, D]``, the model's initial hidden state, the receivers' local features ``local``
        ``[N·A, L]``. A non-finite block of the reset packet starts at 0 with the largest
        covariance, so the first valid packet is trusted fully; it is counted like any skipped
        packet."""
        c, p, s1 = self.const, self.ring, starting.view(-1, 1)
        bad_block = self.layout.block_any(~torch.isfinite(x0))  # [S, blocks]
        bad = self.layout.features(bad_block)
        x0 = torch.where(bad, torch.zeros_like(x0), x0)
        h0 = model.init_hidden(x0)
        self.skipped += int((bad_block & s1).sum())
        P0 = torch.where(bad, c.cap, c.measurement_noise)
        self.estimate[p] = torch.where(s1, x0, self.estimate[p])
        self.covariance[p] = torch.where(s1, P0, self.covariance[p])
        self.hidden[p] = torch.where(s1, h0, self.hidden[p])
        receivers = starting.view(-1, self.shape[2])[:, :1]  # [N·A, 1]
        if self.local is not None:
            self.local[p] = torch.where(receivers, local, self.local[p])
        if self.action is not None:  # no action led to an episode's first stamp
            self.action[p] = self.action[p].masked_fill(receivers, 0)
        if self.commands is not None:  # no command in flight at an episode start
            self.commands = self.commands.masked_fill(receivers.view(1, -1, 1), 0)
        self.has_packet &= ~starting.view(1, -1)
        if self.packet_features is not None:
            self.packet_features &= ~starting.view(1, -1, 1)
        self.newest = self.newest.masked_fill(starting.repeat_interleave(self.blocks), 0)
        self.stamp = self.stamp.masked_fill(starting, 0)

    # ------------------------------------------------------------------ one control step
    def begin_step(self, local: torch.Tensor | None, action: torch.Tensor | None) -> int:
        """Advance the ring to the current stamp (nothing stored there yet), with the receivers'
        local features at it and their executed actions into it; returns its slot."""
        self.ring = p = (self.ring + 1) % (self.const.window + 1)
        self.has_packet[p] = False
        if self.packet_features is not None:
            self.packet_features[p] = False
        if self.local is not None:
            self.local[p] = local
        if self.action is not None:
            self.action[p] = action
        return p

    def store(self, z: torch.Tensor, block_mask: torch.Tensor) -> tuple:
        """Store this step's packets (window ``[M, S, D]``, per-block mask ``[M, S, blocks]``) at
        their stamps. Returns ``(any packet kept [M, S], per-block mask kept [M, S, blocks], held)``,
        ``held`` ``[M, S]`` the stamps that held a packet before this step (joint streams; else
        ``None``)."""
        if self.packet_features is None:
            kept = self._store_streams(z, block_mask.squeeze(-1))
            return kept, kept.unsqueeze(-1), None
        held = self.has_packet.index_select(0, self.const.slot_index[self.ring])
        return (*self._store_joint(z, block_mask), held)

    def _store_streams(self, z: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Per-block streams. *Decision*: sparse, because a few packets per stream arrive out of the
        ``M`` window slots, so only those are checked and moved (window -> ring index)."""
        s_all, d = z.shape[1], z.shape[-1]
        arrived = mask.reshape(-1).nonzero().squeeze(-1)  # window coordinates i * S + s
        zs = z.reshape(-1, d).index_select(0, arrived)
        # skip packets that carry NaN/inf: they never reach the state (one reduction: a NaN/inf
        # feature makes the sum non-finite; so would finite features summing past ~3e38)
        ok = torch.isfinite(zs.sum(-1))
        n_bad = int(arrived.numel() - ok.sum())
        if n_bad:
            self.skipped += n_bad
            mask = mask.clone(memory_format=torch.contiguous_format)
            mask.view(-1).index_fill_(0, arrived[~ok], False)
            arrived, zs = arrived[ok], zs[ok]
        i_win = torch.div(arrived, s_all, rounding_mode="floor")
        ring = arrived + (self.const.slot_index[self.ring].index_select(0, i_win) - i_win) * s_all
        self.packet.view(-1, d).index_copy_(0, ring, zs)
        self.has_packet.view(-1).index_fill_(0, ring, True)
        return mask

    def _store_joint(self, z: torch.Tensor, block_mask: torch.Tensor):
        """Joint streams: each block's packet at its own stamp, beside the packets of other blocks
        stored there before. *Decision*: dense over the window (``[M, S, C]`` selects), because a
        receiver's blocks arrive at different stamps and a stamp's stored packets must keep the
        earlier blocks."""
        streams = self.layout
        finite = ~streams.block_any(~torch.isfinite(z))  # [M, S, blocks]
        n_bad = int((block_mask & ~finite).sum())
        if n_bad:
            self.skipped += n_bad
            block_mask = block_mask & finite
        fmask = streams.features(block_mask)  # [M, S, D]
        slots = self.const.slot_index[self.ring]
        self.packet[slots] = torch.where(fmask, z, self.packet[slots])
        self.packet_features[slots] = self.packet_features[slots] | fmask
        kept = block_mask.any(-1)
        self.has_packet[slots] = self.has_packet[slots] | kept
        return kept, block_mask

    # ------------------------------------------------------------------ what the policy sees
    def shown(self, horizon: int | None) -> tuple[torch.Tensor, torch.Tensor]:
        """The estimate and covariance ``[S, D]`` shown now: the current stamp's, or with a
        ``horizon`` the entry at ``min(t, newest + horizon)`` (held once it has left the ring)."""
        p = self.ring
        if horizon is None:
            return self.estimate[p], self.covariance[p]
        r, s_all, d = self.estimate.shape
        newest = self.layout.features(self.newest.view(s_all, self.blocks))  # per feature [S, D]
        lag = (self.stamp.view(-1, 1) - newest - horizon).clamp_min(0)  # steps behind now
        slot = (p - lag.clamp_max(r - 1)) % r
        index = slot.expand(s_all, d).unsqueeze(0)
        x = self.estimate.gather(0, index).squeeze(0)
        P = self.covariance.gather(0, index).squeeze(0)
        if self.held is not None and self.held[0].shape == x.shape:
            inside = lag < r
            x = torch.where(inside, x, self.held[0])
            P = torch.where(inside, P, self.held[1])
        self.held = (x, P)
        return x, P

    @torch.no_grad()
    def look_ahead(self, model: TransitionModel, steps: int, x, P):
        """Roll ``(x, P)`` ``steps`` model steps past now with the receivers' commands in flight
        (local features held at now)."""
        p, h, c = self.ring, self.hidden[self.ring], self.const
        model.prepare()
        try:
            for j in range(steps):
                ctx = None
                if self.has_context:
                    command = None if self.commands is None else self.commands[j]
                    ctx = self.known_inputs(p, p, command)
                x, h = model.step(x, h, c.block, ctx)
                P = torch.minimum(P + c.process_noise, c.cap)
        finally:
            model.release()
        return x, P

    def push_command(self, command: torch.Tensor) -> None:
        """The command issued at the previous step joins the look-ahead's ring (oldest first)."""
        self.commands = torch.cat([self.commands[1:], command.unsqueeze(0)])

    def statistics(self) -> dict[str, int]:
        return {
            "skipped_non_finite": self.skipped,
            "model_steps": self.model_steps,
            "stream_steps": self.stream_steps,
            "receiver_steps": self.receiver_steps,
            "propagated_steps": self.propagated_steps,
        }
