"""The belief filter: replace stale communicated features with estimates of their current value.

Placed after :class:`~torchrl_delay.channel.DelayChannel`, the :class:`BeliefFilter` reads each group's
``packets`` and rewrites the same observation key the policy reads: local features pass through, each
communicated block becomes the filter's estimate for the current step, converted back into the block's
frame with the receiver's current own position. The policy's ``in_keys`` do not change.

Streams and the recursion
-------------------------
*Decision*: one filter per **stream** (environment, receiver, block), each with its own state
``(x̂, P, h)``: the block's features in absolute coordinates, a diagonal covariance, and the transition
model's recurrent state. RDC samples a delay per block, so the blocks of one receiver carry different
stamps; separate streams make every stream's packets one FIFO sequence (the paper's "per neighbour"
filter) and need no joint re-synchronisation.

Per stream the filter keeps a short **trajectory** on the channel's stamp window (the last
``M = max_delay + 1`` stamps plus the one before): the estimate at each stamp and the packets received
for it. The entry at the newest packet's stamp is the *verified* state; the entries after it are the
open-loop *rollout* from it, which never overwrites the verified state. Each control step:

1. the rollout advances one step to the current stamp (regime C, outage, is only this);
2. the packets that arrived are stored at their stamps; NaN/inf packets are skipped and counted;
3. from the oldest new packet on, the trajectory is re-computed stamp by stamp: predict one step from
   the previous entry (``x = f(x, h)``, ``P = J² P + Q``, ``J = I`` unless the model gives its diagonal),
   then a Kalman update with ``H = I`` where a packet of that stamp was received
   (``K = P / (P + R)``, elementwise, no matrix inverse). Regime A (a timely packet) is one update;
   regime B (several packets in one step) is several, in timestamp order.

Re-computation is batched: all streams walk the window from the oldest new packet of the batch, but a
stream's entries only change from its own oldest new packet on, so the others keep their cached values
bit for bit. The sequential model steps per control step are at most ``M``, never a function of the
number of streams or packets. With overtaking packets (``fifo=False`` in the channel) a packet older
than the verified stamp is inserted at its stamp and the trajectory is re-filtered from there: late
packets are used, not dropped (they are always within the window, since no packet arrives more than
``max_delay`` steps after its stamp).

Noise: ``Q`` per block and feature comes from the world model's one-step error (or ``process_noise=``);
``R = c · Q`` with ``c = measurement_ratio = 0.4`` (the authors' reference code uses ``Q = 0.05``,
``R = 0.02``). ``P`` is capped at ``covariance_cap · Q`` (default 100, i.e. a hundred steps of open-loop
drift): beyond that the next packet is trusted almost fully anyway, and ``P`` stays bounded in long
outages. At an episode start ``x̂`` is the reset packet, ``P = R`` and ``h`` the model's initial state.

``mode="standalone"`` is the paper's noise ablation ("GRU alone"): on a packet the state is reset to
it (``x̂ = z``) instead of a Kalman update; between packets it rolls out open-loop exactly like the
Kalman mode.

Optional outputs, beside the observation: ``belief_var`` ``[..., C]`` (the diagonal covariance),
``belief_age`` ``[..., K]`` (steps since the newest packet used), ``belief_error`` ``[..., C]`` (estimate
minus truth in absolute coordinates; metrics only, never for the policy).

Example:
    >>> import torch
    >>> from torchrl.envs import Compose, TransformedEnv
    >>> from torchrl_delay.channel import DelayChannel, FixedDelay
    >>> from torchrl_delay.envs import make_env, task_layout
    >>> from torchrl_delay.filtering import BeliefFilter, DampedKinematic
    >>> layout = task_layout("vmas/balance")
    >>> env = TransformedEnv(
    ...     make_env("vmas/balance", num_envs=4, seed=0),
    ...     Compose(DelayChannel(layout, FixedDelay(3)),
    ...             BeliefFilter(layout, DampedKinematic(0.9), process_noise=1e-3, outputs=("error",))),
    ... )
    >>> td = env.rollout(10)
    >>> td["next", "agents", "belief_error"].shape
    torch.Size([4, 10, 3, 12])
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import torch
from tensordict import TensorDictBase
from torchrl.data import Composite, Unbounded
from torchrl.envs.transforms import Transform

from torchrl_delay._utils import env_reset_mask
from torchrl_delay.channel.transform import ChannelKeys
from torchrl_delay.filtering.models import TransitionModel
from torchrl_delay.layouts.base import GroupLayout, LayoutError, ObservationLayout

__all__ = ["BeliefFilter", "StreamLayout"]

Output = Literal["variance", "age", "error"]


class StreamLayout:
    """Block ⇄ stream re-indexing for one group: ``[.., C]`` ⇄ ``[.., K, D]`` (``D`` = largest block).

    Shared by the filter, the Q calibration and the world model, so all three see streams alike.

    Example:
        >>> from torchrl_delay.layouts import get_layout
        >>> s = StreamLayout(get_layout("vmas/balance")["agents"])
        >>> (s.k, s.d), s.to_streams(torch.zeros(5, 12)).shape
        ((2, 6), torch.Size([5, 2, 6]))
    """

    def __init__(self, g: GroupLayout) -> None:
        sizes = g.block_sizes
        self.k, self.d = len(sizes), max(sizes)
        index = torch.full(
            (self.k, self.d), g.comm_dim, dtype=torch.long
        )  # pad -> an extra zero column
        for k, sl in enumerate(g.block_slices):
            index[k, : sl.stop - sl.start] = torch.arange(sl.start, sl.stop)
        self.index = index.view(-1)
        self.valid = (index < g.comm_dim).view(-1)
        self.valid_index = self.valid.nonzero().squeeze(-1)  # positions in [K*D] of the C features
        self.equal = len(set(sizes)) == 1
        self.period = self.to_streams(g.comm_period)  # [K, D], 0 for non-circular (and padding)
        self.circular = bool((self.period > 0).any())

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


class _FilterState:
    """Per-group trajectory ring ``[R, S, ...]`` (``R = M + 1`` stamps, ``S = N·A·K`` streams)."""

    def __init__(self, n, a, k, d, h, m, device, dtype) -> None:
        r, s = m + 1, n * a * k
        self.x = torch.zeros(r, s, d, device=device, dtype=dtype)
        self.P = torch.zeros(r, s, d, device=device, dtype=dtype)
        self.h = torch.zeros(r, s, h, device=device, dtype=dtype)
        self.z = torch.zeros(r, s, d, device=device, dtype=dtype)
        self.zmask = torch.zeros(r, s, dtype=torch.bool, device=device)
        self.newest = torch.zeros(
            s, dtype=torch.long, device=device
        )  # stamp of the newest packet used
        self.ring = 0  # slot of the current stamp
        self.shape = (n, a, k)
        self.skipped = 0  # packets with NaN/inf values


class BeliefFilter(Transform):
    """Estimate the current value of every communicated block from the channel's delayed packets.

    Args:
        layout: the task layout (the same as the channel's).
        model: a :class:`~torchrl_delay.filtering.models.TransitionModel` (GRU world model, damped
            kinematic, zero-order hold, known linear dynamics), or a mapping group → model (a world
            model is trained per group).
        process_noise: ``Q``, a float or a tensor ``[K, D]`` per group (or a mapping group → tensor);
            defaults to ``model.process_noise()``.
        measurement_ratio: ``c`` in ``R = c · Q`` (0.4 by default, see the module docstring).
        mode: ``"kalman"`` (predict/update) or ``"standalone"`` (reset to each packet, no update).
        covariance_cap: ``P ≤ covariance_cap · Q``.
        outputs: optional extra entries: ``"variance"``, ``"age"``, ``"error"``.
        keys: the channel's key names (:class:`~torchrl_delay.channel.ChannelKeys`).

    See the module docstring for the recursion.
    """

    def __init__(
        self,
        layout: ObservationLayout | GroupLayout,
        model: TransitionModel | dict[str | None, TransitionModel],
        *,
        process_noise: float | torch.Tensor | dict | None = None,
        measurement_ratio: float = 0.4,
        mode: Literal["kalman", "standalone"] = "kalman",
        covariance_cap: float = 100.0,
        outputs: Sequence[Output] = (),
        keys: ChannelKeys | None = None,
    ) -> None:
        if isinstance(layout, GroupLayout):
            layout = ObservationLayout("custom", (layout,))
        obs_keys = [g.obs_key for g in layout.groups]
        super().__init__(in_keys=obs_keys, out_keys=obs_keys)
        if mode not in ("kalman", "standalone"):
            raise ValueError(f"mode must be 'kalman' or 'standalone', got {mode!r}.")
        if measurement_ratio < 0 or covariance_cap <= 0:
            raise ValueError("measurement_ratio must be >= 0 and covariance_cap > 0.")
        bad = set(outputs) - {"variance", "age", "error"}
        if bad:
            raise ValueError(
                f"Unknown outputs {sorted(bad)}; choose from 'variance', 'age', 'error'."
            )
        self.layout, self.mode = layout, mode
        models = model if isinstance(model, dict) else {g.group: model for g in layout.groups}
        missing = [g.group for g in layout.groups if g.group not in models]
        if missing:
            raise KeyError(
                f"No transition model for groups {missing}; the mapping has {list(models)}."
            )
        self._models = torch.nn.ModuleDict({_module_key(g): models[g] for g in models})
        self.measurement_ratio, self.covariance_cap = (
            float(measurement_ratio),
            float(covariance_cap),
        )
        self.outputs = tuple(outputs)
        self.keys = keys or ChannelKeys()
        self._streams = {g.group: StreamLayout(g) for g in layout.groups}
        self._Q: dict = {}
        for g in layout.groups:
            st = self._streams[g.group]
            q = process_noise[g.group] if isinstance(process_noise, dict) else process_noise
            if q is None:
                q = models[g.group].process_noise()
                if q is None:
                    raise ValueError(
                        f"{type(models[g.group]).__name__} has no process noise of its own: pass process_noise= "
                        f"(a float or a [K, D] = [{st.k}, {st.d}] tensor)."
                    )
                if isinstance(q, dict):
                    q = q[g.group]
            q = torch.as_tensor(q, dtype=torch.float32)
            try:
                q = q.expand(st.k, st.d).clone()
            except RuntimeError:
                raise ValueError(
                    f"process noise of shape {tuple(q.shape)} does not fit group {g.group!r}: need a float "
                    f"or a tensor broadcasting to [K, D] = [{st.k}, {st.d}]."
                ) from None
            if (q < 0).any():
                raise ValueError("process noise must be >= 0.")
            self._Q[g.group] = q
        self._state: dict = {}

    # ------------------------------------------------------------------ specs
    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        for g in self.layout.groups:
            packets = g.key(self.keys.packets)
            if packets not in observation_spec.keys(True):
                raise LayoutError(
                    f"BeliefFilter needs {packets!r} from a DelayChannel placed before it (with "
                    f"emit_packets=True); the observation spec has no such entry."
                )
            m = observation_spec[(*_tuple(packets), "mask")].shape[-2]
            self._window = m
            lead = tuple(observation_spec[g.obs_key].shape[:-1])
            dev = observation_spec[g.obs_key].device
            dtype = observation_spec[g.obs_key].dtype
            if "variance" in self.outputs:
                observation_spec[g.key("belief_var")] = Unbounded(
                    (*lead, g.comm_dim), dtype=dtype, device=dev
                )
            if "age" in self.outputs:
                observation_spec[g.key("belief_age")] = Unbounded(
                    (*lead, g.n_blocks), dtype=torch.long, device=dev
                )
            if "error" in self.outputs:
                observation_spec[g.key("belief_error")] = Unbounded(
                    (*lead, g.comm_dim), dtype=dtype, device=dev
                )
        return observation_spec

    # ------------------------------------------------------------------ helpers
    def _read(self, g: GroupLayout, td: TensorDictBase):
        """Packets as streams: z ``[M, S, D]``, mask ``[M, S]``, step ``[N]``, and the shapes."""
        pk = _tuple(g.key(self.keys.packets))
        value = td.get((*pk, "value"))
        mask = td.get((*pk, "mask"))
        step = td.get(g.key(self.keys.step))
        if g.n_agents is None:  # single agent: add the agent dim
            value, mask, step = value.unsqueeze(-3), mask.unsqueeze(-3), step.unsqueeze(-2)
        a, m = value.shape[-3], value.shape[-2]
        value = value.reshape(-1, a, m, value.shape[-1])  # [N, A, M, C]
        mask = mask.reshape(-1, a, m, mask.shape[-1])  # [N, A, M, K]
        n = value.shape[0]
        streams = self._streams[g.group]
        z = streams.to_streams(value)  # [N, A, M, K, D]
        z = z.permute(2, 0, 1, 3, 4).reshape(m, n * a * streams.k, streams.d)
        zmask = mask.permute(2, 0, 1, 3).reshape(m, n * a * streams.k)
        t = step.reshape(n, a)[:, 0]
        return z, zmask, t, (n, a, m)

    def _noise(self, g, device, dtype, n, a):
        q = self._Q[g.group].to(device=device, dtype=dtype)  # [K, D]
        q = q.expand(n * a, *q.shape).reshape(-1, q.shape[-1])  # [S, D]
        return q, self.measurement_ratio * q

    def _block_ids(self, n, a, k, device):
        return torch.arange(k, device=device).repeat(n * a)

    def _kalman(self, x, P, z, has_z, R, period):
        """Elementwise Kalman update with H = I where ``has_z``; the standalone mode resets to ``z``.

        For circular features (``period > 0``) the innovation is wrapped, so the state stays continuous
        (unwrapped) across the jump of the observed angle.
        """
        upd = has_z.unsqueeze(-1)
        innovation = z - x
        if period is not None:
            safe = torch.where(period > 0, period, torch.ones_like(period))
            wrapped = torch.remainder(innovation + safe / 2, safe) - safe / 2
            innovation = torch.where(period > 0, wrapped, innovation)
        if self.mode == "standalone":
            return torch.where(upd, x + innovation, x), torch.where(upd, R, P)
        denom = P + R
        gain = torch.where(
            denom > 0, P / denom.clamp_min(torch.finfo(P.dtype).tiny), torch.ones_like(P)
        )
        return torch.where(upd, x + gain * innovation, x), torch.where(upd, (1 - gain) * P, P)

    # ------------------------------------------------------------------ reset
    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        for g in self.layout.groups:
            z, _, _, (n, a, m) = self._read(g, tensordict_reset)
            streams = self._streams[g.group]
            q, R = self._noise(g, z.device, z.dtype, n, a)
            x0 = z[-1]  # the reset packet (stamp 0) sits in the newest window slot
            # A non-finite reset packet starts the stream at 0 with the largest covariance, so the
            # first valid packet is trusted fully; it is counted like any skipped packet.
            bad = ~torch.isfinite(x0).all(-1, keepdim=True)
            x0 = torch.where(bad, torch.zeros_like(x0), x0)
            P0 = torch.where(bad, self.covariance_cap * q, R)
            h0 = self.model_of(g).init_hidden(x0)
            st = self._state.get(g.group)
            if st is None or st.shape != (n, a, streams.k) or st.x.device != z.device:
                st = _FilterState(n, a, streams.k, streams.d, h0.shape[-1], m, z.device, z.dtype)
                self._state[g.group] = st
                env_mask = torch.ones(n, dtype=torch.bool, device=z.device)
            else:
                keys = list(self.parent.reset_keys) if self.parent is not None else ["_reset"]
                env_mask = env_reset_mask(tensordict, keys, n, z.device)
            smask = env_mask.repeat_interleave(a * streams.k)  # [S]
            p = st.ring
            s1 = smask.view(-1, 1)
            st.x[p] = torch.where(s1, x0, st.x[p])
            st.P[p] = torch.where(s1, P0, st.P[p])
            st.skipped += int((bad.squeeze(-1) & smask).sum())
            st.h[p] = torch.where(s1, h0, st.h[p])
            st.zmask &= ~smask.view(1, -1)
            st.newest = st.newest.masked_fill(smask, 0)
            self._write(g, st, tensordict_reset, n, a)
        return tensordict_reset

    # ------------------------------------------------------------------ step
    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        for g in self.layout.groups:
            st = self._state.get(g.group)
            if st is None:
                raise RuntimeError(
                    "BeliefFilter: step called before reset; call env.reset() first."
                )
            self._advance(g, st, next_tensordict)
            n, a, _ = st.shape
            self._write(g, st, next_tensordict, n, a)
        return next_tensordict

    @torch.no_grad()
    def _advance(self, g: GroupLayout, st: _FilterState, td: TensorDictBase) -> None:
        z, zmask, t, (n, a, m) = self._read(g, td)
        dev, r = z.device, m + 1
        q, R = self._noise(g, dev, z.dtype, n, a)
        cap = self.covariance_cap * q
        blocks = self._block_ids(n, a, st.shape[2], dev)
        model = self.model_of(g)
        streams = self._streams[g.group]
        period = None
        if streams.circular:
            period = streams.period.to(dev, z.dtype).expand(n * a, -1, -1).reshape(-1, streams.d)
        # skip packets that carry NaN/inf: they never reach the state
        finite = torch.isfinite(z).all(-1)
        bad = zmask & ~finite
        st.skipped += int(bad.sum())
        zmask = zmask & finite
        # the ring advances to the current stamp; window position i <-> ring slot (p - (m-1) + i) % r
        st.ring = p = (st.ring + 1) % r
        slots = (p - (m - 1) + torch.arange(m, device=dev)) % r
        st.zmask[p] = False  # the slot recycled for stamp t holds nothing yet
        # store this step's packets at their stamps
        st.z[slots] = torch.where(zmask.unsqueeze(-1), z, st.z[slots])
        st.zmask[slots] |= zmask
        new_stamp = t.view(1, n) - (m - 1) + torch.arange(m, device=dev).view(m, 1)  # [M, N]
        stamp_s = new_stamp.repeat_interleave(a * st.shape[2], dim=1)  # [M, S]
        newest = torch.where(zmask, stamp_s, -1).amax(0)
        st.newest = torch.maximum(st.newest, newest)
        # the oldest position to re-filter, per stream (m: nothing new) and for the batch
        any_new = zmask.any(1)
        first = int(any_new.nonzero()[0]) if bool(any_new.any()) else m - 1
        own_first = torch.where(zmask.any(0), zmask.to(torch.uint8).argmax(0), m)  # [S]
        for i in range(min(first, m - 1), m):
            slot, prev = int(slots[i]), int((slots[i] - 1) % r)
            active = (stamp_s[i] > 0) & ((own_first <= i) | (i == m - 1))
            x_prev, P_prev, h_prev = st.x[prev], st.P[prev], st.h[prev]
            x_pred, h_pred = model.step(x_prev, h_prev, blocks)
            jac = model.jacobian_diag(x_prev, h_prev, blocks)
            P_pred = P_prev + q if jac is None else jac * jac * P_prev + q
            P_pred = torch.minimum(P_pred, cap)
            x_new, P_new = self._kalman(x_pred, P_pred, st.z[slot], st.zmask[slot], R, period)
            act = active.unsqueeze(-1)
            st.x[slot] = torch.where(act, x_new, st.x[slot])
            st.P[slot] = torch.where(act, P_new, st.P[slot])
            st.h[slot] = torch.where(act, h_pred, st.h[slot])

    # ------------------------------------------------------------------ outputs
    def _write(self, g: GroupLayout, st: _FilterState, td: TensorDictBase, n: int, a: int) -> None:
        streams = self._streams[g.group]
        p = st.ring
        est = streams.to_comm(st.x[p].view(n, a, streams.k, streams.d))  # [N, A, C]
        if streams.circular:  # back to the observed range [0, period)
            per = g.comm_period.to(est.device, est.dtype)
            est = torch.where(per > 0, torch.remainder(est, torch.where(per > 0, per, 1.0)), est)
        obs = td.get(g.obs_key)
        lead = obs.shape[:-1]
        flat_obs = obs.reshape(n, a, obs.shape[-1])
        view = g.from_absolute(est.to(obs.dtype), flat_obs).reshape(*lead, obs.shape[-1])
        td.set(g.obs_key, view)
        if "variance" in self.outputs:
            var = streams.to_comm(st.P[p].view(n, a, streams.k, streams.d))
            td.set(g.key("belief_var"), var.reshape(*lead, -1))
        if "age" in self.outputs:
            t = td.get(g.key(self.keys.step)).reshape(n, a)[:, :1]
            age = t.unsqueeze(-1) - st.newest.view(n, a, streams.k)
            td.set(g.key("belief_age"), age.reshape(*lead, -1))
        if "error" in self.outputs:
            truth = td.get(g.key(self.keys.true_observation)).reshape(n, a, -1)
            err = g.wrap_difference(est - g.to_absolute(truth))
            td.set(g.key("belief_error"), err.reshape(*lead, -1))

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        raise RuntimeError(
            "BeliefFilter is stateful and only runs inside an env, after a DelayChannel."
        )

    forward = _call

    def statistics(self) -> dict[str, dict[str, int]]:
        """Packets skipped per group because they held NaN or inf."""
        return {str(g): {"skipped_non_finite": st.skipped} for g, st in self._state.items()}

    def __repr__(self) -> str:
        models = {k: type(m).__name__ for k, m in self._models.items()}
        return f"{type(self).__name__}(models={models}, mode={self.mode!r}, c={self.measurement_ratio})"

    def model_of(self, g: GroupLayout) -> TransitionModel:
        """The transition model of group ``g``."""
        return self._models[_module_key(g.group)]


def _module_key(group) -> str:
    group = group.group if isinstance(group, GroupLayout) else group
    return "__root__" if group is None else str(group)


def _tuple(key) -> tuple:
    return (key,) if isinstance(key, str) else tuple(key)
