"""Experiments: methods × delay settings × seeds for one task and policy, their tables and plots.

The runner (:mod:`torchrl_delay.experiments.runner`) evaluates an :class:`ExperimentConfig`
(:mod:`torchrl_delay.experiments.config`); the paper's sweeps are
:mod:`torchrl_delay.experiments.sweeps`; the backends
(:mod:`torchrl_delay.experiments.backends`) run its independent jobs in this process, a process pool
or on Ray. Episode returns are computed by :mod:`torchrl_delay.envs.evaluate`.
"""

from __future__ import annotations

import importlib
import importlib.util
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from torchrl_delay.experiments.backends import BACKENDS, map_jobs
    from torchrl_delay.experiments.config import ExperimentConfig
    from torchrl_delay.experiments.runner import merge_runs, run_experiment

__all__ = ["BACKENDS", "ExperimentConfig", "map_jobs", "merge_runs", "run_experiment"]

#: public name -> (module, attribute), imported on first use (see the package root)
_LAZY = {
    "BACKENDS": ("torchrl_delay.experiments.backends", "BACKENDS"),
    "map_jobs": ("torchrl_delay.experiments.backends", "map_jobs"),
    "ExperimentConfig": ("torchrl_delay.experiments.config", "ExperimentConfig"),
    "merge_runs": ("torchrl_delay.experiments.runner", "merge_runs"),
    "run_experiment": ("torchrl_delay.experiments.runner", "run_experiment"),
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
