"""Policies: training and loading (MAPPO, QMIX) and the VMAS heuristic baselines."""

from torchrl_delay.policies.checkpoint import (
    PolicyCheckpointError,
    load_policy,
    read_meta,
    register_policy_builder,
    save_policy,
)
from torchrl_delay.policies.heuristic import MPEChasePolicy, VmasHeuristicPolicy
from torchrl_delay.policies.mappo import build_actor, build_critic, evaluate_policy, train_mappo
from torchrl_delay.policies.qmix import build_actor as build_qmix_actor
from torchrl_delay.policies.qmix import evaluate_group_policy, train_qmix

__all__ = [
    "MPEChasePolicy",
    "PolicyCheckpointError",
    "VmasHeuristicPolicy",
    "build_actor",
    "build_critic",
    "build_qmix_actor",
    "evaluate_group_policy",
    "evaluate_policy",
    "load_policy",
    "read_meta",
    "register_policy_builder",
    "save_policy",
    "train_mappo",
    "train_qmix",
]
