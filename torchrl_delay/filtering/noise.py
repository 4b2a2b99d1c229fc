"""The filter's noise: process noise ``Q`` from the model, measurement noise ``R`` from the channel.

Both are per block and feature, ``[K, D]`` in stream layout (:class:`StreamLayout`), in the world
model's units (absolute coordinates), as variances.

``Q`` is the transition model's one-step error (:meth:`TransitionModel.process_noise`), or given.

``R`` is what a delivered packet's error is, and the channel knows it:

* ``measurement_noise="channel"`` (default): the variance of the observation noise the packets carry,
  read from the :class:`~torchrl_delay.channel.ObservationNoise` placed before the channel
  (``std² = (level · scale)²`` per feature; a feature relative to the receiver's own position adds
  the variance of that position's noise, since the packet was converted to absolute coordinates with
  the noisy position), plus a floor of :data:`MEASUREMENT_FLOOR` ``· Q``. Without an
  ``ObservationNoise`` (a noise-free channel) ``R`` is the floor alone: a delivered packet is exact,
  and the update takes it (gain ``1 / (1 + 10⁻³)`` at ``P = Q``) instead of pulling it towards the
  prediction. *Decision*: a relative floor, not zero, so that ``P`` stays positive after an update
  and the ``variance`` output stays meaningful, and so that a model whose one-step error is larger
  than its stored ``Q`` is still corrected almost fully; 10⁻³ because it is below every
  observation-noise level a policy survives (10 % noise on a feature with ``Q`` of 1 % of its
  variance is ``R = Q``) while leaving the gain within 0.1 % of 1.
* a number, a tensor broadcasting to ``[K, D]``, or a mapping group → one of these: ``R`` itself.
* ``measurement_ratio=c``: ``R = c · Q``, the rule of the authors' reference code (``Q = 0.05``,
  ``R = 0.02``: ``c = 0.4``). It ignores what the channel does: with exact packets, the update keeps
  ``1 - K`` of the prediction at every packet (23 % in the steady state of one packet per step at
  ``c = 0.4``), the cause of GRU-Kalman trailing the GRU alone on noise-free channels.

Example:
    >>> import torch
    >>> from torchrl_delay.filtering.noise import MEASUREMENT_FLOOR
    >>> MEASUREMENT_FLOOR
    0.001
"""

from __future__ import annotations

import torch

from torchrl_delay._utils import check_number, iter_transforms
from torchrl_delay.channel.noise import ObservationNoise
from torchrl_delay.filtering.checks import per_group
from torchrl_delay.filtering.streams import StreamLayout
from torchrl_delay.layouts.base import GroupLayout

__all__ = [
    "MEASUREMENT_FLOOR",
    "channel_noise_variance",
    "check_measurement_noise",
    "measurement_noise_of",
    "noise_tensor",
    "observation_noise_of",
    "process_noise_of",
]

#: ``R`` of a noise-free packet, relative to ``Q`` (see the module docstring).
MEASUREMENT_FLOOR = 1e-3


def noise_tensor(value, g: GroupLayout, streams: StreamLayout, name: str) -> torch.Tensor:
    """A noise given as a float or tensor, as ``[K, D]`` per block and feature of the streams.

    A per-block ``[K, max block size]`` tensor fits joint streams too (the same value per feature).
    Refused: non-numbers, shapes that do not broadcast, NaN/inf and negative values."""
    try:
        q = torch.as_tensor(value, dtype=torch.float32)
    except (TypeError, ValueError, RuntimeError):
        raise TypeError(
            f"{name} for group {g.group!r} must be a float or a tensor, got {value!r}."
        ) from None
    if streams.joint and tuple(q.shape) == (g.n_blocks, max(g.block_sizes)):
        q = StreamLayout(g).to_comm(q).view(1, -1)
    try:
        q = q.expand(streams.k, streams.d).clone()
    except RuntimeError:
        raise ValueError(
            f"{name} of shape {tuple(q.shape)} does not fit group {g.group!r}: need a float or a "
            f"tensor broadcasting to [K, D] = [{streams.k}, {streams.d}]."
        ) from None
    if not torch.isfinite(q).all() or (q < 0).any():
        raise ValueError(
            f"{name} of group {g.group!r} must be finite and >= 0, got {q.tolist()}: a NaN noise "
            "would make every estimate NaN."
        )
    return q


def observation_noise_of(env, g: GroupLayout):
    """The :class:`~torchrl_delay.channel.ObservationNoise` of ``env`` that perturbs group ``g``
    (``None``: none)."""
    for t in iter_transforms(env):
        if isinstance(t, ObservationNoise) and g.group in {h.group for h in t.layout.groups}:
            return t
    return None


def channel_noise_variance(env, g: GroupLayout, streams: StreamLayout) -> torch.Tensor:
    """The variance ``[K, D]`` of the observation noise a packet of ``g`` carries in absolute
    coordinates (zero without an ``ObservationNoise`` in ``env``)."""
    noise = observation_noise_of(env, g)
    var = torch.zeros(g.comm_dim)
    if noise is not None:
        obs_var = noise.variance(g.group).double()  # [F]
        var = obs_var[g.comm_index]
        relative = g.comm_anchor >= 0
        var = torch.where(relative, var + obs_var[g.comm_anchor.clamp_min(0)], var).float()
    return streams.to_streams(var.view(1, -1)).view(streams.k, streams.d)


def process_noise_of(g: GroupLayout, streams: StreamLayout, model, q) -> torch.Tensor:
    """``Q`` ``[K, D]`` of group ``g``: ``q`` as given, or the model's own (``q`` is ``None``)."""
    if q is None:
        q = model.process_noise()
        if q is None:
            raise ValueError(
                f"{type(model).__name__} has no process noise of its own: pass process_noise= "
                f"(a float or a [K, D] = [{streams.k}, {streams.d}] tensor)."
            )
        if isinstance(q, dict):
            q = q[g.group]
    try:
        return noise_tensor(q, g, streams, "process noise Q")
    except ValueError as err:
        raise ValueError(
            f"{err} Pass process_noise= or a world model whose stored one-step error is finite."
        ) from None


def check_measurement_noise(noise, ratio, groups: list) -> tuple:
    """``(measurement_noise, measurement_ratio)`` checked: one of the two, a known string."""
    if ratio is not None:
        if not (isinstance(noise, str) and noise == "channel"):
            raise ValueError(
                "BeliefFilter: give measurement_noise (R itself) or measurement_ratio "
                "(R = c · Q), not both."
            )
        ratio = check_number(ratio, "measurement_ratio", 0, False)
    elif isinstance(noise, str) and noise != "channel":
        raise ValueError(
            "measurement_noise must be 'channel', a variance or a mapping group -> variance, "
            f"got {noise!r}."
        )
    if isinstance(noise, dict):
        per_group(noise, groups, "measurement_noise", "measurement noise")
    return noise, ratio


def measurement_noise_of(
    g: GroupLayout, streams: StreamLayout, q: torch.Tensor, noise, ratio, env
) -> torch.Tensor:
    """``R`` ``[K, D]`` of group ``g`` for its ``Q`` ``q`` (in the dtype and on the device of
    ``q``): ``ratio · q``, the channel's (``noise == "channel"``, read from ``env``) or ``noise``."""
    if ratio is not None:
        return ratio * q
    if isinstance(noise, str):  # "channel"
        return channel_noise_variance(env, g, streams).to(q) + MEASUREMENT_FLOOR * q
    return noise_tensor(noise, g, streams, "measurement noise R").to(q)
