"""Policies: one training loop (:class:`~torchrl_delay.policies.trainer.Trainer`) for MAPPO and
QMIX, their typed configs, scripted baselines, evaluation and the shipped checkpoints' loader.

Example:
    >>> from torchrl_delay.policies import load_policy
    >>> policy = load_policy("artifacts/policies/mappo_vmas_balance.pt", task="vmas/balance")
    >>> [tuple(k) for k in policy.in_keys]
    [('agents', 'observation')]
"""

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
from torchrl_delay.policies.inputs import policy_input_transforms
from torchrl_delay.policies.mappo import MAPPO, MAPPOConfig, build_actor, build_critic, train_mappo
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
]
