"""Roll-out strategies: how a step's trajectory is re-computed from its oldest new packet to now.

Both strategies walk the same :class:`WalkPlan` over the window positions of a
:class:`~torchrl_delay.filtering.kalman.KalmanStreams` and apply the same Kalman updates; they
differ in how a stamp's prediction is re-computed.

``"exact"`` (:class:`ExactRollout`, the paper's Algorithm 1) re-runs the model from the verified
state to now whenever a packet moves it: ``d`` model steps per stream and control step at a fixed
delay ``d``.

``"propagated"`` (:class:`PropagatedRollout`) is the delayed-measurement extrapolation of Alexander
(1991) / Larsen et al. (1998) with the filter's own Jacobian: the trajectory is *one* prediction
chain per stream, and the model runs exactly **once** per stream and control step, at the current
stamp. *Decision*: when the chain reaches a stamp ``s`` (``s`` is "now"), the model step that
produced it is stored as its local affine map ``x[s] = J[s] ⊙ x[s-1] + b[s]`` with
``b[s] = f(x_lin, h) - J[s] ⊙ x_lin`` (``x_lin`` the state it was run from, ``J = I`` unless the
model gives its diagonal Jacobian). A re-walk of older stamps uses these frozen maps instead of the
model: a Kalman correction ``δ`` at stamp ``s`` reaches every later stamp through the product of the
frozen ``J`` (with the default identity, the same ``δ`` is added to every later chain state),
covariances follow ``P = J² P + Q`` exactly as in the exact mode, packets are processed in timestamp
order with the same gains, and late (overtaking) packets are re-filtered the same way. Only the
current stamp runs the model, from the *corrected* previous state. Consequences:

* the GRU hidden state is the chain's own: a correction never re-runs the GRU, so ``h`` at a stamp is
  the one computed when that stamp was "now", and the next step continues from it;
* for a model whose map is affine in ``x`` with ``h`` independent of ``x`` (zero-order hold,
  ``x + c``, :class:`~torchrl_delay.filtering.models.DiagonalLinear`) both modes give the same
  estimates up to float rounding; for the GRU they differ by the linearisation error
  (``benchmarks/filter_rmse.py --rollout both``). That error is not small: the GRU carries its
  dynamics (velocities) in ``h`` and in the increments it produced from the uncorrected chain, and a
  correction reaches neither. On VMAS balance with the shipped world model (fixed delay 6, 16
  envs x 80 steps) the RMSE vs truth is 0.031 against the exact mode's 0.018 (stale 0.038) with
  the default measurement noise of a noise-free channel, and 0.028 against 0.018 with
  ``R = 0.4 Q``: the fuller the correction, the more the frozen increments miss it. A dense
  one-step Jacobian (finite differences, ``h`` fixed) did not close the gap, so it is not offered.
  Use this mode where ``d`` GRU steps per control step do not fit the budget, the exact mode where
  accuracy matters;
* standalone + propagated sets the chain to the packet at its stamp and carries the offset to now
  through the frozen maps; during an outage the chain is extended by one model step per control step.

The plan (:func:`plan_walk`) keeps the exact mode's work to what changed: a stream is re-filtered
from its own oldest new packet on (or, with nothing new, only at the current stamp: the cached
roll-out is extended by one model step, not re-rolled), and at every window position the model runs
once on the streams that need it (gathered when they are not all of them). A packet's stamp never
held a packet before (per-block streams), so the entry stored there is exactly the prediction from
the entry before it: the oldest new packet costs a Kalman update, no model step. With a fixed delay
``d`` a stream costs ``d`` model steps per control step, with nothing received one; the other streams
keep their cached values bit for bit. The sequential model steps per control step are at most ``M``,
never a function of the number of streams or packets. A joint stream's stamp may already hold
another block's packet from an earlier step: its entry is then the updated one, so it is
re-predicted. With overtaking packets (``fifo=False`` in the channel) a packet older than the
verified stamp is inserted at its stamp and the trajectory is re-filtered from there (it is always
within the window: no packet arrives more than ``max_delay`` steps after its stamp).

Example:
    >>> from torchrl_delay.filtering.rollout import ROLLOUTS
    >>> sorted(ROLLOUTS)
    ['exact', 'propagated']
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from torchrl_delay.filtering.kalman import KalmanStreams
from torchrl_delay.filtering.models import TransitionModel

__all__ = ["ROLLOUTS", "ExactRollout", "PropagatedRollout", "WalkPlan", "plan_walk"]


@dataclass
class WalkPlan:
    """What one control step re-computes, per window position ``i`` (oldest first)."""

    slots: list[int]  # ring slot of each position (the last: the current stamp)
    active: list[int]  # streams walked at each position
    predicted: list[int]  # streams whose entry is re-predicted there
    updated: list[int]  # streams holding a packet there
    run: torch.Tensor  # [M, S] re-predicted streams
    has_packet: torch.Tensor  # [M, S] walked streams holding a packet


def plan_walk(
    state: KalmanStreams, kept: torch.Tensor, block_mask: torch.Tensor, held, t: torch.Tensor
) -> WalkPlan:
    """The walk of this step from the packets kept (``[M, S]``, per block ``[M, S, blocks]``),
    ``held`` (joint streams: the stamps holding a packet before this step) and ``t`` ``[S]``, the
    current episode step of each stream. Also records ``newest`` and ``stamp`` in ``state``."""
    c = state.const
    m = c.window
    state.stamp = t
    # newest packet per (stream, block) and oldest new packet per stream, as uint8 maxima over the
    # window (a reduction over the leading dim vectorises; argmax over it is ~10x slower at 6k
    # streams)
    last = (block_mask.view(torch.uint8) * c.positions_1.view(m, 1, 1)).amax(0).view(-1)  # 0: none
    t_b = t if state.blocks == 1 else t.repeat_interleave(state.blocks)
    state.newest = torch.maximum(state.newest, torch.where(last > 0, t_b - m + last, -1))
    own_first = m - (kept.view(torch.uint8) * c.reverse_positions).amax(0).long()  # m: none new
    start = torch.maximum(own_first.clamp_max(m - 1), (m - t).clamp_min(0))  # [S]
    # the start holds a packet of an older stamp: its prediction is stored (the current stamp's
    # entry is new: always predicted), unless a joint stream's stamp held another block's packet
    cached = (start == own_first) & (start < m - 1)
    if held is not None:
        cached &= ~held.gather(0, start.view(1, -1)).squeeze(0)
    pos = c.positions
    active = pos >= start.view(1, -1)  # [M, S]
    run = active & ~(cached.view(1, -1) & (pos == start.view(1, -1)))
    has_packet = active & state.has_packet.index_select(0, c.slot_index[state.ring])
    counts = torch.stack([active.sum(1), run.sum(1), has_packet.sum(1)]).tolist()  # one sync
    return WalkPlan(state.slots(), *counts, run, has_packet)


class ExactRollout:
    """Re-run the model from each stream's oldest new packet to now (see the module docstring).

    Args:
        standalone: reset to each packet instead of a Kalman update (the "GRU alone" ablation).
        trace: when a list, every model call appends its batch size (the benchmark's compute floor).
    """

    name = "exact"

    def __init__(self, standalone: bool = False) -> None:
        self.standalone = standalone
        self.trace: list[int] | None = None

    @torch.no_grad()
    def walk(self, state: KalmanStreams, model: TransitionModel, plan: WalkPlan) -> None:
        """Re-filter the window positions of ``plan``."""
        state.stream_steps += state.n_streams
        state.receiver_steps += state.shape[0] * state.shape[1]
        has_jac = type(model).jacobian_diag is not TransitionModel.jacobian_diag
        r, now = state.const.window + 1, len(plan.slots) - 1
        model.prepare()
        try:
            for i, slot in enumerate(plan.slots):
                if plan.active[i] == 0:
                    continue
                prev = (slot - 1) % r
                if plan.predicted[i]:
                    self.predict(state, model, plan, i, slot, prev, has_jac, i == now)
                if plan.updated[i]:
                    self.update(state, slot, plan.has_packet[i], plan.updated[i])
        finally:
            model.release()

    def predict(self, state, model, plan: WalkPlan, i, slot, prev, has_jac, now: bool) -> None:
        """Re-predict the entry at ``slot`` from ``prev`` for the streams ``plan.run[i]``."""
        n_run = plan.predicted[i]
        ctx = self.count(state, n_run, prev, slot)
        if n_run == state.n_streams:  # every stream: no gather
            self.model_step(state, model, slot, prev, None, ctx, has_jac)
            return
        idx = plan.run[i].nonzero().squeeze(-1)
        self.model_step(state, model, slot, prev, idx, ctx, has_jac)

    def count(self, state: KalmanStreams, n_run: int, prev: int, slot: int):
        """Count (and trace) a model step of ``n_run`` streams; returns its known inputs."""
        state.model_steps += n_run
        if self.trace is not None:
            self.trace.append(n_run)
        return state.context(prev, slot) if state.has_context else None

    @staticmethod
    def model_step(state, model, slot, prev, idx, ctx, has_jac) -> None:
        """One model step ``prev -> slot`` of every stream (``idx`` ``None``) or of streams
        ``idx``; ``P = min(J² P + Q, cap)``. Returns the step's ``(x_pred, x_prev, jac)``."""
        c = state.const
        x_prev, h_prev, P_prev = state.estimate[prev], state.hidden[prev], state.covariance[prev]
        block, q, cap = c.block, c.process_noise, c.cap
        if idx is not None:
            x_prev, h_prev, P_prev = (t.index_select(0, idx) for t in (x_prev, h_prev, P_prev))
            block, q, cap = (t.index_select(0, idx) for t in (block, q, cap))
            ctx = None if ctx is None else ctx.index_select(0, idx)
        x_pred, h_pred = model.step(x_prev, h_prev, block, ctx)
        jac = model.jacobian_diag(x_prev, h_prev, block) if has_jac else None
        P_new = P_prev + q if jac is None else jac * jac * P_prev + q
        if idx is None:
            state.estimate[slot] = x_pred
            state.hidden[slot] = h_pred
            torch.minimum(P_new, cap, out=state.covariance[slot])
        else:
            state.estimate[slot].index_copy_(0, idx, x_pred)
            state.hidden[slot].index_copy_(0, idx, h_pred)
            state.covariance[slot].index_copy_(0, idx, torch.minimum(P_new, cap))
        return x_pred, x_prev, jac

    def update(self, state: KalmanStreams, slot: int, has_packet, n_z: int) -> None:
        """The Kalman update (in place) of the walked streams holding a packet at ``slot``."""
        features = state.packet_features
        x, P, z = state.estimate[slot], state.covariance[slot], state.packet[slot]
        if n_z == state.n_streams:
            f = None if features is None else features[slot]
            x_new, P_new = state.const.update(x, P, z, None, self.standalone, f)
            state.estimate[slot] = x_new
            state.covariance[slot] = P_new
            return
        idx = has_packet.nonzero().squeeze(-1)
        x_new, P_new = state.const.update(
            x.index_select(0, idx),
            P.index_select(0, idx),
            z.index_select(0, idx),
            idx,
            self.standalone,
            None if features is None else features[slot].index_select(0, idx),
        )
        state.estimate[slot].index_copy_(0, idx, x_new)
        state.covariance[slot].index_copy_(0, idx, P_new)


class PropagatedRollout(ExactRollout):
    """One prediction chain per stream; older stamps re-walked with frozen affine maps (see the
    module docstring)."""

    name = "propagated"

    def predict(self, state, model, plan: WalkPlan, i, slot, prev, has_jac, now: bool) -> None:
        if not now:
            self.propagate(state, slot, prev, plan.predicted[i], plan.run[i])
            return
        if plan.predicted[i] != state.n_streams:  # not reached: the current stamp runs every stream
            raise AssertionError("propagated roll-out: a gathered model step")
        ctx = self.count(state, plan.predicted[i], prev, slot)
        x_pred, x_prev, jac = self.model_step(state, model, slot, prev, None, ctx, has_jac)
        self.freeze(state, slot, x_pred, x_prev, jac)

    @staticmethod
    def freeze(state: KalmanStreams, slot: int, x_pred, x_prev, jac) -> None:
        """Store the model step at the current stamp as its affine map ``x_pred = J ⊙ x_prev + b``
        (``J = I`` when ``jac`` is ``None``)."""
        if jac is None:
            torch.sub(x_pred, x_prev, out=state.offset[slot])
            if state.jacobian is not None:
                state.jacobian[slot] = 1.0
            return
        if state.jacobian is None:
            state.jacobian = torch.ones_like(state.offset)
        state.jacobian[slot] = jac
        torch.sub(x_pred, jac * x_prev, out=state.offset[slot])

    @staticmethod
    def propagate(state: KalmanStreams, slot: int, prev: int, n_run: int, run_i) -> None:
        """Re-walk an older stamp with its frozen map, no model call: ``x = J ⊙ x_prev + b``,
        ``P = min(J² P + Q, cap)``; the hidden state is left as it was.

        *Decision*: full-width and masked (``torch.where`` on the streams walked here), not
        gathered: these are a few elementwise ops, cheaper over all streams than ``nonzero`` +
        gathers."""
        c = state.const
        state.propagated_steps += n_run
        x_prev, P_prev = state.estimate[prev], state.covariance[prev]
        J = None if state.jacobian is None else state.jacobian[slot]
        if J is None:
            x_new, P_new = x_prev + state.offset[slot], P_prev + c.process_noise
        else:
            x_new = torch.addcmul(state.offset[slot], J, x_prev)
            P_new = J * J * P_prev + c.process_noise
        P_new = torch.minimum(P_new, c.cap)
        if n_run == state.n_streams:
            state.estimate[slot] = x_new
            state.covariance[slot] = P_new
            return
        sel = run_i.unsqueeze(-1)
        state.estimate[slot] = torch.where(sel, x_new, state.estimate[slot])
        state.covariance[slot] = torch.where(sel, P_new, state.covariance[slot])

    def update(self, state: KalmanStreams, slot: int, has_packet, n_z: int) -> None:
        """Full-width and masked like :meth:`propagate` (the same maths as the gathered update)."""
        if n_z == state.n_streams:
            super().update(state, slot, has_packet, n_z)
            return
        x, P = state.estimate[slot], state.covariance[slot]
        x_new, P_new = state.const.update(x, P, state.packet[slot], None, self.standalone)
        sel = has_packet.unsqueeze(-1)
        if state.packet_features is not None:
            sel = sel & state.packet_features[slot]
        state.estimate[slot] = torch.where(sel, x_new, x)
        state.covariance[slot] = torch.where(sel, P_new, P)


#: The roll-out strategies by name (``BeliefFilter(rollout=...)``).
ROLLOUTS: dict[str, type[ExactRollout]] = {"exact": ExactRollout, "propagated": PropagatedRollout}
