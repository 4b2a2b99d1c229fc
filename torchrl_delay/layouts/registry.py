"""Registry of task layouts: ``get_layout("vmas/balance", n_agents=3)``."""

from __future__ import annotations

from collections.abc import Callable

from torchrl_delay.layouts.base import ObservationLayout

_LAYOUTS: dict[str, Callable[..., ObservationLayout]] = {}


def register_layout(task: str) -> Callable:
    """Decorator registering a layout factory under a task name such as ``"vmas/balance"``."""

    def wrap(fn: Callable[..., ObservationLayout]) -> Callable[..., ObservationLayout]:
        if task in _LAYOUTS:
            raise ValueError(f"A layout for task {task!r} is already registered.")
        _LAYOUTS[task] = fn
        return fn

    return wrap


def get_layout(task: str, **task_kwargs) -> ObservationLayout:
    """The layout of ``task``; ``task_kwargs`` are the env's size options (e.g. ``n_agents``)."""
    try:
        factory = _LAYOUTS[task]
    except KeyError:
        raise KeyError(f"No layout for task {task!r}. Known tasks: {sorted(_LAYOUTS)}.") from None
    return factory(**task_kwargs)


def available_layouts() -> list[str]:
    return sorted(_LAYOUTS)
