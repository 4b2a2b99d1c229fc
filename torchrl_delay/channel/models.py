"""Delay and packet-loss models, each sampling a whole batch of streams at once.

A *stream* is one (environment, receiver, block) triple. Every model here is a
:class:`StreamProcess`: it holds a per-stream state tensor (shape ``[B, A, K]``) and, each control step,
draws one value per stream from a seeded :class:`torch.Generator`. No Python loop runs over streams.

**Delay models** return an integer delay in control steps. All of them share one sampler: a model
describes its distribution as a probability mass function over ``0..max_delay`` plus one *overflow*
bin holding the mass above ``max_delay`` (:meth:`DelayModel.pmf`), and :meth:`DelayModel.sample`
inverts its CDF with one uniform draw per stream. A sample in the overflow bin is returned as
``max_delay + 1``; the channel counts such a packet as lost (its buffer cannot hold it). Parameters
broadcast to the stream shape, so a tensor of shape ``[A, K]`` gives every (receiver, block) pair its own
distribution.

* :class:`FixedDelay`, :class:`UniformDelay`, :class:`PoissonDelay`, :class:`BinomialDelay`,
  :class:`TruncatedNormalDelay` (RDC's test distributions), :class:`EmpiricalDelay` (a histogram);
* :class:`RDCUniformDelay`: RDC's uniform mode. It is a *receiver-side* delay: the value is the age of
  the newest stamp the receiver gets at this step, and it may grow by at most one per step, so the shown
  source timestamp never goes backwards;
* :class:`HoldDelay` (keep the previous delay with probability ``p``, as mjlab's delay buffer) and
  :class:`ScheduledDelay` (piecewise-constant in the episode step) wrap other models.

**Loss models** return a boolean ``lost`` mask: :class:`NoLoss`, :class:`BernoulliLoss` and the bursty
two-state :class:`GilbertElliottLoss`.

Example:
    >>> import torch
    >>> from torchrl_delay.channel.models import BernoulliLoss, UniformDelay
    >>> g = torch.Generator().manual_seed(0)
    >>> delay = UniformDelay(3, 9)
    >>> state = delay.init_state((4, 3, 2), torch.device("cpu"))
    >>> d, state = delay.sample(state, torch.zeros(4, dtype=torch.long), g, max_delay=12)
    >>> d.shape, bool(((d >= 3) & (d <= 9)).all())
    (torch.Size([4, 3, 2]), True)
    >>> loss = BernoulliLoss(0.1)
    >>> lost, _ = loss.sample(loss.init_state((4, 3, 2), torch.device("cpu")), None, g)
    >>> lost.dtype
    torch.bool
"""

from __future__ import annotations

import math
import operator
from collections.abc import Sequence

import torch

from torchrl_delay.channel.random import StreamRandom, uniform

__all__ = [
    "BernoulliLoss",
    "BinomialDelay",
    "DelayModel",
    "EmpiricalDelay",
    "FixedDelay",
    "GilbertElliottLoss",
    "HoldDelay",
    "LossModel",
    "NoLoss",
    "PoissonDelay",
    "RDCUniformDelay",
    "ScheduledDelay",
    "StreamProcess",
    "TruncatedNormalDelay",
    "UniformDelay",
    "check_max_delay",
    "check_stream_shape",
]

TensorLike = float | int | Sequence | torch.Tensor
RandomSource = torch.Generator | StreamRandom


def _real(owner: str, name: str, value: TensorLike) -> torch.Tensor:
    """``value`` as a float64 tensor; every entry finite, else a ``ValueError`` naming it.

    *Decision*: booleans are refused (a ``TypeError``), because ``FixedDelay(True)`` is an option
    put in the wrong place, not a delay of one step.
    """
    if isinstance(value, bool) or (isinstance(value, torch.Tensor) and value.dtype == torch.bool):
        raise TypeError(f"{owner}: {name} must be a number or a tensor of numbers, got {value!r}.")
    try:
        x = torch.as_tensor(value, dtype=torch.float64)
    except (TypeError, ValueError, RuntimeError) as err:
        raise TypeError(
            f"{owner}: {name} must be a number or a tensor of numbers, got {value!r}."
        ) from err
    if not torch.isfinite(x).all():
        raise ValueError(f"{owner}: {name} must be finite, got {x.tolist()}.")
    return x


def _probability(owner: str, name: str, value: TensorLike) -> torch.Tensor:
    """A finite probability (tensor) in ``[0, 1]``."""
    x = _real(owner, name, value)
    if ((x < 0) | (x > 1)).any():
        raise ValueError(f"{owner}: {name} must be a probability in [0, 1], got {x.tolist()}.")
    return x


def _steps(owner: str, name: str, value: TensorLike) -> torch.Tensor:
    """A whole, non-negative number of control steps as a long tensor.

    *Decision*: a delay is counted in control steps, so a non-integer is refused, never rounded or
    truncated: ``FixedDelay(2.7)`` is almost always a unit mistake (seconds for steps) and a silent
    ``2`` would be a wrong experiment. Integral floats (``3.0``, e.g. from YAML) are accepted.
    """
    x = _real(owner, name, value)
    if (x != x.round()).any():
        raise ValueError(
            f"{owner}: {name} is a number of control steps and must be a whole number, got "
            f"{x.tolist()}; convert times to steps first (round them yourself), or describe a "
            "spread of delays with EmpiricalDelay([...]) or UniformDelay(low, high)."
        )
    if (x < 0).any():
        raise ValueError(f"{owner}: {name} must be >= 0 steps, got {x.tolist()}.")
    return x.long()


def _shape_of(*tensors: torch.Tensor) -> tuple[int, ...]:
    return tuple(torch.broadcast_shapes(*(t.shape for t in tensors)))


def _joint_shape(owner: str, **shapes: tuple[int, ...]) -> tuple[int, ...]:
    """The broadcast shape of a model's per-stream parameters; a ``ValueError`` naming each
    parameter's shape when they do not broadcast together."""
    try:
        return tuple(torch.broadcast_shapes(*shapes.values()))
    except RuntimeError:
        given = ", ".join(f"{name} of shape {list(shape)}" for name, shape in shapes.items())
        raise ValueError(
            f"{owner}: the per-stream parameters do not broadcast together ({given}); give each "
            "one value, or tensors of one shape ([K] per block or [A, K] per (receiver, block))."
        ) from None


def check_stream_shape(
    model: StreamProcess,
    streams: tuple[int, ...],
    owner: str,
    where: str,
    forms: str,
    detail: str = "",
) -> None:
    """Refuse a model whose per-stream parameters do not fit the ``streams`` shape.

    The one check of every delay and loss model's parameter shape against the streams it will
    sample (the channel's ``[A, K]`` per group, the command channel's ``[A, 1]``), run when the
    transform is built or attached, so that a wrong shape fails there with the expected shape named,
    not later inside the packet ring.

    Args:
        model: the delay or loss model.
        streams: the stream shape its parameters must broadcast to, exactly.
        owner: the transform, for the message.
        where: what the streams are (``"group 'agents''s streams [A, K]"``).
        forms: the shapes that fit, in words (``"one value, [K] = [2] or [A, K] = [3, 2]"``).
        detail: what the stream dims count, in words (``"3 receivers, 2 blocks"``).

    Example:
        >>> check_stream_shape(FixedDelay([1, 5]), (3, 2), "DelayChannel", "[A, K]", "[K] = [2]")
        >>> check_stream_shape(FixedDelay([1, 3, 5]), (3, 2), "DelayChannel", "[A, K]", "[K] = [2]")
        Traceback (most recent call last):
        ...
        ValueError: DelayChannel: the delay model FixedDelay([1, 3, 5]) has per-stream parameters of shape [3], which do not fit [A, K] = [3, 2]: give [K] = [2].
    """
    try:
        shape = tuple(model.param_shape())
    except (RuntimeError, ValueError):
        shape = None
    try:
        fits = shape is not None and tuple(torch.broadcast_shapes(shape, streams)) == tuple(streams)
    except RuntimeError:
        fits = False
    if not fits:
        got = "that do not broadcast together" if shape is None else f"of shape {list(shape)}"
        kind = (
            "delay "
            if isinstance(model, DelayModel)
            else "loss "
            if isinstance(model, LossModel)
            else ""
        )
        raise ValueError(
            f"{owner}: the {kind}model {model!r} has per-stream parameters {got}, which do not fit "
            f"{where} = {list(streams)}{f' ({detail})' if detail else ''}: give {forms}."
        )


#: The largest ``max_delay`` of the delay channel's packet ring.
MAX_DELAY_LIMIT = 254


def check_max_delay(model: DelayModel, max_delay, where: str = "") -> int:
    """The channel buffer ``max_delay`` for ``model``: the given one, checked against the model's
    support, or (``None``) the model's largest delay; a ``ValueError`` says what to change.

    The one check of the buffer size of :class:`~torchrl_delay.channel.DelayChannel` and of the
    settings language's ``max:n``, so that a setting the channel would refuse fails when it is
    parsed. ``where`` names the model's place in the message (``" (group 'agents')"``).

    Example:
        >>> check_max_delay(UniformDelay(1, 9), None)
        9
        >>> check_max_delay(UniformDelay(1, 9), 4)
        Traceback (most recent call last):
        ...
        ValueError: Delay model UniformDelay(1, 9) reaches 9 steps, beyond the buffer (max_delay=4). Raise max_delay to 9 or bound the model.
    """
    given = max_delay
    if max_delay is not None:
        try:
            max_delay = operator.index(max_delay) if not isinstance(max_delay, bool) else None
        except TypeError:
            ok = isinstance(max_delay, float) and math.isfinite(max_delay)
            max_delay = int(max_delay) if ok and max_delay.is_integer() else None
        if max_delay is None:
            raise ValueError(
                f"DelayChannel: max_delay must be a whole number of control steps, got {given!r}."
            )
    lo, hi = model.support_bounds()
    if max_delay is not None and lo > max_delay:
        raise ValueError(
            f"Delay model {model!r}{where} never goes below {lo} steps but max_delay="
            f"{max_delay}: every packet would be lost. Raise max_delay to at least {hi or lo}."
        )
    if max_delay is not None and hi is not None and hi > max_delay:
        raise ValueError(
            f"Delay model {model!r}{where} reaches {hi} steps, beyond the buffer "
            f"(max_delay={max_delay}). Raise max_delay to {hi} or bound the model."
        )
    if hi is None and max_delay is None:
        raise ValueError(
            f"Delay model {model!r}{where} is unbounded: pass max_delay=... (its tail "
            "above max_delay is counted as lost)."
        )
    out = hi if max_delay is None else max_delay
    if not 0 <= out <= MAX_DELAY_LIMIT:
        raise ValueError(f"max_delay must be in [0, {MAX_DELAY_LIMIT}] control steps, got {out}.")
    return int(out)


class StreamProcess:
    """A per-stream random process sampled for all streams of a batch at once.

    Subclasses implement :meth:`init_state` (the state after a reset) and :meth:`sample`. The channel
    re-initialises the state of the environments being reset, so every episode starts the same way.
    """

    def init_state(self, shape: torch.Size | tuple[int, ...], device: torch.device) -> torch.Tensor:
        raise NotImplementedError

    def sample(
        self,
        state: torch.Tensor,
        step: torch.Tensor | None,
        generator: RandomSource,
        **kwargs,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Return ``(value, new_state)``; ``step`` is each env's episode step ``[B]``.

        ``generator`` is a :class:`torch.Generator` or, inside the channel, a per-env
        :class:`~torchrl_delay.channel.random.StreamRandom` (draws through
        :func:`~torchrl_delay.channel.random.uniform` accept both).
        """
        raise NotImplementedError

    def param_shape(self) -> tuple[int, ...]:
        """Broadcast shape of the per-stream parameters (``()`` for one value for every stream).

        The channel checks at construction that it broadcasts to each group's ``[A, K]`` streams.
        """
        return ()


# ----------------------------------------------------------------------------------------- delays
class DelayModel(StreamProcess):
    """Base class of delay models: a pmf over ``0..max_delay`` plus an overflow bin, inverted per stream.

    The state is the previous delay of each stream (``-1`` before the first sample); wrappers such as
    :class:`HoldDelay` and :class:`RDCUniformDelay` use it.

    Attributes:
        receiver_side: ``False`` for a per-packet delay (the packet emitted at ``t`` arrives at
            ``t + delay``). ``True`` when the value is the age of the newest stamp released to the
            receiver at this step (RDC's semantics): every pending packet with a stamp at most
            ``t - delay`` is delivered.
    """

    receiver_side: bool = False

    def __init__(self) -> None:
        self._cdf_cache: dict[tuple[int, str], torch.Tensor] = {}

    # A stationary model's pmf does not depend on the step; ScheduledDelay overrides this.
    stationary: bool = True

    def pmf(self, max_delay: int, step: torch.Tensor | None = None) -> torch.Tensor:
        """Probabilities ``[..., max_delay + 2]`` of delays ``0..max_delay`` and of ``> max_delay``.

        Leading dims broadcast against the stream shape ``[B, A, K]`` (``[A, K]`` per-stream parameters,
        or ``[B, 1, 1]`` for a schedule that depends on each env's step).
        """
        support = torch.arange(max_delay + 1, dtype=torch.float64)
        mass = self.log_prob_support(support)
        inside = mass.exp()
        overflow = (1.0 - inside.sum(-1, keepdim=True)).clamp_min(0.0)
        return torch.cat([inside, overflow], -1)

    def log_prob_support(self, support: torch.Tensor) -> torch.Tensor:
        """Log-probability of each delay in ``support`` (``[..., S]``); subclasses implement it."""
        raise NotImplementedError

    def support_bounds(self) -> tuple[int, int | None]:
        """Smallest and largest possible delay (``None``: unbounded)."""
        raise NotImplementedError

    def init_state(self, shape, device) -> torch.Tensor:
        return torch.full(tuple(shape), -1, dtype=torch.long, device=device)

    def _cdf(self, max_delay: int, step: torch.Tensor | None, device: torch.device) -> torch.Tensor:
        if not self.stationary:
            return self.pmf(max_delay, step).cumsum(-1).to(device=device, dtype=torch.float32)
        key = (max_delay, str(device))
        cdf = self._cdf_cache.get(key)
        if cdf is None:
            cdf = self.pmf(max_delay).cumsum(-1).to(device=device, dtype=torch.float32)
            self._cdf_cache[key] = cdf
        return cdf

    def draw(
        self,
        shape: torch.Size,
        step: torch.Tensor | None,
        generator: RandomSource,
        max_delay: int,
        device: torch.device,
    ) -> torch.Tensor:
        """Fresh i.i.d. delays for ``shape`` streams, ``max_delay + 1`` meaning overflow."""
        cdf = self._cdf(max_delay, step, device)
        u = uniform(generator, shape, device)
        # The delay is the number of cdf entries (overflow bin excluded) at or below u; the clamp guards
        # against cdf[-1] rounding below 1.
        if cdf.ndim == 1:  # one distribution for every stream
            return torch.searchsorted(cdf[:-1], u, right=True).clamp_max(max_delay + 1)
        return (u.unsqueeze(-1) >= cdf[..., :-1]).sum(-1).clamp_max(max_delay + 1)

    def sample(self, state, step, generator, *, max_delay: int, **kwargs):
        delay = self.draw(state.shape, step, generator, max_delay, state.device)
        return delay, delay


class FixedDelay(DelayModel):
    """A constant delay ``d`` (an int, or a tensor broadcasting to ``[A, K]`` for per-stream delays)."""

    def __init__(self, delay: TensorLike) -> None:
        super().__init__()
        self.delay = _steps("FixedDelay", "delay", delay)

    def param_shape(self):
        return tuple(self.delay.shape)

    def log_prob_support(self, support):
        hit = support == self.delay.unsqueeze(-1).to(support.dtype)
        return torch.where(hit, 0.0, -math.inf).to(torch.float64)

    def support_bounds(self):
        return int(self.delay.min()), int(self.delay.max())

    def __repr__(self) -> str:
        return f"FixedDelay({self.delay.tolist()})"


class UniformDelay(DelayModel):
    """Integer delay uniform on ``[low, high]`` (inclusive), independent every step."""

    def __init__(self, low: TensorLike, high: TensorLike) -> None:
        super().__init__()
        self.low = _steps(type(self).__name__, "low", low)
        self.high = _steps(type(self).__name__, "high", high)
        _joint_shape(type(self).__name__, low=self.low.shape, high=self.high.shape)
        if (self.high < self.low).any():
            raise ValueError(
                f"{type(self).__name__} needs low <= high, got low={self.low.tolist()}, "
                f"high={self.high.tolist()}."
            )

    def param_shape(self):
        return _shape_of(self.low, self.high)

    def log_prob_support(self, support):
        lo = self.low.unsqueeze(-1).to(support.dtype)
        hi = self.high.unsqueeze(-1).to(support.dtype)
        inside = (support >= lo) & (support <= hi)
        return torch.where(inside, -torch.log(hi - lo + 1), -math.inf)

    def support_bounds(self):
        return int(self.low.min()), int(self.high.max())

    def __repr__(self) -> str:
        return f"UniformDelay({self.low.tolist()}, {self.high.tolist()})"


class PoissonDelay(DelayModel):
    """Delay ``shift + Poisson(rate)`` (unbounded: the tail above ``max_delay`` overflows)."""

    def __init__(self, rate: TensorLike, shift: TensorLike = 0) -> None:
        super().__init__()
        self.rate = _real("PoissonDelay", "rate", rate)
        self.shift = _steps("PoissonDelay", "shift", shift)
        _joint_shape("PoissonDelay", rate=self.rate.shape, shift=self.shift.shape)
        if (self.rate <= 0).any():
            raise ValueError(f"PoissonDelay needs rate > 0, got rate={self.rate.tolist()}.")

    def param_shape(self):
        return _shape_of(self.rate, self.shift)

    def log_prob_support(self, support):
        k = support - self.shift.unsqueeze(-1).to(support.dtype)
        rate = self.rate.unsqueeze(-1)
        logp = k.clamp_min(0) * rate.log() - rate - torch.lgamma(k.clamp_min(0) + 1)
        return torch.where(k >= 0, logp, -math.inf)

    def support_bounds(self):
        return int(self.shift.min()), None

    def __repr__(self) -> str:
        return f"PoissonDelay(rate={self.rate.tolist()}, shift={self.shift.tolist()})"


class BinomialDelay(DelayModel):
    """Delay ``shift + Binomial(n, p)``."""

    def __init__(self, n: TensorLike, p: TensorLike, shift: TensorLike = 0) -> None:
        super().__init__()
        self.n = _steps("BinomialDelay", "n", n)
        self.p = _probability("BinomialDelay", "p", p)
        self.shift = _steps("BinomialDelay", "shift", shift)
        _joint_shape("BinomialDelay", n=self.n.shape, p=self.p.shape, shift=self.shift.shape)

    def param_shape(self):
        return _shape_of(self.n, self.p, self.shift)

    def log_prob_support(self, support):
        k = support - self.shift.unsqueeze(-1).to(support.dtype)
        n = self.n.unsqueeze(-1).to(support.dtype)
        p = self.p.unsqueeze(-1)
        valid = (k >= 0) & (k <= n)
        kc = k.clamp(min=0)
        kc = torch.minimum(kc, n)
        logc = torch.lgamma(n + 1) - torch.lgamma(kc + 1) - torch.lgamma(n - kc + 1)
        # xlogy keeps p in {0, 1} exact (0 * log 0 = 0).
        logp = logc + torch.xlogy(kc, p) + torch.xlogy(n - kc, 1 - p)
        return torch.where(valid, logp, -math.inf)

    def support_bounds(self):
        return int(self.shift.min()), int((self.shift + self.n).max())

    def __repr__(self) -> str:
        return (
            f"BinomialDelay(n={self.n.tolist()}, p={self.p.tolist()}, shift={self.shift.tolist()})"
        )


class TruncatedNormalDelay(DelayModel):
    """A Normal(mean, std) discretised to integers and truncated (renormalised) to ``[low, high]``.

    ``P(k) ∝ Φ((k + ½ − μ)/σ) − Φ((k − ½ − μ)/σ)`` for ``low ≤ k ≤ high``. ``high=None`` leaves the
    upper tail unbounded (it then overflows past ``max_delay``).
    """

    def __init__(
        self, mean: TensorLike, std: TensorLike, low: int = 0, high: int | None = None
    ) -> None:
        super().__init__()
        self.mean = _real("TruncatedNormalDelay", "mean", mean)
        self.std = _real("TruncatedNormalDelay", "std", std)
        _joint_shape("TruncatedNormalDelay", mean=self.mean.shape, std=self.std.shape)
        low_t = _steps("TruncatedNormalDelay", "low", low)
        high_t = None if high is None else _steps("TruncatedNormalDelay", "high", high)
        if low_t.ndim or (high_t is not None and high_t.ndim):
            raise ValueError("TruncatedNormalDelay: low and high are single integers.")
        self.low = int(low_t)
        self.high = None if high_t is None else int(high_t)
        if (self.std <= 0).any() or (self.high is not None and self.high < self.low):
            raise ValueError(
                f"TruncatedNormalDelay needs std > 0 and low <= high; got std={self.std.tolist()}, "
                f"low={self.low}, high={self.high}."
            )
        # the truncation window must hold probability mass, or the pmf is 0/0
        if (self._window_mass() <= 1e-12).any():
            raise ValueError(
                f"TruncatedNormalDelay: Normal({self.mean.tolist()}, {self.std.tolist()}) has no "
                f"mass in [{self.low}, {self.high}]; move the mean into the window or widen it."
            )

    def _window_mass(self) -> torch.Tensor:
        normal = torch.distributions.Normal(torch.zeros((), dtype=torch.float64), 1.0)
        lo = normal.cdf((self.low - 0.5 - self.mean) / self.std)
        hi = 1.0 if self.high is None else normal.cdf((self.high + 0.5 - self.mean) / self.std)
        return hi - lo

    def param_shape(self):
        return _shape_of(self.mean, self.std)

    def _bin_mass(self, k: torch.Tensor) -> torch.Tensor:
        mu, sigma = self.mean.unsqueeze(-1), self.std.unsqueeze(-1)
        normal = torch.distributions.Normal(torch.zeros((), dtype=torch.float64), 1.0)
        return normal.cdf((k + 0.5 - mu) / sigma) - normal.cdf((k - 0.5 - mu) / sigma)

    def log_prob_support(self, support):
        mu, sigma = self.mean.unsqueeze(-1), self.std.unsqueeze(-1)
        normal = torch.distributions.Normal(torch.zeros((), dtype=torch.float64), 1.0)
        lo_cdf = normal.cdf((self.low - 0.5 - mu) / sigma)
        hi_cdf = 1.0 if self.high is None else normal.cdf((self.high + 0.5 - mu) / sigma)
        total = hi_cdf - lo_cdf
        inside = support >= self.low
        if self.high is not None:
            inside = inside & (support <= self.high)
        return torch.where(inside, (self._bin_mass(support) / total).log(), -math.inf)

    def support_bounds(self):
        return self.low, self.high

    def __repr__(self) -> str:
        return f"TruncatedNormalDelay({self.mean.tolist()}, {self.std.tolist()}, {self.low}, {self.high})"


class EmpiricalDelay(DelayModel):
    """A delay histogram: ``weights[k]`` (counts or probabilities) for delay ``k = 0..len-1``.

    Example:
        >>> EmpiricalDelay([0, 3, 1]).pmf(max_delay=3)
        tensor([0.0000, 0.7500, 0.2500, 0.0000, 0.0000], dtype=torch.float64)
    """

    def __init__(self, weights: TensorLike) -> None:
        super().__init__()
        w = _real("EmpiricalDelay", "weights", weights)
        if w.ndim < 1 or (w < 0).any() or (w.sum(-1) <= 0).any():
            raise ValueError(
                "EmpiricalDelay needs non-negative weights with a positive sum on the last dim "
                f"(weights[k] for delay k), got {w.tolist()}."
            )
        self.probs = w / w.sum(-1, keepdim=True)

    def param_shape(self):
        return tuple(self.probs.shape[:-1])

    def log_prob_support(self, support):
        n = self.probs.shape[-1]
        s = support.shape[-1]
        probs = self.probs
        if s > n:
            probs = torch.cat([probs, probs.new_zeros(*probs.shape[:-1], s - n)], -1)
        elif s < n:
            probs = probs[..., :s]
        return probs.log()

    def support_bounds(self):
        nz = (self.probs > 0).reshape(-1, self.probs.shape[-1]).any(0).nonzero()
        return int(nz.min()), int(nz.max())

    def __repr__(self) -> str:
        return f"EmpiricalDelay({self.probs.tolist()})"


class RDCUniformDelay(UniformDelay):
    """RDC's uniform mode: receiver-side age ``U[low, high]`` that grows by at most 1 per step.

    Each step a fresh ``d ~ U[low, high]`` is drawn and clamped to ``previous + 1``, so the newest
    stamp shown to the receiver, ``t - d``, never goes backwards. The channel treats the value as an
    age: all pending packets stamped at or before ``t - d`` are delivered.
    """

    receiver_side = True

    def sample(self, state, step, generator, *, max_delay: int, **kwargs):
        delay = self.draw(state.shape, step, generator, max_delay, state.device)
        delay = torch.where(state >= 0, torch.minimum(delay, state + 1), delay)
        return delay, delay

    def __repr__(self) -> str:
        return f"RDCUniformDelay({self.low.tolist()}, {self.high.tolist()})"


class HoldDelay(DelayModel):
    """Keep each stream's previous delay with probability ``p``, else draw from ``base`` (mjlab's hold)."""

    def __init__(self, base: DelayModel, p: TensorLike) -> None:
        super().__init__()
        if not isinstance(base, DelayModel):
            raise TypeError(f"HoldDelay wraps a DelayModel, got {base!r}.")
        self.base = base
        self.p = _probability("HoldDelay", "p", p).float()
        _joint_shape("HoldDelay", base=tuple(base.param_shape()), p=tuple(self.p.shape))
        self.receiver_side = base.receiver_side
        self.stationary = base.stationary

    def param_shape(self):
        return tuple(torch.broadcast_shapes(self.base.param_shape(), tuple(self.p.shape)))

    def pmf(self, max_delay, step=None):
        return self.base.pmf(max_delay, step)

    def support_bounds(self):
        return self.base.support_bounds()

    def sample(self, state, step, generator, *, max_delay: int, **kwargs):
        fresh, _ = self.base.sample(state, step, generator, max_delay=max_delay)
        u = uniform(generator, state.shape, state.device)
        hold = (u < self.p.to(state.device)) & (state >= 0)
        delay = torch.where(hold, state, fresh)
        return delay, delay

    def __repr__(self) -> str:
        return f"HoldDelay({self.base!r}, p={self.p.tolist()})"


class ScheduledDelay(DelayModel):
    """Piecewise-constant schedule in the episode step: ``[(start_step, model), ...]``.

    The model whose ``start_step`` is the largest one not above an env's current episode step is used
    for that env. The first segment must start at step 0. All segments must be i.i.d. models of the same
    side (stateful wrappers go outside: ``HoldDelay(ScheduledDelay(...), p)``).

    Example:
        >>> sched = ScheduledDelay([(0, FixedDelay(2)), (10, FixedDelay(6))])
        >>> sched.pmf(6, torch.tensor([3, 12])).argmax(-1).flatten().tolist()
        [2, 6]
    """

    stationary = False

    def __init__(self, segments: Sequence[tuple[int, DelayModel]]) -> None:
        super().__init__()
        checked = []
        for seg in segments:
            if not (isinstance(seg, (tuple, list)) and len(seg) == 2):
                raise TypeError(
                    f"ScheduledDelay takes (start_step, DelayModel) pairs, got {seg!r}."
                )
            start, model = seg
            if not isinstance(model, DelayModel):
                raise TypeError(f"ScheduledDelay: segment {seg!r} has no DelayModel.")
            start_t = _steps("ScheduledDelay", "start_step", start)
            if start_t.ndim:
                raise ValueError(f"ScheduledDelay: a start step is one integer, got {start!r}.")
            checked.append((int(start_t), model))
        segments = sorted(checked, key=lambda s: s[0])
        if not segments or segments[0][0] != 0:
            raise ValueError("ScheduledDelay needs a first segment starting at step 0.")
        starts = [s for s, _ in segments]
        if len(set(starts)) != len(starts):
            raise ValueError(f"ScheduledDelay: two segments start at the same step ({starts}).")
        sides = {m.receiver_side for _, m in segments}
        if len(sides) != 1:
            raise ValueError(
                "ScheduledDelay segments must all be per-packet or all receiver-side models."
            )
        self.receiver_side = sides.pop()
        # The schedule samples each segment's pmf i.i.d.; a stateful segment (RDCUniformDelay's clamp,
        # HoldDelay) would silently lose its dynamics, so reject it.
        stateful = [m for _, m in segments if type(m).sample is not DelayModel.sample]
        if stateful:
            raise ValueError(
                f"ScheduledDelay segments must be i.i.d. models, got stateful {stateful}; "
                "wrap the schedule instead: HoldDelay(ScheduledDelay(...), p)."
            )
        self.starts = torch.tensor([s for s, _ in segments], dtype=torch.long)
        self.models = [m for _, m in segments]
        _joint_shape(
            "ScheduledDelay", **{f"segment {s}": tuple(m.param_shape()) for s, m in segments}
        )

    def param_shape(self):
        return tuple(torch.broadcast_shapes(*(m.param_shape() for m in self.models)))

    def pmf(self, max_delay, step=None):
        pmfs = [m.pmf(max_delay) for m in self.models]
        shape = torch.broadcast_shapes(*[p.shape for p in pmfs])
        stacked = torch.stack([p.expand(shape) for p in pmfs])  # [S, ..., N]
        if step is None:
            return stacked[0]
        seg = torch.bucketize(step.cpu(), self.starts, right=True) - 1  # [B]
        out = stacked[seg]  # [B, ..., N]
        # Put the env dim in front of the stream dims [A, K]: result [B, A, K, N] (or [B, 1, 1, N]).
        while out.ndim < 4:
            out = out.unsqueeze(1)
        return out

    def support_bounds(self):
        bounds = [m.support_bounds() for m in self.models]
        lo = min(b[0] for b in bounds)
        his = [b[1] for b in bounds]
        return lo, None if any(h is None for h in his) else max(his)

    def __repr__(self) -> str:
        return f"ScheduledDelay({list(zip(self.starts.tolist(), self.models))})"


# ----------------------------------------------------------------------------------------- losses
class LossModel(StreamProcess):
    """Base class of packet-loss models: ``sample`` returns a boolean ``lost`` mask."""

    def init_state(self, shape, device) -> torch.Tensor:
        return torch.zeros(tuple(shape), dtype=torch.bool, device=device)

    def loss_rate(self) -> float:
        """The stationary probability that a packet is lost."""
        raise NotImplementedError


class NoLoss(LossModel):
    """Every packet is delivered."""

    def sample(self, state, step, generator, **kwargs):
        return torch.zeros_like(state, dtype=torch.bool), state

    def loss_rate(self) -> float:
        return 0.0

    def __repr__(self) -> str:
        return "NoLoss()"


class BernoulliLoss(LossModel):
    """Each packet is lost independently with probability ``p`` (per-stream tensors allowed)."""

    def __init__(self, p: TensorLike) -> None:
        self.p = _probability("BernoulliLoss", "p", p).float()

    def param_shape(self):
        return tuple(self.p.shape)

    def sample(self, state, step, generator, **kwargs):
        u = uniform(generator, state.shape, state.device)
        return u < self.p.to(state.device), state

    def loss_rate(self) -> float:
        return float(self.p.mean())

    def __repr__(self) -> str:
        return f"BernoulliLoss({self.p.tolist()})"


class GilbertElliottLoss(LossModel):
    """Bursty loss: a two-state Markov chain per stream (Good/Bad) with a loss probability per state.

    Each step the chain moves Good→Bad with ``p_good_to_bad`` and Bad→Good with ``p_bad_to_good``, then
    the packet is lost with ``loss_good`` or ``loss_bad``. The chain starts in its stationary
    distribution at every reset, so the loss rate is the same at every step of an episode. The mean
    length of a Bad burst is ``1 / p_bad_to_good`` steps.

    Example:
        >>> ge = GilbertElliottLoss.from_rate(0.3, mean_burst=4.0)
        >>> round(ge.loss_rate(), 6)
        0.3
    """

    def __init__(
        self,
        p_good_to_bad: float,
        p_bad_to_good: float,
        loss_good: float = 0.0,
        loss_bad: float = 1.0,
    ) -> None:
        for name, v in dict(
            p_good_to_bad=p_good_to_bad,
            p_bad_to_good=p_bad_to_good,
            loss_good=loss_good,
            loss_bad=loss_bad,
        ).items():
            if _probability("GilbertElliottLoss", name, v).ndim:
                raise ValueError(f"GilbertElliottLoss: {name} is one number, got {v!r}.")
        if p_good_to_bad + p_bad_to_good <= 0:
            raise ValueError(
                "GilbertElliottLoss: the chain never moves (both transition probabilities are 0)."
            )
        self.p_gb, self.p_bg = float(p_good_to_bad), float(p_bad_to_good)
        self.loss_good, self.loss_bad = float(loss_good), float(loss_bad)

    @classmethod
    def from_rate(cls, loss_rate: float, mean_burst: float) -> GilbertElliottLoss:
        """A Good/Bad chain losing everything in Bad, with the given loss rate and mean burst length."""
        loss_rate = float(_real("GilbertElliottLoss.from_rate", "loss_rate", loss_rate))
        mean_burst = float(_real("GilbertElliottLoss.from_rate", "mean_burst", mean_burst))
        if not 0 < loss_rate < 1 or mean_burst < 1:
            raise ValueError(
                f"GilbertElliottLoss.from_rate needs 0 < loss_rate < 1 and mean_burst >= 1 (steps), "
                f"got loss_rate={loss_rate}, mean_burst={mean_burst}."
            )
        p_bg = 1.0 / mean_burst
        p_gb = loss_rate * p_bg / (1.0 - loss_rate)
        if p_gb > 1:
            raise ValueError(
                f"loss_rate={loss_rate} with mean_burst={mean_burst} needs p_good_to_bad > 1."
            )
        return cls(p_gb, p_bg)

    @property
    def stationary_bad(self) -> float:
        return self.p_gb / (self.p_gb + self.p_bg)

    def loss_rate(self) -> float:
        pb = self.stationary_bad
        return pb * self.loss_bad + (1 - pb) * self.loss_good

    def init_state(self, shape, device):
        # A placeholder; the stationary draw happens on the first sample (it needs the generator).
        return torch.full(tuple(shape), 2, dtype=torch.uint8, device=device)

    def sample(self, state, step, generator, **kwargs):
        u_move = uniform(generator, state.shape, state.device)
        u_loss = uniform(generator, state.shape, state.device)
        fresh = state == 2
        bad = state == 1
        moved = torch.where(bad, u_move >= self.p_bg, u_move < self.p_gb)
        bad = torch.where(fresh, u_move < self.stationary_bad, moved)
        p_loss = torch.where(bad, self.loss_bad, self.loss_good)
        lost = u_loss < p_loss
        return lost, bad.to(torch.uint8)

    def __repr__(self) -> str:
        return (
            f"GilbertElliottLoss(p_good_to_bad={self.p_gb:.4g}, p_bad_to_good={self.p_bg:.4g}, "
            f"loss_good={self.loss_good}, loss_bad={self.loss_bad})"
        )
