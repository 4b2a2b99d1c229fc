"""Policies: one training loop (:class:`~torchrl_delay.policies.trainer.Trainer`) for MAPPO and
QMIX, their typed configs, scripted baselines, evaluation and the shipped checkpoints' loader.

Example:
    >>> from torchrl_delay.policies import load_policy
    >>> policy = load_policy("artifacts/policies/mappo_vmas_balance.pt", task="vmas/balance")
    >>> [tuple(k) for k in policy.in_keys]
    [('agents', 'observation')]
"""

from __future__ import annotations

import importlib
import importlib.util
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from torchrl_delay.policies.checkpoint import (
        PolicyCheckpointError,
        load_policy,
        read_meta,
        register_policy_builder,
        save_policy,
    )
    from torchrl_delay.policies.delay_aware import DelayTrainingConfig
    from torchrl_delay.policies.evaluation import evaluate_policy, held_out_evaluation
    from torchrl_delay.policies.heuristic import (
        ChaseConfig,
        MPEChasePolicy,
        NoOpAction,
        VmasHeuristicPolicy,
        ZeroAction,
    )
    from torchrl_delay.policies.inputs import policy_input_transforms, with_policy_inputs
    from torchrl_delay.policies.mappo import (
        MAPPO,
        MAPPOConfig,
        build_actor,
        build_critic,
        train_mappo,
    )
    from torchrl_delay.policies.qmix import QMIX, QMIXConfig, train_qmix
    from torchrl_delay.policies.qmix import build_actor as build_qmix_actor
    from torchrl_delay.policies.trainer import DEFAULT_OUT, Algorithm, Trainer

__all__ = [
    "DEFAULT_OUT",
    "MAPPO",
    "QMIX",
    "Algorithm",
    "ChaseConfig",
    "DelayTrainingConfig",
    "MAPPOConfig",
    "MPEChasePolicy",
    "NoOpAction",
    "PolicyCheckpointError",
    "QMIXConfig",
    "Trainer",
    "VmasHeuristicPolicy",
    "ZeroAction",
    "build_actor",
    "build_critic",
    "build_qmix_actor",
    "evaluate_policy",
    "held_out_evaluation",
    "load_policy",
    "policy_input_transforms",
    "read_meta",
    "register_policy_builder",
    "save_policy",
    "train_mappo",
    "train_qmix",
    "with_policy_inputs",
]

#: public name -> (module, attribute), imported on first use (see the package root)
_LAZY = {
    "PolicyCheckpointError": ("torchrl_delay.policies.checkpoint", "PolicyCheckpointError"),
    "load_policy": ("torchrl_delay.policies.checkpoint", "load_policy"),
    "read_meta": ("torchrl_delay.policies.checkpoint", "read_meta"),
    "register_policy_builder": ("torchrl_delay.policies.checkpoint", "register_policy_builder"),
    "save_policy": ("torchrl_delay.policies.checkpoint", "save_policy"),
    "DelayTrainingConfig": ("torchrl_delay.policies.delay_aware", "DelayTrainingConfig"),
    "evaluate_policy": ("torchrl_delay.policies.evaluation", "evaluate_policy"),
    "held_out_evaluation": ("torchrl_delay.policies.evaluation", "held_out_evaluation"),
    "ChaseConfig": ("torchrl_delay.policies.heuristic", "ChaseConfig"),
    "MPEChasePolicy": ("torchrl_delay.policies.heuristic", "MPEChasePolicy"),
    "NoOpAction": ("torchrl_delay.policies.heuristic", "NoOpAction"),
    "VmasHeuristicPolicy": ("torchrl_delay.policies.heuristic", "VmasHeuristicPolicy"),
    "ZeroAction": ("torchrl_delay.policies.heuristic", "ZeroAction"),
    "policy_input_transforms": ("torchrl_delay.policies.inputs", "policy_input_transforms"),
    "with_policy_inputs": ("torchrl_delay.policies.inputs", "with_policy_inputs"),
    "MAPPO": ("torchrl_delay.policies.mappo", "MAPPO"),
    "MAPPOConfig": ("torchrl_delay.policies.mappo", "MAPPOConfig"),
    "build_actor": ("torchrl_delay.policies.mappo", "build_actor"),
    "build_critic": ("torchrl_delay.policies.mappo", "build_critic"),
    "train_mappo": ("torchrl_delay.policies.mappo", "train_mappo"),
    "QMIX": ("torchrl_delay.policies.qmix", "QMIX"),
    "QMIXConfig": ("torchrl_delay.policies.qmix", "QMIXConfig"),
    "train_qmix": ("torchrl_delay.policies.qmix", "train_qmix"),
    "build_qmix_actor": ("torchrl_delay.policies.qmix", "build_actor"),
    "DEFAULT_OUT": ("torchrl_delay.policies.trainer", "DEFAULT_OUT"),
    "Algorithm": ("torchrl_delay.policies.trainer", "Algorithm"),
    "Trainer": ("torchrl_delay.policies.trainer", "Trainer"),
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
