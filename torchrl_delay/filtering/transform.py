"""The belief filter: replace stale communicated features with estimates of their current value.

Placed after :class:`~torchrl_delay.channel.DelayChannel`, the :class:`BeliefFilter` reads each group's
``packets`` and rewrites the same observation key the policy reads: local features pass through, each
communicated block becomes the filter's estimate for the current step, converted back into the block's
frame with the receiver's current own position. The policy's ``in_keys`` do not change.

The transform is the TorchRL edge of the filter: it reads the packet window, steps one
:class:`~torchrl_delay.filtering.kalman.KalmanStreams` per group (the recursion and its state) with a
roll-out strategy (:mod:`~torchrl_delay.filtering.rollout`), and writes the observation.

*Decision*: one filter per **stream** (environment, receiver, block), each with its own state: RDC
samples a delay per block, so the blocks of one receiver carry different stamps; separate streams make
every stream's packets one FIFO sequence (the paper's "per neighbour" filter). With a joint model
(:attr:`TransitionModel.joint <torchrl_delay.filtering.models.TransitionModel.joint>`) a stream is one
(environment, receiver) holding every block (:mod:`~torchrl_delay.filtering.streams`).

Noise: ``Q`` from the world model's one-step error (or ``process_noise=``, scaled by
``process_noise_scale``); ``R`` from the channel (:mod:`~torchrl_delay.filtering.noise`).

Prediction horizon
------------------
``horizon=H`` caps the open-loop prediction: the estimate shown for step ``t`` is the trajectory entry
at stamp ``min(t, s + H)``, ``s`` the stamp of the newest packet used, i.e. at most ``H`` steps
predicted past the newest information; when that stamp has left the trajectory ring (an outage longer
than ``M - H`` steps) the last capped estimate is held. ``H = 0`` shows the filtered state at the newest
packet (a Kalman-smoothed stale view); ``H >= max_delay`` with no loss is the full method. The filter
itself runs unchanged (it keeps predicting to now: the next packet is fused against the right stamp);
only what the policy sees is capped. *Decision*: this is the method's "history window" in the sense
that matters at execution time (how far the model must extrapolate), the counterpart of RDC's window
``k`` of past delayed observations; the GRU's own input history is unbounded (its hidden state
carries the episode).

Delayed commands (look-ahead)
-----------------------------
When the env executes each command ``d`` steps after the policy issues it
(:class:`~torchrl_delay.channel.ActionDelay`), the command chosen at ``t`` acts on the state of
``t + d``. ``lookahead=d`` shows the policy its prediction of that state: the estimate at now, rolled
``d`` model steps further with, as the action input of a model that reads actions, the receiver's own
last ``d`` *commands* (those still in flight), ``P`` growing by ``Q`` per step. Local features are held
at their current value during the roll. The roll is what the policy sees only: the trajectory and the
fused estimates stay at now (the ``error`` output is the estimate of now against the truth). It is the
Smith predictor of control engineering. *Decision*: the nominal delay ``d`` is given, not estimated,
because the receiver cannot observe when its commands arrive; with a random delay give its typical
value.

Optional outputs, beside the observation: ``belief_var`` ``[..., C]`` (the diagonal covariance),
``belief_age`` ``[..., K]`` (steps since the newest packet used), ``belief_error`` ``[..., C]`` (estimate
minus truth in absolute coordinates; metrics only, never for the policy).

Example:
    >>> import torch
    >>> from torchrl.envs import Compose, TransformedEnv
    >>> from torchrl_delay.channel import DelayChannel, FixedDelay
    >>> from torchrl_delay.envs import make_env
    >>> from torchrl_delay.layouts import get_layout
    >>> from torchrl_delay.filtering import BeliefFilter, DampedKinematic
    >>> layout = get_layout("vmas/balance")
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

from torchrl_delay._utils import check_number, env_reset_mask, key_tuple, parent_env
from torchrl_delay.channel.transform import ChannelKeys
from torchrl_delay.filtering.checks import (
    check_action_spec,
    check_channel_layout,
    check_model,
    check_outputs,
    check_packet_shapes,
    check_steps,
    model_inputs,
    per_group,
    require_packets,
)
from torchrl_delay.filtering.kalman import KalmanStreams, StreamConstants
from torchrl_delay.filtering.models import (
    DtypeCast,
    TransitionModel,
    encode_action,
    model_dtype,
)
from torchrl_delay.filtering.noise import (
    check_measurement_noise,
    measurement_noise_of,
    process_noise_of,
)
from torchrl_delay.filtering.rollout import ROLLOUTS, plan_walk
from torchrl_delay.filtering.streams import StreamLayout
from torchrl_delay.layouts.base import GroupLayout, ObservationLayout, as_observation_layout

__all__ = ["BeliefFilter", "StreamLayout"]

Output = Literal["variance", "age", "error"]
OUTPUTS = ("variance", "age", "error")


class BeliefFilter(Transform):
    """Estimate the current value of every communicated block from the channel's delayed packets.

    Args:
        layout: the task layout (the same as the channel's).
        model: a :class:`~torchrl_delay.filtering.models.TransitionModel` (GRU world model, damped
            kinematic, zero-order hold, known linear dynamics), or a mapping group → model (a world
            model is trained per group).
        process_noise: ``Q``, a float or a tensor ``[K, D]`` per group (or a mapping group → tensor);
            defaults to ``model.process_noise()``.
        process_noise_scale: ``Q`` is multiplied by this (1 by default).
        measurement_noise: ``R``: ``"channel"`` (the variance of the channel's observation noise,
            floored at ``10⁻³ Q``), or a float, tensor ``[K, D]`` or mapping group → one of these;
            see :mod:`~torchrl_delay.filtering.noise`.
        measurement_ratio: ``R = c · Q`` instead (the authors' reference code: ``c = 0.4``).
        mode: ``"kalman"`` (predict/update) or ``"standalone"`` (reset to each packet, no update).
        rollout: ``"exact"`` (re-run the model from the verified state to now, the paper's) or
            ``"propagated"`` (one prediction chain, corrections carried to now through each step's
            frozen Jacobian: one model step per stream and control step); see
            :mod:`~torchrl_delay.filtering.rollout`.
        covariance_cap: ``P ≤ R + covariance_cap · Q``.
        horizon: show at most ``horizon`` steps of prediction past the newest packet (``None``: to
            now); see "Prediction horizon" in the module docstring.
        lookahead: show the prediction ``lookahead`` steps past now, rolled with the receiver's
            commands in flight (for delayed actions); see "Delayed commands" in the module docstring.
        outputs: optional extra entries: ``"variance"``, ``"age"``, ``"error"``.
        keys: the channel's key names (:class:`~torchrl_delay.channel.ChannelKeys`).

    Example:
        >>> from torchrl.envs import Compose, TransformedEnv
        >>> from torchrl_delay.channel import DelayChannel, FixedDelay
        >>> from torchrl_delay.envs import make_env
        >>> from torchrl_delay.layouts import get_layout
        >>> from torchrl_delay.filtering import ZeroOrderHold
        >>> layout = get_layout("vmas/balance")
        >>> filt = BeliefFilter(layout, ZeroOrderHold(), process_noise=1e-3, rollout="propagated")
        >>> env = TransformedEnv(make_env("vmas/balance", num_envs=2, seed=0),
        ...                      Compose(DelayChannel(layout, FixedDelay(6)), filt))
        >>> _ = env.rollout(20)
        >>> s = filt.statistics()["agents"]; s["model_steps"] / s["stream_steps"]
        1.0
    """

    def __init__(
        self,
        layout: ObservationLayout | GroupLayout,
        model: TransitionModel | dict[str | None, TransitionModel],
        *,
        process_noise: float | torch.Tensor | dict | None = None,
        process_noise_scale: float = 1.0,
        measurement_noise: Literal["channel"] | float | torch.Tensor | dict = "channel",
        measurement_ratio: float | None = None,
        mode: Literal["kalman", "standalone"] = "kalman",
        rollout: Literal["exact", "propagated"] = "exact",
        covariance_cap: float = 100.0,
        horizon: int | None = None,
        lookahead: int = 0,
        outputs: Sequence[Output] = (),
        keys: ChannelKeys | None = None,
    ) -> None:
        layout = as_observation_layout(layout, "BeliefFilter")
        obs_keys = [g.obs_key for g in layout.groups]
        super().__init__(in_keys=obs_keys, out_keys=obs_keys)
        if mode not in ("kalman", "standalone"):
            raise ValueError(f"mode must be 'kalman' or 'standalone', got {mode!r}.")
        if rollout not in ROLLOUTS:
            raise ValueError(f"rollout must be 'exact' or 'propagated', got {rollout!r}.")
        self.layout, self.mode, self.rollout = layout, mode, rollout
        self.covariance_cap = check_number(covariance_cap, "covariance_cap", 0, True)
        self.process_noise_scale = check_number(
            process_noise_scale, "process_noise_scale", 0, False
        )
        groups = [g.group for g in layout.groups]
        self.measurement_noise, self.measurement_ratio = check_measurement_noise(
            measurement_noise, measurement_ratio, groups
        )
        self.horizon = check_steps(horizon, "horizon", none_ok=True)
        self.lookahead = check_steps(lookahead, "lookahead", upper=255)
        if self.lookahead and self.horizon is not None:
            raise ValueError(
                "lookahead predicts past now and horizon caps the prediction before now: use one."
            )
        self.outputs, self.keys = check_outputs(outputs, OUTPUTS), keys or ChannelKeys()
        models = per_group(model, groups, "model", "transition model")
        for g in layout.groups:
            check_model(g, models[g.group])
        self._models = torch.nn.ModuleDict({_module_key(g): models[g] for g in models})
        self._cast: dict[tuple[str, torch.dtype], TransitionModel] = {}
        # what each group's model reads beside the state: (parts, action width)
        self._inputs = {g.group: model_inputs(g, models[g.group]) for g in layout.groups}
        self._action_classes: dict = {}
        self._streams = {g.group: StreamLayout(g, models[g.group].joint) for g in layout.groups}
        noise = per_group(process_noise, groups, "process_noise", "process noise")
        self._Q = {
            g.group: process_noise_of(g, self._streams[g.group], models[g.group], noise[g.group])
            * self.process_noise_scale
            for g in layout.groups
        }
        self._state: dict[str | None, KalmanStreams] = {}
        self._rollout = ROLLOUTS[rollout](standalone=mode == "standalone")

    @property
    def trace_model_batches(self) -> list[int] | None:
        """When a list, every model call appends its batch size (the benchmark's compute floor)."""
        return self._rollout.trace

    @trace_model_batches.setter
    def trace_model_batches(self, value: list[int] | None) -> None:
        self._rollout.trace = value

    # ------------------------------------------------------------------ specs
    def set_container(self, container) -> None:
        super().set_container(container)
        # Fail when the filter is put in an env, not at the first reset, when no channel precedes it.
        parent = parent_env(self)
        if parent is not None:
            for g in self.layout.groups:
                require_packets(g, parent.observation_spec.keys(True), self.keys)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        for g in self.layout.groups:
            packets = key_tuple(g.key(self.keys.packets))
            require_packets(g, observation_spec.keys(True), self.keys)
            mask_shape = observation_spec[(*packets, "mask")].shape
            value_shape = observation_spec[(*packets, "value")].shape
            check_packet_shapes(g, mask_shape[-1], value_shape[-1])
            check_channel_layout(g, self.parent)
            if self._inputs[g.group][1]:
                self._action_classes[g.group] = check_action_spec(
                    g, self.parent, self._inputs[g.group][1]
                )
            lead = tuple(observation_spec[g.obs_key].shape[:-1])
            dev, dtype = observation_spec[g.obs_key].device, observation_spec[g.obs_key].dtype
            extra = {
                "variance": ("belief_var", g.comm_dim, dtype),
                "age": ("belief_age", g.n_blocks, torch.long),
                "error": ("belief_error", g.comm_dim, dtype),
            }
            for out in self.outputs:
                key, size, dt = extra[out]
                observation_spec[g.key(key)] = Unbounded((*lead, size), dtype=dt, device=dev)
        return observation_spec

    # ------------------------------------------------------------------ reading the data
    def _stepper(self, g: GroupLayout, dtype: torch.dtype) -> TransitionModel:
        """The group's model, run in its own dtype when the observation has another one."""
        model = self.model_of(g)
        own = model_dtype(model)
        if own is None or own == dtype:
            return model
        key = (_module_key(g.group), dtype)
        if key not in self._cast:
            self._cast[key] = DtypeCast(model)
        return self._cast[key]

    def _read(self, g: GroupLayout, td: TensorDictBase):
        """Packets as streams: z ``[M, S, D]``, the per-block mask ``[M, S, blocks]``, step ``[N]``,
        and ``(N, A, M)``."""
        pk = key_tuple(g.key(self.keys.packets))
        value = td.get((*pk, "value"), None)
        if value is None:
            require_packets(g, (), self.keys)
        mask, step = td.get((*pk, "mask")), td.get(g.key(self.keys.step))
        if g.n_agents is None:  # single agent: add the agent dim
            value, mask, step = value.unsqueeze(-3), mask.unsqueeze(-3), step.unsqueeze(-2)
        a, m = value.shape[-3], value.shape[-2]
        value = value.reshape(-1, a, m, value.shape[-1])  # [N, A, M, C]
        mask = mask.reshape(-1, a, m, mask.shape[-1])  # [N, A, M, K]
        n, streams = value.shape[0], self._streams[g.group]
        z = streams.to_streams(value)  # [N, A, M, K, D]
        z = z.permute(2, 0, 1, 3, 4).reshape(m, n * a * streams.k, streams.d)
        zmask = mask.permute(2, 0, 1, 3).reshape(m, n * a * streams.k, streams.blocks)
        return z, zmask, step.reshape(n, a)[:, 0], (n, a, m)

    def _local(self, g: GroupLayout, td: TensorDictBase, n: int, a: int, dtype):
        """The receivers' local features ``[N*A, L]`` of the observation in ``td`` (``None`` when
        the model does not read them)."""
        if "local" not in self._inputs[g.group][0]:
            return None
        obs = td.get(g.obs_key)
        return obs.reshape(n * a, obs.shape[-1])[:, g.local_index.to(obs.device)].to(dtype)

    def _encoded(self, g: GroupLayout, action: torch.Tensor, n: int, a: int) -> torch.Tensor:
        """``action`` as model input ``[N*A, A_dim]`` (categorical: one-hot of the spec's classes)."""
        if g.group not in self._action_classes and self.parent is not None:
            self._action_classes[g.group] = check_action_spec(
                g, self.parent, self._inputs[g.group][1]
            )
        enc = encode_action(action, self._action_classes.get(g.group))
        return enc.reshape(n * a, enc.shape[-1])

    def _executed(self, g: GroupLayout, td, next_td, n: int, a: int) -> torch.Tensor:
        """The receivers' executed actions of this step (an ``ActionDelay``'s ``executed_action``
        when there is one: it is what moved the state)."""
        action = next_td.get(g.key("executed_action"), None)
        return self._encoded(g, td.get(g.key("action")) if action is None else action, n, a)

    def _command(self, g: GroupLayout, td, n: int, a: int) -> torch.Tensor:
        """The receivers' commands in ``td``: the policy's action (an ``ActionDelay`` before the
        filter keeps it as ``command`` and puts the executed one under the action key)."""
        command = td.get(g.key("command"), None)
        return self._encoded(g, td.get(g.key("action")) if command is None else command, n, a)

    # ------------------------------------------------------------------ reset and step
    def _new_state(self, g: GroupLayout, n: int, a: int, m: int, device, dtype) -> KalmanStreams:
        streams, (parts, action_dim) = self._streams[g.group], self._inputs[g.group]
        q = self._Q[g.group].to(device=device, dtype=dtype)
        R = self._measurement_noise(g, q)
        period = streams.period.to(device, dtype) if streams.circular else None
        const = StreamConstants.build(q, R, self.covariance_cap, period, n * a, m)
        model = self._stepper(g, dtype)
        hidden = model.init_hidden(torch.zeros(1, streams.d, device=device, dtype=dtype))
        return KalmanStreams(
            n,
            a,
            streams,
            hidden.shape[-1],
            const,
            local_dim=g.local_index.numel() if "local" in parts else 0,
            action_dim=action_dim,
            commands=self.lookahead,
            propagated=self.rollout == "propagated",
        )

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        for g in self.layout.groups:
            z, _, _, (n, a, m) = self._read(g, tensordict_reset)
            streams, st = self._streams[g.group], self._state.get(g.group)
            if st is None or st.shape != (n, a, streams.k) or st.estimate.device != z.device:
                st = self._state[g.group] = self._new_state(g, n, a, m, z.device, z.dtype)
                env_mask = torch.ones(n, dtype=torch.bool, device=z.device)
            else:
                keys = list(self.parent.reset_keys) if self.parent is not None else ["_reset"]
                env_mask = env_reset_mask(tensordict, keys, n, z.device)
            local = self._local(g, tensordict_reset, n, a, z.dtype)
            # the reset packet (stamp 0) sits in the newest window slot
            starting = env_mask.repeat_interleave(a * streams.k)
            st.reset(z[-1], self._stepper(g, z.dtype), starting, local)
            self._write(g, st, tensordict_reset, n, a)
        return tensordict_reset

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        for g in self.layout.groups:
            st = self._state.get(g.group)
            if st is None:
                raise RuntimeError(
                    "BeliefFilter: step called before reset; call env.reset() first."
                )
            n, a, k = st.shape
            z, block_mask, t, _ = self._read(g, next_tensordict)
            action = None
            if st.action is not None:
                action = self._executed(g, tensordict, next_tensordict, n, a).to(z.dtype)
            with torch.no_grad():
                st.begin_step(self._local(g, next_tensordict, n, a, z.dtype), action)
                kept, block_mask, held = st.store(z, block_mask)
                plan = plan_walk(st, kept, block_mask, held, t.repeat_interleave(a * k))
                self._rollout.walk(st, self._stepper(g, z.dtype), plan)
            if st.commands is not None:  # the command issued at t - 1 joins the ring
                st.push_command(self._command(g, tensordict, n, a).to(z.dtype))
            self._write(g, st, next_tensordict, n, a)
        return next_tensordict

    # ------------------------------------------------------------------ outputs
    def _write(self, g: GroupLayout, st: KalmanStreams, td: TensorDictBase, n: int, a: int) -> None:
        streams = self._streams[g.group]
        x_now, P_shown = st.shown(self.horizon)
        x_shown = x_now
        if self.lookahead:
            x_shown, P_shown = st.look_ahead(
                self._stepper(g, x_now.dtype), self.lookahead, x_now, P_shown
            )

        def comm(t: torch.Tensor) -> torch.Tensor:
            return streams.to_comm(t.view(n, a, streams.k, streams.d))  # [N, A, C]

        est = comm(x_shown)
        if streams.circular:  # back to the observed range [0, period)
            per = g.comm_period.to(est.device, est.dtype)
            est = torch.where(per > 0, torch.remainder(est, torch.where(per > 0, per, 1.0)), est)
        obs = td.get(g.obs_key)
        lead = obs.shape[:-1]
        flat_obs = obs.reshape(n, a, obs.shape[-1])
        td.set(g.obs_key, g.from_absolute(est.to(obs.dtype), flat_obs).reshape(obs.shape))
        if "variance" in self.outputs:
            # a copy: to_comm may return a view of the filter's ring, which later steps overwrite
            td.set(g.key("belief_var"), comm(P_shown).clone().reshape(*lead, -1))
        if "age" in self.outputs:
            t = td.get(g.key(self.keys.step)).reshape(n, a)[:, :1]
            age = t.unsqueeze(-1) - st.newest.view(n, a, g.n_blocks)
            td.set(g.key("belief_age"), age.reshape(*lead, -1))
        if "error" in self.outputs:
            truth = td.get(g.key(self.keys.true_observation)).reshape(n, a, -1)
            err = g.wrap_difference(comm(x_now) - g.to_absolute(truth))
            td.set(g.key("belief_error"), err.reshape(*lead, -1))

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        raise RuntimeError(
            "BeliefFilter is stateful and only runs inside an env, after a DelayChannel."
        )

    forward = _call

    def statistics(self) -> dict[str, dict[str, int]]:
        """Per group: packets skipped because they held NaN or inf, the transition model's work
        (``model_steps``: stream-steps it ran) and ``stream_steps`` (streams x control steps), so
        ``model_steps / stream_steps`` is the average model steps per stream per control step;
        ``receiver_steps`` (receivers x control steps): ``model_steps / receiver_steps`` is the
        model's work per receiver and control step, comparable between per-block and joint streams;
        ``propagated_steps``: stream-steps re-walked with a frozen map (``rollout="propagated"``)."""
        return {str(g): st.statistics() for g, st in self._state.items()}

    def _measurement_noise(self, g: GroupLayout, q: torch.Tensor) -> torch.Tensor:
        noise = self.measurement_noise
        noise = noise[g.group] if isinstance(noise, dict) else noise
        return measurement_noise_of(
            g, self._streams[g.group], q, noise, self.measurement_ratio, self.parent
        )

    def measurement_noise_of(self, g: GroupLayout) -> torch.Tensor:
        """``R`` ``[K, D]`` of group ``g`` in stream layout, as the filter uses it (in the env it
        sits in: ``"channel"`` reads the observation noise placed before it)."""
        st = self._state.get(g.group)
        if st is not None:
            return st.const.measurement_noise[: self._streams[g.group].k].clone()
        return self._measurement_noise(g, self._Q[g.group])

    def __repr__(self) -> str:
        models = {k: type(m).__name__ for k, m in self._models.items()}
        r = (
            f"measurement_ratio={self.measurement_ratio}"
            if self.measurement_ratio is not None
            else f"measurement_noise={self.measurement_noise!r}"
        )
        return (
            f"{type(self).__name__}(models={models}, mode={self.mode!r}, "
            f"rollout={self.rollout!r}, {r})"
        )

    def model_of(self, g: GroupLayout) -> TransitionModel:
        """The transition model of group ``g``."""
        return self._models[_module_key(g.group)]


def _module_key(group) -> str:
    group = group.group if isinstance(group, GroupLayout) else group
    return "__root__" if group is None else str(group)
