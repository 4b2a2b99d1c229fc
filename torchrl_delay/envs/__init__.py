"""Benchmark task envs (delay-free) and the transforms they need.

Example:
    >>> from torchrl_delay.envs import TASKS, make_env
    >>> "mpe/simple_spread_v3" in TASKS
    True
"""

from torchrl_delay.envs.factory import TASKS, make_env, task_layout
from torchrl_delay.envs.transforms import ActionSmoothing, ShareAgentFeatures

__all__ = ["TASKS", "ActionSmoothing", "ShareAgentFeatures", "make_env", "task_layout"]
