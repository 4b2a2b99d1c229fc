"""Policies: training and loading (MAPPO, QMIX) and the VMAS heuristic baselines."""

from torchrl_delay.policies.heuristic import VmasHeuristicPolicy

__all__ = ["VmasHeuristicPolicy"]
