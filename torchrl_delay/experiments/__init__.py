"""Experiments: evaluation, sweeps, tables and plots (built on the channel, the filter and policies)."""

from torchrl_delay.experiments.evaluate import (
    episode_returns,
    first_episode_mask,
    returns_from_rollout,
)

__all__ = ["episode_returns", "first_episode_mask", "returns_from_rollout"]
