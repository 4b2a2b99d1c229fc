"""Benchmark task envs (delay-free), the transforms they need, episode returns, and the resolvers
of user env factories and layouts (``"module:function"`` strings in configs).

The matching observation layout of a task is :func:`torchrl_delay.layouts.get_layout`.

Example:
    >>> from torchrl_delay.envs import TASKS, make_env
    >>> "mpe/simple_spread_v3" in TASKS
    True
"""

from __future__ import annotations

import importlib
import importlib.util
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from torchrl_delay.envs.evaluate import (
        episode_returns,
        first_episode_mask,
        returns_from_rollout,
        reward_keys,
    )
    from torchrl_delay.envs.factory import TASKS, make_env
    from torchrl_delay.envs.resolve import resolve_callable, resolve_env_factory, resolve_layout
    from torchrl_delay.envs.transforms import ActionSmoothing, ShareAgentFeatures

__all__ = [
    "TASKS",
    "ActionSmoothing",
    "ShareAgentFeatures",
    "episode_returns",
    "first_episode_mask",
    "make_env",
    "resolve_callable",
    "resolve_env_factory",
    "resolve_layout",
    "returns_from_rollout",
    "reward_keys",
]

#: public name -> (module, attribute), imported on first use (see the package root)
_LAZY = {
    "episode_returns": ("torchrl_delay.envs.evaluate", "episode_returns"),
    "first_episode_mask": ("torchrl_delay.envs.evaluate", "first_episode_mask"),
    "returns_from_rollout": ("torchrl_delay.envs.evaluate", "returns_from_rollout"),
    "reward_keys": ("torchrl_delay.envs.evaluate", "reward_keys"),
    "TASKS": ("torchrl_delay.envs.factory", "TASKS"),
    "make_env": ("torchrl_delay.envs.factory", "make_env"),
    "resolve_callable": ("torchrl_delay.envs.resolve", "resolve_callable"),
    "resolve_env_factory": ("torchrl_delay.envs.resolve", "resolve_env_factory"),
    "resolve_layout": ("torchrl_delay.envs.resolve", "resolve_layout"),
    "ActionSmoothing": ("torchrl_delay.envs.transforms", "ActionSmoothing"),
    "ShareAgentFeatures": ("torchrl_delay.envs.transforms", "ShareAgentFeatures"),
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
