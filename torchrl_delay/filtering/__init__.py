"""Belief filtering: transition models and the GRU–Kalman belief transform.

Example:
    >>> from torchrl_delay.filtering import BeliefFilter, DampedKinematic, ZeroOrderHold
"""

from __future__ import annotations

import importlib
import importlib.util
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from torchrl_delay.filtering.calibration import one_step_error, open_loop_error
    from torchrl_delay.filtering.models import (
        DampedKinematic,
        DiagonalLinear,
        DtypeCast,
        TransitionModel,
        ZeroOrderHold,
    )
    from torchrl_delay.filtering.selection import PerBlockChoice, choose_per_block
    from torchrl_delay.filtering.streams import StreamLayout
    from torchrl_delay.filtering.transform import BeliefFilter

__all__ = [
    "BeliefFilter",
    "DampedKinematic",
    "DiagonalLinear",
    "DtypeCast",
    "PerBlockChoice",
    "StreamLayout",
    "TransitionModel",
    "ZeroOrderHold",
    "choose_per_block",
    "one_step_error",
    "open_loop_error",
]

#: public name -> (module, attribute), imported on first use (see the package root)
_LAZY = {
    "one_step_error": ("torchrl_delay.filtering.calibration", "one_step_error"),
    "open_loop_error": ("torchrl_delay.filtering.calibration", "open_loop_error"),
    "PerBlockChoice": ("torchrl_delay.filtering.selection", "PerBlockChoice"),
    "choose_per_block": ("torchrl_delay.filtering.selection", "choose_per_block"),
    "StreamLayout": ("torchrl_delay.filtering.streams", "StreamLayout"),
    "DampedKinematic": ("torchrl_delay.filtering.models", "DampedKinematic"),
    "DiagonalLinear": ("torchrl_delay.filtering.models", "DiagonalLinear"),
    "DtypeCast": ("torchrl_delay.filtering.models", "DtypeCast"),
    "TransitionModel": ("torchrl_delay.filtering.models", "TransitionModel"),
    "ZeroOrderHold": ("torchrl_delay.filtering.models", "ZeroOrderHold"),
    "BeliefFilter": ("torchrl_delay.filtering.transform", "BeliefFilter"),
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
