"""Experiments: evaluation, sweeps, tables and plots (built on the channel, the filter and policies).

The runner (:mod:`torchrl_delay.experiments.runner`) is imported on demand (it pulls in the filter and
the policies); the evaluation helpers and the sweep backends are light and exported here.
"""

from torchrl_delay.experiments.backends import BACKENDS, map_jobs
from torchrl_delay.experiments.evaluate import (
    episode_returns,
    first_episode_mask,
    returns_from_rollout,
    reward_keys,
)

__all__ = [
    "BACKENDS",
    "episode_returns",
    "first_episode_mask",
    "map_jobs",
    "returns_from_rollout",
    "reward_keys",
]
