"""torchrl_delay: execution-time delay compensation for pre-trained multi-agent TorchRL policies.

Data flow: env → :mod:`~torchrl_delay.channel` (delay and loss) → belief filter → unchanged policy.
Random transforms are seeded explicitly: :class:`~torchrl_delay.seeding.SeededTransformedEnv` or
:func:`~torchrl_delay.seeding.seed_transforms` (see :mod:`torchrl_delay.seeding`).

*Decision*: the re-exported names are imported on first use (PEP 562 ``__getattr__``, here and in
the subpackages), because importing torchrl takes seconds and the command-line entry points answer
``--help`` and usage errors without it; ``from torchrl_delay import DelayChannel`` works as before.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from torchrl_delay.channel import DelayChannel
    from torchrl_delay.layouts import get_layout
    from torchrl_delay.seeding import SeededTransformedEnv, seed_transforms

__all__ = ["DelayChannel", "SeededTransformedEnv", "get_layout", "seed_transforms"]
__version__ = "0.1.0"

#: public name -> the module it is imported from on first use
_LAZY = {
    "DelayChannel": "torchrl_delay.channel",
    "get_layout": "torchrl_delay.layouts",
    "SeededTransformedEnv": "torchrl_delay.seeding",
    "seed_transforms": "torchrl_delay.seeding",
}


def __getattr__(name: str) -> Any:
    if name not in _LAZY:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(_LAZY[name]), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_LAZY})
