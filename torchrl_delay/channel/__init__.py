"""The delay channel: delay and loss models, and the transform that applies them per stream."""

from __future__ import annotations

import importlib
import importlib.util
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from torchrl_delay.channel.action_delay import ActionDelay
    from torchrl_delay.channel.models import (
        BernoulliLoss,
        BinomialDelay,
        DelayModel,
        EmpiricalDelay,
        FixedDelay,
        GilbertElliottLoss,
        HoldDelay,
        LossModel,
        NoLoss,
        PoissonDelay,
        RDCUniformDelay,
        ScheduledDelay,
        StreamProcess,
        TruncatedNormalDelay,
        UniformDelay,
    )
    from torchrl_delay.channel.noise import ObservationNoise, feature_scale
    from torchrl_delay.channel.random import StreamRandom
    from torchrl_delay.channel.trace import NetworkTrace, TraceDelay, TraceLoss, trace_models
    from torchrl_delay.channel.transform import ChannelKeys, DelayChannel

__all__ = [
    "ActionDelay",
    "BernoulliLoss",
    "BinomialDelay",
    "ChannelKeys",
    "DelayChannel",
    "DelayModel",
    "EmpiricalDelay",
    "FixedDelay",
    "GilbertElliottLoss",
    "HoldDelay",
    "LossModel",
    "NetworkTrace",
    "NoLoss",
    "ObservationNoise",
    "PoissonDelay",
    "RDCUniformDelay",
    "ScheduledDelay",
    "StreamProcess",
    "StreamRandom",
    "TraceDelay",
    "TraceLoss",
    "TruncatedNormalDelay",
    "UniformDelay",
    "feature_scale",
    "trace_models",
]

#: public name -> (module, attribute), imported on first use (see the package root)
_LAZY = {
    "ActionDelay": ("torchrl_delay.channel.action_delay", "ActionDelay"),
    "BernoulliLoss": ("torchrl_delay.channel.models", "BernoulliLoss"),
    "BinomialDelay": ("torchrl_delay.channel.models", "BinomialDelay"),
    "DelayModel": ("torchrl_delay.channel.models", "DelayModel"),
    "EmpiricalDelay": ("torchrl_delay.channel.models", "EmpiricalDelay"),
    "FixedDelay": ("torchrl_delay.channel.models", "FixedDelay"),
    "GilbertElliottLoss": ("torchrl_delay.channel.models", "GilbertElliottLoss"),
    "HoldDelay": ("torchrl_delay.channel.models", "HoldDelay"),
    "LossModel": ("torchrl_delay.channel.models", "LossModel"),
    "NoLoss": ("torchrl_delay.channel.models", "NoLoss"),
    "PoissonDelay": ("torchrl_delay.channel.models", "PoissonDelay"),
    "RDCUniformDelay": ("torchrl_delay.channel.models", "RDCUniformDelay"),
    "ScheduledDelay": ("torchrl_delay.channel.models", "ScheduledDelay"),
    "StreamProcess": ("torchrl_delay.channel.models", "StreamProcess"),
    "TruncatedNormalDelay": ("torchrl_delay.channel.models", "TruncatedNormalDelay"),
    "UniformDelay": ("torchrl_delay.channel.models", "UniformDelay"),
    "ObservationNoise": ("torchrl_delay.channel.noise", "ObservationNoise"),
    "feature_scale": ("torchrl_delay.channel.noise", "feature_scale"),
    "StreamRandom": ("torchrl_delay.channel.random", "StreamRandom"),
    "NetworkTrace": ("torchrl_delay.channel.trace", "NetworkTrace"),
    "TraceDelay": ("torchrl_delay.channel.trace", "TraceDelay"),
    "TraceLoss": ("torchrl_delay.channel.trace", "TraceLoss"),
    "trace_models": ("torchrl_delay.channel.trace", "trace_models"),
    "ChannelKeys": ("torchrl_delay.channel.transform", "ChannelKeys"),
    "DelayChannel": ("torchrl_delay.channel.transform", "DelayChannel"),
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        module, attr = _LAZY[name]
        value = getattr(importlib.import_module(module), attr)
    elif not name.startswith("_") and importlib.util.find_spec(f"{__name__}.{name}"):  # a submodule
        value = importlib.import_module(f"{__name__}.{name}")
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_LAZY})
