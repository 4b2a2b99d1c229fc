"""Episode returns of a policy in a batched env (the building block of every experiment)."""

from __future__ import annotations

import torch
from torchrl.envs import EnvBase

__all__ = ["episode_returns", "first_episode_mask", "returns_from_rollout"]


def episode_returns(
    env: EnvBase, policy, max_steps: int, reward_key=("agents", "reward"), done_key="done"
) -> torch.Tensor:
    """Return of the first episode of every env of the batch, averaged over agents: ``[num_envs]``.

    Runs one rollout of ``max_steps`` without stopping at dones; the reward of each env is summed up to
    and including its first ``done`` (episodes that never end within ``max_steps`` count in full).

    Example:
        >>> from torchrl_delay.envs import make_env
        >>> from torchrl_delay.policies import VmasHeuristicPolicy
        >>> env = make_env("vmas/balance", num_envs=8, seed=0, max_steps=20)
        >>> episode_returns(env, VmasHeuristicPolicy("balance"), 20).shape
        torch.Size([8])
    """
    with torch.no_grad():
        td = env.rollout(max_steps, policy, break_when_any_done=False)
    return returns_from_rollout(td, reward_key, done_key)


def first_episode_mask(td, done_key="done") -> torch.Tensor:
    """``[B, T]`` mask of the steps of a rollout up to and including each env's first ``done``."""
    done = td["next", done_key].reshape(*td.shape, -1).any(-1)
    return (done.long().cumsum(-1) - done.long()) == 0


def returns_from_rollout(td, reward_key=("agents", "reward"), done_key="done") -> torch.Tensor:
    """First-episode return of each env of a ``[B, T]`` rollout, averaged over agents: ``[B]``."""
    reward = td.get(("next", *((reward_key,) if isinstance(reward_key, str) else reward_key)))
    reward = reward.reshape(*td.shape, -1).mean(-1)  # mean over agents (and reward dims)
    return (reward * first_episode_mask(td, done_key)).sum(-1)
