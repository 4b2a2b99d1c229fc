"""The delay channel: timestamped per-stream packets with stochastic delay and loss, as a Transform.

Model
-----
For every agent group of the layout, a *stream* is one (environment, receiver agent, block) triple.
At every control step ``t`` (the episode step, 0 at reset) the block's source emits one packet on each
stream carrying the block exactly as the receiver would have observed it at ``t`` (stamp ``t``).

* **Per-packet delay** (default models): the packet draws a delay ``τ`` and arrives at ``t + τ``. With
  ``fifo=True`` (default) order per stream is kept: a packet never arrives before an earlier one, its
  arrival is ``max(t + τ, arrival of the previous packet)``. ``fifo=False`` lets packets overtake.
  *Head-of-line blocking*: with ``fifo=True`` one late packet holds back every newer packet of its
  stream, so the delays delivered are longer than the model's and the shown view is older. Measured
  on VMAS balance, 64 envs x 1000 steps (``python benchmarks/head_of_line.py``,
  ``results/benchmarks/head_of_line.md``): ``UniformDelay(0, 12)`` delivers packets after 8.7 steps on
  average with ``fifo=True`` against 5.9 with ``fifo=False``, and the mean age of the shown view is
  8.4 against 3.2 steps; ``UniformDelay(3, 9)``: 7.0 against 6.0 (shown 6.8 against 4.9);
  ``PoissonDelay(4)``: 5.0 against 4.0 (shown 4.9 against 3.1). :meth:`DelayChannel.statistics`
  reports both distributions for any run.
* **Receiver-side delay** (:class:`~torchrl_delay.channel.models.RDCUniformDelay`): the value drawn at
  ``t`` is the age of the newest stamp released at ``t``; all pending packets stamped ``≤ t - τ`` arrive.
* **Loss**: a lost packet never arrives (the loss model decides per packet). A packet whose delay
  exceeds ``max_delay`` is lost as well (the buffer cannot hold it) and counted apart
  (:meth:`DelayChannel.statistics`). A bounded delay model whose support exceeds ``max_delay`` is a
  configuration error and raises at construction.
* **Multi-rate sources**: ``period=k`` emits a block only every ``k`` steps, with a random per-env,
  per-block phase drawn at reset.
* Several packets may arrive in one step (after a burst of high delays); an outage shows the last
  packet, which holds.
* **Reset**: at reset every stream holds the reset observation (stamp 0, age 0), and the reset
  observation is reported as the one packet that arrived, so a downstream filter initialises from it.
  A partial reset (``"_reset"``) re-initialises only the environments asked.

Outputs (per group, beside the observation; all registered in the specs)
------------------------------------------------------------------------
* ``observation`` (the layout's key): the delay-unaware view. Local features are current; each block
  holds the newest-stamped packet received so far, exactly as observed at its stamp (RDC's semantics).
* ``true_observation``: the ground truth (metrics only, never for the policy). If an upstream transform
  (e.g. :class:`~torchrl_delay.channel.noise.ObservationNoise`) already wrote this key, it is kept.
* ``block_age`` ``[..., K]``: ``t`` minus the stamp of what each block shows.
* ``packets``: the packets that arrived at this step, on the *stamp window* of the last
  ``M = max_delay + 1`` steps, in increasing stamp order: slot ``m`` is stamp ``t - (M - 1) + m`` (the
  last slot is the current step). ``value`` ``[..., M, C]`` holds the group's communicated vector in
  *absolute* coordinates, ``mask`` ``[..., M, K]`` is ``True`` where block ``k``'s packet of that stamp
  arrived at this step, ``stamp`` and ``age`` ``[..., M, K]`` give each slot's episode stamp and
  ``t - stamp`` (meaningful where ``mask``; they are expanded views, read-only). Values of slots without
  an arrival are zeros. Every packet arrives within ``max_delay`` steps of its stamp, so
  the window holds every possible arrival, several per stream included, and a filter can walk it in
  stamp order (oldest slot first) with at most ``M`` sequential steps. *Decision*: this dense window
  instead of a compacted list of arrivals, because it is the order the belief filter consumes and
  its shape is fixed (specs, replay buffers). It is built as a zero fill plus a copy of only the
  blocks that arrived (equal block sizes; otherwise the rolled ring times the mask), so its cost is
  one write of the window, not a roll and a multiply over it.
* ``step``: the episode step ``t`` of each env, ``[..., 1]`` at the group level.

Implementation
--------------
State lives on the transform (it is too large to copy through ``step_mdp`` every step) and is masked by
hand at partial resets. The history is a ring of ``L = max_delay + 1`` slots indexed by a *global* step
counter, so writing a step is one slice assignment for all envs; each slot remembers the episode stamp
of every env. The step path is tensor operations over envs × agents × blocks × slots: no Python loop runs
over environments, agents or packets (only over the few agent groups).

Example:
    >>> import torch
    >>> from torchrl.envs import TransformedEnv
    >>> from torchrl.envs.libs.vmas import VmasEnv
    >>> from torchrl_delay.channel import DelayChannel, FixedDelay
    >>> from torchrl_delay.layouts import get_layout
    >>> base = VmasEnv("balance", num_envs=4, continuous_actions=True, seed=0)
    >>> env = TransformedEnv(base, DelayChannel(get_layout("vmas/balance"), FixedDelay(3)))
    >>> td = env.rollout(6)
    >>> td["next", "agents", "block_age"][0, :, 0].tolist()  # env 0, agent 0, both blocks
    [[1, 1], [2, 2], [3, 3], [3, 3], [3, 3], [3, 3]]
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Binary, Composite, Unbounded
from torchrl.envs.transforms import CatTensors
from torchrl.envs.utils import _sort_keys  # the order CatTensors sorts its keys in

from torchrl_delay._utils import (
    check_bool,
    check_group_keys,
    env_reset_mask,
    iter_transforms,
    key_tuple,
    parent_env,
)
from torchrl_delay.channel.models import (
    DelayModel,
    FixedDelay,
    LossModel,
    NoLoss,
    check_max_delay,
    check_stream_shape,
)
from torchrl_delay.channel.random import StreamRandom, seeded_streams
from torchrl_delay.channel.ring import PacketRing
from torchrl_delay.layouts.base import (
    GroupLayout,
    LayoutError,
    ObservationLayout,
    as_observation_layout,
)
from torchrl_delay.seeding import SeededTransform

__all__ = ["ChannelKeys", "DelayChannel"]


@dataclass(frozen=True)
class ChannelKeys:
    """Names of the entries the channel writes beside each group's observation."""

    true_observation: str = "true_observation"
    block_age: str = "block_age"
    packets: str = "packets"
    step: str = "step"


class _GroupState:
    """Per-group buffers of the channel: flat env dim ``N``; ring buffers are time-major ``[L, N, ...]``."""

    def __init__(self, layout: GroupLayout, n: int, a: int, max_delay: int, device, dtype) -> None:
        k, c, L = layout.n_blocks, layout.comm_dim, max_delay + 1
        self.hist_raw = torch.zeros(L, n, a, c, device=device, dtype=dtype)  # blocks as observed
        self.hist_abs = torch.zeros(L, n, a, c, device=device, dtype=dtype)  # ... in absolute frame
        self.queue = PacketRing(L, (n, a, k), device)  # packets in flight
        self.shown_raw = torch.zeros(n, a, c, device=device, dtype=dtype)
        self.shown_stamp = torch.zeros(n, a, k, dtype=torch.long, device=device)
        self.step = torch.zeros(n, dtype=torch.long, device=device)
        self.phase = torch.zeros(n, 1, k, dtype=torch.long, device=device)
        self.delay_state: torch.Tensor | None = None
        self.loss_state: torch.Tensor | None = None
        self.rng: StreamRandom | None = None  # this group's per-env random streams
        self.shape = (n, a, k)
        self.stream_index = torch.arange(n * a * k, device=device)  # (env, receiver, block) rows
        self.ring = 0  # the slot written last; one global pointer for all envs
        # Per-stream packet counters; delivered = emitted - lost - overflow - in flight - dropped.
        self.emitted = torch.zeros(n, a, k, dtype=torch.long, device=device)  # multi-rate blocks
        self.steps_all_emit = 0  # steps at which every stream emitted (blocks of period 1)
        self.lost = torch.zeros(n, a, k, dtype=torch.long, device=device)
        self.overflow = torch.zeros(n, a, k, dtype=torch.long, device=device)
        self.dropped = 0  # in flight when their env was reset
        # Histograms for statistics(): delivered packets by delay (arrival step - stamp, 0..max_delay)
        # and shown block ages at every control step (the last bin collects ages >= its index).
        self.delay_hist = torch.zeros(L, dtype=torch.long, device=device)
        self.age_hist = torch.zeros(max(64, 4 * L) + 1, dtype=torch.long, device=device)
        self.age_max = torch.zeros((), dtype=torch.long, device=device)
        self.age_sum = torch.zeros((), dtype=torch.long, device=device)  # exact mean past the cap


def _window(x: torch.Tensor, slot: int) -> torch.Tensor:
    """A time-major ring ``[L, ...]`` in stamp order, oldest first, when ``slot`` was written last."""
    if slot == x.shape[0] - 1:
        return x.clone()
    return torch.cat([x[slot + 1 :], x[: slot + 1]])


class DelayChannel(SeededTransform):
    """Inject per-stream communication delay and packet loss into the communicated blocks.

    Args:
        layout: the task's :class:`~torchrl_delay.layouts.ObservationLayout` (or one
            :class:`~torchrl_delay.layouts.GroupLayout`). Groups absent from it pass through untouched.
        delay: a :class:`~torchrl_delay.channel.models.DelayModel`, or a mapping group → model.
            Defaults to ``FixedDelay(0)`` (no delay).
        loss: a :class:`~torchrl_delay.channel.models.LossModel`, or a mapping group → model.
        max_delay: size of the delay buffer minus one. Defaults to the delay model's largest value;
            required for unbounded models (Poisson, untruncated Normal), whose tail above it is lost.
        fifo: keep packet order per stream (default). ``False`` lets a packet overtake older ones.
        period: emit each block every ``period`` steps (int, one int per block, or a mapping group →
            ints), with a random per-env phase.
        keys: names of the written entries (:class:`ChannelKeys`).
        emit_packets: write the ``packets`` entry (default). A belief filter needs it; the delay-unaware
            view alone does not, and skipping it saves the largest output (``M x C`` per agent).
        seed: seed of the channel's generator (``env.set_seed`` re-seeds it).

    See the module docstring for the exact semantics and outputs.
    """

    seed_salt = 0x0DE1A7

    def __init__(
        self,
        layout: ObservationLayout | GroupLayout,
        delay: DelayModel | Mapping[str, DelayModel] | None = None,
        loss: LossModel | Mapping[str, LossModel] | None = None,
        *,
        max_delay: int | None = None,
        fifo: bool = True,
        period: int | Sequence[int] | Mapping[str, Sequence[int]] = 1,
        keys: ChannelKeys | None = None,
        emit_packets: bool = True,
        seed: int | None = None,
    ) -> None:
        layout = as_observation_layout(layout, "DelayChannel")
        groups = list(layout.groups)
        for g in groups:
            if not g.blocks:
                raise LayoutError(
                    f"DelayChannel: group {g.group!r} of the layout has no blocks, so nothing of it "
                    "is communicated; leave the group out of the layout (a group without a layout "
                    "passes through the channel untouched) or give it its blocks."
                )
        in_keys = [g.obs_key for g in groups]
        super().__init__(in_keys=in_keys, out_keys=in_keys, seed=seed)
        self.layout = layout
        self.keys = keys or ChannelKeys()
        self.fifo = check_bool(fifo, "fifo", "DelayChannel")
        self.emit_packets = check_bool(emit_packets, "emit_packets", "DelayChannel")
        delay = FixedDelay(0) if delay is None else delay
        loss = NoLoss() if loss is None else loss
        self._delay = {g.group: self._per_group(delay, g.group, "delay") for g in groups}
        self._loss = {g.group: self._per_group(loss, g.group, "loss") for g in groups}
        for g in groups:
            if not isinstance(self._delay[g.group], DelayModel):
                raise TypeError(
                    f"delay for group {g.group!r} must be a DelayModel, got {self._delay[g.group]!r}."
                )
            if not isinstance(self._loss[g.group], LossModel):
                raise TypeError(
                    f"loss for group {g.group!r} must be a LossModel, got {self._loss[g.group]!r}."
                )
        for g in groups:
            self._check_param_shape(g, self._delay[g.group])
            self._check_param_shape(g, self._loss[g.group])
        self.max_delay = self._resolve_max_delay(max_delay)
        self._period = {}
        for g in groups:
            if isinstance(period, Mapping) and g.group not in period:
                raise KeyError(f"No period for group {g.group!r}; the mapping has {list(period)}.")
            p = period[g.group] if isinstance(period, Mapping) else period
            self._period[g.group] = self._check_period(g, p)
        # groups with a block emitting less often than every step (else emission is not computed)
        self._multirate = {g: bool((p > 1).any()) for g, p in self._period.items()}
        for what, value in (("delay", delay), ("loss", loss), ("period", period)):
            if isinstance(value, Mapping):  # a group missing from it was named above
                check_group_keys(value, [g.group for g in groups], what, "DelayChannel")
        self._state: dict[str | None, _GroupState] = {}

    # ------------------------------------------------------------------ configuration
    @staticmethod
    def _per_group(value, group, what):
        if isinstance(value, Mapping):
            if group not in value:
                raise KeyError(
                    f"No {what} model for group {group!r}; the mapping has {list(value)}."
                )
            return value[group]
        return value

    @staticmethod
    def _check_param_shape(g: GroupLayout, model) -> None:
        """Per-stream parameters must broadcast to the group's ``[A, K]`` (receiver, block) streams."""
        a, k = (1 if g.n_agents is None else g.n_agents), g.n_blocks
        check_stream_shape(
            model,
            (a, k),
            "DelayChannel",
            f"group {g.group!r}'s streams [A, K]",
            f"one value, one per block [K] = [{k}], or one per (receiver, block) [A, K] = [{a}, {k}]",
            f"{a} receivers, {k} blocks {[b.name for b in g.blocks]}",
        )

    @staticmethod
    def _check_period(g: GroupLayout, p) -> torch.Tensor:
        try:
            x = torch.as_tensor(p, dtype=torch.float64)
            x = x.expand(g.n_blocks).clone()
        except (RuntimeError, TypeError, ValueError):
            raise ValueError(
                f"DelayChannel: period {p!r} does not fit group {g.group!r}: give one integer or one "
                f"per block [K] = [{g.n_blocks}] (blocks {[b.name for b in g.blocks]})."
            ) from None
        if not torch.isfinite(x).all() or (x != x.round()).any() or (x < 1).any():
            raise ValueError(
                f"DelayChannel: period must be a whole number of steps >= 1 for every block, got "
                f"{x.tolist()} for group {g.group!r}."
            )
        return x.long()

    def _resolve_max_delay(self, max_delay: int | None) -> int:
        """The buffer: ``max_delay`` checked against every group's delay model, or the largest
        delay of the models (:func:`~torchrl_delay.channel.models.check_max_delay`)."""
        his = [
            check_max_delay(model, max_delay, f" (group {group!r})")
            for group, model in self._delay.items()
        ]
        return max(his) if max_delay is None else his[0]

    def draws_random(self) -> bool:
        """Whether the channel draws random numbers: a delay model other than a fixed delay, a loss
        model or a multi-rate block (whose phase is random)."""
        return any(
            not isinstance(self._delay[g], FixedDelay)
            or not isinstance(self._loss[g], NoLoss)
            or bool((self._period[g] > 1).any())
            for g in self._delay
        )

    @property
    def n_slots(self) -> int:
        """Packets that can arrive in one step on one stream (``max_delay + 1``)."""
        return self.max_delay + 1

    def _groups(self):
        return self.layout.groups

    # ------------------------------------------------------------------ specs
    def set_container(self, container) -> None:
        super().set_container(container)
        # Fail at construction, not at the first reset, when the layout does not fit the env.
        parent = parent_env(self)
        if parent is not None:
            self.layout.validate(parent.observation_spec)
            self._warn_concatenated(parent)

    def _warn_concatenated(self, parent) -> None:
        """Name the feature order of an observation that a ``CatTensors`` builds from several keys.

        torchrl's ``CatTensors`` sorts its ``in_keys`` unless ``sort=False``, so the order the layout's
        feature indices refer to may not be the order the keys were listed in. The layout only
        checks sizes, so such a mismatch would silently delay the wrong features: when the keys are
        in sorted order (the order CatTensors gives by default), warn with that order and the
        feature ranges, once, when the channel is put in the env.
        """
        for t in iter_transforms(parent):
            if not isinstance(t, CatTensors) or len(t.in_keys) < 2:
                continue
            if list(t.in_keys) != sorted(t.in_keys, key=_sort_keys):
                continue  # an order CatTensors did not sort: the caller gave it (sort=False)
            for g in self._groups():
                if key_tuple(t.out_keys[0]) != key_tuple(g.obs_key):
                    continue
                try:
                    spec = t.parent.observation_spec
                    sizes = [spec[k].shape[-1] for k in t.in_keys]
                except (AttributeError, KeyError, IndexError):
                    sizes = None
                order, start = [], 0
                for i, k in enumerate(t.in_keys):
                    if sizes is None:
                        order.append(repr(k))
                        continue
                    order.append(f"{k!r} [{start}:{start + sizes[i]}]")
                    start += sizes[i]
                blocks = ", ".join(f"{b.name} {list(b.features)}" for b in g.blocks)
                warnings.warn(
                    f"DelayChannel: the observation {g.obs_key!r} is concatenated by CatTensors "
                    f"from {', '.join(order)}, in this order (CatTensors sorts its in_keys unless "
                    f"sort=False). Check that the layout's blocks index this order: {blocks}.",
                    UserWarning,
                    stacklevel=2,
                )

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        self.layout.validate(observation_spec)
        for g in self._groups():
            obs_spec = observation_spec[g.obs_key]
            # Leading dims of one agent's vector: [*B, A] for a group, [*B] for a single-agent env.
            lead = tuple(obs_spec.shape[:-1])
            k, c, m = g.n_blocks, g.comm_dim, self.n_slots
            dev = obs_spec.device
            if g.key(self.keys.true_observation) not in observation_spec.keys(True):
                observation_spec[g.key(self.keys.true_observation)] = obs_spec.clone()
            observation_spec[g.key(self.keys.block_age)] = Unbounded(
                shape=(*lead, k), dtype=torch.long, device=dev
            )
            if self.emit_packets:
                observation_spec[g.key(self.keys.packets)] = Composite(
                    value=Unbounded(shape=(*lead, m, c), dtype=obs_spec.dtype, device=dev),
                    stamp=Unbounded(shape=(*lead, m, k), dtype=torch.long, device=dev),
                    age=Unbounded(shape=(*lead, m, k), dtype=torch.long, device=dev),
                    mask=Binary(shape=(*lead, m, k), dtype=torch.bool, device=dev),
                    shape=lead,
                    device=dev,
                )
            observation_spec[g.key(self.keys.step)] = Unbounded(
                shape=(*lead, 1), dtype=torch.long, device=dev
            )
        return observation_spec

    # ------------------------------------------------------------------ state helpers
    def _flat_obs(self, g: GroupLayout, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Size]:
        """``[*B, A, F]`` (or ``[*B, F]``) → ``[N, A, F]`` and the original leading shape."""
        if g.n_agents is None:
            lead = obs.shape[:-1]
            return obs.reshape(-1, 1, obs.shape[-1]), lead
        lead = obs.shape[:-2]
        return obs.reshape(-1, obs.shape[-2], obs.shape[-1]), lead

    def _unflat(self, g: GroupLayout, x: torch.Tensor, lead: torch.Size) -> torch.Tensor:
        """``[N, A, ...]`` → ``[*B, A, ...]`` (``[*B, ...]`` for single-agent envs)."""
        if g.n_agents is None:
            return x.reshape(*lead, *x.shape[2:])
        return x.reshape(*lead, *x.shape[1:])

    def _reset_keys(self) -> list[NestedKey]:
        parent = self.parent
        return list(parent.reset_keys) if parent is not None else ["_reset"]

    # ------------------------------------------------------------------ reset
    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        for g in self._groups():
            obs = tensordict_reset.get(g.obs_key, None)
            if obs is None:
                raise LayoutError(f"DelayChannel: the reset data has no {g.obs_key!r}.")
            flat, lead = self._flat_obs(g, obs)
            n, a = flat.shape[:2]
            st = self._state.get(g.group)
            if st is None or st.shape[:2] != (n, a) or st.hist_raw.device != flat.device:
                st = _GroupState(g, n, a, self.max_delay, flat.device, flat.dtype)
                st.delay_state = self._delay[g.group].init_state(st.shape, flat.device)
                st.loss_state = self._loss[g.group].init_state(st.shape, flat.device)
                self._state[g.group] = st
                mask = torch.ones(n, dtype=torch.bool, device=flat.device)
            else:
                mask = env_reset_mask(tensordict, self._reset_keys(), n, flat.device)
            self._reset_streams(g, st, flat, mask)
            packets = self._reset_packets(g, st, flat, mask) if self.emit_packets else None
            self._write(g, st, tensordict_reset, obs, flat, lead, packets)
        return tensordict_reset

    def _streams(self, g: GroupLayout, st: _GroupState, device) -> StreamRandom:
        """The group's per-env random streams, rebuilt when the channel is re-seeded."""
        index = [h.group for h in self._groups()].index(g.group)
        st.rng = seeded_streams(st.rng, self, index, st.shape[0], device)
        return st.rng

    def _reset_streams(
        self, g: GroupLayout, st: _GroupState, flat: torch.Tensor, mask: torch.Tensor
    ) -> None:
        n = flat.shape[0]
        m3 = mask.view(-1, 1, 1)
        raw = g.comm_features(flat)
        st.shown_raw = torch.where(m3, raw, st.shown_raw)
        st.shown_stamp = st.shown_stamp.masked_fill(m3, 0)
        st.dropped += st.queue.drop(mask)
        st.step = st.step.masked_fill(mask, 0)
        gen = self._streams(g, st, flat.device)
        gen.new_episode(mask)
        gen.begin(st.step)  # the reset's draws: episode step 0 of the envs being reset
        period = self._period[g.group].to(flat.device)
        if (period > 1).any():  # the phase of multi-rate blocks, per env and block
            phase = (gen.rand((n, 1, st.phase.shape[-1])) * period).long().clamp_max(period - 1)
            st.phase = torch.where(m3, phase, st.phase)
        fresh_d = self._delay[g.group].init_state(st.shape, flat.device)
        fresh_l = self._loss[g.group].init_state(st.shape, flat.device)
        st.delay_state = torch.where(m3, fresh_d, st.delay_state)
        st.loss_state = torch.where(m3, fresh_l, st.loss_state)

    def _reset_packets(self, g, st, flat, mask):
        """At reset the reset observation is the single packet received (stamp 0) on every stream."""
        n, a = flat.shape[:2]
        k, c, m = g.n_blocks, g.comm_dim, self.n_slots
        value = flat.new_zeros(n, a, m, c)
        value[:, :, -1] = g.to_absolute(flat)  # the newest slot of the window: stamp t = 0
        age = torch.arange(m - 1, -1, -1, device=flat.device).view(1, 1, m, 1).expand(n, a, m, k)
        stamp = -age  # window slot m holds stamp 0 - (M - 1) + m
        pmask = torch.zeros(n, a, m, k, dtype=torch.bool, device=flat.device)
        pmask[:, :, -1] = True
        pmask = pmask & mask.view(-1, 1, 1, 1)
        value.masked_fill_(~g.block_features(pmask), 0)
        return value, stamp, age, pmask

    # ------------------------------------------------------------------ step
    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        for g in self._groups():
            st = self._state.get(g.group)
            if st is None:
                raise RuntimeError(
                    "DelayChannel: step called before reset; call env.reset() first."
                )
            obs = next_tensordict.get(g.obs_key)
            flat, lead = self._flat_obs(g, obs)
            if flat.shape[:2] != st.shape[:2]:
                raise RuntimeError(
                    f"DelayChannel: batch changed from {st.shape[:2]} to {tuple(flat.shape[:2])} without a reset."
                )
            packets = self._advance(g, st, flat)
            self._write(g, st, next_tensordict, obs, flat, lead, packets, count_ages=True)
        return next_tensordict

    def _advance(self, g: GroupLayout, st: _GroupState, flat: torch.Tensor):
        """One control step of every stream of group ``g``; returns this step's packets."""
        dev = flat.device
        n, a, k = st.shape
        L = self.n_slots

        st.step = st.step + 1
        t = st.step  # [N]
        gen = self._streams(g, st, dev)
        gen.begin(t)
        # 1. record this step in the ring (one global slot for all envs)
        st.ring = slot = st.queue.next_slot()
        st.hist_raw[slot] = g.comm_features(flat)
        if self.emit_packets:  # the packets' frame; the shown view needs only the raw history
            st.hist_abs[slot] = g.to_absolute(flat)

        # 2. emit (period, loss, delay) and find what is due now. Packet mode keeps, per ring slot, the
        #    steps left until arrival (uint8: the small-integer ops are several times faster than int64).
        delay_model = self._delay[g.group]
        tau, st.delay_state = delay_model.sample(st.delay_state, t, gen, max_delay=self.max_delay)
        lost, st.loss_state = self._loss[g.group].sample(st.loss_state, t, gen)
        overflow = tau > self.max_delay
        if self._multirate[g.group]:
            period = self._period[g.group].to(dev)
            emitted = ((t.view(-1, 1, 1) + st.phase) % period == 0).expand(n, a, k)
            sent = emitted & ~lost & ~overflow
            st.emitted += emitted
            st.lost += emitted & lost
            st.overflow += emitted & ~lost & overflow
        else:  # every block emits at every step
            kept = ~lost
            sent = kept & ~overflow
            st.steps_all_emit += 1
            st.lost += lost
            st.overflow += kept & overflow
        due = st.queue.push(
            tau.clamp_max(self.max_delay),
            sent,
            receiver_side=delay_model.receiver_side,
            fifo=self.fifo,
        )

        # 3. this step's arrivals on the stamp window: window slot m holds stamp t - (L - 1) + m
        wmask = _window(due, slot)  # [M, N, A, K], M = L, oldest stamp first

        # 4. the shown view: the newest packet received so far, i.e. the last due slot of the window
        #    (found as a uint8 max of 1-based positions: 0 means nothing arrived).
        position = torch.arange(1, L + 1, dtype=torch.uint8, device=dev).view(L, 1, 1, 1)
        newest = (wmask.view(torch.uint8) * position).amax(0).long()  # [N, A, K]
        newest_stamp = t.view(-1, 1, 1) - (L - newest)
        update = (newest > 0) & (newest_stamp > st.shown_stamp)
        st.shown_stamp = torch.where(update, newest_stamp, st.shown_stamp)
        newest_slot = (slot + newest) % L  # window position p (1-based) is ring slot slot + p
        d = g.common_block_size
        if d is not None:  # equal blocks: one row per (stream, block) of the ring [L * N*A*K, d]
            rows = newest_slot.view(-1) * (n * a * k) + st.stream_index
            fresh = st.hist_raw.view(-1, d).index_select(0, rows).view(n, a, k * d)
        else:
            feat_slot = g.block_features(newest_slot).unsqueeze(0)  # [1, N, A, C]
            fresh = st.hist_raw.gather(0, feat_slot).squeeze(0)
        st.shown_raw = torch.where(g.block_features(update), fresh, st.shown_raw)
        st.delay_hist += wmask.view(L, -1).sum(1).flip(0)  # window slot m has delay L - 1 - m

        if not self.emit_packets:
            return None
        # the stamp and age of a window slot follow from its index: expanded views, not data
        window_age = torch.arange(L - 1, -1, -1, device=dev).view(L, 1, 1, 1)
        age = window_age.expand(L, n, a, k)
        stamp = (t.view(1, n, 1, 1) - window_age).expand(L, n, a, k)
        # 5. packet values (absolute frame); slots without an arrival are zeroed, never left holding
        #    data that was not delivered.
        if d is not None:
            # Equal block sizes: a zero window and a copy of only the arrived blocks (a few per stream
            # out of M), gathered from the ring by linear index. *Decision*: the dense alternative
            # (roll the ring, multiply by the mask) reads and writes the whole M x C window twice;
            # this writes it once (the zero fill) and moves only what arrived.
            nak = n * a * k
            w = wmask.view(-1).nonzero().squeeze(-1)  # arrivals, as window (slot, stream, block)
            pos = torch.div(w, nak, rounding_mode="floor")
            ring = w + ((pos + (slot + 1)) % L - pos) * nak  # the same block in the ring
            value = st.hist_abs.new_zeros(L, n, a, k * d)
            value.view(-1, d).index_copy_(0, w, st.hist_abs.view(-1, d).index_select(0, ring))
        else:
            value = _window(st.hist_abs, slot)  # [M, N, A, C]
            # masked_fill, not a multiply: NaN x 0 is NaN, and an empty slot must read exactly 0
            value.masked_fill_(~g.block_features(wmask), 0)
        # Time-major results are exposed as [N, A, M, ...] views (no copy on the step path).
        return tuple(x.permute(1, 2, 0, 3) for x in (value, stamp, age, wmask))

    def _write(self, g, st, td, obs, flat, lead, packets, count_ages: bool = False) -> None:
        """Write the view, the truth, the ages, the packets and the step of group ``g`` into ``td``;
        ``count_ages``: also add the shown ages to the statistics (every control step)."""
        truth_key = g.key(self.keys.true_observation)
        if td.get(truth_key, None) is None:  # obs itself: the view written below is a new tensor
            td.set(truth_key, obs)
        view = g.with_comm(flat, st.shown_raw)
        td.set(g.obs_key, self._unflat(g, view, lead))
        age = st.step.view(-1, 1, 1) - st.shown_stamp
        td.set(g.key(self.keys.block_age), self._unflat(g, age, lead))
        if count_ages:
            flat_age = age.view(-1)
            cap = st.age_hist.numel() - 1
            st.age_hist.index_add_(0, flat_age.clamp_max(cap), torch.ones_like(flat_age))
            st.age_max = torch.maximum(st.age_max, flat_age.max())
            st.age_sum += flat_age.sum()
        if packets is not None:
            pk = key_tuple(g.key(self.keys.packets))
            for name, x in zip(("value", "stamp", "age", "mask"), packets):
                td.set((*pk, name), self._unflat(g, x, lead))
        step = st.step.view(-1, 1, 1).expand(-1, flat.shape[1], 1)
        td.set(g.key(self.keys.step), self._unflat(g, step, lead))

    # ------------------------------------------------------------------ misc
    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        raise RuntimeError(
            "DelayChannel is stateful and only runs inside an env (TransformedEnv): it delays a stream of "
            "steps, not a single tensordict."
        )

    forward = _call

    def statistics(self) -> dict[str, dict]:
        """Cumulative packet counts and delay/age distributions per group since allocation.

        Counts: ``emitted`` = ``delivered`` + ``lost`` (loss model) + ``overflow`` (delay above
        ``max_delay``) + ``in_flight`` (not arrived yet) + ``dropped_at_reset`` (in flight when the
        episode ended).

        Distributions (``{"mean", "p50", "p90", "max", "count"}``, in control steps):

        * ``delay``: per delivered packet, arrival step minus stamp (what the network did; with
          ``fifo=True`` it includes the head-of-line wait behind an older packet);
        * ``shown_age``: per stream and control step (reset observations excluded), the age of what
          the delay-unaware view shows, ``t - stamp`` (what the policy experiences: it also grows
          through losses and outages).
        """
        out = {}
        for group, st in self._state.items():
            e = int(st.emitted.sum()) + st.steps_all_emit * st.emitted.numel()
            lost, over = int(st.lost.sum()), int(st.overflow.sum())
            in_flight = st.queue.in_flight
            out[str(group)] = {
                "emitted": e,
                "delivered": e - lost - over - in_flight - st.dropped,
                "lost": lost,
                "overflow": over,
                "in_flight": in_flight,
                "dropped_at_reset": st.dropped,
                "delay": _summary(st.delay_hist),
                "shown_age": _summary(st.age_hist, int(st.age_max), int(st.age_sum)),
            }
        return out

    def __repr__(self) -> str:
        models = {str(k): repr(v) for k, v in self._delay.items()}
        losses = {str(k): repr(v) for k, v in self._loss.items()}
        return (
            f"{type(self).__name__}(task={self.layout.task!r}, delay={models}, loss={losses}, "
            f"max_delay={self.max_delay}, fifo={self.fifo})"
        )


def _summary(
    hist: torch.Tensor, largest: int | None = None, total_value: int | None = None
) -> dict[str, float | int]:
    """Mean, median, 90th percentile, max and count of a histogram over ``0, 1, 2, ...``.

    ``largest`` and ``total_value`` (the exact max and sum) replace the histogram's own where its
    last bin collects everything above it.
    """
    counts = hist.cpu().double()
    total = float(counts.sum())
    if total == 0:
        return {"mean": float("nan"), "p50": 0, "p90": 0, "max": 0, "count": 0}
    values = torch.arange(counts.numel(), dtype=torch.float64)
    cdf = counts.cumsum(0) / total

    def quantile(q: float) -> int:
        return int(torch.searchsorted(cdf, torch.tensor(q - 1e-12, dtype=torch.float64)))

    mean = (counts * values).sum() / total if total_value is None else total_value / total
    return {
        "mean": float(mean),
        "p50": quantile(0.5),
        "p90": quantile(0.9),
        "max": int(counts.nonzero().max()) if largest is None else int(largest),
        "count": int(total),
    }
