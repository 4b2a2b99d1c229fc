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

*Joint receiver streams*: with a joint model (:attr:`TransitionModel.joint
<torchrl_delay.filtering.models.TransitionModel.joint>`) a stream is one (environment, receiver)
holding every block, ``x̂`` ``[C]``: one step predicts every block from all of them. The recursion
below is the same; the packet mask is kept per feature, so each block's packet updates only its own
features, at its own stamp, and a stamp that already holds another block's packet is re-predicted
(not taken from the cache) when a new packet arrives for it. The newest stamp used is kept per block
(the ``age`` output and the horizon are per block).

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

Re-computation is batched over streams and walks each stream only where it changes: a stream is
re-filtered from its own oldest new packet on (or, with nothing new, only at the current stamp: the
cached roll-out is extended by one model step, not re-rolled), and at every window position the
model runs once on the streams that need it (gathered when they are not all of them). A packet's
stamp never held a packet before, so the entry stored there is exactly the prediction from the entry
before it: the oldest new packet costs a Kalman update, no model step. With a fixed delay ``d`` a
stream costs ``d`` model steps per control step (the roll-out from the verified state to now), with
nothing received one; the other streams keep their cached values bit for bit. The sequential model
steps per control step are at most ``M``, never a function of the number of streams or packets; the
counts are in :meth:`BeliefFilter.statistics`. With overtaking packets (``fifo=False`` in the
channel) a packet older than the verified stamp is inserted at its stamp and the trajectory is
re-filtered from there: late packets are used, not dropped (they are always within the window, since
no packet arrives more than ``max_delay`` steps after its stamp).

Noise: ``Q`` per block and feature comes from the world model's one-step error (or ``process_noise=``);
``R = c · Q`` with ``c = measurement_ratio = 0.4`` (the authors' reference code uses ``Q = 0.05``,
``R = 0.02``). ``P`` is capped at ``covariance_cap · Q`` (default 100, i.e. a hundred steps of open-loop
drift): beyond that the next packet is trusted almost fully anyway, and ``P`` stays bounded in long
outages. At an episode start ``x̂`` is the reset packet, ``P = R`` and ``h`` the model's initial state.

A model with a receiver context (``model.context_dim > 0``, see
:mod:`~torchrl_delay.filtering.models`) also gets, at every model step from stamp ``s - 1`` to ``s``,
the receiver's own local features at both stamps: the filter keeps them in a ring beside the
trajectory (one row per (environment, receiver), shared by its blocks), written from the observation
at each step and at each (partial) reset, so re-walks from an old stamp see the context of that stamp.

``mode="standalone"`` is the paper's noise ablation ("GRU alone"): on a packet the state is reset to
it (``x̂ = z``) instead of a Kalman update; between packets it rolls out open-loop exactly like the
Kalman mode.

Roll-out modes
--------------
``rollout="exact"`` (the default, the paper's Algorithm 1) re-runs the model from the verified state
to now whenever a packet moves it: ``d`` model steps per stream and control step at a fixed delay
``d``. ``rollout="propagated"`` is the delayed-measurement extrapolation of Alexander (1991) /
Larsen et al. (1998) with the filter's own Jacobian: the trajectory is *one* prediction chain per
stream, and the model runs exactly **once** per stream and control step, at the current stamp.

*Decision*: when the chain reaches a stamp ``s`` (``s`` is "now"), the model step that produced it is
stored as its local affine map ``x[s] = J[s] ⊙ x[s-1] + b[s]`` with ``b[s] = f(x_lin, h) - J[s] ⊙ x_lin``
(``x_lin`` the state it was run from, ``J = I`` unless the model gives its diagonal Jacobian). A
re-walk of older stamps (steps 2-3 above) uses these frozen maps instead of the model: a Kalman
correction ``δ`` at stamp ``s`` reaches every later stamp through the product of the frozen ``J``
(with the default identity, the same ``δ`` is added to every later chain state), covariances follow ``P = J² P + Q`` exactly as in the
exact mode, packets are processed in timestamp order with the same gains, and late (overtaking)
packets are re-filtered the same way. Only the current stamp runs the model, from the *corrected*
previous state. Consequences:

* the GRU hidden state is the chain's own: a correction never re-runs the GRU, so ``h`` at a stamp is
  the one computed when that stamp was "now" (from the state then), and the next step continues from
  it. The exact mode's "verified hidden state" separation is given up for a constant cost;
* for a model whose map is affine in ``x`` with ``h`` independent of ``x`` (zero-order hold,
  ``x + c``, :class:`~torchrl_delay.filtering.models.DiagonalLinear`) both modes give the same
  estimates up to float rounding; for the GRU they differ by the linearisation error (see
  ``benchmarks/filter_rmse.py --rollout both``). That error is not small: the GRU carries its
  dynamics (velocities) in ``h`` and in the increments it produced from the uncorrected chain, and
  a correction reaches neither; the exact re-roll feeds the corrected state through the recurrence
  again. On VMAS balance with the shipped world model the RMSE vs truth is about 1.2-1.5x the exact
  mode's (fixed delay 6: 0.027 vs 0.018; stale 0.041). A dense one-step Jacobian (finite
  differences, ``h`` fixed) did not close the gap in a trial, so it is not offered. Use this mode
  where ``d`` GRU steps per control step do not fit the budget, the exact mode where accuracy
  matters;
* resets, partial resets, NaN/inf packets (skipped), circular features (wrapped innovations) and the
  ``"standalone"`` mode are handled exactly as in the exact mode; standalone + propagated sets the
  chain to the packet at its stamp and carries the offset to now through the frozen maps;
* during an outage the chain is extended open-loop by one model step per control step (as exact).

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
carries the episode). ``benchmarks/paper_experiments.py --experiments d_horizon`` sweeps it.

Delayed commands (look-ahead)
-----------------------------
When the env executes each command ``d`` steps after the policy issues it
(:class:`~torchrl_delay.channel.ActionDelay`), the command chosen at ``t`` acts on the state of
``t + d``. ``lookahead=d`` shows the policy its prediction of that state: the estimate at now, rolled
``d`` model steps further with, as the action input of a model that reads actions, the receiver's own
last ``d`` *commands* (those still in flight: with a delay of ``d`` the command issued at ``t - d + j``
is executed from ``t + j``; the receiver knows them, it issued them), ``P`` growing by ``Q`` per step.
Local features are held at their current value during the roll. The roll is what the policy sees
only: the trajectory and the fused estimates stay at now (the ``error`` output is the estimate of now
against the truth). It is the Smith predictor of control engineering; ``lookahead=0`` (default) shows
the estimate of now. *Decision*: the nominal delay ``d`` is given, not estimated, because the receiver
cannot observe when its commands arrive; with a random delay give its typical value.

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

import math
import numbers
from collections.abc import Sequence
from typing import Literal

import torch
from tensordict import TensorDictBase
from torchrl.data import Composite, Unbounded
from torchrl.envs.transforms import Transform

from torchrl_delay._utils import (
    check_bool,
    check_group_keys,
    env_reset_mask,
    iter_transforms,
    key_tuple,
    parent_env,
)
from torchrl_delay.channel.transform import ChannelKeys, DelayChannel
from torchrl_delay.filtering.models import (
    DtypeCast,
    TransitionModel,
    action_classes,
    encode_action,
    known_inputs_of,
    model_dtype,
)
from torchrl_delay.layouts.base import (
    GroupLayout,
    LayoutError,
    ObservationLayout,
    as_observation_layout,
    identity_differences,
)

__all__ = ["BeliefFilter", "StreamLayout"]

Output = Literal["variance", "age", "error"]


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


class _FilterState:
    """Per-group trajectory ring ``[R, S, ...]`` (``R = M + 1`` stamps, ``S = N·A·K`` per-block
    streams or ``S = N·A`` joint ones, each holding ``blocks`` layout blocks)."""

    def __init__(
        self,
        n,
        a,
        k,
        d,
        h,
        m,
        device,
        dtype,
        propagated: bool = False,
        local: int = 0,
        action: int = 0,
        commands: int = 0,
        blocks: int = 1,
    ) -> None:
        r, s = m + 1, n * a * k
        # receiver context: the receivers' local features at every stamp [R, N*A, L] (L = 0: none)
        self.u = torch.zeros(r, n * a, local, device=device, dtype=dtype) if local else None
        # the receivers' executed actions into every stamp [R, N*A, A_dim] (A_dim = 0: none)
        self.act = torch.zeros(r, n * a, action, device=device, dtype=dtype) if action else None
        self.has_context = bool(local or action)
        # lookahead: the receivers' last commands, oldest first [H, N*A, A_dim] (H = 0: none)
        self.commands = (
            torch.zeros(commands, n * a, action, device=device, dtype=dtype)
            if commands and action
            else None
        )
        self.x = torch.zeros(r, s, d, device=device, dtype=dtype)
        self.P = torch.zeros(r, s, d, device=device, dtype=dtype)
        self.h = torch.zeros(r, s, h, device=device, dtype=dtype)
        self.z = torch.zeros(r, s, d, device=device, dtype=dtype)
        self.zmask = torch.zeros(r, s, dtype=torch.bool, device=device)  # any packet at the stamp
        # joint streams: which features hold a packet at each stamp (their block's packet arrived)
        self.zfeat = torch.zeros(r, s, d, dtype=torch.bool, device=device) if blocks > 1 else None
        # rollout="propagated": the frozen affine map of the model step that produced each stamp
        # (offset b; Jacobian diagonal J, allocated on first use by a model that gives one)
        self.b = torch.zeros(r, s, d, device=device, dtype=dtype) if propagated else None
        self.J: torch.Tensor | None = None
        # stamp of the newest packet used, per (stream, block of the stream): [S * blocks]
        self.newest = torch.zeros(s * blocks, dtype=torch.long, device=device)
        self.blocks = blocks
        self.ring = 0  # slot of the current stamp
        self.t = torch.zeros(s, dtype=torch.long, device=device)  # current stamp of each stream
        self.held: tuple[torch.Tensor, torch.Tensor] | None = None  # horizon: last shown (x, P)
        self.shape = (n, a, k)
        self.skipped = 0  # packets with NaN/inf values
        self.model_steps = 0  # stream-steps of the transition model (the GRU's work)
        self.propagated_steps = 0  # stream-steps re-walked with a frozen affine map (no model)
        self.stream_steps = 0  # stream-control-steps filtered
        self.receiver_steps = 0  # receiver-control-steps filtered (N·A per control step)
        # Per-stream constants, built once (see BeliefFilter._constants).
        self.const: dict[str, torch.Tensor | None] = {}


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
        rollout: ``"exact"`` (re-run the model from the verified state to now, the paper's) or
            ``"propagated"`` (one prediction chain, corrections carried to now through each step's
            frozen Jacobian: one model step per stream and control step); see the module docstring.
        covariance_cap: ``P ≤ covariance_cap · Q``.
        horizon: show at most ``horizon`` steps of prediction past the newest packet (``None``: to
            now); see "Prediction horizon" in the module docstring.
        lookahead: show the prediction ``lookahead`` steps past now, rolled with the receiver's
            commands in flight (for delayed actions); see "Delayed commands" in the module docstring.
        outputs: optional extra entries: ``"variance"``, ``"age"``, ``"error"``.
        keys: the channel's key names (:class:`~torchrl_delay.channel.ChannelKeys`).

    See the module docstring for the recursion.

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
        measurement_ratio: float = 0.4,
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
        if rollout not in ("exact", "propagated"):
            raise ValueError(f"rollout must be 'exact' or 'propagated', got {rollout!r}.")
        for name, value, ok in (
            ("measurement_ratio", measurement_ratio, lambda v: v >= 0),
            ("covariance_cap", covariance_cap, lambda v: v > 0),
        ):
            if (
                isinstance(value, bool)
                or not isinstance(value, numbers.Real)
                or not math.isfinite(value)
                or not ok(value)
            ):
                bound = ">= 0" if name == "measurement_ratio" else "> 0"
                raise ValueError(
                    f"BeliefFilter: {name} must be a finite number {bound}, got {value!r}."
                )
        if horizon is not None and (
            isinstance(horizon, bool)
            or not isinstance(horizon, (int, float))
            or not float(horizon).is_integer()
            or horizon < 0
        ):
            raise ValueError(f"horizon must be None or an integer >= 0, got {horizon!r}.")
        self.horizon = None if horizon is None else int(horizon)
        if (
            isinstance(lookahead, bool)
            or not isinstance(lookahead, (int, float))
            or not float(lookahead).is_integer()
            or not 0 <= lookahead <= 255
        ):
            raise ValueError(f"lookahead must be an integer in [0, 255], got {lookahead!r}.")
        if lookahead and horizon is not None:
            raise ValueError(
                "lookahead predicts past now and horizon caps the prediction before now: use one."
            )
        self.lookahead = int(lookahead)
        if isinstance(outputs, str):
            raise TypeError(
                f"BeliefFilter: outputs is a sequence of names, got the string {outputs!r}; pass "
                f"outputs=({outputs!r},)."
            )
        bad = set(outputs) - {"variance", "age", "error"}
        if bad:
            raise ValueError(
                f"Unknown outputs {sorted(bad)}; choose from 'variance', 'age', 'error'."
            )
        self.layout, self.mode, self.rollout = layout, mode, rollout
        groups = [g.group for g in layout.groups]
        models = model if isinstance(model, dict) else {g: model for g in groups}
        if isinstance(process_noise, dict):
            missing = [g for g in groups if g not in process_noise]
            if missing:
                raise KeyError(
                    f"No process noise for groups {missing}; the mapping has "
                    f"{list(process_noise)}: give one per group of the layout."
                )
            check_group_keys(process_noise, groups, "process_noise", "BeliefFilter")
        missing = [g.group for g in layout.groups if g.group not in models]
        if missing:
            raise KeyError(
                f"No transition model for groups {missing}; the mapping has {list(models)}."
            )
        check_group_keys(models, groups, "model", "BeliefFilter")
        for g in layout.groups:
            self._check_model(g, models[g.group])
        self._models = torch.nn.ModuleDict({_module_key(g): models[g] for g in models})
        self._cast: dict[tuple[str, torch.dtype], TransitionModel] = {}
        # what each group's model reads beside the state, and the action width it expects
        self._inputs: dict = {}
        self._action_dim: dict = {}
        self._action_classes: dict = {}
        for g in layout.groups:
            want = int(getattr(models[g.group], "context_dim", 0))
            parts = known_inputs_of(models[g.group])
            local = 2 * g.local_index.numel() if "local" in parts else 0
            action = want - local
            if ("action" in parts and action < 1) or ("action" not in parts and want != local):
                raise LayoutError(
                    f"the transition model of group {g.group!r} reads a context of {want} features "
                    f"({' + '.join(parts) or 'nothing'}), but the layout's group has L = "
                    f"{g.local_index.numel()} local features (2 L = {2 * g.local_index.numel()} "
                    "for 'local'); use the model trained for this layout."
                )
            self._inputs[g.group] = parts
            self._action_dim[g.group] = action if "action" in parts else 0
        self.measurement_ratio, self.covariance_cap = (
            float(measurement_ratio),
            float(covariance_cap),
        )
        self.outputs = tuple(outputs)
        self.keys = keys or ChannelKeys()
        self._streams = {
            g.group: StreamLayout(g, joint=models[g.group].joint) for g in layout.groups
        }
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
            try:
                q = torch.as_tensor(q, dtype=torch.float32)
            except (TypeError, ValueError, RuntimeError):
                raise TypeError(
                    f"process noise for group {g.group!r} must be a float or a tensor, got {q!r}."
                ) from None
            if st.joint and tuple(q.shape) == (g.n_blocks, max(g.block_sizes)):
                # a per-block [K, D] noise for a joint model: the same value per feature
                q = StreamLayout(g).to_comm(q).view(1, -1)
            try:
                q = q.expand(st.k, st.d).clone()
            except RuntimeError:
                raise ValueError(
                    f"process noise of shape {tuple(q.shape)} does not fit group {g.group!r}: need a float "
                    f"or a tensor broadcasting to [K, D] = [{st.k}, {st.d}]."
                ) from None
            if not torch.isfinite(q).all() or (q < 0).any():
                raise ValueError(
                    f"process noise Q of group {g.group!r} must be finite and >= 0, got "
                    f"{q.tolist()}: a NaN Q would make every estimate NaN. Pass process_noise= "
                    "or a world model whose stored one-step error is finite."
                )
            self._Q[g.group] = q
        self._state: dict = {}
        #: When a list, every model call appends its batch size (the benchmark's compute floor).
        self.trace_model_batches: list[int] | None = None

    # ------------------------------------------------------------------ specs
    def set_container(self, container) -> None:
        super().set_container(container)
        # Fail when the filter is put in an env, not at the first reset, when no channel precedes it.
        parent = parent_env(self)
        if parent is not None:
            spec = parent.observation_spec
            for g in self.layout.groups:
                self._require_packets(g, spec.keys(True))

    def _require_packets(self, g: GroupLayout, keys) -> None:
        packets = g.key(self.keys.packets)
        if (*key_tuple(packets), "value") not in keys:
            raise LayoutError(
                f"BeliefFilter needs the packets {packets!r} of a DelayChannel placed before it "
                "(with emit_packets=True), e.g. TransformedEnv(env, Compose(DelayChannel(layout, "
                "delay), BeliefFilter(layout, model))); the data has no such entry. For delay-free "
                "data, use DelayChannel(layout, FixedDelay(0))."
            )

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        for g in self.layout.groups:
            packets = g.key(self.keys.packets)
            self._require_packets(g, observation_spec.keys(True))
            mask_shape = observation_spec[(*key_tuple(packets), "mask")].shape
            value_shape = observation_spec[(*key_tuple(packets), "value")].shape
            if mask_shape[-1] != g.n_blocks or value_shape[-1] != g.comm_dim:
                raise LayoutError(
                    f"BeliefFilter: the channel's packets of group {g.group!r} carry "
                    f"{mask_shape[-1]} blocks and {value_shape[-1]} features, the filter's layout "
                    f"{g.n_blocks} blocks and {g.comm_dim} features; build the filter with the "
                    "channel's layout."
                )
            self._check_channel_layout(g)
            if self._action_dim[g.group]:
                self._check_action_spec(g)
            m = mask_shape[-2]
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

    # ------------------------------------------------------------------ checks
    @staticmethod
    def _check_model(g: GroupLayout, model) -> None:
        """The model must be a transition model made for this group's layout."""
        if not isinstance(model, TransitionModel):
            raise TypeError(
                f"the model of group {g.group!r} must be a TransitionModel (a world model, "
                f"DampedKinematic, ZeroOrderHold, ...), got {type(model).__name__}."
            )
        sizes = getattr(model, "block_sizes", None)
        if sizes is not None and list(sizes) != list(g.block_sizes):
            raise LayoutError(
                f"the transition model of group {g.group!r} was built for blocks of sizes "
                f"{list(sizes)}, but the layout's group has {g.n_blocks} blocks of sizes "
                f"{list(g.block_sizes)} ({[b.name for b in g.blocks]}); use the model trained for "
                "this layout (for several groups, map each group to its own model)."
            )
        if model.layout_identity is not None:
            problems = identity_differences(model.layout_identity, g)
            if problems:
                raise LayoutError(
                    f"the transition model of group {g.group!r} was trained for another layout "
                    f"(model vs filter): " + "; ".join(problems) + ". Use the model trained for "
                    "this layout (for several groups, map each group to its own model)."
                )

    def _check_action_spec(self, g: GroupLayout) -> None:
        """A model reading the receiver's actions needs them, with the width it was trained on."""
        key = g.key("action")
        spec = None if self.parent is None else self.parent.full_action_spec
        if spec is None or key not in spec.keys(True):
            raise LayoutError(
                f"the transition model of group {g.group!r} reads the receiver's actions, but the "
                f"env has no action {key!r}."
            )
        classes = action_classes(spec[key])
        width = int(spec[key].shape[-1]) if classes is None else classes
        if width != self._action_dim[g.group]:
            raise LayoutError(
                f"the transition model of group {g.group!r} reads {self._action_dim[g.group]} "
                f"action features, the env's action {key!r} encodes to {width}; use the model "
                "trained with this env's actions."
            )
        self._action_classes[g.group] = classes

    def _actions(self, g: GroupLayout, td, next_td, n: int, a: int) -> torch.Tensor:
        """The receivers' executed actions of this step ``[N*A, A_dim]`` (an ``ActionDelay``'s
        ``executed_action`` when there is one: it is what moved the state)."""
        action = next_td.get(g.key("executed_action"), None)
        return self._encoded(g, td.get(g.key("action")) if action is None else action, n, a)

    def _commands(self, g: GroupLayout, td, n: int, a: int) -> torch.Tensor:
        """The receivers' commands in ``td``: the policy's action (an ``ActionDelay`` before the
        filter keeps it as ``command`` and puts the executed one under the action key)."""
        command = td.get(g.key("command"), None)
        return self._encoded(g, td.get(g.key("action")) if command is None else command, n, a)

    def _encoded(self, g: GroupLayout, action: torch.Tensor, n: int, a: int) -> torch.Tensor:
        """``action`` as model input ``[N*A, A_dim]`` (categorical: one-hot of the spec's classes)."""
        if g.group not in self._action_classes and self.parent is not None:
            self._check_action_spec(g)
        enc = encode_action(action, self._action_classes.get(g.group))
        return enc.reshape(n * a, enc.shape[-1])

    @torch.no_grad()
    def _look_ahead(self, g: GroupLayout, st: _FilterState, x, P):
        """Roll the shown estimate ``lookahead`` steps past now (see "Delayed commands")."""
        model = self._stepper(g, x.dtype)
        c = self._constants(g, st, x.device, x.dtype)
        p = st.ring
        h = st.h[p]
        model.prepare()
        try:
            for j in range(self.lookahead):  # local features held at now
                command = None if st.commands is None else st.commands[j]
                ctx = _context(st, p, p, command) if st.has_context else None
                x, h = model.step(x, h, c["blocks"], ctx)
                P = torch.minimum(P + c["q"], c["cap"])
        finally:
            model.release()
        return x, P

    def _check_channel_layout(self, g: GroupLayout) -> None:
        """The channel placed before the filter must use the same layout for ``g``."""
        for t in iter_transforms(self.parent):
            if not isinstance(t, DelayChannel):
                continue
            groups = {h.group: h for h in t.layout.groups}
            if g.group not in groups:
                raise LayoutError(
                    f"BeliefFilter: group {g.group!r} is not delayed by the channel before it "
                    f"(its layout has groups {list(groups)})."
                )
            if groups[g.group] != g:
                raise LayoutError(
                    f"BeliefFilter: the layout of group {g.group!r} differs from the channel's: "
                    f"filter {_blocks(g)} vs channel {_blocks(groups[g.group])}. Build both "
                    "from the same layout object."
                )
            return

    # ------------------------------------------------------------------ helpers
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
        and the shapes."""
        pk = key_tuple(g.key(self.keys.packets))
        value = td.get((*pk, "value"), None)
        if value is None:
            self._require_packets(g, ())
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
        zmask = mask.permute(2, 0, 1, 3).reshape(m, n * a * streams.k, streams.blocks)
        t = step.reshape(n, a)[:, 0]
        return z, zmask, t, (n, a, m)

    def _local(self, g: GroupLayout, td: TensorDictBase, n: int, a: int) -> torch.Tensor:
        """The receivers' local features ``[N*A, L]`` of the observation in ``td``."""
        obs = td.get(g.obs_key)
        return obs.reshape(n * a, obs.shape[-1])[:, g.local_index.to(obs.device)]

    def _noise(self, g, device, dtype, n, a):
        q = self._Q[g.group].to(device=device, dtype=dtype)  # [K, D]
        q = q.expand(n * a, *q.shape).reshape(-1, q.shape[-1])  # [S, D]
        return q, self.measurement_ratio * q

    def _block_ids(self, n, a, k, device):
        return torch.arange(k, device=device).repeat(n * a)

    # ------------------------------------------------------------------ reset
    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        for g in self.layout.groups:
            z, _, _, (n, a, m) = self._read(g, tensordict_reset)
            streams = self._streams[g.group]
            q, R = self._noise(g, z.device, z.dtype, n, a)
            x0 = z[-1]  # the reset packet (stamp 0) sits in the newest window slot
            # A non-finite reset packet starts its block at 0 with the largest covariance, so the
            # first valid packet is trusted fully; it is counted like any skipped packet.
            bad_block = streams.block_any(~torch.isfinite(x0))  # [S, blocks]
            bad = streams.features(bad_block)
            x0 = torch.where(bad, torch.zeros_like(x0), x0)
            P0 = torch.where(bad, self.covariance_cap * q, R)
            h0 = self._stepper(g, z.dtype).init_hidden(x0)
            st = self._state.get(g.group)
            if st is None or st.shape != (n, a, streams.k) or st.x.device != z.device:
                st = _FilterState(
                    n,
                    a,
                    streams.k,
                    streams.d,
                    h0.shape[-1],
                    m,
                    z.device,
                    z.dtype,
                    propagated=self.rollout == "propagated",
                    local=g.local_index.numel() if "local" in self._inputs[g.group] else 0,
                    action=self._action_dim[g.group],
                    commands=self.lookahead,
                    blocks=streams.blocks,
                )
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
            st.skipped += int((bad_block & smask.view(-1, 1)).sum())
            st.h[p] = torch.where(s1, h0, st.h[p])
            e1 = env_mask.repeat_interleave(a).view(-1, 1)
            if st.u is not None:
                st.u[p] = torch.where(
                    e1, self._local(g, tensordict_reset, n, a).to(z.dtype), st.u[p]
                )
            if st.act is not None:  # no action led to an episode's first stamp
                st.act[p] = st.act[p].masked_fill(e1, 0)
            if st.commands is not None:  # no command in flight at an episode start
                st.commands = st.commands.masked_fill(e1.view(1, -1, 1), 0)
            st.zmask &= ~smask.view(1, -1)
            if st.zfeat is not None:
                st.zfeat &= ~smask.view(1, -1, 1)
            st.newest = st.newest.masked_fill(smask.repeat_interleave(streams.blocks), 0)
            st.t = st.t.masked_fill(smask, 0)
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
            n, a, _ = st.shape
            action = (
                self._actions(g, tensordict, next_tensordict, n, a) if st.act is not None else None
            )
            self._advance(g, st, next_tensordict, action)
            if st.commands is not None:  # the command issued at t - 1 joins the ring
                command = self._commands(g, tensordict, n, a).to(st.x.dtype)
                st.commands = torch.cat([st.commands[1:], command.unsqueeze(0)])
            self._write(g, st, next_tensordict, n, a)
        return next_tensordict

    def _constants(self, g: GroupLayout, st: _FilterState, device, dtype) -> dict:
        """Per-stream ``[S, D]`` constants of the recursion, built once per state allocation."""
        if st.const:
            return st.const
        n, a, k = st.shape
        m = st.x.shape[0] - 1
        q, R = self._noise(g, device, dtype, n, a)
        streams = self._streams[g.group]
        period = None
        if streams.circular:
            period = streams.period.to(device, dtype).expand(n * a, -1, -1).reshape(-1, streams.d)
        # gain = (P + e) / (P + e + R) with e = 1 where R = 0: exactly P / (P + R) where R > 0, and
        # exactly 1 where R = 0 (the padding, a zero Q): the old where/clamp, without the branches.
        safe = None if period is None else torch.where(period > 0, period, 1.0)
        st.const = {
            "q": q,
            "R": R,
            "cap": self.covariance_cap * q,
            "e": (R == 0).to(dtype),
            "period": period,
            "circ": None if period is None else period > 0,
            "safe": safe,
            "half": None if period is None else safe / 2,
            "blocks": self._block_ids(n, a, k, device),
            # per-block rows (streams are (env, agent, block) in that order), gathered by block id
            # for the compacted walk: [K, 2D] (q, cap) and [K, 5D] (R, e, safe, half, circ)
            "walk_table": torch.cat([q[:k], self.covariance_cap * q[:k]], 1),
            "upd_table": torch.cat(
                [
                    R[:k],
                    (R[:k] == 0).to(dtype),
                    *(
                        (
                            torch.ones_like(R[:k]),
                            torch.full_like(R[:k], 0.5),
                            torch.zeros_like(R[:k]),
                        )
                        if period is None
                        else (safe[:k], safe[:k] / 2, (period[:k] > 0).to(dtype))
                    ),
                ],
                1,
            ),
            "pos": torch.arange(m, device=device),
            "pos1": torch.arange(1, m + 1, dtype=torch.uint8, device=device).view(m, 1),
            "rpos": torch.arange(m, 0, -1, dtype=torch.uint8, device=device).view(m, 1),
            # ring slots of the window positions, for each ring pointer p
            "slot_index": (
                torch.arange(m + 1, device=device).view(-1, 1)
                - (m - 1)
                + torch.arange(m, device=device)
            )
            % (m + 1),
        }
        return st.const

    def _update(self, x, P, z, c, sel, features=None):
        """Kalman update (H = I, elementwise) of the streams ``sel`` that hold a packet; standalone
        mode resets to it. Circular features wrap the innovation (continuous, unwrapped state).
        ``features`` ``[S', D]`` (joint streams): only the features whose block holds a packet at
        this stamp are updated, the others keep their prediction."""

        if sel is None:

            def pick(name):
                return c[name]
        else:  # the per-block constants of the selected streams: one gather of a [K, 5D] table
            d = x.shape[-1]
            parts = dict(
                zip(
                    ("R", "e", "safe", "half", "circ"),
                    c["upd_table"].index_select(0, c["blocks"].index_select(0, sel)).split(d, 1),
                )
            )
            if c["period"] is not None:
                parts["circ"] = parts["circ"] > 0

            def pick(name):
                return parts[name]

        innovation = z - x
        if c["period"] is not None:
            safe, half = pick("safe"), pick("half")
            wrapped = torch.remainder(innovation + half, safe) - half
            circ = pick("circ")
            innovation = torch.where(circ, wrapped, innovation)
        if self.mode == "standalone":
            x_new, P_new = x + innovation, pick("R").expand_as(P).clone()
        else:
            pe = P + pick("e")
            gain = pe / (pe + pick("R"))
            # the same operation order as the textbook form (bit-compatible with the reference)
            x_new, P_new = x + gain * innovation, (1 - gain) * P
        if features is None:
            return x_new, P_new
        return torch.where(features, x_new, x), torch.where(features, P_new, P)

    @torch.no_grad()
    def _advance(
        self,
        g: GroupLayout,
        st: _FilterState,
        td: TensorDictBase,
        action: torch.Tensor | None = None,
    ) -> None:
        """One control step of every stream (see the module docstring for the recursion).

        Fast path (same results as walking every stream over the whole re-filtered range):

        * *cached predictions*: a packet's stamp never held a packet before (one packet per stamp and
          stream), so the entry stored there is exactly the prediction from the entry before it; the
          oldest new packet of a stream costs a Kalman update only, no model step. With a fixed delay
          ``d`` this makes ``d`` model steps per control step (the roll-out to now), not ``d + 1``;
        * *per-stream walk*: stream ``s`` is walked only from its own oldest new packet (or only at the
          current stamp when nothing new arrived: the cached roll-out is extended by one step). At each
          window position the model runs on the streams that need it, gathered when they are not all
          (``index_select`` / ``index_copy_``), so the model's work is the sum over streams, not the
          batch's worst stream times the number of streams;
        * positions with no packet among the walked streams skip the update maths; the small per-
          position counts come to the host in one transfer per control step.
        """
        z, bmask, t, (_, a, m) = self._read(g, td)
        dev, r = z.device, m + 1
        c = self._constants(g, st, dev, z.dtype)
        s_all = z.shape[1]
        model = self._stepper(g, z.dtype)
        # the ring advances to the current stamp; window position i <-> ring slot (p - (m-1) + i) % r
        st.ring = p = (st.ring + 1) % r
        slots = [(p - (m - 1) + i) % r for i in range(m)]
        st.zmask[p] = False  # the slot recycled for stamp t holds nothing yet
        if st.zfeat is not None:
            st.zfeat[p] = False
        if st.u is not None:  # the receivers' local features at stamp t
            st.u[p] = self._local(g, td, st.shape[0], a).to(z.dtype)
        if st.act is not None:  # the receivers' executed actions from stamp t - 1 to t
            st.act[p] = action.to(z.dtype)
        if st.zfeat is None:
            zmask = self._store_streams(st, c, p, z, bmask.squeeze(-1))
            bmask = zmask.unsqueeze(-1)
            held = None
        else:
            held = st.zmask.index_select(0, c["slot_index"][p])  # [M, S] before this step
            zmask, bmask = self._store_joint(st, self._streams[g.group], c, p, z, bmask)
        pos = c["pos"].view(m, 1)  # window positions
        ks = a * st.shape[2]
        t_s = t.repeat_interleave(ks)  # [S] episode step of each stream
        st.t = t_s
        # newest packet per (stream, block) and oldest new packet per stream, as uint8 maxima over
        # the window (a reduction over the leading dim vectorises; argmax over it is ~10x slower at
        # 6k streams)
        b8 = bmask.view(torch.uint8)
        last = (b8 * c["pos1"].view(m, 1, 1)).amax(0).view(-1)  # 1-based newest position, 0: none
        t_b = t_s if st.blocks == 1 else t_s.repeat_interleave(st.blocks)
        st.newest = torch.maximum(st.newest, torch.where(last > 0, t_b - m + last, -1))
        z8 = zmask.view(torch.uint8)
        # per stream: own oldest new packet (m: none), first position with a stamp > 0, walk start
        own_first = m - (z8 * c["rpos"]).amax(0).long()
        lo_s = (m - t_s).clamp_min(0)
        start = torch.maximum(own_first.clamp_max(m - 1), lo_s)  # [S]
        # the start holds a packet of an older stamp: its prediction is stored (the current stamp's
        # entry is new: always predicted). A joint stream's stamp may already hold another block's
        # packet from an earlier step: its entry is then updated, not the prediction, and is
        # re-predicted (per-block streams get one packet per stamp, so never).
        cached = (start == own_first) & (start < m - 1)
        if held is not None:
            cached &= ~held.gather(0, start.view(1, -1)).squeeze(0)
        active = pos >= start.view(1, -1)  # [M, S]
        run = active & ~(cached.view(1, -1) & (pos == start.view(1, -1)))
        has_z = active & st.zmask.index_select(0, c["slot_index"][p])
        counts = torch.stack([active.sum(1), run.sum(1), has_z.sum(1)]).tolist()  # one host sync
        st.stream_steps += s_all
        st.receiver_steps += st.shape[0] * st.shape[1]
        trace = self.trace_model_batches
        # the identity Jacobian (the default) needs no call
        has_jac = type(model).jacobian_diag is not TransitionModel.jacobian_diag
        model.prepare()
        try:
            self._walk(st, model, c, counts, slots, run, has_z, has_jac, trace)
        finally:
            model.release()

    @staticmethod
    def _store_streams(st: _FilterState, c: dict, p: int, z, zmask) -> torch.Tensor:
        """Store this step's packets of per-block streams at their stamps; returns the mask of
        those kept ``[M, S]`` (NaN/inf packets are skipped and counted).

        Sparse: a few packets per stream arrive out of the M window slots, so only those are checked
        and moved (window -> ring index)."""
        s_all, d = z.shape[1], z.shape[-1]
        arrived = zmask.reshape(-1).nonzero().squeeze(-1)  # window coordinates i * S + s
        zs = z.reshape(-1, d).index_select(0, arrived)
        # skip packets that carry NaN/inf: they never reach the state (one reduction: a NaN/inf
        # feature makes the sum non-finite; so would finite features summing past ~3e38)
        ok = torch.isfinite(zs.sum(-1))
        n_bad = int(arrived.numel() - ok.sum())
        if n_bad:
            st.skipped += n_bad
            zmask = zmask.clone(memory_format=torch.contiguous_format)
            zmask.view(-1).index_fill_(0, arrived[~ok], False)
            arrived, zs = arrived[ok], zs[ok]
        i_win = torch.div(arrived, s_all, rounding_mode="floor")
        ring = arrived + (c["slot_index"][p].index_select(0, i_win) - i_win) * s_all
        st.z.view(-1, d).index_copy_(0, ring, zs)
        st.zmask.view(-1).index_fill_(0, ring, True)
        return zmask

    @staticmethod
    def _store_joint(st: _FilterState, streams: StreamLayout, c: dict, p: int, z, bmask):
        """Store this step's packets of joint streams: each block's packet at its own stamp, beside
        the packets of other blocks stored there before. Returns ``(any packet [M, S], per-block
        mask [M, S, blocks])`` of the packets kept (NaN/inf blocks are skipped and counted).

        *Decision*: dense over the window (``[M, S, C]`` selects), because a receiver's blocks
        arrive at different stamps and a stamp's stored packets must keep the earlier blocks."""
        finite = ~streams.block_any(~torch.isfinite(z))  # [M, S, blocks]
        n_bad = int((bmask & ~finite).sum())
        if n_bad:
            st.skipped += n_bad
            bmask = bmask & finite
        fmask = streams.features(bmask)  # [M, S, D]
        slots = c["slot_index"][p]
        st.z[slots] = torch.where(fmask, z, st.z[slots])
        st.zfeat[slots] = st.zfeat[slots] | fmask
        zmask = bmask.any(-1)
        st.zmask[slots] = st.zmask[slots] | zmask
        return zmask, bmask

    def _walk(self, st, model, c, counts, slots, run, has_z, has_jac, trace) -> None:
        """Re-filter the window positions (see :meth:`_advance`)."""
        r, s_all = st.x.shape[0], st.x.shape[1]
        q, cap, blocks = c["q"], c["cap"], c["blocks"]
        propagated = st.b is not None
        now = len(slots) - 1
        for i in range(len(slots)):
            n_act, n_run, n_z = counts[0][i], counts[1][i], counts[2][i]
            if n_act == 0:
                continue
            slot, prev = slots[i], (slots[i] - 1) % r
            ctx = None
            if n_run and st.has_context and not (propagated and i < now):
                # [local(s - 1), local(s)] of each stream's receiver (streams: receiver-major)
                ctx = _context(st, prev, slot, None if st.act is None else st.act[slot])
            if n_run and propagated and i < now:
                self._propagate(st, c, slot, prev, n_run, run[i])
            elif n_run:
                st.model_steps += n_run
                if trace is not None:
                    trace.append(n_run)
                if n_run == s_all:  # every stream: no gather
                    x_prev, h_prev, P_prev = st.x[prev], st.h[prev], st.P[prev]
                    x_pred, h_pred = model.step(x_prev, h_prev, blocks, ctx)
                    jac = model.jacobian_diag(x_prev, h_prev, blocks) if has_jac else None
                    if propagated:  # freeze this step's affine map for later re-walks
                        self._freeze(st, slot, x_pred, x_prev, jac)
                    st.x[slot] = x_pred
                    st.h[slot] = h_pred
                    P_new = P_prev + q if jac is None else jac * jac * P_prev + q
                    torch.minimum(P_new, cap, out=st.P[slot])
                else:
                    if propagated:  # not reached: the current stamp runs every stream
                        raise AssertionError("propagated roll-out: a gathered model step")
                    idx = run[i].nonzero().squeeze(-1)
                    x_prev = st.x[prev].index_select(0, idx)
                    h_prev = st.h[prev].index_select(0, idx)
                    b = blocks.index_select(0, idx)
                    x_pred, h_pred = model.step(
                        x_prev, h_prev, b, None if ctx is None else ctx.index_select(0, idx)
                    )
                    jac = model.jacobian_diag(x_prev, h_prev, b) if has_jac else None
                    P_prev = st.P[prev].index_select(0, idx)
                    q_b, cap_b = c["walk_table"].index_select(0, b).split(P_prev.shape[-1], 1)
                    P_new = P_prev + q_b if jac is None else jac * jac * P_prev + q_b
                    P_new = torch.minimum(P_new, cap_b)
                    st.x[slot].index_copy_(0, idx, x_pred)
                    st.h[slot].index_copy_(0, idx, h_pred)
                    st.P[slot].index_copy_(0, idx, P_new)
            if n_z:  # Kalman update (in place) of the walked streams holding a packet here
                if n_z == s_all:
                    features = None if st.zfeat is None else st.zfeat[slot]
                    x_new, P_new = self._update(
                        st.x[slot], st.P[slot], st.z[slot], c, None, features
                    )
                    st.x[slot] = x_new
                    st.P[slot] = P_new
                elif propagated:
                    self._update_masked(st, c, slot, has_z[i])
                else:
                    idx = has_z[i].nonzero().squeeze(-1)
                    x_new, P_new = self._update(
                        st.x[slot].index_select(0, idx),
                        st.P[slot].index_select(0, idx),
                        st.z[slot].index_select(0, idx),
                        c,
                        idx,
                        None if st.zfeat is None else st.zfeat[slot].index_select(0, idx),
                    )
                    st.x[slot].index_copy_(0, idx, x_new)
                    st.P[slot].index_copy_(0, idx, P_new)

    @staticmethod
    def _freeze(st: _FilterState, slot: int, x_pred, x_prev, jac) -> None:
        """``rollout="propagated"``: store the model step at the current stamp as its affine map
        ``x_pred = J ⊙ x_prev + b`` (``J = I`` when ``jac`` is ``None``)."""
        if jac is None:
            torch.sub(x_pred, x_prev, out=st.b[slot])
            if st.J is not None:
                st.J[slot] = 1.0
            return
        if st.J is None:
            st.J = torch.ones_like(st.b)
        st.J[slot] = jac
        torch.sub(x_pred, jac * x_prev, out=st.b[slot])

    def _propagate(self, st: _FilterState, c: dict, slot: int, prev: int, n_run: int, run_i):
        """``rollout="propagated"``: re-walk an older stamp with its frozen affine map, no model call:
        ``x = J ⊙ x_prev + b``, ``P = min(J² P + Q, cap)``; the hidden state is left as it was.

        *Decision*: full-width and masked (``torch.where`` on the streams walked here), not gathered:
        these are a few elementwise ops, cheaper over all streams than ``nonzero`` + gathers."""
        st.propagated_steps += n_run
        x_prev, P_prev = st.x[prev], st.P[prev]
        J = None if st.J is None else st.J[slot]
        if J is None:
            x_new, P_new = x_prev + st.b[slot], P_prev + c["q"]
        else:
            x_new, P_new = torch.addcmul(st.b[slot], J, x_prev), J * J * P_prev + c["q"]
        P_new = torch.minimum(P_new, c["cap"])
        if n_run == st.x.shape[1]:
            st.x[slot] = x_new
            st.P[slot] = P_new
            return
        sel = run_i.unsqueeze(-1)
        st.x[slot] = torch.where(sel, x_new, st.x[slot])
        st.P[slot] = torch.where(sel, P_new, st.P[slot])

    def _update_masked(self, st: _FilterState, c: dict, slot: int, has_z_i) -> None:
        """``rollout="propagated"``: the Kalman update of the streams holding a packet at ``slot``,
        full-width and masked like :meth:`_propagate` (the same maths as the gathered update)."""
        x_new, P_new = self._update(st.x[slot], st.P[slot], st.z[slot], c, None)
        sel = has_z_i.unsqueeze(-1)
        if st.zfeat is not None:
            sel = sel & st.zfeat[slot]
        st.x[slot] = torch.where(sel, x_new, st.x[slot])
        st.P[slot] = torch.where(sel, P_new, st.P[slot])

    # ------------------------------------------------------------------ outputs
    def _write(self, g: GroupLayout, st: _FilterState, td: TensorDictBase, n: int, a: int) -> None:
        streams = self._streams[g.group]
        x_shown, P_shown = self._shown(st, streams)
        x_now = x_shown
        if self.lookahead:
            x_shown, P_shown = self._look_ahead(g, st, x_shown, P_shown)
        est = streams.to_comm(x_shown.view(n, a, streams.k, streams.d))  # [N, A, C]
        if streams.circular:  # back to the observed range [0, period)
            per = g.comm_period.to(est.device, est.dtype)
            est = torch.where(per > 0, torch.remainder(est, torch.where(per > 0, per, 1.0)), est)
        obs = td.get(g.obs_key)
        lead = obs.shape[:-1]
        flat_obs = obs.reshape(n, a, obs.shape[-1])
        view = g.from_absolute(est.to(obs.dtype), flat_obs).reshape(*lead, obs.shape[-1])
        td.set(g.obs_key, view)
        if "variance" in self.outputs:
            # a copy: to_comm may return a view of the filter's ring, which later steps overwrite
            var = streams.to_comm(P_shown.view(n, a, streams.k, streams.d)).clone()
            td.set(g.key("belief_var"), var.reshape(*lead, -1))
        if "age" in self.outputs:
            t = td.get(g.key(self.keys.step)).reshape(n, a)[:, :1]
            age = t.unsqueeze(-1) - st.newest.view(n, a, g.n_blocks)
            td.set(g.key("belief_age"), age.reshape(*lead, -1))
        if "error" in self.outputs:
            truth = td.get(g.key(self.keys.true_observation)).reshape(n, a, -1)
            now = streams.to_comm(x_now.view(n, a, streams.k, streams.d))
            err = g.wrap_difference(now - g.to_absolute(truth))
            td.set(g.key("belief_error"), err.reshape(*lead, -1))

    def _shown(self, st: _FilterState, streams: StreamLayout) -> tuple[torch.Tensor, torch.Tensor]:
        """The estimate and covariance ``[S, D]`` shown now: the current stamp's, or with a
        ``horizon`` the entry at ``min(t, newest + horizon)`` (held once it has left the ring)."""
        p = st.ring
        if self.horizon is None:
            return st.x[p], st.P[p]
        r, s_all, d = st.x.shape
        newest = streams.features(st.newest.view(s_all, st.blocks))  # per feature [S, D]
        lag = (st.t.view(-1, 1) - newest - self.horizon).clamp_min(0)  # steps behind now
        slot = (p - lag.clamp_max(r - 1)) % r
        index = slot.expand(s_all, d).unsqueeze(0)
        x = st.x.gather(0, index).squeeze(0)
        P = st.P.gather(0, index).squeeze(0)
        if st.held is not None and st.held[0].shape == x.shape:
            inside = lag < r
            x = torch.where(inside, x, st.held[0])
            P = torch.where(inside, P, st.held[1])
        st.held = (x, P)
        return x, P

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
        return {
            str(g): {
                "skipped_non_finite": st.skipped,
                "model_steps": st.model_steps,
                "stream_steps": st.stream_steps,
                "receiver_steps": st.receiver_steps,
                "propagated_steps": st.propagated_steps,
            }
            for g, st in self._state.items()
        }

    def __repr__(self) -> str:
        models = {k: type(m).__name__ for k, m in self._models.items()}
        return (
            f"{type(self).__name__}(models={models}, mode={self.mode!r}, "
            f"rollout={self.rollout!r}, c={self.measurement_ratio})"
        )

    def model_of(self, g: GroupLayout) -> TransitionModel:
        """The transition model of group ``g``."""
        return self._models[_module_key(g.group)]


def _module_key(group) -> str:
    group = group.group if isinstance(group, GroupLayout) else group
    return "__root__" if group is None else str(group)


def _context(st: _FilterState, prev: int, slot: int, action) -> torch.Tensor:
    """The known inputs of a model step from stamp ``prev`` to ``slot``, per stream ``[S, W]``:
    ``[local(prev), local(slot)]`` and the action into ``slot``, each receiver's row repeated over
    its blocks."""
    parts = [] if st.u is None else [st.u[prev], st.u[slot]]
    if action is not None:
        parts.append(action)
    return torch.cat(parts, -1).repeat_interleave(st.shape[2], 0)


def _blocks(g: GroupLayout) -> list[str]:
    return [f"{b.name}{list(b.features)}" for b in g.blocks]
