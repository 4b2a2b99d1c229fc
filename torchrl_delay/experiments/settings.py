"""Delay settings and compensation methods of the experiments, by name.

A *setting* is written as a ``+``-joined spec: ``"fixed:6"``, ``"uniform:3:9"`` (RDC's in-distribution
range), ``"rdc:6:12"`` (RDC's receiver-side uniform mode), ``"poisson:4"``, ``"fixed:6+ge:0.3:4"``
(Gilbert–Elliott loss, rate 0.3, mean burst 4), ``"fixed:6+bernoulli:0.1"``, ``"fixed:6+noise:0.1"``
(observation noise, 10 % of each feature's delay-free std), or ``"none"`` (no delay).

A *method* is one of :data:`METHODS`: ``undelayed`` (the ceiling: no delay, no loss, no noise),
``stale`` (delay-unaware), ``kinematic`` (damped first-order kinematic Kalman), ``gru_alone`` (the GRU
rolled out open-loop from each packet) and ``gru_kalman`` (the paper's method). A filtering method may
carry a prediction horizon, ``"gru_kalman:h=3"`` (at most 3 steps predicted past the newest packet:
:class:`~torchrl_delay.filtering.BeliefFilter`'s ``horizon``), parsed by :func:`parse_method`.

Example:
    >>> s = parse_setting("uniform:3:9+ge:0.3:4")
    >>> s.name, s.max_delay
    ('uniform:3:9+ge:0.3:4', 9)
    >>> delay, loss = s.channel_models()
    >>> type(delay).__name__, round(loss.loss_rate(), 3)
    ('UniformDelay', 0.3)
    >>> parse_method("gru_kalman:h=3")
    MethodSpec(name='gru_kalman:h=3', base='gru_kalman', horizon=3)
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from torchrl_delay.channel.models import (
    BernoulliLoss,
    DelayModel,
    FixedDelay,
    GilbertElliottLoss,
    LossModel,
    PoissonDelay,
    RDCUniformDelay,
    UniformDelay,
)

__all__ = ["METHODS", "DelaySetting", "MethodSpec", "parse_method", "parse_setting"]

METHODS = ("undelayed", "stale", "kinematic", "gru_alone", "gru_kalman")

_DELAYS = {
    "fixed": (1, lambda a: FixedDelay(int(a[0]))),
    "uniform": (2, lambda a: UniformDelay(int(a[0]), int(a[1]))),
    "rdc": (2, lambda a: RDCUniformDelay(int(a[0]), int(a[1]))),
    "poisson": (1, lambda a: PoissonDelay(float(a[0]))),
}
_LOSSES = {
    "bernoulli": (1, lambda a: BernoulliLoss(float(a[0]))),
    "ge": (2, lambda a: GilbertElliottLoss.from_rate(float(a[0]), float(a[1]))),
}


@dataclass(frozen=True)
class DelaySetting:
    """One channel condition: a delay model, an optional loss model, an optional noise level."""

    name: str
    delay: tuple[str, tuple[str, ...]] | None
    loss: tuple[str, tuple[str, ...]] | None = None
    noise: float = 0.0

    def channel_models(self) -> tuple[DelayModel, LossModel | None]:
        delay = FixedDelay(0) if self.delay is None else _DELAYS[self.delay[0]][1](self.delay[1])
        loss = None if self.loss is None else _LOSSES[self.loss[0]][1](self.loss[1])
        return delay, loss

    @property
    def max_delay(self) -> int:
        """The channel buffer: the model's largest delay (unbounded models: 3 x their mean, >= 12)."""
        delay, _ = self.channel_models()
        hi = delay.support_bounds()[1]
        if hi is None:
            mean = float((delay.pmf(60)[:-1] * torch.arange(61)).sum())
            hi = max(12, int(3 * mean))
        return int(hi)

    @property
    def fixed_delay(self) -> int | None:
        """The delay of a plain fixed setting (for plots against delay), else ``None``."""
        if (
            self.loss is None
            and self.noise == 0
            and (self.delay is None or self.delay[0] == "fixed")
        ):
            return 0 if self.delay is None else int(self.delay[1][0])
        return None


def parse_setting(spec: str) -> DelaySetting:
    """Parse a setting spec (see the module docstring); errors name the part that is wrong."""
    spec = spec.strip()
    delay = loss = None
    noise = 0.0
    if spec != "none":
        for part in spec.split("+"):
            kind, *args = part.strip().split(":")
            if kind in _DELAYS:
                if delay is not None:
                    raise ValueError(f"setting {spec!r}: two delay models.")
                if len(args) != _DELAYS[kind][0]:
                    raise ValueError(
                        f"setting {spec!r}: {kind!r} takes {_DELAYS[kind][0]} argument(s)."
                    )
                delay = (kind, tuple(args))
            elif kind in _LOSSES:
                if len(args) != _LOSSES[kind][0]:
                    raise ValueError(
                        f"setting {spec!r}: {kind!r} takes {_LOSSES[kind][0]} argument(s)."
                    )
                loss = (kind, tuple(args))
            elif kind == "noise" and len(args) == 1:
                noise = float(args[0])
            else:
                raise ValueError(
                    f"setting {spec!r}: unknown part {part!r}; use fixed:d, uniform:lo:hi, rdc:lo:hi, "
                    f"poisson:rate, bernoulli:p, ge:rate:burst, noise:level or 'none'."
                )
    setting = DelaySetting(spec, delay, loss, noise)
    setting.channel_models()  # validate the numbers now
    return setting


@dataclass(frozen=True)
class MethodSpec:
    """A method by name: one of :data:`METHODS`, optionally with a prediction ``horizon``."""

    name: str
    base: str
    horizon: int | None = None


_FILTERING = ("kinematic", "gru_alone", "gru_kalman")


def parse_method(spec: str) -> MethodSpec:
    """Parse ``"<method>"`` or ``"<filtering method>:h=<horizon>"``; errors say what is accepted."""
    base, *opts = spec.strip().split(":")
    if base not in METHODS:
        raise ValueError(f"unknown method {spec!r}; choose from {METHODS}.")
    horizon = None
    for opt in opts:
        key, _, value = opt.partition("=")
        if key != "h" or not value.isdigit():
            raise ValueError(
                f"method {spec!r}: unknown option {opt!r}; the only option is h=<horizon>, an "
                "integer >= 0 (e.g. 'gru_kalman:h=3')."
            )
        if base not in _FILTERING:
            raise ValueError(f"method {spec!r}: {base!r} has no filter, so no horizon.")
        horizon = int(value)
    return MethodSpec(spec.strip(), base, horizon)
